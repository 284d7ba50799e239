"""The motion buffer of the TFM (spec §6): poses over time, answered by SE(2) interpolation.

One buffer holds the *odometry-like* motion the tracks are kept in (ego-motion in OCCS, or the
reference in ENU when mapping), another the *global* pose (reference or GNSS in ENU) used to place
landmarks on the earth.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from lbl.errors import InputError
from lbl.frames import FloatArray, se2_interpolate, wrap_angle, wrap_angle_scalar
from lbl.landmarks import IntArray


def _centred_rate(
    t_ns: FloatArray, cumulative: FloatArray, at_ns: FloatArray, window_ns: int
) -> FloatArray:
    """(K,) the change per second of a quantity ``cumulative`` (N,) given at the stamps
    ``t_ns`` (N,), over a window of ``window_ns`` centred on each of ``at_ns`` (K,) and cut to
    the stamps' span, linearly interpolated."""
    half = window_ns / 2.0
    lo, hi = np.maximum(at_ns - half, t_ns[0]), np.minimum(at_ns + half, t_ns[-1])
    change = np.interp(hi, t_ns, cumulative) - np.interp(lo, t_ns, cumulative)
    return np.asarray(change / (np.maximum(hi - lo, 1.0) * 1e-9), dtype=np.float64)


@dataclass(frozen=True, eq=False)
class MotionBuffer:
    """Poses at stamps, interpolated on demand.

    Attributes:
        t_ns: (N,) int64 strictly increasing stamps.
        poses: (N, 3) x, y metres and yaw radians in the buffer's frame.
        frame: name of that frame (``occs`` or ``enu``), for messages.
    """

    t_ns: IntArray
    poses: FloatArray
    frame: str = "occs"
    _t: FloatArray = field(init=False, repr=False)
    _s: FloatArray = field(init=False, repr=False)
    _turn: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.t_ns.shape[0] == 0:
            raise InputError(f"motion buffer ({self.frame}) is empty")
        if self.poses.shape != (self.t_ns.shape[0], 3):
            raise InputError(f"motion buffer ({self.frame}): poses must be (N, 3)")
        if np.any(np.diff(self.t_ns) <= 0):
            raise InputError(f"motion buffer ({self.frame}): stamps not strictly increasing")
        # cumulative path length and absolute turn, for the motion-step noise Q
        step = np.hypot(*np.diff(self.poses[:, :2], axis=0).T)
        turn = np.abs(wrap_angle(np.diff(self.poses[:, 2])))
        object.__setattr__(self, "_s", np.concatenate([[0.0], np.cumsum(step)]))
        object.__setattr__(self, "_turn", np.concatenate([[0.0], np.cumsum(turn)]))
        object.__setattr__(self, "_t", self.t_ns.astype(np.float64))

    @property
    def start_ns(self) -> int:
        """First stamp."""
        return int(self.t_ns[0])

    @property
    def end_ns(self) -> int:
        """Last stamp."""
        return int(self.t_ns[-1])

    def covers(self, t_ns: ArrayLike) -> NDArray[np.bool_]:
        """Whether each stamp lies within the buffer's time span."""
        t = np.asarray(t_ns)
        return np.asarray((t >= self.t_ns[0]) & (t <= self.t_ns[-1]))

    def pose_at(self, t_ns: ArrayLike) -> FloatArray:
        """Interpolated poses (…, 3) at stamps (…,); clamped at the ends."""
        return se2_interpolate(np.asarray(t_ns, dtype=np.float64), self._t, self.poses)

    def relative(self, t_from_ns: int, t_to_ns: int) -> FloatArray:
        """The motion (3,) from the pose at ``t_from`` to the pose at ``t_to``, in the earlier
        vehicle frame (so that ``T_to⁻¹ · T_from`` moves points, spec §2).

        :meth:`pose_at` and :func:`~lbl.frames.se2_relative` on two scalars, in plain floats
        (called several times per particle-filter step)."""
        return np.array(self.relative_of(t_from_ns, t_to_ns))

    def relative_of(self, t_from_ns: int, t_to_ns: int) -> tuple[float, float, float]:
        """:meth:`relative` as plain floats (dx, dy metres, dψ radians)."""
        ax, ay, ayaw = self.pose_of(float(t_from_ns))
        bx, by, byaw = self.pose_of(float(t_to_ns))
        c, s = math.cos(ayaw), math.sin(ayaw)
        dx, dy = bx - ax, by - ay
        return c * dx + s * dy, -s * dx + c * dy, wrap_angle_scalar(byaw - ayaw)

    def pose_of(self, t_ns: float) -> tuple[float, float, float]:
        """:meth:`pose_at` of one stamp, in plain floats."""
        t, ts, ps = float(t_ns), self._t, self.poses
        if ts.shape[0] == 1:
            return float(ps[0, 0]), float(ps[0, 1]), float(ps[0, 2])
        i = min(max(int(np.searchsorted(ts, t, side="right")) - 1, 0), ts.shape[0] - 2)
        t0, t1 = float(ts[i]), float(ts[i + 1])
        w = min(max((t - t0) / (t1 - t0), 0.0), 1.0)
        x0, y0, yaw0 = ps[i].tolist()
        x1, y1, yaw1 = ps[i + 1].tolist()
        yaw = wrap_angle_scalar(yaw0 + w * wrap_angle_scalar(yaw1 - yaw0))
        return x0 + w * (x1 - x0), y0 + w * (y1 - y0), yaw

    def path_length(self, t_ns: ArrayLike) -> FloatArray:
        """Cumulative distance travelled (metres) at each stamp, linearly interpolated."""
        return np.asarray(np.interp(np.asarray(t_ns, dtype=np.float64), self._t, self._s))

    def turn_angle(self, t_ns: ArrayLike) -> FloatArray:
        """Cumulative absolute heading change (radians) at each stamp."""
        return np.asarray(np.interp(np.asarray(t_ns, dtype=np.float64), self._t, self._turn))

    def speed_at(self, t_ns: ArrayLike, window_ns: int = 200_000_000) -> FloatArray:
        """Speed (m/s) at stamps from the path length over a centred window."""
        return _centred_rate(self._t, self._s, np.asarray(t_ns, dtype=np.float64), window_ns)

    def speed_of(self, t_ns: float, window_ns: int = 200_000_000) -> float:
        """:meth:`speed_at` of one stamp, in plain floats (the same result bit for bit).

        Args:
            t_ns: the stamp, nanoseconds.
            window_ns: length of the centred window, nanoseconds.

        Returns:
            The speed, m/s.
        """
        t, half = float(t_ns), window_ns / 2.0
        lo, hi = max(t - half, float(self._t[0])), min(t + half, float(self._t[-1]))
        s_lo, s_hi = np.interp((lo, hi), self._t, self._s).tolist()
        return float((s_hi - s_lo) / (max(hi - lo, 1.0) * 1e-9))


