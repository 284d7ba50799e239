"""``lbl simulate``: worlds, drives, parameters, bags, determinism, error messages."""

from __future__ import annotations

import json
import math
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import lbl
from formats.maps import read_map
from formats.plainfiles import read_plainfiles
from formats.posetrack import read_posetrack

ROOT = Path(__file__).resolve().parents[2]
KARLSRUHE = ROOT / "fixtures" / "karlsruhe-lanelet2" / "mapping_example.osm"


def run(*args: str) -> str:
    r = CliRunner().invoke(lbl, ["simulate", *args], catch_exceptions=False)
    assert r.exit_code == 0, r.output
    return r.output


def fails(*args: str, status: int = 1) -> str:
    r = CliRunner().invoke(lbl, ["simulate", *args])
    assert r.exit_code == status, r.output
    lines = [ln for ln in r.output.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("lbl: error:"), r.output
    return lines[0]


@pytest.fixture(scope="module")
def world(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("world") / "w.gpkg"
    out = run("world", "-o", str(path), "--length-km", "0.6", "--seed", "3")
    assert "landmarks" in out and "/km" in out
    return path


def test_world_writes_a_map_and_its_route(world: Path) -> None:
    lmap = read_map(world)
    assert len(lmap) > 50 and lmap.metadata.seed == 3
    track = read_posetrack(world.with_name("w.route.csv"))
    assert len(track) > 500 and np.all(np.diff(track.t_ns) > 0)


def test_equal_seeds_give_byte_identical_drives(world: Path, tmp_path: Path) -> None:
    # three sensors cover every kind (PO, DL, PL) and keep the test quick
    params = tmp_path / "p.json"
    params.write_text(
        json.dumps({"sensors": {"sensors": ["lidar", "front_camera", "fisheye_left"]}})
    )
    for name, seed in (("a", "1"), ("b", "1"), ("c", "2")):
        (tmp_path / name).mkdir()
        out = str(tmp_path / name / "d")
        run(
            "--map",
            str(world),
            "--seed",
            seed,
            "-o",
            out,
            "--weather",
            "wet",
            "--params",
            str(params),
        )
    a, b, c = (tmp_path / n / "d" for n in "abc")
    files = sorted(p.name for p in a.iterdir())
    assert {"gnss.csv", "egomotion.csv", "reference.csv", "detections.csv", "drive.json"} <= set(
        files
    )
    for f in files:
        assert (a / f).read_bytes() == (b / f).read_bytes(), f
    assert (a / "gnss.csv").read_bytes() != (c / "gnss.csv").read_bytes()
    assert (a / "detections.csv").read_bytes() != (c / "detections.csv").read_bytes()
    meta = json.loads((a / "drive.json").read_text())
    sim = meta["extra"]["simulation"]
    assert meta["weather"] == "wet" and sim["seed"] == 1 and sim["map"]["file"] == "w.gpkg"
    assert sim["params"]["gnss"]["sigma_m"] == 1.5
    drive = read_plainfiles(a)
    assert drive.weather == "wet" and len(drive.detections) > 1000
    assert drive.reference is not None and len(drive.reference) > len(drive.egomotion) > len(
        drive.gnss
    )


def test_params_printed_are_what_params_reads(world: Path, tmp_path: Path) -> None:
    data = json.loads(run("params"))
    data["gnss"]["sigma_m"] = 3.0
    data["sensors"]["sensors"] = ["lidar"]
    (tmp_path / "sim.json").write_text(json.dumps(data))
    run(
        "--map",
        str(world),
        "--params",
        str(tmp_path / "sim.json"),
        "--write-cov",
        "-o",
        str(tmp_path / "d"),
    )
    meta = json.loads((tmp_path / "d" / "drive.json").read_text())
    assert meta["extra"]["simulation"]["params"]["gnss"]["sigma_m"] == 3.0
    drive = read_plainfiles(tmp_path / "d")
    assert set(drive.detections.cycle_sensor.tolist()) == {"lidar"}
    dl = drive.detections.tables[next(k for k in drive.detections.tables if k.value == "DL")]
    assert len(dl) and np.isfinite(dl.cov).all()


def test_bag_is_read_back_by_ingest(world: Path, tmp_path: Path) -> None:
    from formats.rosbag import read_bag

    data = {"sensors": {"sensors": ["lidar", "front_camera"]}}
    (tmp_path / "p.json").write_text(json.dumps(data))
    run(
        "--map",
        str(world),
        "--params",
        str(tmp_path / "p.json"),
        "-o",
        str(tmp_path / "d"),
        "--bag",
        str(tmp_path / "d.mcap"),
    )
    plain = read_plainfiles(tmp_path / "d")
    # a ROS 2 bag folder holding d.mcap (not d.mcap.mcap) and its metadata.yaml
    assert sorted(f.name for f in (tmp_path / "d.mcap").iterdir()) == ["d.mcap", "metadata.yaml"]
    bag = read_bag(tmp_path / "d.mcap")
    assert np.array_equal(bag.gnss.t_ns, plain.gnss.t_ns)
    assert np.array_equal(bag.egomotion.t_ns, plain.egomotion.t_ns)
    assert bag.detections.counts_by_sensor() == plain.detections.counts_by_sensor()
    assert bag.detections.cycles_by_sensor() == plain.detections.cycles_by_sensor()


def test_lanelet2_map_routes(tmp_path: Path) -> None:
    data = {"sensors": {"sensors": ["lidar"]}}
    (tmp_path / "p.json").write_text(json.dumps(data))
    out = run(
        "--map",
        str(KARLSRUHE),
        "--params",
        str(tmp_path / "p.json"),
        "--seed",
        "4",
        "-o",
        str(tmp_path / "ka"),
    )
    assert "auto" in out
    drive = read_plainfiles(tmp_path / "ka")
    assert drive.distance_m()[0] > 400.0


def test_keep_timing_replays_a_track(world: Path, tmp_path: Path) -> None:
    csv = world.with_name("w.route.csv")
    run("--map", str(world), "--route", str(csv), "--keep-timing", "-o", str(tmp_path / "k"))
    track = read_posetrack(csv)
    drive = read_plainfiles(tmp_path / "k")
    assert drive.reference is not None
    span = (drive.reference.t_ns[-1] - drive.reference.t_ns[0]) / 1e9
    assert abs(span - (track.t_ns[-1] - track.t_ns[0]) / 1e9) < 0.01


@pytest.mark.parametrize(
    ("args", "message", "status"),
    [
        (["--route", "nowhere"], "neither auto, all-patches, waypoints nor an existing file", 2),
        (["--bag", "x.bag"], "--bag must end in .db3 or .mcap", 2),
        (["--keep-timing", "--laps", "2"], "--keep-timing needs a track route", 2),
        (["--route", "52.0,10.0;52.001,10.001"], "from the nearest lane", 1),
        (
            ["--route", str(ROOT / "fixtures" / "comma2k19-example-1")],
            "km from the map's origin",
            1,
        ),
    ],
)
def test_bad_input_is_one_line(
    world: Path, tmp_path: Path, args: list[str], message: str, status: int
) -> None:
    line = fails("--map", str(world), "-o", str(tmp_path / "x"), *args, status=status)
    assert message in line


def test_bad_params_file_is_one_line(world: Path, tmp_path: Path) -> None:
    (tmp_path / "p.json").write_text('{"gnss": {"sigmaa_m": 1}}')
    line = fails(
        "--map", str(world), "-o", str(tmp_path / "x"), "--params", str(tmp_path / "p.json")
    )
    assert "p.json" in line and "gnss.sigmaa_m" in line
    (tmp_path / "q.json").write_text("{not json")
    assert "q.json:1" in fails(
        "--map", str(world), "-o", str(tmp_path / "x"), "--params", str(tmp_path / "q.json")
    )


def test_usage_and_help() -> None:
    r = CliRunner().invoke(lbl, ["simulate"])
    assert r.exit_code == 2 and "--map and -o/--output are required" in r.output
    r = CliRunner().invoke(lbl, ["simulate", "--help"])
    assert r.exit_code == 0
    for word in ("all-patches", "--weather", "--bag", "--write-cov", "world", "params"):
        assert word in r.output
    r = CliRunner().invoke(lbl, ["simulate", "world", "--help"])
    assert r.exit_code == 0 and "route.csv" in r.output


@pytest.mark.skipif(
    shutil.which("lbl") is None and not (Path(sys.executable).parent / "lbl").exists(),
    reason="lbl is not installed",
)
def test_installed_command_prints_params() -> None:
    exe = shutil.which("lbl") or str(Path(sys.executable).parent / "lbl")
    out = subprocess.run([exe, "simulate", "params"], capture_output=True, text=True, check=True)
    assert json.loads(out.stdout)["reference"]["rate_hz"] == 200.0


def test_scenarios_are_listed_with_their_letters() -> None:
    out = run("scenarios")
    lines = out.strip().splitlines()
    assert [ln.split()[0] for ln in lines] == list("abcdefgh")
    assert "poles-lidar360" in lines[0] and "karlsruhe" in lines[-1]


def test_a_scenario_writes_its_world_both_drives_and_its_changes(tmp_path: Path) -> None:
    from formats.drive import read_drive

    out_dir = tmp_path / "stale"
    out = run("--scenario", "f", "--seed", "2", "-o", str(out_dir))
    assert "scenario stale-map (f), seed 2" in out
    meta = json.loads((out_dir / "scenario.json").read_text())
    assert meta["scenario"] == "stale-map" and meta["seed"] == 2
    assert meta["changes"]["removed"] > 0 and meta["changes"]["moved"] > 0
    for name in meta["files"]:
        assert (out_dir / name).exists(), name
        assert str(out_dir / name) in out  # every file written is named
    changes = (out_dir / "changes.csv").read_text().splitlines()
    assert changes[0].startswith("change,kind") and len(changes) > 100
    later, mapped = read_map(out_dir / "truth-later.gpkg"), read_map(out_dir / "truth.gpkg")
    assert len(later) != len(mapped)
    drive = read_drive(out_dir / "localisation.drive")
    assert drive.reference is not None
    assert len(drive.gnss) > 100 and len(drive.reference) > 100


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--scenario", "nope", "-o", "X"], "unknown scenario 'nope'"),
    ],
)
def test_a_bad_scenario_is_one_line(tmp_path: Path, args: list[str], message: str) -> None:
    line = fails(*[a.replace("X", str(tmp_path / "x")) for a in args])
    assert message in line
    assert not (tmp_path / "x").exists()


