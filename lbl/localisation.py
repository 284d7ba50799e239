"""The localisation phase (spec §1, §6, §7): TFM on ego-motion → PLM in a map → poses.

The drive is replayed on a clock at ``rate_hz``. At every clock tick t the data a car would have
received by then are used: the TFM has processed every sensor cycle whose measurement time is at
most τ = t − (largest sensor latency), so the environment model (level 2) is complete up to τ;
the PLM moves its particles by the ego-motion since the previous τ, weighs them with the tracks
in VRF_τ and the latest GNSS fix (moved to τ with the odometry), and outputs Υ_τ with the TFM
stamp τ. The pose is also predicted to "now" — the newest ego-motion stamp ≤ t — with the
odometry since τ (spec §7 step 7, beyond).

Ego-motion is corrected for its speed error with the GNSS speed (spec §4.1, diss. §3.1.3): a
scale factor over a trailing window of driven distance (the first window's at the start). GNSS
without a heading gets one from the course over ground, aligned with the odometry over the last
≥ 15 m. A GNSS receiver's output latency (beyond the spec) is given, or found from the drive by
aligning the fixes with the odometry (:func:`estimate_gnss_latency`).

Optionally the TFM's confirmed tracks are written into a map on the way, placed with the PLM
poses as the global pose (the basis of future map updates).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
from numpy.typing import NDArray

from lbl import __version__
from lbl.compare import reproject_map
from lbl.config import VehicleConfig
from lbl.drive import Drive, EgoMotion, GnssTrack
from lbl.errors import LocalisationError
from lbl.frames import (
    FloatArray,
    LocalFrame,
    bearing_to_yaw,
    se2_apply_inverse,
    se2_compose_scalar,
    wgs84_to_ecef,
    wrap_angle,
    wrap_angle_scalar,
    yaw_to_bearing,
)
from lbl.landmarks import IntArray, Kind, LandmarkMap, MapMetadata, TrackArrays
from lbl.mapindex import MapIndex
from lbl.mapping import egomotion_buffer, place_tracks
from lbl.motion import (
    MotionBuffer,
    moving_time_s,
    without_standstill_turns,
    without_yaw_rate_bias,
    yaw_rate_bias,
)
from lbl.plm import (
    HEADING_MIN_SPEED_MPS,
    GnssFix,
    Observations,
    ParticleFilter,
    PlmOptions,
    PlmStep,
)
from lbl.sml import prepare_cycles
from lbl.sprt import SprtThresholds
from lbl.tfm import TfmStats, TrackingModel

__all__ = [
    "LatencyEstimate",
    "LocalisationResult",
    "corrected_egomotion",
    "estimate_gnss_latency",
    "gnss_headings",
    "localise",
    "odometry_scale",
]

BoolArray = NDArray[np.bool_]

#: Ratios of GNSS to odometry distance outside this range are not believed.
SCALE_LIMITS = (0.8, 1.25)
#: The speed scale needs this much driven distance in its window, metres.
SCALE_MIN_DISTANCE_M = 20.0
#: Without reported speeds the scale is taken from chords between fixes (:func:`_chord_scale`),
#: over a window this many times longer: a 15 m chord's ratio has ~2 % of noise from a
#: single-point receiver's error (its change over the chord's 1–2 s, ~0.3 m), the window of a
#: Doppler speed ~0.1 %; four times the window halves the scale's error (±1 % at 10 m/s).
CHORD_WINDOW_FACTOR = 4.0
#: … and counts once its chords end over this much driving: ~7 independent 15 m chords with
#: 2–3 % of noise each give the scale to ~1 %, metres.
CHORD_SCALE_MIN_SPAN_M = 100.0
#: Intervals between GNSS fixes longer than this (outages) do not enter the speed scale, at
#: least, seconds (a slower receiver: 2.5 of its median intervals).
MAX_SCALE_GAP_S = 1.0
#: Course over ground: chord length and longest time span, metres and seconds.
COG_CHORD_M = 15.0
COG_MAX_SPAN_S = 10.0
#: … and the median that makes it robust: over the chords of the last this many metres driven
#: (at most this many seconds), once they span the least distance. The chord's angle to the
#: odometry changes only as slowly as the gyro drifts, but a multipath jump turns the chords
#: across its two edges (3 m across a 15 m chord: 11°) for 15 m of driving each: within 90 m
#: of chords they are a minority. 60 s and 45 m give a course down to 0.75 m/s on average (in
#: stop-and-go traffic; the odometry the angle is taken to does not turn while the car stands).
COG_MEDIAN_M = 90.0
COG_MEDIAN_MIN_M = 45.0
COG_MEDIAN_MAX_S = 60.0
#: The median is taken afresh at most this often and held between, seconds (the angle drifts
#: with the gyro's bias: a tenth of a degree a second at most).
COG_MEDIAN_EVERY_S = 0.5
#: GNSS latency estimate: window length and largest lag, seconds; the share of the zero-lag
#: alignment residual a lag must remove to be believed; fixes per window and their least
#: spread (Σ squared distance from their mean, m²) for the window to count.
LATENCY_WINDOW_S = 20.0
LATENCY_MAX_S = 0.5
LATENCY_MIN_REDUCTION = 0.10
#: … and at least this much of it in metres (a perfect drive fits every lag to within µm).
LATENCY_MIN_GAIN_M = 0.01
LATENCY_MIN_FIXES = 20
LATENCY_MIN_SPREAD_M2 = 100.0
#: … and it must fit better in at least this share of the windows whose RMS residual it
#: changes by more than :data:`LATENCY_WINDOW_CHANGE` (relative): a GNSS error correlated over
#: tens of seconds can mimic a lag in one bend, but not the same lag in every bend.
LATENCY_MIN_AGREEMENT = 0.65  # two of three
LATENCY_WINDOW_CHANGE = 0.02
#: The time the first sample of a :class:`YawDrift` stands for (one step at 10 Hz), seconds.
YAW_DRIFT_SAMPLE_S = 0.1
#: A step teaches the yaw drift only if the cloud explains this many observations (one
#: landmark fixes the position, two the heading).
YAW_DRIFT_MIN_EXPLAINED = 2.0
#: A map whose ENU origin lies farther than this from the drive is re-projected into a frame at
#: the drive: a tangent plane thousands of kilometres away distorts (and past ~10,000 km folds)
#: the drive's coordinates, metres.
FAR_ORIGIN_M = 50_000.0


def _trailing_median_angle(
    t_ns: NDArray[np.int64], path_m: FloatArray, angle: FloatArray, valid: BoolArray
) -> FloatArray:
    """(N,) the median of the valid angles (radians) over the last :data:`COG_MEDIAN_M` of the
    path (``path_m``, metres driven at every stamp; at most :data:`COG_MEDIAN_MAX_S`), taken
    around each stamp's own angle (angles wrap); NaN where the valid ones span less than
    :data:`COG_MEDIAN_MIN_M`."""
    out = np.full(angle.shape[0], np.nan)
    idx = np.flatnonzero(valid)
    if idx.size == 0:
        return out
    tv, pv, av = t_ns[idx], path_m[idx], angle[idx]
    lo = np.maximum(
        np.searchsorted(pv, path_m - COG_MEDIAN_M, side="left"),
        np.searchsorted(tv, t_ns - int(COG_MEDIAN_MAX_S * 1e9), side="left"),
    )
    hi = np.searchsorted(tv, t_ns, side="right")
    every_ns, last_ns, last = int(COG_MEDIAN_EVERY_S * 1e9), None, math.nan
    for i in idx:
        if last_ns is None or t_ns[i] - last_ns >= every_ns:
            a, b = int(lo[i]), int(hi[i])
            last_ns, last = int(t_ns[i]), math.nan
            if b > a and pv[b - 1] - pv[a] >= COG_MEDIAN_MIN_M:
                last = angle[i] + float(np.median(wrap_angle(av[a:b] - angle[i])))
        out[i] = last
    return np.asarray(wrap_angle(out), dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Motion inputs


def odometry_scale(
    ego: MotionBuffer,
    gnss: GnssTrack,
    gnss_xy_enu: FloatArray,
    *,
    window_s: float,
    min_speed_mps: float = 2.0,
    max_gap_s: float | None = None,
) -> FloatArray:
    """Speed-scale factor of the odometry from GNSS (spec §4.1, diss. §3.1.3).

    Over a trailing window, the distance the GNSS says was driven (its speed × time, or the
    distance between fixes where it reports no speed) divided by the odometry's path length
    over the same intervals, counting only intervals driven faster than ``min_speed_mps``.
    Intervals longer than ``max_gap_s`` (GNSS outages) do not count: neither one speed × the
    gap nor the chord across it is the distance driven while the car sped up, slowed down or
    turned. The factor is causal once the first ``window_s`` have passed; before, every stamp
    takes the factor of that first window (a look-ahead of at most ``window_s`` at the start
    of a drive, where a trailing window would still hold the odometry's raw speed). When fewer
    than half the fixes report a speed, the distance between consecutive fixes is not used:
    :func:`_chord_scale` compares 15 m chords over a window :data:`CHORD_WINDOW_FACTOR` times
    longer (and so looks that much further ahead at the start).

    Args:
        ego: the raw odometry poses.
        gnss: the fixes.
        gnss_xy_enu: (N, 2) the fixes in ENU, metres.
        window_s: length of the trailing window, seconds.
        min_speed_mps: intervals slower than this are ignored.
        max_gap_s: intervals between fixes longer than this are ignored, seconds (default:
            :data:`MAX_SCALE_GAP_S` or 2.5 median fix intervals, whichever is longer).

    Returns:
        (M,) the factor at every ego-motion stamp (1 until enough distance was driven).
    """
    out = np.ones(ego.t_ns.shape[0])
    n = len(gnss)
    if n < 2:
        return out
    t = gnss.t_ns
    dt = np.diff(t) * 1e-9
    if max_gap_s is None:
        max_gap_s = max(MAX_SCALE_GAP_S, 2.5 * float(np.median(dt)))
    if np.isfinite(gnss.speed_mps[1:]).mean() < 0.5:
        window = CHORD_WINDOW_FACTOR * window_s
        held = _chord_scale(
            ego, t, gnss_xy_enu, window_s=window, min_speed_mps=min_speed_mps, max_gap_s=max_gap_s
        )
        at = np.searchsorted(t, ego.t_ns, side="right") - 1
        return np.asarray(np.where(at >= 0, held[np.clip(at, 0, n - 1)], 1.0), dtype=np.float64)
    odo = np.diff(ego.path_length(t))
    speed = gnss.speed_mps[1:]
    has_speed = np.isfinite(speed)
    g = np.where(has_speed, speed * dt, np.hypot(*np.diff(gnss_xy_enu, axis=0).T))
    moving = (odo / np.maximum(dt, 1e-9) > min_speed_mps) & np.isfinite(g)
    moving &= (dt > 0) & (dt <= max_gap_s)
    cg = np.concatenate([[0.0], np.cumsum(np.where(moving, g, 0.0))])
    co = np.concatenate([[0.0], np.cumsum(np.where(moving, odo, 0.0))])
    window_ns = int(window_s * 1e9)
    start = np.searchsorted(t, t - window_ns, side="left")
    # until the window has filled, every stamp uses the drive's first full window
    lead = int(np.searchsorted(t, t[0] + window_ns, side="right")) - 1
    end = np.maximum(np.arange(n), lead)
    dist_o = co[end] - co[start]
    with np.errstate(invalid="ignore", divide="ignore"):
        ratio = (cg[end] - cg[start]) / dist_o
    valid = (dist_o >= SCALE_MIN_DISTANCE_M) & np.isfinite(ratio)
    scale = np.where(valid, np.clip(ratio, *SCALE_LIMITS), np.nan)
    # hold the last valid value; 1 before the first
    idx = np.where(valid, np.arange(n), 0)
    idx = np.maximum.accumulate(idx)
    held = np.where(valid[idx], scale[idx], 1.0)
    at = np.searchsorted(t, ego.t_ns, side="right") - 1
    out = np.where(at >= 0, held[np.clip(at, 0, n - 1)], 1.0)
    return np.asarray(out, dtype=np.float64)


def _chord_scale(
    ego: MotionBuffer,
    t_ns: NDArray[np.int64],
    gnss_xy_enu: FloatArray,
    *,
    window_s: float,
    min_speed_mps: float,
    max_gap_s: float,
) -> FloatArray:
    """:func:`odometry_scale` from fixes that report no speed: (N,) the factor at every fix.

    The distance between consecutive fixes overstates the distance driven by the fixes' noise
    (10 Hz fixes 1 m apart with 0.1 m of white noise per axis: +1 %, the lateral noise never
    cancels; 0.2 m apart, at 2 m/s: +20 %): the chord between fixes :data:`COG_CHORD_M` of
    odometry apart is compared with the odometry's chord between the same stamps instead
    (like with like, so a bend shortens both alike), and each window takes the median of the
    chords' ratios, weighted by length, so that the chords across a multipath jump's edges
    do not count. A window counts once its chords end over :data:`CHORD_SCALE_MIN_SPAN_M` of
    driving at least (the chords overlap: their lengths do not add up to the distance driven);
    computed once a second and held between, and held while the car stands or the GNSS is out.
    """
    n = t_ns.shape[0]
    path = ego.path_length(t_ns)
    odo_xy = ego.pose_at(t_ns)[:, :2]
    j = np.minimum(np.searchsorted(path, path + COG_CHORD_M, side="left"), n - 1)
    span_s = (t_ns[j] - t_ns) * 1e-9
    gaps = np.concatenate([[0], np.cumsum(np.diff(t_ns) * 1e-9 > max_gap_s)])
    o = np.hypot(*(odo_xy[j] - odo_xy).T)
    g = np.hypot(*(gnss_xy_enu[j] - gnss_xy_enu).T)
    ok = (j > np.arange(n)) & (span_s <= COG_MAX_SPAN_S) & (gaps[j] == gaps)
    ok &= ego.covers(t_ns) & ego.covers(t_ns[j])
    ok &= (path[j] - path) > min_speed_mps * np.maximum(span_s, 1e-9)
    ok &= (o >= 0.5 * COG_CHORD_M) & np.isfinite(g)
    ends, ratio, weight = t_ns[j][ok], g[ok] / o[ok], o[ok]  # ok: o ≥ half a chord
    end_path = path[j][ok]
    order = np.argsort(ends, kind="stable")
    ends, ratio, weight, end_path = ends[order], ratio[order], weight[order], end_path[order]
    window_ns = int(window_s * 1e9)
    held, value = np.ones(n), math.nan
    first_full = t_ns[0] + window_ns
    next_ns = t_ns[0]
    for i in range(n):
        if t_ns[i] >= next_ns:
            hi_ns = max(int(t_ns[i]), int(first_full))
            a = int(np.searchsorted(ends, hi_ns - window_ns, side="left"))
            b = int(np.searchsorted(ends, hi_ns, side="right"))
            if b > a and float(end_path[b - 1] - end_path[a]) >= CHORD_SCALE_MIN_SPAN_M:
                value = float(np.clip(_weighted_median(ratio[a:b], weight[a:b]), *SCALE_LIMITS))
            next_ns = int(t_ns[i]) + 1_000_000_000
        held[i] = value if math.isfinite(value) else 1.0
    return held


def _weighted_median(values: FloatArray, weights: FloatArray) -> float:
    order = np.argsort(values, kind="stable")
    cum = np.cumsum(weights[order])
    return float(values[order][int(np.searchsorted(cum, 0.5 * cum[-1]))])


@dataclass(frozen=True)
class LatencyEstimate:
    """The GNSS latency found by :func:`estimate_gnss_latency`.

    Attributes:
        latency_s: the latency to compensate, seconds (0 unless ``best_s`` fits significantly
            better than no latency).
        best_s: the lag that aligns the fixes best with the odometry, seconds.
        rms_m: RMS alignment residual at ``best_s``, metres.
        rms0_m: the same at zero lag, metres.
        windows: the windows that entered the fit.
        agreement: the share of the windows whose residual ``best_s`` changes (by more than
            :data:`LATENCY_WINDOW_CHANGE`) that it fits better than no latency (NaN: none).
    """

    latency_s: float
    best_s: float
    rms_m: float
    rms0_m: float
    windows: int
    agreement: float = math.nan

    @property
    def reduction(self) -> float:
        """How much of the zero-lag residual the best lag removes (0 … 1)."""
        return 1.0 - self.rms_m / self.rms0_m if self.rms0_m > 0 else 0.0


def estimate_gnss_latency(
    ego: MotionBuffer,
    t_ns: IntArray,
    gnss_xy_enu: FloatArray,
    *,
    window_s: float = LATENCY_WINDOW_S,
    max_lag_s: float = LATENCY_MAX_S,
    step_s: float = 0.01,
    min_reduction: float = LATENCY_MIN_REDUCTION,
) -> LatencyEstimate:
    """How late the GNSS stamps are, found by aligning the fixes with the odometry.

    A receiver that stamps a fix λ late reports, at t, where the car was at t − λ: an offset of
    λ·v along the track, which turns with the car and grows with its speed, so no constant GNSS
    error explains it. The drive is cut into windows of ``window_s``; for every lag on a grid
    in [0, ``max_lag_s``] the odometry positions at t − lag are fitted to the fixes per window
    with a 2-D similarity transform (rotation, translation and scale: the odometry's heading,
    position and speed errors; Umeyama's closed form), and the lag with the smallest total
    residual wins. It is used only if it removes at least ``min_reduction`` of the zero-lag
    residual (on drives without latency the best lag fits the GNSS noise by a few percent) and
    at least :data:`LATENCY_MIN_GAIN_M` of it.

    Args:
        ego: the raw odometry poses.
        t_ns: (N,) the fix stamps, nanoseconds.
        gnss_xy_enu: (N, 2) the fixes in ENU, metres.
        window_s: window length, seconds.
        max_lag_s: largest lag tried, seconds.
        step_s: grid step, seconds.
        min_reduction: share of the zero-lag residual the best lag must remove.

    Returns:
        The estimate (latency 0 when no window holds enough fixes spread wide enough to tell).
    """
    lags = np.arange(0.0, max_lag_s + 0.5 * step_s, step_s)
    # the same fixes and windows at every lag: those the odometry covers at all lags
    ok = ego.covers(t_ns) & ego.covers(t_ns - round(lags[-1] * 1e9))
    t_ok, b = t_ns[ok], gnss_xy_enu[ok]
    if t_ok.shape[0] < 2:
        return LatencyEstimate(0.0, 0.0, math.nan, math.nan, 0)
    win = (t_ok - t_ok[0]) // round(window_s * 1e9)
    starts = np.flatnonzero(np.r_[True, win[1:] != win[:-1]])
    n = np.diff(np.r_[starts, win.shape[0]])
    fixes = _window_sums(b, starts, n)
    use = (n >= LATENCY_MIN_FIXES) & (fixes[1] >= LATENCY_MIN_SPREAD_M2)
    windows = int(use.sum())
    if windows < 1:
        return LatencyEstimate(0.0, 0.0, math.nan, math.nan, 0)
    resid = np.array(
        [
            _alignment_residuals(ego, t_ok, b, lag, starts=starts, n=n, fixes=fixes)[use]
            for lag in lags
        ]
    )
    rms = np.sqrt(resid.sum(axis=1) / float(n[use].sum()))
    i = int(np.argmin(rms))
    est = LatencyEstimate(
        0.0, float(lags[i]), float(rms[i]), float(rms[0]), windows, _agreement(resid[0], resid[i])
    )
    significant = est.reduction >= min_reduction and est.rms0_m - est.rms_m >= LATENCY_MIN_GAIN_M
    if significant and est.agreement >= LATENCY_MIN_AGREEMENT:
        return replace(est, latency_s=est.best_s)
    return est


def _agreement(resid0: FloatArray, resid: FloatArray) -> float:
    """The share of windows whose RMS residual ``resid`` (W,) changes by more than
    :data:`LATENCY_WINDOW_CHANGE` from ``resid0`` (W,) in which it is smaller (NaN: none)."""
    with np.errstate(invalid="ignore", divide="ignore"):
        change = np.where(resid0 > 0, np.sqrt(resid / resid0) - 1.0, 0.0)
    changed = np.abs(change) > LATENCY_WINDOW_CHANGE
    return float(np.mean(change[changed] < 0.0)) if changed.any() else math.nan


def _window_sums(xy: FloatArray, starts: IntArray, n: IntArray) -> tuple[FloatArray, FloatArray]:
    """Per window: the (W, 2) mean and the (W,) spread Σ|p − mean|² of the (N, 2) points."""
    mean = np.add.reduceat(xy, starts, axis=0) / n[:, None]
    spread = np.add.reduceat(np.sum(xy * xy, axis=1), starts) - n * np.sum(mean * mean, axis=1)
    return mean, spread


def _alignment_residuals(
    ego: MotionBuffer,
    t_ns: IntArray,
    b: FloatArray,
    lag_s: float,
    *,
    starts: IntArray,
    n: IntArray,
    fixes: tuple[FloatArray, FloatArray],
) -> FloatArray:
    """(W,) per window: Σ squared residual of the fixes ``b`` (N, 2) after the best similarity
    transform of the odometry positions at t − lag onto them (Umeyama's closed form: the
    residual is var_b − k²/var_a, k the largest rotated correlation). ``fixes``: the fixes'
    :func:`_window_sums`, the same at every lag."""
    a = ego.pose_at(t_ns - round(lag_s * 1e9))[:, :2]
    ma, var_a = _window_sums(a, starts, n)
    mb, var_b = fixes
    h = np.add.reduceat(a[:, :, None] * b[:, None, :], starts, axis=0)
    h -= n[:, None, None] * ma[:, :, None] * mb[:, None, :]
    k_sq = (h[:, 0, 0] + h[:, 1, 1]) ** 2 + (h[:, 0, 1] - h[:, 1, 0]) ** 2
    with np.errstate(invalid="ignore", divide="ignore"):
        resid = np.where(var_a > 0, var_b - k_sq / var_a, var_b)
    return np.asarray(np.maximum(resid, 0.0), dtype=np.float64)


def corrected_egomotion(ego: MotionBuffer, scale: FloatArray) -> MotionBuffer:
    """The odometry with every position increment multiplied by ``scale`` (M,) at its end."""
    d = np.diff(ego.poses[:, :2], axis=0) * scale[1:, None]
    xy = ego.poses[0, :2] + np.concatenate([[[0.0, 0.0]], np.cumsum(d, axis=0)])
    return MotionBuffer(ego.t_ns.copy(), np.column_stack([xy, ego.poses[:, 2]]), frame=ego.frame)


def gnss_headings(
    gnss: GnssTrack, xy_enu: FloatArray, ego: MotionBuffer
) -> tuple[FloatArray, BoolArray]:
    """ENU yaw of every fix: the GNSS heading where it has one, else the course over ground.

    The course over ground at fix i is the direction of the chord from the latest fix j at
    least :data:`COG_CHORD_M` of odometry back (within :data:`COG_MAX_SPAN_S`; the fixes' own
    path grows with their noise while the car stands), turned by the odometry's heading change
    between the chord's direction and fix i — the chord's angle to the odometry's chord taken
    as the median over the last chords (:data:`COG_MEDIAN_M`), so that the chords across a
    multipath jump's edges do not turn it.

    Args:
        gnss: the fixes.
        xy_enu: (N, 2) fixes in ENU, metres.
        ego: odometry poses (the path driven and the heading change).

    Returns:
        ``(yaw, from_course)``: (N,) yaw in radians (NaN where neither is known) and (N,) bool,
        True where the yaw is a course over ground.
    """
    yaw = np.asarray(bearing_to_yaw(gnss.heading_deg), dtype=np.float64)
    missing = ~np.isfinite(yaw)
    if not missing.any() or len(gnss) < 2:
        return yaw, np.zeros(len(gnss), dtype=bool)
    s = ego.path_length(gnss.t_ns)
    offset, ok = _chord_offsets(gnss, xy_enu, ego)
    offset = _trailing_median_angle(gnss.t_ns, s, offset, ok)
    ok &= np.isfinite(offset)
    cog = wrap_angle(ego.pose_at(gnss.t_ns)[:, 2] + offset)
    use = missing & ok
    out = np.where(use, cog, yaw)
    return np.asarray(out, dtype=np.float64), np.asarray(use, dtype=bool)


def _chord_offsets(
    gnss: GnssTrack, xy_enu: FloatArray, ego: MotionBuffer
) -> tuple[FloatArray, BoolArray]:
    """(N,) the angle of every fix's chord (:func:`gnss_headings`) to the odometry's chord over
    the same stamps, radians, and (N,) where it is known."""
    s = ego.path_length(gnss.t_ns)
    j = np.searchsorted(s, s - COG_CHORD_M, side="right") - 1
    ok = (j >= 0) & (s - s[np.maximum(j, 0)] >= COG_CHORD_M)
    j = np.maximum(j, 0)
    ok &= (gnss.t_ns - gnss.t_ns[j]) <= int(COG_MAX_SPAN_S * 1e9)
    chord_g = xy_enu - xy_enu[j]
    chord_o = ego.pose_at(gnss.t_ns)[:, :2] - ego.pose_at(gnss.t_ns[j])[:, :2]
    ok &= np.hypot(*chord_o.T) >= 0.5 * COG_CHORD_M
    ok &= np.isfinite(chord_g).all(axis=1) & ego.covers(gnss.t_ns) & ego.covers(gnss.t_ns[j])
    offset = np.arctan2(chord_g[:, 1], chord_g[:, 0]) - np.arctan2(chord_o[:, 1], chord_o[:, 0])
    return np.asarray(wrap_angle(offset), dtype=np.float64), np.asarray(ok, dtype=bool)


def without_gyro_bias(
    ego: MotionBuffer, gnss: GnssTrack, xy_enu: FloatArray, standstill_mps: float
) -> tuple[MotionBuffer, float]:
    """The odometry with the yaw-rate bias of its gyro taken out, estimated from the GNSS
    (:func:`lbl.motion.yaw_rate_bias`): the angle of the receiver's heading (where it reports
    one, at :data:`lbl.plm.HEADING_MIN_SPEED_MPS` or faster) or of the fixes' chords to the
    odometry's heading, over minutes of driving.

    One source for the whole drive — the receiver's headings if half the fixes have one, else
    the chords — since a receiver's heading may stand at an angle of its own to the chords (a
    mounting error of a dual antenna; the chords' latency in bends), which a switch between them
    would turn into a step.

    The particle filter learns a drift of its own from the landmarks (:class:`YawDrift`), but
    the tracker that feeds it cannot: it keeps its tracks in the odometry's frame, and a frame
    that turns 0.15 °/s turns a pole fused over the seconds it is in view by as much about the
    car — the landmarks then hold the cloud's heading a tenth of a degree off, and in a turn
    by more; off the map nothing learns the drift at all.

    Returns:
        The odometry without the bias (``ego`` itself when no estimate holds: a short drive, no
        GNSS), and the median of the estimates, degrees per second (NaN: none).
    """
    if len(gnss) < 2:
        return ego, math.nan
    moving = moving_time_s(ego, standstill_mps)
    rx = np.asarray(bearing_to_yaw(gnss.heading_deg), dtype=np.float64)
    if np.isfinite(rx).mean() >= 0.5:  # one source for the drive: their offsets may differ
        # a receiver's heading is its velocity's direction: while reversing it is the yaw's
        # opposite (the chords, of the fixes and of the odometry alike, turn together)
        ok = np.isfinite(rx) & (ego.speed_at(gnss.t_ns) >= HEADING_MIN_SPEED_MPS)
        ok &= _forward(ego, gnss.t_ns)
        offset = wrap_angle(rx - ego.pose_at(gnss.t_ns)[:, 2])
    else:
        offset, ok = _chord_offsets(gnss, xy_enu, ego)
    ok &= ego.covers(gnss.t_ns)
    at_s, bias = yaw_rate_bias(np.interp(gnss.t_ns, ego.t_ns, moving), offset, ok)
    median = math.degrees(float(np.median(bias))) if bias.size else math.nan
    return without_yaw_rate_bias(ego, moving, at_s, bias), median


def _forward(ego: MotionBuffer, t_ns: IntArray) -> BoolArray:
    """(N,) whether the odometry drives forwards at the stamps (its displacement over 0.2 s
    around each, in the car's frame at the start, points ahead)."""
    half = 100_000_000
    a, b = ego.pose_at(t_ns - half), ego.pose_at(t_ns + half)
    d = b[:, :2] - a[:, :2]
    return np.asarray(np.cos(a[:, 2]) * d[:, 0] + np.sin(a[:, 2]) * d[:, 1] > 0.0)


# --------------------------------------------------------------------------------------------
# Result


@dataclass(frozen=True, eq=False)
class LocalisationResult:
    """Every PLM output of one drive (spec §7 step 7), in ENU of ``frame``.

    Attributes:
        t_ns: (K,) TFM stamps τ of the outputs.
        pose_enu: (K, 3) x, y metres, yaw radians.
        cov: (K, 3, 3) covariance of (x, y, ψ): m², m·rad, rad².
        particles: (K,) particles behind each output.
        ess: (K,) effective sample size.
        observations: (K,) landmark observations with map candidates.
        gnss_used: (K,) whether a GNSS fix weighed the particles.
        resampled: (K,) whether the cloud was resampled.
        gnss_rejected: (K,) whether the fix was rejected as a jump (multipath).
        section: (K,) map landmarks within the map radius.
        pred_t_ns: (K,) the newest ego-motion stamp at the clock tick ("now").
        pred_pose_enu: (K, 3) the pose predicted to ``pred_t_ns``.
        frame: the map's ENU frame.
        drive_id: the drive.
        seed: the config's seed (the generator is the caller's).
        map: the map the TFM built on the way (None unless asked).
        tfm: the TFM's track counts.
        timing_s: wall seconds spent in ``tfm``, ``plm`` and ``total``.
        speed_scale: (M,) odometry speed factor at every ego-motion stamp.
        rate_hz: the output rate.
        gnss_latency_s: the GNSS latency compensated, seconds.
        gyro_bias_dps: the odometry's yaw-rate bias found from the GNSS and taken out, the
            median over the drive, degrees per second (NaN: none; :func:`without_gyro_bias`).
        options: the PLM settings the drive was localised with.
        hpl_m: (K,) horizontal protection level of each output, metres.
        supported: (K,) whether landmarks supported the output (within 2 s).
        explained: (K,) how many observations the cloud explained.
    """

    t_ns: IntArray
    pose_enu: FloatArray
    cov: FloatArray
    particles: IntArray
    ess: FloatArray
    observations: IntArray
    gnss_used: BoolArray
    resampled: BoolArray
    section: IntArray
    pred_t_ns: IntArray
    pred_pose_enu: FloatArray
    frame: LocalFrame
    drive_id: str
    seed: int
    map: LandmarkMap | None = None
    tfm: TfmStats = field(default_factory=TfmStats)
    timing_s: dict[str, float] = field(default_factory=dict)
    speed_scale: FloatArray = field(default_factory=lambda: np.ones(0))
    rate_hz: float = 10.0
    gnss_latency_s: float = 0.0
    gyro_bias_dps: float = math.nan
    options: PlmOptions = field(default_factory=PlmOptions)
    gnss_rejected: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    hpl_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    supported: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))
    explained: FloatArray = field(default_factory=lambda: np.zeros(0))

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def gnss_latency_auto(self) -> bool:
        """Whether the GNSS latency was estimated from the drive."""
        return self.options.gnss_latency_s is None

    @property
    def lonlat_wgs84(self) -> FloatArray:
        """(K, 2) output positions, degrees."""
        return self.frame.to_wgs84(self.pose_enu[:, :2])

    @property
    def heading_deg(self) -> FloatArray:
        """(K,) compass bearing of the outputs, degrees."""
        return yaw_to_bearing(self.pose_enu[:, 2])

    @property
    def pred_lonlat_wgs84(self) -> FloatArray:
        """(K, 2) predicted positions, degrees."""
        return self.frame.to_wgs84(self.pred_pose_enu[:, :2])

    @property
    def pred_heading_deg(self) -> FloatArray:
        """(K,) compass bearing of the predicted poses, degrees."""
        return yaw_to_bearing(self.pred_pose_enu[:, 2])

    @property
    def duration_s(self) -> float:
        """Drive seconds covered by the outputs."""
        return float((self.t_ns[-1] - self.t_ns[0]) * 1e-9) if len(self) > 1 else 0.0

    @property
    def real_time_factor(self) -> float:
        """Drive seconds per wall second (NaN if not timed)."""
        total = self.timing_s.get("total", math.nan)
        return self.duration_s / total if total and total > 0 else math.nan


