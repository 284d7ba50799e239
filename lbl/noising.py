"""Reference-pose noising (spec §12, diss. App. D.6) for repeatable experiments.

From a reference trajectory, two noised signals:

* the *absolute* pose (the global pose estimate, e.g. a GNSS stand-in): every ``interval``
  samples new offsets are drawn — longitudinal and lateral ~ N(0, σ) in the vehicle frame,
  heading ~ N(0, σ_ψ) — and held until the next draw, so the noised pose moves with the
  reference and jumps at the interval borders;
* the *relative* pose (the ego-motion stand-in): jump-free, it moves from the previous noised
  absolute pose to the next one with the smoothstep weight s(g) = g²(3 − 2g), g = a/I
  (a = samples since the draw): r = r_old + s(g)·(r_new − r_old).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from lbl.drive import Drive, EgoMotion, GnssTrack
from lbl.errors import InputError
from lbl.frames import (
    FloatArray,
    LocalFrame,
    rotation,
    se2_compose,
    se2_inverse,
    wrap_angle,
    yaw_to_bearing,
)
from lbl.mapping import pose_track_buffer


@dataclass(frozen=True)
class NoiseParams:
    """Noising parameters (spec §12 defaults)."""

    sigma_long_m: float = 0.75
    sigma_lat_m: float = 0.75
    sigma_heading_deg: float = 0.5
    interval: int = 2000

    def __post_init__(self) -> None:
        if self.interval < 1:
            raise InputError(f"noise interval must be ≥ 1 sample, got {self.interval}")
        if min(self.sigma_long_m, self.sigma_lat_m, self.sigma_heading_deg) < 0:
            raise InputError("noise standard deviations must be ≥ 0")


@dataclass(frozen=True, eq=False)
class NoisedPoses:
    """The two noised signals for (N,) samples.

    Attributes:
        absolute: (N, 3) piecewise-constant-offset poses, ENU metres and yaw radians.
        relative: (N, 3) smooth poses, same frame.
        offsets: (K, 3) the drawn offsets (longitudinal m, lateral m, heading rad), one per
            interval (plus one for the end of the last interval).
    """

    absolute: FloatArray
    relative: FloatArray
    offsets: FloatArray


def smoothstep(g: FloatArray) -> FloatArray:
    """s(g) = g²(3 − 2g) on [0, 1].

    >>> smoothstep(np.array([0.0, 0.5, 1.0])).tolist()
    [0.0, 0.5, 1.0]
    """
    gg = np.clip(g, 0.0, 1.0)
    return np.asarray(gg * gg * (3.0 - 2.0 * gg), dtype=np.float64)


def noise_poses(
    poses_enu: FloatArray, params: NoiseParams, rng: np.random.Generator
) -> NoisedPoses:
    """Noise a reference trajectory (spec §12).

    Args:
        poses_enu: (N, 3) reference poses x, y metres, yaw radians.
        params: standard deviations and interval.
        rng: the generator every draw comes from.

    Returns:
        The absolute and relative noised poses.
    """
    p = np.asarray(poses_enu, dtype=np.float64)
    n = p.shape[0]
    i = params.interval
    k = n // i + 2
    sig = np.array([params.sigma_long_m, params.sigma_lat_m, np.radians(params.sigma_heading_deg)])
    offsets = rng.normal(0.0, 1.0, size=(k, 3)) * sig
    a = np.arange(n)
    block, within = a // i, a % i
    absolute = _apply(p, offsets[block])
    w = smoothstep(within / i)[:, None]
    # the relative signal runs from the previous draw to the current one
    prev = np.where(block[:, None] == 0, offsets[0], offsets[np.maximum(block - 1, 0)])
    smooth = prev + w * (offsets[block] - prev)
    relative = _apply(p, smooth)
    return NoisedPoses(absolute, relative, offsets)


def _apply(p: FloatArray, off: FloatArray) -> FloatArray:
    """Poses moved by per-sample offsets given in their own vehicle frame."""
    shift = np.einsum("nij,nj->ni", rotation(p[:, 2]), off[:, :2])
    return np.column_stack([p[:, :2] + shift, wrap_angle(p[:, 2] + off[:, 2])])


def noise_drive(
    drive: Drive,
    params: NoiseParams,
    rng: np.random.Generator,
    *,
    frame: LocalFrame | None = None,
    gnss_rate_hz: float = 10.0,
) -> Drive:
    """A drive whose GNSS and ego-motion are replaced by the noised reference (spec §12).

    The reference stays as it is (it is what the noised run is scored against); the detections
    are untouched. GNSS = the absolute signal decimated to ``gnss_rate_hz``; ego-motion = the
    relative signal at every reference sample, expressed in an OCCS that starts at its first pose.

    Raises:
        InputError: the drive has no reference.
    """
    if drive.reference is None or len(drive.reference) < 2:
        raise InputError(f"drive {drive.drive_id!r} has no reference to noise")
    frame = frame or LocalFrame.around(drive.reference.lonlat_wgs84)
    ref = pose_track_buffer(drive.reference, frame, "reference")
    noised = noise_poses(ref.poses, params, rng)
    t = ref.t_ns
    dt = np.diff(t).astype(np.float64) * 1e-9
    rate = 1.0 / float(np.median(dt))
    step = max(round(rate / gnss_rate_hz), 1)
    sel = np.arange(0, t.shape[0], step)
    speed = np.concatenate([[0.0], np.hypot(*np.diff(ref.poses[:, :2], axis=0).T) / dt])
    gnss = GnssTrack.build(
        t[sel],
        frame.to_wgs84(noised.absolute[sel, :2]),
        heading_deg=yaw_to_bearing(noised.absolute[sel, 2]),
        speed_mps=speed[sel],
        sigma_m=np.full(
            sel.shape, float(np.hypot(params.sigma_long_m, params.sigma_lat_m) / np.sqrt(2))
        ),
    )
    occs = se2_compose(se2_inverse(noised.relative[0]), noised.relative)
    rel_speed = np.concatenate([[0.0], np.hypot(*np.diff(occs[:, :2], axis=0).T) / dt])
    yaw_rate = np.concatenate([[0.0], wrap_angle(np.diff(occs[:, 2])) / dt])
    ego = EgoMotion(t.copy(), occs, rel_speed, yaw_rate)
    extra = dict(drive.extra)
    extra["noising"] = {
        "sigma_long_m": params.sigma_long_m,
        "sigma_lat_m": params.sigma_lat_m,
        "sigma_heading_deg": params.sigma_heading_deg,
        "interval": params.interval,
    }
    return replace(
        drive, drive_id=f"{drive.drive_id}-noised", gnss=gnss, egomotion=ego, extra=extra
    )
