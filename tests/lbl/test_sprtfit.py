"""SPRT parameter estimation (spec §10): counts, rates, pooling, and the rates of simulated drives.

The statistical tests simulate long drives whose detection probabilities, clutter and ghost
rates are set, derive the rates those settings imply (tests/lbl/sprtfit_scenarios.py) and check
that the fit recovers them within a few standard errors (batch means over blocks of cycles, so
that the correlation between neighbouring cycles is accounted for).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import numpy as np
import pytest
import shapely
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.config import SprtParams, VehicleConfig
from lbl.drive import Drive
from lbl.errors import ConfigError, InputError, MapError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, MapMetadata
from lbl.simulation.drive import SimResult, simulate
from lbl.simulation.params import SimParams
from lbl.sprtfit import (
    CycleBinCounts,
    SensorKindCounts,
    SprtFit,
    SprtFitConfig,
    _cut_at_bins,
    apply_fit,
    bin_edges,
    degenerate_kinds,
    fit_drive,
    fit_drives,
    fitted_rates,
    pool,
    smooth_over_distance,
    summarise,
)
from tests.lbl import sprtfit_scenarios as ss
from tests.lbl import tfm_scenarios as sc

RATES = ("p_d", "precision", "beta_nt", "beta_fa")
Simulated = tuple[SimResult, LandmarkMap, VehicleConfig, SimParams]


# --------------------------------------------------------------------------------------------
# Pure pieces


def _cells(
    bins: list[int],
    real: list[int],
    det: list[int],
    truth: list[int] | None = None,
    seen: list[int] | None = None,
) -> CycleBinCounts:
    n = len(bins)
    z = np.zeros(n, dtype=np.int64)
    return CycleBinCounts(
        drive=z,
        cycle=np.arange(n, dtype=np.int64),
        bin=np.array(bins, dtype=np.int64),
        truth=np.array(truth if truth is not None else det, dtype=np.int64),
        truth_detected=np.array(seen if seen is not None else real, dtype=np.int64),
        detections=np.array(det, dtype=np.int64),
        real=np.array(real, dtype=np.int64),
        history=np.ones(n, dtype=bool),
        new=np.array(det, dtype=np.int64),
        new_real=np.array(real, dtype=np.int64),
        redetections=z,
        redetections_false=z,
    )


ANY_EVIDENCE = SprtFitConfig(min_evidence=0)


def test_empty_bins_are_skipped_not_counted_as_zero() -> None:
    # bin 0: two cycles with ratios 1 and 0.5; bin 2: one cycle with 0.25; bin 1 has no data
    cells = _cells([0, 0, 2], real=[2, 1, 1], det=[2, 2, 4], truth=[4, 2, 2], seen=[2, 2, 1])
    counts = SensorKindCounts("s", Kind.PO, np.array([0.0, 1.0, 2.0, 3.0]), 3, cells)
    r = fitted_rates(counts, ANY_EVIDENCE)
    np.testing.assert_allclose(r.precision_bins, [0.75, np.nan, 0.25])
    np.testing.assert_allclose(r.p_d_bins, [0.75, np.nan, 0.5])  # detected / truth in view
    assert r.precision == pytest.approx(0.5)  # (0.75 + 0.25) / 2, not / 3
    assert r.p_d == pytest.approx(0.625)
    assert r.summary.prec_cycles.tolist() == [2, 0, 1] and r.summary.pd_cycles.tolist() == [2, 0, 1]
    assert r.summary.detections.tolist() == [4, 0, 4] and r.summary.truth.tolist() == [6, 0, 2]
    # β_FA: false detections were there, none repeated (0 per bin), but not one event of a
    # repeat: not identified; by spec §10's share there is no re-detection to count at all
    np.testing.assert_array_equal(r.beta_fa_bins, [0.0, np.nan, 0.0])
    assert math.isnan(r.beta_fa) and r.unidentified == ("beta_nt", "beta_fa")
    s = fitted_rates(counts, SprtFitConfig(min_evidence=0, beta_fa="share"))
    assert np.isnan(s.beta_fa_bins).all() and math.isnan(s.beta_fa_share)
    # the empty bin gets the spline's value between its neighbours
    assert 0.5 <= r.p_d_spline[1] <= 0.75
    # the dissertation's counting: P_D is the precision
    d = fitted_rates(counts, SprtFitConfig(min_evidence=0, definition="dissertation"))
    assert d.p_d == pytest.approx(0.5) and d.definition == "dissertation"


def test_rates_are_means_of_per_cycle_ratios() -> None:
    # one cycle 10/10, one cycle 0/1: the mean of ratios is 0.5, the ratio of sums 10/11
    s = summarise(_cells([0, 0], real=[10, 0], det=[10, 1]), np.array([0.0, 1.0]))
    assert s.p_d[0] == pytest.approx(0.5) and s.precision[0] == pytest.approx(0.5)


def test_evidence_rules_keep_the_prior_where_truth_was_rarely_in_view() -> None:
    """A kind with too few cycles with truth in view keeps the prior; a bin with too few is
    left out of the constants and keeps the prior's value."""
    edges = np.array([0.0, 10.0, 20.0])
    # bin 0: 250 cycles, truth detected in 80 %; bin 1: 50 cycles, never detected
    bins = [0] * 250 + [1] * 50
    seen = [1 if i % 5 else 0 for i in range(250)] + [0] * 50
    cells = _cells(bins, real=seen, det=[1] * 300, truth=[1] * 300, seen=seen)
    counts = SensorKindCounts("lidar", Kind.PO, edges, 300, cells)
    r = fitted_rates(counts)  # min_evidence 200
    assert not r.kept and r.truth_cycles == 300 and r.evident.tolist() == [True, False]
    assert r.p_d == pytest.approx(0.8)  # bin 1 (P_D 0 from 50 cycles) does not count
    prior = SprtParams(p_d=0.6, beta_nt=0.5, beta_fa=0.2)
    cfg = ss.vehicle((Kind.PO,))
    cfg = dataclasses.replace(
        cfg,
        sensors=(
            dataclasses.replace(
                cfg.sensors[0],
                kinds={Kind.PO: dataclasses.replace(cfg.sensors[0].kinds[Kind.PO], sprt=prior)},
            ),
        ),
    )
    fit = SprtFit(SprtFitConfig(bins=2), ("d",), {("lidar", Kind.PO): counts}, {})
    out = apply_fit(cfg, fit).sensors[0].kinds[Kind.PO].sprt
    assert out.p_d == pytest.approx(0.8) and out.p_d_bins[1] == pytest.approx(0.6)
    # with fewer than 200 cycles in view in all, the kind keeps the prior altogether
    few = SensorKindCounts("lidar", Kind.PO, edges, 150, _cells([0] * 150, [1] * 150, [1] * 150))
    assert fitted_rates(few).kept
    fit = SprtFit(SprtFitConfig(bins=2), ("d",), {("lidar", Kind.PO): few}, {})
    assert apply_fit(cfg, fit).sensors[0].kinds[Kind.PO].sprt == prior


