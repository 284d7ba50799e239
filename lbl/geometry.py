"""Planar geometry helpers of the TFM: field-of-view tests, polyline simplification and
projection (spec §6.1, §6.5, §6.6). Arrays in, arrays out; all in one frame, metres."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbl.frames import FloatArray
from lbl.landmarks import IntArray

BoolArray = NDArray[np.bool_]


def points_in_convex_polygon(xy: ArrayLike, polygon: ArrayLike) -> BoolArray:
    """Whether points lie inside (or on the border of) a convex counter-clockwise polygon.

    For every edge (p_{i−1}, p_i) with left normal n_i, a = n_i · (q − p_i); inside iff all
    a ≥ 0 (spec §6.5, the corrected rule).

    Args:
        xy: (N, 2) query points.
        polygon: (K, 2) vertices, counter-clockwise.

    Returns:
        (N,) bool.

    >>> square = [[0, 0], [1, 0], [1, 1], [0, 1]]
    >>> points_in_convex_polygon([[0.5, 0.5], [1.5, 0.5], [1.0, 0.2]], square).tolist()
    [True, False, True]
    """
    q = np.atleast_2d(np.asarray(xy, dtype=np.float64))
    p = np.asarray(polygon, dtype=np.float64)
    start, edge = np.roll(p, 1, axis=0), p - np.roll(p, 1, axis=0)
    # cross(edge, q - start) ≥ 0 ⇔ q is left of the edge
    rel = q[:, None, :] - start[None, :, :]
    cross = edge[None, :, 0] * rel[..., 1] - edge[None, :, 1] * rel[..., 0]
    return np.asarray(np.all(cross >= -1e-12, axis=1))


def rdp_indices(xy: ArrayLike, tolerance: float) -> IntArray:
    """Ramer–Douglas–Peucker: indices of the vertices a simplified polyline keeps.

    Args:
        xy: (n, 2) polyline.
        tolerance: maximum perpendicular deviation, metres.

    Returns:
        (m,) increasing indices, always including the first and the last vertex.

    >>> rdp_indices([[0, 0], [1, 0.01], [2, 0], [3, 1]], 0.05).tolist()
    [0, 2, 3]
    """
    p = np.ascontiguousarray(xy, dtype=np.float64)
    n = p.shape[0]
    if n <= 2:
        return np.arange(n, dtype=np.int64)
    from lbl.kernels import rdp_keep  # compiled on first use

    return np.flatnonzero(rdp_keep(p, float(tolerance))).astype(np.int64)


def unit_rows(v: FloatArray) -> FloatArray:
    """Rows of (K, 2) scaled to length 1 (zero rows stay zero)."""
    norm = np.hypot(v[:, 0], v[:, 1])
    return np.asarray(v / np.where(norm > 0, norm, 1.0)[:, None], dtype=np.float64)


def arc_length(xy: ArrayLike) -> FloatArray:
    """(n,) cumulative arc length of a polyline (n, 2), starting at 0."""
    p = np.asarray(xy, dtype=np.float64)
    return np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(p, axis=0).T))])


def project_onto_polyline(
    q: ArrayLike, line: ArrayLike, *, line_acc: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Foot points of points on a polyline.

    Args:
        q: (N, 2) points.
        line: (n, 2) polyline, n ≥ 2.
        line_acc: (n,) :func:`arc_length` of ``line`` if the caller has it already.

    Returns:
        ``(s, foot, dist)``: (N,) arc length of the foot point along ``line`` (clamped to
        [0, length]), (N, 2) foot points, (N,) signed distance (positive left of the line).
    """
    pts = np.atleast_2d(np.asarray(q, dtype=np.float64))
    ln = np.asarray(line, dtype=np.float64)
    s, f, k, d2 = _feet(pts, ln, line_acc)
    a, ab = ln[:-1][k], (ln[1:] - ln[:-1])[k]
    side = ab[:, 0] * (pts[:, 1] - a[:, 1]) - ab[:, 1] * (pts[:, 0] - a[:, 0])
    dist = np.sqrt(d2) * np.where(side >= 0, 1.0, -1.0)
    return s, f, dist


def _feet(
    pts: FloatArray, ln: FloatArray, line_acc: FloatArray | None
) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
    """Arc length, foot point, segment and squared distance of the nearest foot of each point."""
    a, b = ln[:-1], ln[1:]
    ab = b - a
    seg_len2 = np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-18)
    rel = pts[:, None, :] - a[None, :, :]
    t = np.einsum("nij,ij->ni", rel, ab) / seg_len2
    np.clip(t, 0.0, 1.0, out=t)
    foot = a[None] + t[..., None] * ab[None]
    d2 = np.sum((pts[:, None, :] - foot) ** 2, axis=-1)
    k = np.argmin(d2, axis=1)
    rows = np.arange(pts.shape[0])
    acc = arc_length(ln) if line_acc is None else line_acc
    s = acc[k] + t[rows, k] * np.sqrt(seg_len2[k])
    return s, foot[rows, k], k, d2[rows, k]


def interpolate_polyline(line: ArrayLike, s: ArrayLike) -> FloatArray:
    """Points (M, 2) at arc lengths ``s`` (M,) along a polyline (n, 2), clamped at its ends."""
    ln = np.asarray(line, dtype=np.float64)
    acc = arc_length(ln)
    ss = np.clip(np.asarray(s, dtype=np.float64), 0.0, acc[-1])
    return np.column_stack([np.interp(ss, acc, ln[:, 0]), np.interp(ss, acc, ln[:, 1])])
