"""Compiled inner loops of the TFM (numba): small-array geometry the tracker runs every cycle.

The tracker's per-cycle work is many operations on arrays of a few to a few hundred vertices,
where NumPy's per-call overhead costs more than the arithmetic. The loops here are compiled
once (``cache=True`` keeps the machine code beside this file) and do the same arithmetic as
the NumPy they replace, in the same order where that matters for a decision.

Every kernel takes and returns plain float64/int64/bool arrays; the callers in
:mod:`lbl.geometry`, :mod:`lbl.distances`, :mod:`lbl.innovation`, :mod:`lbl.sml` and
:mod:`lbl.tfm` keep their documented interfaces. ``tests/lbl/test_kernels.py`` checks the
kernels against the NumPy and shapely functions they stand in for.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any, TypeVar, cast

import numba
import numpy as np

from lbl.landmarks import FloatArray, IntArray

F = TypeVar("F", bound=Callable[..., Any])


#: 0 as an int64 global: numba compiles a callee once more for every literal int it is given.
INT0 = cast(int, np.int64(0))


def _jit(f: F) -> F:
    """``numba.njit`` with the on-disk cache, typed for mypy."""
    return cast(F, numba.njit(cache=True, nogil=True)(f))


def _jit_inline(f: F) -> F:
    """:func:`_jit` whose body numba inlines into jitted callers (compiled standalone only when
    called from Python). numba links and re-optimises every callee's machine code into each
    caller, so the per-cycle kernels are inlined into the cycle loop rather than called: one
    level less, which keeps the cold compile near what the per-cycle calls needed."""
    return cast(F, numba.njit(cache=True, nogil=True, inline="always")(f))


# ---- Ramer–Douglas–Peucker --------------------------------------------------------------------


@_jit
def rdp_keep(p: FloatArray, tolerance: float) -> Any:
    """Ramer–Douglas–Peucker on one polyline (n, 2): (n,) bool, the vertices kept.

    The first and last vertex are always kept; a range's farthest vertex (the first of equal
    ones) is kept when its distance to the range's chord segment exceeds ``tolerance``.
    """
    n = p.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    if n == 0:
        return keep
    keep[0] = True
    keep[n - 1] = True
    stack_i = np.empty(n, dtype=np.int64)
    stack_j = np.empty(n, dtype=np.int64)
    top = 0
    stack_i[0], stack_j[0] = 0, n - 1
    top = 1
    while top > 0:
        top -= 1
        i, j = stack_i[top], stack_j[top]
        if j - i < 2:
            continue
        ax, ay = p[i, 0], p[i, 1]
        abx, aby = p[j, 0] - ax, p[j, 1] - ay
        denom = abx * abx + aby * aby
        best, k_best = -1.0, i + 1
        for k in range(i + 1, j):
            rx, ry = p[k, 0] - ax, p[k, 1] - ay
            if denom != 0.0:
                t = (rx * abx + ry * aby) / denom
                t = min(max(t, 0.0), 1.0)
                rx, ry = p[k, 0] - (ax + t * abx), p[k, 1] - (ay + t * aby)
            d = math.hypot(rx, ry)
            if d > best:
                best, k_best = d, k
        if best > tolerance:
            keep[k_best] = True
            stack_i[top], stack_j[top] = i, k_best
            stack_i[top + 1], stack_j[top + 1] = k_best, j
            top += 2
    return keep


@_jit
def rdp_keep_ragged(xy: FloatArray, offsets: IntArray, tolerance: float) -> Any:
    """:func:`rdp_keep` of every polyline of ragged vertices (offsets (N + 1,)): (V,) bool."""
    keep = np.zeros(xy.shape[0], dtype=np.bool_)
    for i in range(offsets.shape[0] - 1):
        keep[offsets[i] : offsets[i + 1]] = rdp_keep(xy[offsets[i] : offsets[i + 1]], tolerance)
    return keep


# ---- FOV tests (spec §6.5) --------------------------------------------------------------------


@_jit
def _edge_side(ux: float, uy: float, sx: float, sy: float, px: float, py: float) -> float:
    """Signed distance of (px, py) to the edge through (sx, sy) along unit (ux, uy), > 0 left."""
    return ux * (py - sy) - uy * (px - sx)


@_jit
def _clip_segment(
    p0: FloatArray, p1: FloatArray, edge_start: FloatArray, edge_unit: FloatArray, shift: float
) -> Any:
    """Parameter interval [t0, t1] ⊂ [0, 1] of the segment p0 → p1 where every edge's signed
    distance minus ``shift`` is ≥ 0 (Cyrus–Beck); empty when t0 > t1."""
    t0, t1 = 0.0, 1.0
    for e in range(edge_start.shape[0]):
        ux, uy, sx, sy = edge_unit[e, 0], edge_unit[e, 1], edge_start[e, 0], edge_start[e, 1]
        f0 = _edge_side(ux, uy, sx, sy, p0[0], p0[1]) - shift
        f1 = _edge_side(ux, uy, sx, sy, p1[0], p1[1]) - shift
        if f0 < 0.0 and f1 < 0.0:
            return 1.0, 0.0
        if f0 < 0.0:
            t0 = max(t0, f0 / (f0 - f1))
        elif f1 < 0.0:
            t1 = min(t1, f0 / (f0 - f1))
        if t0 > t1:
            break
    return t0, t1


@_jit
def to_local(xy: FloatArray, pose: Any) -> Any:
    """Points (N, 2) into a pose's local frame, ``pose`` = (x, y, cos ψ, sin ψ): the arithmetic
    of :func:`lbl.frames.se2_apply_inverse` for one pose."""
    px, py, co, si = pose
    out = np.empty((xy.shape[0], 2))
    for i in range(xy.shape[0]):
        dx, dy = xy[i, 0] - px, xy[i, 1] - py
        out[i, 0] = co * dx + si * dy
        out[i, 1] = -si * dx + co * dy
    return out


@_jit
def convex_clip_lengths(
    xy_f: FloatArray,
    offsets: IntArray,
    pose: Any,
    edge_start: FloatArray,
    edge_unit: FloatArray,
    margin: float,
) -> Any:
    """Per polyline, whether it touches a convex polygon and its length inside the polygon
    shrunk by ``margin`` (Cyrus–Beck clipping of every segment against the edge half-planes).

    Args:
        xy_f: (V, 2) vertices of all polylines, concatenated, in the frame of ``pose``'s parent.
        offsets: (T + 1,) first vertex of each polyline.
        pose: (x, y, cos ψ, sin ψ) of the polygon's frame (:func:`to_local`).
        edge_start, edge_unit: (E, 2) start point and unit direction of every edge of a CCW
            convex polygon (the inside is left of every edge).
        margin: inward offset of the edges for the length, metres (≥ 0).

    Returns:
        ``(touches, inner_length)``: (T,) bool — some point of the line lies in the closed
        polygon (within 1e-9 m) — and (T,) float, metres.
    """
    xy = to_local(xy_f, pose)
    t_n = offsets.shape[0] - 1
    touches = np.zeros(t_n, dtype=np.bool_)
    inner = np.zeros(t_n)
    for t in range(t_n):
        lo, hi = offsets[t], offsets[t + 1]
        if hi - lo == 1:
            t0, t1 = _clip_segment(xy[lo], xy[lo], edge_start, edge_unit, -1e-9)
            touches[t] = t0 <= t1
        for v in range(lo, hi - 1):
            if not touches[t]:
                t0, t1 = _clip_segment(xy[v], xy[v + 1], edge_start, edge_unit, -1e-9)
                touches[t] = t0 <= t1
            t0, t1 = _clip_segment(xy[v], xy[v + 1], edge_start, edge_unit, margin)
            if t0 <= t1:
                seg = math.hypot(xy[v + 1, 0] - xy[v, 0], xy[v + 1, 1] - xy[v, 1])
                inner[t] += (t1 - t0) * seg
    return touches, inner


@_jit
def vertices_in_fov(
    xy_f: FloatArray,
    n: int,
    pose: Any,
    edge_start: FloatArray,
    edge_unit: FloatArray,
    margin: float,
) -> Any:
    """FOV test of landmarks of ``n`` vertices each, given as (T·n, 2) points in the frame of
    ``pose``'s parent (``pose`` = (x, y, cos ψ, sin ψ) of the VRF, :func:`to_local`).

    Returns:
        ``(any_inside, all_deep)``: (T,) some vertex inside the closed convex polygon (within
        1e-9 m), and every vertex at least ``margin`` inside.
    """
    q = to_local(xy_f, pose)
    t_n = q.shape[0] // n
    any_in = np.zeros(t_n, dtype=np.bool_)
    all_deep = np.ones(t_n, dtype=np.bool_)
    for t in range(t_n):
        for i in range(t * n, (t + 1) * n):
            inside, deep = True, True
            for e in range(edge_start.shape[0]):
                d = _edge_side(
                    edge_unit[e, 0], edge_unit[e, 1], edge_start[e, 0], edge_start[e, 1],
                    q[i, 0], q[i, 1],
                )  # fmt: skip
                inside = inside and d >= -1e-9
                deep = deep and d >= margin
            any_in[t] = any_in[t] or inside
            all_deep[t] = all_deep[t] and deep
    return any_in, all_deep


# ---- polyline sets: arc lengths, tangents, foot points ----------------------------------------


@_jit
def _group_starts(group_v: IntArray, p_n: int) -> Any:
    """(P,) True at the first vertex of every non-empty group."""
    restart = np.zeros(p_n, dtype=np.bool_)
    for g in range(group_v.shape[0] - 1):
        if group_v[g] < p_n:
            restart[group_v[g]] = True
    return restart


@_jit
def polyline_helpers(xy: FloatArray, off: IntArray, group_v: IntArray) -> Any:
    """Arc lengths, lengths, segment directions and vertex tangents of ragged polylines (for
    :meth:`lbl.distances.PolylineSet.from_arrays`).

    ``group_v`` (G + 1,) are the first vertices of groups of lines whose running arc length
    restarts at 0, so that a group's values equal those of the group alone.

    Returns:
        ``(s_vert (P,), length (N,), seg_dir (P, 2), tangent (P, 2), line_of (P,))``.
    """
    p_n, n = xy.shape[0], off.shape[0] - 1
    line_of = np.empty(p_n, dtype=np.int64)
    for i in range(n):
        line_of[off[i] : off[i + 1]] = i
    restart = _group_starts(group_v, p_n)
    unit = np.zeros((max(p_n - 1, 0), 2))
    cum = np.zeros(p_n)
    for v in range(p_n - 1):
        dx, dy = xy[v + 1, 0] - xy[v, 0], xy[v + 1, 1] - xy[v, 1]
        seg_len = math.hypot(dx, dy)
        if seg_len > 0:
            unit[v, 0], unit[v, 1] = dx / seg_len, dy / seg_len
        last = line_of[v + 1] != line_of[v]
        cum[v + 1] = 0.0 if restart[v + 1] else cum[v] + (0.0 if last else seg_len)
    s_vert = np.empty(p_n)
    for v in range(p_n):
        s_vert[v] = cum[v] - cum[off[line_of[v]]]
    length = np.zeros(n)
    for i in range(n):
        length[i] = s_vert[off[i + 1] - 1]
    seg_dir = np.zeros((p_n, 2))
    tangent = np.zeros((p_n, 2))
    for v in range(p_n):
        first, last = v == off[line_of[v]], v == off[line_of[v] + 1] - 1
        inc_x, inc_y = (0.0, 0.0) if first else (unit[v - 1, 0], unit[v - 1, 1])
        if last:
            seg_dir[v, 0], seg_dir[v, 1] = inc_x, inc_y
        else:
            seg_dir[v, 0], seg_dir[v, 1] = unit[v, 0], unit[v, 1]
        if first:
            tx, ty = seg_dir[v, 0], seg_dir[v, 1]
        else:
            tx = inc_x + (0.0 if last else seg_dir[v, 0])
            ty = inc_y + (0.0 if last else seg_dir[v, 1])
        norm = math.hypot(tx, ty)
        if norm > 0:
            tangent[v, 0], tangent[v, 1] = tx / norm, ty / norm
    return s_vert, length, seg_dir, tangent, line_of


@_jit
def _geos_point_segment(px: float, py: float, x0: float, y0: float, x1: float, y1: float) -> float:
    """GEOS ``Distance::pointToSegment``, operation by operation."""
    if x0 == x1 and y0 == y1:
        return math.sqrt((px - x0) * (px - x0) + (py - y0) * (py - y0))
    dx, dy = x1 - x0, y1 - y0
    len2 = dx * dx + dy * dy
    r = ((px - x0) * dx + (py - y0) * dy) / len2
    if r <= 0.0:
        return math.sqrt((px - x0) * (px - x0) + (py - y0) * (py - y0))
    if r >= 1.0:
        return math.sqrt((px - x1) * (px - x1) + (py - y1) * (py - y1))
    s = ((y0 - py) * dx - (x0 - px) * dy) / len2
    return abs(s) * math.sqrt(len2)


@_jit
def _geos_projection_factor(
    px: float, py: float, x0: float, y0: float, x1: float, y1: float
) -> float:
    """GEOS ``LineSegment::projectionFactor``."""
    if px == x0 and py == y0:
        return 0.0
    if px == x1 and py == y1:
        return 1.0
    dx, dy = x1 - x0, y1 - y0
    len2 = dx * dx + dy * dy
    if len2 <= 0.0:
        return math.nan
    return ((px - x0) * dx + (py - y0) * dy) / len2


@_jit
def locate_on_lines(xy: FloatArray, offsets: IntArray, rows: IntArray, pts: FloatArray) -> Any:
    """``shapely.line_locate_point`` of point k on line ``rows[k]`` (GEOS's
    ``LengthIndexOfPoint``: the measure on the first segment of least distance), (K,)."""
    out = np.zeros(rows.shape[0])
    for k in range(rows.shape[0]):
        px, py = pts[k, 0], pts[k, 1]
        best, start = math.inf, 0.0
        for i in range(offsets[rows[k]], offsets[rows[k] + 1] - 1):
            x0, y0, x1, y1 = xy[i, 0], xy[i, 1], xy[i + 1, 0], xy[i + 1, 1]
            seg_len = math.sqrt((x1 - x0) * (x1 - x0) + (y1 - y0) * (y1 - y0))
            d = _geos_point_segment(px, py, x0, y0, x1, y1)
            pf = _geos_projection_factor(px, py, x0, y0, x1, y1)
            m = start if pf <= 0.0 else (start + pf * seg_len if pf <= 1.0 else start + seg_len)
            if d < best and m > -1.0:
                best, out[k] = d, m
            start += seg_len
    return out


# ---- PO / DL distances (spec §6.3) ------------------------------------------------------------


@_jit
def _maha_sq(x: float, y: float, s: FloatArray, t: int, i: int, s2: FloatArray, m: int, j: int,
             add: bool) -> float:  # fmt: skip
    """vᵀ S⁻¹ v of :func:`lbl.distances.mahalanobis_sq` with S = s[t, i] (+ s2[m, j])."""
    if add:
        a = s[t, i, 0, 0] + s2[m, j, 0, 0]
        b = 0.5 * ((s[t, i, 0, 1] + s2[m, j, 0, 1]) + (s[t, i, 1, 0] + s2[m, j, 1, 0]))
        c = s[t, i, 1, 1] + s2[m, j, 1, 1]
    else:
        a, b, c = s[t, i, 0, 0], 0.5 * (s[t, i, 0, 1] + s[t, i, 1, 0]), s[t, i, 1, 1]
    det = a * c - b * b
    num = c * x * x - 2.0 * b * x * y + a * y * y
    if det <= 0.0:
        return 0.0 if x == 0.0 and y == 0.0 else math.inf
    return float(num / det)


@_jit
def point_cost_matrix(
    t_xy: FloatArray, t_cov: FloatArray, m_xy: FloatArray, m_cov: FloatArray, innovation: bool
) -> Any:
    """Squared distances of every track against every measurement (PO: n = 1, DL: n = 2).

    The arithmetic of :func:`lbl.distances.po_distance_sq` / :func:`~lbl.distances.dl_distance_sq`
    for (T, n, 2) tracks and (M, n, 2) measurements with (…, n, 2, 2) covariances; S is
    Σ_track + Σ_meas (``innovation``) or Σ_track.

    Returns:
        ``(d2, swapped)``: (T, M) squared distances; (T, M) whether the crossed pairing of a
        DL's ends won (always False for PO).
    """
    nt, nm, n = t_xy.shape[0], m_xy.shape[0], t_xy.shape[1]
    d2 = np.empty((nt, nm))
    swapped = np.zeros((nt, nm), dtype=np.bool_)
    for t in range(nt):
        for m in range(nm):
            if n == 1:
                x, y = t_xy[t, 0, 0] - m_xy[m, 0, 0], t_xy[t, 0, 1] - m_xy[m, 0, 1]
                d2[t, m] = _maha_sq(x, y, t_cov, t, INT0, m_cov, m, INT0, innovation)
                continue
            k = np.empty((2, 2))
            for a in range(2):
                for b in range(2):
                    x, y = t_xy[t, a, 0] - m_xy[m, b, 0], t_xy[t, a, 1] - m_xy[m, b, 1]
                    k[a, b] = _maha_sq(x, y, t_cov, t, a, m_cov, m, b, innovation)
            straight = 0.5 * (k[0, 0] + k[1, 1])
            crossed = 0.5 * (k[0, 1] + k[1, 0])
            swapped[t, m] = crossed < straight
            d2[t, m] = crossed if crossed < straight else straight
    return d2, swapped


# ---- PL distance (spec §6.3): clipping, rings, residuals --------------------------------------


@_jit
def _segment_at(s_vert: FloatArray, start: int, stop: int, s: float) -> Any:
    """Segment ``(seg, nxt)`` of the line ``[start, stop)`` that contains arc length ``s``:
    it starts at the last vertex with s_vert ≤ s, clamped to the line's segments."""
    nbelow = 0
    for v in range(start, stop):
        if s_vert[v] <= s:
            nbelow += 1
    seg = start + min(max(nbelow - 1, 0), max(stop - start - 2, 0))
    return seg, min(seg + 1, stop - 1)


