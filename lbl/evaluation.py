"""Localisation evaluation against a reference (spec §8, diss. §5.2.3).

For every pose of a localiser (LbL, raw GNSS, or any other source) the reference is interpolated
at the same stamp. The ENU error e = p − p_ref is split in the reference's vehicle frame into a
longitudinal part e·(cos ψ_ref, sin ψ_ref) and a lateral part e·(−sin ψ_ref, cos ψ_ref); the
absolute error is |e|; the heading error is wrapped to (−180°, 180°].

Figures per source: max, mean, std and the 68.3/95.5/99.7 % quantiles (the 1σ/2σ/3σ values of
Tab. 5.11) of the absolute, longitudinal and lateral error and of the heading error; boxplot
values (quartiles, median, whiskers at 2.5/97.5 %); the share of time within the lane-keeping
bound |lateral| ≤ 0.725 m; the time to converge from the cold start (error < 0.5 m for 5 s);
the recovery time after each GNSS jump; and **[beyond]** the consistency of the reported
covariance: the position NEES e_xyᵀ Σ_xy⁻¹ e_xy (2 degrees of freedom, ideally 2 on average and
inside χ²₂(0.95) = 5.99 for 95 % of the outputs).

**[beyond]** integrity (spec §8): where the localiser reports a horizontal protection level
HPL (the radius it claims holds the true position with probability 1 − 10⁻³) and a flag
``supported`` (landmarks observed in the last 2 s), the share of outputs whose error exceeds the
HPL (the integrity risk), the availability (share with HPL within the lane bound and within
1 m), the four regions of the Stanford diagram against the 1 m alert limit, the figures on the
supported outputs, and the re-convergence after every stretch without landmarks. Figures
"after convergence" leave out the cold start (the outputs before the first convergence).

GNSS jumps are found in the GNSS error series (the reference is known): a change of the error
vector between consecutive fixes larger than ``jump_m``. Without a reference,
:func:`detect_gnss_jumps_odometry` finds them in the GNSS itself, as fix-to-fix displacements
that the odometry does not explain.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage, stats

from lbl.errors import InputError
from lbl.frames import FloatArray, LocalFrame, bearing_to_yaw, wrap_angle
from lbl.landmarks import IntArray
from lbl.motion import MotionBuffer

BoolArray = NDArray[np.bool_]

__all__ = [
    "BoxStats",
    "ErrorStats",
    "Evaluation",
    "Integrity",
    "PoseErrors",
    "PoseSeries",
    "Recovery",
    "SourceEvaluation",
    "convergence_time",
    "detect_gnss_jumps",
    "detect_gnss_jumps_odometry",
    "evaluate",
    "gnss_series",
    "landmark_returns",
    "pose_errors",
]

#: Lane-keeping requirement: 3.05 m lane, 1.6 m car (spec §8).
LANE_BOUND_M = 0.725
#: Quantile levels of the 1σ/2σ/3σ values.
SIGMA_LEVELS = (0.683, 0.955, 0.997)
#: Convergence: error below this for that long.
CONVERGED_M = 0.5
CONVERGED_S = 5.0
#: A GNSS error (or unexplained displacement) change above this between fixes is a jump.
JUMP_M = 1.5
#: Alert limit of the Stanford diagram and the availability, metres (the lane bound is the
#: other availability figure).
ALERT_LIMIT_M = 1.0
#: A stretch without ``supported`` outputs at least this long counts as a landmark gap whose
#: re-convergence is measured, seconds; re-converged = error below :data:`CONVERGED_M` for
#: :data:`RECONVERGED_HOLD_S`.
GAP_MIN_S = 5.0
RECONVERGED_HOLD_S = 2.0


# --------------------------------------------------------------------------------------------
# Inputs


@dataclass(frozen=True, eq=False)
class PoseSeries:
    """Poses of one source in ENU.

    Attributes:
        name: e.g. ``LbL`` or ``GNSS``.
        t_ns: (N,) int64 stamps, strictly increasing.
        pose_enu: (N, 3) x, y metres and yaw radians (NaN yaw: no heading).
        cov: (N, 3, 3) covariance of (x, y, ψ) in m², m·rad, rad²; NaN where unknown.
        hpl_m: (N,) horizontal protection level, metres (None: not reported).
        supported: (N,) whether landmarks were observed in the last 2 s (None: not reported).
    """

    name: str
    t_ns: IntArray
    pose_enu: FloatArray
    cov: FloatArray
    hpl_m: FloatArray | None = None
    supported: BoolArray | None = None

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        if self.pose_enu.shape != (n, 3) or self.cov.shape != (n, 3, 3):
            raise InputError(f"{self.name}: poses and covariances must have {n} rows")
        for name in ("hpl_m", "supported"):
            v = getattr(self, name)
            if v is not None and v.shape != (n,):
                raise InputError(f"{self.name}: {name} must have {n} rows")
        if np.any(np.diff(self.t_ns) <= 0):
            raise InputError(f"{self.name}: stamps not strictly increasing")

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def build(
        cls,
        name: str,
        t_ns: ArrayLike,
        pose_enu: ArrayLike,
        cov: ArrayLike | None = None,
        *,
        hpl_m: ArrayLike | None = None,
        supported: ArrayLike | None = None,
    ) -> PoseSeries:
        """Build with unknown covariances as NaN."""
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        n = t.shape[0]
        c = np.full((n, 3, 3), np.nan) if cov is None else np.asarray(cov, dtype=np.float64)
        return cls(
            name,
            t,
            np.asarray(pose_enu, dtype=np.float64).reshape(n, 3),
            c.reshape(n, 3, 3),
            None if hpl_m is None else np.asarray(hpl_m, dtype=np.float64).reshape(n),
            None if supported is None else np.asarray(supported, dtype=bool).reshape(n),
        )

    @classmethod
    def from_wgs84(
        cls,
        name: str,
        frame: LocalFrame,
        *,
        t_ns: ArrayLike,
        lonlat_wgs84: ArrayLike,
        heading_deg: ArrayLike,
        cov4: ArrayLike | None = None,
        hpl_m: ArrayLike | None = None,
        supported: ArrayLike | None = None,
    ) -> PoseSeries:
        """From file columns: WGS84 degrees, compass bearing, and optionally the pose-track
        covariance columns (N, 4) ``cov_xx, cov_xy, cov_yy`` (m²) and ``cov_hh`` (deg²), the
        protection level (m) and the ``supported`` flags."""
        xy = frame.to_enu(np.asarray(lonlat_wgs84, dtype=np.float64))
        yaw = bearing_to_yaw(np.asarray(heading_deg, dtype=np.float64))
        n = xy.shape[0]
        cov = np.full((n, 3, 3), np.nan)
        if cov4 is not None:
            c = np.asarray(cov4, dtype=np.float64).reshape(n, 4)
            cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 0], cov[:, 1, 1] = (
                c[:, 0],
                c[:, 1],
                c[:, 1],
                c[:, 2],
            )
            cov[:, 2, 2] = c[:, 3] * (math.pi / 180.0) ** 2
            cov[:, :2, 2] = cov[:, 2, :2] = 0.0
        return cls.build(
            name, t_ns, np.column_stack([xy, yaw]), cov, hpl_m=hpl_m, supported=supported
        )


def gnss_series(
    frame: LocalFrame,
    *,
    t_ns: ArrayLike,
    lonlat_wgs84: ArrayLike,
    heading_deg: ArrayLike,
    sigma_m: ArrayLike,
    name: str = "GNSS",
) -> PoseSeries:
    """Raw GNSS fixes as a pose series (heading NaN where the receiver gives none; the reported
    σ, where known, as an isotropic position covariance)."""
    s = np.asarray(sigma_m, dtype=np.float64)
    n = s.shape[0]
    cov = np.full((n, 3, 3), np.nan)
    cov[:, 0, 0] = cov[:, 1, 1] = s**2
    cov[:, 0, 1] = cov[:, 1, 0] = np.where(np.isfinite(s), 0.0, np.nan)
    series = PoseSeries.from_wgs84(
        name, frame, t_ns=t_ns, lonlat_wgs84=lonlat_wgs84, heading_deg=heading_deg
    )
    return PoseSeries(name, series.t_ns, series.pose_enu, cov)


# --------------------------------------------------------------------------------------------
# Errors


@dataclass(frozen=True, eq=False)
class PoseErrors:
    """Errors of one source at the stamps the reference covers.

    Attributes:
        name: the source.
        t_ns: (K,) stamps.
        est_enu, ref_enu: (K, 3) the estimate and the interpolated reference.
        longitudinal, lateral: (K,) error components in the reference's vehicle frame, metres.
        absolute: (K,) |e|, metres.
        heading_deg: (K,) heading error wrapped to (−180°, 180°], NaN where unknown.
        nees: (K,) position NEES e_xyᵀ Σ_xy⁻¹ e_xy, NaN where no covariance was reported.
        hpl_m: (K,) the reported protection level (NaN where none).
        supported: (K,) the reported ``supported`` flag (True where none was reported).
    """

    name: str
    t_ns: IntArray
    est_enu: FloatArray
    ref_enu: FloatArray
    longitudinal: FloatArray
    lateral: FloatArray
    absolute: FloatArray
    heading_deg: FloatArray
    nees: FloatArray
    hpl_m: FloatArray = field(default_factory=lambda: np.zeros(0))
    supported: BoolArray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @property
    def error_enu(self) -> FloatArray:
        """(K, 2) e = p − p_ref, metres."""
        return np.asarray(self.est_enu[:, :2] - self.ref_enu[:, :2])


def _wrap_deg(a: FloatArray) -> FloatArray:
    """Wrap degrees to (−180, 180]."""
    return np.asarray(np.degrees(wrap_angle(np.radians(a))), dtype=np.float64)


def pose_errors(series: PoseSeries, reference: MotionBuffer) -> PoseErrors:
    """Errors of a pose series against a reference (ENU poses in the same frame).

    Stamps outside the reference's time span are left out.
    """
    inside = reference.covers(series.t_ns)
    t = series.t_ns[inside]
    est = series.pose_enu[inside]
    ref = reference.pose_at(t)
    e = est[:, :2] - ref[:, :2]
    c, s = np.cos(ref[:, 2]), np.sin(ref[:, 2])
    lon = e[:, 0] * c + e[:, 1] * s
    lat = -e[:, 0] * s + e[:, 1] * c
    head = _wrap_deg(np.degrees(est[:, 2] - ref[:, 2]))
    cov = series.cov[inside, :2, :2]
    a, b, d = cov[:, 0, 0], cov[:, 0, 1], cov[:, 1, 1]
    det = a * d - b * b
    with np.errstate(invalid="ignore", divide="ignore"):
        nees = (d * e[:, 0] ** 2 - 2 * b * e[:, 0] * e[:, 1] + a * e[:, 1] ** 2) / det
    nees = np.where(np.isfinite(det) & (det > 0), nees, np.nan)
    n = t.shape[0]
    hpl = np.full(n, np.nan) if series.hpl_m is None else series.hpl_m[inside]
    sup = np.ones(n, dtype=bool) if series.supported is None else series.supported[inside]
    return PoseErrors(
        name=series.name,
        t_ns=t,
        est_enu=est,
        ref_enu=ref,
        longitudinal=np.asarray(lon),
        lateral=np.asarray(lat),
        absolute=np.asarray(np.hypot(e[:, 0], e[:, 1])),
        heading_deg=head,
        nees=np.asarray(nees, dtype=np.float64),
        hpl_m=np.asarray(hpl, dtype=np.float64),
        supported=np.asarray(sup, dtype=bool),
    )


# --------------------------------------------------------------------------------------------
# Figures


@dataclass(frozen=True)
class ErrorStats:
    """Figures of one error series.

    Attributes:
        n: values (NaN left out).
        mean: mean of the signed values (the bias; = mean absolute error for |e|).
        std: standard deviation of the signed values.
        mean_abs: mean of |value|.
        rmse: root mean square.
        max_abs: largest |value|.
        q683, q955, q997: the 68.3/95.5/99.7 % quantiles of |value| (1σ/2σ/3σ).
    """

    n: int
    mean: float
    std: float
    mean_abs: float
    rmse: float
    max_abs: float
    q683: float
    q955: float
    q997: float

    @classmethod
    def of(cls, values: ArrayLike) -> ErrorStats:
        """Figures of (N,) values; all NaN for an empty series.

        >>> s = ErrorStats.of([1.0, -1.0, 2.0, -2.0])
        >>> s.mean, s.mean_abs, s.max_abs
        (0.0, 1.5, 2.0)
        """
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            nan = math.nan
            return cls(0, nan, nan, nan, nan, nan, nan, nan, nan)
        a = np.abs(v)
        q = np.quantile(a, SIGMA_LEVELS)
        return cls(
            n=int(v.size),
            mean=float(v.mean()),
            std=float(v.std()),
            mean_abs=float(a.mean()),
            rmse=float(np.sqrt(np.mean(v * v))),
            max_abs=float(a.max()),
            q683=float(q[0]),
            q955=float(q[1]),
            q997=float(q[2]),
        )


@dataclass(frozen=True)
class BoxStats:
    """Boxplot values: quartiles, median, whiskers at 2.5/97.5 %, and the share outside them."""

    whisker_lo: float
    q1: float
    median: float
    q3: float
    whisker_hi: float
    outside: float

    @classmethod
    def of(cls, values: ArrayLike) -> BoxStats:
        """Boxplot values of (N,) values (NaN left out).

        >>> BoxStats.of(np.arange(101.0)).median
        50.0
        """
        v = np.asarray(values, dtype=np.float64)
        v = v[np.isfinite(v)]
        if v.size == 0:
            return cls(*([math.nan] * 6))
        lo, q1, med, q3, hi = np.quantile(v, [0.025, 0.25, 0.5, 0.75, 0.975])
        out = float(np.mean((v < lo) | (v > hi)))
        return cls(float(lo), float(q1), float(med), float(q3), float(hi), out)


def convergence_time(
    t_ns: ArrayLike,
    absolute: ArrayLike,
    *,
    start_ns: int | None = None,
    bound_m: float = CONVERGED_M,
    hold_s: float = CONVERGED_S,
) -> float | None:
    """Seconds from ``start_ns`` until the error first stays below ``bound_m`` for ``hold_s``.

    Args:
        t_ns: (K,) stamps.
        absolute: (K,) absolute errors, metres.
        start_ns: when the clock starts (default: the first stamp). Samples before it are
            ignored.
        bound_m: the bound.
        hold_s: how long the error must stay below it.

    Returns:
        The time, 0 if the error is below the bound from the start on, None if it never holds
        long enough.

    >>> t = np.arange(0, 20_000_000_000, 100_000_000)
    >>> e = np.where(t < 3e9, 2.0, 0.1)
    >>> convergence_time(t, e)
    3.0
    """
    t = np.asarray(t_ns, dtype=np.int64)
    e = np.asarray(absolute, dtype=np.float64)
    t0 = int(t[0]) if start_ns is None and t.size else int(start_ns or 0)
    keep = t >= t0
    t, e = t[keep], e[keep]
    if t.size == 0:
        return None
    ok = e < bound_m
    hold = int(hold_s * 1e9)
    # runs of consecutive good samples
    edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    for a, b in zip(starts, stops, strict=True):
        if int(t[b]) - int(t[a]) >= hold:
            return float((int(t[a]) - t0) * 1e-9)
    return None


def detect_gnss_jumps(
    errors: PoseErrors, *, jump_m: float = JUMP_M, max_gap_s: float = 1.0
) -> IntArray:
    """Stamps where the GNSS error vector changes by more than ``jump_m`` between two fixes at
    most ``max_gap_s`` apart (onsets and ends of multipath jumps, say)."""
    if len(errors) < 2:
        return np.zeros(0, dtype=np.int64)
    d = np.hypot(*np.diff(errors.error_enu, axis=0).T)
    gap = np.diff(errors.t_ns) <= int(max_gap_s * 1e9)
    return np.asarray(errors.t_ns[1:][(d > jump_m) & gap], dtype=np.int64)


def detect_gnss_jumps_odometry(
    t_ns: ArrayLike,
    xy_enu: ArrayLike,
    odometry: MotionBuffer,
    *,
    jump_m: float = JUMP_M,
    max_gap_s: float = 1.0,
    window: int = 51,
) -> IntArray:
    """GNSS jumps without a reference: fix-to-fix displacements the odometry does not explain.

    The odometry's displacement between consecutive fixes is turned into ENU by the running
    median (over ``window`` fix pairs, robust to the jumps themselves) of the angle between the
    GNSS and the odometry displacements; a jump is a residual longer than ``jump_m``.

    Args:
        t_ns: (N,) fix stamps.
        xy_enu: (N, 2) fixes, metres.
        odometry: ego-motion poses (OCCS).
        jump_m: threshold on the unexplained displacement, metres.
        max_gap_s: only consecutive fixes at most this far apart are compared.
        window: fix pairs in the running median.

    Returns:
        (J,) stamps of the fixes that jumped.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    xy = np.asarray(xy_enu, dtype=np.float64)
    if t.size < 3:
        return np.zeros(0, dtype=np.int64)
    dg = np.diff(xy, axis=0)
    do = np.diff(odometry.pose_at(t)[:, :2], axis=0)
    moving = np.hypot(*do.T) > 0.2
    if moving.sum() < 3:
        return np.zeros(0, dtype=np.int64)
    ang = np.unwrap(np.arctan2(dg[:, 1], dg[:, 0]) - np.arctan2(do[:, 1], do[:, 0]))
    i = np.arange(ang.size)
    ang = np.interp(i, i[moving], ang[moving])
    rot = ndimage.median_filter(ang, size=window, mode="nearest")
    c, s = np.cos(rot), np.sin(rot)
    pred = np.column_stack([c * do[:, 0] - s * do[:, 1], s * do[:, 0] + c * do[:, 1]])
    resid = np.hypot(*(dg - pred).T)
    gap = np.diff(t) <= int(max_gap_s * 1e9)
    return np.asarray(t[1:][(resid > jump_m) & gap], dtype=np.int64)


