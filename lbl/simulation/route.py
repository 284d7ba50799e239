"""Routes as lane-centre paths: from lanes, from a track, joined, reversed; their stop lines.

A :class:`RoutePath` is the line the car means to follow (the centre of its lane, in driving
direction) with per-vertex attributes: speed limit, urban flag, lane half width, whether the
stretch is *mapped* (False on connectors that join lane sequences not connected by lanes), and
the lateral offset to the lane of the opposite direction (for ``--reverse`` on tracks). The
driver model in :mod:`lbl.simulation.trajectory` turns it into a timed trajectory.

**Connectors** (:func:`join_paths`) are cubic Hermite curves from the end pose of one path to the
start pose of the next (tangent length max(gap, 20 m), so a dead end becomes a U-turn loop).
They are honest gaps: the car keeps driving, GNSS and odometry keep running, and the sensors see
whatever the map holds there — usually nothing, since connectors run where the map has no lanes.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
import shapely
from numpy.typing import NDArray

from lbl.errors import LblError
from lbl.frames import FloatArray
from lbl.geometry import project_onto_polyline
from lbl.landmarks import Kind, LandmarkMap
from lbl.markings import arc_length, as_polyline, points_at
from lbl.simulation.lanes import LaneGraph, LaneRoute

BoolArray = NDArray[np.bool_]

__all__ = [
    "RoutePath",
    "join_paths",
    "path_from_lanes",
    "path_from_track",
    "stop_line_positions",
]

_CONNECTOR_TANGENT_M = 20.0


@dataclass(frozen=True, eq=False)
class RoutePath:
    """The lane-centre line a route follows, in driving direction.

    Attributes:
        xy_enu: (N, 2) vertices, metres ENU, N ≥ 2.
        speed_limit_mps: (N,) speed limit, m/s (NaN = use the urban/rural default).
        urban: (N,) inside a built-up area.
        half_width_m: (N,) half the lane width, metres.
        mapped: (N,) False on connectors that the map does not cover.
        opposite_offset_m: (N,) lateral offset (positive = left) from this lane's centre to the
            centre of the lane of the opposite direction, metres; NaN where unknown.
    """

    xy_enu: FloatArray
    speed_limit_mps: FloatArray
    urban: BoolArray
    half_width_m: FloatArray
    mapped: BoolArray
    opposite_offset_m: FloatArray

    def __post_init__(self) -> None:
        n = self.xy_enu.shape[0]
        if n < 2 or self.xy_enu.shape != (n, 2):
            raise LblError(f"a route path needs (N ≥ 2, 2) vertices, got {self.xy_enu.shape}")
        for name in ("speed_limit_mps", "urban", "half_width_m", "mapped", "opposite_offset_m"):
            if getattr(self, name).shape != (n,):
                raise LblError(f"route path: column {name} does not have one value per vertex")
        if not np.all(np.isfinite(self.xy_enu)):
            raise LblError("route path has non-finite coordinates")

    @property
    def length_m(self) -> float:
        """Length along the vertices, metres."""
        return float(arc_length(self.xy_enu)[-1])

    @classmethod
    def build(
        cls,
        xy_enu: FloatArray,
        *,
        speed_limit_mps: float | FloatArray = np.nan,
        urban: bool | BoolArray = True,
        half_width_m: float | FloatArray = 1.75,
        mapped: bool | BoolArray = True,
        opposite_offset_m: float | FloatArray = np.nan,
    ) -> RoutePath:
        """A path with scalar attributes broadcast to every vertex."""
        xy = np.asarray(xy_enu, dtype=np.float64).reshape(-1, 2)
        n = xy.shape[0]

        def col(v: object, dtype: type) -> NDArray[np.generic]:
            return np.broadcast_to(np.asarray(v, dtype=dtype), (n,)).copy()

        return cls(
            xy_enu=xy,
            speed_limit_mps=col(speed_limit_mps, np.float64),  # type: ignore[arg-type]
            urban=col(urban, np.bool_),  # type: ignore[arg-type]
            half_width_m=col(half_width_m, np.float64),  # type: ignore[arg-type]
            mapped=col(mapped, np.bool_),  # type: ignore[arg-type]
            opposite_offset_m=col(opposite_offset_m, np.float64),  # type: ignore[arg-type]
        )

    def reversed_on_opposite_lane(self) -> RoutePath:
        """The same road driven the other way, on the lane of the opposite direction.

        Vertices are shifted by ``opposite_offset_m`` (where known; elsewhere the path is just
        reversed on itself) and their order reversed.

        Raises:
            LblError: the path knows no opposite lane anywhere.
        """
        off = np.nan_to_num(self.opposite_offset_m, nan=0.0)
        xy = self.xy_enu + _normals(self.xy_enu) * off[:, None]
        return RoutePath(
            xy_enu=xy[::-1].copy(),
            speed_limit_mps=self.speed_limit_mps[::-1].copy(),
            urban=self.urban[::-1].copy(),
            half_width_m=self.half_width_m[::-1].copy(),
            mapped=self.mapped[::-1].copy(),
            opposite_offset_m=self.opposite_offset_m[::-1].copy(),
        )

    def start_pose(self) -> FloatArray:
        """(3,) pose at the first vertex: position and heading of the first segment."""
        d = self.xy_enu[1] - self.xy_enu[0]
        return np.array([*self.xy_enu[0], np.arctan2(d[1], d[0])])

    def end_pose(self) -> FloatArray:
        """(3,) pose at the last vertex."""
        d = self.xy_enu[-1] - self.xy_enu[-2]
        return np.array([*self.xy_enu[-1], np.arctan2(d[1], d[0])])


def _normals(xy: FloatArray) -> FloatArray:
    d = np.gradient(xy, axis=0)
    norm = np.maximum(np.hypot(d[:, 0], d[:, 1]), 1e-12)
    return np.column_stack([-d[:, 1], d[:, 0]]) / norm[:, None]


_FIELDS = ("xy_enu", "speed_limit_mps", "urban", "half_width_m", "mapped", "opposite_offset_m")


def concat_paths(paths: Sequence[RoutePath]) -> RoutePath:
    """Concatenate paths whose ends meet (a repeated joint vertex is dropped)."""
    if not paths:
        raise LblError("no route to concatenate")
    cols: dict[str, list[NDArray[np.generic]]] = {f: [getattr(paths[0], f)] for f in _FIELDS}
    for prev, p in itertools.pairwise(paths):
        start = 1 if np.hypot(*(p.xy_enu[0] - prev.xy_enu[-1])) < 1e-6 else 0
        for f in _FIELDS:
            cols[f].append(getattr(p, f)[start:])
    cat = {f: np.concatenate(v) for f, v in cols.items()}
    xy = cat["xy_enu"]
    keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
    return RoutePath(**{f: v[keep] for f, v in cat.items()})


def connector(
    a: FloatArray,
    b: FloatArray,
    limit_mps: float,
    spacing_m: float = 1.0,
    *,
    mapped: bool = False,
    tangent_m: float = _CONNECTOR_TANGENT_M,
) -> RoutePath:
    """A cubic Hermite curve from pose ``a`` to pose ``b`` ((3,) x, y, yaw); unmapped unless
    ``mapped`` (a short bridge between two lanes of the map that do not quite meet)."""
    gap = float(np.hypot(*(b[:2] - a[:2])))
    m = max(gap, tangent_m)
    n = max(3, int(np.ceil(2.0 * max(gap, m) / spacing_m)))
    t = np.linspace(0.0, 1.0, n)[:, None]
    h00, h10 = 2 * t**3 - 3 * t**2 + 1, t**3 - 2 * t**2 + t
    h01, h11 = -2 * t**3 + 3 * t**2, t**3 - t**2
    ta = m * np.array([np.cos(a[2]), np.sin(a[2])])
    tb = m * np.array([np.cos(b[2]), np.sin(b[2])])
    xy = h00 * a[:2] + h10 * ta + h01 * b[:2] + h11 * tb
    return RoutePath.build(as_polyline(xy), speed_limit_mps=limit_mps, urban=False, mapped=mapped)


def join_paths(paths: Sequence[RoutePath], limit_mps: float, join_m: float = 0.5) -> RoutePath:
    """Concatenate paths, joining ends farther apart than ``join_m`` with unmapped connectors."""
    if not paths:
        raise LblError("no route to join")
    out: list[RoutePath] = [paths[0]]
    for p in paths[1:]:
        if np.hypot(*(p.xy_enu[0] - out[-1].xy_enu[-1])) > join_m:
            out.append(connector(out[-1].end_pose(), p.start_pose(), limit_mps))
        out.append(p)
    return concat_paths(out)


# --------------------------------------------------------------------------------------------
# From lanes


def _lane_piece(graph: LaneGraph, lane: int, s0: float, s1: float) -> RoutePath:
    c, hw = graph.centreline(lane), graph.half_width(lane)
    acc = arc_length(c)
    s0, s1 = float(np.clip(s0, 0.0, acc[-1])), float(np.clip(s1, 0.0, acc[-1]))
    inner = (acc > s0) & (acc < s1)
    s = np.concatenate([[s0], acc[inner], [s1]])
    xy = points_at(c, s)
    return RoutePath.build(
        xy,
        speed_limit_mps=float(graph.speed_limit_mps[lane]),
        urban=bool(graph.urban[lane]),
        half_width_m=np.interp(s, acc, hw),
    )


def _blend(graph: LaneGraph, a: int, b: int, s1: float, s2: float, *, step: float) -> RoutePath:
    """The lane change from lane a (between arc lengths s1 and s2 of a) to lane b."""
    ca, cb = graph.centreline(a), graph.centreline(b)
    u = np.linspace(s1, s2, max(3, int(np.ceil((s2 - s1) / step)) + 1))
    pa = points_at(ca, u)
    sb, pb, _d = project_onto_polyline(pa, cb)
    g = (u - s1) / max(s2 - s1, 1e-9)
    w = (g * g * (3.0 - 2.0 * g))[:, None]
    xy = (1.0 - w) * pa + w * pb
    hw_a = np.interp(u, arc_length(ca), graph.half_width(a))
    hw_b = np.interp(sb, arc_length(cb), graph.half_width(b))
    lim = np.fmin(graph.speed_limit_mps[a], graph.speed_limit_mps[b])
    return RoutePath.build(
        xy,
        speed_limit_mps=float(lim),
        urban=bool(graph.urban[a] or graph.urban[b]),
        half_width_m=(1.0 - w[:, 0]) * hw_a + w[:, 0] * hw_b,
    )


def path_from_lanes(
    graph: LaneGraph, route: LaneRoute, lane_change_m: float = 40.0, step_m: float = 1.0
) -> RoutePath:
    """The centre path of a lane route.

    Successive lanes are concatenated (where a successor's centreline does not start where its
    predecessor's ends, a short Hermite curve bridges the two); a lane change (lane j a
    neighbour, not a successor, of lane i) blends from i's centre to j's with a smoothstep over
    ``lane_change_m`` around the middle of what is left of lane i.

    Args:
        graph: the lanes.
        route: lanes in driving order, with optional start/end arc lengths.
        lane_change_m: length of a lane change, metres.
        step_m: vertex spacing of lane changes, metres.
    """
    lanes = route.lanes
    if not lanes:
        raise LblError("empty lane route")
    lengths = graph.lengths_m
    pieces: list[RoutePath] = []
    s_in = route.s_start_m or 0.0
    for a, b in itertools.pairwise(lanes):
        if graph.is_successor(a, b):
            pieces.append(_lane_piece(graph, a, s_in, float(lengths[a])))
            s_in = 0.0
            continue
        s_mid = (s_in + float(lengths[a])) / 2.0
        s1 = max(s_in, s_mid - lane_change_m / 2.0)
        s2 = min(float(lengths[a]), s_mid + lane_change_m / 2.0)
        if s1 > s_in:
            pieces.append(_lane_piece(graph, a, s_in, s1))
        pieces.append(_blend(graph, a, b, s1, s2, step=step_m))
        s_in = float(project_onto_polyline(pieces[-1].xy_enu[-1:], graph.centreline(b))[0][0])
    s_end = route.s_end_m if route.s_end_m is not None else float(lengths[lanes[-1]])
    if len(lanes) == 1 and s_end <= s_in:
        raise LblError("the route ends before it starts on its only lane")
    pieces.append(_lane_piece(graph, lanes[-1], s_in, s_end))
    out: list[RoutePath] = []
    for p in pieces:
        if p.xy_enu.shape[0] < 2 or arc_length(p.xy_enu)[-1] < 1e-3:
            continue
        if out and np.hypot(*(p.xy_enu[0] - out[-1].xy_enu[-1])) > 0.5:
            # lanes that the map joins but whose centrelines do not meet (a bound that runs
            # on beyond its partner): bridge them smoothly
            out.append(
                connector(
                    out[-1].end_pose(),
                    p.start_pose(),
                    float(p.speed_limit_mps[0]),
                    mapped=True,
                    tangent_m=0.0,
                )
            )
            out[-1] = replace(out[-1], urban=np.full(out[-1].urban.shape, bool(p.urban[0])))
        out.append(p)
    return concat_paths(out)


# --------------------------------------------------------------------------------------------
# From a track


def path_from_track(
    xy_enu: FloatArray,
    *,
    speed_limit_mps: FloatArray | None = None,
    urban: BoolArray | None = None,
    half_width_m: FloatArray | None = None,
    opposite_offset_m: FloatArray | None = None,
    min_step_m: float = 0.2,
) -> RoutePath:
    """A path along a recorded or generated track (a pose-track CSV, a drive's reference).

    Vertices closer than ``min_step_m`` to the previous kept one are dropped (a standing car
    logs the same place many times).
    """
    xy = np.asarray(xy_enu, dtype=np.float64).reshape(-1, 2)
    keep = np.zeros(xy.shape[0], dtype=bool)
    last = None
    for i, p in enumerate(xy):
        if last is None or np.hypot(*(p - last)) >= min_step_m:
            keep[i] = True
            last = p
    if keep.sum() < 2:
        raise LblError("the track does not move: fewer than two distinct positions")
    n = xy.shape[0]

    def col(v: NDArray[np.generic] | None, default: object, dtype: type) -> NDArray[np.generic]:
        arr: NDArray[np.generic] = (
            np.full(n, default, dtype=dtype) if v is None else np.asarray(v, dtype=dtype)
        )
        return arr[keep]

    return RoutePath(
        xy_enu=xy[keep],
        speed_limit_mps=col(speed_limit_mps, np.nan, np.float64),  # type: ignore[arg-type]
        urban=col(urban, True, np.bool_),  # type: ignore[arg-type]
        half_width_m=col(half_width_m, 1.75, np.float64),  # type: ignore[arg-type]
        mapped=np.ones(int(keep.sum()), dtype=bool),
        opposite_offset_m=col(opposite_offset_m, np.nan, np.float64),  # type: ignore[arg-type]
    )


# --------------------------------------------------------------------------------------------
# Stop lines


def stop_line_positions(
    path: RoutePath, lmap: LandmarkMap, min_angle_deg: float = 45.0
) -> FloatArray:
    """Arc lengths where the path crosses one of the map's stop lines (DL subtype ``stop``).

    A crossing counts only if the path crosses the line at ``min_angle_deg`` or steeper (a stop
    line of the neighbouring lane, which the path runs alongside, does not).

    Returns:
        (K,) increasing arc lengths along ``path.xy_enu``, metres.
    """
    t = lmap[Kind.DL]
    stops = np.flatnonzero(t.subtype == "stop")
    if stops.size == 0:
        return np.zeros(0)
    ends = t.ends[stops]
    line = shapely.LineString(path.xy_enu)
    segs = shapely.linestrings(ends)
    hits = shapely.intersection(line, segs)
    out: list[float] = []
    acc = arc_length(path.xy_enu)
    heading = np.arctan2(*np.gradient(path.xy_enu, axis=0).T[::-1])
    for k, geom in enumerate(hits):
        if geom.is_empty:
            continue
        pts = shapely.get_coordinates(geom)
        d = ends[k, 1] - ends[k, 0]
        a_line = np.arctan2(d[1], d[0])
        for p in pts:
            s = float(line.project(shapely.Point(p)))
            h = float(np.interp(s, acc, np.unwrap(heading)))
            ang = abs(np.degrees((h - a_line + np.pi / 2) % np.pi - np.pi / 2))
            if ang >= min_angle_deg:
                out.append(s)
    return np.unique(np.round(np.array(out, dtype=np.float64), 3))
