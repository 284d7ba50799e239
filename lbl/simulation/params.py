"""Every parameter of the simulator, in one frozen dataclass tree with documented defaults.

:class:`SimParams` is the root. ``lbl simulate params`` prints :func:`params_to_dict` of the
defaults as JSON, and ``--params FILE`` reads such a JSON (any subset of it) back with
:func:`params_from_dict`; unknown keys are an error naming the key. Units are in the names
(``_m``, ``_s``, ``_mps``, ``_deg``, ``_dps`` = degrees per second, ``_hz``, ``_kmh``).

The defaults model the error sources of spec §4 and of the dissertation: a 2 cm reference, a
1.5 m RMS single-point GNSS with slow correlated error, multipath jumps and outages, odometry
that is 1 % too slow and whose yaw rate is biased, sensors with distance-dependent detection,
error-model noise, a small systematic bias per sensor, clutter, persistent ghosts, worn markings
and occlusion by parked cars, and a front camera that gets worse in the wet and in rain.
"""

from __future__ import annotations

import dataclasses
import typing
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

from lbl.drive import WEATHER
from lbl.errors import ConfigError

__all__ = [
    "EgoMotionParams",
    "GnssParams",
    "OcclusionParams",
    "ReferenceParams",
    "RouteParams",
    "SensorSimParams",
    "SimParams",
    "WeatherEffect",
    "WeatherPreset",
    "WeatherPresets",
    "WorldParams",
    "params_from_dict",
    "params_to_dict",
]


def _check_range(owner: str, name: str, value: float, lo: float, hi: float) -> None:
    if not lo <= value <= hi:
        raise ConfigError(f"simulation parameter {owner}.{name} = {value} not in [{lo}, {hi}]")


def _check_interval(owner: str, name: str, value: tuple[float, float]) -> None:
    if len(value) != 2 or not 0.0 <= value[0] <= value[1]:
        raise ConfigError(
            f"simulation parameter {owner}.{name} = {list(value)} must be [low, high], "
            "0 ≤ low ≤ high"
        )


@dataclass(frozen=True)
class RouteParams:
    """Lane keeping and the speed profile (driver model).

    Attributes:
        lateral_sigma_m: σ of the lateral wander around the lane centre (Ornstein–Uhlenbeck
            process along the path, stationary σ).
        lateral_length_m: correlation length of that wander along the path, metres (the
            process runs in arc length, so the car does not drift sideways while standing).
        lateral_max_m: the wander is softly limited to ± this (tanh), metres.
        speed_factor: share of the speed limit the driver drives on a straight road.
        accel_mps2: longitudinal acceleration limit, m/s².
        decel_mps2: braking limit, m/s².
        lateral_accel_mps2: curve speed limit v = √(a_lat / |κ|), m/s².
        urban_limit_kmh: speed limit where the map says "urban" and gives none.
        rural_limit_kmh: speed limit where the map says "rural"/"nonurban" and gives none.
        connector_limit_kmh: speed limit on unmapped connectors between patches or laps.
        stop_probability: probability of stopping at each stop line crossed (red light, stop
            sign); 1 = always.
        stop_dwell_s: [low, high] of the uniform standstill duration at a stop line, seconds.
        stop_setback_m: the front bumper stops this far before the stop line, metres.
        front_overhang_m: rear-axle centre (VRF origin) to front bumper, metres.
        start_standstill_s: standing still before driving off, seconds.
        end_standstill_s: standing still after arriving, seconds.
        smoothing_m: Gaussian smoothing (σ, metres of arc length) of the lane centreline before
            curvature and heading are taken, to remove kinks where lanes join.
        spacing_m: resampling step of the path, metres.
        lane_change_cost_m: extra routing cost of a lane change (Lanelet2 neighbours), metres.
        lane_change_length_m: length over which a lane change blends, metres.
        car_half_width_m: half the car's width; the lane-keeping check keeps the body in lane.
    """

    lateral_sigma_m: float = 0.15
    lateral_length_m: float = 60.0
    lateral_max_m: float = 0.45
    speed_factor: float = 0.95
    accel_mps2: float = 1.5
    decel_mps2: float = 2.0
    lateral_accel_mps2: float = 2.0
    urban_limit_kmh: float = 50.0
    rural_limit_kmh: float = 100.0
    connector_limit_kmh: float = 50.0
    stop_probability: float = 1.0
    stop_dwell_s: tuple[float, float] = (2.0, 6.0)
    stop_setback_m: float = 1.0
    front_overhang_m: float = 3.9
    start_standstill_s: float = 5.0
    end_standstill_s: float = 3.0
    smoothing_m: float = 1.5
    spacing_m: float = 0.5
    lane_change_cost_m: float = 100.0
    lane_change_length_m: float = 40.0
    car_half_width_m: float = 0.9

    def __post_init__(self) -> None:
        for name in ("accel_mps2", "decel_mps2", "lateral_accel_mps2", "spacing_m"):
            _check_range("route", name, getattr(self, name), 1e-3, 1e3)
        for name in ("urban_limit_kmh", "rural_limit_kmh", "connector_limit_kmh"):
            _check_range("route", name, getattr(self, name), 1.0, 400.0)
        _check_range("route", "speed_factor", self.speed_factor, 0.05, 1.5)
        _check_range("route", "stop_probability", self.stop_probability, 0.0, 1.0)
        _check_range("route", "lateral_sigma_m", self.lateral_sigma_m, 0.0, 2.0)
        _check_range("route", "lateral_length_m", self.lateral_length_m, 1.0, 1e5)
        _check_interval("route", "stop_dwell_s", self.stop_dwell_s)


