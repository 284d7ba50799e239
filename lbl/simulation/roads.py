"""Lanes derived from a map's line markings, for maps that carry no lanes (GML, GeoPackage, …).

The heuristic (``lbl simulate --route auto`` on a map that is not Lanelet2):

1. **Marking lines.** Solid lines (PL) and dashes (DL ``dashed``) are chained into lines, solid
   with solid and dashed with dashed: a piece continues another when its nearer end lies within
   ``max_gap_m`` (20 m: a rural 12 m gap plus slack) ahead of the other's end, both run within
   15° of the gap's direction, and the piece is not more than 0.4 m to the side. Lines shorter
   than 20 m are dropped.
2. **Lanes between parallel lines.** Every line is sampled every 2 m; at each sample the
   nearest other line to its left that runs parallel (within ~18°) at a lateral distance of
   ``min_width_m``–``max_width_m`` (2.5–5 m) is its partner, and the midpoint is a lane-centre
   point with half the distance as half width. Runs of consecutive samples with a partner make
   lane pieces (≥ 20 m); duplicates found from the partner line are dropped.
3. **Direction** by right-hand traffic. A solid line with lanes on one side only is an edge
   line: it lies on the right of its lane. A solid line with lanes on both sides is a centre
   line (or a median): it lies on the left of each. So on a two-lane road each lane gets its
   own direction, and on a four-lane road the inner lanes too. A lane bounded only by dashed
   lines, or whose two solid lines disagree, is ambiguous and added in both directions.
   Where a dashed line has no parallel line within ``max_width_m`` on either side (a town
   street marked only by its centre line), lanes lie half a lane (``lane_width_m``/2) to its
   right, driven along it, and to its left, driven against it.
4. **Urban or rural** from the dash length of the bounding dashed lines (median ≥ 4.5 m =
   the rural 6 m pattern), urban where only solid lines bound the lane.
5. **Successors**: lane j follows lane i when j's start lies 0–60 m ahead of i's end, ≤ 4 m to
   the side, with directions within 30° (markings are interrupted at junctions and where a
   road narrows); of several candidates the one least to the side.

**Fallback** — no two parallel lines anywhere (a map of single lines): every line of 50 m or
more becomes two lanes, offset by half a lane (``lane_width_m``/2) to its right in its own
direction and to its left against it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lbl.errors import MapError
from lbl.frames import FloatArray
from lbl.landmarks import Kind, LandmarkMap
from lbl.markings import arc_length, points_at
from lbl.simulation.lanes import LaneGraph

__all__ = ["lanes_from_markings"]

_SAMPLE_M = 2.0
_MIN_LINE_M = 20.0


@dataclass
class _Line:
    xy: FloatArray
    solid: bool
    dash_m: float  # median dash length (NaN for solid)


def _unit(v: FloatArray) -> FloatArray:
    return np.asarray(v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12))


def _pieces(lmap: LandmarkMap) -> list[tuple[FloatArray, bool]]:
    out: list[tuple[FloatArray, bool]] = []
    pl = lmap[Kind.PL]
    for i in range(len(pl)):
        if pl.vertices(i).shape[0] >= 2 and arc_length(pl.vertices(i))[-1] > 0.1:
            out.append((pl.vertices(i).copy(), True))
    dl = lmap[Kind.DL]
    ends = dl.ends[dl.subtype == "dashed"]
    out += [(e.copy(), False) for e in ends if np.hypot(*(e[1] - e[0])) > 0.1]
    return out


def _chain(pieces: list[tuple[FloatArray, bool]], max_gap_m: float) -> list[_Line]:
    """Greedy chaining of pieces into lines (see the module docstring, step 1)."""
    n = len(pieces)
    if n == 0:
        return []
    ends = np.array([[p[0][0], p[0][-1]] for p in pieces])  # (n, 2 ends, 2)
    tree = cKDTree(ends.reshape(-1, 2))
    used = np.zeros(n, dtype=bool)
    solid = [p[1] for p in pieces]
    lines: list[_Line] = []
    order = np.argsort([-arc_length(p[0])[-1] for p in pieces])
    for start in order:
        if used[start]:
            continue
        used[start] = True
        chain = [pieces[start][0]]
        kinds = [pieces[start][1]]
        for direction in (1, -1):
            while True:
                nxt = _follow(
                    chain,
                    direction,
                    ends,
                    tree,
                    used,
                    max_gap_m=max_gap_m,
                    kinds=solid,
                    kind=solid[start],
                )
                if nxt is None:
                    break
                j, flip = nxt
                used[j] = True
                xy = pieces[j][0][::-1] if flip else pieces[j][0]
                if direction == 1:
                    chain.append(xy)
                    kinds.append(pieces[j][1])
                else:
                    chain.insert(0, xy)
                    kinds.insert(0, pieces[j][1])
        xy = np.concatenate(chain)
        keep = np.concatenate([[True], np.hypot(*np.diff(xy, axis=0).T) > 1e-6])
        xy = xy[keep]
        if xy.shape[0] >= 2 and arc_length(xy)[-1] >= _MIN_LINE_M:
            dashes = [arc_length(c)[-1] for c, k in zip(chain, kinds, strict=True) if not k]
            lines.append(_Line(xy, kinds[0], float(np.median(dashes)) if dashes else np.nan))
    return lines


def _follow(
    chain: list[FloatArray],
    direction: int,
    ends: FloatArray,
    tree: cKDTree,
    used: NDArray[np.bool_],
    *,
    max_gap_m: float,
    kinds: list[bool],
    kind: bool,
) -> tuple[int, bool] | None:
    """The piece that continues the chain at its end (direction 1) or start (−1)."""
    if direction == 1:
        tip, prev = chain[-1][-1], chain[-1][-2]
    else:
        tip, prev = chain[0][0], chain[0][1]
    axis = _unit(tip - prev)
    best: tuple[float, int, bool] | None = None
    for k in tree.query_ball_point(tip, max_gap_m):
        j, e = divmod(int(k), 2)
        if used[j]:
            continue
        gap = ends[j, e] - tip
        along = float(gap @ axis)
        side = abs(float(gap[0] * axis[1] - gap[1] * axis[0]))
        other = ends[j, 1 - e] - ends[j, e]
        if along < -0.5 or side > 0.4 + 0.02 * max(along, 0.0):
            continue
        if float(_unit(other) @ axis) < np.cos(np.radians(15.0)) or kinds[j] != kind:
            continue
        if best is None or along < best[0]:
            best = (along, j, e == 1)
    if best is None:
        return None
    _a, j, at_end = best
    # the piece's near end is ends[j, e]; it must be traversed away from the tip
    return j, (at_end if direction == 1 else not at_end)


@dataclass
class _Samples:
    xy: FloatArray
    tangent: FloatArray
    line: NDArray[np.int64]


def _sample(lines: list[_Line]) -> _Samples:
    xs, ts, ids = [], [], []
    for i, ln in enumerate(lines):
        acc = arc_length(ln.xy)
        s = np.linspace(0.0, acc[-1], max(2, int(np.ceil(acc[-1] / _SAMPLE_M)) + 1))
        p = points_at(ln.xy, s)
        t = _unit(np.gradient(p, axis=0))
        xs.append(p)
        ts.append(t)
        ids.append(np.full(s.shape[0], i, dtype=np.int64))
    return _Samples(np.concatenate(xs), np.concatenate(ts), np.concatenate(ids))


def _partners(
    sm: _Samples, min_w: float, max_w: float
) -> tuple[FloatArray, NDArray[np.int64], NDArray[np.bool_]]:
    """For every sample: lateral distance to the nearest parallel line on its left (NaN if none),
    that line's index, and whether any parallel line lies 0.3 m–``max_w`` away on either side."""
    tree = cKDTree(sm.xy)
    n = sm.xy.shape[0]
    lat = np.full(n, np.nan)
    partner = np.full(n, -1, dtype=np.int64)
    lone = np.ones(n, dtype=bool)
    for i, nb in enumerate(tree.query_ball_point(sm.xy, max_w + 0.5)):
        nb_arr = np.array(nb, dtype=np.int64)
        nb_arr = nb_arr[sm.line[nb_arr] != sm.line[i]]
        if nb_arr.size == 0:
            continue
        d = sm.xy[nb_arr] - sm.xy[i]
        t = sm.tangent[i]
        along = d @ t
        side = t[0] * d[:, 1] - t[1] * d[:, 0]
        par = np.abs(sm.tangent[nb_arr] @ t) >= 0.95
        lone[i] = not np.any(par & (np.abs(along) <= 1.5) & (np.abs(side) > 0.3))
        ok = par & (np.abs(along) <= 1.5) & (side >= min_w) & (side <= max_w)
        # a line in between (closer than min_w on the left) blocks the pair
        if not ok.any():
            continue
        k = int(np.argmin(np.where(ok, side, np.inf)))
        blocked = par & (np.abs(along) <= 1.5) & (side > 0.3) & (side < side[k] - 0.3)
        if blocked.any():
            continue
        lat[i], partner[i] = side[k], sm.line[nb_arr[k]]
    return lat, partner, lone


