"""Drivable lanes as a graph, and routing on it.

A :class:`LaneGraph` holds lane centrelines (ENU, driving direction), their half widths, speed
limits and the "urban" flag, plus two edge lists: *successors* (lane j continues where lane i
ends) and *neighbours* (a lane change from i to the parallel lane j is allowed). It is built by
``formats.lanelet2_lanes`` from a Lanelet2 map, or by :mod:`lbl.simulation.roads` from any map's
line markings. Routing uses scipy's sparse-graph shortest paths; the cost of an edge is the
length of the lane it enters (plus a penalty for lane changes).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components, dijkstra

from lbl.errors import LblError
from lbl.frames import FloatArray
from lbl.geometry import project_onto_polyline
from lbl.landmarks import IntArray

BoolArray = NDArray[np.bool_]

__all__ = ["LaneGraph", "LaneRoute", "route_all_patches", "route_longest", "route_waypoints"]


@dataclass(frozen=True, eq=False)
class LaneGraph:
    """Lanes with their successor and lane-change edges.

    Attributes:
        xy_enu: (P, 2) all centreline vertices, metres ENU, each lane in driving direction.
        offsets: (L + 1,) vertex offsets of lane i: ``xy_enu[offsets[i]:offsets[i+1]]``.
        half_width_m: (P,) half the lane width at each vertex, metres.
        speed_limit_mps: (L,) speed limit, m/s, NaN where the map gives none.
        urban: (L,) whether the lane lies in a built-up area.
        source_id: (L,) id of the map element the lane came from (lanelet id, …).
        reverse: (L,) whether the lane runs against its source's own direction (the second
            direction of a two-way lanelet).
        successors: (E, 2) lane i → lane j edges.
        neighbours: (K, 2) lane-change edges i → j.
    """

    xy_enu: FloatArray
    offsets: IntArray
    half_width_m: FloatArray
    speed_limit_mps: FloatArray
    urban: BoolArray
    source_id: IntArray
    reverse: BoolArray
    successors: IntArray
    neighbours: IntArray

    def __post_init__(self) -> None:
        n = self.offsets.shape[0] - 1
        if n < 0 or self.offsets[-1] != self.xy_enu.shape[0]:
            raise LblError("lane graph: offsets do not match the vertices")
        if np.any(np.diff(self.offsets) < 2):
            raise LblError("lane graph: every lane needs at least two vertices")
        for name in ("speed_limit_mps", "urban", "source_id", "reverse"):
            if getattr(self, name).shape != (n,):
                raise LblError(f"lane graph: column {name} does not have one value per lane")
        for name in ("successors", "neighbours"):
            e = getattr(self, name)
            if e.size and (e.ndim != 2 or e.shape[1] != 2 or e.min() < 0 or e.max() >= n):
                raise LblError(f"lane graph: {name} edges refer to unknown lanes")

    def __len__(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def centreline(self, i: int) -> FloatArray:
        """(n, 2) centreline of lane i, metres ENU."""
        return self.xy_enu[self.offsets[i] : self.offsets[i + 1]]

    def half_width(self, i: int) -> FloatArray:
        """(n,) half widths of lane i, metres."""
        return self.half_width_m[self.offsets[i] : self.offsets[i + 1]]

    @property
    def lengths_m(self) -> FloatArray:
        """(L,) lane lengths, metres."""
        seg = np.hypot(*np.diff(self.xy_enu, axis=0).T)
        seg = np.concatenate([seg, [0.0]])
        cum = np.concatenate([[0.0], np.cumsum(seg)])
        ends = self.offsets[1:] - 1
        return np.asarray(cum[ends] - cum[self.offsets[:-1]], dtype=np.float64)

    def is_successor(self, i: int, j: int) -> bool:
        """Whether lane j is a successor of lane i."""
        e = self.successors
        return bool(e.size and np.any((e[:, 0] == i) & (e[:, 1] == j)))

    def adjacency(self, lane_change_cost_m: float | None) -> csr_matrix:
        """Sparse (L, L) routing costs: the entered lane's length (+ a penalty for lane changes;
        ``None`` leaves lane changes out)."""
        n = len(self)
        lengths = np.maximum(self.lengths_m, 1e-3)
        nb = self.neighbours if lane_change_cost_m is not None else self.neighbours[:0]
        rows = np.concatenate([self.successors[:, 0], nb[:, 0]]).astype(np.int64)
        cols = np.concatenate([self.successors[:, 1], nb[:, 1]]).astype(np.int64)
        cost = lengths[cols]
        cost[self.successors.shape[0] :] += lane_change_cost_m or 0.0
        # duplicate (i, j) keep the cheapest: csr would add them up
        order = np.lexsort((cost, cols, rows))
        rows, cols, cost = rows[order], cols[order], cost[order]
        first = np.ones(rows.shape[0], dtype=bool)
        first[1:] = (rows[1:] != rows[:-1]) | (cols[1:] != cols[:-1])
        return csr_matrix((cost[first], (rows[first], cols[first])), shape=(n, n))

    def nearest_lane(
        self, xy_enu: FloatArray, heading_rad: float | None = None
    ) -> tuple[int, float, float]:
        """The lane whose centreline passes nearest a point (optionally: among the lanes that
        run within 60° of a heading there).

        Returns:
            ``(lane, s, distance)``: lane index (−1 if none qualifies), arc length of the foot
            point along it, metres, and the distance, metres.
        """
        best = (-1, 0.0, np.inf)
        for i in range(len(self)):
            c = self.centreline(i)
            s, _foot, d = project_onto_polyline(xy_enu.reshape(1, 2), c)
            if heading_rad is not None:
                acc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(c, axis=0).T))])
                k = min(int(np.searchsorted(acc, s[0])), c.shape[0] - 1)
                k = max(k, 1)
                h = np.arctan2(*(c[k] - c[k - 1])[::-1])
                if np.cos(h - heading_rad) < 0.5:
                    continue
            if abs(float(d[0])) < best[2]:
                best = (i, float(s[0]), abs(float(d[0])))
        return best


@dataclass(frozen=True)
class LaneRoute:
    """A sequence of lanes to drive, entered at ``s_start_m`` of the first and left at
    ``s_end_m`` of the last (None = the whole lane)."""

    lanes: tuple[int, ...]
    s_start_m: float | None = None
    s_end_m: float | None = None


def _path(pred: IntArray, a: int, b: int) -> list[int]:
    out = [b]
    while out[-1] != a:
        p = int(pred[out[-1]])
        if p < 0:
            raise LblError(f"no lane route from lane {a} to lane {b}")
        out.append(p)
    return out[::-1]


def _longest_in(graph: LaneGraph, nodes: IntArray, adj: csr_matrix) -> LaneRoute:
    dist, pred = dijkstra(adj, indices=nodes, return_predecessors=True)
    lengths = graph.lengths_m
    total = np.where(np.isfinite(dist), dist + lengths[nodes][:, None], -np.inf)
    k = int(np.argmax(total))
    ia, b = divmod(k, len(graph))
    a = int(nodes[ia])
    return LaneRoute(tuple(_path(pred[ia], a, b)))


def route_longest(graph: LaneGraph) -> LaneRoute:
    """The longest of all shortest lane routes of the graph (its "diameter"), without lane
    changes: a good default drive through a map, covering the most road without repeating any.
    """
    if len(graph) == 0:
        raise LblError("the map has no drivable lanes")
    return _longest_in(graph, np.arange(len(graph)), graph.adjacency(None))


def route_all_patches(graph: LaneGraph) -> list[LaneRoute]:
    """A tour over every lane of every patch: lane sequences to drive one after the other.

    Greedy coverage: start at an entry lane (no predecessor) of the longest patch; keep taking
    the uncovered successor that continues straightest; when none is left, drive the shortest
    lane route to the nearest uncovered lane of the same patch; when no uncovered lane can be
    reached by lanes (a dead end at the map border, the patch done), end the sequence and start
    the next one at the nearest uncovered lane — of the same patch if it has any, else of the
    next patch. Consecutive sequences are *not* connected by lanes: the caller joins them with
    unmapped connectors (:func:`lbl.simulation.route.join_paths`).

    Returns:
        The lane sequences in driving order; together they cover every lane.
    """
    if len(graph) == 0:
        raise LblError("the map has no drivable lanes")
    n = len(graph)
    succ = graph.adjacency(None)
    _nc, label = connected_components(graph.adjacency(0.0), directed=True, connection="weak")
    patch_len = np.asarray(np.bincount(label, weights=graph.lengths_m), dtype=np.float64)
    has_pred = np.zeros(n, dtype=bool)
    has_pred[graph.successors[:, 1]] = True
    covered = np.zeros(n, dtype=bool)
    starts = np.array([graph.centreline(i)[0] for i in range(n)])
    seqs: list[LaneRoute] = []
    cur: int | None = None
    while not covered.all():
        if cur is None:
            lane = _next_start(
                graph,
                starts,
                covered,
                has_pred=has_pred,
                label=label,
                patch_len=patch_len,
                seqs=seqs,
            )
        else:
            nxt = _extend(graph, succ, cur, covered)
            if nxt is None:
                cur = None
                continue
            lane = nxt
        if cur is None:
            seqs.append(LaneRoute((lane,)))
            covered[lane] = True
        else:
            _d, pred = dijkstra(succ, indices=cur, return_predecessors=True)
            path = _path(pred, cur, lane)[1:]
            covered[path] = True
            seqs[-1] = LaneRoute((*seqs[-1].lanes, *path))
        cur = lane
    return seqs


def _next_start(
    graph: LaneGraph,
    starts: FloatArray,
    covered: BoolArray,
    *,
    has_pred: BoolArray,
    label: IntArray,
    patch_len: FloatArray,
    seqs: list[LaneRoute],
) -> int:
    """Where a new lane sequence of the coverage tour begins."""
    free = np.flatnonzero(~covered)
    if not seqs:
        patch = int(np.argmax(patch_len))
        cand = free[(label[free] == patch) & ~has_pred[free]]
        cand = cand if cand.size else free[label[free] == patch]
        return int(cand[0])
    end = graph.centreline(seqs[-1].lanes[-1])[-1]
    last_patch = label[seqs[-1].lanes[-1]]
    same = free[label[free] == last_patch]
    pool = same if same.size else free
    d = np.hypot(*(starts[pool] - end).T)
    return int(pool[int(np.argmin(d))])


def _extend(graph: LaneGraph, succ: csr_matrix, cur: int, covered: BoolArray) -> int | None:
    """The next lane of the coverage tour from lane ``cur``, or None at a dead end."""
    nxt = [int(j) for j in succ[cur].indices if not covered[j]]
    if nxt:
        c = graph.centreline(cur)
        h0 = np.arctan2(*(c[-1] - c[-2])[::-1])
        turns = []
        for j in nxt:
            cj = graph.centreline(j)
            h1 = np.arctan2(*(cj[min(5, cj.shape[0] - 1)] - cj[0])[::-1])
            turns.append(abs((h1 - h0 + np.pi) % (2 * np.pi) - np.pi))
        return nxt[int(np.argmin(turns))]
    dist = dijkstra(succ, indices=cur)
    dist[covered] = np.inf
    if not np.isfinite(dist).any():
        return None
    return int(np.argmin(dist))


def route_waypoints(
    graph: LaneGraph,
    waypoints_enu: FloatArray,
    lane_change_cost_m: float = 100.0,
    max_snap_m: float = 30.0,
    headings_rad: FloatArray | None = None,
) -> LaneRoute:
    """The shortest lane route through waypoints, in order.

    Each waypoint snaps to the nearest lane centreline; the route starts and ends at the foot
    points of the first and last waypoint.

    Args:
        graph: the lanes.
        waypoints_enu: (W, 2) waypoints, W ≥ 2, metres ENU.
        lane_change_cost_m: routing penalty of a lane change, metres.
        max_snap_m: a waypoint farther than this from every lane is an error.
        headings_rad: (W,) wanted driving directions (ENU yaw): a waypoint snaps only to lanes
            running within 60° of it.

    Raises:
        LblError: a waypoint off the map, or two waypoints not connected by lanes.
    """
    wp = np.asarray(waypoints_enu, dtype=np.float64).reshape(-1, 2)
    if wp.shape[0] < 2:
        raise LblError("a waypoint route needs at least two waypoints")
    hs = [None] * wp.shape[0] if headings_rad is None else [float(h) for h in headings_rad]
    snaps = [graph.nearest_lane(p, h) for p, h in zip(wp, hs, strict=True)]
    for k, (_lane, _s, d) in enumerate(snaps):
        if d > max_snap_m:
            raise LblError(
                f"waypoint {k + 1} is {d:.0f} m from the nearest lane",
                hint=f"put waypoints within {max_snap_m:.0f} m of a road",
            )
    adj = graph.adjacency(lane_change_cost_m)
    lanes: list[int] = [snaps[0][0]]
    for k in range(1, len(snaps)):
        a, b = snaps[k - 1][0], snaps[k][0]
        if a == b and snaps[k][1] >= snaps[k - 1][1]:
            continue
        try:
            if a == b:
                seq = _loop(adj, a)
            else:
                _d, pred = dijkstra(adj, indices=a, return_predecessors=True)
                seq = _path(pred, a, b)
        except LblError:
            raise LblError(f"no lane route from waypoint {k} to waypoint {k + 1}") from None
        lanes.extend(seq[1:])
    return LaneRoute(tuple(lanes), s_start_m=snaps[0][1], s_end_m=snaps[-1][1])


def _loop(adj: csr_matrix, a: int) -> list[int]:
    """Shortest route leaving lane a and coming back to it."""
    succ = adj[a].indices
    best: list[int] | None = None
    best_cost = np.inf
    dist, pred = dijkstra(adj, indices=succ, return_predecessors=True)
    for k, s in enumerate(succ):
        if np.isfinite(dist[k, a]) and dist[k, a] < best_cost:
            best_cost = float(dist[k, a])
            best = [a, *_path(pred[k], int(s), a)]
    if best is None:
        raise LblError(f"no lane route back to lane {a}")
    return best


def lanes_polygon_xy(graph: LaneGraph, lanes: Sequence[int]) -> list[FloatArray]:
    """The lane areas (centreline ± half width) of some lanes as closed (k, 2) rings."""
    rings = []
    for i in lanes:
        c, hw = graph.centreline(i), graph.half_width(i)
        d = np.gradient(c, axis=0)
        n = np.column_stack([-d[:, 1], d[:, 0]]) / np.maximum(np.hypot(*d.T), 1e-9)[:, None]
        left, right = c + n * hw[:, None], c - n * hw[:, None]
        rings.append(np.concatenate([left, right[::-1], left[:1]]))
    return rings
