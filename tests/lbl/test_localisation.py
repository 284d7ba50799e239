"""The localisation phase end to end on synthetic drives (spec §1, §7)."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from formats.vehicle_config import default_vehicle_config
from lbl.config import VehicleConfig
from lbl.drive import Detections, Drive, EgoMotion, GnssTrack
from lbl.errors import LocalisationError
from lbl.frames import bearing_to_yaw, se2_compose, wrap_angle
from lbl.landmarks import Kind, LandmarkMap, MapMetadata
from lbl.localisation import (
    LocalisationResult,
    YawDrift,
    _Gnss,
    corrected_egomotion,
    estimate_gnss_latency,
    gnss_headings,
    localise,
    odometry_scale,
    without_gyro_bias,
)
from lbl.mapping import egomotion_buffer
from lbl.motion import MotionBuffer, without_standstill_turns, yaw_rate_bias
from lbl.plm import PlmOptions
from tests.lbl import localise_scenarios as ls

PERFECT = {
    "noise_scale": 0.0,
    "p_detect": 1.0,
    "clutter_per_cycle": 0.0,
    "odo_scale": 0.0,
    "yaw_rate_bias_dps": 0.0,
    "yaw_rate_sigma_dps": 0.0,
    "speed_sigma_mps": 0.0,
    "gnss_white_m": 0.0,
}


@pytest.fixture(scope="module")
def cfg() -> VehicleConfig:
    return default_vehicle_config()


@pytest.fixture(scope="module")
def world() -> ls.World:
    return ls.make_world(130.0, seed=2)


def _errors(sd: ls.SyntheticDrive, res: LocalisationResult) -> np.ndarray:
    return ls.truth_error(sd.truth, res.t_ns, res.pose_enu[:, :2])


def _without_landmarks(
    world: ls.World, cfg: VehicleConfig, spec: ls.DriveSpec
) -> tuple[ls.SyntheticDrive, Drive, LandmarkMap]:
    """A drive with its detections dropped and an empty map in the drive's frame."""
    sd = ls.make_drive(world, cfg, spec)
    empty = LandmarkMap({}, MapMetadata(ls.FRAME.lon0_deg, ls.FRAME.lat0_deg))
    return sd, sd.drive.with_(detections=Detections.empty()), empty


def test_a_car_with_perfect_sensors_converges_from_a_2_m_offset(
    cfg: VehicleConfig, world: ls.World
) -> None:
    spec = ls.DriveSpec(
        seed=3,
        gnss_sigma_m=0.0,
        gnss_report_sigma_m=1.5,
        gnss_offset_enu=(1.6, -1.2),  # 2 m, for the whole drive
        sensors=("lidar", "fisheye_right"),
        **PERFECT,  # type: ignore[arg-type]
    )
    sd = ls.make_drive(world, cfg, spec)
    res = localise(sd.drive, world.ground_truth_map(), cfg, rng=np.random.default_rng(0))
    err = _errors(sd, res)
    assert err[0] == pytest.approx(2.0, abs=0.1)
    converged = (res.t_ns - res.t_ns[0]) > 2e9
    assert np.max(err[converged]) < 0.15
    assert np.mean(err[converged]) < 0.06
    # lateral and heading too
    truth = sd.truth.pose_at(res.t_ns[converged])
    dyaw = np.degrees(np.abs(wrap_angle(res.pose_enu[converged, 2] - truth[:, 2])))
    assert np.max(dyaw) < 0.5
    assert np.all(res.observations[converged] > 0)
    assert res.particles[0] == cfg.plm.f_max
    assert np.median(res.particles[converged]) < 0.5 * cfg.plm.f_max  # the cloud shrank


def test_gnss_jumps_are_rejected_while_landmarks_hold_the_pose(
    cfg: VehicleConfig, world: ls.World
) -> None:
    spec = ls.DriveSpec(
        seed=11,
        gnss_sigma_m=0.5,
        gnss_jumps=((5.0, 4.0, 0.0, 4.0),),  # 4 m north for 4 s
        sensors=("lidar", "fisheye_right"),
    )
    sd = ls.make_drive(world, cfg, spec)
    gt = world.ground_truth_map()
    res = localise(sd.drive, gt, cfg, rng=np.random.default_rng(5))
    t = (res.t_ns - ls.T0_NS) * 1e-9
    during = (t > 5.5) & (t < 9.0)
    assert res.gnss_rejected[during].mean() > 0.9
    assert not res.gnss_rejected[(t > 1.0) & (t < 4.5)].any()
    assert np.max(_errors(sd, res)[t > 2.0]) < 0.4
    assert res.supported[t > 2.0].mean() > 0.9


def test_a_gnss_jump_past_the_end_of_the_map_is_rejected_as_a_run(
    cfg: VehicleConfig, world: ls.World
) -> None:
    """Past the end of the map the estimate is dead reckoning: a 4 m jump is consistent with
    the widening cloud, but it is a step in the GNSS error, which drifts by centimetres between
    fixes: the run is rejected and dead reckoning holds the pose through its 3 s."""
    spec = ls.DriveSpec(
        seed=11,
        gnss_sigma_m=0.5,
        gnss_jumps=((7.0, 3.0, 0.0, 4.0),),  # 4 m north for 3 s, after the mapped part
        sensors=("lidar", "fisheye_right"),
    )
    sd = ls.make_drive(world, cfg, spec)
    gt = world.ground_truth_map()
    end = sd.truth.pose_at(np.array([ls.T0_NS + 5_000_000_000]))[0, :2]
    start = sd.truth.pose_at(np.array([ls.T0_NS]))[0, :2]
    ahead = end - start
    mapped = {k: t.take((t.anchor - end) @ ahead < -10.0) for k, t in gt.tables.items()}
    res = localise(sd.drive, LandmarkMap(mapped, gt.metadata), cfg, rng=np.random.default_rng(5))
    t = (res.t_ns - ls.T0_NS) * 1e-9
    assert res.supported[t < 3.0].any()
    during = (t > 7.5) & (t < 10.0)
    assert not res.supported[during].any() and np.isinf(res.hpl_m[during]).all()
    assert res.gnss_rejected[during].mean() > 0.9
    assert np.max(_errors(sd, res)[during]) < 0.5


