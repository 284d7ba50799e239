"""The plain-file drive folder (spec §5.1): round trips, the real comma2k19 drive, bad rows."""

from __future__ import annotations

import filecmp
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from formats.plainfiles import load_plainfiles, read_plainfiles, write_plainfiles
from lbl.errors import InputError
from lbl.landmarks import Kind
from tests.formats.drive_testing import assert_drives_equal, make_drive, vehicle_config

ROOT = Path(__file__).resolve().parents[2]
COMMA = ROOT / "fixtures" / "comma2k19-example-1"


def _folder(tmp_path: Path, seed: int = 3) -> Path:
    return write_plainfiles(make_drive(np.random.default_rng(seed)), tmp_path / "plain")


def test_round_trip_and_determinism(tmp_path: Path) -> None:
    drive = make_drive(np.random.default_rng(3))
    a = write_plainfiles(drive, tmp_path / "a")
    b = write_plainfiles(make_drive(np.random.default_rng(3)), tmp_path / "b")
    names = sorted(p.name for p in a.iterdir())
    assert names == ["detections.csv", "drive.json", "egomotion.csv", "gnss.csv", "reference.csv"]
    for name in names:
        assert filecmp.cmp(a / name, b / name, shallow=False), name
    back = read_plainfiles(a, config=vehicle_config())
    assert_drives_equal(drive, back)
    # empty cycles are written as marker rows
    text = (a / "detections.csv").read_text()
    assert ",lidar,,,GEOMETRYCOLLECTION EMPTY," in text


def test_round_trip_puts_detections_in_canonical_order(tmp_path: Path) -> None:
    drive = make_drive(np.random.default_rng(4))
    det = drive.detections
    # reverse every table: same detections, not in canonical order
    shuffled = {k: t.take(np.arange(len(t))[::-1]) for k, t in det.tables.items()}
    from lbl.drive import Detections

    messy = drive.with_(
        detections=Detections(shuffled, det.cycle_t_ns[::-1].copy(), det.cycle_sensor[::-1].copy())
    )
    back = read_plainfiles(write_plainfiles(messy, tmp_path / "c"))
    assert_drives_equal(messy.with_(detections=messy.detections.canonical()), back)
    # canonical order sorts by (stamp, sensor) and keeps the order within a cycle
    for k, t in back.detections.tables.items():
        assert np.all(np.diff(t.timestamp_ns) >= 0)
        assert sorted(t.xy.ravel().tolist()) == sorted(det.tables[k].xy.ravel().tolist())
    assert np.array_equal(back.detections.cycle_t_ns, det.cycle_t_ns)
    assert np.array_equal(back.detections.cycle_sensor, det.cycle_sensor)


