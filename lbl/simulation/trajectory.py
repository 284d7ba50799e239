"""The driver model: lane keeping with lateral wander and a speed profile → a timed trajectory.

From a :class:`~lbl.simulation.route.RoutePath`:

1. resample the lane centre every ``spacing_m`` and smooth it (Gaussian, ``smoothing_m``);
2. add a lateral wander d(s): an Ornstein–Uhlenbeck process *in arc length* (stationary σ
   ``lateral_sigma_m``, correlation length ``lateral_length_m``), drawn at knots a sixth of the
   correlation length apart and joined by a cubic spline so that the heading stays smooth;
   softly limited (tanh) to ``lateral_max_m`` and to the room the lane leaves beside the car;
3. speed cap = min(speed factor × limit, √(a_lat/|κ|)), zero at the start, the end (the front
   bumper at the route's end) and the chosen stop lines (the front bumper ``stop_setback_m``
   before the line);
4. forward pass with the acceleration limit, backward pass with the braking limit;
5. time from speed (constant acceleration between grid points), standstills inserted at the
   zeros (start, stops, end), sampled exactly at the reference rate.

The result is the ground truth every motion source and sensor of the simulator derives from.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d, maximum_filter1d

from lbl.errors import LblError
from lbl.frames import FloatArray
from lbl.landmarks import IntArray
from lbl.markings import arc_length, points_at
from lbl.simulation.params import RouteParams
from lbl.simulation.route import RoutePath

BoolArray = NDArray[np.bool_]

__all__ = ["Trajectory", "plan_trajectory"]


@dataclass(frozen=True, eq=False)
class Trajectory:
    """The true motion of the car (VRF origin = rear-axle centre), sampled regularly.

    Attributes:
        t_ns: (N,) int64 stamps, regular.
        pose_enu: (N, 3) x, y metres ENU and yaw radians (CCW from east).
        speed_mps: (N,) speed along the path, m/s (≥ 0).
        yaw_rate_rps: (N,) yaw rate, rad/s.
        s_m: (N,) distance driven, metres.
        urban: (N,) inside a built-up area.
        mapped: (N,) on a mapped stretch (False on connectors).
        lateral_m: (N,) lateral wander from the lane centre, metres (positive left).
        stops: (K, 2) start time (s since the first sample) and duration (s) of standstills.
    """

    t_ns: IntArray
    pose_enu: FloatArray
    speed_mps: FloatArray
    yaw_rate_rps: FloatArray
    s_m: FloatArray
    urban: BoolArray
    mapped: BoolArray
    lateral_m: FloatArray
    stops: FloatArray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def duration_s(self) -> float:
        """Seconds from the first to the last sample."""
        return float(self.t_ns[-1] - self.t_ns[0]) / 1e9

    def at(self, t_ns: IntArray) -> FloatArray:
        """(M, 3) true poses at arbitrary stamps (linear in position, shortest arc in yaw;
        clamped to the ends)."""
        from lbl.frames import se2_interpolate

        t = (np.asarray(t_ns, dtype=np.int64) - self.t_ns[0]).astype(np.float64)
        return se2_interpolate(t, (self.t_ns - self.t_ns[0]).astype(np.float64), self.pose_enu)


@dataclass(frozen=True)
class _Grid:
    s: FloatArray  # centre arc length
    centre: FloatArray
    normal: FloatArray
    limit: FloatArray
    urban: BoolArray
    mapped: BoolArray
    half_width: FloatArray


def _grid(path: RoutePath, p: RouteParams) -> _Grid:
    acc = arc_length(path.xy_enu)
    n = max(3, int(np.ceil(acc[-1] / p.spacing_m)) + 1)
    s = np.linspace(0.0, acc[-1], n)
    centre = points_at(path.xy_enu, s)
    sigma = p.smoothing_m / (s[1] - s[0])
    if sigma > 0.0:
        centre = gaussian_filter1d(centre, sigma, axis=0, mode="nearest")
    d = np.gradient(centre, axis=0)
    normal = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(*d.T), 1e-12)[:, None]
    idx = np.clip(np.searchsorted(acc, s, side="right") - 1, 0, acc.shape[0] - 1)
    default = np.where(path.urban[idx], p.urban_limit_kmh, p.rural_limit_kmh) / 3.6
    limit = np.where(np.isfinite(path.speed_limit_mps[idx]), path.speed_limit_mps[idx], default)
    hw = gaussian_filter1d(np.interp(s, acc, path.half_width_m), max(sigma, 1.0), mode="nearest")
    return _Grid(s, centre, normal, limit, path.urban[idx], path.mapped[idx], hw)


def _trim(grid: _Grid, front_m: float) -> _Grid:
    """Drop the last ``front_m`` of the grid: the car stops with its front bumper, not its rear
    axle, at the end of the route (a route ends at the map's border)."""
    if grid.s[-1] < 3.0 * front_m:
        return grid
    k = int(np.searchsorted(grid.s, grid.s[-1] - front_m, side="right"))
    return _Grid(
        *(
            getattr(grid, f)[:k]
            for f in ("s", "centre", "normal", "limit", "urban", "mapped", "half_width")
        )
    )


def _wander(grid: _Grid, p: RouteParams, rng: np.random.Generator) -> FloatArray:
    """Lateral offset d(s), metres, along the grid."""
    length = float(grid.s[-1])
    if p.lateral_sigma_m == 0.0:
        return np.zeros(grid.s.shape[0])
    step = max(p.lateral_length_m / 6.0, 1.0)
    k = int(np.ceil(length / step)) + 1
    knots = np.arange(k + 1) * step
    phi = np.exp(-step / p.lateral_length_m)
    e = rng.standard_normal(k + 1)
    d = np.empty(k + 1)
    d[0] = p.lateral_sigma_m * e[0]
    scale = p.lateral_sigma_m * np.sqrt(1.0 - phi * phi)
    for i in range(1, k + 1):
        d[i] = phi * d[i - 1] + scale * e[i]
    raw = CubicSpline(knots, d)(grid.s)
    room = np.clip(grid.half_width - p.car_half_width_m - 0.1, 0.05, p.lateral_max_m)
    return np.asarray(room * np.tanh(raw / room), dtype=np.float64)


def _speed_cap(kappa: FloatArray, grid: _Grid, p: RouteParams) -> FloatArray:
    v = p.speed_factor * grid.limit
    v_curve = np.sqrt(p.lateral_accel_mps2 / np.maximum(np.abs(kappa), 1e-9))
    return np.asarray(np.minimum(v, v_curve), dtype=np.float64)


def _passes(cap: FloatArray, ds: FloatArray, p: RouteParams) -> FloatArray:
    """Forward (acceleration) and backward (braking) limited speed profile."""
    v = cap.copy()
    for i in range(1, v.shape[0]):
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2.0 * p.accel_mps2 * ds[i - 1]))
    for i in range(v.shape[0] - 2, -1, -1):
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2.0 * p.decel_mps2 * ds[i]))
    return v


