"""Greedy nearest-neighbour and optimal one-to-one association (spec §6.3)."""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from lbl.association import (
    associate,
    greedy_assignment,
    greedy_pairs,
    optimal_assignment,
    optimal_pairs,
)
from lbl.config import AssociationConfig
from lbl.distances import cost_matrix
from lbl.landmarks import Kind, Landmark, LandmarkTable


def greedy_reference(m: np.ndarray) -> set[tuple[int, int]]:
    """Sequential greedy on a dense matrix: smallest finite entry first, ties by (row, col)."""
    m = m.copy()
    out: set[tuple[int, int]] = set()
    while np.isfinite(m).any():
        flat = [(m[i, j], i, j) for i, j in zip(*np.nonzero(np.isfinite(m)), strict=True)]
        _, i, j = min(flat)
        out.add((int(i), int(j)))
        m[i, :] = np.inf
        m[:, j] = np.inf
    return out


def optimal_reference(m: np.ndarray) -> tuple[int, float]:
    """(most pairs, least total cost among those) by brute force over all partial matchings."""
    nr, nc = m.shape
    best = (0, 0.0)
    for k in range(1, min(nr, nc) + 1):
        for rows in itertools.combinations(range(nr), k):
            for cols in itertools.permutations(range(nc), k):
                v = m[list(rows), list(cols)]
                if np.isfinite(v).all():
                    cand = (k, float(v.sum()))
                    if cand[0] > best[0] or (cand[0] == best[0] and cand[1] < best[1]):
                        best = cand
    return best


def matrices(max_side: int) -> st.SearchStrategy[np.ndarray]:
    shape = st.tuples(st.integers(0, max_side), st.integers(0, max_side))
    # few distinct values → many ties, which the tie-break must handle
    vals = st.sampled_from([0.5, 1.0, 1.5, 2.0, 3.0, np.inf, np.inf])
    return shape.flatmap(lambda s: arrays(np.float64, s, elements=vals))


def as_set(r: np.ndarray, c: np.ndarray) -> set[tuple[int, int]]:
    return {(int(i), int(j)) for i, j in zip(r, c, strict=True)}


def check_one_to_one(m: np.ndarray, r: np.ndarray, c: np.ndarray) -> None:
    assert len(set(r.tolist())) == r.size
    assert len(set(c.tolist())) == c.size
    if r.size:
        assert np.isfinite(m[r, c]).all()
        assert np.all(np.diff(r) > 0)


@settings(max_examples=300, deadline=None)
@given(matrices(7))
def test_greedy_equals_reference(m: np.ndarray) -> None:
    r, c = greedy_assignment(m)
    check_one_to_one(m, r, c)
    assert as_set(r, c) == greedy_reference(m)


@settings(max_examples=150, deadline=None)
@given(matrices(7), st.integers(1, 3))
def test_greedy_sequential_tail_equals_reference(m: np.ndarray, rounds: int) -> None:
    i, j = np.nonzero(np.isfinite(m))
    # sequential_max=0: the vectorised rounds run even on small matrices
    r, c = greedy_pairs(i, j, m[i, j], max_rounds=rounds, sequential_max=0)
    assert as_set(r, c) == greedy_reference(m)


@settings(max_examples=150, deadline=None)
@given(matrices(7))
def test_greedy_small_path_equals_rounds(m: np.ndarray) -> None:
    i, j = np.nonzero(np.isfinite(m))
    seq = greedy_pairs(i, j, m[i, j], sequential_max=10_000)
    rounds = greedy_pairs(i, j, m[i, j], sequential_max=0)
    for a, b in zip(seq, rounds, strict=True):
        assert a.dtype == np.int64
        assert a.tolist() == b.tolist()


