"""A spatial index of a landmark map for window queries (spec §6.7, §7 step 3).

Every landmark is indexed through *items*: the point of a PO, the dash of a DL, every segment of
a PL. One uniform grid per kind (cells of ``GRID_CELL_M``, each listing the items whose bounding
box meets it) answers "which landmarks come within r of c": the items of the cells the circle's
box meets, then the exact point-to-segment distance, compiled (:func:`lbl.kernels.grid_query`).

:meth:`MapIndex.section` cuts the map section the particle filter needs at one step as plain
arrays per kind (:class:`MapSection`): points, dash ends and — for polylines — only the segments
inside the window, each marked with whether it is the first or the last segment of its polyline
(so that "the observation's vertex falls on the map line" keeps its meaning on a window).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from lbl.errors import MapError
from lbl.frames import FloatArray
from lbl.landmarks import IntArray, Kind, LandmarkMap, LandmarkTable

BoolArray = NDArray[np.bool_]

__all__ = ["MapIndex", "MapSection", "segment_distance"]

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

    def counts(self) -> dict[str, int]:
        """Landmarks per kind in the window."""
        return {k.value: int(r.size) for k, r in self.rows.items()}


def _rows(a: FloatArray, idx: IntArray) -> FloatArray:
    """``a[idx]``: the rows ``idx`` (M,) of an (N, …) array, as a new C-contiguous array
    (:func:`numpy.take` copies whole rows, several times faster than fancy indexing)."""
    return np.take(a, idx, axis=0)


#: Cell size of the map index's grid, metres.
GRID_CELL_M = 16.0


@dataclass(frozen=True, eq=False)
class _Grid:
    """A uniform grid over segments: every cell their bounding boxes meet, as sorted keys
    ix · ny + iy with the runs of their items (see :func:`lbl.kernels.grid_query`)."""

    keys: IntArray  # (U,) sorted cell keys
    start: IntArray  # (U + 1,) item runs
    items: IntArray  # (K,) item of every (cell, item) entry
    origin: FloatArray  # (2,) lower-left corner, metres
    shape: IntArray  # (2,) nx, ny

    @classmethod
    def of(cls, a: FloatArray, b: FloatArray, cell: float = GRID_CELL_M) -> _Grid:
        """The grid of segments a–b, (M, 2) each (M ≥ 1)."""
        lo, hi = np.minimum(a, b), np.maximum(a, b)
        origin = lo.min(axis=0)
        i0 = np.floor((lo - origin) / cell).astype(np.int64)
        i1 = np.floor((hi - origin) / cell).astype(np.int64)
        shape = i1.max(axis=0) + 1
        span = i1 - i0 + 1
        counts = span[:, 0] * span[:, 1]
        item = np.repeat(np.arange(a.shape[0], dtype=np.int64), counts)
        local = np.arange(item.size) - np.repeat(np.cumsum(counts) - counts, counts)
        ix = i0[item, 0] + local // span[item, 1]
        iy = i0[item, 1] + local % span[item, 1]
        key = ix * shape[1] + iy
        order = np.argsort(key, kind="stable")
        keys, first = np.unique(key[order], return_index=True)
        start = np.append(first, order.size).astype(np.int64)
        return cls(keys.astype(np.int64), start, item[order], origin, shape.astype(np.int64))


@dataclass(frozen=True, eq=False)
class _KindIndex:
    grid: _Grid | None
    item_row: IntArray  # (I,) landmark row of every item
    item_a: FloatArray  # (I, 2) item as a segment a–b (a == b for points)
    item_b: FloatArray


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
        # per PL item (segment): its covariance and whether it starts / ends its polyline
        pl, pidx = self.tables[Kind.PL], self._index[Kind.PL]
        first_item = np.searchsorted(pidx.item_row, pidx.item_row)
        vertex = pl.offsets[pidx.item_row] + (np.arange(pidx.item_row.size) - first_item)
        self._seg_cov = 0.5 * (pl.cov[vertex] + pl.cov[vertex + 1])
        self._seg_first = np.asarray(vertex == pl.offsets[pidx.item_row], dtype=bool)
        self._seg_last = np.asarray(vertex + 2 == pl.offsets[pidx.item_row + 1], dtype=bool)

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
        # own writable C copies: the window query then compiles for one array type, whatever
        # the tables were read from (read-only arrays of a file, strided views of dash ends)
        a = np.array(a, dtype=np.float64).reshape(-1, 2)
        b = np.array(b, dtype=np.float64).reshape(-1, 2)
        grid = _Grid.of(a, b) if a.shape[0] else None
        return _KindIndex(grid, item_row.astype(np.int64), a, b)

    def __len__(self) -> int:
        return len(self.map)

    def _items_within(self, kind: Kind, center: FloatArray, radius: float) -> IntArray:
        idx = self._index[kind]
        if idx.grid is None:
            return np.zeros(0, dtype=np.int64)
        from lbl.kernels import grid_query  # compiled on first use

        g = idx.grid
        return np.asarray(
            grid_query(
                g.keys, g.start, g.items, g.origin, GRID_CELL_M, g.shape, idx.item_a,
                idx.item_b, float(center[0]), float(center[1]), float(radius),
            ),
            dtype=np.int64,
        )  # fmt: skip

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
        pidx = self._index[Kind.PL]
        seg_row = pidx.item_row[seg]  # non-decreasing: items are numbered line by line
        new = np.ones(seg.size, dtype=bool)
        new[1:] = seg_row[1:] != seg_row[:-1]
        rows[Kind.PL] = seg_row[new]
        return MapSection(
            rows=rows,
            po_xy=_rows(self._po_xy, po_rows),
            po_cov=_rows(self._po_cov, po_rows),
            dl_ends=_rows(self._dl_ends, dl_rows),
            dl_cov=_rows(self._dl_ends_cov, dl_rows),
            seg_a=_rows(pidx.item_a, seg),
            seg_b=_rows(pidx.item_b, seg),
            seg_cov=_rows(self._seg_cov, seg),
            seg_line=np.cumsum(new, dtype=np.int64) - 1,
            seg_first=self._seg_first[seg],
            seg_last=self._seg_last[seg],
        )

    def polyline(self, row: int) -> FloatArray:
        """(n, 2) vertices of map polyline ``row``, ENU metres."""
        return self.tables[Kind.PL].vertices(row)