def _stops(
    stop_s: FloatArray, grid: _Grid, p: RouteParams, rng: np.random.Generator
) -> list[tuple[int, float]]:
    """Grid indices and durations of the stops at stop lines."""
    out: list[tuple[int, float]] = []
    back = p.front_overhang_m + p.stop_setback_m
    last = -np.inf
    for s_line in np.sort(stop_s):
        take = rng.random() < p.stop_probability
        dwell = float(rng.uniform(*p.stop_dwell_s))
        s_stop = s_line - back
        if not take or s_stop < 10.0 or s_stop > grid.s[-1] - 10.0 or s_stop - last < 10.0:
            continue
        out.append((int(np.argmin(np.abs(grid.s - s_stop))), dwell))
        last = s_stop
    return out


def _knots(
    s: FloatArray, v: FloatArray, dwell: dict[int, float]
) -> tuple[FloatArray, FloatArray, FloatArray, list[tuple[float, float]]]:
    """Times, distances and speeds of the grid points, with standstills inserted.

    Between two grid points the acceleration is constant (v² is linear in s), so the time of a
    cell is 2·Δs/(v_i + v_{i+1}); a standstill of ``dwell[i]`` seconds at point i duplicates
    the point (same distance, zero speed) ``dwell[i]`` later.
    """
    dt = 2.0 * np.diff(s) / np.maximum(v[:-1] + v[1:], 1e-9)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    t_list, s_list, v_list, stops = [], [], [], []
    shift = 0.0
    for i in range(t.shape[0]):
        t_list.append(t[i] + shift)
        s_list.append(s[i])
        v_list.append(v[i])
        if dwell.get(i, 0.0) > 0.0:
            stops.append((t[i] + shift, dwell[i]))
            shift += dwell[i]
            t_list.append(t[i] + shift)
            s_list.append(s[i])
            v_list.append(v[i])
    return np.array(t_list), np.array(s_list), np.array(v_list), stops


