"""Frames and transforms (spec §2).

WGS84 appears only at the edges; everything in between is a local ENU tangent plane in metres.
Poses are SE(2) arrays ``[x, y, yaw]`` with yaw counter-clockwise from east (ENU) or from the
vehicle's x axis (VRF/OCCS), in radians. Files that carry a *heading* use the compass bearing,
clockwise from north, in degrees: ``bearing = 90° − yaw``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pyproj
from numpy.typing import ArrayLike, NDArray

from lbl.errors import LblError

FloatArray = NDArray[np.float64]

#: WGS84 ellipsoid (spec §2).
WGS84_A = 6378137.0
WGS84_F = 1.0 / 298.257223563
WGS84_E2 = WGS84_F * (2.0 - WGS84_F)

_GEODETIC = "EPSG:4979"  # lon, lat, ellipsoidal height
_ECEF = "EPSG:4978"


def _as_float(a: ArrayLike) -> FloatArray:
    return np.asarray(a, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Geodesy


def wgs84_to_ecef(lonlat_wgs84: ArrayLike, h_m: ArrayLike = 0.0) -> FloatArray:
    """Geodetic WGS84 to earth-centred earth-fixed coordinates.

    Args:
        lonlat_wgs84: (N, 2) longitude, latitude in degrees.
        h_m: (N,) or scalar ellipsoidal height, metres.

    Returns:
        (N, 3) ECEF x, y, z in metres.
    """
    ll = np.atleast_2d(_as_float(lonlat_wgs84))
    h = np.broadcast_to(_as_float(h_m), ll.shape[:1])
    x, y, z = _transformer(_GEODETIC, _ECEF).transform(ll[:, 0], ll[:, 1], h)
    return np.column_stack([x, y, z])


def ecef_to_wgs84(xyz_ecef: ArrayLike) -> tuple[FloatArray, FloatArray]:
    """ECEF to geodetic WGS84.

    Args:
        xyz_ecef: (N, 3) metres.

    Returns:
        ``(lonlat_wgs84, h_m)``: (N, 2) degrees and (N,) metres.
    """
    p = np.atleast_2d(_as_float(xyz_ecef))
    lon, lat, h = _transformer(_ECEF, _GEODETIC).transform(p[:, 0], p[:, 1], p[:, 2])
    return np.column_stack([lon, lat]), np.asarray(h, dtype=np.float64)


def enu_rotation(lon0_deg: float, lat0_deg: float) -> FloatArray:
    """The 3×3 rotation ECEF→ENU at an origin (spec §2): rows east, north, up."""
    lam, phi = np.radians(lon0_deg), np.radians(lat0_deg)
    sl, cl, sp, cp = np.sin(lam), np.cos(lam), np.sin(phi), np.cos(phi)
    return np.array([[-sl, cl, 0.0], [-sp * cl, -sp * sl, cp], [cp * cl, cp * sl, sp]])


_TRANSFORMERS: dict[tuple[str, str], pyproj.Transformer] = {}


def _transformer(src: str, dst: str) -> pyproj.Transformer:
    key = (src, dst)
    if key not in _TRANSFORMERS:
        _TRANSFORMERS[key] = pyproj.Transformer.from_crs(src, dst, always_xy=True)
    return _TRANSFORMERS[key]


@dataclass(frozen=True)
class LocalFrame:
    """A local ENU tangent plane at a WGS84 origin, with its pyproj transformer.

    Args:
        lon0_deg: origin longitude, degrees.
        lat0_deg: origin latitude, degrees.
        h0_m: origin ellipsoidal height, metres (2-D work keeps 0).

    >>> f = LocalFrame(8.4, 49.0)
    >>> np.allclose(f.to_enu([[8.4, 49.0]]), 0.0)
    True
    """

    lon0_deg: float
    lat0_deg: float
    h0_m: float = 0.0
    _pipe: Any = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        if not (-180.0 <= self.lon0_deg <= 180.0 and -90.0 <= self.lat0_deg <= 90.0):
            raise LblError(f"frame origin lon={self.lon0_deg}, lat={self.lat0_deg} out of range")
        pipeline = (
            "+proj=pipeline +step +proj=cart +ellps=WGS84 "
            f"+step +proj=topocentric +ellps=WGS84 +lon_0={self.lon0_deg!r} "
            f"+lat_0={self.lat0_deg!r} +h_0={self.h0_m!r}"
        )
        object.__setattr__(self, "_pipe", pyproj.Transformer.from_pipeline(pipeline))

    @classmethod
    def around(cls, lonlat_wgs84: ArrayLike) -> LocalFrame:
        """A frame at the centre of the bounding box of some WGS84 points, (N, 2) degrees."""
        ll = np.atleast_2d(_as_float(lonlat_wgs84))
        if ll.size == 0 or not np.all(np.isfinite(ll)):
            raise LblError("cannot place a local frame: no finite WGS84 points")
        mid = (ll.min(axis=0) + ll.max(axis=0)) / 2.0
        return cls(float(mid[0]), float(mid[1]))

    def to_enu(self, lonlat_wgs84: ArrayLike, h_m: ArrayLike = 0.0) -> FloatArray:
        """WGS84 (N, 2) degrees → (N, 2) ENU metres (height dropped)."""
        ll = np.atleast_2d(_as_float(lonlat_wgs84))
        if ll.shape[0] == 0:
            return np.zeros((0, 2))
        h = np.broadcast_to(_as_float(h_m), ll.shape[:1])
        e, n, _u = self._pipe.transform(ll[:, 0], ll[:, 1], h)
        return np.column_stack([e, n])

    def to_wgs84(self, xy_enu: ArrayLike) -> FloatArray:
        """ENU (N, 2) metres on the road plane → WGS84 (N, 2) lon, lat degrees.

        The exact inverse of :meth:`to_enu` for points on the ellipsoid (h = 0): the dropped up
        component is recovered by a few fixed-point steps that put the point back on the
        ellipsoid, so round trips stay far below 1 mm even 50 km from the origin.
        """
        xy = np.atleast_2d(_as_float(xy_enu))
        if xy.shape[0] == 0:
            return np.zeros((0, 2))
        inverse = pyproj.enums.TransformDirection.INVERSE
        u = -(xy[:, 0] ** 2 + xy[:, 1] ** 2) / (2.0 * WGS84_A)  # curvature drop, first guess
        for _ in range(4):
            lon, lat, h = self._pipe.transform(xy[:, 0], xy[:, 1], u, direction=inverse)
            u = u - (np.asarray(h) - self.h0_m)
        return np.column_stack([lon, lat])

    def enu_to_ecef(self, xyz_enu: ArrayLike) -> FloatArray:
        """ENU (N, 3) metres → ECEF (N, 3) metres with the spec's rotation (spec §2)."""
        r = enu_rotation(self.lon0_deg, self.lat0_deg)
        origin = wgs84_to_ecef([[self.lon0_deg, self.lat0_deg]], self.h0_m)[0]
        return np.asarray(np.atleast_2d(_as_float(xyz_enu)) @ r + origin, dtype=np.float64)

    def ecef_to_enu(self, xyz_ecef: ArrayLike) -> FloatArray:
        """ECEF (N, 3) metres → ENU (N, 3) metres with the spec's rotation (spec §2)."""
        r = enu_rotation(self.lon0_deg, self.lat0_deg)
        origin = wgs84_to_ecef([[self.lon0_deg, self.lat0_deg]], self.h0_m)[0]
        return np.asarray((np.atleast_2d(_as_float(xyz_ecef)) - origin) @ r.T, dtype=np.float64)

    def as_dict(self) -> dict[str, float]:
        """The origin for metadata: ``{"lon0_deg", "lat0_deg", "h0_m"}``."""
        return {"lon0_deg": self.lon0_deg, "lat0_deg": self.lat0_deg, "h0_m": self.h0_m}


