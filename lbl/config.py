"""Typed vehicle and algorithm configuration (spec §4.3, §15).

Parsed once from the vehicle XML (``formats.vehicle_config``) into these frozen dataclasses;
command-line flags override fields with :func:`dataclasses.replace`. Every default of spec §15
lives here and nowhere else.
"""

from __future__ import annotations

import enum
import math
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np
from scipy import stats

from lbl.errors import ConfigError
from lbl.frames import FloatArray, Mounting
from lbl.landmarks import Kind

__all__ = [
    "AssociationConfig",
    "CovarianceMode",
    "ErrorModel",
    "GateType",
    "KindConfig",
    "Mounting",
    "PlmConfig",
    "PositionUpdate",
    "SensorConfig",
    "SprtConfig",
    "SprtParams",
    "StaticLimits",
    "TfmConfig",
    "VehicleConfig",
]


class GateType(enum.Enum):
    """Gating of association candidates (spec §6.3)."""

    ELLIPTIC = "elliptic"
    RECTANGULAR = "rectangular"


class CovarianceMode(enum.Enum):
    """Which covariance normalises residuals (spec §6.3 deviation)."""

    INNOVATION = "innovation"
    TRACK = "track"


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
        p_d: detection probability P_D.
        p_g: gate probability P_G (the gate's χ² mass).
        beta_nt: share of new detections that are real, β_NT.
        beta_fa: share of repeated detections that are false, β_FA.
        distance_bins_m: optional (I + 1,) bin edges along VRF x for distance-dependent rates.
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
            m = len(getattr(self, name))
            if m and m != nb - 1:
                raise ConfigError(f"SPRT {name} has {m} values for {max(nb - 1, 0)} bins")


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
    """

    model: str = "lidar"
    sigma_d_m: float = 0.10
    sigma_alpha_deg: float = 3.0
    focal_px: float = 1484.0
    height_m: float | None = None
    sigma_px: float = 1.0

    def __post_init__(self) -> None:
        if self.model not in ("lidar", "camera"):
            raise ConfigError(f"unknown error model {self.model!r}", hint="use lidar or camera")


@dataclass(frozen=True)
class KindConfig:
    """What one sensor does with one landmark kind."""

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
        if fov.shape[0] < 3:
            raise ConfigError(f"sensor {self.name!r}: FOV needs at least 3 points")
        if polygon_signed_area(fov) <= 0.0:
            raise ConfigError(
                f"sensor {self.name!r}: FOV polygon is not counter-clockwise",
                hint="list its points counter-clockwise in VRF (x forward, y left)",
            )
        fov.setflags(write=False)
        object.__setattr__(self, "fov_vrf", fov)
        if self.rate_hz <= 0 or self.latency_s < 0:
            raise ConfigError(f"sensor {self.name!r}: rate must be > 0 and latency ≥ 0")

    @property
    def latency_ns(self) -> int:
        """Latency in integer nanoseconds."""
        return round(self.latency_s * 1e9)

    def observes(self, kind: Kind) -> bool:
        """Whether this sensor reports landmarks of ``kind``."""
        return kind in self.kinds


def polygon_signed_area(xy: FloatArray) -> float:
    """Shoelace signed area of a closed polygon (N, 2): positive if counter-clockwise."""
    x, y = xy[:, 0], xy[:, 1]
    return 0.5 * float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y))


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
    """Gating and association (spec §6.3)."""

    gate: GateType = GateType.ELLIPTIC
    p_g: float = 0.99
    rect_lx_m: float = 1.0
    rect_ly_m: float = 1.0
    covariance: CovarianceMode = CovarianceMode.INNOVATION
    optimal: bool = False
    pl_gate_m: float = 0.75

    @property
    def gamma(self) -> float:
        """γ = χ²₂⁻¹(P_G), the squared-distance gate."""
        return float(stats.chi2.ppf(self.p_g, df=2))


@dataclass(frozen=True)
class TfmConfig:
    """Tracking & Fusion Model settings (spec §6, §15)."""

    horizon_x_m: float = -10.0
    rdp_tolerance_m: float = 0.05
    update_po: PositionUpdate = PositionUpdate.ARITHMETIC_MEAN
    update_dl: PositionUpdate = PositionUpdate.ARITHMETIC_MEAN
    update_pl: PositionUpdate = PositionUpdate.EXPONENTIAL
    exponential_alpha: float = 0.5
    q_sigma_m_per_m: float = 0.02
    q_deg_per_deg: float = 0.1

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
            raise ConfigError(f"PLM particle counts need 1 ≤ F_min ≤ F_max, got {self}")
        if self.sampler not in ("halton", "gaussian"):
            raise ConfigError(f"unknown sampler {self.sampler!r}", hint="use halton or gaussian")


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
        names = [s.name for s in self.sensors]
        dup = {n for n in names if names.count(n) > 1}
        if dup:
            raise ConfigError(f"duplicate sensor name(s) {sorted(dup)}")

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
