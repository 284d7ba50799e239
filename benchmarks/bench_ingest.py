"""Ingest speed and memory on synthetic ROS 2 bags (issue "formats", item 8).

A synthetic drive — ego-motion at 100 Hz, GNSS fix + heading at 10 Hz, a lidar at 25 Hz and a
fisheye camera at 30 Hz with 1.5 landmarks of each kind it sees per cycle — is written once as
ROS 2 sqlite3 bags of 10⁵ and 10⁶ messages into a cache folder under the system temp dir (reused
by later runs; the first run spends about a minute writing them). Each bag is then ingested in a
fresh subprocess that reports its time and its peak RSS (VmHWM of ``/proc/self/status``, else
``resource.getrusage``) above its RSS right after the imports.

Memory is bounded when the growth per message stays the same from 10⁵ to 10⁶ messages and is a
small multiple of the drive's own arrays, far below the message objects a non-streaming reader
would hold (measured with tracemalloc on the same bag).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from lbl.drive import Detections, Drive, EgoMotion, GnssTrack
from lbl.landmarks import Kind, LandmarkTable

SIZES = (100_000, 1_000_000)
_VERSION = "v1"
# messages per second of drive: ego 100, fix 10, heading 10, lidar 25, fisheye 30
_PER_S = 175
_SENSORS = (("lidar", 25, (Kind.PO, Kind.DL)), ("fisheye_front", 30, (Kind.DL, Kind.PL)))


def _table(
    rng: np.random.Generator, kind: Kind, t: np.ndarray, sensor: str, n: int
) -> LandmarkTable:
    """n landmarks of one kind at stamps drawn from t, as arrays (no per-row records)."""
    stamps = np.sort(rng.choice(t, n))
    counts = np.full(n, {Kind.PO: 1, Kind.DL: 2, Kind.PL: 4}[kind], dtype=np.int64)
    p = int(counts.sum())
    cov = np.zeros((p, 2, 2))
    cov[:, 0, 0] = cov[:, 1, 1] = 0.01
    return LandmarkTable(
        kind=kind,
        xy=rng.uniform(-5, 25, (p, 2)),
        cov=cov,
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        ids=np.full(n, -1, dtype=np.int64),
        subtype=np.full(n, {Kind.PO: "pole", Kind.DL: "dashed", Kind.PL: "solid"}[kind]),
        timestamp_ns=stamps.astype(np.int64),
        sensor=np.full(n, sensor),
        belief=np.zeros(n),
        length=np.full(n, np.nan),
        width=np.full(n, 0.12),
        diameter=np.full(n, np.nan),
        height=np.full(n, np.nan),
    )


def synthetic_drive(messages: int, seed: int = 0) -> Drive:
    """A drive whose bag holds about ``messages`` messages (see the module docstring)."""
    rng = np.random.default_rng(seed)
    seconds = messages / _PER_S
    t0 = 1_700_000_000_000_000_000

    def stamps(rate: float) -> np.ndarray:
        n = round(seconds * rate)
        return t0 + (np.arange(n) * (1e9 / rate)).astype(np.int64) + rng.integers(0, 1000, n)

    te, tg = stamps(100), stamps(10)
    ego = EgoMotion.build(
        te,
        np.column_stack([np.arange(te.size) * 0.1, np.zeros(te.size), np.zeros(te.size)]),
        speed_mps=np.full(te.size, 10.0),
        yaw_rate_rps=np.zeros(te.size),
    )
    lonlat = np.column_stack([8.4 + np.arange(tg.size) * 1e-5, np.full(tg.size, 49.0)])
    gnss = GnssTrack.build(tg, lonlat, heading_deg=np.full(tg.size, 90.0))
    tables: dict[Kind, list[LandmarkTable]] = {k: [] for k in Kind}
    ct, cs = [], []
    for sensor, rate, kinds in _SENSORS:
        tc = stamps(rate)
        ct.append(tc)
        cs.append(np.full(tc.size, sensor))
        for kind in kinds:
            tables[kind].append(_table(rng, kind, tc, sensor, int(1.5 * tc.size)))
    det = Detections(
        {k: LandmarkTable.concat(v) for k, v in tables.items() if v},
        np.concatenate(ct),
        np.concatenate(cs),
    )
    return Drive("bench", gnss, ego, None, det.canonical())


def _bag(messages: int) -> Path:
    from formats.rosbag import write_ros2_bag

    cache = Path(tempfile.gettempdir()) / f"lbl-bench-ingest-{_VERSION}"
    cache.mkdir(exist_ok=True)
    path = cache / f"bag-{messages}"
    if not (path / "metadata.yaml").is_file():
        write_ros2_bag(synthetic_drive(messages), path, "sqlite3")
    return path


_CHILD = """
import dataclasses, json, resource, sys, time
import numpy as np
from formats.ingest import ingest
from formats.vehicle_config import default_vehicle_config

