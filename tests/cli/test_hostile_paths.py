"""No command destroys an input or replaces a device, and path mistakes are caught up front
(issue [hostile] 1., 2., 7.)."""

from __future__ import annotations

import os
import stat
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.main import lbl, numba_cache_dir
from formats.drive import write_drive
from formats.io import atomic_path
from formats.maps import write_map
from formats.vehicle_config import write_vehicle_config
from lbl.errors import FormatError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, MapMetadata
from tests.lbl import tfm_scenarios as sc


@pytest.fixture(scope="module")
def files(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("hostile")
    cfg = sc.config(sc.sensor("lidar", [Kind.PO, Kind.DL]))
    lms = [
        Landmark(Kind.PO, "pole", np.array([[50.0, 2.0]])),
        Landmark(Kind.DL, "dashed", np.array([[60.0, -1.5], [63.0, -1.5]])),
    ]
    write_drive(sc.Scenario(lms, noise_m=0.02).drive(cfg), d / "s.drive", config=cfg)
    write_vehicle_config(cfg, d / "vehicle.xml")
    tables = {Kind.PO: LandmarkTable.from_landmarks(Kind.PO, lms[:1])}
    tables[Kind.DL] = LandmarkTable.from_landmarks(Kind.DL, lms[1:])
    lmap = LandmarkMap(tables, MapMetadata(sc.FRAME.lon0_deg, sc.FRAME.lat0_deg))
    write_map(lmap, d / "m.csv")
    write_map(lmap, d / "m.gpkg")
    return {"dir": d, "drive": d / "s.drive", "config": d / "vehicle.xml", "csv": d / "m.csv",
            "gpkg": d / "m.gpkg"}  # fmt: skip


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in folder.rglob("*") if p.is_file()}


def _refused(files: dict[str, Path], args: list[str], status: int) -> str:
    """Run ``lbl ARGS`` (``{name}`` filled from ``files``); assert the exit status and that no
    file of the fixture folder was written or changed; return the output."""
    before = _snapshot(files["dir"])
    cmd = [a.format(**{k: str(v) for k, v in files.items()}) for a in args]
    r = CliRunner().invoke(lbl, cmd)
    assert r.exit_code == status, r.output
    assert "Traceback" not in r.output
    assert _snapshot(files["dir"]) == before
    return r.output


def _one_line(output: str) -> str:
    lines = [line for line in output.splitlines() if line.strip()]
    assert len(lines) == 1, output
    assert "Traceback" not in output
    return lines[0]


@pytest.mark.parametrize(
    ("args", "what"),
    [
        (["convert", "{csv}", "{csv}"], "would overwrite the input IN"),
        (["convert", "{gpkg}", "{dir}/m.gpkg"], "would overwrite the input IN"),
        (["map", "{drive}", "-o", "{dir}/x.gpkg", "--report", "{dir}/x.gpkg"], "same file"),
        (["map", "{drive}", "-o", "{dir}/x.gpkg", "--tracks", "{dir}/x.gpkg"], "same file"),
        (["localise", "{drive}", "--map", "{gpkg}", "-o", "{drive}/gnss.parquet"], "input DRIVE"),
        (
            [
                "sprt-fit",
                "{drive}",
                "--ground-truth",
                "{gpkg}",
                "--config",
                "{config}",
                "-o",
                "{config}",
            ],
            "would overwrite the input --config",
        ),
        (["localise", "{drive}", "--map", "{csv}", "-o", "{csv}"], "would overwrite the input"),
        (["localise", "{drive}", "--map", "{gpkg}", "-o", "{dir}/m.csv"], "its .gpkg"),
        (["compare", "{csv}", "{gpkg}", "-o", "{csv}"], "would overwrite the input MAP_A"),
        (["ingest", "{drive}", "-o", "{drive}"], "would overwrite the input SOURCE"),
        (["noise", "{drive}", "-o", "{dir}"], "would overwrite the input DRIVE"),
        (
            [
                "fov-opt",
                "{drive}",
                "--map",
                "{gpkg}",
                "-o",
                "{dir}/r.json",
                "--report",
                "{dir}/r.json",
            ],
            "same file",
        ),
    ],
)
def test_an_output_that_is_an_input_or_another_output_is_refused_up_front(
    files: dict[str, Path], args: list[str], what: str
) -> None:
    line = _one_line(_refused(files, args, 2))  # a usage mistake; nothing written or touched
    assert what in line and line.startswith("lbl: error:")


