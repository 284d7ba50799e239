"""Landmark detection by the configured sensors (spec §4): the heart of the simulator.

For every sensor of the vehicle config, cycles run at its rate with a random phase; the
*measurement* time of cycle k is t0 + phase + k/rate and its *reception* stamp — what a logger
writes, what the drive carries — is that plus the sensor's latency plus a small jitter. At the
measurement time the true pose places the sensor; map landmarks near its FOV are fetched from a
k-d tree of the map (one query for a whole block of cycles), moved into VRF and tested against
the FOV polygon, and each one inside is detected with

    P = P_D(sensor, kind) · f(r / r_max) · weather · wear

(see :class:`~lbl.simulation.params.SensorSimParams`). Parked cars hide what lies behind them
(:mod:`lbl.simulation.occlusion`).

* **PO** is detected when its point is in the FOV and not hidden.
* **DL**: with ``partial_dash = drop`` (default) a dash is detected only when both ends are in
  the FOV and neither end nor its midpoint is hidden — detectors report whole dashes; with
  ``clip`` the dash is clipped to the FOV (Liang–Barsky against the convex polygon) and reported
  if at least ``dash_min_length_m`` remains. One DL per visible dash.
* **PL**: solid lines are resampled (``pl_sample_m``), cut to the runs near each cycle's FOV and
  clipped with shapely to the FOV minus the cars' shadows: every visible piece of at least
  ``pl_min_length_m`` is one candidate detection, reported with vertices every
  ``pl_vertex_spacing_m``.

Reported points are in the sensor's SRF, as a sensor outputs them: VRF → SRF through the
inverse of the mounting — of the *real* mounting, which differs from the configured one by a
small yaw calibration error drawn per drive — plus a constant per-sensor offset and the
error-model noise, sampled from the covariance :func:`lbl.error_models.sensor_covariance` gives
at the point (times the weather's noise factor). False detections come from
:mod:`lbl.simulation.clutter`.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lbl.config import SensorConfig
from lbl.error_models import sensor_covariance
from lbl.frames import FloatArray, se2_apply, se2_apply_inverse, se2_compose
from lbl.landmarks import IntArray, Kind, LandmarkMap
from lbl.markings import arc_length, points_at
from lbl.simulation.occlusion import ParkedCars, segments_hit_cars, shadow_polygons
from lbl.simulation.params import SensorSimParams, WeatherEffect
from lbl.simulation.trajectory import Trajectory

BoolArray = NDArray[np.bool_]

__all__ = ["KindRows", "SensorRun", "SensorWorld", "prepare_world", "simulate_sensor"]

_BLOCK = 4000
_DEFAULT_WIDTH_M = 0.12
_DEFAULT_DIAMETER_M = 0.10


# --------------------------------------------------------------------------------------------
# The world, prepared once per drive


@dataclass(frozen=True, eq=False)
class SensorWorld:
    """The map prepared for detection: point sets, k-d trees, wear factors, parked cars.

    Attributes:
        lmap: the ground-truth map (ENU).
        po_xy: (N, 2) pole positions.
        dl_ends: (M, 2, 2) dash ends.
        pl_xy: (S, 2) solid lines resampled every ``pl_sample_m``; ``pl_line`` (S,) their line.
        wear: per kind, (rows,) detection factor (1 or ``worn_factor``).
        cars: parked cars.
    """

    lmap: LandmarkMap
    po_xy: FloatArray
    dl_ends: FloatArray
    dl_reach_m: float
    pl_xy: FloatArray
    pl_line: IntArray
    wear: dict[Kind, FloatArray]
    cars: ParkedCars
    trees: dict[str, cKDTree] = field(default_factory=dict)


def _resample_lines(lmap: LandmarkMap, step: float) -> tuple[FloatArray, IntArray]:
    t = lmap[Kind.PL]
    xs, ids = [], []
    for i in range(len(t)):
        v = t.vertices(i)
        acc = arc_length(v)
        n = max(2, int(np.ceil(acc[-1] / step)) + 1)
        s = np.union1d(np.linspace(0.0, acc[-1], n), acc)
        xs.append(points_at(v, s))
        ids.append(np.full(s.shape[0], i, dtype=np.int64))
    if not xs:
        return np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
    return np.concatenate(xs), np.concatenate(ids)


def prepare_world(
    lmap: LandmarkMap, cars: ParkedCars, p: SensorSimParams, rng: np.random.Generator
) -> SensorWorld:
    """Index a map for detection and draw which landmarks are worn."""
    po = lmap[Kind.PO].xy.copy()
    dl = lmap[Kind.DL].ends.copy()
    pl_xy, pl_line = _resample_lines(lmap, p.pl_sample_m)
    wear = {k: np.where(rng.random(len(lmap[k])) < p.worn_share, p.worn_factor, 1.0) for k in Kind}
    reach = float(np.max(np.hypot(*(dl[:, 1] - dl[:, 0]).T)) / 2.0) if dl.shape[0] else 0.0
    trees = {
        "PO": cKDTree(po) if po.shape[0] else cKDTree(np.zeros((0, 2))),
        "DL": cKDTree(dl.mean(axis=1)) if dl.shape[0] else cKDTree(np.zeros((0, 2))),
        "PL": cKDTree(pl_xy) if pl_xy.shape[0] else cKDTree(np.zeros((0, 2))),
        "cars": cKDTree(cars.centre_enu) if len(cars) else cKDTree(np.zeros((0, 2))),
    }
    return SensorWorld(lmap, po, dl, reach, pl_xy, pl_line, wear, cars, trees)


# --------------------------------------------------------------------------------------------
# Results


@dataclass
class KindRows:
    """Detections of one kind by one sensor, ragged like a LandmarkTable.

    Attributes:
        cycle: (M,) cycle index of each detection.
        counts: (M,) vertices per detection.
        xy_srf: (P, 2) vertices in the sensor frame, metres.
        subtype, length, width, diameter, height: (M,) attributes.
        truth: (M,) map row of the landmark (−1 = false detection).
        ghost: (M,) ghost id of a persistent false detection (−1 = none).
    """

    cycle: IntArray
    counts: IntArray
    xy_srf: FloatArray
    subtype: NDArray[np.str_]
    length: FloatArray
    width: FloatArray
    diameter: FloatArray
    height: FloatArray
    truth: IntArray
    ghost: IntArray

    @classmethod
    def empty(cls) -> KindRows:
        """No rows."""
        z = np.zeros(0)
        zi = np.zeros(0, dtype=np.int64)
        return cls(zi, zi, np.zeros((0, 2)), np.zeros(0, dtype=np.str_), z, z, z, z, zi, zi)

    @staticmethod
    def concat(parts: list[KindRows]) -> KindRows:
        """Stack row sets."""
        if not parts:
            return KindRows.empty()
        names = (
            "cycle",
            "counts",
            "xy_srf",
            "subtype",
            "length",
            "width",
            "diameter",
            "height",
            "truth",
            "ghost",
        )
        return KindRows(**{n: np.concatenate([getattr(p, n) for p in parts]) for n in names})

    def __len__(self) -> int:
        return int(self.cycle.shape[0])


@dataclass
class SensorRun:
    """All output of one sensor: cycle stamps and detections per kind, plus what was drawn.

    Attributes:
        sensor: the sensor config.
        meas_t_ns: (C,) measurement times of the cycles.
        cycle_t_ns: (C,) reception stamps of the cycles.
        rows: detections per kind.
        frame: the sensor's real mounting: its yaw calibration error and constant offset.
        opportunities: per kind, the number of (cycle, landmark) pairs in view and not hidden.
        seen: per kind, (map rows,) in how many cycles each map landmark was in view and not
            hidden (for PL: any piece of it).
    """

    sensor: SensorConfig
    meas_t_ns: IntArray
    cycle_t_ns: IntArray
    rows: dict[Kind, KindRows]
    frame: SensorFrame
    opportunities: dict[Kind, int]
    seen: dict[Kind, IntArray]


# --------------------------------------------------------------------------------------------
# Frames of one sensor


@dataclass(frozen=True)
class SensorFrame:
    """How VRF road points become SRF readings for one sensor (nominal and real mounting)."""

    sensor: SensorConfig
    yaw_error_rad: float
    bias_srf: FloatArray

    @property
    def fov(self) -> FloatArray:
        """(K, 2) FOV polygon, VRF."""
        return self.sensor.fov_vrf

    @property
    def origin_vrf(self) -> FloatArray:
        """(2,) sensor position in VRF."""
        m = self.sensor.mounting
        return np.array([m.x, m.y])

    def vrf_to_srf(self, xy_vrf: FloatArray) -> FloatArray:
        """Road points VRF → the 2-D SRF reading the consumer's ``Mounting.srf_to_vrf`` inverts.

        With roll = pitch = 0 this is the SE(2) inverse of the mounting. Otherwise the consumer
        takes a 2-D reading as lying at z = −mount height in SRF; the reading is the solution
        of R[:2, :2]·(x, y) − z·R[:2, 2] + t = q. The real sensor is turned by the yaw error,
        so its reading is that point rotated back by it.
        """
        m = self.sensor.mounting
        if m.roll_deg == 0.0 and m.pitch_deg == 0.0:
            srf = se2_apply_inverse(m.pose_vrf, xy_vrf)
        else:
            r = m.matrix
            rhs = xy_vrf - np.array([m.x, m.y]) + m.z * r[:2, 2]
            srf = np.linalg.solve(r[:2, :2], rhs.T).T
        c, s = np.cos(-self.yaw_error_rad), np.sin(-self.yaw_error_rad)
        return np.column_stack([c * srf[:, 0] - s * srf[:, 1], s * srf[:, 0] + c * srf[:, 1]])

    def inside(self, xy_vrf: FloatArray) -> BoolArray:
        """(N,) whether VRF points lie in the convex FOV (border included)."""
        p = self.fov
        start, edge = np.roll(p, 1, axis=0), p - np.roll(p, 1, axis=0)
        ok = np.ones(xy_vrf.shape[0], dtype=bool)
        for k in range(p.shape[0]):
            rel = xy_vrf - start[k]
            ok &= edge[k, 0] * rel[:, 1] - edge[k, 1] * rel[:, 0] >= -1e-9
        return ok

    def clip(self, a: FloatArray, b: FloatArray) -> tuple[FloatArray, FloatArray, BoolArray]:
        """Clip segments a→b (VRF) to the FOV (Liang–Barsky on the convex polygon)."""
        p = self.fov
        start, edge = np.roll(p, 1, axis=0), p - np.roll(p, 1, axis=0)
        t0, t1 = np.zeros(a.shape[0]), np.ones(a.shape[0])
        d = b - a
        ok = np.ones(a.shape[0], dtype=bool)
        for k in range(p.shape[0]):
            n = np.array([-edge[k, 1], edge[k, 0]])  # inward normal (CCW polygon)
            num = (a - start[k]) @ n
            den = d @ n
            par = np.abs(den) < 1e-12
            ok &= ~par | (num >= 0)
            with np.errstate(divide="ignore", invalid="ignore"):
                t = -num / den
            t0 = np.where(~par & (den > 0), np.maximum(t0, t), t0)
            t1 = np.where(~par & (den < 0), np.minimum(t1, t), t1)
        ok &= t0 < t1
        return a + t0[:, None] * d, a + t1[:, None] * d, ok


def _p_d(sensor: SensorConfig, kind: Kind, sp: SensorSimParams) -> float:
    key = f"{sensor.name}/{kind.value}"
    base = sp.p_d_override.get(key, sensor.kinds[kind].sprt.p_d)
    return float(base) * sp.p_d_scale


def range_factor(
    r_m: FloatArray, r_max_m: float, curve: tuple[tuple[float, float], ...]
) -> FloatArray:
    """The distance factor f(r / r_max) of the detection probability (linear between knots)."""
    knots = np.array(curve, dtype=np.float64).reshape(-1, 2)
    order = np.argsort(knots[:, 0])
    return np.asarray(
        np.interp(r_m / max(r_max_m, 1e-9), knots[order, 0], knots[order, 1]), dtype=np.float64
    )


# --------------------------------------------------------------------------------------------
# Noise


def noisy_readings(
    frame: SensorFrame, xy_vrf: FloatArray, noise: float, rng: np.random.Generator
) -> FloatArray:
    """SRF readings of true VRF points: real mounting, bias, and error-model noise × ``noise``."""
    srf = frame.vrf_to_srf(xy_vrf) + frame.bias_srf
    if srf.shape[0] == 0:
        return srf
    cov = sensor_covariance(frame.sensor, srf) * noise**2
    a, b, c = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    l11 = np.sqrt(np.maximum(a, 0.0))
    l21 = np.where(l11 > 0, b / np.maximum(l11, 1e-300), 0.0)
    l22 = np.sqrt(np.maximum(c - l21**2, 0.0))
    z = rng.standard_normal((srf.shape[0], 2))
    return np.column_stack([srf[:, 0] + l11 * z[:, 0], srf[:, 1] + l21 * z[:, 0] + l22 * z[:, 1]])


# --------------------------------------------------------------------------------------------
# One block of cycles


@dataclass(frozen=True)
class _Block:
    first: int  # index of the first cycle of the block
    pose: FloatArray  # (B, 3) true poses at measurement time
    sensor_enu: FloatArray  # (B, 2) sensor positions
    centre_enu: FloatArray  # (B, 2) FOV circle centres
    car_pairs: tuple[IntArray, IntArray]  # (cycle in block, car) sorted by cycle
    tree: cKDTree  # of centre_enu


def _pairs(tree_a: cKDTree, tree_b: cKDTree, r: float) -> tuple[IntArray, IntArray]:
    if tree_a.n == 0 or tree_b.n == 0:
        z = np.zeros(0, dtype=np.int64)
        return z, z
    m = tree_a.sparse_distance_matrix(tree_b, r, output_type="ndarray")
    i, j = m["i"].astype(np.int64), m["j"].astype(np.int64)
    order = np.lexsort((j, i))
    return i[order], j[order]


def _hidden(block: _Block, cyc: IntArray, pt_enu: FloatArray, cars: ParkedCars) -> BoolArray:
    """Whether points (of cycles ``cyc`` of the block) are hidden by a parked car."""
    out = np.zeros(cyc.shape[0], dtype=bool)
    ci, car = block.car_pairs
    if ci.size == 0 or cyc.size == 0:
        return out
    nb = block.pose.shape[0]
    counts = np.bincount(ci, minlength=nb)
    start = np.concatenate([[0], np.cumsum(counts)])
    k = counts[cyc]
    if not k.any():
        return out
    rep = np.repeat(np.arange(cyc.shape[0]), k)
    within = np.arange(rep.shape[0]) - np.repeat(np.cumsum(k) - k, k)
    pair = start[cyc[rep]] + within
    hit = segments_hit_cars(block.sensor_enu[cyc[rep]], pt_enu[rep], car[pair], cars)
    out[np.unique(rep[hit])] = True
    return out


class _Sim:
    """Simulation of one sensor over the whole trajectory."""

    def __init__(
        self,
        frame: SensorFrame,
        world: SensorWorld,
        sp: SensorSimParams,
        effect: WeatherEffect,
        rng: np.random.Generator,
    ) -> None:
        self.frame, self.world, self.sp, self.effect, self.rng = frame, world, sp, effect, rng
        fov = frame.fov
        self.centre_vrf = fov.mean(axis=0)
        self.radius = float(np.max(np.hypot(*(fov - self.centre_vrf).T)))
        self.r_max = float(np.max(np.hypot(*(fov - frame.origin_vrf).T)))
        self.opportunities: dict[Kind, int] = {k: 0 for k in Kind}
        self.seen: dict[Kind, IntArray] = {
            k: np.zeros(len(world.lmap[k]), dtype=np.int64) for k in Kind
        }

    def _count(self, kind: Kind, rows: IntArray) -> None:
        """Book (cycle, landmark) pairs in view and not hidden (``rows``: map rows)."""
        self.opportunities[kind] += int(rows.shape[0])
        self.seen[kind] += np.bincount(rows, minlength=self.seen[kind].shape[0])

    def prob(self, kind: Kind, r: FloatArray, wear: FloatArray) -> FloatArray:
        p = _p_d(self.frame.sensor, kind, self.sp) * self.effect.p_d_factor
        return np.clip(p * range_factor(r, self.r_max, self.sp.range_curve) * wear, 0.0, 1.0)

    def block(self, first: int, pose: FloatArray) -> _Block:
        m = self.frame.sensor.mounting
        sensor = se2_apply(pose, np.array([m.x, m.y]))
        centre = se2_apply(pose, self.centre_vrf)
        cars = self.world.cars
        tree = cKDTree(centre)
        ci, car = _pairs(tree, self.world.trees["cars"], self.radius + cars.radius_m)
        return _Block(first, pose, sensor, centre, (ci, car), tree)

    # ---- PO ----------------------------------------------------------------------------

    def po(self, b: _Block, tree: cKDTree) -> KindRows:
        cyc, j = _pairs(tree, self.world.trees["PO"], self.radius)
        pts = self.world.po_xy[j]
        vrf = se2_apply_inverse(b.pose[cyc], pts)
        ok = self.frame.inside(vrf)
        cyc, j, pts, vrf = cyc[ok], j[ok], pts[ok], vrf[ok]
        ok = ~_hidden(b, cyc, pts, self.world.cars)
        cyc, j, vrf = cyc[ok], j[ok], vrf[ok]
        self._count(Kind.PO, j)
        r = np.hypot(*(vrf - self.frame.origin_vrf).T)
        hit = self.rng.random(cyc.shape[0]) < self.prob(Kind.PO, r, self.world.wear[Kind.PO][j])
        cyc, j, vrf = cyc[hit], j[hit], vrf[hit]
        xy = noisy_readings(
            self.frame, vrf, self.sp.noise_scale * self.effect.noise_factor, self.rng
        )
        t = self.world.lmap[Kind.PO]
        dia = np.nan_to_num(t.diameter[j], nan=_DEFAULT_DIAMETER_M)
        dia = np.maximum(dia + self.rng.standard_normal(j.shape[0]) * self.sp.size_sigma_m, 0.01)
        n = j.shape[0]
        return KindRows(
            b.first + cyc,
            np.ones(n, dtype=np.int64),
            xy,
            t.subtype[j].astype(np.str_),
            np.full(n, np.nan),
            np.full(n, np.nan),
            dia,
            np.full(n, np.nan),
            j,
            np.full(n, -1, dtype=np.int64),
        )

    # ---- DL ----------------------------------------------------------------------------

    def dl(self, b: _Block, tree: cKDTree) -> KindRows:
        cyc, j = _pairs(tree, self.world.trees["DL"], self.radius + self.world.dl_reach_m)
        ends = self.world.dl_ends[j]
        a = se2_apply_inverse(b.pose[cyc], ends[:, 0])
        e = se2_apply_inverse(b.pose[cyc], ends[:, 1])
        if self.sp.partial_dash == "drop":
            ok = self.frame.inside(a) & self.frame.inside(e)
        else:
            a, e, ok = self.frame.clip(a, e)
            ok &= np.hypot(*(e - a).T) >= self.sp.dash_min_length_m
        cyc, j, a, e = cyc[ok], j[ok], a[ok], e[ok]
        pose = b.pose[cyc]
        mid = (a + e) / 2.0
        hidden = np.zeros(cyc.shape[0], dtype=bool)
        for q in (a, e, mid):
            hidden |= _hidden(b, cyc, se2_apply(pose, q), self.world.cars)
        cyc, j, a, e, mid = cyc[~hidden], j[~hidden], a[~hidden], e[~hidden], mid[~hidden]
        self._count(Kind.DL, j)
        r = np.hypot(*(mid - self.frame.origin_vrf).T)
        hit = self.rng.random(cyc.shape[0]) < self.prob(Kind.DL, r, self.world.wear[Kind.DL][j])
        cyc, j, a, e = cyc[hit], j[hit], a[hit], e[hit]
        near_first = np.hypot(*(a - self.frame.origin_vrf).T) <= np.hypot(
            *(e - self.frame.origin_vrf).T
        )
        p1 = np.where(near_first[:, None], a, e)
        p2 = np.where(near_first[:, None], e, a)
        pts = np.stack([p1, p2], axis=1).reshape(-1, 2)
        xy = noisy_readings(
            self.frame, pts, self.sp.noise_scale * self.effect.noise_factor, self.rng
        )
        n = j.shape[0]
        t = self.world.lmap[Kind.DL]
        width = np.nan_to_num(t.width[j], nan=_DEFAULT_WIDTH_M)
        width = np.maximum(width + self.rng.standard_normal(n) * self.sp.size_sigma_m, 0.02)
        ends_xy = xy.reshape(n, 2, 2)
        length = np.hypot(*(ends_xy[:, 1] - ends_xy[:, 0]).T)
        return KindRows(
            b.first + cyc,
            np.full(n, 2, dtype=np.int64),
            xy,
            t.subtype[j].astype(np.str_),
            length,
            width,
            np.full(n, np.nan),
            np.full(n, np.nan),
            j,
            np.full(n, -1, dtype=np.int64),
        )

    # ---- PL ----------------------------------------------------------------------------

    def _visible(self, b: _Block) -> NDArray[np.object_]:
        """(B,) shapely polygons: each cycle's FOV in ENU minus the shadows of parked cars."""
        fov = self.frame.fov
        nb = b.pose.shape[0]
        ring = se2_apply(b.pose[:, None, :], fov[None, :, :])
        vis = np.asarray(shapely.polygons(ring), dtype=object)
        ci, car = b.car_pairs
        if ci.size:
            reach = self.radius * 2.0 + 50.0
            shadows = shadow_polygons(b.sensor_enu[ci], car, self.world.cars, reach)
            counts = np.bincount(ci, minlength=nb)
            rank = np.arange(ci.shape[0]) - np.repeat(np.cumsum(counts) - counts, counts)
            for r in range(int(rank.max()) + 1):
                sel = rank == r
                vis[ci[sel]] = shapely.difference(vis[ci[sel]], shadows[sel])
        return vis

    def pl(self, b: _Block, tree: cKDTree) -> KindRows:
        w = self.world
        step = self.sp.pl_sample_m
        cyc, j = _pairs(tree, w.trees["PL"], self.radius + 2.0 * step)
        if cyc.size == 0:
            return KindRows.empty()
        line = w.pl_line[j]
        new = np.ones(cyc.shape[0], dtype=bool)
        new[1:] = (cyc[1:] != cyc[:-1]) | (j[1:] != j[:-1] + 1) | (line[1:] != line[:-1])
        first = np.flatnonzero(new)
        last = np.concatenate([first[1:], [cyc.shape[0]]]) - 1
        # extend every run by one sample at each end (same line) so clipping is exact
        lo = np.where(
            (j[first] > 0) & (w.pl_line[np.maximum(j[first] - 1, 0)] == line[first]),
            j[first] - 1,
            j[first],
        )
        hi_ok = (j[last] + 1 < w.pl_line.shape[0]) & (
            w.pl_line[np.minimum(j[last] + 1, w.pl_line.shape[0] - 1)] == line[last]
        )
        hi = np.where(hi_ok, j[last] + 1, j[last])
        counts = hi - lo + 1
        keep = counts >= 2
        lo, counts, run_cyc, run_line = lo[keep], counts[keep], cyc[first][keep], line[first][keep]
        if lo.size == 0:
            return KindRows.empty()
        idx = np.repeat(lo - np.concatenate([[0], np.cumsum(counts)[:-1]]), counts) + np.arange(
            counts.sum()
        )
        geoms = shapely.linestrings(w.pl_xy[idx], indices=np.repeat(np.arange(lo.shape[0]), counts))
        vis = self._visible(b)
        clipped = shapely.line_merge(shapely.intersection(geoms, vis[run_cyc]))
        parts, src = shapely.get_parts(clipped, return_index=True)
        lengths = shapely.length(parts)
        ok = (shapely.get_type_id(parts) == 1) & (lengths >= self.sp.pl_min_length_m)
        parts, src, lengths = parts[ok], src[ok], lengths[ok]
        pcyc, pline = run_cyc[src], run_line[src]
        self._count(Kind.PL, np.unique(np.column_stack([pcyc, pline]), axis=0)[:, 1])
        mids = shapely.get_coordinates(shapely.line_interpolate_point(parts, 0.5, normalized=True))
        r = np.hypot(*(se2_apply_inverse(b.pose[pcyc], mids) - self.frame.origin_vrf).T)
        hit = self.rng.random(parts.shape[0]) < self.prob(Kind.PL, r, w.wear[Kind.PL][pline])
        parts, pcyc, pline, lengths = parts[hit], pcyc[hit], pline[hit], lengths[hit]
        nv = np.maximum(2, np.ceil(lengths / self.sp.pl_vertex_spacing_m).astype(np.int64) + 1)
        rep = np.repeat(np.arange(parts.shape[0]), nv)
        frac = (np.arange(nv.sum()) - np.repeat(np.cumsum(nv) - nv, nv)) / np.repeat(nv - 1, nv)
        pts_enu = shapely.get_coordinates(
            shapely.line_interpolate_point(parts[rep], frac, normalized=True)
        )
        vrf = se2_apply_inverse(b.pose[pcyc][rep], pts_enu)
        xy = noisy_readings(
            self.frame, vrf, self.sp.noise_scale * self.effect.noise_factor, self.rng
        )
        n = parts.shape[0]
        t = w.lmap[Kind.PL]
        width = np.nan_to_num(t.width[pline], nan=_DEFAULT_WIDTH_M)
        width = np.maximum(width + self.rng.standard_normal(n) * self.sp.size_sigma_m, 0.02)
        same = rep[1:] == rep[:-1]
        seg = np.hypot(*np.diff(xy, axis=0).T)[same]
        length = np.asarray(np.bincount(rep[1:][same], weights=seg, minlength=n), dtype=np.float64)
        return KindRows(
            b.first + pcyc,
            nv,
            xy,
            t.subtype[pline].astype(np.str_),
            length,
            width,
            np.full(n, np.nan),
            np.full(n, np.nan),
            pline,
            np.full(n, -1, dtype=np.int64),
        )