@dataclass(frozen=True)
class ReferenceParams:
    """The high-grade reference (post-processed INS/RTK), spec §4.1.

    Its error is a slow first-order Gauss–Markov process (σ, τ) rather than white noise, as a
    post-processed solution's is; differencing it therefore gives a sensible speed.

    Attributes:
        rate_hz: output rate.
        sigma_m: σ of the position error per axis, metres.
        sigma_yaw_deg: σ of the heading error, degrees.
        tau_s: correlation time of both errors, seconds.
    """

    rate_hz: float = 200.0
    sigma_m: float = 0.02
    sigma_yaw_deg: float = 0.015
    tau_s: float = 5.0

    def __post_init__(self) -> None:
        _check_range("reference", "rate_hz", self.rate_hz, 1.0, 2000.0)
        _check_range("reference", "tau_s", self.tau_s, 1e-3, 1e6)


@dataclass(frozen=True)
class GnssParams:
    """Single-point GNSS (spec §4.1: 10 Hz, 1.5 m RMS).

    The position error is a first-order Gauss–Markov process per axis (east, north) with
    correlation time ``tau_s`` whose horizontal RMS is ``sigma_m`` (σ per axis = sigma_m/√2),
    plus white noise, plus multipath jumps (a constant offset of a few metres in a random
    direction for a few seconds; more often in town) and outages (no fixes). ``sigma_m`` is the
    RMS *without* multipath: jumps come on top, as they do in a real receiver's statistics.

    Attributes:
        rate_hz: fix rate.
        sigma_m: horizontal RMS of the correlated error, metres.
        tau_s: its correlation time, seconds.
        white_sigma_m: σ per axis of the fix-to-fix white noise, metres.
        multipath_per_h_rural: mean number of multipath jumps per hour outside towns.
        multipath_per_h_urban: the same in town.
        multipath_jump_m: [low, high] of the uniform jump size, metres.
        multipath_duration_s: [low, high] of the uniform jump duration, seconds.
        outages_per_h: mean number of outages per hour.
        outage_duration_s: [low, high] of the uniform outage duration, seconds.
        speed_sigma_mps: σ of the reported speed (Doppler), m/s.
        heading_min_speed_mps: below this speed no course over ground is reported (NaN).
        latency_s: fix stamp minus the time the fix is valid for, seconds (a real receiver's
            output delay; the comma2k19 u-blox shows ≈0.08 s).
        stamp_jitter_s: σ of a white jitter on the fix stamps, seconds.
        report_sigma: write the nominal σ (``sigma_m``) into the ``sigma_m`` column; a receiver
            does not know about its multipath, so the reported σ stays nominal.
        outage_windows_s: scheduled outages on top of the random ones: [start, duration] pairs,
            seconds after the drive's first sample (a tunnel; the scenario ``outage``).
        offset_windows: scheduled constant errors on top of the others: [start s, duration s,
            east m, north m] (an urban canyon's bias, a wrong start).
    """

    rate_hz: float = 10.0
    sigma_m: float = 1.5
    tau_s: float = 30.0
    white_sigma_m: float = 0.05
    multipath_per_h_rural: float = 4.0
    multipath_per_h_urban: float = 20.0
    multipath_jump_m: tuple[float, float] = (2.0, 6.0)
    multipath_duration_s: tuple[float, float] = (2.0, 10.0)
    outages_per_h: float = 2.0
    outage_duration_s: tuple[float, float] = (3.0, 15.0)
    speed_sigma_mps: float = 0.05
    heading_min_speed_mps: float = 1.0
    latency_s: float = 0.0
    stamp_jitter_s: float = 0.0
    report_sigma: bool = True
    outage_windows_s: tuple[tuple[float, float], ...] = ()
    offset_windows: tuple[tuple[float, float, float, float], ...] = ()

    def __post_init__(self) -> None:
        _check_range("gnss", "rate_hz", self.rate_hz, 0.1, 100.0)
        for start, duration in self.outage_windows_s:
            _check_interval("gnss", "outage_windows_s", (0.0, start))
            _check_interval("gnss", "outage_windows_s", (0.0, duration))
        for start, duration, *_offset in self.offset_windows:
            _check_interval("gnss", "offset_windows", (0.0, start))
            _check_interval("gnss", "offset_windows", (0.0, duration))
        _check_range("gnss", "tau_s", self.tau_s, 1e-3, 1e6)
        for name in ("multipath_jump_m", "multipath_duration_s", "outage_duration_s"):
            _check_interval("gnss", name, getattr(self, name))
        _check_range("gnss", "stamp_jitter_s", self.stamp_jitter_s, 0.0, 0.2 / self.rate_hz)