# --------------------------------------------------------------------------------------------
# The loop


@dataclass
class _Gnss:
    t_ns: IntArray
    xy: FloatArray
    yaw: FloatArray
    sigma: FloatArray
    yaw_sigma: FloatArray
    latency_ns: int = 0
    measured: BoolArray | None = None  # (N,) the yaw may weigh (None: none may)
    yaw_tau_s: FloatArray | None = None  # (N,) its error's correlation time (NaN: receiver's)

    def fix_at(self, t_clock: int, tau: int, ego: MotionBuffer, max_age_ns: int) -> GnssFix | None:
        i = int(np.searchsorted(self.t_ns, t_clock, side="right")) - 1
        if i < 0 or t_clock - int(self.t_ns[i]) > max_age_ns:
            return None
        stamp = int(self.t_ns[i])
        x, y = self.xy[i].tolist()
        yaw = float(self.yaw[i])
        if math.isfinite(yaw):
            moved = se2_compose_scalar((x, y, yaw), ego.relative_of(stamp - self.latency_ns, tau))
        else:  # no heading: move the position along the odometry's direction is unknown
            moved = (x, y, math.nan)
        measured = self.measured is not None and bool(self.measured[i]) and math.isfinite(yaw)
        yaw_tau = math.nan if self.yaw_tau_s is None else float(self.yaw_tau_s[i])
        return GnssFix(
            np.array(moved), float(self.sigma[i]), float(self.yaw_sigma[i]), stamp_ns=stamp,
            heading_measured=measured,
            heading_tau_s=yaw_tau if math.isfinite(yaw_tau) else None,
        )  # fmt: skip


