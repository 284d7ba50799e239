"""Detection statistics of the simulator against its parameters (spec §4).

One module-scoped drive over a short procedural road, with occlusion, wear, bias, mounting
error and jitter switched off so that every expected value can be recomputed here from the
parameters and the truth, independently of the simulator's own bookkeeping: which landmark is
in which FOV (``lbl.geometry.points_in_convex_polygon`` on the true poses), the detection
probability from P_D × range curve, the clutter counts from Poisson(λ), the noise from the
error model's covariance (χ² with two degrees of freedom).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from scipy import stats

from formats.vehicle_config import default_vehicle_config
from lbl.config import SensorConfig, VehicleConfig
from lbl.error_models import sensor_covariance
from lbl.frames import se2_apply, se2_apply_inverse
from lbl.geometry import points_in_convex_polygon
from lbl.landmarks import Kind, LandmarkMap
from lbl.simulation import SimParams, SimResult, World, WorldParams, generate_world, simulate
from lbl.simulation.drive import seen_map
from lbl.simulation.occlusion import ParkedCars, segments_hit_cars
from lbl.simulation.params import OcclusionParams, SensorSimParams
from lbl.simulation.sensors import range_factor

CLUTTER = {"PO": 0.3, "DL": 0.5, "PL": 0.2}


def clean_params(**sensor_changes: object) -> SimParams:
    sp = SensorSimParams(
        worn_share=0.0,
        bias_sigma_m=0.0,
        mount_yaw_sigma_deg=0.0,
        stamp_jitter_s=0.0,
        clutter_per_cycle=dict(CLUTTER),
        ghosts_per_min={"PO": 0.0, "DL": 0.0, "PL": 0.0},
    )
    sp = replace(sp, **sensor_changes)  # type: ignore[arg-type]
    occ = OcclusionParams(rows_per_km_urban=0.0, rows_per_km_rural=0.0)
    return SimParams(sensors=sp, occlusion=occ)


@pytest.fixture(scope="module")
def config() -> VehicleConfig:
    return default_vehicle_config()


@pytest.fixture(scope="module")
def world() -> World:
    return generate_world(WorldParams(length_km=1.5), np.random.default_rng(11))


@pytest.fixture(scope="module")
def clean(world: World, config: VehicleConfig) -> SimResult:
    return simulate(world.map, world.route, config, clean_params(), np.random.default_rng(5))


def _meas(res: SimResult, sensor: SensorConfig, kind: Kind) -> tuple[np.ndarray, np.ndarray]:
    """Rows of one sensor and kind, and their measurement times (stamp − latency)."""
    t = res.drive.detections.tables[kind]
    rows = np.flatnonzero(t.sensor == sensor.name)
    return rows, t.timestamp_ns[rows] - sensor.latency_ns


def _expected_hits(
    res: SimResult, lmap: LandmarkMap, sensor: SensorConfig, kind: Kind
) -> tuple[float, float]:
    """Σp and Σp(1−p) of the detections of true landmarks, recomputed from the truth."""
    cycles = res.sensors[sensor.name].meas_t_ns
    poses = res.trajectory.at(cycles)
    table = lmap[kind]
    origin = np.array([sensor.mounting.x, sensor.mounting.y])
    r_max = float(np.max(np.hypot(*(sensor.fov_vrf - origin).T)))
    p_d = sensor.kinds[kind].sprt.p_d
    curve = SensorSimParams().range_curve
    total, var = 0.0, 0.0
    pts = table.ends if kind is Kind.DL else table.xy[:, None, :]
    for k in range(0, poses.shape[0], 500):
        pose = poses[k : k + 500]
        local = se2_apply_inverse(pose[:, None, None, :], pts[None, :, :, :])  # (B, N, e, 2)
        flat = local.reshape(-1, 2)
        inside = points_in_convex_polygon(flat, sensor.fov_vrf).reshape(local.shape[:3]).all(axis=2)
        anchor = local.mean(axis=2)[inside]
        p = p_d * range_factor(np.hypot(*(anchor - origin).T), r_max, curve)
        total += float(p.sum())
        var += float((p * (1 - p)).sum())
    return total, var


@pytest.mark.parametrize(
    ("sensor_name", "kind"),
    [("lidar", Kind.PO), ("lidar", Kind.DL), ("fisheye_left", Kind.DL), ("front_camera", Kind.DL)],
)
def test_detection_rate_matches_p_d_and_range_curve(
    clean: SimResult, world: World, config: VehicleConfig, sensor_name: str, kind: Kind
) -> None:
    sensor = config.sensor(sensor_name)
    rows, _t = _meas(clean, sensor, kind)
    hits = int(np.sum(clean.truth[kind][rows] >= 0))
    mean, var = _expected_hits(clean, world.map, sensor, kind)
    assert mean > 200, "the drive must give the test enough opportunities"
    z = (hits - mean) / np.sqrt(var)
    assert abs(z) < 4.0, (
        f"{sensor_name}/{kind.value}: {hits} hits, expected {mean:.1f} (z = {z:.2f})"
    )


@pytest.mark.parametrize(
    ("sensor_name", "kind"),
    [("lidar", Kind.PO), ("lidar", Kind.DL), ("front_camera", Kind.PL), ("fisheye_rear", Kind.DL)],
)
def test_clutter_is_poisson_with_the_configured_rate(
    clean: SimResult, config: VehicleConfig, sensor_name: str, kind: Kind
) -> None:
    assert config.sensor(sensor_name).observes(kind)
    lam = CLUTTER[kind.value]
    cycles = clean.sensors[sensor_name].cycle_t_ns
    t = clean.drive.detections.tables[kind]
    false = (t.sensor == sensor_name) & (clean.truth[kind] < 0)
    idx = np.searchsorted(cycles, t.timestamp_ns[false])
    assert np.all(cycles[idx] == t.timestamp_ns[false])
    counts = np.bincount(idx, minlength=cycles.shape[0])
    n = cycles.shape[0]
    z = (counts.sum() - lam * n) / np.sqrt(lam * n)
    assert abs(z) < 4.0, f"{counts.sum()} false detections in {n} cycles, λ = {lam}"
    observed = np.array([np.sum(counts == k) for k in range(3)] + [np.sum(counts >= 3)])
    pmf = stats.poisson.pmf(np.arange(3), lam)
    expected = n * np.concatenate([pmf, [1.0 - pmf.sum()]])
    keep = expected >= 5
    obs = np.concatenate([observed[keep], [observed[~keep].sum()]])
    exp = np.concatenate([expected[keep], [expected[~keep].sum()]])
    obs, exp = obs[exp > 0], exp[exp > 0]
    p = stats.chisquare(obs, exp * obs.sum() / exp.sum()).pvalue
    assert p > 1e-3, f"counts {observed} vs Poisson expectation {expected.round(1)} (p = {p:.2g})"


def _nees(res: SimResult, lmap: LandmarkMap, sensor: SensorConfig, kind: Kind) -> np.ndarray:
    rows, t_meas = _meas(res, sensor, kind)
    true_rows = rows[res.truth[kind][rows] >= 0]
    t_meas = t_meas[res.truth[kind][rows] >= 0]
    table = res.drive.detections.tables[kind]
    gt = lmap[kind]
    pose = res.trajectory.at(t_meas)
    mount = sensor.mounting.pose_vrf
    out = []
    for k, row in enumerate(true_rows.tolist()):
        got = table.vertices(row)
        truth = gt.vertices(int(res.truth[kind][row]))
        srf = se2_apply_inverse(mount, se2_apply_inverse(pose[k], truth))
        if kind is Kind.DL and np.sum((got - srf) ** 2) > np.sum((got - srf[::-1]) ** 2):
            srf = srf[::-1]
        cov = sensor_covariance(sensor, srf)
        r = got - srf
        out.append(np.einsum("ni,nij,nj->n", r, np.linalg.inv(cov), r))
    return np.concatenate(out)


@pytest.mark.parametrize(
    ("sensor_name", "kind"), [("lidar", Kind.PO), ("lidar", Kind.DL), ("front_camera", Kind.DL)]
)
def test_noise_follows_the_error_model_covariance(
    clean: SimResult, world: World, config: VehicleConfig, sensor_name: str, kind: Kind
) -> None:
    nees = _nees(clean, world.map, config.sensor(sensor_name), kind)
    n = nees.shape[0]
    assert n > 200
    # NEES of a 2-D Gaussian with the model covariance is χ²(2): mean 2, variance 4
    assert abs(nees.mean() - 2.0) < 4.0 * np.sqrt(4.0 / n)
    assert stats.kstest(nees, stats.chi2(2).cdf).pvalue > 1e-3


def test_every_cycle_is_recorded_and_stamps_carry_the_latency(
    clean: SimResult, config: VehicleConfig
) -> None:
    det = clean.drive.detections
    for s in config.sensors:
        run = clean.sensors[s.name]
        mine = det.cycle_t_ns[det.cycle_sensor == s.name]
        assert np.array_equal(mine, run.cycle_t_ns)
        assert np.all(run.cycle_t_ns - run.meas_t_ns == s.latency_ns)
        period = np.diff(run.meas_t_ns)
        assert np.all(np.abs(period - 1e9 / s.rate_hz) <= 1)
        # every detection belongs to one of the sensor's cycles
        for t in det.tables.values():
            stamps = t.timestamp_ns[t.sensor == s.name]
            assert np.isin(stamps, mine).all()


@pytest.mark.parametrize("truth", [True, False])
def test_solid_lines_and_clutter_lie_in_the_fov(
    clean: SimResult, config: VehicleConfig, truth: bool
) -> None:
    sensor = config.sensor("front_camera")
    rows, t_meas = _meas(clean, sensor, Kind.PL)
    sel = (clean.truth[Kind.PL][rows] >= 0) == truth
    rows, t_meas = rows[sel], t_meas[sel]
    t = clean.drive.detections.tables[Kind.PL]
    pose = clean.trajectory.at(t_meas)
    lengths = []
    for k, row in enumerate(rows[:3000].tolist()):
        xy_vrf = sensor.mounting.srf_to_vrf(t.vertices(row))
        back = se2_apply(pose[k], xy_vrf)
        assert back.shape[0] >= 2
        # the FOV grown by 1.5 m for the noise (σ_x ≈ 0.5 m at 30 m)
        grown = sensor.fov_vrf + np.sign(sensor.fov_vrf - sensor.fov_vrf.mean(axis=0)) * 1.5
        assert points_in_convex_polygon(xy_vrf, grown).all()
        lengths.append(float(np.sum(np.hypot(*np.diff(xy_vrf, axis=0).T))))
    assert len(lengths) > 100
    # pieces shorter than pl_min_length_m are not reported (noise at 30 m can still shrink one)
    shortest = SensorSimParams().pl_min_length_m if truth else 2.0
    assert np.quantile(lengths, 0.02) > shortest - 0.3


def test_write_cov_gives_the_model_covariance(world: World, config: VehicleConfig) -> None:
    w = world
    params = clean_params(write_cov=True, sensors=("lidar",))
    params = replace(params, route=replace(params.route, start_standstill_s=0.0))
    res = simulate(w.map, w.route, config, params, np.random.default_rng(1))
    t = res.drive.detections.tables[Kind.DL]
    assert len(t) > 0 and set(np.unique(t.sensor)) == {"lidar"}
    expected = sensor_covariance(config.sensor("lidar"), t.xy)
    assert np.allclose(t.cov, expected)


def test_ghosts_are_fixed_in_the_world_and_seen_repeatedly(
    world: World, config: VehicleConfig
) -> None:
    w = world
    params = clean_params(
        clutter_per_cycle={"PO": 0.0, "DL": 0.0, "PL": 0.0},
        ghosts_per_min={"PO": 30.0, "DL": 0.0, "PL": 0.0},
        sensors=("lidar",),
    )
    res = simulate(w.map, w.route, config, params, np.random.default_rng(2))
    t = res.drive.detections.tables[Kind.PO]
    ghost = res.ghost[Kind.PO]
    ids, counts = np.unique(ghost[ghost >= 0], return_counts=True)
    assert ids.size > 10 and counts.max() > 5, "ghosts must persist over several cycles"
    sensor = config.sensor("lidar")
    spread = []
    for g in ids[counts >= 5]:
        rows = np.flatnonzero(ghost == g)
        pose = res.trajectory.at(t.timestamp_ns[rows] - sensor.latency_ns)
        enu = se2_apply(pose, sensor.mounting.srf_to_vrf(t.xy[t.offsets[rows]]))
        spread.append(float(np.max(np.hypot(*(enu - enu.mean(axis=0)).T))))
    # world-fixed: the ENU positions scatter by the lidar noise only (σ ≲ 1.3 m at 25 m)
    assert np.median(spread) < 3.0


def test_weather_lowers_the_front_camera_detection_rate(
    world: World, config: VehicleConfig
) -> None:
    w = world
    rates = {}
    for weather in ("dry", "rain"):
        params = replace(clean_params(sensors=("front_camera", "lidar")), weather=weather)
        res = simulate(w.map, w.route, config, params, np.random.default_rng(3))
        for name in ("front_camera", "lidar"):
            t = res.drive.detections.tables[Kind.DL]
            hits = np.sum((t.sensor == name) & (res.truth[Kind.DL] >= 0))
            rates[(weather, name)] = hits
    preset = SimParams().weather_presets.rain
    front = rates[("rain", "front_camera")] / rates[("dry", "front_camera")]
    other = rates[("rain", "lidar")] / rates[("dry", "lidar")]
    assert abs(front - preset.front.p_d_factor) < 0.05
    assert abs(other - preset.other.p_d_factor) < 0.05


def test_segments_hit_cars() -> None:
    cars = ParkedCars(np.array([[10.0, 0.0]]), np.array([0.0]), 2.3, 0.9)
    a = np.zeros((4, 2))
    b = np.array([[20.0, 0.0], [20.0, 5.0], [5.0, 0.0], [10.0, 0.5]])
    hit = segments_hit_cars(a, b, np.zeros(4, dtype=np.int64), cars)
    # through the car; beside it; stops short of it; ends under it
    assert hit.tolist() == [True, False, False, True]


def test_parked_cars_hide_landmarks(world: World, config: VehicleConfig) -> None:
    w = world
    seen = {}
    for rows in (0.0, 60.0):
        params = clean_params(sensors=("lidar",))
        params = replace(
            params, occlusion=OcclusionParams(rows_per_km_urban=rows, rows_per_km_rural=rows)
        )
        res = simulate(w.map, w.route, config, params, np.random.default_rng(4))
        seen[rows] = res.sensors["lidar"].opportunities[Kind.PO]
        if rows:
            assert len(res.cars) > 20
    assert seen[60.0] < 0.9 * seen[0.0]


def test_seen_map_keeps_what_the_sensors_saw(clean: SimResult, world: World) -> None:
    seen = seen_map(clean, world.map, min_cycles=1)
    for kind in Kind:
        detected = np.unique(clean.truth[kind][clean.truth[kind] >= 0])
        kept = set(seen[kind].ids.tolist())
        assert set(world.map[kind].ids[detected].tolist()) <= kept
        # the far side of the city's dual carriageway and the side roads are out of view
        assert 0 < len(seen[kind]) < len(world.map[kind])
    lidar_only = seen_map(clean, world.map, ["lidar"], min_cycles=1)
    assert len(lidar_only[Kind.PL]) == 0 and len(lidar_only[Kind.PO]) == len(seen[Kind.PO])