@_jit
def _lerp_w(s_vert: FloatArray, seg: int, nxt: int, s: float) -> float:
    ds = s_vert[nxt] - s_vert[seg]
    w = (s - s_vert[seg]) / ds if ds > 0 else 0.0
    return min(max(w, 0.0), 1.0)


@_jit
def _lateral_var(tx: float, ty: float, c: FloatArray) -> float:
    """nᵀ Σ n for the left normal n of the tangent (tx, ty)."""
    nx, ny = -ty, tx
    return float(nx * c[0, 0] * nx + nx * c[0, 1] * ny + ny * c[1, 0] * nx + ny * c[1, 1] * ny)


@_jit
def interpolate_on_lines(
    xy: FloatArray, cov: FloatArray, offsets: IntArray, s_vert: FloatArray, rows: IntArray,
    s: FloatArray,
) -> Any:  # fmt: skip
    """Point (K, 2) and linearly interpolated covariance (K, 2, 2) at arc length ``s[k]`` on
    line ``rows[k]`` (clamped to the line), for :meth:`lbl.distances.PolylineSet.interpolate`."""
    k_n = rows.shape[0]
    p = np.empty((k_n, 2))
    c = np.empty((k_n, 2, 2))
    for k in range(k_n):
        seg, nxt = _segment_at(s_vert, offsets[rows[k]], offsets[rows[k] + 1], s[k])
        w = _lerp_w(s_vert, seg, nxt, s[k])
        for u in range(2):
            p[k, u] = xy[seg, u] + w * (xy[nxt, u] - xy[seg, u])
            for v in range(2):
                c[k, u, v] = cov[seg, u, v] + w * (cov[nxt, u, v] - cov[seg, u, v])
    return p, c


@_jit
def _inside_cuts(s: float, lo: float, hi: float, eps: float) -> bool:
    return s > lo + eps and s < hi - eps


@_jit
def _cut_point(
    xy: FloatArray, cov: FloatArray, s_vert: FloatArray, seg_dir: FloatArray, a: int, b: int,
    s: float, out: FloatArray,
) -> float:  # fmt: skip
    """Write the point at arc length ``s`` of the line [a, b) into ``out``; return the lateral
    variance there (covariance interpolated, normal of the cut segment)."""
    seg, nxt = _segment_at(s_vert, a, b, s)
    w = _lerp_w(s_vert, seg, nxt, s)
    out[0] = xy[seg, 0] + w * (xy[nxt, 0] - xy[seg, 0])
    out[1] = xy[seg, 1] + w * (xy[nxt, 1] - xy[seg, 1])
    c = np.empty((2, 2))
    for u in range(2):
        for v in range(2):
            c[u, v] = cov[seg, u, v] + w * (cov[nxt, u, v] - cov[seg, u, v])
    return _lateral_var(seg_dir[seg, 0], seg_dir[seg, 1], c)


@_jit
def _clip_side(
    xy: FloatArray, cov: FloatArray, s_vert: FloatArray, seg_dir: FloatArray,
    tangent: FloatArray, a: int, b: int, lo: float, hi: float, eps: float,
    pts: FloatArray, svals: FloatArray,
) -> Any:  # fmt: skip
    """Fill ``pts``/``svals`` with the line [a, b) clipped to [lo, hi] (cut, inner vertices,
    cut); return its length and the mean lateral σ over these points."""
    n = pts.shape[0]
    var_lo = _cut_point(xy, cov, s_vert, seg_dir, a, b, lo, pts[0])
    var_hi = _cut_point(xy, cov, s_vert, seg_dir, a, b, hi, pts[n - 1])
    svals[0], svals[n - 1] = lo, hi
    sig_sum = math.sqrt(max(var_lo, 0.0))
    i = 1
    for v in range(a, b):
        if _inside_cuts(s_vert[v], lo, hi, eps):
            pts[i, 0], pts[i, 1] = xy[v, 0], xy[v, 1]
            svals[i] = s_vert[v]
            sig_sum += math.sqrt(max(_lateral_var(tangent[v, 0], tangent[v, 1], cov[v]), 0.0))
            i += 1
    sig_sum += math.sqrt(max(var_hi, 0.0))
    length = 0.0
    for i in range(1, n):
        length += math.hypot(pts[i, 0] - pts[i - 1, 0], pts[i, 1] - pts[i - 1, 1])
    return length, sig_sum / n


@_jit
def _clip_count(s_vert: FloatArray, a: int, b: int, lo: float, hi: float, eps: float) -> int:
    c = 2
    for v in range(a, b):
        c += _inside_cuts(s_vert[v], lo, hi, eps)
    return c


@_jit
def pl_pair_geometry(
    t_xy: FloatArray,
    t_cov: FloatArray,
    t_off: IntArray,
    t_s: FloatArray,
    t_dir: FloatArray,
    t_tan: FloatArray,
    m_xy: FloatArray,
    m_cov: FloatArray,
    m_off: IntArray,
    m_s: FloatArray,
    m_dir: FloatArray,
    m_tan: FloatArray,
    ti: IntArray,
    mi: IntArray,
    cut_eps: float,
    min_overlap: float,
) -> Any:
    """Everything of ``_pl_core`` (:mod:`lbl.distances`) but the ring areas, for K pairs
    (track line ``ti[k]`` of the set ``t_*``, measurement line ``mi[k]`` of ``m_*``; each set
    given by the fields of a :class:`~lbl.distances.PolylineSet`).

    The ends of each line are located on the other (GEOS's arithmetic); each line is clipped
    between the feet of the other's ends (cut points interpolated, vertices within
    ``cut_eps`` of a cut dropped); per side the clipped length and the mean lateral σ over the
    clipped points; per pair the ring "clipped track forward, clipped measurement backward"
    (walked forward where the measurement runs against the track).

    Returns:
        ``(s_track (K, 2), s_meas (K, 2), reversed (K,), overlap (K,), lengths (2K,),
        sigmas (2K,), ring_xy (R, 2), ring_offsets (K + 1,))``; the sides of ``lengths`` and
        ``sigmas`` are [tracks, measurements].
    """
    k = ti.shape[0]
    t_first, t_last = t_off[ti], t_off[ti + 1] - 1
    m_first, m_last = m_off[mi], m_off[mi + 1] - 1
    a0 = locate_on_lines(t_xy, t_off, ti, m_xy[m_first])
    a1 = locate_on_lines(t_xy, t_off, ti, m_xy[m_last])
    b0 = locate_on_lines(m_xy, m_off, mi, t_xy[t_first])
    b1 = locate_on_lines(m_xy, m_off, mi, t_xy[t_last])
    s_t, s_m = np.empty((k, 2)), np.empty((k, 2))
    rev, overlap = np.empty(k, dtype=np.bool_), np.empty(k, dtype=np.bool_)
    start = np.zeros(2 * k + 1, dtype=np.int64)
    for p in range(k):
        rev[p] = a0[p] > a1[p]
        s_t[p, 0], s_t[p, 1] = min(a0[p], a1[p]), max(a0[p], a1[p])
        s_m[p, 0], s_m[p, 1] = min(b0[p], b1[p]), max(b0[p], b1[p])
        overlap[p] = s_t[p, 1] - s_t[p, 0] > min_overlap and s_m[p, 1] - s_m[p, 0] > min_overlap
    for q in range(2 * k):
        if q < k:
            c = _clip_count(t_s, t_off[ti[q]], t_off[ti[q] + 1], s_t[q, 0], s_t[q, 1], cut_eps)
        else:
            p = q - k
            c = _clip_count(m_s, m_off[mi[p]], m_off[mi[p] + 1], s_m[p, 0], s_m[p, 1], cut_eps)
        start[q + 1] = start[q] + c
    pts = np.empty((start[2 * k], 2))
    svals = np.empty(start[2 * k])
    lengths, sigmas = np.zeros(2 * k), np.zeros(2 * k)
    for q in range(2 * k):
        o0, o1 = start[q], start[q + 1]
        if q < k:
            lengths[q], sigmas[q] = _clip_side(
                t_xy, t_cov, t_s, t_dir, t_tan, t_off[ti[q]], t_off[ti[q] + 1],
                s_t[q, 0], s_t[q, 1], cut_eps, pts[o0:o1], svals[o0:o1],
            )  # fmt: skip
        else:
            p = q - k
            lengths[q], sigmas[q] = _clip_side(
                m_xy, m_cov, m_s, m_dir, m_tan, m_off[mi[p]], m_off[mi[p] + 1],
                s_m[p, 0], s_m[p, 1], cut_eps, pts[o0:o1], svals[o0:o1],
            )  # fmt: skip
    ring_off = np.zeros(k + 1, dtype=np.int64)
    for p in range(k):
        ring_off[p + 1] = (
            ring_off[p] + (start[p + 1] - start[p]) + (start[p + k + 1] - start[p + k])
        )
    ring = np.empty((ring_off[k], 2))
    for p in range(k):
        o, n_t = ring_off[p], start[p + 1] - start[p]
        ring[o : o + n_t] = pts[start[p] : start[p + 1]]
        m0, m1 = start[p + k], start[p + k + 1]
        if rev[p]:
            ring[o + n_t : ring_off[p + 1]] = pts[m0:m1]
        else:  # by decreasing arc length, equal ones in vertex order (a stable sort of −s)
            order = np.argsort(-svals[m0:m1], kind="mergesort")
            for i in range(m1 - m0):
                ring[o + n_t + i] = pts[m0 + order[i]]
    return s_t, s_m, rev, overlap, lengths, sigmas, ring, ring_off


@_jit
def _ring_area(ring: FloatArray) -> float:
    """Area of the region a closed ring (n, 2) winds around (winding number ≠ 0), m².

    The area :func:`shapely.make_valid` leaves of a polygon with this shell (both lobes of a
    ring that crosses itself), computed without noding: the plane is cut into vertical slabs at
    every vertex and every crossing of two edges; inside a slab no edges cross, so the region
    between two consecutive edges is a trapezoid, counted where the winding number is ≠ 0.
    """
    n = ring.shape[0]
    if n > 1 and ring[0, 0] == ring[n - 1, 0] and ring[0, 1] == ring[n - 1, 1]:
        n -= 1  # closed explicitly
    if n < 3:
        return 0.0
    edges = _ring_edges(ring[:n])
    if edges.shape[0] < 2:
        return 0.0
    xs = _slab_borders(ring[:n], edges)
    buf = np.empty((edges.shape[0], 4))
    area = 0.0
    for k in range(xs.shape[0] - 1):
        if xs[k] < xs[k + 1]:
            area += _slab_area(edges, xs[k], xs[k + 1], buf)
    return area


@_jit
def _ring_edges(ring: FloatArray) -> Any:
    """(E, 5) the non-vertical edges of a ring (n, 2) as (x_a, y_a, x_b, y_b, walk), x_a < x_b,
    walk = ±1 the direction they were walked in x."""
    n = ring.shape[0]
    edges = np.empty((n, 5))
    e_n = 0
    for i in range(n):
        x0, y0 = ring[i, 0], ring[i, 1]
        x1, y1 = ring[(i + 1) % n, 0], ring[(i + 1) % n, 1]
        if x0 < x1:
            edges[e_n] = (x0, y0, x1, y1, 1.0)
            e_n += 1
        elif x1 < x0:
            edges[e_n] = (x1, y1, x0, y0, -1.0)
            e_n += 1
    return edges[:e_n]


