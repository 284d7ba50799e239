"""Fusion of drive maps ([fleet], ``lbl map DRIVE…``): the time to align and fuse 10, 30 and
100 drive maps of one synthetic 2 km road, and how it grows with the number of drives.

Each drive map is the road's map (``tests/lbl/synthetic_compare_maps.road_map``: dashes every
18 m, solid edge pieces, poles every 40 m) seen with 3 cm noise per vertex, a random rigid
offset of 0.5 m and 0.05° per drive, and one drive's ghost pole in ten; every drive drives the
centre line. Only the fusion is timed (the drives' own TFMs are ``bench_map``'s); the peak
memory is the whole process's.
"""

from __future__ import annotations

import resource
import time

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
    return lines
