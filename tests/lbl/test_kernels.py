"""The compiled TFM kernels against the NumPy and shapely code they stand in for."""

from __future__ import annotations

import itertools
import math

import numpy as np
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.association import greedy_assignment
from lbl.config import CovarianceMode, PositionUpdate
from lbl.distances import PolylineSet, dl_distance_sq, po_distance_sq
from lbl.geometry import point_segment_distance, points_in_convex_polygon, rdp_indices
from lbl.innovation import UpdateRule
from lbl.kernels import (
    convex_clip_lengths,
    fuse_points,
    greedy_dense,
    overhangs_continue,
    point_cost_matrix,
    vertices_in_fov,
)
from lbl.tfm import _edges

#: A fisheye-like convex FOV (CCW).
FOV = np.array([[-2.0, -1.0], [12.0, -8.0], [14.0, 0.0], [12.0, 8.0], [-2.0, 1.0]])


def _cov(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    a = rng.normal(size=(*shape, 2, 2)) * 0.1
    return a @ np.swapaxes(a, -1, -2) + np.eye(2) * 1e-3


def _lines(rng: np.random.Generator, n_lines: int) -> tuple[np.ndarray, np.ndarray]:
    counts = rng.integers(1, 8, n_lines)
    xy = rng.uniform(-6.0, 18.0, size=(int(counts.sum()), 2))
    return xy, np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.just(0.0) | st.floats(0.05, 2.5))
def test_convex_clip_matches_shapely(seed: int, margin: float) -> None:
    rng = np.random.default_rng(seed)
    xy, off = _lines(rng, 6)
    start, unit = _edges(FOV)
    touches, inner = convex_clip_lengths(xy, off, start, unit, margin)
    poly = shapely.Polygon(FOV)
    shrunk = poly.buffer(-margin) if margin > 0 else poly  # as the TFM had it
    for t in range(6):
        pts = xy[off[t] : off[t + 1]]
        geom = shapely.Point(pts[0]) if len(pts) == 1 else shapely.LineString(pts)
        # "touches" may include lines within 1e-9 m of the border; none are generated that close
        assert touches[t] == shapely.intersects(geom, poly)
        want = shapely.intersection(geom, shrunk).length if len(pts) > 1 else 0.0
        assert math.isclose(inner[t], want, abs_tol=1e-9)


def test_vertices_in_fov_matches_the_polygon_test() -> None:
    rng = np.random.default_rng(3)
    q = rng.uniform(-6.0, 18.0, size=(400, 2))
    start, unit = _edges(FOV)
    any_in, deep = vertices_in_fov(q, 2, start, unit, 0.5)
    inside = points_in_convex_polygon(q, FOV).reshape(-1, 2)
    np.testing.assert_array_equal(any_in, inside.any(axis=1))
    depth = shapely.distance(shapely.points(q), shapely.Polygon(FOV).exterior)
    np.testing.assert_array_equal(deep, (inside & (depth.reshape(-1, 2) >= 0.5)).all(axis=1))


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 0.02, 0.3]))
def test_rdp_drops_only_vertices_within_tolerance(seed: int, tol: float) -> None:
    rng = np.random.default_rng(seed)
    p = np.cumsum(rng.normal(size=(int(rng.integers(3, 40)), 2)) * [1.0, 0.1], axis=0)
    keep = rdp_indices(p, tol)
    assert keep[0] == 0 and keep[-1] == p.shape[0] - 1 and np.all(np.diff(keep) > 0)
    for a, b in itertools.pairwise(keep):
        if b - a > 1:  # every dropped vertex lies within tol of the chord that replaces it
            assert point_segment_distance(p[a + 1 : b], p[a], p[b]).max() <= tol


