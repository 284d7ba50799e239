"""Road-marking geometry: arc length, resampling, offsets, dash synthesis (lbl.markings)."""

from __future__ import annotations

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl import markings as mk
from lbl.errors import LblError

dash = st.floats(0.5, 10.0)
gap = st.floats(0.0, 20.0)
phase = st.floats(0.0, 40.0)
fraction = st.floats(0.0, 1.0)
EPS = 1e-7


def _straight(length: float, angle: float, x0: float, y0: float) -> np.ndarray:
    d = np.array([np.cos(angle), np.sin(angle)])
    return np.array([[x0, y0], [x0, y0] + length * d])


@st.composite
def monotone_polylines(draw: st.DrawFn) -> np.ndarray:
    """Polylines with strictly increasing x (never self-intersecting), 2–12 vertices."""
    n = draw(st.integers(2, 12))
    dx = draw(st.lists(st.floats(0.5, 30.0), min_size=n - 1, max_size=n - 1))
    dy = draw(st.lists(st.floats(-20.0, 20.0), min_size=n - 1, max_size=n - 1))
    x = np.concatenate([[0.0], np.cumsum(dx)])
    y = np.concatenate([[0.0], np.cumsum(dy)])
    return np.column_stack([x, y])


# ---- dashes on straight lines -----------------------------------------------------------------


@settings(max_examples=300, deadline=None)
@given(
    length=st.floats(0.1, 500.0),
    angle=st.floats(-np.pi, np.pi),
    x0=st.floats(-1e3, 1e3),
    dash_m=dash,
    gap_m=gap,
    ph=phase,
    frac=fraction,
)
def test_dashes_on_a_straight_line(
    *, length: float, angle: float, x0: float, dash_m: float, gap_m: float, ph: float, frac: float
) -> None:
    line = _straight(length, angle, x0, -x0 / 2)
    d = mk.synthesise_dashes(line, dash_m, gap_m, ph, min_fraction=frac)
    u = np.array([np.cos(angle), np.sin(angle)])
    t = (d - line[0]) @ u  # (K, 2) arc positions of both ends
    lat = (d - line[0]) @ np.array([-u[1], u[0]])
    # no dash leaves the line, dashes run forward and in order, none overlaps the next
    assert np.all(np.abs(lat) < 1e-6)
    assert np.all(t >= -1e-6) and np.all(t <= length + 1e-6)
    assert np.all(t[:, 1] > t[:, 0])
    assert np.all(t[1:, 0] >= t[:-1, 1] + gap_m - 1e-6)
    lengths = t[:, 1] - t[:, 0]
    clipped = (t[:, 0] < 1e-6) | (t[:, 1] > length - 1e-6)
    # a dash not cut by an end of the line is exactly dash_m long; a cut one is not too short
    assert np.allclose(lengths[~clipped], dash_m, atol=1e-6)
    assert np.all(lengths <= dash_m + 1e-6)
    assert np.all(lengths >= frac * dash_m - 1e-6)
    # every uncut dash starts on the period grid shifted by the phase
    period = dash_m + gap_m
    grid = np.mod(t[~clipped, 0] + ph, period)
    assert np.all(np.minimum(grid, period - grid) < 1e-5)


@settings(max_examples=200, deadline=None)
@given(st.floats(0.0, 400.0), dash, gap, phase)
def test_dash_count_follows_the_period(
    length: float, dash_m: float, gap_m: float, ph: float
) -> None:
    period = dash_m + gap_m
    iv = mk.dash_intervals(length, dash_m, gap_m, ph, min_fraction=0.0)
    painted = float(np.sum(iv[:, 1] - iv[:, 0]))

    # exact painted length of a periodic pattern over [0, L]: the pattern's indicator integral
    def covered(s: float) -> float:
        k, r = divmod(s, period)
        return k * dash_m + min(r, dash_m)

    want = covered(length + ph % period) - covered(ph % period)
    assert painted == pytest.approx(want, abs=1e-6)
    assert abs(iv.shape[0] - length / period) <= 2.0