@dataclass(frozen=True)
class EgoMotionParams:
    """Odometry ("ego-motion": wheel speed + yaw rate integrated in OCCS), spec §4.1.

    Attributes:
        rate_hz: output rate.
        speed_scale: relative speed error; −0.01 = 1 % too slow (spec §4.1, diss. §3.1.3).
        speed_sigma_mps: σ of the white speed noise, m/s.
        yaw_rate_bias_dps: constant yaw-rate bias, degrees per second.
        yaw_rate_walk_dps: random walk of the bias, degrees per second per √second.
        yaw_rate_sigma_dps: σ of the white yaw-rate noise, degrees per second.
        standstill_mps: below this true speed the odometry reports exactly 0 speed and 0 yaw
            rate (wheel ticks stop; the filter clamps the gyro), so the pose stands still.
    """

    rate_hz: float = 100.0
    speed_scale: float = -0.01
    speed_sigma_mps: float = 0.02
    yaw_rate_bias_dps: float = 0.02
    yaw_rate_walk_dps: float = 0.001
    yaw_rate_sigma_dps: float = 0.05
    standstill_mps: float = 0.05

    def __post_init__(self) -> None:
        _check_range("egomotion", "rate_hz", self.rate_hz, 1.0, 2000.0)
        _check_range("egomotion", "speed_scale", self.speed_scale, -0.5, 0.5)


