"""The particle filter (spec §7): resampling, the SoG sensor model, weights, estimates."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from lbl.config import CovarianceMode, PlmConfig
from lbl.distances import dl_distance_sq, pl_observation_distance_sq, po_distance_sq
from lbl.frames import rotate_cov, se2_apply, se2_apply_inverse, se2_compose, wrap_angle
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.mapindex import MapIndex
from lbl.plm import (
    HPL_K,
    GnssFix,
    Observations,
    ParticleFilter,
    PlmOptions,
    PlmStep,
    _section_lines,
    effective_sample_size,
    floored_covariance,
    low_variance_resample,
    motion_update,
    particle_count,
    protection_level,
    sample_poses,
    sog_log_likelihood,
    union_probability,
    union_probability_sum,
    weighted_covariance,
    weighted_mean_pose,
)

# --------------------------------------------------------------------------------------------
# helpers


def _cov(rng: np.random.Generator, n: int, scale: float = 0.2) -> np.ndarray:
    a = rng.normal(0.0, scale, (n, 2, 2))
    return np.asarray(a @ a.transpose(0, 2, 1) + 0.01 * np.eye(2))


def _random_map(rng: np.random.Generator, m: int = 8, extent: float = 10.0) -> LandmarkMap:
    po = [
        Landmark(
            Kind.PO, "pole", rng.uniform(-extent, extent, (1, 2)), _cov(rng, 1), level=Level.MAP
        )
        for _ in range(m)
    ]
    dl = [
        Landmark(
            Kind.DL, "dashed", rng.uniform(-extent, extent, (2, 2)), _cov(rng, 2), level=Level.MAP
        )
        for _ in range(m)
    ]
    pl = []
    for _ in range(3):
        x = np.sort(rng.uniform(-1.5 * extent, 1.5 * extent, 6))
        y = rng.uniform(-extent / 2, extent / 2) + np.cumsum(rng.normal(0.0, 0.3, 6))
        pl.append(
            Landmark(Kind.PL, "solid", np.column_stack([x, y]), _cov(rng, 6), level=Level.MAP)
        )
    tables = {
        Kind.PO: LandmarkTable.from_landmarks(Kind.PO, po),
        Kind.DL: LandmarkTable.from_landmarks(Kind.DL, dl),
        Kind.PL: LandmarkTable.from_landmarks(Kind.PL, pl),
    }
    return LandmarkMap(tables, MapMetadata(8.4, 49.0))


def _observed(lmap: LandmarkMap, pose: np.ndarray, rng: np.random.Generator) -> Observations:
    """Map landmarks seen from ``pose`` (VRF, small noise), DL ends partly swapped."""
    po = lmap[Kind.PO]
    dl = lmap[Kind.DL]
    pl = lmap[Kind.PL]
    obs_po = [
        Landmark(Kind.PO, "pole", se2_apply_inverse(pose, po.vertices(i)), _cov(rng, 1), belief=9)
        for i in range(4)
    ]
    obs_dl = []
    for i in range(4):
        ends = dl.vertices(i)[::-1] if i % 2 else dl.vertices(i)
        xy = se2_apply_inverse(pose, ends) + rng.normal(0.0, 0.1, (2, 2))
        obs_dl.append(Landmark(Kind.DL, "dashed", xy, _cov(rng, 2), belief=9))
    obs_pl = []
    for i in range(len(pl)):
        xy = se2_apply_inverse(pose, pl.vertices(i)[1:4]) + rng.normal(0.0, 0.05, (3, 2))
        obs_pl.append(Landmark(Kind.PL, "solid", xy, _cov(rng, 3), belief=9))
    tracks = {
        Kind.PO: LandmarkTable.from_landmarks(Kind.PO, obs_po),
        Kind.DL: LandmarkTable.from_landmarks(Kind.DL, obs_dl),
        Kind.PL: LandmarkTable.from_landmarks(Kind.PL, obs_pl),
    }
    return Observations.from_tracks(tracks, min_llr=0.0)


# --------------------------------------------------------------------------------------------
# resampling


@settings(max_examples=200, deadline=None)
@given(
    w=hnp.arrays(np.float64, st.integers(1, 60), elements=st.floats(0.0, 10.0)),
    n=st.integers(0, 300),
    seed=st.integers(0, 2**32 - 1),
)
def test_low_variance_resampling_keeps_the_count_and_is_unbiased(
    w: np.ndarray, n: int, seed: int
) -> None:
    if not w.sum() > 0:
        w = w + 1.0
    idx = low_variance_resample(w, n, np.random.default_rng(seed))
    assert idx.shape == (n,)
    assert np.all((idx >= 0) & (idx < w.size))
    assert np.all(np.diff(idx) >= 0)
    copies = np.bincount(idx, minlength=w.size)
    expected = n * w / w.sum()
    assert np.all(np.abs(copies - expected) < 1.0 + 1e-9)
    assert np.all(copies[w == 0] == 0)


def test_low_variance_resampling_is_unbiased_on_average() -> None:
    w = np.array([0.05, 0.3, 0.15, 0.5])
    rng = np.random.default_rng(0)
    counts = np.mean(
        [np.bincount(low_variance_resample(w, 7, rng), minlength=4) for _ in range(4000)], axis=0
    )
    assert np.allclose(counts, 7 * w, atol=0.05)


def test_low_variance_resampling_rejects_bad_weights() -> None:
    from lbl.errors import LocalisationError

    with pytest.raises(LocalisationError):
        low_variance_resample(np.zeros(3), 3, np.random.default_rng(0))
    with pytest.raises(LocalisationError):
        low_variance_resample(np.array([1.0, np.nan]), 3, np.random.default_rng(0))
    for bad in ([1.0, -0.5, 1.0], [1.0, np.inf], [np.inf, np.inf]):
        with pytest.raises(LocalisationError):
            low_variance_resample(np.array(bad), 3, np.random.default_rng(0))


@settings(max_examples=100, deadline=None)
@given(
    w=hnp.arrays(np.float64, st.integers(1, 60), elements=st.floats(0.0, 10.0)),
    n=st.integers(0, 300),
    seed=st.integers(0, 2**32 - 1),
)
def test_low_variance_resampling_is_its_reference_formula(w: np.ndarray, n: int, seed: int) -> None:
    """The same draw, cumulative weights and pointers as the plain formulation."""
    w = w + 1e-3
    c = np.cumsum(w / float(w.sum()))
    c[-1] = 1.0
    u = (np.random.default_rng(seed).random() + np.arange(n)) / n
    want = np.minimum(np.searchsorted(c, u, side="right"), w.size - 1)
    got = low_variance_resample(w, n, np.random.default_rng(seed))
    assert got.dtype == np.int64 and np.array_equal(got, want)


# --------------------------------------------------------------------------------------------
# the closed form of eq. 4.52


@settings(max_examples=300, deadline=None)
@given(
    p=hnp.arrays(
        np.float64, st.tuples(st.integers(1, 5), st.integers(1, 12)), elements=st.floats(0.0, 1.0)
    )
)
def test_closed_form_equals_the_sum_formula(p: np.ndarray) -> None:
    closed = union_probability(p)
    summed = union_probability_sum(p)
    assert np.allclose(closed, summed, atol=1e-12)
    assert np.all((closed >= -1e-15) & (closed <= 1.0 + 1e-15))


def test_closed_form_is_stable_for_many_tiny_terms() -> None:
    p = np.full(10_000, 1e-9)
    exact = 1e-5 - 0.5e-10 + 1e-15 / 6  # 1 − exp(−1e-5) to third order, (1 − 1e-9)^1e4 ≈ exp(−1e-5)
    assert union_probability(p) == pytest.approx(exact, rel=1e-9)
    assert union_probability([1.0, 0.3]) == 1.0
    assert union_probability([0.0, 0.0]) == 0.0


# --------------------------------------------------------------------------------------------
# weights, estimates, particle count


def test_circular_mean_across_plus_minus_180() -> None:
    poses = np.array([[0.0, 0.0, math.radians(179.0)], [2.0, 0.0, math.radians(-179.0)]])
    mean = weighted_mean_pose(poses, np.array([0.5, 0.5]))
    assert abs(wrap_angle(mean[2] - math.pi)) < 1e-9
    assert mean[:2] == pytest.approx([1.0, 0.0])
    cov = weighted_covariance(poses, np.array([0.5, 0.5]), mean)
    assert cov[2, 2] == pytest.approx(math.radians(1.0) ** 2)
    assert cov[0, 0] == pytest.approx(1.0)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(1, 400))
def test_weighted_estimates_are_their_reference_formulas_bit_for_bit(seed: int, f: int) -> None:
    """Mean, covariance and ESS, computed column by column, are the plain formulations."""
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.normal(0, 50, (f, 2)), rng.uniform(-4.0, 4.0, f)])
    w = rng.random(f) + 1e-6
    wn = w / w.sum()
    xy = wn @ poses[:, :2]
    yaw = math.atan2(float(wn @ np.sin(poses[:, 2])), float(wn @ np.cos(poses[:, 2])))
    mean = weighted_mean_pose(poses, w)
    assert np.array_equal(mean, [xy[0], xy[1], yaw])
    # in C and F order and as a view (the matrix product sums in an order that depends on it)
    for p in (poses, np.asfortranarray(poses), np.column_stack([poses, poses])[:, :3]):
        r = p - mean
        r[:, 2] = wrap_angle(r[:, 2])
        assert np.array_equal(weighted_covariance(p, w, mean), (r * wn[:, None]).T @ r)
    assert effective_sample_size(w) == float(1.0 / np.sum(wn * wn))


def _floored_reference(cov: np.ndarray, cfg: PlmConfig) -> np.ndarray:
    """:func:`floored_covariance` without the shortcut: always through the eigenvalues."""
    out = np.array(cov, dtype=np.float64)
    lam, vec = np.linalg.eigh(out[:2, :2])
    out[:2, :2] += (vec * np.maximum(cfg.s0_m**2 - lam, 0.0)) @ vec.T
    out[2, 2] = max(out[2, 2], math.radians(cfg.psi0_deg) ** 2)
    return out


@settings(max_examples=300, deadline=None)
@given(
    st.floats(-6.0, 2.0),
    st.floats(-6.0, 2.0),
    st.floats(-1.0, 1.0),
    st.floats(0.0, math.pi),
    st.sampled_from([0.0, 0.02, 0.3]),
)
def test_floored_covariance_skips_the_eigenvalues_only_where_they_add_nothing(
    log_a: float, log_b: float, rho: float, angle: float, s0_m: float
) -> None:
    """Wide clouds, thin ones and those right at the floor (eigenvalue s0²), at any angle."""
    cfg = dataclasses.replace(PlmConfig(), s0_m=s0_m)
    c, s = math.cos(angle), math.sin(angle)
    rot = np.array([[c, -s], [s, c]])
    xy = rot @ np.diag([10.0**log_a, 10.0**log_b]) @ rot.T
    for lam in (s0_m**2, s0_m**2 * (1.0 + 1e-12)):  # an eigenvalue at the floor
        edge = rot @ np.diag([lam, 10.0**log_b]) @ rot.T
        for block in (xy, edge, np.diag(np.diag(xy)), xy * rho):
            cov = np.eye(3) * 1e-3
            cov[:2, :2] = block
            cov[1, 0] += 1e-18 * rho  # not quite symmetric, as a weighted sum can be
            assert np.array_equal(floored_covariance(cov, cfg), _floored_reference(cov, cfg))


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(0, 300), st.booleans())
def test_motion_update_is_composing_the_noisy_steps_bit_for_bit(
    seed: int, f: int, moving: bool
) -> None:
    """The same draws and the same :func:`se2_compose` of the (F, 3) steps, column by column."""
    cfg = PlmConfig()
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.normal(0, 50, (f, 2)), rng.uniform(-math.pi, math.pi, f)])
    d = rng.normal(0.0, [1.0, 0.1, 0.05])
    step = np.broadcast_to(d, (f, 3)).copy()
    draws = np.random.default_rng(seed + 1)
    if moving and f:
        z = draws.standard_normal((f, 2))
        step[:, 0] += max(cfg.s0_m, cfg.k_s * math.hypot(d[0], d[1])) * z[:, 0]
        step[:, 2] += max(math.radians(cfg.psi0_deg), cfg.k_psi * abs(d[2])) * z[:, 1]
    got = motion_update(poses, d, cfg, np.random.default_rng(seed + 1), moving=moving)
    assert np.array_equal(got, se2_compose(poses, step))


def test_particle_count_follows_eq_4_63() -> None:
    cfg = PlmConfig()
    assert particle_count(np.eye(2) * 0.1**2, cfg) == cfg.f_min
    assert particle_count(np.eye(2) * 3.0**2, cfg) == cfg.f_max
    assert particle_count(np.diag([1.1**2, 0.01]), cfg) == 600
    assert particle_count(np.diag([0.01, 2.0**2]), cfg) == cfg.f_max


def test_effective_sample_size() -> None:
    assert effective_sample_size(np.ones(10)) == pytest.approx(10.0)
    assert effective_sample_size(np.array([1.0, 0.0, 0.0])) == pytest.approx(1.0)


def _filter(lmap: LandmarkMap, seed: int = 0, **plm: object) -> ParticleFilter:
    """A filter that resamples at every moving step, as spec §7 (these tests move the car by
    nothing between steps; ``resample_min_m`` has its own test)."""
    cfg = dataclasses.replace(PlmConfig(), **plm)  # type: ignore[arg-type]
    opt = PlmOptions(resample_min_m=0.0)
    return ParticleFilter(MapIndex(lmap), cfg, np.random.default_rng(seed), opt)


def test_weights_normalise_and_the_estimate_moves_to_the_truth() -> None:
    rng = np.random.default_rng(3)
    lmap = _random_map(rng)
    truth = np.array([0.4, -0.3, 0.02])
    obs = _observed(lmap, truth, rng)
    pf = _filter(lmap)
    fix = GnssFix(np.array([0.0, 0.0, 0.0]), 1.0, math.radians(2.0))
    pf.initialise(fix)
    resampled = []
    for _ in range(8):
        step = pf.update(0, obs, fix, speed_mps=5.0)
        resampled.append(step.resampled)
        assert np.exp(pf.log_weight).sum() == pytest.approx(1.0)
        assert np.all(np.isfinite(pf.log_weight))
        pf.predict(np.zeros(3))
    assert resampled[0]  # the first landmarks concentrate the weights: ESS < F/2
    assert step.observations == obs.n
    assert np.hypot(*(step.pose_enu[:2] - truth[:2])) < 0.15


def test_no_resampling_at_standstill() -> None:
    rng = np.random.default_rng(4)
    lmap = _random_map(rng)
    obs = _observed(lmap, np.zeros(3), rng)
    pf = _filter(lmap)
    fix = GnssFix(np.zeros(3), 1.0, math.radians(2.0))
    pf.initialise(fix)
    before = pf.poses.copy()
    step = pf.update(0, obs, fix, speed_mps=0.05)
    assert not step.resampled
    assert np.array_equal(pf.poses, before)
    assert not np.allclose(pf.weights, pf.weights[0])  # weighted, but the cloud is kept
    pf.predict(np.zeros(3), moving=False)
    assert np.array_equal(pf.poses, before)  # no diffusion while standing
    moving = pf.update(0, obs, fix, speed_mps=5.0)
    assert moving.resampled


def test_resampling_waits_until_the_car_has_moved_resample_min_m() -> None:
    """Creeping at 0.2 m/s, the same landmarks seen step after step are weighed (a running
    mean) but the cloud is resampled only every ``resample_min_m`` of travel (the ESS rule
    off: any ESS below F allows it)."""
    rng = np.random.default_rng(4)
    lmap = _random_map(rng)
    obs = _observed(lmap, np.zeros(3), rng)
    opts = PlmOptions(resample_min_m=0.99, resample_ess=1.0)
    pf = ParticleFilter(MapIndex(lmap), PlmConfig(), np.random.default_rng(0), opts)
    fix = GnssFix(np.zeros(3), 1.0, math.radians(2.0))
    pf.initialise(fix)
    resampled = []
    for _ in range(12):
        pf.predict(np.array([0.02, 0.0, 0.0]))  # 2 cm per 10 Hz step
        resampled.append(pf.update(0, obs, fix, speed_mps=0.2).resampled)
    assert not any(resampled)
    for _ in range(40):
        pf.predict(np.array([0.02, 0.0, 0.0]))
        resampled.append(pf.update(0, obs, fix, speed_mps=0.2).resampled)
    assert sum(resampled) == 1 and resampled.index(True) == 49  # after 50 · 2 cm
    # a step without landmarks (the GNSS alone) has nothing to multiply in again: it resamples
    pf.predict(np.array([0.02, 0.0, 0.0]))
    assert pf.update(0, Observations.empty(), fix, speed_mps=0.2).resampled
    every = _filter(lmap)  # resample_min_m 0: every moving step
    every.initialise(fix)
    every.predict(np.array([0.02, 0.0, 0.0]))
    assert every.update(0, obs, fix, speed_mps=0.2).resampled


def test_a_collapsed_cloud_reports_the_covariance_floor() -> None:
    rng = np.random.default_rng(6)
    lmap = _random_map(rng)
    pf = _filter(lmap)
    cfg = pf.config
    pf.initialise(GnssFix(np.zeros(3), 1.0, 0.03))
    pf.poses[:] = [0.2, 0.1, 0.05]  # every particle in one place
    step = pf.update(0, Observations.empty(), None, speed_mps=0.0)
    floor = np.diag([cfg.s0_m**2, cfg.s0_m**2, math.radians(cfg.psi0_deg) ** 2])
    # the reported covariance adds the systematic σ (map registration, calibration)
    floor[:2, :2] += pf.options.systematic_sigma_m**2 * np.eye(2)
    assert np.allclose(step.cov, floor)
    # a cloud thin in one direction only is raised in that direction only
    thin = np.array([[0.04, 0.0, 0.001], [0.0, 1e-12, 0.0], [0.001, 0.0, 1e-4]])
    out = floored_covariance(thin, cfg)
    assert np.allclose(out[:2, :2], [[0.04, 0.0], [0.0, cfg.s0_m**2]])
    assert out[2, 2] == pytest.approx(max(1e-4, math.radians(cfg.psi0_deg) ** 2))
    assert np.all(np.linalg.eigvalsh(out) > 0.0)
    wide = np.diag([0.3, 0.2, 0.01])
    assert np.array_equal(floored_covariance(wide, cfg), wide)


def test_no_resampling_without_observations_or_gnss() -> None:
    rng = np.random.default_rng(5)
    lmap = _random_map(rng)
    pf = _filter(lmap)
    pf.initialise(GnssFix(np.zeros(3), 1.0, 0.03))
    w = pf.weights.copy()
    step = pf.update(0, Observations.empty(), None, speed_mps=10.0)
    assert not step.resampled and not step.gnss_used
    assert np.array_equal(pf.weights, w)


def test_empty_map_section_leaves_only_gnss() -> None:
    rng = np.random.default_rng(6)
    lmap = _random_map(rng)
    obs = _observed(lmap, np.zeros(3), rng)
    pf = _filter(lmap)
    far = GnssFix(np.array([5000.0, 0.0, 0.0]), 1.0, 0.03)
    pf.initialise(far)
    step = pf.update(0, obs, far, speed_mps=10.0)
    assert step.section == 0 and step.observations == 0
    assert step.gnss_used and not step.supported and math.isinf(step.hpl_m)


def test_recovery_particles_are_drawn_around_gnss_once_the_cloud_is_lost() -> None:
    """The car is 30 m from the cloud: its observations do not support the cloud and the
    fixes disagree with it. A cloud the landmarks it observes do not support gets κ recovery
    particles around the fix at its resamplings (spec §7 step 10); judged by the same
    landmarks, they take the cloud over within a second."""
    rng = np.random.default_rng(7)
    lmap = _random_map(rng, extent=40.0)
    truth = np.array([30.0, 0.0, 0.0])
    obs = _observed(lmap, truth, rng)
    pf = _filter(lmap, f_min=400, f_max=400)
    pf.initialise(GnssFix(np.zeros(3), 0.5, 0.03, stamp_ns=0))
    near = []
    for k in range(1, 30):
        fix = GnssFix(truth, 0.5, 0.03, stamp_ns=k * 100_000_000)
        pf.update(k * 100_000_000, obs, fix, speed_mps=10.0)
        near.append(int((np.hypot(pf.poses[:, 0] - 30.0, pf.poses[:, 1]) < 3.0).sum()))
    assert near[0] == 0  # the first step: not yet resampled
    assert 0 < near[2] <= round(pf.config.kappa * 400)  # κ·F of them at the first resampling
    assert min(near[9:]) >= 200  # the landmarks chose them


def _converged(seed: int) -> tuple[ParticleFilter, Observations, PlmStep]:
    """A filter whose cloud 3 s of landmarks and agreeing fixes (10 Hz) have converged at the
    origin of a random map; the observations seen there, and the last step."""
    rng = np.random.default_rng(seed)
    lmap = _random_map(rng)
    truth = np.zeros(3)
    obs = _observed(lmap, truth, rng)
    pf = _filter(lmap)
    pf.initialise(GnssFix(truth, 1.5, 0.03, stamp_ns=0))
    for k in range(1, 31):
        step = pf.update(k * 100_000_000, obs, GnssFix(truth, 1.5, 0.03, k * 100_000_000), 5.0)
    return pf, obs, step


def test_a_multipath_run_does_not_move_a_converged_cloud() -> None:
    """[integrity] Ten fixes 8 m off (10 Hz) move a cloud the landmarks hold by < 0.2 m."""
    pf, obs, step = _converged(11)
    before = step.pose_enu.copy()
    assert step.supported
    moved, rejected = [], []
    for k in range(31, 41):
        jump = GnssFix(np.array([8.0, 0.0, 0.0]), 1.5, 0.03, stamp_ns=k * 100_000_000)
        step = pf.update(k * 100_000_000, obs, jump, 5.0)
        moved.append(float(np.hypot(*(step.pose_enu[:2] - before[:2]))))
        rejected.append(step.gnss_rejected)
    assert max(moved) < 0.2
    assert all(rejected)


def test_an_urban_canyon_does_not_move_a_supported_cloud_however_long() -> None:
    """[integrity] A 5 m GNSS bias for 40 s — twice as long as a run is believed — moves a
    cloud the landmarks hold, and held since the GNSS last agreed with it, by < 0.2 m: the trust
    a believed run earns is withdrawn (the car cannot jump), and the covariance stays the
    cloud's."""
    pf, obs, step = _converged(14)
    before = step.pose_enu.copy()
    moved = []
    for k in range(31, 431):
        biased = GnssFix(np.array([3.0, 4.0, 0.0]), 1.5, 0.03, stamp_ns=k * 100_000_000)
        step = pf.update(k * 100_000_000, obs, biased, 5.0)
        moved.append(float(np.hypot(*(step.pose_enu[:2] - before[:2]))))
    assert step.supported and max(moved) < 0.2
    assert np.sqrt(np.trace(step.cov[:2, :2])) < 0.5


