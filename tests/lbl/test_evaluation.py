"""The localisation evaluation (spec §8)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.errors import InputError
from lbl.evaluation import (
    BoxStats,
    ErrorStats,
    Integrity,
    PoseSeries,
    convergence_time,
    detect_gnss_jumps,
    detect_gnss_jumps_odometry,
    evaluate,
    gnss_series,
    landmark_returns,
    pose_errors,
)
from lbl.frames import LocalFrame, yaw_to_bearing
from lbl.motion import MotionBuffer

S = 1_000_000_000
FRAME = LocalFrame(8.4, 49.0)


def _reference(n: int = 600, yaw: float = 0.0, speed: float = 10.0) -> MotionBuffer:
    t = np.arange(n, dtype=np.int64) * (S // 10)
    d = speed * np.arange(n) * 0.1
    poses = np.column_stack([d * math.cos(yaw), d * math.sin(yaw), np.full(n, yaw)])
    return MotionBuffer(t, poses, frame="enu")


@pytest.mark.parametrize("yaw_deg", [0.0, 90.0, -135.0])
def test_errors_are_split_in_the_reference_vehicle_frame(yaw_deg: float) -> None:
    yaw = math.radians(yaw_deg)
    ref = _reference(yaw=yaw)
    t = ref.t_ns[10:20]
    p = ref.pose_at(t)
    c, s = math.cos(yaw), math.sin(yaw)
    # 1 m ahead and 2 m to the left of the reference
    est = p.copy()
    est[:, 0] += 1.0 * c - 2.0 * s
    est[:, 1] += 1.0 * s + 2.0 * c
    est[:, 2] += math.radians(3.0)
    e = pose_errors(PoseSeries.build("x", t, est), ref)
    assert np.allclose(e.longitudinal, 1.0)
    assert np.allclose(e.lateral, 2.0)
    assert np.allclose(e.absolute, math.sqrt(5.0))
    assert np.allclose(e.heading_deg, 3.0)


def test_heading_error_is_wrapped_to_plus_minus_180() -> None:
    ref = _reference(yaw=math.radians(179.0))
    t = ref.t_ns[:5]
    est = ref.pose_at(t)
    est[:, 2] = math.radians(-179.0)
    e = pose_errors(PoseSeries.build("x", t, est), ref)
    assert np.allclose(e.heading_deg, 2.0)
    est[:, 2] = math.radians(-1.0)  # exactly 180° off
    e = pose_errors(PoseSeries.build("x", t, est), ref)
    assert np.allclose(e.heading_deg, 180.0)


def test_stamps_outside_the_reference_are_left_out() -> None:
    ref = _reference(n=100)
    t = np.array([-5, 0, 5 * S, 9 * S, 20 * S])
    e = pose_errors(PoseSeries.build("x", t, np.zeros((5, 3))), ref)
    assert e.t_ns.tolist() == [0, 5 * S, 9 * S]


def test_error_stats_and_boxplot() -> None:
    v = np.linspace(-1.0, 1.0, 2001)
    s = ErrorStats.of(v)
    assert s.mean == pytest.approx(0.0, abs=1e-12)
    assert s.mean_abs == pytest.approx(0.5, abs=1e-3)
    assert s.max_abs == 1.0
    assert s.q683 == pytest.approx(0.683, abs=1e-3)
    assert s.q997 == pytest.approx(0.997, abs=1e-3)
    b = BoxStats.of(v)
    assert (b.whisker_lo, b.q1, b.median, b.q3, b.whisker_hi) == pytest.approx(
        (-0.95, -0.5, 0.0, 0.5, 0.95)
    )
    assert b.outside == pytest.approx(0.05, abs=1e-3)
    empty = ErrorStats.of([np.nan])
    assert empty.n == 0 and math.isnan(empty.mean)


def test_convergence_time() -> None:
    t = np.arange(0, 30 * S, S // 10)
    e = np.where(t < 4 * S, 3.0, 0.2)
    e[(t > 6 * S) & (t < 6.5 * S)] = 0.9  # a relapse before 5 s have passed
    assert convergence_time(t, e) == pytest.approx(6.5)
    assert convergence_time(t, np.full(t.size, 0.1)) == 0.0
    assert convergence_time(t, np.full(t.size, 1.0)) is None
    assert convergence_time(t, e, start_ns=10 * S) == 0.0


def _gnss_with_jump(ref: MotionBuffer, jump_at: int, jump_m: float) -> PoseSeries:
    t = ref.t_ns
    p = ref.pose_at(t)
    rng = np.random.default_rng(0)
    xy = p[:, :2] + rng.normal(0.0, 0.05, (t.size, 2)) + [1.0, 0.5]
    xy[jump_at : jump_at + 30, 1] += jump_m
    return PoseSeries.build("GNSS", t, np.column_stack([xy, p[:, 2]]))


def test_gnss_jumps_are_found_and_the_recovery_timed() -> None:
    ref = _reference()
    gnss = _gnss_with_jump(ref, 200, 4.0)
    jumps = detect_gnss_jumps(pose_errors(gnss, ref))
    assert jumps.tolist() == [int(ref.t_ns[200]), int(ref.t_ns[230])]
    # a localiser that is fine, jumps 1.2 m off at the GNSS jump and comes back after 2 s
    t = ref.t_ns
    est = ref.pose_at(t)
    bad = (t >= t[200]) & (t < t[220])
    est[bad, 1] += 1.2
    ev = evaluate(PoseSeries.build("LbL", t, est), ref, gnss)
    rec = ev.lbl.recoveries
    assert [r.t_ns for r in rec] == jumps.tolist()
    assert rec[0].recovery_s == pytest.approx(2.0)
    assert rec[0].peak_m == pytest.approx(1.2)
    assert rec[1].recovery_s == 0.0
    assert ev.improvement > 10.0
    assert ev.gnss is not None and ev.gnss.absolute.mean > 1.0


def test_a_jump_in_the_last_seconds_that_never_left_the_bound_recovered_at_once() -> None:
    """A GNSS jump 3 s before the end while the localiser stays within 0.5 m: recovery 0 s
    (not "never recovered" because 5 s of settled error did not fit before the end)."""
    from lbl.evaluation import _recoveries

    ref = _reference()
    t = ref.t_ns
    est = PoseSeries.build("LbL", t, ref.pose_at(t))
    err = pose_errors(est, ref)
    near_end = int(t[-1] - 3 * S)
    (rec,) = _recoveries(err, np.array([near_end]))
    assert rec.recovery_s == 0.0


def test_gnss_jumps_without_a_reference_from_the_odometry() -> None:
    ref = _reference()
    gnss = _gnss_with_jump(ref, 200, 4.0)
    # odometry in its own frame: rotated by 30° and 1 % short
    rot = math.radians(30.0)
    p = ref.poses
    c, s = math.cos(rot), math.sin(rot)
    odo = np.column_stack(
        [0.99 * (c * p[:, 0] - s * p[:, 1]), 0.99 * (s * p[:, 0] + c * p[:, 1]), p[:, 2] + rot]
    )
    jumps = detect_gnss_jumps_odometry(gnss.t_ns, gnss.pose_enu[:, :2], MotionBuffer(ref.t_ns, odo))
    assert jumps.tolist() == [int(ref.t_ns[200]), int(ref.t_ns[230])]


@settings(max_examples=20, deadline=None)
@given(sx=st.floats(0.05, 2.0), sy=st.floats(0.05, 2.0), rho=st.floats(-0.9, 0.9))
def test_nees_of_a_consistent_covariance(sx: float, sy: float, rho: float) -> None:
    ref = _reference(n=4000)
    t = ref.t_ns
    cov2 = np.array([[sx * sx, rho * sx * sy], [rho * sx * sy, sy * sy]])
    rng = np.random.default_rng(1)
    e = rng.multivariate_normal([0.0, 0.0], cov2, t.size)
    est = ref.pose_at(t)
    est[:, :2] += e
    cov = np.zeros((t.size, 3, 3))
    cov[:, :2, :2] = cov2
    cov[:, 2, 2] = 1e-4
    ev = evaluate(PoseSeries.build("LbL", t, est, cov), ref)
    assert ev.lbl.nees_mean == pytest.approx(2.0, rel=0.1)
    assert ev.lbl.nees_in95 == pytest.approx(0.95, abs=0.02)
    # an over-confident covariance fails the test
    ev2 = evaluate(PoseSeries.build("LbL", t, est, cov * 0.1), ref)
    assert ev2.lbl.nees_mean > 10.0


def test_lane_share_and_summary_rows() -> None:
    ref = _reference()
    t = ref.t_ns
    est = ref.pose_at(t)
    est[: t.size // 4, 1] += 1.0  # a quarter of the time 1 m left
    ev = evaluate(PoseSeries.build("LbL", t, est), ref)
    assert ev.lbl.lane_share == pytest.approx(0.75)
    rows = {name: (a, b) for name, a, b in ev.summary_rows()}
    assert rows["absolute max [m]"][0] == pytest.approx(1.0)
    assert math.isnan(rows["absolute max [m]"][1])  # no GNSS given
    d = ev.as_dict()
    assert d["lbl"]["lane_share"] == pytest.approx(0.75)
    assert d["gnss"] is None


def test_gnss_series_from_wgs84() -> None:
    xy = np.array([[0.0, 0.0], [10.0, 5.0]])
    heading = yaw_to_bearing(np.array([0.0, math.pi / 2]))
    g = gnss_series(
        FRAME,
        t_ns=[0, S],
        lonlat_wgs84=FRAME.to_wgs84(xy),
        heading_deg=heading,
        sigma_m=[1.5, np.nan],
    )
    assert np.allclose(g.pose_enu[:, :2], xy, atol=1e-6)
    assert np.allclose(g.pose_enu[:, 2], [0.0, math.pi / 2])
    assert g.cov[0, 0, 0] == pytest.approx(2.25)
    assert np.isnan(g.cov[1, 0, 0])
    cov4 = np.array([[1.0, 0.1, 2.0, 4.0], [np.nan, np.nan, np.nan, np.nan]])
    p = PoseSeries.from_wgs84(
        "x", FRAME, t_ns=[0, S], lonlat_wgs84=FRAME.to_wgs84(xy), heading_deg=heading, cov4=cov4
    )
    assert p.cov[0, 2, 2] == pytest.approx(4.0 * (math.pi / 180) ** 2)
    assert p.cov[0, 0, 1] == 0.1


def test_no_overlap_with_the_reference_is_an_input_error() -> None:
    ref = _reference(n=10)
    series = PoseSeries.build("x", [100 * S], np.zeros((1, 3)))
    with pytest.raises(InputError, match="time span"):
        evaluate(series, ref)


def test_integrity_counts_the_stanford_regions_and_treats_no_hpl_as_unavailable() -> None:
    err = np.array([0.1, 0.5, 2.0, 0.1, 3.0, 0.2])
    hpl = np.array([0.3, 0.4, 0.5, 3.0, np.inf, np.nan])  # NaN: not reported, left out
    i = Integrity.of(err, hpl)
    assert i is not None and i.n == 5
    assert (i.nominal, i.misleading, i.hazardous, i.unavailable) == (1, 1, 1, 2)
    assert i.risk == pytest.approx(2 / 5)
    assert i.availability == pytest.approx(3 / 5) and i.availability_lane == pytest.approx(3 / 5)
    assert Integrity.of(err, np.full(6, np.nan)) is None


def test_figures_after_convergence_on_supported_poses_and_the_reconvergence() -> None:
    """A localiser that starts 3 m off (2 s), loses its landmarks for 10 s (error 0.8 m) and
    needs 1.5 s to converge again once they are back."""
    ref = _reference()
    t = ref.t_ns
    ts = (t - t[0]) * 1e-9
    est = ref.pose_at(t)
    est[ts < 2.0, 1] += 3.0
    gap = (ts >= 20.0) & (ts < 30.0)
    est[gap, 1] += 0.8
    back = (ts >= 30.0) & (ts < 31.5)
    est[back, 1] += 0.6
    est[~(gap | back | (ts < 2.0)), 1] += 0.05
    supported = ~gap
    hpl = np.where(supported, 0.7, np.inf)
    ev = evaluate(PoseSeries.build("LbL", t, est, hpl_m=hpl, supported=supported), ref)
    s = ev.lbl
    assert s.convergence_s == pytest.approx(2.0)
    assert s.after.max_abs == pytest.approx(0.8) and s.absolute.max_abs == pytest.approx(3.0)
    assert s.supported_absolute.max_abs == pytest.approx(0.6)
    assert s.unsupported_absolute.mean == pytest.approx(0.8)
    assert s.supported_share == pytest.approx(1.0 - 100 / 600)
    assert [r.recovery_s for r in s.reconvergence] == [pytest.approx(1.5)]
    assert s.reconvergence_max_s == pytest.approx(1.5)
    assert s.integrity is not None and s.integrity.risk == pytest.approx(20 / 600)  # the start
    d = ev.as_dict()["lbl"]
    assert d["integrity"]["unavailable"] == 100 and d["reconvergence_max_s"] == pytest.approx(1.5)


def test_landmark_returns_after_gaps_only() -> None:
    t = np.arange(0, 40) * S
    sup = np.r_[[False] * 3, [True] * 10, [False] * 8, [True] * 10, [False] * 2, [True] * 7]
    assert landmark_returns(t, sup).tolist() == [21 * S]  # the 2 s dropout is no gap
    assert landmark_returns(t, np.zeros(40, dtype=bool)).size == 0