#: Slower than this a car stands (the particle filter's default standstill speed), m/s …
STANDSTILL_MPS = 0.1
#: … over a centred window of this many nanoseconds at least (two odometry intervals at least).
STANDSTILL_WINDOW_NS = 200_000_000


def without_standstill_turns(
    ego: MotionBuffer, standstill_mps: float = STANDSTILL_MPS
) -> MotionBuffer:
    """The odometry without the heading changes of a car that stands.

    A car turns only as it rolls: while it stands (slower than ``standstill_mps`` over
    :data:`STANDSTILL_WINDOW_NS`) what a gyro integrates is its bias and noise — a bias of
    0.15 °/s turns a car that waits 20 s at a crossing by 3°, and a cloud turned 3° explains no
    pole 20 m ahead when it drives on. This is the zero-angular-rate update of inertial
    navigation. The displacements after a corrected stamp are turned with the heading, so the
    car still drives straight ahead in its own frame. A turn faster than the largest gyro bias
    believed (:data:`YAW_BIAS_MAX_DPS`, over the same window) is kept: a log's car may turn on
    the spot — lbl's own simulator turns its cars at zero speed at the ends of the Karlsruhe
    routes (26° in half a second), and held, the cloud drove on 58° wrong. (A bound on the
    heading change per metre while moving, a car's smallest turning radius, would be right for
    a car but not for every log: lbl's own simulator turns its cars on the spot at the end of a
    lap.)

    A car standing for half a second at 10 Hz while its gyro turns it by 0.001 rad a stamp
    (0.6 °/s: a bias) is held; one turning 0.1 rad a stamp (57 °/s: on the spot) is not:

    >>> t = np.arange(6) * 100_000_000
    >>> still = MotionBuffer(t, np.column_stack([np.zeros((6, 2)), 0.001 * np.arange(6)]))
    >>> without_standstill_turns(still, 0.1).poses[:, 2].round(4).tolist()
    [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]
    >>> pivot = MotionBuffer(t, np.column_stack([np.zeros((6, 2)), 0.1 * np.arange(6)]))
    >>> without_standstill_turns(pivot, 0.1).poses[:, 2].round(3).tolist()
    [0.0, 0.1, 0.2, 0.3, 0.4, 0.5]
    """
    p = ego.poses
    if p.shape[0] < 2:
        return ego
    dpsi = wrap_angle(np.diff(p[:, 2]))
    # what a standing car's gyro integrates is its bias and noise: a turn faster than any bias
    # is believed (a log's car may turn on the spot: lbl's simulator does at a route's end)
    mid, window_ns = _steps(ego)
    yaw = p[0, 2] + np.concatenate([[0.0], np.cumsum(dpsi)])
    rate = _centred_rate(ego.t_ns.astype(np.float64), yaw, mid, window_ns)
    speed = ego.speed_at(mid, window_ns)
    still = (speed < standstill_mps) & (np.abs(rate) <= math.radians(YAW_BIAS_MAX_DPS))
    fixed = np.where(still, 0.0, dpsi)
    if np.array_equal(fixed, dpsi):
        return ego
    return turned(ego, np.concatenate([[0.0], np.cumsum(fixed - dpsi)]))


