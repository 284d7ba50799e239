"""Putting a route together: lanes or a track, reversed, repeated for laps.

The command line parses ``--route``; these functions turn the parsed request into one
:class:`~lbl.simulation.route.RoutePath`:

* :func:`lane_path` — on a lane graph (Lanelet2 lanes or lanes derived from markings): the
  longest route (``auto``), every lane of every patch (``all-patches``), or the shortest route
  through waypoints;
* :func:`reverse_lane_path` — the same road the other way: the forward path's points every 60 m
  moved to the opposite lane (one lane width to the left), those that find a lane running the
  other way within 6 m kept, and routed backwards through them, skipping a point the lanes do
  not reach in that order (e.g. inside a junction the forward route looped through);
* :func:`repeat_laps` — N laps; where a lap does not end where it started, the way back is
  routed through the lanes if the graph allows, else an unmapped connector.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse.csgraph import dijkstra

from lbl.errors import LblError
from lbl.frames import FloatArray
from lbl.markings import arc_length, points_at
from lbl.simulation.lanes import (
    LaneGraph,
    LaneRoute,
    route_all_patches,
    route_longest,
    route_waypoints,
)
from lbl.simulation.params import RouteParams
from lbl.simulation.route import RoutePath, join_paths, path_from_lanes

__all__ = ["lane_path", "repeat_laps", "reverse_lane_path"]

_REVERSE_STEP_M = 60.0


def lane_path(graph: LaneGraph, how: str | FloatArray, params: RouteParams) -> RoutePath:
    """A route path on lanes.

    Args:
        graph: the lanes.
        how: ``"auto"`` (the longest route), ``"all-patches"`` (every lane of every patch,
            sequences joined by unmapped connectors), or (W, 2) waypoints in ENU.
        params: driver parameters (lane-change length and cost, connector speed).
    """
    limit = params.connector_limit_kmh / 3.6
    if isinstance(how, str):
        if how == "auto":
            return path_from_lanes(graph, route_longest(graph), params.lane_change_length_m)
        if how == "all-patches":
            seqs = route_all_patches(graph)
            paths = [path_from_lanes(graph, r, params.lane_change_length_m) for r in seqs]
            return join_paths(paths, limit)
        raise LblError(f"unknown lane route {how!r}", hint="use auto, all-patches or waypoints")
    r = route_waypoints(graph, np.asarray(how, dtype=np.float64), params.lane_change_cost_m)
    return path_from_lanes(graph, r, params.lane_change_length_m)


def reverse_lane_path(graph: LaneGraph, path: RoutePath, params: RouteParams) -> RoutePath:
    """The forward path driven back on the lanes of the opposite direction.

    Raises:
        LblError: the lanes offer no way back (one-way roads).
    """
    acc = arc_length(path.xy_enu)
    n = max(2, int(np.ceil(acc[-1] / _REVERSE_STEP_M)) + 1)
    s = np.linspace(0.0, acc[-1], n)
    p = points_at(path.xy_enu, s)
    d = np.gradient(path.xy_enu, axis=0)
    hd = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    h = np.interp(s, acc, hd)
    hw = np.interp(s, acc, path.half_width_m)
    left = np.column_stack([-np.sin(h), np.cos(h)])
    back = (p + left * (2.0 * hw)[:, None])[::-1]
    heads = (h + np.pi)[::-1]
    # keep the points that have an opposite lane (a one-way stretch or a dead end has none)
    snaps = [graph.nearest_lane(q, float(hq)) for q, hq in zip(back, heads, strict=True)]
    ok = np.array([s[0] >= 0 and s[2] <= 6.0 for s in snaps], dtype=bool)
    if ok.sum() < 2:
        raise LblError(
            "cannot reverse the route: the lanes have no opposite direction along it",
            hint="the road may be one-way; give waypoints for the way back",
        )
    pts, hs = back[ok], heads[ok]
    # greedy: from each kept point go on to the next one the lanes reach (a point the lanes
    # cannot reach in that order, e.g. inside a junction the forward route looped through, is
    # skipped)
    lanes: list[int] = []
    first = last = None
    k = 0
    while k < pts.shape[0] - 1:
        for j in range(k + 1, pts.shape[0]):
            try:
                seg = route_waypoints(
                    graph, pts[[k, j]], params.lane_change_cost_m, 6.0, hs[[k, j]]
                )
            except LblError:
                continue
            lanes = list(seg.lanes) if not lanes else lanes + list(seg.lanes[1:])
            first = seg.s_start_m if first is None else first
            last = seg.s_end_m
            k = j
            break
        else:
            k += 1
    if not lanes:
        raise LblError(
            "cannot reverse the route: no lane route leads back along it",
            hint="the road may be one-way; give waypoints for the way back",
        )
    r = LaneRoute(tuple(lanes), s_start_m=first, s_end_m=last)
    return path_from_lanes(graph, r, params.lane_change_length_m)


def _lane_way_back(graph: LaneGraph, path: RoutePath, params: RouteParams) -> RoutePath | None:
    end = graph.nearest_lane(path.xy_enu[-1], float(path.end_pose()[2]))
    start = graph.nearest_lane(path.xy_enu[0], float(path.start_pose()[2]))
    if end[0] < 0 or start[0] < 0 or end[2] > 3.0 or start[2] > 3.0:
        return None
    dist, pred = dijkstra(graph.adjacency(None), indices=end[0], return_predecessors=True)
    if not np.isfinite(dist[start[0]]) or start[0] == end[0]:
        return None
    lanes = [start[0]]
    while lanes[-1] != end[0]:
        lanes.append(int(pred[lanes[-1]]))
    route = LaneRoute(tuple(lanes[::-1]), s_start_m=end[1], s_end_m=start[1])
    return path_from_lanes(graph, route, params.lane_change_length_m)


def repeat_laps(
    path: RoutePath, laps: int, params: RouteParams, graph: LaneGraph | None = None
) -> RoutePath:
    """``laps`` times the path; ends that do not meet are joined through the lanes (if a graph
    is given and connects them) or by an unmapped connector."""
    if laps < 1:
        raise LblError(f"--laps must be ≥ 1, got {laps}")
    if laps == 1:
        return path
    limit = params.connector_limit_kmh / 3.6
    gap = float(np.hypot(*(path.xy_enu[-1] - path.xy_enu[0])))
    back = _lane_way_back(graph, path, params) if graph is not None and gap > 0.5 else None
    parts: list[RoutePath] = []
    for k in range(laps):
        if k and back is not None:
            parts.append(back)
        parts.append(path)
    return join_paths(parts, limit)