def test_equal_seeds_give_identical_output(cfg: VehicleConfig, world: ls.World) -> None:
    spec = ls.DriveSpec(seed=4, duration_s=4.0, sensors=("lidar",))
    sd = ls.make_drive(world, cfg, spec)
    gt = world.ground_truth_map()
    a = localise(sd.drive, gt, cfg, rng=np.random.default_rng(7))
    b = localise(sd.drive, gt, cfg, rng=np.random.default_rng(7))
    c = localise(sd.drive, gt, cfg, rng=np.random.default_rng(8))
    for name in ("t_ns", "pose_enu", "cov", "particles", "ess", "pred_pose_enu"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert not np.array_equal(a.pose_enu, c.pose_enu)


def test_a_maps_registration_sigma_is_in_every_reported_covariance(
    cfg: VehicleConfig, world: ls.World
) -> None:
    """A map whose landmarks share an error (fused from GNSS-placed drives) moves every pose
    by it, where no particle can see it: the same drive, same draws, reports it on top."""
    spec = ls.DriveSpec(seed=4, duration_s=4.0, sensors=("lidar",))
    sd = ls.make_drive(world, cfg, spec)
    gt = world.ground_truth_map()
    fused = LandmarkMap(gt.tables, replace(gt.metadata, registration_sigma_m=0.3))
    a = localise(sd.drive, gt, cfg, rng=np.random.default_rng(7))
    b = localise(sd.drive, fused, cfg, rng=np.random.default_rng(7), build_map=True)
    assert np.array_equal(a.pose_enu, b.pose_enu)  # the estimate is the same
    added = b.cov[:, :2, :2] - a.cov[:, :2, :2]
    np.testing.assert_allclose(added, np.broadcast_to(0.09 * np.eye(2), added.shape), atol=1e-9)
    assert b.options.systematic_sigma_m == pytest.approx(math.hypot(0.05, 0.3))
    assert np.all(b.hpl_m[np.isfinite(a.hpl_m)] > a.hpl_m[np.isfinite(a.hpl_m)])
    # a map built on the way, placed by those poses, is off as the map is
    assert b.map is not None and b.map.metadata.registration_sigma_m == 0.3


def test_outputs_are_consistent(cfg: VehicleConfig, world: ls.World) -> None:
    spec = ls.DriveSpec(seed=5, duration_s=5.0, sensors=("lidar",))
    sd = ls.make_drive(world, cfg, spec)
    res = localise(sd.drive, world.ground_truth_map(), cfg, rng=np.random.default_rng(1), rate_hz=5)
    assert np.all(np.diff(res.t_ns) == 200_000_000)
    latency = max(s.latency_ns for s in cfg.enabled_sensors)
    # the prediction is at the newest ego-motion stamp of the clock tick t = τ + latency
    ego = sd.drive.egomotion.t_ns
    expect = ego[np.searchsorted(ego, res.t_ns + latency, side="right") - 1]
    assert np.array_equal(res.pred_t_ns, expect)
    assert np.all(res.pred_t_ns >= res.t_ns)
    # WGS84 round trip and compass bearing
    back = res.frame.to_enu(res.lonlat_wgs84)
    assert np.allclose(back, res.pose_enu[:, :2], atol=1e-6)
    assert np.allclose(
        np.radians(90.0 - res.heading_deg) % (2 * math.pi), res.pose_enu[:, 2] % (2 * math.pi)
    )
    assert res.cov.shape == (len(res), 3, 3)
    assert np.all(np.linalg.eigvalsh(res.cov) > -1e-12)
    assert np.all(res.ess <= res.particles + 1e-9)
    assert res.timing_s["total"] > 0
    assert res.seed == cfg.seed


def test_without_a_map_the_output_is_gnss_plus_odometry(
    cfg: VehicleConfig, world: ls.World
) -> None:
    spec = ls.DriveSpec(seed=6, gnss_tau_s=5.0, gnss_white_m=0.3, sensors=("lidar",))
    sd, drive, empty = _without_landmarks(world, cfg, spec)
    res = localise(drive, empty, cfg, rng=np.random.default_rng(2))
    err = _errors(sd, res)
    g = drive.gnss
    g_err = ls.truth_error(sd.truth, g.t_ns, ls.FRAME.to_enu(g.lonlat_wgs84))
    assert np.all(res.observations == 0)
    assert np.mean(res.gnss_used) > 0.9  # the rest: fixes the run test took for jumps
    # the odometry smooths the GNSS noise, and the output is never worse than raw GNSS at
    # 99.7 % (issue [integrity]); its mean need not beat the GNSS's over 10 s: the fixes of a
    # correlated error carry little more than the first one (lbl.gnss, the information budget)
    assert np.std(err) < np.std(g_err)
    assert np.quantile(err, 0.997) <= np.quantile(g_err, 0.997)


def test_a_map_far_from_the_drive_is_reprojected_not_folded(
    cfg: VehicleConfig, world: ls.World
) -> None:
    """A map whose origin is 9,000 km away (Karlsruhe map, San Francisco drive) must not bend the
    drive's coordinates: the output matches the one in a frame at the drive (up to the particle
    filter's chaos under a slightly different working plane)."""
    sd, drive, near = _without_landmarks(world, cfg, ls.DriveSpec(seed=6, sensors=("lidar",)))
    far = LandmarkMap({}, MapMetadata(ls.FRAME.lon0_deg - 130.0, ls.FRAME.lat0_deg - 11.0))
    a = localise(drive, near, cfg, rng=np.random.default_rng(2))
    b = localise(drive, far, cfg, rng=np.random.default_rng(2))
    assert abs(b.frame.lon0_deg - ls.FRAME.lon0_deg) < 0.1
    shift = ls.FRAME.to_enu(b.lonlat_wgs84) - ls.FRAME.to_enu(a.lonlat_wgs84)
    assert np.max(np.hypot(*shift.T)) < 0.3
    err_a = ls.truth_error(sd.truth, a.t_ns, ls.FRAME.to_enu(a.lonlat_wgs84))
    err_b = ls.truth_error(sd.truth, b.t_ns, ls.FRAME.to_enu(b.lonlat_wgs84))
    assert abs(np.mean(err_b) - np.mean(err_a)) < 0.05


@pytest.fixture(scope="module")
def long_world() -> ls.World:
    return ls.make_world(600.0, seed=2)


def _latency_of(sd: ls.SyntheticDrive) -> float:
    d = sd.drive
    ego = egomotion_buffer(d.egomotion)
    xy = ls.FRAME.to_enu(d.gnss.lonlat_wgs84)
    return estimate_gnss_latency(ego, d.gnss.t_ns, xy).latency_s


def test_the_latency_fit_absorbs_the_odometry_frame_position_and_scale() -> None:
    # a winding path at varying speed; the fixes are that path 0.15 s late, seen through a
    # rotation of 30°, a scale of 1.02 and a shift: the fit must find 0.15 s with no residual
    t = np.arange(0, 120_000_000_000, 10_000_000)
    ts = t * 1e-9
    yaw = 0.6 * np.sin(ts / 9.0)
    v = 10.0 + 3.0 * np.sin(ts / 7.0)
    xy = np.cumsum(np.column_stack([v * np.cos(yaw), v * np.sin(yaw)]) * 0.01, axis=0)
    ego = MotionBuffer(t, np.column_stack([xy, yaw]))
    tg = t[100::10]
    c, s_ = math.cos(math.radians(30.0)), math.sin(math.radians(30.0))
    late = ego.pose_at(tg - 150_000_000)[:, :2]
    fixes = 1.02 * late @ np.array([[c, s_], [-s_, c]]) + np.array([250.0, -40.0])
    est = estimate_gnss_latency(ego, tg, fixes)
    assert est.latency_s == pytest.approx(0.15, abs=1e-9)
    assert est.rms_m < 1e-4 and est.rms0_m > 0.1
    assert est.windows == 6  # 119 s of fixes in 20 s windows
    on_time = estimate_gnss_latency(ego, tg, 1.02 * ego.pose_at(tg)[:, :2])
    assert on_time.latency_s == 0.0 and on_time.best_s == 0.0


@pytest.mark.parametrize("seed", [10, 11])
def test_the_gnss_latency_is_found_from_the_drive(
    cfg: VehicleConfig, world: ls.World, long_world: ls.World, seed: int
) -> None:
    def drive(w: ls.World, latency: float, sigma: float) -> ls.SyntheticDrive:
        spec = ls.DriveSpec(
            seed=seed, gnss_latency_s=latency, gnss_sigma_m=sigma, sensors=("lidar",)
        )
        return ls.make_drive(w, cfg, spec)

    assert _latency_of(drive(long_world, 0.2, 0.3)) == pytest.approx(0.2, abs=0.03)
    assert _latency_of(drive(long_world, 0.2, 1.5)) == pytest.approx(0.2, abs=0.1)
    assert _latency_of(drive(long_world, 0.0, 0.3)) == 0.0
    assert _latency_of(drive(long_world, 0.0, 1.5)) == 0.0
    # 11 s of driving, one bend: a lag is not told from a GNSS offset, so none is assumed
    assert _latency_of(drive(world, 0.2, 0.3)) == 0.0


def test_a_gnss_error_drifting_through_one_bend_is_not_a_latency(
    cfg: VehicleConfig, long_world: ls.World
) -> None:
    # no latency; the GNSS error (1.5 m, correlated over 30 s) drifts along the track through
    # the second window's bend as a lag of 0.28 s would, which removes 10 % of the whole
    # residual, but it fits the first window's bend worse than no lag
    spec = ls.DriveSpec(seed=8, gnss_white_m=0.3, sensors=("lidar",))
    d = ls.make_drive(long_world, cfg, spec).drive
    est = estimate_gnss_latency(
        egomotion_buffer(d.egomotion), d.gnss.t_ns, ls.FRAME.to_enu(d.gnss.lonlat_wgs84)
    )
    assert est.best_s == pytest.approx(0.28, abs=0.02) and est.reduction >= 0.10
    assert est.agreement == 0.5
    assert est.latency_s == 0.0


def test_a_gnss_latency_given_or_found_is_compensated(
    cfg: VehicleConfig, long_world: ls.World
) -> None:
    spec = ls.DriveSpec(seed=10, gnss_latency_s=0.2, gnss_sigma_m=0.3, sensors=("lidar",))
    sd, drive, empty = _without_landmarks(long_world, cfg, spec)

    def run(latency: float | None) -> LocalisationResult:
        opt = PlmOptions(gnss_latency_s=latency)
        return localise(drive, empty, cfg, rng=np.random.default_rng(4), options=opt)

    late = run(0.0)
    assert not late.gnss_latency_auto and late.gnss_latency_s == 0.0
    lag = np.mean(_errors(sd, late)[20:])
    assert lag > 1.5  # 0.2 s at 12 m/s
    for latency in (0.2, None):
        res = run(latency)
        assert res.gnss_latency_auto is (latency is None)
        assert res.gnss_latency_s == pytest.approx(0.2, abs=0.03)
        assert np.mean(_errors(sd, res)[20:]) < 0.5 * lag


def test_the_map_built_on_the_way_holds_the_landmarks(cfg: VehicleConfig, world: ls.World) -> None:
    spec = ls.DriveSpec(seed=7, sensors=("lidar",), **PERFECT)  # type: ignore[arg-type]
    sd = ls.make_drive(world, cfg, spec)
    res = localise(
        sd.drive, world.ground_truth_map(), cfg, rng=np.random.default_rng(3), build_map=True
    )
    assert res.map is not None
    built = res.map[Kind.PO]
    truth = world.tables[Kind.PO].xy
    assert len(built) >= 2
    d = np.min(np.hypot(*(built.xy[:, None, :] - truth[None, :, :]).transpose(2, 0, 1)), axis=1)
    assert np.median(d) < 0.2
    assert res.map.metadata.seed == cfg.seed and res.map.metadata.registration_sigma_m == 0.0
    assert "PLM" in res.map.metadata.source


def test_odometry_scale_from_gnss_speed() -> None:
    t = np.arange(0, 60_000_000_000, 10_000_000)
    v = 10.0
    x = 0.99 * v * t * 1e-9  # odometry 1 % too slow
    ego = MotionBuffer(t, np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]))
    tg = t[::10]
    xy = np.column_stack([v * tg * 1e-9, np.zeros(tg.size)])
    gnss = GnssTrack.build(tg, ls.FRAME.to_wgs84(xy), speed_mps=np.full(tg.size, v))
    scale = odometry_scale(ego, gnss, xy, window_s=30.0)
    # before the trailing window has filled, the first 30 s give the factor
    assert scale[0] == pytest.approx(1 / 0.99, rel=1e-3)
    assert scale[-1] == pytest.approx(1 / 0.99, rel=1e-3)
    fixed = corrected_egomotion(ego, scale)
    assert fixed.path_length(np.array([t[-1]]))[0] > ego.path_length(np.array([t[-1]]))[0]
    # without reported speeds the distance between fixes is used
    no_speed = GnssTrack.build(tg, ls.FRAME.to_wgs84(xy))
    assert odometry_scale(ego, no_speed, xy, window_s=30.0)[-1] == pytest.approx(1 / 0.99, rel=2e-3)