def test_a_multipath_run_without_landmarks_is_rejected_as_a_run() -> None:
    """Without landmarks a 3 m jump passes the consistency gate (the cloud is wide), but it
    leaves the level of the innovations: the run is rejected and dead reckoning holds."""
    rng = np.random.default_rng(12)
    lmap = _random_map(rng)
    truth = np.zeros(3)
    pf = _filter(lmap)
    pf.initialise(GnssFix(truth, 1.5, 0.03, stamp_ns=0))
    for k in range(1, 21):
        pf.update(
            k * 100_000_000, Observations.empty(), GnssFix(truth, 1.5, 0.03, k * 100_000_000), 5.0
        )
    before, _ = pf.estimate()
    for k in range(21, 41):
        jump = GnssFix(np.array([3.0, 0.0, 0.0]), 1.5, 0.03, stamp_ns=k * 100_000_000)
        step = pf.update(k * 100_000_000, Observations.empty(), jump, 5.0)
        assert step.gnss_rejected and not step.gnss_used
    assert np.hypot(*(step.pose_enu[:2] - before[:2])) < 0.05


def test_gnss_model_none_never_weighs_with_the_gnss() -> None:
    """Two runs that differ only in where the fixes are give identical clouds and weights."""
    rng = np.random.default_rng(13)
    lmap = _random_map(rng)
    obs = _observed(lmap, np.zeros(3), rng)

    def run(model: str, fix_x: float) -> tuple[np.ndarray, np.ndarray]:
        pf = ParticleFilter(
            MapIndex(lmap), PlmConfig(), np.random.default_rng(3),
            PlmOptions(gnss_model=model, resample_min_m=0.0),
        )  # fmt: skip
        pf.initialise(GnssFix(np.zeros(3), 1.0, 0.03, stamp_ns=0))
        for k in range(1, 15):
            fix = GnssFix(np.array([fix_x, 0.0, 0.0]), 1.0, 0.03, stamp_ns=k * 100_000_000)
            step = pf.update(k * 100_000_000, obs, fix, 5.0)
            assert not step.gnss_used or model == "robust"
            pf.predict(np.zeros(3))  # the observations are seen from the origin
        return pf.poses, pf.log_weight

    a, b = run("none", 0.0), run("none", 0.4)
    assert np.array_equal(a[0], b[0]) and np.array_equal(a[1], b[1])
    c, d = run("robust", 0.0), run("robust", 0.4)
    # the robust model does weigh them (0.4 m off is on the level; 2.5 m would be a jump)
    assert not (np.array_equal(c[0], d[0]) and np.array_equal(c[1], d[1]))