def receiver_heading_sigma(speed_mps: FloatArray, floor_deg: float, opt: PlmOptions) -> FloatArray:
    """σ of a receiver's heading at its speed, radians: √(σ₀² + (σ_v / v)²).

    A receiver's heading is the direction of its Doppler velocity, whose error σ_v
    (``opt.gnss_speed_sigma_mps``) turns the course by σ_v / v: 0.6° at 10 m/s, 5.7° at 1 m/s
    for 0.1 m/s. σ₀ (``floor_deg``: ``opt.gnss_heading_floor_deg``, 1°) bounds it from below
    for what the speed model leaves out — above all the sideslip, the angle between the
    velocity the receiver measures and the car's yaw (below 1° in normal driving); an unknown
    speed (NaN) gives σ₀.

    >>> opt = PlmOptions()
    >>> [round(math.degrees(float(s)), 2) for s in receiver_heading_sigma(
    ...     np.array([1.0, 10.0, np.nan]), 2.0, opt)]
    [6.05, 2.08, 2.0]
    """
    v = np.asarray(speed_mps, dtype=np.float64)
    turn = np.where(np.isfinite(v), opt.gnss_speed_sigma_mps / np.maximum(v, 0.1), 0.0)
    return np.asarray(np.hypot(math.radians(floor_deg), np.arctan(turn)), dtype=np.float64)


