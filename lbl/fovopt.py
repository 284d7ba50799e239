"""Weather-dependent field-of-view optimisation of the front camera (spec §11, diss. §5.3).

The front camera's FOV is a symmetric trapezoid lying on the road ahead of the car. Its near
edge is fixed (at VRF x = h_fix, as wide as the image's lower corners); its far edge lies at
h = h_fix + h_trap with the width W(h_trap) + w, where W follows the camera's opening angle (the
legs of the configured trapezoid, extended) and w narrows (w < 0) or widens it. A grid search
over (h_trap, w) scores each trapezoid by one localisation run per drive (front camera only,
noised reference as motion input): μ = mean absolute error against the un-noised reference, and
the fluctuation σ of μ from ten round-robin bins of the per-output errors.

Per drive, every parameter set with μ ≤ μ_min + 2σ (σ of the μ_min set) is kept; the drive's
optimum is the average of the kept sets weighted by 1/μ; the category's FOV is the average of
its drives' optima. Held-out drives then score each category's FOV and the standard one: the
table "category × FOV used" (diss. Table 5.15).

Everything here is pure: the command (``cli/fovopt_cmd.py``) reads the files and its engine
(``cli/fovopt_engine.py``) spreads the runs over a Dask cluster.
"""

from __future__ import annotations

import math
import re
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from lbl.config import SensorConfig, VehicleConfig, check_fov
from lbl.drive import Drive, GnssTrack
from lbl.errors import ConfigError, InputError, LblError, LocalisationError
from lbl.evaluation import PoseSeries, pose_errors
from lbl.frames import FloatArray
from lbl.geometry import BoolArray
from lbl.landmarks import IntArray, LandmarkMap
from lbl.localisation import LocalisationResult, localise
from lbl.mapping import pose_track_buffer
from lbl.plm import PlmOptions

#: The front camera's name in the bundled test vehicle.
FRONT_CAMERA = "front_camera"
#: Bins of the fluctuation estimate (diss. App. D.5).
N_BINS = 10
#: Width of the kept region in fluctuations: μ ≤ μ_min + KEEP_SIGMAS·σ (spec §11).
KEEP_SIGMAS = 2.0
#: Name of the configured (standard) FOV in the cross table.
STANDARD = "standard"
#: The default grid of spec §11.
DEFAULT_GRID = "h=10:60:0.5,w=-23.5:2:0.5"

__all__ = [
    "DEFAULT_GRID",
    "FRONT_CAMERA",
    "KEEP_SIGMAS",
    "N_BINS",
    "STAGE_EVAL",
    "STAGE_GRID",
    "STAGE_NOISE",
    "STANDARD",
    "CategoryFov",
    "CrossTable",
    "DriveSurface",
    "FovGrid",
    "FovOptResult",
    "FovParams",
    "GridAxis",
    "GridPoint",
    "HeldOutRun",
    "RunScore",
    "TrapezoidGeometry",
    "bin_means",
    "category_fov",
    "category_fovs",
    "cross_table",
    "drive_optimum",
    "drive_surface",
    "fluctuation",
    "front_camera_only",
    "held_out_table",
    "kept_mask",
    "parse_grid",
    "score_errors",
    "score_run",
    "split_hold_out",
    "task_rng",
    "with_fov",
]


# --------------------------------------------------------------------------------------------
# The trapezoid


@dataclass(frozen=True)
class FovParams:
    """One parameter set of the trapezoid.

    Attributes:
        h_trap_m: length of the trapezoid from its near to its far edge, metres.
        w_m: change of the far edge's width against the opening angle's W(h), metres.
    """

    h_trap_m: float
    w_m: float

    def as_tuple(self) -> tuple[float, float]:
        """``(h_trap_m, w_m)``."""
        return (self.h_trap_m, self.w_m)