def test_the_protection_level_covers_the_covariance_and_a_split_cloud() -> None:
    cov = np.diag([0.04, 0.01])
    one = protection_level(cov, np.zeros((1, 3)), np.ones(1), np.zeros(3), 0.0)
    assert one == pytest.approx(HPL_K * 0.2)
    # two modes 6 m apart, the second with 1 % of the weight: the covariance says ~0.6 m,
    # the particles say the truth may be 6 m away
    poses = np.zeros((100, 3))
    poses[99, 0] = 6.0
    w = np.full(100, 0.99 / 99)
    w[99] = 0.01
    mean = np.array([0.06, 0.0, 0.0])
    assert protection_level(np.eye(2) * 0.36, poses, w, mean, 0.05) > 5.9
    # a cloud no landmark supports claims no protection
    pf = _filter(_random_map(np.random.default_rng(2)))
    pf.initialise(GnssFix(np.zeros(3), 1.0, 0.03))
    assert math.isinf(pf.update(0, Observations.empty(), None, 5.0).hpl_m)


def test_identical_output_for_equal_seeds() -> None:
    rng = np.random.default_rng(8)
    lmap = _random_map(rng)
    obs = _observed(lmap, np.array([0.3, 0.1, 0.0]), rng)

    def run(seed: int) -> np.ndarray:
        pf = _filter(lmap, seed=seed)
        fix = GnssFix(np.zeros(3), 1.0, 0.03)
        pf.initialise(fix)
        out = []
        for _ in range(5):
            pf.predict(np.array([1.0, 0.0, 0.01]))
            out.append(pf.update(0, obs, fix, 10.0).pose_enu)
        return np.array(out)

    assert np.array_equal(run(1), run(1))
    assert not np.array_equal(run(1), run(2))


