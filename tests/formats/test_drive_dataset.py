"""The canonical drive dataset NAME.drive/: exact round trips, manifest, damage detection."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formats.drive import SCHEMA_VERSION, drive_summary, read_drive, read_manifest, write_drive
from formats.io import sha256_file
from lbl.drive import Detections, Drive
from lbl.errors import FormatError
from lbl.landmarks import Kind
from tests.formats.drive_testing import assert_drives_equal, make_drive, vehicle_config


def _drive(seed: int = 1) -> Drive:
    return make_drive(np.random.default_rng(seed))


def test_round_trip_is_exact(tmp_path: Path) -> None:
    drive = _drive()
    path = write_drive(drive, tmp_path / "a.drive")
    assert sorted(p.name for p in path.iterdir()) == [
        "cycles.parquet",
        "detections.parquet",
        "egomotion.parquet",
        "gnss.parquet",
        "manifest.json",
        "reference.parquet",
    ]
    back = read_drive(path)
    assert_drives_equal(drive, back)
    # the empty cycles survive: cycles without any detection of their sensor
    det = back.detections
    assert det.cycle_t_ns.shape == (60,)
    assert len(det) < 60 * 6 and len(det) > 0


@settings(max_examples=8, deadline=None)
@given(st.integers(0, 2**32 - 1), st.booleans())
def test_round_trip_property(
    tmp_path_factory: pytest.TempPathFactory, seed: int, ref: bool
) -> None:
    drive = _drive(seed)
    if not ref:
        drive = drive.with_(reference=None)
    path = write_drive(drive, tmp_path_factory.mktemp("rt") / "x.drive")
    back = read_drive(path)
    assert_drives_equal(drive, back)
    assert (back.reference is None) == (not ref)


def test_extra_columns_and_empty_detections(tmp_path: Path) -> None:
    drive = _drive()
    po = drive.detections.tables[Kind.PO]
    truth = np.arange(len(po), dtype=np.int64) * 7
    from dataclasses import replace

    tables = dict(drive.detections.tables)
    tables[Kind.PO] = replace(po, extra={"truth_id": truth})
    det = Detections(tables, drive.detections.cycle_t_ns, drive.detections.cycle_sensor)
    with_extra = drive.with_(detections=det)
    back = read_drive(write_drive(with_extra, tmp_path / "e.drive"))
    assert_drives_equal(with_extra, back)
    assert back.detections.tables[Kind.PO].extra["truth_id"].dtype == np.int64
    assert not back.detections.tables[Kind.DL].extra

    empty = drive.with_(detections=Detections.empty())
    assert_drives_equal(empty, read_drive(write_drive(empty, tmp_path / "n.drive")))


def test_manifest(tmp_path: Path) -> None:
    drive = _drive()
    src = tmp_path / "src"
    src.mkdir()
    (src / "gnss.csv").write_text("t_ns,lat,lon\n")
    path = write_drive(drive, tmp_path / "m.drive", sources=[src], config=vehicle_config())
    m = read_manifest(path)
    assert m["schema_version"] == SCHEMA_VERSION and m["format"] == "lbl.drive"
    assert m["drive_id"] == "test-drive" and m["weather"] == "wet"
    assert m["vehicle_config"] == {"file": "car.xml", "name": "test-car", "sha256": "ab" * 32}
    assert m["sources"] == [
        {"path": str(src / "gnss.csv"), "sha256": sha256_file(src / "gnss.csv"), "bytes": 13}
    ]
    assert m["extra"] == {"seed": 42, "simulator": {"version": "1"}}
    counts = m["counts"]
    det = drive.detections
    assert counts["gnss"] == 40 and counts["egomotion"] == 200 and counts["reference"] == 80
    assert counts["detections"] == len(det) and counts["cycles"] == 60
    assert counts["by_kind"] == det.counts_by_kind()
    assert counts["by_sensor"]["lidar"]["cycles"] == 30
    assert counts["by_sensor"]["lidar"]["PO"] == det.counts_by_sensor()["lidar"]["PO"]
    assert m["time_span_ns"] == list(drive.time_span_ns())
    assert m["distance_from"] == "reference"
    assert m["distance_m"] == pytest.approx(drive.reference.length_m())  # type: ignore[union-attr]
    for name, entry in m["files"].items():
        assert entry["sha256"] == sha256_file(path / name)
    assert drive_summary(drive)["counts"] == counts


def _one_line(exc: pytest.ExceptionInfo[FormatError]) -> str:
    text = exc.value.one_line()
    assert "\n" not in text
    return text


@pytest.mark.parametrize(
    ("damage", "expect"),
    [
        (lambda p: (p / "manifest.json").unlink(), "manifest.json is missing"),
        (lambda p: (p / "manifest.json").write_text("{not json"), "damaged manifest"),
        (lambda p: (p / "egomotion.parquet").unlink(), "egomotion.parquet: file is missing"),
        (
            lambda p: (p / "gnss.parquet").write_bytes((p / "gnss.parquet").read_bytes()[:-20]),
            "gnss.parquet: damaged file: sha256",
        ),
        (
            lambda p: (p / "cycles.parquet").write_bytes(b"PAR1garbagePAR1"),
            "cycles.parquet: damaged file",
        ),
    ],
)
def test_damaged_dataset_is_one_line(tmp_path: Path, damage: object, expect: str) -> None:
    path = write_drive(_drive(), tmp_path / "d.drive")
    damage(path)  # type: ignore[operator]
    with pytest.raises(FormatError) as exc:
        read_drive(path)
    assert expect in _one_line(exc)


def test_damaged_but_consistent_parquet(tmp_path: Path) -> None:
    """A file that matches its hash but breaks the schema (e.g. edited by another tool)."""
    path = write_drive(_drive(), tmp_path / "d.drive")
    import pyarrow as pa
    import pyarrow.parquet as pq

    pq.write_table(pa.table({"t_ns": [1, 2]}), path / "gnss.parquet")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["files"]["gnss.parquet"]["sha256"] = sha256_file(path / "gnss.parquet")
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(FormatError) as exc:
        read_drive(path)
    assert "gnss.parquet: damaged file: missing columns" in _one_line(exc)


def test_newer_schema_version_is_refused(tmp_path: Path) -> None:
    path = write_drive(_drive(), tmp_path / "v.drive")
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["schema_version"] = SCHEMA_VERSION + 1
    (path / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(FormatError) as exc:
        read_drive(path)
    assert "newer than this lbl reads" in _one_line(exc)


def test_not_a_dataset(tmp_path: Path) -> None:
    with pytest.raises(FormatError, match="no such drive dataset"):
        read_drive(tmp_path / "nope.drive")
    (tmp_path / "f.drive").write_text("x")
    with pytest.raises(FormatError, match="is a folder"):
        read_drive(tmp_path / "f.drive")


def test_write_is_atomic_and_checks_suffix(tmp_path: Path) -> None:
    drive = _drive()
    with pytest.raises(FormatError, match=r"must end in \.drive"):
        write_drive(drive, tmp_path / "x")
    target = write_drive(drive, tmp_path / "keep.drive")
    before = (target / "manifest.json").read_text()
    bad = drive.with_(extra={"obj": object()})
    with pytest.raises(FormatError, match="not JSON-serialisable"):
        write_drive(bad, target)
    assert (target / "manifest.json").read_text() == before  # the old dataset is intact
    assert sorted(p.name for p in tmp_path.iterdir()) == ["keep.drive"]  # no temporaries left


def test_ingest_of_a_dataset_rechecks_the_sensors(tmp_path: Path) -> None:
    from dataclasses import replace

    from formats.ingest import ingest
    from lbl.errors import InputError

    drive = _drive()
    path = write_drive(drive, tmp_path / "i.drive")
    back, report = ingest(path, config=vehicle_config())
    assert_drives_equal(drive, back)
    assert report.kind == "drive" and report.sources[0].endswith("cycles.parquet")
    config = vehicle_config()
    lidar_only = replace(config, sensors=config.sensors[:1])
    with pytest.raises(InputError) as exc:
        ingest(path, config=lidar_only)
    text = exc.value.one_line()
    assert "cycles.parquet: row 2, stamp" in text and "unknown sensor frame 'front_camera'" in text


def test_the_placement_track_is_the_one_the_frame_is_centred_on(tmp_path: Path) -> None:
    """read_placement_track gives frame_for's track, reading only that file."""
    from dataclasses import replace

    from formats.drive import read_placement_track
    from lbl.frames import LocalFrame
    from lbl.mapping import frame_for

    with_ref = write_drive(_drive(), tmp_path / "r.drive")
    without = write_drive(replace(_drive(), reference=None), tmp_path / "g.drive")
    for path in (with_ref, without):
        frame = LocalFrame.around(read_placement_track(path).lonlat_wgs84)
        expected = frame_for(read_drive(path))
        assert (frame.lon0_deg, frame.lat0_deg) == (expected.lon0_deg, expected.lat0_deg)
    before = read_placement_track(with_ref).lonlat_wgs84
    (with_ref / "detections.parquet").unlink()  # not read: the frame needs the track only
    assert np.array_equal(read_placement_track(with_ref).lonlat_wgs84, before)
    (with_ref / "reference.parquet").write_bytes(b"PAR1garbagePAR1")
    with pytest.raises(FormatError) as exc:
        read_placement_track(with_ref)
    assert "reference.parquet: damaged file" in _one_line(exc)
