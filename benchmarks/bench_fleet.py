"""Fusion of drive maps ([fleet], ``lbl map DRIVE…``): the time to align and fuse 10, 30 and
100 drive maps of one synthetic 2 km road, and how it grows with the number of drives.

Each drive map is the road's map (``tests/lbl/synthetic_compare_maps.road_map``: dashes every
18 m, solid edge pieces, poles every 40 m) seen with 3 cm noise per vertex, a random rigid
offset of 0.5 m and 0.05° per drive, and one drive's ghost pole in ten; every drive drives the
centre line. Only the fusion is timed (the drives' own TFMs are ``bench_map``'s); the peak
memory is the whole process's.

Then ``lbl map DRIVE…`` as a whole, serially and on a local Dask cluster of 2 worker processes
(:mod:`cli.fleet_engine`): 6 simulated 10 km drives of one world (the bundled vehicle, reference
motion), mapped and fused; the wall times' ratio (the cluster's start and its workers' loading
of the compiled kernels included) and whether both maps are the same to the byte. Set
``LBL_BENCH_FLEET_DASK=0`` to skip it.
"""

from __future__ import annotations

import os
import resource
import tempfile
import time
from pathlib import Path

import numpy as np

from lbl.config import VehicleConfig
from lbl.fleet import DriveMap, fuse_drive_maps
from lbl.frames import FloatArray, rotate_cov
from lbl.landmarks import Kind, LandmarkMap, LandmarkTable
from lbl.motion import MotionBuffer
from tests.lbl.synthetic_compare_maps import road_map
from tests.lbl.tfm_scenarios import config, sensor

FOV = [[-30.0, -12.0], [30.0, -12.0], [30.0, 12.0], [-30.0, 12.0]]


def _drive(road: LandmarkMap, path: FloatArray, rng: np.random.Generator, k: int) -> DriveMap:
    dx, dy = rng.normal(0.0, 0.5, 2)
    psi = np.radians(rng.normal(0.0, 0.05))
    c, s = np.cos(psi), np.sin(psi)
    t = np.arange(path.shape[0], dtype=np.int64) * 100_000_000 + k
    tables = {}
    for kind in Kind:
        tab = road[kind]
        xy = tab.xy @ np.array([[c, s], [-s, c]]) + np.array([dx, dy])
        xy = xy + rng.normal(0, 0.03, tab.xy.shape)
        stamps = t[np.argmin(np.abs(path[:, 0][None, :] - tab.anchor[:, :1]), axis=1)]
        moved = tab.with_vertices(xy, rotate_cov(tab.cov, psi))
        tables[kind] = moved.with_columns(timestamp_ns=stamps)
    if k % 10 == 0:  # a ghost pole in one drive of ten
        po = tables[Kind.PO]
        ghost = po.take([0]).with_vertices(po.xy[:1] + np.array([5.0, 7.0]))
        tables[Kind.PO] = LandmarkTable.concat([tables[Kind.PO], ghost])
    heading = np.arctan2(*np.gradient(path, axis=0)[:, ::-1].T)
    traj = MotionBuffer(t, np.column_stack([path, heading]), "enu")
    return DriveMap(f"d{k}", LandmarkMap(tables, road.metadata), traj)


def run() -> list[str]:
    """Fusion time for 10, 30 and 100 drive maps."""
    rng = np.random.default_rng(29)
    road, path = road_map(rng, 2000.0)
    cfg: VehicleConfig = config(sensor("lidar", [Kind.PO, Kind.DL, Kind.PL], fov=FOV))
    lines, base = [], None
    for n in (10, 30, 100):
        maps = [_drive(road, path, rng, k) for k in range(n)]
        t0 = time.perf_counter()
        res = fuse_drive_maps(maps, cfg)
        dt = time.perf_counter() - t0
        base = base or dt / 10
        kept = res.counts["kept"]
        lines.append(
            f"{n:3d} drive maps ({sum(len(m.map) for m in maps)} landmarks): {dt:6.2f} s, "
            f"{dt / n / base:4.2f}× the per-drive time of 10; kept PO {kept['PO']} DL "
            f"{kept['DL']} PL {kept['PL']} (road: PO {len(road[Kind.PO])} DL "
            f"{len(road[Kind.DL])} PL {len(road[Kind.PL])})"
        )
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024  # kB on Linux
    lines.append(f"peak memory of the process: {peak:.0f} MB")
    if os.environ.get("LBL_BENCH_FLEET_DASK", "1") != "0":
        lines += _dask_vs_serial(drives=6, km=10.0)
    return lines


def _dask_vs_serial(*, drives: int, km: float) -> list[str]:
    """Wall time of ``lbl map`` of ``drives`` drives with ``--workers 0`` and ``--workers 2``,
    each a process of its own as a user runs it (start, imports, compiled kernels' loading and
    the cluster's start included)."""
    import subprocess
    import sys

    from formats.drive import write_drive
    from formats.vehicle_config import default_vehicle_config
    from lbl.simulation import SimParams, WorldParams, generate_world, simulate

    vehicle = default_vehicle_config()
    world = generate_world(WorldParams(length_km=km), np.random.default_rng(3))
    exe = Path(sys.executable).with_name("lbl")
    lbl = [str(exe)] if exe.exists() else [sys.executable, "-m", "cli.main"]
    with tempfile.TemporaryDirectory(prefix="lbl-bench-fleet-") as tmp:
        folder = Path(tmp)
        paths = []
        for k in range(drives):
            sim = simulate(world.map, world.route, vehicle, SimParams(), np.random.default_rng(k))
            paths.append(str(folder / f"d{k}.drive"))
            write_drive(sim.drive, paths[-1], config=vehicle)
        times, outs = {}, {}
        for workers in ("0", "2"):
            out = folder / f"m{workers}.gpkg"
            cmd = [*lbl, "-q", "map", *paths, "-o", str(out), "--workers", workers]
            t0 = time.perf_counter()
            subprocess.run(cmd, check=True)
            times[workers] = time.perf_counter() - t0
            outs[workers] = out.read_bytes()
    same = outs["0"] == outs["2"]
    return [
        f"lbl map of {drives} drives of {km:g} km: --workers 0 {times['0']:.1f} s, --workers 2 "
        f"{times['2']:.1f} s: {times['0'] / times['2']:.2f}× (each a process of its own, the "
        f"cluster's start included); the same map to the byte: {'yes' if same else 'NO'}"
    ]