# --------------------------------------------------------------------------------------------
# sampling and motion


@pytest.mark.parametrize("sampler", ["halton", "gaussian"])
def test_sampling_around_a_pose(sampler: str) -> None:
    from scipy.stats import qmc

    def draw(seed: int) -> np.ndarray:
        rng = np.random.default_rng(seed)
        halton = qmc.Halton(d=3, scramble=True, rng=rng) if sampler == "halton" else None
        return sample_poses([10.0, 20.0, 3.1], 1.5, 0.05, 4000, rng=rng, halton=halton)

    p = draw(1)
    assert np.array_equal(p, draw(1))
    assert p[:, :2].mean(axis=0) == pytest.approx([10.0, 20.0], abs=0.1)
    assert p[:, :2].std(axis=0) == pytest.approx([1.5, 1.5], rel=0.05)
    assert np.all(np.abs(p[:, 2]) <= math.pi)
    assert np.std(wrap_angle(p[:, 2] - 3.1)) == pytest.approx(0.05, rel=0.05)


def test_motion_noise_only_along_the_car_and_on_heading() -> None:
    cfg = PlmConfig()
    rng = np.random.default_rng(0)
    poses = np.tile([5.0, 5.0, math.pi / 2], (20000, 1))
    moved = motion_update(poses, [2.0, 0.0, 0.0], cfg, rng)
    # heading north: longitudinal noise along y; lateral (x) untouched by the first step
    assert np.allclose(moved[:, 0], 5.0, atol=1e-9)
    assert np.std(moved[:, 1]) == pytest.approx(max(cfg.s0_m, cfg.k_s * 2.0), rel=0.05)
    assert np.mean(moved[:, 1]) == pytest.approx(7.0, abs=0.01)
    assert np.std(moved[:, 2]) == pytest.approx(math.radians(cfg.psi0_deg), rel=0.05)
    turned = motion_update(poses, [2.0, 0.0, 0.2], cfg, rng)
    assert np.std(turned[:, 2]) == pytest.approx(cfg.k_psi * 0.2, rel=0.05)
    still = motion_update(poses, [0.0, 0.0, 0.0], cfg, rng, moving=False)
    assert np.array_equal(still, poses)