def test_output_locations_are_checked_before_any_work(
    files: dict[str, Path], tmp_path: Path
) -> None:
    # a report into a missing folder: refused before the map is written
    out = tmp_path / "map.gpkg"
    r = CliRunner().invoke(
        lbl,
        ["map", str(files["drive"]), "-o", str(out), "--report", str(tmp_path / "no" / "r.pdf")],
    )
    assert r.exit_code == 1 and "output folder does not exist" in _one_line(r.output)
    assert not out.exists()
    # an existing folder as a file output, a file as the output's folder
    r = CliRunner().invoke(lbl, ["convert", str(files["csv"]), str(tmp_path)])
    assert r.exit_code == 2 and "is a directory" in r.output  # click's own check
    r = CliRunner().invoke(lbl, ["convert", str(files["csv"]), str(files["csv"]) + "/x.gml"])
    assert r.exit_code == 1 and "folder is a file" in _one_line(r.output)


def test_a_fifo_is_never_replaced_nor_read(files: dict[str, Path], tmp_path: Path) -> None:
    fifo = tmp_path / "out.gml"
    os.mkfifo(fifo)
    exe = Path(sys.executable).with_name("lbl")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    p = subprocess.run(
        [*cmd, "convert", str(files["csv"]), str(fifo)],
        capture_output=True, text=True, timeout=120, check=False,
    )  # fmt: skip
    assert p.returncode == 1 and "not a regular file" in _one_line(p.stderr)
    assert stat.S_ISFIFO(os.stat(fifo).st_mode)  # still the FIFO
    # as an input (a map, a vehicle config) it would block for ever: refused at once
    as_map = tmp_path / "in.gml"
    os.mkfifo(as_map)
    for args in (["info", str(as_map)], ["config", "check", str(as_map)]):
        p = subprocess.run([*cmd, *args], capture_output=True, text=True, timeout=60, check=False)
        assert p.returncode == 1 and "not a regular file" in _one_line(p.stderr), args


def test_a_csv_sidecar_that_is_a_fifo_is_refused_before_the_work(tmp_path: Path) -> None:
    """check_paths, which every command calls before its work, looks at the sidecar too (a
    localisation used to run to its end before the sidecar's FIFO was found)."""
    from cli.common import check_paths

    side = tmp_path / "out.csv.meta.json"
    os.mkfifo(side)
    with pytest.raises(FormatError, match="not a regular file") as e:
        check_paths(inputs={}, outputs={"-o": tmp_path / "out.csv"})
    assert "out.csv.meta.json" in str(e.value)
    assert stat.S_ISFIFO(os.stat(side).st_mode)


def test_a_folder_output_is_replaced_by_rename_aside(tmp_path: Path) -> None:
    """The old folder stays whole until the new one is in place; if putting the new one in
    fails, the old one is back."""
    target = tmp_path / "x.drive"
    target.mkdir()
    (target / "old.txt").write_text("old")
    with atomic_path(target, directory=True) as tmp:
        (tmp / "new.txt").write_text("new")
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]
    assert [p.name for p in tmp_path.iterdir()] == ["x.drive"]  # no temporary left
    real_replace = os.replace
    calls: list[tuple[str, str]] = []

    def failing(src: object, dst: object) -> None:
        calls.append((str(src), str(dst)))
        if len(calls) == 2:  # the new folder onto the target
            raise OSError(28, "No space left on device")
        real_replace(src, dst)  # type: ignore[arg-type]

    os.replace = failing  # type: ignore[assignment]
    try:
        with pytest.raises(OSError), atomic_path(target, directory=True) as tmp:
            (tmp / "newer.txt").write_text("newer")
    finally:
        os.replace = real_replace
    assert sorted(p.name for p in target.iterdir()) == ["new.txt"]  # the old one, whole
    assert [p.name for p in tmp_path.iterdir()] == ["x.drive"]


def test_long_output_names_get_short_temporary_names(tmp_path: Path) -> None:
    target = tmp_path / ("n" * 240 + ".gml")
    with atomic_path(target) as tmp:
        assert len(tmp.name) < 100
        tmp.write_text("x")
    assert target.read_text() == "x"
    with pytest.raises(FormatError, match="not a regular file"):
        fifo = tmp_path / "f"
        os.mkfifo(fifo)
        with atomic_path(fifo):
            pass


