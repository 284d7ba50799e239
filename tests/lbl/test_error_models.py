"""Sensor error models (spec §4.2): hand-computed values, Jacobians, invariants."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formats.vehicle_config import default_vehicle_config
from lbl.config import ErrorModel
from lbl.error_models import (
    MIN_RANGE_M,
    camera_covariance,
    lidar_covariance,
    sensor_covariance,
)
from lbl.errors import ConfigError, InputError

SIGMA_ALPHA = math.radians(3.0)


def _sigmas(cov: np.ndarray) -> tuple[float, float]:
    return float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1]))


# --------------------------------------------------------------------------------------------
# Lidar


def test_lidar_straight_ahead_at_10_m() -> None:
    cov = lidar_covariance(np.array([[10.0, 0.0]]), 0.10, SIGMA_ALPHA)
    sx, sy = _sigmas(cov[0])
    assert sx == pytest.approx(0.10)
    assert sy == pytest.approx(0.5236, abs=1e-4)  # 10 m · 3° in radians
    assert cov[0, 0, 1] == pytest.approx(0.0, abs=1e-15)


def test_lidar_lateral_sigma_grows_linearly_with_range() -> None:
    xy = np.array([[5.0, 0.0], [10.0, 0.0], [20.0, 0.0]])
    sy = np.sqrt(lidar_covariance(xy, 0.1, SIGMA_ALPHA)[:, 1, 1])
    np.testing.assert_allclose(sy / sy[0], [1.0, 2.0, 4.0])


def test_lidar_at_90_degrees_swaps_the_axes() -> None:
    cov = lidar_covariance(np.array([[0.0, 10.0]]), 0.10, SIGMA_ALPHA)[0]
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), [10 * SIGMA_ALPHA, 0.10], atol=1e-12)


def test_lidar_equals_the_polar_jacobian_propagation() -> None:
    rng = np.random.default_rng(7)
    xy = rng.uniform(-30, 30, size=(50, 2))
    d, a = np.hypot(xy[:, 0], xy[:, 1]), np.arctan2(xy[:, 1], xy[:, 0])
    sd, sa = 0.07, math.radians(1.5)
    for i in range(len(xy)):
        J = np.array([[np.cos(a[i]), -d[i] * np.sin(a[i])], [np.sin(a[i]), d[i] * np.cos(a[i])]])
        expected = J @ np.diag([sd**2, sa**2]) @ J.T
        np.testing.assert_allclose(lidar_covariance(xy[i], sd, sa)[0], expected, atol=1e-14)


def test_lidar_at_the_sensor_is_clamped_not_singular() -> None:
    cov = lidar_covariance(np.array([[0.0, 0.0], [MIN_RANGE_M, 0.0]]), 0.1, SIGMA_ALPHA)
    assert np.all(np.isfinite(cov))
    np.testing.assert_allclose(cov[0], cov[1])
    assert np.all(np.linalg.eigvalsh(cov[0]) > 0)


# --------------------------------------------------------------------------------------------
# Camera


C_FRONT, H_FRONT = 1484.0, 1.30


def test_camera_longitudinal_sigma_hand_computed() -> None:
    cov = camera_covariance(np.array([[10.0, 0.0]]), C_FRONT, H_FRONT, 1.0)[0]
    sx, sy = _sigmas(cov)
    assert sx == pytest.approx(100.0 / (1484.0 * 1.30))  # x² / (c h) · 1 px = 0.05183 m
    assert sx == pytest.approx(0.05183, abs=1e-5)
    assert sy == pytest.approx(10.0 / 1484.0)  # on the axis: x / c
    assert cov[0, 1] == 0.0


def test_camera_longitudinal_sigma_grows_with_the_square_of_distance() -> None:
    xy = np.array([[5.0, 0.0], [10.0, 0.0], [20.0, 0.0], [40.0, 0.0]])
    sx = np.sqrt(camera_covariance(xy, C_FRONT, H_FRONT)[:, 0, 0])
    np.testing.assert_allclose(sx / sx[0], [1.0, 4.0, 16.0, 64.0])


def test_camera_lateral_sigma_grows_with_x_and_offset() -> None:
    xy = np.array([[10.0, 0.0], [20.0, 0.0], [10.0, 3.0], [10.0, -3.0]])
    sy = np.sqrt(camera_covariance(xy, C_FRONT, H_FRONT)[:, 1, 1])
    assert sy[1] == pytest.approx(2 * sy[0])
    assert sy[2] == pytest.approx(sy[0] * math.sqrt(1 + (3 / H_FRONT) ** 2))
    assert sy[2] == pytest.approx(sy[3])


def test_camera_equals_the_pinhole_jacobian_propagation() -> None:
    """Numerical Jacobian of (u, v) → (x = c h / v, y = u h / v) against the closed form."""
    c, h, s = 370.0, 0.97, 1.3
    rng = np.random.default_rng(3)
    xy = np.column_stack([rng.uniform(0.5, 30, 40), rng.uniform(-8, 8, 40)])

    def road(uv: np.ndarray) -> np.ndarray:
        return np.array([c * h / uv[1], uv[0] * h / uv[1]])

    for x, y in xy:
        uv = np.array([c * y / x, c * h / x])
        eps = 1e-6 * np.maximum(np.abs(uv), 1.0)
        J = np.column_stack(
            [(road(uv + e) - road(uv - e)) / (2 * e[k]) for k, e in enumerate(np.diag(eps))]
        )
        expected = s**2 * J @ J.T
        got = camera_covariance(np.array([[x, y]]), c, h, s)[0]
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-12)


@pytest.mark.parametrize("x", [MIN_RANGE_M / 2, 0.0, -1e-12, -3.0, -1e6])
def test_camera_at_or_behind_the_camera_is_clamped(x: float) -> None:
    cov = camera_covariance(np.array([[x, 0.4], [MIN_RANGE_M, 0.4]]), C_FRONT, H_FRONT)
    assert np.all(np.isfinite(cov))
    np.testing.assert_array_equal(cov[0], cov[1])
    assert np.all(np.linalg.eigvalsh(cov[0]) > 0)


# --------------------------------------------------------------------------------------------
# Invariants


coords = st.floats(-80.0, 80.0, allow_nan=False)


@settings(max_examples=200, deadline=None)
@given(
    x=coords,
    y=coords,
    sigma_d=st.floats(0.005, 1.0),
    sigma_alpha_deg=st.floats(0.01, 10.0),
)
def test_lidar_covariance_is_symmetric_positive_definite(
    x: float, y: float, sigma_d: float, sigma_alpha_deg: float
) -> None:
    cov = lidar_covariance(np.array([[x, y]]), sigma_d, math.radians(sigma_alpha_deg))[0]
    assert np.all(np.isfinite(cov))
    assert cov[0, 1] == cov[1, 0]
    assert np.linalg.det(cov) > 0 and cov[0, 0] > 0
    # the eigenvalues are the radial and the cross-range variance
    cross = max(math.hypot(x, y), MIN_RANGE_M) * math.radians(sigma_alpha_deg)
    np.testing.assert_allclose(
        np.sort(np.linalg.eigvalsh(cov)), np.sort([sigma_d**2, cross**2]), rtol=1e-6, atol=1e-14
    )


@settings(max_examples=200, deadline=None)
@given(
    x=st.floats(-5.0, 60.0, allow_nan=False),
    y=st.floats(-20.0, 20.0, allow_nan=False),
    focal=st.floats(100.0, 3000.0),
    height=st.floats(0.2, 3.0),
    sigma_px=st.floats(0.1, 5.0),
)
def test_camera_covariance_is_symmetric_positive_definite(
    x: float, y: float, focal: float, height: float, sigma_px: float
) -> None:
    cov = camera_covariance(np.array([[x, y]]), focal, height, sigma_px)[0]
    assert np.all(np.isfinite(cov))
    assert cov[0, 1] == cov[1, 0]
    assert cov[0, 0] > 0 and cov[1, 1] > 0
    # det = σ⁴ x⁶ / (c⁴ h²) > 0 in closed form; compare relative to it (it is tiny near the car)
    xe = max(x, MIN_RANGE_M)
    det = cov[0, 0] * cov[1, 1] - cov[0, 1] ** 2
    assert det == pytest.approx(sigma_px**4 * xe**6 / (focal**4 * height**2), rel=1e-6)


@settings(max_examples=50, deadline=None)
@given(n=st.integers(0, 30), seed=st.integers(0, 2**32 - 1))
def test_vectorised_equals_one_by_one(n: int, seed: int) -> None:
    xy = np.random.default_rng(seed).uniform(-20, 40, size=(n, 2))
    models: list[Callable[[np.ndarray], np.ndarray]] = [
        lambda p: lidar_covariance(p, 0.1, SIGMA_ALPHA),
        lambda p: camera_covariance(p, 370.0, 0.97),
    ]
    for fn in models:
        out = fn(xy)
        assert out.shape == (n, 2, 2)
        for i in range(n):
            np.testing.assert_array_equal(out[i], fn(xy[i : i + 1])[0])


# --------------------------------------------------------------------------------------------
# Dispatch and bad input


def test_sensor_covariance_uses_the_configured_model() -> None:
    cfg = default_vehicle_config()
    xy = np.array([[10.0, 1.0], [4.0, -2.0]])
    extra = 0.05**2 * np.eye(2)  # the default sigma_extra, added in quadrature
    lidar = cfg.sensor("lidar")
    np.testing.assert_allclose(
        sensor_covariance(lidar, xy), lidar_covariance(xy, 0.10, SIGMA_ALPHA) + extra
    )
    left = cfg.sensor("fisheye_left")  # height from the mounting: 0.97 m
    np.testing.assert_allclose(
        sensor_covariance(left, xy), camera_covariance(xy, 370.0, 0.97) + extra
    )
    own = dataclasses.replace(
        left, error_model=ErrorModel("camera", focal_px=370.0, height_m=1.5, sigma_extra_m=0.0)
    )
    np.testing.assert_array_equal(sensor_covariance(own, xy), camera_covariance(xy, 370.0, 1.5))
    front = cfg.sensor("front_camera")
    np.testing.assert_allclose(
        sensor_covariance(front, xy), camera_covariance(xy, 1484.0, 1.3) + extra
    )


@pytest.mark.parametrize("bad", [[[np.nan, 0.0]], [[1.0, np.inf]], [[1.0, 2.0, 3.0]], [1.0]])
def test_bad_points_raise(bad: list[object]) -> None:
    with pytest.raises(InputError):
        lidar_covariance(np.array(bad, dtype=float), 0.1, SIGMA_ALPHA)
    with pytest.raises(InputError):
        camera_covariance(np.array(bad, dtype=float), 370.0, 1.0)


@pytest.mark.parametrize(
    "call",
    [
        lambda: lidar_covariance([[1.0, 0.0]], 0.0, SIGMA_ALPHA),
        lambda: lidar_covariance([[1.0, 0.0]], 0.1, -1.0),
        lambda: camera_covariance([[1.0, 0.0]], 0.0, 1.0),
        lambda: camera_covariance([[1.0, 0.0]], 370.0, math.nan),
        lambda: camera_covariance([[1.0, 0.0]], 370.0, 1.0, 0.0),
    ],
)
def test_bad_parameters_raise(call: object) -> None:
    with pytest.raises(ConfigError):
        call()  # type: ignore[operator]


def test_single_point_and_empty_input() -> None:
    assert lidar_covariance([3.0, 4.0], 0.1, SIGMA_ALPHA).shape == (1, 2, 2)
    assert camera_covariance(np.zeros((0, 2)), 370.0, 1.0).shape == (0, 2, 2)