# --------------------------------------------------------------------------------------------
# the sensor model


def _r2_of_one_pair(
    kernel: str,
    poses: np.ndarray,
    obs: tuple[np.ndarray, ...],
    sec: tuple[np.ndarray, ...],
    innovation: bool,
) -> np.ndarray:
    """r² per particle of one observation against one map landmark, through the compiled
    sensor model: with ν → 0 and nothing left out, ln ω = −r²/2."""
    from lbl import kernels

    f = poses.shape[0]
    ll = np.zeros(f)
    group = (
        np.arange(f, dtype=np.int64),
        np.array([0, f], dtype=np.int64),
        np.array([[100.0, 1.0]]),
    )
    rest = (np.zeros(3), 1e9, innovation, -math.inf, math.inf, ll)
    getattr(kernels, kernel)(*obs, *sec, poses, *group, *rest)
    return -2.0 * ll


def _assert_r2(got: float, want: float) -> None:
    """r² through ln ω: exact up to where e^{−r²/2} underflows (r² ≈ 1490), ∞ beyond."""
    if want < 1400.0:
        assert got == pytest.approx(want, rel=1e-7, abs=1e-9)
    else:
        assert got > 1400.0


@pytest.mark.parametrize("mode", [CovarianceMode.TRACK, CovarianceMode.INNOVATION])
def test_point_and_line_distances_equal_the_reference_functions(mode: CovarianceMode) -> None:
    rng = np.random.default_rng(11)
    lmap = _random_map(rng)
    sec = MapIndex(lmap).section([0.0, 0.0], 100.0)
    poses = np.column_stack([rng.normal(0, 0.5, 6), rng.normal(0, 0.5, 6), rng.normal(0, 0.05, 6)])
    obs = _observed(lmap, poses[0], rng)
    inn = mode is CovarianceMode.INNOVATION
    for i in range(obs.po_xy.shape[0]):
        for j in range(sec.po_xy.shape[0]):
            one = (obs.po_xy[i : i + 1, None], obs.po_cov[i : i + 1, None], np.ones(1))
            r2 = _r2_of_one_pair(
                "sog_points",
                poses,
                one,
                (sec.po_xy[j : j + 1, None], sec.po_cov[j : j + 1, None]),
                inn,
            )
            for f in range(poses.shape[0]):
                m = se2_apply_inverse(poses[f], sec.po_xy[j])[None]
                ref = po_distance_sq(
                    obs.po_xy[i][None], m, obs.po_cov[i][None], sec.po_cov[j][None], mode
                )
                _assert_r2(r2[f], ref[0])
    for i in range(obs.dl_ends.shape[0]):
        for j in range(sec.dl_ends.shape[0]):
            one = (obs.dl_ends[i : i + 1], obs.dl_cov[i : i + 1], np.ones(1))
            r2 = _r2_of_one_pair(
                "sog_points", poses, one, (sec.dl_ends[j : j + 1], sec.dl_cov[j : j + 1]), inn
            )
            for f in range(poses.shape[0]):
                m = se2_apply_inverse(poses[f], sec.dl_ends[j])[None]
                ref, _ = dl_distance_sq(
                    obs.dl_ends[i][None], m, obs.dl_cov[i][None], sec.dl_cov[j][None], mode
                )
                _assert_r2(r2[f], ref[0])


