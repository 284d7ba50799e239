"""Distance functions, gates and cost matrices of spec §6.3."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.config import AssociationConfig, CovarianceMode, GateType
from lbl.distances import (
    PolylineSet,
    chi2_gate,
    cost_matrix,
    dl_distance,
    dl_distance_sq,
    fill_missing_cov,
    in_elliptic_gate,
    in_rectangular_gate,
    innovation_cov,
    length_weights,
    mahalanobis_sq,
    pair_costs,
    pl_distances,
    pl_distances_sets,
    pl_observation_distance_sq,
    pl_pair_distance,
    po_distance,
    po_distance_sq,
    point_polyline_mahalanobis_sq,
    point_segment_mahalanobis_sq,
)
from lbl.errors import MapError
from lbl.landmarks import Kind, Landmark, LandmarkTable

I2 = np.eye(2)
TRACK = CovarianceMode.TRACK
INNOV = CovarianceMode.INNOVATION


def table(kind: Kind, geoms: list[list[list[float]]], sigma: float | None = 0.1) -> LandmarkTable:
    rows = []
    for i, g in enumerate(geoms):
        xy = np.asarray(g, dtype=float)
        cov = None if sigma is None else np.tile(sigma**2 * I2, (xy.shape[0], 1, 1))
        rows.append(Landmark(kind, "x", xy, cov, id=i))
    return LandmarkTable.from_landmarks(kind, rows)


# ---- basics ---------------------------------------------------------------------------------


def test_mahalanobis_correlated_by_hand() -> None:
    s = np.array([[2.0, 1.0], [1.0, 2.0]])  # inverse = [[2, -1], [-1, 2]] / 3
    assert mahalanobis_sq([1.0, 0.0], s) == pytest.approx(2.0 / 3.0)
    assert mahalanobis_sq([1.0, 1.0], s) == pytest.approx(2.0 / 3.0)
    assert mahalanobis_sq([1.0, -1.0], s) == pytest.approx(2.0)


def test_mahalanobis_degenerate() -> None:
    z = np.zeros((2, 2))
    assert mahalanobis_sq([0.0, 0.0], z) == 0.0
    assert mahalanobis_sq([1e-3, 0.0], z) == math.inf
    assert np.isnan(mahalanobis_sq([1.0, 0.0], np.full((2, 2), np.nan)))


def test_mahalanobis_broadcasts() -> None:
    v = np.arange(12.0).reshape(3, 2, 2)
    out = mahalanobis_sq(v, 4.0 * I2)
    assert out.shape == (3, 2)
    np.testing.assert_allclose(out, (v**2).sum(-1) / 4.0)


def test_chi2_gate_matches_scipy() -> None:
    from scipy import stats

    for p in (0.9, 0.95, 0.99, 0.999):
        assert chi2_gate(p) == pytest.approx(stats.chi2.ppf(p, 2))
    assert AssociationConfig(p_g=0.99).gamma == pytest.approx(chi2_gate(0.99))
    with pytest.raises(ValueError):
        chi2_gate(1.0)


def test_gates() -> None:
    g = chi2_gate(0.99)
    assert in_elliptic_gate([g, np.nextafter(g, 10.0)], g).tolist() == [True, False]
    v = np.array([[0.99, -0.49], [1.0, 0.0], [0.0, -0.5]])
    assert in_rectangular_gate(v, 1.0, 0.5).tolist() == [True, False, False]


def test_innovation_cov_modes() -> None:
    a, b = I2, 3 * I2
    np.testing.assert_allclose(innovation_cov(a, b, INNOV), 4 * I2)
    np.testing.assert_allclose(innovation_cov(a, b, TRACK), I2)


# ---- PO ---------------------------------------------------------------------------------------


def test_po_by_hand() -> None:
    pt = [[0.0, 0.0], [1.0, 1.0]]
    pm = [[3.0, 4.0], [1.0, 1.0]]
    c = np.stack([I2, I2])
    np.testing.assert_allclose(po_distance_sq(pt, pm, c, c, INNOV), [12.5, 0.0])
    np.testing.assert_allclose(po_distance_sq(pt, pm, c, c, TRACK), [25.0, 0.0])
    np.testing.assert_allclose(po_distance(pt, pm, c, c, TRACK), [5.0, 0.0])


# ---- DL ---------------------------------------------------------------------------------------


def test_dl_by_hand() -> None:
    et = np.array([[[0.0, 0.0], [4.0, 0.0]]])
    em = np.array([[[0.0, 1.0], [4.0, -1.0]]])
    c = np.tile(I2, (1, 2, 1, 1))
    d2, sw = dl_distance_sq(et, em, c, c, INNOV)  # S = 2 I
    # straight: (1/2 + 1/2) / 2 ; crossed: (17/2 + 17/2) / 2
    assert d2[0] == pytest.approx(0.5) and not sw[0]
    d2r, swr = dl_distance_sq(et, em[:, ::-1], c, c, INNOV)
    assert d2r[0] == pytest.approx(0.5) and swr[0]
    d, _ = dl_distance(et, em, c, c, TRACK)
    assert d[0] == pytest.approx(1.0)


def test_dl_track_mode_uses_each_track_end() -> None:
    et = np.array([[[0.0, 0.0], [10.0, 0.0]]])
    em = np.array([[[0.0, 2.0], [10.0, 2.0]]])
    ct = np.array([[4.0 * I2, 1.0 * I2]])
    cm = np.array([[100.0 * I2, 100.0 * I2]])
    d2, _ = dl_distance_sq(et, em, ct, cm, TRACK)
    assert d2[0] == pytest.approx((4.0 / 4.0 + 4.0 / 1.0) / 2.0)


finite = st.floats(-50, 50, allow_nan=False)
sigmas = st.floats(0.05, 2.0)


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=8, max_size=8), sigmas, sigmas, st.floats(-0.9, 0.9))
def test_dl_symmetric_and_orientation_free(
    xs: list[float], s1: float, s2: float, rho: float
) -> None:
    et = np.array(xs[:4]).reshape(1, 2, 2)
    em = np.array(xs[4:]).reshape(1, 2, 2)
    c1 = np.array([[s1**2, rho * s1 * s2], [rho * s1 * s2, s2**2]])
    ct = np.array([[c1, 2.0 * c1]])
    cm = np.array([[0.5 * c1, c1]])
    base, _ = dl_distance_sq(et, em, ct, cm, INNOV)
    swapped, _ = dl_distance_sq(em, et, cm, ct, INNOV)
    rev_m, _ = dl_distance_sq(et, em[:, ::-1], ct, cm[:, ::-1], INNOV)
    rev_t, _ = dl_distance_sq(et[:, ::-1], em, ct[:, ::-1], cm, TRACK)
    rev_t0, _ = dl_distance_sq(et, em, ct, cm, TRACK)
    np.testing.assert_allclose(base, swapped, rtol=1e-9)
    np.testing.assert_allclose(base, rev_m, rtol=1e-9)
    np.testing.assert_allclose(rev_t, rev_t0, rtol=1e-9)


@settings(max_examples=60, deadline=None)
@given(st.lists(finite, min_size=4, max_size=4), sigmas, sigmas)
def test_po_symmetric_in_innovation_mode(xs: list[float], s1: float, s2: float) -> None:
    a, b = np.array([xs[:2]]), np.array([xs[2:]])
    ca, cb = np.array([s1**2 * I2]), np.array([[[s2**2, 0.0], [0.0, s1 * s2]]])
    np.testing.assert_allclose(
        po_distance_sq(a, b, ca, cb, INNOV), po_distance_sq(b, a, cb, ca, INNOV), rtol=1e-9
    )


# ---- PL ---------------------------------------------------------------------------------------


def test_pl_parallel_offset() -> None:
    r = pl_pair_distance([[0, 0], [10, 0]], [[0, 1], [10, 1]])
    assert r.distance_m[0] == pytest.approx(1.0)
    assert r.area_m2[0] == pytest.approx(10.0)
    assert not r.reversed[0]


def test_pl_reversed_same_distance() -> None:
    a = pl_pair_distance([[0, 0], [4, 0], [10, 0]], [[0, 0.5], [10, 0.5]])
    b = pl_pair_distance([[0, 0], [4, 0], [10, 0]], [[10, 0.5], [0, 0.5]])
    assert a.distance_m[0] == pytest.approx(0.5)
    assert b.distance_m[0] == pytest.approx(0.5)
    assert b.reversed[0] and not a.reversed[0]


def test_pl_partial_overlap_clips_both() -> None:
    r = pl_pair_distance([[0, 0], [10, 0]], [[5, 1], [15, 1]])
    assert r.distance_m[0] == pytest.approx(1.0)
    assert r.length_track_m[0] == pytest.approx(5.0)
    assert r.length_meas_m[0] == pytest.approx(5.0)
    np.testing.assert_allclose(r.s_track_m[0], [5.0, 10.0])
    np.testing.assert_allclose(r.s_meas_m[0], [0.0, 5.0])


def test_pl_contained() -> None:
    r = pl_pair_distance([[0, 0], [100, 0]], [[40, 2], [50, 2], [60, 2]])
    assert r.distance_m[0] == pytest.approx(2.0)
    np.testing.assert_allclose(r.s_track_m[0], [40.0, 60.0])


def test_pl_crossing_by_hand() -> None:
    # track on y = 0, measurement y = -1 + x/5 crossing at x = 5; the track's ends project to
    # (2, 1)·2/104 and (10, 2)·102/104 + (0, -1) on the measurement (App. C.4.4 foot points)
    r = pl_pair_distance([[0, 0], [10, 0]], [[0, -1], [10, 1]])
    h = 1.0 - 2.0 / 52.0  # height of both triangles = 0.9615…
    area = 2 * 0.5 * 5.0 * h
    len_m = 100.0 / math.sqrt(104.0)
    assert r.area_m2[0] == pytest.approx(area)
    assert r.length_meas_m[0] == pytest.approx(len_m)
    assert r.distance_m[0] == pytest.approx(area / (0.5 * (10.0 + len_m)))


def test_pl_self_intersecting_sums_lobes() -> None:
    # a measurement zig-zagging across the track four times (at x = 2.5, 7.5, 12.5, 17.5):
    # lobes of 0.625 + 3 · 1.25 + 0.625 m², clipped track length 20 m
    track = [[-5, 0], [25, 0]]
    meas = [[0, 0.5], [5, -0.5], [10, 0.5], [15, -0.5], [20, 0.5]]
    r = pl_pair_distance(track, meas)
    assert r.area_m2[0] == pytest.approx(5.0)
    assert r.length_track_m[0] == pytest.approx(20.0)
    assert r.distance_m[0] == pytest.approx(5.0 / (0.5 * (20.0 + 4 * math.hypot(5, 1))))


@pytest.mark.parametrize(
    "meas",
    [
        [[12, 0], [20, 0]],  # beyond the end
        [[-8, 1], [-1, 1]],  # before the start
        [[5, -5], [5, 5]],  # perpendicular crossing: no extent along the track
    ],
)
def test_pl_no_overlap_is_inf(meas: list[list[float]]) -> None:
    r = pl_pair_distance([[0, 0], [10, 0]], meas)
    assert r.distance_m[0] == math.inf
    assert r.residual[0] == math.inf
    assert not r.overlap[0]


def test_pl_sigma_lat_and_residual() -> None:
    ct = np.tile(np.diag([0.01, 0.04]), (2, 1, 1))  # lateral σ (y) 0.2 m
    cm = np.tile(np.diag([1.0, 0.09]), (3, 1, 1))  # lateral σ 0.3 m
    t, m = [[0, 0], [10, 0]], [[0, 0.5], [5, 0.5], [10, 0.5]]
    tr = pl_pair_distance(t, m, ct, cm, TRACK)
    assert tr.sigma_lat_m[0] == pytest.approx(0.2)
    assert tr.residual[0] == pytest.approx(0.5 / 0.2)
    inn = pl_pair_distance(t, m, ct, cm, INNOV)
    assert inn.sigma_lat_m[0] == pytest.approx(math.hypot(0.2, 0.3))
    assert inn.residual[0] == pytest.approx(0.5 / math.hypot(0.2, 0.3))


def test_pl_sigma_lat_on_a_diagonal_line() -> None:
    # covariance elongated across a 45° line: lateral variance = nᵀ Σ n
    c = np.array([[1.0, -0.5], [-0.5, 1.0]])  # along (1, 1): 0.5; across (−1, 1): 1.5
    r = pl_pair_distance([[0, 0], [10, 10]], [[0, 1], [10, 11]], np.stack([c, c]), None, TRACK)
    assert r.sigma_lat_m[0] == pytest.approx(math.sqrt(1.5))


def test_pl_interpolated_cut_covariance() -> None:
    # the cut point at x = 5 takes the covariance half way: lateral variance (0.01 + 0.09)/2;
    # clipped track points: the cut (σ √0.05) and the end vertex (σ 0.3)
    ct = np.array([np.diag([1.0, 0.01]), np.diag([1.0, 0.09])])
    r = pl_pair_distance([[0, 0], [10, 0]], [[5, 1], [15, 1]], ct, None, TRACK)
    assert r.sigma_lat_m[0] == pytest.approx((math.sqrt(0.05) + 0.3) / 2)


def line_from(seed: int, n: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    x = np.sort(rng.uniform(0, 40, n))
    y = rng.normal(0, 0.5, n).cumsum() * 0.3
    return np.column_stack([x, y])


@settings(max_examples=40, deadline=None)
@given(
    st.tuples(st.integers(0, 10_000), st.integers(2, 7), st.integers(2, 7)),
    st.tuples(st.floats(-10, 10), st.floats(-3, 3)),
    st.floats(-np.pi, np.pi),
)
def test_pl_symmetric_and_rigid(
    shape: tuple[int, int, int], shift: tuple[float, float], yaw: float
) -> None:
    seed, n, m = shape
    dx, dy = shift
    a = line_from(seed, n)
    b = line_from(seed + 1, m) + np.array([dx, dy])
    ca = np.tile(0.02 * I2, (n, 1, 1))
    cb = np.tile(np.diag([0.05, 0.01]), (m, 1, 1))
    ab = pl_pair_distance(a, b, ca, cb, INNOV)
    ba = pl_pair_distance(b, a, cb, ca, INNOV)
    ab_rev = pl_pair_distance(a, b[::-1], ca, cb[::-1], INNOV)
    np.testing.assert_allclose(ab.distance_m, ba.distance_m, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(ab.distance_m, ab_rev.distance_m, rtol=1e-7, atol=1e-9)
    np.testing.assert_allclose(ab.residual, ba.residual, rtol=1e-7, atol=1e-9)
    rot = np.array([[np.cos(yaw), -np.sin(yaw)], [np.sin(yaw), np.cos(yaw)]])
    moved = pl_pair_distance(a @ rot.T + 3.0, b @ rot.T + 3.0)
    np.testing.assert_allclose(ab.distance_m, moved.distance_m, rtol=1e-6, atol=1e-9)


def test_pl_distances_vectorised_equals_single_pairs() -> None:
    lines_t = [line_from(s, 2 + s % 5).tolist() for s in range(6)]
    lines_m = [(line_from(s + 50, 2 + s % 4) + np.array([s - 3, 0.4])).tolist() for s in range(5)]
    tt, mm = table(Kind.PL, lines_t), table(Kind.PL, lines_m)
    ti = np.repeat(np.arange(6), 5)
    mi = np.tile(np.arange(5), 6)
    vec = pl_distances(tt, mm, ti, mi)
    for k, (i, j) in enumerate(zip(ti.tolist(), mi.tolist(), strict=True)):
        one = pl_pair_distance(tt.vertices(i), mm.vertices(j), tt.vertex_cov(i), mm.vertex_cov(j))
        assert vec.distance_m[k] == pytest.approx(one.distance_m[0], rel=1e-9)
        assert vec.residual[k] == pytest.approx(one.residual[0], rel=1e-9)


# ---- particle filter helpers --------------------------------------------------------------------


def test_point_segment_by_hand() -> None:
    d2, t = point_segment_mahalanobis_sq([5.0, 2.0], np.diag([1.0, 4.0]), [0, 0], [10, 0])
    assert d2 == pytest.approx(1.0) and t == pytest.approx(0.5)
    d2, t = point_segment_mahalanobis_sq([-3.0, 4.0], I2, [0, 0], [10, 0])
    assert d2 == pytest.approx(25.0) and t < 0


@settings(max_examples=50, deadline=None)
@given(st.lists(st.floats(-5, 5), min_size=6, max_size=6), sigmas, sigmas, st.floats(-0.9, 0.9))
def test_point_segment_is_the_minimum_along_the_segment(
    xs: list[float], s1: float, s2: float, rho: float
) -> None:
    p, a, b = np.array(xs[:2]), np.array(xs[2:4]), np.array(xs[4:])
    c = np.array([[s1**2, rho * s1 * s2], [rho * s1 * s2, s2**2]])
    d2, _ = point_segment_mahalanobis_sq(p, c, a, b)
    ts = np.linspace(0, 1, 2001)[:, None]
    brute = mahalanobis_sq(p - (a + ts * (b - a)), c).min()
    assert float(d2) <= brute + 1e-9
    # the grid misses the exact minimum by at most κ(Δt/2)², κ = (b−a)ᵀC⁻¹(b−a) the
    # curvature of d²(t) (a fixed tolerance failed for σ 0.06 m across an 8.9 m segment)
    kappa = float((b - a) @ np.linalg.solve(c, b - a))
    assert float(d2) >= brute - kappa * (0.5 / 2000) ** 2 - 1e-9 * (1 + brute)


def test_point_polyline_on_line_flags() -> None:
    line = [[0, 0], [10, 0], [10, 10]]
    pts = np.array([[5, 1], [-1, 0.5], [11, 5], [10.5, 11], [12, -1]])
    d2, on = point_polyline_mahalanobis_sq(pts, np.tile(I2, (5, 1, 1)), line)
    np.testing.assert_allclose(d2, [1.0, 1.25, 1.0, 1.25, 5.0])
    assert on.tolist() == [True, False, True, False, True]


def test_length_weights_sum_to_length() -> None:
    xy = line_from(3, 6)
    assert length_weights(xy).sum() == pytest.approx(np.hypot(*np.diff(xy, axis=0).T).sum())


def test_pl_observation_distance_weighted_mean() -> None:
    # observation 0.5 m beside the map line, σ 0.5 → r² = 1 at every point on the line;
    # its last point lies beyond the map line's end and is left out
    obs = np.array([[0.0, 0.5], [5.0, 0.5], [10.0, 0.5], [14.0, 2.5]])
    cov = np.tile(0.25 * I2, (4, 1, 1))
    r2 = pl_observation_distance_sq(obs, cov, [[0, 0], [12, 0]])
    assert r2 == pytest.approx(1.0)
    # different offsets (r² = 1, 4, 0), weights = half the neighbouring segment lengths
    obs2 = np.array([[0.0, 0.5], [5.0, 1.0], [10.0, 0.0]])
    r2b = pl_observation_distance_sq(obs2, np.tile(0.25 * I2, (3, 1, 1)), [[0, 0], [12, 0]])
    l1, l2 = math.hypot(5, 0.5), math.hypot(5, 1)
    w = np.array([l1 / 2, (l1 + l2) / 2, l2 / 2])
    assert r2b == pytest.approx(float(w @ [1.0, 4.0, 0.0] / w.sum()))
    off = pl_observation_distance_sq(obs + np.array([100.0, 0.0]), cov, [[0, 0], [12, 0]])
    assert off == math.inf


def test_pl_observation_distance_broadcasts_over_particles() -> None:
    obs = np.array([[0.0, 0.5], [5.0, 0.5], [10.0, 0.5]])
    shifts = np.array([[0.0, 0.0], [0.0, 0.5], [0.0, -0.5]])
    batch = obs[None] + shifts[:, None]
    r2 = pl_observation_distance_sq(batch, np.tile(0.25 * I2, (3, 1, 1)), [[0, 0], [12, 0]])
    np.testing.assert_allclose(r2, [1.0, 4.0, 0.0])


# ---- cost matrix ------------------------------------------------------------------------------


def random_tables(kind: Kind, seed: int, n: int = 60) -> tuple[LandmarkTable, LandmarkTable]:
    rng = np.random.default_rng(seed)
    base = rng.uniform(0, 80, (n, 2))
    if kind is Kind.PO:
        a = [[p.tolist()] for p in base]
        b = [[(p + rng.normal(0, 0.15, 2)).tolist()] for p in base[: n // 2]]
        b += [[p.tolist()] for p in rng.uniform(0, 80, (n // 3, 2))]
    elif kind is Kind.DL:
        d = rng.normal(0, 1, (n, 2))
        d = 1.5 * d / np.linalg.norm(d, axis=1, keepdims=True)
        a = [[(p - q).tolist(), (p + q).tolist()] for p, q in zip(base, d, strict=True)]
        b = [
            [(p + q + rng.normal(0, 0.1, 2)).tolist(), (p - q).tolist()]
            for p, q in zip(base[: n // 2], d[: n // 2], strict=True)
        ]
    else:
        a = [line_from(int(s), 4).tolist() for s in rng.integers(0, 10_000, n // 4)]
        a = [(np.asarray(g) + base[i] * [0, 1]).tolist() for i, g in enumerate(a)]
        b = [
            (np.asarray(g) + np.array([rng.uniform(-3, 3), rng.normal(0, 0.3)])).tolist() for g in a
        ]
    sig_b = 0.2 if kind is Kind.PO else 0.1
    return table(kind, a, 0.1), table(kind, b, sig_b)


@pytest.mark.parametrize("kind", list(Kind))
@pytest.mark.parametrize("gate", list(GateType))
@pytest.mark.parametrize("mode", list(CovarianceMode))
def test_cost_matrix_index_equals_all_pairs(
    kind: Kind, gate: GateType, mode: CovarianceMode
) -> None:
    a, b = random_tables(kind, 7)
    assoc = AssociationConfig(gate=gate, covariance=mode, rect_lx_m=0.4, rect_ly_m=0.3)
    fast = cost_matrix(a, b, assoc)
    slow = cost_matrix(a, b, assoc, all_pairs=True)
    assert len(fast) > 0
    np.testing.assert_array_equal(fast.rows, slow.rows)
    np.testing.assert_array_equal(fast.cols, slow.cols)
    np.testing.assert_allclose(fast.pair_distance, slow.pair_distance)
    np.testing.assert_array_equal(fast.pair_swapped, slow.pair_swapped)


def test_cost_matrix_gates_and_dense() -> None:
    a = table(Kind.PO, [[[0, 0]], [[10, 0]]], 0.1)
    b = table(Kind.PO, [[[0.2, 0]], [[10.5, 0]], [[30, 0]]], 0.1)
    res = cost_matrix(a, b, AssociationConfig())  # S = 0.02 I, γ = 9.21 → |v| ≤ 0.43 m
    d = res.distance
    assert d.shape == (2, 3)
    assert d[0, 0] == pytest.approx(0.2 / math.sqrt(0.02))
    assert np.isinf(d[1, 1]) and np.isinf(d[0, 1]) and np.isinf(d[:, 2]).all()
    np.testing.assert_allclose(res.residual[0, 0], d[0, 0])
    rect = cost_matrix(a, b, AssociationConfig(gate=GateType.RECTANGULAR, rect_lx_m=0.6))
    assert np.isfinite(rect.distance[1, 1]) and np.isfinite(rect.distance[0, 0])
    sub = res.subset([True, False], [True, True, False])
    assert sub.shape == (1, 2) and sub.distance[0, 0] == pytest.approx(d[0, 0])


def test_cost_matrix_dl_pairing_reported() -> None:
    a = table(Kind.DL, [[[0, 0], [3, 0]], [[10, 0], [13, 0]]])
    b = table(Kind.DL, [[[13, 0.05], [10, 0]], [[0, 0], [3, 0.05]]])
    res = cost_matrix(a, b, AssociationConfig())
    assert res.swapped[1, 0] and not res.swapped[0, 1]
    assert np.isinf(res.distance[0, 0])


def test_cost_matrix_pl_gate_is_metric() -> None:
    a = table(Kind.PL, [[[0, 0], [50, 0]]])
    b = table(Kind.PL, [[[0, 0.7], [50, 0.7]], [[0, 0.8], [50, 0.8]], [[0, -1.4], [50, -1.4]]])
    res = cost_matrix(a, b, AssociationConfig(pl_gate_m=0.75))
    assert res.distance[0, 0] == pytest.approx(0.7)
    assert np.isinf(res.distance[0, 1:]).all()
    # residual: 0.7 / sqrt(0.1² + 0.1²)
    assert res.residual[0, 0] == pytest.approx(0.7 / math.hypot(0.1, 0.1))


def test_cost_matrix_empty_and_errors() -> None:
    a = table(Kind.PO, [[[0, 0]]])
    empty = LandmarkTable.empty(Kind.PO)
    assert cost_matrix(a, empty, AssociationConfig()).distance.shape == (1, 0)
    assert cost_matrix(empty, a, AssociationConfig()).distance.shape == (0, 1)
    with pytest.raises(MapError, match="without covariance"):
        cost_matrix(a, table(Kind.PO, [[[0, 0]]], None), AssociationConfig())
    with pytest.raises(MapError, match="cannot compare"):
        cost_matrix(a, table(Kind.DL, [[[0, 0], [1, 0]]]), AssociationConfig())
    with pytest.raises(MapError):
        pair_costs(a, table(Kind.DL, [[[0, 0], [1, 0]]]), [0], [0], AssociationConfig())


def test_fill_missing_cov() -> None:
    t = table(Kind.DL, [[[0, 0], [1, 0]]], None)
    f = fill_missing_cov(t, 0.3)
    np.testing.assert_allclose(f.cov, np.tile(0.09 * I2, (2, 1, 1)))
    full = table(Kind.DL, [[[0, 0], [1, 0]]], 0.5)
    assert fill_missing_cov(full, 0.3) is full
    with pytest.raises(MapError):
        fill_missing_cov(t, 0.0)


# --------------------------------------------------------------------------------------------
# Prepared polyline sets (the TFM's per-cycle path) equal the table path


def _random_lines(rng: np.random.Generator, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    counts = rng.integers(2, 7, n)
    off = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    xy = np.concatenate(
        [
            np.column_stack([np.sort(rng.uniform(0, 20, c)), rng.normal(0.0, 0.3, c) + 2.0 * i])
            for i, c in enumerate(counts)
        ]
    )
    cov = np.zeros((xy.shape[0], 2, 2))
    cov[:, 0, 0] = rng.uniform(0.001, 0.05, xy.shape[0])
    cov[:, 1, 1] = rng.uniform(0.001, 0.05, xy.shape[0])
    return xy, cov, off


def _pl_table_of(xy: np.ndarray, cov: np.ndarray, off: np.ndarray) -> LandmarkTable:
    lms = [
        Landmark(Kind.PL, "solid", xy[off[i] : off[i + 1]], cov[off[i] : off[i + 1]])
        for i in range(off.size - 1)
    ]
    return LandmarkTable.from_landmarks(Kind.PL, lms)


@pytest.mark.parametrize("seed", range(6))
def test_pl_distances_sets_equal_tables(seed: int) -> None:
    rng = np.random.default_rng(seed)
    t_xy, t_cov, t_off = _random_lines(rng, 4)
    m_xy, m_cov, m_off = _random_lines(rng, 5)
    m_xy[:, 1] += rng.normal(0.0, 0.2)
    ti = np.repeat(np.arange(4), 5).astype(np.int64)
    mi = np.tile(np.arange(5), 4).astype(np.int64)
    for mode in (TRACK, INNOV):
        ref = pl_distances(
            _pl_table_of(t_xy, t_cov, t_off), _pl_table_of(m_xy, m_cov, m_off), ti, mi, mode
        )
        got = pl_distances_sets(
            PolylineSet.from_arrays(t_xy, t_cov, t_off),
            PolylineSet.from_arrays(m_xy, m_cov, m_off),
            ti,
            mi,
            mode,
        )
        assert np.any(np.isfinite(ref.distance_m))
        for name in ("distance_m", "residual", "sigma_lat_m", "area_m2", "s_track_m"):
            np.testing.assert_array_equal(getattr(got, name), getattr(ref, name))
        np.testing.assert_array_equal(got.reversed, ref.reversed)


def test_polyline_set_groups_subset_equals_own_set() -> None:
    rng = np.random.default_rng(3)
    xy, cov, off = _random_lines(rng, 7)
    groups = np.array([0, 2, 2, 5, 7], dtype=np.int64)  # one empty group
    whole = PolylineSet.from_arrays(xy, cov, off, groups=groups)
    for g0, g1 in itertools.pairwise(groups.tolist()):
        if g1 == g0:
            continue
        v0, v1 = off[g0], off[g1]
        own = PolylineSet.from_arrays(xy[v0:v1], cov[v0:v1], off[g0 : g1 + 1] - v0)
        sub = whole.subset(g0, g1)
        assert len(sub) == g1 - g0
        for name in ("xy", "cov", "offsets", "s_vert", "length", "seg_dir", "tangent", "line_of"):
            np.testing.assert_array_equal(getattr(sub, name), getattr(own, name))
        assert all(a.equals_exact(b, 0.0) for a, b in zip(sub.geoms, own.geoms, strict=True))


def test_dl_distance_broadcasts_to_a_matrix() -> None:
    rng = np.random.default_rng(5)
    et, em = rng.normal(0, 2, (3, 2, 2)), rng.normal(0, 2, (4, 2, 2))
    ct = np.tile(np.eye(2) * 0.2, (3, 2, 1, 1))
    cm = np.tile(np.eye(2) * 0.1, (4, 2, 1, 1))
    d2, sw = dl_distance_sq(et[:, None], em[None], ct[:, None], cm[None], INNOV)
    assert d2.shape == sw.shape == (3, 4)
    for i in range(3):
        for j in range(4):
            r2, rs = dl_distance_sq(et[[i]], em[[j]], ct[[i]], cm[[j]], INNOV)
            assert d2[i, j] == r2[0] and sw[i, j] == rs[0]


@pytest.mark.parametrize("nudge", [-1e-13, 0.0, 1e-13])
def test_a_vertex_on_a_cut_is_counted_once(nudge: float) -> None:
    """A cut that falls on a vertex (up to round-off) yields the same clipped line."""
    from lbl.distances import CUT_EPS_M, MIN_OVERLAP_M, PolylineSet
    from lbl.kernels import pl_pair_geometry

    cov = np.tile(np.eye(2) * 0.01, (4, 1, 1))
    t = PolylineSet.from_arrays(
        np.array([[0.0, 0.0], [1.0, 0.0], [2.0, 0.0], [3.0, 0.0]]), cov, np.array([0, 4])
    )
    m = PolylineSet.from_arrays(
        np.array([[1.0 + nudge, 0.5], [2.0 - nudge, 0.5]]), cov[:2], np.array([0, 2])
    )
    fields = [(s.xy, s.cov, s.offsets, s.s_vert, s.seg_dir, s.tangent) for s in (t, m)]
    *_, lengths, sigmas, ring, ring_off = pl_pair_geometry(
        *fields[0], *fields[1], np.array([0]), np.array([0]), CUT_EPS_M, MIN_OVERLAP_M
    )
    assert ring.shape == (4, 2) and ring_off.tolist() == [0, 4]
    np.testing.assert_allclose(ring[:2], [[1.0, 0.0], [2.0, 0.0]], atol=1e-12)
    np.testing.assert_allclose(lengths, [1.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(sigmas, [0.1, 0.1])
