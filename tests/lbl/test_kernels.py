"""The compiled TFM kernels against the NumPy and shapely code they stand in for."""

from __future__ import annotations

import itertools
import math
import warnings

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.association import greedy_assignment
from lbl.config import CovarianceMode, PositionUpdate
from lbl.distances import PolylineSet, dl_distance_sq, pl_observation_distance_sq, po_distance_sq
from lbl.frames import rotate_cov, se2_apply, se2_apply_inverse, wrap_angle
from lbl.geometry import points_in_convex_polygon, rdp_indices
from lbl.innovation import UpdateRule
from lbl.kernels import (
    box_pairs,
    boxes_near,
    convex_clip_lengths,
    fuse_point_tracks,
    fuse_points,
    greedy_dense,
    line_noise,
    motion_noise,
    overhangs_continue,
    particle_groups,
    point_cost_matrix,
    point_noise,
    ragged_boxes,
    ragged_take,
    ring_areas,
    sog_lines,
    sog_points,
    to_local,
    vertices_in_fov,
    window_pieces,
)
from lbl.mapindex import segment_distance
from lbl.tfm import _edges, _pose4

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
    touches, inner = convex_clip_lengths(xy, off, _pose4(np.zeros(3)), start, unit, margin)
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
    pose = np.array([310.0, -52.0, 2.4])  # the points given in the pose's parent frame
    any_in, deep = vertices_in_fov(se2_apply(pose, q), 2, _pose4(pose), start, unit, 0.5)
    q = to_local(se2_apply(pose, q), _pose4(pose))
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
            assert segment_distance(p[a + 1 : b], p[a], p[b]).max() <= tol


def test_segment_distance_broadcasts_one_point_without_warnings() -> None:
    a, b = np.array([[0.0, 0.0], [0.0, 2.0]]), np.array([[2.0, 0.0], [0.0, 4.0]])
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # NumPy 2.4 warns when numba reads a broadcast view
        # first (numba reads the flags of an argument type it has not seen yet): a (1, 2) view
        one = segment_distance(np.array([1.0, 1.0]), a[:1], b[:1])
        d = segment_distance(np.array([1.0, 1.0]), a, b)
    np.testing.assert_allclose(d, [1.0, math.hypot(1.0, 1.0)])
    np.testing.assert_allclose(one, [1.0])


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


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_frame_changes_repeat_se2_exactly(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pose = np.array([*rng.uniform(-5e3, 5e3, 2), rng.uniform(-4.0, 4.0)])
    xy = rng.uniform(-6e3, 6e3, size=(int(rng.integers(1, 30)), 2))
    np.testing.assert_array_equal(to_local(xy, _pose4(pose)), se2_apply_inverse(pose, xy))


def test_box_selections_equal_their_numpy_form() -> None:
    rng = np.random.default_rng(11)
    xy, off = _lines(rng, 9)
    box = ragged_boxes(xy, off)
    want = np.concatenate(
        [np.minimum.reduceat(xy, off[:-1]), np.maximum.reduceat(xy, off[:-1])], axis=1
    )
    np.testing.assert_array_equal(box, want)
    lo, hi = np.array([0.0, 2.0]), np.array([9.0, 12.0])
    np.testing.assert_array_equal(
        boxes_near(box, lo, hi), np.all((box[:, :2] <= hi) & (box[:, 2:] >= lo), axis=1)
    )
    other = ragged_boxes(*_lines(rng, 5))
    g = 1.5
    near = (
        (box[:, None, 0] - g <= other[None, :, 2])
        & (other[None, :, 0] - g <= box[:, None, 2])
        & (box[:, None, 1] - g <= other[None, :, 3])
        & (other[None, :, 1] - g <= box[:, None, 3])
    )
    for got, want_idx in zip(box_pairs(box, other, g), np.nonzero(near), strict=True):
        np.testing.assert_array_equal(got, want_idx)


def _window_reference(xy: np.ndarray, box: np.ndarray, margin: float) -> tuple[int, int]:
    """The vertex window as the tracker had it in NumPy."""
    near = (
        (xy[:, 0] >= box[0] - margin)
        & (xy[:, 0] <= box[2] + margin)
        & (xy[:, 1] >= box[1] - margin)
        & (xy[:, 1] <= box[3] + margin)
    )
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return 0, xy.shape[0]
    lo, hi = max(int(idx[0]) - 1, 0), min(int(idx[-1]) + 2, xy.shape[0])
    if hi - lo < 2:
        lo, hi = max(hi - 2, 0), max(hi, 2)
    return lo, hi


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1), st.floats(0.0, 5.0))
def test_window_pieces_cut_the_lines_near_each_box(seed: int, margin: float) -> None:
    rng = np.random.default_rng(seed)
    xy, off = _lines(rng, 6)
    cov = _cov(rng, (xy.shape[0],))
    rows = rng.integers(0, 6, 8)
    corner = rng.uniform(-6.0, 18.0, size=(8, 2))
    boxes = np.concatenate([corner, corner + rng.uniform(0.0, 4.0, size=(8, 2))], axis=1)
    p_xy, p_cov, p_off = window_pieces(xy, cov, off, rows, boxes, margin)
    for k, r in enumerate(rows):
        line, line_cov = xy[off[r] : off[r + 1]], cov[off[r] : off[r + 1]]
        lo, hi = _window_reference(line, boxes[k], margin)
        np.testing.assert_array_equal(p_xy[p_off[k] : p_off[k + 1]], line[lo:hi])
        np.testing.assert_array_equal(p_cov[p_off[k] : p_off[k + 1]], line_cov[lo:hi])