def test_polyline_distance_equals_pl_observation_distance_sq() -> None:
    rng = np.random.default_rng(12)
    lmap = _random_map(rng)
    poses = np.column_stack([rng.normal(0, 0.5, 5), rng.normal(0, 0.5, 5), rng.normal(0, 0.05, 5)])
    obs = _observed(lmap, poses[0], rng)
    pl = lmap[Kind.PL]
    checked = 0
    for j in range(len(pl)):
        # a map of line j alone
        one_map = LandmarkMap({Kind.PL: pl.take(np.arange(len(pl)) == j)}, lmap.metadata)
        index = MapIndex(one_map)
        sec = index.section([0.0, 0.0], 100.0)
        for o in range(len(obs.pl_weight)):
            lo, hi = obs.pl_offsets[o], obs.pl_offsets[o + 1]
            one = (obs.pl_xy[lo:hi], obs.pl_cov[lo:hi], np.array([0, hi - lo]), np.ones(1))
            r2 = _r2_of_one_pair("sog_lines", poses, one, _section_lines(sec, index), False)
            for f in range(poses.shape[0]):
                xy = se2_apply(poses[f], obs.pl_xy[lo:hi])
                cov = rotate_cov(obs.pl_cov[lo:hi], poses[f, 2])
                _assert_r2(r2[f], float(pl_observation_distance_sq(xy, cov, pl.vertices(j))))
                checked += 1
    assert checked > 0


def _naive_log_likelihood(
    poses: np.ndarray, obs: Observations, lmap: LandmarkMap, nu: float
) -> np.ndarray:
    """ln ω_f = Σ_i ln max(ν, 1 − Π_j (1 − exp(−r²/2))) over *every* map landmark."""
    out = np.zeros(poses.shape[0])
    for f, pose in enumerate(poses):
        terms = []
        po = lmap[Kind.PO]
        for i in range(obs.po_xy.shape[0]):
            m = se2_apply_inverse(pose, po.xy)
            r2 = po_distance_sq(
                np.broadcast_to(obs.po_xy[i], m.shape),
                m,
                np.broadcast_to(obs.po_cov[i], (m.shape[0], 2, 2)),
                po.cov,
                CovarianceMode.TRACK,
            )
            terms.append(np.exp(-0.5 * r2))
        dl = lmap[Kind.DL]
        for i in range(obs.dl_ends.shape[0]):
            m = se2_apply_inverse(pose, dl.ends)
            n = m.shape[0]
            r2, _ = dl_distance_sq(
                np.broadcast_to(obs.dl_ends[i], (n, 2, 2)),
                m,
                np.broadcast_to(obs.dl_cov[i], (n, 2, 2, 2)),
                dl.ends_cov,
                CovarianceMode.TRACK,
            )
            terms.append(np.exp(-0.5 * r2))
        pl = lmap[Kind.PL]
        for o in range(len(obs.pl_weight)):
            lo, hi = obs.pl_offsets[o], obs.pl_offsets[o + 1]
            xy = se2_apply(pose, obs.pl_xy[lo:hi])
            cov = rotate_cov(obs.pl_cov[lo:hi], pose[2])
            r2 = np.array(
                [pl_observation_distance_sq(xy, cov, pl.vertices(j)) for j in range(len(pl))]
            )
            terms.append(np.exp(-0.5 * r2))
        out[f] = sum(math.log(max(nu, float(union_probability(p)))) for p in terms)
    return out


def test_sensor_model_equals_the_naive_sum_over_all_map_landmarks() -> None:
    rng = np.random.default_rng(13)
    lmap = _random_map(rng, m=30, extent=40.0)
    index = MapIndex(lmap)
    poses = np.column_stack(
        [rng.normal(0, 0.6, 40), rng.normal(0, 0.6, 40), rng.normal(0, 0.02, 40)]
    )
    obs = _observed(lmap, np.array([0.2, -0.1, 0.01]), rng)
    nu = 1e-3
    opt = PlmOptions(cutoff_ratio=1e-6, covariance=CovarianceMode.TRACK)
    fast = sog_log_likelihood(
        poses, obs, index.section([0.0, 0.0], 200.0), nu=nu, options=opt, index=index
    )
    naive = _naive_log_likelihood(poses, obs, lmap, nu)
    # PO and DL agree to rounding; a PL vertex's d² is cut at r_cut² (here ≈ 41) in the fast
    # model only, which moves ln ω by < 1e-4 per observation here
    assert np.allclose(fast.log_likelihood, naive, rtol=0.0, atol=1e-4 * obs.n)
    # only a few map landmarks per observation were evaluated, not all of them
    assert fast.pairs < 0.25 * obs.n * len(lmap)


def test_belief_weighting_scales_each_term() -> None:
    rng = np.random.default_rng(14)
    lmap = _random_map(rng)
    truth = np.zeros(3)
    obs = _observed(lmap, truth, rng)
    poses = np.column_stack([rng.normal(0, 0.5, 20), rng.normal(0, 0.5, 20), np.zeros(20)])
    sec = MapIndex(lmap).section([0, 0], 100)
    plain = sog_log_likelihood(poses, obs, sec, nu=1e-3, options=PlmOptions())
    half = dataclasses.replace(
        obs,
        po_weight=obs.po_weight * 0.5,
        dl_weight=obs.dl_weight * 0.5,
        pl_weight=obs.pl_weight * 0.5,
    )
    weighted = sog_log_likelihood(poses, half, sec, nu=1e-3, options=PlmOptions())
    assert np.allclose(weighted.log_likelihood, 0.5 * plain.log_likelihood)


def test_observations_keep_tracks_above_the_belief_threshold() -> None:
    tracks = {
        Kind.PO: LandmarkTable.from_landmarks(
            Kind.PO,
            [
                Landmark(
                    Kind.PO, "pole", np.array([[1.0, 2.0]]), np.eye(2)[None] * 0.01, belief=5.0
                ),
                Landmark(
                    Kind.PO, "pole", np.array([[3.0, 2.0]]), np.eye(2)[None] * 0.01, belief=1.0
                ),
                Landmark(
                    Kind.PO, "pole", np.array([[4.0, 2.0]]), np.full((1, 2, 2), np.nan), belief=9.0
                ),
            ],
        )
    }
    obs = Observations.from_tracks(tracks, min_llr=4.6, belief_weighting=True)
    assert obs.n == 1
    assert obs.po_xy.tolist() == [[1.0, 2.0]]
    assert obs.po_weight[0] == pytest.approx(1.0 / (1.0 + math.exp(-5.0)))