def _steps(ego: MotionBuffer) -> tuple[FloatArray, int]:
    """(M − 1,) the middle of every step of the odometry, nanoseconds, and the window of the
    standstill test around it (:data:`STANDSTILL_WINDOW_NS`, two intervals at least): speeds
    over a few stamps, so that positions held at a lower rate than the heading, or rounded, do
    not make a moving car stand still between them."""
    mid = (ego.t_ns[:-1] + np.diff(ego.t_ns) // 2).astype(np.float64)
    return mid, max(STANDSTILL_WINDOW_NS, int(2 * np.median(np.diff(ego.t_ns))))


def moving_time_s(ego: MotionBuffer, standstill_mps: float = STANDSTILL_MPS) -> FloatArray:
    """(M,) the time driven up to every stamp, seconds: the steps where the car stands (as
    :func:`without_standstill_turns` tells it) do not count."""
    if ego.t_ns.shape[0] < 2:
        return np.zeros(ego.t_ns.shape[0])
    dt = np.diff(ego.t_ns) * 1e-9
    moving = ego.speed_at(*_steps(ego)) >= standstill_mps
    return np.concatenate([[0.0], np.cumsum(np.where(moving, dt, 0.0))])


def turned(ego: MotionBuffer, corr_rad: ArrayLike) -> MotionBuffer:
    """The odometry with ``corr_rad`` (M,) added to its heading at every stamp and each
    displacement turned by the correction at its start: the car drives the same steps in its
    own frame, along the corrected heading.

    >>> t = np.arange(3) * 100_000_000
    >>> straight = MotionBuffer(t, np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]]))
    >>> turned(straight, [0.0, math.pi / 2, math.pi / 2]).poses.round(3).tolist()
    [[0.0, 0.0, 0.0], [1.0, 0.0, 1.571], [1.0, 1.0, 1.571]]
    """
    p = ego.poses
    corr = np.asarray(corr_rad, dtype=np.float64)
    d = np.diff(p[:, :2], axis=0)
    c, s = np.cos(corr[:-1]), np.sin(corr[:-1])
    d = np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])
    xy = p[0, :2] + np.concatenate([[[0.0, 0.0]], np.cumsum(d, axis=0)])
    return MotionBuffer(ego.t_ns.copy(), np.column_stack([xy, p[:, 2] + corr]), frame=ego.frame)


#: The yaw-rate bias of the odometry (:func:`yaw_rate_bias`) is the slope of the angle between
#: the GNSS's direction of travel and the odometry's over this much driving, seconds: a chord's
#: angle carries degrees of noise from a single-point receiver (its error's change over the
#: chord), independent every few seconds — over 300 s the slope is good to ~0.005 °/s, while a
#: gyro's bias wanders by a few thousandths of a degree per second over minutes.
YAW_BIAS_WINDOW_S = 300.0
#: … estimated every this many seconds driven (and interpolated between), from the medians of
#: bins this long (seconds driven), where the window spans this much at least.
YAW_BIAS_EVERY_S = 10.0
YAW_BIAS_BIN_S = 2.0
YAW_BIAS_MIN_SPAN_S = 120.0
#: A bin's angles are taken about the median of this many bins before it (unwrapped).
YAW_BIAS_REF_BINS = 5
#: An estimate counts only if its 95 % interval is this narrow (half width, degrees per second):
#: the residual bias of a calibrated gyro, which the particle filter's own drift estimate
#: learns from the landmarks (:class:`lbl.localisation.YawDrift`); a wider one would add more
#: error than it takes away.
YAW_BIAS_MAX_HALF_WIDTH_DPS = 0.03
#: Larger estimates are not believed, degrees per second (an uncalibrated MEMS gyro: < 0.5 °/s).
YAW_BIAS_MAX_DPS = 1.0