@dataclass(frozen=True)
class Recovery:
    """How the LbL error behaved after one GNSS jump.

    Attributes:
        t_ns: the jump's stamp.
        recovery_s: seconds until the error stays below 0.5 m for 5 s (0: it never left the
            bound; None: it did not recover before the end).
        peak_m: largest absolute error in the 10 s after the jump.
    """

    t_ns: int
    recovery_s: float | None
    peak_m: float


@dataclass(frozen=True)
class Integrity:
    """How well a protection level bounds the error (spec §8 **[beyond]**).

    The Stanford diagram against the alert limit AL: *nominal* error ≤ HPL ≤ AL; *misleading*
    HPL < error ≤ AL; *hazardous* HPL ≤ AL < error (and HPL < error); *unavailable* HPL > AL.

    Attributes:
        n: outputs with a protection level.
        risk: share with error > HPL (claimed: ≤ 10⁻³).
        availability_lane: share with HPL ≤ 0.725 m (the lane bound).
        availability: share with HPL ≤ the alert limit.
        alert_limit_m: the alert limit, metres.
        nominal, misleading, hazardous, unavailable: counts of the four regions.
    """

    n: int
    risk: float
    availability_lane: float
    availability: float
    alert_limit_m: float
    nominal: int
    misleading: int
    hazardous: int
    unavailable: int

    @classmethod
    def of(
        cls, absolute: ArrayLike, hpl_m: ArrayLike, alert_limit_m: float = ALERT_LIMIT_M
    ) -> Integrity | None:
        """The figures of (K,) errors and protection levels (NaN HPL left out; None if none;
        an infinite HPL — no protection claimed — is unavailable).

        >>> i = Integrity.of([0.1, 0.5, 2.0, 0.1], [0.3, 0.4, 0.5, 3.0])
        >>> i.risk, i.nominal, i.misleading, i.hazardous, i.unavailable
        (0.5, 1, 1, 1, 1)
        """
        e = np.asarray(absolute, dtype=np.float64)
        h = np.asarray(hpl_m, dtype=np.float64)
        ok = ~np.isnan(h) & np.isfinite(e)
        e, h = e[ok], h[ok]
        if e.size == 0:
            return None
        avail = h <= alert_limit_m
        over = e > h
        return cls(
            n=int(e.size),
            risk=float(np.mean(over)),
            availability_lane=float(np.mean(h <= LANE_BOUND_M)),
            availability=float(np.mean(avail)),
            alert_limit_m=alert_limit_m,
            nominal=int(np.sum(avail & ~over)),
            misleading=int(np.sum(avail & over & (e <= alert_limit_m))),
            hazardous=int(np.sum(avail & over & (e > alert_limit_m))),
            unavailable=int(np.sum(~avail)),
        )


