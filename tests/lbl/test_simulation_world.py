"""The procedural German road: zones, dash patterns, furniture, density, determinism."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from lbl.landmarks import Kind
from lbl.markings import arc_length
from lbl.simulation import World, WorldParams, generate_world


@pytest.fixture(scope="module")
def world20() -> World:
    return generate_world(WorldParams(length_km=20.0), np.random.default_rng(7))


def project(xy: np.ndarray, w: World) -> tuple[np.ndarray, np.ndarray]:
    """Distance along the road's centre line and signed lateral offset (left +) from the route
    of points, via the nearest route vertex (1 m apart) and its tangent."""
    route = w.route.xy_enu
    _d, k = cKDTree(route).query(xy)
    tang = np.gradient(route, axis=0)[k]
    tang /= np.hypot(*tang.T)[:, None]
    rel = xy - route[k]
    along = np.einsum("ij,ij->i", rel, tang)
    lateral = tang[:, 0] * rel[:, 1] - tang[:, 1] * rel[:, 0]
    return w.road_s_m[k] + along, lateral


def _zone_at(w: World, s: np.ndarray) -> np.ndarray:
    out = np.empty(s.shape[0], dtype="<U11")
    for kind, (a, b) in zip(w.zone_kind, w.zone_range_m, strict=True):
        out[(s >= a) & (s <= b)] = kind
    return out


def _centre_dashes(w: World) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Dashes running along the road near the driven lane: (s, lateral, length, zone)."""
    t = w.map[Kind.DL]
    e = t.ends[t.subtype == "dashed"]
    mid = e.mean(axis=1)
    s, d = project(mid, w)
    acc = arc_length(w.route.xy_enu)
    tang = np.gradient(w.route.xy_enu, axis=0)
    k = np.clip(np.searchsorted(acc, s), 0, acc.shape[0] - 1)
    tang = tang[k] / np.hypot(*tang[k].T)[:, None]
    axis = (e[:, 1] - e[:, 0]) / np.hypot(*(e[:, 1] - e[:, 0]).T)[:, None]
    along = np.abs(np.einsum("ij,ij->i", axis, tang)) > 0.95
    # the centre line lies one lane to the left of the driven (rightmost, one-lane) lane
    near = along & (d > 0.5) & (d < 2.5)
    length = np.hypot(*(e[:, 1] - e[:, 0]).T)
    return s[near], d[near], length[near], _zone_at(w, s[near])


def test_the_road_mixes_rural_and_urban_stretches(world20: World) -> None:
    w = world20
    assert abs(w.route.length_m - 20_000.0) < 50.0
    km = {
        k: float(np.sum(np.diff(r))) / 1000
        for k, r in zip(w.zone_kind, w.zone_range_m, strict=True)
    }
    kinds = set(w.zone_kind.tolist())
    assert {"rural", "city", "village", "high_street"} <= kinds
    rural = sum(
        (b - a) for k, (a, b) in zip(w.zone_kind, w.zone_range_m, strict=True) if k == "rural"
    )
    assert 0.3 < rural / 20_000.0 < 0.8, km
    assert w.route.urban.any() and (~w.route.urban).any()


@pytest.mark.parametrize(("zone", "dash", "period"), [("rural", 6.0, 18.0), ("town", 3.0, 9.0)])
def test_centre_line_dash_patterns(world20: World, zone: str, dash: float, period: float) -> None:
    s, _d, length, zones = _centre_dashes(world20)
    sel = zones == zone
    assert sel.sum() > 50
    assert abs(np.median(length[sel]) - dash) < 0.05
    ss = np.sort(s[sel])
    step = np.diff(ss)
    step = step[step < 1.5 * period]  # within one stretch of the line
    assert abs(np.median(step) - period) < 0.3


def test_high_street_has_no_markings(world20: World) -> None:
    w = world20
    acc = w.road_s_m
    for kind in (Kind.DL, Kind.PL):
        t = w.map[kind]
        s, d = project(t.anchor, w)
        zones = _zone_at(w, s)
        near = (np.abs(d) < 6.0) & (s > 0) & (s < acc[-1])
        mask = near & (zones == "high_street")
        if kind is Kind.DL:
            mask &= t.subtype == "dashed"
        assert not mask.any(), (
            f"{mask.sum()} {kind.value} markings on the high street: {t.anchor[mask]}, s {s[mask]}"
        )
    # but the high street has lamp posts
    po = w.map[Kind.PO]
    s, _d = project(po.xy, w)
    assert np.sum((_zone_at(w, s) == "high_street") & (po.subtype == "lamp")) > 5


def test_furniture_and_junction_markings(world20: World) -> None:
    w = world20
    dl, po, pl = w.map[Kind.DL], w.map[Kind.PO], w.map[Kind.PL]
    for sub in ("stop", "arrow"):
        assert np.sum(dl.subtype == sub) > 5
    for sub in ("lamp", "pole", "sign", "traffic_light"):
        assert np.sum(po.subtype == sub) > 5
    # pieces of ≤ solid_piece_m along the road (a line offset outwards on a curve is longer)
    assert len(pl) > 100 and np.all(pl.length <= 1.05 * WorldParams().solid_piece_m)
    # lamp posts every 30–40 m in town (along one side)
    lamps = po.xy[po.subtype == "lamp"]
    s, d = project(lamps, w)
    right = np.sort(s[d < 0])
    gaps = np.diff(right)
    gaps = gaps[gaps < 60.0]
    assert 30.0 <= np.median(gaps) <= 40.0
    # delineators every 50 m outside towns
    posts = po.xy[po.subtype == "pole"]
    s, d = project(posts, w)
    gaps = np.diff(np.sort(s[d < 0]))
    assert abs(np.median(gaps) - 50.0) < 1.0


def test_landmark_density_is_near_the_dissertations(world20: World) -> None:
    per_km = len(world20.map) / 20.0
    # dissertation ≈ 155 landmarks per km (its mapped 20 km drive)
    assert 120.0 < per_km < 200.0, per_km


def test_equal_seeds_give_equal_worlds() -> None:
    a = generate_world(WorldParams(length_km=3.0), np.random.default_rng(1))
    b = generate_world(WorldParams(length_km=3.0), np.random.default_rng(1))
    c = generate_world(WorldParams(length_km=3.0), np.random.default_rng(2))
    for k in Kind:
        assert np.array_equal(a.map[k].xy, b.map[k].xy)
    assert np.array_equal(a.route.xy_enu, b.route.xy_enu)
    assert not np.array_equal(a.route.xy_enu, c.route.xy_enu)


def test_route_lies_in_the_right_lane(world20: World) -> None:
    w = world20
    # the centre line is half a lane left of a one-lane-per-direction route
    s, d, _length, zones = _centre_dashes(w)
    one_lane = zones != "city"
    hw = np.interp(s, w.road_s_m, w.route.half_width_m)
    assert np.allclose(d[one_lane], hw[one_lane], atol=0.05)