def test_a_kind_with_evidence_but_no_evident_bin_takes_the_mean_over_its_cycles() -> None:
    """210 cycles with truth in view (enough for the kind) but no bin with 200: the constant is
    the mean over the cycles, not over the bins, where a 20-cycle bin would weigh as much as
    one of 190."""
    edges = np.array([0.0, 10.0, 20.0])
    bins = [0] * 190 + [1] * 20
    seen = [1] * 190 + [0] * 20
    cells = _cells(bins, real=seen, det=[1] * 210, truth=[1] * 210, seen=seen)
    counts = SensorKindCounts("lidar", Kind.PO, edges, 210, cells)
    r = fitted_rates(counts)
    assert not r.kept and not r.evident.any()
    np.testing.assert_allclose(r.p_d_bins, [1.0, 0.0])
    assert r.p_d == pytest.approx(190 / 210) and r.precision == pytest.approx(190 / 210)
    # written per bin too: the constant in every bin (no bin says more), not the prior's
    prior = SprtParams(p_d=0.6, beta_nt=0.5, beta_fa=0.2)
    out = _fitted_params_for(
        SprtFit(SprtFitConfig(bins=2), ("d",), {("lidar", Kind.PO): counts}, {}), prior
    )
    assert out.p_d == pytest.approx(190 / 210) and out.p_d_bins == pytest.approx((out.p_d,) * 2)
    assert out.beta_fa_bins == (0.2, 0.2)  # β_FA not fitted (no false detection): the prior
    # with a bin of evidence, eq. 4.69: the mean over the bins that have it
    r = fitted_rates(SensorKindCounts("lidar", Kind.PO, edges, 210, cells), ANY_EVIDENCE)
    assert r.evident.all() and r.p_d == pytest.approx(0.5)


