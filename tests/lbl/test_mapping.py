"""The MML (``lbl.mapping``, docs/tfm.md): merge of polyline fragments, revisit fusion, the pass
check."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from lbl.config import PlMergeConfig, VehicleConfig
from lbl.landmarks import IntArray, Kind, Landmark, LandmarkTable, Level
from lbl.mapping import (
    check_passes,
    drop_short_polylines,
    fov_visits,
    merge_polylines,
    merge_revisits,
)
from lbl.motion import MotionBuffer

CFG = PlMergeConfig()
RDP = 0.05
SIGMA = 0.05


def _pl(
    xy: object,
    lid: int,
    *,
    belief: float = 5.0,
    sensor: str = "lidar",
    sigma: float = SIGMA,
    width: float = 0.12,
) -> Landmark:
    pts = np.asarray(xy, dtype=np.float64)
    cov = np.tile(np.eye(2) * sigma**2, (pts.shape[0], 1, 1))
    return Landmark(
        Kind.PL,
        "solid",
        pts,
        cov,
        timestamp_ns=1000 * lid,
        sensor=sensor,
        belief=belief,
        id=lid,
        level=Level.MAP,
        width=width,
    )


def _line(x0: float, x1: float, y: float = 0.0, n: int = 6) -> np.ndarray:
    x = np.linspace(x0, x1, n)
    return np.column_stack([x, np.full(n, y)])


def _table(*lms: Landmark) -> LandmarkTable:
    return LandmarkTable.from_landmarks(Kind.PL, lms, level=Level.MAP)


def _rotated(xy: np.ndarray, yaw: float, shift: tuple[float, float] = (0.0, 0.0)) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.asarray(xy @ np.array([[c, s], [-s, c]]) + np.asarray(shift))


def _max_distance_to_x_axis(table: LandmarkTable) -> float:
    return float(np.abs(table.xy[:, 1]).max())


def test_collinear_pieces_with_a_1m_gap_merge_into_one() -> None:
    t = _table(
        _pl(_line(0, 10), 7, belief=3.0, sensor="lidar"),
        _pl(_line(11, 25), 4, belief=9.0, sensor="fisheye_front"),
    )
    out = merge_polylines(t, CFG, RDP)
    assert len(out) == 1
    xy = out.vertices(0)
    assert np.allclose(sorted([xy[0, 0], xy[-1, 0]]), [0.0, 25.0])
    assert _max_distance_to_x_axis(out) < 1e-9
    assert out.length[0] == pytest.approx(25.0)
    # metadata: smallest id, highest LLR and its timestamp, union of sensors
    assert out.ids[0] == 4
    assert out.belief[0] == 9.0
    assert out.timestamp_ns[0] == 4000
    assert set(str(out.sensor[0]).split("+")) == {"lidar", "fisheye_front"}
    assert out.level is Level.MAP
    # collinear vertices are simplified away by RDP
    assert out.counts[0] == 2
    assert out.cov.shape == (2, 2, 2) and np.all(np.isfinite(out.cov))


@pytest.mark.parametrize("flip", ["first", "second", "both"])
def test_pieces_in_opposite_directions_merge(flip: str) -> None:
    a, b = _line(0, 10), _line(11.5, 30)
    if flip in ("first", "both"):
        a = a[::-1]
    if flip in ("second", "both"):
        b = b[::-1]
    yaw = 0.7
    t = _table(_pl(_rotated(a, yaw, (100, -50)), 1), _pl(_rotated(b, yaw, (100, -50)), 2))
    out = merge_polylines(t, CFG, RDP)
    assert len(out) == 1
    ends = _rotated(out.ends[0] - np.array([100.0, -50.0]), -yaw)
    assert np.allclose(sorted(ends[:, 0]), [0.0, 30.0], atol=1e-9)
    assert np.allclose(ends[:, 1], 0.0, atol=1e-9)
    # the merged line is monotone along its direction (no zig-zag from a wrong orientation)
    along = _rotated(out.vertices(0) - np.array([100.0, -50.0]), -yaw)[:, 0]
    d = np.diff(along)
    assert np.all(d > 0) or np.all(d < 0)


def test_the_other_line_of_a_double_line_does_not_merge() -> None:
    """The two lines of a double line (centre lines 0.24 m apart), overlapping and staggered."""
    t = _table(
        _pl(_line(0, 40), 1),
        _pl(_line(0, 40, 0.24), 2),
        _pl(_line(41, 60, 0.24), 3),  # continues line 2 after a gap, but 0.24 m beside line 1
    )
    out = merge_polylines(t, CFG, RDP)
    assert len(out) == 2
    ys = sorted(float(np.mean(out.vertices(i)[:, 1])) for i in range(len(out)))
    assert ys == pytest.approx([0.0, 0.24])
    # the left line is the merge of 2 and 3; the right line is untouched
    assert sorted(out.ids.tolist()) == [1, 2]
    assert out.length[out.ids == 2][0] == pytest.approx(60.0)


def test_a_line_mapped_twice_with_diverging_ends_is_one_line() -> None:
    """Two tracks of one line (two passes): the second, 12 m long inside the first, runs
    0.12 m beside it and its end 0.3 m off, d_PL ≈ 0.14 m (the Karlsruhe map had eight such
    pairs at 0.05–0.16 m)."""
    second = _line(5, 17, 0.12, n=6)
    second[-1, 1] = 0.3
    t = _table(_pl(_line(0, 20), 1), _pl(second, 2))
    out = merge_polylines(t, CFG, RDP)
    assert len(out) == 1
    assert out.length[0] == pytest.approx(20.0, abs=0.1)


def test_a_5m_gap_does_not_merge() -> None:
    t = _table(_pl(_line(0, 10), 1), _pl(_line(15, 25), 2))
    out = merge_polylines(t, CFG, RDP)
    assert len(out) == 2
    np.testing.assert_array_equal(out.xy, t.xy)


def _bent(turn_deg: float, gap_m: float = 0.0) -> np.ndarray:
    """A 10 m line leaving (10 + gap, 0) at ``turn_deg`` from the x axis."""
    u = np.array([math.cos(math.radians(turn_deg)), math.sin(math.radians(turn_deg))])
    return np.asarray(np.array([10.0 + gap_m, 0.0]) + np.linspace(0.0, 10.0, 4)[:, None] * u)


def test_reference_pieces_that_share_a_node_where_the_line_bends_are_one_line() -> None:
    """Lanelet2 cuts a painted line at a lanelet border where it bends by 17°: one line. Mapped
    pieces with a gap, a node three ways share, or a corner sharper than 45° stay apart."""
    assert len(merge_polylines(_table(_pl(_line(0, 10), 1), _pl(_bent(17.0), 2)), CFG, RDP)) == 1
    gap = _table(_pl(_line(0, 10), 1), _pl(_bent(17.0, gap_m=0.5), 2))
    assert len(merge_polylines(gap, CFG, RDP)) == 2
    corner = _table(_pl(_line(0, 10), 1), _pl(_bent(60.0), 2))
    assert len(merge_polylines(corner, CFG, RDP)) == 2
    three = _table(_pl(_line(0, 10), 1), _pl(_bent(17.0), 2), _pl(_bent(-30.0), 3))
    assert len(merge_polylines(three, CFG, RDP)) == 3
    no_chains = dataclasses.replace(CFG, chain_max_angle_deg=0.0)
    bend = _table(_pl(_line(0, 10), 1), _pl(_bent(17.0), 2))
    assert len(merge_polylines(bend, no_chains, RDP)) == 2


def test_a_lateral_step_at_the_gap_does_not_merge() -> None:
    t = _table(_pl(_line(0, 10), 1), _pl(_line(11, 20, 0.2), 2))
    assert len(merge_polylines(t, CFG, RDP)) == 2


def test_pieces_that_jog_by_a_line_width_are_one_line_unless_their_widths_differ() -> None:
    """A Lanelet2 map continues a thin line 0.12 m aside at a lanelet border (one line width:
    the stripes touch): one line. A thick line continuing a thin one is another marking, and a
    step of two widths is the other line of a double line."""
    jog = _table(_pl(_line(0, 10), 1), _pl(_line(10, 20, 0.12), 2))
    assert len(merge_polylines(jog, CFG, RDP)) == 1
    thick = _table(_pl(_line(0, 10), 1), _pl(_line(10, 20, 0.12), 2, width=0.25))
    assert len(merge_polylines(thick, CFG, RDP)) == 2
    assert len(merge_polylines(thick, dataclasses.replace(CFG, max_width_diff_m=0.0), RDP)) == 1
    step = _table(_pl(_line(0, 10), 1), _pl(_line(10, 20, 0.24), 2))
    assert len(merge_polylines(step, CFG, RDP)) == 2
    overlapping_thick = _table(_pl(_line(0, 20), 1), _pl(_line(5, 17, 0.05), 2, width=0.25))
    assert len(merge_polylines(overlapping_thick, CFG, RDP)) == 2


def test_overlapping_pieces_fuse() -> None:
    # two views of one line, 4 cm apart, overlapping over 10 m (d_PL = 0.04 m), the longer one
    # reversed; a fine RDP tolerance keeps the fused vertices visible
    a = _pl(_line(0, 20, 0.0, n=11), 1, sigma=0.05)
    b = _pl(_line(10, 35, 0.04, n=11)[::-1], 2, sigma=0.05)
    out = merge_polylines(_table(a, b), CFG, 0.001)
    assert len(out) == 1
    xy, cov = out.vertices(0), out.vertex_cov(0)
    assert np.allclose(sorted([xy[0, 0], xy[-1, 0]]), [0.0, 35.0], atol=1e-6)
    assert np.all(np.diff(xy[:, 0]) < 0)  # the longer piece's direction
    on = (xy[:, 0] >= 10.0) & (xy[:, 0] <= 20.0)
    assert on.sum() >= 2
    # equal covariances: the fused line is in the middle, with half the variance
    np.testing.assert_allclose(xy[on, 1], 0.02, atol=1e-9)
    np.testing.assert_allclose(cov[on, 1, 1], 0.5 * SIGMA**2)
    # the overhangs keep their own line and covariance
    np.testing.assert_allclose(xy[xy[:, 0] > 21.0, 1], 0.04)
    np.testing.assert_allclose(xy[xy[:, 0] < 9.0, 1], 0.0)
    np.testing.assert_allclose(cov[~on, 1, 1], SIGMA**2)
    assert out.length[0] == pytest.approx(35.0, abs=0.01)


def test_a_contained_piece_is_absorbed() -> None:
    t = _table(_pl(_line(0, 50), 1), _pl(_line(20, 30, 0.03), 2))
    out = merge_polylines(t, CFG, RDP)
    assert len(out) == 1
    assert out.length[0] == pytest.approx(50.0, abs=0.01)


def test_overlapping_lines_at_an_angle_do_not_fuse() -> None:
    a = _line(0, 20)
    b = _rotated(_line(-10, 10), np.radians(20), (10.0, 0.0))
    assert len(merge_polylines(_table(_pl(a, 1), _pl(b, 2)), CFG, RDP)) == 2


@pytest.mark.parametrize("gap", [0.0, 1.0])
def test_a_90_degree_corner_does_not_merge(gap: float) -> None:
    a = _line(0, 10)
    b = np.column_stack([np.full(6, 10.0 + gap), np.linspace(gap, 10, 6)])
    assert len(merge_polylines(_table(_pl(a, 1), _pl(b, 2)), CFG, RDP)) == 2


def test_a_15_degree_kink_does_not_merge_but_5_degrees_does() -> None:
    """Mapped pieces (their ends 5 cm apart); at a shared node see the chain test."""
    a = _line(0, 10)
    for deg, expected in ((15.0, 2), (5.0, 1)):
        b = _rotated(_line(0.05, 10), np.radians(deg), (10.0, 0.0))
        assert len(merge_polylines(_table(_pl(a, 1), _pl(b, 2)), CFG, RDP)) == expected


def test_a_chain_of_fragments_becomes_one_line() -> None:
    # a curved line cut into 9 pieces with 0.5–2 m gaps, some reversed, shuffled ids
    rng = np.random.default_rng(3)
    s = np.linspace(0.0, 200.0, 801)
    radius = 300.0
    curve = np.column_stack([radius * np.sin(s / radius), radius * (1 - np.cos(s / radius))])
    cuts = np.cumsum(rng.uniform(15.0, 30.0, size=8))
    pieces, start = [], 0.0
    for c in [*cuts.tolist(), 200.0]:
        keep = (s >= start) & (s <= c)
        pieces.append(curve[keep])
        start = c + rng.uniform(0.5, 2.0)
    lms = [
        _pl(p[::-1] if i % 3 == 1 else p, int(lid))
        for i, (p, lid) in enumerate(zip(pieces, rng.permutation(len(pieces)), strict=True))
    ]
    out = merge_polylines(_table(*lms), CFG, RDP)
    assert len(out) == 1
    assert out.length[0] == pytest.approx(200.0, abs=1.0)
    # it still follows the curve
    d = np.min(np.hypot(*(out.vertices(0)[:, None, :] - curve[None]).transpose(2, 0, 1)), axis=1)
    assert d.max() < 0.06


def test_different_subtypes_do_not_merge() -> None:
    a = _pl(_line(0, 10), 1)
    b = dataclasses.replace(_pl(_line(11, 20), 2), subtype="curb")
    assert len(merge_polylines(_table(a, b), CFG, RDP)) == 2


def test_disabled_config_leaves_the_table_unchanged() -> None:
    t = _table(_pl(_line(0, 10), 1), _pl(_line(11, 20), 2))
    out = merge_polylines(t, dataclasses.replace(CFG, enabled=False), RDP)
    assert out is t


def test_other_kinds_are_refused() -> None:
    from lbl.errors import LblError

    with pytest.raises(LblError):
        merge_polylines(LandmarkTable.empty(Kind.DL, Level.MAP), CFG, RDP)


def _random_fragments(rng: np.random.Generator) -> LandmarkTable:
    """Several lines (some double, some parallel lanes 3.5 m apart), each cut into pieces."""
    lms: list[Landmark] = []
    lid = 0
    for k in range(int(rng.integers(1, 4))):
        y0 = 3.5 * k
        offsets = [y0, y0 + 0.24] if rng.random() < 0.5 else [y0]
        for y in offsets:
            x = 0.0
            while x < 80.0:
                seg = float(rng.uniform(5.0, 25.0))
                xy = _line(x, x + seg, y, n=int(rng.integers(2, 8)))
                xy = xy + rng.normal(0.0, 0.005, xy.shape)
                lms.append(_pl(xy[::-1] if rng.random() < 0.5 else xy, lid))
                lid += 1
                x += seg + float(rng.uniform(0.2, 6.0))
    return _table(*lms)


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 2**32 - 1))
def test_merge_is_idempotent_and_keeps_lines_apart(seed: int) -> None:
    t = _random_fragments(np.random.default_rng(seed))
    once = merge_polylines(t, CFG, RDP)
    twice = merge_polylines(once, CFG, RDP)
    assert len(twice) == len(once)
    np.testing.assert_array_equal(twice.xy, once.xy)
    np.testing.assert_array_equal(twice.offsets, once.offsets)
    np.testing.assert_array_equal(twice.ids, once.ids)
    assert len(once) <= len(t)
    # no merged line mixes the two lines of a double line: each stays near one y
    for i in range(len(once)):
        y = once.vertices(i)[:, 1]
        assert y.max() - y.min() < 0.1
    # ids stay unique and come from the input
    assert len(set(once.ids.tolist())) == len(once)
    assert set(once.ids.tolist()) <= set(t.ids.tolist())


def test_empty_and_single_tables_pass_through() -> None:
    e = LandmarkTable.empty(Kind.PL, Level.MAP)
    assert merge_polylines(e, CFG, RDP) is e
    one = _table(_pl(_line(0, 10), 1))
    assert merge_polylines(one, CFG, RDP) is one


def test_short_lines_are_dropped_by_length_along_the_line() -> None:
    """A 3 m "solid line" of one sensor (clutter or a misread dash) does not reach the map; a
    5.5 m line of two segments does, so does a bent line whose chord is shorter than its
    length, and so does a short line that several sensors saw."""
    bent = np.array([[0.0, 50.0], [2.6, 50.0], [2.6, 52.6]])  # 5.2 m along, 3.7 m chord
    t = _table(
        _pl(_line(0, 3, n=2), 1),
        _pl(_line(10, 15.5, n=3), 2),
        _pl(bent, 3),
        _pl(_line(20, 24.9, y=5.0, n=4), 4),
        _pl(_line(30, 33, n=2), 5, sensor="fisheye_front+fisheye_left"),
    )
    kept = drop_short_polylines(t, 5.0)
    assert kept.ids.tolist() == [2, 3, 5]
    assert drop_short_polylines(t, 0.0) is t
    assert drop_short_polylines(t, 100.0).ids.tolist() == [5]


def _points(kind: Kind, rows: list[tuple[object, int, str, float]]) -> LandmarkTable:
    """Rows of (vertices, id, subtype, σ) as a map table; stamps 1 s × id."""
    lms = []
    for xy, lid, subtype, sigma in rows:
        pts = np.asarray(xy, dtype=np.float64)
        cov = np.tile(np.eye(2) * sigma**2, (pts.shape[0], 1, 1))
        lms.append(
            Landmark(
                kind,
                subtype,
                pts,
                cov,
                timestamp_ns=lid * 10**9,
                sensor=f"s{lid}",
                belief=float(lid),
                id=lid,
                level=Level.MAP,
            )
        )
    return LandmarkTable.from_landmarks(kind, lms, level=Level.MAP)


def test_revisits_of_one_landmark_are_fused_and_neighbours_kept() -> None:
    """Three passes over one pole fuse into one (information-weighted, the union of sensors,
    the highest belief); a pole 2 m away and a sign at the same place stay."""
    from lbl.config import AssociationConfig

    t = _points(
        Kind.PO,
        [([[0.0, 0.0]], 1, "pole", 0.02), ([[0.1, 0.0]], 2, "pole", 0.02),
         ([[0.05, 0.2]], 3, "pole", 0.04), ([[2.0, 0.0]], 4, "pole", 0.02),
         ([[0.0, 0.05]], 5, "sign", 0.02)],
    )  # fmt: skip
    out, groups = merge_revisits(t, AssociationConfig())
    assert sorted(out.ids.tolist()) == [1, 4, 5]
    assert sorted(g.tolist() for g in groups) == [[0, 1, 2], [3], [4]]
    i = out.ids.tolist().index(1)
    w = np.array([1 / 0.02**2, 1 / 0.02**2, 1 / 0.04**2])
    expect = (w[:, None] * np.array([[0.0, 0.0], [0.1, 0.0], [0.05, 0.2]])).sum(0) / w.sum()
    np.testing.assert_allclose(out.xy[out.offsets[i]], expect, atol=1e-9)
    np.testing.assert_allclose(out.cov[out.offsets[i]], np.eye(2) / w.sum(), atol=1e-12)
    assert set(str(out.sensor[i]).split("+")) == {"s1", "s2", "s3"} and out.belief[i] == 3.0


def test_a_dash_seen_the_other_way_is_fused_end_to_end() -> None:
    from lbl.config import AssociationConfig

    t = _points(
        Kind.DL,
        [([[0.0, 0.0], [3.0, 0.0]], 1, "dashed", 0.03),
         ([[3.04, 0.02], [0.04, 0.02]], 2, "dashed", 0.03),
         ([[9.0, 0.0], [12.0, 0.0]], 3, "dashed", 0.03)],
    )  # fmt: skip
    out, groups = merge_revisits(t, AssociationConfig())
    assert out.ids.tolist() == [1, 3] and [g.tolist() for g in groups] == [[0, 1], [2]]
    np.testing.assert_allclose(out.xy[:2], [[0.02, 0.01], [3.02, 0.01]], atol=1e-9)
    np.testing.assert_allclose(out.length[0], 3.0, atol=1e-9)
    assert merge_revisits(out, AssociationConfig())[0].ids.tolist() == [1, 3]  # idempotent


def _laps(n: int) -> tuple[MotionBuffer, float]:
    """A car driving ``n`` laps of a circle (radius 50 m, 10 m/s) counter-clockwise, 10 Hz;
    and the lap time, seconds."""
    lap_s = 2 * np.pi * 50.0 / 10.0
    t = np.arange(0.0, n * lap_s, 0.1)
    a = t * 10.0 / 50.0
    poses = np.column_stack([50 * np.cos(a), 50 * np.sin(a), a + np.pi / 2])
    return MotionBuffer((t * 1e9).astype(np.int64), poses, frame="enu"), lap_s


def _pass_config(fov: list[list[float]]) -> VehicleConfig:
    """The bundled vehicle with only its lidar (PO, DL), its FOV replaced."""
    from formats.vehicle_config import default_vehicle_config

    cfg = default_vehicle_config()
    lidar = next(s for s in cfg.sensors if s.name == "lidar")
    one = dataclasses.replace(lidar, fov_vrf=np.array(fov, dtype=np.float64), enabled=True)
    return dataclasses.replace(cfg, sensors=(one,))


FOV_AHEAD = [[0.0, -5.0], [20.0, -5.0], [20.0, 5.0], [0.0, 5.0]]


def test_fov_visits_count_the_passes_of_a_car() -> None:
    traj, lap_s = _laps(3)
    # a point on the circle comes into the FOV ahead once per lap; one far away never
    xy = np.array([[0.0, 50.0], [500.0, 0.0]])
    v = fov_visits(xy, traj, [np.array(FOV_AHEAD)], gap_s=10.0, min_in_fov_s=1.0)
    assert v.count().tolist() == [3, 0]
    starts = v.span_ns[:, 0] * 1e-9
    np.testing.assert_allclose(np.diff(starts), lap_s, atol=0.2)
    # the point is ahead for the 20 m before the car reaches it: 2 s at 10 m/s
    np.testing.assert_allclose((v.span_ns[:, 1] - v.span_ns[:, 0]) * 1e-9, 2.0, atol=0.25)
    # visits shorter than min_in_fov_s are not counted
    assert fov_visits(xy, traj, [np.array(FOV_AHEAD)], min_in_fov_s=3.0).count().tolist() == [0, 0]


def test_a_landmark_confirmed_on_one_of_three_passes_is_not_written() -> None:
    traj, lap_s = _laps(3)
    cfg = _pass_config(FOV_AHEAD)
    t = _points(Kind.PO, [([[0.0, 50.0]], 1, "pole", 0.02), ([[-50.0, 0.0]], 2, "pole", 0.02),
                          ([[0.0, -50.0]], 3, "pole", 0.02)])  # fmt: skip
    reach = [0.25 * lap_s, 0.5 * lap_s, 0.75 * lap_s]  # the car reaches row i at reach[i] + k laps

    def ns(row: int, laps: list[int]) -> IntArray:
        """Confirmation stamps of row ``row`` half a second before the car passes it on ``laps``."""
        return np.array([(reach[row] + k * lap_s - 0.5) * 1e9 for k in laps], dtype=np.int64)

    stamps = [ns(0, [1]), ns(1, [0, 2]), ns(2, [0, 1, 2])]
    out = check_passes(t, stamps, traj, cfg)
    assert out.ids.tolist() == [2, 3]
    # two passes only: nothing is judged; the check off: nothing is dropped
    traj2, _ = _laps(2)
    assert check_passes(t, [ns(0, [1]), ns(1, [0]), ns(2, [1])], traj2, cfg) is t
    off = dataclasses.replace(
        cfg, tfm=dataclasses.replace(cfg.tfm, pass_check=dataclasses.replace(
            cfg.tfm.pass_check, enabled=False))
    )  # fmt: skip
    assert check_passes(t, stamps, traj, off) is t


def test_a_short_line_confirmed_on_one_of_three_passes_is_not_written() -> None:
    """The PL pass check after the fragment merge: a 6 m ghost line confirmed on one lap of
    three is dropped; a real 8 m line mapped on two laps (two tracks, merged) stays; a 40 m line
    is not judged (a pass of its middle does not say when its tracks peaked)."""
    from formats.vehicle_config import default_vehicle_config
    from lbl.mapping import manage_map

    traj, lap_s = _laps(3)
    cfg = _pass_config(FOV_AHEAD)
    fisheye = next(
        s for s in default_vehicle_config().sensors if s.name == "fisheye_front"
    )  # observes PL
    cfg = dataclasses.replace(
        cfg, sensors=(dataclasses.replace(fisheye, fov_vrf=np.array(FOV_AHEAD), enabled=True),)
    )

    def arc(deg: float, length_m: float, offset_m: float = 0.0) -> np.ndarray:
        """Vertices along the circle (radius 50 m) centred at ``deg``, 0.3 m inside it."""
        a = np.radians(deg) + np.linspace(-0.5, 0.5, 6) * length_m / 50.0 + offset_m / 50.0
        return np.column_stack([49.7 * np.cos(a), 49.7 * np.sin(a)])

    def stamp(deg: float, lap: int) -> int:
        """Half a second before the car reaches ``deg`` on lap ``lap``."""
        return int(((deg / 360.0 + lap) * lap_s - 0.5) * 1e9)

    def line(xy: np.ndarray, lid: int, deg: float, lap: int) -> Landmark:
        return dataclasses.replace(
            _pl(xy, lid, sensor="fisheye_front"), timestamp_ns=stamp(deg, lap)
        )

    placed = {
        Kind.PO: LandmarkTable.empty(Kind.PO, Level.MAP),
        Kind.DL: LandmarkTable.empty(Kind.DL, Level.MAP),
        Kind.PL: _table(
            line(arc(90.0, 6.0), 1, 90.0, 1),  # ghost: one lap of three
            line(arc(180.0, 8.0), 2, 180.0, 0),  # real: laps 0 and 2, overlapping tracks
            line(arc(180.0, 6.0, 1.0), 3, 180.0, 2),
            line(arc(270.0, 40.0), 4, 270.0, 1),  # long: one lap, not judged
        ),
    }
    tables, counts = manage_map(placed, traj, cfg)
    assert sorted(tables[Kind.PL].ids.tolist()) == [2, 4]
    assert counts["PL fragments merged"] == {"PL": 3} and counts["PL pass check"] == {"PL": 2}
    short = dataclasses.replace(cfg.tfm.pass_check, pl_max_length_m=0.0)
    off = dataclasses.replace(cfg, tfm=dataclasses.replace(cfg.tfm, pass_check=short))
    assert sorted(manage_map(placed, traj, off)[0][Kind.PL].ids.tolist()) == [1, 2, 4]


def test_a_map_placed_by_gnss_says_how_well_it_is_placed() -> None:
    """The fixes' error is the error every landmark in view at once shares: a GNSS-placed
    map carries the receiver's σ (the median reported, else the localiser's default), a
    reference-placed one none."""
    from lbl.drive import GnssTrack
    from lbl.mapping import MotionSource, build_map, gnss_sigma
    from lbl.plm import PlmOptions
    from tests.lbl import tfm_scenarios as sc

    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    poles = [Landmark(Kind.PO, "pole", np.array([[20.0 + 10 * i, 3.0]])) for i in range(3)]
    drive = sc.Scenario(poles, duration=4.0).drive(cfg)
    by_gnss = build_map(drive, cfg, source=MotionSource.GNSS, frame=sc.FRAME).map
    assert by_gnss.metadata.registration_sigma_m == PlmOptions().gnss_sigma_m  # none reported
    assert build_map(drive, cfg, frame=sc.FRAME).map.metadata.registration_sigma_m == 0.0
    g = drive.gnss
    reported = GnssTrack.build(
        g.t_ns, g.lonlat_wgs84, sigma_m=np.where(np.arange(len(g.t_ns)) % 3, 0.8, np.nan)
    )
    assert gnss_sigma(reported) == 0.8
