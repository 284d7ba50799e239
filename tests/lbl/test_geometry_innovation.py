"""FOV tests (spec §6.5), RDP, projections and track innovation (spec §6.6)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from lbl.config import PositionUpdate
from lbl.geometry import (
    arc_length,
    interpolate_polyline,
    points_in_convex_polygon,
    project_onto_polyline,
    rdp_indices,
)
from lbl.innovation import UpdateRule, fuse_covariance, fuse_polylines, inverse_2x2

TRAPEZOID = np.array([[5.0, -5.0], [30.0, -12.5], [30.0, 12.5], [5.0, 5.0]])  # front camera


@pytest.mark.parametrize(
    ("point", "inside"),
    [
        ((10.0, 0.0), True),
        ((29.9, 12.0), True),
        ((5.0, 0.0), True),  # on the border
        ((4.9, 0.0), False),
        ((10.0, 7.0), False),  # beside the narrow end
        ((31.0, 0.0), False),
        ((-10.0, 0.0), False),
    ],
)
def test_fov_inside_outside(point: tuple[float, float], inside: bool) -> None:
    assert points_in_convex_polygon([point], TRAPEZOID)[0] == inside


@given(st.floats(-50, 50), st.floats(-50, 50))
def test_fov_agrees_with_shapely(x: float, y: float) -> None:
    import shapely

    poly = shapely.Polygon(TRAPEZOID)
    mine = bool(points_in_convex_polygon([[x, y]], TRAPEZOID)[0])
    d = poly.exterior.distance(shapely.Point(x, y))
    if d > 1e-6:
        assert mine == poly.contains(shapely.Point(x, y))


def test_rdp_keeps_corners_and_ends() -> None:
    line = np.array([[0, 0], [1, 0.01], [2, -0.01], [3, 0], [3, 1], [3, 2.02], [3, 3]], float)
    idx = rdp_indices(line, 0.05)
    assert idx.tolist() == [0, 3, 6]
    assert rdp_indices(line[:2], 0.05).tolist() == [0, 1]


def test_projection_and_interpolation() -> None:
    line = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    s, foot, d = project_onto_polyline([[5.0, 1.0], [11.0, 5.0], [-3.0, 0.0]], line)
    assert s.tolist() == pytest.approx([5.0, 15.0, 0.0])
    assert np.allclose(foot, [[5.0, 0.0], [10.0, 5.0], [0.0, 0.0]])
    assert d[0] > 0 and d[1] < 0  # left of the line, right of the line
    assert arc_length(line)[-1] == 20.0
    assert interpolate_polyline(line, [15.0]).tolist() == [[10.0, 5.0]]


@pytest.mark.parametrize("method", list(PositionUpdate))
def test_position_update_methods(method: PositionUpdate) -> None:
    rule = UpdateRule(method, alpha=0.25)
    t, b = np.array([0.0, 0.0]), np.array([4.0, 0.0])
    cov = np.eye(2)
    out = rule.fuse(t, b, sightings=4, track_cov=cov, meas_cov=3 * cov, length_ratio=3.0)
    want = {
        PositionUpdate.NEWEST: 4.0,
        PositionUpdate.EXPONENTIAL: 1.0,  # 0.25·4
        PositionUpdate.MOVING_AVERAGE: 1.0,  # 4/4
        PositionUpdate.ARITHMETIC_MEAN: 1.0,
        PositionUpdate.LENGTH_WEIGHTED: 3.0,  # (0 + 3·4)/(1 + 3): the longer one counts more
        PositionUpdate.COVARIANCE_WEIGHTED: 1.0,  # weights 1 : 1/3
    }[method]
    assert out.tolist() == pytest.approx([want, 0.0])


def test_arithmetic_mean_recursion_is_the_mean() -> None:
    rule = UpdateRule(PositionUpdate.ARITHMETIC_MEAN)
    rng = np.random.default_rng(1)
    xs = rng.normal(size=(20, 2))
    est = xs[0]
    for h, x in enumerate(xs[1:], start=2):
        est = rule.fuse(est, x, sightings=h)
    assert np.allclose(est, xs.mean(axis=0))


def test_least_squares_covariance() -> None:
    a, b = np.diag([1.0, 4.0]), np.diag([1.0, 4.0])
    assert np.allclose(fuse_covariance(a, b), np.diag([0.5, 2.0]))
    m = np.array([[2.0, 0.5], [0.5, 1.0]])
    assert np.allclose(inverse_2x2(m) @ m, np.eye(2))


def _cov(n: int, s: float = 0.01) -> np.ndarray:
    return np.tile(np.eye(2) * s, (n, 1, 1))


def test_polyline_update_keeps_overhangs() -> None:
    rule = UpdateRule(PositionUpdate.EXPONENTIAL, 0.5)
    track = np.array([[0.0, 0.0], [10.0, 0.0]])
    meas = np.array([[5.0, 0.2], [15.0, 0.2]])
    out = fuse_polylines(track, _cov(2), meas, _cov(2), rule, sightings=2, rdp_tolerance_m=0.05)
    assert out.xy[0].tolist() == pytest.approx([0.0, 0.0])  # the track's overhang
    assert out.xy[-1].tolist() == pytest.approx([15.0, 0.2])  # the measurement's overhang
    _, _, d = project_onto_polyline([[7.5, 0.1]], out.xy)
    assert abs(d[0]) < 0.02  # the overlap moved half-way
    # a measurement running the other way gives the same line
    rev = fuse_polylines(
        track, _cov(2), meas[::-1], _cov(2), rule, sightings=2, rdp_tolerance_m=0.05
    )
    assert np.allclose(rev.xy, out.xy)
    # a measurement inside the track keeps the track's ends
    inner = np.array([[3.0, 0.2], [6.0, 0.2]])
    mid = fuse_polylines(track, _cov(2), inner, _cov(2), rule, sightings=2, rdp_tolerance_m=0.05)
    assert mid.xy[0].tolist() == pytest.approx([0.0, 0.0])
    assert mid.xy[-1].tolist() == pytest.approx([10.0, 0.0])
    assert mid.cov.shape == (mid.xy.shape[0], 2, 2)
    # fused covariance smaller than either on the overlap
    k = int(np.argmin(np.abs(mid.xy[:, 0] - 3.0)))
    assert mid.cov[k, 0, 0] <= 0.01


@pytest.mark.parametrize("method", list(PositionUpdate))
def test_fuse_with_covariance_equals_fuse_and_fuse_covariance(method: PositionUpdate) -> None:
    rng = np.random.default_rng(11)
    t, b = rng.normal(size=(3, 2)), rng.normal(size=(3, 2))
    a = rng.normal(size=(3, 2, 2))
    ct = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(2)
    cm = ct[::-1] * 2.0
    rule = UpdateRule(method, alpha=0.3)
    xy, cov = rule.fuse_with_covariance(
        t, b, sightings=3, track_cov=ct, meas_cov=cm, length_ratio=1.5
    )
    ref = rule.fuse(t, b, sightings=3, track_cov=ct, meas_cov=cm, length_ratio=1.5)
    np.testing.assert_array_equal(xy, ref)
    np.testing.assert_array_equal(cov, fuse_covariance(ct, cm))