def test_a_degenerate_fit_is_refused_unless_allowed() -> None:
    """A kind whose fitted rates can never confirm a track is refused, naming it."""
    edges = np.array([0.0, 20.0])
    # 300 cycles with a pole in view, never detected, and clutter only: P_D → floor
    cells = _cells([0] * 300, real=[0] * 300, det=[1] * 300, truth=[1] * 300, seen=[0] * 300)
    counts = SensorKindCounts("lidar", Kind.PO, edges, 300, cells)
    cfg = ss.vehicle((Kind.PO,))
    fit = SprtFit(SprtFitConfig(bins=1), ("d",), {("lidar", Kind.PO): counts}, {})
    with pytest.raises(ConfigError, match="lidar/PO") as e:
        apply_fit(cfg, fit)
    assert "\n" not in str(e.value)
    out = apply_fit(cfg, fit, allow_degenerate=True)
    bad = degenerate_kinds(out)
    assert bad and bad[0].startswith("lidar/PO")
    assert not degenerate_kinds(cfg)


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
    origin_x=st.sampled_from([0.0, 2.0, -3.0]),
)
def test_cutting_at_bins_agrees_with_shapely(
    seed: int, clip: bool, n_bins: int, origin_x: float
) -> None:
    """Pieces lie in their distance bin (rings around the sensor), keep the line's length per
    bin (shapely on finely polygonised rings) and in all (exactly), and carry their arc length."""
    rng = np.random.default_rng(seed)
    fov = np.array([[5.0, -5], [30, -12.5], [30, 12.5], [5, 5]])
    origin = np.array([origin_x, 1.0])
    edges = bin_edges(fov, n_bins, origin)
    rows = []
    for _ in range(6):
        n = int(rng.integers(2, 7))
        xy = np.cumsum(rng.normal(0, 5, (n, 2)), axis=0) + np.array([17.0, 0.0])
        cov = np.eye(2) * rng.uniform(0.01, 1.0, n)[:, None, None]
        rows.append(Landmark(Kind.PL, "solid", xy, cov))
    table = LandmarkTable.from_landmarks(Kind.PL, rows)
    cut = _cut_at_bins(table, edges, 0.0, origin, fov if clip else None)
    centre = shapely.Point(origin)
    for r in range(len(table)):
        line = shapely.LineString(table.vertices(r))
        whole = line.intersection(shapely.Polygon(fov)) if clip else line
        mine = cut.parent == r
        assert cut.table.length[mine].sum() == pytest.approx(whole.length, abs=1e-9)
        for b in range(n_bins):
            outer = 1e4 if (b == n_bins - 1 and not clip) else edges[b + 1]
            ring = centre.buffer(outer, quad_segs=512)
            if b > 0 or clip:
                ring = ring.difference(centre.buffer(edges[b], quad_segs=512))
            want = whole.intersection(ring).length
            got = cut.table.length[mine & (cut.bin == b)].sum()
            assert got == pytest.approx(want, abs=2e-3 * max(whole.length, 1.0))
    # exactly: every vertex of a piece lies within its ring (the nearest points of its
    # segments too: a chord can dip into the inner circle)
    for i in range(len(cut.table)):
        v = cut.table.vertices(i)
        b = int(cut.bin[i])
        lo = edges[b] if (b > 0 or clip) else -np.inf
        hi = edges[b + 1] if (b < n_bins - 1 or clip) else np.inf
        assert np.all(np.hypot(*(v - origin).T) <= hi + 1e-9)
        seg = shapely.LineString(v)
        assert seg.distance(centre) >= lo - 1e-9
    np.testing.assert_allclose(cut.table.geometric_length(), cut.table.length, atol=1e-9)
    np.testing.assert_allclose(cut.s_m[:, 1] - cut.s_m[:, 0], cut.table.length, atol=1e-9)
    for i in range(len(cut.table)):
        parent = shapely.LineString(table.vertices(int(cut.parent[i])))
        start = shapely.line_interpolate_point(parent, cut.s_m[i, 0])
        assert shapely.distance(start, shapely.Point(cut.table.vertices(i)[0])) < 1e-9