@dataclass(frozen=True)
class SensorSimParams:
    """Landmark detection (spec §4).

    Detection probability of a landmark in the field of view:
    P = P_D(sensor, kind) · f(r / r_max) · weather · wear, where P_D comes from the vehicle
    config's SPRT parameters (overridable), f interpolates ``range_curve`` at the range r from
    the sensor relative to the farthest FOV vertex r_max, and wear is ``worn_factor`` for the
    ``worn_share`` of landmarks drawn as worn (faded paint, a bent post) once per drive.

    Attributes:
        p_d_override: ``{"sensor/KIND": P_D}`` replacing the config's P_D, e.g.
            ``{"lidar/PO": 0.8}``.
        p_d_scale: factor on every P_D.
        range_curve: knots (u, f) of the distance factor, u = r / r_max in [0, 1].
        worn_share: share of landmarks that are worn.
        worn_factor: detection factor of worn landmarks.
        clutter_per_cycle: mean transient false detections per sensor cycle by kind (Poisson,
            one cycle each), for every sensor that observes the kind.
        clutter_override: ``{"sensor/KIND": rate}`` replacing that.
        ghosts_per_min: mean births per minute of persistent ghosts by kind, per sensor: false
            landmarks fixed in the world (a reflection, a tar seam, a shadow) that the same
            sensor reports again while they live — unlike transient clutter these survive the
            SPRT and reach a map, so they are rare.
        ghost_override: ``{"sensor/KIND": rate}`` replacing that.
        ghost_lifetime_s: mean (exponential) lifetime of a ghost, seconds.
        ghost_p_d: per-cycle probability that a living ghost in the FOV is reported again.
        noise_scale: factor on the error-model σ (1 = exactly the spec §4.2 model).
        bias_sigma_m: σ per axis of a constant systematic offset per sensor (SRF), metres,
            drawn once per drive.
        mount_yaw_sigma_deg: σ of a constant mounting-yaw calibration error per sensor,
            degrees, drawn once per drive.
        partial_dash: a dash partly outside the FOV (or partly occluded) is ``drop``-ped (the
            detector reports only whole dashes; default) or ``clip``-ped to its visible part.
        dash_min_length_m: shortest clipped dash reported (``clip`` only), metres.
        pl_vertex_spacing_m: spacing of the vertices a camera reports along a solid line, m.
        pl_min_length_m: shortest visible piece of a solid line that is reported, metres.
        pl_sample_m: internal resampling step of solid lines for clipping, metres.
        size_sigma_m: σ of the reported width and diameter, metres.
        stamp_jitter_s: reception stamps are late by a uniform [0, this] jitter, seconds.
        sensors: simulate only these sensors (empty = every sensor of the config, enabled or
            not — the log holds what the car records; ``enabled`` is for mapping/localisation).
        front_camera: names of the sensors the weather's ``front`` effect applies to; empty =
            every camera-model sensor looking forward (|yaw| < 45°) with focal length ≥ 1000 px.
        write_cov: write each detection's error-model covariance (the sensor's own report)
            instead of NaN (the dissertation's sensors reported none).
    """

    p_d_override: dict[str, float] = field(default_factory=dict)
    p_d_scale: float = 1.0
    range_curve: tuple[tuple[float, float], ...] = ((0.0, 1.0), (0.5, 0.95), (1.0, 0.75))
    worn_share: float = 0.05
    worn_factor: float = 0.4
    clutter_per_cycle: dict[str, float] = field(
        default_factory=lambda: {"PO": 0.03, "DL": 0.06, "PL": 0.03}
    )
    clutter_override: dict[str, float] = field(default_factory=dict)
    ghosts_per_min: dict[str, float] = field(
        default_factory=lambda: {"PO": 0.2, "DL": 0.4, "PL": 0.2}
    )
    ghost_override: dict[str, float] = field(default_factory=dict)
    ghost_lifetime_s: float = 1.0
    ghost_p_d: float = 0.7
    noise_scale: float = 1.0
    bias_sigma_m: float = 0.02
    mount_yaw_sigma_deg: float = 0.05
    partial_dash: str = "drop"
    dash_min_length_m: float = 0.3
    pl_vertex_spacing_m: float = 2.0
    pl_min_length_m: float = 1.0
    pl_sample_m: float = 1.0
    size_sigma_m: float = 0.02
    stamp_jitter_s: float = 0.001
    sensors: tuple[str, ...] = ()
    front_camera: tuple[str, ...] = ()
    write_cov: bool = False

    def __post_init__(self) -> None:
        if self.partial_dash not in ("drop", "clip"):
            raise ConfigError(
                f"simulation parameter sensors.partial_dash = {self.partial_dash!r}",
                hint="use drop or clip",
            )
        for key in (*self.p_d_override, *self.clutter_override, *self.ghost_override):
            if key.count("/") != 1 or key.split("/")[1] not in ("PO", "DL", "PL"):
                raise ConfigError(
                    f"simulation parameter key {key!r} is not 'sensor/KIND'",
                    hint="e.g. lidar/PO",
                )
        for name in ("worn_share", "worn_factor", "ghost_p_d", "p_d_scale"):
            _check_range(
                "sensors", name, getattr(self, name), 0.0, 1.0 if name != "p_d_scale" else 2.0
            )
        if len(self.range_curve) < 1 or any(len(k) != 2 for k in self.range_curve):
            raise ConfigError("simulation parameter sensors.range_curve needs [u, f] knots")
        for name in ("pl_vertex_spacing_m", "pl_sample_m"):
            _check_range("sensors", name, getattr(self, name), 0.05, 50.0)


