"""The pure core of the FOV optimisation (spec §11): trapezoid, grid, fluctuation, kept region,
optima, categories, cross table."""

from __future__ import annotations

import math
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from formats.vehicle_config import default_vehicle_config
from lbl.config import check_fov, polygon_signed_area
from lbl.errors import ConfigError, LblError
from lbl.fovopt import (
    FRONT_CAMERA,
    STAGE_EVAL,
    STAGE_GRID,
    STANDARD,
    FovParams,
    GridPoint,
    RunScore,
    TrapezoidGeometry,
    bin_means,
    category_fov,
    category_fovs,
    cross_table,
    drive_optimum,
    drive_surface,
    fluctuation,
    front_camera_only,
    kept_mask,
    parse_grid,
    score_errors,
    split_hold_out,
    task_rng,
    with_fov,
)

STANDARD_FOV = np.array([[5.0, -5.0], [30.0, -12.5], [30.0, 12.5], [5.0, 5.0]])
GEOM = TrapezoidGeometry(h_fix_m=5.0, near_half_width_m=5.0, opening_slope=0.3)


# --------------------------------------------------------------------------------------------
# Trapezoid


def test_geometry_from_the_default_config() -> None:
    fov = default_vehicle_config().sensor(FRONT_CAMERA).fov_vrf
    g = TrapezoidGeometry.from_fov(fov)
    assert g == GEOM
    assert g.params_of(fov) == FovParams(25.0, 0.0)
    np.testing.assert_allclose(g.polygon(FovParams(25.0, 0.0)), STANDARD_FOV)  # type: ignore[arg-type]


def test_far_width_follows_the_opening_angle() -> None:
    assert GEOM.opening_width(0.0) == pytest.approx(10.0)
    assert GEOM.opening_width(25.0) == pytest.approx(25.0)
    assert GEOM.far_width(FovParams(10.0, -3.0)) == pytest.approx(13.0)
    poly = GEOM.polygon(FovParams(10.0, -3.0))
    assert poly is not None
    np.testing.assert_allclose(poly, np.array([[5, -5], [15, -6.5], [15, 6.5], [5, 5.0]]))


@settings(max_examples=200, deadline=None)
@given(h=st.floats(0.5, 80.0), w=st.floats(-60.0, 10.0))
def test_trapezoids_are_ccw_convex_with_fixed_near_edge(h: float, w: float) -> None:
    poly = GEOM.polygon(FovParams(h, w))
    far = GEOM.far_width(FovParams(h, w))
    if far <= 1e-9:
        assert poly is None  # the legs cross: skipped
        return
    assert poly is not None
    assert polygon_signed_area(poly) > 0.0  # counter-clockwise
    check_fov("front_camera", poly)  # convex, CCW, no repeated point
    np.testing.assert_allclose(poly[[0, 3]], [[5.0, -5.0], [5.0, 5.0]])
    assert poly[1, 0] == pytest.approx(5.0 + h)
    assert poly[2, 1] - poly[1, 1] == pytest.approx(far)


@pytest.mark.parametrize(
    ("h", "w"), [(10.0, -16.0), (10.0, -23.5), (20.0, -22.0), (0.0, 0.0), (-1.0, 0.0)]
)
def test_self_crossing_or_degenerate_trapezoids_are_skipped(h: float, w: float) -> None:
    assert GEOM.polygon(FovParams(h, w)) is None


def test_default_grid_skips_exactly_the_self_crossing_sets() -> None:
    grid = parse_grid("h=10:60:0.5,w=-23.5:2:0.5")
    assert grid.shape == (101, 52)
    points = grid.points()
    assert len(points) == 101 * 52
    assert [p.index for p in points] == list(range(len(points)))
    valid = grid.valid_points(GEOM)
    expected = sum(1 for p in points if 10.0 + 0.6 * p.params.h_trap_m + p.params.w_m > 1e-9)
    assert len(valid) == expected < len(points)
    assert all(10.0 + 0.6 * p.params.h_trap_m + p.params.w_m > 0 for p in valid)
    # the standard FOV is a grid point
    assert FovParams(25.0, 0.0) in {p.params for p in valid}