def _lone_centre_lanes(
    lines: list[_Line], sm: _Samples, lone: NDArray[np.bool_], lane_width_m: float
) -> list[tuple[FloatArray, FloatArray, bool]]:
    """Lanes beside dashed lines that have no parallel line near them (a town street marked
    only by its centre line): half a lane to the right, along the line, and half a lane to the
    left, against it (step 2b)."""
    out = []
    mask = lone & np.array([not lines[k].solid for k in sm.line])
    brk = np.ones(mask.shape[0], dtype=bool)
    brk[1:] = (mask[1:] != mask[:-1]) | (sm.line[1:] != sm.line[:-1])
    starts = np.flatnonzero(brk)
    for a, b in zip(starts, np.concatenate([starts[1:], [mask.shape[0]]]), strict=True):
        if not mask[a] or (b - a - 1) * _SAMPLE_M < _MIN_LINE_M:
            continue
        ln = lines[int(sm.line[a])]
        urban = not (np.isfinite(ln.dash_m) and ln.dash_m >= 4.5)
        n = np.column_stack([-sm.tangent[a:b, 1], sm.tangent[a:b, 0]])
        hw = np.full(b - a, lane_width_m / 2.0)
        out.append((sm.xy[a:b] - n * lane_width_m / 2.0, hw, urban))
        out.append(((sm.xy[a:b] + n * lane_width_m / 2.0)[::-1].copy(), hw, urban))
    return out