def cycle_times(
    sensor: SensorConfig, traj: Trajectory, jitter_s: float, rng: np.random.Generator
) -> tuple[IntArray, IntArray]:
    """Measurement times and reception stamps of a sensor's cycles over a trajectory.

    The first cycle falls at a random phase within one period of the trajectory start; the
    reception stamp adds the latency and a uniform [0, ``jitter_s``] delay (kept below half a
    period, so stamps stay strictly increasing).
    """
    period = round(1e9 / sensor.rate_hz)
    phase = int(rng.integers(0, period))
    meas = np.arange(traj.t_ns[0] + phase, traj.t_ns[-1] + 1, period, dtype=np.int64)
    jit = min(jitter_s * 1e9, period / 2.0 - 1.0)
    delay = np.round(rng.uniform(0.0, max(jit, 0.0), meas.shape[0])).astype(np.int64)
    return meas, meas + sensor.latency_ns + delay


def simulate_sensor(
    sensor: SensorConfig,
    world: SensorWorld,
    traj: Trajectory,
    sp: SensorSimParams,
    effect: WeatherEffect,
    *,
    rng: np.random.Generator,
    progress: Callable[[int], None] | None = None,
) -> SensorRun:
    """All cycles and true-landmark detections of one sensor (clutter is added separately).

    Args:
        sensor: the sensor config.
        world: the prepared map.
        traj: the true trajectory.
        sp: detection parameters.
        effect: the weather's effect on this sensor.
        rng: random generator.
        progress: called with the number of cycles done after each block.
    """
    bias = rng.standard_normal(2) * sp.bias_sigma_m
    yaw_err = float(np.radians(rng.standard_normal() * sp.mount_yaw_sigma_deg))
    frame = SensorFrame(sensor, yaw_err, bias)
    meas, stamps = cycle_times(sensor, traj, sp.stamp_jitter_s, rng)
    sim = _Sim(frame, world, sp, effect, rng)
    poses = traj.at(meas)
    parts: dict[Kind, list[KindRows]] = {k: [] for k in Kind}
    handlers = {Kind.PO: sim.po, Kind.DL: sim.dl, Kind.PL: sim.pl}
    for first in range(0, meas.shape[0], _BLOCK):
        b = sim.block(first, poses[first : first + _BLOCK])
        for kind in Kind:
            if sensor.observes(kind):
                parts[kind].append(handlers[kind](b, b.tree))
        if progress is not None:
            progress(b.pose.shape[0])
    rows = {k: KindRows.concat(v) for k, v in parts.items()}
    return SensorRun(sensor, meas, stamps, rows, frame, dict(sim.opportunities), sim.seen)


def sensor_pose_enu(pose_enu: FloatArray, sensor: SensorConfig) -> FloatArray:
    """(N, 3) nominal sensor poses in ENU for vehicle poses (N, 3)."""
    return se2_compose(pose_enu, sensor.mounting.pose_vrf)
