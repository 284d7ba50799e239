"""Track innovation (spec §6.6): position updates, the least-squares covariance update, and the
polyline update with overhangs.

Position and uncertainty are updated separately, because the sensors have systematic errors: the
position follows one of six methods chosen per kind, the covariance always follows the
least-squares adjustment Σ̃ = (Σ_t⁻¹ + Σ_b⁻¹)⁻¹ (diss. eq. 4.33–4.37).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lbl.config import PositionUpdate
from lbl.frames import FloatArray
from lbl.geometry import arc_length, feet_on_polyline, interpolate_along, rdp_indices

#: Fused polyline vertices closer than this along the line are merged, metres.
MIN_VERTEX_SPACING_M = 0.05


def inverse_2x2(cov: ArrayLike) -> FloatArray:
    """Inverse of symmetric 2×2 matrices (..., 2, 2), closed form."""
    s = np.asarray(cov, dtype=np.float64)
    a, b, c = s[..., 0, 0], 0.5 * (s[..., 0, 1] + s[..., 1, 0]), s[..., 1, 1]
    det = a * c - b * b
    det = np.where(np.abs(det) < 1e-300, 1e-300, det)
    out = np.empty_like(s)
    out[..., 0, 0], out[..., 1, 1] = c / det, a / det
    out[..., 0, 1] = out[..., 1, 0] = -b / det
    return out


def fuse_covariance(cov_track: ArrayLike, cov_meas: ArrayLike) -> FloatArray:
    """Least-squares covariance update Σ̃ = (Σ_t⁻¹ + Σ_b⁻¹)⁻¹ for (..., 2, 2) pairs.

    >>> fuse_covariance(np.eye(2) * 2.0, np.eye(2) * 2.0).tolist()
    [[1.0, 0.0], [0.0, 1.0]]
    """
    return inverse_2x2(inverse_2x2(cov_track) + inverse_2x2(cov_meas))


@dataclass(frozen=True)
class UpdateRule:
    """A position-update method with its parameter (spec §6.6)."""

    method: PositionUpdate
    alpha: float = 0.5

    def fuse(
        self,
        track_xy: ArrayLike,
        meas_xy: ArrayLike,
        *,
        sightings: ArrayLike,
        track_cov: ArrayLike | None = None,
        meas_cov: ArrayLike | None = None,
        length_ratio: ArrayLike = 1.0,
    ) -> FloatArray:
        """The updated positions t̃ of (..., 2) track points with measurement points b.

        Args:
            track_xy: (..., 2) current track points t̂.
            meas_xy: (..., 2) associated measurement points b.
            sightings: number of sightings h *including* this one, broadcastable to (...).
            track_cov, meas_cov: (..., 2, 2) covariances, needed by ``covariance_weighted``.
            length_ratio: w = |b| / |t̂| for ``length_weighted`` (1 for points).

        >>> UpdateRule(PositionUpdate.ARITHMETIC_MEAN).fuse([0.0, 0.0], [3.0, 0.0], sightings=3)
        array([1., 0.])
        """
        t = np.asarray(track_xy, dtype=np.float64)
        b = np.asarray(meas_xy, dtype=np.float64)
        m = self.method
        if m is PositionUpdate.NEWEST:
            return b.copy()
        if m is PositionUpdate.EXPONENTIAL:
            return np.asarray(self.alpha * b + (1.0 - self.alpha) * t, dtype=np.float64)
        if m in (PositionUpdate.MOVING_AVERAGE, PositionUpdate.ARITHMETIC_MEAN):
            # (1/h) b + (1 − 1/h) t̂ = t̂ + (b − t̂)/h: the same update, implemented once
            h = np.maximum(np.asarray(sightings, dtype=np.float64), 1.0)[..., None]
            return np.asarray(t + (b - t) / h, dtype=np.float64)
        if m is PositionUpdate.LENGTH_WEIGHTED:
            w = np.asarray(length_ratio, dtype=np.float64)[..., None]
            return np.asarray((t + w * b) / (1.0 + w), dtype=np.float64)
        return self._covariance_weighted(t, b, track_cov, meas_cov)[0]

    @staticmethod
    def _covariance_weighted(
        t: FloatArray, b: FloatArray, track_cov: ArrayLike | None, meas_cov: ArrayLike | None
    ) -> tuple[FloatArray, FloatArray]:
        """Positions and covariances of the least-squares update (method 6)."""
        if track_cov is None or meas_cov is None:
            raise ValueError("covariance-weighted update needs both covariances")
        it, ib = inverse_2x2(track_cov), inverse_2x2(meas_cov)
        fused = inverse_2x2(it + ib)  # = fuse_covariance(track_cov, meas_cov)
        rhs = np.einsum("...ij,...j->...i", it, t) + np.einsum("...ij,...j->...i", ib, b)
        return np.asarray(np.einsum("...ij,...j->...i", fused, rhs), dtype=np.float64), fused

    def fuse_with_covariance(
        self,
        track_xy: ArrayLike,
        meas_xy: ArrayLike,
        *,
        sightings: ArrayLike,
        track_cov: ArrayLike,
        meas_cov: ArrayLike,
        length_ratio: ArrayLike = 1.0,
    ) -> tuple[FloatArray, FloatArray]:
        """:meth:`fuse` and :func:`fuse_covariance` together: ``(positions, covariances)``.

        The covariance-weighted method computes the fused covariance anyway; it is reused.
        """
        if self.method is PositionUpdate.COVARIANCE_WEIGHTED:
            t = np.asarray(track_xy, dtype=np.float64)
            b = np.asarray(meas_xy, dtype=np.float64)
            return self._covariance_weighted(t, b, track_cov, meas_cov)
        xy = self.fuse(
            track_xy,
            meas_xy,
            sightings=sightings,
            track_cov=track_cov,
            meas_cov=meas_cov,
            length_ratio=length_ratio,
        )
        return xy, fuse_covariance(track_cov, meas_cov)


@dataclass(frozen=True, eq=False)
class FusedPolyline:
    """Result of a polyline update: vertices (n, 2) and covariances (n, 2, 2)."""

    xy: FloatArray
    cov: FloatArray


def fuse_polylines(
    track_xy: FloatArray,
    track_cov: FloatArray,
    meas_xy: FloatArray,
    meas_cov: FloatArray,
    rule: UpdateRule,
    *,
    sightings: int,
    rdp_tolerance_m: float,
) -> FusedPolyline:
    """The PL update of spec §6.6.

    On the overlap, every vertex of either line is paired with its foot point on the other line
    (covariances interpolated there) and the pair combined with ``rule`` (position) and the
    least-squares update (covariance); then the overhangs of whichever line extends further at
    either end are appended; then Ramer–Douglas–Peucker.

    Args:
        track_xy, track_cov: (n, 2), (n, 2, 2) the track polyline.
        meas_xy, meas_cov: (m, 2), (m, 2, 2) the associated measurement, any direction.
        rule: position-update method.
        sightings: h including this measurement.
        rdp_tolerance_m: simplification tolerance.

    Returns:
        The fused polyline, in the track's direction.
    """
    s_acc = arc_length(track_xy)
    length_t = float(s_acc[-1])
    # every measurement vertex on the track, every track vertex on the measurement (each foot
    # point depends on its own point only, so the subsets below are taken from these)
    s_all, foot_all_m = feet_on_polyline(meas_xy, track_xy, s_acc)
    # orient the measurement along the track
    if s_all[-1] < s_all[0]:
        meas_xy, meas_cov = meas_xy[::-1], meas_cov[::-1]
        s_all, foot_all_m = s_all[::-1], foot_all_m[::-1]
    u_acc = arc_length(meas_xy)
    length_m = float(u_acc[-1])
    u_all, foot_all_t = feet_on_polyline(track_xy, meas_xy, u_acc)
    s0, s1 = float(s_all[0]), float(s_all[-1])
    u0, u1 = float(u_all[0]), float(u_all[-1])
    eps = 1e-6

    # overlap: track vertices in [s0, s1] with feet on the measurement, and vice versa
    tin = (s_acc >= s0 - eps) & (s_acc <= s1 + eps)
    min_ = (u_acc >= u0 - eps) & (u_acc <= u1 + eps)
    u_t, foot_t = u_all[tin], foot_all_t[tin]
    s_m, foot_m = s_all[min_], foot_all_m[min_]
    t_pts = np.concatenate([track_xy[tin], foot_m])
    t_cov = np.concatenate([track_cov[tin], interpolate_along(track_cov, s_acc, s_m)])
    b_pts = np.concatenate([foot_t, meas_xy[min_]])
    b_cov = np.concatenate([interpolate_along(meas_cov, u_acc, u_t), meas_cov[min_]])
    key = np.concatenate([s_acc[tin], s_m])
    ratio = length_m / max(length_t, eps)
    fused_xy, fused_cov = rule.fuse_with_covariance(
        t_pts, b_pts, sightings=sightings, track_cov=t_cov, meas_cov=b_cov, length_ratio=ratio
    )
    order = np.argsort(key, kind="stable")
    fused_xy, fused_cov, key = fused_xy[order], fused_cov[order], key[order]
    if key.size > 1:
        keep = np.concatenate([[True], np.diff(key) > MIN_VERTEX_SPACING_M])
        fused_xy, fused_cov = fused_xy[keep], fused_cov[keep]

    # overhangs: whichever line extends further at each end
    if s0 > eps:
        pre = s_acc < s0 - eps
        pre_xy, pre_cov = track_xy[pre], track_cov[pre]
    else:
        pre = u_acc < u0 - eps
        pre_xy, pre_cov = meas_xy[pre], meas_cov[pre]
    if s1 < length_t - eps:
        post = s_acc > s1 + eps
        post_xy, post_cov = track_xy[post], track_cov[post]
    else:
        post = u_acc > u1 + eps
        post_xy, post_cov = meas_xy[post], meas_cov[post]
    xy = np.concatenate([pre_xy, fused_xy, post_xy])
    cov = np.concatenate([pre_cov, fused_cov, post_cov])
    if xy.shape[0] >= 2:
        # drop exact repeats that the concatenation may create
        step = np.hypot(*np.diff(xy, axis=0).T)
        keep = np.concatenate([[True], step > 1e-9])
        xy, cov = xy[keep], cov[keep]
    if xy.shape[0] < 2:
        return FusedPolyline(np.array(track_xy), np.array(track_cov))
    idx = rdp_indices(xy, rdp_tolerance_m)
    return FusedPolyline(xy[idx], cov[idx])
