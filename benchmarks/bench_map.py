"""``lbl map``: mapping speed (drive time per CPU second on one core) and peak memory, and how both
grow with drive length (5, 10, 20 km procedural drives with the bundled vehicle, lidar and four
fisheyes, reference motion).

CPU time (``time.process_time``) of the single-threaded TFM is the "one core" figure; peak
memory is the growth of the resident set (``ru_maxrss``) over the whole run, measured in a fresh
child process per length so that one drive's peak does not hide the next. Each child first maps
a 0.2 km drive, so that compiling the numba kernels (first run only) is not timed. Set
``LBL_BENCH_MAP_KM`` (e.g. ``5,10``) to run fewer lengths.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys

CHILD = r"""
import json, resource, sys, time
import numpy as np
from formats.vehicle_config import default_vehicle_config
from lbl.mapping import build_map
from lbl.simulation import SimParams, WorldParams, generate_world, simulate
km = float(sys.argv[1])
cfg = default_vehicle_config()
world = generate_world(WorldParams(length_km=km), np.random.default_rng(1))
res = simulate(world.map, world.route, cfg, SimParams(), np.random.default_rng(1))
drive = res.drive
# compile (or load) the TFM's kernels outside the timed run: a first run of lbl compiles them
small = generate_world(WorldParams(length_km=0.2), np.random.default_rng(2))
build_map(simulate(small.map, small.route, cfg, SimParams(), np.random.default_rng(2)).drive, cfg)
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.process_time()
out = build_map(drive, cfg)
cpu = time.process_time() - t0
rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
print(json.dumps({"km": km, "drive_s": drive.duration_s(), "cpu_s": cpu,
                  "cycles": out.stats.cycles, "rss_growth_mb": (rss1 - rss0) / 1024,
                  "rss_peak_mb": rss1 / 1024, "landmarks": out.map.counts()}))
"""


def run() -> list[str]:
    """Map 5, 10 and 20 km drives; report real-time factors and memory."""
    lengths = [float(x) for x in os.environ.get("LBL_BENCH_MAP_KM", "5,10,20").split(",")]
    lines = ["km   drive s   CPU s   drive/CPU (target ≥ 20)   cycles   peak RSS MB (growth)"]
    for km in lengths:
        out = subprocess.run(
            [sys.executable, "-c", CHILD, str(km)], capture_output=True, text=True, check=True
        )
        r = json.loads(out.stdout.strip().splitlines()[-1])
        ratio = r["drive_s"] / r["cpu_s"]
        lines.append(
            f"{r['km']:<4g} {r['drive_s']:8.0f} {r['cpu_s']:7.1f}   {ratio:6.1f}×"
            f"                  {r['cycles']:7d}   {r['rss_peak_mb']:.0f}"
            f" ({r['rss_growth_mb']:.0f})"
        )
    return lines
