"""Road-marking geometry along polylines: arc length, resampling, offsets and dash synthesis.

Shared by the Lanelet2 importer (``formats.lanelet2``), which turns whole dashed lines of an HD
map into single dashes, and by the simulator's procedural world generator. Everything is pure and
vectorised: (n, 2) float64 polylines in metres (any planar frame, usually ENU) in, arrays out.

Dash patterns (German rules):

* ``RURAL`` — Leitlinie (Zeichen 340) outside built-up areas: 6 m dash, 12 m gap (dash : gap =
  1 : 2), spec §13; "Verhältnis von Strich zu Lücke bei Leitlinien in der Regel 1:2 (außerhalb
  von Knotenpunkten); für BAB … 6 m (Strich) : 12 m (Lücke)" (colliseum.eu, *Fahrbahnmarkierung*,
  summarising the FGSV's RMS).
* ``URBAN`` — Leitlinie inside built-up areas: 3 m dash, 6 m gap, spec §13; "Innerorts beträgt
  die Strichlänge meist 3 m (d.h. außerhalb von Knotenpunkten 3 m : 6 m)" (same source).
* ``JUNCTION`` — Leitlinie within junctions, dash : gap = 1 : 1, "oft 3 m : 3 m" (same source).
  The dashes that the Karlsruhe Lanelet2 map marks individually near its crossings measure
  ≈3.0 m dash / ≈2.9 m gap, i.e. this pattern.

A 6 m / 6 m "Breitstrich" preset is *not* provided: no text of the RMS available to this project
states it, so it is left to the caller to build ``DashPattern(6.0, 6.0, "broad")`` if wanted.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray

from lbl.errors import LblError

FloatArray = NDArray[np.float64]

#: A dash cut by the end of a line is kept if at least this share of a full dash remains.
DEFAULT_MIN_FRACTION = 0.5


# --------------------------------------------------------------------------------------------
# Polyline helpers


def as_polyline(xy: ArrayLike) -> FloatArray:
    """A clean (n, 2) float64 copy of a polyline with consecutive duplicate vertices removed.

    Raises:
        LblError: not (n, 2), or non-finite coordinates.

    >>> as_polyline([[0, 0], [0, 0], [1, 0]]).tolist()
    [[0.0, 0.0], [1.0, 0.0]]
    """
    p = np.array(xy, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2:
        raise LblError(f"a polyline must be an (n, 2) array, got shape {p.shape}")
    if not np.all(np.isfinite(p)):
        raise LblError("a polyline has non-finite coordinates")
    if p.shape[0] > 1:
        keep = np.concatenate([[True], np.any(np.diff(p, axis=0) != 0.0, axis=1)])
        p = p[keep]
    return p


def arc_length(xy: ArrayLike) -> FloatArray:
    """Cumulative arc length at every vertex of a polyline.

    Args:
        xy: (n, 2) vertices, metres.

    Returns:
        (n,) arc length from the first vertex, metres (``[0.0]`` for a single point).

    >>> arc_length([[0, 0], [3, 4], [3, 5]]).tolist()
    [0.0, 5.0, 6.0]
    """
    p = np.asarray(xy, dtype=np.float64).reshape(-1, 2)
    if p.shape[0] == 0:
        return np.zeros(0)
    seg = np.hypot(*np.diff(p, axis=0).T) if p.shape[0] > 1 else np.zeros(0)
    return np.concatenate([[0.0], np.cumsum(seg)])


def points_at(xy: ArrayLike, s_m: ArrayLike) -> FloatArray:
    """Points at given arc-length positions along a polyline (linear between vertices).

    Positions outside ``[0, length]`` are clamped to the ends.

    Args:
        xy: (n, 2) vertices, metres, n ≥ 1.
        s_m: (m,) arc-length positions, metres.

    Returns:
        (m, 2) points, metres.

    >>> points_at([[0, 0], [10, 0], [10, 10]], [5.0, 15.0]).tolist()
    [[5.0, 0.0], [10.0, 5.0]]
    """
    p = as_polyline(xy)
    s = np.asarray(s_m, dtype=np.float64).reshape(-1)
    if p.shape[0] == 0:
        raise LblError("cannot interpolate along an empty polyline")
    if p.shape[0] == 1:
        return np.repeat(p, s.shape[0], axis=0)
    cum = arc_length(p)
    return np.column_stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])])


def resample_polyline(xy: ArrayLike, step_m: float) -> FloatArray:
    """Resample a polyline at equal arc-length steps, keeping both ends.

    The spacing is the largest value ≤ ``step_m`` that divides the length evenly, so the result
    has ``ceil(length / step_m) + 1`` points.

    Args:
        xy: (n, 2) vertices, metres.
        step_m: wanted spacing, metres (> 0).

    Returns:
        (m, 2) points, metres.

    >>> resample_polyline([[0, 0], [10, 0]], 4.0).tolist()
    [[0.0, 0.0], [3.3333333333333335, 0.0], [6.666666666666667, 0.0], [10.0, 0.0]]
    """
    if not step_m > 0.0:
        raise LblError(f"resampling step must be positive, got {step_m}")
    p = as_polyline(xy)
    total = float(arc_length(p)[-1]) if p.shape[0] else 0.0
    n = max(1, int(np.ceil(total / step_m - 1e-9)))
    return points_at(p, np.linspace(0.0, total, n + 1))


def polyline_midpoint(xy: ArrayLike) -> FloatArray:
    """The point halfway along a polyline by arc length (the point itself for n = 1).

    Args:
        xy: (n, 2) vertices, metres.

    Returns:
        (2,) point, metres.

    >>> polyline_midpoint([[0, 0], [2, 0], [2, 2]]).tolist()
    [2.0, 0.0]
    """
    p = as_polyline(xy)
    return np.asarray(points_at(p, [arc_length(p)[-1] / 2.0])[0], dtype=np.float64)


def sub_polyline(xy: ArrayLike, s0_m: float, s1_m: float) -> FloatArray:
    """The part of a polyline between two arc-length positions, with its inner vertices.

    Args:
        xy: (n, 2) vertices, metres.
        s0_m: start position, metres.
        s1_m: end position, metres (≥ ``s0_m``; both are clamped to the line).

    Returns:
        (m, 2) vertices from the point at ``s0_m`` to the point at ``s1_m``.

    >>> sub_polyline([[0, 0], [10, 0], [10, 10]], 5.0, 12.0).tolist()
    [[5.0, 0.0], [10.0, 0.0], [10.0, 2.0]]
    """
    p = as_polyline(xy)
    cum = arc_length(p)
    a, b = np.clip([s0_m, s1_m], 0.0, cum[-1])
    if b < a:
        raise LblError(f"sub-polyline from {s0_m} m to {s1_m} m runs backwards")
    inner = p[(cum > a) & (cum < b)]
    ends = points_at(p, [a, b])
    return as_polyline(np.concatenate([ends[:1], inner, ends[1:]]))


def offset_polyline(xy: ArrayLike, distance_m: float) -> FloatArray:
    """A parallel polyline at a lateral distance (positive = left of the direction of travel).

    Uses shapely's ``offset_curve`` with mitred joins; the direction is kept for either sign.
    Vertices within 1 µm of collinear are dropped first (GEOS splits offsets of such
    nanometre zig-zags, which every projected map has, into touching pieces).

    Args:
        xy: (n, 2) vertices, metres, n ≥ 2.
        distance_m: lateral offset, metres.

    Returns:
        (m, 2) vertices, metres.

    >>> offset_polyline([[0, 0], [10, 0]], 1.0).tolist()
    [[0.0, 1.0], [10.0, 1.0]]
    """
    p = as_polyline(xy)
    if p.shape[0] < 2:
        raise LblError("cannot offset a polyline with fewer than two distinct points")
    if distance_m == 0.0:
        return p
    line = shapely.simplify(shapely.LineString(p), 1e-6, preserve_topology=False)
    out = shapely.offset_curve(line, float(distance_m), join_style="mitre", mitre_limit=5.0)
    if out.geom_type == "MultiLineString":
        out = shapely.line_merge(out)
    if out.is_empty or out.geom_type != "LineString":
        raise LblError(f"offsetting the polyline by {distance_m} m does not give one line")
    return as_polyline(np.asarray(out.coords, dtype=np.float64)[:, :2])


# --------------------------------------------------------------------------------------------
# Dashes


def dash_intervals(
    length_m: float,
    dash_m: float,
    gap_m: float,
    phase_m: float = 0.0,
    *,
    min_fraction: float = DEFAULT_MIN_FRACTION,
) -> FloatArray:
    """Arc-length intervals of the dashes of a dash/gap pattern laid along a line.

    The pattern repeats with period ``dash_m + gap_m``; ``phase_m`` is how far into the period
    the line starts: 0 starts with a full dash, ``dash_m`` starts with a full gap. Dash k covers
    ``[k·P − phase, k·P − phase + dash]`` clipped to ``[0, length]``. A dash cut by either end is
    kept if at least ``min_fraction · dash_m`` of it remains, otherwise dropped.

    Args:
        length_m: line length, metres (≥ 0).
        dash_m: dash length, metres (> 0).
        gap_m: gap length, metres (≥ 0).
        phase_m: offset into the period at the start of the line, metres.
        min_fraction: share of a dash a clipped dash needs to be kept, in [0, 1].

    Returns:
        (K, 2) start and end arc length of every dash, metres, increasing.

    >>> dash_intervals(20.0, 3.0, 6.0).tolist()
    [[0.0, 3.0], [9.0, 12.0], [18.0, 20.0]]
    >>> dash_intervals(20.0, 3.0, 6.0, min_fraction=0.9).tolist()
    [[0.0, 3.0], [9.0, 12.0]]
    >>> dash_intervals(10.0, 3.0, 6.0, phase_m=3.0).tolist()
    [[6.0, 9.0]]
    """
    _check_pattern(dash_m, gap_m)
    if not 0.0 <= min_fraction <= 1.0:
        raise LblError(f"min_fraction must be in [0, 1], got {min_fraction}")
    if not (np.isfinite(length_m) and length_m >= 0.0 and np.isfinite(phase_m)):
        raise LblError(f"bad line length {length_m} or phase {phase_m}")
    period = dash_m + gap_m
    phase = float(np.mod(phase_m, period))
    k = np.arange(0, int(np.floor((length_m + phase) / period)) + 1, dtype=np.float64)
    start = k * period - phase
    stop = start + dash_m
    a, b = np.clip(start, 0.0, length_m), np.clip(stop, 0.0, length_m)
    keep = ((b - a) > 1e-9) & ((b - a) >= min_fraction * dash_m - 1e-9)
    return np.column_stack([a[keep], b[keep]])


def synthesise_dashes(
    xy: ArrayLike,
    dash_m: float,
    gap_m: float,
    phase_m: float = 0.0,
    *,
    min_fraction: float = DEFAULT_MIN_FRACTION,
) -> FloatArray:
    """Single dashes along a polyline, following its arc length.

    Each dash is the chord between the polyline points at its start and end arc length, so on a
    curve a dash is slightly shorter than ``dash_m`` (by ≈ dash³/(24 r²): 1 mm for a 3 m dash on a
    15 m radius). The partial-dash rule is that of :func:`dash_intervals`.

    Args:
        xy: (n, 2) polyline vertices, metres.
        dash_m: dash length along the line, metres (> 0).
        gap_m: gap length along the line, metres (≥ 0).
        phase_m: offset into the period at the first vertex, metres (0 = start with a dash).
        min_fraction: share of a dash that a dash cut by an end of the line needs to be kept.

    Returns:
        (K, 2, 2) dash end points ``[k, end, xy]``, metres, in the order of the line.

    >>> synthesise_dashes([[0, 0], [20, 0]], 3.0, 6.0)[:, :, 0].tolist()
    [[0.0, 3.0], [9.0, 12.0], [18.0, 20.0]]
    """
    p = as_polyline(xy)
    if p.shape[0] < 2:
        return np.zeros((0, 2, 2))
    iv = dash_intervals(float(arc_length(p)[-1]), dash_m, gap_m, phase_m, min_fraction=min_fraction)
    return points_at(p, iv.reshape(-1)).reshape(-1, 2, 2)


def _check_pattern(dash_m: float, gap_m: float) -> None:
    if not (np.isfinite(dash_m) and dash_m > 0.0 and np.isfinite(gap_m) and gap_m >= 0.0):
        raise LblError(
            f"bad dash pattern: dash {dash_m} m, gap {gap_m} m", hint="dash > 0, gap ≥ 0"
        )


@dataclass(frozen=True)
class DashPattern:
    """A dash/gap pattern of a broken line marking.

    Attributes:
        dash_m: dash length, metres (> 0).
        gap_m: gap length, metres (≥ 0).
        name: a label for reports ("urban", "rural", …).
        min_fraction: share of a dash that a dash cut by a line end needs to be kept.

    >>> DashPattern.URBAN.period_m
    9.0
    >>> DashPattern.preset("rural")
    DashPattern(dash_m=6.0, gap_m=12.0, name='rural', min_fraction=0.5)
    """

    dash_m: float
    gap_m: float
    name: str = ""
    min_fraction: float = DEFAULT_MIN_FRACTION

    RURAL: ClassVar[DashPattern]
    URBAN: ClassVar[DashPattern]
    JUNCTION: ClassVar[DashPattern]

    def __post_init__(self) -> None:
        _check_pattern(self.dash_m, self.gap_m)
        if not 0.0 <= self.min_fraction <= 1.0:
            raise LblError(f"min_fraction must be in [0, 1], got {self.min_fraction}")

    @property
    def period_m(self) -> float:
        """Dash plus gap, metres."""
        return self.dash_m + self.gap_m

    def label(self) -> str:
        """``name dash/gap`` for notes and reports, e.g. ``urban 3/6 m``.

        >>> DashPattern(4.0, 8.5).label()
        'custom 4/8.5 m'
        """
        return f"{self.name or 'custom'} {self.dash_m:g}/{self.gap_m:g} m"

    def intervals(self, length_m: float, phase_m: float = 0.0) -> FloatArray:
        """(K, 2) dash intervals on a line of ``length_m``, see :func:`dash_intervals`."""
        return dash_intervals(
            length_m, self.dash_m, self.gap_m, phase_m, min_fraction=self.min_fraction
        )

    def dashes(self, xy: ArrayLike, phase_m: float = 0.0) -> FloatArray:
        """(K, 2, 2) dashes along a polyline (see :func:`synthesise_dashes`)."""
        return synthesise_dashes(
            xy, self.dash_m, self.gap_m, phase_m, min_fraction=self.min_fraction
        )

    @classmethod
    def preset(cls, name: str) -> DashPattern:
        """A named German preset: ``rural``, ``urban`` or ``junction``."""
        try:
            return PRESETS[name.strip().lower()]
        except KeyError:
            raise LblError(
                f"unknown dash pattern {name!r}", hint=f"use one of {', '.join(PRESETS)}"
            ) from None


DashPattern.RURAL = DashPattern(6.0, 12.0, "rural")
DashPattern.URBAN = DashPattern(3.0, 6.0, "urban")
DashPattern.JUNCTION = DashPattern(3.0, 3.0, "junction")

#: The named presets by name.
PRESETS: dict[str, DashPattern] = {
    p.name: p for p in (DashPattern.RURAL, DashPattern.URBAN, DashPattern.JUNCTION)
}