def test_the_kernel_cache_moves_out_of_a_read_only_package(tmp_path: Path) -> None:
    read_only = tmp_path / "site" / "lbl"
    read_only.mkdir(parents=True)
    cache = tmp_path / "cache"
    env = {"XDG_CACHE_HOME": str(cache)}
    orig = os.access

    def access(path: object, mode: int) -> bool:  # root may write anywhere: pretend not
        if Path(str(path)) == read_only and mode == os.W_OK:
            return False
        return orig(path, mode)  # type: ignore[arg-type]

    os.access = access  # type: ignore[assignment]
    try:
        assert numba_cache_dir(read_only, env) == cache / "lbl" / "numba"
        assert numba_cache_dir(read_only, {**env, "NUMBA_CACHE_DIR": "/x"}) is None
        assert numba_cache_dir(tmp_path, env) is None  # writable: numba's own choice
    finally:
        os.access = orig
    assert (cache / "lbl" / "numba").is_dir()


def test_a_file_name_with_a_newline_stays_on_one_line(tmp_path: Path) -> None:
    bad = tmp_path / "two\nlines.gml"
    bad.write_text("<not gml")
    r = CliRunner().invoke(lbl, ["info", str(bad)])
    assert r.exit_code == 1
    assert "two\\nlines.gml" in _one_line(r.output)


@pytest.mark.parametrize(
    "args",
    [
        ["compare", "{csv}", "{gpkg}", "-o", "{dir}/w.csv", "--radius", "inf"],
        ["compare", "{csv}", "{gpkg}", "-o", "{dir}/w.csv", "--step", "nan"],
        [
            "map",
            "{drive}",
            "-o",
            "{dir}/x.gpkg",
            "--tracks",
            "{dir}/t.parquet",
            "--tracks-rate",
            "nan",
        ],
        ["map", "{drive}", "-o", "{dir}/x.gpkg", "--tracks-rate", "1e9"],
        [
            "localise",
            "{drive}",
            "--map",
            "{gpkg}",
            "-o",
            "{dir}/p.csv",
            "--particles",
            "100000000000",
        ],
        ["localise", "{drive}", "--map", "{gpkg}", "-o", "{dir}/p.csv", "--gnss-latency", "nan"],
        ["noise", "{drive}", "-o", "{dir}/n.drive", "--sigma-long", "inf"],
        ["simulate", "--map", "{gpkg}", "-o", "{dir}/sim", "--seed", "-1"],
        ["simulate", "--map", "{gpkg}", "-o", "{dir}/sim", "--laps", "1000000"],
        [
            "sprt-fit",
            "{drive}",
            "--ground-truth",
            "{gpkg}",
            "-o",
            "{dir}/f.xml",
            "--horizon",
            "100000000",
        ],
    ],
)
def test_option_values_out_of_range_are_usage_errors(
    files: dict[str, Path], args: list[str]
) -> None:
    assert "Invalid value" in _refused(files, args, 2)


@pytest.mark.parametrize(
    "args",
    [
        ["compare", "{csv}", "{gpkg}", "-o", "{dir}/w.csv", "--kinds", "XX"],
        ["compare", "{csv}", "{gpkg}", "-o", "{dir}/w.csv", "--default-sigma", "banana"],
        ["compare", "{csv}", "{gpkg}", "-o", "{dir}/w.txt"],
        ["ingest", "{drive}", "-o", "{dir}/x.drive", "--topic", "gnss"],
        ["ingest", "{drive}", "-o", "{dir}/x.folder"],
        ["convert", "{csv}", "{dir}/m.xyz"],
        ["convert", "{csv}", "-"],
        ["localise", "{drive}", "--map", "{gpkg}", "-o", "{dir}/p.txt"],
        ["map", "{drive}", "-o", "{dir}/x.shp"],
        ["map", "{drive}", "-o", "{dir}/x.gpkg", "--sensors", "nope"],
    ],
)
def test_usage_mistakes_exit_2_with_one_line(files: dict[str, Path], args: list[str]) -> None:
    assert _one_line(_refused(files, args, 2)).startswith("lbl: error:")