def _prepare_gnss(
    drive: Drive, xy: FloatArray, ego: MotionBuffer, config: VehicleConfig, opt: PlmOptions
) -> _Gnss:
    g = drive.gnss
    if len(g) == 0:
        raise LocalisationError(f"drive {drive.drive_id!r} has no GNSS fixes: nothing to start")
    yaw, from_cog = gnss_headings(g, xy, ego)
    sigma = np.where(np.isfinite(g.sigma_m) & (g.sigma_m > 0), g.sigma_m, opt.gnss_sigma_m)
    ysig = np.where(
        from_cog,
        math.radians(opt.cog_heading_sigma_deg),
        receiver_heading_sigma(g.speed_mps, opt.gnss_heading_floor_deg, opt),
    )
    # a course weighs with the correlation time of its median: the time 90 m take to drive
    speed = np.maximum(ego.speed_at(g.t_ns), COG_MEDIAN_M / COG_MEDIAN_MAX_S)
    tau = np.where(from_cog, np.minimum(COG_MEDIAN_M / speed, COG_MEDIAN_MAX_S), np.nan)
    return _Gnss(
        g.t_ns, xy, yaw, np.asarray(sigma, dtype=np.float64), ysig,
        measured=np.isfinite(yaw), yaw_tau_s=tau,
    )  # fmt: skip