@dataclass(frozen=True)
class TrapezoidGeometry:
    """The fixed part of the front camera's trapezoid FOV (spec §11).

    Attributes:
        h_fix_m: VRF x of the near edge (the image's lower corners), metres.
        near_half_width_m: half the near edge's width, metres.
        opening_slope: growth of the half-width per metre of distance along the legs (tan of
            half the opening angle on the road), dimensionless.
    """

    h_fix_m: float
    near_half_width_m: float
    opening_slope: float

    def __post_init__(self) -> None:
        for name in ("h_fix_m", "near_half_width_m", "opening_slope"):
            v = getattr(self, name)
            if not math.isfinite(v):
                raise ConfigError(f"FOV trapezoid {name} = {v} must be finite")
        if self.near_half_width_m <= 0.0:
            raise ConfigError(
                f"FOV trapezoid near half-width {self.near_half_width_m} m must be > 0"
            )

    @classmethod
    def from_fov(cls, fov_vrf: FloatArray, name: str = FRONT_CAMERA) -> TrapezoidGeometry:
        """The geometry of a configured symmetric trapezoid FOV.

        Args:
            fov_vrf: (4, 2) counter-clockwise polygon in VRF, metres: two near corners at the
                same x, two far corners at a larger x, symmetric about y = 0.
            name: the sensor's name, for the message.

        Raises:
            ConfigError: the polygon is not such a trapezoid.

        >>> fov = np.array([[5.0, -5.0], [30.0, -12.5], [30.0, 12.5], [5.0, 5.0]])
        >>> TrapezoidGeometry.from_fov(fov)
        TrapezoidGeometry(h_fix_m=5.0, near_half_width_m=5.0, opening_slope=0.3)
        """
        p = np.asarray(fov_vrf, dtype=np.float64).reshape(-1, 2)
        hint = "fov-opt needs the front camera's FOV as a symmetric trapezoid ahead of the car"
        if p.shape[0] != 4:
            raise ConfigError(f"sensor {name!r}: FOV has {p.shape[0]} points, not 4", hint=hint)
        order = np.argsort(p[:, 0], kind="stable")
        near, far = p[order[:2]], p[order[2:]]
        scale = max(float(np.max(np.abs(p))), 1.0)
        tol = 1e-6 * scale
        sym = abs(near[0, 1] + near[1, 1]) <= tol and abs(far[0, 1] + far[1, 1]) <= tol
        if abs(near[0, 0] - near[1, 0]) > tol or abs(far[0, 0] - far[1, 0]) > tol or not sym:
            raise ConfigError(
                f"sensor {name!r}: FOV {p.tolist()} is not a trapezoid symmetric about y = 0",
                hint=hint,
            )
        h_fix, h_far = float(near[:, 0].mean()), float(far[:, 0].mean())
        n_half = float(np.abs(near[:, 1]).mean())
        f_half = float(np.abs(far[:, 1]).mean())
        if h_far - h_fix <= tol:
            raise ConfigError(f"sensor {name!r}: FOV trapezoid has no length", hint=hint)
        slope = (f_half - n_half) / (h_far - h_fix)
        return cls(_clean(h_fix), _clean(n_half), _clean(slope))

    def opening_width(self, h_trap_m: float) -> float:
        """W(h): the far edge's width that follows the opening angle, metres."""
        return 2.0 * (self.near_half_width_m + self.opening_slope * h_trap_m)

    def far_width(self, params: FovParams) -> float:
        """The far edge's width W(h) + w, metres."""
        return self.opening_width(params.h_trap_m) + params.w_m

    def params_of(self, fov_vrf: FloatArray) -> FovParams:
        """The parameter set (h_trap, w) of a trapezoid with this geometry's near edge.

        Raises:
            ConfigError: not a symmetric trapezoid, or its near edge differs from this one's.
        """
        other = TrapezoidGeometry.from_fov(fov_vrf)
        if not (
            math.isclose(other.h_fix_m, self.h_fix_m, abs_tol=1e-6)
            and math.isclose(other.near_half_width_m, self.near_half_width_m, abs_tol=1e-6)
        ):
            raise ConfigError("FOV trapezoid has another near edge than the fixed one")
        p = np.asarray(fov_vrf, dtype=np.float64)
        h_trap = float(p[:, 0].max()) - self.h_fix_m
        far = 2.0 * float(np.abs(p[p[:, 0] > self.h_fix_m + 1e-9, 1]).mean())
        return FovParams(_clean(h_trap), _clean(far - self.opening_width(h_trap)))

    def polygon(self, params: FovParams) -> FloatArray | None:
        """The trapezoid of a parameter set, or None if it is self-crossing or degenerate.

        Args:
            params: (h_trap, w).

        Returns:
            (4, 2) counter-clockwise vertices in VRF, metres: near right, far right, far left,
            near left; None when h_trap ≤ 0, the far width ≤ 0 (the legs cross), or the polygon
            is not a simple convex counter-clockwise quadrilateral.

        >>> g = TrapezoidGeometry(5.0, 5.0, 0.3)
        >>> g.polygon(FovParams(25.0, 0.0)).tolist()
        [[5.0, -5.0], [30.0, -12.5], [30.0, 12.5], [5.0, 5.0]]
        >>> g.polygon(FovParams(10.0, -23.5)) is None
        True
        """
        h = params.h_trap_m
        half = 0.5 * self.far_width(params)
        if not (math.isfinite(h) and math.isfinite(half)) or h <= 0.0 or half <= 0.0:
            return None
        x0, x1, n = self.h_fix_m, self.h_fix_m + h, self.near_half_width_m
        poly = np.array([[x0, -n], [x1, -half], [x1, half], [x0, n]], dtype=np.float64)
        # h > 0 and both half-widths > 0 make a simple convex trapezoid; check it all the same
        try:
            check_fov(FRONT_CAMERA, poly)
        except ConfigError:
            return None
        return poly


