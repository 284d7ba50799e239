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

    @property
    def code(self) -> int:
        """The method's code in the compiled kernels: its index in :class:`PositionUpdate`."""
        return list(PositionUpdate).index(self.method)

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
        (K, 2) points with scalar ``sightings`` and ``length_ratio`` (the tracker's case) take
        the compiled :func:`lbl.kernels.fuse_points`, the same arithmetic.
        """
        t2 = np.asarray(track_xy, dtype=np.float64)
        if t2.ndim == 2 and np.ndim(sightings) == 0 and np.ndim(length_ratio) == 0:
            from lbl.kernels import fuse_points  # compiled on first use

            c = np.ascontiguousarray
            xy, cov = fuse_points(
                c(t2), c(meas_xy, np.float64), c(track_cov, np.float64), c(meas_cov, np.float64),
                self.code, float(self.alpha), float(sightings), float(length_ratio),  # type: ignore[arg-type]
            )  # fmt: skip
            return np.asarray(xy), np.asarray(cov)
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
    from lbl.kernels import fuse_polyline_pair  # compiled on first use

    xy, cov = fuse_polyline_pair(
        np.ascontiguousarray(track_xy, dtype=np.float64),
        np.ascontiguousarray(track_cov, dtype=np.float64),
        np.ascontiguousarray(meas_xy, dtype=np.float64),
        np.ascontiguousarray(meas_cov, dtype=np.float64),
        rule.code,
        float(rule.alpha),
        float(sightings),
        float(rdp_tolerance_m),
        MIN_VERTEX_SPACING_M,
    )
    return FusedPolyline(xy, cov)
