"""lbl.fleet: drive maps aligned and fused, with their evidence across drives."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from lbl.errors import InputError
from lbl.fleet import (
    EVIDENCE_COLUMNS,
    DriveMap,
    FleetConfig,
    confirm_time_s,
    consensus_sigma,
    fuse_drive_maps,
)
from lbl.frames import FloatArray
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.motion import MotionBuffer
from tests.lbl import tfm_scenarios as sc

CFG = sc.config(
    sc.sensor("lidar", [Kind.PO, Kind.DL], fov=[[-20, -8], [20, -8], [20, 8], [-20, 8]])
)
META = MapMetadata(lon0_deg=8.4, lat0_deg=49.0)


def _world(rng: np.random.Generator) -> tuple[FloatArray, FloatArray]:
    """Poles beside a 400 m road along +x and dashes on its centre line (period 9 m)."""
    poles = np.column_stack([np.sort(rng.uniform(0, 400, 40)), rng.choice([-4.0, 4.0], 40)])
    starts = np.arange(0.0, 400.0, 9.0)
    dashes = np.stack([np.column_stack([starts, np.zeros_like(starts)]),
                       np.column_stack([starts + 3.0, np.zeros_like(starts)])], axis=1)  # fmt: skip
    return poles, dashes


def _drive_map(
    poles: FloatArray,
    dashes: FloatArray,
    *,
    rng: np.random.Generator,
    shift: tuple[float, float, float] = (0.0, 0.0, 0.0),
    extra_poles: FloatArray | None = None,
    t0: int = 0,
) -> DriveMap:
    """A drive map: the world moved by ``shift`` (dx, dy, dψ about the origin), 3 cm noise."""
    c, s = math.cos(shift[2]), math.sin(shift[2])

    def moved(xy: FloatArray) -> FloatArray:
        return np.column_stack([c * xy[:, 0] - s * xy[:, 1] + shift[0],
                                s * xy[:, 0] + c * xy[:, 1] + shift[1]])  # fmt: skip

    pts = poles if extra_poles is None else np.concatenate([poles, extra_poles])
    cov = np.diag([0.03**2, 0.03**2])
    po = [
        Landmark(Kind.PO, "pole", moved(p[None]) + rng.normal(0, 0.03, (1, 2)), cov=cov[None],
                 timestamp_ns=t0 + int(p[0] * 1e8), id=i + 1, level=Level.MAP)
        for i, p in enumerate(pts)
    ]  # fmt: skip
    dl = [
        Landmark(Kind.DL, "dashed", moved(d) + rng.normal(0, 0.03, (2, 2)),
                 cov=np.stack([cov, cov]), timestamp_ns=t0 + int(d[0, 0] * 1e8), id=i + 1,
                 level=Level.MAP)
        for i, d in enumerate(dashes)
    ]  # fmt: skip
    tables = {
        Kind.PO: LandmarkTable.from_landmarks(Kind.PO, po, level=Level.MAP),
        Kind.DL: LandmarkTable.from_landmarks(Kind.DL, dl, level=Level.MAP),
    }
    t = np.arange(0, 41_000_000_000, 100_000_000, dtype=np.int64)
    x = np.linspace(-10.0, 410.0, t.size)
    traj = MotionBuffer(t + t0, np.column_stack([x, np.zeros_like(x), np.zeros_like(x)]), "enu")
    return DriveMap(f"d{t0}", LandmarkMap(tables, META), traj)


def test_the_offsets_between_drives_are_found_and_removed() -> None:
    rng = np.random.default_rng(1)
    poles, dashes = _world(rng)
    shifts = [(1.2, -0.8, math.radians(0.3)), (0.0, 0.0, 0.0), (-0.9, 0.6, math.radians(-0.2))]
    maps = [_drive_map(poles, dashes, rng=rng, shift=s) for s in shifts]
    res = fuse_drive_maps(maps, CFG)
    # every drive moved back onto the others: the relative offsets are the shifts', negated
    fused_po = res.map[Kind.PO].anchor
    assert len(res.map[Kind.PO]) == len(poles) and len(res.map[Kind.DL]) == len(dashes)

    def moved(s: tuple[float, float, float]) -> FloatArray:
        c, si = math.cos(s[2]), math.sin(s[2])
        return np.column_stack([c * poles[:, 0] - si * poles[:, 1] + s[0],
                                si * poles[:, 0] + c * poles[:, 1] + s[1]])  # fmt: skip

    together = np.mean([moved(s) for s in shifts], axis=0)  # where the drives say, on average
    err = np.hypot(*(fused_po[np.argsort(fused_po[:, 0])] - together).T)
    assert np.max(err) < 0.1
    assert np.all(res.pairs >= 80)
    assert np.all(res.placement_sigma_m < 0.05)
    for t in res.map.tables.values():
        if len(t):
            assert set(EVIDENCE_COLUMNS) <= set(t.extra)


def test_the_fused_map_says_where_the_drives_together_put_it() -> None:
    """Drives placed with metre errors: their mean, the fused map, is off by about σ/√n for
    every landmark at once; the map's registration σ says so (the per-drive covariances
    cannot), and the landmarks' covariances keep their errors against one another."""
    rng = np.random.default_rng(4)
    poles, dashes = _world(rng)
    offsets = rng.normal(0.0, 1.0, (8, 2))
    maps = [_drive_map(poles, dashes, rng=rng, shift=(dx, dy, 0.0)) for dx, dy in offsets]
    res = fuse_drive_maps(maps, CFG)
    spread = offsets - offsets.mean(axis=0)  # each drive against the mean of all
    n = len(maps)  # the spread about the mean of n: n − 1 degrees of freedom
    expected = math.sqrt(float(np.sum(np.square(spread))) / 2 / (n - 1) / n)
    common = consensus_sigma(res.alignments)
    assert common == pytest.approx(expected, rel=0.05)
    assert consensus_sigma(res.alignments[:1]) == 0.0
    po = res.map[Kind.PO]
    sd = np.sqrt(po.cov[:, 0, 0])
    assert np.all(sd < 0.03) and common > 0.2
    assert res.map.metadata.registration_sigma_m == common
    # the map is where the drives say on average: off the truth by their mean error, as one
    near = poles[np.argmin(np.linalg.norm(po.anchor[:, None] - poles[None], axis=2), axis=1)]
    err = po.anchor - near
    assert np.all(np.abs(err.mean(axis=0) - offsets.mean(axis=0)) < 0.05)