@dataclass(frozen=True, eq=False)
class SourceEvaluation:
    """Everything spec §8 reports for one source.

    Attributes:
        errors: the per-stamp errors.
        absolute, longitudinal, lateral, heading: figures (heading in degrees).
        box_absolute, box_longitudinal, box_lateral: boxplot values.
        lane_share: share of outputs with |lateral| ≤ 0.725 m.
        convergence_s: time to converge from the cold start (None: never).
        recoveries: one per GNSS jump.
        nees_mean: mean position NEES (NaN without covariances).
        nees_in95: share of outputs with NEES ≤ χ²₂(0.95).
        nees_supported: mean NEES of the supported outputs.
        converged_ns: stamp of the first convergence (None: never).
        after: absolute error after the first convergence (all outputs if it never converged).
        after_lateral: lateral error after the first convergence.
        supported_share: share of outputs with ``supported``.
        supported_absolute, supported_lateral: the errors of the supported outputs after the
            first convergence.
        unsupported_absolute: the absolute error of the outputs without ``supported``.
        integrity: the protection level's figures (None: none reported).
        reconvergence: after every stretch of at least :data:`GAP_MIN_S` without
            ``supported``, from its first supported output: the time until the error stays
            below :data:`CONVERGED_M` for :data:`RECONVERGED_HOLD_S`.
    """

    errors: PoseErrors
    absolute: ErrorStats
    longitudinal: ErrorStats
    lateral: ErrorStats
    heading: ErrorStats
    box_absolute: BoxStats
    box_longitudinal: BoxStats
    box_lateral: BoxStats
    lane_share: float
    convergence_s: float | None
    recoveries: tuple[Recovery, ...] = ()
    nees_mean: float = math.nan
    nees_in95: float = math.nan
    nees_supported: float = math.nan
    converged_ns: int | None = None
    after: ErrorStats = field(default_factory=lambda: ErrorStats.of([]))
    after_lateral: ErrorStats = field(default_factory=lambda: ErrorStats.of([]))
    supported_share: float = math.nan
    supported_absolute: ErrorStats = field(default_factory=lambda: ErrorStats.of([]))
    supported_lateral: ErrorStats = field(default_factory=lambda: ErrorStats.of([]))
    unsupported_absolute: ErrorStats = field(default_factory=lambda: ErrorStats.of([]))
    integrity: Integrity | None = None
    reconvergence: tuple[Recovery, ...] = ()

    @property
    def recovery_max_s(self) -> float:
        """The longest recovery after a GNSS jump, seconds (∞ if one never recovered, 0 if none
        left the bound or there was no jump)."""
        return _longest(self.recoveries)

    @property
    def reconvergence_max_s(self) -> float:
        """The longest re-convergence after a landmark gap, seconds (∞: one never did)."""
        return _longest(self.reconvergence)

    @property
    def name(self) -> str:
        """The source's name."""
        return self.errors.name

    def as_dict(self) -> dict[str, Any]:
        """The figures as plain JSON-ready values."""

        def st(s: ErrorStats) -> dict[str, Any]:
            return {k: _clean(v) for k, v in s.__dict__.items()}

        def bx(b: BoxStats) -> dict[str, Any]:
            return {k: _clean(v) for k, v in b.__dict__.items()}

        return {
            "name": self.name,
            "n": len(self.errors),
            "absolute": st(self.absolute),
            "longitudinal": st(self.longitudinal),
            "lateral": st(self.lateral),
            "heading_deg": st(self.heading),
            "box": {
                "absolute": bx(self.box_absolute),
                "longitudinal": bx(self.box_longitudinal),
                "lateral": bx(self.box_lateral),
            },
            "lane_share": _clean(self.lane_share),
            "convergence_s": self.convergence_s,
            "recoveries": [
                {"t_ns": r.t_ns, "recovery_s": r.recovery_s, "peak_m": _clean(r.peak_m)}
                for r in self.recoveries
            ],
            "nees_mean": _clean(self.nees_mean),
            "nees_in95": _clean(self.nees_in95),
            "nees_supported": _clean(self.nees_supported),
            "converged_ns": self.converged_ns,
            "after_convergence": {"absolute": st(self.after), "lateral": st(self.after_lateral)},
            "supported_share": _clean(self.supported_share),
            "supported": {
                "absolute": st(self.supported_absolute),
                "lateral": st(self.supported_lateral),
            },
            "unsupported": {"absolute": st(self.unsupported_absolute)},
            "integrity": (
                {k: _clean(v) for k, v in self.integrity.__dict__.items()}
                if self.integrity is not None
                else None
            ),
            "reconvergence": [
                {"t_ns": r.t_ns, "recovery_s": r.recovery_s, "peak_m": _clean(r.peak_m)}
                for r in self.reconvergence
            ],
            "recovery_max_s": _clean(self.recovery_max_s),
            "reconvergence_max_s": _clean(self.reconvergence_max_s),
        }