def test_motion_noise_is_the_random_walk_in_variance() -> None:
    """Against the NumPy form of Q, for the tracks due; the others are left alone."""
    rng = np.random.default_rng(13)
    xy, off = _lines(rng, 5)
    cov = _cov(rng, (xy.shape[0],))
    q_s = np.array([0.0, 9.9, 5.0, 10.0, 3.0])
    q_turn = np.array([0.0, 0.0, 0.0, 0.0, -0.01])  # the last one due by its turn
    s, turn, q_pos, q_ang, px, py = 10.0, 0.005, 4e-4, math.radians(0.1) ** 2, 3.0, -2.0
    out = cov.copy()
    due = motion_noise(xy, out, off, q_s.copy(), q_turn.copy(), s, turn, q_pos, q_ang, px, py,
                       0.25, math.radians(0.5))  # fmt: skip
    np.testing.assert_array_equal(due, [0, 2, 4])  # 0.1 m and 0.3°: not yet due
    for t in range(5):
        lo, hi = off[t], off[t + 1]
        if t not in due:
            np.testing.assert_array_equal(out[lo:hi], cov[lo:hi])
            continue
        vp = q_pos * max(s - q_s[t], 0.0)
        va = q_ang * math.degrees(max(turn - q_turn[t], 0.0))
        rel = xy[lo:hi] - [px, py]
        perp = np.stack([-rel[:, 1], rel[:, 0]], axis=-1)
        want = cov[lo:hi] + vp * np.eye(2) + va * perp[:, :, None] * perp[:, None, :]
        np.testing.assert_array_equal(out[lo:hi], want)


def test_fuse_point_tracks_equals_the_rule_per_track() -> None:
    rng = np.random.default_rng(17)
    t_xy, m_xy = rng.normal(size=(3, 2, 2)), rng.normal(size=(4, 2, 2))
    t_cov, m_cov = _cov(rng, (3, 2)), _cov(rng, (4, 2))
    cols, swapped, hits = np.array([2, 0, 3]), np.array([False, True, False]), np.array([2.0, 5, 3])
    for method in PositionUpdate:
        rule = UpdateRule(method, 0.3)
        xy, cov, box = fuse_point_tracks(
            t_xy, t_cov, m_xy, m_cov, cols, swapped, hits, rule.code, 0.3
        )
        for k in range(3):
            b, bc = m_xy[cols[k]], m_cov[cols[k]]
            if swapped[k]:
                b, bc = b[::-1], bc[::-1]
            ratio = float(np.hypot(*(b[1] - b[0]))) / float(np.hypot(*(t_xy[k, 1] - t_xy[k, 0])))
            want = rule.fuse_with_covariance(
                t_xy[k], b, sightings=hits[k], track_cov=t_cov[k], meas_cov=bc, length_ratio=ratio
            )
            np.testing.assert_array_equal(xy[k], want[0])
            np.testing.assert_array_equal(cov[k], want[1])
            np.testing.assert_array_equal(box[k], [*want[0].min(axis=0), *want[0].max(axis=0)])


def _shapely_area(ring: np.ndarray) -> float:
    """The area the PL distance took from GEOS: the ring as a polygon, made valid."""
    poly = shapely.Polygon(ring)
    if not poly.is_valid:
        poly = shapely.make_valid(poly, method="structure", keep_collapsed=False)
    return float(poly.area)