def test_point_costs_equal_the_distance_functions() -> None:
    rng = np.random.default_rng(5)
    for n, mode in ((1, CovarianceMode.INNOVATION), (2, CovarianceMode.INNOVATION),
                    (2, CovarianceMode.TRACK)):  # fmt: skip
        t_xy, m_xy = rng.normal(size=(4, n, 2)), rng.normal(size=(3, n, 2))
        t_cov, m_cov = _cov(rng, (4, n)), _cov(rng, (3, n))
        d2, sw = point_cost_matrix(t_xy, t_cov, m_xy, m_cov, mode is CovarianceMode.INNOVATION)
        if n == 1:
            want = po_distance_sq(
                t_xy[:, None, 0], m_xy[None, :, 0], t_cov[:, None, 0], m_cov[None, :, 0], mode
            )
            assert not sw.any()
        else:
            want, want_sw = dl_distance_sq(t_xy[:, None], m_xy[None], t_cov[:, None],
                                           m_cov[None], mode)  # fmt: skip
            np.testing.assert_array_equal(sw, want_sw)
        np.testing.assert_array_equal(d2, want)


def test_fuse_points_equals_every_update_rule() -> None:
    """Against the NumPy path of the rule (taken for a leading batch axis)."""
    rng = np.random.default_rng(7)
    t, b = rng.normal(size=(5, 2)), rng.normal(size=(5, 2))
    tc, bc = _cov(rng, (5,)), _cov(rng, (5,))
    for method in PositionUpdate:
        rule = UpdateRule(method, 0.3)
        want = rule.fuse_with_covariance(
            t[None], b[None], sightings=4, track_cov=tc[None], meas_cov=bc[None], length_ratio=0.7
        )
        got = fuse_points(t, b, tc, bc, rule.code, 0.3, 4.0, 0.7)
        np.testing.assert_array_equal(got[0], want[0][0])
        np.testing.assert_array_equal(got[1], want[1][0])
        # the tracker's call, (K, 2) with scalars, takes the kernel
        np.testing.assert_array_equal(
            rule.fuse_with_covariance(t, b, sightings=4, track_cov=tc, meas_cov=bc,
                                      length_ratio=0.7)[0], got[0],
        )  # fmt: skip


def test_overhang_turning_away_is_rejected() -> None:
    """A measurement overlapping a straight track on [0, 5] m whose 3 m overhang turns by 10°
    continues the track; by 30° it does not; a 0.5 m overhang is not judged."""
    track = np.array([[0.0, 0.0], [10.0, 0.0]])
    verdicts = []
    for turn_deg, tail in ((10.0, 3.0), (30.0, 3.0), (60.0, 0.5)):
        a = math.radians(turn_deg)
        # back over the overlap, then the overhang beyond the track's start
        meas = np.array([[5.0, 0.0], [0.0, 0.0], [-tail * math.cos(a), -tail * math.sin(a)]])
        cov = np.tile(np.eye(2) * 0.01, (3, 1, 1))
        t = PolylineSet.from_arrays(track, cov[:2], np.array([0, 2]))
        m = PolylineSet.from_arrays(meas, cov, np.array([0, 3]))
        ok = overhangs_continue(
            t.xy, t.offsets, t.s_vert, t.length, m.xy, m.offsets, m.s_vert, m.length,
            np.array([0]), np.array([0]), np.array([[0.0, 5.0]]), np.array([[0.0, 5.0]]),
            1.0, math.cos(math.radians(20.0)),
        )  # fmt: skip
        verdicts.append(bool(ok[0]))
    assert verdicts == [True, False, True]


@settings(max_examples=100, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 7), st.integers(1, 7))
def test_greedy_dense_equals_greedy_assignment(seed: int, nr: int, nc: int) -> None:
    rng = np.random.default_rng(seed)
    cost = rng.integers(0, 4, size=(nr, nc)).astype(float)  # many ties
    cost[rng.random((nr, nc)) < 0.3] = np.inf
    want = greedy_assignment(cost)
    got = greedy_dense(cost)
    np.testing.assert_array_equal(got[0], want[0])
    np.testing.assert_array_equal(got[1], want[1])