def _clean(v: float) -> float:
    """Round away float noise below 1e-9 (so 0.30000000000000004 prints as 0.3)."""
    return float(round(v, 9))


# --------------------------------------------------------------------------------------------
# The grid


@dataclass(frozen=True)
class GridAxis:
    """An inclusive range of parameter values ``start, start + step, …, ≤ stop``."""

    start: float
    stop: float
    step: float

    def __post_init__(self) -> None:
        vals = (self.start, self.stop, self.step)
        if not all(math.isfinite(v) for v in vals) or self.step <= 0 or self.stop < self.start:
            raise ConfigError(
                f"grid axis {self.start}:{self.stop}:{self.step} needs start ≤ stop and step > 0"
            )

    def values(self) -> FloatArray:
        """(n,) the axis values, rounded to 1e-9.

        >>> GridAxis(10.0, 11.0, 0.5).values().tolist()
        [10.0, 10.5, 11.0]
        """
        n = math.floor((self.stop - self.start) / self.step + 1e-9) + 1
        values = self.start + self.step * np.arange(n, dtype=np.float64)
        return np.round(values, 9).astype(np.float64)

    def spec(self) -> str:
        """``start:stop:step``."""
        return f"{self.start:g}:{self.stop:g}:{self.step:g}"


@dataclass(frozen=True)
class GridPoint:
    """One point of the grid: its flat index (h-major) and its parameter set."""

    index: int
    params: FovParams


@dataclass(frozen=True)
class FovGrid:
    """The (h_trap, w) search grid of spec §11."""

    h: GridAxis
    w: GridAxis

    @property
    def shape(self) -> tuple[int, int]:
        """(number of h values, number of w values)."""
        return (self.h.values().size, self.w.values().size)

    def points(self) -> list[GridPoint]:
        """Every point, flat index = i_h · n_w + i_w."""
        hs, ws = self.h.values(), self.w.values()
        return [
            GridPoint(i * ws.size + j, FovParams(float(h), float(w)))
            for i, h in enumerate(hs)
            for j, w in enumerate(ws)
        ]

    def valid_points(self, geometry: TrapezoidGeometry) -> list[GridPoint]:
        """The points whose trapezoid is not self-crossing (spec §11)."""
        return [p for p in self.points() if geometry.polygon(p.params) is not None]

    def spec(self) -> str:
        """The ``--grid`` text of this grid."""
        return f"h={self.h.spec()},w={self.w.spec()}"


_AXIS = re.compile(r"^\s*([hw])\s*=\s*([^:,]+):([^:,]+):([^:,]+)\s*$")


def parse_grid(text: str) -> FovGrid:
    """Parse ``h=START:STOP:STEP,w=START:STOP:STEP`` (metres; either axis may be omitted and
    then keeps the default of spec §11).

    Raises:
        ConfigError: malformed text, naming the offending part.

    >>> parse_grid("h=10:20:5,w=-2:0:1").spec()
    'h=10:20:5,w=-2:0:1'
    >>> parse_grid("w=0:0:1").h.spec()
    '10:60:0.5'
    """
    axes: dict[str, GridAxis] = {}
    hint = "e.g. --grid h=10:60:0.5,w=-23.5:2:0.5"
    for part in text.split(","):
        m = _AXIS.match(part)
        if not m:
            raise ConfigError(f"grid part {part.strip()!r} is not NAME=START:STOP:STEP", hint=hint)
        name = m.group(1)
        if name in axes:
            raise ConfigError(f"grid axis {name!r} is given twice", hint=hint)
        try:
            start, stop, step = (float(m.group(k)) for k in (2, 3, 4))
        except ValueError:
            raise ConfigError(f"grid part {part.strip()!r}: not a number", hint=hint) from None
        try:
            axes[name] = GridAxis(start, stop, step)
        except ConfigError as exc:
            raise ConfigError(f"grid axis {name}: {exc.message}", hint=hint) from None
    default = _DEFAULT_AXES
    return FovGrid(axes.get("h", default["h"]), axes.get("w", default["w"]))