def test_observations_drop_polylines_with_any_bad_vertex() -> None:
    """A polyline with one vertex whose covariance is not positive definite or not finite is
    left out whole; the others keep all their vertices."""
    good = np.tile(np.eye(2) * 0.01, (3, 1, 1))
    bad_det = good.copy()
    bad_det[1] = [[0.01, 0.0], [0.0, -0.01]]
    xy = np.array([[0.0, 0.0], [2.0, 0.0], [4.0, 0.1]])
    bad_nan = good.copy()
    bad_nan[2, 0, 1] = np.nan
    lines = [
        Landmark(Kind.PL, "solid", xy, good, belief=9.0),
        Landmark(Kind.PL, "solid", xy + 1.0, bad_det, belief=9.0),
        Landmark(Kind.PL, "solid", xy - 1.0, bad_nan, belief=9.0),
        Landmark(Kind.PL, "solid", xy + 2.0, good, belief=9.0),
    ]
    obs = Observations.from_tracks(
        {Kind.PL: LandmarkTable.from_landmarks(Kind.PL, lines)}, min_llr=4.6
    )
    assert obs.pl_offsets.tolist() == [0, 3, 6]
    assert np.array_equal(obs.pl_xy, np.vstack([xy, xy + 2.0]))


def test_weak_gnss_evidence_accumulates_between_resamplings() -> None:
    """Without landmarks, fixes that each count with a tenth of their information (σ_eff =
    σ√10) move a cloud as far as one full fix would after ten of them: the GNSS part of the
    weights accumulates instead of being smoothed away (spec §7 step 6 smooths the landmark
    part only), while no step resamples (ESS rule) in between."""
    lmap = _random_map(np.random.default_rng(2))
    pf = ParticleFilter(
        MapIndex(lmap), PlmConfig(f_min=2000, f_max=2000), np.random.default_rng(4),
        PlmOptions(resample_ess=0.01),
    )  # fmt: skip
    pf.initialise(GnssFix(np.zeros(3), 1.0, 0.03))
    pf.gnss.tau_s = 0.45  # refills a tenth of a fix per 0.1 s step: σ_eff = √10 σ
    pf.gnss.level = None  # no level: the run test lets the (steady) fixes through
    for k in range(1, 11):
        fix = GnssFix(np.array([1.0, 0.0, 0.0]), 1.0, 0.03, stamp_ns=k * 100_000_000)
        step = pf.update(k * 100_000_000, Observations.empty(), fix, 10.0)
        assert step.gnss_used and not step.resampled
    # a prior N(0, 1) and ten tenths of a fix at x = 1 (σ 1): the posterior mean is 0.5
    assert step.pose_enu[0] == pytest.approx(0.5, abs=0.1)


def test_the_resampling_keeps_the_spread_the_weights_claim() -> None:
    """Regularised resampling: a cloud whose weights sit on a handful of particles is resampled
    into copies jittered by N(0, h²Σ) — distinct particles with about the weighted covariance
    (× (1 + h²)), not a few repeated poses; without the kernel the copies repeat."""
    lmap = _random_map(np.random.default_rng(2))
    for regularise in (True, False):
        pf = ParticleFilter(
            MapIndex(lmap), PlmConfig(f_min=400, f_max=400), np.random.default_rng(5),
            PlmOptions(regularise=regularise),
        )  # fmt: skip
        pf.initialise(GnssFix(np.zeros(3), 1.0, math.radians(2.0)))
        w = np.zeros(400)
        w[:8] = 1.0 / 8  # eight particles carry all the weight
        wn = w / w.sum()
        mean = weighted_mean_pose(pf.poses, wn)
        target = weighted_covariance(pf.poses, wn, mean)
        pf._resample(w, 400, None, 0.0, 0.0)
        distinct = np.unique(pf.poses, axis=0).shape[0]
        if regularise:
            assert distinct == 400
            got = np.cov(pf.poses.T)
            h2 = (4.0 / (5.0 * 400)) ** (2.0 / 7.0)
            assert np.allclose(np.diag(got), (1 + h2) * np.diag(target), rtol=0.35)
        else:
            assert distinct <= 8


def _dashed_road(period_m: float = 9.0) -> LandmarkMap:
    """Two dashed lines (3 m dashes) along x at y = 0 and 3.5 m: every place repeats one period
    along the road."""
    dl = [
        Landmark(
            Kind.DL,
            "dashed",
            np.array([[x, y], [x + 3.0, y]]),
            np.eye(2)[None].repeat(2, 0) * 0.05**2,
            level=Level.MAP,
        )
        for x in np.arange(-90.0, 90.0, period_m)
        for y in (0.0, 3.5)
    ]
    tables = {k: LandmarkTable.empty(k, level=Level.MAP) for k in Kind}
    tables[Kind.DL] = LandmarkTable.from_landmarks(Kind.DL, dl)
    return LandmarkMap(tables, MapMetadata(0.0, 0.0))


def _dashes_seen(lmap: LandmarkMap, pose: np.ndarray, rng: np.random.Generator) -> Observations:
    dl = lmap[Kind.DL]
    near = [i for i in range(len(dl)) if np.all(np.abs(dl.vertices(i)[:, 0] - pose[0]) < 20.0)]
    obs = [
        Landmark(
            Kind.DL,
            "dashed",
            se2_apply_inverse(pose, dl.vertices(i)) + rng.normal(0, 0.03, (2, 2)),
            np.eye(2)[None].repeat(2, 0) * 0.05**2,
            belief=9,
        )
        for i in near
    ]
    tracks = {k: LandmarkTable.empty(k) for k in Kind}
    tracks[Kind.DL] = LandmarkTable.from_landmarks(Kind.DL, obs)
    return Observations.from_tracks(tracks, min_llr=0.0)


def test_a_start_on_the_wrong_dash_is_left_when_the_fixes_return() -> None:
    """A start inside a 27 m GNSS error on a dashed road locks the cloud onto the dash three
    periods back (nothing can tell). When the fixes return — 1.8 m off the truth, halfway between
    two points of the probe's coarse grid — the probe finds the alias at them and the cloud moves
    there within a few seconds; the start is not confirmed meanwhile (no protection claimed)."""
    rng = np.random.default_rng(4)
    lmap = _dashed_road()
    truth = np.array([0.0, 0.0, 0.0])
    obs = _dashes_seen(lmap, truth, rng)
    pf = _filter(lmap)
    wrong = GnssFix(np.array([-27.4, 0.0, 0.0]), 1.5, math.radians(1.0))
    pf.initialise(wrong)
    t = 0
    for _ in range(30):
        step = pf.update(t, obs, wrong, speed_mps=5.0)
        pf.predict(np.zeros(3))
        t += 100_000_000
    assert abs(step.pose_enu[0] + 27.0) < 0.3 and math.isinf(step.hpl_m)
    right = GnssFix(np.array([1.8, 0.0, 0.0]), 1.5, math.radians(1.0))
    moved_at = None
    for k in range(60):
        step = pf.update(t, obs, right, speed_mps=5.0)
        pf.predict(np.zeros(3))
        t += 100_000_000
        assert math.isinf(step.hpl_m) or abs(step.pose_enu[0]) <= step.hpl_m
        if moved_at is None and abs(step.pose_enu[0]) < 0.3:
            moved_at = k
    assert moved_at is not None and moved_at <= 30, moved_at
    assert abs(step.pose_enu[0]) < 0.3