_WRITER = """
import signal, sys, time
from pathlib import Path
from cli.main import _terminated
from formats.io import atomic_path
signal.signal(signal.SIGTERM, _terminated)
with atomic_path(Path(sys.argv[1])) as tmp:
    tmp.write_text("half")
    print("writing", flush=True)
    time.sleep(60)
"""


@pytest.mark.parametrize("sig", ["SIGTERM", "SIGKILL"])
def test_an_interrupted_write_leaves_no_temporary_behind(tmp_path: Path, sig: str) -> None:
    """SIGTERM: the writer removes its temporary and exits 143. SIGKILL: the temporary stays,
    and the next write of the same output removes it (its writer no longer runs)."""
    import signal

    target = tmp_path / "out.gml"
    target.write_text("old")
    p = subprocess.Popen(
        [sys.executable, "-c", _WRITER, str(target)], stdout=subprocess.PIPE, text=True,
        cwd=Path(__file__).resolve().parents[2],
    )  # fmt: skip
    assert p.stdout is not None and p.stdout.readline().strip() == "writing"
    p.send_signal(getattr(signal, sig))
    code = p.wait(timeout=30)
    left = [q.name for q in tmp_path.iterdir() if q.name != "out.gml"]
    assert target.read_text() == "old"  # the old output, untouched
    if sig == "SIGTERM":
        assert code == 143 and left == []
        return
    assert code == -9 and len(left) == 1 and left[0].startswith(".out.gml.tmp")
    with atomic_path(target) as tmp:
        tmp.write_text("new")
    assert target.read_text() == "new"
    assert [q.name for q in tmp_path.iterdir()] == ["out.gml"]


@pytest.mark.parametrize(
    ("args", "expect"),
    [
        (["map", "{drive}", "--config", "{config}", "-o", "{out}/m.gpkg", "--report",
          "{out}/r.txt"], "--report"),
        (["map", "{drive}", "--config", "{config}", "-o", "{out}/m.gpkg", "--tracks",
          "{out}/t.txt"], "--tracks"),
        (["sprt-fit", "{drive}", "--ground-truth", "{gpkg}", "--config", "{config}", "-o",
          "{out}/f.txt"], "-o"),
        (["config", "show", "-o", "{out}/c.txt"], "-o"),
        (["evaluate", "{out}/p.txt", "--drive", "{drive}"], "unknown pose-track extension"),
    ],
)  # fmt: skip
def test_an_output_of_the_wrong_type_is_a_usage_error(
    files: dict[str, Path], tmp_path: Path, args: list[str], expect: str
) -> None:
    (tmp_path / "p.txt").write_text("t_ns,lat,lon,heading_deg\n")
    argv = [a.format(out=tmp_path, **{k: str(v) for k, v in files.items()}) for a in args]
    r = CliRunner().invoke(lbl, argv)
    assert r.exit_code == 2, r.output
    assert expect in _one_line(r.output)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["p.txt"]  # nothing written


@pytest.mark.parametrize("name", ["a" * 250 + ".geojson", "b" * 246 + ".csv"])
def test_a_name_the_file_system_cannot_take_is_one_line_up_front(
    files: dict[str, Path], tmp_path: Path, name: str
) -> None:
    """(the second: the CSV fits, its .meta.json sidecar does not)"""
    r = CliRunner().invoke(lbl, ["convert", str(files["gpkg"]), str(tmp_path / name)])
    assert r.exit_code == 1 and "the file system takes at most" in _one_line(r.output)
    assert list(tmp_path.iterdir()) == []


def test_click_usage_errors_are_one_line_too(files: dict[str, Path]) -> None:
    r = CliRunner().invoke(lbl, ["localise", str(files["drive"]), "--particles", "1e11"])
    assert r.exit_code == 2
    line = _one_line(r.output)
    assert line.startswith("lbl: error: ") and "Invalid value for '--particles'" in line
    assert "localise --help" in line
    exe = Path(sys.executable).with_name("lbl")
    cmd = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    for args in (["nosuch"], ["map"], ["simulate", "--seed", "-1", "-o", "x"]):
        p = subprocess.run([*cmd, *args], capture_output=True, text=True, check=False)
        assert p.returncode == 2, (args, p.stderr)
        assert _one_line(p.stderr).startswith("lbl: error: "), (args, p.stderr)