_DEFAULT_AXES = {"h": GridAxis(10.0, 60.0, 0.5), "w": GridAxis(-23.5, 2.0, 0.5)}


# --------------------------------------------------------------------------------------------
# The score of one run


def bin_means(errors_m: FloatArray, n_bins: int = N_BINS) -> FloatArray:
    """Means of the per-output errors dealt round-robin into bins (output i → bin i mod n).

    Args:
        errors_m: (N,) absolute errors of one run, metres, in output order.
        n_bins: number of bins.

    Returns:
        (n_bins,) mean per bin, NaN for a bin that got no output (N < n_bins).

    >>> bin_means(np.arange(6.0), 3).tolist()
    [1.5, 2.5, 3.5]
    """
    e = np.asarray(errors_m, dtype=np.float64).ravel()
    idx = np.arange(e.size) % n_bins
    sums = np.bincount(idx, weights=e, minlength=n_bins)
    counts = np.bincount(idx, minlength=n_bins)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)


def fluctuation(errors_m: FloatArray, n_bins: int = N_BINS) -> float:
    """σ of μ: the standard deviation of the bin means of :func:`bin_means` (spec §11).

    The population standard deviation of the n_bins means, as the dissertation's App. D.5
    computes it, but around their *mean* (its pseudo-code subtracts the squared *sum*). Bins
    without outputs are left out; with fewer than two filled bins σ = 0.

    Args:
        errors_m: (N,) absolute errors of one run, metres, in output order.
        n_bins: number of bins.

    Returns:
        σ, metres.

    >>> fluctuation(np.array([1.0, 3.0, 1.0, 3.0]), 2)
    1.0
    """
    m = bin_means(errors_m, n_bins)
    m = m[np.isfinite(m)]
    if m.size < 2:
        return 0.0
    return float(np.sqrt(np.mean((m - m.mean()) ** 2)))


@dataclass(frozen=True)
class RunScore:
    """The score of one localisation run with one FOV.

    Attributes:
        mu_m: mean absolute error against the un-noised reference, metres (NaN: failed run).
        sigma_m: fluctuation of μ (:func:`fluctuation`), metres.
        n_outputs: number of scored outputs.
        bin_means_m: (n_bins,) the bin means σ comes from, metres.
        failure: why the run gave no score ("" if it did).
    """

    mu_m: float
    sigma_m: float
    n_outputs: int
    bin_means_m: tuple[float, ...] = ()
    failure: str = ""

    @property
    def ok(self) -> bool:
        """Whether the run has a finite score."""
        return math.isfinite(self.mu_m)

    @classmethod
    def failed(cls, reason: str) -> RunScore:
        """The score of a run that gave no output."""
        return cls(math.nan, math.nan, 0, (), reason)


def score_errors(errors_m: FloatArray, n_bins: int = N_BINS) -> RunScore:
    """μ and σ of one run from its per-output absolute errors.

    Args:
        errors_m: (N,) absolute position errors, metres; non-finite entries are a bug upstream
            and rejected.
        n_bins: bins of the fluctuation.

    >>> s = score_errors(np.array([1.0, 3.0, 1.0, 3.0]), 2)
    >>> (s.mu_m, s.sigma_m, s.n_outputs)
    (2.0, 1.0, 4)
    """
    e = np.asarray(errors_m, dtype=np.float64).ravel()
    if e.size == 0:
        return RunScore.failed("no localisation output to score")
    if not np.all(np.isfinite(e)):
        raise LblError(f"{int(np.sum(~np.isfinite(e)))} non-finite localisation errors")
    means = tuple(float(v) for v in bin_means(e, n_bins))
    return RunScore(float(e.mean()), fluctuation(e, n_bins), int(e.size), means)


# --------------------------------------------------------------------------------------------
# Kept region, optima, categories


