"""``lbl fov-opt`` on Dask: the same grid on 1 and on 2 local worker processes (spec §11).

Two short simulated drives (a procedural world of ~0.25 km, weather dry and rain, every sensor
simulated, the front camera alone used) are written to a temporary folder; the workers read
them from there and noise them (spec §12) as ``lbl fov-opt`` does. The same 16 localisation
runs (2 drives × 8 trapezoids) are made on a ``LocalCluster`` with 1 worker and on one with
2 workers (separate processes, one thread each, BLAS/OpenMP pools limited to one thread:
``cli.fovopt_engine.WORKER_ENV``, checked on the workers). Each run is CPU-bound and takes
seconds, so the scheduling overhead (milliseconds per task) is negligible. Before the clock
starts, every worker imports the code and reads both drives and the map (its per-process
cache), so both configurations time the same work: the 16 localisation runs. The time is the
wall time of those runs on the warmed cluster (start-up and warm-up are printed beside it).
Target: 2 workers ≥ 1.7× faster. The records of both runs must be identical (seeds never
depend on scheduling).

The machine is shared: the load average before each phase and the CPU time the runs got are
printed ("cores busy" = CPU seconds of all runs per wall second; 1 worker can reach 1.0,
2 workers 2.0), since other processes competing for the cores make the ratio smaller than the
engine allows.
"""

from __future__ import annotations

import dataclasses
import os
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np

from cli.fovopt_engine import (
    TIMING_FIELDS,
    WORKER_ENV,
    Checkpoint,
    DriveInput,
    Experiment,
    RunContext,
    dask_client,
    load_drive,
    run_header,
    run_tasks,
)
from formats.drive import write_drive
from formats.io import sha256_file
from formats.maps import write_map
from formats.vehicle_config import default_vehicle_config, vehicle_config_to_xml
from lbl.fovopt import TrapezoidGeometry, front_camera_only, parse_grid
from lbl.noising import NoiseParams
from lbl.simulation.drive import simulate
from lbl.simulation.params import SimParams, WorldParams
from lbl.simulation.world import generate_world

GRID = "h=10:40:10,w=-6:0:6"  # 4 × 2 = 8 trapezoids
TARGET = 1.7
WEATHERS = ("dry", "rain")


def _data(root: Path) -> tuple[list[DriveInput], Path]:
    cfg = default_vehicle_config()
    world = generate_world(
        WorldParams(length_km=0.25), np.random.default_rng(7), source="bench_fovopt"
    )
    write_map(world.map, root / "world.gml")
    drives = []
    for i, weather in enumerate(WEATHERS):
        params = dataclasses.replace(SimParams(), weather=weather)
        res = simulate(
            world.map, world.route, cfg, params, np.random.default_rng(100 + i), drive_id=weather
        )
        path = root / f"{weather}.drive"
        write_drive(dataclasses.replace(res.drive, weather=weather), path)
        drives.append(
            DriveInput(
                i, str(path), weather, weather, sha256_file(path / "manifest.json"), NoiseParams()
            )
        )
    return drives, root / "world.gml"


def _warm(exp: Experiment) -> dict[str, str]:
    """On a worker: import the localisation, read the map and every drive into the worker's
    cache; return the thread-related environment the worker runs with."""
    import lbl.localisation  # noqa: F401
    from cli.fovopt_engine import _read_map

    _read_map(exp.ctx.map_path, exp.ctx.map_sha256)
    for d in exp.drives:
        load_drive(d, exp.ctx.seed)
    return {k: os.environ.get(k, "") for k in WORKER_ENV}


@dataclasses.dataclass(frozen=True)
class Phase:
    """One timed configuration."""

    workers: int
    wall_s: float
    start_s: float
    warm_s: float
    load: float
    records: dict[str, Any]
    env_ok: bool


def _timed(exp: Experiment, workers: int, root: Path) -> Phase:
    header = run_header(exp.ctx, vehicle_config_to_xml(exp.ctx.config), NoiseParams())
    ckpt = Checkpoint.open(root / f"w{workers}.checkpoint.jsonl", header, restart=True)
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
    t0 = time.perf_counter()
    with dask_client(None, workers) as client:
        t1 = time.perf_counter()
        envs = client.run(_warm, exp)
        t2 = time.perf_counter()
        records = run_tasks(exp.grid_tasks(), exp.ctx, ckpt, client=client)
        t3 = time.perf_counter()
    env_ok = len(envs) == workers and all(e == WORKER_ENV for e in envs.values())
    return Phase(workers, t3 - t2, t1 - t0, t2 - t1, load, records, env_ok)


def run() -> list[str]:
    """Time the grid on 1 and 2 workers; report both, the ratio and whether results agree."""
    cores = os.cpu_count() or 1
    with tempfile.TemporaryDirectory(prefix="bench-fovopt-") as tmp:
        root = Path(tmp)
        drives, map_path = _data(root)
        cfg = default_vehicle_config()
        cam = cfg.sensor("front_camera")
        ctx = RunContext(str(map_path), sha256_file(map_path), front_camera_only(cfg),
                         cam.name, 0, 10)  # fmt: skip
        exp = Experiment(
            tuple(drives),
            (0, 1),
            (),
            ctx,
            parse_grid(GRID),
            TrapezoidGeometry.from_fov(cam.fov_vrf),
            cam.fov_vrf.copy(),
        )
        n = len(exp.grid_tasks())
        p1 = _timed(exp, 1, root)
        p2 = _timed(exp, 2, root)

    def strip(r: dict[str, Any]) -> dict[str, Any]:
        return {k: {f: v for f, v in rec.items() if f not in TIMING_FIELDS} for k, rec in r.items()}

    def busy(r: dict[str, Any], wall: float) -> float:
        """Cores busy with the runs on average: CPU seconds of all runs per wall second."""
        return sum(float(rec["cpu_seconds"] or 0.0) for rec in r.values()) / wall

    same = strip(p1.records) == strip(p2.records)
    ratio = p1.wall_s / p2.wall_s if p2.wall_s > 0 else float("nan")
    ok = "PASS" if ratio >= TARGET else "FAIL"
    lines = [
        f"{n} localisation runs (2 simulated drives × {n // 2} trapezoids, grid {GRID}); "
        f"{cores} cores"
    ]
    for p in (p1, p2):
        name = f"{p.workers} worker{'s' if p.workers > 1 else ''}:"
        lines.append(
            f"{name:<11}{p.wall_s:6.1f} s ({p.wall_s / n:.2f} s per run; "
            f"{busy(p.records, p.wall_s):.2f} cores busy with runs; load average "
            f"{p.load:.1f} before; cluster start {p.start_s:.1f} s, warm-up {p.warm_s:.1f} s)"
        )
    envs = "yes" if p1.env_ok and p2.env_ok else "NO"
    lines += [
        f"speed-up {ratio:.2f}× (target ≥ {TARGET}×): {ok}",
        f"workers single-threaded (OMP/MKL/OpenBLAS = 1): {envs}; "
        f"records of both runs identical: {'yes' if same else 'NO'}",
    ]
    if busy(p2.records, p2.wall_s) < 1.8:
        lines.append(
            "  (the 2 workers got fewer than 1.8 cores: other processes shared the machine)"
        )
    return lines


if __name__ == "__main__":
    for line in run():
        print(line)
