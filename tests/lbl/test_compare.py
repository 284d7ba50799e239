"""Map comparison in windows (spec §9) and the Chamfer-AP score."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from lbl.compare import (
    ALL,
    CompareConfig,
    chamfer_ap,
    compare_maps,
    landmark_path,
    prf,
    reproject_map,
    sample_path,
)
from lbl.config import AssociationConfig
from lbl.errors import ConfigError, MapError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from tests.lbl.synthetic_compare_maps import ORIGIN, naive_window_counts, perturb, road_map

KINDS = ("PO", "DL", "PL")


def one_kind_map(kind: Kind, geoms: list[list[list[float]]], **kw: object) -> LandmarkMap:
    rows = [
        Landmark(kind, str(kw.get("subtype", "x")), np.asarray(g, float), id=i, level=Level.MAP)
        for i, g in enumerate(geoms)
    ]
    return LandmarkMap({kind: LandmarkTable.from_landmarks(kind, rows)}, MapMetadata(*ORIGIN))


# ---- basic helpers --------------------------------------------------------------------------


def test_prf_zero_rules() -> None:
    p, r, f = prf([2, 0, 0, 0], [2, 3, 0, 0], [0, 0, 4, 0])
    np.testing.assert_allclose(p, [0.5, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(r, [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(f, [2 / 3, 0.0, 0.0, 0.0])


def test_sample_path_steps_by_travelled_distance() -> None:
    path = np.array([[0, 0], [0, 0], [30, 0], [30, 0], [30, 40]], float)  # standstill, 70 m
    xy, s = sample_path(path, 25.0)
    np.testing.assert_allclose(s, [0, 25, 50])
    np.testing.assert_allclose(xy, [[0, 0], [25, 0], [30, 20]])
    assert sample_path([[5, 5]], 10.0)[0].tolist() == [[5.0, 5.0]]
    with pytest.raises(MapError):
        sample_path(np.array([[0.0, 0.0], [np.nan, 1.0]]), 10.0)


def test_config_validation() -> None:
    with pytest.raises(ConfigError):
        CompareConfig(step_m=0)
    with pytest.raises(ConfigError):
        CompareConfig(kinds=())
    with pytest.raises(ConfigError):
        CompareConfig(default_sigma_m={Kind.PO: 0.0, Kind.DL: 0.1, Kind.PL: 0.1})
    with pytest.raises(ConfigError):
        CompareConfig(chamfer_thresholds_m=())


# ---- identical, empty, perturbed ---------------------------------------------------------------


def test_identical_maps_score_one_in_every_nonempty_window() -> None:
    m, path = road_map(np.random.default_rng(3), 1200.0)
    # run on past the end of the road: the last windows are empty
    path = np.vstack([path, path[-1] + [[400.0, 0.0]]])
    res = compare_maps(m, m, CompareConfig(), path)
    for key in (*KINDS, ALL):
        w = res.windows[key]
        full = ~w.empty
        assert full.any() and w.empty.any()
        for metric in (w.precision, w.recall, w.f1):
            np.testing.assert_array_equal(metric[full], 1.0)
            assert np.isnan(metric[w.empty]).all()  # nothing to score: left out of means
        np.testing.assert_array_equal(w.count_diff, 0)
        c = res.confusion[key]
        assert (c.precision, c.recall, c.f1) == (1.0, 1.0, 1.0)
        assert c.n_a == c.n_b == c.rp
    for k in Kind:
        np.testing.assert_allclose(res.chamfer[k].ap, 1.0)
        assert res.confusion[k.value].n_a == len(m[k])


def test_a_maps_registration_sigma_widens_its_gates() -> None:
    """A map that says it is placed to 1 m as a whole (a fused or GNSS-placed one): its
    landmarks, all 1.5 m off together, are the truth's; without that σ they match nothing."""
    truth, path = road_map(np.random.default_rng(3), 600.0)
    shifted = LandmarkMap(
        {k: t.with_vertices(t.xy + np.array([1.5, 0.0])) for k, t in truth.tables.items()},
        truth.metadata,
    )
    cfg = CompareConfig(chamfer=False)
    assert compare_maps(truth, shifted, cfg, path).confusion["PO"].rp == 0
    placed = LandmarkMap(
        shifted.tables, dataclasses.replace(truth.metadata, registration_sigma_m=1.0)
    )
    c = compare_maps(truth, placed, cfg, path).confusion["PO"]
    assert c.rp == c.n_a == len(truth[Kind.PO]) > 0


