"""Drives that lbl's simulator did not write: a check of the localisation on foreign data.

``python -m benchmarks foreign [--seeds 1-10] [--out DIR] [--map-streets N] [-- OPTIONS]`` writes
drives of a poles-only car as a third party would (the plain-file exchange contract of spec §5.1,
nothing from :mod:`lbl.simulation`), then runs what a user runs: ``lbl ingest``, ``lbl map`` of a
mapping drive over every street (reference motion; ``--map-streets N``: a walk of N streets, so
that the drives leave the map), and per seed a further drive ``lbl ingest``-ed and ``lbl
localise``-d in that map (OPTIONS go to ``lbl localise``); it prints every seed's figures after
convergence and the median and the worst seed. Drives and the map are kept in ``--out`` and
reused.

What it models, and where it differs from lbl's own simulator on purpose:

* a street grid of irregular blocks (70–160 m), the car on the right lane, 90° turns on 10 m
  arcs, stops of 3–20 s at a third of the crossings, accelerating at 1.5 m/s² and braking at
  2.5 m/s², 8–14 m/s between crossings, 2 m/s² lateral in the turns;
* poles 4.5–7 m either side of every street every 30–40 m (a tenth missing);
* one 360° roof lidar at 10 Hz, range 30 m, P_D 0.9, polar noise σ_r 0.05 m + 0.2 % of the
  range, σ_α 0.3° (the vehicle file says 0.2°), 0.3 clutter poles a scan, stamped on reception
  (+50 ms); no covariance column (the error model's covariance is used);
* wheel odometry 1.5 % slow with a yaw-rate bias of 0.15 °/s, at 50 Hz; the gyro keeps its
  bias at standstill (lbl's simulator reports a yaw rate of 0 there);
* GNSS at 10 Hz with no σ, heading or speed: a Gauss–Markov error of 1.5 m horizontal RMS
  (τ 30 s) plus multipath jumps (one every 50 s on average, N(0, 3 m) per axis, 2–10 s long).
"""

from __future__ import annotations

import json
import math
import statistics
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pyproj import Transformer

from benchmarks.battery import _fmt, _get, _lbl, _parser, _run, _seeds, figures

ROOT = Path(__file__).resolve().parents[1]
VEHICLE = ROOT / "fixtures" / "vehicle" / "poles-lidar360.xml"
ORIGIN_LAT, ORIGIN_LON = 48.137, 11.575
MOUNT_X = 1.4
LATENCY_S = 0.05
RATE_HZ = 10.0
RANGE_M = 30.0


@dataclass(frozen=True)
class Truth:
    """The car's true motion sampled at 100 Hz: (N,) arrays in the local ENU frame."""

    t_s: np.ndarray
    x_enu: np.ndarray
    y_enu: np.ndarray
    yaw_enu: np.ndarray
    speed_mps: np.ndarray
    yaw_rate_rps: np.ndarray


def street_grid(rng: np.random.Generator, n: int = 6) -> tuple[np.ndarray, np.ndarray]:
    """Crossing coordinates of an n × n grid of irregular blocks: (n,), (n,) metres."""
    xs = np.concatenate([[0.0], np.cumsum(rng.uniform(70.0, 160.0, n - 1))])
    ys = np.concatenate([[0.0], np.cumsum(rng.uniform(70.0, 160.0, n - 1))])
    return xs, ys


def random_route(
    rng: np.random.Generator, n: int, edges: int, *, cover: bool = False
) -> list[tuple[int, int]]:
    """A walk over the grid's crossings without U-turns; with ``cover`` it prefers streets not
    yet driven and ends once every street was driven (a mapping drive), at most ``edges``."""
    node, prev = (int(rng.integers(n)), int(rng.integers(n))), None
    route, seen = [node], set()
    for _ in range(edges):
        cand = [(node[0] + dx, node[1] + dy) for dx, dy in ((1, 0), (-1, 0), (0, 1), (0, -1))]
        cand = [c for c in cand if 0 <= c[0] < n and 0 <= c[1] < n and c != prev]
        fresh = [c for c in cand if frozenset((node, c)) not in seen]
        pick = fresh if cover and fresh else cand
        prev, node = node, pick[int(rng.integers(len(pick)))]
        seen.add(frozenset((prev, node)))
        route.append(node)
        if cover and len(seen) == 2 * n * (n - 1):
            break
    return route