def test_known_intervals_and_partial_rule() -> None:
    assert mk.dash_intervals(20.0, 3.0, 6.0).tolist() == [[0.0, 3.0], [9.0, 12.0], [18.0, 20.0]]
    # a 1 m remainder of a 3 m dash (< half) is dropped, a 2 m one kept
    assert mk.dash_intervals(19.0, 3.0, 6.0).shape[0] == 2
    assert mk.dash_intervals(20.0, 3.0, 6.0, min_fraction=1.0).shape[0] == 2
    assert mk.dash_intervals(0.0, 3.0, 6.0).shape == (0, 2)
    # starting with a full gap
    assert mk.dash_intervals(9.0, 3.0, 6.0, phase_m=3.0).tolist() == [[6.0, 9.0]]
    # a solid "pattern" (gap 0) is one dash per dash length
    assert mk.dash_intervals(9.0, 3.0, 0.0).tolist() == [[0.0, 3.0], [3.0, 6.0], [6.0, 9.0]]


# ---- dashes on curves -------------------------------------------------------------------------


@settings(max_examples=200, deadline=None)
@given(monotone_polylines(), dash, gap, st.floats(0.0, 10.0))
def test_dashes_on_curves_follow_the_arc_length(
    xy: np.ndarray, dash_m: float, gap_m: float, ph: float
) -> None:
    line = shapely.LineString(xy)
    d = mk.synthesise_dashes(xy, dash_m, gap_m, ph)
    if d.shape[0] == 0:
        assert line.length < dash_m + gap_m + dash_m
        return
    ends = d.reshape(-1, 2)
    # every dash end lies on the polyline, and a dash (a chord) is never longer than dash_m
    assert shapely.distance(shapely.points(ends), line).max() < 1e-6
    chords = np.hypot(*(d[:, 1] - d[:, 0]).T)
    assert np.all(chords <= dash_m + 1e-6)
    # measured along the line, uncut dashes are dash_m long and dash starts one period apart
    s = shapely.line_locate_point(line, shapely.points(ends)).reshape(-1, 2)
    assert np.all(s[:, 1] > s[:, 0]) and np.all(np.diff(s[:, 0]) > 0)
    cut = (s[:, 0] < 1e-6) | (s[:, 1] > line.length - 1e-6)
    assert np.allclose(s[~cut, 1] - s[~cut, 0], dash_m, atol=1e-5)
    full = np.flatnonzero(~cut)
    if full.size > 1:
        assert np.allclose(np.diff(s[full, 0]), (dash_m + gap_m) * np.diff(full), atol=1e-5)


def test_dash_on_a_circle_is_a_chord() -> None:
    a = np.linspace(0.0, np.pi / 2, 400)
    arc = 15.0 * np.column_stack([np.cos(a), np.sin(a)])
    d = mk.synthesise_dashes(arc, 3.0, 6.0)
    chord = np.hypot(*(d[0, 1] - d[0, 0]))
    # chord of a 3 m arc on a 15 m radius: 2 r sin(3 / (2 r))
    assert chord == pytest.approx(2 * 15.0 * np.sin(3.0 / 30.0), abs=1e-4)
    assert chord < 3.0


def test_degenerate_lines_have_no_dashes() -> None:
    assert mk.synthesise_dashes([[1.0, 1.0]], 3.0, 6.0).shape == (0, 2, 2)
    assert mk.synthesise_dashes([[1.0, 1.0], [1.0, 1.0]], 3.0, 6.0).shape == (0, 2, 2)


@pytest.mark.parametrize(
    ("dash_m", "gap_m"), [(0.0, 6.0), (-1.0, 6.0), (3.0, -0.1), (np.nan, 6.0), (3.0, np.inf)]
)
def test_bad_patterns_are_rejected(dash_m: float, gap_m: float) -> None:
    with pytest.raises(LblError):
        mk.synthesise_dashes([[0, 0], [10, 0]], dash_m, gap_m)
    with pytest.raises(LblError):
        mk.DashPattern(dash_m, gap_m)


# ---- patterns -----------------------------------------------------------------------------------


def test_german_presets() -> None:
    assert (mk.DashPattern.RURAL.dash_m, mk.DashPattern.RURAL.gap_m) == (6.0, 12.0)
    assert (mk.DashPattern.URBAN.dash_m, mk.DashPattern.URBAN.gap_m) == (3.0, 6.0)
    assert (mk.DashPattern.JUNCTION.dash_m, mk.DashPattern.JUNCTION.gap_m) == (3.0, 3.0)
    assert mk.DashPattern.preset(" Urban ") is mk.DashPattern.URBAN
    assert set(mk.PRESETS) == {"rural", "urban", "junction"}
    with pytest.raises(LblError, match="unknown dash pattern"):
        mk.DashPattern.preset("broad")
    with pytest.raises(LblError):
        mk.DashPattern(3.0, 6.0, min_fraction=1.5)