def test_bins_run_over_the_distance_from_the_sensor_whatever_its_yaw() -> None:
    """A rear sensor's bins run backwards from its mounting point; a sensor inside its FOV
    starts at 0."""
    rear = np.array([[-30.0, -5.0], [-2.0, -5.0], [-2.0, 5.0], [-30.0, 5.0]])
    e = bin_edges(rear, 4, np.array([-1.0, 0.0]))
    assert e[0] == pytest.approx(1.0) and e[-1] == pytest.approx(math.hypot(29.0, 5.0))
    around = np.array([[-10.0, -10.0], [10.0, -10.0], [10.0, 10.0], [-10.0, 10.0]])
    assert bin_edges(around, 2)[0] == 0.0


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
    r = fitted_rates(counts, fit.config)
    want = ss.expected_rates(res, truth, kind, params, r.summary.edges_m, speed_mps=SPEED)
    n_bins = r.centres_m.size
    use = r.evident
    assert use.sum() >= 6, r.summary.pd_cycles
    share = fitted_rates(counts, dataclasses.replace(fit.config, beta_fa="share"))
    for rate in (*RATES, "beta_fa_share"):
        of, attr = (share, "beta_fa") if rate == "beta_fa_share" else (r, rate)
        got, exp = getattr(of, f"{attr}_bins"), getattr(want, rate)
        se_b, se_c = ss.batch_se(counts.cells, rate, n_bins)
        se_model = np.nan_to_num(getattr(want, f"se_{rate}"))
        se = np.maximum(se_b, se_model)
        ok = use & np.isfinite(exp)
        assert np.all(np.abs(got - exp)[ok] <= 0.01 + 4.5 * se[ok]), (rate, got, exp, se)
        # the constant: the mean over the bins the fit uses for it (the βs: those with events)
        sel = of.fitted_bins.get(attr, use) & np.isfinite(exp) & np.isfinite(got)
        se_const = max(se_c, float(np.sqrt(np.sum(se_model[sel] ** 2))) / sel.sum())
        assert abs(getattr(of, attr) - exp[sel].mean()) <= 0.005 + 3.5 * se_const, rate
    assert r.beta_fa_share == pytest.approx(share.beta_fa)  # reported beside either way
    # P_D is the configured detection probability times the range curve, clutter aside
    assert r.p_d_bins[use][0] > r.p_d_bins[use][-1] + 0.1
    # the rates really differ from bin to bin (what distance-dependent parameters are for)
    assert np.ptp(r.beta_nt_bins[use]) > 0.3
    # and the precision (the dissertation's P_D) is another figure: clutter, not range
    assert abs(r.precision - r.p_d) > 0.03