def kept_mask(mu_m: FloatArray, sigma_m: FloatArray, k: float = KEEP_SIGMAS) -> BoolArray:
    """The kept region μ ≤ μ_min + k·σ, σ being the fluctuation of the μ_min set (spec §11).

    Args:
        mu_m: (K,) μ per parameter set, metres; NaN = failed run (never kept).
        sigma_m: (K,) σ per parameter set, metres.
        k: width of the region in σ.

    Returns:
        (K,) bool; all False if no run has a score.

    >>> kept_mask(np.array([0.5, 0.6, 0.8, np.nan]), np.array([0.05, 0.3, 0.1, 0.0])).tolist()
    [True, True, False, False]
    """
    mu = np.asarray(mu_m, dtype=np.float64)
    sig = np.asarray(sigma_m, dtype=np.float64)
    ok = np.isfinite(mu)
    if not ok.any():
        return np.zeros(mu.shape, dtype=bool)
    best = int(np.nanargmin(np.where(ok, mu, np.inf)))
    s = float(sig[best]) if math.isfinite(float(sig[best])) else 0.0
    with np.errstate(invalid="ignore"):
        return np.asarray(ok & (mu <= mu[best] + k * s))


def drive_optimum(params: FloatArray, mu_m: FloatArray, kept: BoolArray) -> FloatArray:
    """The drive's optimum: the kept parameter sets averaged with weights 1/μ (spec §11).

    Args:
        params: (K, 2) parameter sets (h_trap, w), metres.
        mu_m: (K,) μ per set, metres.
        kept: (K,) bool, the kept region.

    Returns:
        (2,) (h_trap, w), metres.

    Raises:
        LblError: nothing is kept.

    >>> drive_optimum(np.array([[10.0, 0.0], [20.0, -2.0]]), np.array([0.5, 1.0]),
    ...               np.array([True, True])).tolist()
    [13.333333333333334, -0.6666666666666666]
    """
    p = np.asarray(params, dtype=np.float64).reshape(-1, 2)
    mu = np.asarray(mu_m, dtype=np.float64)
    sel = np.asarray(kept, dtype=bool)
    if not sel.any():
        raise LblError("no parameter set has a score: every localisation run failed")
    if np.any(mu[sel] <= 0.0):  # a perfect run: the weight 1/μ is infinite
        sel = sel & (mu <= 0.0)
        return np.asarray(p[sel].mean(axis=0))
    w = 1.0 / mu[sel]
    return np.asarray((p[sel] * w[:, None]).sum(axis=0) / w.sum())


def category_fov(optima: FloatArray) -> FloatArray:
    """The category's parameter set: the mean of its drives' optima (spec §11).

    Args:
        optima: (D, 2) drive optima (h_trap, w), metres.

    >>> category_fov(np.array([[14.0, -1.0], [16.0, 1.0]])).tolist()
    [15.0, 0.0]
    """
    o = np.asarray(optima, dtype=np.float64).reshape(-1, 2)
    if o.shape[0] == 0:
        raise LblError("a weather category without training drives has no FOV")
    return np.asarray(o.mean(axis=0))


@dataclass(frozen=True, eq=False)
class DriveSurface:
    """The grid search of one drive: the μ surface, the kept region and the optimum.

    Attributes:
        drive_id: the drive.
        weather: its category.
        params: (K, 2) parameter sets (h_trap, w) that were run, metres.
        grid_index: (K,) their flat grid indices.
        mu_m: (K,) μ, metres (NaN: the run failed).
        sigma_m: (K,) σ, metres.
        n_outputs: (K,) scored outputs per run.
        kept: (K,) bool, the kept region.
        optimum: (2,) the 1/μ-weighted optimum (h_trap, w), metres.
        failures: {grid index: reason} of the runs that failed.
    """

    drive_id: str
    weather: str
    params: FloatArray
    grid_index: IntArray
    mu_m: FloatArray
    sigma_m: FloatArray
    n_outputs: IntArray
    kept: BoolArray
    optimum: FloatArray
    failures: Mapping[int, str] = field(default_factory=dict)

    @property
    def best(self) -> int:
        """Row of the smallest μ."""
        return int(np.nanargmin(np.where(np.isfinite(self.mu_m), self.mu_m, np.inf)))


def drive_surface(
    drive_id: str,
    weather: str,
    points: Sequence[GridPoint],
    scores: Sequence[RunScore],
    k: float = KEEP_SIGMAS,
) -> DriveSurface:
    """Assemble one drive's grid search (kept region and optimum included).

    Args:
        drive_id: the drive.
        weather: its category.
        points: the grid points that were run.
        scores: their scores, in the same order.
        k: width of the kept region in σ.
    """
    if len(points) != len(scores):
        raise LblError(f"{len(points)} grid points but {len(scores)} scores")
    params = np.array([p.params.as_tuple() for p in points], dtype=np.float64).reshape(-1, 2)
    mu = np.array([s.mu_m for s in scores], dtype=np.float64)
    sig = np.array([s.sigma_m for s in scores], dtype=np.float64)
    kept = kept_mask(mu, sig, k)
    try:
        optimum = drive_optimum(params, mu, kept)
    except LblError as exc:
        raise LblError(f"drive {drive_id!r}: {exc.message}") from None
    return DriveSurface(
        drive_id=drive_id,
        weather=weather,
        params=params,
        grid_index=np.array([p.index for p in points], dtype=np.int64),
        mu_m=mu,
        sigma_m=sig,
        n_outputs=np.array([s.n_outputs for s in scores], dtype=np.int64),
        kept=kept,
        optimum=optimum,
        failures={p.index: s.failure for p, s in zip(points, scores, strict=True) if not s.ok},
    )


