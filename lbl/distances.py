"""Landmark distance functions, gates and cost matrices (spec §6.3).

Three distances, one per landmark kind, all orientation-free and vectorised over many pairs:

* :func:`po_distance_sq` — squared Mahalanobis distance of two points (d_PO²).
* :func:`dl_distance_sq` — squared DQVS of two lines (d_DL²) and which end matched which.
* :func:`pl_distances` — the area between two polylines over their mutual overlap divided by the
  mean overlap length (d_PL, metres), with the normalised residual r = d_PL / σ_lat.

The covariance S that normalises a residual is the innovation covariance Σ_track + Σ_meas by
default, or the track's alone (``CovarianceMode.TRACK``, the dissertation's choice; spec §6.3
deviation). Gates: elliptic d² ≤ γ = χ²₂⁻¹(P_G) (squared, spec deviation) or rectangular
|Δx| < l_x ∧ |Δy| < l_y in the axes of the frame the tables are in; polylines always use the
metric gate d_PL ≤ ``pl_gate_m``.

:func:`cost_matrix` builds the gated correspondence matrix between two tables of one kind with a
spatial index (k-d tree on anchors for PO/DL, an STR-tree on polylines for PL), so only nearby
pairs are evaluated. :func:`pl_observation_distance_sq` is the particle filter's polyline
distance (spec §7 step 4).
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from lbl.config import AssociationConfig, CovarianceMode, GateType
from lbl.errors import MapError
from lbl.landmarks import FloatArray, IntArray, Kind, LandmarkTable

__all__ = [
    "CostResult",
    "PlDistances",
    "PolylineSet",
    "chi2_gate",
    "cost_matrix",
    "dl_distance",
    "dl_distance_sq",
    "euclidean_vertex_distance",
    "fill_missing_cov",
    "in_elliptic_gate",
    "in_rectangular_gate",
    "innovation_cov",
    "largest_eigenvalue",
    "length_weights",
    "mahalanobis_sq",
    "pair_costs",
    "pl_distances",
    "pl_distances_sets",
    "pl_observation_distance_sq",
    "pl_pair_distance",
    "po_distance",
    "po_distance_sq",
    "point_at_arclength",
    "point_polyline_mahalanobis_sq",
    "point_segment_mahalanobis_sq",
    "polyline_candidates",
    "polyline_geoms",
    "ragged_arange",
]

BoolArray = NDArray[np.bool_]

#: Overlaps shorter than this (metres) count as no overlap.
MIN_OVERLAP_M = 1e-9


def _f(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


def _writable(a: ArrayLike, dtype: type) -> NDArray[Any]:
    """``a`` as a writable C-contiguous array (a copy only where it is not one). The tracker's
    kernels call the PL kernels with such arrays; handing them the same types from Python
    (not the read-only arrays of a file, or a strided view) reuses those compilations instead
    of compiling each big kernel a second time on the first run after an install."""
    return np.require(a, dtype=dtype, requirements=["C", "W"])


# --------------------------------------------------------------------------------------------
# Mahalanobis basics


def mahalanobis_sq(v: ArrayLike, cov: ArrayLike) -> FloatArray:
    """Squared Mahalanobis length vᵀ S⁻¹ v with the closed-form 2×2 inverse.

    Args:
        v: (..., 2) residuals, metres.
        cov: (..., 2, 2) symmetric covariances S, m², broadcastable against ``v``.

    Returns:
        (...) squared distances (dimensionless). A degenerate S (det ≤ 0) gives 0 for a zero
        residual and ∞ otherwise; NaN in S propagates.

    >>> float(mahalanobis_sq([3.0, 4.0], np.eye(2)))
    25.0
    >>> float(mahalanobis_sq([2.0, 0.0], [[4.0, 0.0], [0.0, 1.0]]))
    1.0
    """
    r, s = _f(v), _f(cov)
    a, b, c = s[..., 0, 0], 0.5 * (s[..., 0, 1] + s[..., 1, 0]), s[..., 1, 1]
    x, y = r[..., 0], r[..., 1]
    det = a * c - b * b
    num = c * x * x - 2.0 * b * x * y + a * y * y
    with np.errstate(divide="ignore", invalid="ignore"):
        out = num / det
    bad = det <= 0.0
    if np.any(bad):
        zero = (x == 0.0) & (y == 0.0)
        out = np.where(bad, np.where(zero, 0.0, np.inf), out)
    return np.asarray(out, dtype=np.float64)


def innovation_cov(
    cov_track: ArrayLike, cov_meas: ArrayLike, mode: CovarianceMode = CovarianceMode.INNOVATION
) -> FloatArray:
    """The covariance S that normalises a residual (spec §6.3).

    Args:
        cov_track: (..., 2, 2) track covariances, m².
        cov_meas: (..., 2, 2) measurement covariances, m² (ignored in ``TRACK`` mode).
        mode: ``INNOVATION`` → S = Σ_track + Σ_meas; ``TRACK`` → S = Σ_track.

    Returns:
        (..., 2, 2) S, m².
    """
    ct = _f(cov_track)
    if mode is CovarianceMode.TRACK:
        return ct
    return np.asarray(ct + _f(cov_meas), dtype=np.float64)


def largest_eigenvalue(cov: ArrayLike) -> FloatArray:
    """Largest eigenvalue of symmetric 2×2 matrices, (..., 2, 2) → (...).

    >>> float(largest_eigenvalue([[4.0, 0.0], [0.0, 1.0]]))
    4.0
    """
    s = _f(cov)
    a, b, c = s[..., 0, 0], 0.5 * (s[..., 0, 1] + s[..., 1, 0]), s[..., 1, 1]
    return np.asarray(0.5 * (a + c) + np.hypot(0.5 * (a - c), b), dtype=np.float64)


def chi2_gate(p_g: float) -> float:
    """γ = χ²₂⁻¹(P_G), the bound on *squared* distances (spec §6.3 deviation).

    For two degrees of freedom the quantile has the closed form −2 ln(1 − P_G).

    >>> round(chi2_gate(0.99), 3)
    9.21
    """
    if not 0.0 < p_g < 1.0:
        raise ValueError(f"gate probability P_G = {p_g} must lie in (0, 1)")
    return -2.0 * math.log1p(-p_g)


def in_elliptic_gate(d2: ArrayLike, gamma: float) -> BoolArray:
    """The elliptic gate on squared distances: d² ≤ γ (NaN is outside).

    >>> in_elliptic_gate([1.0, 9.21, 9.3, np.nan], chi2_gate(0.99)).tolist()
    [True, True, False, False]
    """
    return np.asarray(_f(d2) <= gamma, dtype=np.bool_)


def in_rectangular_gate(v: ArrayLike, lx_m: float, ly_m: float) -> BoolArray:
    """The rectangular gate |Δx| < l_x ∧ |Δy| < l_y on residuals (..., 2) in the frame's axes.

    >>> in_rectangular_gate([[0.5, 0.9], [0.5, 1.0]], 1.0, 1.0).tolist()
    [True, False]
    """
    r = _f(v)
    return np.asarray((np.abs(r[..., 0]) < lx_m) & (np.abs(r[..., 1]) < ly_m), dtype=np.bool_)


# --------------------------------------------------------------------------------------------
# PO and DL


def po_distance_sq(
    p_track: ArrayLike,
    p_meas: ArrayLike,
    cov_track: ArrayLike,
    cov_meas: ArrayLike,
    mode: CovarianceMode = CovarianceMode.INNOVATION,
) -> FloatArray:
    """d_PO² = vᵀ S⁻¹ v with v = p_track − p_meas, for N pairs (spec §6.3).

    Args:
        p_track: (N, 2) track points, metres.
        p_meas: (N, 2) measurement points, metres.
        cov_track: (N, 2, 2) track covariances, m².
        cov_meas: (N, 2, 2) measurement covariances, m².
        mode: which covariance S is.

    Returns:
        (N,) squared distances.

    >>> float(po_distance_sq([[0, 0]], [[0, 2]], [np.eye(2)], [np.eye(2)])[0])
    2.0
    """
    v = _f(p_track) - _f(p_meas)
    return mahalanobis_sq(v, innovation_cov(cov_track, cov_meas, mode))


def po_distance(
    p_track: ArrayLike,
    p_meas: ArrayLike,
    cov_track: ArrayLike,
    cov_meas: ArrayLike,
    mode: CovarianceMode = CovarianceMode.INNOVATION,
) -> FloatArray:
    """d_PO, the square root of :func:`po_distance_sq` (same arguments)."""
    return np.sqrt(po_distance_sq(p_track, p_meas, cov_track, cov_meas, mode))


def euclidean_vertex_distance(
    vertices_a: ArrayLike, vertices_b: ArrayLike
) -> tuple[FloatArray, BoolArray]:
    """Mean Euclidean distance of corresponding vertices of PO/DL pairs, either orientation.

    Args:
        vertices_a: (K, n, 2) the vertices of K landmarks (n = 1 for PO, 2 for DL), metres.
        vertices_b: (K, n, 2) those of their partners, metres.

    Returns:
        (K,) the smaller of the mean vertex distances in the given and in the reversed order of
        b's vertices, metres; (K,) whether the reversed order is the smaller (a DL seen the
        other way).

    >>> d, rev = euclidean_vertex_distance([[[0, 0], [3, 0]]], [[[3, 0.1], [0, 0.1]]])
    >>> round(float(d[0]), 6), bool(rev[0])
    (0.1, True)
    """
    va, vb = _f(vertices_a), _f(vertices_b)
    same = np.hypot(*(va - vb).transpose(2, 0, 1)).mean(axis=1)
    other = np.hypot(*(va - vb[:, ::-1]).transpose(2, 0, 1)).mean(axis=1)
    return np.minimum(same, other), np.asarray(other < same, dtype=np.bool_)


def dl_distance_sq(
    ends_track: ArrayLike,
    ends_meas: ArrayLike,
    cov_track: ArrayLike,
    cov_meas: ArrayLike,
    mode: CovarianceMode = CovarianceMode.INNOVATION,
) -> tuple[FloatArray, BoolArray]:
    """d_DL² = min(DQVS²_ss,ee, DQVS²_se,es) for N line pairs (spec §6.3, diss. eq. 4.11–13).

    κ_ab is the Mahalanobis distance of end a of the track and end b of the measurement, with
    S = Σ_a + Σ_b (innovation) or S = Σ_a (track). DQVS²_ss,ee = (κ²_so,si + κ²_eo,ei)/2 and
    DQVS²_se,es = (κ²_so,ei + κ²_eo,si)/2.

    Args:
        ends_track: (N, 2, 2) track ends [start, end] × [x, y], metres.
        ends_meas: (N, 2, 2) measurement ends, metres.
        cov_track: (N, 2, 2, 2) covariances of the track ends, m².
        cov_meas: (N, 2, 2, 2) covariances of the measurement ends, m².
        mode: which covariance S is.

        Any leading shape instead of (N,) works if the four broadcast against each other,
        e.g. (T, 1, …) tracks against (1, M, …) measurements for a (T, M) matrix.

    Returns:
        ``(d2, swapped)``: (N,) squared distances and (N,) bool, True where the crossed pairing
        won (track start ↔ measurement end, track end ↔ measurement start). Ties keep the
        straight pairing.

    >>> d2, sw = dl_distance_sq([[[0, 0], [4, 0]]], [[[4, 0], [0, 0]]],
    ...                         np.tile(np.eye(2), (1, 2, 1, 1)), np.tile(np.eye(2), (1, 2, 1, 1)))
    >>> float(d2[0]), bool(sw[0])
    (0.0, True)
    """
    et, em = _f(ends_track), _f(ends_meas)
    ct, cm = _f(cov_track), _f(cov_meas)

    def k2(a: int, b: int) -> FloatArray:
        s = innovation_cov(ct[..., a, :, :], cm[..., b, :, :], mode)
        return mahalanobis_sq(et[..., a, :] - em[..., b, :], s)

    straight = 0.5 * (k2(0, 0) + k2(1, 1))
    crossed = 0.5 * (k2(0, 1) + k2(1, 0))
    swapped = crossed < straight
    return np.where(swapped, crossed, straight), np.asarray(swapped, dtype=np.bool_)


def dl_distance(
    ends_track: ArrayLike,
    ends_meas: ArrayLike,
    cov_track: ArrayLike,
    cov_meas: ArrayLike,
    mode: CovarianceMode = CovarianceMode.INNOVATION,
) -> tuple[FloatArray, BoolArray]:
    """d_DL and the pairing: the square root of :func:`dl_distance_sq` (same arguments)."""
    d2, swapped = dl_distance_sq(ends_track, ends_meas, cov_track, cov_meas, mode)
    return np.sqrt(d2), swapped


# --------------------------------------------------------------------------------------------
# PL: area between polylines over their mutual overlap


@dataclass(frozen=True, eq=False)
class PlDistances:
    """d_PL and what it was computed from, for K pairs of polylines (spec §6.3).

    Attributes:
        distance_m: (K,) d_PL = overlap area / mean clipped length, metres; ∞ without overlap.
        residual: (K,) r = d_PL / σ_lat; ∞ without overlap, NaN where covariances are unknown.
        sigma_lat_m: (K,) σ_lat, metres: the mean lateral standard deviation of the clipped
            track points, combined in quadrature with that of the clipped measurement points in
            innovation mode.
        area_m2: (K,) area between the clipped polylines (self-intersections split).
        length_track_m, length_meas_m: (K,) lengths of the clipped polylines, metres.
        s_track_m: (K, 2) arc-length interval [from, to] of the overlap on the track, metres.
        s_meas_m: (K, 2) arc-length interval on the measurement, metres.
        reversed: (K,) True where the measurement runs against the track.
        overlap: (K,) True where the polylines overlap at all.
    """

    distance_m: FloatArray
    residual: FloatArray
    sigma_lat_m: FloatArray
    area_m2: FloatArray
    length_track_m: FloatArray
    length_meas_m: FloatArray
    s_track_m: FloatArray
    s_meas_m: FloatArray
    reversed: BoolArray
    overlap: BoolArray

    def __len__(self) -> int:
        return int(self.distance_m.shape[0])


@dataclass(frozen=True, eq=False)
class PolylineSet:
    """Polylines with the helpers of the PL distance: shapely lines, arc lengths, tangents.

    Built from bare ragged arrays (``xy`` (P, 2), ``cov`` (P, 2, 2), ``offsets`` (N + 1,)) so
    that callers with many small sets (the TFM, once per cycle) need not build a
    :class:`LandmarkTable`, and can build the sets of a whole drive at once and take
    :meth:`subset` per cycle.
    """

    xy: FloatArray
    cov: FloatArray
    offsets: IntArray
    s_vert: FloatArray  # (P,) arc length of every vertex from its line's start
    length: FloatArray  # (N,)
    seg_dir: FloatArray  # (P, 2) unit direction of the segment starting at a vertex
    tangent: FloatArray  # (P, 2) unit tangent at every vertex
    line_of: IntArray = field(repr=False)  # (P,) row of every vertex

    @classmethod
    def of(cls, table: LandmarkTable) -> PolylineSet:
        """The polylines of a DL or PL table."""
        return cls.from_arrays(table.xy, table.cov, table.offsets)

    @classmethod
    def from_arrays(
        cls, xy: FloatArray, cov: FloatArray, off: IntArray, groups: IntArray | None = None
    ) -> PolylineSet:
        """The helpers of N polylines given as ragged arrays.

        Args:
            xy: (P, 2) vertices, metres.
            cov: (P, 2, 2) their covariances, m².
            off: (N + 1,) int64 offsets: line i is ``[off[i], off[i + 1])``.
            groups: (G + 1,) row offsets of groups of lines whose arc lengths are to be
                computed exactly as if each group were a set of its own (the running sum
                restarts at each group), so that :meth:`subset` of a group equals
                ``from_arrays`` of that group alone. Default: one group.
        """
        from lbl.kernels import polyline_helpers  # compiled on first use

        off = np.ascontiguousarray(off, dtype=np.int64)
        group_v = off[[0, -1]] if groups is None else off[np.asarray(groups, dtype=np.int64)]
        s_vert, length, seg_dir, tan, line_of = polyline_helpers(
            _writable(xy, np.float64), _writable(off, np.int64), _writable(group_v, np.int64)
        )
        return cls(xy, cov, off, s_vert, length, seg_dir, tan, line_of)

    def __len__(self) -> int:
        return int(self.offsets.shape[0] - 1)

    def subset(self, lo: int, hi: int) -> PolylineSet:
        """Lines ``[lo, hi)`` as a set of their own (views, no copies)."""
        v0, v1 = int(self.offsets[lo]), int(self.offsets[hi])
        return PolylineSet(
            self.xy[v0:v1],
            self.cov[v0:v1],
            self.offsets[lo : hi + 1] - v0,
            self.s_vert[v0:v1],
            self.length[lo:hi],
            self.seg_dir[v0:v1],
            self.tangent[v0:v1],
            self.line_of[v0:v1] - lo,
        )

    @functools.cached_property
    def geoms(self) -> NDArray[np.object_]:
        """(N,) shapely LineStrings of the lines (built on first use)."""
        if len(self) == 0:
            return np.zeros(0, dtype=object)
        return np.asarray(shapely.linestrings(self.xy, indices=self.line_of), dtype=object)

    def locate(self, rows: IntArray, xy: FloatArray) -> FloatArray:
        """Arc length of the foot point of every point on the line of the same position
        (``shapely.line_locate_point``'s arithmetic, compiled)."""
        from lbl.kernels import locate_on_lines  # compiled on first use

        if rows.size == 0:
            return np.zeros(0)
        return np.asarray(
            locate_on_lines(self.xy, self.offsets, rows, np.ascontiguousarray(xy, np.float64))
        )

    def interpolate(self, rows: IntArray, s: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Point and covariance at arc length ``s`` along line ``rows`` (both (K,)): on the
        segment that starts at the last vertex with arc length ≤ s (clamped to the line's
        segments), linearly interpolated and clamped to it."""
        from lbl.kernels import interpolate_on_lines  # compiled on first use

        if int((self.offsets[rows + 1] - self.offsets[rows]).sum()) == 0:
            return np.zeros((0, 2)), np.zeros((0, 2, 2))
        p, c = interpolate_on_lines(
            np.ascontiguousarray(self.xy, np.float64),
            np.ascontiguousarray(self.cov, np.float64),
            self.offsets,
            self.s_vert,
            np.ascontiguousarray(rows, np.int64),
            np.ascontiguousarray(s, np.float64),
        )
        return np.asarray(p), np.asarray(c)


def ragged_arange(start: IntArray, count: IntArray) -> IntArray:
    """Concatenation of ``arange(start[i], start[i] + count[i])`` for all i, vectorised.

    >>> ragged_arange(np.array([5, 0]), np.array([2, 3])).tolist()
    [5, 6, 0, 1, 2]
    """
    total = int(count.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    ends = np.cumsum(count)
    first = ends - count
    out = np.arange(total, dtype=np.int64)
    out -= np.repeat(first - start, count)
    return out


def polyline_geoms(table: LandmarkTable) -> NDArray[np.object_]:
    """(N,) shapely LineStrings of a DL or PL table (vertices in the table's frame)."""
    return PolylineSet.of(table).geoms


def point_at_arclength(
    table: LandmarkTable, rows: ArrayLike, s_m: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Points and linearly interpolated covariances at arc lengths along polylines.

    Args:
        table: a DL or PL table.
        rows: (K,) row of every query.
        s_m: (K,) arc length from the row's first vertex, metres (clamped to the line).

    Returns:
        ``(xy, cov)``: (K, 2) metres and (K, 2, 2) m².
    """
    r = np.asarray(rows, dtype=np.int64).reshape(-1)
    return PolylineSet.of(table).interpolate(r, _f(s_m).reshape(-1))


#: Vertices closer than this to a clip's cut point (along the line) are that cut point, metres.
CUT_EPS_M = 1e-9


def _pl_core(
    lt: PolylineSet,
    lm: PolylineSet,
    ti: IntArray,
    mi: IntArray,
    mode: CovarianceMode,
) -> PlDistances:
    from lbl.kernels import pl_pair_geometry, pl_residuals, ring_areas  # compiled on first use

    k = ti.size
    f, i = np.float64, np.int64
    s_t, s_m, rev, overlap, lengths, sigmas, ring_xy, ring_off = pl_pair_geometry(
        _writable(lt.xy, f), _writable(lt.cov, f), _writable(lt.offsets, i),
        _writable(lt.s_vert, f), _writable(lt.seg_dir, f), _writable(lt.tangent, f),
        _writable(lm.xy, f), _writable(lm.cov, f), _writable(lm.offsets, i),
        _writable(lm.s_vert, f), _writable(lm.seg_dir, f), _writable(lm.tangent, f),
        _writable(ti, i), _writable(mi, i), CUT_EPS_M, MIN_OVERLAP_M,
    )  # fmt: skip
    area = ring_areas(ring_xy, ring_off)
    dist, res, sig = pl_residuals(area, lengths, sigmas, overlap, mode is CovarianceMode.INNOVATION)
    len_t, len_m = lengths[:k], lengths[k:]
    return PlDistances(
        distance_m=dist,
        residual=np.asarray(res, dtype=np.float64),
        sigma_lat_m=sig,
        area_m2=np.where(overlap, area, 0.0),
        length_track_m=np.where(overlap, len_t, 0.0),
        length_meas_m=np.where(overlap, len_m, 0.0),
        s_track_m=s_t,
        s_meas_m=s_m,
        reversed=np.asarray(rev, dtype=np.bool_),
        overlap=np.asarray(overlap, dtype=np.bool_),
    )


def pl_distances(
    tracks: LandmarkTable,
    meas: LandmarkTable,
    track_idx: ArrayLike,
    meas_idx: ArrayLike,
    mode: CovarianceMode = CovarianceMode.INNOVATION,
) -> PlDistances:
    """d_PL for K pairs (track_idx[k], meas_idx[k]) of two PL tables (spec §6.3).

    Each polyline is clipped to the part the other covers: the ends of each are projected onto
    the other (foot points, diss. App. C.4.4) and each is cut between the foot points of the
    other's ends. The area the ring "clipped track forward, clipped measurement backward" winds
    around (where it crosses itself: the sum of its lobes, as ``shapely.make_valid`` splits it)
    is divided by the mean of the two clipped lengths. No overlap gives ∞. Direction does not
    matter: a measurement running against the track is walked in reverse.

    σ_lat is the mean over the clipped points (vertices plus the two cut points, covariances
    interpolated along the segment) of sqrt(nᵀ Σ n), n the unit normal of the local segment;
    in innovation mode the track's and the measurement's σ_lat are combined as
    sqrt(σ_t² + σ_m²), in track mode the track's alone.

    Args:
        tracks, meas: PL tables (any frame, metres, the same for both).
        track_idx, meas_idx: (K,) row indices of the pairs.
        mode: which covariance normalises the residual.

    Returns:
        The per-pair :class:`PlDistances`.
    """
    ti = np.asarray(track_idx, dtype=np.int64).reshape(-1)
    mi = np.asarray(meas_idx, dtype=np.int64).reshape(-1)
    if ti.shape != mi.shape:
        raise ValueError("track_idx and meas_idx must have the same length")
    return _pl_core(PolylineSet.of(tracks), PolylineSet.of(meas), ti, mi, mode)


def pl_distances_sets(
    tracks: PolylineSet,
    meas: PolylineSet,
    track_idx: IntArray,
    meas_idx: IntArray,
    mode: CovarianceMode = CovarianceMode.INNOVATION,
) -> PlDistances:
    """:func:`pl_distances` on prepared :class:`PolylineSet` s instead of tables.

    Args:
        tracks, meas: the two sets of polylines (same frame, metres).
        track_idx, meas_idx: (K,) int64 row indices of the pairs.
        mode: which covariance normalises the residual.

    Returns:
        The per-pair :class:`PlDistances`, equal to :func:`pl_distances` on the same lines.
    """
    return _pl_core(tracks, meas, track_idx, meas_idx, mode)


def pl_pair_distance(
    track_xy: ArrayLike,
    meas_xy: ArrayLike,
    track_cov: ArrayLike | None = None,
    meas_cov: ArrayLike | None = None,
    mode: CovarianceMode = CovarianceMode.INNOVATION,
) -> PlDistances:
    """d_PL of a single pair of polylines given as vertex arrays (a one-row :class:`PlDistances`).

    Args:
        track_xy: (n, 2) track vertices, metres.
        meas_xy: (m, 2) measurement vertices, metres.
        track_cov, meas_cov: (n, 2, 2) / (m, 2, 2) vertex covariances, m²; None = unknown (the
            residual is then NaN).
        mode: which covariance normalises the residual.

    >>> r = pl_pair_distance([[0, 0], [10, 0]], [[10, 1], [0, 1]])
    >>> float(r.distance_m[0]), bool(r.reversed[0])
    (1.0, True)
    """
    from lbl.landmarks import Landmark

    t = Landmark(Kind.PL, "solid", _f(track_xy), None if track_cov is None else _f(track_cov))
    m = Landmark(Kind.PL, "solid", _f(meas_xy), None if meas_cov is None else _f(meas_cov))
    tt = LandmarkTable.from_landmarks(Kind.PL, [t])
    mm = LandmarkTable.from_landmarks(Kind.PL, [m])
    return pl_distances(tt, mm, [0], [0], mode)


# --------------------------------------------------------------------------------------------
# Particle filter: observation points against a map polyline (spec §7 step 4)


def point_segment_mahalanobis_sq(
    p: ArrayLike, cov: ArrayLike, a: ArrayLike, b: ArrayLike
) -> tuple[FloatArray, FloatArray]:
    """Squared Mahalanobis distance of points to segments, minimised along the segment.

    The closest point in the metric of S = ``cov`` is a + t·(b − a) with
    t = clip(uᵀ S⁻¹ d / dᵀ S⁻¹ d, 0, 1), u = p − a, d = b − a. Everything broadcasts.

    Args:
        p: (..., 2) points, metres.
        cov: (..., 2, 2) covariances of the points, m².
        a, b: (..., 2) segment ends, metres.

    Returns:
        ``(d2, t)``: (...) squared distances and the *unclamped* segment parameter t (t < 0
        before a, t > 1 beyond b).

    >>> d2, t = point_segment_mahalanobis_sq([1.0, 2.0], np.eye(2), [0.0, 0.0], [4.0, 0.0])
    >>> float(d2), float(t)
    (4.0, 0.25)
    """
    s = _f(cov)
    sa, sb, sc = s[..., 0, 0], 0.5 * (s[..., 0, 1] + s[..., 1, 0]), s[..., 1, 1]
    det = sa * sc - sb * sb
    with np.errstate(divide="ignore", invalid="ignore"):
        wa, wb, wc = sc / det, -sb / det, sa / det  # S⁻¹ = [[wa, wb], [wb, wc]]
    u = _f(p) - _f(a)
    d = _f(b) - _f(a)
    udw = u[..., 0] * (wa * d[..., 0] + wb * d[..., 1]) + u[..., 1] * (
        wb * d[..., 0] + wc * d[..., 1]
    )
    dwd = d[..., 0] * (wa * d[..., 0] + wb * d[..., 1]) + d[..., 1] * (
        wb * d[..., 0] + wc * d[..., 1]
    )
    with np.errstate(divide="ignore", invalid="ignore"):
        t_raw = np.where(dwd > 0, udw / np.where(dwd > 0, dwd, 1.0), 0.0)
    t = np.clip(t_raw, 0.0, 1.0)
    r = u - t[..., None] * d
    d2 = r[..., 0] * (wa * r[..., 0] + wb * r[..., 1]) + r[..., 1] * (
        wb * r[..., 0] + wc * r[..., 1]
    )
    return np.asarray(d2, dtype=np.float64), np.asarray(t_raw, dtype=np.float64)


def point_polyline_mahalanobis_sq(
    p: ArrayLike, cov: ArrayLike, line_xy: ArrayLike
) -> tuple[FloatArray, BoolArray]:
    """Squared Mahalanobis distance of points to a polyline and whether they fall on it.

    Args:
        p: (..., n, 2) points, metres (e.g. (F, n, 2) for F particles).
        cov: (..., n, 2, 2) point covariances, m², broadcastable against ``p``.
        line_xy: (m, 2) polyline vertices, m ≥ 2, metres.

    Returns:
        ``(d2, on_line)``: (..., n) the minimum over the segments, and True where the closest
        point is not clamped to the polyline's first or last vertex (the point "falls on the
        line"; interior corners count as on it).
    """
    line = _f(line_xy)
    a, b = line[:-1], line[1:]  # (m-1, 2)
    pe = _f(p)[..., None, :]  # (..., n, 1, 2)
    ce = _f(cov)[..., None, :, :]
    d2, t = point_segment_mahalanobis_sq(pe, ce, a, b)  # (..., n, m-1)
    seg = np.argmin(d2, axis=-1)
    best = np.take_along_axis(d2, seg[..., None], axis=-1)[..., 0]
    tb = np.take_along_axis(t, seg[..., None], axis=-1)[..., 0]
    nseg = a.shape[0]
    off = ((seg == 0) & (tb < 0.0)) | ((seg == nseg - 1) & (tb > 1.0))
    return best, np.asarray(~off, dtype=np.bool_)


def length_weights(xy: ArrayLike) -> FloatArray:
    """Length weight of every vertex of polylines: half the length of its neighbour segments.

    Args:
        xy: (..., n, 2) vertices, metres.

    Returns:
        (..., n) weights, metres; they sum to the polyline length.

    >>> length_weights([[0, 0], [2, 0], [6, 0]]).tolist()
    [1.0, 3.0, 2.0]
    """
    p = _f(xy)
    seg = np.hypot(*np.moveaxis(np.diff(p, axis=-2), -1, 0))
    w = np.zeros(p.shape[:-1])
    w[..., :-1] += 0.5 * seg
    w[..., 1:] += 0.5 * seg
    return w


def pl_observation_distance_sq(
    obs_xy: ArrayLike, obs_cov: ArrayLike, map_xy: ArrayLike
) -> FloatArray:
    """The particle filter's PL distance r² (spec §7 step 4).

    The length-weighted *mean* of the squared point-to-segment Mahalanobis distances over the
    observation's vertices that fall on the map polyline (see
    :func:`point_polyline_mahalanobis_sq`); weights from :func:`length_weights`. ∞ where no
    vertex falls on the map line.

    Args:
        obs_xy: (..., n, 2) observed polyline vertices in the map frame, metres (leading axes
            e.g. one per particle).
        obs_cov: (..., n, 2, 2) their covariances, m².
        map_xy: (m, 2) map polyline vertices, metres.

    Returns:
        (...) squared normalised distances.
    """
    d2, on = point_polyline_mahalanobis_sq(obs_xy, obs_cov, map_xy)
    w = np.where(on, length_weights(obs_xy), 0.0)
    wsum = w.sum(axis=-1)
    num = np.where(on, w * d2, 0.0).sum(axis=-1)
    with np.errstate(invalid="ignore", divide="ignore"):
        out = np.where(wsum > 0, num / np.where(wsum > 0, wsum, 1.0), np.inf)
    return np.asarray(out, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Covariances a map may lack


def fill_missing_cov(table: LandmarkTable, sigma_m: float) -> LandmarkTable:
    """Replace unknown (NaN) vertex covariances by σ²·I, e.g. for a ground-truth map (spec §9).

    Args:
        table: any table.
        sigma_m: the default standard deviation, metres (> 0).

    Returns:
        The table with every vertex covariance that has a NaN entry replaced; the others kept.
    """
    if not sigma_m > 0.0:
        raise MapError(f"default σ for {table.kind.value} must be > 0, got {sigma_m}")
    bad = np.isnan(table.cov).any(axis=(1, 2))
    if not bad.any():
        return table
    cov = table.cov.copy()
    cov[bad] = (sigma_m**2) * np.eye(2)
    return table.with_vertices(table.xy, cov)


def _require_cov(table: LandmarkTable, role: str) -> None:
    bad = np.isnan(table.cov).any(axis=(1, 2))
    if bad.any():
        rows = np.unique(np.searchsorted(table.offsets, np.flatnonzero(bad), side="right") - 1)
        raise MapError(
            f"{table.kind.value} {role}: {rows.size} landmark(s) without covariance "
            f"(first: row {int(rows[0])}, id {int(table.ids[rows[0]])})",
            hint="give a default σ per kind (distances.fill_missing_cov)",
        )


# --------------------------------------------------------------------------------------------
# Cost matrices


@dataclass(frozen=True, eq=False)
class CostResult:
    """The gated correspondence matrix of one kind between tracks (rows) and measurements
    (columns), stored sparsely: only pairs inside the gate are kept.

    Attributes:
        kind: the landmark kind.
        shape: (T, M) number of tracks and measurements.
        rows: (K,) track index of every gated pair, sorted by (row, column).
        cols: (K,) measurement index of every gated pair.
        pair_distance: (K,) d_PO / d_DL (dimensionless) or d_PL (metres), finite.
        pair_residual: (K,) the SPRT's normalised residual r (= the distance for PO and DL,
            d_PL / σ_lat for PL; NaN if σ_lat is unknown).
        pair_swapped: (K,) DL only: True where track start ↔ measurement end; False otherwise.
    """

    kind: Kind
    shape: tuple[int, int]
    rows: IntArray
    cols: IntArray
    pair_distance: FloatArray
    pair_residual: FloatArray
    pair_swapped: BoolArray

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def _dense(self, values: NDArray[np.generic], fill: object) -> NDArray[np.generic]:
        out = np.full(self.shape, fill, dtype=values.dtype)
        out[self.rows, self.cols] = values
        return out

    @property
    def distance(self) -> FloatArray:
        """(T, M) distances, ∞ outside the gate."""
        return self._dense(self.pair_distance, np.inf)  # type: ignore[return-value]

    @property
    def residual(self) -> FloatArray:
        """(T, M) normalised residuals r, ∞ outside the gate."""
        return self._dense(self.pair_residual, np.inf)  # type: ignore[return-value]

    @property
    def swapped(self) -> BoolArray:
        """(T, M) DL pairing (True = crossed), False outside the gate and for PO/PL."""
        return self._dense(self.pair_swapped, False)  # type: ignore[return-value]

    def subset(self, track_mask: ArrayLike, meas_mask: ArrayLike) -> CostResult:
        """The pairs whose track and measurement are both selected, re-indexed to the
        selected rows/columns (in their original order).

        Args:
            track_mask: (T,) bool.
            meas_mask: (M,) bool.
        """
        tm = np.asarray(track_mask, dtype=bool)
        mm = np.asarray(meas_mask, dtype=bool)
        keep = tm[self.rows] & mm[self.cols]
        new_r = np.cumsum(tm) - 1
        new_c = np.cumsum(mm) - 1
        return replace(
            self,
            shape=(int(tm.sum()), int(mm.sum())),
            rows=new_r[self.rows[keep]],
            cols=new_c[self.cols[keep]],
            pair_distance=self.pair_distance[keep],
            pair_residual=self.pair_residual[keep],
            pair_swapped=self.pair_swapped[keep],
        )


def _rect_ok(v: FloatArray, assoc: AssociationConfig) -> BoolArray:
    return in_rectangular_gate(v, assoc.rect_lx_m, assoc.rect_ly_m)


def pair_costs(
    tracks: LandmarkTable,
    meas: LandmarkTable,
    track_idx: ArrayLike,
    meas_idx: ArrayLike,
    assoc: AssociationConfig,
) -> CostResult:
    """Distances and gates for explicit candidate pairs (no spatial index).

    Args:
        tracks, meas: tables of the same kind, same frame, with covariances (no NaN).
        track_idx, meas_idx: (K,) candidate pairs.
        assoc: gate type, P_G, rectangle, covariance mode, PL gate.

    Returns:
        A :class:`CostResult` holding the candidate pairs that pass the gate.
    """
    if tracks.kind is not meas.kind:
        raise MapError(f"cannot compare {tracks.kind.value} tracks with {meas.kind.value} data")
    kind = tracks.kind
    ti = np.asarray(track_idx, dtype=np.int64).reshape(-1)
    mi = np.asarray(meas_idx, dtype=np.int64).reshape(-1)
    mode = assoc.covariance
    swapped = np.zeros(ti.size, dtype=bool)
    if kind is Kind.PO:
        pt, pm = tracks.xy[tracks.offsets[ti]], meas.xy[meas.offsets[mi]]
        ct, cm = tracks.cov[tracks.offsets[ti]], meas.cov[meas.offsets[mi]]
        d2 = po_distance_sq(pt, pm, ct, cm, mode)
        ok = (
            in_elliptic_gate(d2, assoc.gamma)
            if assoc.gate is GateType.ELLIPTIC
            else _rect_ok(pt - pm, assoc)
        )
        dist = np.sqrt(d2)
        res = dist
    elif kind is Kind.DL:
        et, em = tracks.ends[ti], meas.ends[mi]
        d2, swapped = dl_distance_sq(et, em, tracks.ends_cov[ti], meas.ends_cov[mi], mode)
        if assoc.gate is GateType.ELLIPTIC:
            ok = in_elliptic_gate(d2, assoc.gamma)
        else:
            em_paired = np.where(swapped[:, None, None], em[:, ::-1], em)
            ok = np.asarray(_rect_ok(et - em_paired, assoc).all(axis=1), dtype=np.bool_)
        dist = np.sqrt(d2)
        res = dist
    else:
        pl = pl_distances(tracks, meas, ti, mi, mode)
        dist, res = pl.distance_m, pl.residual
        ok = dist <= assoc.pl_gate_m
    ok = np.asarray(ok, dtype=bool) & np.isfinite(dist)
    order = np.lexsort((mi[ok], ti[ok]))
    return CostResult(
        kind=kind,
        shape=(len(tracks), len(meas)),
        rows=ti[ok][order],
        cols=mi[ok][order],
        pair_distance=np.asarray(dist[ok][order], dtype=np.float64),
        pair_residual=np.asarray(res[ok][order], dtype=np.float64),
        pair_swapped=np.asarray(swapped[ok][order], dtype=np.bool_),
    )


def _point_candidates(
    tracks: LandmarkTable, meas: LandmarkTable, assoc: AssociationConfig
) -> tuple[IntArray, IntArray]:
    """Pairs whose anchors (point / line midpoint) are close enough to possibly pass the gate.

    For the elliptic gate, d² ≤ γ implies |v| ≤ sqrt(γ λ_max(S)) for a point, and for a line
    the midpoint moves by at most sqrt(γ λ_max) (mean of the two end residuals, bounded in the
    mean square), so a per-track search radius sqrt(γ (λ_t + max λ_m)) loses no pair.
    """
    at, am = tracks.anchor, meas.anchor
    if assoc.gate is GateType.ELLIPTIC:
        lam_t = largest_eigenvalue(tracks.cov)
        lam_t = np.maximum.reduceat(lam_t, tracks.offsets[:-1]) if len(tracks) else lam_t
        lam_m = 0.0
        if assoc.covariance is CovarianceMode.INNOVATION and meas.cov.shape[0]:
            lam_m = float(np.max(largest_eigenvalue(meas.cov)))
        radius = np.sqrt(assoc.gamma * (lam_t + lam_m))
    else:
        radius = np.full(len(tracks), math.hypot(assoc.rect_lx_m, assoc.rect_ly_m))
    radius = radius * (1.0 + 1e-9) + 1e-9
    if not np.all(np.isfinite(radius)):
        raise MapError(f"{tracks.kind.value} tracks: non-finite covariance")
    tree_t, tree_m = cKDTree(at), cKDTree(am)
    sdm = tree_t.sparse_distance_matrix(tree_m, float(radius.max()), output_type="ndarray")
    i = np.asarray(sdm["i"], dtype=np.int64)
    j = np.asarray(sdm["j"], dtype=np.int64)
    keep = np.asarray(sdm["v"]) <= radius[i]
    return i[keep], j[keep]


#: Candidate polylines are those within this multiple of the PL gate of each other.
PL_CANDIDATE_FACTOR = 2.0


def polyline_candidates(
    tracks: LandmarkTable, meas: LandmarkTable, assoc: AssociationConfig
) -> tuple[IntArray, IntArray]:
    """Pairs (track row, measurement row) of polylines within ``PL_CANDIDATE_FACTOR`` · PL gate
    of each other (STR-tree on the measurements).

    d_PL is a mean separation; for two clipped lines of lengths L_t ≤ L_m whose minimum
    distance is δ the area is at least about δ·L_t, so d_PL ≳ 2δ L_t / (L_t + L_m). With the
    factor 2 no pair with d_PL ≤ gate is lost unless one line is over three times as long as the
    other *within the overlap*.
    """
    gt, gm = PolylineSet.of(tracks).geoms, PolylineSet.of(meas).geoms
    tree = shapely.STRtree(gm)
    qi, qj = tree.query(gt, predicate="dwithin", distance=PL_CANDIDATE_FACTOR * assoc.pl_gate_m)
    return np.asarray(qi, dtype=np.int64), np.asarray(qj, dtype=np.int64)


def cost_matrix(
    tracks: LandmarkTable,
    meas: LandmarkTable,
    assoc: AssociationConfig,
    *,
    all_pairs: bool = False,
) -> CostResult:
    """The gated cost matrix between two tables of one kind (spec §6.3).

    Candidate pairs come from a spatial index — a k-d tree on the anchors (PO, DL) with a
    per-track radius that provably keeps every pair inside the elliptic or rectangular gate, or
    an STR-tree on the polylines (PL, see ``PL_CANDIDATE_FACTOR``) — so large tables are not
    compared all against all. Distances are then computed for the candidates only.

    Args:
        tracks: the rows, e.g. tracks (TFM) or map A (comparison), with covariances.
        meas: the columns, e.g. measurements or map B, same kind and frame, with covariances.
        assoc: gate type, P_G, rectangle, covariance mode, PL gate.
        all_pairs: evaluate every pair instead of using the index (for tests and baselines).

    Returns:
        The sparse :class:`CostResult`; ``.distance`` gives the dense (T, M) matrix with ∞
        outside the gate.

    Raises:
        MapError: kinds differ, or a covariance is unknown (NaN) or not finite.
    """
    if tracks.kind is not meas.kind:
        raise MapError(f"cannot compare {tracks.kind.value} tracks with {meas.kind.value} data")
    _require_cov(tracks, "tracks")
    _require_cov(meas, "measurements")
    nt, nm = len(tracks), len(meas)
    if nt == 0 or nm == 0:
        ti = mi = np.zeros(0, dtype=np.int64)
    elif all_pairs:
        ti = np.repeat(np.arange(nt, dtype=np.int64), nm)
        mi = np.tile(np.arange(nm, dtype=np.int64), nt)
    elif tracks.kind is Kind.PL:
        ti, mi = polyline_candidates(tracks, meas, assoc)
    else:
        ti, mi = _point_candidates(tracks, meas, assoc)
    return pair_costs(tracks, meas, ti, mi, assoc)