def test_perfect_sensor_gives_p_d_1_and_beta_fa_0() -> None:
    """A sensor without noise or clutter: P_D and the precision are 1, every re-detection is
    real. How often a false track is hit again cannot be seen without a false detection: β_FA
    keeps the prior. Spec §10's share (0: no re-detection is false) rests on no false event,
    so by default it keeps the prior too; counted regardless (``min_events=0``) it is written
    as the floor."""
    rates = {k: ss.Rates(1.0) for k in Kind}
    params = ss.sim_params(rates, noise_scale=0.0)
    res, truth, cfg = ss.run(600.0, SPEED, params, 3, tuple(Kind))
    fit = fit_drive(res.drive, truth, cfg)
    for kind in Kind:
        r = fitted_rates(fit.counts[("lidar", kind)], fit.config)
        s = r.summary
        assert s.detections.sum() > 500 and s.truth.sum() > 500
        assert r.p_d == 1.0 and r.precision == 1.0, kind
        assert np.all(r.p_d_bins[r.evident] == 1.0) and np.isnan(r.beta_fa_bins).all()
        assert s.redetections.sum() > 0 and s.false_detections.sum() == 0
        assert "beta_fa" in r.unidentified and math.isnan(r.beta_fa)
        share = fitted_rates(fit.counts[("lidar", kind)], SprtFitConfig(beta_fa="share"))
        assert np.all(share.beta_fa_bins[r.evident] == 0.0) and math.isnan(share.beta_fa)
    prior = cfg.sensors[0].kinds[Kind.PO].sprt
    for counting in ("repeat", "share"):
        sprt = apply_fit(cfg, _with(fit, beta_fa=counting)).sensors[0].kinds[Kind.PO].sprt
        assert sprt.p_d == 1.0 and sprt.beta_fa == prior.beta_fa
    counted = _with(fit, min_events=0)
    sprt = apply_fit(cfg, counted).sensors[0].kinds[Kind.PO].sprt
    assert sprt.beta_fa == prior.beta_fa  # no false detection: still nothing to count
    sprt = apply_fit(cfg, _with(fit, min_events=0, beta_fa="share")).sensors[0].kinds[Kind.PO].sprt
    assert sprt.p_d == 1.0 and sprt.beta_fa == fit.config.rate_floor  # rates lie in (0, 1]


def _with(fit: SprtFit, **settings: Any) -> SprtFit:
    return dataclasses.replace(fit, config=dataclasses.replace(fit.config, **settings))


def test_polyline_pieces_are_new_when_the_line_was_missed_k_minus_1_times() -> None:
    p = 0.6
    params = ss.sim_params({Kind.PL: ss.Rates(p)})
    res, truth, cfg = ss.run(1200.0, SPEED, params, 11, (Kind.PL,))
    k = 5
    fit = fit_drive(res.drive, truth, cfg, SprtFitConfig(horizon=k, min_events=0))
    r = fitted_rates(fit.counts[("lidar", Kind.PL)], fit.config)
    s = r.summary
    assert r.precision == 1.0 and r.beta_fa_share == 0.0 and r.beta_nt == 1.0  # no false one
    assert math.isnan(r.beta_fa)  # and so no false track to be hit again
    assert abs(r.p_d - p) < 0.03
    # The solid line is always in view. A piece is new iff the line was missed in every one of
    # the previous k − 1 cycles whose detection, moved into the current VRF, still reaches the
    # piece's middle: the FOV's far edge has moved back by v·j/rate after j cycles.
    x_far = float(ss.FOV[:, 0].max())
    step = SPEED / cfg.sensors[0].rate_hz
    # the line at y = SOLID_Y crosses the rings of a bin between these x
    e = r.summary.edges_m
    x_in = np.sqrt(np.maximum(e**2 - ss.SOLID_Y**2, 0.0))
    has = e[1:] > abs(ss.SOLID_Y)
    mids = 0.5 * (x_in[:-1] + np.minimum(x_in[1:], x_far))
    lags = np.array([[x_far - step * j >= m for j in range(1, k)] for m in mids])
    want = (1.0 - p) ** lags.sum(axis=1)
    assert lags[has].sum(axis=1)[-1] < k - 1  # the last bin is only reached by recent cycles
    n = s.new + s.redetections
    share = s.new / np.maximum(n, 1)
    se = np.sqrt(want * (1 - want) / np.maximum(n, 1)) * 3.0  # pieces of one line correlate
    ok = has & (n > 0)
    assert ok.sum() >= 7
    assert np.all(np.abs(share - want)[ok] <= 4.0 * se[ok] + 0.005), (share, want)