def _ego_buffer(
    drive: Drive, raw: MotionBuffer, gnss: _Gnss, opt: PlmOptions
) -> tuple[MotionBuffer, FloatArray]:
    if not opt.speed_correction:
        return raw, np.ones(raw.t_ns.shape[0])
    scale = odometry_scale(raw, drive.gnss, gnss.xy, window_s=opt.speed_window_s)
    return corrected_egomotion(raw, scale), scale


def with_map_registration(opt: PlmOptions, lmap: LandmarkMap) -> PlmOptions:
    """The options with the map's registration σ (:class:`lbl.landmarks.MapMetadata`: the
    error all its landmarks share, e.g. a map fused from GNSS-placed drives) added to the
    systematic σ of every reported pose: no particle can see an error the whole map shares,
    so the covariance and the protection level must carry it.

    >>> from lbl.landmarks import MapMetadata
    >>> fused = LandmarkMap({}, MapMetadata(8.4, 49.0, registration_sigma_m=0.12))
    >>> opt = with_map_registration(PlmOptions(systematic_sigma_m=0.05), fused)
    >>> round(opt.systematic_sigma_m, 3)
    0.13
    """
    reg = lmap.metadata.registration_sigma_m
    if not reg:
        return opt
    return replace(opt, systematic_sigma_m=math.hypot(opt.systematic_sigma_m, reg))


