"""Values no real drive holds are refused at ingest with one line naming the stream and the
stamp (issue [hostile] 4.)."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from formats.ingest import ingest
from lbl.errors import InputError

ROOT = Path(__file__).resolve().parents[2]
COMMA = ROOT / "fixtures" / "comma2k19-example-1"


def _copy(tmp_path: Path) -> Path:
    out = tmp_path / "plain"
    shutil.copytree(COMMA, out)
    return out


@pytest.mark.parametrize(
    ("column", "value", "message"),
    [
        ("sigma_m", -1.0, "sigma_m -1.0 is negative"),
        ("speed_mps", -3.0, "speed_mps -3.0 is negative"),
        ("speed_mps", 400.0, "beyond 150 m/s"),
        ("heading_deg", 720.0, "heading_deg 720.0 is outside ±360°"),
        ("alt", 1e9, "alt 1000000000.0 is beyond"),
    ],
)
def test_implausible_gnss_values(tmp_path: Path, column: str, value: float, message: str) -> None:
    folder = _copy(tmp_path)
    gnss = pd.read_csv(folder / "gnss.csv")
    if column not in gnss:
        gnss[column] = np.nan
    gnss.loc[5, column] = value
    gnss.to_csv(folder / "gnss.csv", index=False)
    with pytest.raises(InputError) as e:
        ingest(folder, config=None)
    line = e.value.one_line()
    stamp = int(gnss["t_ns"].to_numpy()[5])
    assert message in line and f"stamp {stamp}" in line and "gnss" in line


def test_stamps_in_microseconds_and_streams_that_do_not_overlap(tmp_path: Path) -> None:
    folder = _copy(tmp_path)
    gnss = pd.read_csv(folder / "gnss.csv")
    gnss["t_ns"] = gnss["t_ns"] // 1000  # written in microseconds
    gnss.to_csv(folder / "gnss.csv", index=False)
    with pytest.raises(InputError, match="not nanoseconds"):
        ingest(folder, config=None)
    folder = _copy(tmp_path / "b")
    gnss = pd.read_csv(folder / "gnss.csv")
    gnss["t_ns"] = gnss["t_ns"] + 10**12  # 1000 s later than the odometry
    gnss.to_csv(folder / "gnss.csv", index=False)
    ref = pd.read_csv(folder / "reference.csv")
    ref["t_ns"] = ref["t_ns"] + 10**12
    ref.to_csv(folder / "reference.csv", index=False)
    with pytest.raises(InputError, match="do not overlap in time"):
        ingest(folder, config=None)


def test_the_fixture_itself_passes() -> None:
    drive, _ = ingest(COMMA, config=None)
    assert len(drive.gnss) > 100


def test_a_detection_covariance_that_is_not_positive_semi_definite() -> None:
    import dataclasses

    from lbl.drive import validate_drive
    from lbl.landmarks import Kind, Landmark
    from tests.lbl import tfm_scenarios as sc

    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    drive = sc.Scenario([Landmark(Kind.PO, "pole", np.array([[20.0, 2.0]]))]).drive(cfg)
    table = drive.detections.tables[Kind.PO]
    assert len(table) > 0 and validate_drive(drive, "d") == []
    cov = table.cov.copy()
    cov[3] = [[0.01, 0.5], [0.5, 0.01]]  # |ρ| > 1
    bad = dataclasses.replace(table, cov=cov)
    tables = {**drive.detections.tables, Kind.PO: bad}
    broken = drive.with_(detections=dataclasses.replace(drive.detections, tables=tables))
    with pytest.raises(InputError, match="not symmetric positive semi-definite") as e:
        validate_drive(broken, "d")
    assert "sensor lidar, stamp" in e.value.one_line()


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_column_named_twice_is_refused(tmp_path: Path, suffix: str) -> None:
    """A header naming ``lat`` twice: which one holds the latitude? (pandas would read the
    first and call the second ``lat.1``.) Refused, naming the file and the header line."""
    folder = _copy(tmp_path)
    text = (folder / "gnss.csv").read_text(encoding="utf-8").split("\n", 1)
    header = text[0].replace(",alt,", ",lat,")
    (folder / "gnss.csv").write_text(header + "\n" + text[1], encoding="utf-8")
    if suffix == ".parquet":
        import pyarrow as pa
        import pyarrow.csv as pacsv
        import pyarrow.parquet as pq

        names = header.split(",")
        table = pacsv.read_csv(
            folder / "gnss.csv", read_options=pacsv.ReadOptions(column_names=names, skip_rows=1)
        )
        pq.write_table(pa.table(table.columns, names=names), folder / "gnss.parquet")
        (folder / "gnss.csv").unlink()
    with pytest.raises(InputError) as e:
        ingest(folder, config=None)
    line = e.value.one_line()
    assert "column 'lat' appears more than once" in line and f"gnss{suffix}" in line


def test_detections_outside_every_field_of_view_are_counted_and_refused_under_strict(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    """[hostile] 4.: what no sensor of the car can have seen (here: poles and dashes 40 m to the
    side of a car whose sensors look ahead) is a warning naming the count, the first sensor
    and stamp; ``lbl ingest --strict`` refuses it (exit 1, one line, nothing written)."""
    import dataclasses

    from click.testing import CliRunner

    from cli.main import lbl
    from formats.plainfiles import write_plainfiles
    from formats.vehicle_config import write_vehicle_config
    from lbl.drive import validate_drive
    from lbl.landmarks import Kind
    from tests.formats.drive_testing import make_drive, vehicle_config

    drive = make_drive(np.random.default_rng(3))
    tables = dict(drive.detections.tables)
    for kind in (Kind.PO, Kind.DL):
        t = tables[kind]
        xy = np.column_stack([np.full(t.xy.shape[0], 12.0), np.zeros(t.xy.shape[0])])
        xy[t.row_of_vertex == 0] = [12.0, 40.0]  # the first detection: far to the side
        tables[kind] = t.with_vertices(xy, t.cov)
    drive = drive.with_(detections=dataclasses.replace(drive.detections, tables=tables))
    cfg = vehicle_config()
    warnings = validate_drive(drive, "d", cfg)
    assert len(warnings) == 2 and all("1 of" in w and "outside every field" in w for w in warnings)
    assert validate_drive(drive, "d") == []  # without a config: nothing to check against
    folder = write_plainfiles(drive, tmp_path / "plain")
    write_vehicle_config(cfg, tmp_path / "car.xml")
    out = tmp_path / "d.drive"
    args = ["ingest", str(folder), "-o", str(out), "--config", str(tmp_path / "car.xml")]
    r = CliRunner().invoke(lbl, [*args, "--strict"])
    assert r.exit_code == 1 and r.output.count("\n") == 1 and "(--strict)" in r.output, r.output
    assert not out.exists()
    with caplog.at_level("WARNING", logger="lbl"):
        r = CliRunner().invoke(lbl, args)
    assert r.exit_code == 0 and out.is_dir()
    assert sum("outside every field of view" in m for m in caplog.messages) == 2


def test_a_negative_detection_length_is_refused() -> None:
    import dataclasses

    from lbl.drive import validate_drive
    from lbl.landmarks import Kind, Landmark
    from tests.lbl import tfm_scenarios as sc

    cfg = sc.config(sc.sensor("lidar", [Kind.DL]))
    dash = Landmark(Kind.DL, "dashed", np.array([[20.0, 2.0], [23.0, 2.0]]))
    drive = sc.Scenario([dash]).drive(cfg)
    table = drive.detections.tables[Kind.DL]
    length = table.length.copy()
    length[2] = -3.0
    tables = {**drive.detections.tables, Kind.DL: dataclasses.replace(table, length=length)}
    broken = drive.with_(detections=dataclasses.replace(drive.detections, tables=tables))
    with pytest.raises(InputError, match=r"DL detection length -3\.0 is negative") as e:
        validate_drive(broken, "d")
    assert f"stamp {table.timestamp_ns[2]}" in e.value.one_line()


def test_a_reference_that_does_not_overlap_the_gnss_is_told(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    folder = _copy(tmp_path)
    ref = pd.read_csv(folder / "reference.csv")
    ref["t_ns"] = ref["t_ns"] + 3600 * 10**9  # an hour later
    ref.to_csv(folder / "reference.csv", index=False)
    ingest(folder, config=None)
    msgs = [r.getMessage() for r in caplog.records]
    assert any("do not overlap in time" in m and "cannot be evaluated" in m for m in msgs)
    with pytest.raises(InputError, match="--strict"):
        ingest(folder, config=None, strict=True)