def _clean(v: object) -> object:
    if isinstance(v, float) and not math.isfinite(v):
        return None
    return v


def _finite_mean(v: FloatArray) -> float:
    v = v[np.isfinite(v)]
    return float(v.mean()) if v.size else math.nan


def _longest(recoveries: tuple[Recovery, ...]) -> float:
    times = [math.inf if r.recovery_s is None else r.recovery_s for r in recoveries]
    return max(times, default=0.0)


def _recoveries(
    err: PoseErrors, starts: IntArray, hold_s: float = CONVERGED_S
) -> tuple[Recovery, ...]:
    out = []
    for tj in starts:
        after = err.t_ns >= tj
        if not after.any():
            continue
        window = after & (err.t_ns <= tj + 10_000_000_000)
        peak = float(err.absolute[window].max()) if window.any() else math.nan
        rec = convergence_time(err.t_ns, err.absolute, start_ns=int(tj), hold_s=hold_s)
        if rec is None and bool(np.all(err.absolute[after] < CONVERGED_M)):
            rec = 0.0  # it never left the bound: the drive ended before 5 s had passed
        out.append(Recovery(int(tj), rec, peak))
    return tuple(out)


def landmark_returns(
    t_ns: IntArray, supported: BoolArray, min_gap_s: float = GAP_MIN_S
) -> IntArray:
    """Stamps of the first supported output after every stretch of at least ``min_gap_s``
    without one (landmarks back after a gap; the cold start does not count).

    >>> t = np.arange(0, 20) * 1_000_000_000
    >>> sup = np.r_[[True] * 5, [False] * 8, [True] * 7]
    >>> landmark_returns(t, sup).tolist()
    [13000000000]
    """
    if t_ns.size == 0 or not supported.any():
        return np.zeros(0, dtype=np.int64)
    idx = np.flatnonzero(supported)
    gaps = np.diff(t_ns[idx]) >= int(min_gap_s * 1e9)
    return np.asarray(t_ns[idx[1:][gaps]], dtype=np.int64)


