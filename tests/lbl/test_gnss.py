"""The robust GNSS term (lbl.gnss): the consistency gate, multipath runs, the information budget."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from lbl.gnss import GnssFix, GnssMonitor, GnssVerdict, gnss_log_likelihood

TIGHT = np.eye(2) * 0.05**2  # a cloud the landmarks fix to 5 cm


def _fix(x: float, stamp_s: float, sigma: float = 1.5, y: float = 0.0) -> GnssFix:
    return GnssFix(np.array([x, y, 0.0]), sigma, 0.03, stamp_ns=round(stamp_s * 1e9))


def _assess(mon: GnssMonitor, fix: GnssFix, *, supported: bool = True, mean_x: float = 0.0,
            cov: np.ndarray = TIGHT, contradicted: bool = False) -> GnssVerdict:  # fmt: skip
    return mon.assess(fix, np.array([mean_x, 0.0]), cov, supported=supported,
                      contradicted=contradicted, t_ns=0)  # fmt: skip


def test_the_first_fix_counts_as_one_fix_and_the_next_ones_as_their_share() -> None:
    """The budget: the first fix has σ; 0.1 s later the budget has refilled by dt/(2τ) of one
    fix, so σ_eff = σ·√(2τ/dt); after a minute without weighing it is full again."""
    mon = GnssMonitor(tau_s=30.0)
    first = _assess(mon, _fix(0.0, 0.0))
    assert first.weighs and first.sigma_eff_m == pytest.approx(1.5)
    second = _assess(mon, _fix(0.0, 0.1))
    assert second.sigma_eff_m == pytest.approx(1.5 * math.sqrt(600.0))
    # over 2τ the fixes that weigh carry one fix's information more, however many they are
    info = 0.0
    for k in range(2, 602):
        info += 1.0 / _assess(mon, _fix(0.0, 0.1 * k)).sigma_eff_m ** 2
    assert info == pytest.approx(1.0 / 1.5**2, rel=1e-6)
    white = GnssMonitor(tau_s=0.0)
    assert [_assess(white, _fix(0.0, 0.1 * k)).sigma_eff_m for k in range(3)] == [1.5] * 3


def test_a_fix_inconsistent_with_a_supported_cloud_is_rejected() -> None:
    mon = GnssMonitor()
    _assess(mon, _fix(0.0, 0.0))
    far = _assess(mon, _fix(8.0, 0.1))  # d² = 64 / (0.0025 + 2.25) ≫ 13.8
    assert far.new and not far.consistent and not far.weighs and far.rejected
    assert not far.seeds
    # without landmark support the cloud is dead reckoning: the landmarks cannot outvote a
    # fix on the level of the innovations, however far from the mean the wide cloud allows
    alone = GnssMonitor()
    wide = _assess(alone, _fix(8.0, 0.0), supported=False, cov=np.eye(2) * 25.0)
    assert wide.consistent and wide.weighs
    # but a fix that leaves the level by 8 m in 0.1 s is a jump, not the car: a run begins
    jump = _assess(alone, _fix(0.0, 0.1), supported=False, cov=np.eye(2) * 25.0)
    assert jump.consistent and not jump.on_level and not jump.weighs


def test_a_multipath_run_is_rejected_as_a_whole_until_the_fixes_are_back() -> None:
    """Ten fixes 3 m off pass the consistency gate one by one (d² = 4), but they leave the
    level of the innovations all at once: the run is rejected, the fix after it is taken."""
    mon = GnssMonitor()
    for k in range(20):
        assert _assess(mon, _fix(0.0, 0.1 * k)).weighs
    run = [_assess(mon, _fix(3.0, 2.0 + 0.1 * k)) for k in range(10)]
    assert all(v.consistent for v in run)
    assert not any(v.on_level or v.weighs for v in run)
    assert run[-1].run_s == pytest.approx(0.9)
    back = _assess(mon, _fix(0.0, 3.0))
    assert back.on_level and back.weighs and back.run_s == pytest.approx(1.0)  # the run's length


def test_a_lasting_disagreement_is_believed_and_trusted_until_the_cloud_agrees() -> None:
    """A cloud on an alias of periodic markings: the GNSS 9 m away for longer than run_max_s is
    believed, weighs and seeds although the landmarks support the cloud; once the cloud has
    moved to the fixes, the ordinary gate is back."""
    mon = GnssMonitor(run_max_s=2.0)
    _assess(mon, _fix(0.0, 0.0))
    verdicts = [_assess(mon, _fix(9.0, 0.1 * k)) for k in range(1, 25)]
    early, late = verdicts[:19], verdicts[21:]
    assert not any(v.weighs or v.seeds for v in early)
    assert any(v.believed for v in verdicts[19:22])
    assert all(v.trusted and v.weighs and v.seeds for v in late)
    # the believed fix (at 2.2 s) spends the budget refilled since the last one that weighed
    believed = next(v for v in verdicts if v.believed)
    assert believed.sigma_eff_m == pytest.approx(1.5 * math.sqrt(60.0 / 2.2), rel=0.01)
    agreed = _assess(mon, _fix(9.0, 2.6), mean_x=9.0)
    assert agreed.consistent and not agreed.trusted
    after = _assess(mon, _fix(0.0, 2.7), mean_x=9.0)
    assert not after.weighs


def test_contradicted_cloud_weighs_off_level_fixes_and_seeds() -> None:
    mon = GnssMonitor()
    _assess(mon, _fix(0.0, 0.0))
    v = _assess(mon, _fix(3.0, 0.1), supported=False, contradicted=True)
    assert not v.on_level and v.weighs and v.seeds and not v.lost
    lost = _assess(mon, _fix(30.0, 0.2), supported=False, contradicted=True)
    assert lost.lost and lost.seeds


def test_the_same_fix_is_taken_in_once() -> None:
    mon = GnssMonitor()
    fix = _fix(0.0, 0.0)
    assert _assess(mon, fix).new
    again = _assess(mon, fix)
    assert not again.new and not again.weighs and not again.rejected


def test_the_likelihood_is_heavy_tailed() -> None:
    poses = np.array([[0.0, 0.0, 0.0], [3.0, 4.0, 0.0], [300.0, 400.0, 0.0]])
    ll = gnss_log_likelihood(poses, _fix(0.0, 0.0), sigma_eff_m=5.0, outlier=1e-3)
    assert ll[0] == pytest.approx(math.log(1 - 1e-3 + 1e-3), abs=1e-12)
    assert ll[1] == pytest.approx(math.log((1 - 1e-3) * math.exp(-0.5) + 1e-3))
    assert ll[2] == pytest.approx(math.log(1e-3), rel=1e-9)  # no gross fix costs more than ε


def _heading_fix(yaw_deg: float, stamp_s: float, *, measured: bool = True) -> GnssFix:
    pose = np.array([0.0, 0.0, math.radians(yaw_deg)])
    return GnssFix(pose, 1.5, math.radians(2.0), stamp_ns=round(stamp_s * 1e9),
                   heading_measured=measured)  # fmt: skip


def test_a_course_over_ground_weighs_with_its_own_correlation_time() -> None:
    # a course's error lasts as long as its median's 90 m take to drive (9 s at 10 m/s): 0.1 s
    # after the last it has dt/(2τ) = 1/180 of one course's information, not the 1/20 of a
    # receiver's heading (τ 1 s)
    var = math.radians(1.0) ** 2
    mon = GnssMonitor(heading_tau_s=1.0)
    mon.start(_heading_fix(0.0, 0.0))
    course = replace(_heading_fix(1.0, 0.1), heading_tau_s=9.0)
    sig = mon.assess_heading(course, 0.0, var, speed_mps=10.0, t_ns=0)
    assert sig == pytest.approx(math.radians(2.0) * math.sqrt(180.0))
    receiver = GnssMonitor(heading_tau_s=1.0)
    receiver.start(_heading_fix(0.0, 0.0))
    sig1 = receiver.assess_heading(_heading_fix(1.0, 0.1), 0.0, var, speed_mps=10.0, t_ns=0)
    assert sig1 == pytest.approx(math.radians(2.0) * math.sqrt(20.0))


def test_a_receiver_heading_weighs_with_its_share_and_only_when_it_should() -> None:
    """A measured heading passes the χ²₁ gate and weighs with the budget of its correlation
    time; a course over ground, a repeated fix, a standing car and a heading far outside the
    gate do not weigh."""
    mon = GnssMonitor(heading_tau_s=1.0)
    var = math.radians(1.0) ** 2
    first = mon.assess_heading(_heading_fix(1.0, 0.0), 0.0, var, speed_mps=10.0, t_ns=0)
    assert first == pytest.approx(math.radians(2.0))  # a full budget: one heading of σ
    # 0.1 s later the budget refilled by dt/(2τ) = 1/20 of one heading, but the cloud's own
    # yaw spread (1°) is below the heading's σ: the cap adds nothing
    nxt = mon.assess_heading(_heading_fix(1.0, 0.1), 0.0, var, speed_mps=10.0, t_ns=0)
    assert nxt == pytest.approx(math.radians(2.0) * math.sqrt(20.0))
    assert mon.assess_heading(_heading_fix(1.0, 0.1), 0.0, var, speed_mps=10.0, t_ns=0) is None
    course = _heading_fix(1.0, 0.2, measured=False)
    assert mon.assess_heading(course, 0.0, var, speed_mps=10.0, t_ns=0) is None
    assert mon.assess_heading(_heading_fix(1.0, 0.3), 0.0, var, speed_mps=0.5, t_ns=0) is None
    # 20° off a cloud of 1° with a heading of 2°: d² = 400/5 ≫ 10.8
    assert mon.assess_heading(_heading_fix(20.0, 0.4), 0.0, var, speed_mps=10.0, t_ns=0) is None
    # a cloud whose heading a course over ground started 5° wide takes a heading nearly whole
    wide = GnssMonitor()
    wide.start(_heading_fix(0.0, 0.0))
    sig = wide.assess_heading(
        _heading_fix(3.0, 0.1), 0.0, math.radians(5.0) ** 2, speed_mps=10.0, t_ns=0
    )
    assert sig is not None and sig < math.radians(2.2)