def test_a_multipath_run_after_a_short_gap_does_not_take_the_cloud_to_an_alias() -> None:
    """[integrity] A cloud converged on a dashed road, with the fixes agreeing, drives 3 s
    without observations (its spread grows by centimetres), then sees the dashes again while a
    multipath run puts the fixes 9 m ahead — one dash period, where the dashes fit as well. The
    car cannot jump: the continuity the cloud had before the gap still holds (the fix lies far
    beyond where the cloud could have moved unseen), and the cloud stays (foreign check seed
    22: a 7 m run after 5 s with one pole in view took it onto the alias)."""
    rng = np.random.default_rng(5)
    lmap = _dashed_road()
    truth = np.zeros(3)
    obs = _dashes_seen(lmap, truth, rng)
    pf = _filter(lmap)
    good = GnssFix(truth, 1.5, math.radians(1.0))
    pf.initialise(good)
    t = 0
    for _ in range(250):  # 25 s: converged and the start confirmed (the longest GNSS run)
        step = pf.update(t, obs, dataclasses.replace(good, stamp_ns=t), speed_mps=5.0)
        t += 100_000_000
    assert step.supported and abs(step.pose_enu[0]) < 0.3 and math.isfinite(step.hpl_m)
    for _ in range(30):  # 3 s, nothing in view
        step = pf.update(
            t, Observations.empty(), dataclasses.replace(good, stamp_ns=t), speed_mps=5.0
        )
        pf.predict(np.zeros(3))
        t += 100_000_000
    assert not step.supported
    ahead = GnssFix(np.array([9.0, 0.0, 0.0]), 1.5, math.radians(1.0))
    for _ in range(100):  # 10 s of the run, the dashes in view again
        step = pf.update(t, obs, dataclasses.replace(ahead, stamp_ns=t), speed_mps=5.0)
        t += 100_000_000
        assert abs(step.pose_enu[0]) < 0.3


def _three_lanes() -> LandmarkMap:
    """Four solid lane lines along x (lanes 3.7 m wide, centres y = 0, 3.7, 7.4) and two poles,
    at (10, −3) and (10, 10.7): lines alone cannot tell the lanes apart."""
    pl = [
        Landmark(
            Kind.PL,
            "solid",
            np.column_stack([np.linspace(-100.0, 100.0, 21), np.full(21, y)]),
            np.eye(2)[None].repeat(21, 0) * 0.05**2,
            level=Level.MAP,
        )
        for y in (-1.85, 1.85, 5.55, 9.25)
    ]
    po = [
        Landmark(Kind.PO, "pole", np.array([xy]), np.eye(2)[None] * 0.05**2, level=Level.MAP)
        for xy in ((10.0, -3.0), (10.0, 10.7))
    ]
    tables = {k: LandmarkTable.empty(k, level=Level.MAP) for k in Kind}
    tables[Kind.PL] = LandmarkTable.from_landmarks(Kind.PL, pl)
    tables[Kind.PO] = LandmarkTable.from_landmarks(Kind.PO, po)
    return LandmarkMap(tables, MapMetadata(0.0, 0.0))


def _lane_seen(pose_y: float, poles: list[tuple[float, float]]) -> Observations:
    """The two lines of the lane at ``pose_y`` and the map ``poles``, seen from (0, pose_y)."""
    pose = np.array([0.0, pose_y, 0.0])
    lines = [
        Landmark(
            Kind.PL,
            "solid",
            se2_apply_inverse(pose, np.array([[-5.0, y], [0.0, y], [15.0, y]])),
            np.eye(2)[None].repeat(3, 0) * 0.05**2,
            belief=9,
        )
        for y in (pose_y - 1.85, pose_y + 1.85)
    ]
    seen = [
        Landmark(
            Kind.PO,
            "pole",
            se2_apply_inverse(pose, np.array([xy])),
            np.eye(2)[None] * 0.05**2,
            belief=9,
        )
        for xy in poles
    ]
    tracks = {k: LandmarkTable.empty(k) for k in Kind}
    tracks[Kind.PL] = LandmarkTable.from_landmarks(Kind.PL, lines)
    tracks[Kind.PO] = LandmarkTable.from_landmarks(Kind.PO, seen)
    return Observations.from_tracks(tracks, min_llr=0.0)


def test_a_cloud_one_lane_over_is_not_protected_where_the_landmarks_at_the_fix_explain_better() -> (
    None
):
    """[integrity] A confirmed cloud one lane over (after a landmark gap, as on the real
    Karlsruhe map: two observations fitted the neighbouring lane better for a moment), the
    fixes 0.5 m off the truth and 3.2 m off the cloud — 2.1σ, inside the consistency gate, so
    they are no reason to probe — and the lines, which fit either lane, seen with two poles
    only the true lane explains: a place near the fix explains the observations better than
    the cloud. The search for it is random, so it need not succeed at the first fix, but once
    it has, the protection level covers the truth and the covariance the error for as long as
    it keeps succeeding; the cloud itself is left where it is (the check protects, it does not
    act: a canyon's biased fix must not move a cloud)."""
    lmap = _three_lanes()
    pf = _filter(lmap, seed=3)
    wrong = GnssFix(np.array([0.0, 3.7, 0.0]), 1.5, math.radians(1.0))
    pf.initialise(wrong)
    t, obs_wrong = 0, _lane_seen(3.7, [(10.0, 10.7)])
    for _ in range(220):  # on the lane at 3.7 m, the fixes there: confirmed
        step = pf.update(t, obs_wrong, dataclasses.replace(wrong, stamp_ns=t), speed_mps=5.0)
        pf.predict(np.zeros(3))
        t += 100_000_000
    assert abs(step.pose_enu[1] - 3.7) < 0.2 and step.supported and step.hpl_m < 1.0
    obs = _lane_seen(0.0, [(10.0, -3.0), (10.0, 10.7)])
    right = GnssFix(np.array([0.0, 0.5, 0.0]), 1.5, math.radians(1.0))
    covered, nees = [], []
    for _ in range(50):
        step = pf.update(t, obs, dataclasses.replace(right, stamp_ns=t), speed_mps=5.0)
        pf.predict(np.zeros(3))
        t += 100_000_000
        err = step.pose_enu[:2]
        covered.append(bool(np.hypot(*err) <= step.hpl_m))
        nees.append(float(err @ np.linalg.solve(step.cov[:2, :2], err)))
    first = covered.index(True)
    assert first <= 3 and all(covered[first:]), covered
    assert max(nees[first:]) < 20.0, nees  # was ~5000: a covariance of centimetres
    assert abs(step.pose_enu[1] - 3.7) < 0.2  # not moved