def test_pattern_methods_match_the_functions() -> None:
    p = mk.DashPattern(4.0, 8.0, "x", min_fraction=0.25)
    xy = np.array([[0.0, 0.0], [30.0, 0.0], [30.0, 25.0]])
    assert np.array_equal(p.dashes(xy, 1.0), mk.synthesise_dashes(xy, 4, 8, 1.0, min_fraction=0.25))
    assert np.array_equal(p.intervals(55.0), mk.dash_intervals(55.0, 4, 8, min_fraction=0.25))
    assert p.period_m == 12.0
    assert p.label() == "x 4/8 m"


# ---- polyline helpers ---------------------------------------------------------------------------


@settings(max_examples=150, deadline=None)
@given(monotone_polylines(), st.floats(0.2, 20.0))
def test_resample_keeps_ends_and_spacing(xy: np.ndarray, step: float) -> None:
    out = mk.resample_polyline(xy, step)
    line = shapely.LineString(xy)
    assert np.allclose(out[0], xy[0]) and np.allclose(out[-1], xy[-1])
    assert shapely.distance(shapely.points(out), line).max() < 1e-6
    s = shapely.line_locate_point(line, shapely.points(out))
    spacing = np.diff(s)
    assert np.all(spacing <= step + 1e-6)
    assert np.allclose(spacing, spacing[0], atol=1e-6)
    assert out.shape[0] == int(np.ceil(line.length / step - 1e-9)) + 1


@settings(max_examples=150, deadline=None)
@given(monotone_polylines())
def test_midpoint_halves_the_length(xy: np.ndarray) -> None:
    line = shapely.LineString(xy)
    m = mk.polyline_midpoint(xy)
    assert shapely.distance(shapely.Point(m), line) < 1e-6
    assert shapely.line_locate_point(line, shapely.Point(m)) == pytest.approx(line.length / 2)


@settings(max_examples=150, deadline=None)
@given(monotone_polylines(), st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_sub_polyline_has_the_asked_length(xy: np.ndarray, a: float, b: float) -> None:
    total = float(mk.arc_length(xy)[-1])
    s0, s1 = sorted((a * total, b * total))
    part = mk.sub_polyline(xy, s0, s1)
    assert float(mk.arc_length(part)[-1]) == pytest.approx(s1 - s0, abs=1e-6)
    assert np.allclose(part[0], mk.points_at(xy, [s0])[0])


def test_offset_is_left_positive_and_keeps_direction() -> None:
    xy = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0]])
    left = mk.offset_polyline(xy, 0.25)
    right = mk.offset_polyline(xy, -0.25)
    line = shapely.LineString(xy)
    for side, sign in ((left, 1.0), (right, -1.0)):
        assert shapely.distance(shapely.points(side), line).min() == pytest.approx(0.25)
        # same direction: first point near the start, last near the end
        assert np.hypot(*(side[0] - xy[0])) < 0.3 and np.hypot(*(side[-1] - xy[-1])) < 0.3
        assert np.sign(side[0, 1]) == sign
    assert np.array_equal(mk.offset_polyline(xy, 0.0), xy)
    with pytest.raises(LblError):
        mk.offset_polyline([[0.0, 0.0]], 1.0)


@settings(max_examples=150, deadline=None)
@given(st.lists(st.floats(-1e-8, 1e-8), min_size=3, max_size=12), st.floats(-0.5, 0.5))
def test_offset_of_a_nearly_straight_line_is_one_line(noise: list[float], d: float) -> None:
    # projected map vertices are collinear only to nanometres; the offset must stay one line
    x = np.linspace(0.0, 30.0, len(noise))
    out = mk.offset_polyline(np.column_stack([x, noise]), d)
    assert np.allclose(out[:, 1], d, atol=1e-6)
    assert out[0, 0] == pytest.approx(0.0, abs=1e-6) and out[-1, 0] == pytest.approx(30.0)


def test_points_at_clamps_and_as_polyline_validates() -> None:
    xy = [[0.0, 0.0], [10.0, 0.0]]
    assert mk.points_at(xy, [-5.0, 50.0]).tolist() == [[0.0, 0.0], [10.0, 0.0]]
    with pytest.raises(LblError):
        mk.as_polyline([[0.0, np.nan], [1.0, 1.0]])
    with pytest.raises(LblError):
        mk.as_polyline([1.0, 2.0, 3.0])
    with pytest.raises(LblError):
        mk.sub_polyline(xy, 5.0, 2.0)
    with pytest.raises(LblError):
        mk.resample_polyline(xy, 0.0)