def _sample(
    tk: FloatArray, sk: FloatArray, vk: FloatArray, t: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Distance and speed at times ``t`` under constant acceleration between knots."""
    i = np.clip(np.searchsorted(tk, t, side="right") - 1, 0, tk.shape[0] - 2)
    span = np.maximum(tk[i + 1] - tk[i], 1e-12)
    acc = (vk[i + 1] - vk[i]) / span
    tau = np.clip(t - tk[i], 0.0, span)
    dist = sk[i] + vk[i] * tau + 0.5 * acc * tau * tau
    return np.minimum(dist, sk[i + 1]), np.maximum(vk[i] + acc * tau, 0.0)


def plan_trajectory(
    path: RoutePath,
    stop_s: FloatArray,
    params: RouteParams,
    rng: np.random.Generator,
    *,
    t0_ns: int,
    rate_hz: float,
) -> Trajectory:
    """Drive a route path: lane keeping, speed profile, stops; sampled at ``rate_hz``.

    Args:
        path: the lane-centre path.
        stop_s: (K,) arc lengths along ``path.xy_enu`` of the stop lines it crosses, metres.
        params: driver-model parameters.
        rng: random generator (lateral wander, stop decisions and durations).
        t0_ns: stamp of the first sample, nanoseconds.
        rate_hz: sample rate (the reference rate).

    Returns:
        The true trajectory.
    """
    if path.length_m < 5.0:
        raise LblError(f"the route is only {path.length_m:.1f} m long; nothing to drive")
    grid = _trim(_grid(path, params), params.front_overhang_m)
    lateral = _wander(grid, params, rng)
    pos = grid.centre + grid.normal * lateral[:, None]
    d = np.gradient(pos, axis=0)
    big_s = arc_length(pos)
    ds = np.maximum(np.diff(big_s), 1e-9)
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    kappa = np.gradient(yaw) / np.maximum(np.gradient(big_s), 1e-9)
    # the curve limit uses the largest curvature within ±2 m, so no sample exceeds a_lat
    reach = max(1, round(2.0 / params.spacing_m))
    cap = _speed_cap(maximum_filter1d(np.abs(kappa), 2 * reach + 1), grid, params)
    stops = _stops(stop_s, grid, params, rng)
    zero = [(0, params.start_standstill_s), *stops, (cap.shape[0] - 1, params.end_standstill_s)]
    for i, _dwell in zero:
        cap[i] = 0.0
    v = _passes(cap, ds, params)
    tk, sk, vk, stop_rows = _knots(big_s, np.asarray(v, dtype=np.float64), dict(zero))
    period_ns = round(1e9 / rate_hz)
    n = int(np.floor(tk[-1] * 1e9 / period_ns)) + 1
    t_s = np.asarray(np.arange(n) * (period_ns / 1e9), dtype=np.float64)
    s_t, speed = _sample(tk, sk, vk, t_s)
    s_t = np.clip(s_t, 0.0, big_s[-1])
    idx = np.clip(np.searchsorted(big_s, s_t, side="right") - 1, 0, big_s.shape[0] - 1)
    xy = np.column_stack([np.interp(s_t, big_s, pos[:, 0]), np.interp(s_t, big_s, pos[:, 1])])
    yaw_t = np.interp(s_t, big_s, yaw)
    yaw_rate = np.gradient(yaw_t, t_s) if n > 1 else np.zeros(n)
    return Trajectory(
        t_ns=(t0_ns + np.arange(n, dtype=np.int64) * period_ns).astype(np.int64),
        pose_enu=np.column_stack([xy, np.mod(yaw_t + np.pi, 2 * np.pi) - np.pi]),
        speed_mps=speed,
        yaw_rate_rps=yaw_rate,
        s_m=s_t,
        urban=grid.urban[idx],
        mapped=grid.mapped[idx],
        lateral_m=np.interp(s_t, big_s, lateral),
        stops=np.array(stop_rows, dtype=np.float64).reshape(-1, 2),
    )


def retime_track(
    t_ns: IntArray, xy_enu: FloatArray, *, rate_hz: float, t0_ns: int | None = None
) -> Trajectory:
    """A trajectory that replays a recorded track's own timing (``--keep-timing``).

    Positions are interpolated linearly at ``rate_hz``; yaw and speed come from a lightly
    smoothed finite difference of the positions (yaw held while the car stands).

    Args:
        t_ns: (N,) strictly increasing stamps of the track.
        xy_enu: (N, 2) positions, metres ENU.
        rate_hz: output rate.
        t0_ns: stamp of the first output sample (default: the track's first stamp).
    """
    t = np.asarray(t_ns, dtype=np.int64)
    if t.shape[0] < 2 or np.any(np.diff(t) <= 0):
        raise LblError("a track to replay needs ≥ 2 strictly increasing stamps")
    period_ns = round(1e9 / rate_hz)
    n = int((t[-1] - t[0]) // period_ns) + 1
    tq = t[0] + np.arange(n, dtype=np.int64) * period_ns
    rel = (t - t[0]).astype(np.float64)
    relq = (tq - t[0]).astype(np.float64)
    x = CubicSpline(rel, xy_enu[:, 0])(relq)
    y = CubicSpline(rel, xy_enu[:, 1])(relq)
    dt = period_ns / 1e9
    sig = max(1.0, 0.1 / dt)
    vx = gaussian_filter1d(np.gradient(x, dt), sig, mode="nearest")
    vy = gaussian_filter1d(np.gradient(y, dt), sig, mode="nearest")
    speed = np.hypot(vx, vy)
    yaw = np.arctan2(vy, vx)
    moving = speed > 0.3
    if not moving.any():
        raise LblError("the track does not move")
    idx = np.where(moving, np.arange(n), 0)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(moving))
    idx[: first + 1] = first
    yaw = np.unwrap(yaw[idx])
    yaw_rate = np.gradient(yaw, dt)
    s = np.concatenate([[0.0], np.cumsum(np.hypot(np.diff(x), np.diff(y)))])
    shift = 0 if t0_ns is None else t0_ns - int(tq[0])
    return Trajectory(
        t_ns=(tq + shift).astype(np.int64),
        pose_enu=np.column_stack([x, y, np.mod(yaw + np.pi, 2 * np.pi) - np.pi]),
        speed_mps=speed,
        yaw_rate_rps=yaw_rate,
        s_m=s,
        urban=np.ones(n, dtype=bool),
        mapped=np.ones(n, dtype=bool),
        lateral_m=np.zeros(n),
        stops=np.zeros((0, 2)),
    )