def test_empty_windows_have_no_scores_and_stay_out_of_the_means() -> None:
    """[newcomer] A window with no landmark in either map scores NaN (empty in the CSV) and
    the window means are over the others: scored 0, they pulled a 0.86-F1 map's mean window F1
    to 0.42."""
    m = one_kind_map(Kind.PO, [[[0, 0]], [[10, 0]]])
    far = np.array([[1000.0, 0.0], [1200.0, 0.0]])
    res = compare_maps(m, m, CompareConfig(kinds=(Kind.PO,)), far)
    w = res.windows["PO"]
    assert w.empty.all()
    for arr in (w.rp, w.fp, w.fn, w.count_diff):
        np.testing.assert_array_equal(arr, 0)
    for score in (w.precision, w.recall, w.f1):
        assert np.isnan(score).all()
    assert math.isnan(w.mean("f1"))
    assert res.confusion["PO"].n_a == 0 and res.confusion["PO"].f1 == 0.0
    near = np.array([[0.0, 0.0], [1000.0, 0.0], [1200.0, 0.0]])
    w = compare_maps(m, m, CompareConfig(kinds=(Kind.PO,)), near).windows["PO"]
    assert w.mean("f1") == 1.0 and int(w.empty.sum()) >= 2


def test_one_sided_window() -> None:
    a = one_kind_map(Kind.PO, [[[0, 0]], [[10, 0]], [[20, 0]]])
    b = one_kind_map(Kind.PO, [[[500, 0]]])
    res = compare_maps(a, b, CompareConfig(kinds=(Kind.PO,)), np.array([[10.0, 0.0]]))
    w = res.windows["PO"]
    assert (w.n_a[0], w.n_b[0], w.rp[0], w.fn[0], w.fp[0]) == (3, 0, 0, 3, 0)
    assert (w.precision[0], w.recall[0], w.f1[0], w.count_diff[0]) == (0.0, 0.0, 0.0, 3)


