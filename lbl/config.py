"""Typed vehicle and algorithm configuration (spec §4.3, §15).

Parsed once from the vehicle XML (``formats.vehicle_config``) into these frozen dataclasses;
command-line flags override fields with :func:`dataclasses.replace`. Every default of spec §15
lives here and nowhere else.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field, fields
from types import MappingProxyType

import numpy as np
from numpy.typing import ArrayLike

from lbl.errors import ConfigError
from lbl.frames import FloatArray, Mounting
from lbl.landmarks import Kind

#: The error models a sensor can have (spec §4.2).
ERROR_MODELS = ("lidar", "camera")

__all__ = [
    "AssociationConfig",
    "CovarianceMode",
    "ErrorModel",
    "FovRule",
    "GateType",
    "KindConfig",
    "Mounting",
    "PassCheckConfig",
    "PlMergeConfig",
    "PlmConfig",
    "PositionUpdate",
    "SensorConfig",
    "SprtConfig",
    "SprtParams",
    "StaticLimits",
    "TfmConfig",
    "VehicleConfig",
    "check_fov",
    "polygon_signed_area",
]


class GateType(enum.Enum):
    """Gating of association candidates (spec §6.3)."""

    ELLIPTIC = "elliptic"
    RECTANGULAR = "rectangular"


class CovarianceMode(enum.Enum):
    """Which covariance normalises residuals (spec §6.3 deviation)."""

    INNOVATION = "innovation"
    TRACK = "track"


class FovRule(enum.Enum):
    """When a PO/DL track counts as inside a sensor's FOV for an SPRT *miss* (spec §6.5).

    ``ANY`` is the spec's rule (any vertex inside). ``ALL`` (the default, a deviation) asks for
    every vertex: sensors that report whole dashes do not report one that sticks out of their
    FOV, and counting it as missed deletes good tracks at every FOV border. Hits count under the
    ``ANY`` rule either way; polylines always use "any part inside".
    """

    ALL = "all"
    ANY = "any"


class PositionUpdate(enum.Enum):
    """Position-update methods of track innovation (spec §6.6)."""

    NEWEST = "newest"
    EXPONENTIAL = "exponential"
    MOVING_AVERAGE = "moving_average"
    ARITHMETIC_MEAN = "arithmetic_mean"
    LENGTH_WEIGHTED = "length_weighted"
    COVARIANCE_WEIGHTED = "covariance_weighted"


@dataclass(frozen=True)
class SprtParams:
    """SPRT parameters of one sensor for one landmark kind (spec §4.3, Table 5.1).

    Attributes:
        p_d: detection probability P_D: the probability that a landmark in view is detected
            (the SPRT's hit term ln(P_D·g/β_FA) and miss term ln(1 − P_D·P_G), spec §6.4).
        p_g: gate probability P_G (the gate's χ² mass).
        beta_nt: share of new detections that are real, β_NT (ln L0 = ln(β_NT/β_FA)).
        beta_fa: β_FA, the probability that a false track is hit again (the hit term's H0
            side; ``lbl sprt-fit`` counts it as the share of false detections that repeat an
            earlier one; spec §10's share of re-detections that are false with
            ``--beta-fa share``).
        distance_bins_m: optional (I + 1,) bin edges for distance-dependent rates: Euclidean
            distance from the sensor's mounting point, metres.
        p_d_bins, beta_nt_bins, beta_fa_bins: optional (I,) per-bin values (spec §10 beyond).
    """

    p_d: float
    beta_nt: float
    beta_fa: float
    p_g: float = 0.99
    distance_bins_m: tuple[float, ...] = ()
    p_d_bins: tuple[float, ...] = ()
    beta_nt_bins: tuple[float, ...] = ()
    beta_fa_bins: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        for name in ("p_d", "beta_nt", "beta_fa", "p_g"):
            v = getattr(self, name)
            if not 0.0 < v <= 1.0:
                raise ConfigError(f"SPRT {name} = {v} must lie in (0, 1]")
        nb = len(self.distance_bins_m)
        for name in ("p_d_bins", "beta_nt_bins", "beta_fa_bins"):
            values = getattr(self, name)
            m = len(values)
            if m and m != nb - 1:
                raise ConfigError(f"SPRT {name} has {m} values for {max(nb - 1, 0)} bins")
            if any(not 0.0 < v <= 1.0 for v in values):
                raise ConfigError(f"SPRT {name} = {list(values)}: every value must lie in (0, 1]")
        if nb:
            edges = np.asarray(self.distance_bins_m, dtype=np.float64)
            if nb < 2 or not np.all(np.isfinite(edges)) or np.any(np.diff(edges) <= 0.0):
                raise ConfigError(
                    f"SPRT bin edges {list(self.distance_bins_m)} must be at least two finite, "
                    "strictly increasing distances"
                )
            if not self.has_bins:
                raise ConfigError("SPRT bin edges are given without per-bin values")

    @property
    def has_bins(self) -> bool:
        """Whether any distance-dependent per-bin rate is given."""
        return bool(self.p_d_bins or self.beta_nt_bins or self.beta_fa_bins)

    @property
    def l0(self) -> float:
        """The initial likelihood ratio from the rates, L0 = β_NT / β_FA (spec §6.4)."""
        return self.beta_nt / self.beta_fa

    def rates_at(self, x_vrf: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
        """Distance-dependent rates (P_D, β_NT, β_FA) at VRF x positions (spec §10 beyond).

        A rate without per-bin values is the constant; positions before the first or after the
        last bin edge take the nearest bin's value.

        Args:
            x_vrf: (N,) longitudinal positions in VRF, metres.

        Returns:
            Three (N,) arrays: P_D, β_NT, β_FA.

        >>> p = SprtParams(0.7, 0.6, 0.3, distance_bins_m=(0, 10, 20), p_d_bins=(0.9, 0.5))
        >>> [float(v) for v in p.rates_at([5.0, 15.0, 99.0])[0]]
        [0.9, 0.5, 0.5]
        """
        x = np.atleast_1d(np.asarray(x_vrf, dtype=np.float64))
        if self.distance_bins_m:
            edges = np.asarray(self.distance_bins_m, dtype=np.float64)
            idx = np.clip(np.searchsorted(edges, x, side="right") - 1, 0, len(edges) - 2)
        else:
            idx = np.zeros(x.shape, dtype=np.intp)

        def pick(bins: tuple[float, ...], constant: float) -> FloatArray:
            if bins:
                return np.asarray(bins, dtype=np.float64)[idx]
            return np.full(x.shape, constant)

        return (
            pick(self.p_d_bins, self.p_d),
            pick(self.beta_nt_bins, self.beta_nt),
            pick(self.beta_fa_bins, self.beta_fa),
        )


@dataclass(frozen=True)
class StaticLimits:
    """Static filter of the SML (spec §4.3): detections outside these limits are dropped."""

    po_min_diameter: float = 0.0
    po_max_diameter: float = math.inf
    dl_min_length: float = 0.0
    dl_max_length: float = math.inf
    dl_min_width: float = 0.0
    dl_max_width: float = math.inf
    pl_min_length: float = 0.0
    pl_min_width: float = 0.0
    pl_max_width: float = math.inf

    def __post_init__(self) -> None:
        for f in fields(self):
            v = getattr(self, f.name)
            if math.isnan(v) or v < 0.0 or (f.name.split("_")[1] == "min" and math.isinf(v)):
                raise ConfigError(f"static limit {f.name} = {v} must be a length ≥ 0")
        for lo, hi in (
            ("po_min_diameter", "po_max_diameter"),
            ("dl_min_length", "dl_max_length"),
            ("dl_min_width", "dl_max_width"),
            ("pl_min_width", "pl_max_width"),
        ):
            if getattr(self, lo) > getattr(self, hi):
                raise ConfigError(
                    f"static limits: {lo} = {getattr(self, lo)} exceeds {hi} = {getattr(self, hi)}"
                )


@dataclass(frozen=True)
class ErrorModel:
    """Error-model parameters of a sensor (spec §4.2).

    Attributes:
        model: ``lidar`` (polar) or ``camera`` (flat-road pinhole).
        sigma_d_m: lidar range σ, metres.
        sigma_alpha_deg: lidar bearing σ, degrees.
        focal_px: camera focal length c, pixels.
        height_m: camera height above the road h, metres (defaults to the mounting's z).
        sigma_px: camera image noise σ_u = σ_v, pixels.
        sigma_extra_m: an isotropic σ added in quadrature to every detection, metres: the
            calibration, time-synchronisation and detection errors the polar and pinhole models
            do not describe (without it a close-range camera claims millimetres and the gates
            split one landmark into several tracks).
    """

    model: str = "lidar"
    sigma_d_m: float = 0.10
    sigma_alpha_deg: float = 3.0
    focal_px: float = 1484.0
    height_m: float | None = None
    sigma_px: float = 1.0
    sigma_extra_m: float = 0.05

    def __post_init__(self) -> None:
        if self.model not in ERROR_MODELS:
            raise ConfigError(f"unknown error model {self.model!r}", hint="use lidar or camera")
        for name in ("sigma_d_m", "sigma_alpha_deg", "focal_px", "sigma_px", "height_m"):
            v = getattr(self, name)
            if v is not None and not (math.isfinite(v) and v > 0.0):
                raise ConfigError(f"error model {name} = {v} must be a finite number > 0")
        if not (math.isfinite(self.sigma_extra_m) and self.sigma_extra_m >= 0.0):
            raise ConfigError(f"error model sigma_extra_m = {self.sigma_extra_m} must be ≥ 0")


@dataclass(frozen=True)
class KindConfig:
    """What one sensor does with one landmark kind (its static limits are in
    :attr:`SensorConfig.limits`)."""

    kind: Kind
    sprt: SprtParams


@dataclass(frozen=True, eq=False)
class SensorConfig:
    """One landmark sensor (spec §4.1, §4.3).

    Attributes:
        id: numeric id.
        name: the frame id its detections carry.
        latency_s: reception minus measurement time, seconds.
        rate_hz: cycle rate.
        mounting: SRF→VRF.
        fov_vrf: (K, 2) convex polygon in VRF, counter-clockwise, metres.
        error_model: covariance model parameters.
        kinds: observable kinds with their SPRT parameters.
        limits: static filter.
        enabled: whether mapping/localisation use this sensor.
    """

    id: int
    name: str
    latency_s: float
    rate_hz: float
    mounting: Mounting
    fov_vrf: FloatArray
    error_model: ErrorModel
    kinds: Mapping[Kind, KindConfig]
    limits: StaticLimits = field(default_factory=StaticLimits)
    enabled: bool = True

    def __post_init__(self) -> None:
        fov = np.array(self.fov_vrf, dtype=np.float64).reshape(-1, 2)
        check_fov(self.name, fov)
        fov.setflags(write=False)
        object.__setattr__(self, "fov_vrf", fov)
        if not (self.rate_hz > 0 and math.isfinite(self.rate_hz)) or not (
            0 <= self.latency_s < math.inf
        ):
            raise ConfigError(f"sensor {self.name!r}: rate must be > 0 and latency ≥ 0")
        kinds = dict(self.kinds)
        if not kinds:
            raise ConfigError(f"sensor {self.name!r} observes no landmark kind")
        for key, kc in kinds.items():
            if kc.kind is not key:
                raise ConfigError(f"sensor {self.name!r}: kinds[{key}] holds {kc.kind}")
        object.__setattr__(self, "kinds", MappingProxyType(kinds))
        if self.error_model.model == "camera" and self.camera_height_m <= 0.0:
            raise ConfigError(
                f"sensor {self.name!r}: camera height {self.camera_height_m} m must be > 0",
                hint="give errorModel height or a mounting z above the road",
            )

    @property
    def camera_height_m(self) -> float:
        """Camera height above the road: the error model's, else the mounting's z, metres."""
        h = self.error_model.height_m
        return self.mounting.z if h is None else h

    @property
    def fov_area_m2(self) -> float:
        """Area of the field of view, m²."""
        return polygon_signed_area(self.fov_vrf)

    def equivalent(self, other: SensorConfig) -> bool:
        """Field-by-field equality (the FOV compared as an array)."""
        return (
            (self.id, self.name, self.latency_s, self.rate_hz, self.enabled)
            == (other.id, other.name, other.latency_s, other.rate_hz, other.enabled)
            and self.mounting == other.mounting
            and self.error_model == other.error_model
            and self.limits == other.limits
            and list(self.kinds.items()) == list(other.kinds.items())
            and np.array_equal(self.fov_vrf, other.fov_vrf)
        )

    @property
    def latency_ns(self) -> int:
        """Latency in integer nanoseconds."""
        return round(self.latency_s * 1e9)

    def observes(self, kind: Kind) -> bool:
        """Whether this sensor reports landmarks of ``kind``."""
        return kind in self.kinds


def polygon_signed_area(xy: FloatArray) -> float:
    """Shoelace signed area of a closed polygon (N, 2): positive if counter-clockwise.

    >>> polygon_signed_area(np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0], [0.0, 1.0]]))
    2.0
    """
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


def _require_non_negative(section: str, obj: object, names: tuple[str, ...]) -> None:
    """Raise ConfigError unless every attribute ``names`` of ``obj`` is finite and ≥ 0."""
    for name in names:
        v = getattr(obj, name)
        if not (v >= 0 and math.isfinite(v)):
            raise ConfigError(f"{section} {name} = {v} must be finite and ≥ 0")


def check_fov(name: str, fov: FloatArray) -> None:
    """Check that a FOV is a convex polygon with counter-clockwise vertices (spec §6.5).

    Args:
        name: the sensor's name, for the message.
        fov: (K, 2) polygon vertices in VRF, metres, not closed.

    Raises:
        ConfigError: fewer than 3 points, non-finite, clockwise, not convex or self-crossing.
    """
    if fov.shape[0] < 3:
        raise ConfigError(f"sensor {name!r}: FOV needs at least 3 points")
    if not np.all(np.isfinite(fov)):
        raise ConfigError(f"sensor {name!r}: FOV points must be finite")
    area = polygon_signed_area(fov)
    hint = "list its points counter-clockwise in VRF (x forward, y left)"
    if area <= 0.0:
        raise ConfigError(f"sensor {name!r}: FOV polygon is not counter-clockwise", hint=hint)
    edges = np.roll(fov, -1, axis=0) - fov
    turn = edges[:, 0] * np.roll(edges[:, 1], -1) - edges[:, 1] * np.roll(edges[:, 0], -1)
    lengths = np.hypot(edges[:, 0], edges[:, 1])
    tol = 1e-9 * float(np.max(lengths)) ** 2
    heading = np.arctan2(edges[:, 1], edges[:, 0])
    winding = float(np.sum(np.mod(np.roll(heading, -1) - heading + np.pi, 2 * np.pi) - np.pi))
    if np.any(lengths == 0.0) or np.any(turn < -tol) or abs(winding - 2 * np.pi) > 1e-6:
        raise ConfigError(
            f"sensor {name!r}: FOV polygon is not convex (or repeats a point)",
            hint="a field of view must be a convex polygon (spec §6.5)",
        )


@dataclass(frozen=True)
class SprtConfig:
    """Global SPRT settings (spec §6.4, §15)."""

    alpha: float = 0.01
    beta: float = 0.01
    l0_from_rates: bool = True
    llr_max_factor: float = 2.0
    distance_dependent: bool = False

    def __post_init__(self) -> None:
        if not (0 < self.alpha < 0.5 and 0 < self.beta < 0.5):
            raise ConfigError("SPRT alpha and beta must lie in (0, 0.5)")
        if not (self.llr_max_factor > 0 and math.isfinite(self.llr_max_factor)):
            raise ConfigError(f"SPRT llr_max_factor = {self.llr_max_factor} must be > 0")

    def l0(self, params: SprtParams) -> float:
        """Initial likelihood ratio of a new track: β_NT/β_FA, or 1 (spec §6.4)."""
        return params.l0 if self.l0_from_rates else 1.0

    def initial_llr(self, params: SprtParams) -> float:
        """Initial belief of a new track, ln L0."""
        return math.log(self.l0(params))

    @property
    def threshold_a(self) -> float:
        """Confirmation threshold A = ln((1 − β)/α)."""
        return math.log((1.0 - self.beta) / self.alpha)

    @property
    def threshold_b(self) -> float:
        """Deletion threshold B = ln(β/(1 − α))."""
        return math.log(self.beta / (1.0 - self.alpha))

    @property
    def llr_max(self) -> float:
        """LLR cap = llr_max_factor · A."""
        return self.llr_max_factor * self.threshold_a


@dataclass(frozen=True)
class AssociationConfig:
    """Gating and association (spec §6.3).

    Attributes:
        gate: elliptic (χ² on d²) or rectangular gate.
        p_g: gate probability P_G of the elliptic gate.
        rect_lx_m, rect_ly_m: half sizes of the rectangular gate, metres.
        covariance: which covariance normalises residuals (innovation S or the track's).
        optimal: optimal (Hungarian) instead of greedy assignment.
        pl_gate_m: metric gate of polylines on d_PL, metres.
        pl_width_gate_m: the tracker associates no PL measurement whose reported width differs
            from the track's mean width by more than this, metres (0: no width gate)
            **[beyond]**. A thin (0.12 m) and a thick (0.25 m) solid line that meet end to
            end are different markings (a lane border and a carriageway edge), but the d_PL
            gate lets the one continue the other's track. 0.08 m is 4σ of a sensor's width error
            (σ 0.02 m) and 2.5σ short of the 0.13 m between the two; a tighter gate (0.065 m)
            rejected enough good measurements on the 20 km drive to leave two more duplicate
            lines in its map. Map comparison has no width gate.
    """

    gate: GateType = GateType.ELLIPTIC
    p_g: float = 0.99
    rect_lx_m: float = 1.0
    rect_ly_m: float = 1.0
    covariance: CovarianceMode = CovarianceMode.INNOVATION
    optimal: bool = False
    pl_gate_m: float = 0.75
    pl_width_gate_m: float = 0.08

    def __post_init__(self) -> None:
        if not 0.0 < self.p_g < 1.0:
            raise ConfigError(f"association P_G = {self.p_g} must lie in (0, 1)")
        w = self.pl_width_gate_m
        if not (w >= 0 and math.isfinite(w)):
            raise ConfigError(f"association pl_width_gate_m = {w} must be a finite width ≥ 0")
        for name in ("rect_lx_m", "rect_ly_m", "pl_gate_m"):
            v = getattr(self, name)
            if not (v > 0 and math.isfinite(v)):
                raise ConfigError(f"association {name} = {v} must be a finite length > 0")

    @property
    def gamma(self) -> float:
        """γ = χ²₂⁻¹(P_G), the squared-distance gate."""
        from scipy import stats  # imported when needed: it is a second of every CLI start

        return float(stats.chi2.ppf(self.p_g, df=2))


@dataclass(frozen=True)
class PlMergeConfig:
    """Map-level merge of polyline fragments in the MML (``lbl.mapping``, docs/tfm.md).

    Occlusion and FOV cuts end a PL track; a later piece of the same solid line starts a new
    one. Two confirmed PL landmarks are joined into one when they overlap with a small d_PL, or
    when one's end meets the other's start: a short gap, the same direction and a small lateral
    offset. Both tolerances stay below the 0.24 m between the centre lines of a double line
    (two 0.12 m lines a line width apart; the Karlsruhe map's measure 0.28 m).

    Attributes:
        enabled: merge at all.
        max_gap_m: largest end-to-end gap bridged, metres (a solid line that really ends
            further away from the next stays two landmarks).
        max_angle_deg: largest angle between the two end directions, degrees.
        max_lateral_m: largest lateral offset of the two ends, each line extended to the middle
            of the gap, metres.
        max_offset_m: largest d_PL (mean distance) over the overlap of overlapping lines, metres:
            a line mapped on two passes (or twice on one) whose two tracks differ by up to a
            few decimetres at their ends is one line.
        tangent_m: the length at each end over which its direction is measured, metres.
        chain_max_angle_deg: two ends that coincide (within
            :data:`lbl.mapping.CHAIN_TOL_M`, the shared node of two ways of a vector map) and
            that no third end touches are joined when the line turns by at most this much
            there, degrees: a Lanelet2 map cuts a painted line at every lanelet border, also
            where it bends. Ends of mapped pieces never coincide, so this rule joins pieces of
            reference maps only.
        min_length_m: after the merge, the map keeps no PL landmark shorter than this that
            only one sensor saw, metres (0 keeps all): a "solid line" of a few metres from one
            sensor is its clutter or a misread dash (dashes are 3–6 m and are DL); a real short
            line beside the car is seen by several sensors. Map comparison joins pieces with
            the same settings but never drops any.
        max_width_diff_m: two pieces whose (length-weighted mean) widths differ by more than
            this are different markings and never joined, metres (0: widths not compared) —
            a thin lane border and a thick carriageway edge meeting end to end (the tracker's
            ``association.pl_width_gate_m``); a NaN width (not reported) joins anything.
    """

    enabled: bool = True
    max_gap_m: float = 3.0
    max_angle_deg: float = 10.0
    max_lateral_m: float = 0.10
    max_offset_m: float = 0.16
    tangent_m: float = 2.0
    min_length_m: float = 5.0
    chain_max_angle_deg: float = 45.0
    max_width_diff_m: float = 0.08

    def __post_init__(self) -> None:
        names = ("max_gap_m", "max_angle_deg", "max_lateral_m", "max_offset_m", "tangent_m")
        _require_non_negative(
            "PL merge", self, (*names, "min_length_m", "chain_max_angle_deg", "max_width_diff_m")
        )
        if self.tangent_m <= 0 or max(self.max_angle_deg, self.chain_max_angle_deg) > 90.0:
            raise ConfigError(
                "PL merge needs tangent_m > 0 and max_angle_deg, chain_max_angle_deg ≤ 90, got "
                f"{self.tangent_m}, {self.max_angle_deg}, {self.chain_max_angle_deg}"
            )


@dataclass(frozen=True)
class PassCheckConfig:
    """Map-level check that a PO or DL landmark was confirmed on more than one pass (the MML,
    ``lbl.mapping``, docs/tfm.md; a departure from spec §6.7).

    A drive that passes the same place several times confirms every real landmark on most of
    its passes; a false landmark fixed in the world for a while (a reflection, a shadow, a tar
    seam: one sensor reports it in every cycle, so SPRT confirms it) is there on one. After the
    revisit fusion, a landmark that lay inside the FOV of a sensor observing its kind on at
    least ``min_visits`` separate passes but was confirmed on fewer than ``min_confirmed`` of
    them, or on less than the share ``min_share`` of them, is not written to the map. A single
    drive that passes every place once is unaffected. PL lines up to ``pl_max_length_m`` long
    are checked the same way after the fragment merge, at their vertex mean, with the
    confirmation stamps of every track merged into them; a longer line is not judged (the car
    passes along it for longer than a pass of one point lasts, so a pass of its middle does not
    say when its tracks peaked).

    Attributes:
        enabled: check at all.
        min_visits: passes needed before the check judges a landmark.
        min_confirmed: passes with a confirmation a judged landmark needs.
        min_share: share of its passes on which a judged landmark must have been confirmed.
        visit_gap_s: the landmark out of every FOV longer than this starts a new pass, seconds.
        min_in_fov_s: a pass during which the landmark was in an FOV for less than this does not
            count (an FOV corner swept in a turn), seconds.
        pl_max_length_m: PL lines up to this long are checked too, metres (0: none).
    """

    enabled: bool = True
    min_visits: int = 3
    min_confirmed: int = 2
    min_share: float = 0.4
    visit_gap_s: float = 10.0
    min_in_fov_s: float = 1.0
    pl_max_length_m: float = 15.0

    def __post_init__(self) -> None:
        if not (1 <= self.min_confirmed <= self.min_visits):
            raise ConfigError(
                f"pass check needs 1 ≤ min_confirmed ≤ min_visits, got {self.min_confirmed}, "
                f"{self.min_visits}"
            )
        names = ("visit_gap_s", "min_in_fov_s", "pl_max_length_m")
        _require_non_negative("pass check", self, names)
        if not 0.0 <= self.min_share <= 1.0:
            raise ConfigError(f"pass check min_share = {self.min_share} not in [0, 1]")


@dataclass(frozen=True)
class TfmConfig:
    """Tracking & Fusion Model settings (spec §6, §15); ``pl_merge`` is the MML's merge of
    polyline fragments, ``pass_check`` its check of landmarks against the passes."""

    horizon_x_m: float = -10.0
    rdp_tolerance_m: float = 0.05
    update_po: PositionUpdate = PositionUpdate.ARITHMETIC_MEAN
    update_dl: PositionUpdate = PositionUpdate.ARITHMETIC_MEAN
    update_pl: PositionUpdate = PositionUpdate.EXPONENTIAL
    exponential_alpha: float = 0.5
    q_sigma_m_per_m: float = 0.02
    q_deg_per_deg: float = 0.1
    miss_rule: FovRule = FovRule.ALL
    pl_merge: PlMergeConfig = field(default_factory=PlMergeConfig)
    pass_check: PassCheckConfig = field(default_factory=PassCheckConfig)

    def __post_init__(self) -> None:
        if not 0.0 < self.exponential_alpha < 1.0:
            raise ConfigError(f"TFM exponential alpha = {self.exponential_alpha} not in (0, 1)")
        _require_non_negative("TFM", self, ("rdp_tolerance_m", "q_sigma_m_per_m", "q_deg_per_deg"))
        if not math.isfinite(self.horizon_x_m):
            raise ConfigError(f"TFM horizon = {self.horizon_x_m} must be finite")

    def update_for(self, kind: Kind) -> PositionUpdate:
        """The position-update method for a kind."""
        return {Kind.PO: self.update_po, Kind.DL: self.update_dl, Kind.PL: self.update_pl}[kind]


@dataclass(frozen=True)
class PlmConfig:
    """Particle-filter settings (spec §7, §15)."""

    f_min: int = 200
    f_max: int = 1000
    eps_min_m: float = 0.2
    eps_max_m: float = 2.0
    kappa: float = 0.05
    smoothing_alpha: float = 0.8
    nu: float = 1e-3
    s0_m: float = 0.02
    k_s: float = 0.03
    psi0_deg: float = 0.1
    k_psi: float = 0.05
    init_heading_sigma_deg: float = 2.0
    map_radius_m: float = 60.0
    sampler: str = "halton"
    rate_hz: float = 10.0
    belief_weighting: bool = False

    def __post_init__(self) -> None:
        if not 1 <= self.f_min <= self.f_max:
            raise ConfigError(
                f"PLM particle counts need 1 ≤ F_min ≤ F_max, got {self.f_min}, {self.f_max}"
            )
        if self.sampler not in ("halton", "gaussian"):
            raise ConfigError(f"unknown sampler {self.sampler!r}", hint="use halton or gaussian")
        if not 0.0 < self.eps_min_m <= self.eps_max_m < math.inf:
            raise ConfigError(
                f"PLM needs 0 < eps_min ≤ eps_max, got {self.eps_min_m}, {self.eps_max_m}"
            )
        checks = (
            ("kappa", 0.0 <= self.kappa < 1.0),
            ("smoothing_alpha", 0.0 < self.smoothing_alpha <= 1.0),
            ("nu", 0.0 < self.nu < 1.0),
            ("init_heading_sigma_deg", 0.0 < self.init_heading_sigma_deg < math.inf),
            ("map_radius_m", 0.0 < self.map_radius_m < math.inf),
            ("rate_hz", 0.0 < self.rate_hz < math.inf),
        )
        for name, ok in checks:
            if not ok:
                raise ConfigError(f"PLM {name} = {getattr(self, name)} out of range")
        _require_non_negative("PLM", self, ("s0_m", "k_s", "psi0_deg", "k_psi"))


@dataclass(frozen=True, eq=False)
class VehicleConfig:
    """The whole configuration of one vehicle and of the algorithms run on its data.

    Attributes:
        name: vehicle name.
        sensors: landmark sensors in file order.
        sprt, association, tfm, plm: algorithm settings.
        seed: seed of every random draw made under this config.
        source: file the config came from ("" if built in code).
        sha256: hash of the source file's bytes ("" if built in code).
    """

    name: str
    sensors: tuple[SensorConfig, ...]
    sprt: SprtConfig = field(default_factory=SprtConfig)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    tfm: TfmConfig = field(default_factory=TfmConfig)
    plm: PlmConfig = field(default_factory=PlmConfig)
    seed: int = 0
    source: str = ""
    sha256: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "sensors", tuple(self.sensors))
        names = [s.name for s in self.sensors]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"duplicate sensor name(s) {sorted(dup)}")
        ids = [s.id for s in self.sensors]
        dup_ids = {i for i in ids if ids.count(i) > 1}
        if dup_ids:
            raise ConfigError(f"duplicate sensor id(s) {sorted(dup_ids)}")
        if self.seed < 0:
            raise ConfigError(f"seed {self.seed} must be ≥ 0")

    def equivalent(self, other: VehicleConfig) -> bool:
        """Equality of every setting, ignoring where the config came from (source, sha256)."""
        return (
            (self.name, self.seed, self.sprt, self.association, self.tfm, self.plm)
            == (other.name, other.seed, other.sprt, other.association, other.tfm, other.plm)
            and len(self.sensors) == len(other.sensors)
            and all(a.equivalent(b) for a, b in zip(self.sensors, other.sensors, strict=True))
        )

    def sensor(self, name: str) -> SensorConfig:
        """The sensor of that name (a :class:`ConfigError` if there is none)."""
        for s in self.sensors:
            if s.name == name:
                return s
        raise ConfigError(
            f"no sensor {name!r} in vehicle config {self.name!r}",
            where=self.source or None,
            hint=f"known sensors: {', '.join(s.name for s in self.sensors)}",
        )

    @property
    def sensor_names(self) -> tuple[str, ...]:
        """All sensor names in file order."""
        return tuple(s.name for s in self.sensors)

    @property
    def enabled_sensors(self) -> tuple[SensorConfig, ...]:
        """The sensors mapping and localisation use."""
        return tuple(s for s in self.sensors if s.enabled)
