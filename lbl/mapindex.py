"""A spatial index of a landmark map for window queries (spec §6.7, §7 step 3).

Every landmark is indexed through *items*: the point of a PO, the midpoint of a DL, the midpoint of
every segment of a PL; each item carries its extent (0, half the dash, half the segment). One
k-d tree per kind (scipy's ``cKDTree``) over the items answers "which landmarks come within r of
c": candidates within r + the largest extent, then the exact point-to-segment distance.

:meth:`MapIndex.section` cuts the map section the particle filter needs at one step as plain
arrays per kind (:class:`MapSection`): points, dash ends and — for polylines — only the segments
inside the window, each marked with whether it is the first or the last segment of its polyline
(so that "the observation's vertex falls on the map line" keeps its meaning on a window).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from lbl.errors import MapError
from lbl.frames import FloatArray
from lbl.landmarks import IntArray, Kind, LandmarkMap, LandmarkTable

BoolArray = NDArray[np.bool_]

__all__ = ["MapIndex", "MapSection", "SegmentTree", "segment_distance"]

#: Covariance used where a map gives none (ground-truth maps often do not), σ in metres.
DEFAULT_MAP_SIGMA_M = 0.1


def segment_distance(q: ArrayLike, a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Euclidean distance of points to segments, broadcasting.

    Args:
        q: (..., 2) points, metres.
        a, b: (..., 2) segment ends, metres (a == b is a point).

    Returns:
        (...) distances, metres.

    >>> float(segment_distance([1.0, 1.0], [0.0, 0.0], [2.0, 0.0]))
    1.0
    """
    from lbl.kernels import segment_distances  # compiled on first use

    arrays = [np.asarray(v, dtype=np.float64) for v in (q, a, b)]
    shape = np.broadcast_shapes(*(v.shape for v in arrays))
    # Own copies where broadcasting is needed: numba reads the flags of what it is given, and
    # NumPy ≥ 2.4 warns when the writeable flag of a broadcast view is read.
    flat = [
        np.ascontiguousarray(
            v if v.shape == shape else np.array(np.broadcast_to(v, shape))
        ).reshape(-1, 2)
        for v in arrays
    ]
    return np.asarray(segment_distances(*flat), dtype=np.float64).reshape(shape[:-1])


@dataclass(frozen=True, eq=False)
class SegmentTree:
    """Segments a–b (points where a == b) with a k-d tree over their midpoints, for "which come
    within r of these points" queries.

    Attributes:
        a, b: (M, 2) segment ends, metres.
        tree: the k-d tree over the midpoints (None without segments).
        max_extent: half the longest segment, metres.
    """

    a: FloatArray
    b: FloatArray
    tree: cKDTree | None
    max_extent: float

    @classmethod
    def of(cls, a: FloatArray, b: FloatArray) -> SegmentTree:
        """The tree of segments a–b, (M, 2) each."""
        if a.shape[0] == 0:
            return cls(a, b, None, 0.0)
        ext = 0.5 * np.hypot(*(b - a).T)
        return cls(a, b, cKDTree(0.5 * (a + b)), float(ext.max()))

    def pairs(self, q: FloatArray, radius: FloatArray) -> tuple[IntArray, IntArray]:
        """Pairs (i, j) with distance(q_i, segment j) ≤ radius_i, sorted by (i, j).

        Args:
            q: (N, 2) query points, metres.
            radius: (N,) radii, metres.
        """
        from lbl.kernels import segment_distances  # compiled on first use

        none = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        if self.tree is None or q.shape[0] == 0:
            return none
        lists = self.tree.query_ball_point(q, radius + self.max_extent, return_sorted=True)
        counts = np.fromiter((len(x) for x in lists), dtype=np.int64, count=len(lists))
        if counts.sum() == 0:
            return none
        qi = np.repeat(np.arange(q.shape[0], dtype=np.int64), counts)  # sorted by (i, j)
        mj = np.concatenate([np.asarray(x, dtype=np.int64) for x in lists if x])
        keep = segment_distances(q[qi], self.a[mj], self.b[mj]) <= radius[qi]
        return qi[keep], mj[keep]


