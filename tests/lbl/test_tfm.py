"""The Tracking & Fusion Model (spec §6) on hand-made drives."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from lbl.config import CovarianceMode, FovRule, GateType, KindConfig, VehicleConfig
from lbl.drive import Drive
from lbl.frames import se2_apply, se2_apply_inverse, se2_compose, se2_inverse
from lbl.landmarks import Kind, Landmark, LandmarkMap
from lbl.mapping import MotionSource, build_map, motion_buffers
from lbl.sml import prepare_cycles
from lbl.tfm import TrackingModel
from tests.lbl import tfm_scenarios as sc

POLE = Landmark(Kind.PO, "pole", np.array([[50.0, 2.0]], dtype=float))
DASH = Landmark(Kind.DL, "dashed", np.array([[60.0, -1.5], [63.0, -1.5]], dtype=float))
SOLID = Landmark(Kind.PL, "solid", np.array([[30.0, 3.0], [90.0, 3.0]], dtype=float))


def _map(scenario: sc.Scenario, cfg: object) -> object:
    return build_map(scenario.drive(cfg), cfg, frame=sc.FRAME)  # type: ignore[arg-type]


def test_static_world_is_mapped_once_per_landmark() -> None:
    cfg = sc.config(sc.sensor("lidar", [Kind.PO, Kind.DL, Kind.PL]))
    res = build_map(sc.Scenario([POLE, DASH, SOLID], noise_m=0.02).drive(cfg), cfg, frame=sc.FRAME)
    m = res.map
    assert m.counts() == {"PO": 1, "DL": 1, "PL": 1}
    assert np.allclose(m[Kind.PO].xy[0], [50.0, 2.0], atol=0.05)
    ends = m[Kind.DL].ends[0]
    assert np.allclose(np.sort(ends[:, 0]), [60.0, 63.0], atol=0.1)
    assert m[Kind.PO].belief[0] >= 4.59


def test_polyline_track_keeps_overhangs_and_covers_the_line() -> None:
    cfg = sc.config(sc.sensor("lidar", [Kind.PL]))
    res = build_map(sc.Scenario([SOLID], noise_m=0.01).drive(cfg), cfg, frame=sc.FRAME)
    pl = res.map[Kind.PL]
    assert len(pl) == 1
    xs = pl.vertices(0)[:, 0]
    # the car reaches x = 80 at t = 8 s; the FOV reaches 20 m further: the whole line is seen
    assert xs.min() == pytest.approx(30.0, abs=0.3)
    assert xs.max() == pytest.approx(90.0, abs=0.3)
    assert np.allclose(pl.vertices(0)[:, 1], 3.0, atol=0.05)


def test_polyline_that_only_touches_a_track_end_is_not_fused_into_it() -> None:
    # a solid line that ends at x = 45; at t = 3 s (car at 30 m) the line is not reported and a
    # clutter line leaves its end at an angle (a crossing line, clutter at a junction): their
    # overlap passes the area gate (d_PL 0.09 m), but the clutter's 2.7 m overhang turns 37° away
    # from the line, so it must not become a hook of the line
    cfg = sc.config(sc.sensor("lidar", [Kind.PL]))
    line = Landmark(Kind.PL, "solid", np.array([[30.0, 3.0], [45.0, 3.0]], dtype=float))
    hook = np.array([[13.0, 3.0], [14.5, 3.1], [17.0, 4.9]])
    scen = sc.Scenario(
        [line],
        noise_m=0.01,
        clutter=[("lidar", 3.0, hook)],
        visible=lambda _s, _i, t: abs(t - 3.0) > 0.02,
    )
    res = build_map(scen.drive(cfg), cfg, frame=sc.FRAME)
    pl = res.map[Kind.PL]
    assert len(pl) == 1
    assert res.stats.created["PL"] == 2  # the clutter became a track of its own (and died)
    assert pl.vertices(0)[:, 1].max() < 3.1
    assert pl.vertices(0)[:, 0].max() == pytest.approx(45.0, abs=0.3)


def test_polyline_pieces_of_adjacent_fovs_continue_one_track() -> None:
    # two sensors whose FOVs overlap by 1 m (a front and a side fisheye): each reports its
    # piece of the solid line, which overlaps the other's by 1 m only and continues it
    near = sc.sensor("near", [Kind.PL], [[0.0, -5.0], [11.0, -5.0], [11.0, 5.0], [0.0, 5.0]])
    far = sc.sensor(
        "far", [Kind.PL], [[10.0, -5.0], [20.0, -5.0], [20.0, 5.0], [10.0, 5.0]], sensor_id=1
    )
    cfg = sc.config(near, far)
    res = build_map(sc.Scenario([SOLID], noise_m=0.01).drive(cfg), cfg, frame=sc.FRAME)
    assert res.stats.created["PL"] == 1
    assert len(res.map[Kind.PL]) == 1
    assert res.map[Kind.PL].sensor[0] == "far+near"


def test_thin_line_is_not_continued_by_a_thick_one_under_the_width_gate() -> None:
    # a thin lane border (0.12 m) that a thick carriageway edge (0.25 m) continues, side by
    # side for 2 m, 0.2 m aside; the car sees the thin line until t = 4.5 s, the thick one
    # after: d_PL (0.2 m on the overlap) lets the thick pieces continue the thin line's track,
    # the width gate does not (and the MML does not join the two either)
    thin = Landmark(Kind.PL, "solid", np.array([[30.0, 3.0], [60.0, 3.0]]), width=0.12)
    thick = Landmark(Kind.PL, "solid", np.array([[58.0, 3.2], [90.0, 3.2]]), width=0.25)
    cfg = sc.config(sc.sensor("lidar", [Kind.PL]))
    scen = sc.Scenario([thin, thick], noise_m=0.01, visible=lambda _s, i, t: (t < 4.5) == (i == 0))
    for gate in (0.08, 0.0):
        merge = replace(cfg.tfm.pl_merge, max_width_diff_m=gate)
        c = replace(
            cfg,
            association=replace(cfg.association, pl_width_gate_m=gate),
            tfm=replace(cfg.tfm, pl_merge=merge),
        )
        pl = build_map(scen.drive(c), c, frame=sc.FRAME).map[Kind.PL]
        if gate:
            assert sorted(np.round(pl.width, 2).tolist()) == [0.12, 0.25]
            assert sorted(np.round(pl.geometric_length()).tolist()) == [30.0, 32.0]
        else:  # one line of both widths
            assert len(pl) == 1 and 0.13 < pl.width[0] < 0.24


def test_landmark_seen_by_two_sensors_becomes_one_track() -> None:
    a = sc.sensor("a", [Kind.PO], sensor_id=0)
    b = sc.sensor("b", [Kind.PO], sensor_id=1, rate_hz=30.0)
    cfg = sc.config(a, b)
    res = build_map(sc.Scenario([POLE], noise_m=0.02).drive(cfg), cfg, frame=sc.FRAME)
    assert res.map.counts()["PO"] == 1
    assert res.map[Kind.PO].sensor[0] == "a+b"
    assert res.stats.created["PO"] == 1


def test_clutter_that_never_repeats_is_deleted_and_never_mapped() -> None:
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    ghost = np.array([[8.0, -2.0]])  # in VRF: 8 m ahead at t = 2 s
    scen = sc.Scenario([POLE], clutter=[("lidar", 2.0, ghost)])
    res = build_map(scen.drive(cfg), cfg, frame=sc.FRAME)
    assert res.stats.created["PO"] == 2
    assert res.stats.deleted_tentative.get("PO", 0) == 1
    assert res.map.counts()["PO"] == 1
    assert np.allclose(res.map[Kind.PO].xy[0], [50.0, 2.0], atol=0.05)


def test_confirmed_track_whose_llr_falls_reaches_the_map_with_peak_values() -> None:
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    # the pole is reported until t = 3.4 s (car at 34 m, pole 16 m ahead), then no more
    scen = sc.Scenario([POLE], noise_m=0.02, visible=lambda s, i, t: t < 3.4)
    drive = scen.drive(cfg)
    res = build_map(drive, cfg, frame=sc.FRAME)
    assert res.stats.deleted_confirmed.get("PO", 0) == 1
    assert res.map.counts()["PO"] == 1
    ft = res.finished[0]
    assert ft.belief == pytest.approx(cfg.sprt.llr_max)  # the peak, not the final LLR
    assert ft.t_ns < 3.4e9 + 1e9
    assert res.map[Kind.PO].belief[0] == pytest.approx(cfg.sprt.llr_max)


def test_outputs_in_vrf_follow_the_motion_step() -> None:
    """p_τ = T_τ⁻¹ · T_{τ−1} · p_{τ−1} (spec §2): tracks seen from two vehicle poses."""
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    drive = sc.Scenario([POLE], speed=5.0).drive(cfg)
    tracking, _ = motion_buffers(drive, MotionSource.REFERENCE, sc.FRAME)
    tfm = TrackingModel(cfg, prepare_cycles(drive.detections, cfg), tracking)
    t1, t2 = int(1e9) + int(6.2e9), int(1e9) + int(6.9e9)
    tfm.run_until(t1)
    p1 = tfm.tracks_vrf(t1)[Kind.PO].xy[0]
    tfm.run_until(t2)
    p2 = tfm.tracks_vrf(t2)[Kind.PO].xy[0]
    a, b = tracking.pose_at(np.array([t1, t2]))
    moved = se2_apply(se2_compose(se2_inverse(b), a), p1)
    assert np.allclose(moved, p2, atol=0.05)
    assert np.allclose(se2_apply_inverse(b, se2_apply(a, p1)), moved)


def test_horizon_removes_tracks_behind_the_car() -> None:
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    drive = sc.Scenario([POLE], duration=8.0).drive(cfg)
    tracking, _ = motion_buffers(drive, MotionSource.REFERENCE, sc.FRAME)
    tfm = TrackingModel(cfg, prepare_cycles(drive.detections, cfg), tracking)
    tfm.run_until(int(1e9) + int(5.0e9))
    assert tfm.track_count(Kind.PO) == 1
    tfm.run_until(int(1e9) + int(7.9e9))  # car at 79 m: the pole is 29 m behind
    assert tfm.track_count(Kind.PO) == 0
    assert len(tfm.finished) == 1


def _world_cfg(**sprt_bins: object) -> VehicleConfig:
    """One lidar seeing all kinds; ``sprt_bins`` are SprtParams fields for every kind."""
    s = sc.sensor("lidar", [Kind.PO, Kind.DL, Kind.PL])
    kinds = {
        k: KindConfig(k, replace(c.sprt, **sprt_bins))  # type: ignore[arg-type]
        for k, c in s.kinds.items()
    }
    return sc.config(replace(s, kinds=kinds))


def _same_map(a: LandmarkMap, b: LandmarkMap) -> bool:
    return all(
        np.array_equal(a[k].xy, b[k].xy)
        and np.array_equal(a[k].cov, b[k].cov)
        and np.array_equal(a[k].belief, b[k].belief)
        for k in Kind
    )


WORLD = sc.Scenario(
    [POLE, DASH, SOLID],
    noise_m=0.03,
    clutter=[("lidar", 2.0, np.array([[8.0, -2.0]])), ("lidar", 3.0, np.array([[9.0, 4.0]]))],
)


def test_per_track_sprt_rates_equal_to_the_constants_give_the_same_map() -> None:
    # distance-dependent rates take the cycle kernels' two-call path with per-track rates;
    # with every bin at the constant value the map must be bitwise the constant rates' map
    cfg = _world_cfg()
    p = cfg.sensors[0].kinds[Kind.PO].sprt
    binned = _world_cfg(
        distance_bins_m=(0.0, 10.0, 20.0, 40.0),
        p_d_bins=(p.p_d,) * 3,
        beta_nt_bins=(p.beta_nt,) * 3,
        beta_fa_bins=(p.beta_fa,) * 3,
    )
    binned = replace(binned, sprt=replace(binned.sprt, distance_dependent=True))
    plain = build_map(WORLD.drive(cfg), cfg, frame=sc.FRAME)
    per_track = build_map(WORLD.drive(binned), binned, frame=sc.FRAME)
    assert plain.map.counts() == {"PO": 1, "DL": 1, "PL": 1}
    assert _same_map(plain.map, per_track.map)
    # and lower detection rates far ahead do change the LLRs on the way
    low = replace(binned, sensors=(
        replace(binned.sensors[0], kinds={
            k: KindConfig(k, replace(c.sprt, p_d_bins=(p.p_d, p.p_d, 0.3)))
            for k, c in binned.sensors[0].kinds.items()
        }),
    ))  # fmt: skip
    assert not np.array_equal(_llr_history(cfg), _llr_history(low))
    assert np.array_equal(_llr_history(cfg), _llr_history(binned))


def _llr_history(cfg: VehicleConfig) -> np.ndarray:
    drive = WORLD.drive(cfg)
    tracking, _ = motion_buffers(drive, MotionSource.REFERENCE, sc.FRAME)
    tfm = TrackingModel(cfg, prepare_cycles(drive.detections, cfg), tracking, llr_sample_every=1)
    tfm.run()
    return tfm.llr_history().llr


def test_optimal_association_maps_an_unambiguous_world_as_greedy_does() -> None:
    cfg = _world_cfg()
    optimal = replace(cfg, association=replace(cfg.association, optimal=True))
    greedy = build_map(WORLD.drive(cfg), cfg, frame=sc.FRAME)
    opt = build_map(WORLD.drive(optimal), optimal, frame=sc.FRAME)
    assert greedy.stats.created == opt.stats.created
    assert _same_map(greedy.map, opt.map)


@pytest.mark.parametrize(
    "change",
    [
        {"association": {"gate": GateType.RECTANGULAR}},
        {"association": {"covariance": CovarianceMode.TRACK}},
        {"tfm": {"miss_rule": FovRule.ANY}},
    ],
)
def test_tracker_options_still_map_the_static_world(change: dict[str, dict[str, object]]) -> None:
    cfg = _world_cfg()
    for part, fields in change.items():
        cfg = replace(cfg, **{part: replace(getattr(cfg, part), **fields)})
    res = build_map(WORLD.drive(cfg), cfg, frame=sc.FRAME)
    assert res.map.counts() == {"PO": 1, "DL": 1, "PL": 1}
    assert np.allclose(res.map[Kind.PO].xy[0], [50.0, 2.0], atol=0.1)
    assert res.stats.deleted_tentative.get("PO", 0) >= 2  # the two clutter poles


def test_precomputed_windows_and_observed_arrays_match_their_references() -> None:
    """The near-FOV window of every cycle is the bounding box of the sensor's FOV placed with
    the cycle's pose by :func:`lbl.frames.se2_apply`, grown by the margin (to the bit);
    ``observed_vrf`` equals ``tracks_vrf`` restricted to the belief threshold."""
    from lbl.tfm import NEAR_MARGIN_M

    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    drive = sc.Scenario([POLE], speed=5.0).drive(cfg)
    tracking, _ = motion_buffers(drive, MotionSource.REFERENCE, sc.FRAME)
    cycles = prepare_cycles(drive.detections, cfg)
    tfm = TrackingModel(cfg, cycles, tracking)
    poses = tracking.pose_at(cycles.t_meas_ns)
    for c in range(0, len(cycles), 7):
        fov_f = se2_apply(poses[c], cycles.sensors[int(cycles.sensor[c])].fov_vrf)
        assert np.array_equal(tfm._win_lo[c], fov_f.min(axis=0) - NEAR_MARGIN_M)
        assert np.array_equal(tfm._win_hi[c], fov_f.max(axis=0) + NEAR_MARGIN_M)
    t = int(1e9) + int(6.2e9)
    tfm.run_until(t)
    table = tfm.tracks_vrf(t)[Kind.PO]
    assert len(table) > 0
    for threshold in (-np.inf, float(np.median(table.belief)), np.inf):
        arrays = tfm.observed_vrf(t, threshold)[Kind.PO]
        keep = table.belief >= threshold
        assert np.array_equal(arrays.xy, table.xy[keep])
        assert np.array_equal(arrays.cov, table.cov[keep])
        assert np.array_equal(arrays.belief, table.belief[keep])


def _busy_world() -> tuple[VehicleConfig, Drive]:
    """Two sensors over a 150 m street of poles, dashes and solid lines, with noise, clutter
    and landmarks that stop being reported: tracks are created, confirmed, deleted as
    tentative and as confirmed, and dropped behind the horizon."""
    lidar = sc.sensor("lidar", [Kind.PO, Kind.DL, Kind.PL], rate_hz=10.0)
    camera = sc.sensor(
        "camera", [Kind.PL, Kind.DL], [[2.0, -6.0], [25.0, -8.0], [25.0, 8.0], [2.0, 6.0]],
        sensor_id=1, rate_hz=30.0,
    )  # fmt: skip
    world = [Landmark(Kind.PO, "pole", np.array([[x, 4.0 * (-1) ** i]])) for i, x in
             enumerate(np.arange(20.0, 160.0, 13.0))]  # fmt: skip
    world += [Landmark(Kind.DL, "dashed", np.array([[x, -1.5], [x + 3.0, -1.5]]))
              for x in np.arange(10.0, 160.0, 9.0)]  # fmt: skip
    world += [Landmark(Kind.PL, "solid", np.array([[0.0, 3.0], [80.0, 3.1], [170.0, 2.9]])),
              Landmark(Kind.PL, "solid", np.array([[40.0, -4.0], [120.0, -4.0]]))]  # fmt: skip
    clutter = [("lidar", t, np.array([[9.0, 3.0 - t]])) for t in (1.0, 2.5, 6.0, 9.5)]
    clutter += [("camera", 4.0, np.array([[8.0, 1.0], [12.0, 2.5]]))]
    scen = sc.Scenario(
        world, speed=10.0, duration=15.0, noise_m=0.04, clutter=clutter, seed=3,
        visible=lambda s, i, t: not (i % 3 == 0 and 5.0 < t < 9.0),
    )  # fmt: skip
    return sc.config(lidar, camera), scen.drive(sc.config(lidar, camera))


@pytest.mark.parametrize("chunk", [4096, 5])
def test_compiled_cycle_loop_equals_the_per_cycle_path(
    chunk: int, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The compiled cycle loop (``lbl.kernels.run_cycles``) leaves every track, finished track,
    count and LLR history as the per-cycle calls do, to the bit, at uneven stops and across
    its chunks."""
    import lbl.tfm

    monkeypatch.setattr(lbl.tfm, "LOOP_CHUNK", chunk)
    cfg, drive = _busy_world()
    tracking, _ = motion_buffers(drive, MotionSource.REFERENCE, sc.FRAME)
    cycles = prepare_cycles(drive.detections, cfg)
    fast, slow = (TrackingModel(cfg, cycles, tracking, llr_sample_every=3) for _ in range(2))
    assert fast._loop is not None
    slow._loop = None
    for t in np.arange(int(1e9), int(17e9), int(0.37e9)):
        fast.run_until(int(t))
        slow.run_until(int(t))
        for kind in Kind:
            a, b = fast.tracks[kind], slow.tracks[kind]
            for name in a.__slots__:
                assert np.array_equal(getattr(a, name), getattr(b, name), equal_nan=True), name
    assert (fast.time_ns, fast._s_pruned, fast._next_id) == (slow.time_ns, slow._s_pruned,
                                                            slow._next_id)  # fmt: skip
    assert fast.stats == slow.stats
    ha, hb = fast.llr_history(), slow.llr_history()
    assert ha.t_ns.size > 100
    for name in ("t_ns", "track_id", "llr", "kind"):
        assert np.array_equal(getattr(ha, name), getattr(hb, name))
    s = slow.stats
    assert s.deleted_confirmed and s.deleted_tentative and sum(s.confirmed.values()) > 10
    assert len(fast.finished) == len(slow.finished) > sum(s.deleted_confirmed.values())
    for fa, fb in zip(fast.finished, slow.finished, strict=True):
        assert np.array_equal(fa.xy_f, fb.xy_f) and np.array_equal(fa.cov_f, fb.cov_f)
        assert (fa.id, fa.kind, fa.belief, fa.t_ns, fa.sensors, fa.hits) == (
            fb.id, fb.kind, fb.belief, fb.t_ns, fb.sensors, fb.hits)  # fmt: skip


def test_compiled_cycle_loop_is_left_to_the_optimal_association() -> None:
    cfg, drive = _busy_world()
    cfg = replace(cfg, association=replace(cfg.association, optimal=True))
    tracking, _ = motion_buffers(drive, MotionSource.REFERENCE, sc.FRAME)
    tfm = TrackingModel(cfg, prepare_cycles(drive.detections, cfg), tracking)
    assert tfm._loop is None