@settings(max_examples=200, deadline=None)
@given(matrices(4))
def test_optimal_equals_brute_force(m: np.ndarray) -> None:
    r, c = optimal_assignment(m)
    check_one_to_one(m, r, c)
    k, cost = optimal_reference(m)
    assert r.size == k
    assert float(m[r, c].sum()) == pytest.approx(cost)


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 10_000))
def test_optimal_matches_scipy_on_dense_random(seed: int) -> None:
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(seed)
    m = rng.uniform(0, 10, (rng.integers(1, 9), rng.integers(1, 9)))
    r, c = optimal_assignment(m)
    rr, cc = linear_sum_assignment(m)
    assert m[r, c].sum() == pytest.approx(m[rr, cc].sum())
    assert r.size == min(m.shape)


def test_greedy_is_not_optimal_and_optimal_maximises_pairs() -> None:
    m = np.array([[1.0, 2.0], [1.5, np.inf]])
    assert as_set(*greedy_assignment(m)) == {(0, 0)}
    assert as_set(*optimal_assignment(m)) == {(0, 1), (1, 0)}


def test_long_chain_needs_many_rounds() -> None:
    # a path (0,0)-(0,1)-(1,1)-(1,2)-… whose costs fall along it: only its cheap end is locally
    # dominant, so the vectorised rounds hand over to the sequential tail
    n = 300
    t = np.arange(2 * n - 1)
    rows, cols = t // 2, (t + 1) // 2
    cost = (2 * n - t).astype(float)
    m = np.full((n, n), np.inf)
    m[rows, cols] = cost
    expect = greedy_reference(m)
    assert len(expect) == n
    for rounds in (1, 64, 10_000):
        r, c = greedy_pairs(rows, cols, cost, max_rounds=rounds)
        assert as_set(r, c) == expect


def test_sparse_duplicates_and_empty() -> None:
    r, c = greedy_pairs([0, 0], [0, 0], [2.0, 1.0])
    assert as_set(r, c) == {(0, 0)}
    r, c = optimal_pairs([0, 0, 1], [0, 0, 1], [2.0, 1.0, np.inf])
    assert as_set(r, c) == {(0, 0)}
    for solve in (greedy_pairs, optimal_pairs):
        r, c = solve([], [], [])
        assert r.size == 0 and c.size == 0 and r.dtype == np.int64
    assert greedy_assignment(np.zeros((0, 3)))[0].size == 0
    with pytest.raises(ValueError):
        greedy_pairs([0], [0, 1], [1.0])
    with pytest.raises(ValueError):
        optimal_assignment(np.zeros(3))


def test_optimal_handles_negative_costs() -> None:
    m = np.array([[-5.0, -1.0], [-4.0, np.inf]])
    k, cost = optimal_reference(m)
    r, c = optimal_assignment(m)
    assert r.size == k and m[r, c].sum() == pytest.approx(cost)


def test_associate_on_cost_result() -> None:
    def t(pts: list[list[float]]) -> LandmarkTable:
        return LandmarkTable.from_landmarks(
            Kind.DL,
            [
                Landmark(
                    Kind.DL,
                    "dashed",
                    np.array(p).reshape(2, 2),
                    np.tile(0.01 * np.eye(2), (2, 1, 1)),
                )
                for p in pts
            ],
        )

    tracks = t([[0, 0, 3, 0], [10, 0, 13, 0], [20, 0, 23, 0]])
    meas = t([[13, 0.1, 10, 0], [0, 0, 3, 0.1], [50, 0, 53, 0]])
    res = cost_matrix(tracks, meas, AssociationConfig())
    for optimal in (False, True):
        a = associate(res, optimal=optimal)
        assert a.track_idx.tolist() == [0, 1]
        assert a.meas_idx.tolist() == [1, 0]
        assert a.swapped.tolist() == [False, True]
        np.testing.assert_allclose(a.distance, res.distance[[0, 1], [1, 0]])
        np.testing.assert_allclose(a.residual, a.distance)
        assert a.unmatched_tracks.tolist() == [2]
        assert a.unmatched_meas.tolist() == [2]
        assert len(a) == 2
