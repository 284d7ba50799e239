"""Motion sources of the simulator: GNSS, odometry and reference against their parameters."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.simulation.motion import (
    gauss_markov,
    simulate_egomotion,
    simulate_gnss,
    simulate_reference,
)
from lbl.simulation.params import EgoMotionParams, GnssParams, ReferenceParams
from lbl.simulation.trajectory import Trajectory

T0 = 1_600_000_000_000_000_000


def straight(
    duration_s: float, rate_hz: float, speed: float = 10.0, stop: tuple[float, float] = (0, 0)
) -> Trajectory:
    """A car driving east at ``speed`` (standing still during ``stop`` = [start, end) s)."""
    n = int(duration_s * rate_hz) + 1
    t = np.arange(n) / rate_hz
    v = np.where((t >= stop[0]) & (t < stop[1]), 0.0, speed)
    s = np.concatenate([[0.0], np.cumsum(v[:-1] / rate_hz)])
    pose = np.column_stack([s, np.zeros(n), np.zeros(n)])
    return Trajectory(
        t_ns=T0 + np.round(t * 1e9).astype(np.int64),
        pose_enu=pose,
        speed_mps=v,
        yaw_rate_rps=np.zeros(n),
        s_m=s,
        urban=np.zeros(n, dtype=bool),
        mapped=np.ones(n, dtype=bool),
        lateral_m=np.zeros(n),
        stops=np.zeros((0, 2)),
    )


@pytest.fixture(scope="module")
def long_track() -> Trajectory:
    return straight(50_000.0, 10.0)


def test_gnss_rms_matches_the_configured_sigma(long_track: Trajectory) -> None:
    p = GnssParams(multipath_per_h_rural=0.0, multipath_per_h_urban=0.0, outages_per_h=0.0)
    g = simulate_gnss(long_track, p, np.random.default_rng(1))
    rms = float(np.sqrt(np.mean(np.sum(g.error_enu**2, axis=1))))
    expected = np.hypot(p.sigma_m, np.sqrt(2.0) * p.white_sigma_m)
    assert abs(rms / expected - 1.0) < 0.10, f"RMS {rms:.3f} m, configured {expected:.3f} m"
    # the correlated part decays with the configured time constant
    e = g.error_enu[:, 0] - g.error_enu[:, 0].mean()
    lag = int(p.tau_s * p.rate_hz)
    rho = float(np.corrcoef(e[:-lag], e[lag:])[0, 1])
    assert abs(rho - np.exp(-1.0)) < 0.08


def test_gnss_multipath_and_outages(long_track: Trajectory) -> None:
    p = GnssParams(multipath_per_h_rural=30.0, outages_per_h=10.0, white_sigma_m=0.0)
    g = simulate_gnss(long_track, p, np.random.default_rng(2))
    hours = long_track.duration_s / 3600.0
    k = g.multipath.shape[0]
    assert abs(k - 30.0 * hours) < 4.0 * np.sqrt(30.0 * hours)
    size = np.hypot(g.multipath[:, 2], g.multipath[:, 3])
    assert size.min() >= p.multipath_jump_m[0] and size.max() <= p.multipath_jump_m[1]
    dur = g.multipath[:, 1]
    assert dur.min() >= p.multipath_duration_s[0] and dur.max() <= p.multipath_duration_s[1]
    jumped = np.hypot(*g.multipath_enu.T) > 0
    share = jumped.mean()
    expected_share = 30.0 * np.mean(p.multipath_duration_s) / 3600.0
    assert abs(share - expected_share) < 0.3 * expected_share
    rel = (g.t_ns - long_track.t_ns[0]) / 1e9
    assert g.outages.shape[0] > 100
    for s0, d in g.outages:
        assert not np.any((rel >= s0 + 1e-3) & (rel < s0 + d - 1e-3))


def test_gnss_heading_and_speed() -> None:
    traj = straight(2000.0, 10.0, speed=10.0, stop=(100.0, 200.0))
    p = GnssParams()
    g = simulate_gnss(traj, p, np.random.default_rng(3))
    rel = (g.t_ns - traj.t_ns[0]) / 1e9
    still = (rel > 101) & (rel < 199)
    assert np.isnan(g.yaw_rad[still]).all()
    moving = rel > 300
    assert np.isfinite(g.yaw_rad[moving]).all()
    sigma_deg = np.degrees(np.std(g.yaw_rad[moving]))
    assert abs(sigma_deg - np.degrees(p.speed_sigma_mps / 10.0)) < 0.05
    assert abs(np.std(g.speed_mps[moving]) - p.speed_sigma_mps) < 0.01
    assert np.all(np.diff(g.t_ns) > 0)


def test_gnss_latency_shifts_fixes_back_along_the_track() -> None:
    traj = straight(600.0, 10.0, speed=20.0)
    p = GnssParams(
        sigma_m=1e-6, white_sigma_m=0.0, latency_s=0.1, multipath_per_h_rural=0.0, outages_per_h=0.0
    )
    g = simulate_gnss(traj, p, np.random.default_rng(4))
    along = g.error_enu[10:, 0]
    assert np.allclose(along, -20.0 * 0.1, atol=1e-3)


def test_odometry_drifts_by_scale_and_bias() -> None:
    traj = straight(600.0, 200.0, speed=12.0, stop=(100.0, 130.0))
    p = EgoMotionParams(speed_sigma_mps=0.0, yaw_rate_walk_dps=0.0, yaw_rate_sigma_dps=0.0)
    o = simulate_egomotion(traj, p, np.random.default_rng(5))
    assert np.allclose(o.pose_occs[0], 0.0)
    dist = float(np.sum(np.hypot(*np.diff(o.pose_occs[:, :2], axis=0).T)))
    assert abs(dist / traj.s_m[-1] - (1.0 + p.speed_scale)) < 1e-3
    moving_s = traj.duration_s - 30.0
    assert abs(np.degrees(o.pose_occs[-1, 2]) - p.yaw_rate_bias_dps * moving_s) < 0.05
    rel = (o.t_ns - traj.t_ns[0]) / 1e9
    still = (rel > 100.5) & (rel < 129.5)
    assert np.all(o.speed_mps[still] == 0.0) and np.all(o.yaw_rate_rps[still] == 0.0)
    assert np.ptp(o.pose_occs[still], axis=0).max() == 0.0
    assert np.all(np.diff(o.t_ns) == round(1e9 / p.rate_hz))


def test_reference_noise() -> None:
    traj = straight(3000.0, 200.0)
    p = ReferenceParams()
    r = simulate_reference(traj, p, np.random.default_rng(6))
    assert np.array_equal(r.t_ns, traj.t_ns)
    err = r.pose_enu - traj.pose_enu
    assert abs(np.std(err[:, 0]) / p.sigma_m - 1.0) < 0.15
    assert abs(np.degrees(np.std(err[:, 2])) / p.sigma_yaw_deg - 1.0) < 0.15
    # smooth, not white: consecutive errors barely differ
    assert np.std(np.diff(err[:, 0])) < 0.1 * p.sigma_m


@settings(max_examples=25, deadline=None)
@given(
    sigma=st.floats(0.01, 10.0),
    tau=st.floats(0.5, 100.0),
    seed=st.integers(0, 2**31),
)
def test_gauss_markov_is_stationary(sigma: float, tau: float, seed: int) -> None:
    dt = tau / 20.0
    x = gauss_markov(40_000, dt, sigma, tau, np.random.default_rng(seed), dims=1)[:, 0]
    # 40000 samples over 2000 τ: the sample σ is within ~5 % of σ
    assert abs(np.std(x) / sigma - 1.0) < 0.12
    assert abs(np.std(x[:20_000]) / np.std(x[20_000:]) - 1.0) < 0.2


def test_params_change_only_their_stream() -> None:
    long_track = straight(3000.0, 10.0)
    p = GnssParams()
    a = simulate_gnss(long_track, p, np.random.default_rng(7))
    b = simulate_gnss(long_track, replace(p, speed_sigma_mps=0.1), np.random.default_rng(7))
    c = simulate_gnss(long_track, p, np.random.default_rng(7))
    assert np.array_equal(a.xy_enu, c.xy_enu) and np.array_equal(a.t_ns, c.t_ns)
    assert not np.array_equal(a.speed_mps, b.speed_mps)
