"""SPRT parameter estimation (spec §10): counts, rates, pooling, and the rates of simulated drives.

The statistical tests simulate long drives whose detection probabilities, clutter and ghost
rates are set, derive the rates those settings imply (tests/lbl/sprtfit_scenarios.py) and check
that the fit recovers them within a few standard errors (batch means over blocks of cycles, so
that the correlation between neighbouring cycles is accounted for).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.config import SprtParams, VehicleConfig
from lbl.drive import Drive
from lbl.errors import ConfigError, InputError, MapError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, MapMetadata
from lbl.simulation.drive import SimResult
from lbl.simulation.params import SimParams
from lbl.sprtfit import (
    CycleBinCounts,
    SensorKindCounts,
    SprtFitConfig,
    _cut_at_bins,
    apply_fit,
    bin_edges,
    fit_drive,
    fit_drives,
    fitted_rates,
    pool,
    smooth_over_distance,
    summarise,
)
from tests.lbl import sprtfit_scenarios as ss
from tests.lbl import tfm_scenarios as sc

RATES = ("p_d", "beta_nt", "beta_fa")
Simulated = tuple[SimResult, LandmarkMap, VehicleConfig, SimParams]


# --------------------------------------------------------------------------------------------
# Pure pieces


def _cells(bins: list[int], real: list[int], det: list[int]) -> CycleBinCounts:
    n = len(bins)
    z = np.zeros(n, dtype=np.int64)
    return CycleBinCounts(
        drive=z,
        cycle=np.arange(n, dtype=np.int64),
        bin=np.array(bins, dtype=np.int64),
        detections=np.array(det, dtype=np.int64),
        real=np.array(real, dtype=np.int64),
        history=np.ones(n, dtype=bool),
        new=np.array(det, dtype=np.int64),
        new_real=np.array(real, dtype=np.int64),
        redetections=z,
        redetections_false=z,
    )


def test_empty_bins_are_skipped_not_counted_as_zero() -> None:
    # bin 0: two cycles with ratios 1 and 0.5; bin 2: one cycle with 0.25; bin 1 has no data
    cells = _cells([0, 0, 2], real=[2, 1, 1], det=[2, 2, 4])
    counts = SensorKindCounts("s", Kind.PO, np.array([0.0, 1.0, 2.0, 3.0]), 3, cells)
    r = fitted_rates(counts)
    np.testing.assert_allclose(r.p_d_bins, [0.75, np.nan, 0.25])
    assert r.p_d == pytest.approx(0.5)  # (0.75 + 0.25) / 2, not / 3
    assert r.summary.pd_cycles.tolist() == [2, 0, 1]
    assert r.summary.detections.tolist() == [4, 0, 4]
    assert math.isnan(r.beta_fa) and np.isnan(r.beta_fa_bins).all()  # no re-detection at all
    # the empty bin gets the spline's value between its neighbours
    assert 0.25 <= r.p_d_spline[1] <= 0.75


def test_rates_are_means_of_per_cycle_ratios() -> None:
    # one cycle 10/10, one cycle 0/1: the mean of ratios is 0.5, the ratio of sums 10/11
    s = summarise(_cells([0, 0], real=[10, 0], det=[10, 1]), np.array([0.0, 1.0]))
    assert s.p_d[0] == pytest.approx(0.5)


def test_smooth_over_distance() -> None:
    x = np.arange(10.0) + 0.5
    np.testing.assert_allclose(smooth_over_distance(x, np.full(10, 0.7), np.ones(10)), 0.7)
    line = 0.9 - 0.03 * x
    np.testing.assert_allclose(smooth_over_distance(x, line, np.ones(10)), line, atol=1e-6)
    y = line.copy()
    y[[0, 1, 8, 9]] = np.nan  # outer bins without data: the end values are held
    out = smooth_over_distance(x, y, np.ones(10))
    assert out[0] == pytest.approx(out[2]) and out[9] == pytest.approx(out[7])
    assert np.isnan(smooth_over_distance(x, np.full(10, np.nan), np.ones(10))).all()
    # a bin without weight does not pull the curve
    y = line.copy()
    y[5] = 5.0
    w = np.ones(10)
    w[5] = 0.0
    np.testing.assert_allclose(smooth_over_distance(x, y, w), line, atol=1e-6)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 10_000),
    clip=st.booleans(),
    n_bins=st.integers(1, 7),
)
def test_cutting_at_bins_agrees_with_shapely(seed: int, clip: bool, n_bins: int) -> None:
    rng = np.random.default_rng(seed)
    fov = np.array([[5.0, -5], [30, -12.5], [30, 12.5], [5, 5]])
    edges = bin_edges(fov, n_bins)
    rows = []
    for _ in range(6):
        n = int(rng.integers(2, 7))
        xy = np.cumsum(rng.normal(0, 5, (n, 2)), axis=0) + np.array([17.0, 0.0])
        cov = np.eye(2) * rng.uniform(0.01, 1.0, n)[:, None, None]
        rows.append(Landmark(Kind.PL, "solid", xy, cov))
    table = LandmarkTable.from_landmarks(Kind.PL, rows)
    cut = _cut_at_bins(table, edges, 0.0, fov if clip else None)
    for r in range(len(table)):
        line = shapely.LineString(table.vertices(r))
        for b in range(n_bins):
            lo = -1e9 if (b == 0 and not clip) else edges[b]
            hi = 1e9 if (b == n_bins - 1 and not clip) else edges[b + 1]
            region = shapely.box(lo, -1e9, hi, 1e9)
            if clip:
                region = region.intersection(shapely.Polygon(fov))
            want = line.intersection(region).length
            got = cut.table.length[(cut.parent == r) & (cut.bin == b)].sum()
            assert got == pytest.approx(want, abs=1e-9)
    np.testing.assert_allclose(cut.table.geometric_length(), cut.table.length, atol=1e-9)
    np.testing.assert_allclose(cut.s_m[:, 1] - cut.s_m[:, 0], cut.table.length, atol=1e-9)
    for i in range(len(cut.table)):
        parent = shapely.LineString(table.vertices(int(cut.parent[i])))
        start = shapely.line_interpolate_point(parent, cut.s_m[i, 0])
        assert shapely.distance(start, shapely.Point(cut.table.vertices(i)[0])) < 1e-9


def test_fit_config_is_checked() -> None:
    with pytest.raises(ConfigError, match="horizon"):
        SprtFitConfig(horizon=1)
    with pytest.raises(ConfigError, match="bins"):
        SprtFitConfig(bins=0)
    with pytest.raises(ConfigError, match="default σ"):
        SprtFitConfig(default_sigma_m={Kind.PO: 0.1, Kind.DL: 0.0, Kind.PL: 0.1})


# --------------------------------------------------------------------------------------------
# Hand-made drives: the history logic


def _pole_drive(cycles_seen: set[int]) -> tuple[Drive, LandmarkMap, VehicleConfig]:
    """A car creeping past one pole that the sensor reports only in the given cycles."""
    cfg = sc.config(sc.sensor("lidar", [Kind.PO], rate_hz=25.0))
    pole = Landmark(Kind.PO, "pole", np.array([[12.0, 2.0]]))

    def visible(_s: str, _i: int, t: float) -> bool:
        return round((t - 0.05) * 25.0) in cycles_seen

    drive = sc.Scenario([pole], speed=0.5, duration=2.0, visible=visible).drive(cfg)
    truth = LandmarkMap(
        {Kind.PO: LandmarkTable.from_landmarks(Kind.PO, [pole])},
        MapMetadata(sc.FRAME.lon0_deg, sc.FRAME.lat0_deg),
    )
    return drive, truth, cfg


@pytest.mark.parametrize(("horizon", "new", "again"), [(5, 2, 1), (6, 1, 2), (2, 3, 0)])
def test_redetection_looks_back_k_minus_1_cycles(horizon: int, new: int, again: int) -> None:
    drive, truth, cfg = _pole_drive({10, 14, 19})
    fit = fit_drive(drive, truth, cfg, SprtFitConfig(horizon=horizon))
    s = fit.counts[("lidar", Kind.PO)].summary()
    assert s.detections.sum() == 3 and s.real.sum() == 3
    assert s.new.sum() == new and s.redetections.sum() == again
    assert s.redetections_false.sum() == 0


def test_cycles_without_full_history_do_not_count_for_nt_and_fa() -> None:
    drive, truth, cfg = _pole_drive({1, 2, 30})
    fit = fit_drive(drive, truth, cfg)
    s = fit.counts[("lidar", Kind.PO)].summary()
    assert s.detections.sum() == 3  # all count for P_D
    assert s.new.sum() + s.redetections.sum() == 1  # only cycle 30 has 4 earlier cycles


def test_fit_errors_are_clear() -> None:
    drive, truth, cfg = _pole_drive({3})
    with pytest.raises(InputError, match="no reference"):
        fit_drive(drive.with_(reference=None), truth, cfg)
    empty = LandmarkMap({}, truth.metadata)
    with pytest.raises(MapError, match="empty"):
        fit_drive(drive, empty, cfg)
    f1 = fit_drive(drive, truth, cfg)
    f2 = fit_drive(drive, truth, cfg, SprtFitConfig(bins=4))
    with pytest.raises(ConfigError, match="different settings"):
        pool([f1, f2])
    with pytest.raises(ConfigError, match="nothing"):
        pool([])


# --------------------------------------------------------------------------------------------
# Simulated drives with known rates


SPEED = 10.0
LENGTH = 2000.0


@pytest.fixture(scope="module")
def noisy_drive() -> Simulated:
    rates = {Kind.PO: ss.Rates(0.8, 0.3, 30.0), Kind.DL: ss.Rates(0.7, 0.3, 30.0)}
    params = ss.sim_params(rates, range_curve=((0.0, 1.0), (1.0, 0.6)))
    res, truth, cfg = ss.run(LENGTH, SPEED, params, 7, (Kind.PO, Kind.DL))
    return res, truth, cfg, params


@pytest.mark.parametrize("kind", [Kind.PO, Kind.DL])
def test_fitted_rates_equal_the_simulated_ones(noisy_drive: Simulated, kind: Kind) -> None:
    res, truth, cfg, params = noisy_drive
    fit = fit_drive(res.drive, truth, cfg)
    counts = fit.counts[("lidar", kind)]
    r = fitted_rates(counts)
    want = ss.expected_rates(res, truth, kind, params, r.summary.edges_m, speed_mps=SPEED)
    n_bins = r.centres_m.size
    for rate in RATES:
        got, exp = getattr(r, f"{rate}_bins"), getattr(want, rate)
        se_b, se_c = ss.batch_se(counts.cells, rate, n_bins)
        se_model = np.nan_to_num(getattr(want, f"se_{rate}"))
        se = np.maximum(se_b, se_model)
        assert np.all(np.abs(got - exp) <= 0.01 + 4.5 * se), (rate, got, exp, se)
        se_const = max(se_c, float(np.sqrt(np.sum(se_model**2))) / n_bins)
        assert abs(getattr(r, rate) - exp.mean()) <= 0.005 + 3.5 * se_const, rate
    # the rates really differ from bin to bin (what distance-dependent parameters are for)
    assert np.ptp(r.beta_nt_bins) > 0.3
    # and β_FA is not simply 1 − P_D here (the deviation of spec §10 is a definition)
    assert abs(r.beta_fa - (1.0 - r.p_d)) > 0.1


def test_perfect_sensor_gives_p_d_1_and_beta_fa_0() -> None:
    rates = {k: ss.Rates(1.0) for k in Kind}
    params = ss.sim_params(rates, noise_scale=0.0)
    res, truth, cfg = ss.run(600.0, SPEED, params, 3, tuple(Kind))
    fit = fit_drive(res.drive, truth, cfg)
    for kind in Kind:
        r = fitted_rates(fit.counts[("lidar", kind)])
        s = r.summary
        assert s.detections.sum() > 500
        assert r.p_d == 1.0 and r.beta_fa == 0.0, kind
        assert np.all(r.p_d_bins == 1.0) and np.all(r.beta_fa_bins == 0.0)
        assert s.redetections.sum() > 0
        assert r.beta_nt == 1.0 or math.isnan(r.beta_nt)
    written = apply_fit(cfg, fit)
    sprt = written.sensors[0].kinds[Kind.PO].sprt
    assert sprt.p_d == 1.0 and sprt.beta_fa == fit.config.rate_floor  # rates lie in (0, 1]


def test_polyline_pieces_are_new_when_the_line_was_missed_k_minus_1_times() -> None:
    p = 0.6
    params = ss.sim_params({Kind.PL: ss.Rates(p)})
    res, truth, cfg = ss.run(1200.0, SPEED, params, 11, (Kind.PL,))
    k = 5
    fit = fit_drive(res.drive, truth, cfg, SprtFitConfig(horizon=k))
    r = fitted_rates(fit.counts[("lidar", Kind.PL)])
    s = r.summary
    assert r.p_d == 1.0 and r.beta_fa == 0.0 and r.beta_nt == 1.0  # no false detection at all
    # The solid line is always in view. A piece is new iff the line was missed in every one of
    # the previous k − 1 cycles whose detection, moved into the current VRF, still reaches the
    # piece's middle: the FOV's far edge has moved back by v·j/rate after j cycles.
    x_far = float(ss.FOV[:, 0].max())
    step = SPEED / cfg.sensors[0].rate_hz
    lags = np.array([[x_far - step * j >= m for j in range(1, k)] for m in r.centres_m])
    want = (1.0 - p) ** lags.sum(axis=1)
    assert lags.sum(axis=1)[-1] < k - 1  # the last bin is only reached by recent cycles
    n = s.new + s.redetections
    share = s.new / n
    se = np.sqrt(want * (1 - want) / n) * 3.0  # pieces of one line are correlated over cycles
    assert np.all(np.abs(share - want) <= 4.0 * se + 0.005), (share, want)


def test_far_bins_without_detections_are_skipped() -> None:
    # nothing beyond 45 % of the range is ever detected, and there is no clutter
    params = ss.sim_params(
        {Kind.PO: ss.Rates(0.9)}, range_curve=((0.0, 1.0), (0.45, 1.0), (0.46, 0.0), (1.0, 0.0))
    )
    res, truth, cfg = ss.run(800.0, SPEED, params, 5, (Kind.PO,))
    fit = fit_drive(res.drive, truth, cfg)
    r = fitted_rates(fit.counts[("lidar", Kind.PO)])
    empty = r.summary.pd_cycles == 0
    assert empty[-4:].all() and not empty[:3].any()
    assert np.isnan(r.p_d_bins[empty]).all()
    assert r.p_d == 1.0  # the mean over the bins with data; zeros for the rest would give < 0.6
    sprt = apply_fit(cfg, fit).sensors[0].kinds[Kind.PO].sprt
    assert len(sprt.p_d_bins) == 10 and all(v == pytest.approx(1.0) for v in sprt.p_d_bins)


def test_pooling_two_drives_equals_fitting_their_concatenated_counts() -> None:
    base = ss.sim_params({Kind.PO: ss.Rates(0.8, 0.05, 5.0)})
    noisy = ss.with_rates(base, Kind.PO, clutter_per_cycle=0.8)
    r1, truth, cfg = ss.run(700.0, SPEED, base, 21, (Kind.PO,))
    r2, _, _ = ss.run(700.0, SPEED, noisy, 22, (Kind.PO,))
    f1, f2 = fit_drive(r1.drive, truth, cfg), fit_drive(r2.drive, truth, cfg)
    pooled = pool([f1, f2])
    assert pooled.drives == ("straight-21", "straight-22")
    c1, c2 = f1.counts[("lidar", Kind.PO)], f2.counts[("lidar", Kind.PO)]
    cp = pooled.counts[("lidar", Kind.PO)]
    assert cp.cycles == c1.cycles + c2.cycles
    concat = CycleBinCounts.concat([c1.cells, c2.cells.with_drive(1)])
    for f in dataclasses.fields(CycleBinCounts):
        np.testing.assert_array_equal(getattr(cp.cells, f.name), getattr(concat, f.name))
    s1, s2, sp = c1.summary(), c2.summary(), cp.summary()
    np.testing.assert_allclose(sp.p_d, (s1.pd_sum + s2.pd_sum) / (s1.pd_cycles + s2.pd_cycles))
    np.testing.assert_allclose(sp.beta_fa, (s1.fa_sum + s2.fa_sum) / (s1.fa_cycles + s2.fa_cycles))
    # the pool weights cycles, not drives: not the mean of the two drives' values
    pd1, pd2, pdp = (fitted_rates(c).p_d for c in (c1, c2, cp))
    assert pd1 - pd2 > 0.1
    assert abs(pdp - (pd1 + pd2) / 2) > 1e-3
    again = fit_drives([r1.drive, r2.drive], truth, cfg)
    np.testing.assert_array_equal(again.counts[("lidar", Kind.PO)].cells.real, cp.cells.real)


def test_apply_fit_writes_constants_and_per_bin_values(
    noisy_drive: Simulated,
) -> None:
    res, truth, cfg, _params = noisy_drive
    fit = fit_drive(res.drive, truth, cfg)
    out = apply_fit(cfg, fit, distance_dependent=True)
    assert out.sprt.distance_dependent and out.source == "" and out.sha256 == ""
    for kind in (Kind.PO, Kind.DL):
        r = fitted_rates(fit.counts[("lidar", kind)])
        sprt: SprtParams = out.sensors[0].kinds[kind].sprt
        assert sprt.p_d == pytest.approx(r.p_d) and sprt.beta_nt == pytest.approx(r.beta_nt)
        assert sprt.beta_fa == pytest.approx(r.beta_fa)
        assert sprt.p_g == cfg.sensors[0].kinds[kind].sprt.p_g
        np.testing.assert_allclose(sprt.distance_bins_m, r.summary.edges_m)
        np.testing.assert_allclose(sprt.p_d_bins, np.clip(r.p_d_spline, 1e-3, 1.0))
        np.testing.assert_allclose(sprt.beta_fa_bins, np.clip(r.beta_fa_spline, 1e-3, 1.0))
    kept = apply_fit(cfg, fit)
    assert not kept.sprt.distance_dependent