def test_ring_area_of_simple_crossed_and_collapsed_rings() -> None:
    square = np.array([[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0]])
    bowtie = np.array([[0.0, 0.0], [2.0, 2.0], [2.0, 0.0], [0.0, 2.0]])  # two triangles of 1 m²
    line = np.array([[0.0, 0.0], [1.0, 1.0], [3.0, 3.0], [1.0, 1.0]])  # collapsed: no area
    rings = [square, square[::-1], bowtie, line, np.vstack([square, square[:1]])]
    off = np.concatenate([[0], np.cumsum([len(r) for r in rings])])
    np.testing.assert_allclose(ring_areas(np.vstack(rings), off), [4.0, 4.0, 2.0, 0.0, 4.0])


@settings(max_examples=150, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(3, 12))
def test_ring_area_equals_the_area_make_valid_leaves(seed: int, n: int) -> None:
    """Random rings, most of them crossing themselves (as the rings of two crossing lines)."""
    rng = np.random.default_rng(seed)
    ring = rng.uniform(-5.0, 5.0, size=(n, 2))
    if rng.random() < 0.5:  # on a grid: vertical edges, collinear overlaps, vertices on edges
        ring = np.round(ring)
    got = ring_areas(ring, np.array([0, n]))[0]
    assert math.isclose(got, _shapely_area(ring), rel_tol=1e-9, abs_tol=1e-9)


def _spd(rng: np.random.Generator, shape: tuple[int, ...]) -> np.ndarray:
    a = rng.normal(0.0, 0.3, (*shape, 2, 2))
    return np.asarray(a @ np.swapaxes(a, -1, -2) + 0.02 * np.eye(2))