def test_far_bins_that_detect_nothing_are_told_from_bins_with_nothing_to_detect() -> None:
    # nothing beyond 45 % of the range is ever detected, and there is no clutter
    params = ss.sim_params(
        {Kind.PO: ss.Rates(0.9)}, range_curve=((0.0, 1.0), (0.45, 1.0), (0.46, 0.0), (1.0, 0.0))
    )
    res, truth, cfg = ss.run(800.0, SPEED, params, 5, (Kind.PO,))
    fit = fit_drive(res.drive, truth, cfg)
    r = fitted_rates(fit.counts[("lidar", Kind.PO)], fit.config)
    s = r.summary
    # the poles (y = 4 m) are never nearer than 4 m: the first bin has nothing to detect
    nothing = s.truth == 0
    assert nothing.tolist() == [True] + [False] * 9 and np.isnan(r.p_d_bins[0])
    # far out the sensor detects nothing: P_D 0 there, no precision (no detection)
    far = r.centres_m > 0.5 * float(np.hypot(20.0, 5.0))
    assert (s.truth[far] > 0).all() and np.all(r.p_d_bins[far & r.evident] == 0.0)
    assert np.isnan(r.precision_bins[far]).all()
    near = ~nothing & (r.centres_m < 0.4 * float(np.hypot(20.0, 5.0)))
    assert np.all(np.abs(r.p_d_bins[near] - 0.9) < 0.05)
    assert r.precision == 1.0


def test_pooling_two_drives_equals_fitting_their_concatenated_counts() -> None:
    base = ss.sim_params({Kind.PO: ss.Rates(0.8, 0.05, 5.0)})
    noisy = ss.with_rates(base, Kind.PO, clutter_per_cycle=0.8, p_d=0.55)
    r1, _, _ = ss.run(700.0, SPEED, base, 21, (Kind.PO,))
    r2, truth, cfg = ss.run(1100.0, SPEED, noisy, 22, (Kind.PO,))  # more cycles: pooled by them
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
    with np.errstate(invalid="ignore"):  # bins without data: NaN on both sides
        for a in ("pd", "prec", "fa", "fr"):
            want = (getattr(s1, f"{a}_sum") + getattr(s2, f"{a}_sum")) / (
                getattr(s1, f"{a}_cycles") + getattr(s2, f"{a}_cycles")
            )
            name = {"pd": "p_d", "prec": "precision", "fa": "beta_fa_share"}.get(a)
            name = name or "beta_fa_repeat"
            np.testing.assert_allclose(getattr(sp, name), want)
    # the pool weights cycles, not drives: not the mean of the two drives' values
    pd1, pd2, pdp = (fitted_rates(c, pooled.config).p_d for c in (c1, c2, cp))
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
        r = fitted_rates(fit.counts[("lidar", kind)], fit.config)
        old = cfg.sensors[0].kinds[kind].sprt
        sprt: SprtParams = out.sensors[0].kinds[kind].sprt
        assert sprt.p_d == pytest.approx(r.p_d) and sprt.beta_nt == pytest.approx(r.beta_nt)
        assert sprt.beta_fa == pytest.approx(r.beta_fa)
        assert sprt.p_g == old.p_g
        np.testing.assert_allclose(sprt.distance_bins_m, r.summary.edges_m)
        ev = r.evident
        assert ev.any() and not ev.all()  # the nearest bins see no pole, DL few dashes
        np.testing.assert_allclose(np.array(sprt.p_d_bins)[ev], np.clip(r.p_d_spline, 1e-3, 1)[ev])
        np.testing.assert_allclose(np.array(sprt.p_d_bins)[~ev], old.p_d)  # the prior's value
        np.testing.assert_allclose(
            np.array(sprt.beta_fa_bins)[ev], np.clip(r.beta_fa_spline, 1e-3, 1.0)[ev]
        )
    kept = apply_fit(cfg, fit)
    assert not kept.sprt.distance_dependent


# --------------------------------------------------------------------------------------------
# The detection probability the SPRT means (issue [sprt-fit] 5.)