def test_a_few_wrong_landmarks_do_not_pull_the_alignment() -> None:
    rng = np.random.default_rng(2)
    poles, dashes = _world(rng)
    junk = np.column_stack([rng.uniform(0, 400, 6), rng.uniform(-5, 5, 6)])
    a = _drive_map(poles, dashes, rng=rng)
    b = _drive_map(poles, dashes, rng=rng, shift=(0.7, 0.4, 0.0), extra_poles=junk)
    res = fuse_drive_maps([a, b], CFG)
    rel = res.alignments[1].mean_shift_m - res.alignments[0].mean_shift_m
    assert np.allclose(rel, [-0.7, -0.4], atol=0.02)


def test_evidence_counts_and_the_pass_belief_drops_a_ghost() -> None:
    rng = np.random.default_rng(3)
    poles, dashes = _world(rng)
    ghost = np.array([[200.0, 6.0]])
    maps = [_drive_map(poles, dashes, rng=rng, extra_poles=ghost if i == 0 else None, t0=i)
            for i in range(5)]  # fmt: skip
    cfg = FleetConfig()
    # one hit and four misses reach the deletion threshold; three would not
    assert cfg.hit + 4 * cfg.miss < CFG.sprt.threshold_b < cfg.hit + 3 * cfg.miss
    res = fuse_drive_maps(maps, CFG)
    po = res.map[Kind.PO]
    assert len(po) == len(poles)  # the ghost: seen once, passed four times unseen → deleted
    assert np.min(np.hypot(*(po.anchor - ghost[0]).T)) > 1.0
    assert np.all(po.extra["drives_seen"] == 5) and np.all(po.extra["drives_in_view"] == 5)
    assert np.allclose(po.extra["pass_belief"], 5 * cfg.hit)
    assert np.all(np.asarray(po.extra["first_seen_ns"]) <= np.asarray(po.extra["last_seen_ns"]))
    assert res.counts["fused"]["PO"] == len(poles) + 1 and res.counts["kept"]["PO"] == len(poles)
    assert list(po.ids) == list(range(1, len(po) + 1))