def _sog_groups(rng: np.random.Generator, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """All particles in two groups (shuffled), spreads wide enough for every pair."""
    order = rng.permutation(f).astype(np.int64)
    return order, np.array([0, f // 2, f], dtype=np.int64), np.array([[1e3, 3.0], [1e3, 3.0]])


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([1, 2]), st.booleans())
def test_sog_points_equals_the_closed_form_over_the_reference_distances(
    seed: int, n: int, innovation: bool
) -> None:
    """PO (n = 1) and DL (n = 2): Σ_i b_i ln max(ν, 1 − Π_j (1 − e^{−r²/2})) with r² from
    :mod:`lbl.distances`; leaving out the terms below ν·e⁻¹⁵ changes it by less than 1e-5."""
    rng = np.random.default_rng(seed)
    f, n_obs, m_n, nu = 17, 5, 7, 1e-3
    poses = np.column_stack([rng.normal(0, 1, (f, 2)), rng.normal(0, 0.1, f)])
    center = np.array([0.3, -0.2, 0.05])
    z, zc = rng.uniform(-6, 6, (n_obs, n, 2)), _spd(rng, (n_obs, n))
    m, mc = rng.uniform(-6, 6, (m_n, n, 2)), _spd(rng, (m_n, n))
    weight = rng.uniform(0.5, 1.0, n_obs)
    mode = CovarianceMode.INNOVATION if innovation else CovarianceMode.TRACK
    want = np.zeros(f)
    for t in range(f):
        mv = se2_apply_inverse(poses[t], m.reshape(-1, 2)).reshape(m.shape)
        mcv = rotate_cov(mc, -center[2])
        for i in range(n_obs):
            zi = np.broadcast_to(z[i], m.shape)
            ci = np.broadcast_to(zc[i], mc.shape)
            if n == 1:
                r2 = po_distance_sq(zi[:, 0], mv[:, 0], ci[:, 0], mcv[:, 0], mode)
            else:
                r2, _ = dl_distance_sq(zi, mv, ci, mcv, mode)
            p = float(1.0 - np.prod(1.0 - np.exp(-0.5 * r2)))
            want[t] += weight[i] * math.log(max(nu, p))
    groups = _sog_groups(rng, f)
    for skip, tol in ((math.inf, 1e-9), (-2 * math.log(nu) + 30.0, 1e-5)):
        got = np.zeros(f)
        used, _pairs = sog_points(
            z, zc, weight, m, mc, poses, *groups, center, 1e9, innovation, math.log(nu), skip, got
        )
        np.testing.assert_allclose(got, want, rtol=tol, atol=tol)
        assert used.tolist() == [n_obs, n_obs]


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_sog_lines_equals_the_reference_pl_distance(seed: int) -> None:
    """Polylines whose every vertex has every segment of the line as a candidate:
    ln ω = Σ_o b_o ln max(ν, 1 − Π_j (1 − e^{−r²/2})) with r² from
    :func:`lbl.distances.pl_observation_distance_sq` (∞ where no vertex falls on a line)."""
    rng = np.random.default_rng(seed)
    f, nu = 11, 1e-3
    poses = np.column_stack([rng.normal(0, 0.5, (f, 2)), rng.normal(0, 0.05, f)])
    lines = [
        np.column_stack([np.sort(rng.uniform(-8, 8, 4)), rng.uniform(-3, 3, 4)]) for _ in range(3)
    ]
    counts = rng.integers(2, 6, 3)
    xy = np.vstack(
        [np.column_stack([np.sort(rng.uniform(-9, 9, c)), rng.uniform(-3, 3, c)]) for c in counts]
    )
    cov = _spd(rng, (xy.shape[0],))
    off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    weight = rng.uniform(0.5, 1.0, 3)
    want = np.zeros(f)
    for t in range(f):
        for o in range(3):
            q = se2_apply(poses[t], xy[off[o] : off[o + 1]])
            c = rotate_cov(cov[off[o] : off[o + 1]], poses[t, 2])
            r2 = np.array([pl_observation_distance_sq(q, c, line) for line in lines])
            p = float(1.0 - np.prod(1.0 - np.exp(-0.5 * r2)))
            want[t] += weight[o] * math.log(max(nu, p))
    seg_a = np.vstack([line[:-1] for line in lines])
    seg_b = np.vstack([line[1:] for line in lines])
    seg_line = np.repeat(np.arange(3), 3).astype(np.int64)
    first, last = np.tile([True, False, False], 3), np.tile([False, False, True], 3)
    line_xy = np.vstack(lines)
    line_lo, line_hi = np.arange(0, 12, 4, dtype=np.int64), np.arange(4, 13, 4, dtype=np.int64)
    got = np.zeros(f)
    sog_lines(
        xy, cov, off, weight, seg_a, seg_b, _spd(rng, (9,)), seg_line, first, last, line_xy,
        line_lo, line_hi, poses, *_sog_groups(rng, f), np.zeros(3), 1e9, False, math.log(nu),
        math.inf, got,
    )  # fmt: skip
    np.testing.assert_allclose(got, want, rtol=1e-9, atol=1e-9)


def test_ragged_take_concatenates_the_rows() -> None:
    rng = np.random.default_rng(5)
    xy, off = _lines(rng, 9)
    cov = _cov(rng, (xy.shape[0],))
    rows = np.array([7, 0, 3, 3], dtype=np.int64)
    t_xy, t_cov, t_off = ragged_take(xy, cov, off, rows)
    assert np.array_equal(t_off, np.concatenate([[0], np.cumsum(np.diff(off)[rows])]))
    assert np.array_equal(t_xy, np.concatenate([xy[off[r] : off[r + 1]] for r in rows]))
    assert np.array_equal(t_cov, np.concatenate([cov[off[r] : off[r + 1]] for r in rows]))


def test_track_state_noise_is_motion_noise_of_the_rows() -> None:
    # point_noise / line_noise give the tracks `rows` of a track state Q in place, exactly as
    # motion_noise on those tracks packed, and move the Q bookkeeping of the due ones only
    rng = np.random.default_rng(8)
    q = (5.0, 0.2, 0.02**2, math.radians(0.1) ** 2, 1.0, -2.0, 0.25, math.radians(0.5))
    xy, off = _lines(rng, 6)
    cov = _cov(rng, (xy.shape[0],))
    fs = np.zeros((6, 7))
    fs[:, 0] = [4.9, 0.0, 5.0, 1.0, 4.0, 4.99]  # path length at the last Q
    rows = np.array([0, 2, 3, 5], dtype=np.int64)
    p_xy, p_cov, p_off = ragged_take(xy, cov, off, rows)
    due = motion_noise(p_xy, p_cov, p_off, fs[rows, 0].copy(), fs[rows, 1].copy(), *q)
    l_cov, l_fs = cov.copy(), fs.copy()
    _, n_cov, _ = line_noise(xy, l_cov, off, l_fs, rows, *q)
    assert np.array_equal(n_cov, p_cov)
    assert np.array_equal(np.concatenate([l_cov[off[r] : off[r + 1]] for r in rows]), p_cov)
    assert np.array_equal(l_fs[rows[due], 0], np.full(due.size, q[0]))
    untouched = np.setdiff1d(np.arange(6), rows[due])
    assert np.array_equal(l_fs[untouched], fs[untouched])
    # PO/DL: the same on (T, n, 2) tracks
    pts, pcov = rng.normal(size=(6, 2, 2)), _cov(rng, (6, 2))
    ref_cov = pcov[rows].reshape(-1, 2, 2).copy()
    flat_xy, flat_cov = point_noise(pts, pcov, fs.copy(), rows, *q)
    assert np.array_equal(flat_xy, pts[rows].reshape(-1, 2))
    ref_due = motion_noise(
        pts[rows].reshape(-1, 2), ref_cov, np.arange(rows.size + 1) * 2,
        fs[rows, 0].copy(), fs[rows, 1].copy(), *q,
    )  # fmt: skip
    assert np.array_equal(flat_cov, ref_cov)
    assert np.array_equal(pcov[rows].reshape(-1, 2, 2), ref_cov)
    assert np.array_equal(ref_due, due)


def test_sog_lines_counts_far_vertices_with_the_cut_off() -> None:
    """A vertex 5 m beside the line has no candidate segment: it counts with r_cut² if it falls
    on the line under the search pose, and not at all beyond the line's end; the others with
    their d² (one particle at the search pose, a straight 20 m line of two segments)."""
    r_cut_sq, nu = 23.0, 1e-3
    line = np.array([[-10.0, 0.0], [0.0, 0.0], [10.0, 0.0]])
    seg_a, seg_b = line[:-1].copy(), line[1:].copy()
    cov = np.tile(np.eye(2) * 0.01, (4, 1, 1))
    poses = np.zeros((1, 3))
    for far_x, far_counts in ((3.0, True), (14.0, False)):
        xy = np.array([[-4.0, 0.1], [-1.0, -0.05], [2.0, 0.2], [far_x, 5.0]])
        got = np.zeros(1)
        sog_lines(
            xy, cov, np.array([0, 4]), np.ones(1), seg_a, seg_b, np.zeros((2, 2, 2)),
            np.zeros(2, dtype=np.int64), np.array([True, False]), np.array([False, True]), line,
            np.array([0]), np.array([3]), poses, np.zeros(1, dtype=np.int64),
            np.array([0, 1]), np.zeros((1, 2)), np.zeros(3), r_cut_sq, False, math.log(nu),
            math.inf, got,
        )  # fmt: skip
        seg = np.hypot(*np.diff(xy, axis=0).T)
        w = np.concatenate([[0.0], seg]) / 2 + np.concatenate([seg, [0.0]]) / 2
        d2 = (xy[:3, 1] ** 2) / 0.01
        num, den = float(np.sum(w[:3] * d2)), float(np.sum(w[:3]))
        if far_counts:
            num, den = num + w[3] * r_cut_sq, den + w[3]
        assert got[0] == pytest.approx(math.log(max(nu, math.exp(-0.5 * num / den))), rel=1e-9)


@settings(max_examples=40, deadline=None)
@given(st.integers(0, 2**31 - 1), st.integers(1, 300))
def test_particle_groups_split_at_the_90_percent_quantile(seed: int, f: int) -> None:
    """The core holds the particles up to NumPy's 90 % quantile of distance + heading × reach,
    the outliers the rest; each group's spreads are its largest distance and heading."""
    rng = np.random.default_rng(seed)
    poses = np.column_stack([rng.normal(0, 2, (f, 2)), rng.uniform(-np.pi, np.pi, f)])
    center = np.array([0.5, -0.3, 3.0])
    po, dl, pl = rng.normal(0, 10, (3, 2)), np.zeros((0, 2)), rng.normal(0, 20, (5, 2))
    order, gstart, spread = particle_groups(poses, center, po, dl, pl)
    dist = np.hypot(poses[:, 0] - center[0], poses[:, 1] - center[1])
    dyaw = np.abs(wrap_angle(poses[:, 2] - center[2]))
    if f < 50:
        groups = [np.arange(f)]
    else:
        reach = np.hypot(*np.vstack([po, pl]).T).max()
        metric = dist + dyaw * reach
        core = metric <= np.quantile(metric, 0.9)
        groups = [g for g in (np.flatnonzero(core), np.flatnonzero(~core)) if g.size]
    assert gstart.tolist() == np.cumsum([0] + [g.size for g in groups]).tolist()
    for k, g in enumerate(groups):
        assert order[gstart[k] : gstart[k + 1]].tolist() == g.tolist()
        np.testing.assert_allclose(spread[k], [dist[g].max(), dyaw[g].max()], rtol=1e-12)
