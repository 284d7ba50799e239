"""Routes, lane keeping and the speed profile of the simulator's driver model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import shapely
from scipy.spatial import cKDTree

from formats.lanelet2 import read_lanelet2
from formats.lanelet2_lanes import read_lanelet2_lanes
from formats.xmlsafe import parse_xml
from lbl.errors import LblError
from lbl.frames import LocalFrame
from lbl.geometry import project_onto_polyline
from lbl.landmarks import Kind, LandmarkMap
from lbl.markings import arc_length
from lbl.simulation import RoutePath, World, WorldParams, generate_world
from lbl.simulation.lanes import (
    LaneGraph,
    route_all_patches,
    route_longest,
    route_waypoints,
)
from lbl.simulation.params import RouteParams
from lbl.simulation.plan import lane_path, repeat_laps, reverse_lane_path
from lbl.simulation.roads import lanes_from_markings
from lbl.simulation.route import join_paths, path_from_lanes, stop_line_positions
from lbl.simulation.trajectory import Trajectory, plan_trajectory

ROOT = Path(__file__).resolve().parents[2]
KARLSRUHE = ROOT / "fixtures" / "karlsruhe-lanelet2" / "mapping_example.osm"
T0 = 1_600_000_000_000_000_000


@pytest.fixture(scope="module")
def karlsruhe() -> tuple[LandmarkMap, LaneGraph]:
    lmap = read_lanelet2(KARLSRUHE)
    frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
    return lmap, read_lanelet2_lanes(KARLSRUHE, frame=frame)


@pytest.fixture(scope="module")
def world() -> World:
    return generate_world(WorldParams(length_km=6.0), np.random.default_rng(21))


def drive(path: RoutePath, lmap: LandmarkMap, seed: int = 0, **changes: float) -> Trajectory:
    p = RouteParams(**changes)  # type: ignore[arg-type]
    stops = stop_line_positions(path, lmap)
    return plan_trajectory(path, stops, p, np.random.default_rng(seed), t0_ns=T0, rate_hz=50.0)


def test_lanelet2_lanes_and_successors(karlsruhe: tuple[LandmarkMap, LaneGraph]) -> None:
    _lmap, g = karlsruhe
    assert len(g) > 300
    assert g.successors.shape[0] > 300
    gaps = np.array(
        [np.hypot(*(g.centreline(i)[-1] - g.centreline(j)[0])) for i, j in g.successors]
    )
    # centrelines meet, except after the map's few lanelets whose one bound runs on beyond the
    # other (path_from_lanes bridges those)
    assert np.median(gaps) < 0.01 and np.mean(gaps < 0.5) > 0.97
    # every lane runs with its left bound on the left: half widths are sane
    assert np.percentile(g.half_width_m, 95) < 4.0


def lanelet_areas(frame: LocalFrame) -> shapely.Geometry:
    """The union of the map's road lanelets, each the polygon between its two bounds, read
    straight from the OSM file (independently of ``formats.lanelet2_lanes``)."""
    root = parse_xml(KARLSRUHE).getroot()
    nodes = {
        n.get("id"): (float(str(n.get("lon"))), float(str(n.get("lat")))) for n in root.iter("node")
    }
    ways = {w.get("id"): [nd.get("ref") for nd in w.iter("nd")] for w in root.iter("way")}
    polys = []
    for rel in root.iter("relation"):
        tags = {t.get("k"): t.get("v") for t in rel.iter("tag")}
        if tags.get("type") != "lanelet" or tags.get("subtype", "road") != "road":
            continue
        role = {m.get("role"): m.get("ref") for m in rel.iter("member")}
        left = frame.to_enu([nodes[r] for r in ways[role["left"]]])
        right = frame.to_enu([nodes[r] for r in ways[role["right"]]])
        ring = [shapely.Polygon(np.concatenate([left, right[::k]])) for k in (1, -1)]
        polys.append(max((shapely.make_valid(p) for p in ring), key=lambda p: p.area))
    return shapely.union_all(polys)


def test_lanelet2_route_stays_in_its_lanes(karlsruhe: tuple[LandmarkMap, LaneGraph]) -> None:
    lmap, g = karlsruhe
    route = route_longest(g)
    assert g.lengths_m[list(route.lanes)].sum() > 400.0
    path = path_from_lanes(g, route)
    traj = drive(path, lmap, seed=3)
    frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
    area = shapely.buffer(lanelet_areas(frame), 0.05)
    yaw = traj.pose_enu[:, 2]
    left = np.column_stack([-np.sin(yaw), np.cos(yaw)]) * RouteParams().car_half_width_m
    for side in (1.0, -1.0):
        corner = traj.pose_enu[:, :2] + side * left
        inside = shapely.contains_xy(area, corner[:, 0], corner[:, 1])
        assert inside.mean() > 0.99, f"{1 - inside.mean():.2%} of the car's side outside its lanes"


def test_world_route_keeps_its_lane(world: World) -> None:
    traj = drive(world.route, world.map, seed=4)
    s, _foot, d = project_onto_polyline(traj.pose_enu[::25, :2], world.route.xy_enu)
    hw = np.interp(s, arc_length(world.route.xy_enu), world.route.half_width_m)
    margin = hw - np.abs(d) - RouteParams().car_half_width_m
    assert margin.min() > 0.0, "the car's body leaves its lane"
    assert 0.08 < np.std(d) < 0.25  # the lateral wander, σ 0.15 m (softly limited)


def test_stops_at_stop_lines_and_stands_still(world: World) -> None:
    p = RouteParams()
    traj = drive(world.route, world.map, seed=5)
    stops = traj.stops
    assert stops.shape[0] >= 3  # start, end, and at least one stop line
    dl = world.map[Kind.DL]
    lines = dl.ends[dl.subtype == "stop"]
    t = (traj.t_ns - traj.t_ns[0]) / 1e9
    for t_start, dwell in stops[1:-1]:
        during = (t > t_start + 0.05) & (t < t_start + dwell - 0.05)
        assert np.all(traj.speed_mps[during] < 1e-6)
        assert p.stop_dwell_s[0] <= dwell <= p.stop_dwell_s[1]
        x, y, yaw = traj.pose_enu[np.argmax(during)]
        bumper = np.array([x, y]) + p.front_overhang_m * np.array([np.cos(yaw), np.sin(yaw)])
        gap = min(
            float(shapely.distance(shapely.Point(bumper), shapely.LineString(e))) for e in lines
        )
        assert abs(gap - p.stop_setback_m) < 1.0


def test_speed_profile_respects_the_limits(world: World) -> None:
    p = RouteParams()
    traj = drive(world.route, world.map, seed=6)
    dt = 1.0 / 50.0
    acc = np.gradient(traj.speed_mps, dt)
    assert acc.max() < 1.15 * p.accel_mps2 and acc.min() > -1.15 * p.decel_mps2
    lat = traj.speed_mps * np.abs(traj.yaw_rate_rps)
    assert np.percentile(lat, 99.9) < 1.2 * p.lateral_accel_mps2
    _d, k = cKDTree(world.route.xy_enu).query(traj.pose_enu[::10, :2])
    limit = world.route.speed_limit_mps[k]
    # the limit of the nearest route vertex (braking for a lower limit happens before it)
    assert np.all(traj.speed_mps[::10] <= p.speed_factor * limit + 0.3)
    assert traj.speed_mps.max() > 0.8 * 100 / 3.6 * p.speed_factor  # it reaches rural speed


def test_all_patches_cover_every_lane(karlsruhe: tuple[LandmarkMap, LaneGraph]) -> None:
    _lmap, g = karlsruhe
    seqs = route_all_patches(g)
    covered = {lane for r in seqs for lane in r.lanes}
    assert covered == set(range(len(g)))
    path = lane_path(g, "all-patches", RouteParams())
    seg = np.hypot(*np.diff(path.xy_enu, axis=0).T)
    mapped = seg[path.mapped[1:] & path.mapped[:-1]].sum() / seg.sum()
    assert 0.2 < mapped < 1.0
    assert path.length_m > float(g.lengths_m.sum())


def test_waypoint_routes(karlsruhe: tuple[LandmarkMap, LaneGraph]) -> None:
    _lmap, g = karlsruhe
    route = route_longest(g)
    a = g.centreline(route.lanes[1])[1]
    b = g.centreline(route.lanes[-2])[-2]
    r = route_waypoints(g, np.array([a, b]))
    assert r.lanes[0] == route.lanes[1] and r.lanes[-1] == route.lanes[-2]
    with pytest.raises(LblError, match="from the nearest lane"):
        route_waypoints(g, np.array([a, a + 500.0]))


def test_lanes_from_markings_follow_the_true_lanes(world: World) -> None:
    g = lanes_from_markings(world.map)
    path = path_from_lanes(g, route_longest(g))
    assert path.length_m > 1000.0
    s, _f, d = project_onto_polyline(path.xy_enu[::5], world.route.xy_enu)
    # the derived route runs on the true lane (or on its opposite lane, the other way)
    on_lane = np.abs(d) < 0.3
    opposite = np.abs(np.abs(d) - world.route.opposite_offset_m[0]) < 0.4
    assert (on_lane | opposite).mean() > 0.95
    hd = np.gradient(world.route.xy_enu, axis=0)
    acc = arc_length(world.route.xy_enu)
    k = np.clip(np.searchsorted(acc, s), 0, acc.shape[0] - 1)
    mine = np.gradient(path.xy_enu, axis=0)[::5]
    same = np.einsum("ij,ij->i", mine, hd[k]) > 0
    # right-hand traffic: on the true lane the same way, on the opposite lane the other way
    assert same[on_lane].mean() > 0.95
    if (opposite & ~on_lane).any():
        assert (~same[opposite & ~on_lane]).mean() > 0.95


def test_reverse_drives_the_opposite_lane(
    world: World, karlsruhe: tuple[LandmarkMap, LaneGraph]
) -> None:
    back = world.route.reversed_on_opposite_lane()
    assert np.allclose(back.length_m, world.route.length_m, rtol=0.01)
    _s, _f, d = project_onto_polyline(back.xy_enu[::50], world.route.xy_enu)
    assert np.allclose(d, world.route.opposite_offset_m[0], atol=0.3) or np.median(d) > 3.0
    lmap, g = karlsruhe
    fwd = lane_path(g, "auto", RouteParams())
    rev = reverse_lane_path(g, fwd, RouteParams())
    assert rev.length_m > 0.5 * fwd.length_m
    # it starts near where the forward route ends (the reverse drops forward points that have
    # no lane of the opposite direction, e.g. at the map's border)
    assert np.hypot(*(rev.xy_enu[0] - fwd.xy_enu[-1])) < 80.0
    assert np.hypot(*(rev.xy_enu[-1] - fwd.xy_enu[0])) < 80.0
    _ = lmap


def test_laps_and_connectors(world: World) -> None:
    p = RouteParams()
    two = repeat_laps(world.route, 2, p)
    assert two.length_m > 2 * world.route.length_m
    assert (~two.mapped).any()
    joined = join_paths([world.route, world.route], p.connector_limit_kmh / 3.6)
    gap = np.hypot(*(world.route.xy_enu[-1] - world.route.xy_enu[0]))
    assert joined.length_m >= 2 * world.route.length_m + gap - 1.0
    with pytest.raises(LblError):
        repeat_laps(world.route, 0, p)