def _noisy_fixes(
    seed: int, v: float, n_s: float, white_m: float
) -> tuple[MotionBuffer, np.ndarray]:
    """A car driving a 200 m circle at v m/s for n_s s, odometry 1.5 % slow (100 Hz), and
    10 Hz fixes with white noise of ``white_m`` per axis: (odometry, (N, 3) t_ns, x, y)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, int(n_s * 1e9), 10_000_000)
    ang = v * t * 1e-9 / 200.0
    x, y = 200.0 * np.sin(ang), 200.0 * (1 - np.cos(ang))
    ego = MotionBuffer(t, np.column_stack([0.985 * x, 0.985 * y, ang]))
    tg = t[::10]
    xy = np.column_stack([x[::10], y[::10]]) + rng.normal(0.0, white_m, (tg.size, 2))
    return ego, np.column_stack([tg, xy])


def test_odometry_scale_without_gnss_speed_is_not_inflated_by_the_fixes_noise() -> None:
    # summed 1 m steps between 10 Hz fixes with 0.15 m of noise overstate the distance by ~2 %
    # (the lateral noise never cancels): the chords of 15 m do not
    for v in (4.0, 12.0):
        ego, fixes = _noisy_fixes(3, v, 240.0, 0.15)
        tg, xy = fixes[:, 0].astype(np.int64), fixes[:, 1:]
        gnss = GnssTrack.build(tg, ls.FRAME.to_wgs84(xy))
        scale = odometry_scale(ego, gnss, xy, window_s=30.0)
        assert np.abs(scale[ego.t_ns > 120e9] - 1 / 0.985).max() < 0.005, v
        naive = np.hypot(*np.diff(xy, axis=0).T).sum() / np.diff(ego.path_length(tg)).sum()
        assert naive - 1 / 0.985 > 0.01  # what the summed steps would have said


def test_odometry_scale_without_gnss_speed_ignores_a_multipath_jump() -> None:
    ego, fixes = _noisy_fixes(4, 10.0, 240.0, 0.05)
    tg, xy = fixes[:, 0].astype(np.int64), fixes[:, 1:].copy()
    ts = tg * 1e-9
    xy[(ts > 100) & (ts < 106)] += (3.0, -4.0)  # a 5 m jump for 6 s
    gnss = GnssTrack.build(tg, ls.FRAME.to_wgs84(xy))
    scale = odometry_scale(ego, gnss, xy, window_s=30.0)
    assert np.abs(scale[ego.t_ns > 60e9] - 1 / 0.985).max() < 0.005


def test_odometry_scale_without_gnss_speed_holds_through_a_long_stop() -> None:
    # 100 s driving, 200 s standing (longer than the window), 20 s driving: the scale held
    # through and after the stop is the driven one's, not that of the first chords after it
    rng = np.random.default_rng(5)
    t = np.arange(0, 320_000_000_000, 10_000_000)
    ts = t * 1e-9
    v = np.where((ts < 100.0) | (ts > 300.0), 10.0, 0.0)
    x = np.concatenate([[0.0], np.cumsum(v[:-1] * 0.01)])
    ego = MotionBuffer(t, np.column_stack([0.985 * x, np.zeros_like(x), np.zeros_like(x)]))
    tg = t[::10]
    xy = np.column_stack([x[::10], np.zeros(tg.size)]) + rng.normal(0.0, 0.3, (tg.size, 2))
    scale = odometry_scale(ego, GnssTrack.build(tg, ls.FRAME.to_wgs84(xy)), xy, window_s=30.0)
    assert np.abs(scale[ts > 60.0] - 1 / 0.985).max() < 0.01


def test_course_over_ground_in_slow_traffic(cfg: VehicleConfig) -> None:
    spec = ls.DriveSpec(seed=8, gnss_heading=False, sensors=("lidar",), speed_mps=1.8)
    sd = ls.make_drive(ls.make_world(200.0, seed=5), cfg, spec)
    g = sd.drive.gnss
    ego = egomotion_buffer(sd.drive.egomotion)
    yaw, _ = gnss_headings(g, ls.FRAME.to_enu(g.lonlat_wgs84), ego)
    late = ego.path_length(g.t_ns) > 65.0
    assert np.isfinite(yaw[late]).mean() > 0.95


def test_course_over_ground_ignores_a_multipath_jump(cfg: VehicleConfig) -> None:
    # a 4 m sideways jump turns the 15 m chords across its edges by ~15°; the median of the
    # chords' angle to the odometry over the last 90 m does not follow them
    spec = ls.DriveSpec(seed=8, gnss_heading=False, sensors=("lidar",))
    sd = ls.make_drive(ls.make_world(600.0, seed=5), cfg, spec)
    g = sd.drive.gnss
    truth = sd.truth.pose_at(g.t_ns)
    ts = (g.t_ns - g.t_ns[0]) * 1e-9
    jump = (ts > 20.0) & (ts < 26.0)
    xy = truth[:, :2].copy()
    xy[jump] += 4.0 * np.column_stack([-np.sin(truth[jump, 2]), np.cos(truth[jump, 2])])
    g = GnssTrack.build(g.t_ns, ls.FRAME.to_wgs84(xy))
    yaw, cog = gnss_headings(g, xy, egomotion_buffer(sd.drive.egomotion))
    ok = np.isfinite(yaw) & cog
    assert ok[ts > 10.0].mean() > 0.9
    assert np.degrees(np.abs(wrap_angle(yaw[ok] - truth[ok, 2]))).max() < 3.0


def test_a_standing_car_does_not_turn_with_its_gyro_bias() -> None:
    # 10 s standing with a gyro bias of 0.15 °/s, then 10 s straight ahead at 10 m/s
    t = np.arange(0, 20_000_000_000, 10_000_000)
    ts = t * 1e-9
    bias = math.radians(0.15)
    yaw = 1.0 + bias * ts
    v = np.where(ts < 10.0, 0.0, 10.0)
    step = np.column_stack([v * np.cos(yaw), v * np.sin(yaw)]) * 0.01
    xy = np.concatenate([[[0.0, 0.0]], np.cumsum(step[:-1], axis=0)])
    ego = without_standstill_turns(MotionBuffer(t, np.column_stack([xy, yaw])), 0.1)
    # the standing ten seconds turned nothing (but for the last 0.1 s, which the 0.2 s window
    # of the speed counts as moving); the drive after them turns with the gyro again
    assert ego.poses[999, 2] == pytest.approx(1.0, abs=bias * 0.11)
    assert ego.poses[-1, 2] - ego.poses[1000, 2] == pytest.approx(bias * 10.0, rel=1e-3)
    # and in the car's own frame it still drives straight ahead: its first 10 m after the
    # stop go forward (had the displacements kept the raw heading, 1.5° to the left: 0.26 m)
    dx, dy, _ = ego.relative(int(t[1000]), int(t[1100]))
    assert dx == pytest.approx(9.99, abs=0.02) and abs(dy) < 0.03
    # a turning car keeps its turn (10 m radius at 10 m/s is within reach)
    turn = MotionBuffer(t, np.column_stack([np.zeros((t.size, 2)), 0.0 * ts]))
    assert without_standstill_turns(turn, 0.1).poses[-1, 2] == 0.0
    arc = np.column_stack([10 * np.sin(ts), 10 * (1 - np.cos(ts)), ts])
    kept = without_standstill_turns(MotionBuffer(t, arc), 0.1)
    assert np.allclose(kept.poses, arc)
    # and so does a car that turns almost on the spot at 0.3 m/s, as lbl's simulator does at
    # the end of a lap (0.28 rad in 3 mm)
    spot = np.column_stack([0.3 * ts, np.zeros_like(ts), 0.5 * ts])
    assert np.allclose(without_standstill_turns(MotionBuffer(t, spot), 0.1).poses, spot)
    # and one that turns at zero speed faster than any gyro bias (lbl's simulator does at the
    # end of a Karlsruhe route: 26° in half a second), while one at 0.5 °/s is held
    for rate_dps, kept_deg in ((50.0, 1000.0), (0.5, 0.0)):
        pivot = np.column_stack([np.zeros((t.size, 2)), math.radians(rate_dps) * ts])
        out = without_standstill_turns(MotionBuffer(t, pivot), 0.1).poses[:, 2]
        assert math.degrees(out[-1] - out[0]) == pytest.approx(kept_deg, abs=1.0)


def _biased_odometry(
    seed: int, bias_dps: float, *, duration_s: float = 900.0, heading: bool = False
) -> tuple[MotionBuffer, GnssTrack, np.ndarray, np.ndarray]:
    """A drive of winding roads at 10 m/s with 30 s stops every 4 minutes and a 10 s reverse
    at 3 m/s after each, starting 170° from the odometry's x axis, odometry whose gyro turns
    ``bias_dps`` too fast, and 10 Hz fixes of a single-point receiver (1.5 m Gauss–Markov, τ
    30 s, a 6 m multipath jump every 50 s for 5 s; ``heading``: with a receiver heading, the
    direction of its velocity, of 1° noise). Returns (odometry, fixes, their ENU positions, the
    true yaw at the odometry's stamps, in the odometry's frame)."""
    rng = np.random.default_rng(seed)
    t = np.arange(0, int(duration_s * 1e9), 20_000_000)
    ts = t * 1e-9
    phase = ts % 240.0
    v = np.where(phase > 210.0, 0.0, np.where((phase > 200.0) & (ts > 240.0), -3.0, 10.0))
    w = np.where(v > 0, 0.08 * np.sin(2 * np.pi * ts / 45.0) + 0.05 * np.sin(ts / 7.0), 0.0)
    yaw = np.concatenate([[0.0], np.cumsum(w[:-1] * 0.02)])
    xy = np.concatenate(
        [[[0.0, 0.0]], np.cumsum((v * [np.cos(yaw), np.sin(yaw)]).T[:-1] * 0.02, 0)]
    )
    moving = np.concatenate([[0.0], np.cumsum((v[:-1] != 0) * 0.02)])
    yaw_o = yaw + math.radians(bias_dps) * moving
    xy_o = np.concatenate(
        [[[0.0, 0.0]], np.cumsum((v * [np.cos(yaw_o), np.sin(yaw_o)]).T[:-1] * 0.02, 0)]
    )
    ego = MotionBuffer(t, np.column_stack([xy_o, yaw_o]))
    k = np.arange(0, t.size, 5)
    e = np.zeros((k.size, 2))
    phi = math.exp(-0.1 / 30.0)
    for i in range(1, k.size):
        e[i] = phi * e[i - 1] + rng.normal(0.0, 1.5 * math.sqrt(1 - phi * phi), 2)
    jump = (ts[k] % 50.0) > 45.0
    e[jump] += [6.0, -3.0]
    # the world: the odometry's frame turned by 170°
    turn = math.radians(170.0)
    c, s_ = math.cos(turn), math.sin(turn)
    gxy = (xy[k] + e) @ np.array([[c, s_], [-s_, c]])
    hdg = None
    if heading:
        course = yaw[k] + turn + np.where(v[k] < 0, np.pi, 0.0)
        hdg = np.degrees(np.pi / 2 - course + rng.normal(0.0, math.radians(1.0), k.size)) % 360
    g = GnssTrack.build(t[k], ls.FRAME.to_wgs84(gxy), heading_deg=hdg)
    return ego, g, gxy, yaw


@pytest.mark.parametrize("heading", [False, True])
def test_the_gyro_bias_is_taken_out_of_the_odometry(heading: bool) -> None:
    # a gyro 0.15 °/s too fast turns the odometry by 118° in the 13 minutes driven of a quarter
    # hour; the fixes' chords (or the receiver's heading) against the odometry give it back,
    # through the multipath jumps, and the stops (when a gyro turns nothing) do not count
    ego, g, gxy, yaw = _biased_odometry(3, 0.15, heading=heading)
    drift = np.degrees(ego.poses[:, 2] - yaw)
    assert drift[-1] - drift[0] > 110.0
    fixed, bias_dps = without_gyro_bias(ego, g, gxy, 0.1)
    assert bias_dps == pytest.approx(0.15, abs=0.005)
    left = np.degrees(fixed.poses[:, 2] - yaw)
    assert np.abs(left - left[0]).max() < 1.0
    minute = 60 * 50  # odometry stamps
    assert np.abs(left[minute:] - left[:-minute]).max() < 0.3  # 0.005 °/s
    # the displacements turned with the heading: the car still drives straight ahead
    dx, dy, _ = fixed.relative(int(ego.t_ns[1000]), int(ego.t_ns[1001]))
    assert math.hypot(dx, dy) == pytest.approx(0.2, rel=1e-9) and abs(dy) < 0.2 * 0.1


def test_no_gyro_bias_is_taken_from_too_short_or_too_noisy_a_drive() -> None:
    ego, g, gxy, _ = _biased_odometry(4, 0.15, duration_s=100.0)
    fixed, bias_dps = without_gyro_bias(ego, g, gxy, 0.1)
    assert fixed is ego and math.isnan(bias_dps)
    # one angle every 2 s with 30° of noise gives no estimate within ±0.03 °/s: none is made
    rng = np.random.default_rng(1)
    m = np.arange(0.0, 600.0, 2.0)
    at_s, _ = yaw_rate_bias(m, rng.normal(0.0, math.radians(30.0), m.size), np.ones(m.size, bool))
    assert at_s.size == 0
    m = np.arange(0.0, 600.0, 0.1)
    # a quarter of the angles wrong by anything, the rest exact: the slope is the rest's
    a = -math.radians(0.2) * m
    bad = rng.random(m.size) < 0.25
    a[bad] = rng.uniform(-np.pi, np.pi, bad.sum())
    at_s, bias = yaw_rate_bias(m, wrap_angle(a), np.ones(m.size, bool))
    assert at_s.size > 50
    assert np.degrees(bias) == pytest.approx(np.full(at_s.size, 0.2), abs=0.005)


def test_odometry_scale_ignores_gnss_outages() -> None:
    # the car speeds up from 4 to 13 m/s during a 9 s GNSS outage; the odometry is exact
    t = np.arange(0, 60_000_000_000, 10_000_000)
    ts = t * 1e-9
    v = np.interp(ts, [0.0, 25.0, 34.0, 60.0], [10.0, 4.0, 13.0, 13.0])
    x = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(ts))])
    ego = MotionBuffer(t, np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]))
    keep = ((ts < 25.0) | (ts > 34.0))[::10]
    tg = t[::10][keep]
    xy = np.column_stack([np.interp(tg, t, x), np.zeros(tg.size)])
    speed = np.interp(tg, t, v)
    gnss = GnssTrack.build(tg, ls.FRAME.to_wgs84(xy), speed_mps=speed)
    scale = odometry_scale(ego, gnss, xy, window_s=30.0)
    assert np.abs(scale - 1.0).max() < 0.01
    # counting the outage as one interval at the speed after it overstates the distance by ~40 m
    assert odometry_scale(ego, gnss, xy, window_s=30.0, max_gap_s=20.0).max() > 1.1


def test_gnss_without_heading_gets_the_course_over_ground(
    cfg: VehicleConfig, world: ls.World
) -> None:
    spec = ls.DriveSpec(seed=8, gnss_heading=False, sensors=("lidar",))
    sd = ls.make_drive(world, cfg, spec)
    g = sd.drive.gnss
    xy = ls.FRAME.to_enu(g.lonlat_wgs84)
    ego = egomotion_buffer(sd.drive.egomotion)
    yaw, cog = gnss_headings(g, xy, ego)
    truth = sd.truth.pose_at(g.t_ns)[:, 2]
    ok = np.isfinite(yaw)
    # a course once a chord and the median's least span have been driven (75 m)
    assert cog[ok].all() and ok[ego.path_length(g.t_ns) > 80.0].all() and ok.mean() > 0.3
    assert np.degrees(np.abs(wrap_angle(yaw[ok] - truth[ok]))).max() < 6.0
    # with a heading the heading is used as it is
    spec2 = replace(spec, gnss_heading=True)
    g2 = ls.make_drive(world, cfg, spec2).drive.gnss
    yaw2, cog2 = gnss_headings(
        g2, ls.FRAME.to_enu(g2.lonlat_wgs84), egomotion_buffer(sd.drive.egomotion)
    )
    assert not cog2.any()
    assert np.allclose(yaw2, bearing_to_yaw(g2.heading_deg), equal_nan=True)


def test_bad_inputs_raise_localisation_errors(cfg: VehicleConfig, world: ls.World) -> None:
    sd = ls.make_drive(world, cfg, ls.DriveSpec(seed=9, duration_s=2.0, sensors=("lidar",)))
    gt = world.ground_truth_map()
    no_gnss = sd.drive.with_(gnss=GnssTrack.build(np.zeros(0, np.int64), np.zeros((0, 2))))
    with pytest.raises(LocalisationError, match="no GNSS"):
        localise(no_gnss, gt, cfg, rng=np.random.default_rng(0))
    one = EgoMotion.build([1], [[0.0, 0.0, 0.0]])
    with pytest.raises(LocalisationError, match="ego-motion"):
        localise(sd.drive.with_(egomotion=one), gt, cfg, rng=np.random.default_rng(0))
    with pytest.raises(LocalisationError, match="rate"):
        localise(sd.drive, gt, cfg, rng=np.random.default_rng(0), rate_hz=0.0)


def _drift_samples(rate_dps: float, span_s: float, noise_deg: float, seed: int) -> YawDrift:
    """A YawDrift fed at 10 Hz with ψ_PLM − ψ_odo = rate·t + white noise."""
    rng = np.random.default_rng(seed)
    yd = YawDrift()
    for k in range(int(span_s * 10)):
        t_ns = 1_000_000_000 + k * 100_000_000
        d = math.radians(rate_dps * k * 0.1 + noise_deg * float(rng.standard_normal()))
        yd.add(t_ns, 0.3 + d, 0.3)
    return yd


def test_yaw_drift_over_a_minute_of_landmarks_is_the_gyro_bias() -> None:
    yd = _drift_samples(0.02, 90.0, 0.1, seed=1)
    assert math.degrees(yd.rate) == pytest.approx(0.02, abs=0.004)


def test_yaw_drift_is_not_believed_before_enough_samples() -> None:
    assert _drift_samples(0.05, 9.0, 0.0, seed=1).rate == 0.0


def test_yaw_drift_ignores_a_heading_the_plm_got_wrong() -> None:
    """Once the line is known, samples 10° off it are the PLM's error (a cloud settled on a
    wrong heading), not a drift of the gyro: they do not move the estimate."""
    yd = _drift_samples(0.02, 60.0, 0.1, seed=2)
    before = yd.rate
    for k in range(50):  # 5 s of a heading 10° off
        t_ns = 61_000_000_000 + k * 100_000_000
        yd.add(t_ns, 0.3 + math.radians(0.02 * (t_ns * 1e-9 - 1.0) + 10.0), 0.3)
    assert yd.rate == before
    # a line that stays wrong for longer than min_samples samples is dropped: it starts over
    for k in range(50, 160):
        yd.add(61_000_000_000 + k * 100_000_000, 0.3 + math.radians(10.0), 0.3)
    assert yd.rate == 0.0  # not yet believed again


def test_yaw_drift_is_held_within_the_largest_believable_rate() -> None:
    yd = _drift_samples(2.0, 60.0, 0.0, seed=1)  # 2°/s: no gyro bias
    assert math.degrees(yd.rate) == pytest.approx(yd.max_rate_dps)


def test_yaw_drift_from_ten_wobbly_seconds_is_held_near_zero() -> None:
    """Ten seconds of a heading that wobbles by 0.3° (correlated over seconds: a slow sine)
    look like a steep drift to a plain line fit; the prior holds the estimate below a third of
    that slope."""
    yd = YawDrift()
    ts = np.arange(100) * 0.1
    wobble = 0.3 * np.sin(2 * np.pi * ts / 40.0)  # deg: a quarter period in 10 s
    for t, w in zip(ts, wobble, strict=True):
        yd.add(int(1e9 + t * 1e9), math.radians(float(w)), 0.0)
    ls_slope = float(np.polyfit(ts, wobble, 1)[0])  # deg/s
    assert abs(math.degrees(yd.rate)) < abs(ls_slope) / 3
    assert np.sign(yd.rate) == np.sign(ls_slope)


def test_gnss_fix_at_moves_the_latest_fix_with_the_odometry_bit_for_bit() -> None:
    """The fix of a step: the latest one not older than the age limit, moved from its (latency
    corrected) stamp to τ as ``se2_compose`` of the odometry's relative motion; a fix without a
    heading keeps its position."""
    rng = np.random.default_rng(3)
    t = np.cumsum(rng.integers(90_000_000, 110_000_000, 50)).astype(np.int64)
    ego = MotionBuffer(
        t,
        np.column_stack(
            [
                np.cumsum(rng.normal(1, 0.1, (50, 2)), axis=0),
                wrap_angle(np.cumsum(rng.normal(0.3, 0.2, 50))),
            ]
        ),
    )
    g_t = t[::5] + 7
    yaw = rng.uniform(-np.pi, np.pi, g_t.size)
    yaw[3] = np.nan
    gnss = _Gnss(g_t, rng.normal(0, 50, (g_t.size, 2)), yaw, np.full(g_t.size, 1.5),
                 np.full(g_t.size, 0.1), latency_ns=30_000_000)  # fmt: skip
    for k in (0, 3, 6):
        clock = int(g_t[k]) + 40_000_000
        tau = clock - 20_000_000
        fix = gnss.fix_at(clock, tau, ego, 1_000_000_000)
        assert fix is not None and fix.stamp_ns == int(g_t[k])
        pose = np.array([*gnss.xy[k], yaw[k]])
        if k == 3:
            assert np.array_equal(fix.pose_enu, [*gnss.xy[k], np.nan], equal_nan=True)
        else:
            want = se2_compose(pose, ego.relative(int(g_t[k]) - 30_000_000, tau))
            assert np.array_equal(fix.pose_enu, want)
    assert gnss.fix_at(int(g_t[0]) - 1, int(g_t[0]) - 1, ego, 1_000_000_000) is None
    assert gnss.fix_at(int(g_t[-1]) + 2_000_000_000, int(g_t[-1]), ego, 1_000_000_000) is None


def test_yaw_drift_sums_are_the_weighted_sums_of_its_samples() -> None:
    """The five running sums: Σ dt·(1, x, y, x², xy), decayed by e^(−gap/window) per sample."""
    yd = _drift_samples(0.02, 20.0, 0.1, seed=4)
    rng = np.random.default_rng(4)
    want = np.zeros(5)
    for k in range(200):
        x = k * 0.1
        y = math.radians(0.02 * x + 0.1 * float(rng.standard_normal()))
        dt = 0.1
        if k:
            want *= math.exp(-0.1 / yd.window_s)
        want += dt * np.array([1.0, x, y, x * x, x * y])
    np.testing.assert_allclose(yd._sums, want, rtol=1e-12, atol=1e-15)


def test_the_warm_up_of_the_particle_filter_runs_the_sensor_model(
    cfg: VehicleConfig, world: ls.World
) -> None:
    from lbl.localisation import warm_particle_filter

    sd = ls.make_drive(world, cfg, ls.DriveSpec(seed=4, duration_s=2.0, sensors=("lidar",)))
    gt = world.ground_truth_map()
    assert {k: len(gt[k]) > 0 for k in Kind} == dict.fromkeys(Kind, True)
    assert warm_particle_filter(sd.drive, gt, cfg) > 0


def _nees(sd: ls.SyntheticDrive, res: LocalisationResult) -> np.ndarray:
    """The position NEES of every output against the truth."""
    truth = sd.truth.pose_at(res.t_ns)[:, :2]
    e = res.pose_enu[:, :2] - truth
    inv = np.linalg.inv(res.cov[:, :2, :2])
    return np.asarray(np.einsum("ni,nij,nj->n", e, inv, e), dtype=np.float64)


def test_the_covariance_is_honest_on_a_straight_road(cfg: VehicleConfig) -> None:
    """A straight road with its markings and poles mapped exactly (issue [integrity], 5.): after
    the first convergence the mean position NEES of three seeded drives lies within [1, 3]
    (ideal 2) and ≥ 90 % of the outputs fall inside χ²₂(95 %). The map is exact, so its
    absolute error (``systematic_sigma_m``) is zero: the covariance is the cloud's alone."""
    nees = []
    for seed in (21, 22, 23):
        world = ls.make_world(400.0, seed=seed, curvy=False)
        spec = ls.DriveSpec(seed=seed, duration_s=25.0, sensors=("lidar", "fisheye_right"))
        sd = ls.make_drive(world, cfg, spec)
        res = localise(
            sd.drive, world.ground_truth_map(), cfg, rng=np.random.default_rng(seed),
            options=PlmOptions(systematic_sigma_m=0.0),
        )  # fmt: skip
        t = (res.t_ns - ls.T0_NS) * 1e-9
        nees.append(_nees(sd, res)[t > 5.0])
    pooled = np.concatenate(nees)
    assert 1.0 <= float(np.mean(pooled)) <= 3.0
    assert float(np.mean(pooled <= 5.991)) >= 0.9