def map_near_drive(lmap: LandmarkMap, drive: Drive) -> LandmarkMap:
    """The map in its own frame, or re-projected into a frame at the drive's GNSS track when
    its origin lies more than :data:`FAR_ORIGIN_M` away (the map's landmarks near the drive are
    placed exactly either way; only the working plane changes)."""
    g = drive.gnss.lonlat_wgs84
    if g.shape[0] == 0:
        return lmap
    md = lmap.metadata
    origin = wgs84_to_ecef([[md.lon0_deg, md.lat0_deg]])[0]
    d_m = float(np.linalg.norm(wgs84_to_ecef(g[:1])[0] - origin))
    if d_m <= FAR_ORIGIN_M:
        return lmap
    here = LocalFrame.around(g)
    return reproject_map(lmap, here.lon0_deg, here.lat0_deg)


def _check_inputs(drive: Drive, ego: EgoMotion) -> None:
    if len(ego) < 2:
        raise LocalisationError(
            f"drive {drive.drive_id!r} has {len(ego)} ego-motion state(s); at least 2 are needed"
        )


@dataclass
class YawDrift:
    """Online estimate of the odometry's heading drift (a yaw-rate bias), rad/s.

    While landmarks fix the pose, the difference d = ψ_PLM − ψ_odometry is recorded; the slope
    of a line through d(t) over a trailing, exponentially weighted window is the rate the
    odometry under-turns at. The PLM's motion increments are corrected by it, so that the
    heading holds in landmark gaps (spec §4.1: the ego-motion drifts).

    The slope is the posterior mean under a Gaussian prior on the bias (σ ``prior_sigma_dps``)
    with the PLM heading's error as white noise of spectral density ``noise_deg2_s`` (each
    sample weighs by the time it stands for): b = S_xy / (S_xx + N / σ_b²), the sums centred and
    time-weighted. A least-squares slope alone believed the wobble of ten seconds of PLM
    heading (σ ≈ 0.3°) to be a drift of −0.13°/s on the Karlsruhe demo drive, whose gyro's bias
    is 0.02°/s, and turned the car off the road in the next landmark gap; over a minute of
    landmarks the prior's pull is a few per cent.

    Once the slope is believed, a sample farther than ``outlier_deg`` from the line is the PLM's
    error, not the odometry's (no gyro bias turns the heading that far within the window), and
    is not taken in (after more than ``min_samples`` such samples in a row the line itself is
    taken for wrong, and the estimate starts over); and the rate is held within
    ``max_rate_dps``. Without both, a cloud that
    had settled on a wrong heading in a sparse stretch of the Karlsruhe map taught a drift of
    −2.3°/s, the corrected odometry turned the next estimates further, and the estimate ran
    120 m off before the GNSS was believed again.

    Attributes:
        window_s: time constant of the weighting, seconds.
        min_samples: samples before a slope is believed.
        prior_sigma_dps: σ of the bias a priori, degrees per second (the residual bias of a
            calibrated automotive gyro: 0.01–0.05°/s).
        noise_deg2_s: spectral density of the PLM heading's error, deg²·s (0.3° with a
            correlation time of 1 s: 2 · 0.3² · 1).
        outlier_deg: samples this far from the line are not taken in, degrees (10 σ of the
            PLM heading).
        max_rate_dps: the largest rate believed, degrees per second (10 σ of the prior).
    """

    window_s: float = 60.0
    min_samples: int = 100
    prior_sigma_dps: float = 0.03
    noise_deg2_s: float = 0.18
    outlier_deg: float = 3.0
    max_rate_dps: float = 0.3
    _sums: tuple[float, ...] = (0.0,) * 5  # Σ dt·(1, x, y, x², xy), exponentially weighted
    _t0: int | None = None
    _last_t: int | None = None
    _offset: float = 0.0
    _n: int = 0
    _rejected: int = 0  # samples rejected in a row

    def add(self, t_ns: int, yaw_plm: float, yaw_odo: float) -> None:
        """One sample: the PLM heading and the odometry heading at ``t_ns``."""
        if self._t0 is None:
            self._t0 = t_ns
            self._offset = wrap_angle_scalar(yaw_plm - yaw_odo)
        assert self._t0 is not None
        x = (t_ns - self._t0) * 1e-9
        y = self._offset + wrap_angle_scalar(yaw_plm - yaw_odo - self._offset)
        line = self._line_at(x)
        if line is not None and abs(y - line) > math.radians(self.outlier_deg):
            self._rejected += 1
            if self._rejected > self.min_samples:  # the line itself was wrong: start over
                self._restart()
                self.add(t_ns, yaw_plm, yaw_odo)
            return
        self._rejected = 0
        dt, sums = YAW_DRIFT_SAMPLE_S, self._sums
        if self._last_t is not None:
            gap = max(t_ns - self._last_t, 0) * 1e-9
            decay = math.exp(-gap / self.window_s)
            sums = tuple(v * decay for v in sums)
            dt = min(gap, 1.0)
        self._last_t = t_ns
        self._sums = tuple(v + dt * u for v, u in zip(sums, (1.0, x, y, x * x, x * y), strict=True))
        self._n += 1

    def _restart(self) -> None:
        self._sums, self._t0, self._last_t = (0.0,) * 5, None, None
        self._offset, self._n, self._rejected = 0.0, 0, 0

    def _line_at(self, x: float) -> float | None:
        """The fitted ψ_PLM − ψ_odometry at ``x`` seconds after the first sample, radians
        (None until the slope is believed)."""
        if not self._believed:
            return None
        w, sx, sy = self._sums[:3]
        return sy / w + self.rate * (x - sx / w)

    @property
    def _believed(self) -> bool:
        return self._n >= self.min_samples and self._sums[0] > 0.0

    @property
    def rate(self) -> float:
        """The heading drift to add to the odometry, rad/s (0 until it is known)."""
        if not self._believed:
            return 0.0
        w, sx, sy, sxx, sxy = self._sums
        sxx_c, sxy_c = sxx - sx * sx / w, sxy - sx * sy / w
        ridge = self.noise_deg2_s / self.prior_sigma_dps**2  # s³; the degrees cancel
        limit, den = math.radians(self.max_rate_dps), max(sxx_c, 0.0) + ridge
        if den == 0.0:  # no ridge: ±∞ or NaN as NumPy divides, clipped
            return float(np.clip(np.float64(sxy_c) / den, -limit, limit))
        return min(max(sxy_c / den, -limit), limit)