@pytest.mark.parametrize(
    "values",
    [(0.55, 0.9), (0.35, 0.6, 0.75, 0.95)],
    ids=["2 values", "4 values"],
)
def test_the_fit_recovers_the_simulated_detection_probability_of_every_sensor(
    values: tuple[float, ...],
) -> None:
    """Three sensors looking forward, backward and left, clutter of every kind, P_D set per
    sensor and kind from ``values``: the fitted P_D of every kind with ≥ 500 cycles with truth
    in view is the configured one within ±0.03; the left sensor's PL (clutter, never a solid
    line in view) keeps the prior and the fitted config is not degenerate."""
    keys = [f"{n}/{k.value}" for n, *_r, kinds in ss.MULTI for k in kinds]
    configured = {key: values[i % len(values)] for i, key in enumerate(keys)}
    prior = SprtParams(p_d=0.8, beta_nt=0.6, beta_fa=0.2)
    cfg = ss.multi_vehicle(prior)
    truth = ss.world(1500.0)
    res = simulate(
        truth, ss.trajectory(1500.0, SPEED), cfg, ss.multi_params(configured),
        np.random.default_rng(len(values)), drive_id="multi",
    )  # fmt: skip
    fit = fit_drive(res.drive, truth, cfg)
    checked = 0
    for key, want in configured.items():
        name, kind = key.split("/")
        r = fitted_rates(fit.counts[(name, Kind(kind))], fit.config)
        if key == "left/PL":
            assert r.truth_cycles == 0 and r.kept
            continue
        assert r.truth_cycles >= 500, key
        assert abs(r.p_d - want) <= 0.03, (key, r.p_d, want)
        assert r.precision < 0.97, key  # the clutter is there, and P_D is not the precision
        checked += 1
    assert checked == len(configured) - 1
    out = apply_fit(cfg, fit)
    assert out.sensor("left").kinds[Kind.PL].sprt == prior
    assert not degenerate_kinds(out)


def test_a_beta_resting_on_few_events_keeps_the_prior() -> None:
    """β_FA from 2 false among 300 re-detections (and 2 repeated among 202 false detections) is
    not identified (min_events = 10): the prior stays, in the constant and in every bin; β_NT
    with enough of both is fitted."""
    n = 300
    new_real = (np.arange(n) % 3 == 0).astype(np.int64)  # 100 real, 200 false
    again_false = (np.arange(n) < 2).astype(np.int64)
    cells = CycleBinCounts(
        drive=np.zeros(n, dtype=np.int64),
        cycle=np.arange(n, dtype=np.int64),
        bin=np.zeros(n, dtype=np.int64),
        truth=np.ones(n, dtype=np.int64),
        truth_detected=np.ones(n, dtype=np.int64),
        detections=np.full(n, 2, dtype=np.int64),
        real=new_real + 1 - again_false,
        history=np.ones(n, dtype=bool),
        new=np.ones(n, dtype=np.int64),
        new_real=new_real,
        redetections=np.ones(n, dtype=np.int64),
        redetections_false=again_false,
    )
    counts = SensorKindCounts("lidar", Kind.PO, np.array([0.0, 20.0]), n, cells)
    r = fitted_rates(counts)
    assert r.unidentified == ("beta_fa",) and math.isnan(r.beta_fa)
    assert r.beta_nt == pytest.approx(1 / 3, abs=0.01)
    prior = SprtParams(p_d=0.8, beta_nt=0.6, beta_fa=0.25)
    fit = SprtFit(SprtFitConfig(bins=1), ("d",), {("lidar", Kind.PO): counts}, {})
    out = _fitted_params_for(fit, prior)
    assert out.beta_fa == 0.25 and out.beta_fa_bins == (0.25,)
    assert out.beta_nt == pytest.approx(1 / 3, abs=0.01)
    two = SprtFitConfig(min_events=2, beta_fa="share")
    assert fitted_rates(counts, two).beta_fa == pytest.approx(2 / n)
    # repeated among the false: cycle 0 1/1, cycle 1 1/2, 199 more cycles 0/1
    two = dataclasses.replace(two, beta_fa="repeat")
    assert fitted_rates(counts, two).beta_fa == pytest.approx(1.5 / 201)


def _fitted_params_for(fit: SprtFit, prior: SprtParams) -> SprtParams:
    cfg = ss.vehicle((Kind.PO,))
    sensor = dataclasses.replace(
        cfg.sensors[0],
        kinds={Kind.PO: dataclasses.replace(cfg.sensors[0].kinds[Kind.PO], sprt=prior)},
    )
    return (
        apply_fit(dataclasses.replace(cfg, sensors=(sensor,)), fit).sensors[0].kinds[Kind.PO].sprt
    )
