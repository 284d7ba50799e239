"""The Particle-filter Localisation Model, PLM (spec §7, diss. §4.3).

Particles are arrays: ``poses`` (F, 3) = (x, y, ψ) in ENU of the map's origin and ``log_weight``
(F,), normalised. One step (:meth:`ParticleFilter.update`) takes the level-2 environment model of
the TFM (:class:`Observations`, in the vehicle frame of the step), the GNSS fix and the speed:

1. one query of the map index for the section within ``map_radius`` of the current estimate;
2. the sum-of-Gaussians sensor model (:func:`sog_log_likelihood`) in the closed form
   P_i = 1 − Π_j (1 − p_ij), p_ij = exp(−r_ij²/2), computed in log space (``log1p``/``expm1``),
   floored at ν: ln ω_f = Σ_i ln max(ν, P_i);
3. regularised, normalised weights, smoothed with the previous ones (α);
4. weighted mean (circular mean of ψ) and weighted covariance;
5. the next particle count from eq. 4.63, low-variance resampling (skipped at standstill or when
   nothing informed the weights) with a share κ of recovery particles around GNSS.

Cost. The sensor model never compares every particle with every map landmark. Under the current
estimate it finds, per observation (per vertex for polylines), the map candidates within a radius
that covers the whole particle cloud (largest position offset + largest heading offset × range)
plus the distance beyond which a pair's p_ij is below ``cutoff_ratio · ν``; only those k pairs are
evaluated per particle: O(F · N · k). The candidate search itself runs over the map section once
per particle group (the core of the cloud and its outliers), independent of F. Map candidates
are moved into each particle's vehicle frame (rather than the observations into ENU) so that
the observation covariances need no per-particle rotation. Search, r² and the closed form run
compiled, one call per landmark kind and step (:func:`lbl.kernels.sog_points`,
:func:`lbl.kernels.sog_lines`).

**[beyond]** (all switchable in :class:`PlmOptions`): the GNSS fix as one more term of the
weights, robust (:mod:`lbl.gnss`: tested against the cloud before it may weigh anything, multipath
runs rejected as runs, decorrelated and heavy-tailed), or not at all (``gnss_model="none"``, spec
§7: GNSS for the first sampling, the map section and the recovery particles only); resampling
only once the car has moved ``resample_min_m`` (while landmarks are seen); belief weighting (each
ln P_i multiplied by the track's P_T); the innovation covariance Σ_i + Σ_m instead of Σ_i alone.

**[beyond]** Integrity. Every step reports whether landmarks *support* the cloud (the cloud
explains at least one observation and half of those with map candidates, within the last
``supported_hold_s``), a covariance that adds the systematic error no particle can see (map
registration and sensor calibration, ``systematic_sigma_m``) to the cloud's own spread, and a
horizontal protection level HPL: the radius that holds the true position with probability
1 − 10⁻³ (:func:`protection_level`).

**[deviation]** At standstill no motion noise is added (the car does not move, and resampling
is suspended, so a diffusing cloud would only be wrong). The PL distance is the length-weighted
mean of min(d², r_cut²) over the vertices on the map line: identical to
:func:`lbl.distances.pl_observation_distance_sq` whenever every such vertex lies within the
cut-off, and more tolerant only for particles whose likelihood is near the ν floor anyway.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special
from scipy.stats import qmc

from lbl.config import CovarianceMode, PlmConfig
from lbl.distances import largest_eigenvalue
from lbl.errors import ConfigError, LocalisationError
from lbl.frames import FloatArray, wrap_angle
from lbl.gnss import (
    GNSS_MODELS,
    GnssFix,
    GnssMonitor,
    GnssVerdict,
    gnss_log_likelihood,
    heading_log_likelihood,
)
from lbl.landmarks import IntArray, Kind, LandmarkTable, TrackArrays
from lbl.mapindex import MapIndex, MapSection
from lbl.motion import STANDSTILL_MPS

BoolArray = NDArray[np.bool_]

__all__ = [
    "GNSS_MODELS",
    "GnssFix",
    "Observations",
    "ParticleFilter",
    "PlmOptions",
    "PlmStep",
    "effective_sample_size",
    "floored_covariance",
    "gnss_log_likelihood",
    "low_variance_resample",
    "motion_update",
    "particle_count",
    "protection_level",
    "sample_poses",
    "sog_log_likelihood",
    "union_probability",
    "union_probability_sum",
    "weighted_covariance",
    "weighted_mean_pose",
]


# --------------------------------------------------------------------------------------------
# Options and inputs

#: K with P(|e| > K·σ) = 10⁻³ for a 2-D Gaussian of isotropic σ: √χ²₂⁻¹(1 − 10⁻³).
HPL_K = math.sqrt(-2.0 * math.log(1e-3))
#: The integrity risk the protection level is for.
HPL_RISK = 1e-3
#: Landmarks refute a fix if they are explained at the fix worse by this log-likelihood than at
#: the cloud (a likelihood ratio of 20: one observation clearly unexplained).
ALIAS_MARGIN = 3.0
#: A fix agrees with a supported cloud if its d² is within χ²₂(95 %) (the consistency gate, at
#: 1 − 10⁻³, lets a fix 5.6 m off a 1.5 m receiver through).
AGREE_D2 = 5.991
#: Below this speed a receiver's heading does not weigh (a course is undefined at standstill), m/s.
HEADING_MIN_SPEED_MPS = 2.0
#: Poses probed around a rejected fix for an alias of the cloud.
ALIAS_PROBES = 32
#: An alias is admitted only at fixes this far from the cloud, metres: beyond the multipath
#: jumps and canyon biases of single-point receivers (metres to 10 m), where the GNSS must
#: have the say.
ALIAS_MIN_OFFSET_M = 15.0
#: At most one check of a fix against the landmarks (:meth:`ParticleFilter._explained_at`)
#: per this many seconds: a finding holds for ``supported_hold_s`` (2 s), so ten attempts
#: renew it within the hold. Each attempt is three calls of the sensor model on 64, 32 and 32
#: poses; at every fix (10 Hz) they took the 20 km drive's particle filter from 19 to 28 s,
#: at 0.2 s it ran in 17 s (at 0.5 s the stale map's worst seeds stayed unprotected about
#: 0.1 % of the time longer).
DOUBT_CHECK_S = 0.2
#: Share of recovery particles while the cloud is lost (landmarks contradict it and the fix
#: disagrees) or the GNSS is trusted over it (an alias the landmarks cannot refute, a lasting
#: disagreement): the evidence says the cloud may be wrong, so half the particles look around
#: the fix (or at the alias found there) instead of κ (spec §7 step 10), enough for that mode to
#: converge beside the cloud's while the fixes choose between them.
LOST_RECOVERY_SHARE = 0.5


@dataclass(frozen=True)
class PlmOptions:
    """PLM settings beyond :class:`lbl.config.PlmConfig` (not yet in the vehicle XML).

    Attributes:
        gnss_sigma_m: position σ per axis of a fix that reports none (``sigma_m`` NaN), metres.
        min_llr: tracks with belief (LLR) ≥ this are observations; None = the SPRT's
            confirmation threshold A (tracks the TFM currently holds as real).
        gnss_model: ``"robust"`` (default): the GNSS term of :mod:`lbl.gnss`; ``"none"``: no
            GNSS in the weights (spec §7: sampling, map section and recovery particles only).
        gnss_sigma_scale: factor on the GNSS σ in that term (> 1 weakens it).
        gnss_tau_s: correlation time of the GNSS error, seconds (single-point receivers: tens of
            seconds; 0 = white noise): the fixes are decorrelated with it and multipath runs are
            told from its drift.
        gnss_white_sigma_m: σ per axis of the fix-to-fix white noise of the GNSS, metres.
        gnss_gate_prob: α of the GNSS consistency gate and run test (χ²₂, 10⁻³: γ = 13.8).
        gnss_run_max_s: a run of off-level fixes lasting longer is believed, seconds (longer than
            a multipath event lasts).
        gnss_outlier: ε, the uniform share of the heavy-tailed GNSS likelihood.
        gnss_heading_tau_s: correlation time of the receiver's heading error, seconds (its
            velocity filter: about a second); the headings are decorrelated with it.
        gnss_speed_sigma_mps: σ of the receiver's Doppler velocity, m/s: its heading's σ grows
            as σ_v / v at low speed (:func:`lbl.localisation.receiver_heading_sigma`).
        gnss_heading_floor_deg: the least σ of a receiver's heading, degrees: the sideslip
            between the velocity it measures and the car's yaw (below 1° in normal driving).
        covariance: ``INNOVATION`` = Σ_i + Σ_m (default, **[deviation]**, for the reason of spec
            §6.3: fused tracks and map landmarks are over-confident, Σ_i alone makes the weights
            collapse onto a few particles), ``TRACK`` = the observation's Σ_i alone (spec §7).
        cutoff_ratio: pairs whose p_ij is below ``cutoff_ratio · ν`` everywhere in the cloud are
            not evaluated (they change P_i by less than that).
        standstill_mps: below this speed the cloud is neither diffused nor resampled.
        resample_min_m: the cloud is resampled only once the car has moved this far since the
            last resampling, metres **[beyond]** (spec §7 skips it at standstill only). The
            weights still take every step's observations, as a running mean (the smoothing),
            but the same landmarks seen again from almost the same place are not multiplied in
            again and again: creeping off at 0.2 m/s, 10 Hz resampling on one ambiguous dash
            collapses the cloud onto one of its modes within a second. A step without landmark
            observations resamples regardless. 0: every moving step. Default 2 m.
        resample_ess: resample only when the effective sample size is below this share of the
            particles.
        regularise: jitter the resampled particles with the regularised particle filter's
            kernel (:meth:`ParticleFilter._kernel_jitter`), so that a resampling keeps the
            cloud's spread instead of collapsing it onto copies of a few particles.
        cog_heading_sigma_deg: heading σ of a start pose whose heading is the course over
            ground (no GNSS heading), degrees.
        map_default_sigma_m: σ of map vertices without covariance, metres.
        gnss_max_age_s: a fix older than this (at the step) is not used, seconds.
        speed_correction: scale the odometry speed by the GNSS speed (spec §4.1, diss. §3.1.3).
        speed_window_s: trailing window of that scale estimate, seconds.
        gnss_latency_s: how late the GNSS stamps are: a fix stamped t is valid at t − latency,
            seconds (a receiver's output delay; the comma2k19 u-blox shows ≈0.1 s); None:
            estimated from the drive (:func:`lbl.localisation.estimate_gnss_latency`).
        systematic_sigma_m: σ per axis of the errors every observation shares and no particle
            can see — the map's registration and the sensors' calibration (a few centimetres
            each) — added to the reported position covariance, metres.
        supported_hold_s: a step is *supported* if landmarks supported the cloud within this
            time, seconds.
        yaw_drift: correct the odometry's heading drift, learnt while landmarks fix the heading
            (:class:`lbl.localisation.YawDrift`).
        yaw_drift_window_s: time constant of that estimate, seconds.
        gyro_bias: take the odometry's yaw-rate bias, estimated from the GNSS's direction of
            travel over minutes, out of the odometry before the tracker and the particle filter
            use it (:func:`lbl.localisation.without_gyro_bias`).
    """

    gnss_sigma_m: float = 1.5
    min_llr: float | None = None
    gnss_model: str = "robust"
    gnss_sigma_scale: float = 1.0
    gnss_tau_s: float = 30.0
    gnss_white_sigma_m: float = 0.2
    gnss_gate_prob: float = 1e-3
    gnss_run_max_s: float = 20.0
    gnss_outlier: float = 1e-3
    gnss_heading_tau_s: float = 1.0
    gnss_speed_sigma_mps: float = 0.1
    gnss_heading_floor_deg: float = 1.0
    covariance: CovarianceMode = CovarianceMode.INNOVATION
    cutoff_ratio: float = 1e-2
    standstill_mps: float = STANDSTILL_MPS
    resample_min_m: float = 2.0
    resample_ess: float = 0.5
    regularise: bool = True
    cog_heading_sigma_deg: float = 5.0
    map_default_sigma_m: float = 0.1
    gnss_max_age_s: float = 1.0
    speed_correction: bool = True
    speed_window_s: float = 30.0
    gnss_latency_s: float | None = None
    systematic_sigma_m: float = 0.05
    supported_hold_s: float = 2.0
    yaw_drift: bool = True
    yaw_drift_window_s: float = 60.0
    gyro_bias: bool = True

    def __post_init__(self) -> None:
        positive = (
            "gnss_sigma_m",
            "gnss_sigma_scale",
            "gnss_white_sigma_m",
            "gnss_run_max_s",
            "gnss_speed_sigma_mps",
            "gnss_heading_floor_deg",
            "cog_heading_sigma_deg",
            "map_default_sigma_m",
            "gnss_max_age_s",
            "speed_window_s",
            "supported_hold_s",
            "yaw_drift_window_s",
        )
        for name in positive:
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"PLM option {name} = {v} must be a finite number > 0")
        if self.gnss_model not in GNSS_MODELS:
            raise ConfigError(
                f"PLM option gnss_model = {self.gnss_model!r} must be one of {GNSS_MODELS}"
            )
        if not 0.0 < self.cutoff_ratio <= 1.0:
            raise ConfigError(f"PLM option cutoff_ratio = {self.cutoff_ratio} not in (0, 1]")
        for name in ("gnss_gate_prob", "gnss_outlier"):
            v = getattr(self, name)
            if not 0.0 < v < 1.0:
                raise ConfigError(f"PLM option {name} = {v} must lie in (0, 1)")
        for name in (
            "standstill_mps", "resample_min_m", "gnss_tau_s", "systematic_sigma_m",
            "gnss_heading_tau_s",
        ):  # fmt: skip
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"PLM option {name} = {v} must be a finite number ≥ 0")
        lat = self.gnss_latency_s
        if lat is not None and not (math.isfinite(lat) and 0.0 <= lat <= 1.0):
            raise ConfigError(f"PLM option gnss_latency_s = {lat} must lie in [0, 1] s")
        if self.min_llr is not None and not math.isfinite(self.min_llr):
            raise ConfigError(f"PLM option min_llr = {self.min_llr} must be finite")

    def gnss_monitor(self) -> GnssMonitor:
        """A fresh :class:`lbl.gnss.GnssMonitor` with these settings."""
        return GnssMonitor(
            gate_prob=self.gnss_gate_prob,
            tau_s=self.gnss_tau_s,
            white_sigma_m=self.gnss_white_sigma_m,
            run_max_s=self.gnss_run_max_s,
            outlier=self.gnss_outlier,
            sigma_scale=self.gnss_sigma_scale,
            heading_tau_s=self.gnss_heading_tau_s,
            heading_min_speed_mps=HEADING_MIN_SPEED_MPS,
        )

    def r_cut_sq(self, nu: float) -> float:
        """The squared normalised distance beyond which p_ij < cutoff_ratio · ν.

        >>> round(PlmOptions().r_cut_sq(1e-3), 3)
        23.026
        """
        return -2.0 * math.log(self.cutoff_ratio * nu)


def _kernel_array(a: ArrayLike) -> FloatArray:
    """A C-contiguous, writeable float64 array (a copy only where needed): the compiled
    kernels take the three kinds' arrays as one tuple, which numba types only if their flags
    agree (a read-only table of one kind beside fresh arrays of the others would not)."""
    return np.require(a, dtype=np.float64, requirements=["C", "W"])


def _empty_obs_arrays(nvert: int) -> tuple[FloatArray, FloatArray]:
    return np.zeros((0, nvert, 2)), np.zeros((0, nvert, 2, 2))


@dataclass(frozen=True, eq=False)
class Observations:
    """The observations of one step: level-2 tracks in the vehicle frame VRF of the step.

    Attributes:
        po_xy: (N_PO, 2) points, metres; ``po_cov`` (N_PO, 2, 2) m²; ``po_weight`` (N_PO,).
        dl_ends: (N_DL, 2, 2) line ends; ``dl_cov`` (N_DL, 2, 2, 2); ``dl_weight`` (N_DL,).
        pl_xy: (V, 2) polyline vertices; ``pl_cov`` (V, 2, 2); ``pl_offsets`` (N_PL + 1,);
            ``pl_weight`` (N_PL,).
        weights are 1, or the tracks' P_T with belief weighting.
    """

    po_xy: FloatArray
    po_cov: FloatArray
    po_weight: FloatArray
    dl_ends: FloatArray
    dl_cov: FloatArray
    dl_weight: FloatArray
    pl_xy: FloatArray
    pl_cov: FloatArray
    pl_offsets: IntArray
    pl_weight: FloatArray

    @property
    def n(self) -> int:
        """Number of observations of all kinds."""
        return int(self.po_weight.size + self.dl_weight.size + self.pl_weight.size)

    @classmethod
    def empty(cls) -> Observations:
        """No observations."""
        return cls.from_tracks({}, min_llr=0.0)

    @classmethod
    def from_tracks(
        cls,
        tracks: Mapping[Kind, LandmarkTable],
        *,
        min_llr: float,
        belief_weighting: bool = False,
    ) -> Observations:
        """Select the tracks with belief ≥ ``min_llr`` (and finite, positive-definite
        covariances) from the TFM's environment model.

        Args:
            tracks: per kind, the level-2 tracks in VRF (``TrackingModel.tracks_vrf``).
            min_llr: the belief threshold.
            belief_weighting: weight each observation by P_T = 1 / (1 + e^−LLR).
        """

        arrays = {k: TrackArrays(t.xy, t.cov, t.offsets, t.belief) for k, t in tracks.items()}
        return cls.from_arrays(arrays, min_llr=min_llr, belief_weighting=belief_weighting)

    @classmethod
    def from_arrays(
        cls,
        tracks: Mapping[Kind, TrackArrays],
        *,
        min_llr: float,
        belief_weighting: bool = False,
    ) -> Observations:
        """:meth:`from_tracks` from the TFM's plain arrays (``TrackingModel.observed_vrf``)."""
        sel = {kind: _selected(tracks.get(kind), min_llr) for kind in Kind}

        def weight(kind: Kind) -> FloatArray:
            t = sel[kind]
            if t is None:
                return np.zeros(0)
            if belief_weighting:
                return np.asarray(special.expit(t.belief), dtype=np.float64)
            return np.ones(t.belief.size)

        po, dl, pl = sel[Kind.PO], sel[Kind.DL], sel[Kind.PL]
        po_xy, po_cov = (po.xy, po.cov) if po else (np.zeros((0, 2)), np.zeros((0, 2, 2)))
        dl_ends, dl_cov = (
            (dl.xy.reshape(-1, 2, 2), dl.cov.reshape(-1, 2, 2, 2)) if dl else _empty_obs_arrays(2)
        )
        return cls(
            po_xy=_kernel_array(po_xy),
            po_cov=_kernel_array(po_cov),
            po_weight=weight(Kind.PO),
            dl_ends=_kernel_array(dl_ends),
            dl_cov=_kernel_array(dl_cov),
            dl_weight=weight(Kind.DL),
            pl_xy=_kernel_array(pl.xy if pl else np.zeros((0, 2))),
            pl_cov=_kernel_array(pl.cov if pl else np.zeros((0, 2, 2))),
            pl_offsets=np.asarray(pl.offsets if pl else np.zeros(1), dtype=np.int64),
            pl_weight=weight(Kind.PL),
        )


def _selected(t: TrackArrays | None, min_llr: float) -> TrackArrays | None:
    """The tracks with belief ≥ ``min_llr`` and finite, positive-definite covariances."""
    from lbl.kernels import valid_tracks  # compiled on first use

    if t is None or t.belief.size == 0:
        return None
    keep = valid_tracks(
        np.ascontiguousarray(t.xy, dtype=np.float64),
        np.ascontiguousarray(t.cov, dtype=np.float64),
        np.ascontiguousarray(t.offsets, dtype=np.int64),
        np.ascontiguousarray(t.belief, dtype=np.float64),
        float(min_llr),
    )
    if keep.all():
        return t
    if not keep.any():
        return None
    counts = np.diff(t.offsets)[keep]
    vert = np.repeat(keep, np.diff(t.offsets))
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    return TrackArrays(t.xy[vert], t.cov[vert], offsets, t.belief[keep])


# --------------------------------------------------------------------------------------------
# Small pure pieces


def union_probability(p: ArrayLike) -> FloatArray:
    """P = 1 − Π_j (1 − p_j) over the last axis, in log space (spec §7 step 4, eq. 4.52).

    >>> float(union_probability([0.5, 0.5]))
    0.75
    """
    q = np.asarray(p, dtype=np.float64)
    with np.errstate(divide="ignore"):
        return np.asarray(-np.expm1(np.sum(np.log1p(-q), axis=-1)), dtype=np.float64)


def union_probability_sum(p: ArrayLike) -> FloatArray:
    """P = Σ_j p_j Π_{k>j} (1 − p_k) over the last axis: eq. 4.52 as the dissertation writes it
    (the reference the closed form :func:`union_probability` is tested against).

    >>> float(union_probability_sum([0.5, 0.5]))
    0.75
    """
    q = np.asarray(p, dtype=np.float64)
    tail = np.flip(np.cumprod(np.flip(1.0 - q, axis=-1), axis=-1), axis=-1)  # Π_{k≥j}
    after = np.concatenate([tail[..., 1:], np.ones((*q.shape[:-1], 1))], axis=-1)  # Π_{k>j}
    return np.asarray(np.sum(q * after, axis=-1), dtype=np.float64)


def effective_sample_size(weights: ArrayLike) -> float:
    """ESS = 1 / Σ w² of normalised weights.

    >>> effective_sample_size(np.full(4, 0.25))
    4.0
    """
    w = np.asarray(weights, dtype=np.float64)
    return _ess_normalised(w / w.sum())


def _ess_normalised(w: FloatArray) -> float:
    """:func:`effective_sample_size` of (F,) weights that sum to 1."""
    return float(1.0 / np.sum(w * w))


def low_variance_resample(weights: ArrayLike, n: int, rng: np.random.Generator) -> IntArray:
    """Low-variance (systematic) resampling: indices of ``n`` new particles.

    One uniform draw u ∈ [0, 1/n); the k-th pointer sits at u + k/n on the cumulative weights,
    so particle f is copied ⌊n w_f⌋ or ⌈n w_f⌉ times (unbiased: E[copies] = n w_f).

    Args:
        weights: (F,) non-negative weights (need not be normalised).
        n: number of particles to draw (≥ 0).
        rng: the generator of the one uniform draw.

    Returns:
        (n,) int64 indices into the old particles, non-decreasing.
    """
    w = np.asarray(weights, dtype=np.float64)
    total = float(w.sum())
    # all finite and ≥ 0 ⟺ min ≥ 0 (False for NaN) and max < ∞
    valid = w.size > 0 and total > 0.0 and w.min() >= 0.0 and w.max() < math.inf
    if n < 0 or not valid:
        raise LocalisationError("cannot resample: weights must be finite, ≥ 0, not all zero")
    c = np.divide(w, total)
    np.cumsum(c, out=c)
    c[-1] = 1.0
    u = np.arange(n, dtype=np.float64)  # (draw + k) / n, in place
    u += rng.random()
    u /= n
    idx = np.searchsorted(c, u, side="right").astype(np.int64, copy=False)
    return np.minimum(idx, w.size - 1, out=idx)


def weighted_mean_pose(poses: FloatArray, weights: FloatArray) -> FloatArray:
    """Weighted mean pose: mean position and circular mean of yaw (atan2 of mean sin, cos).

    Args:
        poses: (F, 3) x, y, yaw.
        weights: (F,) normalised weights.

    Returns:
        (3,) the mean pose.
    """
    return _mean_pose_normalised(poses, weights / weights.sum(), _yaw_trig(poses))


def _yaw_trig(poses: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(sin ψ, cos ψ), (F,) each, of (F, 3) poses: what :func:`weighted_mean_pose` needs of
    them whatever the weights (computed once for both means of a step)."""
    yaw = poses[:, 2]
    return np.sin(yaw), np.cos(yaw)


def _mean_pose_normalised(
    poses: FloatArray, w: FloatArray, trig: tuple[FloatArray, FloatArray]
) -> FloatArray:
    """:func:`weighted_mean_pose` with (F,) weights ``w`` that sum to 1 and the poses'
    :func:`_yaw_trig`."""
    xy = w @ poses[:, :2]
    yaw = math.atan2(float(w @ trig[0]), float(w @ trig[1]))
    return np.array([xy[0], xy[1], yaw])


def weighted_covariance(poses: FloatArray, weights: FloatArray, mean: FloatArray) -> FloatArray:
    """Weighted covariance of (x, y, ψ) about ``mean`` (yaw residuals wrapped): (3, 3)."""
    return _covariance_normalised(poses, weights / weights.sum(), mean)


def _covariance_normalised(poses: FloatArray, w: FloatArray, mean: FloatArray) -> FloatArray:
    """:func:`weighted_covariance` with (F,) weights ``w`` that sum to 1."""
    # column by column (NumPy is slow on rows of three), into the memory layout (C or F order)
    # that ``r = poses - mean`` and ``r * w[:, None]`` would have: the same product (BLAS sums
    # in an order that depends on it)
    r = np.empty_like(poses, dtype=np.float64)
    rw = np.empty_like(r)
    for k in range(3):
        np.subtract(poses[:, k], mean[k], out=r[:, k])
    r[:, 2] = wrap_angle(r[:, 2])
    for k in range(3):
        np.multiply(r[:, k], w, out=rw[:, k])
    return np.asarray(rw.T @ r, dtype=np.float64)


def floored_covariance(cov: FloatArray, config: PlmConfig) -> FloatArray:
    """The (3, 3) covariance of (x, y, ψ) with no direction below the motion noise of one step
    at standstill **[beyond]**: the eigenvalues of the position block raised to s0², the
    heading variance to ψ0² (the sum of the covariance and a positive semi-definite matrix).

    A cloud resampled onto a few particles spreads by less than the filter can resolve, and its
    sample covariance can be (near-)singular (one Karlsruhe output had a determinant of
    7·10⁻²⁴ m⁴), which a consumer of the covariance cannot invert. A cloud spread wider in
    every direction is reported as it is.
    """
    out = np.array(cov, dtype=np.float64)
    if not _clearly_above(out, config.s0_m**2):
        lam, vec = np.linalg.eigh(out[:2, :2])
        raise_xy = np.maximum(config.s0_m**2 - lam, 0.0)
        out[:2, :2] += (vec * raise_xy) @ vec.T
    out[2, 2] = max(out[2, 2], math.radians(config.psi0_deg) ** 2)
    return out


def _clearly_above(cov: FloatArray, floor: float) -> bool:
    """Whether both eigenvalues of the position block of ``cov`` (3, 3) (its lower triangle,
    as :func:`numpy.linalg.eigh` reads it) exceed ``floor`` by far more than any rounding
    error, and its off-diagonal is not zero: :func:`floored_covariance` then adds exact zeros,
    and its eigendecomposition can be skipped."""
    a, b, c = float(cov[0, 0]), float(cov[1, 0]), float(cov[1, 1])
    if b == 0.0 or cov[0, 1] == 0.0:  # a −0.0 would turn into +0.0
        return False
    margin = 1e-9 * (abs(a) + abs(c) + abs(b))
    return 0.5 * (a + c) - math.hypot(0.5 * (a - c), b) - floor > margin


def particle_count(cov_xy: ArrayLike, config: PlmConfig) -> int:
    """The next particle count from the position uncertainty (eq. 4.63).

    a = √λ_max(Σ_xy): F_max if a ≥ ε_max, F_min if a ≤ ε_min, linear in between.

    >>> particle_count(np.eye(2) * 1.1**2, PlmConfig())
    600
    """
    a = math.sqrt(max(float(largest_eigenvalue(np.asarray(cov_xy, dtype=np.float64))), 0.0))
    c = config
    if a >= c.eps_max_m:
        return c.f_max
    if a <= c.eps_min_m:
        return c.f_min
    f = (c.f_max - c.f_min) / (c.eps_max_m - c.eps_min_m) * (a - c.eps_min_m) + c.f_min
    return round(f)


def sample_poses(
    center: ArrayLike,
    sigma_xy_m: float,
    sigma_yaw_rad: float,
    n: int,
    *,
    rng: np.random.Generator,
    halton: qmc.Halton | None = None,
) -> FloatArray:
    """``n`` poses around ``center`` (spec §7 step 1).

    With a Halton engine: its next low-discrepancy points, mapped through the normal inverse
    CDF (deterministic given the engine's seed); else Gaussian pseudo-random draws from ``rng``.

    Args:
        center: (3,) x, y metres and yaw radians.
        sigma_xy_m: σ per position axis, metres.
        sigma_yaw_rad: σ of yaw, radians.
        n: number of poses.
        rng: the generator (Gaussian sampler).
        halton: a 3-D Halton engine, or None.

    Returns:
        (n, 3) poses, yaw wrapped to (−π, π].
    """
    c = np.asarray(center, dtype=np.float64)
    if n <= 0:
        return np.zeros((0, 3))
    if halton is not None:
        u = np.clip(halton.random(n), 1e-9, 1.0 - 1e-9)
        z = special.ndtri(u)
    else:
        z = rng.standard_normal((n, 3))
    out = c + z * np.array([sigma_xy_m, sigma_xy_m, sigma_yaw_rad])
    out[:, 2] = wrap_angle(out[:, 2])
    return np.asarray(out, dtype=np.float64)


def motion_update(
    poses: FloatArray,
    delta: ArrayLike,
    config: PlmConfig,
    rng: np.random.Generator,
    *,
    moving: bool = True,
) -> FloatArray:
    """Apply an ego-motion increment to every particle (spec §7 step 2).

    Noise only on the longitudinal axis and on ψ: σ_s = max(s0, k_s |Δs|),
    σ_ψ = max(ψ0, k_ψ |Δψ|). At standstill (``moving`` False) the increment is applied without
    noise.

    Args:
        poses: (F, 3) particles, ENU.
        delta: (3,) the motion in the earlier vehicle frame (dx, dy metres, dψ radians).
        config: s0, k_s, ψ0, k_ψ.
        rng: the generator of the noise.
        moving: whether the car moves.

    Returns:
        (F, 3) moved particles.
    """
    dx, dy, dpsi = np.asarray(delta, dtype=np.float64).tolist()
    f = poses.shape[0]
    step_x: FloatArray | float = dx
    step_psi: FloatArray | float = dpsi
    if moving and f:
        sig_s = max(config.s0_m, config.k_s * math.hypot(dx, dy))
        sig_psi = max(math.radians(config.psi0_deg), config.k_psi * abs(dpsi))
        z = rng.standard_normal((f, 2))
        step_x = dx + sig_s * z[:, 0]
        step_psi = dpsi + sig_psi * z[:, 1]
    return _compose_steps(poses, step_x, dy, step_psi)


def _compose_steps(
    poses: FloatArray, dx: FloatArray | float, dy: float, dpsi: FloatArray | float
) -> FloatArray:
    """:func:`lbl.frames.se2_compose` of (F, 3) poses with the steps (dx, dy, dψ), dx and dψ
    (F,) or one for all, dy one for all (the same operations, without the (F, 3) steps)."""
    yaw = poses[:, 2]
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.empty(poses.shape)
    out[:, 0] = poses[:, 0] + c * dx - s * dy
    out[:, 1] = poses[:, 1] + s * dx + c * dy
    out[:, 2] = wrap_angle(yaw + dpsi)
    return out


# --------------------------------------------------------------------------------------------
# The sensor model


@dataclass(frozen=True)
class SensorModelResult:
    """What the sensor model found at one step.

    Attributes:
        log_likelihood: (F,) ln ω_f = Σ_i b_i ln max(ν, P_i) over all observations (those
            without a map candidate have P_i = ν).
        used: number of observations that had at least one map candidate.
        pairs: number of (observation, map landmark) pairs evaluated per particle.
    """

    log_likelihood: FloatArray
    used: int
    pairs: int


#: Terms e^{−r²/2} below ν·e^{−SKIP_MARGIN} are left out of the closed form (their r² need not
#: go through exp and log1p): they change ln max(ν, P) by a relative 3·10⁻⁷ at most per term.
SKIP_MARGIN = 15.0


def sog_log_likelihood(
    poses: FloatArray,
    obs: Observations,
    section: MapSection,
    *,
    nu: float,
    options: PlmOptions,
    center: FloatArray | None = None,
    index: MapIndex | None = None,
) -> SensorModelResult:
    """The sum-of-Gaussians sensor model (spec §7 step 4) for every particle.

    The candidates of every observation come from one search around ``center`` per particle
    group (:func:`lbl.kernels.particle_groups`), widened by the group's spread; r² and the
    closed form 1 − Π(1 − p) run compiled (:func:`lbl.kernels.sog_points`,
    :func:`lbl.kernels.sog_lines`), costing O(F·N·k) for k candidates per observation.

    Args:
        poses: (F, 3) particles, ENU.
        obs: the observations in the vehicle frame.
        section: the map section of this step.
        nu: the floor ν.
        options: covariance mode, cut-off, belief weighting is carried by ``obs`` weights.
        center: (3,) pose the candidate search is centred on (default: the plain mean).
        index: the map index (for polylines that leave the search radius); optional.

    Returns:
        The per-particle log likelihood and counts.
    """
    from lbl.kernels import particle_groups, sog_lines, sog_points  # compiled on first use

    f = poses.shape[0]
    poses = np.ascontiguousarray(poses, dtype=np.float64)
    if center is None:
        center = weighted_mean_pose(poses, np.ones(f))
    c = np.ascontiguousarray(center, dtype=np.float64)
    order, gstart, spread = particle_groups(
        poses, c, obs.po_xy, obs.dl_ends.reshape(-1, 2), obs.pl_xy
    )
    common = (
        poses, order, gstart, spread, c, options.r_cut_sq(nu),
        options.covariance is CovarianceMode.INNOVATION, math.log(nu),
        -2.0 * math.log(nu) + 2.0 * SKIP_MARGIN,
    )  # fmt: skip
    ll = np.zeros(f)
    used = np.zeros(gstart.size - 1, dtype=np.int64)
    pairs = 0.0
    if obs.po_weight.size:
        u, p = sog_points(
            obs.po_xy[:, None], obs.po_cov[:, None], obs.po_weight, section.po_xy[:, None],
            section.po_cov[:, None], *common, ll,
        )  # fmt: skip
        used, pairs = used + u, pairs + p
    if obs.dl_weight.size:
        u, p = sog_points(
            obs.dl_ends, obs.dl_cov, obs.dl_weight, section.dl_ends, section.dl_cov, *common, ll
        )
        used, pairs = used + u, pairs + p
    if obs.pl_weight.size:
        u, p = sog_lines(  # type: ignore[call-arg]  # (the section's arrays unpacked)
            obs.pl_xy, obs.pl_cov, obs.pl_offsets, obs.pl_weight, *_section_lines(section, index),
            *common, ll,
        )  # fmt: skip
        used, pairs = used + u, pairs + p
    return SensorModelResult(ll, int(used.max(initial=0)), round(pairs / max(f, 1)))


def _section_lines(section: MapSection, index: MapIndex | None) -> tuple[Any, ...]:
    """The section's PL arrays for :func:`lbl.kernels.sog_lines`, with the vertex ranges of its
    whole lines in the map's PL table (none without ``index``)."""
    if index is None:
        xy, lo, hi = np.zeros((0, 2)), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    else:
        table = index.tables[Kind.PL]
        rows = section.rows[Kind.PL]
        xy, lo, hi = table.xy, table.offsets[rows], table.offsets[rows + 1]
    return (
        section.seg_a, section.seg_b, section.seg_cov, section.seg_line, section.seg_first,
        section.seg_last, np.ascontiguousarray(xy, dtype=np.float64),
        np.ascontiguousarray(lo, dtype=np.int64), np.ascontiguousarray(hi, dtype=np.int64),
    )  # fmt: skip


# --------------------------------------------------------------------------------------------
# The filter


@dataclass(frozen=True)
class PlmStep:
    """The output of one PLM step Υ_τ (spec §7 step 7), in ENU.

    Attributes:
        t_ns: the TFM stamp of the step.
        pose_enu: (3,) weighted mean x, y (metres) and circular-mean yaw (radians).
        cov: (3, 3) the reported covariance of (x, y, ψ): the cloud's weighted covariance,
            floored by :func:`floored_covariance`, plus the systematic σ on the position: m²,
            m·rad, rad².
        particles: particles behind this estimate.
        ess: effective sample size of the weights.
        observations: landmark observations that had map candidates.
        gnss_used: whether a GNSS fix weighed the particles.
        resampled: whether the cloud was resampled after this step.
        section: map landmarks in the section.
        pairs: (observation, map) pairs evaluated per particle.
        gnss_rejected: whether a new fix was kept out of the weights (inconsistent with a
            cloud the landmarks support, or part of a multipath run).
        explained: how many observations the cloud explains (Σ_i of (ln P_i − ln ν)/(−ln ν),
            weighted over the particles: 1 for an observation on its map landmark, 0 for one at
            the ν floor).
        supported: whether landmarks supported the cloud within ``supported_hold_s``.
        hpl_m: the horizontal protection level, metres (:func:`protection_level`).
    """

    t_ns: int
    pose_enu: FloatArray
    cov: FloatArray
    particles: int
    ess: float
    observations: int
    gnss_used: bool
    resampled: bool
    section: int
    pairs: int
    gnss_rejected: bool = False
    explained: float = 0.0
    supported: bool = False
    hpl_m: float = math.nan


def protection_level(
    cov_xy: FloatArray,
    poses: FloatArray,
    w: FloatArray,
    mean: FloatArray,
    systematic_sigma_m: float,
) -> float:
    """The horizontal protection level: a radius that holds the true position with probability
    1 − 10⁻³ (:data:`HPL_RISK`), metres **[beyond]**.

    The larger of two bounds: the Gaussian one of the reported covariance, K·√λ_max with
    K = √χ²₂⁻¹(1 − 10⁻³) = 3.72 (exact for an isotropic error, conservative otherwise); and the
    radius around the mean that holds 1 − 10⁻³ of the particles' weight plus K times the
    systematic σ (a cloud of several modes, which its covariance understates).

    Args:
        cov_xy: (2, 2) the reported position covariance, m².
        poses: (F, 3) the particles; ``w`` (F,) their normalised weights.
        mean: (3,) the weighted mean.
        systematic_sigma_m: σ per axis of the errors no particle sees, metres.

    >>> round(protection_level(np.eye(2) * 0.01, np.zeros((1, 3)), np.ones(1), np.zeros(3), 0.0), 3)
    0.372
    """
    gauss = HPL_K * math.sqrt(max(float(largest_eigenvalue(cov_xy)), 0.0))
    r = np.hypot(poses[:, 0] - mean[0], poses[:, 1] - mean[1])
    order = np.argsort(r)
    cum = np.cumsum(w[order])
    k = min(int(np.searchsorted(cum, (1.0 - HPL_RISK) * cum[-1])), r.size - 1)
    return max(gauss, float(r[order[k]]) + HPL_K * systematic_sigma_m)


class ParticleFilter:
    """The PLM's particle cloud and its step.

    Args:
        index: the map's spatial index.
        config: the PLM settings (spec §15).
        rng: the generator of every random draw (sampling, motion noise, resampling).
        options: settings beyond the config.
    """

    def __init__(
        self,
        index: MapIndex,
        config: PlmConfig,
        rng: np.random.Generator,
        options: PlmOptions | None = None,
    ) -> None:
        self.index = index
        self.config = config
        self.options = options or PlmOptions()
        self.rng = rng
        # the probes for aliases draw from a stream of their own: looking never changes the
        # filter's draws
        self._probe_rng = rng.spawn(1)[0]
        self.poses: FloatArray = np.zeros((0, 3))
        self.log_weight: FloatArray = np.zeros(0)
        self._gnss_acc: FloatArray = np.zeros(0)  # the GNSS log weights since the resampling
        self._halton = (
            qmc.Halton(d=3, scramble=True, rng=rng) if config.sampler == "halton" else None
        )
        self._moved_m = 0.0  # path since the last resampling
        self._supported_t: int | None = None  # last step at which landmarks supported the cloud
        self._contradicted_since: int | None = None  # first step of observations contradicting it
        self._alias: FloatArray | None = None  # poses of an alias found at the fix, to seed
        self._ambiguous = False  # landmarks cannot refute the inconsistent fixes (an alias)
        # how far the cloud may have moved unseen since the GNSS last agreed with it while
        # landmarks supported it (inf: never), metres: HPL_K σ of its widest spread since
        self._reach_m = math.inf
        self._agree_since: int | None = None  # first of the consistent fixes since the last not
        self._confirmed = False  # the start survived the longest GNSS error run (``_posterior``)
        self._doubted_t: int | None = None  # last step the fix's place explained them better
        self._checked_t: int | None = None  # last check of a fix against the landmarks
        self.gnss = self.options.gnss_monitor()

    @property
    def initialised(self) -> bool:
        """Whether the cloud has been sampled."""
        return bool(self.poses.shape[0] > 0)

    @property
    def weights(self) -> FloatArray:
        """(F,) normalised weights."""
        full = self.log_weight + self._gnss_acc
        w = np.exp(full - full.max())
        return np.asarray(w / w.sum())

    def sample(
        self, fix: GnssFix, n: int, yaw: float | None = None, *, probe: bool = False
    ) -> FloatArray:
        """``n`` particles around a GNSS pose (its yaw, or ``yaw`` where it has none); drawn
        from the probes' own stream, pseudo-random, if ``probe``."""
        center = np.array(fix.pose_enu, dtype=np.float64)
        sigma_yaw = fix.heading_sigma_rad
        if not fix.has_heading:
            if yaw is None:
                raise LocalisationError("cannot sample particles: no heading known")
            center[2] = yaw
        if probe:
            return sample_poses(center, fix.sigma_m, sigma_yaw, n, rng=self._probe_rng)
        return sample_poses(center, fix.sigma_m, sigma_yaw, n, rng=self.rng, halton=self._halton)

    def initialise(self, fix: GnssFix) -> None:
        """Sample F_max particles around the fix with uniform weights (spec §7 step 1)."""
        self.poses = self.sample(fix, self.config.f_max)
        self.log_weight = np.full(self.config.f_max, -math.log(self.config.f_max))
        self._gnss_acc = np.zeros(self.config.f_max)
        self._agree_since, self._confirmed = None, False
        self.gnss.start(fix)

    def predict(self, delta: ArrayLike, *, moving: bool = True) -> None:
        """Move every particle by an ego-motion increment (spec §7 step 2)."""
        self._require()
        d = np.asarray(delta, dtype=np.float64)
        self._moved_m += math.hypot(float(d[0]), float(d[1]))
        self.poses = motion_update(self.poses, d, self.config, self.rng, moving=moving)

    def estimate(self) -> tuple[FloatArray, FloatArray]:
        """(mean pose (3,), covariance (3, 3)) of the current cloud."""
        self._require()
        w = self.weights
        mean = weighted_mean_pose(self.poses, w)
        return mean, weighted_covariance(self.poses, w, mean)

    def _require(self) -> None:
        if not self.initialised:
            raise LocalisationError("the particle filter has not been initialised")

    def update(
        self, t_ns: int, obs: Observations, fix: GnssFix | None, speed_mps: float
    ) -> PlmStep:
        """Weigh, estimate and resample (spec §7 steps 3–10).

        Args:
            t_ns: the step's stamp.
            obs: the observations in the vehicle frame of ``t_ns``.
            fix: the GNSS pose at ``t_ns`` (None: no recent fix).
            speed_mps: the vehicle's speed (standstill suspends resampling).

        Returns:
            The step's estimate.
        """
        self._require()
        cfg, opt = self.config, self.options
        w_prev = self.weights
        trig = _yaw_trig(self.poses)  # the same for every mean of the step
        center = _mean_pose_normalised(self.poses, w_prev / w_prev.sum(), trig)
        section = self.index.section(center[:2], cfg.map_radius_m)  # the one query per step
        ll = np.zeros(self.poses.shape[0])
        used = pairs = 0
        if obs.n and not section.empty:
            sm = sog_log_likelihood(
                self.poses, obs, section, nu=cfg.nu, options=opt, center=center, index=self.index
            )
            used, pairs = sm.used, sm.pairs
            if used:
                ll += sm.log_likelihood
        w_land, explained = self._landmark_posterior(ll, w_prev, obs, used)
        supported, contradicted = self._support(t_ns, obs, section, used, explained)
        verdict = None
        if fix is not None:  # the cloud under this step's landmarks, for all the GNSS tests
            mean_l = _mean_pose_normalised(self.poses, w_land, trig)
            cov_l = _covariance_normalised(self.poses, w_land, mean_l)
            if contradicted:
                # the cloud is in doubt only if the fix is the better place: at the end of the
                # map, unmapped landmarks contradict every place alike
                contradicted = self._explained_at(
                    fix, obs, section, w=w_land, mean=mean_l, cov=cov_l
                )
            verdict = self.gnss.assess(
                fix, mean_l[:2], cov_l[:2, :2], supported=supported, contradicted=contradicted,
                t_ns=t_ns,
            )  # fmt: skip
        self._agreement(t_ns, verdict, supported, None if fix is None else cov_l)
        if verdict is not None and fix is not None and verdict.new and used and supported:
            verdict = self._against_landmarks(
                t_ns, verdict, fix, obs, section, best_ll=float(ll.max()), w=w_land,
                mean=mean_l, cov=cov_l,
            )  # fmt: skip
        doubting = self._doubting(t_ns)
        if (
            verdict is not None
            and verdict.trusted
            and supported
            and (self._carried(verdict) or not self._ambiguous)
        ):
            # the landmarks support the cloud and either refute every alias at the fixes or
            # have carried it since the GNSS last agreed with it, to a fix beyond where it
            # could have moved unseen since (the car cannot jump): the GNSS has a lasting bias
            # (an urban canyon), however long it disagrees, and is not trusted
            verdict = self.gnss.distrust(verdict)
        gnss_used = verdict is not None and verdict.weighs and opt.gnss_model == "robust"
        ll_gnss = np.zeros(self.poses.shape[0])
        if gnss_used and fix is not None and verdict is not None:
            ll_gnss += gnss_log_likelihood(self.poses, fix, verdict.sigma_eff_m, opt.gnss_outlier)
        if fix is not None and opt.gnss_model == "robust":
            weighed = self._weigh_heading(
                ll_gnss, fix, w_land, float(mean_l[2]), speed_mps=speed_mps, t_ns=t_ns
            )
            gnss_used = weighed or gnss_used
        informative = used > 0 or gnss_used
        w_post = w_prev
        if informative:
            total = ll + ll_gnss
            w_post = w_prev * np.exp(total - total.max())
            w_post /= w_post.sum()
        w = self._smoothed(ll if used else None, ll_gnss if gnss_used else None)
        mean, cov, reported, hpl = self._posterior(
            w_post, trig, supported, verdict, fix, cover=self._ambiguous or doubting
        )
        ess = _ess_normalised(w_post / w_post.sum())
        n_now = self.poses.shape[0]
        resample = self._resample_if_due(
            w, w_post, mean, cov, verdict=verdict, fix=fix, informative=informative, used=used,
            speed_mps=speed_mps, supported=supported,
        )  # fmt: skip
        return PlmStep(
            t_ns=int(t_ns),
            pose_enu=mean,
            cov=reported,
            particles=n_now,
            ess=ess,
            observations=used,
            gnss_used=gnss_used,
            resampled=resample,
            section=len(section),
            pairs=pairs,
            gnss_rejected=verdict is not None and verdict.rejected,
            explained=explained,
            supported=supported,
            hpl_m=hpl,
        )

    def _smoothed(self, ll_land: FloatArray | None, ll_gnss: FloatArray | None) -> FloatArray:
        """The weights the particles keep (normalised (F,)), updating the two parts they are
        stored in: the landmark part is smoothed (spec §7 step 6: α of this step's landmark
        likelihood, 1 − α of the previous weights), because consecutive steps see the same
        fused tracks and their likelihoods repeat one another; the GNSS part accumulates as
        importance weights do, until the next resampling, because the GNSS terms are
        decorrelated already (:mod:`lbl.gnss`: each carries only its share of information, too
        little to show at any one step, and smoothing would throw it away)."""
        alpha = self.config.smoothing_alpha
        if ll_land is not None:
            part = np.exp(self.log_weight - self.log_weight.max())
            part /= part.sum()
            new = np.exp(ll_land - ll_land.max())
            part = alpha * new / new.sum() + (1.0 - alpha) * part
            with np.errstate(divide="ignore"):
                self.log_weight = np.log(part / part.sum())
        if ll_gnss is not None:
            self._gnss_acc = self._gnss_acc + ll_gnss
            self._gnss_acc -= self._gnss_acc.max()
        return self.weights

    def _posterior(
        self,
        w_post: FloatArray,
        trig: tuple[FloatArray, FloatArray],
        supported: bool,
        verdict: GnssVerdict | None,
        fix: GnssFix | None,
        *,
        cover: bool,
    ) -> tuple[FloatArray, FloatArray, FloatArray, float]:
        """(mean (3,), covariance (3, 3), reported covariance (3, 3), HPL m) of the posterior.

        The estimate is the posterior of the particles (prior weights × likelihood); the
        smoothing (spec §7 step 6) only shapes the resampling, so that the particles the
        likelihood rejects now — the recovery particles among them — survive in part.
        Without landmarks supporting it the pose is a GNSS (and odometry) solution, whose error
        a multipath run or a wrong start can take anywhere: no protection is claimed. Nor is it
        before the start is confirmed (:meth:`_confirm`). While the fix may be right (``cover``:
        an alias at it, or landmarks that explain it better) the protection covers it too."""
        cfg, opt = self.config, self.options
        wn = w_post / w_post.sum()
        mean = _mean_pose_normalised(self.poses, wn, trig)
        cov = _covariance_normalised(self.poses, wn, mean)
        reported = floored_covariance(cov, cfg)
        reported[:2, :2] += opt.systematic_sigma_m**2 * np.eye(2)
        hpl = (
            protection_level(reported[:2, :2], self.poses, wn, mean, opt.systematic_sigma_m)
            if supported and self._confirmed
            else math.inf
        )
        if verdict is not None and fix is not None and (verdict.trusted or cover):
            # either may be right: the protection covers the fix, and the covariance is the
            # second moment, about the reported mean, of the two places with equal weights
            hpl = max(hpl, verdict.offset_m + HPL_K * fix.sigma_m)
            nu = np.asarray(fix.pose_enu[:2], dtype=np.float64) - mean[:2]
            alias = fix.sigma_m**2 * np.eye(2) + np.outer(nu, nu)
            reported[:2, :2] = 0.5 * (reported[:2, :2] + alias)
        return mean, cov, reported, hpl

    def _resample_if_due(
        self,
        w: FloatArray,
        w_post: FloatArray,
        mean: FloatArray,
        cov: FloatArray,
        *,
        verdict: GnssVerdict | None,
        fix: GnssFix | None,
        informative: bool,
        used: int,
        speed_mps: float,
        supported: bool,
    ) -> bool:
        """Resample when due (spec §7 steps 8–10); whether it resampled.

        Due means: the weights ``w`` have degenerated (ESS below ``resample_ess`` of the
        particles), the car moved ``resample_min_m`` since the last
        resampling (the path rule is for landmarks seen again from almost the same place: a
        step without them has nothing to multiply in again), and it is not standing; or the
        cloud is lost (to seed its recovery particles, informative or not). ``w`` are the
        weights of :meth:`_smoothed`; ``w_post`` (the posterior) is not used.
        """
        cfg, opt = self.config, self.options
        far = self._moved_m >= opt.resample_min_m or used == 0
        far = far and _ess_normalised(w) < opt.resample_ess * w.size
        lost = verdict is not None and verdict.lost
        resample = ((informative and far) or lost) and speed_mps >= opt.standstill_mps
        if resample:
            self._moved_m = 0.0
            # a cloud that observes landmarks but is not supported by them may sit on a wrong
            # mode: recovery particles, judged by the same landmarks, may find the right one
            doubt = used > 0 and not supported
            seeds = verdict is not None and (verdict.seeds or doubt)
            seed = fix if seeds or self._alias is not None else None
            share = LOST_RECOVERY_SHARE if lost or self._alias is not None else cfg.kappa
            self._resample(w, particle_count(cov[:2, :2], cfg), seed, float(mean[2]), share)
        return resample

    def _weigh_heading(
        self,
        ll: FloatArray,
        fix: GnssFix,
        w: FloatArray,
        mean_yaw: float,
        *,
        speed_mps: float,
        t_ns: int,
    ) -> bool:
        """Add the fix's heading term to ``ll`` in place if the monitor lets it weigh
        (:meth:`lbl.gnss.GnssMonitor.assess_heading`) against the cloud's yaw (weights ``w``,
        circular mean ``mean_yaw``); whether it did."""
        if not fix.heading_measured:
            return False
        var_yaw = float(w @ np.square(np.angle(np.exp(1j * (self.poses[:, 2] - mean_yaw)))))
        sigma = self.gnss.assess_heading(fix, mean_yaw, var_yaw, speed_mps=speed_mps, t_ns=t_ns)
        if sigma is None:
            return False
        ll += heading_log_likelihood(
            self.poses[:, 2], float(fix.pose_enu[2]), sigma, self.options.gnss_outlier
        )
        return True

    def _explained_at(
        self,
        fix: GnssFix,
        obs: Observations,
        section: MapSection,
        *,
        w: FloatArray,
        mean: FloatArray,
        cov: FloatArray,
    ) -> bool:
        """Whether a place near the fix, outside the region the cloud claims (weights ``w``,
        mean pose ``mean``, covariance ``cov``; :meth:`_outside`), explains the observations
        better than the cloud by :data:`ALIAS_MARGIN`.

        Both sides are searched alike: the best of :data:`ALIAS_PROBES` particles of the
        cloud, and of as many drawn around the fix as recovery particles, each refined twice
        by half as many draws around the best so far with a quarter of the spread. A place
        that explains a pole must be found to a decimetre, which a few dozen draws over the
        fix's σ (1.5 m) rarely are, while lane lines fit anywhere across their lane and lead
        the search; and an optimised place must be held against an optimised cloud, or a
        cloud a few centimetres off the observations' best fit (a map's error) loses to any
        place near the fix that the search tunes to them."""
        if not obs.n or section.empty:
            return False
        at_fix = self.sample(fix, ALIAS_PROBES, yaw=float(mean[2]), probe=True)
        idx = self._probe_rng.choice(self.poses.shape[0], size=ALIAS_PROBES, p=w)
        sigmas = (0.25 * fix.sigma_m, 0.25 * fix.heading_sigma_rad)
        (ll_cloud, _), (ll_fix, place) = self._best_near(
            [self.poses[idx], at_fix], obs, section, sigmas
        )
        return ll_fix > ll_cloud + ALIAS_MARGIN and self._outside(place, mean, cov)

    def _best_near(
        self,
        starts: Sequence[FloatArray],
        obs: Observations,
        section: MapSection,
        sigmas: tuple[float, float],
    ) -> list[tuple[float, FloatArray]]:
        """For every set of ``starts`` (each (P, 3)): (best landmark log-likelihood, its pose
        (3,)) over the set and two rounds of P/2 draws around its best so far, with the
        spreads ``sigmas`` (position m, yaw rad) and then a quarter of them
        (:meth:`_explained_at`). The sets are searched side by side, one sensor-model call per
        round."""
        cfg, opt = self.config, self.options
        sigma, sigma_yaw = sigmas
        sets = list(starts)
        best = [(-math.inf, s[0]) for s in sets]
        for _ in range(3):
            probes = np.concatenate(sets)
            sm = sog_log_likelihood(probes, obs, section, nu=cfg.nu, options=opt, index=self.index)
            ll = np.asarray(sm.log_likelihood)
            at = 0
            for i, group in enumerate(sets):
                k = int(np.argmax(ll[at : at + group.shape[0]]))
                if float(ll[at + k]) > best[i][0]:
                    best[i] = (float(ll[at + k]), group[k])
                at += group.shape[0]
            n = max(sets[0].shape[0] // 2, 1)
            sets = [sample_poses(c, sigma, sigma_yaw, n, rng=self._probe_rng) for _, c in best]
            sigma, sigma_yaw = 0.25 * sigma, 0.25 * sigma_yaw
        return [(b, np.asarray(c)) for b, c in best]

    def _outside(self, place: FloatArray, mean: FloatArray, cov: FloatArray) -> bool:
        """Whether ``place`` lies outside the region the cloud claims: its covariance ``cov``
        and the systematic σ, at the protection level's risk."""
        nu = np.asarray(place[:2], dtype=np.float64) - mean[:2]
        s = cov[:2, :2] + self.options.systematic_sigma_m**2 * np.eye(2)
        return float(nu @ np.linalg.solve(s, nu)) > HPL_K**2

    def _agreement(
        self, t_ns: int, verdict: GnssVerdict | None, supported: bool, cov: FloatArray | None
    ) -> None:
        """Keep account of the GNSS agreeing with the cloud (covariance ``cov`` under this
        step's landmarks; None without a fix): the reach (a fix within its 95 % region of a
        supported cloud, not just inside the wide gate, sets it to the cloud's spread; it grows
        with the widest spread since), the end of an ambiguity, the start's confirmation."""
        reach = math.inf
        if cov is not None:
            var = float(largest_eigenvalue(cov[:2, :2])) + self.options.systematic_sigma_m**2
            reach = HPL_K * math.sqrt(max(var, 0.0))
            self._reach_m = max(self._reach_m, reach)
        if verdict is None or not verdict.new:
            return
        self._confirm(t_ns, verdict.consistent)
        if verdict.consistent:
            self._ambiguous = False
            if supported and verdict.d2 <= AGREE_D2:
                self._reach_m = reach

    def _carried(self, verdict: GnssVerdict) -> bool:
        """Whether the cloud's continuity speaks against the fix: the GNSS agreed with the
        supported cloud, and the fix lies beyond where the cloud may have moved unseen since —
        the car cannot jump. A stretch without landmarks no longer breaks the continuity as
        such (it did: a multipath run of 7 m during 5 s with one pole in view took a cloud of
        0.4 m onto an alias at the fix, 7 m off, foreign check seed 22), only the cloud's
        spread growing to reach the fix."""
        return verdict.offset_m > self._reach_m

    def _confirm(self, t_ns: int, consistent: bool) -> None:
        """Confirm the start once the fixes have agreed with the cloud for ``gnss_run_max_s``.

        The cloud starts where the GNSS puts it, and landmarks on a dashed line, a row of
        poles, fix it as readily on an alias one period away as at the truth: a start inside
        a GNSS error run (a wrong start, multipath) puts it there, confidently, and nothing can
        tell until the run ends. The monitor's model lets a run last up to
        ``gnss_run_max_s`` (a longer one is believed); one ongoing at the start has ended by
        then, and a cloud the fixes still agree with is not on an alias of it. Until then the
        pose claims no protection (an inconsistent fix restarts the wait)."""
        if not consistent:
            self._agree_since = None
            return
        if self._agree_since is None:
            self._agree_since = t_ns
        held = (t_ns - self._agree_since) * 1e-9 >= self.options.gnss_run_max_s
        self._confirmed = self._confirmed or held

    def _unless_alias(
        self,
        verdict: GnssVerdict,
        fix: GnssFix,
        obs: Observations,
        section: MapSection,
        *,
        best_ll: float,
        w: FloatArray,
        mean: FloatArray,
    ) -> GnssVerdict:
        """The verdict on a fix inconsistent with a supported cloud, admitted if the landmarks
        cannot refute it and it lies farther than :data:`ALIAS_MIN_OFFSET_M` (:mod:`lbl.gnss`,
        4.): the best of :data:`ALIAS_PROBES` copies of the cloud moved towards the fix explains
        the observations within :data:`ALIAS_MARGIN` of the cloud's best particle
        (``best_ll``). Periodic markings alias along the road: the copies move by the fix's
        offset along the cloud's heading (over ± 3σ of the fix, evenly), half of them also by
        its lateral offset, then again, finer, around the best of each. The copies that explain
        the observations are kept to seed the next resampling, so that the alias has particles
        for the GNSS to choose.

        Nearer fixes are not admitted once the GNSS has agreed with the cloud under landmark
        support: a GNSS error of that size is then a multipath or a canyon's bias as likely as
        a cloud on an alias, and the cloud's continuity (the car cannot jump) speaks for it.
        The landmarks cannot tell either: the protection level covers the fix until one agrees
        with the cloud again. A cloud that has never agreed with the GNSS (a start on the wrong
        dash of a dashed line) has no continuity to speak for it: the fix is admitted."""
        idx = self._probe_rng.choice(self.poses.shape[0], size=ALIAS_PROBES, p=w)
        probes = self.poses[idx]
        nu = np.asarray(fix.pose_enu[:2]) - mean[:2]
        along = np.array([math.cos(mean[2]), math.sin(mean[2])])
        a = float(nu @ along)
        half = ALIAS_PROBES // 2
        # the fix's 3σ along the road, evenly: a dash of a dashed line is found wherever in
        # the fix's error it lies (random offsets of σ missed one 2.3σ away)
        grid = np.linspace(-3.0, 3.0, half) * fix.sigma_m
        lateral = np.repeat([0.0, 1.0], half)
        probe = functools.partial(
            self._probe, lateral=lateral, nu=nu, along=along, obs=obs, section=section
        )
        probes, ll = probe(probes, a + np.concatenate([grid, grid]))
        # and finer around the best of each half: the grid's step (0.4σ of the fix) is wider
        # than a dash end's σ, and a probe that far off the alias looks refuted
        fine = np.linspace(-0.5, 0.5, half) * (grid[1] - grid[0])
        best = [a + grid[int(np.argmax(ll[:half]))], a + grid[int(np.argmax(ll[half:]))]]
        more, ll_more = probe(self.poses[idx], np.concatenate([best[0] + fine, best[1] + fine]))
        probes, ll = np.concatenate([probes, more]), np.concatenate([ll, ll_more])
        if float(ll.max()) < best_ll - ALIAS_MARGIN:
            return verdict
        self._ambiguous = True
        near = verdict.offset_m < ALIAS_MIN_OFFSET_M and self._carried(verdict)
        if near or not verdict.rejected:
            return verdict
        self._alias = probes[ll >= ll.max() - ALIAS_MARGIN]
        return self.gnss.admit(verdict)

    def _against_landmarks(
        self,
        t_ns: int,
        verdict: GnssVerdict,
        fix: GnssFix,
        obs: Observations,
        section: MapSection,
        *,
        best_ll: float,
        w: FloatArray,
        mean: FloatArray,
        cov: FloatArray,
    ) -> GnssVerdict:
        """A new fix, against the landmarks that support the cloud (weights ``w``, mean
        ``mean``, covariance ``cov``, best log-likelihood ``best_ll``): an inconsistent one
        stands only if they refute an alias at it (:meth:`_unless_alias`), and any that the
        cloud's region excludes is checked for explaining them better
        (:meth:`_doubt_unless_explained`). The verdict, admitted or not."""
        if not verdict.consistent:
            verdict = self._unless_alias(
                verdict, fix, obs, section, best_ll=best_ll, w=w, mean=mean
            )  # fmt: skip
        if not self._ambiguous:
            self._doubt_unless_explained(t_ns, fix, obs, section, w=w, mean=mean, cov=cov)
        return verdict

    def _doubting(self, t_ns: int) -> bool:
        """Whether the fix's place explained the landmarks better than the cloud within
        ``supported_hold_s`` (:meth:`_doubt_unless_explained`)."""
        t = self._doubted_t
        return t is not None and (t_ns - t) * 1e-9 <= self.options.supported_hold_s

    def _doubt_unless_explained(
        self,
        t_ns: int,
        fix: GnssFix,
        obs: Observations,
        section: MapSection,
        *,
        w: FloatArray,
        mean: FloatArray,
        cov: FloatArray,
    ) -> None:
        """Check a new fix against the landmarks, if it lies outside the region the cloud
        claims (its covariance under this step's landmarks ``cov`` and the systematic σ, at the
        protection level's risk): if a place near the fix explains the observations better
        than the cloud (:meth:`_explained_at`), the landmarks themselves say the cloud may sit
        on a wrong mode — one lane over after a landmark gap, where two observations fitted the
        neighbouring lane's lines better for a moment and the next ones fit the truth again,
        while the fixes, 2σ from the cloud, passed the consistency gate. For as long as
        landmarks count as support (``supported_hold_s``: the search is random and need not
        find the place at every fix) the protection level then covers the fix and the
        covariance is the two places' second moment (:meth:`_posterior`).

        It protects; it does not act. Recovery particles seeded at such a place moved the
        cloud to the true lane within a second on the real Karlsruhe map, but in an urban
        canyon (a 5 m GNSS bias for two minutes) a dash alias near the biased fix, tuned by the
        search to the observations, took the cloud 9 m off for a minute: a place near the
        fix is evidence of a wrong cloud only as strong as the fix is of the truth."""
        due = self._checked_t is None or (t_ns - self._checked_t) * 1e-9 >= DOUBT_CHECK_S
        if not due or not self._outside(fix.pose_enu, mean, cov):
            return
        self._checked_t = t_ns
        if self._explained_at(fix, obs, section, w=w, mean=mean, cov=cov):
            self._doubted_t = t_ns

    def _probe(
        self,
        poses: FloatArray,
        along_m: FloatArray,
        *,
        lateral: FloatArray,
        nu: FloatArray,
        along: FloatArray,
        obs: Observations,
        section: MapSection,
    ) -> tuple[FloatArray, FloatArray]:
        """(moved copies (P, 3), their landmark log-likelihoods (P,)) of ``poses`` moved by
        ``along_m`` along the unit vector ``along`` and by ``lateral`` times the rest of the
        offset ``nu`` (2,) (:meth:`_unless_alias`)."""
        probes = poses.copy()
        probes[:, :2] += along_m[:, None] * along + lateral[:, None] * (nu - (nu @ along) * along)
        sm = sog_log_likelihood(
            probes, obs, section, nu=self.config.nu, options=self.options, index=self.index
        )
        return probes, np.asarray(sm.log_likelihood)

    def _support(
        self, t_ns: int, obs: Observations, section: MapSection, used: int, explained: float
    ) -> tuple[bool, bool]:
        """(supported, contradicted) at this step: whether landmarks supported the cloud within
        ``supported_hold_s``, and whether the observations have contradicted it for as long —
        at least two of them, of kinds the map section has, and the cloud explains fewer than
        half (a single unexplained observation is no evidence: a clutter track, an unmapped
        pole)."""
        hold = self.options.supported_hold_s
        if used and explained >= max(1.0, 0.5 * used):
            self._supported_t = t_ns
        relevant = sum(
            n
            for n, m in (
                (obs.po_weight.size, section.po_xy.shape[0]),
                (obs.dl_weight.size, section.dl_ends.shape[0]),
                (obs.pl_weight.size, section.seg_a.shape[0]),
            )
            if m
        )
        if relevant >= 2 and explained < 0.5 * relevant:
            if self._contradicted_since is None:
                self._contradicted_since = t_ns
        else:
            self._contradicted_since = None
        since = self._contradicted_since
        supported = self._supported_t is not None and (t_ns - self._supported_t) * 1e-9 <= hold
        return supported, since is not None and (t_ns - since) * 1e-9 >= hold

    def _landmark_posterior(
        self, ll: FloatArray, w_prev: FloatArray, obs: Observations, used: int
    ) -> tuple[FloatArray, float]:
        """The weights given this step's landmarks (``w_prev`` without any), and how many
        observations the cloud explains under them (:attr:`PlmStep.explained`)."""
        if not used:
            return w_prev, 0.0
        w = w_prev * np.exp(ll - ll.max())
        w /= w.sum()
        b = float(obs.po_weight.sum() + obs.dl_weight.sum() + obs.pl_weight.sum())
        log_nu = math.log(self.config.nu)
        return w, max(float(w @ ll) - b * log_nu, 0.0) / -log_nu

    def _kernel_jitter(self, w: FloatArray, n: int) -> FloatArray:
        """(n, 3) draws of the regularised particle filter's kernel: N(0, h² Σ + M^(−2/d) S),
        Σ the cloud's weighted covariance under ``w`` (x, y, ψ), h = (4 / ((d + 2) n))^(1/(d + 4))
        the Gaussian kernel's optimal bandwidth for d = 3 (Musso, Oudjane & Le Gland 2001), and
        S the unweighted covariance of the M particles the weights were drawn over: roughening
        by the particle set's resolution (Gordon, Salmond & Smith 1993; M points spread over S
        lie about √S · M^(−1/d) apart). While the cloud tracks, S is Σ and the term a few per
        cent of the kernel; when landmarks come back after a gap and the likelihood is much
        narrower than the cloud, the weights fall on the one or two particles nearest the truth
        — 0.3–0.5 m and 0.9° from it out of a cloud of 2 m — Σ of those is nothing, and without
        the term the cloud stayed there, sure of itself, for seconds (foreign drives leaving the
        map, seed 17: error above the protection level 0.5 % of the time)."""
        wn = w / w.sum()
        trig = _yaw_trig(self.poses)
        mean = _mean_pose_normalised(self.poses, wn, trig)
        sigma = _covariance_normalised(self.poses, wn, mean)
        m = self.poses.shape[0]
        uniform = np.full(m, 1.0 / m)
        spread = _covariance_normalised(
            self.poses, uniform, _mean_pose_normalised(self.poses, uniform, trig)
        )
        h2 = (4.0 / (5.0 * n)) ** (2.0 / 7.0)
        kernel = h2 * sigma + m ** (-2.0 / 3.0) * spread
        lam, vec = np.linalg.eigh(0.5 * (kernel + kernel.T))
        root = vec * np.sqrt(np.maximum(lam, 0.0))
        return np.asarray(self.rng.standard_normal((n, 3)) @ root.T, dtype=np.float64)

    def _resample(
        self, w: FloatArray, n: int, seed: GnssFix | None, yaw: float, share: float
    ) -> None:
        """Low-variance resampling to ``n`` particles; a ``share`` of them are recovery
        particles around ``seed`` (a fix the GNSS monitor lets seed; None: none)."""
        n_rec = round(share * n) if seed is not None else 0
        idx = low_variance_resample(w, n - n_rec, self.rng)
        kept = np.take(self.poses, idx, axis=0)  # = poses[idx], faster on rows of three
        if self.options.regularise and kept.shape[0] > 1:
            kept += self._kernel_jitter(w, kept.shape[0])
        parts = [kept]
        alias, self._alias = self._alias, None
        if n_rec and alias is not None:  # the alias found at the fix, its copies jittered
            pick = alias[self.rng.integers(0, alias.shape[0], n_rec)]
            pick[:, :2] += self.rng.normal(0.0, self.config.s0_m, (n_rec, 2))
            parts.append(pick)
        elif n_rec:
            assert seed is not None
            parts.append(self.sample(seed, n_rec, yaw=yaw))
        self.poses = np.concatenate(parts)
        self.log_weight = np.full(n, -math.log(n))
        self._gnss_acc = np.zeros(n)
