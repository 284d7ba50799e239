"""Speed of the particle filter (spec §7) and of the whole localisation.

1. Wall time of one PLM step (motion model + sensor model + weights + resampling) for 200,
   1000, 5000 and 20000 particles on one scene of a procedural road (≈10 observations).
2. The same with 1000 particles for map sections of 50 … 2000 landmarks, beside a naive
   sensor model that compares every particle's observations with *every* landmark of the
   section (O(F·N·M), the reference distance functions of ``lbl.distances``), with the ratio and
   the largest difference of the two log likelihoods.
3. The real-time factor of ``localise`` with 1000 particles over a drive simulated by
   ``lbl.simulation`` (map from a first drive of the same world, localisation on a second one),
   with the shares of the TFM and the PLM. ``LBL_BENCH_KM`` sets the road length (default 2 km;
   the acceptance figure uses 20).
"""

from __future__ import annotations

import dataclasses
import math
import os
import time

import numpy as np

from lbl.config import CovarianceMode, PlmConfig
from lbl.distances import dl_distance_sq, pl_observation_distance_sq, po_distance_sq
from lbl.frames import rotate_cov, se2_apply, se2_apply_inverse
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.mapindex import MapIndex, MapSection
from lbl.plm import (
    GnssFix,
    Observations,
    ParticleFilter,
    PlmOptions,
    sog_log_likelihood,
    union_probability,
)


def _lm(kind: Kind, subtype: str, xy: object, cov: object, **kw: object) -> Landmark:
    return Landmark(kind, subtype, np.asarray(xy, float), np.asarray(cov, float), **kw)  # type: ignore[arg-type]


def _scene(extra: int, rng: np.random.Generator) -> tuple[LandmarkMap, Observations, np.ndarray]:
    """A straight road with dashes every 9 m, two edge lines, poles every 25 m, plus ``extra``
    random landmarks within 60 m; the observations a car at the origin sees (VRF)."""
    rows: dict[Kind, list[Landmark]] = {k: [] for k in Kind}
    cov = np.eye(2) * 0.05**2
    for x in np.arange(-60.0, 60.0, 9.0):
        rows[Kind.DL].append(
            _lm(Kind.DL, "dashed", [[x, 1.75], [x + 3, 1.75]], [cov, cov], level=Level.MAP)
        )
    for y in (-1.75, 5.25):
        xs = np.arange(-60.0, 61.0, 2.0)
        pts = np.column_stack([xs, np.full(xs.size, y)])
        rows[Kind.PL].append(
            _lm(Kind.PL, "solid", pts, np.tile(cov, (xs.size, 1, 1)), level=Level.MAP)
        )
    for x in np.arange(-55.0, 60.0, 25.0):
        rows[Kind.PO].append(_lm(Kind.PO, "pole", [[x, -4.0]], [cov], level=Level.MAP))
    for _ in range(extra):
        kind = Kind(rng.choice(["PO", "DL", "PL"], p=[0.3, 0.5, 0.2]))
        r, a = 60.0 * math.sqrt(rng.random()), rng.uniform(-math.pi, math.pi)
        c = np.array([r * math.cos(a), r * math.sin(a)])
        if kind is Kind.PO:
            rows[kind].append(_lm(kind, "pole", [c], [cov], level=Level.MAP))
        else:
            n = 2 if kind is Kind.DL else 6
            d = rng.uniform(-math.pi, math.pi)
            pts = c + np.outer(np.arange(n), [2.0 * math.cos(d), 2.0 * math.sin(d)])
            rows[kind].append(_lm(kind, "x", pts, np.tile(cov, (n, 1, 1)), level=Level.MAP))
    tables = {k: LandmarkTable.from_landmarks(k, v, level=Level.MAP) for k, v in rows.items()}
    lmap = LandmarkMap(tables, MapMetadata(8.4, 49.0))
    truth = np.array([0.0, 0.0, 0.0])
    ocov = np.eye(2) * 0.15**2
    obs_rows: dict[Kind, list[Landmark]] = {k: [] for k in Kind}
    for lm in rows[Kind.DL][:20]:
        if -10 <= lm.xy[0, 0] <= 25:
            xy = se2_apply_inverse(truth, lm.xy) + rng.normal(0, 0.05, (2, 2))
            obs_rows[Kind.DL].append(_lm(Kind.DL, "dashed", xy, [ocov, ocov], belief=9))
    for lm in rows[Kind.PO][:6]:
        if -10 <= lm.xy[0, 0] <= 25:
            xy = lm.xy + rng.normal(0, 0.05, (1, 2))
            obs_rows[Kind.PO].append(_lm(Kind.PO, "pole", xy, [ocov], belief=9))
    xs = np.arange(-7.0, 10.1, 1.0)
    line = np.column_stack([xs, np.full(xs.size, -1.75)]) + rng.normal(0, 0.03, (xs.size, 2))
    obs_rows[Kind.PL].append(_lm(Kind.PL, "solid", line, np.tile(ocov, (xs.size, 1, 1)), belief=9))
    tracks = {k: LandmarkTable.from_landmarks(k, v) for k, v in obs_rows.items()}
    return lmap, Observations.from_tracks(tracks, min_llr=0.0), truth