class _Replay:
    """The clock loop of :func:`localise`: TFM up to τ, then one PLM step."""

    def __init__(
        self,
        drive: Drive,
        lmap: LandmarkMap,
        config: VehicleConfig,
        rng: np.random.Generator,
        opt: PlmOptions,
    ) -> None:
        opt = with_map_registration(opt, lmap)
        self.registration_sigma_m = lmap.metadata.registration_sigma_m
        self.drive, self.config, self.opt = drive, config, opt
        _check_inputs(drive, drive.egomotion)
        lmap = map_near_drive(lmap, drive)
        self.frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
        odometry = without_standstill_turns(egomotion_buffer(drive.egomotion), opt.standstill_mps)
        xy = self.frame.to_enu(drive.gnss.lonlat_wgs84)  # the fixes, once
        self.gyro_bias_dps = math.nan
        if opt.gyro_bias:
            odometry, self.gyro_bias_dps = without_gyro_bias(
                odometry, drive.gnss, xy, opt.standstill_mps
            )
        self.gnss = _prepare_gnss(drive, xy, odometry, config, opt)
        self.ego, self.scale = _ego_buffer(drive, odometry, self.gnss, opt)
        latency = opt.gnss_latency_s
        if latency is None:
            latency = estimate_gnss_latency(odometry, self.gnss.t_ns, self.gnss.xy).latency_s
        self.gnss_latency_s = latency
        self.gnss.latency_ns = round(latency * 1e9)
        self.tfm = TrackingModel(config, prepare_cycles(drive.detections, config), self.ego)
        index = MapIndex(lmap, default_sigma_m=opt.map_default_sigma_m)
        self.pf = ParticleFilter(index, config.plm, rng, opt)
        thresholds = SprtThresholds.from_config(config.sprt)
        self.min_llr = thresholds.confirm if opt.min_llr is None else opt.min_llr
        self.latency_ns = max((s.latency_ns for s in config.enabled_sensors), default=0)
        self.yaw_drift = YawDrift(window_s=opt.yaw_drift_window_s) if opt.yaw_drift else None
        self.steps: list[PlmStep] = []
        self.preds: list[tuple[int, FloatArray]] = []
        self.tfm_s = self.plm_s = 0.0
        self._tau_prev: int | None = None
        self._moving_ns = 0  # time driven (not standing) since the start, nanoseconds

    def clock(self, rate_hz: float) -> IntArray:
        """The clock ticks t (stamps at which the car computes a pose)."""
        step_ns = max(round(1e9 / rate_hz), 1)
        t0 = max(self.ego.start_ns, int(self.gnss.t_ns[0])) + self.latency_ns
        if t0 > self.ego.end_ns:
            raise LocalisationError(
                f"drive {self.drive.drive_id!r}: GNSS and ego-motion do not overlap in time",
                hint="check the stamps of both streams",
            )
        return np.arange(t0, self.ego.end_ns + 1, step_ns, dtype=np.int64)

    def tick(self, t: int) -> None:
        """Everything the car does at clock time ``t``."""
        tau = t - self.latency_ns
        a = time.perf_counter()
        self.tfm.run_until(tau)
        obs = Observations.from_arrays(
            self.tfm.observed_vrf(tau, self.min_llr),
            min_llr=self.min_llr,
            belief_weighting=self.config.plm.belief_weighting,
        )
        b = time.perf_counter()
        self.tfm_s += b - a
        fix = self.gnss.fix_at(t, tau, self.ego, int(self.opt.gnss_max_age_s * 1e9))
        speed = self.ego.speed_of(tau)
        if not self.pf.initialised:
            if fix is None or not fix.has_heading:
                return
            self.pf.initialise(fix)
        else:
            assert self._tau_prev is not None
            delta = self.ego.relative(self._tau_prev, tau)
            moving = speed >= self.opt.standstill_mps
            if moving:
                self._moving_ns += tau - self._tau_prev
                if self.yaw_drift is not None:
                    delta[2] += self.yaw_drift.rate * (tau - self._tau_prev) * 1e-9
            self.pf.predict(delta, moving=moving)
        step = self.pf.update(tau, obs, fix, speed)
        if self.yaw_drift is not None and step.explained >= YAW_DRIFT_MIN_EXPLAINED:
            yaw_odo = self.ego.pose_of(tau)[2]
            if math.sqrt(step.cov[2, 2]) < math.radians(0.5):
                # on the clock of moving time: the odometry does not turn while the car stands
                # (:func:`lbl.motion.without_standstill_turns`), so its drift is per second driven
                self.yaw_drift.add(self._moving_ns, float(step.pose_enu[2]), yaw_odo)
        self._tau_prev = tau
        self.steps.append(step)
        i = max(int(np.searchsorted(self.ego.t_ns, t, side="right")) - 1, 0)
        now = int(self.ego.t_ns[i])
        x, y, yaw = step.pose_enu.tolist()
        pred = se2_compose_scalar((x, y, yaw), self.ego.relative_of(tau, now))
        self.preds.append((now, np.array(pred)))
        self.plm_s += time.perf_counter() - b

    def result(self, *, build_map: bool, rate_hz: float, wall_s: float) -> LocalisationResult:
        """The outputs collected so far."""
        steps, preds = self.steps, self.preds
        if not steps:
            raise LocalisationError(
                f"drive {self.drive.drive_id!r}: no GNSS fix with a heading to start from",
                hint="the car must move (course over ground) or the GNSS must report a heading",
            )
        built = self._built_map() if build_map else None
        return LocalisationResult(
            t_ns=np.array([s.t_ns for s in steps], dtype=np.int64),
            pose_enu=np.array([s.pose_enu for s in steps]),
            cov=np.array([s.cov for s in steps]),
            particles=np.array([s.particles for s in steps], dtype=np.int64),
            ess=np.array([s.ess for s in steps]),
            observations=np.array([s.observations for s in steps], dtype=np.int64),
            gnss_used=np.array([s.gnss_used for s in steps], dtype=bool),
            resampled=np.array([s.resampled for s in steps], dtype=bool),
            section=np.array([s.section for s in steps], dtype=np.int64),
            pred_t_ns=np.array([p[0] for p in preds], dtype=np.int64),
            pred_pose_enu=np.array([p[1] for p in preds]),
            frame=self.frame,
            drive_id=self.drive.drive_id,
            seed=self.config.seed,
            map=built,
            tfm=self.tfm.stats,
            timing_s={"tfm": self.tfm_s, "plm": self.plm_s, "total": wall_s},
            speed_scale=self.scale,
            rate_hz=rate_hz,
            gnss_latency_s=self.gnss_latency_s,
            gyro_bias_dps=self.gyro_bias_dps,
            options=self.opt,
            gnss_rejected=np.array([s.gnss_rejected for s in steps], dtype=bool),
            hpl_m=np.array([s.hpl_m for s in steps]),
            supported=np.array([s.supported for s in steps], dtype=bool),
            explained=np.array([s.explained for s in steps]),
        )

    def _built_map(self) -> LandmarkMap:
        """The MML of the localisation phase: confirmed tracks placed with the PLM poses."""
        finished = self.tfm.finish()
        t = np.array([s.t_ns for s in self.steps], dtype=np.int64)
        poses = np.array([s.pose_enu for s in self.steps])
        keep = np.concatenate([[True], np.diff(t) > 0])
        global_ = MotionBuffer(t[keep], poses[keep], frame="enu")
        meta = MapMetadata(
            lon0_deg=self.frame.lon0_deg,
            lat0_deg=self.frame.lat0_deg,
            source=f"lbl localise of drive {self.drive.drive_id} (placed with the PLM poses)",
            created_utc=self.drive.recorded_utc(),
            lbl_version=__version__,
            config_hash=self.config.sha256,
            seed=self.config.seed,
            # placed by poses in the map, it is off as the map is
            registration_sigma_m=self.registration_sigma_m,
        )
        return LandmarkMap(place_tracks(finished, self.ego, global_), meta)