@_jit
def _slab_borders(ring: FloatArray, edges: FloatArray) -> Any:
    """Sorted x of every vertex and of every crossing of two edges."""
    e_n = edges.shape[0]
    xs = np.empty(ring.shape[0] + e_n * (e_n - 1) // 2)
    xs[: ring.shape[0]] = ring[:, 0]
    x_n = ring.shape[0]
    for i in range(e_n):
        for j in range(i + 1, e_n):
            lo, hi = max(edges[i, 0], edges[j, 0]), min(edges[i, 2], edges[j, 2])
            if not lo < hi:
                continue
            # the vertical distance between the two edges at both ends of their common span
            d_lo = _y_at(edges[i], lo) - _y_at(edges[j], lo)
            d_hi = _y_at(edges[i], hi) - _y_at(edges[j], hi)
            if (d_lo < 0.0 < d_hi) or (d_hi < 0.0 < d_lo):
                xs[x_n] = lo + (hi - lo) * (d_lo / (d_lo - d_hi))
                x_n += 1
    return np.sort(xs[:x_n])


@_jit
def _slab_area(edges: FloatArray, xl: float, xr: float, buf: FloatArray) -> float:
    """Area with winding number ≠ 0 in the slab xl < x < xr, which no two edges cross inside.

    ``buf`` (E, 4) is scratch: the spanning edges' y at the middle, left and right, and walk,
    sorted by y at the middle.
    """
    xm = 0.5 * (xl + xr)
    c = 0
    for i in range(edges.shape[0]):
        if edges[i, 0] <= xl and edges[i, 2] >= xr:
            ym = _y_at(edges[i], xm)
            q = c  # insertion by y at the slab's middle
            while q > 0 and buf[q - 1, 0] > ym:
                buf[q] = buf[q - 1]
                q -= 1
            buf[q] = (ym, _y_at(edges[i], xl), _y_at(edges[i], xr), edges[i, 4])
            c += 1
    area, winding = 0.0, 0.0
    for q in range(c - 1):
        winding += buf[q, 3]
        if winding != 0.0:
            area += 0.5 * ((buf[q + 1, 1] - buf[q, 1]) + (buf[q + 1, 2] - buf[q, 2])) * (xr - xl)
    return area


@_jit
def _y_at(edge: FloatArray, x: float) -> float:
    """y of a :func:`_ring_edges` edge at x (clamped to its ends)."""
    x0, y0, x1, y1 = float(edge[0]), float(edge[1]), float(edge[2]), float(edge[3])
    if x <= x0:
        return y0
    if x >= x1:
        return y1
    return y0 + (y1 - y0) * ((x - x0) / (x1 - x0))


@_jit
def ring_areas(ring_xy: FloatArray, ring_off: IntArray) -> Any:
    """(K,) :func:`_ring_area` of K rings given as (R, 2) vertices with (K + 1,) offsets."""
    k = ring_off.shape[0] - 1
    out = np.zeros(k)
    for p in range(k):
        out[p] = _ring_area(ring_xy[ring_off[p] : ring_off[p + 1]])
    return out


@_jit
def pl_residuals(
    area: FloatArray, lengths: FloatArray, sigmas: FloatArray, overlap: Any, innovation: bool
) -> Any:
    """d_PL = area / mean clipped length (∞ without overlap), σ_lat (the track's, or combined
    with the measurement's in ``innovation`` mode) and r = d_PL / σ_lat with the conventions
    of :class:`lbl.distances.PlDistances`: ``(dist, residual, sigma)``, each (K,)."""
    k = area.shape[0]
    dist, res, sig = np.empty(k), np.empty(k), np.empty(k)
    for p in range(k):
        len_t, len_m = lengths[p], lengths[p + k]
        mean_len = 0.5 * (len_t + len_m)
        dist[p] = area[p] / mean_len if overlap[p] and mean_len > 0 else math.inf
        sig[p] = math.hypot(sigmas[p], sigmas[p + k]) if innovation else sigmas[p]
        if sig[p] > 0:
            res[p] = dist[p] / sig[p]
        else:
            res[p] = math.inf if dist[p] > 0 else 0.0
        if math.isnan(sig[p]):
            res[p] = math.nan
        if math.isinf(dist[p]):
            res[p] = math.inf
    return dist, res, sig


# ---- PL association: the overhang rule --------------------------------------------------------


@_jit
def _point_at(xy: FloatArray, s_vert: FloatArray, start: int, stop: int, s: float) -> Any:
    seg, nxt = _segment_at(s_vert, start, stop, s)
    w = _lerp_w(s_vert, seg, nxt, s)
    return xy[seg, 0] + w * (xy[nxt, 0] - xy[seg, 0]), xy[seg, 1] + w * (xy[nxt, 1] - xy[seg, 1])


@_jit
def _unit(x: float, y: float) -> Any:
    n = math.hypot(x, y)
    if n > 0:
        return x / n, y / n
    return x, y


@_jit
def overhangs_continue(
    t_xy: FloatArray,
    t_off: IntArray,
    t_s: FloatArray,
    t_len: FloatArray,
    m_xy: FloatArray,
    m_off: IntArray,
    m_s: FloatArray,
    m_len: FloatArray,
    ti: IntArray,
    mi: IntArray,
    s_track: FloatArray,
    s_meas: FloatArray,
    min_overhang: float,
    cos_max: float,
) -> Any:
    """The overhang rule of the TFM's PL association (:func:`line_gate`; docs/tfm.md).

    Per pair k (track line ``ti[k]``, measurement line ``mi[k]``, overlaps ``s_track[k]`` and
    ``s_meas[k]`` (2,) in arc length): whether each overhang of the measurement of at least
    ``min_overhang`` runs within acos(``cos_max``) of the track's chord over the overlap
    (widened to ``min_overhang``), in either orientation.
    """
    k_n = ti.shape[0]
    ok = np.ones(k_n, dtype=np.bool_)
    for k in range(k_n):
        t, m = ti[k], mi[k]
        lt = t_len[t]
        mid = 0.5 * (s_track[k, 0] + s_track[k, 1])
        half = max(0.5 * (s_track[k, 1] - s_track[k, 0]), 0.5 * min_overhang)
        ax, ay = _point_at(t_xy, t_s, t_off[t], t_off[t + 1], min(max(mid - half, 0.0), lt))
        bx, by = _point_at(t_xy, t_s, t_off[t], t_off[t + 1], min(max(mid + half, 0.0), lt))
        ux, uy = _unit(bx - ax, by - ay)
        for side in range(2):
            lo = 0.0 if side == 0 else s_meas[k, 1]
            hi = s_meas[k, 0] if side == 0 else m_len[m]
            if not hi - lo >= min_overhang:
                continue
            px, py = _point_at(m_xy, m_s, m_off[m], m_off[m + 1], lo)
            qx, qy = _point_at(m_xy, m_s, m_off[m], m_off[m + 1], hi)
            vx, vy = _unit(qx - px, qy - py)
            if not abs(vx * ux + vy * uy) >= cos_max:
                ok[k] = False
    return ok


# ---- the tracker's per-cycle bookkeeping ------------------------------------------------------


@_jit
def bbox(xy: FloatArray) -> Any:
    """(4,) bounding box (x_min, y_min, x_max, y_max) of (n ≥ 1, 2) points."""
    box = np.empty(4)
    box[0], box[1], box[2], box[3] = xy[0, 0], xy[0, 1], xy[0, 0], xy[0, 1]
    for v in range(1, xy.shape[0]):
        box[0] = min(box[0], xy[v, 0])
        box[1] = min(box[1], xy[v, 1])
        box[2] = max(box[2], xy[v, 0])
        box[3] = max(box[3], xy[v, 1])
    return box


@_jit
def ragged_boxes(xy: FloatArray, offsets: IntArray) -> Any:
    """(T, 4) :func:`bbox` of every polyline of a ragged set (≥ 1 vertex each)."""
    t_n = offsets.shape[0] - 1
    box = np.empty((t_n, 4))
    for t in range(t_n):
        box[t] = bbox(xy[offsets[t] : offsets[t + 1]])
    return box


@_jit
def boxes_near(box: FloatArray, lo: FloatArray, hi: FloatArray) -> Any:
    """(T,) bool: which boxes (T, 4) overlap the window [lo, hi] ((2,) corners)."""
    out = np.empty(box.shape[0], dtype=np.bool_)
    for t in range(box.shape[0]):
        out[t] = (
            box[t, 0] <= hi[0] and box[t, 1] <= hi[1] and box[t, 2] >= lo[0] and box[t, 3] >= lo[1]
        )
    return out


@_jit
def box_pairs(box_a: FloatArray, box_b: FloatArray, gap: float) -> Any:
    """``(a, b)`` index pairs, in row-major order, of boxes (A, 4) and (B, 4) closer than
    ``gap`` on both axes."""
    na, nb = box_a.shape[0], box_b.shape[0]
    pa = np.empty(na * nb, dtype=np.int64)
    pb = np.empty(na * nb, dtype=np.int64)
    n = 0
    for i in range(na):
        for j in range(nb):
            if (
                box_a[i, 0] - gap <= box_b[j, 2]
                and box_b[j, 0] - gap <= box_a[i, 2]
                and box_a[i, 1] - gap <= box_b[j, 3]
                and box_b[j, 1] - gap <= box_a[i, 3]
            ):
                pa[n], pb[n] = i, j
                n += 1
    return pa[:n], pb[:n]


@_jit
def window_range(xy: FloatArray, lo: int, hi: int, box: FloatArray, margin: float) -> Any:
    """Vertex range ``[a, b)`` of the polyline ``xy[lo:hi]`` covering its part near a bounding
    box (4,) plus ``margin``, with one vertex either side (segments crossing the box are kept),
    at least two vertices; the whole line when no vertex is near. Relative to ``lo``."""
    n = hi - lo
    first, last = -1, -1
    for v in range(n):
        x, y = xy[lo + v, 0], xy[lo + v, 1]
        if (
            x >= box[0] - margin
            and x <= box[2] + margin
            and y >= box[1] - margin
            and y <= box[3] + margin
        ):
            if first < 0:
                first = v
            last = v
    if first < 0:
        return 0, n
    a, b = max(first - 1, 0), min(last + 2, n)
    if b - a < 2:
        a, b = max(b - 2, 0), min(max(b, 2), n)
    return a, b


@_jit
def window_pieces(
    xy: FloatArray, cov: FloatArray, offsets: IntArray, rows: IntArray, boxes: FloatArray,
    margin: float,
) -> Any:  # fmt: skip
    """The :func:`window_range` piece of polyline ``rows[k]`` near ``boxes[k]``, for every k,
    concatenated: ``(xy, cov, offsets)``."""
    k_n = rows.shape[0]
    a = np.empty(k_n, dtype=np.int64)
    b = np.empty(k_n, dtype=np.int64)
    off = np.zeros(k_n + 1, dtype=np.int64)
    for k in range(k_n):
        lo = offsets[rows[k]]
        wa, wb = window_range(xy, lo, offsets[rows[k] + 1], boxes[k], margin)
        a[k], b[k] = lo + wa, lo + wb
        off[k + 1] = off[k] + wb - wa
    out_xy = np.empty((off[k_n], 2))
    out_cov = np.empty((off[k_n], 2, 2))
    for k in range(k_n):
        out_xy[off[k] : off[k + 1]] = xy[a[k] : b[k]]
        out_cov[off[k] : off[k + 1]] = cov[a[k] : b[k]]
    return out_xy, out_cov, off


@_jit
def motion_noise(
    xy: FloatArray, cov: FloatArray, offsets: IntArray, q_s: FloatArray, q_turn: FloatArray,
    s: float, turn: float, q_pos: float, q_ang: float, px: float, py: float,
    step_m: float, step_rad: float,
) -> Any:  # fmt: skip
    """Add the motion-step noise Q, in place, to the tracks (ragged ``xy``/``cov``) due for it.

    A track is due once it has been carried ``step_m`` or turned ``step_rad`` since it last got
    Q (path length and turn angle at ``q_s``/``q_turn``; the caller moves them to s, turn):
    σ² = ``q_pos``·Δs on both axes plus ``q_ang``·Δψ[°] as a rotation about the vehicle at
    (px, py): Σ + σ²_s·I + σ²_ψ·p⊥p⊥ᵀ, p⊥ the vertex's offset from the vehicle turned by 90°.

    Returns:
        (D,) int64, the due tracks.
    """
    t_n = offsets.shape[0] - 1
    due = np.empty(t_n, dtype=np.int64)
    n_due = 0
    for t in range(t_n):
        ds, dpsi = s - q_s[t], turn - q_turn[t]
        if ds < step_m and dpsi < step_rad:
            continue  # variance-additive: what is not applied now is applied later
        due[n_due] = t
        n_due += 1
        vp = q_pos * max(ds, 0.0)
        va = q_ang * (max(dpsi, 0.0) * (180.0 / math.pi))
        for v in range(offsets[t], offsets[t + 1]):
            p0, p1 = -(xy[v, 1] - py), xy[v, 0] - px
            cov[v, 0, 0] = (cov[v, 0, 0] + vp) + (va * p0) * p0
            cov[v, 0, 1] = (cov[v, 0, 1] + 0.0) + (va * p0) * p1
            cov[v, 1, 0] = (cov[v, 1, 0] + 0.0) + (va * p1) * p0
            cov[v, 1, 1] = (cov[v, 1, 1] + vp) + (va * p1) * p1
    return due[:n_due]


# ---- map index --------------------------------------------------------------------------------


@_jit
def segment_distances(q: FloatArray, a: FloatArray, b: FloatArray) -> Any:
    """(K,) Euclidean distance of points q (K, 2) to segments a–b (K, 2) each (a == b: a
    point), the arithmetic of :func:`lbl.mapindex.segment_distance`."""
    out = np.empty(q.shape[0])
    for k in range(q.shape[0]):
        out[k] = _seg_dist(q[k, 0], q[k, 1], a[k, 0], a[k, 1], b[k, 0], b[k, 1])
    return out


# ---- the PLM's sensor model: one compiled pass per landmark kind -----------------------------
#
# For every particle group (a set of particles with the pose the candidate search is centred on
# and its spreads), every observation and its map candidates, the kernels compute r² for every
# particle of the group and fold it into ln ω with the closed form of spec §7 step 4:
# ln max(ν, 1 − Π_j (1 − e^{−r²/2})), in log space (log1p / expm1). Terms with r² ≥ ``skip_r2``
# are left out: each is below ν·e⁻¹⁵ (see :func:`lbl.plm.sog_log_likelihood`).


@_jit
def valid_tracks(
    xy: FloatArray, cov: FloatArray, offsets: IntArray, belief: FloatArray, min_llr: float
) -> Any:
    """(n,) bool: tracks with belief ≥ ``min_llr`` whose every vertex is finite with a finite,
    positive-definite covariance (σ_xx > 0, det > 0): what the particle filter observes."""
    n = belief.shape[0]
    keep = np.empty(n, dtype=np.bool_)
    for i in range(n):
        ok = belief[i] >= min_llr
        for v in range(offsets[i], offsets[i + 1]):
            if not ok:
                break
            c = cov[v]
            det = c[0, 0] * c[1, 1] - c[0, 1] * c[1, 0]
            ok = (
                math.isfinite(xy[v, 0]) and math.isfinite(xy[v, 1]) and math.isfinite(c[0, 0])
                and math.isfinite(c[0, 1]) and math.isfinite(c[1, 0]) and math.isfinite(c[1, 1])
                and det > 0.0 and c[0, 0] > 0.0
            )  # fmt: skip
        keep[i] = ok
    return keep


@_jit
def grid_query(
    keys: IntArray, start: IntArray, items: IntArray, origin: FloatArray, cell: float,
    shape: IntArray, a: FloatArray, b: FloatArray, cx: float, cy: float, radius: float,
) -> Any:  # fmt: skip
    """Items (segments a–b, (M, 2) each) within ``radius`` of (cx, cy), sorted: the cells of
    a uniform grid (``lbl.mapindex._Grid``: sorted cell ``keys`` = ix · ny + iy with their item
    runs ``start`` into ``items``) that the query circle's box meets, then the exact
    point-to-segment distance (:func:`_seg_dist`, as :func:`segment_distances`)."""
    nx, ny = shape[0], shape[1]
    ix0 = max(math.floor((cx - radius - origin[0]) / cell), 0)
    ix1 = min(math.floor((cx + radius - origin[0]) / cell), nx - 1)
    iy0 = max(math.floor((cy - radius - origin[1]) / cell), 0)
    iy1 = min(math.floor((cy + radius - origin[1]) / cell), ny - 1)
    seen = np.zeros(a.shape[0], dtype=np.bool_)
    out = np.empty(a.shape[0], dtype=np.int64)
    n = 0
    for ix in range(ix0, ix1 + 1):
        for iy in range(iy0, iy1 + 1):
            key = ix * ny + iy
            p = np.searchsorted(keys, key)
            if p >= keys.shape[0] or keys[p] != key:
                continue
            for q in range(start[p], start[p + 1]):
                it = items[q]
                if seen[it]:
                    continue
                seen[it] = True
                if _seg_dist(cx, cy, a[it, 0], a[it, 1], b[it, 0], b[it, 1]) <= radius:
                    out[n] = it
                    n += 1
    return np.sort(out[:n])


@_jit
def particle_groups(poses: Any, center: Any, po: Any, dl: Any, pl: Any) -> Any:
    """The particles split into a core (90 %) and the outliers (far recovery particles, say),
    so that the core's candidate search radius is not widened by the outliers'
    (``lbl.plm.sog_log_likelihood``): the metric is the distance from ``center`` plus the
    heading difference times the reach of the observations (PO/DL/PL points (n, 2) in the
    vehicle frame; 30 m without any); the core is the metric up to its 90 % quantile (NumPy's
    linear rule). Fewer than 50 particles stay one group.

    Returns:
        ``(order, gstart, spread)``: (F,) particle indices grouped, (G + 1,) the groups'
        starts, (G, 2) each group's largest distance (m) and heading difference (rad).
    """
    f = poses.shape[0]
    dist, dyaw = np.empty(f), np.empty(f)
    for t in range(f):
        dist[t] = math.hypot(poses[t, 0] - center[0], poses[t, 1] - center[1])
        w = (poses[t, 2] - center[2] + math.pi) % (2.0 * math.pi) - math.pi
        dyaw[t] = math.pi if w == -math.pi else abs(w)
    core = np.ones(f, dtype=np.bool_)
    if f >= 50:
        reach = -1.0
        for pts in (po, dl, pl):
            for i in range(pts.shape[0]):
                reach = max(reach, math.hypot(pts[i, 0], pts[i, 1]))
        reach = 30.0 if reach < 0.0 else reach
        metric = dist + dyaw * reach
        srt = np.sort(metric)
        pos = 0.9 * (f - 1)
        lo = int(pos)
        q = srt[lo] + (srt[lo + 1] - srt[lo]) * (pos - lo)
        core = metric <= q
    n_core = int(core.sum())
    order = np.concatenate((np.flatnonzero(core), np.flatnonzero(~core)))
    sizes = [n for n in (n_core, f - n_core) if n > 0]
    gstart = np.zeros(len(sizes) + 1, dtype=np.int64)
    spread = np.zeros((len(sizes), 2))
    for g in range(len(sizes)):
        gstart[g + 1] = gstart[g] + sizes[g]
        for k in range(gstart[g], gstart[g + 1]):
            spread[g, 0] = max(spread[g, 0], dist[order[k]])
            spread[g, 1] = max(spread[g, 1], dyaw[order[k]])
    return order.astype(np.int64), gstart, spread


@_jit
def _eig_max(cxx: float, cxy: float, cyy: float) -> float:
    """Largest eigenvalue of the symmetric 2×2 matrix [[cxx, cxy], [cxy, cyy]]."""
    h = 0.5 * (cxx + cyy)
    return h + math.sqrt(0.25 * (cxx - cyy) ** 2 + cxy * cxy)


@_jit
def _rot_cov(cov: Any, c: float, s: float) -> tuple[float, float, float]:
    """(xx, xy, yy) of R Σ Rᵀ for the 2×2 ``cov`` and R the rotation by (cos, sin) = (c, s)."""
    a, b, d = cov[0, 0], 0.5 * (cov[0, 1] + cov[1, 0]), cov[1, 1]
    xx = c * c * a - 2.0 * c * s * b + s * s * d
    xy = c * s * (a - d) + (c * c - s * s) * b
    yy = s * s * a + 2.0 * c * s * b + c * c * d
    return xx, xy, yy


@_jit
def _inv_entries(xx: float, xy: float, yy: float) -> tuple[float, float, float]:
    """(a, b, c) of [[xx, xy], [xy, yy]]⁻¹ = [[a, b], [b, c]]."""
    det = xx * yy - xy * xy
    return yy / det, -xy / det, xx / det


@_jit
def _seg_dist(px: float, py: float, ax: float, ay: float, bx: float, by: float) -> float:
    """Euclidean distance of (px, py) to the segment a–b (a point where a == b)."""
    dx, dy = bx - ax, by - ay
    dd = dx * dx + dy * dy
    t = ((px - ax) * dx + (py - ay) * dy) / dd if dd > 0.0 else 0.0
    t = min(max(t, 0.0), 1.0)
    return math.hypot(px - (ax + t * dx), py - (ay + t * dy))


@_jit
def _centre_points(xy: Any, center: Any) -> Any:
    """(n, 2) vehicle-frame points placed with the pose ``center``, and their ranges (n,)."""
    c, s = math.cos(center[2]), math.sin(center[2])
    q = np.empty((xy.shape[0], 2))
    rng = np.empty(xy.shape[0])
    for i in range(xy.shape[0]):
        x, y = xy[i, 0], xy[i, 1]
        q[i, 0] = center[0] + c * x - s * y
        q[i, 1] = center[1] + s * x + c * y
        rng[i] = math.hypot(x, y)
    return q, rng


@_jit
def _base_radius(cov: Any, lam_extra: float, r_cut_sq: float) -> Any:
    """√(r_cut² λ) + 1e-6 per covariance (n, 2, 2), λ its largest eigenvalue + ``lam_extra``:
    the search radius of a point before the particles' spread."""
    out = np.empty(cov.shape[0])
    for i in range(cov.shape[0]):
        lam = _eig_max(cov[i, 0, 0], 0.5 * (cov[i, 0, 1] + cov[i, 1, 0]), cov[i, 1, 1])
        out[i] = math.sqrt(r_cut_sq * (lam + lam_extra)) + 1e-6
    return out


@_jit
def _max_eig(cov: Any) -> float:
    """Largest eigenvalue over covariances (n, 2, 2); 0 without any."""
    m = 0.0
    for i in range(cov.shape[0]):
        m = max(m, _eig_max(cov[i, 0, 0], 0.5 * (cov[i, 0, 1] + cov[i, 1, 0]), cov[i, 1, 1]))
    return m


@_jit
def _particle_trig(poses: Any, idx: Any) -> tuple[Any, Any]:
    """cos ψ and sin ψ of the particles ``idx``."""
    c = np.empty(idx.size)
    s = np.empty(idx.size)
    for t in range(idx.size):
        c[t], s[t] = math.cos(poses[idx[t], 2]), math.sin(poses[idx[t], 2])
    return c, s


@_jit
def _fold_term(acc: Any, r2: float, t: int, skip_r2: float) -> None:
    """acc[t] += ln(1 − e^{−r²/2}) unless r² ≥ ``skip_r2`` (or NaN)."""
    if r2 < skip_r2:
        acc[t] += math.log1p(-math.exp(-0.5 * r2))


@_jit
def _close_observation(acc: Any, idx: Any, weight: float, log_nu: float, ll: Any) -> None:
    """ll[idx] += b_i ln max(ν, 1 − e^{acc}) (acc = Σ_j ln(1 − p_j) per particle)."""
    for t in range(idx.size):
        a = acc[t]
        lp = math.log(-math.expm1(a)) if a < 0.0 else -math.inf
        ll[idx[t]] += weight * max(lp, log_nu)


@_jit
def _point_pair_inverses(
    zc: Any, i: int, mc: Any, j: int, cc: float, sc: float, innovation: bool, w: Any
) -> None:
    """Inverse covariances (a, b, c) of observation ``i``'s and map landmark ``j``'s vertex
    pairings into ``w`` (P, 3): PO the one pair, DL (map end, observed end) = (0, 0), (1, 1),
    (1, 0), (0, 1); map covariances rotated by (cos, sin) = (cc, sc) when ``innovation``."""
    nv = zc.shape[1]
    for p in range(1 if nv == 1 else 4):
        a_end = (0, 1, 1, 0)[p] if nv == 2 else 0
        b_end = (0, 1, 0, 1)[p] if nv == 2 else 0
        xx = zc[i, b_end, 0, 0]
        xy = 0.5 * (zc[i, b_end, 0, 1] + zc[i, b_end, 1, 0])
        yy = zc[i, b_end, 1, 1]
        if innovation:
            mxx, mxy, myy = _rot_cov(mc[j, a_end], cc, sc)
            xx, xy, yy = xx + mxx, xy + mxy, yy + myy
        w[p, 0], w[p, 1], w[p, 2] = _inv_entries(xx, xy, yy)


@_jit
def _maha(vx: float, vy: float, w: Any, p: int) -> Any:
    """vᵀ W v with W = [[a, b], [b, c]] = ``w[p]``."""
    return vx * (w[p, 0] * vx + w[p, 1] * vy) + vy * (w[p, 1] * vx + w[p, 2] * vy)


@_jit
def _point_r2(
    m: Any, j: int, z: Any, i: int, w: Any, px: float, py: float, c: float, s: float
) -> Any:
    """r² of observation ``i`` against map landmark ``j`` for the particle (px, py, cos, sin):
    PO the squared Mahalanobis distance, DL the smaller of the straight and the crossed
    pairing's mean over both ends."""
    dx, dy = m[j, 0, 0] - px, m[j, 0, 1] - py
    x0, y0 = c * dx + s * dy, c * dy - s * dx
    if m.shape[1] == 1:
        return _maha(x0 - z[i, 0, 0], y0 - z[i, 0, 1], w, 0)
    dx, dy = m[j, 1, 0] - px, m[j, 1, 1] - py
    x1, y1 = c * dx + s * dy, c * dy - s * dx
    d00 = _maha(x0 - z[i, 0, 0], y0 - z[i, 0, 1], w, 0)
    d11 = _maha(x1 - z[i, 1, 0], y1 - z[i, 1, 1], w, 1)
    d10 = _maha(x1 - z[i, 0, 0], y1 - z[i, 0, 1], w, 2)
    d01 = _maha(x0 - z[i, 1, 0], y0 - z[i, 1, 1], w, 3)
    return min(0.5 * (d00 + d11), 0.5 * (d10 + d01))


@_jit
def sog_points(
    z: Any, zc: Any, weight: Any, m: Any, mc: Any, poses: Any, order: Any, gstart: Any,
    spread: Any, center: Any, r_cut_sq: float, innovation: bool, log_nu: float,
    skip_r2: float, ll: Any,
) -> Any:  # fmt: skip
    """The sum-of-Gaussians terms of the PO (n = 1) or DL (n = 2) observations, added to ``ll``.

    Args:
        z, zc: (N, n, 2) observed vertices in the vehicle frame and (N, n, 2, 2) their
            covariances; ``weight`` (N,) b_i.
        m, mc: (M, n, 2) the section's landmarks, ENU, and (M, n, 2, 2) their covariances.
        poses: (F, 3) particles; ``order`` (F,) particle indices grouped, ``gstart`` (G + 1,)
            the groups' starts in ``order``; ``spread`` (G, 2) each group's largest distance
            (m) and heading difference (rad) from ``center`` (3,), the search's pose.
        r_cut_sq: the cut-off r²; ``innovation``: S = Σ_obs + Σ_map (else Σ_obs).
        log_nu: ln ν; ``skip_r2``: r² from which a term is left out.
        ll: (F,) ln ω, added to in place.

    Returns:
        ``(used, pairs)``: (G,) observations with a candidate per group, and Σ over the groups
        of candidate pairs × group size.
    """
    n_obs, nv, m_n, g_n = z.shape[0], z.shape[1], m.shape[0], gstart.shape[0] - 1
    used = np.zeros(g_n, dtype=np.int64)
    pairs = 0.0
    q, reach = _centre_points(z.reshape(-1, 2), center)
    lam_map = _max_eig(mc.reshape(-1, 2, 2)) if innovation else 0.0
    base = _base_radius(zc.reshape(-1, 2, 2), lam_map, r_cut_sq)
    cc, sc = math.cos(-center[2]), math.sin(-center[2])
    cand = np.empty(m_n, dtype=np.int64)
    w = np.empty((4, 3))
    acc = np.empty(poses.shape[0])
    for g in range(g_n):
        idx = order[gstart[g] : gstart[g + 1]]
        cos_f, sin_f = _particle_trig(poses, idx)
        for i in range(n_obs):
            k = 0
            for j in range(m_n):
                for e in range(nv):
                    v = i * nv + e
                    r = spread[g, 0] + spread[g, 1] * reach[v] + base[v]
                    ax, ay, bx, by = m[j, 0, 0], m[j, 0, 1], m[j, nv - 1, 0], m[j, nv - 1, 1]
                    if _seg_dist(q[v, 0], q[v, 1], ax, ay, bx, by) <= r:
                        cand[k] = j
                        k += 1
                        break
            if k == 0:
                for t in range(idx.size):
                    ll[idx[t]] += weight[i] * log_nu
                continue
            used[g] += 1
            pairs += k * idx.size
            acc[: idx.size] = 0.0
            for c in range(k):
                j = cand[c]
                _point_pair_inverses(zc, i, mc, j, cc, sc, innovation, w)
                for t in range(idx.size):
                    p = poses[idx[t]]
                    r2 = _point_r2(m, j, z, i, w, p[0], p[1], cos_f[t], sin_f[t])
                    _fold_term(acc, r2, t, skip_r2)
            _close_observation(acc, idx, weight[i], log_nu, ll)
    return used, pairs


@_jit
def _length_weights_into(xy: Any, lo: int, hi: int, out: Any) -> None:
    """Half the length of each vertex's neighbour segments, vertices lo … hi − 1 of one
    polyline, into ``out[: hi − lo]``."""
    out[: hi - lo] = 0.0
    for v in range(lo, hi - 1):
        half = 0.5 * math.hypot(xy[v + 1, 0] - xy[v, 0], xy[v + 1, 1] - xy[v, 1])
        out[v - lo] += half
        out[v + 1 - lo] += half


@_jit
def _on_polyline(px: float, py: float, xy: Any, lo: int, hi: int) -> bool:
    """Whether (px, py) falls on the polyline ``xy[lo:hi]``: its closest point (the first
    nearest segment) is not clamped to the first or the last vertex."""
    best, off = math.inf, True
    for k in range(lo, hi - 1):
        ax, ay = xy[k, 0], xy[k, 1]
        dx, dy = xy[k + 1, 0] - ax, xy[k + 1, 1] - ay
        dd = dx * dx + dy * dy
        t_raw = ((px - ax) * dx + (py - ay) * dy) / dd if dd > 0.0 else 0.0
        t = min(max(t_raw, 0.0), 1.0)
        d2 = (px - ax - t * dx) ** 2 + (py - ay - t * dy) ** 2
        if d2 < best:
            best = d2
            off = (k == lo and t_raw < 0.0) or (k == hi - 2 and t_raw > 1.0)
    return not off


@_jit
def _line_candidates(
    q: Any, radius: Any, lo: int, hi: int, seg_a: Any, seg_b: Any, seg_line: Any
) -> Any:
    """Sorted keys (line · n + vertex) · S + segment of the (vertex, segment) pairs of one
    observed polyline (vertices lo … hi − 1, n = hi − lo, centred points ``q``) whose distance
    is within the vertex's ``radius``; a bounding-box test first."""
    n, s_n = hi - lo, seg_a.shape[0]
    x0, y0, x1, y1 = math.inf, math.inf, -math.inf, -math.inf
    for v in range(lo, hi):
        x0, x1 = min(x0, q[v, 0] - radius[v]), max(x1, q[v, 0] + radius[v])
        y0, y1 = min(y0, q[v, 1] - radius[v]), max(y1, q[v, 1] + radius[v])
    keys = np.empty(n * s_n, dtype=np.int64)
    k = 0
    for s in range(s_n):
        ax, ay, bx, by = seg_a[s, 0], seg_a[s, 1], seg_b[s, 0], seg_b[s, 1]
        if max(ax, bx) < x0 or min(ax, bx) > x1 or max(ay, by) < y0 or min(ay, by) > y1:
            continue
        for v in range(lo, hi):
            if _seg_dist(q[v, 0], q[v, 1], ax, ay, bx, by) <= radius[v]:
                keys[k] = (seg_line[s] * n + (v - lo)) * s_n + s
                k += 1
    return np.sort(keys[:k])


@_jit
def _vertex_best(
    xy: Any, cov: Any, v: int, seg_a: Any, seg_b: Any, seg_cov: Any, first: Any, last: Any,
    keys: Any, e0: int, e1: int, poses: Any, idx: Any, cos_f: Any, sin_f: Any, rot: Any,
    innovation: bool, best: Any, on: Any,
) -> None:  # fmt: skip
    """Per particle, the squared Mahalanobis distance d² of observed vertex ``v`` to its
    nearest candidate segment (keys e0 … e1 − 1) and whether it falls on the line there (the
    nearest segment's foot is not clamped off the line's first or last vertex)."""
    s_n = seg_a.shape[0]
    best[: idx.size] = math.inf
    on[: idx.size] = 0.0
    zx, zy = xy[v, 0], xy[v, 1]
    for e in range(e0, e1):
        s = keys[e] % s_n
        sxx = cov[v, 0, 0]
        sxy = 0.5 * (cov[v, 0, 1] + cov[v, 1, 0])
        syy = cov[v, 1, 1]
        if innovation:
            mxx, mxy, myy = _rot_cov(seg_cov[s], rot[0], rot[1])
            sxx, sxy, syy = sxx + mxx, sxy + mxy, syy + myy
        wa, wb, wc = _inv_entries(sxx, sxy, syy)
        for t in range(idx.size):
            p = poses[idx[t]]
            c, sn = cos_f[t], sin_f[t]
            dx, dy = seg_a[s, 0] - p[0], seg_a[s, 1] - p[1]
            ax, ay = c * dx + sn * dy, c * dy - sn * dx
            dx, dy = seg_b[s, 0] - p[0], seg_b[s, 1] - p[1]
            bx, by = c * dx + sn * dy, c * dy - sn * dx
            ux, uy, dx, dy = zx - ax, zy - ay, bx - ax, by - ay
            wdx, wdy = wa * dx + wb * dy, wb * dx + wc * dy
            dwd = dx * wdx + dy * wdy
            t_raw = (ux * wdx + uy * wdy) / dwd if dwd > 0.0 else 0.0
            tt = min(max(t_raw, 0.0), 1.0)
            rx, ry = ux - tt * dx, uy - tt * dy
            d2 = rx * (wa * rx + wb * ry) + ry * (wb * rx + wc * ry)
            free = not ((first[s] and t_raw < 0.0) or (last[s] and t_raw > 1.0))
            if d2 < best[t]:
                best[t], on[t] = d2, 1.0 if free else 0.0
            elif d2 == best[t] and free:
                on[t] = 1.0


@_jit
def _fold_line(
    keys: Any, a: int, lo: int, hi: int, xy: Any, cov: Any, q: Any, wlen: Any, seg_a: Any,
    seg_b: Any, seg_cov: Any, first: Any, last: Any, line_xy: Any, line_lo: Any,
    line_hi: Any, poses: Any, idx: Any, cos_f: Any, sin_f: Any, rot: Any, innovation: bool,
    r_cut_sq: float, skip_r2: float, scratch: Any, acc: Any,
) -> int:  # fmt: skip
    """r² of one (observation, map line) pair per particle — the candidates ``keys[a:b]`` of
    the line of ``keys[a]`` — folded into ``acc``; returns b."""
    n, s_n = hi - lo, seg_a.shape[0]
    j = keys[a] // (n * s_n)
    has = np.zeros(n, dtype=np.bool_)
    b = a
    while b < keys.size and keys[b] // (n * s_n) == j:
        has[(keys[b] // s_n) % n] = True
        b += 1
    far = 0.0  # vertices without a candidate on the line: r_cut² if they fall on it
    for v in range(n if line_lo.size else 0):
        if not has[v] and _on_polyline(q[lo + v, 0], q[lo + v, 1], line_xy, line_lo[j], line_hi[j]):
            far += wlen[v]
    num, den, best, on = scratch[0], scratch[1], scratch[2], scratch[3]
    num[: idx.size] = far * r_cut_sq
    den[: idx.size] = far
    e = a
    while e < b:
        v = (keys[e] // s_n) % n
        e1 = e
        while e1 < b and (keys[e1] // s_n) % n == v:
            e1 += 1
        _vertex_best(
            xy, cov, lo + v, seg_a, seg_b, seg_cov, first, last, keys, e, e1, poses, idx,
            cos_f, sin_f, rot, innovation, best, on,
        )  # fmt: skip
        for t in range(idx.size):
            if on[t] > 0.0:
                num[t] += wlen[v] * min(best[t], r_cut_sq)
                den[t] += wlen[v]
        e = e1
    for t in range(idx.size):
        _fold_term(acc, num[t] / den[t] if den[t] > 0.0 else math.inf, t, skip_r2)
    return b


@_jit
def sog_lines(
    xy: Any, cov: Any, off: Any, weight: Any, seg_a: Any, seg_b: Any, seg_cov: Any,
    seg_line: Any, seg_first: Any, seg_last: Any, line_xy: Any, line_lo: Any, line_hi: Any,
    poses: Any, order: Any, gstart: Any, spread: Any, center: Any, r_cut_sq: float,
    innovation: bool, log_nu: float, skip_r2: float, ll: Any,
) -> Any:  # fmt: skip
    """The sum-of-Gaussians terms of the PL observations, added to ``ll``.

    r² of an (observation, map line) pair: the length-weighted mean of min(d², r_cut²) over
    the observed vertices that fall on the line, ∞ where none does. Vertices without a
    candidate segment on the line count with r_cut² if they fall on it under ``center`` (the
    whole line ``line_xy[line_lo[j]:line_hi[j]]``; none without lines).

    Args:
        xy, cov, off: (V, 2) observed vertices (vehicle frame), (V, 2, 2) their covariances,
            (N + 1,) the polylines' vertex offsets; ``weight`` (N,) b_i.
        seg_a, seg_b, seg_cov: (S, 2) the section's segments, ENU, and (S, 2, 2) their
            covariances; ``seg_line`` (S,) their line; ``seg_first``/``seg_last`` (S,) whether
            a segment starts / ends its line.
        line_xy, line_lo, line_hi: the section's whole lines, (L,) vertex ranges.
        poses … ll: as :func:`sog_points`.

    Returns:
        ``(used, pairs)`` as :func:`sog_points` (pairs: (observation, map line) pairs).
    """
    n_obs, g_n = off.shape[0] - 1, gstart.shape[0] - 1
    used = np.zeros(g_n, dtype=np.int64)
    pairs = 0.0
    q, reach = _centre_points(xy, center)
    base = _base_radius(cov, _max_eig(seg_cov) if innovation else 0.0, r_cut_sq)
    rot = np.array([math.cos(-center[2]), math.sin(-center[2])])
    f_n = poses.shape[0]
    acc = np.empty(f_n)
    scratch = np.empty((4, f_n))  # num, den, best d², on the line
    n_max = 1
    for o in range(n_obs):
        n_max = max(n_max, off[o + 1] - off[o])
    wlen = np.empty(n_max)
    radius = np.empty(xy.shape[0])
    for g in range(g_n):
        idx = order[gstart[g] : gstart[g + 1]]
        cos_f, sin_f = _particle_trig(poses, idx)
        for v in range(xy.shape[0]):
            radius[v] = spread[g, 0] + spread[g, 1] * reach[v] + base[v]
        for o in range(n_obs):
            lo, hi = off[o], off[o + 1]
            keys = _line_candidates(q, radius, lo, hi, seg_a, seg_b, seg_line)
            if keys.size == 0:
                for t in range(idx.size):
                    ll[idx[t]] += weight[o] * log_nu
                continue
            used[g] += 1
            _length_weights_into(xy, lo, hi, wlen)
            acc[: idx.size] = 0.0
            a = 0
            while a < keys.size:
                b = _fold_line(
                    keys, a, lo, hi, xy, cov, q, wlen, seg_a, seg_b, seg_cov, seg_first,
                    seg_last, line_xy, line_lo, line_hi, poses, idx, cos_f, sin_f, rot,
                    innovation, r_cut_sq, skip_r2, scratch, acc,
                )  # fmt: skip
                pairs += idx.size
                a = b
            _close_observation(acc, idx, weight[o], log_nu, ll)
    return used, pairs


# ---- association ------------------------------------------------------------------------------


@_jit
def greedy_dense(cost: FloatArray) -> Any:
    """:func:`lbl.association.greedy_assignment` of a dense (R, C) matrix: the finite entries
    in order of (cost, row, column), each taken if its row and column are still free.

    Returns:
        ``(rows, cols)`` int64, sorted by row.
    """
    nr, nc = cost.shape
    k = 0
    r = np.empty(nr * nc, dtype=np.int64)
    c = np.empty(nr * nc, dtype=np.int64)
    v = np.empty(nr * nc)
    for i in range(nr):
        for j in range(nc):
            if np.isfinite(cost[i, j]):
                r[k], c[k], v[k] = i, j, cost[i, j]
                k += 1
    order = np.argsort(v[:k], kind="mergesort")  # stable: ties stay in (row, column) order
    row_of_col = np.full(nc, -1, dtype=np.int64)
    col_of_row = np.full(nr, -1, dtype=np.int64)
    for e in order:
        if col_of_row[r[e]] < 0 and row_of_col[c[e]] < 0:
            col_of_row[r[e]] = c[e]
            row_of_col[c[e]] = r[e]
    n = 0
    for i in range(nr):
        n += col_of_row[i] >= 0
    rows = np.empty(n, dtype=np.int64)
    cols = np.empty(n, dtype=np.int64)
    n = 0
    for i in range(nr):
        if col_of_row[i] >= 0:
            rows[n], cols[n] = i, col_of_row[i]
            n += 1
    return rows, cols


# ---- innovation (spec §6.6): point and polyline updates ---------------------------------------


@_jit
def _arc_length(p: FloatArray) -> Any:
    acc = np.zeros(p.shape[0])
    for i in range(1, p.shape[0]):
        acc[i] = acc[i - 1] + math.hypot(p[i, 0] - p[i - 1, 0], p[i, 1] - p[i - 1, 1])
    return acc


@_jit
def _feet(pts: FloatArray, ln: FloatArray, acc: FloatArray) -> Any:
    """Arc length along ``ln`` and foot point of every point's nearest foot (first of ties)."""
    n = pts.shape[0]
    s = np.empty(n)
    foot = np.empty((n, 2))
    for q in range(n):
        best, kb, tb = np.inf, 0, 0.0
        fx, fy = 0.0, 0.0
        for k in range(ln.shape[0] - 1):
            abx, aby = ln[k + 1, 0] - ln[k, 0], ln[k + 1, 1] - ln[k, 1]
            l2 = max(abx * abx + aby * aby, 1e-18)
            t = ((pts[q, 0] - ln[k, 0]) * abx + (pts[q, 1] - ln[k, 1]) * aby) / l2
            t = min(max(t, 0.0), 1.0)
            px, py = ln[k, 0] + t * abx, ln[k, 1] + t * aby
            d2 = (pts[q, 0] - px) ** 2 + (pts[q, 1] - py) ** 2
            if d2 < best:
                best, kb, tb, fx, fy = d2, k, t, px, py
        abx, aby = ln[kb + 1, 0] - ln[kb, 0], ln[kb + 1, 1] - ln[kb, 1]
        s[q] = acc[kb] + tb * math.sqrt(max(abx * abx + aby * aby, 1e-18))
        foot[q, 0], foot[q, 1] = fx, fy
    return s, foot


@_jit
def _interp_cov(cov: FloatArray, acc: FloatArray, s: FloatArray) -> Any:
    """Covariances (n, 2, 2) given at arc lengths ``acc`` interpolated to ``s`` (clamped)."""
    out = np.empty((s.shape[0], 2, 2))
    ss = np.minimum(np.maximum(s, acc[0]), acc[-1])
    for i in range(2):
        for j in range(2):
            out[:, i, j] = np.interp(ss, acc, np.ascontiguousarray(cov[:, i, j]))
    return out


@_jit
def _inv2(m: FloatArray) -> Any:
    """Inverse of one symmetric 2×2 matrix (closed form, determinant floored at 1e-300)."""
    a, b, c = m[0, 0], 0.5 * (m[0, 1] + m[1, 0]), m[1, 1]
    det = a * c - b * b
    if abs(det) < 1e-300:
        det = 1e-300
    out = np.empty((2, 2))
    out[0, 0], out[1, 1] = c / det, a / det
    out[0, 1] = out[1, 0] = -b / det
    return out


@_jit
def fuse_points(
    t: FloatArray,
    b: FloatArray,
    tc: FloatArray,
    bc: FloatArray,
    method: int,
    alpha: float,
    sightings: float,
    ratio: float,
) -> Any:
    """:meth:`lbl.innovation.UpdateRule.fuse_with_covariance` of (K, 2) point pairs.

    ``method`` is :attr:`lbl.innovation.UpdateRule.code` (the index in ``PositionUpdate``:
    newest, exponential, moving average, arithmetic mean, length-weighted,
    covariance-weighted); ``sightings`` h includes this
    measurement; ``ratio`` = |b| / |t̂| for the length-weighted update.
    """
    k = t.shape[0]
    xy = np.empty((k, 2))
    cov = np.empty((k, 2, 2))
    h = max(sightings, 1.0)
    for i in range(k):
        it, ib = _inv2(tc[i]), _inv2(bc[i])
        fused = _inv2(it + ib)
        cov[i] = fused
        for d in range(2):
            if method == 0:
                xy[i, d] = b[i, d]
            elif method == 1:
                xy[i, d] = alpha * b[i, d] + (1.0 - alpha) * t[i, d]
            elif 2 <= method <= 3:  # moving average, arithmetic mean
                xy[i, d] = t[i, d] + (b[i, d] - t[i, d]) / h
            elif method == 4:
                xy[i, d] = (t[i, d] + ratio * b[i, d]) / (1.0 + ratio)
        if method == 5:
            r0 = (it[0, 0] * t[i, 0] + it[0, 1] * t[i, 1]) + (
                ib[0, 0] * b[i, 0] + ib[0, 1] * b[i, 1]
            )
            r1 = (it[1, 0] * t[i, 0] + it[1, 1] * t[i, 1]) + (
                ib[1, 0] * b[i, 0] + ib[1, 1] * b[i, 1]
            )
            xy[i, 0] = fused[0, 0] * r0 + fused[0, 1] * r1
            xy[i, 1] = fused[1, 0] * r0 + fused[1, 1] * r1
    return xy, cov


@_jit
def fuse_point_tracks(
    t_xy: FloatArray, t_cov: FloatArray, m_xy: FloatArray, m_cov: FloatArray, cols: IntArray,
    swapped: Any, sightings: FloatArray, method: int, alpha: float,
) -> Any:  # fmt: skip
    """The innovation of K associated PO/DL tracks of n vertices (:func:`fuse_points`).

    Args:
        t_xy, t_cov: (K, n, 2), (K, n, 2, 2) the tracks.
        m_xy, m_cov: (M, n, 2), (M, n, 2, 2) the cycle's measurements.
        cols: (K,) the measurement of each track; ``swapped`` (K,) bool: its ends reversed.
        sightings: (K,) h of each track including this measurement.

    Returns:
        ``(xy, cov, box)``: the fused tracks and their bounding boxes (K, 4); DL tracks with
        w = |b| / |t̂| for the length-weighted update.
    """
    k_n, n = t_xy.shape[0], t_xy.shape[1]
    xy = np.empty((k_n, n, 2))
    cov = np.empty((k_n, n, 2, 2))
    box = np.empty((k_n, 4))
    for k in range(k_n):
        b, bc = m_xy[cols[k]].copy(), m_cov[cols[k]].copy()
        if swapped[k]:
            b, bc = b[::-1].copy(), bc[::-1].copy()
        ratio = 1.0
        if n == 2:
            lt = math.hypot(t_xy[k, 1, 0] - t_xy[k, 0, 0], t_xy[k, 1, 1] - t_xy[k, 0, 1])
            ratio = math.hypot(b[1, 0] - b[0, 0], b[1, 1] - b[0, 1]) / max(lt, 1e-9)
        xy[k], cov[k] = fuse_points(t_xy[k], b, t_cov[k], bc, method, alpha, sightings[k], ratio)
        box[k] = bbox(xy[k])
    return xy, cov, box


@_jit
def fuse_polyline_pair(
    track_xy: FloatArray,
    track_cov: FloatArray,
    meas_xy: FloatArray,
    meas_cov: FloatArray,
    method: int,
    alpha: float,
    sightings: float,
    rdp_tolerance: float,
    min_spacing: float,
) -> Any:
    """The PL update of :func:`lbl.innovation.fuse_polylines` (see there): ``(xy, cov)``."""
    eps = 1e-6
    s_acc = _arc_length(track_xy)
    length_t = s_acc[-1]
    s_all, foot_all_m = _feet(meas_xy, track_xy, s_acc)
    if s_all[-1] < s_all[0]:  # orient the measurement along the track
        meas_xy, meas_cov = meas_xy[::-1].copy(), meas_cov[::-1].copy()
        s_all, foot_all_m = s_all[::-1].copy(), foot_all_m[::-1].copy()
    u_acc = _arc_length(meas_xy)
    length_m = u_acc[-1]
    u_all, foot_all_t = _feet(track_xy, meas_xy, u_acc)
    s0, s1 = s_all[0], s_all[-1]
    u0, u1 = u_all[0], u_all[-1]
    tin = (s_acc >= s0 - eps) & (s_acc <= s1 + eps)
    min_ = (u_acc >= u0 - eps) & (u_acc <= u1 + eps)
    u_t, foot_t = u_all[tin], foot_all_t[tin]
    s_m, foot_m = s_all[min_], foot_all_m[min_]
    t_pts = np.concatenate((track_xy[tin], foot_m))
    t_cov = np.concatenate((track_cov[tin], _interp_cov(track_cov, s_acc, s_m)))
    b_pts = np.concatenate((foot_t, meas_xy[min_]))
    b_cov = np.concatenate((_interp_cov(meas_cov, u_acc, u_t), meas_cov[min_]))
    key = np.concatenate((s_acc[tin], s_m))
    ratio = length_m / max(length_t, eps)
    fused_xy, fused_cov = fuse_points(t_pts, b_pts, t_cov, b_cov, method, alpha, sightings, ratio)
    order = np.argsort(key, kind="mergesort")
    fused_xy, fused_cov, key = fused_xy[order], fused_cov[order], key[order]
    if key.shape[0] > 1:
        keep = np.ones(key.shape[0], dtype=np.bool_)
        for i in range(1, key.shape[0]):
            keep[i] = key[i] - key[i - 1] > min_spacing
        fused_xy, fused_cov = fused_xy[keep], fused_cov[keep]
    # overhangs: whichever line extends further at each end
    if s0 > eps:
        pre = s_acc < s0 - eps
        pre_xy, pre_cov = track_xy[pre], track_cov[pre]
    else:
        pre = u_acc < u0 - eps
        pre_xy, pre_cov = meas_xy[pre], meas_cov[pre]
    if s1 < length_t - eps:
        post = s_acc > s1 + eps
        post_xy, post_cov = track_xy[post], track_cov[post]
    else:
        post = u_acc > u1 + eps
        post_xy, post_cov = meas_xy[post], meas_cov[post]
    xy = np.concatenate((pre_xy, fused_xy, post_xy))
    cov = np.concatenate((pre_cov, fused_cov, post_cov))
    if xy.shape[0] >= 2:  # drop exact repeats that the concatenation may create
        keep = np.ones(xy.shape[0], dtype=np.bool_)
        for i in range(1, xy.shape[0]):
            keep[i] = math.hypot(xy[i, 0] - xy[i - 1, 0], xy[i, 1] - xy[i - 1, 1]) > 1e-9
        xy, cov = xy[keep], cov[keep]
    if xy.shape[0] < 2:
        return track_xy.copy(), track_cov.copy()
    keep = rdp_keep(xy, rdp_tolerance)
    return xy[keep], cov[keep]


# ---- the PO/DL tracker cycle (lbl.tfm._PointTracks) -------------------------------------------

#: Columns of the float state of PO/DL tracks (:class:`lbl.tfm._PointTracks`).
F_Q_S, F_Q_TURN, F_LLR, F_PEAK_LLR, F_WIDTH, F_DIAMETER, F_HEIGHT = range(7)
#: Columns of the integer state (``seen``: bit i set once sensor i was associated).
I_HITS, I_CONFIRMED, I_T_NS, I_PEAK_T_NS, I_ID, I_SENSOR, I_SEEN, I_SOURCE = range(8)
#: Counts returned by :func:`point_update`.
C_HITS, C_MISSES, C_CAPPED, C_CONFIRMED, C_CREATED, C_DELETED, C_SAMPLED, C_ACTIVE = range(8)
#: Per-track flags returned by :func:`point_update`: the LLR fell to the deletion threshold;
#: the LLR changed on a track whose id is sampled for the LLR history.
FLAG_DELETED, FLAG_SAMPLED = 1, 2


@_jit
def _cycle_meas(xy_all: FloatArray, cov_all: FloatArray, v0: int, m_n: int, n: int) -> Any:
    """The (M, n, 2) points and (M, n, 2, 2) covariances of a cycle's PO/DL measurements."""
    m_xy = np.empty((m_n, n, 2))
    m_cov = np.empty((m_n, n, 2, 2))
    for m in range(m_n):
        for a in range(n):
            m_xy[m, a] = xy_all[v0 + m * n + a]
            m_cov[m, a] = cov_all[v0 + m * n + a]
    return m_xy, m_cov


@_jit
def point_noise(
    xy: FloatArray, cov: FloatArray, fs: FloatArray, rows: IntArray, s: float, turn: float,
    q_pos: float, q_ang: float, px: float, py: float, step_m: float, step_rad: float,
) -> Any:  # fmt: skip
    """:func:`motion_noise` of the PO/DL tracks ``rows`` of a :class:`lbl.tfm._PointTracks`
    state, in place (covariances and the Q bookkeeping of the due tracks).

    Returns:
        ``(xy, cov)``: (K·n, 2), (K·n, 2, 2) the tracks' vertices and covariances after Q.
    """
    n, k_n = xy.shape[1], rows.shape[0]
    flat_xy = np.empty((k_n * n, 2))
    flat_cov = np.empty((k_n * n, 2, 2))
    q_s, q_turn = np.empty(k_n), np.empty(k_n)
    for k in range(k_n):
        t = rows[k]
        flat_xy[k * n : (k + 1) * n] = xy[t]
        flat_cov[k * n : (k + 1) * n] = cov[t]
        q_s[k], q_turn[k] = fs[t, F_Q_S], fs[t, F_Q_TURN]
    offsets = np.arange(k_n + 1) * n
    due = motion_noise(
        flat_xy, flat_cov, offsets, q_s, q_turn, s, turn, q_pos, q_ang, px, py, step_m, step_rad
    )
    for k in due:
        t = rows[k]
        cov[t] = flat_cov[k * n : (k + 1) * n]
        fs[t, F_Q_S], fs[t, F_Q_TURN] = s, turn
    return flat_xy, flat_cov


@_jit_inline
def point_gate(
    xy: FloatArray, cov: FloatArray, box: FloatArray, fs: FloatArray,
    win_lo: FloatArray, win_hi: FloatArray, s: float, turn: float, q_pos: float, q_ang: float,
    px: float, py: float, step_m: float, step_rad: float,
    m_xy_all: FloatArray, m_cov_all: FloatArray, v0: int, m_n: int,
    innovation: bool, rect: bool, rect_lx: float, rect_ly: float, gamma: float, greedy: bool,
) -> Any:  # fmt: skip
    """First half of a PO/DL tracker cycle: the tracks near the FOV, their motion noise Q (in
    place, :func:`motion_noise`), their costs against the cycle's measurements and, with
    ``greedy``, the greedy association (:func:`greedy_dense`).

    Args:
        xy, cov, box, fs: the tracks' state (:class:`lbl.tfm._PointTracks`), (T, n, 2),
            (T, n, 2, 2), (T, 4), (T, 7).
        win_lo, win_hi: the near-FOV window (``lbl.tfm.TrackingModel._all_windows``).
        s, turn, q_pos, q_ang, px, py, step_m, step_rad: as :func:`motion_noise`.
        m_xy_all, m_cov_all, v0, m_n: the kind's measurement points of the drive; the cycle's
            are the m_n landmarks from point v0.
        innovation, rect, rect_lx, rect_ly, gamma: S = Σ_t + Σ_m or Σ_t; the rectangular gate
            (half-widths, metres) instead of the elliptic one at ``gamma``.

    Returns:
        ``(near, cost, resid, swapped, rows, cols)``: (K,) the near tracks; (K, M) gated cost,
        residual √d² and DL end swap; the greedy pairs (empty without ``greedy``).
    """
    n = xy.shape[1]
    near = np.flatnonzero(boxes_near(box, win_lo, win_hi))
    k_n = near.shape[0]
    flat_xy, flat_cov = point_noise(
        xy, cov, fs, near, s, turn, q_pos, q_ang, px, py, step_m, step_rad
    )
    m_xy, m_cov = _cycle_meas(m_xy_all, m_cov_all, v0, m_n, n)
    t_xy = flat_xy.reshape((k_n, n, 2))
    d2, swapped = point_cost_matrix(t_xy, flat_cov.reshape((k_n, n, 2, 2)), m_xy, m_cov,
                                    innovation)  # fmt: skip
    if rect:
        for k in range(k_n):
            tx, ty = _mean_point(t_xy[k])
            for m in range(m_n):
                mx, my = _mean_point(m_xy[m])
                if not (abs(tx - mx) < rect_lx and abs(ty - my) < rect_ly):
                    d2[k, m] = np.inf
    resid = np.sqrt(d2)
    cost = d2.copy()
    if not rect:
        for k in range(k_n):
            for m in range(m_n):
                if not cost[k, m] <= gamma:
                    cost[k, m] = np.inf
    if greedy and k_n and m_n:
        rows, cols = greedy_dense(cost)
    else:
        rows, cols = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return near, cost, resid, swapped, rows, cols


@_jit
def _mean_point(p: FloatArray) -> Any:
    """The mean of (n, 2) points, as ``np.mean(axis=0)`` sums them (n ≤ 2)."""
    sx, sy = p[0, 0], p[0, 1]
    for a in range(1, p.shape[0]):
        sx, sy = sx + p[a, 0], sy + p[a, 1]
    return sx / p.shape[0], sy / p.shape[0]


@_jit
def _pick(x: FloatArray, k: int) -> float:
    """``x[k]`` of a per-track array, or its one value when it is a constant."""
    return float(x[k] if x.shape[0] > 1 else x[0])


@_jit
def _hit_increments(
    k_n: int, rows: IntArray, cols: IntArray, resid: FloatArray, log_hit: FloatArray,
    log_fa: FloatArray,
) -> Any:  # fmt: skip
    """Which of K tracks are associated (``rows``, with measurements ``cols``) and their LLR
    increments ``(log_hit − r²/2) − log_fa`` (:func:`lbl.sprt.hit_increment`), 0 elsewhere."""
    hit = np.zeros(k_n, dtype=np.bool_)
    inc = np.zeros(k_n)
    for p in range(rows.shape[0]):
        k = rows[p]
        hit[k] = True
        r = resid[k, cols[p]]
        inc[k] = (_pick(log_hit, k) - 0.5 * r * r) - _pick(log_fa, k)
    return hit, inc


@_jit
def _add_misses(inc: FloatArray, miss: Any, miss_inc: FloatArray) -> None:
    """Set the increment of the ``miss``ed tracks to ``miss_inc`` (in place)."""
    for k in range(inc.shape[0]):
        if miss[k]:
            inc[k] = _pick(miss_inc, k)


@_jit
def _point_increments(
    xy: FloatArray, near: IntArray, rows: IntArray, cols: IntArray, resid: FloatArray,
    vrf: Any, edge_start: FloatArray, edge_unit: FloatArray, margin: float, miss_any: bool,
    log_hit: FloatArray, log_fa: FloatArray, miss_inc: FloatArray,
) -> Any:  # fmt: skip
    """FOV test and SPRT increments of the near tracks (:func:`point_update`).

    Returns:
        ``(change, inc, n_hits, n_misses)``: (K,) whether each LLR changes and by how much.
    """
    n, k_n = xy.shape[1], near.shape[0]
    hit, inc = _hit_increments(k_n, rows, cols, resid, log_hit, log_fa)
    flat_xy = np.empty((k_n * n, 2))
    for k in range(k_n):
        flat_xy[k * n : (k + 1) * n] = xy[near[k]]
    any_in, deep = vertices_in_fov(flat_xy, n, vrf, edge_start, edge_unit, margin)
    miss = (any_in if miss_any else deep) & ~hit
    _add_misses(inc, miss, miss_inc)
    seen = hit & any_in
    return seen | miss, inc, np.count_nonzero(seen), np.count_nonzero(miss)


@_jit
def _point_innovate(
    xy: FloatArray, cov: FloatArray, box: FloatArray, fs: FloatArray, ints: IntArray,
    t_rows: IntArray, cols: IntArray, swapped: Any, m_xy: FloatArray, m_cov: FloatArray,
    m_attr: FloatArray, row0: int, t_ns: int, si: int, method: int, alpha: float,
) -> None:  # fmt: skip
    """Innovation of the associated tracks ``t_rows`` with measurements ``cols``, in place:
    positions (:func:`fuse_point_tracks`), hits, running means of width, diameter and height,
    the stamp and the sensors seen (:func:`point_update`)."""
    p_n = t_rows.shape[0]
    sightings = np.empty(p_n)
    for p in range(p_n):
        sightings[p] = ints[t_rows[p], I_HITS] + 1.0
    f_xy, f_cov, f_box = fuse_point_tracks(
        xy[t_rows], cov[t_rows], m_xy, m_cov, cols, swapped, sightings, method, alpha
    )
    for p in range(p_n):
        t, j = t_rows[p], cols[p]
        xy[t], cov[t], box[t] = f_xy[p], f_cov[p], f_box[p]
        ints[t, I_HITS] += 1
        _fuse_attributes(fs, ints, t, m_attr, row0 + j, t_ns, si)


@_jit
def _point_new(
    out: Any, r_out: int, m_xy: FloatArray, m_cov: FloatArray, m_attr: FloatArray, row: int,
    t_ns: int, si: int, track_id: int, s: float, turn: float,
) -> None:  # fmt: skip
    """Write a new track from measurement ``row`` (points ``m_xy``, ``m_cov``) into row
    ``r_out`` of the state ``out`` = (xy, cov, box, peak_xy, peak_cov, f, i)."""
    xy, cov, box, _, _, fs, ints = out
    xy[r_out], cov[r_out], box[r_out] = m_xy, m_cov, bbox(m_xy)
    _new_track_state(fs, ints, r_out, m_attr, row, t_ns, si, track_id, s, turn)


@_jit
def _set_llr(fs: FloatArray, ints: IntArray, r: int, llr: float, t_ns: int, confirm: float,
             cap: float, sample_every: int, counts: IntArray) -> Any:  # fmt: skip
    """Set the LLR of track row ``r`` (state ``fs``, ``ints``) as the object version of the
    tracker did (session 11): the cap, confirmation, the stamp, the peak LLR and its stamp.

    Returns:
        ``(at_peak, flags)``: whether the track's geometry is now kept as its peak values, and
        ``FLAG_SAMPLED`` when its id is sampled for the LLR history (else 0).
    """
    if llr > cap:
        llr = cap
        counts[C_CAPPED] += 1
    fs[r, F_LLR] = llr
    ints[r, I_T_NS] = t_ns
    if not ints[r, I_CONFIRMED] and llr >= confirm:
        ints[r, I_CONFIRMED] = 1
        counts[C_CONFIRMED] += 1
    at_peak = llr >= fs[r, F_PEAK_LLR]
    if at_peak:
        fs[r, F_PEAK_LLR] = llr
        ints[r, I_PEAK_T_NS] = t_ns
    flags = 0
    if sample_every and ints[r, I_ID] % sample_every == 0:
        flags = FLAG_SAMPLED
        counts[C_SAMPLED] += 1
    return at_peak, flags


@_jit
def _new_track_state(
    fs: FloatArray, ints: IntArray, r: int, m_attr: FloatArray, row: int, t_ns: int, si: int,
    track_id: int, s: float, turn: float,
) -> None:  # fmt: skip
    """The float and int state of a new track in row ``r``, from measurement ``row``."""
    fs[r, F_Q_S], fs[r, F_Q_TURN] = s, turn
    fs[r, F_LLR], fs[r, F_PEAK_LLR] = -np.inf, -np.inf
    for a in range(3):
        fs[r, F_WIDTH + a] = m_attr[a, row]
    ints[r, I_HITS], ints[r, I_CONFIRMED] = 1, 0
    ints[r, I_T_NS], ints[r, I_PEAK_T_NS] = t_ns, 0
    ints[r, I_ID], ints[r, I_SENSOR] = track_id, si
    ints[r, I_SEEN], ints[r, I_SOURCE] = np.int64(1) << si, row


@_jit
def _fuse_attributes(fs: FloatArray, ints: IntArray, t: int, m_attr: FloatArray, row: int,
                     t_ns: int, si: int) -> None:  # fmt: skip
    """Running means of track ``t``'s width, diameter and height with measurement ``row``'s
    (over its hits, this one counted), its stamp and the sensors that saw it."""
    for a in range(3):
        new, old = m_attr[a, row], fs[t, F_WIDTH + a]
        if math.isfinite(new):
            fs[t, F_WIDTH + a] = (
                new if not math.isfinite(old) else (old + (new - old) / ints[t, I_HITS])
            )
    ints[t, I_T_NS] = t_ns
    ints[t, I_SEEN] |= np.int64(1) << si


@_jit
def _near_last(t_n: int, near: IntArray) -> Any:
    """(T,) the track order after a cycle: the T − K tracks not ``near`` as they were, then
    the ``near`` ones in their order."""
    is_near = np.zeros(t_n, dtype=np.bool_)
    is_near[near] = True
    return np.concatenate((np.flatnonzero(~is_near), near))


@_jit
def _llr_pass(
    fs: FloatArray, ints: IntArray, o_n: int, change: Any, inc: FloatArray, l0: float,
    t_ns: int, confirm: float, cap: float, delete: float, sample_every: int, counts: IntArray,
) -> Any:  # fmt: skip
    """The LLR update, confirmation and deletion after a cycle, on the state rows from
    ``o_n`` (the K near tracks in order, then the new ones): a near track flagged in
    ``change`` gets ``inc``, a new one ln L0 (:func:`_set_llr`); a near track at or below
    the deletion threshold is flagged.

    Returns:
        ``(flags, at_peak)``: (T',) ``FLAG_*`` of every row, and whether its geometry is now
        its peak (the caller copies it).
    """
    size, k_n = fs.shape[0], change.shape[0]
    flags = np.zeros(size, dtype=np.int64)
    at_peak = np.zeros(size, dtype=np.bool_)
    for r in range(o_n, size):
        k = r - o_n
        if k >= k_n or change[k]:
            llr = l0 if k >= k_n else fs[r, F_LLR] + inc[k]
            at_peak[r], flags[r] = _set_llr(fs, ints, r, llr, t_ns, confirm, cap, sample_every,
                                            counts)  # fmt: skip
        if k < k_n and fs[r, F_LLR] <= delete:
            flags[r] |= FLAG_DELETED
            counts[C_DELETED] += 1
    return flags, at_peak


@_jit
def _reordered(state: Any, near: IntArray, extra: int) -> Any:
    """The state (xy, cov, box, peak_xy, peak_cov, f, i) with the tracks not ``near`` first,
    then the ``near`` ones, and ``extra`` rows left for new tracks."""
    xy, cov, box, pxy, pcov, fs, ints = state
    t_n, n = xy.shape[0], xy.shape[1]
    order = _near_last(t_n, near)
    size = t_n + extra
    out = (
        np.empty((size, n, 2)), np.empty((size, n, 2, 2)), np.empty((size, 4)),
        np.empty((size, n, 2)), np.empty((size, n, 2, 2)), np.empty((size, fs.shape[1])),
        np.empty((size, ints.shape[1]), dtype=np.int64),
    )  # fmt: skip
    for r in range(t_n):
        t = order[r]
        out[0][r], out[1][r], out[2][r] = xy[t], cov[t], box[t]
        out[3][r], out[4][r], out[5][r], out[6][r] = pxy[t], pcov[t], fs[t], ints[t]
    return out


@_jit_inline
def point_update(
    state: Any, near: IntArray, rows: IntArray, cols: IntArray, resid: FloatArray, swapped: Any,
    meas: Any, row0: int, v0: int, m_n: int, vrf: Any, edge_start: FloatArray,
    edge_unit: FloatArray, margin: float, miss_any: bool, log_hit: FloatArray,
    log_fa: FloatArray, miss_inc: FloatArray, t_ns: int, si: int, thresholds: Any,
    method: int, alpha: float, l0: float, next_id: int, s: float, turn: float,
    sample_every: int,
) -> Any:  # fmt: skip
    """Second half of a PO/DL tracker cycle (after the association ``rows``/``cols`` of the
    near tracks and the measurements, :func:`point_gate`): FOV test, SPRT increments,
    innovation, attributes, LLR with cap, confirmation and peak values, new tracks.

    The arithmetic is that of the object version of the tracker (session 11): the hit increment is
    ``(log_hit − r²/2) − log_fa`` with ``log_hit`` = ln P_D + ln(γ/2) and ``log_fa`` = ln β_FA
    (per near track, or one constant), a miss adds ``miss_inc``.

    Args:
        state: the tracks' (xy, cov, box, peak_xy, peak_cov, f, i) (:func:`point_gate`).
        meas: (xy, cov, attributes) of the kind's measurements; the attributes (3, R) are the
            width, diameter, height of the measurement rows; the cycle's are the m_n rows from
            ``row0`` and its points start at ``v0``.
        thresholds: the SPRT's deletion, confirmation and cap LLR.
        vrf, edge_start, edge_unit, margin, miss_any: the FOV test (:func:`vertices_in_fov`);
            ``miss_any``: a miss needs a vertex inside rather than all vertices deep inside.
        sample_every: flag the LLR changes of the tracks whose id is a multiple (0: none).

    Returns:
        ``(xy, cov, box, pxy, pcov, fs, ints, flags, counts)``: the new state, ordered as the
        tracks not near, the near tracks, the new tracks; ``flags`` (T',) by ``FLAG_*``;
        ``counts`` (8,) by the ``C_*`` indices.
    """
    xy, cov, box, pxy, pcov, fs, ints = state
    m_xy_all, m_cov_all, m_attr = meas
    delete, confirm, cap = thresholds
    n, k_n, p_n = xy.shape[1], near.shape[0], rows.shape[0]
    m_xy, m_cov = _cycle_meas(m_xy_all, m_cov_all, v0, m_n, n)
    counts = np.zeros(8, dtype=np.int64)
    change, inc, counts[C_HITS], counts[C_MISSES] = _point_increments(
        xy, near, rows, cols, resid, vrf, edge_start, edge_unit, margin, miss_any,
        log_hit, log_fa, miss_inc,
    )  # fmt: skip
    if p_n:
        sw = np.empty(p_n, dtype=np.bool_)
        for p in range(p_n):
            sw[p] = swapped[rows[p], cols[p]]
        _point_innovate(
            xy, cov, box, fs, ints, near[rows], cols, sw, m_xy, m_cov, m_attr, row0, t_ns, si,
            method, alpha,
        )  # fmt: skip
    used = np.zeros(m_n, dtype=np.bool_)
    used[cols] = True
    out = _reordered((xy, cov, box, pxy, pcov, fs, ints), near, m_n - p_n)
    o_n, r_out = xy.shape[0] - k_n, xy.shape[0]
    for j in range(m_n):
        if used[j]:
            continue
        _point_new(out, r_out, m_xy[j], m_cov[j], m_attr, row0 + j, t_ns, si, next_id, s, turn)
        next_id += 1
        r_out += 1
    o_xy, o_cov, _, o_pxy, o_pcov, o_fs, o_ints = out
    flags, at_peak = _llr_pass(o_fs, o_ints, o_n, change, inc, l0, t_ns, confirm, cap, delete,
                               sample_every, counts)  # fmt: skip
    for r in np.flatnonzero(at_peak):
        o_pxy[r], o_pcov[r] = o_xy[r], o_cov[r]
    counts[C_CREATED] = m_n - p_n
    return out[0], out[1], out[2], out[3], out[4], out[5], out[6], flags, counts


#: Indices into the point constants of :func:`run_cycles` (per PO/DL kind).
K_Q_POS, K_Q_ANG, K_STEP_M, K_STEP_RAD, K_RECT_LX, K_RECT_LY, K_GAMMA = range(7)
K_MARGIN, K_DELETE, K_CONFIRM, K_CAP, K_ALPHA = range(7, 12)
#: Indices into the options of :func:`run_cycles` (per kind).
O_INNOVATION, O_RECT, O_MISS_ANY, O_METHOD, O_SAMPLE_EVERY = range(5)


# ---- the PL tracker cycle (lbl.tfm._LineTracks) -----------------------------------------------

#: Indices into the constants of :func:`line_gate` and :func:`line_update`.
L_Q_POS, L_Q_ANG, L_STEP_M, L_STEP_RAD, L_GATE, L_WINDOW, L_OVERHANG, L_COS_TURN = range(8)
L_MARGIN, L_MISS_MIN, L_DELETE, L_CONFIRM, L_CAP, L_ALPHA, L_RDP, L_SPACING = range(8, 16)
L_CUT_EPS, L_MIN_OVERLAP, L_WIDTH_GATE = 16, 17, 18


@_jit
def ragged_take(xy: FloatArray, cov: FloatArray, off: IntArray, rows: IntArray) -> Any:
    """The polylines ``rows`` of a ragged set, concatenated: ``(xy, cov, offsets)``."""
    k_n = rows.shape[0]
    out_off = np.zeros(k_n + 1, dtype=np.int64)
    for k in range(k_n):
        out_off[k + 1] = out_off[k] + off[rows[k] + 1] - off[rows[k]]
    out_xy = np.empty((out_off[k_n], 2))
    out_cov = np.empty((out_off[k_n], 2, 2))
    for k in range(k_n):
        a, b = off[rows[k]], off[rows[k] + 1]
        out_xy[out_off[k] : out_off[k + 1]] = xy[a:b]
        out_cov[out_off[k] : out_off[k + 1]] = cov[a:b]
    return out_xy, out_cov, out_off


@_jit
def line_noise(
    xy: FloatArray, cov: FloatArray, off: IntArray, fs: FloatArray, rows: IntArray, s: float,
    turn: float, q_pos: float, q_ang: float, px: float, py: float, step_m: float,
    step_rad: float,
) -> Any:  # fmt: skip
    """:func:`motion_noise` of the PL tracks ``rows`` of a :class:`lbl.tfm._LineTracks` state,
    in place (covariances and the Q bookkeeping of the due tracks).

    Returns:
        ``(xy, cov, offsets)``: the tracks ``rows`` after Q (:func:`ragged_take`).
    """
    p_xy, p_cov, p_off = ragged_take(xy, cov, off, rows)
    k_n = rows.shape[0]
    q_s, q_turn = np.empty(k_n), np.empty(k_n)
    for k in range(k_n):
        q_s[k], q_turn[k] = fs[rows[k], F_Q_S], fs[rows[k], F_Q_TURN]
    due = motion_noise(p_xy, p_cov, p_off, q_s, q_turn, s, turn, q_pos, q_ang, px, py, step_m,
                       step_rad)  # fmt: skip
    for k in due:
        t = rows[k]
        cov[off[t] : off[t + 1]] = p_cov[p_off[k] : p_off[k + 1]]
        fs[t, F_Q_S], fs[t, F_Q_TURN] = s, turn
    return p_xy, p_cov, p_off


@_jit
def _line_costs(
    p_xy: FloatArray, p_cov: FloatArray, p_off: IntArray, p_box: FloatArray,
    m_xy: FloatArray, m_cov: FloatArray, m_off: IntArray, m_s: FloatArray, m_dir: FloatArray,
    m_tan: FloatArray, m_len: FloatArray, p_width: FloatArray, m_width: FloatArray,
    consts: FloatArray, innovation: bool,
) -> Any:  # fmt: skip
    """The PL association costs of the near tracks (packed, mean widths ``p_width``) and the
    measurements (widths ``m_width``): box pre-selection, the width gate (pairs whose widths
    differ by more than ``consts[L_WIDTH_GATE]``, if > 0; a NaN width passes), the PL distance
    on each track's part near the measurement, the d_PL gate and the overhang rule.
    Returns ``(cost, resid)`` (K, M), ∞ where not a candidate."""
    k_n, m_n = p_off.shape[0] - 1, m_off.shape[0] - 1
    cost = np.full((k_n, m_n), np.inf)
    resid = np.full((k_n, m_n), np.inf)
    if k_n == 0 or m_n == 0:
        return cost, resid
    gate = consts[L_GATE]
    m_boxes = ragged_boxes(m_xy, m_off)
    pair_t, pair_m = box_pairs(p_box, m_boxes, gate)
    if consts[L_WIDTH_GATE] > 0.0:
        wide = np.abs(m_width[pair_m] - p_width[pair_t]) > consts[L_WIDTH_GATE]
        pair_t, pair_m = pair_t[~wide], pair_m[~wide]
    if pair_t.shape[0] == 0:
        return cost, resid
    w_xy, w_cov, w_off = window_pieces(p_xy, p_cov, p_off, pair_t, m_boxes[pair_m],
                                       consts[L_WINDOW])  # fmt: skip
    group_v = np.array([w_off[0], w_off[-1]], dtype=np.int64)
    w_s, w_len, w_dir, w_tan, _ = polyline_helpers(w_xy, w_off, group_v)
    k = pair_t.shape[0]
    s_t, s_m, _, overlap, lengths, sigmas, ring_xy, ring_off = pl_pair_geometry(
        w_xy, w_cov, w_off, w_s, w_dir, w_tan, m_xy, m_cov, m_off, m_s, m_dir, m_tan,
        np.arange(k), pair_m, consts[L_CUT_EPS], consts[L_MIN_OVERLAP],
    )  # fmt: skip
    area = ring_areas(ring_xy, ring_off)
    dist, res, _ = pl_residuals(area, lengths, sigmas, overlap, innovation)
    ok = dist <= gate
    idx = np.flatnonzero(ok)
    if idx.shape[0]:
        ok[idx] = overhangs_continue(
            w_xy, w_off, w_s, w_len, m_xy, m_off, m_s, m_len, idx, pair_m[idx],
            s_t[idx].copy(), s_m[idx].copy(), consts[L_OVERHANG], consts[L_COS_TURN],
        )  # fmt: skip
    for p in range(k):
        if ok[p]:
            cost[pair_t[p], pair_m[p]] = dist[p]
            resid[pair_t[p], pair_m[p]] = res[p] if np.isfinite(res[p]) else dist[p] / 0.1
    return cost, resid


@_jit_inline
def line_gate(
    xy: FloatArray, cov: FloatArray, off: IntArray, box: FloatArray, fs: FloatArray,
    win_lo: FloatArray, win_hi: FloatArray, vrf: FloatArray, s: float, turn: float,
    consts: FloatArray, m_xy_all: FloatArray, m_cov_all: FloatArray, m_off_all: IntArray,
    m_s_all: FloatArray, m_dir_all: FloatArray, m_tan_all: FloatArray, m_len_all: FloatArray,
    m_width_all: FloatArray, row0: int, row1: int, innovation: bool, greedy: bool,
) -> Any:  # fmt: skip
    """First half of a PL tracker cycle: the tracks near the FOV, their Q (in place), their
    costs against the cycle's measurements (rows ``row0:row1`` of the kind's table, with the
    drive's :class:`lbl.distances.PolylineSet` helpers ``m_s_all`` … ``m_len_all``, and their
    widths ``m_width_all``, metres: :func:`_line_costs`) and, with ``greedy``, the greedy
    association.

    Returns:
        ``(near, cost, resid, rows, cols)``.
    """
    near = np.flatnonzero(boxes_near(box, win_lo, win_hi))
    p_xy, p_cov, p_off = line_noise(
        xy, cov, off, fs, near, s, turn, consts[L_Q_POS], consts[L_Q_ANG], vrf[0], vrf[1],
        consts[L_STEP_M], consts[L_STEP_RAD],
    )  # fmt: skip
    v0, v1 = m_off_all[row0], m_off_all[row1]
    m_off = m_off_all[row0 : row1 + 1] - v0
    cost, resid = _line_costs(
        p_xy, p_cov, p_off, box[near], m_xy_all[v0:v1], m_cov_all[v0:v1], m_off,
        m_s_all[v0:v1], m_dir_all[v0:v1], m_tan_all[v0:v1], m_len_all[row0:row1],
        fs[near, F_WIDTH], m_width_all[row0:row1], consts, innovation,
    )  # fmt: skip
    if greedy and near.shape[0] and row1 > row0:
        rows, cols = greedy_dense(cost)
    else:
        rows, cols = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    return near, cost, resid, rows, cols


@_jit
def _line_innovate(
    g_xy: Any, g_cov: Any, box: FloatArray, fs: FloatArray, ints: IntArray, near: IntArray,
    rows: IntArray, cols: IntArray, m_xy: FloatArray, m_cov: FloatArray, m_off: IntArray,
    m_attr: FloatArray, row0: int, t_ns: int, si: int, method: int, consts: FloatArray,
) -> None:  # fmt: skip
    """The PL innovation of every associated pair (:func:`fuse_polyline_pair` on the track's
    part near the measurement, spliced back into the whole line) and its attributes, in place:
    ``g_xy``/``g_cov`` are the lists of the near tracks' geometries."""
    for p in range(rows.shape[0]):
        k, j = rows[p], cols[p]
        t = near[k]
        ints[t, I_HITS] += 1
        b_xy, b_cov = m_xy[m_off[j] : m_off[j + 1]], m_cov[m_off[j] : m_off[j + 1]]
        t_xy, t_cov = g_xy[k], g_cov[k]
        a, b = window_range(t_xy, INT0, t_xy.shape[0], bbox(b_xy), consts[L_WINDOW])
        f_xy, f_cov = fuse_polyline_pair(
            t_xy[a:b].copy(), t_cov[a:b].copy(), b_xy.copy(), b_cov.copy(), method,
            consts[L_ALPHA], float(ints[t, I_HITS]), consts[L_RDP], consts[L_SPACING],
        )  # fmt: skip
        g_xy[k] = np.concatenate((t_xy[:a], f_xy, t_xy[b:]))
        g_cov[k] = np.concatenate((t_cov[:a], f_cov, t_cov[b:]))
        box[t] = bbox(g_xy[k])
        _fuse_attributes(fs, ints, t, m_attr, row0 + j, t_ns, si)


@_jit
def _ragged_out(parts_xy: Any, parts_cov: Any) -> Any:
    """Concatenate lists of (n_i, 2) and (n_i, 2, 2) arrays: ``(xy, cov, offsets)``."""
    n = len(parts_xy)
    off = np.zeros(n + 1, dtype=np.int64)
    for r in range(n):
        off[r + 1] = off[r] + parts_xy[r].shape[0]
    xy, cov = np.empty((off[n], 2)), np.empty((off[n], 2, 2))
    for r in range(n):
        xy[off[r] : off[r + 1]] = parts_xy[r]
        cov[off[r] : off[r + 1]] = parts_cov[r]
    return xy, cov, off


@_jit
def _line_reordered(
    xy: FloatArray, cov: FloatArray, off: IntArray, pxy: FloatArray, pcov: FloatArray,
    poff: IntArray, box: FloatArray, fs: FloatArray, ints: IntArray, near: IntArray,
    g_xy: Any, g_cov: Any, size: int,
) -> Any:  # fmt: skip
    """The PL state with the tracks not ``near`` first, then the ``near`` ones (their
    geometries ``g_xy``/``g_cov``): lists of the current and the peak geometries and the box,
    float and int state, with rows up to ``size`` left for new tracks."""
    t_n = box.shape[0]
    order = _near_last(t_n, near)
    o_n = t_n - near.shape[0]
    c_xy = [xy[off[t] : off[t + 1]] for t in order[:o_n]] + g_xy
    c_cov = [cov[off[t] : off[t + 1]] for t in order[:o_n]] + g_cov
    k_xy = [pxy[poff[t] : poff[t + 1]] for t in order]
    k_cov = [pcov[poff[t] : poff[t + 1]] for t in order]
    out_box, out_f = np.empty((size, 4)), np.empty((size, fs.shape[1]))
    out_i = np.empty((size, ints.shape[1]), dtype=np.int64)
    for r in range(t_n):
        t = order[r]
        out_box[r], out_f[r], out_i[r] = box[t], fs[t], ints[t]
    return c_xy, c_cov, k_xy, k_cov, out_box, out_f, out_i


@_jit_inline
def line_update(
    state: Any, near: IntArray, rows: IntArray, cols: IntArray, resid: FloatArray, meas: Any,
    row0: int, row1: int, vrf: FloatArray, edge_start: FloatArray, edge_unit: FloatArray,
    consts: FloatArray, log_hit: FloatArray, log_fa: FloatArray, miss_inc: FloatArray, l0: float,
    method: int,
    sample_every: int, t_ns: int, si: int, next_id: int, s: float, turn: float,
) -> Any:  # fmt: skip
    """Second half of a PL tracker cycle (after :func:`line_gate` and the association): the
    FOV test (:func:`convex_clip_lengths`), SPRT increments, the PL innovation with overhangs
    (:func:`fuse_polyline_pair` on the track's part near the measurement, spliced back),
    attributes, LLR with cap, confirmation and peak values, new tracks — the arithmetic of the
    object version of the tracker (session 11).

    Args:
        state: the PL tracks' (xy, cov, off, peak_xy, peak_cov, peak_off, box, f, i).
        meas: (xy, cov, offsets, attributes (3, R)) of the drive's PL measurements; the
            cycle's are rows ``row0:row1``.

    Returns:
        ``(xy, cov, off, pxy, pcov, poff, box, fs, ints, flags, counts)``: the new state,
        ordered as the tracks not near, the near tracks, the new tracks; ``flags`` by
        ``FLAG_*``; ``counts`` (8,) by ``C_*``.
    """
    xy, cov, off, pxy, pcov, poff, box, fs, ints = state
    m_xy_all, m_cov_all, m_off_all, m_attr = meas
    t_n, k_n, p_n = box.shape[0], near.shape[0], rows.shape[0]
    v0, v1 = m_off_all[row0], m_off_all[row1]
    m_n = row1 - row0
    m_xy, m_cov, m_off = m_xy_all[v0:v1], m_cov_all[v0:v1], m_off_all[row0 : row1 + 1] - v0
    counts = np.zeros(8, dtype=np.int64)
    counts[C_ACTIVE] = m_n > 0 or k_n > 0
    p_xy, p_cov, p_off = ragged_take(xy, cov, off, near)
    touches, inner = convex_clip_lengths(p_xy, p_off, vrf, edge_start, edge_unit,
                                         consts[L_MARGIN])  # fmt: skip
    hit, inc = _hit_increments(k_n, rows, cols, resid, log_hit, log_fa)
    seen = touches & hit
    miss = (inner >= consts[L_MISS_MIN]) & ~hit
    _add_misses(inc, miss, miss_inc)
    counts[C_HITS], counts[C_MISSES] = np.count_nonzero(seen), np.count_nonzero(miss)
    g_xy = [p_xy[p_off[k] : p_off[k + 1]] for k in range(k_n)]
    g_cov = [p_cov[p_off[k] : p_off[k + 1]] for k in range(k_n)]
    _line_innovate(g_xy, g_cov, box, fs, ints, near, rows, cols, m_xy, m_cov, m_off, m_attr,
                   row0, t_ns, si, method, consts)  # fmt: skip
    used = np.zeros(m_n, dtype=np.bool_)
    used[cols] = True
    o_n, size = t_n - k_n, t_n + m_n - p_n
    c_xy, c_cov, k_xy, k_cov, out_box, out_f, out_i = _line_reordered(
        xy, cov, off, pxy, pcov, poff, box, fs, ints, near, g_xy, g_cov, size
    )
    r = t_n
    for j in range(m_n):
        if used[j]:
            continue
        b_xy, b_cov = m_xy[m_off[j] : m_off[j + 1]], m_cov[m_off[j] : m_off[j + 1]]
        c_xy.append(b_xy)
        c_cov.append(b_cov)
        k_xy.append(b_xy)
        k_cov.append(b_cov)
        out_box[r] = bbox(b_xy)
        _new_track_state(out_f, out_i, r, m_attr, row0 + j, t_ns, si, next_id, s, turn)
        next_id += 1
        r += 1
    flags, at_peak = _llr_pass(
        out_f, out_i, o_n, seen | miss, inc, l0, t_ns, consts[L_CONFIRM], consts[L_CAP],
        consts[L_DELETE], sample_every, counts,
    )  # fmt: skip
    for r in np.flatnonzero(at_peak):
        k_xy[r], k_cov[r] = c_xy[r], c_cov[r]
    counts[C_CREATED] = m_n - p_n
    o_xy, o_cov, o_off = _ragged_out(c_xy, c_cov)
    o_pxy, o_pcov, o_poff = _ragged_out(k_xy, k_cov)
    return o_xy, o_cov, o_off, o_pxy, o_pcov, o_poff, out_box, out_f, out_i, flags, counts


# ---- the tracker's cycle loop (lbl.tfm.TrackingModel.run_until) -------------------------------

#: Columns of the per-kind totals of :func:`run_cycles` beyond the ``C_*`` counts.
T_DELETED_TENTATIVE, T_DELETED_CONFIRMED = 8, 9
#: Why a track was handed to the map by :func:`run_cycles`.
R_HORIZON, R_DELETED = 0, 1
#: Kind codes of :func:`run_cycles` (the order of ``lbl.landmarks.Kind``).
K_PO, K_DL, K_PL = 0, 1, 2


@_jit
def _out_lists() -> Any:
    """Empty int and float lists (what a cycle loop hands back besides the tracks, flat)."""
    ints, floats = [np.int64(0)], [0.0]
    ints.pop()
    floats.pop()
    return ints, floats


#: Ints per track of :func:`_finish` (kind, reason, vertex count, the ``I_*`` state) and floats
#: before its vertices (the ``F_*`` state); each vertex adds 2 + 4 floats (xy, covariance).
FIN_INTS, FIN_FLOATS = 11, 7


@_jit
def _finish(fin: Any, kind: Any, reason: Any, xy: Any, cov: Any, fs: Any, ints: Any) -> None:
    """Append one track handed to the map to the flat lists ``fin``: its kind, the reason, its
    int and float state rows, its peak vertices (n, 2) and covariances (n, 2, 2)."""
    fi, ff = fin
    n = xy.shape[0]
    fi.append(kind)
    fi.append(reason)
    fi.append(np.int64(n))
    for v in ints:
        fi.append(v)
    for v in fs:
        ff.append(v)
    for r in range(n):
        ff.append(xy[r, 0])
        ff.append(xy[r, 1])
    for r in range(n):
        for a in range(2):
            for b in range(2):
                ff.append(cov[r, a, b])


@_jit
def _behind(box: Any, px: float, py: float, c: float, sn: float, horizon: float) -> Any:
    """(T,) whether each box lies behind the horizon: x_VRF of its corner farthest ahead
    (cos ψ (x − x₀) + sin ψ (y − y₀), the larger term of either x and of either y) < horizon."""
    out = np.zeros(box.shape[0], dtype=np.bool_)
    for r in range(box.shape[0]):
        ax, bx = c * (box[r, 0] - px), c * (box[r, 2] - px)
        ay, by = sn * (box[r, 1] - py), sn * (box[r, 3] - py)
        out[r] = max(ax, bx) + max(ay, by) < horizon
    return out


@_jit
def _drop_points(st: Any, drop: Any, kind: Any, reason: Any, fin: Any, tot: Any) -> Any:
    """Hand the confirmed tracks of ``drop`` to the map, count the tentative ones, and return
    the PO/DL state without them."""
    for r in np.flatnonzero(drop):
        if st[6][r, I_CONFIRMED]:
            _finish(fin, kind, reason, st[3][r], st[4][r], st[5][r], st[6][r])
            if reason == R_DELETED:
                tot[kind, T_DELETED_CONFIRMED] += 1
        else:
            tot[kind, T_DELETED_TENTATIVE] += 1
    # the kept tracks first in their order (the reordering point_update compiles anyway)
    out = _reordered(st, np.flatnonzero(drop), INT0)
    keep = st[0].shape[0] - np.count_nonzero(drop)
    return (out[0][:keep], out[1][:keep], out[2][:keep], out[3][:keep], out[4][:keep],
            out[5][:keep], out[6][:keep])  # fmt: skip


@_jit
def _drop_lines(st: Any, drop: Any, reason: Any, fin: Any, tot: Any) -> Any:
    """:func:`_drop_points` of the PL state."""
    for r in np.flatnonzero(drop):
        if st[8][r, I_CONFIRMED]:
            a, b = st[5][r], st[5][r + 1]
            _finish(fin, np.int64(K_PL), reason, st[3][a:b], st[4][a:b], st[7][r], st[8][r])
            if reason == R_DELETED:
                tot[K_PL, T_DELETED_CONFIRMED] += 1
        else:
            tot[K_PL, T_DELETED_TENTATIVE] += 1
    idx = np.flatnonzero(~drop)
    xy, cov, off = ragged_take(st[0], st[1], st[2], idx)
    pxy, pcov, poff = ragged_take(st[3], st[4], st[5], idx)
    k_n = idx.shape[0]
    box, fs = np.empty((k_n, 4)), np.empty((k_n, st[7].shape[1]))
    ints = np.empty((k_n, st[8].shape[1]), dtype=np.int64)
    for k in range(k_n):
        box[k], fs[k], ints[k] = st[6][idx[k]], st[7][idx[k]], st[8][idx[k]]
    return xy, cov, off, pxy, pcov, poff, box, fs, ints


@_jit
def _record(fs: Any, ints: Any, flags: Any, counts: Any, kind: Any, t_ns: int, hist: Any,
            tot: Any) -> Any:  # fmt: skip
    """The counts and LLR history (stamp, id, kind; LLR in ``hist``) of one cycle of ``kind``
    (``lbl.tfm.TrackingModel._end_cycle``); returns the rows it deleted (a bool mask)."""
    tot[kind, : counts.shape[0]] += counts
    for r in np.flatnonzero(flags & FLAG_SAMPLED):
        hist[0].append(np.int64(t_ns))
        hist[0].append(ints[r, I_ID])
        hist[0].append(np.int64(kind))
        hist[1].append(fs[r, F_LLR])
    return (flags & FLAG_DELETED) != 0


@_jit
def _int_array(lst: Any) -> Any:
    out = np.empty(len(lst), dtype=np.int64)
    for r in range(len(lst)):
        out[r] = lst[r]
    return out


@_jit
def _float_array(lst: Any) -> Any:
    out = np.empty(len(lst))
    for r in range(len(lst)):
        out[r] = lst[r]
    return out


@_jit
def _prune(po: Any, dl: Any, pl: Any, pose: Any, horizon_x: float, fin: Any, tot: Any) -> Any:
    """The tracks of every kind behind the horizon seen from ``pose`` (x, y, yaw in F) handed to
    the map or counted, and dropped (``lbl.tfm.TrackingModel._advance``)."""
    cp, sp = math.cos(pose[2]), math.sin(pose[2])
    reason = np.int64(R_HORIZON)  # kind and reason as int64: a literal compiles another copy
    if po[0].shape[0]:
        drop = _behind(po[2], pose[0], pose[1], cp, sp, horizon_x)
        if drop.any():
            po = _drop_points(po, drop, np.int64(K_PO), reason, fin, tot)
    if dl[0].shape[0]:
        drop = _behind(dl[2], pose[0], pose[1], cp, sp, horizon_x)
        if drop.any():
            dl = _drop_points(dl, drop, np.int64(K_DL), reason, fin, tot)
    if pl[6].shape[0]:
        drop = _behind(pl[6], pose[0], pose[1], cp, sp, horizon_x)
        if drop.any():
            pl = _drop_lines(pl, drop, reason, fin, tot)
    return po, dl, pl


@_jit
def run_cycles(
    po: Any, dl: Any, pl: Any, c0: int, c1: int, drive: Any, horizon: Any, next_id: int,
    by_sensor: Any,
) -> Any:  # fmt: skip
    """Tracker cycles ``c0`` … ``c1 − 1`` with greedy association and constant SPRT rates, in one
    call: per cycle the horizon check (``lbl.tfm.TrackingModel._advance``), then per kind the
    sensor observes :func:`point_gate` and :func:`point_update` or :func:`line_gate` and
    :func:`line_update` (inlined), and the bookkeeping of ``lbl.tfm.TrackingModel._end_cycle``
    — the same arithmetic in the same order as the per-cycle calls from Python
    (``tests/lbl/test_tfm.py`` compares them to the bit).

    Args:
        po, dl, pl: the state tuples of the PO, DL and PL tracks (the fields of
            ``lbl.tfm._PointTracks`` and ``_LineTracks`` in order).
        drive: the drive's per-cycle values (``lbl.tfm.TrackingModel._loop_arrays``):
            (C, 2) stamp and sensor, (C, 2) path length and turn, (C, 3) pose in F, (C, 4) the
            VRF as (x, y, cos, sin), (C, 2) and (C, 2) the near-FOV window; (S, 3) the kind
            codes each sensor observes in order (−1: none), (3, C + 1) row offsets, (S, 3, 4)
            the constant SPRT terms; (E, 2) and (E, 2) every sensor's FOV edges (start, unit)
            with (S + 1,) offsets; the PO and DL measurements (xy, cov, attributes, vertex
            offsets) and the PL ones (xy, cov, offsets, arc lengths, directions, tangents,
            lengths, attributes); the point constants (2, 12) by ``K_*``, the PL constants
            (19,) by ``L_*`` and the options (3, 5) by ``O_*``.
        horizon: (3,) the horizon x (m), the check step (m) and the path at the last check.
        next_id: the id of the next new track; by_sensor (S,) tracks created per sensor, added
            to in place.

    Returns:
        ``(po, dl, pl, next_id, last_check, totals, flat)``: totals (3, 10) per kind, the
        ``C_*`` counts summed, then ``T_*``; flat: the sampled LLR changes as (stamp, id, kind)
        ints and LLR floats, and the tracks handed to the map, in order, as the ints and floats
        of :func:`_finish`.
    """
    tot = np.zeros((3, 10), dtype=np.int64)
    fin, hist = _out_lists(), _out_lists()
    (cyc, path, pose, vrf, win_lo, win_hi, plan, row_off, rates, e_start, e_unit, e_off, po_m,
     dl_m, pl_m, consts_pt, consts_pl, opts) = drive  # fmt: skip
    last = horizon[2]
    for c in range(c0, c1):
        t, si, s, turn = cyc[c, 0], cyc[c, 1], path[c, 0], path[c, 1]
        if s - last >= horizon[1]:
            last = s
            po, dl, pl = _prune(po, dl, pl, pose[c], horizon[0], fin, tot)
        edge_start, edge_unit = (
            e_start[e_off[si] : e_off[si + 1]],
            e_unit[e_off[si] : e_off[si + 1]],
        )
        for p in range(plan.shape[1]):
            k = plan[si, p]
            if k < 0:
                break
            lo, hi = row_off[k, c], row_off[k, c + 1]
            rv = rates[si, k]
            if k == K_PL:
                m = pl_m
                near, _, resid, pt, pm = line_gate(
                    pl[0], pl[1], pl[2], pl[6], pl[7], win_lo[c], win_hi[c], vrf[c], s, turn,
                    consts_pl, m[0], m[1], m[2], m[3], m[4], m[5], m[6], m[7][0], lo, hi,
                    opts[K_PL, O_INNOVATION] != 0, True,
                )  # fmt: skip
                if hi == lo and near.shape[0] == 0:
                    continue
                out = line_update(
                    pl, near, pt, pm, resid, (m[0], m[1], m[2], m[7]), lo, hi, vrf[c],
                    edge_start, edge_unit,
                    consts_pl, rv[0:1], rv[1:2], rv[2:3], rv[3], opts[K_PL, O_METHOD],
                    opts[K_PL, O_SAMPLE_EVERY], t, si, next_id, s, turn,
                )  # fmt: skip
                pl = (out[0], out[1], out[2], out[3], out[4], out[5], out[6], out[7], out[8])
                flags, counts = out[9], out[10]
                deleted = _record(pl[7], pl[8], flags, counts, np.int64(K_PL), t, hist, tot)
                if counts[C_DELETED]:
                    pl = _drop_lines(pl, deleted, np.int64(R_DELETED), fin, tot)
            else:
                st, m = (po, po_m) if k == K_PO else (dl, dl_m)
                kc, ko = consts_pt[k], opts[k]
                v0, m_n = m[3][lo], hi - lo
                near, _, resid, swapped, pt, pm = point_gate(
                    st[0], st[1], st[2], st[5], win_lo[c], win_hi[c], s, turn, kc[K_Q_POS],
                    kc[K_Q_ANG], vrf[c][0], vrf[c][1], kc[K_STEP_M], kc[K_STEP_RAD], m[0], m[1],
                    v0, m_n, ko[O_INNOVATION] != 0, ko[O_RECT] != 0, kc[K_RECT_LX],
                    kc[K_RECT_LY], kc[K_GAMMA], True,
                )  # fmt: skip
                if not (m_n > 0 or near.shape[0] > 0):
                    continue
                out = point_update(
                    st, near, pt, pm, resid, swapped, (m[0], m[1], m[2]), lo, v0, m_n, vrf[c],
                    edge_start, edge_unit, kc[K_MARGIN], ko[O_MISS_ANY] != 0, rv[0:1], rv[1:2],
                    rv[2:3], t, si, (kc[K_DELETE], kc[K_CONFIRM], kc[K_CAP]), ko[O_METHOD],
                    kc[K_ALPHA], rv[3], next_id, s, turn, ko[O_SAMPLE_EVERY],
                )  # fmt: skip
                st = (out[0], out[1], out[2], out[3], out[4], out[5], out[6])
                flags, counts = out[7], out[8]
                counts[C_ACTIVE] = 1
                deleted = _record(st[5], st[6], flags, counts, k, t, hist, tot)
                if counts[C_DELETED]:
                    st = _drop_points(st, deleted, k, np.int64(R_DELETED), fin, tot)
                if k == K_PO:
                    po = st
                else:
                    dl = st
            next_id += counts[C_CREATED]
            by_sensor[si] += counts[C_CREATED]
    flat = (_int_array(hist[0]), _float_array(hist[1]), _int_array(fin[0]), _float_array(fin[1]))
    return po, dl, pl, next_id, last, tot, flat