def _naive(
    poses: np.ndarray, obs: Observations, sec: MapSection, lmap: LandmarkMap, nu: float
) -> np.ndarray:
    """ln ω_f over every (observation, section landmark) pair, vectorised over particles."""
    f = poses.shape[0]
    mode = CovarianceMode.TRACK
    terms: list[np.ndarray] = []
    if sec.po_xy.shape[0]:
        m = se2_apply_inverse(poses[:, None, :], sec.po_xy[None])  # (F, M, 2)
        for i in range(obs.po_xy.shape[0]):
            z = np.broadcast_to(obs.po_xy[i], m.shape)
            c = np.broadcast_to(obs.po_cov[i], (*m.shape[:2], 2, 2))
            r2 = po_distance_sq(
                z.reshape(-1, 2), m.reshape(-1, 2), c.reshape(-1, 2, 2), c.reshape(-1, 2, 2), mode
            )
            terms.append(np.exp(-0.5 * r2.reshape(f, -1)))
    if sec.dl_ends.shape[0]:
        m = se2_apply_inverse(poses[:, None, None, :], sec.dl_ends[None])  # (F, M, 2, 2)
        mm = m.reshape(-1, 2, 2)
        for i in range(obs.dl_ends.shape[0]):
            z = np.broadcast_to(obs.dl_ends[i], mm.shape)
            c = np.broadcast_to(obs.dl_cov[i], (mm.shape[0], 2, 2, 2))
            r2, _ = dl_distance_sq(z, mm, c, c, mode)
            terms.append(np.exp(-0.5 * r2.reshape(f, -1)))
    pl = lmap[Kind.PL]
    for o in range(len(obs.pl_weight)):
        lo, hi = obs.pl_offsets[o], obs.pl_offsets[o + 1]
        xy = se2_apply(poses[:, None, :], obs.pl_xy[lo:hi][None])  # (F, n, 2)
        cov = rotate_cov(np.broadcast_to(obs.pl_cov[lo:hi], (f, hi - lo, 2, 2)), poses[:, None, 2])
        r2 = np.column_stack(
            [pl_observation_distance_sq(xy, cov, pl.vertices(int(j))) for j in sec.rows[Kind.PL]]
        )
        terms.append(np.exp(-0.5 * r2))
    out = np.zeros(f)
    for p in terms:
        out += np.log(np.maximum(union_probability(p), nu))
    return out


def _filter(lmap: LandmarkMap, n: int, truth: np.ndarray) -> ParticleFilter:
    cfg = dataclasses.replace(PlmConfig(), f_min=n, f_max=n)
    pf = ParticleFilter(MapIndex(lmap), cfg, np.random.default_rng(1), PlmOptions())
    pf.initialise(GnssFix(truth, 0.4, math.radians(1.0)))
    return pf


def _step_time(pf: ParticleFilter, obs: Observations, fix: GnssFix, reps: int) -> tuple[float, int]:
    pf.predict(np.array([1.4, 0.0, 0.0]))
    step = pf.update(0, obs, fix, 14.0)
    t0 = time.perf_counter()
    for _ in range(reps):
        pf.predict(np.array([0.0, 0.0, 0.0]))
        step = pf.update(0, obs, fix, 14.0)
    return (time.perf_counter() - t0) / reps, step.pairs


