"""``lbl map`` end to end on a hand-made drive."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest
from click.testing import CliRunner

from cli.main import lbl
from formats.drive import write_drive
from formats.maps import read_map
from formats.vehicle_config import write_vehicle_config
from lbl.landmarks import Kind, Landmark
from tests.lbl import tfm_scenarios as sc


@pytest.fixture(scope="module")
def drive_and_config(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    d = tmp_path_factory.mktemp("map")
    cfg = sc.config(sc.sensor("lidar", [Kind.PO, Kind.DL, Kind.PL]))
    lms = [
        Landmark(Kind.PO, "pole", np.array([[50.0, 2.0]], dtype=float)),
        Landmark(Kind.DL, "dashed", np.array([[60.0, -1.5], [63.0, -1.5]], dtype=float)),
        Landmark(Kind.PL, "solid", np.array([[30.0, 3.0], [90.0, 3.0]], dtype=float)),
    ]
    drive = sc.Scenario(lms, noise_m=0.02).drive(cfg)
    write_drive(drive, d / "s.drive", config=cfg)
    write_vehicle_config(cfg, d / "vehicle.xml")
    return d / "s.drive", d / "vehicle.xml"


def test_map_writes_map_tracks_and_report(
    drive_and_config: tuple[Path, Path], tmp_path: Path
) -> None:
    drive, cfg = drive_and_config
    out, tracks, report = tmp_path / "m.geojson", tmp_path / "t.parquet", tmp_path / "r.pdf"
    args = ["map", str(drive), "-o", str(out), "--config", str(cfg), "--tracks", str(tracks)]
    r = CliRunner().invoke(lbl, [*args, "--report", str(report), "--json", "--seed", "7"])
    assert r.exit_code == 0, r.output
    summary = json.loads(r.output)
    assert summary["landmarks"] == {"PO": 1, "DL": 1, "PL": 1}
    assert summary["seed"] == 7
    mml = summary["mml"]
    assert set(mml) == {"placed", "revisits fused", "pass check", "PL fragments merged",
                        "PL pass check", "short PL dropped"}  # fmt: skip
    assert mml["pass check"] == {"PO": 1, "DL": 1} and mml["short PL dropped"] == {"PL": 1}
    m = read_map(out)
    assert m.counts() == {"PO": 1, "DL": 1, "PL": 1}
    assert m.metadata.seed == 7
    t = pq.read_table(tracks)
    assert t.num_rows > 10 and set(t.column("kind").to_pylist()) == {"PO", "DL", "PL"}
    assert report.read_bytes()[:4] == b"%PDF"


def test_map_errors_are_one_line(drive_and_config: tuple[Path, Path], tmp_path: Path) -> None:
    drive, _ = drive_and_config
    # the bundled vehicle does not know the sensor "lidar"? it does: use a bad extension instead
    r = CliRunner().invoke(lbl, ["map", str(drive), "-o", str(tmp_path / "m.xyz")])
    assert r.exit_code == 2 and r.output.count("\n") == 1 and "lbl: error" in r.output
    assert not (tmp_path / "m.xyz").exists()
    r = CliRunner().invoke(lbl, ["map", str(tmp_path), "-o", str(tmp_path / "m.gml")])
    assert r.exit_code == 1 and "lbl: error" in r.output
    assert not (tmp_path / "m.gml").exists()


def test_mml_line_chains_the_steps_of_each_kind() -> None:
    from cli.map_cmd import mml_line

    mml = {"placed": {"PO": 9, "DL": 5, "PL": 4}, "revisits fused": {"PO": 4, "DL": 5},
           "pass check": {"PO": 3, "DL": 5}, "PL fragments merged": {"PL": 2}}  # fmt: skip
    assert mml_line(mml) == (
        "PO 9 → 4 (revisits fused) → 3 (pass check); DL 5 → 5 (revisits fused) → 5 (pass check); "
        "PL 4 → 2 (PL fragments merged)"
    )