def test_parquet_tables_read_like_csv(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    pq_folder = tmp_path / "pq"
    pq_folder.mkdir()
    (pq_folder / "drive.json").write_text((folder / "drive.json").read_text())
    for name in ("gnss", "egomotion", "reference", "detections"):
        df = pd.read_csv(folder / f"{name}.csv")
        if name == "detections":
            for col in ("sensor", "kind", "subtype", "wkt", "cov"):
                df[col] = df[col].fillna("").astype(str)
        df.to_parquet(pq_folder / f"{name}.parquet")
    assert_drives_equal(read_plainfiles(folder), read_plainfiles(pq_folder))


def test_real_comma2k19_drive() -> None:
    drive, inputs = load_plainfiles(COMMA, config=vehicle_config())
    assert drive.drive_id == "comma2k19-example-1" and drive.weather == "dry"
    assert len(drive.gnss) == 579 and len(drive.egomotion) == 4974
    assert drive.reference is not None and len(drive.reference) == 1200
    assert len(drive.detections) == 0
    span = (drive.reference.t_ns[-1] - drive.reference.t_ns[0]) / 1e9
    assert f"{span:.1f}" == "59.9"
    distance, source = drive.distance_m()
    assert source == "reference" and round(distance) == 1011
    assert round(drive.gnss.length_m()) == 1009
    assert [i.stream for i in inputs] == ["gnss", "egomotion", "reference", "metadata"]
    assert all(i.duplicates == 0 for i in inputs)
    assert np.isnan(drive.gnss.sigma_m).all() and not np.isnan(drive.gnss.heading_deg).any()
    # course over ground from the fixes agrees with the receiver's bearing while driving
    cog = drive.gnss.course_over_ground()
    diff = (cog - drive.gnss.heading_deg + 180.0) % 360.0 - 180.0
    assert np.nanmedian(np.abs(diff)) < 2.0


def _edit(path: Path, fn: Callable[[list[str]], list[str]]) -> None:
    lines = path.read_text().splitlines()
    path.write_text("\n".join(fn(lines)) + "\n")


def _set_cell(path: Path, line: int, column: str, value: str) -> None:
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    df.loc[line - 2, column] = value
    df.to_csv(path, index=False)


def _first_row_of(path: Path, **where: str) -> int:
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    mask = np.ones(len(df), dtype=bool)
    for k, v in where.items():
        mask &= (df[k] == v).to_numpy()
    return int(np.flatnonzero(mask)[0]) + 2


def test_duplicates_are_dropped_and_counted(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    _edit(folder / "gnss.csv", lambda ls: [*ls[:6], ls[5], ls[5], *ls[6:]])
    _edit(folder / "egomotion.csv", lambda ls: [*ls[:3], ls[2], *ls[3:]])
    drive, inputs = load_plainfiles(folder)
    by = {i.stream: i for i in inputs}
    assert by["gnss"].records == 42 and by["gnss"].duplicates == 2 and len(drive.gnss) == 40
    assert by["egomotion"].duplicates == 1 and len(drive.egomotion) == 200


BadEdit = Callable[[Path], tuple[str, str]]


def _missing_column(folder: Path) -> tuple[str, str]:
    df = pd.read_csv(folder / "egomotion.csv", dtype=str, keep_default_na=False)
    df.drop(columns=["yaw_rad"]).to_csv(folder / "egomotion.csv", index=False)
    return f"{folder / 'egomotion.csv'}: missing column 'yaw_rad'", ""


def _non_monotonic(folder: Path) -> tuple[str, str]:
    _edit(folder / "gnss.csv", lambda ls: [ls[0], *ls[1:5], ls[6], ls[5], *ls[7:]])
    return f"{folder / 'gnss.csv'}:7: stamp", "earlier than the previous one"


def _nan(folder: Path) -> tuple[str, str]:
    _set_cell(folder / "egomotion.csv", 9, "x", "nan")
    return f"{folder / 'egomotion.csv'}:9: pose", "not a finite number"


def _inf(folder: Path) -> tuple[str, str]:
    _set_cell(folder / "gnss.csv", 4, "speed_mps", "inf")
    return f"{folder / 'gnss.csv'}:4: speed_mps", "not a finite number"


def _lat_out_of_range(folder: Path) -> tuple[str, str]:
    _set_cell(folder / "reference.csv", 12, "lat", "91.5")
    return f"{folder / 'reference.csv'}:12: latitude 91.5", "outside ±90°"


def _not_a_number(folder: Path) -> tuple[str, str]:
    _set_cell(folder / "gnss.csv", 3, "lon", "east")
    return f"{folder / 'gnss.csv'}:3: lon 'east' is not a number", ""


def _empty_required(folder: Path) -> tuple[str, str]:
    _set_cell(folder / "gnss.csv", 5, "lat", "")
    return f"{folder / 'gnss.csv'}:5: missing value in column 'lat'", ""


def _bad_stamp(folder: Path) -> tuple[str, str]:
    _set_cell(folder / "egomotion.csv", 3, "t_ns", "1.5e18")
    return f"{folder / 'egomotion.csv'}:3: t_ns '1.5e18' is not an integer", ""


def _unknown_sensor(folder: Path) -> tuple[str, str]:
    line = _first_row_of(folder / "detections.csv", sensor="front_camera", kind="PL")
    _set_cell(folder / "detections.csv", line, "sensor", "radar")
    return f"{folder / 'detections.csv'}:{line}: unknown sensor frame 'radar'", "known sensors"


def _not_observable(folder: Path) -> tuple[str, str]:
    line = _first_row_of(folder / "detections.csv", sensor="front_camera", kind="PL")
    _set_cell(folder / "detections.csv", line, "sensor", "lidar")
    return f"{folder / 'detections.csv'}:{line}: sensor 'lidar' cannot observe PL", ""


def _bad_wkt(folder: Path) -> tuple[str, str]:
    line = _first_row_of(folder / "detections.csv", kind="DL")
    _set_cell(folder / "detections.csv", line, "wkt", "LINESTRING (1 2,")
    return f"{folder / 'detections.csv'}:{line}: invalid WKT", ""


def _dl_with_three_points(folder: Path) -> tuple[str, str]:
    line = _first_row_of(folder / "detections.csv", kind="DL")
    _set_cell(folder / "detections.csv", line, "wkt", "LINESTRING (0 0, 1 1, 2 2)")
    _set_cell(folder / "detections.csv", line, "cov", "")
    return f"{folder / 'detections.csv'}:{line}: a DL landmark cannot have 3 points", ""


def _point_as_line(folder: Path) -> tuple[str, str]:
    line = _first_row_of(folder / "detections.csv", kind="PO")
    _set_cell(folder / "detections.csv", line, "wkt", "LINESTRING (0 0, 1 1)")
    return f"{folder / 'detections.csv'}:{line}: a PO landmark needs a POINT", ""


def _cov_count(folder: Path) -> tuple[str, str]:
    line = _first_row_of(folder / "detections.csv", kind="PO")
    _set_cell(folder / "detections.csv", line, "cov", "0.1 0 0")
    return f"{folder / 'detections.csv'}:{line}: cov has 3 values for 1 points", ""


def _unknown_kind(folder: Path) -> tuple[str, str]:
    line = _first_row_of(folder / "detections.csv", kind="PO")
    _set_cell(folder / "detections.csv", line, "kind", "XX")
    return f"{folder / 'detections.csv'}:{line}: unknown landmark kind 'XX'", ""


def _detections_go_back(folder: Path) -> tuple[str, str]:
    df = pd.read_csv(folder / "detections.csv", dtype=str, keep_default_na=False)
    rows = np.flatnonzero((df["sensor"] == "lidar").to_numpy())
    last = rows[-1]
    df.loc[last, "t_ns"] = df.loc[rows[0], "t_ns"]
    df.to_csv(folder / "detections.csv", index=False)
    return f"{folder / 'detections.csv'}:{last + 2}: stamp", "of sensor 'lidar' is earlier"


def _both_forms(folder: Path) -> tuple[str, str]:
    pd.read_csv(folder / "gnss.csv").to_parquet(folder / "gnss.parquet")
    return f"{folder}: both gnss.csv and gnss.parquet exist", ""


def _no_egomotion(folder: Path) -> tuple[str, str]:
    (folder / "egomotion.csv").unlink()
    return f"{folder}: no egomotion.csv or egomotion.parquet", "required"


def _empty_gnss(folder: Path) -> tuple[str, str]:
    _edit(folder / "gnss.csv", lambda ls: ls[:1])
    return f"{folder / 'gnss.csv'}: no rows", "required"


def _bad_weather(folder: Path) -> tuple[str, str]:
    (folder / "drive.json").write_text('{"weather": "snow"}')
    return f"{folder / 'drive.json'}: unknown weather 'snow'", ""


@pytest.mark.parametrize(
    "bad",
    [
        _missing_column,
        _non_monotonic,
        _nan,
        _inf,
        _lat_out_of_range,
        _not_a_number,
        _empty_required,
        _bad_stamp,
        _unknown_sensor,
        _not_observable,
        _bad_wkt,
        _dl_with_three_points,
        _point_as_line,
        _cov_count,
        _unknown_kind,
        _detections_go_back,
        _both_forms,
        _no_egomotion,
        _empty_gnss,
        _bad_weather,
    ],
)
def test_bad_input_is_one_line_naming_file_and_line(tmp_path: Path, bad: BadEdit) -> None:
    folder = _folder(tmp_path)
    start, part = bad(folder)
    with pytest.raises(InputError) as exc:
        load_plainfiles(folder, config=vehicle_config())
    text = exc.value.one_line()
    assert "\n" not in text
    assert text.startswith(start), text
    assert part in text


def test_config_checks_are_optional(tmp_path: Path) -> None:
    folder = _folder(tmp_path)
    _unknown_sensor(folder)
    drive = read_plainfiles(folder)  # without a config any sensor name is fine
    assert "radar" in drive.detections.tables[Kind.PL].sensor.tolist()


def test_minimal_contract_folder(tmp_path: Path) -> None:
    """Only the required columns, a marker row, cov given for one landmark."""
    f = tmp_path / "m"
    f.mkdir()
    (f / "gnss.csv").write_text("t_ns,lat,lon\n10,49.0,8.4\n20,49.00001,8.4\n")
    (f / "egomotion.csv").write_text("t_ns,x,y,yaw_rad\n5,0,0,0\n15,1,0,0.01\n")
    (f / "detections.csv").write_text(
        "t_ns,sensor,kind,subtype,wkt,cov\n"
        "12,lidar,PO,pole,POINT (5 1),0.01 0 0 0.02\n"
        '12,lidar,DL,dashed,"LINESTRING (6 0, 9 0.1)",\n'
        "16,lidar,,,,\n"
        '17,front_camera,PL,solid,"LINESTRING Z (5 2 0, 8 2 0, 12 2.1 0)",\n'
    )
    drive = read_plainfiles(f, config=vehicle_config())
    assert drive.drive_id == "m" and drive.reference is None
    det = drive.detections
    assert det.counts_by_kind() == {"PO": 1, "DL": 1, "PL": 1}
    assert det.cycle_t_ns.tolist() == [12, 16, 17]
    assert det.cycle_sensor.tolist() == ["lidar", "lidar", "front_camera"]
    assert det.tables[Kind.PO].cov[0].tolist() == [[0.01, 0.0], [0.0, 0.02]]
    assert np.isnan(det.tables[Kind.DL].cov).all()
    assert det.tables[Kind.PL].xy.tolist() == [[5.0, 2.0], [8.0, 2.0], [12.0, 2.1]]
    assert np.isnan(drive.gnss.heading_deg).all() and np.isnan(drive.egomotion.speed_mps).all()