@pytest.mark.parametrize("seed", [0, 1])
def test_known_removals_additions_and_far_moves_give_exact_counts(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, path = road_map(rng, 1500.0, winding=False)
    b, what = perturb(a, rng, p_remove=0.1, p_far=0.08, add_fraction=0.06)
    res = compare_maps(a, b, CompareConfig(), path)
    for k in Kind:
        c = res.confusion[k.value]
        n_rem, n_far, n_add = what.removed[k].size, what.moved_far[k].size, what.added[k]
        assert n_rem + n_far + n_add > 0
        assert c.n_a == len(a[k])
        assert c.n_b == len(b[k]) == len(a[k]) - n_rem + n_add
        assert c.rp == len(a[k]) - n_rem - n_far
        assert c.fn == n_rem + n_far
        assert c.fp == n_far + n_add
    tot = res.confusion[ALL]
    assert tot.rp == sum(res.confusion[k].rp for k in KINDS)


@pytest.mark.parametrize("optimal", [False, True])
@pytest.mark.parametrize("seed", [4, 5])
def test_windows_equal_naive_reference(seed: int, optimal: bool) -> None:
    rng = np.random.default_rng(seed)
    a, path = road_map(rng, 1500.0)
    b, _ = perturb(a, rng, p_remove=0.15, p_far=0.1, jitter_m=0.08)
    cfg = CompareConfig(step_m=40.0, radius_m=60.0, association=AssociationConfig(optimal=optimal))
    res = compare_maps(a, b, cfg, path)
    ref = naive_window_counts(a, b, res.centres_xy_enu, cfg)
    for k, (n_a, n_b, rp) in ref.items():
        w = res.windows[k.value]
        np.testing.assert_array_equal(w.n_a, n_a)
        np.testing.assert_array_equal(w.n_b, n_b)
        np.testing.assert_array_equal(w.rp, rp)
    total = res.windows[ALL]
    np.testing.assert_array_equal(total.rp, sum(r[2] for r in ref.values()))


def test_one_removed_and_one_far_dash_per_window() -> None:
    # dashes every 18 m on a straight road; B lacks dash 20 and has dash 40 moved 2 m sideways
    dashes = [[[18.0 * i, 0.0], [18.0 * i + 6.0, 0.0]] for i in range(60)]
    a = one_kind_map(Kind.DL, dashes)
    moved = [d if i != 40 else [[p[0], p[1] + 2.0] for p in d] for i, d in enumerate(dashes)]
    b = one_kind_map(Kind.DL, [d for i, d in enumerate(moved) if i != 20])
    path = np.array([[0.0, 0.0], [1100.0, 0.0]])
    res = compare_maps(a, b, CompareConfig(kinds=(Kind.DL,)), path)
    w = res.windows["DL"]
    mid = res.centres_xy_enu[:, 0]
    has_20 = np.abs(mid - (18.0 * 20 + 3.0)) <= 75.0
    has_40 = np.abs(mid - (18.0 * 40 + 3.0)) <= np.sqrt(75.0**2 - 2.0**2)
    np.testing.assert_array_equal(w.fn, has_20.astype(int) + has_40)
    np.testing.assert_array_equal(w.fp, has_40.astype(int))
    np.testing.assert_array_equal(w.rp, w.n_a - w.fn)
    assert (w.f1[~(has_20 | has_40) & ~w.empty] == 1.0).all()
    c = res.confusion["DL"]
    assert (c.rp, c.fp, c.fn) == (58, 1, 2)


def test_window_matching_is_one_to_one() -> None:
    # two A points and one B point within the gate of both: one match, one fn
    a = one_kind_map(Kind.PO, [[[0, 0]], [[0.2, 0]]])
    b = one_kind_map(Kind.PO, [[[0.1, 0]]])
    res = compare_maps(a, b, CompareConfig(kinds=(Kind.PO,)), np.array([[0.0, 0.0]]))
    w = res.windows["PO"]
    assert (w.rp[0], w.fn[0], w.fp[0]) == (1, 1, 0)
    assert res.confusion["PO"].rp == 1


def test_pl_is_clipped_to_the_window() -> None:
    # one 400 m line; windows of radius 75 every 50 m hold a 150 m piece each
    a = one_kind_map(Kind.PL, [[[0, 0], [200, 0], [400, 0]]])
    b = one_kind_map(Kind.PL, [[[0, 0.2], [400, 0.2]]])
    path = np.array([[0.0, 0.0], [400.0, 0.0]])
    res = compare_maps(a, b, CompareConfig(kinds=(Kind.PL,)), path)
    w = res.windows["PL"]
    np.testing.assert_array_equal(w.n_a, 1)
    np.testing.assert_array_equal(w.rp, 1)
    # a half-covered B line: only the part inside the window counts and it matches
    b2 = one_kind_map(Kind.PL, [[[100, 0.1], [400, 0.1]]])
    res2 = compare_maps(a, b2, CompareConfig(kinds=(Kind.PL,)), path)
    w2 = res2.windows["PL"]
    assert w2.n_b[0] == 0 and w2.fn[0] == 1  # window at x = 0 holds no part of b2
    assert w2.rp[2] == 1  # window at x = 100: b2 enters at its edge
    assert res2.confusion["PL"].rp == 1


def test_pl_leaving_and_reentering_gives_two_pieces() -> None:
    # a U-shaped line that leaves the circle and comes back
    u = [[-50.0, 10.0], [200.0, 10.0], [200.0, -10.0], [-50.0, -10.0]]
    a = one_kind_map(Kind.PL, [u])
    res = compare_maps(a, a, CompareConfig(kinds=(Kind.PL,)), np.array([[0.0, 0.0]]))
    assert res.windows["PL"].n_a[0] == 2
    assert res.windows["PL"].rp[0] == 2


def test_default_sigma_decides_the_gate() -> None:
    a = one_kind_map(Kind.PO, [[[0, 0]]])
    b = one_kind_map(Kind.PO, [[[0.3, 0]]])
    path = np.array([[0.0, 0.0]])
    wide = CompareConfig(kinds=(Kind.PO,), default_sigma_m={Kind.PO: 0.1})  # gate 0.43 m
    tight = CompareConfig(kinds=(Kind.PO,), default_sigma_m={Kind.PO: 0.05})  # gate 0.21 m
    assert compare_maps(a, b, wide, path).confusion["PO"].rp == 1
    assert compare_maps(a, b, tight, path).confusion["PO"].rp == 0


def test_subtype_confusion() -> None:
    dl = Kind.DL
    rows_a = [
        Landmark(dl, s, np.array([[x, 0], [x + 3, 0]], float))
        for x, s in [(0, "dashed"), (20, "arrow"), (40, "dashed")]
    ]
    rows_b = [
        Landmark(dl, s, np.array([[x, 0.02], [x + 3, 0]], float))
        for x, s in [(0, "dashed"), (20, "dashed"), (80, "stop")]
    ]
    a = LandmarkMap({dl: LandmarkTable.from_landmarks(dl, rows_a)}, MapMetadata(*ORIGIN))
    b = LandmarkMap({dl: LandmarkTable.from_landmarks(dl, rows_b)}, MapMetadata(*ORIGIN))
    res = compare_maps(a, b, CompareConfig(kinds=(dl,)), np.array([[0.0, 0.0], [80.0, 0.0]]))
    st = res.subtypes[dl]
    assert st.labels_a == ("arrow", "dashed") and st.labels_b == ("dashed", "stop")
    np.testing.assert_array_equal(st.counts, [[1, 0], [1, 0]])
    np.testing.assert_array_equal(st.unmatched_a, [0, 1])
    np.testing.assert_array_equal(st.unmatched_b, [0, 1])


def test_kinds_subset_and_summary() -> None:
    m, path = road_map(np.random.default_rng(8), 600.0)
    res = compare_maps(m, m, CompareConfig(kinds=(Kind.PO,)), path)
    assert set(res.windows) == {"PO", ALL}
    np.testing.assert_array_equal(res.windows[ALL].rp, res.windows["PO"].rp)
    s = res.summary()
    assert s["n_windows"] == res.n_windows
    assert s["global"]["PO"]["f1"] == 1.0  # type: ignore[index]
    assert s["chamfer_map"] == pytest.approx(1.0)


# ---- frames and paths --------------------------------------------------------------------------


def test_maps_in_different_frames() -> None:
    m, path = road_map(np.random.default_rng(2), 500.0)
    other = reproject_map(m, 8.41, 49.005)
    assert other.metadata.lon0_deg == 8.41
    with pytest.raises(MapError, match="different ENU frames"):
        compare_maps(m, other, CompareConfig(), path)
    back = reproject_map(other, *ORIGIN)
    np.testing.assert_allclose(back[Kind.PL].xy, m[Kind.PL].xy, atol=1e-6)
    res = compare_maps(m, back, CompareConfig(), path)
    assert res.confusion[ALL].f1 == 1.0


def test_landmark_path_covers_both_maps_and_splits_gaps() -> None:
    m, _ = road_map(np.random.default_rng(6), 800.0)
    shifted = LandmarkMap(
        {k: t.with_vertices(t.xy + np.array([5000.0, 0.0])) for k, t in m.tables.items()},
        m.metadata,
    )
    pieces = landmark_path([m, shifted], list(Kind), 50.0, 75.0)
    assert len(pieces) == 2
    res = compare_maps(m, shifted, CompareConfig(), None)
    # every landmark of both maps falls in some window
    assert res.confusion["PO"].n_a == len(m[Kind.PO])
    assert res.confusion["PO"].n_b == len(shifted[Kind.PO])
    assert res.confusion["DL"].n_a == len(m[Kind.DL])
    assert res.confusion["PL"].n_b == len(shifted[Kind.PL])
    assert res.confusion[ALL].rp == 0
    assert set(res.piece.tolist()) == {0, 1}


def test_nothing_to_compare() -> None:
    empty = LandmarkMap({}, MapMetadata(*ORIGIN))
    with pytest.raises(MapError, match="nothing to compare"):
        compare_maps(empty, empty, CompareConfig(), None)


# ---- Chamfer AP ---------------------------------------------------------------------------------


def pl_table(lines: list[list[list[float]]], belief: list[float] | None = None) -> LandmarkTable:
    rows = [
        Landmark(Kind.PL, "solid", np.asarray(g, float), belief=(belief or [0.0] * 99)[i])
        for i, g in enumerate(lines)
    ]
    return LandmarkTable.from_landmarks(Kind.PL, rows)


def test_chamfer_ap_by_hand() -> None:
    gt = pl_table([[[0, 0], [20, 0]], [[0, 10], [20, 10]]])
    # p0 (0.9) at 0.2 m of g0, p1 (0.8) far away, p2 (0.7) at 0.8 m of g1, p3 (0.6) duplicate
    pred = pl_table(
        [
            [[0, 0.2], [20, 0.2]],
            [[100, 0], [120, 0]],
            [[0, 10.8], [20, 10.8]],
            [[0, -0.1], [20, -0.1]],
        ],
        belief=[0.9, 0.8, 0.7, 0.6],
    )
    res = chamfer_ap(gt, pred, (0.5, 1.0, 1.5))
    # τ = 0.5: TP FP FP FP → AP = 0.5;  τ ≥ 1: TP FP TP FP → 0.5·1 + 0.5·2/3
    np.testing.assert_allclose(res.ap, [0.5, 0.5 + 0.5 * 2 / 3, 0.5 + 0.5 * 2 / 3])
    assert res.n_gt == 2 and res.n_pred == 4
    assert res.mean_ap == pytest.approx(np.mean(res.ap))


def test_chamfer_distance_value() -> None:
    # parallel lines at 0.6 m: CD = 0.6, between the thresholds 0.5 and 1.0
    gt = pl_table([[[0, 0], [10, 0]]])
    pred = pl_table([[[0, 0.6], [10, 0.6]]])
    np.testing.assert_allclose(chamfer_ap(gt, pred, (0.5, 0.61, 1.0)).ap, [0.0, 1.0, 1.0])
    # a half-length prediction: CD = ½ (0 + mean over GT of the distance to the half)
    # = ½ · 1.25 m for continuous lines, 0.63 m with 100 samples
    half = pl_table([[[0, 0], [5, 0]]])
    np.testing.assert_allclose(chamfer_ap(gt, half, (0.6, 0.66)).ap, [0.0, 1.0], atol=0)


def test_chamfer_ap_points_and_empty() -> None:
    gt = LandmarkTable.from_landmarks(Kind.PO, [Landmark(Kind.PO, "pole", np.array([[0.0, 0]]))])
    pr = LandmarkTable.from_landmarks(Kind.PO, [Landmark(Kind.PO, "pole", np.array([[0.7, 0]]))])
    np.testing.assert_allclose(chamfer_ap(gt, pr).ap, [0.0, 1.0, 1.0])
    np.testing.assert_allclose(chamfer_ap(gt, LandmarkTable.empty(Kind.PO)).ap, 0.0)


def test_result_is_frozen() -> None:
    m, path = road_map(np.random.default_rng(9), 300.0)
    res = compare_maps(m, m, CompareConfig(), path)
    with pytest.raises(dataclasses.FrozenInstanceError):
        res.config = CompareConfig()  # type: ignore[misc]


def test_pl_pieces_of_one_line_are_joined_in_both_maps_before_counting() -> None:
    """A reference that stores a solid line in 50 m pieces and a map that has it whole (or in
    other pieces) agree: the cutting is not scored; --pl-pieces counts the pieces as stored."""
    xs = np.arange(0.0, 150.1, 5.0)
    whole = [[[x, 0.0] for x in xs]]
    cut_a = [[[x, 0.0] for x in xs if a <= x <= a + 50.0] for a in (0.0, 50.0, 100.0)]
    cut_b = [[[x, 0.02] for x in xs if a <= x <= a + 75.0] for a in (0.0, 75.0)]
    parallel = [[[x, 0.24] for x in xs]]  # the other line of a double line: stays apart
    traj = np.column_stack([xs, np.full(xs.size, 1.0)])
    joined = CompareConfig(kinds=(Kind.PL,), chamfer=False)
    for b_geoms in (whole, cut_b):
        res = compare_maps(
            one_kind_map(Kind.PL, cut_a), one_kind_map(Kind.PL, b_geoms), joined, traj
        )
        c = res.confusion["PL"]
        assert (c.n_a, c.n_b, c.rp) == (1, 1, 1)
    pieces = CompareConfig(kinds=(Kind.PL,), chamfer=False, pl_join=None)
    res = compare_maps(one_kind_map(Kind.PL, cut_a), one_kind_map(Kind.PL, whole), pieces, traj)
    c = res.confusion["PL"]
    assert (c.n_a, c.n_b, c.rp) == (3, 1, 1)
    two = compare_maps(
        one_kind_map(Kind.PL, cut_a + parallel),
        one_kind_map(Kind.PL, whole),
        CompareConfig(kinds=(Kind.PL,), chamfer=False),
        traj,
    )
    assert (two.confusion["PL"].n_a, two.confusion["PL"].rp) == (2, 1)


def test_position_error_of_matched_landmarks() -> None:
    """PO: point distance; DL: mean end-point distance in either orientation; PL: d_PL; the
    combined figure weighs the kinds by their matches."""
    po_a = [[[0.0, 0.0]], [[20.0, 0.0]]]
    po_b = [[[0.03, 0.04]], [[20.0, 0.1]]]  # errors 0.05 and 0.10
    dl_a = [[[0.0, 2.0], [3.0, 2.0]]]
    dl_b = [[[3.0, 2.06], [0.0, 2.02]]]  # reversed: end errors 0.02 and 0.06
    pl_a = [[[x, 5.0] for x in range(0, 41, 5)]]
    pl_b = [[[x, 5.03] for x in range(0, 41, 5)]]
    tables_a = {
        Kind.PO: one_kind_map(Kind.PO, po_a)[Kind.PO],
        Kind.DL: one_kind_map(Kind.DL, dl_a)[Kind.DL],
        Kind.PL: one_kind_map(Kind.PL, pl_a)[Kind.PL],
    }
    tables_b = {
        Kind.PO: one_kind_map(Kind.PO, po_b)[Kind.PO],
        Kind.DL: one_kind_map(Kind.DL, dl_b)[Kind.DL],
        Kind.PL: one_kind_map(Kind.PL, pl_b)[Kind.PL],
    }
    meta = MapMetadata(*ORIGIN)
    res = compare_maps(
        LandmarkMap(tables_a, meta),
        LandmarkMap(tables_b, meta),
        CompareConfig(chamfer=False),
        np.array([[0.0, 0.0], [40.0, 0.0]]),
    )
    c = res.confusion
    assert (c["PO"].rp, c["DL"].rp, c["PL"].rp) == (2, 1, 1)
    assert c["PO"].position_error_m == pytest.approx(0.075)
    assert c["DL"].position_error_m == pytest.approx(0.04)
    assert c["PL"].position_error_m == pytest.approx(0.03, abs=1e-6)
    assert c[ALL].position_error_m == pytest.approx((0.15 + 0.04 + 0.03) / 4)
    assert res.summary()["global"]["PO"]["position_error_m"] == pytest.approx(0.075)  # type: ignore[index]