def test_the_protection_level_bounds_the_error_on_a_seeded_drive(cfg: VehicleConfig) -> None:
    """HPL (10⁻³) bounds the error of every supported output of a drive with multipath jumps;
    the outputs without landmark support claim no protection at all, nor do those before the
    start is confirmed (the fixes agreeing with the cloud for ``gnss_run_max_s``: a start
    inside a GNSS error run may sit on an alias, which nothing can tell before the run ends)."""
    world = ls.make_world(500.0, seed=2)
    spec = ls.DriveSpec(
        seed=23, gnss_jumps=((24.0, 2.0, 6.0, 0.0), (29.0, 1.5, 0.0, -5.0)), duration_s=36.0,
        sensors=("lidar", "fisheye_right"),
    )  # fmt: skip
    sd = ls.make_drive(world, cfg, spec)
    res = localise(sd.drive, world.ground_truth_map(), cfg, rng=np.random.default_rng(23))
    err = _errors(sd, res)
    t = (res.t_ns - ls.T0_NS) * 1e-9
    assert res.supported.mean() > 0.8
    assert np.all(np.isinf(res.hpl_m[t < 19.9]))  # not confirmed yet
    later = (t > 21.0) & res.supported
    assert np.isfinite(res.hpl_m[later]).mean() > 0.9  # then protected, through the jumps
    assert np.all(err[res.supported] <= res.hpl_m[res.supported])
    assert np.all(np.isinf(res.hpl_m[~res.supported]))
