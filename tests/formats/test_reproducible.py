"""Equal inputs give byte-identical files of every kind (issue [hostile] 8.): the creation
stamp comes from the data (a map's own, the drive's last stamp) or SOURCE_DATE_EPOCH."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np
import pytest

from formats.drive import write_drive
from formats.maps import write_map
from lbl.errors import FormatError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, MapMetadata
from tests.lbl import tfm_scenarios as sc


def _map(created: str) -> LandmarkMap:
    lms = {
        Kind.PO: [Landmark(Kind.PO, "pole", np.array([[1.0, 2.0]]))],
        Kind.DL: [Landmark(Kind.DL, "dashed", np.array([[0.0, 0.0], [3.0, 0.0]]))],
        Kind.PL: [Landmark(Kind.PL, "solid", np.array([[0.0, 3.0], [5.0, 3.0], [9.0, 3.5]]))],
    }
    tables = {k: LandmarkTable.from_landmarks(k, v) for k, v in lms.items()}
    return LandmarkMap(tables, MapMetadata(8.4, 49.0, source="test", created_utc=created))


def _files(folder: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()
    }


@pytest.mark.parametrize("ext", ["gml", "gpkg", "nds", "csv", "geojson"])
def test_a_map_written_twice_is_byte_identical(tmp_path: Path, ext: str) -> None:
    lmap = _map("2020-09-13T12:26:40Z")
    for run in ("a", "b"):
        (tmp_path / run).mkdir()
        write_map(lmap, tmp_path / run / f"m.{ext}")
        time.sleep(1.1 if run == "a" else 0.0)  # a clock stamp would differ now
    assert _files(tmp_path / "a") == _files(tmp_path / "b")


def test_source_date_epoch_sets_the_stamp(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "1600000000")
    write_map(_map(""), tmp_path / "m.gml")
    assert b"2020-09-13T12:26:40Z" in (tmp_path / "m.gml").read_bytes()
    monkeypatch.setenv("SOURCE_DATE_EPOCH", "yesterday")
    with pytest.raises(FormatError, match="SOURCE_DATE_EPOCH"):
        write_map(_map(""), tmp_path / "n.gml")


def test_a_drive_written_twice_is_byte_identical(tmp_path: Path) -> None:
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    drive = sc.Scenario([Landmark(Kind.PO, "pole", np.array([[20.0, 2.0]]))]).drive(cfg)
    write_drive(drive, tmp_path / "a.drive", config=cfg)
    time.sleep(1.1)
    write_drive(drive, tmp_path / "b.drive", config=cfg)
    assert _files(tmp_path / "a.drive") == _files(tmp_path / "b.drive")