def evaluate_source(
    series: PoseSeries, reference: MotionBuffer, jumps: IntArray | None = None
) -> SourceEvaluation:
    """Every figure of spec §8 for one source.

    Raises:
        InputError: no pose of the source lies within the reference's time span.
    """
    err = pose_errors(series, reference)
    if len(err) == 0:
        raise InputError(
            f"{series.name}: no pose lies within the reference's time span",
            hint="are the poses from this drive?",
        )
    nees = err.nees[np.isfinite(err.nees)]
    bound = float(stats.chi2.ppf(0.95, df=2))
    conv = convergence_time(err.t_ns, err.absolute)
    conv_ns = None if conv is None else int(err.t_ns[0]) + round(conv * 1e9)
    after = err.t_ns >= (conv_ns if conv_ns is not None else err.t_ns[0])
    sup = err.supported
    reported = series.supported is not None
    returns = landmark_returns(err.t_ns, sup) if reported else np.zeros(0, dtype=np.int64)
    return SourceEvaluation(
        errors=err,
        absolute=ErrorStats.of(err.absolute),
        longitudinal=ErrorStats.of(err.longitudinal),
        lateral=ErrorStats.of(err.lateral),
        heading=ErrorStats.of(err.heading_deg),
        box_absolute=BoxStats.of(err.absolute),
        box_longitudinal=BoxStats.of(err.longitudinal),
        box_lateral=BoxStats.of(err.lateral),
        lane_share=float(np.mean(np.abs(err.lateral) <= LANE_BOUND_M)),
        convergence_s=conv,
        recoveries=_recoveries(err, jumps) if jumps is not None else (),
        nees_mean=float(nees.mean()) if nees.size else math.nan,
        nees_in95=float(np.mean(nees <= bound)) if nees.size else math.nan,
        nees_supported=_finite_mean(err.nees[sup]),
        converged_ns=conv_ns,
        after=ErrorStats.of(err.absolute[after]),
        after_lateral=ErrorStats.of(err.lateral[after]),
        supported_share=float(np.mean(sup)) if reported else math.nan,
        supported_absolute=ErrorStats.of(err.absolute[after & sup]),
        supported_lateral=ErrorStats.of(err.lateral[after & sup]),
        unsupported_absolute=ErrorStats.of(err.absolute[~sup]),
        integrity=Integrity.of(err.absolute, err.hpl_m),
        reconvergence=_recoveries(err, returns, hold_s=RECONVERGED_HOLD_S),
    )