@dataclass(frozen=True)
class _Piece:
    centre: FloatArray  # (n, 2), in the direction of line ``a``
    half_width: FloatArray
    a: int  # the line the lane lies left of (sampled)
    b: int  # the partner line
    side_b: int  # +1: the lane lies left of line b (in b's own direction), −1 right


def _lane_pieces(
    lines: list[_Line], sm: _Samples, lat: FloatArray, partner: NDArray[np.int64]
) -> list[_Piece]:
    """Runs of consecutive samples with the same partner line, duplicates dropped."""
    out: list[_Piece] = []
    normal = np.column_stack([-sm.tangent[:, 1], sm.tangent[:, 0]])
    centre = sm.xy + normal * (lat / 2.0)[:, None]
    key = np.where(np.isnan(lat), -1, partner)
    brk = np.ones(key.shape[0], dtype=bool)
    brk[1:] = (key[1:] != key[:-1]) | (sm.line[1:] != sm.line[:-1])
    starts = np.flatnonzero(brk)
    stops = np.concatenate([starts[1:], [key.shape[0]]])
    taken = np.zeros((0, 2))
    runs = sorted(zip(starts, stops, strict=True), key=lambda r: r[0] - r[1])
    for a, b in runs:
        if key[a] < 0 or (b - a - 1) * _SAMPLE_M < _MIN_LINE_M:
            continue
        c = centre[a:b]
        if taken.shape[0]:
            d, _ = cKDTree(taken).query(c)
            if np.mean(d < 1.0) > 0.5:
                continue
        taken = np.concatenate([taken, c])
        line_b = lines[int(key[a])].xy
        mid = c[c.shape[0] // 2]
        k = int(np.argmin(np.hypot(*(line_b - mid).T)))
        k = min(k, line_b.shape[0] - 2)
        t = line_b[k + 1] - line_b[k]
        rel = mid - line_b[k]
        side = 1 if t[0] * rel[1] - t[1] * rel[0] > 0 else -1
        out.append(_Piece(c, lat[a:b] / 2.0, int(sm.line[a]), int(key[a]), side))
    return out


def _directions(lines: list[_Line], pieces: list[_Piece]) -> list[tuple[bool, bool]]:
    """Per piece: drive it along its centre's direction, against it, or both (step 3)."""
    sides: dict[int, set[int]] = {}
    for pc in pieces:
        sides.setdefault(pc.a, set()).add(1)
        sides.setdefault(pc.b, set()).add(pc.side_b)
    out = []
    for pc in pieces:
        votes = set()
        for line, side, flip in ((pc.a, 1, False), (pc.b, pc.side_b, None)):
            if not lines[line].solid:
                continue
            centre_line = len(sides[line]) == 2
            # an edge line is on the lane's right, a centre line on its left
            along_line = (side == 1) != centre_line
            same_as_a = True if flip is not None else _parallel(lines[pc.a], lines[pc.b], pc)
            votes.add(along_line == same_as_a)
        if len(votes) == 1:
            fwd = votes.pop()
            out.append((fwd, not fwd))
        else:
            out.append((True, True))
    return out


def _parallel(la: _Line, lb: _Line, pc: _Piece) -> bool:
    """Whether line b runs in the same direction as line a near the piece."""
    mid = pc.centre[pc.centre.shape[0] // 2]
    ta = _tangent_near(la.xy, mid)
    tb = _tangent_near(lb.xy, mid)
    return bool(ta @ tb > 0)


def _tangent_near(xy: FloatArray, p: FloatArray) -> FloatArray:
    k = min(int(np.argmin(np.hypot(*(xy - p).T))), xy.shape[0] - 2)
    return _unit(xy[k + 1] - xy[k])


def _fallback(lines: list[_Line], lane_width_m: float) -> list[tuple[FloatArray, FloatArray, bool]]:
    out = []
    for ln in lines:
        if arc_length(ln.xy)[-1] < 50.0:
            continue
        s = np.linspace(0.0, arc_length(ln.xy)[-1], int(arc_length(ln.xy)[-1] // _SAMPLE_M) + 2)
        p = points_at(ln.xy, s)
        n = np.column_stack([-np.gradient(p[:, 1]), np.gradient(p[:, 0])])
        n = _unit(n)
        hw = np.full(s.shape[0], lane_width_m / 2.0)
        urban = not (np.isfinite(ln.dash_m) and ln.dash_m >= 4.5)
        out.append((p - n * lane_width_m / 2.0, hw, urban))
        out.append(((p + n * lane_width_m / 2.0)[::-1], hw, urban))
    return out


def _graph(lanes: list[tuple[FloatArray, FloatArray, bool]]) -> LaneGraph:
    counts = np.array([c.shape[0] for c, _h, _u in lanes], dtype=np.int64)
    heads = [(_unit(c[1] - c[0]), _unit(c[-1] - c[-2])) for c, _h, _u in lanes]
    starts = np.array([c[0] for c, _h, _u in lanes])
    edges = []
    for i, (c, _h, _u) in enumerate(lanes):
        d = starts - c[-1]
        along = d @ heads[i][1]
        side = np.abs(heads[i][1][0] * d[:, 1] - heads[i][1][1] * d[:, 0])
        turn = np.array([float(h0 @ heads[i][1]) for h0, _h1 in heads])
        ok = (along >= -1.0) & (along <= 60.0) & (side <= 4.0) & (turn >= np.cos(np.radians(30)))
        ok[i] = False
        if ok.any():
            edges.append((i, int(np.flatnonzero(ok)[np.argmin(side[ok])])))
    n = len(lanes)
    return LaneGraph(
        xy_enu=np.concatenate([c for c, _h, _u in lanes]),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        half_width_m=np.concatenate([h for _c, h, _u in lanes]),
        speed_limit_mps=np.full(n, np.nan),
        urban=np.array([u for _c, _h, u in lanes], dtype=bool),
        source_id=np.arange(n, dtype=np.int64),
        reverse=np.zeros(n, dtype=bool),
        successors=np.array(edges, dtype=np.int64).reshape(-1, 2),
        neighbours=np.zeros((0, 2), dtype=np.int64),
    )


def lanes_from_markings(
    lmap: LandmarkMap,
    *,
    min_width_m: float = 2.5,
    max_width_m: float = 5.0,
    lane_width_m: float = 3.5,
    max_gap_m: float = 20.0,
) -> LaneGraph:
    """Derive drivable lanes from a map's line markings (heuristic: see the module docstring).

    Args:
        lmap: any landmark map (ENU).
        min_width_m, max_width_m: lateral distance of two lines that bound one lane, metres.
        lane_width_m: lane width of the single-line fallback, metres.
        max_gap_m: longest gap bridged when chaining dashes, metres.

    Raises:
        MapError: the map has no marking line of 20 m or more.
    """
    lines = _chain(_pieces(lmap), max_gap_m)
    if not lines:
        raise MapError(
            "cannot derive lanes: the map has no marking line of 20 m or more",
            hint="give a route (--route waypoints or a pose-track CSV)",
        )
    sm = _sample(lines)
    lat, partner, lone = _partners(sm, min_width_m, max_width_m)
    lanes: list[tuple[FloatArray, FloatArray, bool]] = []
    pieces = _lane_pieces(lines, sm, lat, partner)
    for pc, (fwd, back) in zip(pieces, _directions(lines, pieces), strict=True):
        dash = [x.dash_m for x in (lines[pc.a], lines[pc.b]) if np.isfinite(x.dash_m)]
        urban = not (dash and float(np.median(dash)) >= 4.5)
        if fwd:
            lanes.append((pc.centre, pc.half_width, urban))
        if back:
            lanes.append((pc.centre[::-1].copy(), pc.half_width[::-1].copy(), urban))
    lanes += _lone_centre_lanes(lines, sm, lone, lane_width_m)
    if not lanes:
        lanes = _fallback(lines, lane_width_m)
    if not lanes:
        raise MapError("cannot derive lanes: no marking line of 50 m or more")
    return _graph(lanes)
