"""``lbl ingest``: the real comma2k19 drive, bags, and one-line errors for bad input."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from click.testing import CliRunner, Result

from cli.main import lbl
from formats.drive import read_drive, read_manifest
from formats.io import sha256_file
from formats.plainfiles import write_plainfiles
from formats.rosbag import write_ros1_bag, write_ros2_bag
from tests.formats.drive_testing import make_drive

ROOT = Path(__file__).resolve().parents[2]
COMMA = ROOT / "fixtures" / "comma2k19-example-1"


def _run(*args: str | Path) -> Result:
    return CliRunner().invoke(lbl, [str(a) for a in args])


def test_ingest_real_comma2k19_drive(tmp_path: Path) -> None:
    out = tmp_path / "comma.drive"
    r = _run("ingest", COMMA, "-o", out)
    assert r.exit_code == 0, r.output
    lines = r.stdout.splitlines()
    assert lines[0].startswith("drive comma2k19-example-1 (plain, dry): 60.0 s, 1,011 m")
    assert any(line.split()[:2] == ["gnss", "579"] for line in lines)
    assert lines[-1] == f"wrote {out}"
    drive = read_drive(out)
    assert len(drive.gnss) == 579 and len(drive.egomotion) == 4974
    assert drive.reference is not None and len(drive.reference) == 1200
    manifest = read_manifest(out)
    assert manifest["counts"]["gnss"] == 579
    assert round(manifest["distance_m"]) == 1011
    assert {s["path"]: s["sha256"] for s in manifest["sources"]} == {
        str(COMMA / n): sha256_file(COMMA / n)
        for n in ("drive.json", "egomotion.csv", "gnss.csv", "reference.csv")
    }
    assert manifest["vehicle_config"]["name"] == "test-vehicle"


def test_ingest_json(tmp_path: Path) -> None:
    out = tmp_path / "c.drive"
    r = _run("ingest", COMMA, "-o", out, "--json", "--drive-id", "sf-1", "--weather", "wet")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["output"] == str(out) and data["kind"] == "plain"
    assert data["drive_id"] == "sf-1" and data["weather"] == "wet"
    streams = {s["stream"]: s for s in data["streams"]}
    assert streams["gnss"]["messages"] == 579 and streams["gnss"]["gaps"] == []
    assert f"{streams['reference']['span_s']:.1f}" == "59.9"
    assert round(data["distance_m"]) == 1011 and data["distance_from"] == "reference"
    assert read_drive(out).drive_id == "sf-1"


@pytest.mark.parametrize("kind", ["ros1", "sqlite3", "mcap"])
def test_ingest_bag(tmp_path: Path, kind: str) -> None:
    drive = make_drive(np.random.default_rng(11))
    if kind == "ros1":
        bag = write_ros1_bag(drive, tmp_path / "d.bag")
    else:
        bag = write_ros2_bag(drive, tmp_path / "d", kind)  # type: ignore[arg-type]
    out = tmp_path / "d.drive"
    r = _run("ingest", bag, "-o", out, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert {s["sensor"]: s["cycles"] for s in data["sensors"]} == {"front_camera": 30, "lidar": 30}
    back = read_drive(out)
    assert back.detections.counts_by_kind() == drive.detections.counts_by_kind()
    assert len(back.egomotion) == 200


def test_topic_option(tmp_path: Path) -> None:
    drive = make_drive(np.random.default_rng(12))
    bag = write_ros2_bag(drive, tmp_path / "t", topics={"gnss": "/ublox/fix", "landmarks": "/l/*"})
    r = _run(
        "ingest",
        bag,
        "-o",
        tmp_path / "t.drive",
        "--topic",
        "gnss=/ublox/fix",
        "--topic",
        "landmarks=/l/*",
    )
    assert r.exit_code == 0, r.output
    assert read_drive(tmp_path / "t.drive").detections.cycle_t_ns.shape == (60,)


def test_duplicates_are_reported(tmp_path: Path) -> None:
    folder = write_plainfiles(make_drive(np.random.default_rng(13)), tmp_path / "p")
    lines = (folder / "gnss.csv").read_text().splitlines()
    (folder / "gnss.csv").write_text("\n".join([*lines[:4], lines[3], *lines[4:]]) + "\n")
    r = _run("ingest", folder, "-o", tmp_path / "p.drive")
    assert r.exit_code == 0, r.output
    assert "1 duplicates dropped" in r.output
    assert len(read_drive(tmp_path / "p.drive").gnss) == 40


def _plain(tmp_path: Path) -> Path:
    return write_plainfiles(make_drive(np.random.default_rng(14)), tmp_path / "in")


def _cell(path: Path, row: int, col: str, value: str) -> None:
    df = pd.read_csv(path, dtype=str, keep_default_na=False)
    df.loc[row, col] = value
    df.to_csv(path, index=False)


def _bag_without_gnss(tmp_path: Path) -> tuple[Path, str]:
    bag = write_ros2_bag(
        make_drive(np.random.default_rng(15)), tmp_path / "b", topics={"gnss": "/other/fix"}
    )
    return bag, "no topic /gnss/fix for the required gnss stream"


def _missing_column(tmp_path: Path) -> tuple[Path, str]:
    folder = _plain(tmp_path)
    df = pd.read_csv(folder / "gnss.csv")
    df.drop(columns=["lon"]).to_csv(folder / "gnss.csv", index=False)
    return folder, "gnss.csv: missing column 'lon'"


def _non_monotonic(tmp_path: Path) -> tuple[Path, str]:
    folder = _plain(tmp_path)
    _cell(folder / "egomotion.csv", 10, "t_ns", "1")
    return folder, "egomotion.csv:12: stamp 1 is earlier than the previous one"


def _nan(tmp_path: Path) -> tuple[Path, str]:
    folder = _plain(tmp_path)
    _cell(folder / "gnss.csv", 0, "lat", "NaN")
    return folder, "gnss.csv:2: lon/lat is ["


def _lat_range(tmp_path: Path) -> tuple[Path, str]:
    folder = _plain(tmp_path)
    _cell(folder / "gnss.csv", 3, "lat", "-90.5")
    return folder, "gnss.csv:5: latitude -90.5 is outside ±90°"


def _unknown_sensor(tmp_path: Path) -> tuple[Path, str]:
    folder = _plain(tmp_path)
    _cell(folder / "detections.csv", 0, "sensor", "sonar")
    return folder, "detections.csv:2: unknown sensor frame 'sonar'"


def _not_observable(tmp_path: Path) -> tuple[Path, str]:
    folder = _plain(tmp_path)
    df = pd.read_csv(folder / "detections.csv", dtype=str, keep_default_na=False)
    row = int(np.flatnonzero((df["kind"] == "PO").to_numpy())[0])
    _cell(folder / "detections.csv", row, "sensor", "front_camera")
    return folder, f"detections.csv:{row + 2}: sensor 'front_camera' cannot observe PO"


@pytest.mark.parametrize(
    "bad",
    [
        _bag_without_gnss,
        _missing_column,
        _non_monotonic,
        _nan,
        _lat_range,
        _unknown_sensor,
        _not_observable,
    ],
)
def test_bad_input_one_line_exit_1(tmp_path: Path, bad: Callable[[Path], tuple[Path, str]]) -> None:
    source, expect = bad(tmp_path)
    out = tmp_path / "out.drive"
    r = _run("ingest", source, "-o", out)
    assert r.exit_code == 1
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("lbl: error: "), r.output
    assert expect in lines[0], lines[0]
    assert "Traceback" not in r.output
    assert not out.exists()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".out.drive")] == []


@pytest.mark.parametrize(
    ("args", "expect", "status"),
    [
        (["--topic", "gnss"], "--topic 'gnss' is not STREAM=TOPIC", 2),
        (["--topic", "gps=/x"], "unknown stream 'gps'", 2),
        (["--topic", "gnss=/x"], "topic mappings apply to bags only", 2),
        (["--reference-origin", "8.4"], "is not LON,LAT", 2),
    ],
)
def test_bad_options(tmp_path: Path, args: list[str], expect: str, status: int) -> None:
    r = _run("ingest", COMMA, "-o", tmp_path / "x.drive", *args)
    assert r.exit_code == status and expect in r.output, r.output


def test_bad_output_and_source(tmp_path: Path) -> None:
    r = _run("ingest", COMMA, "-o", tmp_path / "x.parquet")
    assert r.exit_code == 2 and "must be a NAME.drive folder" in r.output
    r = _run("ingest", tmp_path / "nothing", "-o", tmp_path / "x.drive")
    assert r.exit_code == 1 and "no such file or folder" in r.output
    (tmp_path / "empty").mkdir()
    r = _run("ingest", tmp_path / "empty", "-o", tmp_path / "x.drive")
    assert r.exit_code == 1 and "not a drive log" in r.output


def test_failed_ingest_keeps_the_old_dataset(tmp_path: Path) -> None:
    out = tmp_path / "keep.drive"
    assert _run("ingest", COMMA, "-o", out).exit_code == 0
    before = (out / "manifest.json").read_bytes()
    source, _ = _nan(tmp_path)
    assert _run("ingest", source, "-o", out).exit_code == 1
    assert (out / "manifest.json").read_bytes() == before


@pytest.mark.skipif(
    shutil.which("lbl") is None and sys.prefix == sys.base_prefix, reason="not installed"
)
def test_installed_lbl_ingest(tmp_path: Path) -> None:
    exe = shutil.which("lbl") or str(Path(sys.prefix) / "bin" / "lbl")
    out = tmp_path / "c.drive"
    run = subprocess.run(
        [exe, "ingest", str(COMMA), "-o", str(out)], capture_output=True, text=True, check=False
    )
    assert run.returncode == 0, run.stderr
    assert "1,011 m" in run.stdout and run.stderr == ""  # no progress bar when piped
    assert read_manifest(out)["counts"]["egomotion"] == 4974


def test_info_of_a_drive(tmp_path: Path) -> None:
    out = tmp_path / "c.drive"
    assert _run("ingest", COMMA, "-o", out).exit_code == 0
    r = _run("info", out, "--json")
    assert r.exit_code == 0, r.output
    data = json.loads(r.stdout)
    assert data["type"] == "drive" and data["drive_id"] == "comma2k19-example-1"
    assert data["streams"] == {"gnss": 579, "egomotion": 4974, "reference": 1200, "detections": 0}
    assert round(data["distance_m"]) == 1011 and data["duration_s"] == pytest.approx(
        60.03, abs=0.01
    )
    size = sum(p.stat().st_size for p in out.iterdir())
    assert data["size_bytes"] == size
    assert data["bytes_per_km"] == pytest.approx(size / (data["distance_m"] / 1000))
    r = _run("info", out)
    assert r.exit_code == 0 and "distance_m: 1011.2" in r.output
    (out / "gnss.parquet").write_bytes(b"broken")
    r = _run("info", out)
    assert r.exit_code == 1 and "gnss.parquet: damaged file" in r.output
    assert len(r.output.strip().splitlines()) == 1