# --------------------------------------------------------------------------------------------
# Angles


def wrap_angle(a: ArrayLike) -> FloatArray:
    """Wrap angles in radians to (−π, π].

    >>> float(wrap_angle(3 * np.pi / 2))
    -1.5707963267948966
    """
    x = _as_float(a)
    if x.ndim == 0:
        return np.asarray(wrap_angle_scalar(float(x)))
    w = x + np.pi  # in place from here: the same operations, fewer temporaries
    np.mod(w, 2.0 * np.pi, out=w)
    w -= np.pi
    w[w == -np.pi] = np.pi
    return w


def wrap_angle_scalar(a: float) -> float:
    """:func:`wrap_angle` of one float, in plain floats (bit for bit the same result).

    >>> wrap_angle_scalar(3 * math.pi / 2)
    -1.5707963267948966
    """
    w = (a + math.pi) % (2.0 * math.pi) - math.pi
    return math.pi if w == -math.pi else w


def bearing_to_yaw(bearing_deg: ArrayLike) -> FloatArray:
    """Compass bearing (degrees, clockwise from north) → ENU yaw (radians, CCW from east).

    >>> float(bearing_to_yaw(0.0)), float(bearing_to_yaw(90.0))
    (1.5707963267948966, 0.0)
    """
    return wrap_angle(np.radians(90.0 - _as_float(bearing_deg)))


