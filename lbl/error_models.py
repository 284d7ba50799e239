"""Sensor error models: covariances of detected road points (spec §4.2, diss. §3.1.4.3, App. A.5).

Variance propagation Σ = J Σ_ll Jᵀ from the sensor's raw measurement to a point (x, y) on the
road in the sensor frame (SRF: x out of the sensor, y left). Everything is vectorised over (N, 2)
point arrays and returns (N, 2, 2) covariances in SRF, m²; rotate them into VRF with
:meth:`lbl.frames.Mounting.cov_srf_to_vrf`.

* **lidar** (polar): a point at range d and bearing α, J = [[cos α, −d sin α], [sin α, d cos α]],
  Σ_ll = diag(σ_d², σ_α²): σ_d along the ray, d·σ_α across it.
* **camera** (flat-road pinhole, height h above the road, focal length c in pixels): the point
  images v = c·h/x pixels below the horizon and u = c·y/x beside the centre; inverting, x = c·h/v,
  y = u·h/v, and with independent image noise σ_u = σ_v = σ_px the full Jacobian gives

      σ_x² = σ² x⁴ / (c h)²,   σ_y² = σ² x²/c² · (1 + y²/h²),   σ_xy = σ² x³ y / (c h)²,

  so the longitudinal σ grows with x², the lateral one with x and |y|.

**Near and behind the sensor: clamped.** Neither model is defined at the sensor itself (the lidar's
cross-range term vanishes, the camera's v goes to infinity at x = 0 and changes sign behind it).
Rather than return a singular or non-finite matrix, distances are clamped to ``min_range_m``
(default :data:`MIN_RANGE_M` = 0.1 m): a lidar point closer than that gets the cross-range σ of one
at ``min_range_m``; a camera point with x < ``min_range_m`` (at or behind the camera, which a real
camera cannot see) is treated as lying at x = ``min_range_m`` with its own y. The result is always
symmetric positive definite and finite. Non-finite input points raise :class:`InputError`.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from lbl.config import SensorConfig
from lbl.errors import ConfigError, InputError
from lbl.frames import FloatArray

__all__ = ["MIN_RANGE_M", "camera_covariance", "lidar_covariance", "sensor_covariance"]

#: Distance below which both models are clamped, metres (see the module docstring).
MIN_RANGE_M = 0.1


def _points(xy_srf: ArrayLike) -> FloatArray:
    p = np.asarray(xy_srf, dtype=np.float64)
    if p.ndim == 1 and p.shape == (2,):
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] != 2:
        raise InputError(f"error model needs (N, 2) points in SRF, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        bad = int(np.flatnonzero(~np.all(np.isfinite(p), axis=1))[0])
        raise InputError(f"error model got a non-finite point {p[bad].tolist()} at index {bad}")
    return p


def _positive(**values: float) -> None:
    for name, v in values.items():
        if not (math.isfinite(v) and v > 0.0):
            raise ConfigError(f"error model parameter {name} = {v} must be finite and > 0")


def lidar_covariance(
    xy_srf: ArrayLike,
    sigma_d_m: float,
    sigma_alpha_rad: float,
    *,
    min_range_m: float = MIN_RANGE_M,
) -> FloatArray:
    """Covariances of lidar points from range and bearing noise (polar Jacobian, spec §4.2).

    Args:
        xy_srf: (N, 2) points in the sensor frame, metres.
        sigma_d_m: range standard deviation σ_d, metres.
        sigma_alpha_rad: bearing standard deviation σ_α, radians.
        min_range_m: ranges below this are clamped for the cross-range term, metres.

    Returns:
        (N, 2, 2) covariances in SRF, m².

    >>> c = lidar_covariance([[10.0, 0.0]], 0.1, np.radians(3.0))
    >>> [round(float(v), 4) for v in np.sqrt(np.diag(c[0]))]
    [0.1, 0.5236]
    """
    p = _points(xy_srf)
    _positive(sigma_d_m=sigma_d_m, sigma_alpha_rad=sigma_alpha_rad, min_range_m=min_range_m)
    d = np.hypot(p[:, 0], p[:, 1])
    alpha = np.arctan2(p[:, 1], p[:, 0])
    c, s = np.cos(alpha), np.sin(alpha)
    var_d = sigma_d_m**2
    var_t = (np.maximum(d, min_range_m) * sigma_alpha_rad) ** 2
    cov = np.empty((p.shape[0], 2, 2))
    cov[:, 0, 0] = c * c * var_d + s * s * var_t
    cov[:, 1, 1] = s * s * var_d + c * c * var_t
    cov[:, 0, 1] = cov[:, 1, 0] = c * s * (var_d - var_t)
    return cov


def camera_covariance(
    xy_srf: ArrayLike,
    focal_px: float,
    height_m: float,
    sigma_px: float = 1.0,
    *,
    min_range_m: float = MIN_RANGE_M,
) -> FloatArray:
    """Covariances of road points seen by a flat-road pinhole camera (spec §4.2).

    Args:
        xy_srf: (N, 2) road points in the camera's frame, metres; x ahead of the camera.
        focal_px: focal length c, pixels.
        height_m: camera height above the road h, metres.
        sigma_px: image noise σ_u = σ_v, pixels (independent).
        min_range_m: x below this (at or behind the camera) is clamped to it, metres.

    Returns:
        (N, 2, 2) covariances in SRF, m².

    >>> c = camera_covariance([[10.0, 0.0]], 1484.0, 1.3)
    >>> round(float(np.sqrt(c[0, 0, 0])), 4)  # x² / (c h) = 100 / 1929.2
    0.0518
    """
    p = _points(xy_srf)
    _positive(focal_px=focal_px, height_m=height_m, sigma_px=sigma_px, min_range_m=min_range_m)
    x = np.maximum(p[:, 0], min_range_m)
    y = p[:, 1]
    ch = focal_px * height_m
    var = sigma_px**2
    cov = np.empty((p.shape[0], 2, 2))
    cov[:, 0, 0] = var * x**4 / ch**2
    cov[:, 1, 1] = var * x**2 / focal_px**2 * (1.0 + (y / height_m) ** 2)
    cov[:, 0, 1] = cov[:, 1, 0] = var * x**3 * y / ch**2
    return cov


def sensor_covariance(sensor: SensorConfig, xy_srf: ArrayLike) -> FloatArray:
    """Covariances of a sensor's detections from its configured error model.

    Args:
        sensor: the sensor; its ``error_model`` picks the model (a camera's height defaults to
            the mounting's z, see :attr:`SensorConfig.camera_height_m`).
        xy_srf: (N, 2) points in the sensor's frame, metres.

    Returns:
        (N, 2, 2) covariances in SRF, m², including the isotropic ``sigma_extra_m``.
    """
    em = sensor.error_model
    if em.model == "lidar":
        cov = lidar_covariance(xy_srf, em.sigma_d_m, math.radians(em.sigma_alpha_deg))
    elif em.model == "camera":
        cov = camera_covariance(xy_srf, em.focal_px, sensor.camera_height_m, em.sigma_px)
    else:
        raise ConfigError(f"sensor {sensor.name!r}: unknown error model {em.model!r}")
    return np.asarray(cov + em.sigma_extra_m**2 * np.eye(2), dtype=np.float64)