# --------------------------------------------------------------------------------------------
# The cross table


@dataclass(frozen=True, eq=False)
class CrossTable:
    """Mean error on held-out drives per weather category (rows) and FOV used (columns).

    Attributes:
        categories: row names.
        fovs: column names: the categories' FOVs, then :data:`STANDARD` last.
        mean_m: (R, C) mean of the held-out drives' μ, metres (NaN: no scored run).
        counts: (R, C) number of held-out drives with a score in each cell.
    """

    categories: tuple[str, ...]
    fovs: tuple[str, ...]
    mean_m: FloatArray
    counts: IntArray

    def cell(self, category: str, fov: str) -> float:
        """The mean error of one cell, metres."""
        return float(self.mean_m[self.categories.index(category), self.fovs.index(fov)])

    def improvement(self, category: str) -> float:
        """Standard minus own-category FOV error on the category's drives, metres (> 0: the
        optimised FOV is better)."""
        return self.cell(category, STANDARD) - self.cell(category, category)


def cross_table(
    runs: Iterable[tuple[str, str, float]],
    categories: Sequence[str],
) -> CrossTable:
    """The table "category × FOV used" of mean errors (diss. Table 5.15).

    Args:
        runs: (drive category, FOV name, μ in metres) of every held-out run; FOV names are the
            categories and :data:`STANDARD`. Runs with a NaN μ (failed) are left out.
        categories: the categories, in row (and column) order.

    >>> t = cross_table([("dry", "dry", 0.6), ("dry", "standard", 0.9),
    ...                  ("dry", "dry", 0.8), ("dry", "standard", 1.1)], ["dry"])
    >>> t.fovs, t.mean_m.round(3).tolist(), round(t.improvement("dry"), 3)
    (('dry', 'standard'), [[0.7, 1.0]], 0.3)
    """
    rows = tuple(categories)
    cols = (*rows, STANDARD)
    sums = np.zeros((len(rows), len(cols)))
    counts = np.zeros((len(rows), len(cols)), dtype=np.int64)
    for cat, fov, mu in runs:
        if cat not in rows or fov not in cols:
            raise LblError(f"held-out run of category {cat!r} with FOV {fov!r} has no cell")
        if math.isfinite(mu):
            sums[rows.index(cat), cols.index(fov)] += mu
            counts[rows.index(cat), cols.index(fov)] += 1
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(counts > 0, sums / np.maximum(counts, 1), np.nan)
    return CrossTable(rows, cols, mean, counts)


# --------------------------------------------------------------------------------------------
# The configuration of a run


def with_fov(
    config: VehicleConfig, fov_vrf: FloatArray, camera: str = FRONT_CAMERA
) -> VehicleConfig:
    """A copy of the config whose camera has another FOV (everything else unchanged).

    Raises:
        ConfigError: no such sensor, or the FOV is not convex and counter-clockwise.
    """
    cam = config.sensor(camera)
    new = replace(cam, fov_vrf=np.asarray(fov_vrf, dtype=np.float64))
    return replace(config, sensors=tuple(new if s is cam else s for s in config.sensors))


def front_camera_only(config: VehicleConfig, camera: str = FRONT_CAMERA) -> VehicleConfig:
    """A copy of the config with the camera enabled and every other sensor disabled.

    Raises:
        ConfigError: no such sensor.
    """
    config.sensor(camera)
    sensors: list[SensorConfig] = [replace(s, enabled=s.name == camera) for s in config.sensors]
    return replace(config, sensors=tuple(sensors))


# --------------------------------------------------------------------------------------------
# Seeds, the hold-out split, the categories


#: Stages of the experiment; each has its own branch of random numbers.
STAGE_GRID, STAGE_EVAL, STAGE_NOISE = 0, 1, 2


