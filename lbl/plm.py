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

**[beyond]** (all switchable in :class:`PlmOptions`): the GNSS fix as one more SoG term with the
same ν floor (so that the filter is a GNSS + odometry filter where the map has nothing, and
robust to multipath jumps): by default with the GNSS error as a Gauss–Markov bias carried by
every particle as a Kalman estimate (:class:`GnssBiasState`, a Rao–Blackwellised filter: a fix
weighs how far a particle moved, and a fix no bias drift explains is rejected), while landmarks
fixed the pose within ``gnss_bias_hold_s``; before the first landmark and after such a gap, or
always with ``gnss_model="offset"``, each fix as independent, compensated by the offset GNSS −
estimate learnt while landmarks fix the pose and decaying with the GNSS error's correlation
time; resampling only once the car has moved ``resample_min_m`` (while landmarks are seen);
belief weighting (each ln P_i multiplied by the track's P_T);
the innovation covariance Σ_i + Σ_m instead of Σ_i alone.

**[deviation]** At standstill no motion noise is added (the car does not move, and resampling
is suspended, so a diffusing cloud would only be wrong). The PL distance is the length-weighted
mean of min(d², r_cut²) over the vertices on the map line: identical to
:func:`lbl.distances.pl_observation_distance_sq` whenever every such vertex lies within the
cut-off, and more tolerant only for particles whose likelihood is near the ν floor anyway.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import special
from scipy.stats import qmc

from lbl.config import CovarianceMode, PlmConfig
from lbl.distances import largest_eigenvalue
from lbl.errors import ConfigError, LocalisationError
from lbl.frames import FloatArray, wrap_angle
from lbl.landmarks import IntArray, Kind, LandmarkTable, TrackArrays
from lbl.mapindex import MapIndex, MapSection

BoolArray = NDArray[np.bool_]

__all__ = [
    "GnssBiasState",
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
    "sample_poses",
    "sog_log_likelihood",
    "union_probability",
    "union_probability_sum",
    "weighted_covariance",
    "weighted_mean_pose",
]


# --------------------------------------------------------------------------------------------
# Options and inputs

GNSS_MODELS = ("bias", "offset")


@dataclass(frozen=True)
class PlmOptions:
    """PLM settings beyond :class:`lbl.config.PlmConfig` (not yet in the vehicle XML).

    Attributes:
        gnss_sigma_m: position σ per axis of a fix that reports none (``sigma_m`` NaN), metres.
        min_llr: tracks with belief (LLR) ≥ this are observations; None = the SPRT's
            confirmation threshold A (tracks the TFM currently holds as real).
        gnss_weighting: add the GNSS fix as one more SoG term (beyond the dissertation).
        gnss_sigma_scale: factor on the GNSS σ in that term (> 1 weakens it).
        gnss_model: how that term treats the GNSS error. ``"offset"``: every fix is
            independent with σ the fix's, compensated by one offset learnt while landmarks fix
            the pose (``gnss_bias_learn_s``, ``gnss_bias_max_sigma_m``, ``gnss_gate_m`` apply to
            this weighting only). ``"bias"`` (default): the error is a
            first-order Gauss–Markov bias (σ the fix's, correlation time ``gnss_bias_tau_s``)
            plus white noise (``gnss_white_sigma_m``); every particle carries its own Kalman
            estimate of the bias (a Rao–Blackwellised filter), so a fix weighs a particle by how
            well the fix's *change* matches the particle's motion, and its absolute position only
            as fast as the bias decorrelates; a fix that no bias drift explains is a jump. It
            falls back to the offset weighting outside ``gnss_bias_hold_s``.
        gnss_white_sigma_m: σ per axis of the fix-to-fix white noise of the bias model, metres.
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
            observations resamples regardless (it has none to multiply in again, and the bias
            model needs its fixes one by one). 0: every moving step. Default 2 m.
        cog_heading_sigma_deg: heading σ of a start pose whose heading is the course over
            ground (no GNSS heading), degrees.
        map_default_sigma_m: σ of map vertices without covariance, metres.
        gnss_max_age_s: a fix older than this (at the step) is not used, seconds.
        speed_correction: scale the odometry speed by the GNSS speed (spec §4.1, diss. §3.1.3).
        speed_window_s: trailing window of that scale estimate, seconds.
        gnss_bias_tau_s: correlation time of the GNSS error, seconds: the offset GNSS − estimate
            learnt while landmarks fix the pose decays with it (0: no bias compensation).
        gnss_bias_hold_s: the bias model weighs the fixes by their bias only while landmarks
            fixed the pose (``gnss_bias_min_obs`` observations at a step) within this time,
            seconds; beyond it, and before any landmark, the fixes weigh as in the offset model
            (each fix independent, compensated by the decayed offset). Without landmarks to
            calibrate it, the odometry drifts (1 % of scale is 1.2 m in 10 s at 12 m/s) by as
            much as a bias with a correlation time of tens of seconds, so the bias model would
            follow the odometry's drift instead of the fixes. ∞: always, also before the
            first landmark. Default 30 s, the default correlation time.
        gnss_bias_learn_s: time constant of learning that offset, seconds.
        gnss_bias_min_obs: landmark observations a step needs to teach the offset.
        gnss_bias_max_sigma_m: the estimate's √λ_max must be below this to teach it, metres.
        gnss_latency_s: how late the GNSS stamps are: a fix stamped t is valid at t − latency,
            seconds (a receiver's output delay; the comma2k19 u-blox shows ≈0.1 s); None:
            estimated from the drive (:func:`lbl.localisation.estimate_gnss_latency`).
        gnss_gate_m: once the GNSS offset has been learnt, a fix whose compensated position is
            farther than max(this, 3σ) from the estimate (σ: the estimate's spread and how much
            the offset may have changed since) is a jump (multipath) and neither weighs nor
            seeds particles — but only at steps with at least ``gnss_bias_min_obs`` landmark
            observations (without them the estimate is dead reckoning); metres, 0 = no gate.
        gnss_gate_max_s: fixes are rejected for at most this long in a row, seconds (then the
            GNSS is believed again, so that a wrong estimate can still recover).
        yaw_drift: correct the odometry's heading drift, learnt while landmarks fix the heading
            (:class:`lbl.localisation.YawDrift`).
        yaw_drift_window_s: time constant of that estimate, seconds.
    """

    gnss_sigma_m: float = 1.5
    min_llr: float | None = None
    gnss_weighting: bool = True
    gnss_sigma_scale: float = 1.0
    gnss_model: str = "bias"
    gnss_white_sigma_m: float = 0.2
    covariance: CovarianceMode = CovarianceMode.INNOVATION
    cutoff_ratio: float = 1e-2
    standstill_mps: float = 0.1
    resample_min_m: float = 2.0
    cog_heading_sigma_deg: float = 5.0
    map_default_sigma_m: float = 0.1
    gnss_max_age_s: float = 1.0
    speed_correction: bool = True
    speed_window_s: float = 30.0
    gnss_bias_tau_s: float = 30.0
    gnss_bias_hold_s: float = 30.0
    gnss_bias_learn_s: float = 5.0
    gnss_bias_min_obs: int = 2
    gnss_bias_max_sigma_m: float = 0.5
    gnss_latency_s: float | None = None
    gnss_gate_m: float = 2.0
    gnss_gate_max_s: float = 15.0
    yaw_drift: bool = True
    yaw_drift_window_s: float = 60.0

    def __post_init__(self) -> None:
        positive = (
            "gnss_sigma_m",
            "gnss_sigma_scale",
            "gnss_white_sigma_m",
            "cog_heading_sigma_deg",
            "map_default_sigma_m",
            "gnss_max_age_s",
            "speed_window_s",
            "gnss_bias_learn_s",
            "gnss_bias_max_sigma_m",
            "gnss_gate_max_s",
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
        for name in ("standstill_mps", "resample_min_m", "gnss_bias_tau_s", "gnss_gate_m"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v >= 0.0):
                raise ConfigError(f"PLM option {name} = {v} must be a finite number ≥ 0")
        if not self.gnss_bias_hold_s > 0.0:  # ∞ allowed
            raise ConfigError(f"PLM option gnss_bias_hold_s = {self.gnss_bias_hold_s} must be > 0")
        if self.gnss_bias_min_obs < 1:
            raise ConfigError(
                f"PLM option gnss_bias_min_obs = {self.gnss_bias_min_obs} must be ≥ 1"
            )
        lat = self.gnss_latency_s
        if lat is not None and not (math.isfinite(lat) and 0.0 <= lat <= 1.0):
            raise ConfigError(f"PLM option gnss_latency_s = {lat} must lie in [0, 1] s")
        if self.min_llr is not None and not math.isfinite(self.min_llr):
            raise ConfigError(f"PLM option min_llr = {self.min_llr} must be finite")

    def r_cut_sq(self, nu: float) -> float:
        """The squared normalised distance beyond which p_ij < cutoff_ratio · ν.

        >>> round(PlmOptions().r_cut_sq(1e-3), 3)
        23.026
        """
        return -2.0 * math.log(self.cutoff_ratio * nu)


@dataclass(frozen=True)
class GnssFix:
    """A GNSS pose at the step's stamp.

    Attributes:
        pose_enu: (3,) x, y metres and yaw radians (NaN yaw: no heading known).
        sigma_m: position σ per axis, metres.
        heading_sigma_rad: σ of the yaw, radians.
        stamp_ns: the receiver's stamp of the fix (None: unknown, every step's fix counts as a
            new one). The bias model uses a fix once, however many steps it is the latest.
    """

    pose_enu: FloatArray
    sigma_m: float
    heading_sigma_rad: float
    stamp_ns: int | None = None

    @property
    def has_heading(self) -> bool:
        """Whether the fix carries a usable yaw."""
        return bool(np.isfinite(self.pose_enu[2]))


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
            po_xy=np.ascontiguousarray(po_xy, dtype=np.float64),
            po_cov=np.ascontiguousarray(po_cov, dtype=np.float64),
            po_weight=weight(Kind.PO),
            dl_ends=np.ascontiguousarray(dl_ends, dtype=np.float64),
            dl_cov=np.ascontiguousarray(dl_cov, dtype=np.float64),
            dl_weight=weight(Kind.DL),
            pl_xy=np.ascontiguousarray(pl.xy if pl else np.zeros((0, 2)), dtype=np.float64),
            pl_cov=np.ascontiguousarray(pl.cov if pl else np.zeros((0, 2, 2)), dtype=np.float64),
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


def gnss_log_likelihood(poses: FloatArray, fix: GnssFix, nu: float, scale: float) -> FloatArray:
    """The GNSS fix as one SoG term: ln max(ν, exp(−r²/2)), r² = |p_f − g|² / (scale·σ)².

    Args:
        poses: (F, 3) particles.
        fix: the fix (σ per axis).
        nu: the floor.
        scale: factor on σ.

    Returns:
        (F,) log likelihood.
    """
    d = _xy_difference(poses, fix.pose_enu)
    half_r2 = -0.5 * (_row_norm_sq(d) / (scale * fix.sigma_m) ** 2)
    return np.maximum(half_r2, math.log(nu), out=half_r2)


# --------------------------------------------------------------------------------------------
# The filter


@dataclass(frozen=True)
class PlmStep:
    """The output of one PLM step Υ_τ (spec §7 step 7), in ENU.

    Attributes:
        t_ns: the TFM stamp of the step.
        pose_enu: (3,) weighted mean x, y (metres) and circular-mean yaw (radians).
        cov: (3, 3) weighted covariance of (x, y, ψ), floored by :func:`floored_covariance`:
            m², m·rad, rad².
        particles: particles behind this estimate.
        ess: effective sample size of the weights.
        observations: landmark observations that had map candidates.
        gnss_used: whether a GNSS fix weighted the particles.
        resampled: whether the cloud was resampled after this step.
        section: map landmarks in the section.
        pairs: (observation, map) pairs evaluated per particle.
        gnss_bias: (2,) the GNSS offset compensated at this step, metres ENU.
        gnss_rejected: whether the fix was rejected as a jump.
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
    gnss_bias: FloatArray = field(default_factory=lambda: np.zeros(2))
    gnss_rejected: bool = False


@dataclass
class GnssBiasState:
    """The GNSS bias of every particle (the bias model of :class:`PlmOptions`), **[beyond]**.

    A fix is z = p + b + v: the particle's position p, a first-order Gauss–Markov bias b (σ_b
    per axis, the fix's σ; correlation time τ) and white noise v (σ_v per axis). Given a
    particle's path, b is linear-Gaussian, so each particle carries a Kalman estimate of it (a
    Rao–Blackwellised particle filter). Its variance is the same for every particle and
    isotropic: one number.

    Attributes:
        bias_enu: (F, 2) each particle's bias estimate, metres ENU.
        var_m2: the variance per axis of those estimates, m².
        stamp_ns: stamp of the last fix taken in (None: none yet).
        rejected_since_ns: stamp of the first fix of the current run of rejected fixes.
    """

    bias_enu: FloatArray
    var_m2: float
    stamp_ns: int | None
    rejected_since_ns: int | None = None

    @classmethod
    def start(cls, poses: FloatArray, fix: GnssFix, sigma_v: float) -> GnssBiasState:
        """The state after the first fix, for particles sampled around it: b = z − p, the
        posterior of b given p and the fix (for σ_v ≪ σ_b)."""
        var_b = fix.sigma_m**2
        var = var_b * sigma_v**2 / (var_b + sigma_v**2)
        return cls(fix.pose_enu[:2] - poses[:, :2], var, fix.stamp_ns)

    def mean(self, w: FloatArray) -> FloatArray:
        """(2,) the weighted mean bias, metres ENU."""
        return np.asarray(w @ self.bias_enu, dtype=np.float64)

    def weigh(
        self,
        poses: FloatArray,
        fix: GnssFix,
        w: FloatArray,
        opt: PlmOptions,
        *,
        nu: float,
        t_ns: int,
    ) -> tuple[FloatArray | None, bool]:
        """Take in a fix: the particles' log likelihoods, and whether it was rejected as a jump.

        The bias is first predicted to the fix (b ← φb, P ← φ²P + σ_b²(1 − φ²), φ = e^(−Δt/τ)).
        The predictive likelihood of a particle is ln max(ν, exp(−r²/2)), r² = |z − p − b|² /
        (scale² S), S = P + σ_v². A particle whose r² reaches the ν floor takes the fix for a
        jump and keeps its bias; the others update it with the gain P/S. If the particles that
        take it for a jump hold most of the weight, the fix is rejected (no likelihood) and P is
        not reduced, so it grows until a lasting change of the GNSS error is believed; after
        ``gnss_gate_max_s`` of rejected fixes the bias restarts from 0 with P = σ_b² (the GNSS is
        believed again, so that a filter that lost its way can recover; that time runs on the
        fix stamps, or on the step stamp ``t_ns`` for fixes without one). Updates the state.

        Returns:
            ((F,) log likelihoods, or None when the fix was taken in before or is rejected;
            rejected).
        """
        if fix.stamp_ns is not None and fix.stamp_ns == self.stamp_ns:
            return None, False
        var_b = fix.sigma_m**2
        dt = 0.1
        if self.stamp_ns is not None and fix.stamp_ns is not None:
            dt = max((fix.stamp_ns - self.stamp_ns) * 1e-9, 0.0)
        tau = opt.gnss_bias_tau_s
        phi = math.exp(-dt / tau) if tau > 0.0 else 0.0
        b = self.bias_enu * phi
        var = phi**2 * self.var_m2 + var_b * (1.0 - phi**2)
        now = fix.stamp_ns if fix.stamp_ns is not None else t_ns
        ll, accept, y, s_var = _bias_innovation(poses, fix, b, var, opt=opt, nu=nu)
        rejected = float(w[accept].sum()) < 0.5
        since = self.rejected_since_ns
        if rejected and since is None:
            self.rejected_since_ns = now
        elif rejected and since is not None and (now - since) * 1e-9 > opt.gnss_gate_max_s:
            b, var = np.zeros_like(b), var_b
            ll, accept, y, s_var = _bias_innovation(poses, fix, b, var, opt=opt, nu=nu)
            rejected = False
        if not rejected:
            self.rejected_since_ns = None
            _add_masked(b, accept, var / s_var, y)
            var = var * (s_var - var) / s_var
        self.bias_enu, self.var_m2, self.stamp_ns = b, var, fix.stamp_ns
        return (None if rejected else ll), rejected

    def resampled(self, idx: IntArray, n_new: int, w: FloatArray) -> GnssBiasState:
        """The state after resampling: the kept particles' biases, and the weighted mean bias
        for ``n_new`` new (recovery) particles."""
        new = np.full((n_new, 2), self.mean(w))
        kept = np.concatenate([np.take(self.bias_enu, idx, axis=0), new])  # take: fast rows
        return GnssBiasState(kept, self.var_m2, self.stamp_ns, self.rejected_since_ns)


def _add_masked(b: FloatArray, mask: BoolArray, gain: float, y: FloatArray) -> None:
    """``b[mask] += gain * y[mask]`` in place for (F, 2) ``b`` and ``y`` and an (F,) mask (the
    same sums, without the gathers and the scatter)."""
    np.add(b, gain * y, out=b, where=mask[:, None])


def _bias_innovation(
    poses: FloatArray, fix: GnssFix, b: FloatArray, var: float, *, opt: PlmOptions, nu: float
) -> tuple[FloatArray, BoolArray, FloatArray, float]:
    """(log likelihoods (F,), accepted (F,), innovations (F, 2), S) of a fix, bias model."""
    s_var = var + opt.gnss_white_sigma_m**2
    y = _xy_difference(fix.pose_enu, poses)
    y -= b
    half_r2 = -0.5 * (_row_norm_sq(y) / (opt.gnss_sigma_scale**2 * s_var))
    floor = math.log(nu)
    accept = half_r2 > floor
    return np.maximum(half_r2, floor, out=half_r2), accept, y, s_var


def _xy_difference(a: FloatArray, b: FloatArray) -> FloatArray:
    """(F, 2) ``a[..., :2] - b[..., :2]`` of (F, ≥ 2) rows and one (≥ 2,) point, in either
    order, computed per column (NumPy is slow on rows of two)."""
    out = np.empty((a.shape[0] if a.ndim == 2 else b.shape[0], 2))
    for k in range(2):
        np.subtract(a[..., k], b[..., k], out=out[:, k])
    return out


def _row_norm_sq(v: FloatArray) -> FloatArray:
    """(F,) squared length of each row of (F, 2) vectors, summed as ``np.sum(v * v, axis=1)``
    sums them (x² + y²)."""
    x, y = v[:, 0], v[:, 1]
    return x * x + y * y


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
        self.poses: FloatArray = np.zeros((0, 3))
        self.log_weight: FloatArray = np.zeros(0)
        self._halton = (
            qmc.Halton(d=3, scramble=True, rng=rng) if config.sampler == "halton" else None
        )
        self._bias: FloatArray = np.zeros(2)
        self._bias_t: int | None = None
        self._rejected_since: int | None = None
        self._moved_m = 0.0  # path since the last resampling
        self._fixed_t: int | None = None  # last step at which landmarks fixed the pose
        self.bias_state = GnssBiasState(np.zeros((0, 2)), 0.0, None)

    @property
    def initialised(self) -> bool:
        """Whether the cloud has been sampled."""
        return bool(self.poses.shape[0] > 0)

    @property
    def weights(self) -> FloatArray:
        """(F,) normalised weights."""
        return np.asarray(np.exp(self.log_weight))

    def sample(self, fix: GnssFix, n: int, yaw: float | None = None) -> FloatArray:
        """``n`` particles around a GNSS pose (its yaw, or ``yaw`` where it has none)."""
        center = np.array(fix.pose_enu, dtype=np.float64)
        sigma_yaw = fix.heading_sigma_rad
        if not fix.has_heading:
            if yaw is None:
                raise LocalisationError("cannot sample particles: no heading known")
            center[2] = yaw
        return sample_poses(center, fix.sigma_m, sigma_yaw, n, rng=self.rng, halton=self._halton)

    def initialise(self, fix: GnssFix) -> None:
        """Sample F_max particles around the fix with uniform weights (spec §7 step 1).

        In the bias model each particle's GNSS bias starts as the one that explains the fix from
        where the particle stands (the fix's absolute information is the sample's spread).
        """
        self.poses = self.sample(fix, self.config.f_max)
        self.log_weight = np.full(self.config.f_max, -math.log(self.config.f_max))
        self.bias_state = GnssBiasState.start(self.poses, fix, self.options.gnss_white_sigma_m)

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
        trig = _yaw_trig(self.poses)  # the same for both means of the step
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
        if used >= opt.gnss_bias_min_obs:
            self._fixed_t = t_ns
        gnss_ll, bias, rejected = self._gnss_term(t_ns, fix, used, center, w_prev)
        gnss_used = gnss_ll is not None
        if gnss_ll is not None:
            ll += gnss_ll
        informative = used > 0 or gnss_used
        w = w_prev
        if informative:
            w_new = np.exp(ll - ll.max())
            w_new /= w_new.sum()
            w = cfg.smoothing_alpha * w_new + (1.0 - cfg.smoothing_alpha) * w_prev
        w = w / w.sum()
        wn = w / w.sum()  # as weighted_mean_pose, weighted_covariance and the ESS normalise
        mean = _mean_pose_normalised(self.poses, wn, trig)
        cov = _covariance_normalised(self.poses, wn, mean)
        n_now = self.poses.shape[0]
        ess = _ess_normalised(wn)
        if fix is not None and not rejected and used >= opt.gnss_bias_min_obs:
            self._learn_bias(fix, mean, cov, t_ns)
        # the path rule is for landmarks seen again from almost the same place: a step without
        # them has nothing to multiply in again
        far = self._moved_m >= opt.resample_min_m or used == 0
        resample = informative and speed_mps >= opt.standstill_mps and far
        if resample:
            self._moved_m = 0.0
            # recovery particles (spec §7) around a fix that is not a jump; in the bias model
            # they take the cloud's mean bias, so they survive only where landmarks or the
            # next fixes support them
            seed = None if fix is None or rejected else fix
            self._resample(w, particle_count(cov[:2, :2], cfg), seed, float(mean[2]))
        else:
            with np.errstate(divide="ignore"):
                self.log_weight = np.log(w)
        return PlmStep(
            t_ns=int(t_ns),
            pose_enu=mean,
            cov=floored_covariance(cov, cfg),
            particles=n_now,
            ess=ess,
            observations=used,
            gnss_used=gnss_used,
            resampled=resample,
            section=len(section),
            pairs=pairs,
            gnss_bias=bias.copy(),
            gnss_rejected=rejected,
        )

    def _gnss_term(
        self, t_ns: int, fix: GnssFix | None, used: int, center: FloatArray, w: FloatArray
    ) -> tuple[FloatArray | None, FloatArray, bool]:
        """The GNSS term of the step's log weights (None: no fix weighs this step), the bias
        compensated (2,) metres ENU, and whether the fix was rejected as a jump."""
        opt = self.options
        if opt.gnss_model == "bias":
            if fix is None or not opt.gnss_weighting:
                return None, self.bias_state.mean(w), False
            ll, rejected = self.bias_state.weigh(
                self.poses, fix, w, opt, nu=self.config.nu, t_ns=t_ns
            )
            if self._bias_held(t_ns):
                return ll, self.bias_state.mean(w), rejected
        bias = self._decayed_bias(t_ns)
        # only landmarks seen at this step can outvote the GNSS: without them the estimate is
        # dead reckoning and a fix far from it is as likely the estimate's error as a jump
        supported = used >= opt.gnss_bias_min_obs
        if not supported:
            self._rejected_since = None
        rejected = fix is not None and supported and self._gnss_jumped(fix, bias, center, w, t_ns)
        if fix is None or rejected or not opt.gnss_weighting:
            return None, bias, rejected
        ll = gnss_log_likelihood(
            self.poses, _shifted(fix, -bias), self.config.nu, opt.gnss_sigma_scale
        )
        return ll, bias, False

    def _bias_held(self, t_ns: int) -> bool:
        """Whether landmarks fixed the pose within ``gnss_bias_hold_s`` (the bias model's
        weighting holds)."""
        hold, fixed = self.options.gnss_bias_hold_s, self._fixed_t
        if math.isinf(hold):
            return True
        return fixed is not None and (t_ns - fixed) * 1e-9 <= hold

    def _gnss_jumped(
        self, fix: GnssFix, bias: FloatArray, center: FloatArray, w: FloatArray, t_ns: int
    ) -> bool:
        """Whether the (offset-compensated) fix is too far from the estimate to be believed."""
        opt = self.options
        if opt.gnss_gate_m <= 0.0 or self._bias_t is None or opt.gnss_bias_tau_s <= 0.0:
            return False
        var_est = float(w @ _row_norm_sq(_xy_difference(self.poses, center)))
        dt = max((t_ns - self._bias_t) * 1e-9, 0.0)
        var_bias = fix.sigma_m**2 * (1.0 - math.exp(-2.0 * dt / opt.gnss_bias_tau_s))
        gate = max(opt.gnss_gate_m, 3.0 * math.sqrt(var_est + var_bias))
        innovation = float(np.hypot(*(fix.pose_enu[:2] - bias - center[:2])))
        if innovation <= gate:
            self._rejected_since = None
            return False
        if self._rejected_since is None:
            self._rejected_since = t_ns
        return (t_ns - self._rejected_since) * 1e-9 < opt.gnss_gate_max_s

    def _decayed_bias(self, t_ns: int) -> FloatArray:
        """The learnt GNSS offset, decayed with the GNSS correlation time since it was last
        taught (spec §7 beyond: in landmark gaps the GNSS keeps the offset it had)."""
        tau = self.options.gnss_bias_tau_s
        if tau <= 0.0 or self._bias_t is None:
            return np.zeros(2)
        dt = max((t_ns - self._bias_t) * 1e-9, 0.0)
        return np.asarray(self._bias * math.exp(-dt / tau), dtype=np.float64)

    def _learn_bias(self, fix: GnssFix, mean: FloatArray, cov: FloatArray, t_ns: int) -> None:
        opt = self.options
        if opt.gnss_bias_tau_s <= 0.0:
            return
        if math.sqrt(max(float(largest_eigenvalue(cov[:2, :2])), 0.0)) > opt.gnss_bias_max_sigma_m:
            return
        current = self._decayed_bias(t_ns)
        dt = 0.1 if self._bias_t is None else max((t_ns - self._bias_t) * 1e-9, 0.0)
        gain = 1.0 - math.exp(-dt / opt.gnss_bias_learn_s)
        bias = current + gain * ((fix.pose_enu[:2] - mean[:2]) - current)
        limit = 3.0 * fix.sigma_m
        norm = float(np.hypot(*bias))
        if norm > limit:
            bias *= limit / norm
        self._bias, self._bias_t = bias, t_ns

    def _resample(self, w: FloatArray, n: int, seed: GnssFix | None, yaw: float) -> None:
        """Low-variance resampling to ``n`` particles; a share κ of them are recovery particles
        around ``seed`` (a fix that is not a jump; None: no recovery particles)."""
        n_rec = round(self.config.kappa * n) if seed is not None else 0
        idx = low_variance_resample(w, n - n_rec, self.rng)
        parts = [np.take(self.poses, idx, axis=0)]  # = poses[idx], faster on rows of three
        if n_rec:
            assert seed is not None
            parts.append(self.sample(seed, n_rec, yaw=yaw))
        self.bias_state = self.bias_state.resampled(idx, n_rec, w)
        self.poses = np.concatenate(parts)
        self.log_weight = np.full(n, -math.log(n))


def _shifted(fix: GnssFix, offset: FloatArray) -> GnssFix:
    """The fix moved by ``offset`` (2,) metres ENU."""
    pose = np.array(fix.pose_enu, dtype=np.float64)
    pose[:2] += offset
    return replace(fix, pose_enu=pose)