@dataclass(frozen=True)
class OcclusionParams:
    """Parked cars: rectangles along the roadside that hide what lies behind them.

    Cars stand in rows (clusters) placed along the route by a Poisson process; a row is on the
    right-hand roadside or, with ``left_share``, beyond the opposite lane. A car hides every
    landmark whose line of sight from the sensor passes through its footprint (the car is
    taller than every sensor's mounting, so its shadow on the road is unbounded).

    Attributes:
        rows_per_km_urban: mean rows of parked cars per km in town.
        rows_per_km_rural: the same outside towns.
        cars_per_row: [low, high] of the uniform number of cars in a row (integers).
        car_length_m, car_width_m: footprint, metres.
        car_gap_m: gap between cars in a row, metres.
        kerb_gap_m: gap between the lane edge and the car's side, metres.
        left_share: share of rows on the far (left) side of the road.
    """

    rows_per_km_urban: float = 12.0
    rows_per_km_rural: float = 0.5
    cars_per_row: tuple[float, float] = (1.0, 5.0)
    car_length_m: float = 4.6
    car_width_m: float = 1.85
    car_gap_m: float = 1.5
    kerb_gap_m: float = 0.3
    left_share: float = 0.3

    def __post_init__(self) -> None:
        _check_interval("occlusion", "cars_per_row", self.cars_per_row)
        _check_range("occlusion", "left_share", self.left_share, 0.0, 1.0)


@dataclass(frozen=True)
class WeatherEffect:
    """Factors a weather applies to a group of sensors.

    Attributes:
        p_d_factor: factor on the detection probability.
        clutter_factor: factor on the clutter rate (ghost markings from reflections included).
        noise_factor: factor on the error-model σ.
    """

    p_d_factor: float = 1.0
    clutter_factor: float = 1.0
    noise_factor: float = 1.0


@dataclass(frozen=True)
class WeatherPreset:
    """One weather category: the front camera's effect and every other sensor's."""

    front: WeatherEffect = field(default_factory=WeatherEffect)
    other: WeatherEffect = field(default_factory=WeatherEffect)


@dataclass(frozen=True)
class WeatherPresets:
    """The three weather categories of the dissertation (§5.3): contrast falls from dry to rain,
    headlight reflections on a wet road make ghost markings; the front camera suffers most."""

    dry: WeatherPreset = field(default_factory=WeatherPreset)
    wet: WeatherPreset = field(
        default_factory=lambda: WeatherPreset(
            front=WeatherEffect(0.85, 1.6, 1.3), other=WeatherEffect(0.97, 1.1, 1.05)
        )
    )
    rain: WeatherPreset = field(
        default_factory=lambda: WeatherPreset(
            front=WeatherEffect(0.65, 2.5, 1.7), other=WeatherEffect(0.92, 1.3, 1.15)
        )
    )

    def get(self, weather: str) -> WeatherPreset:
        """The preset of ``dry``, ``wet`` or ``rain``."""
        if weather not in WEATHER:
            raise ConfigError(f"unknown weather {weather!r}", hint="use dry, wet or rain")
        preset: WeatherPreset = getattr(self, weather)
        return preset


