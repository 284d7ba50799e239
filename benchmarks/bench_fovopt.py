"""``lbl fov-opt`` on Dask: the same grid on 1 and on 2 local worker processes (spec §11).

Two short simulated drives (a procedural world of ~0.25 km, weather dry and rain, every sensor
simulated, the front camera alone used) are written to a temporary folder; the workers read
them from there and noise them (spec §12) as ``lbl fov-opt`` does. The same 16 localisation
runs (2 drives × 8 trapezoids) are made on a ``LocalCluster`` with 1 worker and on one with
2 workers (one thread each, separate processes). The time is the wall time of the runs on an
already started cluster (the start-up is printed beside it). Target: 2 workers ≥ 1.7× faster.
The records of both runs must be identical (seeds never depend on scheduling).

The machine is shared: the load average at the start is printed, since other processes
competing for the two cores make the ratio smaller than the engine allows.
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
    Checkpoint,
    DriveInput,
    Experiment,
    RunContext,
    dask_client,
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


def _timed(exp: Experiment, workers: int, root: Path) -> tuple[float, float, dict[str, Any]]:
    header = run_header(exp.ctx, vehicle_config_to_xml(exp.ctx.config), NoiseParams())
    ckpt = Checkpoint.open(root / f"w{workers}.checkpoint.jsonl", header, restart=True)
    t0 = time.perf_counter()
    with dask_client(None, workers) as client:
        t1 = time.perf_counter()
        records = run_tasks(exp.grid_tasks(), exp.ctx, ckpt, client=client)
        t2 = time.perf_counter()
    return t2 - t1, t1 - t0, records


def run() -> list[str]:
    """Time the grid on 1 and 2 workers; report both, the ratio and whether results agree."""
    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")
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
        t1, s1, r1 = _timed(exp, 1, root)
        t2, s2, r2 = _timed(exp, 2, root)

    def strip(r: dict[str, Any]) -> dict[str, Any]:
        return {k: {f: v for f, v in rec.items() if f not in TIMING_FIELDS} for k, rec in r.items()}

    def busy(r: dict[str, Any], wall: float) -> float:
        """Cores busy with the runs on average: CPU seconds of all runs per wall second."""
        return sum(float(rec["cpu_seconds"] or 0.0) for rec in r.values()) / wall

    same = strip(r1) == strip(r2)
    ratio = t1 / t2 if t2 > 0 else float("nan")
    ok = "PASS" if ratio >= TARGET else "FAIL"
    return [
        f"{n} localisation runs (2 simulated drives × {n // 2} trapezoids, grid {GRID}); "
        f"{cores} cores, load average {load:.1f} at the start",
        f"1 worker:  {t1:6.1f} s (cluster start {s1:.1f} s; {t1 / n:.2f} s per run; "
        f"{busy(r1, t1):.2f} cores busy with runs)",
        f"2 workers: {t2:6.1f} s (cluster start {s2:.1f} s; {busy(r2, t2):.2f} cores busy "
        "with runs — below 2 when other processes share the cores)",
        f"speed-up {ratio:.2f}× (target ≥ {TARGET}×): {ok}",
        f"records of both runs identical: {'yes' if same else 'NO'}",
    ]


if __name__ == "__main__":
    for line in run():
        print(line)