@pytest.mark.parametrize(
    "fov",
    [
        [[5, -5], [30, -12], [30, 12.5], [5, 5]],  # not symmetric
        [[5, -5], [30, 0], [5, 5]],  # a triangle
        [[5, -5], [30, -12.5], [31, 12.5], [5, 5]],  # far edge not perpendicular
    ],
)
def test_non_trapezoid_fovs_are_refused(fov: list[list[float]]) -> None:
    with pytest.raises(ConfigError, match="FOV"):
        TrapezoidGeometry.from_fov(np.array(fov, dtype=np.float64))


# --------------------------------------------------------------------------------------------
# Grid parser


def test_parse_grid_values_and_defaults() -> None:
    g = parse_grid("h=10:12:0.5, w=-1:1:1")
    assert g.h.values().tolist() == [10.0, 10.5, 11.0, 11.5, 12.0]
    assert g.w.values().tolist() == [-1.0, 0.0, 1.0]
    assert parse_grid("h=10:20:10").w.spec() == "-23.5:2:0.5"
    assert parse_grid(g.spec()).spec() == g.spec()


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("h=10:60", "NAME=START:STOP:STEP"),
        ("x=1:2:1", "NAME=START:STOP:STEP"),
        ("h=a:2:1", "not a number"),
        ("h=10:5:1", "start ≤ stop"),
        ("h=10:20:0", "step > 0"),
        ("h=1:2:1,h=1:2:1", "twice"),
    ],
)
def test_parse_grid_errors(text: str, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        parse_grid(text)


# --------------------------------------------------------------------------------------------
# Fluctuation, kept region, optimum


def test_fluctuation_hand_example() -> None:
    # outputs 1..20: bin i (i = 0..9) gets i+1 and i+11, mean i+6 → bin means 6..15
    e = np.arange(1.0, 21.0)
    np.testing.assert_allclose(bin_means(e), np.arange(6.0, 16.0))
    # population standard deviation of 6..15 around their mean 10.5: √8.25
    assert fluctuation(e) == pytest.approx(math.sqrt(8.25))
    # App. D.5 as printed subtracts the squared *sum* of the means (1055² ≫ mean of squares):
    m = np.arange(6.0, 16.0)
    assert np.mean(m**2) - np.sum(m) ** 2 < 0  # would be a negative "variance"
    s = score_errors(e)
    assert (s.mu_m, s.n_outputs) == (10.5, 20)
    assert s.sigma_m == pytest.approx(math.sqrt(8.25))
    assert len(s.bin_means_m) == 10


def test_fluctuation_with_fewer_outputs_than_bins() -> None:
    e = np.array([1.0, 3.0, 5.0])
    assert np.isnan(bin_means(e)[3:]).all()
    assert fluctuation(e) == pytest.approx(np.std([1.0, 3.0, 5.0]))
    assert fluctuation(np.array([2.0])) == 0.0
    assert not score_errors(np.zeros(0)).ok


def test_kept_region_and_weighted_optimum_hand_example() -> None:
    params = np.array([[10.0, 0.0], [20.0, -2.0], [30.0, -4.0], [15.0, 1.0], [40.0, -8.0]])
    mu = np.array([0.52, 0.50, 0.60, 0.55, np.nan])
    sigma = np.array([0.2, 0.02, 0.01, 0.01, np.nan])
    kept = kept_mask(mu, sigma)
    # μ_min = 0.50 with σ = 0.02 → keep μ ≤ 0.54 (σ of the best set, not of each set)
    assert kept.tolist() == [True, True, False, False, False]
    opt = drive_optimum(params, mu, kept)
    w = np.array([1 / 0.52, 1 / 0.50])
    np.testing.assert_allclose(opt, (params[:2] * w[:, None]).sum(axis=0) / w.sum())
    np.testing.assert_allclose(opt, [15.0980392, -1.0196078], rtol=1e-6)
    with pytest.raises(LblError, match="every localisation run failed"):
        drive_optimum(params, np.full(5, np.nan), np.zeros(5, dtype=bool))


def test_drive_surface_and_category_fov() -> None:
    pts = [GridPoint(i, FovParams(h, w)) for i, (h, w) in enumerate([(10, 0), (20, 0), (30, 0)])]
    scores = [
        RunScore(0.65, 0.01, 100),
        RunScore(0.4, 0.1, 100),
        RunScore.failed("no output"),
    ]
    s1 = drive_surface("d1", "dry", pts, scores)
    assert s1.kept.tolist() == [False, True, False]
    assert s1.failures == {2: "no output"}
    np.testing.assert_allclose(s1.optimum, [20.0, 0.0])
    s2 = drive_surface("d2", "dry", pts, [RunScore(0.5, 0.1, 9), RunScore(0.5, 0.0, 9), scores[2]])
    np.testing.assert_allclose(s2.optimum, [15.0, 0.0])
    (cat,) = category_fovs([s1, s2], GEOM)
    assert cat.params == FovParams(17.5, 0.0)
    assert cat.drive_ids == ("d1", "d2")
    np.testing.assert_allclose(category_fov(cat.drive_optima), [17.5, 0.0])
    np.testing.assert_allclose(cat.fov_vrf, GEOM.polygon(FovParams(17.5, 0.0)))  # type: ignore[arg-type]


def test_cross_table_has_the_standard_fov_last() -> None:
    runs = [
        ("dry", "dry", 0.6),
        ("dry", "rain", 0.8),
        ("dry", STANDARD, 0.9),
        ("rain", "dry", 1.0),
        ("rain", "rain", 0.7),
        ("rain", STANDARD, float("nan")),  # a failed run is left out
        ("rain", STANDARD, 1.1),
    ]
    t = cross_table(runs, ["dry", "rain"])
    assert t.fovs == ("dry", "rain", STANDARD)
    np.testing.assert_allclose(t.mean_m, [[0.6, 0.8, 0.9], [1.0, 0.7, 1.1]])
    assert t.counts.tolist() == [[1, 1, 1], [1, 1, 1]]
    assert t.improvement("rain") == pytest.approx(0.4)
    with pytest.raises(LblError, match="no cell"):
        cross_table([("wet", "dry", 0.5)], ["dry"])


# --------------------------------------------------------------------------------------------
# Seeds, split, config


def test_task_generators_depend_on_their_key_only() -> None:
    a = task_rng(3, STAGE_GRID, 2, 17).random(4)
    np.testing.assert_array_equal(a, task_rng(3, STAGE_GRID, 2, 17).random(4))
    others = [
        task_rng(4, STAGE_GRID, 2, 17),
        task_rng(3, STAGE_EVAL, 2, 17),
        task_rng(3, STAGE_GRID, 1, 17),
        task_rng(3, STAGE_GRID, 2, 16),
    ]
    for g in others:
        assert not np.array_equal(a, g.random(4))


def test_split_hold_out() -> None:
    w = ["dry", "rain", "dry", "rain", "dry", "rain"]
    assert split_hold_out(w, 0) == ((0, 1, 2, 3, 4, 5), ())
    assert split_hold_out(w, 2) == ((0, 1), (2, 3, 4, 5))
    with pytest.raises(ConfigError, match="leaves none"):
        split_hold_out(w, 3)


def test_front_camera_only_and_with_fov() -> None:
    cfg = default_vehicle_config()
    only = front_camera_only(cfg)
    assert [s.name for s in only.enabled_sensors] == [FRONT_CAMERA]
    assert len(only.sensors) == len(cfg.sensors)
    poly = GEOM.polygon(FovParams(12.0, -2.0))
    assert poly is not None
    new = with_fov(only, poly)
    np.testing.assert_array_equal(new.sensor(FRONT_CAMERA).fov_vrf, poly)
    np.testing.assert_array_equal(new.sensor("lidar").fov_vrf, cfg.sensor("lidar").fov_vrf)
    with pytest.raises(ConfigError, match="counter-clockwise"):
        with_fov(only, poly[::-1].copy())
    with pytest.raises(ConfigError, match="no sensor"):
        front_camera_only(cfg, "nope")


def test_the_core_imports_no_engine() -> None:
    code = (
        "import sys, lbl.fovopt; "
        "bad = [m for m in ('dask', 'distributed', 'click', 'matplotlib') if m in sys.modules]; "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert out.returncode == 0, out.stdout + out.stderr