def task_rng(seed: int, stage: int, drive_index: int, index: int = 0) -> np.random.Generator:
    """The generator of one task, derived from (seed, stage, drive index, index) only.

    The stream of a task never depends on when or where it runs, so a serial run, a run on any
    number of workers and a resumed run all draw the same numbers.

    Args:
        seed: the run's seed (≥ 0).
        stage: :data:`STAGE_GRID`, :data:`STAGE_EVAL` or :data:`STAGE_NOISE`.
        drive_index: position of the drive among the inputs.
        index: the grid stage uses 0 for every grid point of a drive (common random numbers:
            differences between grid points are the FOV's, not the dice's); the evaluation
            stage uses the evaluation seed's number, shared by every FOV of a drive (a paired
            comparison, see ``cli.fovopt_engine.Task.stream``).

    >>> a = task_rng(7, STAGE_GRID, 1, 42).random()
    >>> a == task_rng(7, STAGE_GRID, 1, 42).random() != task_rng(7, STAGE_GRID, 1, 43).random()
    True
    """
    ss = np.random.SeedSequence(seed, spawn_key=(stage, drive_index, index))
    return np.random.default_rng(ss)


def split_hold_out(
    weathers: Sequence[str], hold_out: int
) -> tuple[tuple[int, ...], tuple[int, ...]]:
    """Split drives into training and held-out ones: per category, the last ``hold_out`` drives
    (in input order) are held out.

    Args:
        weathers: category of each drive, in input order.
        hold_out: held-out drives per category.

    Returns:
        (training indices, held-out indices), each in input order.

    Raises:
        ConfigError: a category would have no training drive left.

    >>> split_hold_out(["dry", "wet", "dry", "dry", "wet", "wet"], 1)
    ((0, 1, 2, 4), (3, 5))
    """
    if hold_out < 0:
        raise ConfigError(f"--hold-out {hold_out} must be ≥ 0")
    held: list[int] = []
    for cat in dict.fromkeys(weathers):
        idx = [i for i, w in enumerate(weathers) if w == cat]
        if len(idx) <= hold_out:
            raise ConfigError(
                f"weather {cat!r} has {len(idx)} drive(s): holding out {hold_out} leaves none "
                "to optimise on",
                hint="give more drives of that weather or a smaller --hold-out",
            )
        held += idx[len(idx) - hold_out :] if hold_out else []
    train = tuple(i for i in range(len(weathers)) if i not in held)
    return train, tuple(sorted(held))


@dataclass(frozen=True, eq=False)
class CategoryFov:
    """The optimised FOV of one weather category.

    Attributes:
        weather: the category.
        drive_ids: its training drives.
        drive_optima: (D, 2) their optima (h_trap, w), metres.
        params: the category's parameter set (mean of the optima).
        fov_vrf: (4, 2) its trapezoid, counter-clockwise, VRF metres.
    """

    weather: str
    drive_ids: tuple[str, ...]
    drive_optima: FloatArray
    params: FovParams
    fov_vrf: FloatArray


def category_fovs(
    surfaces: Sequence[DriveSurface], geometry: TrapezoidGeometry
) -> tuple[CategoryFov, ...]:
    """Every category's FOV from its drives' surfaces, in order of first appearance.

    Raises:
        LblError: a category's mean parameter set is not a valid trapezoid (cannot happen for
            optima of valid trapezoids, whose far width is linear in (h_trap, w)).
    """
    out = []
    for cat in dict.fromkeys(s.weather for s in surfaces):
        mine = [s for s in surfaces if s.weather == cat]
        optima = np.array([s.optimum for s in mine], dtype=np.float64).reshape(-1, 2)
        h, w = category_fov(optima)
        params = FovParams(_clean(float(h)), _clean(float(w)))
        poly = geometry.polygon(params)
        if poly is None:
            raise LblError(f"weather {cat!r}: the mean optimum {params} is not a valid trapezoid")
        out.append(CategoryFov(cat, tuple(s.drive_id for s in mine), optima, params, poly))
    return tuple(out)


@dataclass(frozen=True)
class HeldOutRun:
    """One held-out drive localised with one FOV and one evaluation seed.

    Attributes:
        drive_id: the drive.
        weather: its category (the table's row).
        fov: the FOV used: a category or :data:`STANDARD` (the table's column).
        score: the run's score.
        repeat: which of the evaluation seeds (0 … eval_seeds − 1) the run used; every FOV of
            a drive is run with the same seeds.
    """

    drive_id: str
    weather: str
    fov: str
    score: RunScore
    repeat: int = 0


