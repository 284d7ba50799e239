"""Parked cars along the roadside and what they hide from the sensors.

A car is a rectangle on the road (centre, heading, half length, half width). It hides a point
from a sensor if the sight line from the sensor to the point passes through the rectangle (or
the point lies under the car): cars are taller than every sensor's mounting, so their shadow on
the road reaches to infinity. For lines (solid markings) the visible region of a sensor cycle is
its FOV polygon minus the cars' shadow polygons (shapely).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely
from numpy.typing import NDArray

from lbl.frames import FloatArray
from lbl.landmarks import IntArray
from lbl.simulation.params import OcclusionParams
from lbl.simulation.trajectory import Trajectory

BoolArray = NDArray[np.bool_]

__all__ = ["ParkedCars", "park_cars", "segments_hit_cars", "shadow_polygons"]


@dataclass(frozen=True, eq=False)
class ParkedCars:
    """Rectangles: (C, 2) centres ENU, (C,) headings, half length and half width, metres."""

    centre_enu: FloatArray
    heading_rad: FloatArray
    half_length_m: float
    half_width_m: float

    def __len__(self) -> int:
        return int(self.centre_enu.shape[0])

    @property
    def radius_m(self) -> float:
        """Radius of the circle around a car."""
        return float(np.hypot(self.half_length_m, self.half_width_m))

    def corners_enu(self, index: IntArray | None = None) -> FloatArray:
        """(C, 4, 2) corners, counter-clockwise."""
        i = np.arange(len(self)) if index is None else np.asarray(index)
        c, h = self.centre_enu[i], self.heading_rad[i]
        u = np.stack([np.cos(h), np.sin(h)], axis=-1)
        v = np.stack([-np.sin(h), np.cos(h)], axis=-1)
        lx, ly = self.half_length_m, self.half_width_m
        signs = np.array([[1, -1], [1, 1], [-1, 1], [-1, -1]], dtype=np.float64)
        return np.asarray(
            c[:, None, :]
            + signs[None, :, :1] * lx * u[:, None, :]
            + signs[None, :, 1:] * ly * v[:, None, :],
            dtype=np.float64,
        )


def park_cars(
    traj: Trajectory,
    half_width_m: FloatArray,
    p: OcclusionParams,
    rng: np.random.Generator,
    keep_clear_s: FloatArray,
) -> ParkedCars:
    """Rows of parked cars along the driven path (mapped stretches only).

    Args:
        traj: the true trajectory (its lane centre = pose − lateral wander).
        half_width_m: (N,) lane half width at each trajectory sample, metres.
        p: occlusion parameters.
        rng: random generator.
        keep_clear_s: (K,) distances driven at which no car may stand within 15 m (stops).
    """
    s = traj.s_m
    total = float(s[-1])
    if total <= 0.0:
        return ParkedCars(np.zeros((0, 2)), np.zeros(0), p.car_length_m / 2, p.car_width_m / 2)
    grid = np.linspace(0.0, total, max(2, int(total // 5.0) + 1))
    idx = np.clip(np.searchsorted(s, grid), 0, s.shape[0] - 1)
    rate = np.where(traj.urban[idx], p.rows_per_km_urban, p.rows_per_km_rural) / 1000.0
    rate = np.where(traj.mapped[idx], rate, 0.0)
    peak = float(rate.max())
    if peak <= 0.0:
        return ParkedCars(np.zeros((0, 2)), np.zeros(0), p.car_length_m / 2, p.car_width_m / 2)
    cand = np.sort(rng.uniform(0.0, total, rng.poisson(peak * total)))
    rows = cand[rng.random(cand.shape[0]) < np.interp(cand, grid, rate) / peak]
    centres, heads = [], []
    for s0 in rows:
        k = int(rng.integers(int(p.cars_per_row[0]), int(p.cars_per_row[1]) + 1))
        left = rng.random() < p.left_share
        for j in range(k):
            sj = s0 + j * (p.car_length_m + p.car_gap_m)
            if sj > total or (keep_clear_s.size and np.min(np.abs(keep_clear_s - sj)) < 15.0):
                continue
            i = min(int(np.searchsorted(s, sj)), s.shape[0] - 1)
            x, y, yaw = traj.pose_enu[i]
            n = np.array([-np.sin(yaw), np.cos(yaw)])
            centre = np.array([x, y]) - n * traj.lateral_m[i]
            hw = float(half_width_m[i])
            off = hw + p.kerb_gap_m + p.car_width_m / 2
            off = 3.0 * hw + p.kerb_gap_m + p.car_width_m / 2 if left else -off
            centres.append(centre + n * off)
            heads.append(yaw)
    return ParkedCars(
        np.array(centres, dtype=np.float64).reshape(-1, 2),
        np.array(heads, dtype=np.float64),
        p.car_length_m / 2,
        p.car_width_m / 2,
    )


def segments_hit_cars(
    a_enu: FloatArray, b_enu: FloatArray, car: IntArray, cars: ParkedCars
) -> BoolArray:
    """Whether each segment a→b crosses (or ends inside) its car's rectangle (slab test).

    Args:
        a_enu: (M, 2) segment starts (the sensor), metres.
        b_enu: (M, 2) segment ends (the landmark point), metres.
        car: (M,) index of the car to test each segment against.
        cars: the cars.

    Returns:
        (M,) bool.
    """
    c, h = cars.centre_enu[car], cars.heading_rad[car]
    cs, sn = np.cos(h), np.sin(h)

    def local(p: FloatArray) -> FloatArray:
        d = p - c
        return np.column_stack([cs * d[:, 0] + sn * d[:, 1], -sn * d[:, 0] + cs * d[:, 1]])

    p0, p1 = local(a_enu), local(b_enu)
    d = p1 - p0
    half = np.array([cars.half_length_m, cars.half_width_m])
    tmin = np.zeros(car.shape[0])
    tmax = np.ones(car.shape[0])
    ok = np.ones(car.shape[0], dtype=bool)
    for ax in (0, 1):
        flat = np.abs(d[:, ax]) < 1e-12
        ok &= ~flat | (np.abs(p0[:, ax]) <= half[ax])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (-half[ax] - p0[:, ax]) / d[:, ax]
            t2 = (half[ax] - p0[:, ax]) / d[:, ax]
        lo, hi = np.minimum(t1, t2), np.maximum(t1, t2)
        tmin = np.where(flat, tmin, np.maximum(tmin, lo))
        tmax = np.where(flat, tmax, np.minimum(tmax, hi))
    return np.asarray(ok & (tmin <= tmax), dtype=bool)


def shadow_polygons(
    sensor_enu: FloatArray, car: IntArray, cars: ParkedCars, reach_m: float
) -> NDArray[np.object_]:
    """The road area each car hides from a sensor: the hull of the car and its corners pushed
    out to ``reach_m`` from the sensor.

    Args:
        sensor_enu: (M, 2) sensor positions, metres.
        car: (M,) car index per sensor position.
        cars: the cars.
        reach_m: how far the shadow is drawn, metres (beyond the FOV).

    Returns:
        (M,) shapely polygons.
    """
    corners = cars.corners_enu(car)
    ray = corners - sensor_enu[:, None, :]
    dist = np.maximum(np.hypot(ray[..., 0], ray[..., 1]), 1e-6)
    far = sensor_enu[:, None, :] + ray * (reach_m / dist)[..., None]
    pts = np.concatenate([corners, far], axis=1)
    return np.asarray(shapely.convex_hull(shapely.multipoints(pts)), dtype=object)