@dataclass(frozen=True, eq=False)
class MapSection:
    """The map landmarks of one window as arrays per kind, ENU metres.

    Attributes:
        rows: per kind, (M_k,) row index of every selected landmark in the map's table.
        po_xy: (M_PO, 2) pole positions; ``po_cov`` (M_PO, 2, 2) their covariances.
        dl_ends: (M_DL, 2, 2) dash ends; ``dl_cov`` (M_DL, 2, 2, 2) their covariances.
        seg_a, seg_b: (S, 2) ends of the polyline segments inside the window.
        seg_cov: (S, 2, 2) mean covariance of each segment's two vertices.
        seg_line: (S,) index into ``rows[Kind.PL]`` of the polyline each segment belongs to.
        seg_first, seg_last: (S,) whether the segment is its polyline's first / last one.
    """

    rows: dict[Kind, IntArray]
    po_xy: FloatArray
    po_cov: FloatArray
    dl_ends: FloatArray
    dl_cov: FloatArray
    seg_a: FloatArray
    seg_b: FloatArray
    seg_cov: FloatArray
    seg_line: IntArray
    seg_first: BoolArray
    seg_last: BoolArray

    def __len__(self) -> int:
        return sum(int(r.size) for r in self.rows.values())

    @property
    def empty(self) -> bool:
        """Whether the window holds no landmark at all."""
        return len(self) == 0

    @cached_property
    def po_tree(self) -> SegmentTree:
        """The poles as a :class:`SegmentTree` (built once, on first use)."""
        return SegmentTree.of(self.po_xy, self.po_xy)

    @cached_property
    def dl_tree(self) -> SegmentTree:
        """The dashes as segments between their ends."""
        return SegmentTree.of(self.dl_ends[:, 0], self.dl_ends[:, 1])

    @cached_property
    def pl_tree(self) -> SegmentTree:
        """The polyline segments of the window."""
        return SegmentTree.of(self.seg_a, self.seg_b)

    def counts(self) -> dict[str, int]:
        """Landmarks per kind in the window."""
        return {k.value: int(r.size) for k, r in self.rows.items()}


@dataclass(frozen=True, eq=False)
class _KindIndex:
    tree: cKDTree | None
    item_row: IntArray  # (I,) landmark row of every item
    item_a: FloatArray  # (I, 2) item as a segment a–b (a == b for points)
    item_b: FloatArray
    max_extent: float