def test_a_view_shorter_than_a_second_counts_as_a_pass_if_the_sensor_can_confirm_in_it() -> None:
    """A 6 m deep camera view at 10 m/s holds a landmark 0.6 s: long enough for a 30 Hz
    sensor to confirm it, so four drives passing a ghost of the fifth are four misses."""
    cam = sc.config(sc.sensor("cam", [Kind.PO, Kind.DL], fov=[[4, -8], [10, -8], [10, 8], [4, 8]]))
    sensor = cam.enabled_sensors[0]
    need = confirm_time_s(sensor, Kind.PO, cam)
    assert 0.0 < need < 0.6
    assert need == pytest.approx(2 / (sensor.rate_hz * sensor.kinds[Kind.PO].sprt.p_d), rel=0.6)
    rng = np.random.default_rng(3)
    poles, dashes = _world(rng)
    ghost = np.array([[200.0, 6.0]])
    maps = [_drive_map(poles, dashes, rng=rng, extra_poles=ghost if i == 0 else None, t0=i)
            for i in range(5)]  # fmt: skip
    po = fuse_drive_maps(maps, cam).map[Kind.PO]
    assert len(po) == len(poles) and np.all(po.extra["drives_in_view"] == 5)


def test_a_landmark_only_one_drive_came_by_is_kept() -> None:
    rng = np.random.default_rng(4)
    poles, dashes = _world(rng)
    far = np.array([[200.0, 60.0]])  # no other drive's sensors reach it
    maps = [_drive_map(poles, dashes, rng=rng, t0=i) for i in range(3)]
    lonely = _drive_map(poles, dashes, rng=rng, extra_poles=far, t0=9)
    res = fuse_drive_maps([*maps, lonely], CFG)
    po = res.map[Kind.PO]
    k = int(np.argmin(np.hypot(*(po.anchor - far[0]).T)))
    assert np.hypot(*(po.anchor[k] - far[0])) < 0.2
    assert po.extra["drives_seen"][k] == 1


def test_config_and_inputs_are_checked() -> None:
    with pytest.raises(InputError, match="pass_beta"):
        FleetConfig(pass_p_d=0.5, pass_beta=0.6)
    with pytest.raises(InputError, match="no drive map"):
        fuse_drive_maps([], CFG)


@pytest.mark.parametrize("suffix", [".nds", ".gpkg", ".geojson", ".csv", ".gml"])
def test_the_evidence_survives_every_map_format(tmp_path: Path, suffix: str) -> None:
    from formats.maps import read_map, write_map

    rng = np.random.default_rng(5)
    poles, dashes = _world(rng)
    res = fuse_drive_maps([_drive_map(poles, dashes, rng=rng, t0=i) for i in range(3)], CFG)
    path = tmp_path / f"fleet{suffix}"
    write_map(res.map, path)
    back = read_map(path)
    for kind in (Kind.PO, Kind.DL):
        a, b = res.map[kind], back[kind]
        assert len(a) == len(b) > 0
        order = np.argsort(b.ids)
        for name in EVIDENCE_COLUMNS:
            want = np.asarray(a.extra[name], dtype=float)
            got = np.asarray(b.extra[name], dtype=float)[order]
            assert np.allclose(got, want, rtol=1e-12, atol=1e-9), (kind, name)
