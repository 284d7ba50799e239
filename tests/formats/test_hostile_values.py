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