@dataclass(frozen=True)
class WorldParams:
    """The procedural German road (``lbl simulate world``).

    A single route that starts in a city and alternates rural stretches and settlements (the
    first a village whose high street has no markings at all, later ones towns or villages),
    with junctions, side-road stubs and roadside furniture. Markings by the usual German
    rules: centre Leitlinie 6 m / 12 m outside towns and 3 m / 6 m inside,
    solid edge lines (not in town), solid centre lines before rural junctions, stop lines and
    arrows at signalised junctions, stop lines on side roads; lamp posts every 30–40 m in town,
    delineator posts (Leitpfosten) every 50 m on both sides outside towns, sign posts and
    traffic-light poles.

    Attributes:
        origin_lat_deg, origin_lon_deg: WGS84 origin of the world (default: near Lehre).
        length_km: length of the route, km.
        heading_deg: overall compass direction of the route, degrees.
        town_length_km: [low, high] of a town's length, km.
        village_length_km: [low, high] of a village's length, km.
        rural_length_km: [low, high] of a rural stretch's length, km.
        village_share: share of settlements that are villages.
        high_street_share: [low, high] share of a village's length that is an unmarked high street.
        lane_width_rural_m, lane_width_urban_m: lane widths, metres.
        city_lanes_per_direction: lanes per direction in the first town (a city arterial).
        rural_limit_kmh, urban_limit_kmh, village_limit_kmh: speed limits.
        rural_junction_spacing_m, urban_junction_spacing_m: [low, high] junction spacing, m.
        signalised_share: share of urban junctions with traffic lights.
        side_road_length_m: length of the side-road stubs, metres.
        lamp_spacing_m: [low, high] spacing of lamp posts in town, metres.
        lamp_both_sides_share: share of town stretches with lamps on both sides.
        delineator_spacing_m: spacing of delineator posts outside towns, metres.
        signs_per_km_rural, signs_per_km_urban: extra sign posts per km.
        pillars_per_km_urban: advertising pillars per km in town.
        marking_width_m: width of lines (Schmalstrich), metres.
        stop_line_width_m: width of stop lines (Breitstrich), metres.
        arrow_length_m: length of arrows, metres.
        solid_piece_m: solid lines are stored in pieces of at most this length (as an HD map
            splits them at lanelet borders), metres.
        rural_radius_m: [low, high] curve radius outside towns, metres.
        urban_radius_m: [low, high] curve radius in town, metres.
        max_bearing_dev_deg: the route's direction stays within ± this of ``heading_deg`` (so it
            never crosses itself), degrees.
    """

    origin_lat_deg: float = 52.3300
    origin_lon_deg: float = 10.6700
    length_km: float = 20.0
    heading_deg: float = 90.0
    town_length_km: tuple[float, float] = (1.2, 3.0)
    village_length_km: tuple[float, float] = (0.6, 1.4)
    rural_length_km: tuple[float, float] = (1.5, 4.0)
    village_share: float = 0.4
    high_street_share: tuple[float, float] = (0.3, 0.6)
    lane_width_rural_m: float = 3.5
    lane_width_urban_m: float = 3.25
    city_lanes_per_direction: int = 2
    rural_limit_kmh: float = 100.0
    urban_limit_kmh: float = 50.0
    village_limit_kmh: float = 30.0
    rural_junction_spacing_m: tuple[float, float] = (700.0, 2000.0)
    urban_junction_spacing_m: tuple[float, float] = (120.0, 350.0)
    signalised_share: float = 0.4
    side_road_length_m: float = 40.0
    lamp_spacing_m: tuple[float, float] = (30.0, 40.0)
    lamp_both_sides_share: float = 0.3
    delineator_spacing_m: float = 50.0
    signs_per_km_rural: float = 2.0
    signs_per_km_urban: float = 6.0
    pillars_per_km_urban: float = 1.0
    marking_width_m: float = 0.12
    stop_line_width_m: float = 0.5
    arrow_length_m: float = 5.0
    solid_piece_m: float = 50.0
    rural_radius_m: tuple[float, float] = (250.0, 1200.0)
    urban_radius_m: tuple[float, float] = (60.0, 300.0)
    max_bearing_dev_deg: float = 70.0

    def __post_init__(self) -> None:
        _check_range("world", "length_km", self.length_km, 0.2, 1000.0)
        _check_range("world", "max_bearing_dev_deg", self.max_bearing_dev_deg, 0.0, 85.0)
        for name in (
            "town_length_km",
            "village_length_km",
            "rural_length_km",
            "high_street_share",
            "rural_junction_spacing_m",
            "urban_junction_spacing_m",
            "lamp_spacing_m",
            "rural_radius_m",
            "urban_radius_m",
        ):
            _check_interval("world", name, getattr(self, name))
        _check_range("world", "city_lanes_per_direction", self.city_lanes_per_direction, 1, 3)