def yaw_to_bearing(yaw_rad: ArrayLike) -> FloatArray:
    """ENU yaw (radians) → compass bearing in degrees in [0, 360).

    >>> float(yaw_to_bearing(np.pi / 2))
    0.0
    """
    return np.mod(90.0 - np.degrees(_as_float(yaw_rad)), 360.0)


def _last_axis(*cols: FloatArray) -> FloatArray:
    """Stack equally shaped arrays along a new last axis (a faster ``np.stack(…, axis=-1)``)."""
    shape = np.broadcast_shapes(*(c.shape for c in cols))
    out = np.empty((*shape, len(cols)))
    for i, c in enumerate(cols):
        out[..., i] = c
    return out


def rotation(yaw_rad: ArrayLike) -> FloatArray:
    """Rotation matrices R(ψ) = [[cos, −sin], [sin, cos]]: (..., 2, 2) for yaw of shape (...)."""
    y = _as_float(yaw_rad)
    c, s = np.cos(y), np.sin(y)
    out = np.empty((*y.shape, 2, 2))
    out[..., 0, 0], out[..., 0, 1], out[..., 1, 0], out[..., 1, 1] = c, -s, s, c
    return out


def rotate_cov(cov: ArrayLike, yaw_rad: ArrayLike) -> FloatArray:
    """Rotate 2×2 covariances: Σ' = R Σ Rᵀ.

    Args:
        cov: (..., 2, 2) covariances, m².
        yaw_rad: rotation angle broadcastable to cov's leading shape.
    """
    r = rotation(yaw_rad)
    return np.asarray(r @ _as_float(cov) @ np.swapaxes(r, -1, -2), dtype=np.float64)


# --------------------------------------------------------------------------------------------
# SE(2) poses as arrays [..., 3] = (x, y, yaw)


