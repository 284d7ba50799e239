"""Frames and transforms (spec §2)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl import frames as fr
from lbl.errors import LblError
from lbl.motion import MotionBuffer

lon = st.floats(-179.0, 179.0)
lat = st.floats(-84.0, 84.0)
offset = st.floats(-50_000.0, 50_000.0)


@settings(max_examples=200, deadline=None)
@given(lon, lat, offset, offset)
def test_enu_round_trip_below_1mm_within_50km(lon0: float, lat0: float, e: float, n: float) -> None:
    frame = fr.LocalFrame(lon0, lat0)
    if np.hypot(e, n) > 50_000.0:
        e, n = e / 2, n / 2
    lonlat = frame.to_wgs84([[e, n]])
    back = frame.to_enu(lonlat)
    assert np.hypot(*(back[0] - [e, n])) < 1e-3


@settings(max_examples=100, deadline=None)
@given(lon, lat, st.floats(-0.4, 0.4), st.floats(-0.4, 0.4))
def test_wgs84_enu_wgs84_round_trip(lon0: float, lat0: float, dlon: float, dlat: float) -> None:
    frame = fr.LocalFrame(lon0, lat0)
    ll = np.array([[lon0 + dlon, lat0 + dlat]])
    back = frame.to_wgs84(frame.to_enu(ll))
    # 1 mm is ~9e-9 degrees of latitude
    assert np.abs(back - ll).max() < 1e-8


def test_enu_known_values() -> None:
    frame = fr.LocalFrame(0.0, 0.0)
    # one degree of longitude at the equator is a * pi / 180 metres along the tangent plane
    # (minus the tiny curvature drop)
    xy = frame.to_enu([[0.001, 0.0], [0.0, 0.001]])
    assert xy[0, 0] == pytest.approx(fr.WGS84_A * np.radians(0.001), rel=1e-6)
    assert abs(xy[0, 1]) < 1e-6
    assert xy[1, 1] == pytest.approx(110.574, rel=1e-3)


def test_ecef_and_spec_rotation_agree_with_pyproj_pipeline() -> None:
    frame = fr.LocalFrame(8.4, 49.0)
    ll = np.array([[8.41, 49.005], [8.39, 48.99]])
    ecef = fr.wgs84_to_ecef(ll)
    enu3 = frame.ecef_to_enu(ecef)
    assert np.allclose(enu3[:, :2], frame.to_enu(ll), atol=1e-6)
    assert np.allclose(frame.enu_to_ecef(enu3), ecef, atol=1e-6)
    back, h = fr.ecef_to_wgs84(ecef)
    assert np.allclose(back, ll, atol=1e-10) and np.allclose(h, 0.0, atol=1e-6)


def test_wgs84_to_ecef_formula() -> None:
    lam, phi = np.radians(8.4), np.radians(49.0)
    n = fr.WGS84_A / np.sqrt(1 - fr.WGS84_E2 * np.sin(phi) ** 2)
    want = [
        n * np.cos(phi) * np.cos(lam),
        n * np.cos(phi) * np.sin(lam),
        n * (1 - fr.WGS84_E2) * np.sin(phi),
    ]
    assert np.allclose(fr.wgs84_to_ecef([[8.4, 49.0]])[0], want, atol=1e-6)


def test_frame_rejects_bad_origin() -> None:
    with pytest.raises(LblError):
        fr.LocalFrame(200.0, 0.0)
    with pytest.raises(LblError):
        fr.LocalFrame.around(np.zeros((0, 2)))


poses = st.tuples(st.floats(-1e3, 1e3), st.floats(-1e3, 1e3), st.floats(-np.pi, np.pi))


@given(poses, poses)
def test_compose_inverse_identities(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> None:
    pa, pb = np.array(a), np.array(b)
    ident = fr.se2_compose(pa, fr.se2_inverse(pa))
    assert np.allclose(ident, 0.0, atol=1e-9)
    assert np.allclose(fr.se2_compose(fr.se2_inverse(pa), pa), 0.0, atol=1e-9)
    rel = fr.se2_relative(pa, pb)
    again = fr.se2_compose(pa, rel)
    assert np.allclose(again[:2], pb[:2], atol=1e-8)
    assert abs(fr.wrap_angle(again[2] - pb[2])) < 1e-9


@given(poses, st.tuples(st.floats(-100, 100), st.floats(-100, 100)))
def test_apply_and_apply_inverse(p: tuple[float, float, float], q: tuple[float, float]) -> None:
    pose, xy = np.array(p), np.array([q])
    assert np.allclose(fr.se2_apply_inverse(pose, fr.se2_apply(pose, xy)), xy, atol=1e-9)


def test_apply_known_value() -> None:
    pose = np.array([1.0, 2.0, np.pi / 2])
    assert np.allclose(fr.se2_apply(pose, [[1.0, 0.0]]), [[1.0, 3.0]])


def test_interpolation_linear_position_shortest_arc_yaw() -> None:
    t = np.array([0.0, 10.0])
    p = np.array([[0.0, 0.0, np.radians(170)], [10.0, 20.0, np.radians(-170)]])
    out = fr.se2_interpolate([5.0, -1.0, 11.0], t, p)
    assert np.allclose(out[0, :2], [5.0, 10.0])
    assert abs(abs(out[0, 2]) - np.pi) < 1e-9  # through 180°, not through 0°
    assert np.allclose(out[1], p[0]) and np.allclose(out[2], p[1])


def test_bearing_yaw() -> None:
    assert fr.bearing_to_yaw(0.0) == pytest.approx(np.pi / 2)
    assert fr.bearing_to_yaw(90.0) == pytest.approx(0.0)
    assert fr.bearing_to_yaw(180.0) == pytest.approx(-np.pi / 2)
    assert fr.yaw_to_bearing(np.pi) == pytest.approx(270.0)
    b = np.linspace(0, 359, 50)
    assert np.allclose(fr.yaw_to_bearing(fr.bearing_to_yaw(b)), b)


def test_wrap_angle_range() -> None:
    a = fr.wrap_angle(np.linspace(-20, 20, 1001))
    assert a.min() > -np.pi and a.max() <= np.pi


def test_rotate_cov() -> None:
    cov = np.diag([4.0, 1.0])
    rot = fr.rotate_cov(cov, np.pi / 2)
    assert np.allclose(rot, np.diag([1.0, 4.0]))
    many = fr.rotate_cov(np.broadcast_to(cov, (3, 2, 2)), np.array([0.0, np.pi, 0.3]))
    assert many.shape == (3, 2, 2)
    assert np.allclose(np.linalg.eigvalsh(many), [[1.0, 4.0]] * 3)


def test_mounting_planar_and_tilted() -> None:
    left = fr.Mounting(2.0, 1.0, 0.97, yaw_deg=90.0)
    assert np.allclose(left.srf_to_vrf([[3.0, 0.0]]), [[2.0, 4.0]])
    cov = left.cov_srf_to_vrf(np.diag([4.0, 1.0])[None])
    assert np.allclose(cov[0], np.diag([1.0, 4.0]))
    # a camera pitched down by 10°: a 3-D point on its optical axis lands ahead on the road
    pitched = fr.Mounting(1.9, 0.0, 1.3, pitch_deg=10.0)
    d = 1.3 / np.sin(np.radians(10.0))
    xy = pitched.srf_to_vrf([[d, 0.0, 0.0]])
    assert np.allclose(xy, [[1.9 + d * np.cos(np.radians(10.0)), 0.0]], atol=1e-9)
    zyx = fr.rotation_zyx(0.1, 0.2, 0.3)
    assert np.allclose(zyx @ zyx.T, np.eye(3))


def _random_buffer(rng: np.random.Generator, max_step_ns: int) -> tuple[MotionBuffer, np.ndarray]:
    """A motion buffer of 1–29 random poses whose headings cross ±π, and its stamps."""
    n = int(rng.integers(1, 30))
    t = np.cumsum(rng.integers(10_000_000, max_step_ns, n)).astype(np.int64)
    poses = np.column_stack(
        [rng.normal(0, 5, (n, 2)), fr.wrap_angle(3.0 + np.cumsum(rng.normal(0, 0.3, n)))]
    )
    return MotionBuffer(t, poses), t


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_motion_relative_equals_se2_relative_of_the_interpolated_poses(seed: int) -> None:
    """The scalar fast path of ``MotionBuffer.relative``: inside, at the ends, beyond them
    (clamped), with headings that cross ±π between samples."""
    rng = np.random.default_rng(seed)
    buf, t = _random_buffer(rng, 50_000_000)
    stamps = [int(t[0]) - 5, int(t[-1]) + 5, *rng.integers(int(t[0]), int(t[-1]) + 1, 6).tolist()]
    for a in stamps:
        for b in stamps[:4]:
            want = fr.se2_relative(*buf.pose_at(np.array([a, b])))
            np.testing.assert_allclose(buf.relative(a, b), want, rtol=1e-12, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Scalar twins: bit for bit the array functions


def _wrap_reference(a: np.ndarray) -> np.ndarray:
    """The array formula of :func:`lbl.frames.wrap_angle` (with its temporaries)."""
    w = np.mod(a + np.pi, 2.0 * np.pi) - np.pi
    return np.asarray(np.where(w == -np.pi, np.pi, w))


def _same_bits(a: object, b: object) -> bool:
    """Equal values, NaNs in the same places and zeros of the same sign."""
    x, y = np.asarray(a, dtype=np.float64), np.asarray(b, dtype=np.float64)
    return bool(
        np.array_equal(x, y, equal_nan=True) and np.array_equal(np.signbit(x), np.signbit(y))
    )


def _angles_at_the_seams() -> np.ndarray:
    """Odd multiples of π (where (−π, π] wraps), their neighbouring floats, zeros, huge and
    non-finite values."""
    k = np.arange(-41, 42, 2) * np.pi
    return np.concatenate(
        [
            k,
            np.nextafter(k, np.inf),
            np.nextafter(k, -np.inf),
            [0.0, -0.0, 5e-324, -5e-324, 2 * np.pi, -2 * np.pi, 1e300, -1e300],
            [np.nan, np.inf, -np.inf],
        ]
    )


@given(st.floats(allow_nan=True, allow_infinity=True))
def test_wrap_angle_scalar_is_wrap_angle_bit_for_bit(a: float) -> None:
    with np.errstate(invalid="ignore"):
        want = _wrap_reference(np.asarray(a))
        assert _same_bits(fr.wrap_angle_scalar(a), want)
        assert _same_bits(fr.wrap_angle(a), want)
        assert isinstance(fr.wrap_angle(a), np.ndarray)


def test_wrap_angle_at_the_seams_is_the_reference_formula() -> None:
    a = _angles_at_the_seams()
    with np.errstate(invalid="ignore"):
        want = _wrap_reference(a)
        assert _same_bits(fr.wrap_angle(a), want)
        assert _same_bits(fr.wrap_angle(a[:, None].T), want[None])  # any shape
        assert _same_bits(fr.wrap_angle(a[::3]), want[::3])  # strided input
        assert _same_bits([fr.wrap_angle_scalar(float(v)) for v in a], want)
    assert fr.wrap_angle_scalar(-math.pi) == math.pi and fr.wrap_angle_scalar(math.pi) == math.pi


@given(poses, poses)
def test_se2_compose_scalar_is_se2_compose_bit_for_bit(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> None:
    assert _same_bits(fr.se2_compose_scalar(a, b), fr.se2_compose(a, b))


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_motion_scalar_queries_are_the_array_queries_bit_for_bit(seed: int) -> None:
    """``pose_of``, ``relative_of`` and ``speed_of`` of one stamp: inside, at the samples, at
    and beyond the ends (clamped), with headings that cross ±π between samples."""
    rng = np.random.default_rng(seed)
    buf, t = _random_buffer(rng, 150_000_000)
    n = t.shape[0]
    inside = rng.integers(int(t[0]), int(t[-1]) + 1, 8).tolist()
    stamps = [int(t[0]) - 5, int(t[-1]) + 5, int(t[0]), int(t[-1]), int(t[n // 2]), *inside]
    for a in stamps:
        assert _same_bits(buf.pose_of(a), buf.pose_at(np.array([a]))[0])
        assert _same_bits(buf.speed_of(a), buf.speed_at(np.array([a]))[0])
        assert _same_bits(buf.speed_of(a, 50_000_000), buf.speed_at([a], 50_000_000)[0])
        for b in stamps[:4]:
            assert _same_bits(buf.relative_of(a, b), buf.relative(a, b))