def test_the_karlsruhe_scenario_asks_for_its_map(tmp_path: Path) -> None:
    r = CliRunner().invoke(lbl, ["simulate", "--scenario", "karlsruhe", "-o", str(tmp_path / "k")])
    assert r.exit_code == 2 and "pass --map" in r.output


def test_world_and_route_are_checked_first_and_written_together(tmp_path: Path) -> None:
    import os

    os.mkfifo(tmp_path / "w.route.csv")
    r = CliRunner().invoke(lbl, ["simulate", "world", "-o", str(tmp_path / "w.gpkg"),
                                 "--length-km", "0.3"])  # fmt: skip
    assert r.exit_code == 1 and "w.route.csv" in r.output and "not a regular file" in r.output
    assert sorted(p.name for p in tmp_path.iterdir()) == ["w.route.csv"]  # no world either


def test_world_changes_write_a_later_world_its_route_and_the_true_changes(tmp_path: Path) -> None:
    base = ["simulate", "world", "--length-km", "0.5", "--seed", "3"]
    r = CliRunner().invoke(lbl, [*base, "-o", str(tmp_path / "plain.gpkg")])
    assert r.exit_code == 0, r.output
    spec = "removed=0.05,added=0.05,moved=0.02,moved_m=1"
    r = CliRunner().invoke(lbl, [*base, "-o", str(tmp_path / "w.gpkg"), "--changes", spec])
    assert r.exit_code == 0, r.output
    names = sorted(p.name for p in tmp_path.iterdir())
    assert names == ["plain.gpkg", "plain.route.csv", "w.changes.csv", "w.gpkg", "w.later.gpkg",
                     "w.later.route.csv", "w.route.csv"]  # fmt: skip
    # the world itself does not depend on --changes
    assert read_map(tmp_path / "w.gpkg").counts() == read_map(tmp_path / "plain.gpkg").counts()
    assert (tmp_path / "w.route.csv").read_bytes() == (tmp_path / "w.later.route.csv").read_bytes()
    rows = (tmp_path / "w.changes.csv").read_text().splitlines()
    assert rows[0] == "change,kind,row,x_m,y_m,dx_m,dy_m"
    kinds = [row.split(",")[0] for row in rows[1:]]
    world, later = read_map(tmp_path / "w.gpkg"), read_map(tmp_path / "w.later.gpkg")
    assert len(later) == len(world) - kinds.count("removed") + kinds.count("added")
    moved = [row.split(",") for row in rows[1:] if row.startswith("moved")]
    assert moved and all(abs(math.hypot(float(r[5]), float(r[6])) - 1.0) < 1e-3 for r in moved)
    r = CliRunner().invoke(lbl, [*base, "-o", str(tmp_path / "x.gpkg"), "--changes", "gone=1"])
    assert r.exit_code == 2 and "--changes" in r.output