@dataclass(frozen=True, eq=False)
class FovOptResult:
    """Everything the optimisation found (what the command writes and the report draws).

    Attributes:
        geometry: the fixed part of the trapezoid.
        grid: the search grid.
        standard: parameter set of the configured (standard) FOV.
        standard_fov_vrf: (4, 2) the configured FOV.
        surfaces: one grid search per training drive.
        categories: the categories' FOVs.
        held_out: the held-out runs (empty without ``--hold-out``).
        table: the cross table of the held-out runs (None without held-out drives).
        seed: the run's seed.
        camera: the optimised sensor.
    """

    geometry: TrapezoidGeometry
    grid: FovGrid
    standard: FovParams
    standard_fov_vrf: FloatArray
    surfaces: tuple[DriveSurface, ...]
    categories: tuple[CategoryFov, ...]
    held_out: tuple[HeldOutRun, ...]
    table: CrossTable | None
    seed: int
    camera: str = FRONT_CAMERA

    def category(self, weather: str) -> CategoryFov:
        """The FOV of one category."""
        for c in self.categories:
            if c.weather == weather:
                return c
        raise LblError(f"no optimised FOV for weather {weather!r}")


def held_out_table(runs: Sequence[HeldOutRun], categories: Sequence[str]) -> CrossTable:
    """The cross table of held-out runs (rows: the drives' categories; columns: FOV used).

    A drive run with several evaluation seeds enters its cell once, with the mean μ over its
    seeds (failed runs left out), so every drive weighs the same and a cell's count is a count
    of drives: cell = mean over the row's held-out drives of (mean over seeds of μ).

    >>> s = lambda mu: RunScore(mu, 0.0, 1)
    >>> runs = [HeldOutRun("a", "dry", "dry", s(0.4), 0), HeldOutRun("a", "dry", "dry", s(0.6), 1),
    ...         HeldOutRun("b", "dry", "dry", s(0.2), 0)]
    >>> t = held_out_table(runs, ["dry"])
    >>> round(t.cell("dry", "dry"), 6), t.counts.tolist()
    (0.35, [[2, 0]])
    """
    groups: dict[tuple[str, str, str], list[float]] = {}
    for r in runs:
        groups.setdefault((r.drive_id, r.weather, r.fov), []).append(r.score.mu_m)
    per_drive = []
    for (_, weather, fov), mus in groups.items():
        ok = [m for m in mus if math.isfinite(m)]
        per_drive.append((weather, fov, float(np.mean(ok)) if ok else math.nan))
    return cross_table(per_drive, categories)


# --------------------------------------------------------------------------------------------
# One run


def score_run(
    drive: Drive,
    lmap: LandmarkMap,
    config: VehicleConfig,
    fov_vrf: FloatArray,
    *,
    rng: np.random.Generator,
    camera: str = FRONT_CAMERA,
    n_bins: int = N_BINS,
    options: PlmOptions | None = None,
) -> RunScore:
    """Localise one drive with one camera FOV and score it against its reference (spec §11).

    Args:
        drive: the drive, its GNSS and ego-motion already the noised reference (spec §12); its
            reference is the un-noised truth the outputs are scored against.
        lmap: the map to localise in.
        config: the vehicle config (callers enable only the camera: :func:`front_camera_only`).
        fov_vrf: (K, 2) the camera's FOV for this run, counter-clockwise, VRF metres.
        rng: the generator of the run's random draws.
        camera: the sensor whose FOV is set.
        n_bins: bins of the fluctuation.
        options: PLM settings beyond the config (default: :class:`PlmOptions`'s).

    Returns:
        μ, σ and the output count; a failed score (with the reason) if the localisation could
        not run.

    Raises:
        InputError: the drive has no reference to score against.
    """
    if drive.reference is None or len(drive.reference) < 2:
        raise InputError(f"drive {drive.drive_id!r} has no reference to score the FOV against")
    cfg = with_fov(config, fov_vrf, camera)
    try:
        result = localise(drive, lmap, cfg, rng=rng, options=options)
    except LocalisationError as exc:
        return RunScore.failed(exc.one_line())
    return score_errors(_absolute_errors(result, drive.reference), n_bins)


def _absolute_errors(result: LocalisationResult, reference: GnssTrack) -> FloatArray:
    """(K,) distance of every output from the reference at its stamp, metres (spec §8)."""
    ref = pose_track_buffer(reference, result.frame, "reference")
    series = PoseSeries.build("LbL", result.t_ns, result.pose_enu, result.cov)
    return pose_errors(series, ref).absolute