def status(key):  # Linux: this process's own figures (ru_maxrss survives exec)
    try:
        for line in open("/proc/self/status"):
            if line.startswith(key):
                return int(line.split()[1])
    except OSError:
        pass
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss

def nbytes(o):
    if isinstance(o, np.ndarray):
        return o.nbytes
    if dataclasses.is_dataclass(o):
        return sum(nbytes(getattr(o, f.name)) for f in dataclasses.fields(o))
    if isinstance(o, dict):
        return sum(nbytes(v) for v in o.values())
    return 0

config = default_vehicle_config()
base = status("VmRSS:")
t0 = time.perf_counter()
drive, report = ingest(sys.argv[1], config=config)
dt = time.perf_counter() - t0
print(json.dumps({"seconds": dt, "base_kb": base, "peak_kb": status("VmHWM:"),
                  "messages": sum(s.messages for s in report.streams),
                  "drive_bytes": nbytes(drive)}))
"""


def _message_bytes(path: Path, count: int = 20_000) -> float:
    """Bytes per deserialised message object of the bag's mix, if they were kept (tracemalloc)."""
    import tracemalloc

    from rosbags.highlevel import AnyReader

    kept = []
    with AnyReader([path]) as reader:
        tracemalloc.start()
        for conn, _t, raw in reader.messages(connections=reader.connections):
            kept.append(reader.deserialize(raw, conn.msgtype))
            if len(kept) == count:
                break
        size, _peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
    return size / len(kept)


def _measure(path: Path) -> dict[str, float]:
    out = subprocess.run(
        [sys.executable, "-c", _CHILD, str(path)], capture_output=True, text=True, check=True
    )
    data: dict[str, float] = json.loads(out.stdout.strip().splitlines()[-1])
    return data


def run() -> list[str]:
    lines = []
    t0 = time.perf_counter()
    bags = {n: _bag(n) for n in SIZES}
    lines.append(
        f"bags ready in {time.perf_counter() - t0:.1f} s (cached under {bags[SIZES[0]].parent})"
    )
    results = {}
    for n, path in bags.items():
        r = _measure(path)
        results[n] = r
        size = sum(f.stat().st_size for f in path.iterdir())
        growth_mb = (r["peak_kb"] - r["base_kb"]) / 1024
        lines.append(
            f"{int(r['messages']):>9,} messages ({size / 1e6:.0f} MB bag): "
            f"{r['messages'] / r['seconds']:,.0f} msg/s in {r['seconds']:.1f} s; "
            f"peak RSS {r['peak_kb'] / 1024:.0f} MB = {r['base_kb'] / 1024:.0f} MB after imports "
            f"+ {growth_mb:.0f} MB ({growth_mb * 2**20 / r['messages']:.0f} B/msg; the drive "
            f"itself {r['drive_bytes'] / 2**20:.0f} MB)"
        )
    small, big = (results[n] for n in SIZES)
    ratio = (big["peak_kb"] - big["base_kb"]) / max(small["peak_kb"] - small["base_kb"], 1)
    per_msg = _message_bytes(bags[SIZES[0]])
    lines.append(
        f"memory growth 10⁶ / 10⁵ = {ratio:.1f}× for {big['messages'] / small['messages']:.1f}× "
        f"the messages (a fixed cost per message); keeping the message objects would take "
        f"{per_msg:,.0f} B each, {per_msg * big['messages'] / 2**30:.1f} GB for 10⁶"
    )
    return lines