def _particles(lines: list[str]) -> None:
    rng = np.random.default_rng(0)
    lmap, obs, truth = _scene(0, rng)
    fix = GnssFix(truth, 1.5, math.radians(2.0))
    lines.append(f"PLM step, {obs.n} observations, {len(lmap)} map landmarks within 60 m:")
    for n in (200, 1000, 5000, 20000):
        dt, pairs = _step_time(_filter(lmap, n, truth), obs, fix, reps=max(3, 4000 // n))
        lines.append(f"  F = {n:>6}: {dt * 1e3:8.2f} ms per step ({pairs} pairs per particle)")


def _sections(lines: list[str]) -> None:
    lines.append("PLM step with 1000 particles vs a naive O(F·N·M) sensor model:")
    for m in (50, 100, 250, 500, 1000, 2000):
        rng = np.random.default_rng(m)
        lmap, obs, truth = _scene(max(m - 45, 0), rng)
        pf = _filter(lmap, 1000, truth)
        fix = GnssFix(truth, 1.5, math.radians(2.0))
        dt, pairs = _step_time(pf, obs, fix, reps=5)
        sec = pf.index.section(truth[:2], 60.0)
        opt = PlmOptions(covariance=CovarianceMode.TRACK)  # the naive model's covariance
        t0 = time.perf_counter()
        fast = sog_log_likelihood(
            pf.poses, obs, sec, nu=1e-3, options=opt, center=truth, index=pf.index
        )
        t_fast = time.perf_counter() - t0
        t0 = time.perf_counter()
        naive = _naive(pf.poses, obs, sec, lmap, 1e-3)
        t_naive = time.perf_counter() - t0
        diff_all = np.abs(fast.log_likelihood - naive)
        heavy = naive >= naive.max() - 10.0  # particles with weight ≥ e⁻¹⁰ of the best
        diff = float(np.max(diff_all[heavy]))
        lines.append(
            f"  section {len(sec):>5} landmarks: step {dt * 1e3:7.2f} ms; sensor model "
            f"{t_fast * 1e3:7.2f} ms vs naive {t_naive * 1e3:8.1f} ms = {t_naive / t_fast:6.1f}× "
            f"({pairs} vs {obs.n * len(sec)} pairs; max |Δ ln ω| {diff:.1e} where weights "
            f"count, {float(diff_all.max()):.1e} at the ν floor)"
        )


def _full_drive(lines: list[str]) -> None:
    from formats.vehicle_config import default_vehicle_config
    from lbl.localisation import localise
    from lbl.mapping import build_map
    from lbl.simulation.drive import simulate
    from lbl.simulation.params import SimParams
    from lbl.simulation.world import generate_world

    km = float(os.environ.get("LBL_BENCH_KM", "2"))
    params = SimParams()
    world = generate_world(
        dataclasses.replace(params.world, length_km=km), np.random.default_rng(1)
    )
    cfg = default_vehicle_config()
    t0 = time.perf_counter()
    first = simulate(world.map, world.route, cfg, params, np.random.default_rng(1)).drive
    second = simulate(world.map, world.route, cfg, params, np.random.default_rng(2)).drive
    t_sim = time.perf_counter() - t0
    t0 = time.perf_counter()
    lmap = build_map(first, cfg).map
    t_map = time.perf_counter() - t0
    cfg1000 = dataclasses.replace(cfg, plm=dataclasses.replace(cfg.plm, f_min=1000, f_max=1000))
    res = localise(second, lmap, cfg1000, rng=np.random.default_rng(3))
    tm = res.timing_s
    drive_s = res.duration_s
    lines.append(
        f"full drive (lbl.simulation, {km:g} km procedural road, lidar + 4 fisheyes; map from a "
        f"first drive, {len(lmap)} landmarks; simulate {t_sim:.0f} s, map {t_map:.0f} s):"
    )
    lines.append(
        f"  localise with 1000 particles: {drive_s:.0f} s of drive in {tm['total']:.1f} s wall "
        f"= {drive_s / tm['total']:.1f}× real time (TFM {tm['tfm']:.1f} s = "
        f"{drive_s / max(tm['tfm'], 1e-9):.1f}×, PLM {tm['plm']:.1f} s = "
        f"{drive_s / max(tm['plm'], 1e-9):.1f}×; {len(res)} steps, "
        f"{tm['plm'] / max(len(res), 1) * 1e3:.2f} ms per PLM step)"
    )


def run() -> list[str]:
    """The benchmark's report lines."""
    lines: list[str] = []
    _particles(lines)
    _sections(lines)
    _full_drive(lines)
    return lines


if __name__ == "__main__":
    for line in run():
        print(line)