class MapIndex:
    """Window queries on a :class:`LandmarkMap` (built once, queried once per PLM step).

    Args:
        lmap: the map, in ENU of its origin.
        default_sigma_m: σ (metres) for vertices whose covariance the map does not give.

    Raises:
        MapError: non-finite coordinates or a non-positive default σ.
    """

    def __init__(self, lmap: LandmarkMap, default_sigma_m: float = DEFAULT_MAP_SIGMA_M) -> None:
        if not default_sigma_m > 0.0:
            raise MapError(f"default map σ must be > 0, got {default_sigma_m}")
        self.map = lmap
        self.tables: dict[Kind, LandmarkTable] = {}
        self._index: dict[Kind, _KindIndex] = {}
        for kind in Kind:
            table = lmap[kind]
            if not np.all(np.isfinite(table.xy)):
                raise MapError(f"map {kind.value} landmarks have non-finite coordinates")
            cov = np.array(table.cov, dtype=np.float64)
            bad = ~np.isfinite(cov).all(axis=(1, 2))
            cov[bad] = default_sigma_m**2 * np.eye(2)
            self.tables[kind] = table.with_vertices(table.xy, cov)
            self._index[kind] = self._build(self.tables[kind])
        # the per-landmark arrays a section takes its rows of (built once, not at every step)
        po, dl = self.tables[Kind.PO], self.tables[Kind.DL]
        self._po_xy, self._po_cov = po.xy[po.offsets[:-1]], po.cov[po.offsets[:-1]]
        self._dl_ends, self._dl_ends_cov = dl.ends, dl.ends_cov

    @staticmethod
    def _build(table: LandmarkTable) -> _KindIndex:
        if table.kind is Kind.PL:
            row = table.row_of_vertex
            same = row[:-1] == row[1:] if row.size > 1 else np.zeros(0, dtype=bool)
            a, b = table.xy[:-1][same], table.xy[1:][same]
            item_row = row[:-1][same] if row.size > 1 else np.zeros(0, dtype=np.int64)
        elif table.kind is Kind.DL:
            a, b = table.ends[:, 0], table.ends[:, 1]
            item_row = np.arange(len(table), dtype=np.int64)
        else:
            a = b = table.xy
            item_row = np.arange(len(table), dtype=np.int64)
        a = np.asarray(a, dtype=np.float64).reshape(-1, 2)
        b = np.asarray(b, dtype=np.float64).reshape(-1, 2)
        half = 0.5 * np.hypot(*(b - a).T) if a.size else np.zeros(0)
        tree = cKDTree(0.5 * (a + b)) if a.shape[0] else None
        ext = float(half.max()) if half.size else 0.0
        return _KindIndex(tree, item_row.astype(np.int64), a, b, ext)

    def __len__(self) -> int:
        return len(self.map)

    def _items_within(self, kind: Kind, center: FloatArray, radius: float) -> IntArray:
        idx = self._index[kind]
        if idx.tree is None:
            return np.zeros(0, dtype=np.int64)
        from lbl.kernels import segment_distances  # compiled on first use

        cand = np.asarray(
            idx.tree.query_ball_point(center, radius + idx.max_extent), dtype=np.int64
        )
        if cand.size == 0:
            return cand
        q = np.empty((cand.size, 2))
        q[:] = center
        d = segment_distances(q, idx.item_a[cand], idx.item_b[cand])
        return np.sort(cand[d <= radius])

    def query_radius(self, center_xy: ArrayLike, radius: float) -> dict[Kind, IntArray]:
        """Rows of every landmark that comes within ``radius`` of a point.

        Args:
            center_xy: (2,) ENU position, metres.
            radius: metres.

        Returns:
            Per kind, the sorted (M_k,) int64 rows into the map's table.
        """
        c = np.asarray(center_xy, dtype=np.float64).reshape(2)
        out: dict[Kind, IntArray] = {}
        for kind in Kind:
            items = self._items_within(kind, c, float(radius))
            out[kind] = np.unique(self._index[kind].item_row[items]).astype(np.int64)
        return out

    def section(self, center_xy: ArrayLike, radius: float) -> MapSection:
        """The map section within ``radius`` of ``center_xy`` as arrays (one index query).

        Polylines contribute only their segments that come within the radius.

        Args:
            center_xy: (2,) ENU position, metres.
            radius: metres.
        """
        c = np.asarray(center_xy, dtype=np.float64).reshape(2)
        r = float(radius)
        rows: dict[Kind, IntArray] = {}
        for kind in (Kind.PO, Kind.DL):
            items = self._items_within(kind, c, r)
            rows[kind] = self._index[kind].item_row[items]
        po_rows, dl_rows = rows[Kind.PO], rows[Kind.DL]
        seg = self._items_within(Kind.PL, c, r)
        pl = self.tables[Kind.PL]
        pidx = self._index[Kind.PL]
        seg_row = pidx.item_row[seg]
        pl_rows, seg_line = np.unique(seg_row, return_inverse=True)
        rows[Kind.PL] = pl_rows.astype(np.int64)
        # segment k of row i starts at vertex offsets[i] + (k - first item of row i)
        first_item = np.searchsorted(pidx.item_row, seg_row)
        vertex = pl.offsets[seg_row] + (seg - first_item)
        last_vertex = pl.offsets[seg_row + 1] - 1
        return MapSection(
            rows={k: rows[k].astype(np.int64) for k in Kind},
            po_xy=self._po_xy[po_rows],
            po_cov=self._po_cov[po_rows],
            dl_ends=self._dl_ends[dl_rows],
            dl_cov=self._dl_ends_cov[dl_rows],
            seg_a=pidx.item_a[seg],
            seg_b=pidx.item_b[seg],
            seg_cov=0.5 * (pl.cov[vertex] + pl.cov[vertex + 1]),
            seg_line=seg_line.astype(np.int64).reshape(-1),
            seg_first=np.asarray(vertex == pl.offsets[seg_row], dtype=bool),
            seg_last=np.asarray(vertex + 1 == last_vertex, dtype=bool),
        )

    def polyline(self, row: int) -> FloatArray:
        """(n, 2) vertices of map polyline ``row``, ENU metres."""
        return self.tables[Kind.PL].vertices(row)
