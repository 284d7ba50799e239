"""The fleet's execution layer: drive tasks, kept drive maps (resume), the fusion tree on Dask."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from cli.fleet_engine import DriveTask, FleetContext, dask_reduce, map_drive, map_drives
from cli.fovopt_engine import dask_client
from cli.main import lbl
from formats.drive import read_drive
from formats.drivemaps import drive_map_path, drive_maps_dir, read_drive_map, write_drive_map
from formats.maps import write_map
from formats.vehicle_config import load_vehicle_config
from lbl.fleet import DriveMap, FleetConfig, fuse_drive_maps
from lbl.landmarks import Kind
from lbl.mapping import frame_for
from tests.cli.test_map_cmd import road_drives


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> tuple[list[Path], Path]:
    """Three drives of one road (poles, dashes), different noise draws."""
    return road_drives(tmp_path_factory.mktemp("fleet"), seeds=(1, 2, 3))


def _ctx(drives: list[Path], config: Path) -> FleetContext:
    return FleetContext(load_vehicle_config(config), "reference", frame_for(read_drive(drives[0])))


class Counting:
    """A task function that counts the drives it mapped."""

    def __init__(self) -> None:
        self.mapped: list[int] = []

    def __call__(self, task: DriveTask, ctx: FleetContext) -> DriveMap:
        self.mapped.append(task.index)
        return map_drive(task, ctx)


def _same(a: DriveMap, b: DriveMap) -> None:
    assert a.drive_id == b.drive_id and a.map.metadata == b.map.metadata
    assert np.array_equal(a.trajectory.t_ns, b.trajectory.t_ns)
    assert np.array_equal(a.trajectory.poses, b.trajectory.poses)
    for k in Kind:
        ta, tb = a.map[k], b.map[k]
        for col in ("xy", "cov", "belief", "length", "width", "diameter", "height"):
            assert np.array_equal(getattr(ta, col), getattr(tb, col), equal_nan=True)
        for col in ("offsets", "ids", "subtype", "timestamp_ns", "sensor"):
            assert np.array_equal(getattr(ta, col), getattr(tb, col))
        assert ta.level == tb.level


def test_a_drive_map_round_trips_to_the_bit_and_only_under_its_key(
    drives: tuple[list[Path], Path], tmp_path: Path
) -> None:
    paths, config = drives
    ctx = _ctx(paths, config)
    dm = map_drive(DriveTask(0, str(paths[0]), "k1", None), ctx)
    f = drive_map_path(tmp_path, 0, "s1")
    write_drive_map(f, dm, "k1")
    back = read_drive_map(f, "k1")
    assert back is not None
    _same(dm, back)
    assert read_drive_map(f, "another key") is None
    with np.load(f) as z:  # the right key, a head that is not what it should be
        arrays = {k: z[k] for k in z.files}
    for head in ('["a list"]', json.dumps({**json.loads(str(arrays["head"])), "metadata": 1})):
        bad = tmp_path / "bad.npz"
        np.savez(bad, **{**arrays, "head": np.array(head)})
        assert read_drive_map(bad, "k1") is None
    f.write_bytes(f.read_bytes()[:100])  # a truncated file is made again, not an error
    assert read_drive_map(f, "k1") is None
    assert read_drive_map(tmp_path / "none.npz", "k1") is None


def test_a_run_resumes_from_the_drive_maps_kept_and_remaps_what_changed(
    drives: tuple[list[Path], Path], tmp_path: Path
) -> None:
    paths, config = drives
    ctx = _ctx(paths, config)
    first = Counting()
    made = map_drives(paths, ctx, cache_dir=tmp_path, run_one=first)
    assert first.mapped == [0, 1, 2] and len(list(tmp_path.glob("*.npz"))) == 3
    again = Counting()
    kept = map_drives(paths, ctx, cache_dir=tmp_path, run_one=again)
    assert again.mapped == []
    for a, b in zip(made, kept, strict=True):
        _same(a, b)
    drive_map_path(tmp_path, 1, "s2").unlink()
    after_kill = Counting()
    map_drives(paths, ctx, cache_dir=tmp_path, run_one=after_kill)
    assert after_kill.mapped == [1]
    other = FleetContext(ctx.config, "gnss", ctx.frame)  # another motion: every drive again
    changed = Counting()
    map_drives(paths, other, cache_dir=tmp_path, run_one=changed)
    assert changed.mapped == [0, 1, 2]


def test_dask_maps_and_fuses_to_the_serial_result(
    drives: tuple[list[Path], Path], tmp_path: Path
) -> None:
    paths, config = drives
    ctx = _ctx(paths, config)
    serial_maps = map_drives(paths, ctx, cache_dir=None)
    serial = fuse_drive_maps(serial_maps, ctx.config, FleetConfig())
    with dask_client(None, 2, processes=False) as client:
        dask_maps = map_drives(paths, ctx, cache_dir=tmp_path / "dm", client=client)
        fused = fuse_drive_maps(dask_maps, ctx.config, FleetConfig(), reduce=dask_reduce(client))
    write_map(serial.map, tmp_path / "serial.csv")
    write_map(fused.map, tmp_path / "dask.csv")
    assert (tmp_path / "serial.csv").read_bytes() == (tmp_path / "dask.csv").read_bytes()
    assert sum(fused.map.counts().values()) > 0


def test_lbl_map_on_two_worker_processes_writes_the_serial_map_and_cleans_up(
    drives: tuple[list[Path], Path], tmp_path: Path
) -> None:
    paths, config = drives
    base = ["map", *map(str, paths), "--config", str(config), "--json"]
    outs = {}
    for workers in ("0", "2"):
        out = tmp_path / f"m{workers}.gpkg"
        r = CliRunner().invoke(lbl, [*base, "-o", str(out), "--workers", workers])
        assert r.exit_code == 0, r.output
        assert json.loads(r.stdout)["landmarks"]["PO"] == 5
        assert not drive_maps_dir(out).exists()  # the drive maps are gone once the map is there
        outs[workers] = out.read_bytes()
    assert outs["0"] == outs["2"]


def test_an_interrupted_lbl_map_resumes_from_the_drives_mapped(
    drives: tuple[list[Path], Path], tmp_path: Path
) -> None:
    paths, config = drives
    broken = tmp_path / "broken.drive"
    broken.mkdir()
    (broken / "manifest.json").write_text("{}\n")
    out = tmp_path / "m.csv"
    base = ["map", "--config", str(config), "-o", str(out), "--workers", "0"]
    r = CliRunner().invoke(lbl, [*base, str(paths[0]), str(broken)])
    assert r.exit_code != 0 and not out.exists()
    assert [p.name for p in drive_maps_dir(out).iterdir()] == ["001-s1.npz"]
    r = CliRunner().invoke(lbl, [*base, str(paths[0]), str(paths[1])])
    assert r.exit_code == 0, r.output
    assert "resuming: 1 of 2 drives mapped already" in r.stderr
    assert out.exists() and not drive_maps_dir(out).exists()


def test_a_file_where_the_drive_maps_go_is_a_one_line_error_before_the_work(
    drives: tuple[list[Path], Path], tmp_path: Path
) -> None:
    paths, config = drives
    out = tmp_path / "m.gpkg"
    drive_maps_dir(out).write_text("in the way\n")
    args = ["map", *map(str, paths[:2]), "--config", str(config), "-o", str(out), "--workers", "0"]
    r = CliRunner().invoke(lbl, args)
    assert r.exit_code == 1 and "Traceback" not in r.output
    assert "m.gpkg.drive-maps: cannot keep the drive maps there" in r.output
    assert not out.exists()
    drive_maps_dir(out).unlink()
    r = CliRunner().invoke(lbl, [*args[:-1], "-1"])  # a usage error: nothing made, nothing left
    assert r.exit_code == 2 and not drive_maps_dir(out).exists()
    broken = tmp_path / "broken.drive"
    broken.mkdir()
    (broken / "manifest.json").write_text("{}\n")
    r = CliRunner().invoke(lbl, ["map", str(broken), *map(str, paths[:1]), "-o", str(out),
                                 "--workers", "0"])  # fmt: skip
    assert r.exit_code != 0 and not drive_maps_dir(out).exists()  # failed before any drive map
