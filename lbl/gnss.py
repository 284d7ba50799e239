"""GNSS in the particle filter: a fix is tested against the cloud before it may weigh anything.

Spec §7 uses GNSS for the first sampling, the map section and the recovery particles only; its
**[beyond]** allows a GNSS term in the weights only if it is robust. This module is that term
(``gnss_model="robust"``, the default; ``"none"`` is spec §7 as written):

1. **Consistency gate.** The innovation ν = z − x̂ of the fix z against the cloud's weighted mean
   x̂ is tested with the cloud's position covariance P plus the fix's own σ:
   d² = νᵀ (P + σ² I)⁻¹ ν ≤ χ²₂(1 − α). While landmarks support the cloud, a fix that fails is
   rejected (the landmarks outvote a GNSS that disagrees with them by more than its accuracy).
2. **Multipath runs.** The GNSS error is slow (a first-order Gauss–Markov process, σ the fix's,
   correlation time τ); a multipath jump is a step in it that lasts for seconds. The monitor
   tracks the level of the innovations with a Kalman filter of that process (the GNSS error as
   seen from the cloud) and tests every fix against the level predicted to its stamp: a fix off
   the level starts a *run*, and every following fix is tested against the same prediction
   (the level is not updated during a run), so a run of fixes off the same way is rejected as a
   whole until a fix is back on the level. A run longer than ``run_max_s`` is taken for a lasting
   change of the GNSS error (or of a wrong cloud): the level restarts at the fixes.
3. **Decorrelated, heavy-tailed likelihood.** A fix that passes weighs each particle with
   ln((1 − ε) e^(−r²/2) + ε), r² = |z − p_f|² / σ_eff², a Gaussian plus a uniform outlier share
   ε. Consecutive fixes of a Gauss–Markov error are not independent: the fixes of a window T
   tell where the car is as well as 1 + T/(2τ) independent fixes of σ would (the variance of
   the mean of an AR(1) process), not T/dt of them. The monitor keeps that as an *information
   budget*: at most 1/σ² (one fix), refilled at 1/(2τσ²) per second of time, and a fix that
   weighs spends all that has refilled, σ_eff² = 1/budget. The first fix, and the first after a
   long rejected run, counts as one fix of σ; at 10 Hz the next ones as σ_eff ≈ σ √(2τ/dt)
   (37 m for σ 1.5 m and τ 30 s). While landmarks fix the pose, the GNSS thus moves it by no
   more than its share. What the cloud has forgotten is not in the budget's account: a cloud of
   variance P per axis (dead reckoning has spread it) may take 1/σ² − 1/P, what brings it back
   to one fix's accuracy, whatever the budget says — the GNSS cannot make it better than that.
   The run test (2.) allows for the same spread: its S holds how much the cloud's variance grew
   since the last fix (its own error's change between the two).
4. **Aliases.** The landmarks outvote a fix only if they refute it: the particle filter probes
   the observations at copies of the cloud moved to the fix; if they are explained there about
   as well as at the cloud (periodic dashes, a row of posts), the landmarks cannot tell the two
   apart, and the protection level covers the fix until one agrees with the cloud again. A fix
   farther than any multipath (15 m) is then *admitted* (:meth:`GnssMonitor.admit`): it weighs,
   half the particles are seeded at the alias, and the fixes are trusted (5.) until one agrees
   with the cloud. A nearer one is not: a multipath jump or a canyon's bias is as likely, and
   the cloud's continuity speaks for the cloud.
5. **Believing the GNSS.** A run believed after ``run_max_s`` (a GNSS that disagrees with the
   cloud for longer than multipath lasts: the cloud sits on an alias of periodic markings, or
   started wrong) makes the monitor *trust* the fixes: they weigh and seed recovery particles
   whatever the consistency gate says, until one agrees with the cloud again — unless landmarks
   support the cloud and no alias was found at the fixes (4.): then the GNSS has a lasting
   bias (an urban canyon), and the trust is withdrawn (:meth:`GnssMonitor.distrust`).
   Trusted fixes weigh with the budget that refilled while they disagreed, without spending it:
   they choose between the modes of the cloud, which no single fix can do for the next ones.
6. **The heading.** A receiver's heading (Doppler course or two antennas) is a measurement of
   its own, independent of the position's multipath. A course over ground (fixes without a
   heading: :func:`lbl.localisation.gnss_headings`, the median angle of 15 m chords to the
   odometry over the last 90 m) weighs too, with the correlation time of that median — the
   time the car takes to drive 90 m, at most a minute: it shares the fixes' errors only through
   their change over a chord, not their level, which the position term weighs; without it a
   car that starts off the map holds its gyro's bias (0.15 °/s: 5° after half a minute) and
   drives a metre a second sideways while its cloud, sure of its heading, rejects the fixes.
   A new one weighs each particle's yaw with the
   same heavy-tailed form, if the car moves faster than ``heading_min_speed_mps`` (a course is
   undefined at standstill) and it passes a χ²₁ gate against the cloud's yaw spread and its
   own σ. Its errors are correlated for about a second (``heading_tau_s``, the receiver's
   velocity filter): an information budget as in 3. decorrelates them. Odometry cannot see a
   heading error that the start gave the cloud, and sparse landmarks (a pole at a time) hardly
   can; without this term a cloud started 4° off by a course over ground drifts laterally
   for tens of seconds.

Recovery particles (spec §7 step 10) are seeded around a fix only while the cloud is in doubt
(the particle filter decides; :mod:`lbl.plm`): a share κ while it observes landmarks that do
not support it, half the particles while they *contradict* it — for a while, several of them,
of kinds the map has around, mostly unexplained, and copies of the cloud moved to the fix
explain them better (at the end of the map, unmapped landmarks contradict every place alike)
— and the fix fails the consistency gate (the cloud is *lost*: a wrong start, a cloud that ran
off), or right after a run was believed. While contradicted, a fix that is off the level still
weighs: the level was learnt against a cloud that may be wrong.

**[deviation]** Spec §7 seeds κ·F recovery particles at every resampling. That is a standing
prior that the car is near the GNSS fix: a recovery particle that explains an observation or two
better than the cloud takes the estimate over (a fix 2.6 m off did so, for a step, on a
procedural drive), and in a stretch without landmarks the share is a hidden GNSS weight that no
decorrelation reaches.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, replace

import numpy as np
from scipy import stats

from lbl.frames import FloatArray

__all__ = [
    "GNSS_MODELS",
    "GnssFix",
    "GnssMonitor",
    "GnssVerdict",
    "gnss_log_likelihood",
    "heading_log_likelihood",
]

#: ``robust``: the term of this module; ``none``: GNSS only for sampling, section and recovery.
GNSS_MODELS = ("robust", "none")


@dataclass(frozen=True)
class GnssFix:
    """A GNSS pose at the step's stamp.

    Attributes:
        pose_enu: (3,) x, y metres and yaw radians (NaN yaw: no heading known).
        sigma_m: position σ per axis, metres.
        heading_sigma_rad: σ of the yaw, radians.
        stamp_ns: the receiver's stamp of the fix (None: unknown, every step's fix counts as a
            new one). The monitor takes a fix in once, however many steps it is the latest.
        heading_measured: the yaw may weigh (6. in the module docstring): the receiver's
            (Doppler course or antennas), or a course over ground with its ``heading_tau_s``.
        heading_tau_s: the correlation time of this yaw's error, seconds (None: the
            receiver's, :attr:`GnssMonitor.heading_tau_s`).
    """

    pose_enu: FloatArray
    sigma_m: float
    heading_sigma_rad: float
    stamp_ns: int | None = None
    heading_measured: bool = False
    heading_tau_s: float | None = None

    @property
    def has_heading(self) -> bool:
        """Whether the fix carries a usable yaw."""
        return bool(np.isfinite(self.pose_enu[2]))


def gnss_log_likelihood(
    poses: FloatArray, fix: GnssFix, sigma_eff_m: float, outlier: float
) -> FloatArray:
    """The heavy-tailed GNSS term of every particle: ln((1 − ε) e^(−r²/2) + ε).

    Args:
        poses: (F, 3) particles, ENU.
        fix: the fix.
        sigma_eff_m: σ per axis the fix counts with (the monitor's information budget), metres.
        outlier: ε, the outlier share.

    Returns:
        (F,) log likelihoods (their largest value is ≤ 0).
    """
    dx = poses[:, 0] - fix.pose_enu[0]
    dy = poses[:, 1] - fix.pose_enu[1]
    half_r2 = (dx * dx + dy * dy) * (-0.5 / sigma_eff_m**2)
    return np.asarray(np.logaddexp(math.log1p(-outlier) + half_r2, math.log(outlier)))


def heading_log_likelihood(
    yaw: FloatArray, fix_yaw: float, sigma_eff_rad: float, outlier: float
) -> FloatArray:
    """The heavy-tailed GNSS heading term of every particle: ln((1 − ε) e^(−Δψ²/2σ²) + ε).

    Args:
        yaw: (F,) the particles' yaw, radians.
        fix_yaw: the fix's yaw, radians.
        sigma_eff_rad: σ the heading counts with, radians.
        outlier: ε, the outlier share.

    Returns:
        (F,) log likelihoods (their largest value is ≤ 0).
    """
    d = np.angle(np.exp(1j * (yaw - fix_yaw)))
    half = d * d * (-0.5 / sigma_eff_rad**2)
    return np.asarray(np.logaddexp(math.log1p(-outlier) + half, math.log(outlier)))


@dataclass(frozen=True)
class GnssVerdict:
    """What the monitor made of one fix.

    Attributes:
        new: a fix not taken in before (False: the same fix again; it neither weighs nor
            updates anything, but may seed as its first verdict allowed).
        consistent: the fix passed the consistency gate (1. in the module docstring).
        on_level: the fix passed the run test (2.).
        weighs: the fix enters the weights.
        seeds: recovery particles may be drawn around it.
        believed: the fix ended a run that lasted longer than ``run_max_s``.
        lost: the cloud is lost (see the module docstring): recovery particles should be many.
        trusted: the monitor trusts the fixes over the cloud (5. in the module docstring).
        admitted: an inconsistent fix the landmarks cannot refute (4.): it weighs.
        offset_m: |ν|, the distance of the fix from the cloud's mean, metres.
        sigma_eff_m: σ the fix counts with, metres.
        d2: the consistency statistic νᵀ(P + σ²I)⁻¹ν.
        run_s: how long the current run of off-level fixes has lasted, seconds (0: none).
    """

    new: bool
    consistent: bool
    on_level: bool
    weighs: bool
    seeds: bool
    believed: bool
    lost: bool
    trusted: bool
    sigma_eff_m: float
    d2: float
    run_s: float
    admitted: bool = False
    offset_m: float = 0.0

    @property
    def rejected(self) -> bool:
        """Whether a new fix was kept out of the weights."""
        return self.new and not self.weighs


@dataclass
class GnssMonitor:
    """The state behind the gate and the run test (see the module docstring).

    Attributes:
        gate_prob: α of the χ² gates (10⁻³: γ = 13.8).
        tau_s: correlation time of the GNSS error, seconds.
        white_sigma_m: σ per axis of the fix-to-fix white noise, metres.
        run_max_s: a run lasting longer is believed, seconds.
        outlier: ε of the likelihood.
        sigma_scale: factor on σ_eff (> 1 weakens the GNSS).
        level: (2,) the level of the innovations (the GNSS error as seen from the cloud), m.
        level_var: its variance per axis, m² (∞: not known yet).
        stamp_ns: stamp of the last fix taken in.
        run_since_ns: stamp of the first fix of the current run (None: no run).
        budget: the information budget, 1/m² (None: full, before the first fix).
        trusting: whether the fixes are trusted over the cloud (after a believed run).
    """

    gate_prob: float = 1e-3
    tau_s: float = 30.0
    white_sigma_m: float = 0.2
    run_max_s: float = 20.0
    outlier: float = 1e-3
    sigma_scale: float = 1.0
    level: FloatArray | None = None
    level_var: float = math.inf
    stamp_ns: int | None = None
    run_since_ns: int | None = None
    budget: float | None = None
    trusting: bool = False
    cloud_var: float | None = None
    heading_tau_s: float = 1.0
    heading_min_speed_mps: float = 2.0
    heading_budget: float | None = None
    heading_stamp_ns: int | None = None
    _last: GnssVerdict | None = None

    @property
    def gamma(self) -> float:
        """The χ²₂ gate γ = χ²₂⁻¹(1 − α)."""
        return _chi2_gate(self.gate_prob, 2)

    def assess(
        self,
        fix: GnssFix,
        mean_xy: FloatArray,
        cov_xy: FloatArray,
        *,
        supported: bool,
        contradicted: bool,
        t_ns: int,
    ) -> GnssVerdict:
        """Test a fix against the cloud; updates the level and the run.

        Args:
            fix: the fix, moved to the step's stamp.
            mean_xy: (2,) the cloud's weighted mean, metres ENU.
            cov_xy: (2, 2) the cloud's position covariance, m².
            supported: whether landmarks support the cloud (they outvote an inconsistent fix).
            contradicted: whether the observed landmarks have contradicted the cloud for a
                while (the cloud is in doubt: recovery particles, judged by them, may help).
            t_ns: the step's stamp (for fixes without a stamp of their own).
        """
        stamp = fix.stamp_ns if fix.stamp_ns is not None else t_ns
        if fix.stamp_ns is not None and fix.stamp_ns == self.stamp_ns and self._last is not None:
            last = self._last
            lost = contradicted and not last.consistent
            return GnssVerdict(False, last.consistent, last.on_level, False,
                               contradicted or last.trusted, False, lost, last.trusted,
                               last.sigma_eff_m, last.d2, last.run_s)  # fmt: skip
        dt = 0.1 if self.stamp_ns is None else max((stamp - self.stamp_ns) * 1e-9, 0.0)
        var_fix = fix.sigma_m**2
        nu = np.asarray(fix.pose_enu[:2], dtype=np.float64) - mean_xy
        p = np.asarray(cov_xy, dtype=np.float64)
        d2 = _maha_sq(nu, p + var_fix * np.eye(2))
        consistent = d2 <= self.gamma
        run_s = 0.0 if self.run_since_ns is None else (stamp - self.run_since_ns) * 1e-9
        grown = self._cloud_growth(p)
        on_level, believed = self._on_level(nu, grown, var_fix, dt, stamp)
        self.trusting = (self.trusting or believed) and not consistent
        # landmarks seen but not explained: the cloud may sit on a wrong mode, and only the
        # GNSS and fresh particles can tell; an off-level fix may weigh then
        weighs = self.trusting or ((on_level or contradicted) and (consistent or not supported))
        lost = contradicted and not consistent
        seeds = contradicted or self.trusting
        # trusted fixes choose between the cloud's modes: they weigh with the budget that
        # refilled while they disagreed, without spending it (the modes are what they test)
        spends = weighs and not self.trusting
        sigma_eff = self._spend(var_fix, dt, spends, self.cloud_var or math.inf)
        self.stamp_ns = stamp
        self._last = GnssVerdict(
            True, consistent, on_level, weighs, seeds, believed, lost, self.trusting,
            sigma_eff, d2, run_s, offset_m=float(np.hypot(nu[0], nu[1])),
        )  # fmt: skip
        return self._last

    def assess_heading(
        self, fix: GnssFix, mean_yaw: float, var_yaw: float, *, speed_mps: float, t_ns: int
    ) -> float | None:
        """σ_eff (radians) with which a new fix's measured heading weighs, or None if it does
        not (module docstring, 6.): not measured, already taken in, too slow for a course, or
        outside the χ²₁ gate against the cloud's yaw (mean, variance rad²) and its own σ."""
        stamp = fix.stamp_ns if fix.stamp_ns is not None else t_ns
        new = fix.stamp_ns is None or fix.stamp_ns != self.heading_stamp_ns
        if not (new and fix.heading_measured and fix.has_heading):
            return None
        dt = (
            0.1
            if self.heading_stamp_ns is None
            else max((stamp - self.heading_stamp_ns) * 1e-9, 0.0)
        )
        self.heading_stamp_ns = stamp
        if speed_mps < self.heading_min_speed_mps:
            return None
        var = fix.heading_sigma_rad**2
        d = math.remainder(float(fix.pose_enu[2]) - mean_yaw, math.tau)
        if d * d / (var + var_yaw) > _chi2_gate(self.gate_prob, 1):
            return None
        tau = self.heading_tau_s if fix.heading_tau_s is None else fix.heading_tau_s
        _, sigma = _budgeted(
            self.heading_budget, var, dt, tau_s=tau,
            cloud_var=max(var_yaw, 1e-12), scale=self.sigma_scale,
        )  # fmt: skip
        self.heading_budget = 0.0  # a heading that weighs spends the budget
        return sigma

    def start(self, fix: GnssFix) -> None:
        """The fix the cloud was sampled around: its information is in the cloud already (the
        budget is spent), and it is not taken in again."""
        self.stamp_ns = fix.stamp_ns
        self.budget = 0.0
        self.heading_budget, self.heading_stamp_ns = 0.0, fix.stamp_ns
        self.level, self.level_var = np.zeros(2), self.white_sigma_m**2
        self._last = None

    def admit(self, verdict: GnssVerdict) -> GnssVerdict:
        """Let a rejected new fix weigh after all (the landmarks cannot refute it: module
        docstring, 4.): it spends the budget and seeds recovery particles."""
        if not verdict.rejected:
            return verdict
        self.trusting = True  # until a fix agrees with the cloud: the GNSS chooses the alias
        self._last = replace(verdict, weighs=True, seeds=True, admitted=True, trusted=True)
        return self._last

    def distrust(self, verdict: GnssVerdict) -> GnssVerdict:
        """Withdraw the trust in the fixes (module docstring, 5.): the landmarks support the
        cloud and refute every alias at the fixes. The verdict's fix weighs only if it is
        consistent with the cloud, and seeds only if the cloud is lost."""
        self.trusting = False
        out = replace(verdict, trusted=False, weighs=verdict.weighs and verdict.consistent,
                      seeds=verdict.lost, admitted=False)  # fmt: skip
        if verdict.new:
            self._last = out
        return out

    def _cloud_growth(self, cov_xy: FloatArray) -> float:
        """How much the cloud's variance grew since the last fix, m² per axis: the motion
        noise, by which the cloud's own error changed between the two fixes."""
        var = max(0.5 * float(cov_xy[0, 0] + cov_xy[1, 1]), 1e-12)
        prev, self.cloud_var = self.cloud_var, var
        return 0.0 if prev is None else max(var - prev, 0.0)

    def _spend(self, var_fix: float, dt: float, weighs: bool, cloud_var: float = math.inf) -> float:
        """σ_eff of the fix from the information budget (module docstring, 3.); a fix that
        weighs spends the budget. The budget refills with the GNSS error's decorrelation, and
        is at least what would bring a cloud of variance ``cloud_var`` (m² per axis) to one
        fix's: earlier fixes the cloud has forgotten (odometry drift) do not count."""
        if self.tau_s <= 0.0:  # white noise: every fix is independent
            return self.sigma_scale * math.sqrt(var_fix)
        budget, sigma = _budgeted(
            self.budget, var_fix, dt, tau_s=self.tau_s, cloud_var=cloud_var, scale=self.sigma_scale
        )
        self.budget = 0.0 if weighs else budget
        return sigma

    def _on_level(
        self, nu: FloatArray, grown: float, var_fix: float, dt: float, stamp: int
    ) -> tuple[bool, bool]:
        """The run test and the level's Kalman step (module docstring, 2.): (on the level,
        a run was believed). ``grown``: the growth of the cloud's variance since the last fix,
        m² (its error's change between the fixes)."""
        phi = math.exp(-dt / self.tau_s) if self.tau_s > 0.0 else 0.0
        white = self.white_sigma_m**2
        if self.level is None or not math.isfinite(self.level_var):
            self.level, self.level_var = nu.copy(), var_fix * white / (var_fix + white)
            return True, False
        level = phi * self.level
        var = phi**2 * self.level_var + var_fix * (1.0 - phi**2)
        y = nu - level
        # the cloud's own error is common to consecutive innovations: S holds its change
        # between the two fixes (the motion noise), not all of P
        s = (var + white + grown) * np.eye(2)
        if _maha_sq(y, s) <= self.gamma:
            gain = var / (var + white)
            self.level, self.level_var = level + gain * y, var * (1.0 - gain)
            self.run_since_ns = None
            return True, False
        if self.run_since_ns is None:
            self.run_since_ns = stamp
        if (stamp - self.run_since_ns) * 1e-9 > self.run_max_s:  # a lasting change: believe it
            self.level, self.level_var = nu.copy(), white
            self.run_since_ns = None
            return True, True
        # the level is not updated during a run; its uncertainty grows with the time
        self.level, self.level_var = level, var
        return False, False


@functools.lru_cache(maxsize=8)
def _chi2_gate(prob: float, df: int) -> float:
    """χ²_df⁻¹(1 − prob), the gate of a test at level ``prob`` (cached: every fix is tested)."""
    return float(stats.chi2.isf(prob, df=df))


def _budgeted(
    budget: float | None, var: float, dt: float, *, tau_s: float, cloud_var: float, scale: float
) -> tuple[float, float]:
    """(the information available to a new measurement of variance ``var``, the σ it weighs
    with): the ``budget`` left after the last one that weighed (None: full), refilled by the
    error's decorrelation over ``dt`` seconds, 1/(2τ) of one measurement per second (τ ≤ 0:
    white, full at once), at most one measurement's 1/var, and at least what brings a cloud of
    variance ``cloud_var`` to one measurement's (module docstring, 3.); σ = scale/√budget."""
    full = 1.0 / var
    refill = dt * full / (2 * tau_s) if tau_s > 0.0 else full
    have = full if budget is None else min(budget + refill, full)
    have = max(have, full - 1.0 / cloud_var)
    return have, scale / math.sqrt(max(have, full * 1e-9))


def _maha_sq(v: FloatArray, s: FloatArray) -> float:
    """vᵀ S⁻¹ v for (2,) v and a (2, 2) S (∞ if S is singular)."""
    a, b, c = float(s[0, 0]), float(s[0, 1]), float(s[1, 1])
    det = a * c - b * b
    if not det > 0.0:
        return math.inf
    x, y = float(v[0]), float(v[1])
    return (c * x * x - 2.0 * b * x * y + a * y * y) / det
