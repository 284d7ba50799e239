"""Motion sources from the true trajectory: reference, single-point GNSS, odometry (spec §4.1).

* **reference** — the truth at the reference rate plus a slow Gauss–Markov error (2 cm,
  0.015°): a post-processed INS solution;
* **GNSS** — fixes at 10 Hz; position error = first-order Gauss–Markov per axis (horizontal RMS
  ``sigma_m``, correlation time ``tau_s``) + white noise + multipath jumps (Poisson in time,
  more often in town; a constant offset of a few metres for a few seconds) + outages (no fixes);
  speed with Doppler noise and course over ground (heading) with noise σ_v / v, NaN when slow;
  optional output latency and stamp jitter;
* **ego-motion** — speed and yaw rate at 100 Hz with a scale error (too slow), a yaw-rate bias
  with a random walk and white noise, zero at standstill, integrated into the OCCS frame that
  starts at the first pose (0, 0, 0); it drifts.

Every function is pure: arrays and a generator in, arrays out; WGS84 conversion happens in
:mod:`lbl.simulation.drive` with the map's local frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.signal import lfilter

from lbl.frames import FloatArray, wrap_angle
from lbl.landmarks import IntArray
from lbl.simulation.params import EgoMotionParams, GnssParams, ReferenceParams
from lbl.simulation.trajectory import Trajectory

BoolArray = NDArray[np.bool_]

__all__ = [
    "GnssSim",
    "OdometrySim",
    "ReferenceSim",
    "gauss_markov",
    "simulate_egomotion",
    "simulate_gnss",
    "simulate_reference",
]


def gauss_markov(
    n: int, dt_s: float, sigma: float, tau_s: float, rng: np.random.Generator, *, dims: int = 1
) -> FloatArray:
    """A stationary first-order Gauss–Markov process (discrete AR(1)) sampled every ``dt_s``.

    x_k = φ x_{k−1} + w_k, φ = exp(−dt/τ), Var w = σ²(1 − φ²), x_0 ~ N(0, σ²).

    Args:
        n: number of samples.
        dt_s: sample spacing, seconds.
        sigma: stationary standard deviation.
        tau_s: correlation time, seconds.
        rng: random generator.
        dims: independent components.

    Returns:
        (n, dims) samples.
    """
    if n == 0:
        return np.zeros((0, dims))
    phi = float(np.exp(-dt_s / tau_s))
    w = rng.standard_normal((n, dims)) * sigma * np.sqrt(1.0 - phi * phi)
    x0 = rng.standard_normal(dims) * sigma
    w[0] = x0
    out = lfilter([1.0], [1.0, -phi], w, axis=0)
    return np.asarray(out, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Reference


@dataclass(frozen=True, eq=False)
class ReferenceSim:
    """Simulated reference: stamps, noisy ENU poses, and the error added."""

    t_ns: IntArray
    pose_enu: FloatArray
    error: FloatArray


def simulate_reference(
    traj: Trajectory, p: ReferenceParams, rng: np.random.Generator
) -> ReferenceSim:
    """The reference stream: the truth resampled at ``p.rate_hz`` plus a slow error."""
    period = round(1e9 / p.rate_hz)
    t = np.arange(traj.t_ns[0], traj.t_ns[-1] + 1, period, dtype=np.int64)
    truth = traj.at(t)
    dt = period / 1e9
    err_xy = gauss_markov(t.shape[0], dt, p.sigma_m, p.tau_s, rng, dims=2)
    err_yaw = gauss_markov(t.shape[0], dt, np.radians(p.sigma_yaw_deg), p.tau_s, rng)[:, 0]
    err = np.column_stack([err_xy, err_yaw])
    pose = truth + err
    pose[:, 2] = wrap_angle(pose[:, 2])
    return ReferenceSim(t, pose, err)


# --------------------------------------------------------------------------------------------
# GNSS


@dataclass(frozen=True, eq=False)
class GnssSim:
    """Simulated GNSS fixes in ENU, with the truth of every error term.

    Attributes:
        t_ns: (M,) fix stamps (outages removed).
        xy_enu: (M, 2) fix positions, metres.
        speed_mps: (M,) reported speed.
        yaw_rad: (M,) course over ground (ENU yaw), NaN when slow.
        sigma_m: (M,) reported σ (NaN if not reported).
        error_enu: (M, 2) total position error, metres (fix − truth at the fix stamp).
        multipath_enu: (M, 2) the multipath part of it, metres.
        multipath: (K, 4) events: start (s since t0), duration (s), east, north offset (m).
        outages: (J, 2) outages: start (s since t0), duration (s).
    """

    t_ns: IntArray
    xy_enu: FloatArray
    speed_mps: FloatArray
    yaw_rad: FloatArray
    sigma_m: FloatArray
    error_enu: FloatArray
    multipath_enu: FloatArray
    multipath: FloatArray
    outages: FloatArray


def _poisson_events(
    t_end_s: float, rate_per_h: FloatArray | float, t_grid_s: FloatArray, rng: np.random.Generator
) -> FloatArray:
    """Event times of an inhomogeneous Poisson process by thinning (rate given on a grid)."""
    rate = np.broadcast_to(np.asarray(rate_per_h, dtype=np.float64), t_grid_s.shape)
    peak = float(rate.max()) if rate.size else 0.0
    if peak <= 0.0 or t_end_s <= 0.0:
        return np.zeros(0)
    k = rng.poisson(peak * t_end_s / 3600.0)
    cand = np.sort(rng.uniform(0.0, t_end_s, k))
    local = np.interp(cand, t_grid_s, rate)
    return cand[rng.random(k) < local / peak]


def _multipath(
    traj: Trajectory, rel_s: FloatArray, p: GnssParams, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    grid = (traj.t_ns - traj.t_ns[0]) / 1e9
    rate = np.where(traj.urban, p.multipath_per_h_urban, p.multipath_per_h_rural)
    starts = _poisson_events(float(grid[-1]), rate, grid, rng)
    dur = rng.uniform(p.multipath_duration_s[0], p.multipath_duration_s[1], starts.shape[0])
    mag = rng.uniform(p.multipath_jump_m[0], p.multipath_jump_m[1], starts.shape[0])
    ang = rng.uniform(-np.pi, np.pi, starts.shape[0])
    events = np.column_stack([starts, dur, mag * np.cos(ang), mag * np.sin(ang)])
    off = np.zeros((rel_s.shape[0], 2))
    lo = np.searchsorted(rel_s, events[:, 0], side="left")
    hi = np.searchsorted(rel_s, events[:, 0] + events[:, 1], side="left")
    for a, b, ex, ey in zip(lo, hi, events[:, 2], events[:, 3], strict=True):
        off[a:b] += (ex, ey)
    return off, events


def _scheduled_offsets(
    rel_s: FloatArray, windows: tuple[tuple[float, float, float, float], ...]
) -> FloatArray:
    """(M, 2) the constant offsets of ``GnssParams.offset_windows`` at fix times ``rel_s``."""
    off = np.zeros((rel_s.shape[0], 2))
    for start, duration, east, north in windows:
        inside = (rel_s >= start) & (rel_s < start + duration)
        off[inside] += (east, north)
    return off


def _outages(t_end_s: float, p: GnssParams, rng: np.random.Generator) -> FloatArray:
    starts: FloatArray = _poisson_events(t_end_s, p.outages_per_h, np.array([0.0, t_end_s]), rng)
    dur = np.asarray(
        rng.uniform(p.outage_duration_s[0], p.outage_duration_s[1], starts.shape[0]),
        dtype=np.float64,
    )
    keep = starts >= 10.0  # the receiver has a fix when the drive starts
    return np.column_stack([starts[keep], dur[keep]]).reshape(-1, 2)


def simulate_gnss(traj: Trajectory, p: GnssParams, rng: np.random.Generator) -> GnssSim:
    """GNSS fixes along a trajectory (see the module docstring for the error model)."""
    period = round(1e9 / p.rate_hz)
    phase = int(rng.integers(0, period))
    t_nom = np.arange(traj.t_ns[0] + phase, traj.t_ns[-1] + 1, period, dtype=np.int64)
    n = t_nom.shape[0]
    jitter = np.round(rng.standard_normal(n) * p.stamp_jitter_s * 1e9).astype(np.int64)
    valid = t_nom - round(p.latency_s * 1e9)  # the instant the fix describes
    stamp = t_nom + jitter
    truth = traj.at(valid)
    dt = period / 1e9
    gm = gauss_markov(n, dt, p.sigma_m / np.sqrt(2.0), p.tau_s, rng, dims=2)
    white = rng.standard_normal((n, 2)) * p.white_sigma_m
    rel = (t_nom - traj.t_ns[0]) / 1e9
    mp, events = _multipath(traj, rel, p, rng)
    xy = truth[:, :2] + gm + white + mp + _scheduled_offsets(rel, p.offset_windows)
    t_rel = (traj.t_ns - traj.t_ns[0]).astype(np.float64)
    v = np.interp((valid - traj.t_ns[0]).astype(np.float64), t_rel, traj.speed_mps)
    speed = np.maximum(v + rng.standard_normal(n) * p.speed_sigma_mps, 0.0)
    cog_sigma = np.arctan2(p.speed_sigma_mps, np.maximum(v, 1e-3))
    yaw = wrap_angle(truth[:, 2] + rng.standard_normal(n) * cog_sigma)
    yaw = np.where(v >= p.heading_min_speed_mps, yaw, np.nan)
    outages = _outages(float(rel[-1]) if n else 0.0, p, rng)
    if p.outage_windows_s:
        outages = np.concatenate([outages, np.asarray(p.outage_windows_s, dtype=np.float64)])
    keep = np.ones(n, dtype=bool)
    lo = np.searchsorted(rel, outages[:, 0], side="left")
    hi = np.searchsorted(rel, outages[:, 0] + outages[:, 1], side="left")
    for a, b in zip(lo, hi, strict=True):
        keep[a:b] = False
    order = np.argsort(stamp[keep], kind="stable")
    truth_at_stamp = traj.at(stamp)[:, :2]
    sel = np.flatnonzero(keep)[order]
    sigma = np.full(n, p.sigma_m if p.report_sigma else np.nan)
    return GnssSim(
        t_ns=stamp[sel],
        xy_enu=xy[sel],
        speed_mps=speed[sel],
        yaw_rad=yaw[sel],
        sigma_m=sigma[sel],
        error_enu=(xy - truth_at_stamp)[sel],
        multipath_enu=mp[sel],
        multipath=events,
        outages=outages,
    )


# --------------------------------------------------------------------------------------------
# Ego-motion


@dataclass(frozen=True, eq=False)
class OdometrySim:
    """Simulated odometry: stamps, OCCS poses, measured speed and yaw rate, the yaw-rate bias."""

    t_ns: IntArray
    pose_occs: FloatArray
    speed_mps: FloatArray
    yaw_rate_rps: FloatArray
    bias_rps: FloatArray


def simulate_egomotion(
    traj: Trajectory, p: EgoMotionParams, rng: np.random.Generator
) -> OdometrySim:
    """Odometry integrated from noisy, biased, scaled speed and yaw rate (drifts)."""
    period = round(1e9 / p.rate_hz)
    t = np.arange(traj.t_ns[0], traj.t_ns[-1] + 1, period, dtype=np.int64)
    n = t.shape[0]
    rel = (t - traj.t_ns[0]).astype(np.float64)
    t_rel = (traj.t_ns - traj.t_ns[0]).astype(np.float64)
    v = np.interp(rel, t_rel, traj.speed_mps)
    w = np.interp(rel, t_rel, traj.yaw_rate_rps)
    dt = period / 1e9
    walk = np.cumsum(rng.standard_normal(n)) * np.radians(p.yaw_rate_walk_dps) * np.sqrt(dt)
    bias = np.radians(p.yaw_rate_bias_dps) + walk
    v_m = v * (1.0 + p.speed_scale) + rng.standard_normal(n) * p.speed_sigma_mps
    w_m = w + bias + rng.standard_normal(n) * np.radians(p.yaw_rate_sigma_dps)
    still = v < p.standstill_mps
    v_m = np.where(still, 0.0, np.maximum(v_m, 0.0))
    w_m = np.where(still, 0.0, w_m)
    dpsi = 0.5 * (w_m[1:] + w_m[:-1]) * dt
    psi = np.concatenate([[0.0], np.cumsum(dpsi)])
    ds = 0.5 * (v_m[1:] + v_m[:-1]) * dt
    mid = 0.5 * (psi[1:] + psi[:-1])
    x = np.concatenate([[0.0], np.cumsum(ds * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(ds * np.sin(mid))])
    return OdometrySim(t, np.column_stack([x, y, wrap_angle(psi)]), v_m, w_m, bias)
