"""One-to-one association on a cost matrix (spec §6.3).

* :func:`greedy_pairs` — greedy nearest neighbour: repeatedly take the globally smallest finite
  cost and remove its row and column. Ties are broken by (row, column), so the result is unique.
* :func:`optimal_pairs` — the assignment with the most pairs and, among those, the least total
  cost (Hungarian / Jonker–Volgenant via ``scipy.optimize.linear_sum_assignment``), solved per
  connected component of the sparse candidate graph.

Both take the finite entries as sparse triplets (rows, cols, cost) and return index pairs;
``greedy_assignment`` / ``optimal_assignment`` take a dense matrix with ∞ for "not allowed".
:func:`associate` runs either on a :class:`~lbl.distances.CostResult`.

The greedy matching is vectorised: entries are ranked once by (cost, row, col); in each round
every entry that is the best-ranked remaining one in both its row and its column ("locally
dominant") is accepted at once, and the rows and columns it used are removed. A locally dominant
entry is exactly what sequential greedy would pick, because no better-ranked entry is left to
claim its row or column; so the rounds reproduce the sequential greedy matching. Long chains of
ever-better entries need many rounds; after ``max_rounds`` the rest is finished sequentially
over the sorted remaining entries.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.optimize import linear_sum_assignment
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from lbl.distances import BoolArray, CostResult
from lbl.landmarks import FloatArray, IntArray

__all__ = [
    "Association",
    "associate",
    "greedy_assignment",
    "greedy_pairs",
    "optimal_assignment",
    "optimal_pairs",
]


def _triplets(
    rows: ArrayLike, cols: ArrayLike, cost: ArrayLike
) -> tuple[IntArray, IntArray, FloatArray]:
    r = np.asarray(rows, dtype=np.int64).reshape(-1)
    c = np.asarray(cols, dtype=np.int64).reshape(-1)
    v = np.asarray(cost, dtype=np.float64).reshape(-1)
    if not r.shape == c.shape == v.shape:
        raise ValueError("rows, cols and cost must have the same length")
    keep = np.isfinite(v)
    return r[keep], c[keep], v[keep]


def _sorted_out(r: IntArray, c: IntArray) -> tuple[IntArray, IntArray]:
    order = np.argsort(r, kind="stable")
    return r[order], c[order]


def _is_first(keys: IntArray, size: int) -> BoolArray:
    """For entries in rank order, True where an entry is the first with its key."""
    first = np.full(size, keys.size, dtype=np.int64)
    np.minimum.at(first, keys, np.arange(keys.size, dtype=np.int64))
    return np.asarray(first[keys] == np.arange(keys.size), dtype=np.bool_)


def greedy_pairs(
    rows: ArrayLike,
    cols: ArrayLike,
    cost: ArrayLike,
    *,
    max_rounds: int = 64,
    sequential_max: int | None = None,
) -> tuple[IntArray, IntArray]:
    """Greedy nearest-neighbour matching on sparse candidate entries.

    Args:
        rows: (K,) row index of every candidate entry.
        cols: (K,) column index of every candidate entry.
        cost: (K,) costs; non-finite entries are ignored. Duplicated (row, col) entries are
            allowed (the cheaper one counts).
        max_rounds: vectorised rounds before the rest is finished sequentially.
        sequential_max: with at most this many finite entries the matching is done
            sequentially from the start (default :data:`SEQUENTIAL_MAX`; the result is the
            same, it is only faster on small problems).

    Returns:
        ``(r, c)``: matched row and column indices, sorted by row; no row or column twice.

    >>> greedy_pairs([0, 0, 1], [0, 1, 0], [1.0, 2.0, 1.5])
    (array([0]), array([0]))
    """
    r, c, v = _triplets(rows, cols, cost)
    if r.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    order = np.lexsort((c, r, v))
    r, c = r[order], c[order]
    if r.size <= (SEQUENTIAL_MAX if sequential_max is None else sequential_max):
        return _sorted_out(*_sequential(r, c))
    nr, nc = int(r.max()) + 1, int(c.max()) + 1
    out_r: list[IntArray] = []
    out_c: list[IntArray] = []
    for _ in range(max_rounds):
        if r.size == 0:
            break
        dom = _is_first(r, nr) & _is_first(c, nc)
        out_r.append(r[dom])
        out_c.append(c[dom])
        used_r = np.zeros(nr, dtype=bool)
        used_c = np.zeros(nc, dtype=bool)
        used_r[r[dom]] = True
        used_c[c[dom]] = True
        alive = ~(used_r[r] | used_c[c])
        r, c = r[alive], c[alive]
    if r.size:
        tail_r, tail_c = _sequential(r, c)
        out_r.append(tail_r)
        out_c.append(tail_c)
    return _sorted_out(np.concatenate(out_r), np.concatenate(out_c))


#: Up to this many candidate entries greedy matching walks them sequentially (cheaper than the
#: vectorised rounds on small problems; the result is the same).
SEQUENTIAL_MAX = 256


def _sequential(r: IntArray, c: IntArray) -> tuple[IntArray, IntArray]:
    """Sequential greedy over entries already in rank order: take every entry whose row and
    column are both still free."""
    used_r: set[int] = set()
    used_c: set[int] = set()
    out_r: list[int] = []
    out_c: list[int] = []
    for i, j in zip(r.tolist(), c.tolist(), strict=True):
        if i not in used_r and j not in used_c:
            used_r.add(i)
            used_c.add(j)
            out_r.append(i)
            out_c.append(j)
    return np.asarray(out_r, dtype=np.int64), np.asarray(out_c, dtype=np.int64)


def greedy_assignment(cost: ArrayLike) -> tuple[IntArray, IntArray]:
    """Greedy nearest neighbour on a dense (R, C) matrix; ∞/NaN entries are not allowed.

    >>> greedy_assignment([[1.0, 2.0], [1.5, np.inf]])
    (array([0]), array([0]))
    """
    m = np.asarray(cost, dtype=np.float64)
    if m.ndim != 2:
        raise ValueError("cost must be a 2-D matrix")
    r, c = np.nonzero(np.isfinite(m))
    return greedy_pairs(r, c, m[r, c])


def _lsa_dense(m: FloatArray) -> tuple[IntArray, IntArray]:
    """Max-cardinality, then min-cost assignment of a dense matrix with ∞ = forbidden."""
    finite = np.isfinite(m)
    if not finite.any():
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    span = float(np.max(m[finite]) - min(0.0, float(np.min(m[finite]))))
    # one forbidden entry must cost more than any set of finite ones
    big = (span + 1.0) * (min(m.shape) + 1)
    work = np.where(finite, m, big)
    r, c = linear_sum_assignment(work)
    ok = finite[r, c]
    return np.asarray(r[ok], dtype=np.int64), np.asarray(c[ok], dtype=np.int64)


def optimal_pairs(rows: ArrayLike, cols: ArrayLike, cost: ArrayLike) -> tuple[IntArray, IntArray]:
    """Optimal assignment on sparse candidate entries.

    Maximises the number of pairs first and minimises their total cost second (forbidden
    entries get a cost larger than any finite assignment and are dropped afterwards). The
    candidate graph is split into connected components, each solved densely, so large sparse
    problems stay cheap.

    Args:
        rows, cols, cost: (K,) candidate entries as in :func:`greedy_pairs`.

    Returns:
        ``(r, c)`` sorted by row.

    >>> optimal_pairs([0, 0, 1], [0, 1, 0], [1.0, 2.0, 1.5])
    (array([0, 1]), array([1, 0]))
    """
    r, c, v = _triplets(rows, cols, cost)
    if r.size == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    # dedupe (row, col): keep the cheapest
    order = np.lexsort((v, c, r))
    r, c, v = r[order], c[order], v[order]
    first = np.ones(r.size, dtype=bool)
    first[1:] = (r[1:] != r[:-1]) | (c[1:] != c[:-1])
    r, c, v = r[first], c[first], v[first]
    ur, ri = np.unique(r, return_inverse=True)
    uc, ci = np.unique(c, return_inverse=True)
    nr, nc = ur.size, uc.size
    graph = coo_matrix((np.ones(r.size), (ri, ci + nr)), shape=(nr + nc, nr + nc))
    _n, label = connected_components(graph, directed=False)
    comp = label[ri]
    out_r: list[IntArray] = []
    out_c: list[IntArray] = []
    by_comp = np.argsort(comp, kind="stable")
    bounds = np.flatnonzero(np.diff(comp[by_comp])) + 1
    for idx in np.split(by_comp, bounds):
        lr, lri = np.unique(ri[idx], return_inverse=True)
        lc, lci = np.unique(ci[idx], return_inverse=True)
        if lr.size == 1 or lc.size == 1:
            best = int(np.argmin(v[idx]))
            out_r.append(lr[[lri[best]]])
            out_c.append(lc[[lci[best]]])
            continue
        dense = np.full((lr.size, lc.size), np.inf)
        dense[lri, lci] = v[idx]
        a, b = _lsa_dense(dense)
        out_r.append(lr[a])
        out_c.append(lc[b])
    return _sorted_out(ur[np.concatenate(out_r)], uc[np.concatenate(out_c)])


def optimal_assignment(cost: ArrayLike) -> tuple[IntArray, IntArray]:
    """Optimal assignment on a dense (R, C) matrix; ∞/NaN entries are not allowed.

    >>> optimal_assignment([[1.0, 2.0], [1.5, np.inf]])
    (array([0, 1]), array([1, 0]))
    """
    m = np.asarray(cost, dtype=np.float64)
    if m.ndim != 2:
        raise ValueError("cost must be a 2-D matrix")
    r, c = np.nonzero(np.isfinite(m))
    return optimal_pairs(r, c, m[r, c])


@dataclass(frozen=True, eq=False)
class Association:
    """The result of one-to-one association on a :class:`~lbl.distances.CostResult`.

    Attributes:
        track_idx: (A,) matched rows (tracks / map A), sorted.
        meas_idx: (A,) matched columns (measurements / map B).
        distance: (A,) their distances.
        residual: (A,) their normalised residuals r.
        swapped: (A,) DL pairing of each match (True = track start ↔ measurement end).
        unmatched_tracks: rows without a partner, sorted.
        unmatched_meas: columns without a partner, sorted.
    """

    track_idx: IntArray
    meas_idx: IntArray
    distance: FloatArray
    residual: FloatArray
    swapped: BoolArray
    unmatched_tracks: IntArray
    unmatched_meas: IntArray

    def __len__(self) -> int:
        return int(self.track_idx.shape[0])


def associate(result: CostResult, *, optimal: bool = False) -> Association:
    """Match rows to columns of a cost result one-to-one (greedy by default).

    Args:
        result: the gated cost matrix.
        optimal: use :func:`optimal_pairs` instead of :func:`greedy_pairs`.

    Returns:
        The :class:`Association` with the matched pairs' distances, residuals and DL pairing.
    """
    solve = optimal_pairs if optimal else greedy_pairs
    r, c = solve(result.rows, result.cols, result.pair_distance)
    # look the matched entries up in the (row, col)-sorted triplets
    nc = max(result.shape[1], 1)
    key = result.rows * nc + result.cols
    pos = np.searchsorted(key, r * nc + c)
    t_used = np.zeros(result.shape[0], dtype=bool)
    m_used = np.zeros(result.shape[1], dtype=bool)
    t_used[r] = True
    m_used[c] = True
    return Association(
        track_idx=r,
        meas_idx=c,
        distance=result.pair_distance[pos],
        residual=result.pair_residual[pos],
        swapped=result.pair_swapped[pos],
        unmatched_tracks=np.flatnonzero(~t_used).astype(np.int64),
        unmatched_meas=np.flatnonzero(~m_used).astype(np.int64),
    )
