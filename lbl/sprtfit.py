"""SPRT parameter estimation against a ground-truth map (spec §10, diss. §4.4.1, §5.1).

For every sensor n, landmark kind k and sensor cycle τ the level-1 measurement set B_τ of the
SML (:func:`lbl.sml.prepare_cycles`, in the VRF of its measurement time) is compared with the
ground-truth map G moved into the same VRF with the reference pose at that time:

* G's landmarks inside the sensor's FOV are kept by the rule of spec §6.5 (a point inside; a
  line with its start or end inside) for the matching; polylines are clipped to the FOV. The
  truth *in view* — the denominator of P_D — is what the SPRT's miss term counts as missed
  when nothing matches it: the TFM's ``miss_rule`` (default ``ALL``: every vertex of a PO/DL
  inside) with its margin from the FOV border, polylines with enough of them inside, and only
  what the sensor's static limits let through (:func:`_truth_in_fov`).
* Distance is the Euclidean distance from the sensor's mounting point (whatever its yaw: a
  rear camera's bins run backwards); the bins split the FOV's range of distances, from its
  nearest point to its farthest corner, into I equal parts (default 10). Detections and truth
  are binned by their anchor (PO: the point, DL: the midpoint of the ends); beyond the outer
  edges they fall into the outer bins. Polylines — detections and truth — are cut at the bin
  borders (circles around the sensor) first, so each piece lies in one bin; pieces shorter
  than ``min_piece_m`` are dropped.
* B_τ is matched one-to-one with G (greedy nearest neighbour, or optimal if the association
  config says so) with the distances and gates of spec §6.3 (:func:`lbl.distances.pair_costs`,
  the truth in the role of the tracks). Truth without covariances gets σ²·I with a default σ per
  kind. PO and DL are matched over the whole FOV (a detection may match a truth landmark across
  a bin border; it counts in its own bin); polyline pieces only within their bin.
* A detection is a *re-detection* if it passes the gate (spec §6.3) of some detection of the
  same sensor and kind in one of the previous k − 1 cycles of that sensor (default k = 5),
  moved into the current VRF with the reference poses (motion compensation, spec §2, with the
  motion-step noise Q of the TFM config added to the earlier detection's covariance); otherwise
  it is *new*. For polylines the whole current detection is compared with the earlier whole
  ones (PL gate on d_PL over their mutual overlap); a piece is a re-detection if its middle
  lies in the overlap of a gated pair — the part of a line that has just come into view is
  new. Cycles with fewer than k − 1 earlier cycles of their sensor have no complete history
  and do not count for β_NT and β_FA.

Per cycle τ and bin the counts give P_D,τ = (truth in view that a detection matched) / (truth
in view) — the probability that a landmark in view is detected, which the SPRT's hit term
ln(P_D·g/β_FA) and miss term ln(1 − P_D·P_G) both mean (spec §6.4, §10 deviation) — beside the
precision rp/(rp + fp) over all detections (the dissertation's P_D, diss. §4.4.1, used instead
with ``definition="dissertation"``), β_NT,τ = rp/(rp + fp) over the new detections and β_FA,τ =
(false re-detections)/(false detections): the share of false detections that repeat an earlier
one, the estimate of the probability that a false track is hit again — what the hit term's
denominator is, the H0 counterpart of P_D (counted over detections: it also depends on the
roads' mix of transient clutter and persistent ghosts) [deviation from spec §10, whose β_FA,τ =
(false re-detections)/(all re-detections) is reported beside it and used with
``beta_fa="share"`` or the dissertation's definition: that share is P(false | re-detection),
which is small wherever real landmarks are re-detected often, whatever false tracks do; in the
hit term it made one re-detection confirm a track, and ghosts with it]. Per bin each rate is
the mean over the cycles that had data for it (bins without data are skipped, never counted as
0); each constant is the mean over the bins that have a value and the evidence below (diss. eq.
4.69), or — where the kind has evidence but no bin alone has — the mean over all its (cycle,
bin) cells with data, each bin then weighing by its cycles. The counts behind every value are
kept, one row per (drive, cycle, bin) with a detection or truth in view
(:class:`CycleBinCounts`); several drives pool by concatenating those rows, so that a pooled
bin value is the mean over the cycles of all drives. For P_D a polyline in view counts once per
cycle, in the bin of the mean of its vertices in view, detected if any of its pieces was
matched: the SPRT hits or misses a polyline track as a whole (its pieces would make the borders
of the FOV and of the bins look like misses).

Evidence: a kind with fewer than ``min_evidence`` cycles with truth in view keeps the prior
config's values (a sensor that never saw a pole cannot say how well it detects poles, and its
clutter alone would make β_NT → 0: no pole could ever be confirmed); a bin with fewer is left
out of P_D's constant and spline and keeps the prior's value. β_NT and β_FA are shares of
events (real or false new detections; false detections repeated or not — or, by spec §10,
false or real re-detections); one resting on fewer than
``min_events`` of either outcome — in all, or in a bin — keeps the prior's value too. A
fitted config in which a kind could never confirm a track (ln L0 ≤ B, or a hit that lowers
the belief) is refused (:func:`degenerate_kinds`).

**[beyond]** Distance-dependent rates: the per-bin values and a smoothing spline over the bin
centres (:func:`scipy.interpolate.make_smoothing_spline`, weights = number of cycles behind each
bin, smoothing chosen by generalised cross-validation; fewer than 5 bins with data → a weighted
straight line, 1 bin → a constant). The vehicle config stores the spline evaluated at the bin
centres as the per-bin values (``<bins>`` of the XSD), since the TFM interpolates linearly
between bin centres (:func:`lbl.sprt.rate_at`); the raw per-bin values stay in the fit result.
Values written into a config are clipped to [``rate_floor``, 1], since the config's rates lie in
(0, 1] (a perfect sensor's β_FA = 0 is written as the floor).
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.interpolate import make_smoothing_spline
from scipy.spatial import cKDTree

from lbl.association import greedy_pairs, optimal_pairs
from lbl.config import (
    AssociationConfig,
    FovRule,
    GateType,
    KindConfig,
    SensorConfig,
    SprtParams,
    VehicleConfig,
)
from lbl.distances import (
    fill_missing_cov,
    largest_eigenvalue,
    pair_costs,
    pl_distances,
    polyline_geoms,
    ragged_arange,
)
from lbl.drive import Drive
from lbl.errors import ConfigError, InputError, MapError
from lbl.frames import FloatArray, LocalFrame, rotate_cov, se2_apply, se2_apply_inverse
from lbl.geometry import points_in_convex_polygon
from lbl.landmarks import IntArray, Kind, LandmarkMap, LandmarkTable
from lbl.mapping import pose_track_buffer
from lbl.motion import MotionBuffer
from lbl.sml import MeasurementCycles, passes_limits, prepare_cycles
from lbl.sprt import hit_increment, initial_llr, rate_at
from lbl.tfm import FOV_MISS_MARGIN_M, PL_MISS_MIN_M

__all__ = [
    "BinSummary",
    "CycleBinCounts",
    "FittedRates",
    "SensorKindCounts",
    "SprtFit",
    "SprtFitConfig",
    "apply_fit",
    "bin_edges",
    "degenerate_keys",
    "degenerate_kinds",
    "fit_cycles",
    "fit_drive",
    "fit_drives",
    "fitted_rates",
    "pool",
    "smooth_over_distance",
]

BoolArray = NDArray[np.bool_]
#: Called with (cycles done, cycles in all) while a drive is fitted.
Progress = Callable[[int, int], None]

#: Cycles processed at once (bounds the memory of the vectorised pair searches).
CHUNK_CYCLES = 2048
#: What P_D means (:class:`SprtFitConfig`).
DEFINITIONS = ("detection", "dissertation")
#: What β_FA is: ``repeat`` the share of false detections that are re-detections — the
#: probability that a false track is hit again, the H0 side of the hit term; ``share`` the
#: share of re-detections that are false (spec §10's counting).
BETA_FA_DEFINITIONS = ("repeat", "share")


def _default_sigma() -> dict[Kind, float]:
    return {Kind.PO: 0.1, Kind.DL: 0.1, Kind.PL: 0.1}


@dataclass(frozen=True)
class SprtFitConfig:
    """Settings of the SPRT-parameter fit (spec §10, §15).

    Attributes:
        bins: number I of distance bins (Euclidean distance from the sensor's mounting point).
        horizon: k: a detection is a re-detection if it matches one of the previous k − 1
            cycles of its sensor.
        default_sigma_m: σ per kind, metres, for truth vertices without covariance.
        min_piece_m: polyline pieces (after cutting at bin borders) shorter than this are
            dropped, metres.
        rate_floor: smallest rate written into a vehicle config (rates there lie in (0, 1]).
        smoothing: λ of the smoothing spline; None = chosen by generalised cross-validation.
        definition: what P_D is: ``detection`` (default) the probability that a truth
            landmark in view is detected, as the SPRT's hit and miss terms use it;
            ``dissertation`` the share of detections that are real, rp/(rp + fp) (diss.
            §4.4.1), for comparison with the dissertation's Table 5.1.
        beta_fa: what β_FA is (:data:`BETA_FA_DEFINITIONS`); None: ``repeat`` with the
            ``detection`` definition of P_D, ``share`` with the dissertation's (its counting
            in full). See :attr:`beta_fa_counting`.
        min_evidence: a kind (and a bin) needs this many cycles with truth in view for its
            rates to count; a kind with fewer keeps the prior config's values.
        min_events: a β (a share of the new, the false or the repeated detections) needs
            this many events of either outcome, else it keeps the prior's value: a share of
            2 repeats among 400 false detections says little more than "small", and written
            as β_FA = 0.005 it makes one re-detection confirm a track (the usual rule for a
            binomial share: n·p ≥ 10 and n·(1 − p) ≥ 10).
    """

    bins: int = 10
    horizon: int = 5
    default_sigma_m: Mapping[Kind, float] = field(default_factory=_default_sigma)
    min_piece_m: float = 0.1
    rate_floor: float = 1e-3
    smoothing: float | None = None
    definition: str = "detection"
    beta_fa: str | None = None
    min_evidence: int = 200
    min_events: int = 10

    def __post_init__(self) -> None:
        if not 1 <= self.bins <= 1000:
            raise ConfigError(f"sprt-fit: {self.bins} distance bins; use 1 to 1000")
        if self.horizon < 2:
            raise ConfigError(
                f"sprt-fit: horizon k = {self.horizon} leaves no earlier cycle to re-detect in",
                hint="use k ≥ 2 (default 5)",
            )
        for k in Kind:
            s = self.default_sigma_m.get(k)
            if s is None or not (s > 0 and math.isfinite(s)):
                raise ConfigError(f"sprt-fit: default σ for {k.value} must be > 0, got {s}")
        if not (self.min_piece_m >= 0 and math.isfinite(self.min_piece_m)):
            raise ConfigError(f"sprt-fit: min_piece_m = {self.min_piece_m} must be ≥ 0")
        if not 0.0 < self.rate_floor < 0.5:
            raise ConfigError(f"sprt-fit: rate_floor = {self.rate_floor} must lie in (0, 0.5)")
        if self.smoothing is not None and not self.smoothing >= 0:
            raise ConfigError(f"sprt-fit: smoothing λ = {self.smoothing} must be ≥ 0")
        if self.definition not in DEFINITIONS:
            raise ConfigError(
                f"sprt-fit: P_D definition {self.definition!r} is unknown",
                hint=f"use one of {', '.join(DEFINITIONS)}",
            )
        if self.beta_fa is not None and self.beta_fa not in BETA_FA_DEFINITIONS:
            raise ConfigError(
                f"sprt-fit: β_FA definition {self.beta_fa!r} is unknown",
                hint=f"use one of {', '.join(BETA_FA_DEFINITIONS)}",
            )
        if self.min_evidence < 0 or self.min_events < 0:
            raise ConfigError(
                f"sprt-fit: min_evidence = {self.min_evidence} and min_events = "
                f"{self.min_events} must be ≥ 0"
            )

    @property
    def beta_fa_counting(self) -> str:
        """The β_FA definition in force: :attr:`beta_fa`, or the one that goes with
        :attr:`definition`."""
        if self.beta_fa is not None:
            return self.beta_fa
        return "share" if self.definition == "dissertation" else "repeat"


def bin_edges(fov_vrf: FloatArray, bins: int, origin_vrf: FloatArray | None = None) -> FloatArray:
    """(I + 1,) equal-length distance bins over the distances of a FOV from a sensor, metres.

    The distance is Euclidean, from the sensor's mounting point ``origin_vrf`` (2,) (default
    the VRF origin), whatever the sensor's yaw; the bins run from the FOV's nearest point (0 if
    the sensor lies inside it) to its farthest corner.

    >>> front = np.array([[4.0, -3.0], [24.0, -3.0], [24.0, 3.0], [4.0, 3.0]])
    >>> bin_edges(front, 2).round(3).tolist()
    [4.0, 14.093, 24.187]
    >>> rear = np.array([[-20.0, -3.0], [-4.0, -3.0], [-4.0, 3.0], [-20.0, 3.0]])
    >>> bin_edges(rear, 2, np.array([-1.0, 0.0])).round(3).tolist()
    [3.0, 11.118, 19.235]
    """
    fov = np.asarray(fov_vrf, dtype=np.float64)
    o = np.zeros(2) if origin_vrf is None else np.asarray(origin_vrf, dtype=np.float64)
    near = float(shapely.Polygon(fov).distance(shapely.Point(o)))
    far = float(np.max(np.hypot(*(fov - o).T)))
    return np.linspace(near, far, bins + 1)


# --------------------------------------------------------------------------------------------
# Counts and the rates derived from them


@dataclass(frozen=True, eq=False)
class CycleBinCounts:
    """The counts of one sensor and kind: one row per (drive, cycle, bin) with a detection or
    a truth landmark in view.

    Attributes:
        drive: (R,) index of the drive (into :attr:`SprtFit.drives`).
        cycle: (R,) ordinal of the cycle among its sensor's cycles in that drive.
        bin: (R,) distance bin.
        truth: (R,) truth landmarks in view (:func:`_truth_in_fov`: where the SPRT's miss
            term would count a miss), binned by their anchor (a polyline: once, by the mean
            of its vertices in view).
        truth_detected: (R,) of which a detection matched.
        detections: (R,) detections (polyline pieces) in the cell.
        real: (R,) of which matched the ground truth (rp; fp = detections − real).
        history: (R,) whether the cycle had k − 1 earlier cycles (only those count for β_NT
            and β_FA).
        new: (R,) detections matching no detection of the previous k − 1 cycles.
        new_real: (R,) of which real.
        redetections: (R,) detections matching one of the previous k − 1 cycles.
        redetections_false: (R,) of which false.
    """

    drive: IntArray
    cycle: IntArray
    bin: IntArray
    truth: IntArray
    truth_detected: IntArray
    detections: IntArray
    real: IntArray
    history: BoolArray
    new: IntArray
    new_real: IntArray
    redetections: IntArray
    redetections_false: IntArray

    def __len__(self) -> int:
        return int(self.drive.shape[0])

    @classmethod
    def empty(cls) -> CycleBinCounts:
        """No rows."""
        z = np.zeros(0, dtype=np.int64)
        return cls(z, z, z, z, z, z, z, np.zeros(0, dtype=bool), z, z, z, z)

    @staticmethod
    def concat(parts: Sequence[CycleBinCounts]) -> CycleBinCounts:
        """Rows of several count tables one after the other."""
        if not parts:
            return CycleBinCounts.empty()
        return CycleBinCounts(
            **{
                f.name: np.concatenate([getattr(p, f.name) for p in parts])
                for f in dataclasses.fields(CycleBinCounts)
            }
        )

    def with_drive(self, drive: int) -> CycleBinCounts:
        """The same rows attributed to drive index ``drive``."""
        return dataclasses.replace(self, drive=np.full(len(self), drive, dtype=np.int64))


@dataclass(frozen=True, eq=False)
class BinSummary:
    """Per-bin sums behind the rates of one sensor and kind; every array is (I,).

    ``*_cycles`` count the cycles that had data for a rate in the bin, ``*_sum`` the sum of
    their per-cycle ratios; the rate of a bin is their quotient (NaN without data). ``pd_*``
    are those of the detection probability (cycles with truth in view), ``prec_*`` of the
    precision (cycles with detections), ``fa_*`` of β_FA as the share of re-detections that
    are false (cycles with re-detections), ``fr_*`` of β_FA as the share of false detections
    that are re-detections (cycles with false detections); the β's count only cycles with a
    complete history.
    """

    edges_m: FloatArray
    pd_cycles: IntArray
    pd_sum: FloatArray
    truth: IntArray
    truth_detected: IntArray
    prec_cycles: IntArray
    prec_sum: FloatArray
    detections: IntArray
    real: IntArray
    nt_cycles: IntArray
    nt_sum: FloatArray
    new: IntArray
    new_real: IntArray
    fa_cycles: IntArray
    fa_sum: FloatArray
    redetections: IntArray
    redetections_false: IntArray
    fr_cycles: IntArray
    fr_sum: FloatArray
    false_detections: IntArray

    @property
    def centres_m(self) -> FloatArray:
        """(I,) bin centres (distance from the sensor), metres."""
        return np.asarray(0.5 * (self.edges_m[:-1] + self.edges_m[1:]), dtype=np.float64)

    @staticmethod
    def _mean(total: FloatArray, n: IntArray) -> FloatArray:
        with np.errstate(invalid="ignore", divide="ignore"):
            return np.asarray(np.where(n > 0, total / np.maximum(n, 1), np.nan), dtype=np.float64)

    @property
    def p_d(self) -> FloatArray:
        """(I,) P_D per bin: mean over the cycles with truth in view of the share of it that
        was detected; NaN where no cycle had truth in view."""
        return self._mean(self.pd_sum, self.pd_cycles)

    @property
    def precision(self) -> FloatArray:
        """(I,) mean over the cycles with detections of rp/(rp + fp) (the dissertation's
        P_D); NaN where no cycle had a detection."""
        return self._mean(self.prec_sum, self.prec_cycles)

    @property
    def beta_nt(self) -> FloatArray:
        """(I,) β_NT per bin: mean over cycles of rp/(rp + fp) among new detections."""
        return self._mean(self.nt_sum, self.nt_cycles)

    @property
    def beta_fa_share(self) -> FloatArray:
        """(I,) β_FA per bin by spec §10: mean over cycles of false/all among re-detections."""
        return self._mean(self.fa_sum, self.fa_cycles)

    @property
    def beta_fa_repeat(self) -> FloatArray:
        """(I,) β_FA per bin as the hit term's H0 probability: mean over cycles of the share
        of false detections that are re-detections (that a false track was hit again)."""
        return self._mean(self.fr_sum, self.fr_cycles)

    def beta_fa_counted(self, counting: str) -> tuple[FloatArray, FloatArray, IntArray, IntArray]:
        """β_FA by ``counting`` (:data:`BETA_FA_DEFINITIONS`): (I,) per-bin values, the sums
        and cycles behind them, and the events its share is of (false detections or
        re-detections; the false repeats are the other outcome's complement)."""
        if counting == "repeat":
            return self.beta_fa_repeat, self.fr_sum, self.fr_cycles, self.false_detections
        return self.beta_fa_share, self.fa_sum, self.fa_cycles, self.redetections


def _ratio_sums(
    num: IntArray, den: IntArray, b: IntArray, bins: int, use: BoolArray
) -> tuple[IntArray, FloatArray]:
    ok = use & (den > 0)
    ratio = num[ok] / den[ok]
    cycles = np.bincount(b[ok], minlength=bins).astype(np.int64)
    return cycles, np.bincount(b[ok], weights=ratio, minlength=bins).astype(np.float64)


def summarise(cells: CycleBinCounts, edges_m: FloatArray) -> BinSummary:
    """The per-bin sums of a count table (the basis of every rate).

    Args:
        cells: counts per (drive, cycle, bin).
        edges_m: (I + 1,) bin edges, metres.
    """
    n = edges_m.shape[0] - 1
    b = cells.bin
    every = np.ones(len(cells), dtype=bool)
    pd_c, pd_s = _ratio_sums(cells.truth_detected, cells.truth, b, n, every)
    prec_c, prec_s = _ratio_sums(cells.real, cells.detections, b, n, every)
    nt_c, nt_s = _ratio_sums(cells.new_real, cells.new, b, n, cells.history)
    fa_c, fa_s = _ratio_sums(cells.redetections_false, cells.redetections, b, n, cells.history)
    false = cells.detections - cells.real
    fr_c, fr_s = _ratio_sums(cells.redetections_false, false, b, n, cells.history)

    def total(a: IntArray, use: BoolArray = every) -> IntArray:
        return np.bincount(b[use], weights=a[use], minlength=n).astype(np.int64)

    h = cells.history
    return BinSummary(
        edges_m=np.asarray(edges_m, dtype=np.float64),
        pd_cycles=pd_c,
        pd_sum=pd_s,
        truth=total(cells.truth),
        truth_detected=total(cells.truth_detected),
        prec_cycles=prec_c,
        prec_sum=prec_s,
        detections=total(cells.detections),
        real=total(cells.real),
        nt_cycles=nt_c,
        nt_sum=nt_s,
        new=total(cells.new, h),
        new_real=total(cells.new_real, h),
        fa_cycles=fa_c,
        fa_sum=fa_s,
        redetections=total(cells.redetections, h),
        redetections_false=total(cells.redetections_false, h),
        fr_cycles=fr_c,
        fr_sum=fr_s,
        false_detections=total(false, h),
    )


@dataclass(frozen=True, eq=False)
class SensorKindCounts:
    """Everything counted for one sensor and kind.

    Attributes:
        sensor: sensor name.
        kind: landmark kind.
        edges_m: (I + 1,) distance-bin edges along VRF x, metres.
        cycles: cycles of the sensor examined (all drives).
        cells: the counts per (drive, cycle, bin).
    """

    sensor: str
    kind: Kind
    edges_m: FloatArray
    cycles: int
    cells: CycleBinCounts

    def summary(self) -> BinSummary:
        """The per-bin sums."""
        return summarise(self.cells, self.edges_m)


@dataclass(frozen=True, eq=False)
class SprtFit:
    """The result of fitting one or several drives.

    Attributes:
        config: the fit settings.
        drives: drive ids, in the order their counts were added.
        counts: per (sensor name, kind) the counts, in config order.
        skipped_cycles: per sensor, cycles without a reference pose (outside its time span).
    """

    config: SprtFitConfig
    drives: tuple[str, ...]
    counts: Mapping[tuple[str, Kind], SensorKindCounts]
    skipped_cycles: Mapping[str, int]


@dataclass(frozen=True, eq=False)
class FittedRates:
    """The fitted rates of one sensor and kind.

    Attributes:
        definition: what ``p_d`` is (:attr:`SprtFitConfig.definition`).
        beta_fa_definition: what ``beta_fa`` is (:attr:`SprtFitConfig.beta_fa_counting`).
        p_d, beta_nt, beta_fa: constants = mean over the bins (eq. 4.69) with evidence (P_D:
            truth in view; the βs: events), or over all the (cycle, bin) cells with data if
            no bin has enough (NaN: no data, or a β not identified).
        precision: the same constant of rp/(rp + fp), reported beside P_D.
        beta_fa_share: the same constant of spec §10's β_FA (false share of the
            re-detections), reported beside β_FA (NaN: not identified).
        truth_cycles: cycles with a truth landmark in view (all bins).
        centres_m: (I,) bin centres, metres.
        p_d_bins, beta_nt_bins, beta_fa_bins, precision_bins: (I,) raw per-bin values (NaN:
            no data).
        evident: (I,) whether a bin had ``min_evidence`` cycles with truth in view.
        fitted_bins: per rate (``p_d``, ``beta_nt``, ``beta_fa``) the (I,) bins whose values
            the fit sets (evident, and for the βs identified); the others keep the prior's.
        p_d_spline, beta_nt_spline, beta_fa_spline: (I,) smoothing spline over the fitted
            bins, at every bin centre (NaN everywhere when there is none).
        unidentified: the βs whose counts hold fewer than ``min_events`` events of either
            outcome: they keep the prior's values.
        kept: fewer than ``min_evidence`` cycles had truth in view: the prior values stay.
        summary: the per-bin sums behind the values.
    """

    definition: str
    beta_fa_definition: str
    p_d: float
    beta_nt: float
    beta_fa: float
    precision: float
    beta_fa_share: float
    truth_cycles: int
    centres_m: FloatArray
    p_d_bins: FloatArray
    beta_nt_bins: FloatArray
    beta_fa_bins: FloatArray
    precision_bins: FloatArray
    evident: BoolArray
    fitted_bins: Mapping[str, BoolArray]
    p_d_spline: FloatArray
    beta_nt_spline: FloatArray
    beta_fa_spline: FloatArray
    unidentified: tuple[str, ...]
    kept: bool
    summary: BinSummary


def _bin_mean(values: FloatArray) -> float:
    ok = np.isfinite(values)
    return float(np.mean(values[ok])) if ok.any() else math.nan


def smooth_over_distance(
    centres_m: FloatArray, values: FloatArray, weights: FloatArray, lam: float | None = None
) -> FloatArray:
    """A smoothing spline through per-bin values, evaluated at every bin centre.

    Bins with NaN values (no data) or zero weight are left out of the fit; before the first and
    after the last bin with data the spline's end values are held. With 5 or more bins the
    spline is :func:`scipy.interpolate.make_smoothing_spline` (λ by generalised
    cross-validation unless given); with 2–4 a weighted least-squares line; with 1 a constant.

    Args:
        centres_m: (I,) bin centres, metres, increasing.
        values: (I,) per-bin values.
        weights: (I,) weights ≥ 0 (e.g. the number of cycles behind each value).
        lam: smoothing parameter λ, None for GCV.

    Returns:
        (I,) smoothed values (all NaN if no bin has data).

    >>> y = smooth_over_distance(np.arange(3.0), np.array([1.0, np.nan, 3.0]), np.ones(3))
    >>> np.round(y, 9).tolist()
    [1.0, 2.0, 3.0]
    """
    x, y, w = (np.asarray(a, dtype=np.float64) for a in (centres_m, values, weights))
    ok = np.isfinite(y) & (w > 0)
    if not ok.any():
        return np.full(x.shape, np.nan)
    xs, ys, ws = x[ok], y[ok], w[ok] / w[ok].mean()
    if xs.size == 1:
        return np.full(x.shape, ys[0])
    xq = np.clip(x, xs[0], xs[-1])
    if xs.size < 5:
        slope, icpt = np.polyfit(xs, ys, 1, w=np.sqrt(ws))
        return np.asarray(slope * xq + icpt, dtype=np.float64)
    spline = make_smoothing_spline(xs, ys, w=ws, lam=lam)
    return np.asarray(spline(xq), dtype=np.float64)


def fitted_rates(counts: SensorKindCounts, fit: SprtFitConfig | None = None) -> FittedRates:
    """Per-bin values, constants (eq. 4.69) and splines of one sensor and kind, under the
    evidence rules of :class:`SprtFitConfig`: P_D's bins with fewer than ``min_evidence``
    cycles with truth in view are left out of its constant and spline; a β whose counts hold
    fewer than ``min_events`` events of either outcome (real or false) is not identified by
    them — in all (no constant, :attr:`FittedRates.unidentified`) or in a bin (left out of
    its constant and spline)."""
    fit = fit or SprtFitConfig()
    s = counts.summary()
    c = s.centres_m
    diss = fit.definition == "dissertation"
    pd, pd_sum, pd_cycles = (
        (s.precision, s.prec_sum, s.prec_cycles) if diss else (s.p_d, s.pd_sum, s.pd_cycles)
    )
    nt = s.beta_nt
    fa, fa_sum, fa_cycles, fa_outcomes = s.beta_fa_counted(fit.beta_fa_counting)
    share, share_sum, share_cycles, share_outcomes = s.beta_fa_counted("share")
    evident = s.pd_cycles >= fit.min_evidence  # min_evidence 0: every bin
    cells = counts.cells
    seen = cells.truth > 0
    truth_cycles = np.unique(cells.drive[seen] * (1 << 32) + cells.cycle[seen]).size
    m = fit.min_events
    # a β's evidence is its own events (its bins are those of the detections, which for
    # polylines are not those of the truth instances): bins with enough of both outcomes
    nt_bins, nt_ok = _identified(s.new_real, s.new, m)
    fa_bins, fa_ok = _identified(s.redetections_false, fa_outcomes, m)
    share_bins, share_ok = _identified(s.redetections_false, share_outcomes, m)

    def spline(values: FloatArray, cycles: IntArray, bins: BoolArray, ok: bool) -> FloatArray:
        if not ok:
            return np.full(c.shape, np.nan)
        w = np.where(bins, cycles, 0).astype(np.float64)
        return smooth_over_distance(c, values, w, fit.smoothing)

    def const(rate: tuple[FloatArray, FloatArray, IntArray], bins: BoolArray, ok: bool) -> float:
        return _constant(*rate, bins) if ok else math.nan

    return FittedRates(
        definition=fit.definition,
        beta_fa_definition=fit.beta_fa_counting,
        p_d=_constant(pd, pd_sum, pd_cycles, evident),
        beta_nt=const((nt, s.nt_sum, s.nt_cycles), nt_bins, nt_ok),
        beta_fa=const((fa, fa_sum, fa_cycles), fa_bins, fa_ok),
        precision=_constant(s.precision, s.prec_sum, s.prec_cycles, evident),
        beta_fa_share=const((share, share_sum, share_cycles), share_bins, share_ok),
        truth_cycles=int(truth_cycles),
        centres_m=c,
        p_d_bins=pd,
        beta_nt_bins=nt,
        beta_fa_bins=fa,
        precision_bins=s.precision,
        evident=np.asarray(evident, dtype=np.bool_),
        fitted_bins={
            "p_d": np.asarray(evident, dtype=np.bool_),
            "beta_nt": np.asarray(nt_bins & nt_ok, dtype=np.bool_),
            "beta_fa": np.asarray(fa_bins & fa_ok, dtype=np.bool_),
        },
        p_d_spline=spline(pd, pd_cycles, evident, True),
        beta_nt_spline=spline(nt, s.nt_cycles, nt_bins, nt_ok),
        beta_fa_spline=spline(fa, fa_cycles, fa_bins, fa_ok),
        unidentified=tuple(n for n, ok in (("beta_nt", nt_ok), ("beta_fa", fa_ok)) if not ok),
        kept=bool(truth_cycles < fit.min_evidence),
        summary=s,
    )


def _constant(values: FloatArray, sums: FloatArray, cycles: IntArray, bins: BoolArray) -> float:
    """A rate's constant: the mean over the bins with evidence (eq. 4.69: every distance
    counts alike); with none, the mean over all the (cycle, bin) cells that had data — each
    bin weighing by its cycles, since no bin's value is worth more than its cycles and a bin
    of 28 must not weigh as much as one of 94 — NaN without any."""
    if bins.any():
        return _bin_mean(values[bins])
    n = int(cycles.sum())
    return float(sums.sum() / n) if n else math.nan


def _identified(k: IntArray, n: IntArray, m: int) -> tuple[BoolArray, bool]:
    """Whether a share k/n (per bin) rests on at least ``m`` events of either outcome (k and
    n − k), and on one event at least (a share of nothing says nothing, whatever ``m``): (I,)
    per bin, and over all bins together."""

    def enough(kk: IntArray, nn: IntArray) -> BoolArray:
        return np.asarray((np.minimum(kk, nn - kk) >= m) & (nn > 0), dtype=np.bool_)

    return enough(k, n), bool(enough(np.asarray(k.sum()), np.asarray(n.sum())))


# --------------------------------------------------------------------------------------------
# Pooling and writing back


def pool(fits: Sequence[SprtFit]) -> SprtFit:
    """Pool the counts of several fits (drives) made with the same settings and bins.

    Raises:
        ConfigError: no fits, different settings, or different bins for a sensor.
    """
    if not fits:
        raise ConfigError("sprt-fit: nothing to pool")
    cfg = fits[0].config
    if any(f.config != cfg for f in fits):
        raise ConfigError("sprt-fit: cannot pool fits made with different settings")
    drives: list[str] = []
    parts: dict[tuple[str, Kind], list[SensorKindCounts]] = {}
    skipped: dict[str, int] = {}
    for f in fits:
        base = len(drives)
        drives.extend(f.drives)
        for key, c in f.counts.items():
            cells = dataclasses.replace(c.cells, drive=c.cells.drive + base)
            parts.setdefault(key, []).append(dataclasses.replace(c, cells=cells))
        for name, n in f.skipped_cycles.items():
            skipped[name] = skipped.get(name, 0) + n
    counts: dict[tuple[str, Kind], SensorKindCounts] = {}
    for key, items in parts.items():
        edges = items[0].edges_m
        if any(not np.allclose(i.edges_m, edges, rtol=0, atol=1e-9) for i in items):
            raise ConfigError(
                f"sprt-fit: sensor {key[0]!r} has different FOV bins in the drives to pool",
                hint="fit drives with the same vehicle config together",
            )
        counts[key] = SensorKindCounts(
            key[0],
            key[1],
            edges,
            sum(i.cycles for i in items),
            CycleBinCounts.concat([i.cells for i in items]),
        )
    return SprtFit(cfg, tuple(drives), counts, skipped)


def _clipped(value: float, floor: float) -> float:
    return float(min(max(value, floor), 1.0))


def _fitted_params(old: SprtParams, rates: FittedRates, floor: float) -> SprtParams:
    """New SPRT parameters: the fitted constants where there was data, the spline at the bin
    centres as per-bin values in the bins with evidence and the old values in the others
    (:func:`lbl.sprt.rate_at` of the old parameters at the bin centre); a rate fitted as a
    whole with no bin of evidence of its own (the kind's events spread thin over the bins)
    has its constant in every bin, so that distance-dependent rates say what the constant
    says; a kind without evidence keeps its old parameters altogether."""
    if rates.kept:
        return old

    def const(v: float, fallback: float) -> float:
        return _clipped(v, floor) if math.isfinite(v) else fallback

    def per_bin(name: str, old_bins: tuple[float, ...], old_const: float) -> tuple[float, ...]:
        spline = getattr(rates, f"{name}_spline")
        prior = rate_at(old_bins, old.distance_bins_m, old_const, rates.centres_m)
        ok = rates.fitted_bins[name] & np.isfinite(spline)
        flat = const(getattr(rates, name), math.nan)
        if not ok.any() and math.isfinite(flat):
            return (flat,) * prior.size
        return tuple(float(v) for v in np.where(ok, np.clip(spline, floor, 1.0), prior))

    edges = tuple(float(e) for e in rates.summary.edges_m)
    bins = (
        per_bin("p_d", old.p_d_bins, old.p_d),
        per_bin("beta_nt", old.beta_nt_bins, old.beta_nt),
        per_bin("beta_fa", old.beta_fa_bins, old.beta_fa),
    )
    return SprtParams(
        p_d=const(rates.p_d, old.p_d),
        beta_nt=const(rates.beta_nt, old.beta_nt),
        beta_fa=const(rates.beta_fa, old.beta_fa),
        p_g=old.p_g,
        distance_bins_m=edges,
        p_d_bins=bins[0],
        beta_nt_bins=bins[1],
        beta_fa_bins=bins[2],
    )


def degenerate_kinds(config: VehicleConfig) -> list[str]:
    """The enabled (sensor, kind) whose SPRT rates cannot work, one line each
    (``sensor/KIND: why``): ln L0 ≤ B (a track is deleted at birth, nothing is ever
    confirmed) or a hit that lowers the belief even with a zero residual,
    ln(P_D·γ/2 / β_FA) ≤ 0 (spec §6.4); the constants and, where the config uses them, every
    per-bin value are checked."""
    return [f"{key}: {why}" for key, why in _degenerate(config)]


def degenerate_keys(config: VehicleConfig) -> set[str]:
    """The ``sensor/KIND`` of :func:`degenerate_kinds`."""
    return {key for key, _why in _degenerate(config)}


def _degenerate(config: VehicleConfig) -> Iterator[tuple[str, str]]:
    """(``sensor/KIND``, why) of every degenerate rate set (:func:`degenerate_kinds`)."""
    b = config.sprt.threshold_b
    gamma = config.association.gamma
    for s in config.sensors:
        if not s.enabled:
            continue
        for kind, kc in s.kinds.items():
            p = kc.sprt
            pairs = [(p.p_d, p.beta_nt, p.beta_fa)]
            if config.sprt.distance_dependent and p.distance_bins_m:
                n = len(p.distance_bins_m) - 1
                pairs += zip(
                    p.p_d_bins or (p.p_d,) * n,
                    p.beta_nt_bins or (p.beta_nt,) * n,
                    p.beta_fa_bins or (p.beta_fa,) * n,
                    strict=True,
                )
            l0 = min(initial_llr(SprtParams(p_d, nt, fa), config.sprt) for p_d, nt, fa in pairs)
            hit = min(float(hit_increment(0.0, p_d, fa, gamma)) for p_d, _nt, fa in pairs)
            key = f"{s.name}/{kind.value}"
            if l0 <= b:
                yield (
                    key,
                    (
                        f"ln L0 = ln(β_NT/β_FA) = {l0:.2f} ≤ B = {b:.2f} "
                        "(every track is deleted at birth)"
                    ),
                )
            if hit <= 0.0:
                yield (
                    key,
                    (
                        f"a perfect hit changes the belief by ln(P_D·γ/2/β_FA) = {hit:.2f} ≤ 0 "
                        "(no track can be confirmed)"
                    ),
                )


def apply_fit(
    config: VehicleConfig,
    fit: SprtFit,
    *,
    distance_dependent: bool | None = None,
    allow_degenerate: bool = False,
) -> VehicleConfig:
    """A copy of the vehicle config with the fitted SPRT parameters.

    Every (sensor, kind) with evidence gets the fitted constants and per-bin values (the
    spline at the bin centres where the bins have evidence, :func:`_fitted_params`); kinds
    without evidence and rates without data keep their old values. Values are clipped to
    [``rate_floor``, 1].

    Args:
        config: the vehicle config the fit was made with.
        fit: the (pooled) fit.
        distance_dependent: set ``sprt.distance_dependent`` (None: keep the config's).
        allow_degenerate: return a config :func:`degenerate_kinds` finds fault with instead of
            refusing it.

    Returns:
        The new config (``source`` and ``sha256`` cleared: it has no file yet).

    Raises:
        ConfigError: the fitted config is degenerate (and ``allow_degenerate`` is not set).
    """
    floor = fit.config.rate_floor
    sensors: list[SensorConfig] = []
    for s in config.sensors:
        kinds: dict[Kind, KindConfig] = {}
        for kind, kc in s.kinds.items():
            counts = fit.counts.get((s.name, kind))
            params = kc.sprt
            if counts is not None and len(counts.cells):
                params = _fitted_params(kc.sprt, fitted_rates(counts, fit.config), floor)
            kinds[kind] = KindConfig(kind, params)
        sensors.append(dataclasses.replace(s, kinds=kinds))
    sprt = config.sprt
    if distance_dependent is not None:
        sprt = dataclasses.replace(sprt, distance_dependent=distance_dependent)
    out = dataclasses.replace(config, sensors=tuple(sensors), sprt=sprt, source="", sha256="")
    bad = degenerate_kinds(out)
    if bad and not allow_degenerate:
        more = f" (and {len(bad) - 1} more)" if len(bad) > 1 else ""
        raise ConfigError(
            f"sprt-fit: the fitted config is degenerate: {bad[0]}{more}",
            hint="fit on a drive with more of this kind in view, raise --min-evidence, or "
            "pass --allow-degenerate to write it anyway",
        )
    return out


# --------------------------------------------------------------------------------------------
# Entry points


def fit_drive(
    drive: Drive,
    truth: LandmarkMap,
    config: VehicleConfig,
    fit: SprtFitConfig | None = None,
    *,
    progress: Progress | None = None,
) -> SprtFit:
    """Count the SPRT rates of every enabled sensor and kind over one drive.

    Args:
        drive: a drive with reference poses and detections.
        truth: the ground-truth map (its ENU frame is used throughout).
        config: the vehicle config (sensors, FOVs, error models, association, Q).
        fit: fit settings (defaults of spec §15).
        progress: called with (cycles done, cycles in all).

    Raises:
        InputError: the drive has no reference poses.
        MapError: the ground-truth map is empty.
    """
    fit = fit or SprtFitConfig()
    if drive.reference is None or len(drive.reference) == 0:
        raise InputError(
            f"drive {drive.drive_id!r} has no reference poses",
            hint="sprt-fit needs the reference to place the ground truth in the vehicle frame",
        )
    frame = LocalFrame(truth.metadata.lon0_deg, truth.metadata.lat0_deg)
    motion = pose_track_buffer(drive.reference, frame, f"{drive.drive_id}: reference")
    cycles = prepare_cycles(drive.detections, config)
    return fit_cycles(
        cycles, motion, truth, config, fit, drive_id=drive.drive_id, progress=progress
    )


def fit_drives(
    drives: Iterable[Drive],
    truth: LandmarkMap,
    config: VehicleConfig,
    fit: SprtFitConfig | None = None,
    *,
    progress: Progress | None = None,
) -> SprtFit:
    """Fit several drives and pool their counts (see :func:`fit_drive`, :func:`pool`)."""
    return pool([fit_drive(d, truth, config, fit, progress=progress) for d in drives])


def fit_cycles(
    cycles: MeasurementCycles,
    motion: MotionBuffer,
    truth: LandmarkMap,
    config: VehicleConfig,
    fit: SprtFitConfig,
    *,
    drive_id: str = "",
    progress: Progress | None = None,
) -> SprtFit:
    """The fit on SML output (the core of :func:`fit_drive`).

    Args:
        cycles: level-1 measurement sets of the drive.
        motion: reference poses in the ENU frame of ``truth``.
        truth: the ground-truth map.
        config: the vehicle config.
        fit: fit settings.
        drive_id: the drive's id, for the result.
        progress: called with (cycles done, cycles in all).
    """
    if len(truth) == 0:
        raise MapError("the ground-truth map is empty", hint="sprt-fit needs a map to match")
    truth_index = {
        k: _TruthIndex.of(
            fill_missing_cov(truth[k], fit.default_sigma_m[k]) if len(truth[k]) else truth[k]
        )
        for k in Kind
    }
    covered = motion.covers(cycles.t_meas_ns)
    total = int(np.sum(covered))
    done = 0
    counts: dict[tuple[str, Kind], SensorKindCounts] = {}
    skipped: dict[str, int] = {}
    for si, sensor in enumerate(cycles.sensors):
        mine = cycles.sensor == si
        skipped[sensor.name] = int(np.sum(mine & ~covered))
        idx = np.flatnonzero(mine & covered)
        ctx = _SensorContext.of(sensor, idx, cycles, motion, config=config, fit=fit)
        rows = {kind: _sensor_rows(cycles, kind, idx) for kind in sensor.kinds}
        parts: dict[Kind, list[CycleBinCounts]] = {kind: [] for kind in sensor.kinds}
        for c0 in range(0, ctx.n_cycles, CHUNK_CYCLES):
            c1 = min(c0 + CHUNK_CYCLES, ctx.n_cycles)
            for kind in sensor.kinds:
                parts[kind].append(_count_span(ctx, kind, rows[kind], truth_index[kind], (c0, c1)))
            done += c1 - c0
            if progress is not None:
                progress(done, total)
        for kind in sensor.kinds:
            counts[(sensor.name, kind)] = SensorKindCounts(
                sensor.name, kind, ctx.edges, int(idx.size), CycleBinCounts.concat(parts[kind])
            )
    return SprtFit(fit, (drive_id,), counts, skipped)


# --------------------------------------------------------------------------------------------
# The counting


@dataclass(frozen=True, eq=False)
class _SensorContext:
    """One sensor's cycles and what every kind needs of them."""

    sensor: SensorConfig
    poses: FloatArray  # (C, 3) reference poses (ENU) at the cycles' measurement times
    path_m: FloatArray  # (C,) distance travelled at those times, metres
    origin: FloatArray  # (2,) the sensor's mounting point in VRF, metres
    edges: FloatArray  # (I + 1,) distance-bin edges (from ``origin``)
    miss_all: bool  # a truth PO/DL is in view only with every vertex inside (TFM miss rule)
    fov_inner: FloatArray  # (K, 2) the FOV shrunk by the TFM's miss margin, counter-clockwise
    assoc: AssociationConfig
    q_var_per_m: float  # m² per metre travelled
    q_var_ang_per_rad: float  # rad² per radian turned
    turn: FloatArray  # (C,) cumulative turn, radians
    fit: SprtFitConfig

    @classmethod
    def of(
        cls,
        sensor: SensorConfig,
        idx: IntArray,
        cycles: MeasurementCycles,
        motion: MotionBuffer,
        *,
        config: VehicleConfig,
        fit: SprtFitConfig,
    ) -> _SensorContext:
        t = cycles.t_meas_ns[idx]
        q = config.tfm
        origin = np.array([sensor.mounting.x, sensor.mounting.y])
        return cls(
            sensor=sensor,
            poses=motion.pose_at(t).reshape(-1, 3),
            path_m=np.asarray(motion.path_length(t), dtype=np.float64).reshape(-1),
            origin=origin,
            edges=bin_edges(sensor.fov_vrf, fit.bins, origin),
            miss_all=q.miss_rule is FovRule.ALL,
            fov_inner=_shrunk(sensor.fov_vrf, FOV_MISS_MARGIN_M),
            assoc=config.association,
            q_var_per_m=q.q_sigma_m_per_m**2,
            q_var_ang_per_rad=math.radians(q.q_deg_per_deg) ** 2 * math.degrees(1.0),
            turn=np.asarray(motion.turn_angle(t), dtype=np.float64).reshape(-1),
            fit=fit,
        )

    @property
    def n_cycles(self) -> int:
        return int(self.poses.shape[0])

    def enu(self, rows: _Rows) -> LandmarkTable:
        """Rows in the VRF of their cycle moved into ENU with the reference pose."""
        t = rows.table
        vr = t.row_of_vertex
        pose = self.poses[rows.cycle]
        return t.with_vertices(se2_apply(pose[vr], t.xy), rotate_cov(t.cov, pose[vr, 2]))

    def bin_of(self, xy_vrf: FloatArray) -> IntArray:
        """Distance bin of (N, 2) VRF points; beyond the outer edges the outer bins."""
        return _bin_of(self.edges, np.hypot(*(np.asarray(xy_vrf) - self.origin).T))


def _shrunk(fov: FloatArray, margin_m: float) -> FloatArray:
    """(K, 2) a convex FOV shrunk by ``margin_m`` on every side, counter-clockwise (the FOV
    itself if nothing would remain)."""
    poly = shapely.Polygon(fov).buffer(-margin_m, join_style="mitre")
    if poly.is_empty or poly.geom_type != "Polygon":
        return np.asarray(fov, dtype=np.float64)
    ring = np.asarray(shapely.geometry.polygon.orient(poly, 1.0).exterior.coords)[:-1]
    return np.asarray(ring, dtype=np.float64)


def _bin_of(edges: FloatArray, r: FloatArray) -> IntArray:
    """Bin of distances ``r``; beyond the outer edges the outer bins."""
    n = edges.shape[0] - 1
    return np.clip(np.searchsorted(edges, r, side="right") - 1, 0, n - 1).astype(np.int64)


@dataclass(frozen=True, eq=False)
class _Rows:
    """Landmarks of one kind in the VRF of their cycle (detections: sorted by cycle)."""

    table: LandmarkTable
    cycle: IntArray  # (N,) cycle ordinal of every row
    bin: IntArray | None = None  # (N,) distance bin of every row, where known


def _sensor_rows(cycles: MeasurementCycles, kind: Kind, idx: IntArray) -> _Rows:
    """The measurements of one kind in the cycles ``idx`` (global cycle indices) of a sensor."""
    off = cycles.row_offsets[kind]
    lo, hi = off[idx], off[idx + 1]
    cnt = hi - lo
    rows = ragged_arange(lo, cnt)
    cyc = np.repeat(np.arange(idx.size, dtype=np.int64), cnt)
    return _Rows(_take(cycles.tables[kind], rows), cyc)


def _take(table: LandmarkTable, rows: IntArray) -> LandmarkTable:
    """``table.take(rows)`` without a Python loop over the rows."""
    r = np.asarray(rows, dtype=np.int64)
    cnt = table.counts[r]
    vert = ragged_arange(table.offsets[r], cnt)
    return LandmarkTable(
        kind=table.kind,
        xy=table.xy[vert],
        cov=table.cov[vert],
        offsets=np.concatenate([[0], np.cumsum(cnt)]).astype(np.int64),
        ids=table.ids[r],
        subtype=table.subtype[r],
        timestamp_ns=table.timestamp_ns[r],
        sensor=table.sensor[r],
        belief=table.belief[r],
        length=table.length[r],
        width=table.width[r],
        diameter=table.diameter[r],
        height=table.height[r],
        level=table.level,
    )


def _moved(
    table: LandmarkTable,
    rows: IntArray,
    pose_from: FloatArray | None,
    pose_to: FloatArray,
    *,
    extra_var: FloatArray | None = None,
    extra_var_ang: FloatArray | None = None,
) -> LandmarkTable:
    """Rows of a table, each moved from the frame of its ``pose_from`` (None: the table's frame is
    the parent frame, ENU) into the frame of its ``pose_to``; optional isotropic position noise
    (m²) and heading noise (rad², applied around the target frame's origin) per row."""
    t = _take(table, rows)
    vr = t.row_of_vertex
    xy, yaw = t.xy, np.zeros(len(t))
    if pose_from is not None:
        xy = se2_apply(pose_from[vr], xy)
        yaw = pose_from[:, 2]
    xy = se2_apply_inverse(pose_to[vr], xy)
    cov = rotate_cov(t.cov, (yaw - pose_to[:, 2])[vr])
    if extra_var is not None:
        cov = cov + extra_var[vr, None, None] * np.eye(2)
    if extra_var_ang is not None:
        perp = np.stack([-xy[:, 1], xy[:, 0]], axis=-1)
        cov = cov + extra_var_ang[vr, None, None] * perp[:, :, None] * perp[:, None, :]
    return t.with_vertices(xy, cov)


def _count_span(
    ctx: _SensorContext, kind: Kind, det: _Rows, truth: _TruthIndex, span: tuple[int, int]
) -> CycleBinCounts:
    """The counts of the cycles ``span`` = [c0, c1) of one sensor and kind."""
    c0, c1 = span
    lo, hi = (int(i) for i in np.searchsorted(det.cycle, [c0, c1]))
    h0 = int(np.searchsorted(det.cycle, max(c0 - (ctx.fit.horizon - 1), 0)))
    gt = _truth_in_fov(ctx, kind, truth, span)
    current = _Rows(_take(det.table, np.arange(lo, hi)), det.cycle[lo:hi])
    # earlier cycles' whole detections (and the current ones, never compared with themselves)
    history = _Rows(_take(det.table, np.arange(h0, hi)), det.cycle[h0:hi])
    if kind is Kind.PL:
        cut = _cut_at_bins(current.table, ctx.edges, ctx.fit.min_piece_m, ctx.origin)
        dets = _Rows(cut.table, current.cycle[cut.parent], cut.bin)
        again = _redetected_pieces(ctx, current, history, cut)
    else:
        dets = _Rows(current.table, current.cycle, ctx.bin_of(current.table.anchor))
        again = _redetected(ctx, dets, history) if hi > lo else np.zeros(0, dtype=bool)
    real, detected = _match_truth(ctx, kind, dets, gt)
    return _cells(dets, real, again, gt=gt, detected=detected, ctx=ctx)


def _cells(
    dets: _Rows,
    real: BoolArray,
    again: BoolArray,
    *,
    gt: _InView,
    detected: BoolArray,
    ctx: _SensorContext,
) -> CycleBinCounts:
    """Per-detection and per-truth flags → counts per (cycle, bin)."""
    bins = ctx.edges.shape[0] - 1
    assert dets.bin is not None
    # one truth per instance in view (a polyline's pieces together): detected if any matched
    view = np.flatnonzero(gt.in_view)
    inst, first = np.unique(gt.instance[view], return_index=True)
    hit = np.zeros(inst.size, dtype=bool)
    np.logical_or.at(hit, np.searchsorted(inst, gt.instance[view]), detected[view])
    rows = view[first]
    key_d = dets.cycle * bins + dets.bin
    key_t = gt.cycle[rows] * bins + gt.view_bin[rows]
    uk, inv = np.unique(np.concatenate([key_d, key_t]), return_inverse=True)
    inv = inv.reshape(-1)
    inv_d, inv_t = inv[: key_d.size], inv[key_d.size :]

    def count(where: IntArray, mask: BoolArray) -> IntArray:
        w = mask.astype(np.float64)
        return np.bincount(where, weights=w, minlength=uk.size).astype(np.int64)

    every = np.ones(key_d.size, dtype=bool)
    cycle = (uk // bins).astype(np.int64)
    return CycleBinCounts(
        drive=np.zeros(uk.size, dtype=np.int64),
        cycle=cycle,
        bin=(uk % bins).astype(np.int64),
        truth=count(inv_t, np.ones(rows.size, dtype=bool)),
        truth_detected=count(inv_t, hit),
        detections=count(inv_d, every),
        real=count(inv_d, real),
        history=np.asarray(cycle >= ctx.fit.horizon - 1, dtype=np.bool_),
        new=count(inv_d, ~again),
        new_real=count(inv_d, ~again & real),
        redetections=count(inv_d, again),
        redetections_false=count(inv_d, again & ~real),
    )


# ---- polylines cut at bin borders -----------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Pieces:
    """Polylines cut at the bin borders (and, for the truth, clipped to the FOV).

    Attributes:
        table: one row per piece, vertices in the parent's frame.
        parent: (N,) row of the cut table each piece comes from.
        bin: (N,) the piece's distance bin.
        s_m: (N, 2) arc-length interval of the piece along its parent, metres.
    """

    table: LandmarkTable
    parent: IntArray
    bin: IntArray
    s_m: FloatArray

    @classmethod
    def empty(cls, kind: Kind) -> _Pieces:
        z = np.zeros(0, dtype=np.int64)
        return cls(LandmarkTable.empty(kind), z, z, np.zeros((0, 2)))


def _split_params(
    a: FloatArray, d: FloatArray, radii: FloatArray, origin: FloatArray, fov: FloatArray | None
) -> tuple[IntArray, FloatArray]:
    """Where segments a → a + d cross the circles of ``radii`` around ``origin`` and (if given)
    the lines of the FOV's edges: (segment, t) with 0 < t < 1, plus t = 0 and 1 of every
    segment."""
    n = a.shape[0]
    segs = [np.arange(n), np.arange(n)]
    ts = [np.zeros(n), np.ones(n)]
    rel = a - origin
    qa = np.einsum("ij,ij->i", d, d)
    qb = 2.0 * np.einsum("ij,ij->i", rel, d)
    qc0 = np.einsum("ij,ij->i", rel, rel)
    for r in radii:  # |rel + t·d|² = r²
        disc = qb * qb - 4.0 * qa * (qc0 - r * r)
        ok = (qa > 0.0) & (disc > 0.0)
        root = np.sqrt(np.where(ok, disc, 0.0))
        for sign in (-1.0, 1.0):
            with np.errstate(divide="ignore", invalid="ignore"):
                t = (-qb + sign * root) / (2.0 * qa)
            hit = np.flatnonzero(ok & (t > 0.0) & (t < 1.0))
            segs.append(hit)
            ts.append(t[hit])
    if fov is not None:
        for p, q in zip(fov, np.roll(fov, -1, axis=0), strict=True):
            e = q - p
            normal = np.array([-e[1], e[0]])
            den = d @ normal
            with np.errstate(divide="ignore", invalid="ignore"):
                t = ((p - a) @ normal) / den
            hit = np.flatnonzero((den != 0.0) & (t > 0.0) & (t < 1.0))
            segs.append(hit)
            ts.append(t[hit])
    return np.concatenate(segs).astype(np.int64), np.concatenate(ts)


def _cut_at_bins(
    table: LandmarkTable,
    edges: FloatArray,
    min_piece_m: float,
    origin: FloatArray,
    fov: FloatArray | None = None,
) -> _Pieces:
    """Cut every polyline at the inner bin borders, the circles of radius edges[1:-1] around
    the sensor's ``origin``; with ``fov`` also drop what lies outside that convex polygon (the
    truth is clipped to the FOV), without it the parts beyond the outer edges belong to the
    outer bins. Covariances of new vertices are interpolated along the segment. Pieces
    shorter than ``min_piece_m`` are dropped."""
    if len(table) == 0:
        return _Pieces.empty(table.kind)
    row = table.row_of_vertex
    seg = np.flatnonzero(row[:-1] == row[1:])
    a, d = table.xy[seg], table.xy[seg + 1] - table.xy[seg]
    origin = np.asarray(origin, dtype=np.float64)
    s_seg, t = _split_params(a, d, edges[1:-1], origin, fov)
    order = np.lexsort((t, s_seg))
    s_seg, t = s_seg[order], t[order]
    same = np.flatnonzero((s_seg[1:] == s_seg[:-1]) & (t[1:] - t[:-1] > 1e-12))
    sub, t0, t1 = s_seg[same], t[same], t[same + 1]
    mid = a[sub] + (0.5 * (t0 + t1))[:, None] * d[sub]
    label = _bin_of(edges, np.hypot(*(mid - origin).T))
    if fov is not None:
        label = np.where(points_in_convex_polygon(mid, fov), label, -1)
    sub_row = row[seg[sub]]
    start = np.ones(sub.size, dtype=bool)
    start[1:] = (sub_row[1:] != sub_row[:-1]) | (label[1:] != label[:-1])
    piece = np.cumsum(start) - 1
    seg_len = np.hypot(d[:, 0], d[:, 1])
    # arc length of every segment's start along its polyline
    cum = np.concatenate([[0.0], np.cumsum(seg_len)])
    first_seg = np.searchsorted(row[seg], np.arange(len(table)))
    s_start = cum[:-1] - cum[first_seg[row[seg]]]
    s_lo, s_hi = s_start[sub] + t0 * seg_len[sub], s_start[sub] + t1 * seg_len[sub]
    n_p = int(piece[-1]) + 1 if piece.size else 0
    length = np.bincount(piece, weights=s_hi - s_lo, minlength=n_p).astype(np.float64)
    p_row = sub_row[start]
    p_bin = label[start]
    last = np.concatenate([np.flatnonzero(start)[1:] - 1, [sub.size - 1]]) if n_p else sub[:0]
    keep = (p_bin >= 0) & (length >= max(min_piece_m, 1e-9))
    # vertices: the start of each sub-segment, plus the end of each piece's last one
    v_sub = np.concatenate([np.arange(sub.size), last])
    v_t = np.concatenate([t0, t1[last]])
    v_piece = np.concatenate([piece, np.arange(n_p)])
    v_order = np.lexsort((np.concatenate([np.zeros(sub.size), np.ones(n_p)]), v_sub, v_piece))
    v_sub, v_t, v_piece = v_sub[v_order], v_t[v_order], v_piece[v_order]
    v_keep = keep[v_piece]
    v_sub, v_t, v_piece = v_sub[v_keep], v_t[v_keep], v_piece[v_keep]
    g = seg[sub[v_sub]]
    xy = table.xy[g] + v_t[:, None] * (table.xy[g + 1] - table.xy[g])
    cov = table.cov[g] + v_t[:, None, None] * (table.cov[g + 1] - table.cov[g])
    kept = np.flatnonzero(keep)
    counts = np.bincount(np.searchsorted(kept, v_piece), minlength=kept.size)
    base = _take(table, p_row[kept])
    pieces = dataclasses.replace(
        base,
        xy=xy,
        cov=cov,
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        length=length[kept],
    )
    s_m = np.column_stack([s_lo[start][kept], s_hi[last][kept]]) if kept.size else np.zeros((0, 2))
    return _Pieces(pieces, p_row[kept].astype(np.int64), p_bin[kept].astype(np.int64), s_m)


# ---- matching against the ground truth ------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _TruthIndex:
    """A truth table (ENU, with covariances) and its spatial index."""

    table: LandmarkTable
    tree: cKDTree | None
    strtree: shapely.STRtree | None
    reach_m: float  # largest distance of a vertex from the anchor

    @classmethod
    def of(cls, table: LandmarkTable) -> _TruthIndex:
        if len(table) == 0:
            return cls(table, None, None, 0.0)
        reach = float(np.max(np.hypot(*(table.xy - table.anchor[table.row_of_vertex]).T)))
        if table.kind is Kind.PL:
            return cls(table, None, shapely.STRtree(polyline_geoms(table)), reach)
        return cls(table, cKDTree(table.anchor), None, reach)


@dataclass(frozen=True, eq=False)
class _InView:
    """Truth instances near the FOV of the cycles of a span, in each cycle's VRF.

    Attributes:
        table: for PO/DL one row per (cycle, landmark) with a vertex inside the FOV (spec
            §6.5: what a detection may match); for PL one row per piece clipped to the FOV and
            cut at the bins.
        cycle: (N,) cycle ordinal of every row.
        bin: (N,) distance bin of its anchor (PL: of the piece; pieces match within it).
        in_view: (N,) whether its instance counts as in view for P_D: where the TFM would
            count a miss if nothing matched it (:func:`_truth_in_fov`).
        instance: (N,) the (cycle, landmark) instance a row belongs to (PO/DL: the row).
        view_bin: (N,) the bin its instance counts in for P_D: PO/DL their anchor's, PL the
            mean of the instance's vertices in view (the SPRT hits or misses a polyline track
            as a whole, at the mean of its vertices).
    """

    table: LandmarkTable
    cycle: IntArray
    bin: IntArray
    in_view: BoolArray
    instance: IntArray
    view_bin: IntArray


def _truth_in_fov(
    ctx: _SensorContext, kind: Kind, truth: _TruthIndex, span: tuple[int, int]
) -> _InView:
    """The truth instances of the cycles of ``span`` (:class:`_InView`).

    In view (the denominator of P_D) is what the SPRT's miss term would count as missed had
    nothing matched it (:mod:`lbl.tfm`): a PO/DL whose vertices (``ALL``; one for ``ANY``)
    lie inside the FOV at least ``FOV_MISS_MARGIN_M`` from its border, a PL instance with at
    least ``PL_MISS_MIN_M`` inside that shrunk FOV (then all its pieces); and one the sensor
    can report at all — within its static limits by the truth's own size (a 1.2 m pillar
    for a sensor that drops poles over 1 m never gets a track to miss).
    """
    z = np.zeros(0, np.int64)
    none = _InView(LandmarkTable.empty(kind), z, z, np.zeros(0, dtype=bool), z, z)
    if len(truth.table) == 0:
        return none
    poses = ctx.poses[span[0] : span[1]]
    fov = ctx.sensor.fov_vrf
    if kind is Kind.PL:
        assert truth.strtree is not None
        polys = shapely.polygons(se2_apply(poses[:, None, :], fov[None, :, :]))
        ic, ig = truth.strtree.query(polys, predicate="intersects")
        inst = _moved(truth.table, ig, None, poses[ic])
        cut = _cut_at_bins(inst, ctx.edges, ctx.fit.min_piece_m, ctx.origin, fov)
        cycle = span[0] + ic[cut.parent].astype(np.int64)
        inner = _cut_at_bins(inst, ctx.edges[[0, -1]], 0.0, ctx.origin, ctx.fov_inner)
        inner_m = np.bincount(inner.parent, weights=inner.table.length, minlength=len(inst))
        lim = ctx.sensor.limits
        w = inst.width
        width_ok = np.isnan(w) | ((w >= lim.pl_min_width) & (w <= lim.pl_max_width))
        seen = (inner_m >= max(PL_MISS_MIN_M, lim.pl_min_length)) & width_ok
        vr = cut.table.row_of_vertex
        n_inst = len(inst)
        cnt = np.bincount(cut.parent[vr], minlength=n_inst).astype(np.float64)
        mean = (
            np.column_stack(
                [
                    np.bincount(cut.parent[vr], weights=cut.table.xy[:, i], minlength=n_inst)
                    for i in (0, 1)
                ]
            )
            / np.maximum(cnt, 1.0)[:, None]
        )
        inst_bin = ctx.bin_of(mean)
        return _InView(
            cut.table, cycle, cut.bin, np.asarray(seen[cut.parent], dtype=np.bool_),
            cut.parent.astype(np.int64), inst_bin[cut.parent],
        )  # fmt: skip
    assert truth.tree is not None
    centre = fov.mean(axis=0)
    radius = float(np.max(np.hypot(*(fov - centre).T))) + truth.reach_m + 1e-6
    sdm = cKDTree(se2_apply(poses, centre)).sparse_distance_matrix(
        truth.tree, radius, output_type="ndarray"
    )
    ic, ig = np.asarray(sdm["i"], np.int64), np.asarray(sdm["j"], np.int64)
    order = np.lexsort((ig, ic))
    ic, ig = ic[order], ig[order]
    inst = _moved(truth.table, ig, None, poses[ic])
    ends = points_in_convex_polygon(inst.ends.reshape(-1, 2), fov).reshape(-1, 2)
    keep = np.flatnonzero(ends.any(axis=1))
    table = _take(inst, keep)
    well = points_in_convex_polygon(table.ends.reshape(-1, 2), ctx.fov_inner).reshape(-1, 2)
    inside = well.all(axis=1) if ctx.miss_all else well.any(axis=1)
    in_view = np.asarray(inside & passes_limits(table, ctx.sensor.limits), dtype=np.bool_)
    b = ctx.bin_of(table.anchor)
    return _InView(table, span[0] + ic[keep], b, in_view, np.arange(keep.size), b)


def _same_key_pairs(key_a: IntArray, key_b: IntArray) -> tuple[IntArray, IntArray]:
    """All pairs (a, b) with key_a[a] == key_b[b]."""
    order = np.argsort(key_a, kind="stable")
    ks = key_a[order]
    lo = np.searchsorted(ks, key_b, side="left")
    hi = np.searchsorted(ks, key_b, side="right")
    cnt = (hi - lo).astype(np.int64)
    ia = order[ragged_arange(lo.astype(np.int64), cnt)]
    ib = np.repeat(np.arange(key_b.size, dtype=np.int64), cnt)
    return ia.astype(np.int64), ib


def _row_lambda(table: LandmarkTable) -> FloatArray:
    """(N,) largest covariance eigenvalue over each row's vertices, m²."""
    if len(table) == 0:
        return np.zeros(0)
    return np.asarray(
        np.maximum.reduceat(largest_eigenvalue(table.cov), table.offsets[:-1]), dtype=np.float64
    )


def _gate_radius(lam: FloatArray, assoc: AssociationConfig) -> FloatArray:
    """A distance of anchors beyond which no pair passes the PO/DL gate (see
    :func:`lbl.distances.cost_matrix`): √(γ·(λ_a + λ_b)) elliptic, the rectangle's diagonal."""
    if assoc.gate is GateType.ELLIPTIC:
        return np.asarray(np.sqrt(assoc.gamma * lam) * (1 + 1e-9) + 1e-9, dtype=np.float64)
    return np.full(lam.shape, math.hypot(assoc.rect_lx_m, assoc.rect_ly_m) + 1e-9)


def _near(
    a: LandmarkTable, b: LandmarkTable, ia: IntArray, ib: IntArray, r: FloatArray
) -> BoolArray:
    """Which pairs have anchors at most ``r`` apart (both tables in the same frame per pair)."""
    d = np.hypot(*(a.anchor[ia] - b.anchor[ib]).T) if ia.size else np.zeros(0)
    return np.asarray(d <= r, dtype=np.bool_)


def _match_truth(
    ctx: _SensorContext, kind: Kind, dets: _Rows, gt: _InView
) -> tuple[BoolArray, BoolArray]:
    """(which detections, which truth instances) are matched one-to-one within their cycle
    (PL pieces: within their cycle and bin)."""
    real = np.zeros(len(dets.table), dtype=bool)
    detected = np.zeros(len(gt.table), dtype=bool)
    if len(gt.table) == 0 or len(dets.table) == 0:
        return real, detected
    n_bins = ctx.edges.shape[0] - 1
    if kind is Kind.PL:
        assert dets.bin is not None
        ig, idet = _same_key_pairs(gt.cycle * n_bins + gt.bin, dets.cycle * n_bins + dets.bin)
    else:
        ig, idet = _same_key_pairs(gt.cycle, dets.cycle)
        lam = _row_lambda(gt.table)[ig] + _row_lambda(dets.table)[idet]
        ok = _near(gt.table, dets.table, ig, idet, _gate_radius(lam, ctx.assoc))
        ig, idet = ig[ok], idet[ok]
    cost = pair_costs(gt.table, dets.table, ig, idet, ctx.assoc)
    solve = optimal_pairs if ctx.assoc.optimal else greedy_pairs
    rows, matched = solve(cost.rows, cost.cols, cost.pair_distance)
    real[matched] = True
    detected[rows] = True
    return real, detected


# ---- re-detections ----------------------------------------------------------------------------


def _bboxes(table: LandmarkTable) -> FloatArray:
    """(N, 4) xmin, ymin, xmax, ymax of every row."""
    if len(table) == 0:
        return np.zeros((0, 4))
    lo = np.minimum.reduceat(table.xy, table.offsets[:-1], axis=0)
    hi = np.maximum.reduceat(table.xy, table.offsets[:-1], axis=0)
    return np.concatenate([lo, hi], axis=1)


def _box_gap(a: FloatArray, b: FloatArray) -> FloatArray:
    """Distance between axis-aligned boxes (K, 4) pairwise (0 where they overlap)."""
    dx = np.maximum(0.0, np.maximum(a[:, 0] - b[:, 2], b[:, 0] - a[:, 2]))
    dy = np.maximum(0.0, np.maximum(a[:, 1] - b[:, 3], b[:, 1] - a[:, 3]))
    return np.asarray(np.hypot(dx, dy), dtype=np.float64)


def _history_pairs(
    ctx: _SensorContext, dets: _Enu, earlier: _Enu, lag: int, todo: IntArray
) -> tuple[IntArray, IntArray]:
    """Candidate pairs (earlier row, detection) of the detections ``todo`` with the rows of the
    cycle ``lag`` cycles before theirs, close in ENU (a bound that loses no gated pair)."""
    want = dets.rows.cycle[todo] - lag
    lo = np.searchsorted(earlier.rows.cycle, want, side="left")
    hi = np.searchsorted(earlier.rows.cycle, want, side="right")
    cnt = (hi - lo).astype(np.int64)
    ie = ragged_arange(lo.astype(np.int64), cnt)
    idet = np.repeat(todo, cnt)
    if ie.size == 0:
        return ie, idet
    if dets.rows.table.kind is Kind.PL:
        ok = _box_gap(earlier.bbox[ie], dets.bbox[idet]) <= 2.0 * ctx.assoc.pl_gate_m
    else:
        ds = np.abs(ctx.path_m[dets.rows.cycle[idet]] - ctx.path_m[earlier.rows.cycle[ie]])
        lam = earlier.lam[ie] + dets.lam[idet] + ctx.q_var_per_m * ds
        d = np.hypot(*(earlier.anchor[ie] - dets.anchor[idet]).T)
        ok = d <= 2.0 * _gate_radius(lam, ctx.assoc)
    return ie[ok], idet[ok]


@dataclass(frozen=True, eq=False)
class _Enu:
    """Rows with what the candidate search needs of them in ENU."""

    rows: _Rows
    anchor: FloatArray  # (N, 2) anchors, ENU
    bbox: FloatArray  # (N, 4) bounding boxes, ENU
    lam: FloatArray  # (N,) largest covariance eigenvalue, m²

    @classmethod
    def of(cls, ctx: _SensorContext, rows: _Rows) -> _Enu:
        t = ctx.enu(rows)
        return cls(rows, t.anchor, _bboxes(t), _row_lambda(t))


def _redetected(ctx: _SensorContext, dets: _Rows, earlier: _Rows) -> BoolArray:
    """Which detections pass the gate of a detection of the previous k − 1 cycles, moved into
    their VRF with the reference (motion compensation, with the motion-step noise Q).

    The earlier cycles are tried from the most recent back, each only for the detections not
    yet found again (the result is the same as trying all at once, with fewer pairs)."""
    again = np.zeros(len(dets.table), dtype=bool)
    if len(dets.table) == 0 or len(earlier.table) == 0:
        return again
    d_enu, e_enu = _Enu.of(ctx, dets), _Enu.of(ctx, earlier)
    for lag in range(1, ctx.fit.horizon):
        todo = np.flatnonzero(~again)
        ie, idet = _history_pairs(ctx, d_enu, e_enu, lag, todo)
        if ie.size == 0:
            continue
        ce, cd = earlier.cycle[ie], dets.cycle[idet]
        ds = np.abs(ctx.path_m[cd] - ctx.path_m[ce])
        dpsi = np.abs(ctx.turn[cd] - ctx.turn[ce])
        prev = _moved(
            earlier.table,
            ie,
            ctx.poses[ce],
            ctx.poses[cd],
            extra_var=ctx.q_var_per_m * ds,
            extra_var_ang=ctx.q_var_ang_per_rad * dpsi,
        )
        cost = pair_costs(prev, dets.table, np.arange(ie.size), idet, ctx.assoc)
        again[cost.cols] = True
    return again


def _redetected_pieces(
    ctx: _SensorContext, whole: _Rows, earlier: _Rows, cut: _Pieces
) -> BoolArray:
    """Which polyline pieces are re-detections: their whole detection passes the PL gate of a
    whole detection of one of the previous k − 1 cycles (moved into its VRF), and the piece's
    middle lies in the stretch the two overlap (the rest of the line is new)."""
    again = np.zeros(len(cut.table), dtype=bool)
    if len(cut.table) == 0 or len(earlier.table) == 0:
        return again
    first = np.searchsorted(cut.parent, np.arange(len(whole.table) + 1))
    mid = cut.s_m.mean(axis=1)
    w_enu, e_enu = _Enu.of(ctx, whole), _Enu.of(ctx, earlier)
    for lag in range(1, ctx.fit.horizon):
        todo = np.unique(cut.parent[~again])
        ie, iw = _history_pairs(ctx, w_enu, e_enu, lag, todo)
        if ie.size == 0:
            continue
        ce, cw = earlier.cycle[ie], whole.cycle[iw]
        prev = _moved(earlier.table, ie, ctx.poses[ce], ctx.poses[cw])
        res = pl_distances(prev, whole.table, np.arange(ie.size), iw, ctx.assoc.covariance)
        ok = np.flatnonzero(res.distance_m <= ctx.assoc.pl_gate_m)
        line = iw[ok]
        cnt = first[line + 1] - first[line]
        q = ragged_arange(first[line], cnt)
        pair = np.repeat(ok, cnt)
        lo, hi = res.s_meas_m[pair, 0], res.s_meas_m[pair, 1]
        again[q[(mid[q] >= lo - 1e-6) & (mid[q] <= hi + 1e-6)]] = True
    return again
