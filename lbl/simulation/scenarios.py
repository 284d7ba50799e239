"""Named scenarios of the localisation battery (``lbl simulate --scenario NAME``).

A scenario is a recipe for one mapping drive and one localisation drive through the same
world, with the hardship it is about: a poles-only car, GNSS multipath, an outage, an urban
canyon's bias, a stretch without landmarks, a stale map, a wrong start, the real Karlsruhe map.
The drives keep every default of :class:`~lbl.simulation.params.SimParams` except what the
scenario changes, and the localisation is run with the localiser's defaults: nothing here is
tuned to a scenario (``python -m benchmarks battery`` maps and localises every scenario with 10
seeds and prints the table of docs/acceptance.md).

Seeds: the world, the mapping drive, the localisation drive and the scenario's own draws (the
direction of a bias, which landmarks change) come from independent generators spawned from
``np.random.default_rng(seed)``, so equal seeds give identical scenarios.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from shapely import ops

from lbl.config import VehicleConfig
from lbl.errors import ConfigError
from lbl.frames import FloatArray
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable
from lbl.simulation.drive import SimResult, simulate
from lbl.simulation.params import GnssParams, SimParams, WorldParams
from lbl.simulation.route import RoutePath
from lbl.simulation.world import generate_world

__all__ = [
    "SCENARIOS",
    "MapChange",
    "MapChanges",
    "Scenario",
    "ScenarioRun",
    "blank_stretch",
    "changed_map",
    "get_scenario",
    "localisation_params",
    "run_scenario",
    "scenario_world",
]

#: Vehicles a scenario may name (bundled configs, ``formats/schemas/NAME.xml``).
VEHICLES = ("test-vehicle", "poles-lidar360")


@dataclass(frozen=True)
class MapChanges:
    """How a world changes between the mapping drive and a later drive.

    Attributes:
        removed: share of the landmarks (of every kind) that are gone.
        moved: share that moved rigidly by ``moved_m`` in a random direction.
        moved_m: [low, high] of the uniform shift, metres.
        added: share of new landmarks (shifted copies of existing poles and dashes).
        added_m: [low, high] of the shift of such a copy from its original, metres.
    """

    removed: float = 0.10
    moved: float = 0.05
    moved_m: tuple[float, float] = (1.0, 2.0)
    added: float = 0.05
    added_m: tuple[float, float] = (6.0, 15.0)

    def __post_init__(self) -> None:
        for name in ("removed", "moved", "added"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0.0 <= v <= 1.0):
                raise ConfigError(f"map change share {name} = {v} must lie in [0, 1]")
        if self.removed + self.moved > 1.0:
            raise ConfigError("map change shares removed + moved must not exceed 1")
        for name in ("moved_m", "added_m"):
            lo, hi = getattr(self, name)
            if not (math.isfinite(hi) and 0.0 <= lo <= hi):
                raise ConfigError(f"map change {name} = [{lo}, {hi}] must be 0 ≤ low ≤ high")


@dataclass(frozen=True)
class MapChange:
    """One change of a world: what happened to which landmark.

    Attributes:
        change: ``removed``, ``moved`` or ``added``.
        kind: the landmark's kind.
        row: its row in the original map's table of that kind (−1 for an added landmark).
        x_m, y_m: its anchor before the change (ENU, metres; the new position if added).
        dx_m, dy_m: the shift (moved, added from its original), metres.
    """

    change: str
    kind: Kind
    row: int
    x_m: float
    y_m: float
    dx_m: float = 0.0
    dy_m: float = 0.0


@dataclass(frozen=True)
class Scenario:
    """One scenario of the battery.

    Attributes:
        name: what ``--scenario`` takes.
        letter: its letter in the [integrity] issue (a … h).
        summary: one line for ``lbl simulate scenarios``.
        vehicle: the bundled vehicle config (:data:`VEHICLES`).
        world: the procedural world driven (None: a map given with ``--map``, driven along
            ``route``).
        route: the route on a given map (``all-patches``, ``auto``, waypoints).
        gnss: GNSS parameters of the localisation drive that differ from the defaults.
        outage_s: [start, duration] of a scheduled GNSS outage, seconds after the start.
        offset: [start s, duration s, size m] of a scheduled GNSS error (random direction).
        gap_m: [start, length] along the route of a stretch with no landmarks at all, metres.
        changes: how the world changed before the localisation drive (a stale map).
        landmarks_throughout: whether landmarks are in view along the whole drive (the
            acceptance figures hold on every pose; otherwise on the supported ones).
    """

    name: str
    letter: str
    summary: str
    vehicle: str = "test-vehicle"
    world: WorldParams | None = field(default_factory=lambda: WorldParams(length_km=5.0))
    route: str = "auto"
    gnss: dict[str, object] = field(default_factory=dict)
    outage_s: tuple[float, float] | None = None
    offset: tuple[float, float, float] | None = None
    gap_m: tuple[float, float] | None = None
    changes: MapChanges | None = None
    landmarks_throughout: bool = True

    def __post_init__(self) -> None:
        if self.vehicle not in VEHICLES:
            raise ConfigError(f"scenario {self.name}: unknown vehicle {self.vehicle!r}")


SCENARIOS: dict[str, Scenario] = {
    s.name: s
    for s in (
        Scenario(
            "poles-lidar",
            "a",
            "a poles-only car (one 360° lidar, 30 m) in a town with lamp posts every 30–40 m",
            vehicle="poles-lidar360",
            world=WorldParams(length_km=3.0, town_length_km=(3.0, 3.0)),
        ),
        Scenario(
            "multipath",
            "b",
            "GNSS multipath every 30–60 s: jumps of 2–10 m lasting 1–10 s",
            gnss={
                "multipath_per_h_urban": 80.0,
                "multipath_per_h_rural": 80.0,
                "multipath_jump_m": (2.0, 10.0),
                "multipath_duration_s": (1.0, 10.0),
            },
        ),
        Scenario(
            "outage",
            "c",
            "a 60 s GNSS outage, 100 s into the drive",
            outage_s=(100.0, 60.0),
            landmarks_throughout=False,
        ),
        Scenario(
            "urban-canyon",
            "d",
            "a 5 m GNSS bias (random direction) for 2 minutes, 60 s into the drive",
            offset=(60.0, 120.0, 5.0),
        ),
        Scenario(
            "landmark-gap",
            "e",
            "a 500 m stretch without any landmark, 1.5 km into the route",
            gap_m=(1500.0, 500.0),
            landmarks_throughout=False,
        ),
        Scenario(
            "stale-map",
            "f",
            "the world changed after mapping: 10 % of the landmarks gone, 5 % moved by 1–2 m, "
            "5 % new ones",
            changes=MapChanges(),
        ),
        Scenario(
            "wrong-start",
            "g",
            "the first 15 s of GNSS fixes 30 m off (random direction); the car stands for 5 s",
            offset=(0.0, 15.0, 30.0),
            landmarks_throughout=False,
        ),
        Scenario(
            "karlsruhe",
            "h",
            "the real Karlsruhe Lanelet2 map (--map), every patch driven; the patches are "
            "joined by unmapped roads (about a fifth of the drive without landmarks)",
            world=None,
            route="all-patches",
            landmarks_throughout=False,
        ),
    )
}


def get_scenario(name: str) -> Scenario:
    """The scenario called ``name`` (or by its letter).

    Raises:
        ConfigError: no such scenario.
    """
    for s in SCENARIOS.values():
        if name in (s.name, s.letter):
            return s
    raise ConfigError(
        f"unknown scenario {name!r}",
        hint=f"known: {', '.join(SCENARIOS)} (`lbl simulate scenarios` describes them)",
    )


def localisation_params(scn: Scenario, base: SimParams, rng: np.random.Generator) -> SimParams:
    """The simulation parameters of the scenario's localisation drive.

    Args:
        scn: the scenario.
        base: the parameters of the mapping drive (the defaults, or ``--params``).
        rng: the scenario's own generator (the direction of a scheduled offset).
    """
    gnss: GnssParams = replace(base.gnss, **scn.gnss)  # type: ignore[arg-type]
    if scn.outage_s is not None:
        gnss = replace(gnss, outage_windows_s=(*gnss.outage_windows_s, scn.outage_s))
    if scn.offset is not None:
        start, duration, size = scn.offset
        ang = float(rng.uniform(-math.pi, math.pi))
        window = (start, duration, size * math.cos(ang), size * math.sin(ang))
        gnss = replace(gnss, offset_windows=(*gnss.offset_windows, window))
    return replace(base, gnss=gnss)


# --------------------------------------------------------------------------------------------
# World changes


def _rebuilt(table: LandmarkTable, rows: list[Landmark]) -> LandmarkTable:
    return LandmarkTable.from_landmarks(table.kind, rows, level=table.level)


def blank_stretch(
    lmap: LandmarkMap, route_xy_enu: FloatArray, start_m: float, length_m: float, margin_m: float
) -> tuple[LandmarkMap, int]:
    """The map with nothing within ``margin_m`` of the route between ``start_m`` and
    ``start_m + length_m`` (arc length along the route): poles and dashes there are removed,
    solid lines cut at the corridor's border (pieces shorter than 1 m dropped).

    Args:
        lmap: the map (ENU of its origin).
        route_xy_enu: (N, 2) the driven route.
        start_m, length_m: the stretch along the route, metres.
        margin_m: half width of the corridor, metres (the sensors' reach).

    Returns:
        (the map, landmarks removed or cut).
    """
    line = shapely.LineString(route_xy_enu)
    corridor = ops.substring(line, start_m, start_m + length_m).buffer(margin_m, cap_style="flat")
    shapely.prepare(corridor)
    tables: dict[Kind, LandmarkTable] = {}
    touched = 0
    for kind in Kind:
        t = lmap[kind]
        rows: list[Landmark] = []
        for lm in t:
            if kind is Kind.PL:  # a segment may cross the corridor between its vertices
                inside = bool(shapely.intersects(corridor, shapely.LineString(lm.xy)))
            else:
                inside = bool(shapely.contains_xy(corridor, lm.xy[:, 0], lm.xy[:, 1]).any())
            if not inside:
                rows.append(lm)
                continue
            touched += 1
            if kind is Kind.PL:
                rows += _cut(lm, corridor)
        tables[kind] = _rebuilt(t, rows)
    return LandmarkMap(tables, lmap.metadata), touched


def _cut(lm: Landmark, corridor: shapely.Polygon) -> list[Landmark]:
    """The pieces of a polyline outside the corridor (each ≥ 1 m), σ of the first vertex."""
    rest = shapely.LineString(lm.xy).difference(corridor)
    parts = getattr(rest, "geoms", [rest])
    cov = lm.covariance[0]
    out = []
    for part in parts:
        if part.is_empty or part.length < 1.0:
            continue
        xy = np.asarray(part.coords, dtype=np.float64)[:, :2]
        cov_xy = np.broadcast_to(cov, (xy.shape[0], 2, 2)).copy()
        out.append(lm.with_(xy=xy, cov=cov_xy, length=math.nan))
    return out


def changed_map(
    lmap: LandmarkMap, changes: MapChanges, rng: np.random.Generator
) -> tuple[LandmarkMap, list[MapChange]]:
    """A later version of a world: landmarks removed, moved and added (a stale map's truth).

    Per kind, ``removed`` of the landmarks are gone and ``moved`` (of the others) shifted
    rigidly by a uniform ``moved_m`` in a uniform direction; ``added`` new landmarks (a share
    of the poles and dashes) are copies of existing ones shifted by ``added_m``.

    Returns:
        (the changed map, the list of changes; rows refer to ``lmap``'s tables).
    """
    tables: dict[Kind, LandmarkTable] = {}
    log: list[MapChange] = []
    for kind in Kind:
        t = lmap[kind]
        n = len(t)
        order = rng.permutation(n)
        n_rm = round(changes.removed * n)
        n_mv = round(changes.moved * n)
        removed, moved = set(order[:n_rm].tolist()), set(order[n_rm : n_rm + n_mv].tolist())
        rows: list[Landmark] = []
        for i, lm in enumerate(t):
            x, y = lm.xy.mean(axis=0).tolist()
            if i in removed:
                log.append(MapChange("removed", kind, i, x, y))
                continue
            if i in moved:
                d = _shift(rng, changes.moved_m)
                rows.append(lm.with_(xy=lm.xy + d))
                log.append(MapChange("moved", kind, i, x, y, float(d[0]), float(d[1])))
                continue
            rows.append(lm)
        if kind is not Kind.PL and n:
            for i in rng.choice(n, size=round(changes.added * n), replace=False).tolist():
                src = t.row(int(i))
                d = _shift(rng, changes.added_m)
                rows.append(src.with_(xy=src.xy + d, id=-1))
                x, y = (src.xy + d).mean(axis=0).tolist()
                log.append(MapChange("added", kind, -1, x, y, float(d[0]), float(d[1])))
        tables[kind] = _rebuilt(t, rows)
    return LandmarkMap(tables, lmap.metadata), log


def _shift(rng: np.random.Generator, size_m: tuple[float, float]) -> FloatArray:
    r = rng.uniform(*size_m)
    a = rng.uniform(-math.pi, math.pi)
    return np.array([r * math.cos(a), r * math.sin(a)])


# --------------------------------------------------------------------------------------------
# One scenario, end to end

#: Half width of the corridor a scenario's landmark gap clears: everything a sensor of the
#: bundled vehicles sees from the route (the 360° lidar reaches 31.4 m from the rear axle).
GAP_MARGIN_M = 35.0


@dataclass(frozen=True, eq=False)
class ScenarioRun:
    """A simulated scenario: its worlds, both drives with their truth, and what happened.

    Attributes:
        scenario: the recipe.
        seed: the seed.
        truth: the world of the mapping drive (gap cleared).
        later: the world of the localisation drive (``truth`` unless it changed).
        changes: the changes between them.
        mapping, localisation: the two drives with their truth.
        events: the localisation drive's hardships, seconds after its first sample (GNSS
            multipath, outages, scheduled offsets, the landmark gap), for scenario.json.
    """

    scenario: Scenario
    seed: int
    truth: LandmarkMap
    later: LandmarkMap
    changes: list[MapChange]
    mapping: SimResult
    localisation: SimResult
    events: dict[str, object]

    def metadata(self, route: str) -> dict[str, object]:
        """scenario.json (``route``: how the route was chosen)."""
        scn = self.scenario
        return {
            "scenario": scn.name,
            "letter": scn.letter,
            "summary": scn.summary,
            "seed": self.seed,
            "vehicle": scn.vehicle,
            "route": route,
            "landmarks_throughout": scn.landmarks_throughout,
            "events": self.events,
            "changes": {c: sum(x.change == c for x in self.changes) for c in CHANGE_KINDS},
        }


#: The kinds of :class:`MapChange`.
CHANGE_KINDS = ("removed", "moved", "added")


def run_scenario(
    scn: Scenario,
    truth: LandmarkMap,
    route: RoutePath,
    config: VehicleConfig,
    params: SimParams,
    *,
    seed: int,
    config_name: str = "vehicle.xml",
) -> ScenarioRun:
    """Simulate a scenario's two drives.

    Args:
        scn: the scenario.
        truth: the world (for a procedural scenario, :func:`scenario_world`).
        route: the route both drives follow.
        config: the scenario's vehicle.
        params: the simulation parameters of the mapping drive (the localisation drive's are
            :func:`localisation_params` of them).
        seed: the seed of every draw.
        config_name: the vehicle config's file name recorded in the drives.
    """
    _rng_world, rng_map, rng_loc, rng_scn = np.random.default_rng(seed).spawn(4)
    events: dict[str, object] = {}
    if scn.gap_m is not None:
        truth, cut = blank_stretch(truth, route.xy_enu, *scn.gap_m, margin_m=GAP_MARGIN_M)
        events["gap_m"] = list(scn.gap_m)
        events["gap_landmarks_removed"] = cut
    later, changes = truth, list[MapChange]()
    if scn.changes is not None:
        later, changes = changed_map(truth, scn.changes, rng_scn)
    loc_params = localisation_params(scn, params, rng_scn)
    common = {"config_name": config_name, "config_sha256": config.sha256}
    extra = {"seed": seed, "scenario": scn.name}
    mapping = simulate(truth, route, config, params, rng_map, drive_id=f"{scn.name}-{seed}-mapping",
                       extra={**extra, "drive": "mapping"}, **common)  # type: ignore[arg-type]  # fmt: skip
    loc = simulate(later, route, config, loc_params, rng_loc,
                   drive_id=f"{scn.name}-{seed}-localisation",
                   extra={**extra, "drive": "localisation"}, **common)  # type: ignore[arg-type]  # fmt: skip
    g = loc.gnss
    events["multipath"] = [[round(float(v), 3) for v in row] for row in g.multipath]
    events["outages"] = [[round(float(v), 3) for v in row] for row in g.outages]
    events["offset_windows"] = [list(w) for w in loc_params.gnss.offset_windows]
    if scn.gap_m is not None:
        a, length = scn.gap_m
        traj = loc.trajectory
        inside = (traj.s_m >= a) & (traj.s_m <= a + length)
        t_rel = (traj.t_ns - traj.t_ns[0]) * 1e-9
        if inside.any():
            events["gap_s"] = [float(t_rel[inside].min()), float(t_rel[inside].max())]
    return ScenarioRun(scn, seed, truth, later, changes, mapping, loc, events)


def scenario_world(scn: Scenario, seed: int) -> tuple[LandmarkMap, RoutePath]:
    """The procedural world of a scenario and its route (the scenario must have one)."""
    if scn.world is None:
        raise ConfigError(f"scenario {scn.name} drives a given map, not a procedural world")
    rng_world = np.random.default_rng(seed).spawn(4)[0]
    world = generate_world(scn.world, rng_world, source=f"lbl simulate --scenario {scn.name}")
    return replace(world.map, metadata=replace(world.map.metadata, seed=seed)), world.route