def yaw_rate_bias(
    moving_s: ArrayLike, offset_rad: ArrayLike, valid: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """The odometry's yaw-rate bias over a drive, from the angle between an independent
    direction of travel (GNSS chords or a receiver's heading) and the odometry's.

    That angle changes only as the odometry's heading drifts: its slope over time driven is
    minus the gyro's bias. Per window of :data:`YAW_BIAS_WINDOW_S` around every estimate
    (shifted to lie inside the drive at its ends), the angles are reduced to the medians of
    :data:`YAW_BIAS_BIN_S` bins and the slope is their Theil–Sen line's, robust to the chords
    across a multipath jump's edges (up to 29 % of the bins). Estimates whose
    95 % interval is wider than :data:`YAW_BIAS_MAX_HALF_WIDTH_DPS`, or larger than
    :data:`YAW_BIAS_MAX_DPS`, do not count; between and beyond the others the nearest holds.

    Args:
        moving_s: (N,) time driven at each angle, seconds, non-decreasing.
        offset_rad: (N,) the angle, independent direction minus odometry direction, radians.
        valid: (N,) which angles are known.

    Returns:
        ``(at_s, bias_rps)``: (K,) times driven of the estimates and (K,) the bias there,
        rad/s (the odometry turns by that much too fast); K = 0 without any estimate.
    """
    m = np.asarray(moving_s, dtype=np.float64)
    ok = np.asarray(valid, dtype=bool) & np.isfinite(np.asarray(offset_rad, dtype=np.float64))
    m, a = m[ok], np.asarray(offset_rad, dtype=np.float64)[ok]
    empty = (np.zeros(0), np.zeros(0))
    if m.size < 2 or m[-1] - m[0] < YAW_BIAS_MIN_SPAN_S:
        return empty
    x, y = _bin_medians(m, a)
    half = 0.5 * YAW_BIAS_WINDOW_S
    centres = np.arange(x[0], x[-1] + YAW_BIAS_EVERY_S, YAW_BIAS_EVERY_S)
    at, bias = [], []
    for c in centres.tolist():
        lo = min(max(c - half, x[0]), max(x[-1] - YAW_BIAS_WINDOW_S, x[0]))
        i = int(np.searchsorted(x, lo, side="left"))
        j = int(np.searchsorted(x, lo + YAW_BIAS_WINDOW_S, side="right"))
        if j - i < 3 or x[j - 1] - x[i] < YAW_BIAS_MIN_SPAN_S:
            continue
        slope, _, low, high = stats.theilslopes(y[i:j], x[i:j], alpha=0.95)
        narrow = 0.5 * (high - low) <= math.radians(YAW_BIAS_MAX_HALF_WIDTH_DPS)
        if narrow and abs(slope) <= math.radians(YAW_BIAS_MAX_DPS):
            at.append(c)
            bias.append(-slope)
    if not at:
        return empty
    return np.array(at), np.array(bias)


def _bin_medians(m: FloatArray, a: FloatArray) -> tuple[FloatArray, FloatArray]:
    """(B,) bin centres and (B,) the median angle of every :data:`YAW_BIAS_BIN_S` bin of time
    driven that holds angles, unwrapped along the bins (angles wrap; one bin's are within
    degrees of each other but for outliers, which the median ignores; whole bins of outliers
    do not move the reference of the next)."""
    b = np.floor((m - m[0]) / YAW_BIAS_BIN_S).astype(np.int64)
    starts = np.flatnonzero(np.concatenate([[True], np.diff(b) > 0]))
    ends = np.append(starts[1:], b.size)
    med: list[float] = []
    for s, e in zip(starts.tolist(), ends.tolist(), strict=True):
        # taken about the median of the last bins, unwrapped: about one angle of the bin's own,
        # an outlier splits the others across ±π and their median with them
        ref = float(np.median(med[-YAW_BIAS_REF_BINS:])) if med else float(a[s])
        med.append(ref + float(np.median(wrap_angle(a[s:e] - ref))))
    centres = m[0] + (b[starts] + 0.5) * YAW_BIAS_BIN_S
    return centres, np.array(med)


def without_yaw_rate_bias(
    ego: MotionBuffer, moving: FloatArray, at_s: FloatArray, bias_rps: FloatArray
) -> MotionBuffer:
    """The odometry with a yaw-rate bias taken out: the heading turned back by the bias
    integrated over the time driven (``moving`` (M,), seconds, at the buffer's stamps; the bias
    interpolated between the estimates ``at_s``, the nearest held beyond them)."""
    if at_s.size == 0 or ego.t_ns.shape[0] < 2:
        return ego
    mid = 0.5 * (moving[1:] + moving[:-1])
    step = np.interp(mid, at_s, bias_rps) * np.diff(moving)
    return turned(ego, -np.concatenate([[0.0], np.cumsum(step)]))