@dataclass(frozen=True, eq=False)
class Evaluation:
    """The evaluation of a localiser, side by side with raw GNSS (spec §8).

    Attributes:
        lbl: the localiser's figures.
        gnss: raw GNSS's figures (None if not given).
        jumps_t_ns: stamps of the GNSS jumps found.
        notes: free remarks (e.g. how jumps were found).
    """

    lbl: SourceEvaluation
    gnss: SourceEvaluation | None
    jumps_t_ns: IntArray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    notes: str = ""

    @property
    def improvement(self) -> float:
        """Mean absolute error of GNSS divided by the localiser's (NaN without GNSS)."""
        if self.gnss is None or not self.lbl.absolute.mean > 0:
            return math.nan
        return self.gnss.absolute.mean / self.lbl.absolute.mean

    def as_dict(self) -> dict[str, Any]:
        """The whole evaluation as JSON-ready values (per-stamp arrays left out)."""
        return {
            "lbl": self.lbl.as_dict(),
            "gnss": self.gnss.as_dict() if self.gnss else None,
            "improvement": _clean(self.improvement),
            "gnss_jumps": int(self.jumps_t_ns.size),
            "notes": self.notes,
        }

    def summary_rows(self) -> list[tuple[str, float, float]]:
        """Rows (figure, localiser, GNSS) of the summary table, metres/degrees/shares."""
        g = self.gnss
        nan = math.nan

        def pair(get: Any) -> tuple[float, float]:
            return float(get(self.lbl)), float(get(g)) if g is not None else nan

        rows: list[tuple[str, Any]] = [
            ("absolute mean [m]", lambda s: s.absolute.mean),
            ("absolute std [m]", lambda s: s.absolute.std),
            ("absolute max [m]", lambda s: s.absolute.max_abs),
            ("absolute 68.3 % [m]", lambda s: s.absolute.q683),
            ("absolute 95.5 % [m]", lambda s: s.absolute.q955),
            ("absolute 99.7 % [m]", lambda s: s.absolute.q997),
            ("longitudinal mean [m]", lambda s: s.longitudinal.mean),
            ("longitudinal 99.7 % [m]", lambda s: s.longitudinal.q997),
            ("lateral mean [m]", lambda s: s.lateral.mean),
            ("lateral std [m]", lambda s: s.lateral.std),
            ("lateral 68.3 % [m]", lambda s: s.lateral.q683),
            ("lateral 95.5 % [m]", lambda s: s.lateral.q955),
            ("lateral 99.7 % [m]", lambda s: s.lateral.q997),
            ("heading mean |err| [deg]", lambda s: s.heading.mean_abs),
            ("heading 99.7 % [deg]", lambda s: s.heading.q997),
            ("|lateral| ≤ 0.725 m [share]", lambda s: s.lane_share),
            ("convergence [s]", lambda s: nan if s.convergence_s is None else s.convergence_s),
            ("NEES mean (ideal 2)", lambda s: s.nees_mean),
            ("NEES ≤ χ²₂(95 %) [share]", lambda s: s.nees_in95),
            ("after convergence: mean [m]", lambda s: s.after.mean),
            ("after convergence: 99.7 % [m]", lambda s: s.after.q997),
            ("after convergence: max [m]", lambda s: s.after.max_abs),
            ("after conv.: lateral 99.7 % [m]", lambda s: s.after_lateral.q997),
            ("supported [share]", lambda s: s.supported_share),
            ("error > HPL [share]", lambda s: s.integrity.risk if s.integrity else nan),
            ("HPL ≤ 1 m [share]", lambda s: s.integrity.availability if s.integrity else nan),
            (
                "HPL ≤ 0.725 m [share]",
                lambda s: s.integrity.availability_lane if s.integrity else nan,
            ),
        ]
        return [(name, *pair(f)) for name, f in rows]


def evaluate(
    series: PoseSeries,
    reference: MotionBuffer,
    gnss: PoseSeries | None = None,
    *,
    jump_m: float = JUMP_M,
) -> Evaluation:
    """Evaluate a localiser (and raw GNSS beside it) against a reference (spec §8).

    Args:
        series: the localiser's poses (ENU of the reference's frame).
        reference: the reference poses in the same ENU frame.
        gnss: the raw GNSS fixes as a series (optional).
        jump_m: GNSS jump threshold, metres.

    Returns:
        The figures of both, with the recovery after every GNSS jump.
    """
    gnss_eval = None
    jumps = np.zeros(0, dtype=np.int64)
    notes = ""
    if gnss is not None and len(gnss):
        g_err = pose_errors(gnss, reference)
        jumps = detect_gnss_jumps(g_err, jump_m=jump_m)
        gnss_eval = evaluate_source(gnss, reference)
        notes = f"GNSS jumps: error-vector changes > {jump_m:g} m between consecutive fixes"
    return Evaluation(evaluate_source(series, reference, jumps), gnss_eval, jumps, notes)