@dataclass(frozen=True)
class SimParams:
    """The root of every simulation parameter.

    Attributes:
        t0_ns: clock value of the first sample, nanoseconds (default 2020-09-13T12:26:40Z).
        weather: ``dry``, ``wet`` or ``rain``.
        route, reference, gnss, egomotion, sensors, occlusion, weather_presets, world: groups.
    """

    t0_ns: int = 1_600_000_000_000_000_000
    weather: str = "dry"
    route: RouteParams = field(default_factory=RouteParams)
    reference: ReferenceParams = field(default_factory=ReferenceParams)
    gnss: GnssParams = field(default_factory=GnssParams)
    egomotion: EgoMotionParams = field(default_factory=EgoMotionParams)
    sensors: SensorSimParams = field(default_factory=SensorSimParams)
    occlusion: OcclusionParams = field(default_factory=OcclusionParams)
    weather_presets: WeatherPresets = field(default_factory=WeatherPresets)
    world: WorldParams = field(default_factory=WorldParams)

    def __post_init__(self) -> None:
        self.weather_presets.get(self.weather)
        if self.t0_ns < 0:
            raise ConfigError("simulation parameter t0_ns must be ≥ 0")

    @property
    def weather_preset(self) -> WeatherPreset:
        """The preset of :attr:`weather`."""
        return self.weather_presets.get(self.weather)


# --------------------------------------------------------------------------------------------
# JSON round trip


def params_to_dict(obj: Any) -> Any:
    """A parameter dataclass as plain JSON-ready values (tuples become lists).

    >>> params_to_dict(ReferenceParams())["rate_hz"]
    200.0
    """
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return {f.name: params_to_dict(getattr(obj, f.name)) for f in dataclasses.fields(obj)}
    if isinstance(obj, tuple | list):
        return [params_to_dict(v) for v in obj]
    if isinstance(obj, Mapping):
        return {str(k): params_to_dict(v) for k, v in sorted(obj.items())}
    return obj


_T = typing.TypeVar("_T")


def params_from_dict(cls: type[_T], data: Mapping[str, Any], *, where: str = "") -> _T:
    """Build a parameter dataclass from a (partial) dict; missing keys keep their defaults.

    Args:
        cls: the dataclass, usually :class:`SimParams`.
        data: nested mapping as printed by ``lbl simulate params``.
        where: the file, for error messages.

    Raises:
        ConfigError: an unknown key, or a value of the wrong type, naming the key path.

    >>> params_from_dict(SimParams, {"gnss": {"sigma_m": 2.0}}).gnss.sigma_m
    2.0
    """
    return typing.cast(_T, _build(cls, data, where, ""))


def _build(cls: Any, data: Any, where: str, path: str) -> Any:
    if not isinstance(data, Mapping):
        raise ConfigError(f"simulation parameter {path or 'root'} must be an object", where=where)
    hints = typing.get_type_hints(cls)
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - names)
    if unknown:
        raise ConfigError(
            f"unknown simulation parameter {(path + '.' if path else '') + unknown[0]!s}",
            where=where or None,
            hint="`lbl simulate params` lists them all",
        )
    kwargs = {
        k: _convert(hints[k], v, where, f"{path}.{k}" if path else k) for k, v in data.items()
    }
    try:
        return cls(**kwargs)
    except ConfigError as exc:
        if exc.where or not where:
            raise
        raise ConfigError(exc.message, where=where, hint=exc.hint) from None
    except TypeError as exc:
        raise ConfigError(
            f"bad simulation parameters at {path or 'root'}: {exc}", where=where
        ) from None


_SCALARS: dict[type, tuple[type, ...]] = {
    bool: (bool,),
    int: (int,),
    float: (int, float),
    str: (str,),
}


def _convert(tp: Any, value: Any, where: str, path: str) -> Any:
    if dataclasses.is_dataclass(tp):
        return _build(tp, value, where, path)
    bad = ConfigError(
        f"simulation parameter {path} = {value!r} has the wrong type", where=where or None
    )
    if tp in _SCALARS:
        if not isinstance(value, _SCALARS[tp]) or (tp is not bool and isinstance(value, bool)):
            raise bad
        return float(typing.cast(float, value)) if tp is float else value
    origin = typing.get_origin(tp)
    if origin is tuple and isinstance(value, list | tuple):
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            args = (args[0],) * len(value)
        if len(value) != len(args):
            raise bad
        return tuple(
            _convert(a, v, where, f"{path}[{i}]")
            for i, (a, v) in enumerate(zip(args, value, strict=True))
        )
    if origin is dict and isinstance(value, Mapping):
        _k, vt = typing.get_args(tp)
        return {str(k): _convert(vt, v, where, f"{path}.{k}") for k, v in value.items()}
    raise bad