def _fillet(pts: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """The polyline with every corner replaced by an arc: (M, 2) points 0.5 m apart and the
    curvature-limited speed's radius at each, metres."""
    out, rad = [pts[0]], [math.inf]
    for i in range(1, len(pts) - 1):
        a, b, c = pts[i - 1], pts[i], pts[i + 1]
        u, w = (b - a) / np.linalg.norm(b - a), (c - b) / np.linalg.norm(c - b)
        turn = math.atan2(u[0] * w[1] - u[1] * w[0], float(u @ w))
        if abs(turn) < 1e-6:
            out.append(b)
            rad.append(math.inf)
            continue
        d = radius * math.tan(abs(turn) / 2)
        p0 = b - u * d
        normal = np.array([-u[1], u[0]]) * math.copysign(1.0, turn)
        centre = p0 + normal * radius
        a0 = math.atan2(*(p0 - centre)[::-1])
        for k in np.linspace(0.0, 1.0, max(3, int(abs(turn) * radius / 0.5))):
            ang = a0 + k * turn
            out.append(centre + radius * np.array([math.cos(ang), math.sin(ang)]))
            rad.append(radius)
    out.append(pts[-1])
    rad.append(math.inf)
    line, r = np.array(out), np.array(rad)
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    grid = np.arange(0.0, s[-1], 0.5)
    dense = np.column_stack([np.interp(grid, s, line[:, 0]), np.interp(grid, s, line[:, 1])])
    return dense, np.interp(grid, s, np.minimum(r, 1e6))


def drive_truth(
    rng: np.random.Generator, xs: np.ndarray, ys: np.ndarray, edges: int, *, cover: bool = False
) -> Truth:
    """The car's motion along a random route, on the right lane, with stops at crossings."""
    route = random_route(rng, len(xs), edges, cover=cover)
    nodes = np.array([[xs[i], ys[j]] for i, j in route])
    line, radius = _fillet(nodes, 10.0)
    tangent = np.gradient(line, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    line = line + np.column_stack([tangent[:, 1], -tangent[:, 0]]) * 1.75  # right lane
    seg = np.linalg.norm(np.diff(line, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    node_s = [s[int(np.argmin(np.linalg.norm(line - p, axis=1)))] for p in nodes[1:-1]]
    vmax = np.minimum(np.sqrt(2.0 * radius), 14.0)
    cruise = rng.uniform(8.0, 14.0, len(nodes))
    seg_of = np.searchsorted(node_s, s)
    vmax = np.minimum(vmax, cruise[seg_of])
    stops = [ns for ns in node_s if rng.random() < 1 / 3]
    for ns in stops:
        vmax[int(np.argmin(np.abs(s - ns)))] = 0.0
    vmax[0] = vmax[-1] = 0.0
    v = vmax.copy()
    for i in range(1, len(v)):  # acceleration limit
        v[i] = min(v[i], math.sqrt(v[i - 1] ** 2 + 2 * 1.5 * seg[i - 1]))
    for i in range(len(v) - 2, -1, -1):  # braking limit
        v[i] = min(v[i], math.sqrt(v[i + 1] ** 2 + 2 * 2.5 * seg[i]))
    dt_seg = seg / np.maximum((v[1:] + v[:-1]) / 2, 0.05)
    t_at = np.concatenate([[0.0], np.cumsum(dt_seg)])
    s_at = s.copy()
    for ns in sorted(stops, reverse=True):  # dwell: stand still at the stop
        k = int(np.argmin(np.abs(s - ns)))
        t_at = np.insert(t_at, k + 1, t_at[k])
        s_at = np.insert(s_at, k + 1, s_at[k])
        t_at[k + 1 :] += rng.uniform(3.0, 20.0)
    t = np.arange(0.0, t_at[-1], 0.01)
    si = np.interp(t, t_at, s_at)
    x, y = np.interp(si, s, line[:, 0]), np.interp(si, s, line[:, 1])
    heading = np.unwrap(np.arctan2(np.gradient(line[:, 1]), np.gradient(line[:, 0])))
    yaw = np.interp(si, s, heading)
    speed = np.gradient(si, t)
    return Truth(t, x, y, yaw, speed, np.gradient(yaw, t))


def pole_map(rng: np.random.Generator, xs: np.ndarray, ys: np.ndarray) -> np.ndarray:
    """Poles beside every street: (P, 2) ENU metres."""
    poles = []
    for horizontal in (True, False):
        for a in ys if horizontal else xs:
            lo, hi = (xs[0], xs[-1]) if horizontal else (ys[0], ys[-1])
            for side in (-1.0, 1.0):
                along = lo + rng.uniform(0.0, 20.0)
                while along < hi:
                    off = a + side * rng.uniform(4.5, 7.0)
                    if rng.random() > 0.1:
                        poles.append((along, off) if horizontal else (off, along))
                    along += rng.uniform(30.0, 40.0)
    return np.asarray(poles, dtype=np.float64)


def _wrap(a: np.ndarray) -> np.ndarray:
    return np.asarray((a + np.pi) % (2 * np.pi) - np.pi, dtype=np.float64)


def write_drive(folder: Path, name: str, truth: Truth, poles: np.ndarray,
                rng: np.random.Generator) -> None:  # fmt: skip
    """The drive's plain tables (spec §5.1) in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    to_wgs = Transformer.from_crs(
        f"+proj=tmerc +lat_0={ORIGIN_LAT} +lon_0={ORIGIN_LON} +k=1 +x_0=0 +y_0=0 +ellps=WGS84",
        "EPSG:4326", always_xy=True,
    )  # fmt: skip
    t0_ns = 1_700_000_000_000_000_000

    def ns(t: np.ndarray) -> np.ndarray:
        return np.asarray(t0_ns + np.round(t * 1e9).astype(np.int64))

    def bearing(yaw: np.ndarray) -> np.ndarray:
        return np.asarray(np.degrees(np.pi / 2 - yaw) % 360.0, dtype=np.float64)

    # reference, 10 Hz
    ref = slice(None, None, 10)
    lon, lat = to_wgs.transform(truth.x_enu[ref], truth.y_enu[ref])
    _csv(
        folder / "reference.csv",
        "t_ns,lat,lon,heading_deg",
        zip(ns(truth.t_s[ref]), lat, lon, bearing(truth.yaw_enu[ref]), strict=True),
        "{},{:.9f},{:.9f},{:.4f}",
    )
    # odometry, 50 Hz: 1.5 % slow, yaw-rate bias 0.15 °/s
    odo = slice(None, None, 2)
    v = truth.speed_mps[odo] * (1 - 0.015) + rng.normal(0.0, 0.02, truth.t_s[odo].size)
    v = np.where(truth.speed_mps[odo] < 0.01, 0.0, v)
    w = truth.yaw_rate_rps[odo] + math.radians(0.15) + rng.normal(0, 0.002, v.size)
    dt = np.diff(truth.t_s[odo], prepend=truth.t_s[0])
    yaw = np.cumsum(w * dt)
    xo, yo = np.cumsum(v * np.cos(yaw) * dt), np.cumsum(v * np.sin(yaw) * dt)
    _csv(
        folder / "egomotion.csv",
        "t_ns,x,y,yaw_rad,speed_mps,yaw_rate_rps",
        zip(ns(truth.t_s[odo]), xo, yo, yaw, v, w, strict=True),
        "{},{:.4f},{:.4f},{:.6f},{:.4f},{:.6f}",
    )
    # GNSS, 10 Hz: Gauss–Markov 1.5 m horizontal RMS (τ 30 s) + multipath jumps
    tg = truth.t_s[ref]
    n, phi = tg.size, math.exp(-0.1 / 30.0)
    err = np.zeros((n, 2))
    sig = 1.5 / math.sqrt(2)
    err[0] = rng.normal(0, sig, 2)
    for k in range(1, n):
        err[k] = phi * err[k - 1] + rng.normal(0, sig * math.sqrt(1 - phi * phi), 2)
    t_jump = rng.exponential(50.0)
    while t_jump < tg[-1]:
        on = (tg >= t_jump) & (tg < t_jump + rng.uniform(2.0, 10.0))
        err[on] += rng.normal(0, 3.0, 2)
        t_jump += rng.exponential(50.0)
    err += rng.normal(0, 0.1, (n, 2))
    lon, lat = to_wgs.transform(truth.x_enu[ref] + err[:, 0], truth.y_enu[ref] + err[:, 1])
    _csv(
        folder / "gnss.csv", "t_ns,lat,lon", zip(ns(tg), lat, lon, strict=True), "{},{:.9f},{:.9f}"
    )
    # lidar, 10 Hz, measured at k/10 s, stamped on reception
    rows = []
    diam = rng.uniform(0.15, 0.4, len(poles))
    for k in range(0, truth.t_s.size, 10):
        c, s_ = math.cos(truth.yaw_enu[k]), math.sin(truth.yaw_enu[k])
        sx, sy = truth.x_enu[k] + MOUNT_X * c, truth.y_enu[k] + MOUNT_X * s_
        d = poles - (sx, sy)
        r = np.hypot(d[:, 0], d[:, 1])
        seen = np.flatnonzero((r < RANGE_M) & (rng.random(len(poles)) < 0.9))
        rr = r[seen] + rng.normal(0, 1, seen.size) * (0.05 + 0.002 * r[seen])
        aa = _wrap(np.arctan2(d[seen, 1], d[seen, 0]) - truth.yaw_enu[k])
        aa = aa + rng.normal(0, math.radians(0.3), seen.size)
        pts = [
            (ri * math.cos(ai), ri * math.sin(ai), diam[i])
            for ri, ai, i in zip(rr, aa, seen, strict=True)
        ]
        for _ in range(rng.poisson(0.3)):
            ri, ai = RANGE_M * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
            pts.append((ri * math.cos(ai), ri * math.sin(ai), rng.uniform(0.1, 0.5)))
        stamp = ns(np.array([truth.t_s[k] + LATENCY_S]))[0]
        rows += [(stamp, f"POINT ({px:.3f} {py:.3f})", dm) for px, py, dm in pts]
    _csv(
        folder / "detections.csv",
        "t_ns,sensor,kind,subtype,wkt,diameter",
        rows,
        "{},lidar360,PO,pole,{},{:.3f}",
    )
    (folder / "drive.json").write_text(
        json.dumps({"drive_id": name, "vehicle": VEHICLE.name, "weather": "dry",
                    "notes": "written by benchmarks/foreign.py, not by lbl simulate"}) + "\n",
        encoding="utf-8",
    )  # fmt: skip


def _csv(path: Path, header: str, rows: Any, fmt: str) -> None:
    with path.open("w", encoding="utf-8") as fh:
        fh.write(header + "\n")
        for row in rows:
            fh.write(fmt.format(*row) + "\n")


def table(results: list[tuple[int, dict[str, Any]]], *, throughout: bool = True) -> list[str]:
    """Markdown lines: every seed's figures after convergence (on the supported poses unless
    the map covers every street: ``throughout``), then the median and the worst."""
    cols = figures(throughout)
    if throughout:  # the gap scenarios' columns have it already
        cols.append(
            ("GNSS 99.7%", lambda r: _get(r["evaluation"], "gnss", "absolute", "q997"), True)
        )
    lines = ["| seed | " + " | ".join(c[0] for c in cols) + " |", "|---" * (len(cols) + 1) + "|"]
    runs = [{"seed": seed, "evaluation": ev} for seed, ev in results]
    for r in runs:
        lines.append(f"| {r['seed']} | " + " | ".join(_fmt(get(r)) for _l, get, _w in cols) + " |")
    cells = []
    for _label, get, larger_worse in cols:
        vals = [v for v in (get(r) for r in runs) if not math.isnan(v)]
        worst = (max(vals) if larger_worse else min(vals)) if vals else math.nan
        cells.append(f"{_fmt(statistics.median(vals)) if vals else '–'} / {_fmt(worst)}")
    return [*lines, "| median / worst | " + " | ".join(cells) + " |"]


def main(argv: list[str]) -> int:
    """``python -m benchmarks foreign [options] [-- extra lbl localise options]``."""
    ap, argv, extra = _parser("python -m benchmarks foreign", __doc__, argv)
    ap.add_argument("--out", type=Path, default=Path("/tmp/lbl-foreign"))
    ap.add_argument("--world-seed", type=int, default=7)
    ap.add_argument(
        "--map-streets", type=int, default=0, help="map a walk of this many streets (0: all)"
    )
    args = ap.parse_args(argv)
    seeds = _seeds(args.seeds)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    log = out / "log.txt"
    lbl, cfg = _lbl(), ["--config", str(VEHICLE)]
    world = np.random.default_rng(args.world_seed)
    xs, ys = street_grid(world)
    poles = pole_map(world, xs, ys)
    lmap = out / "map.gpkg"
    if not lmap.is_file():
        partial = args.map_streets > 0
        truth = drive_truth(world, xs, ys, args.map_streets or 400, cover=not partial)
        write_drive(out / "mapping", "foreign-mapping", truth, poles, world)
        _run([*lbl, "ingest", str(out / "mapping"), *cfg, "-o", str(out / "mapping.drive")], log)
        _run([*lbl, "map", str(out / "mapping.drive"), *cfg, "-o", str(lmap)], log)
    rows = []
    for seed in seeds:
        rng = np.random.default_rng(1000 + seed)
        folder = out / f"seed{seed}"
        if not (folder / "loc.drive").is_file():
            write_drive(folder / "drive", f"foreign-{seed}", drive_truth(rng, xs, ys, 40), poles,
                        rng)  # fmt: skip
            _run([*lbl, "ingest", str(folder / "drive"), *cfg, "-o", str(folder / "loc.drive")],
                 log)  # fmt: skip
        text = _run([*lbl, "localise", str(folder / "loc.drive"), *cfg, "--map", str(lmap),
                     "--seed", str(seed), "-o", str(folder / "poses.csv"), "--json", *extra],
                    log)  # fmt: skip
        ev = json.loads(text)["evaluation"]
        rows.append((seed, ev))
        (folder / "result.json").write_text(json.dumps(ev, indent=1) + "\n", encoding="utf-8")
        print(f"seed {seed}: mean {ev['lbl']['after_convergence']['absolute']['mean']:.3f} m",
              file=sys.stderr, flush=True)  # fmt: skip
    print("\n".join(table(rows, throughout=args.map_streets == 0)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main(sys.argv[1:]))