def localise(
    drive: Drive,
    map: LandmarkMap,
    config: VehicleConfig,
    *,
    rng: np.random.Generator,
    rate_hz: float | None = None,
    build_map: bool = False,
    progress: Callable[[float, float], None] | None = None,
    options: PlmOptions | None = None,
) -> LocalisationResult:
    """Localise a drive in a map (spec §7).

    Args:
        drive: the drive (GNSS, ego-motion, detections; a reference is not used).
        map: the landmark map; localisation happens in its ENU frame. May be empty: the output
            is then GNSS + odometry.
        config: vehicle and algorithm configuration (PLM settings in ``config.plm``).
        rng: the generator of every random draw.
        rate_hz: output rate (default ``config.plm.rate_hz``, 10 Hz).
        build_map: also write the TFM's confirmed tracks into a map, placed with the PLM poses.
        progress: called with (drive seconds done, drive seconds in all).
        options: PLM settings beyond the config.

    Returns:
        Every output of the PLM.

    Raises:
        LocalisationError: no GNSS, too little ego-motion, or no fix to start from.
    """
    wall0 = time.perf_counter()
    rate = float(rate_hz if rate_hz is not None else config.plm.rate_hz)
    if not (math.isfinite(rate) and rate > 0):
        raise LocalisationError(f"output rate {rate} Hz must be > 0")
    replay = _Replay(drive, map, config, rng, options or PlmOptions())
    clock = replay.clock(rate)
    total_s = (int(clock[-1]) - int(clock[0])) * 1e-9
    for k, t in enumerate(clock):
        replay.tick(int(t))
        if progress is not None and (k % 10 == 0 or k == clock.size - 1):
            progress((int(t) - int(clock[0])) * 1e-9, total_s)
    return replay.result(build_map=build_map, rate_hz=rate, wall_s=time.perf_counter() - wall0)


def warm_particle_filter(drive: Drive, lmap: LandmarkMap, config: VehicleConfig) -> int:
    """A few particle-filter steps with the map's own landmarks as observations, seen from the
    drive's first GNSS fix, so that the PLM's compiled kernels (the map index's query, the
    particle groups, the track check and the sensor model of every kind) compile and reach
    their on-disk cache without the tracker (``lbl warm-up`` runs this on the second core
    while the tracker's kernels compile on the first).

    Returns:
        The observations the last step used (> 0: the sensor model ran).
    """
    _check_inputs(drive, drive.egomotion)
    opt = PlmOptions()
    lmap = map_near_drive(lmap, drive)
    frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
    x, y = frame.to_enu(drive.gnss.lonlat_wgs84[:1])[0].tolist()
    pose = np.array([x, y, 0.0])
    index = MapIndex(lmap, default_sigma_m=opt.map_default_sigma_m)
    pf = ParticleFilter(index, config.plm, np.random.default_rng(config.seed), opt)
    fix = GnssFix(pose, opt.gnss_sigma_m, math.radians(config.plm.init_heading_sigma_deg))
    pf.initialise(fix)
    # fresh writable arrays with a covariance of their own (a map's may be unknown), as the
    # tracker hands them over: kernels compile for the array types they are given
    tracks = {
        kind: TrackArrays(
            se2_apply_inverse(pose, t.xy),
            np.broadcast_to(np.eye(2) * 0.01, (t.xy.shape[0], 2, 2)).copy(),
            np.array(t.offsets, dtype=np.int64),
            np.full(len(t), 10.0),
        )
        for kind in Kind
        if len(t := lmap[kind])
    }
    obs = Observations.from_arrays(tracks, min_llr=0.0)
    used = 0
    for k in range(3):
        pf.predict(np.array([0.5, 0.0, 0.0]))
        used = pf.update(k * 100_000_000, obs, fix, 5.0).observations
    return used