def se2_compose(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """Compose poses a ⊕ b (b expressed in a's frame), broadcasting over leading axes."""
    pa, pb = _as_float(a), _as_float(b)
    c, s = np.cos(pa[..., 2]), np.sin(pa[..., 2])
    x = pa[..., 0] + c * pb[..., 0] - s * pb[..., 1]
    y = pa[..., 1] + s * pb[..., 0] + c * pb[..., 1]
    return _last_axis(x, y, wrap_angle(pa[..., 2] + pb[..., 2]))


def se2_compose_scalar(
    a: tuple[float, float, float], b: tuple[float, float, float]
) -> tuple[float, float, float]:
    """:func:`se2_compose` of two single poses (x, y metres, yaw radians), in plain floats (bit
    for bit the same result; called several times per particle-filter step)."""
    ax, ay, ayaw = a
    bx, by, byaw = b
    c, s = math.cos(ayaw), math.sin(ayaw)
    return ax + c * bx - s * by, ay + s * bx + c * by, wrap_angle_scalar(ayaw + byaw)


def se2_inverse(p: ArrayLike) -> FloatArray:
    """The inverse pose, so that ``se2_compose(p, se2_inverse(p))`` is the identity."""
    q = _as_float(p)
    c, s = np.cos(q[..., 2]), np.sin(q[..., 2])
    x = -c * q[..., 0] - s * q[..., 1]
    y = s * q[..., 0] - c * q[..., 1]
    return _last_axis(x, y, wrap_angle(-q[..., 2]))


def se2_relative(a: ArrayLike, b: ArrayLike) -> FloatArray:
    """The motion from pose a to pose b, expressed in a's frame: a⁻¹ ⊕ b."""
    return se2_compose(se2_inverse(a), b)


def se2_apply(pose: ArrayLike, xy: ArrayLike) -> FloatArray:
    """Map points from a pose's local frame into its parent frame: p' = R(ψ) p + t.

    Args:
        pose: (3,) or (N, 3) poses (x, y, yaw).
        xy: (N, 2) or (2,) points in the local frame, metres.

    Returns:
        Points in the parent frame, broadcast shape (N, 2).
    """
    q, p = _as_float(pose), _as_float(xy)
    if q.ndim == 1:  # one pose: scalar cos/sin (the compiled TFM kernels repeat this exactly)
        co, si = math.cos(q[2]), math.sin(q[2])
        x = q[0] + co * p[..., 0] - si * p[..., 1]
        return _last_axis(x, q[1] + si * p[..., 0] + co * p[..., 1])
    c, s = np.cos(q[..., 2]), np.sin(q[..., 2])
    x = q[..., 0] + c * p[..., 0] - s * p[..., 1]
    y = q[..., 1] + s * p[..., 0] + c * p[..., 1]
    return _last_axis(x, y)


def se2_apply_inverse(pose: ArrayLike, xy: ArrayLike) -> FloatArray:
    """Map points from the parent frame into a pose's local frame: p = Rᵀ(p' − t)."""
    q, p = _as_float(pose), _as_float(xy)
    if q.ndim == 1:  # one pose: scalar cos/sin (the compiled TFM kernels repeat this exactly)
        co, si = math.cos(q[2]), math.sin(q[2])
        dx, dy = p[..., 0] - q[0], p[..., 1] - q[1]
        return _last_axis(co * dx + si * dy, -si * dx + co * dy)
    c, s = np.cos(q[..., 2]), np.sin(q[..., 2])
    dx, dy = p[..., 0] - q[..., 0], p[..., 1] - q[..., 1]
    return _last_axis(c * dx + s * dy, -s * dx + c * dy)


def se2_interpolate(t_query: ArrayLike, t: ArrayLike, poses: ArrayLike) -> FloatArray:
    """Interpolate poses: linear in position, shortest arc in yaw.

    Queries outside ``[t[0], t[-1]]`` are clamped to the end poses.

    Args:
        t_query: (M,) query times (any unit, same as ``t``).
        t: (N,) strictly increasing sample times.
        poses: (N, 3) poses at ``t``.

    Returns:
        (M, 3) interpolated poses.
    """
    tq, ts, ps = _as_float(t_query), _as_float(t), _as_float(poses)
    if ts.shape[0] == 0:
        raise LblError("cannot interpolate poses: no samples")
    if ts.shape[0] == 1:
        return np.broadcast_to(ps[0], (*tq.shape, 3)).copy()
    i = np.clip(np.searchsorted(ts, tq, side="right") - 1, 0, ts.shape[0] - 2)
    w = np.clip((tq - ts[i]) / (ts[i + 1] - ts[i]), 0.0, 1.0)
    xy = ps[i, :2] + w[..., None] * (ps[i + 1, :2] - ps[i, :2])
    dyaw = wrap_angle(ps[i + 1, 2] - ps[i, 2])
    return np.concatenate([xy, wrap_angle(ps[i, 2] + w * dyaw)[..., None]], axis=-1)


# --------------------------------------------------------------------------------------------
# Sensor mounting (SRF → VRF)


def rotation_zyx(roll_rad: float, pitch_rad: float, yaw_rad: float) -> FloatArray:
    """The 3-D rotation R = Rz(yaw)·Ry(pitch)·Rx(roll) (spec §2, diss. App. B.4)."""
    cr, sr = np.cos(roll_rad), np.sin(roll_rad)
    cp, sp = np.cos(pitch_rad), np.sin(pitch_rad)
    cy, sy = np.cos(yaw_rad), np.sin(yaw_rad)
    rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return np.asarray(rz @ ry @ rx, dtype=np.float64)


@dataclass(frozen=True)
class Mounting:
    """A sensor's 6-DoF mounting: SRF→VRF translation (metres) and rotation (degrees)."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    roll_deg: float = 0.0
    pitch_deg: float = 0.0
    yaw_deg: float = 0.0

    @property
    def matrix(self) -> FloatArray:
        """The 3×3 rotation SRF→VRF."""
        return rotation_zyx(*np.radians([self.roll_deg, self.pitch_deg, self.yaw_deg]))

    @property
    def pose_vrf(self) -> FloatArray:
        """The mounting projected to the road plane as an SE(2) pose (3,) in VRF."""
        return np.array([self.x, self.y, np.radians(self.yaw_deg)])

    def srf_to_vrf(self, xyz_srf: ArrayLike) -> FloatArray:
        """Transform sensor-frame points into the vehicle frame and drop z.

        Args:
            xyz_srf: (N, 2) road-plane points (z taken as −mount height, i.e. on the road) or
                (N, 3) 3-D points, metres, in the sensor frame.

        Returns:
            (N, 2) points in VRF on the road plane, metres.
        """
        p = np.atleast_2d(_as_float(xyz_srf))
        if p.shape[1] == 2:
            if self.roll_deg == 0.0 and self.pitch_deg == 0.0:
                return se2_apply(self.pose_vrf, p)
            p = np.column_stack([p, np.full(p.shape[0], -self.z)])
        out = p @ self.matrix.T + np.array([self.x, self.y, self.z])
        return np.asarray(out[:, :2], dtype=np.float64)

    def cov_srf_to_vrf(self, cov_srf: ArrayLike) -> FloatArray:
        """Rotate (N, 2, 2) sensor-frame covariances into VRF and project to the road plane."""
        c = _as_float(cov_srf)
        c3 = np.zeros((*c.shape[:-2], 3, 3))
        c3[..., :2, :2] = c
        r = self.matrix
        out = r @ c3 @ r.T
        return np.asarray(out[..., :2, :2], dtype=np.float64)
