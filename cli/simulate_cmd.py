"""``lbl simulate``: realistic drives through a map, and procedural worlds to drive through.

``lbl simulate --map … -o OUT`` (the group itself) writes a drive; ``lbl simulate world`` writes
a procedural road network; ``lbl simulate params`` prints every simulation parameter with its
default as JSON (the format ``--params`` reads). The group is invoked without a subcommand for
the drive, so that the common case reads as one command.
"""

from __future__ import annotations

import json
import math
import re
from dataclasses import replace
from pathlib import Path
from typing import Any

import click
import numpy as np

from cli.common import SEED, FiniteRange, check_paths, echo, echo_json
from formats.io import json_loads
from lbl.drive import WEATHER
from lbl.errors import InputError, LblError, UsageError

_WAYPOINTS = re.compile(
    r"^\s*-?\d+(\.\d+)?\s*,\s*-?\d+(\.\d+)?(\s*;\s*-?\d+(\.\d+)?\s*,\s*-?\d+(\.\d+)?)+\s*;?\s*$"
)

ROUTE_HELP = """What to drive. auto (default): on a Lanelet2 map the longest lane route; on a map
written by `lbl simulate world` its route (WORLD.route.csv beside it); on any other map the
longest route on lanes derived from its markings. all-patches: every lane of every patch of the
map, lane sequences joined by unmapped connectors. 'LAT,LON;LAT,LON;…': the shortest lane route
through these waypoints. A pose-track CSV (t_ns,lat,lon,heading_deg) or a drive folder: along
that track (its reference)."""


# --------------------------------------------------------------------------------------------
# Inputs


def _params(path: Path | None, weather: str | None, write_cov: bool) -> Any:
    from lbl.simulation.params import SimParams, params_from_dict

    params = SimParams()
    if path is not None:
        try:
            data = json_loads(path.read_text(encoding="utf-8"))
        except OSError as exc:
            raise InputError(
                f"cannot read simulation parameters: {exc.strerror}", where=str(path)
            ) from None
        except json.JSONDecodeError as exc:
            raise InputError(f"not JSON: {exc.msg}", where=f"{path}:{exc.lineno}") from None
        params = params_from_dict(SimParams, data, where=str(path))
    if weather is not None:
        params = replace(params, weather=weather)
    if write_cov:
        params = replace(params, sensors=replace(params.sensors, write_cov=True))
    return params


def _config(path: Path | None) -> Any:
    from formats.vehicle_config import default_vehicle_config, load_vehicle_config

    return load_vehicle_config(path) if path is not None else default_vehicle_config()


def route_csv_for(map_path: Path) -> Path:
    """The route CSV that ``lbl simulate world`` writes beside a map: ``WORLD.route.csv``."""
    return map_path.with_name(map_path.stem + ".route.csv")


def _track(route: str, frame: Any) -> tuple[Any, dict[str, Any]]:
    """(t_ns, xy_enu) and extra columns of a pose-track CSV or a drive folder's reference."""
    p = Path(route)
    extra: dict[str, Any] = {}
    if p.is_dir():
        from formats.drive import is_drive_dataset, read_drive
        from formats.plainfiles import read_plainfiles

        drive = read_drive(p) if is_drive_dataset(p) else read_plainfiles(p)
        if drive.reference is None:
            raise InputError("the drive has no reference to drive along", where=str(p))
        return (drive.reference.t_ns, frame.to_enu(drive.reference.lonlat_wgs84)), extra
    from formats.posetrack import read_posetrack, read_route_extras

    track = read_posetrack(p)
    return (track.t_ns, frame.to_enu(track.lonlat_wgs84)), read_route_extras(p)


def _lanes(map_path: Path, lmap: Any) -> Any:
    from lbl.frames import LocalFrame

    if map_path.suffix.lower() == ".osm":
        from formats.lanelet2_lanes import read_lanelet2_lanes

        frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
        return read_lanelet2_lanes(map_path, frame=frame)
    from lbl.simulation.roads import lanes_from_markings

    return lanes_from_markings(lmap)


def _waypoints(text: str, frame: Any) -> Any:
    pts = [tuple(float(v) for v in pair.split(",")) for pair in text.strip().strip(";").split(";")]
    ll = np.array([[lon, lat] for lat, lon in pts], dtype=np.float64)
    if np.any(np.abs(ll[:, 1]) > 90) or np.any(np.abs(ll[:, 0]) > 180):
        raise UsageError(f"--route: waypoint out of range in {text!r}", hint="LAT,LON;LAT,LON")
    return frame.to_enu(ll)


def _route(
    route: str,
    map_path: Path,
    lmap: Any,
    params: Any,
    *,
    keep_timing: bool,
    laps: int,
    reverse: bool,
) -> tuple[Any, str]:
    """The route path (or a replayed trajectory) and a description for the metadata."""
    from lbl.frames import LocalFrame
    from lbl.simulation.plan import lane_path, repeat_laps, reverse_lane_path
    from lbl.simulation.route import path_from_track
    from lbl.simulation.trajectory import retime_track

    frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
    world_csv = route_csv_for(map_path)
    track_src: str | None = None
    if route == "auto" and map_path.suffix.lower() != ".osm" and world_csv.is_file():
        track_src = str(world_csv)
    elif route not in ("auto", "all-patches") and not _WAYPOINTS.match(route):
        if not Path(route).exists():
            raise UsageError(
                f"--route {route!r} is neither auto, all-patches, waypoints nor an existing file",
                hint="e.g. --route auto, --route '49.01,8.42;49.00,8.43' or --route track.csv",
            )
        track_src = route
    if keep_timing and (track_src is None or reverse or laps > 1):
        raise UsageError("--keep-timing needs a track route, without --reverse or --laps")
    if track_src is not None:
        (t_ns, xy), extra = _track(track_src, frame)
        far = float(np.max(np.hypot(xy[:, 0], xy[:, 1]))) / 1000.0
        if far > 50.0:
            raise InputError(
                f"the route track lies up to {far:.0f} km from the map's origin",
                where=str(track_src),
                hint="drive a track through the map's area",
            )
        if keep_timing:
            traj = retime_track(t_ns, xy, rate_hz=params.reference.rate_hz)
            return traj, f"track {Path(track_src).name} (its own timing)"
        urban = extra.get("urban")
        path = path_from_track(
            xy,
            speed_limit_mps=extra.get("speed_limit_mps"),
            urban=None if urban is None else urban > 0.5,
            half_width_m=extra.get("half_width_m"),
            opposite_offset_m=extra.get("opposite_offset_m"),
        )
        if reverse:
            path = path.reversed_on_opposite_lane()
        desc = f"track {Path(track_src).name}"
        graph = None
    else:
        graph = _lanes(map_path, lmap)
        how = route if route in ("auto", "all-patches") else _waypoints(route, frame)
        path = lane_path(graph, how, params.route)
        if reverse:
            path = reverse_lane_path(graph, path, params.route)
        desc = route if isinstance(how, str) else f"waypoints {route}"
    path = repeat_laps(path, laps, params.route, graph)
    return path, desc + (" reversed" if reverse else "") + (f", {laps} laps" if laps > 1 else "")


# --------------------------------------------------------------------------------------------
# Progress


class _Bar:
    """A :class:`cli.common.ProgressBar` in percent fed by the simulator's
    ``progress(stage, done, total)``."""

    def __init__(self) -> None:
        from cli.common import ProgressBar

        self.bar = ProgressBar("simulate", "%")

    def __call__(self, stage: str, done: int, total: int) -> None:
        pct = 5 + int(90 * done / max(total, 1)) if stage.startswith("sensor") else 2
        self.bar.describe(stage)
        self.bar(pct, 100)

    def close(self) -> None:
        self.bar.close()


# --------------------------------------------------------------------------------------------
# Commands


@click.group("simulate", invoke_without_command=True)
@click.option(
    "--map",
    "map_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Ground-truth map the car drives through (.osm Lanelet2, .gml, .nds, .gpkg, "
    ".geojson, .csv).",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Vehicle config XML (sensors, FOVs, rates, latencies) [default: the bundled "
    "test vehicle].",
)
@click.option("--route", default="auto", show_default=True, help=ROUTE_HELP)
@click.option(
    "--keep-timing",
    is_flag=True,
    help="With a track route: replay the track's own timing instead of the driver model.",
)
@click.option(
    "--laps",
    type=click.IntRange(min=1, max=1000),
    default=1,
    show_default=True,
    help="Drive the route this many times (the way back between laps through the "
    "lanes, else unmapped).",
)
@click.option(
    "--reverse", is_flag=True, help="Drive the route the other way, on the opposite lane."
)
@click.option(
    "--weather",
    type=click.Choice(WEATHER),
    help="Weather preset (front camera worst in rain) [default: dry, or --params].",
)
@click.option(
    "--seed",
    type=SEED,
    default=0,
    show_default=True,
    help="Seed of every random draw; equal seeds give byte-identical output.",
)
@click.option(
    "-o",
    "--output",
    type=click.Path(path_type=Path),
    help="Plain-file drive folder to write (spec §5.1).",
)
@click.option(
    "--bag",
    type=click.Path(path_type=Path),
    help="Also write a ROS 2 bag: OUT.db3 (sqlite3) or OUT.mcap.",
)
@click.option(
    "--write-cov",
    is_flag=True,
    help="Write each detection's error-model covariance (default: empty = use the model).",
)
@click.option(
    "--params",
    "params_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="JSON of simulation parameters (any subset of `lbl simulate params`).",
)
@click.option(
    "--seen-map",
    type=click.Path(path_type=Path),
    help="Also write the ground truth restricted to the landmarks the enabled sensors had in "
    "view (not hidden) in ≥ 3 cycles: the fair reference for mapping scores.",
)
@click.option("--drive-id", default=None, help="Drive id [default: the output folder's name].")
@click.option(
    "--scenario",
    default=None,
    metavar="NAME",
    help="Write a whole scenario of the localisation battery into the -o folder instead of "
    "one drive: its world, a mapping and a localisation drive (NAME.drive datasets), the "
    "vehicle config and scenario.json (`lbl simulate scenarios` lists them; --map only for "
    "karlsruhe).",
)
@click.pass_context
def simulate(
    ctx: click.Context,
    *,
    map_path: Path | None,
    config_path: Path | None,
    route: str,
    keep_timing: bool,
    laps: int,
    reverse: bool,
    weather: str | None,
    seed: int,
    output: Path | None,
    bag: Path | None,
    write_cov: bool,
    params_path: Path | None,
    seen_map: Path | None,
    drive_id: str | None,
    scenario: str | None,
) -> None:
    """Simulate a drive through a map: reference, GNSS, odometry and landmark detections.

    The car follows its lane with a small wander, at a speed limited by the road, its curves
    and stop lines; the streams carry the error sources of spec §4 (GNSS correlated error,
    multipath and outages; odometry scale error and yaw-rate bias; sensor latency, detection
    falling with range, error-model noise, bias, clutter, ghosts, occlusion by parked cars,
    weather). Every parameter and its default: `lbl simulate params`.

    \b
    Examples:
      lbl simulate world -o out/world.gpkg --length-km 20 --seed 1
      lbl simulate --map out/world.gpkg --seed 1 -o out/sim-1
      lbl simulate --map fixtures/karlsruhe-lanelet2/mapping_example.osm \\
          --route all-patches --weather rain --seed 2 -o out/ka-rain --bag out/ka-rain.mcap
      lbl simulate --scenario multipath --seed 3 -o out/multipath-3
    """
    if ctx.invoked_subcommand is not None:
        return
    if scenario is not None:
        if output is None:
            raise click.UsageError("--scenario needs -o/--output (the scenario folder)")
        _scenario(scenario, seed=seed, output=output, map_path=map_path, params_path=params_path)
        return
    if map_path is None or output is None:
        raise click.UsageError("--map and -o/--output are required (or use: world, params)")
    _drive(
        map_path=map_path,
        config_path=config_path,
        route=route,
        keep_timing=keep_timing,
        laps=laps,
        reverse=reverse,
        weather=weather,
        seed=seed,
        output=output,
        bag=bag,
        write_cov=write_cov,
        params_path=params_path,
        seen_map=seen_map,
        drive_id=drive_id,
    )


def _drive(
    *,
    map_path: Path,
    config_path: Path | None,
    route: str,
    keep_timing: bool,
    laps: int,
    reverse: bool,
    weather: str | None,
    seed: int,
    output: Path,
    bag: Path | None,
    write_cov: bool,
    params_path: Path | None,
    seen_map: Path | None,
    drive_id: str | None,
) -> None:
    from formats.io import sha256_file
    from formats.maps import map_format, read_map
    from formats.plainfiles import write_plainfiles
    from lbl.simulation.drive import simulate as run

    storage = None
    if bag is not None:
        storage = {".db3": "sqlite3", ".mcap": "mcap"}.get(bag.suffix.lower())
        if storage is None:
            raise UsageError("--bag must end in .db3 or .mcap", where=str(bag))
    if seen_map is not None:  # before the drive is simulated
        try:
            map_format(seen_map, writing=True)
        except LblError as exc:
            raise UsageError(f"--seen-map: {exc.message}", where=exc.where, hint=exc.hint) from None
    route_file = Path(route) if Path(route).exists() else None
    check_paths(
        inputs={"--map": map_path, "--config": config_path, "--params": params_path,
                "--route": route_file},
        outputs={"-o": output, "--seen-map": seen_map, "--bag": bag},
        folders=("-o", "--bag"),
    )  # fmt: skip
    params = _params(params_path, weather, write_cov)
    config = _config(config_path)
    lmap = read_map(map_path)
    path, desc = _route(
        route, map_path, lmap, params, keep_timing=keep_timing, laps=laps, reverse=reverse
    )
    extra = {
        "seed": seed,
        "map": {"file": map_path.name, "sha256": sha256_file(map_path)},
        "route": desc,
        "vehicle_config": config_path.name if config_path else "(bundled test vehicle)",
    }
    bar = _Bar()
    try:
        res = run(
            lmap,
            path,
            config,
            params,
            np.random.default_rng(seed),
            drive_id=drive_id or output.name,
            config_name=config_path.name if config_path else "",
            config_sha256=config.sha256,
            extra=extra,
            progress=bar,
        )
    finally:
        bar.close()
    write_plainfiles(res.drive, output)
    if seen_map is not None:
        from formats.maps import write_map
        from lbl.simulation.drive import seen_map as restrict

        enabled = [s.name for s in config.enabled_sensors if s.name in res.sensors]
        truth = restrict(res, lmap, enabled or None)
        write_map(truth, seen_map)
        echo(
            f"  seen ground truth ({', '.join(enabled) or 'all sensors'}): {seen_map} "
            f"({len(truth)} of {len(lmap)} landmarks)"
        )
    if bag is not None and storage is not None:
        from formats.rosbag import write_ros2_bag

        write_ros2_bag(res.drive, bag, storage=storage)  # type: ignore[arg-type]
    sim = res.drive.extra["simulation"]
    assert isinstance(sim, dict)
    echo(
        f"simulated drive: {output} ({desc}; {sim['distance_m'] / 1000:.2f} km, "
        f"{sim['duration_s']:.0f} s, weather {params.weather}, seed {seed})"
    )
    counts = res.drive.detections.counts_by_kind()
    echo(
        f"  {len(res.drive.gnss)} GNSS fixes, {len(res.drive.egomotion)} ego-motion states, "
        f"{len(res.drive.reference or [])} reference poses, "
        f"{len(res.drive.detections.cycle_t_ns)} sensor cycles, detections "
        + ", ".join(f"{k} {v}" for k, v in counts.items())
    )
    if bag is not None:
        echo(f"  ROS 2 bag: {bag}")


def _scenario(
    name: str, *, seed: int, output: Path, map_path: Path | None, params_path: Path | None
) -> None:
    """``lbl simulate --scenario NAME``: world, both drives, vehicle and scenario.json."""
    from formats.drive import write_drive
    from formats.io import atomic_path
    from formats.maps import read_map, write_map
    from formats.vehicle_config import bundled_vehicle_config, bundled_vehicle_text
    from lbl.simulation import scenarios as sc
    from lbl.simulation.drive import seen_map

    scn = sc.get_scenario(name)
    params = _params(params_path, None, False)
    config = bundled_vehicle_config(scn.vehicle)
    if scn.world is not None:
        truth, path = sc.scenario_world(scn, seed)
        desc = f"procedural world of {scn.world.length_km:g} km"
    elif map_path is None:
        raise click.UsageError(
            f"scenario {scn.name} drives a given map: pass --map "
            "(e.g. fixtures/karlsruhe-lanelet2/mapping_example.osm)"
        )
    else:
        truth = read_map(map_path)
        path, desc = _route(
            scn.route, map_path, truth, params, keep_timing=False, laps=1, reverse=False
        )
    echo(f"scenario {scn.name} ({scn.letter}), seed {seed}: {scn.summary}")
    res = sc.run_scenario(scn, truth, path, config, params, seed=seed)
    enabled = [s.name for s in config.enabled_sensors if s.name in res.mapping.sensors]
    files = {"vehicle.xml": "vehicle", "truth.gpkg": "world", "truth-seen.gpkg": "seen world"}
    with atomic_path(output, directory=True) as tmp:
        (tmp / "vehicle.xml").write_bytes(bundled_vehicle_text(scn.vehicle))
        write_map(res.truth, tmp / "truth.gpkg")
        write_map(seen_map(res.mapping, res.truth, enabled or None), tmp / "truth-seen.gpkg")
        if scn.changes is not None:
            write_map(res.later, tmp / "truth-later.gpkg")
            _write_changes(res.changes, tmp / "changes.csv")
            files.update({"truth-later.gpkg": "changed world", "changes.csv": "changes"})
        for label, sim in (("mapping", res.mapping), ("localisation", res.localisation)):
            write_drive(sim.drive, tmp / f"{label}.drive", config=config)
            files[f"{label}.drive"] = f"{label} drive"
        meta = {**res.metadata(desc), "files": files}
        (tmp / "scenario.json").write_text(json.dumps(meta, indent=2) + "\n", encoding="utf-8")
    for file, what in files.items():
        echo(f"  {what}: {output / file}")


def _parse_changes(text: str) -> Any:
    """``removed=R,added=A,moved=M[,moved_m=D]`` → :class:`MapChanges` (the others 0)."""
    from lbl.simulation.scenarios import MapChanges

    values: dict[str, float] = {}
    for item in (t for t in text.split(",") if t.strip()):
        name, _, number = item.partition("=")
        name = name.strip()
        try:
            v = float(number)
        except ValueError:
            v = math.nan
        if name not in ("removed", "added", "moved", "moved_m") or not math.isfinite(v):
            raise UsageError(
                f"--changes {text!r}: {item!r} is not removed=, added=, moved= or moved_m=NUMBER",
                hint="e.g. removed=0.05,added=0.05,moved=0.02,moved_m=1",
            )
        values[name] = v
    shift = values.pop("moved_m", None)
    kw: dict[str, Any] = {k: values.get(k, 0.0) for k in ("removed", "added", "moved")}
    if shift is not None:
        kw["moved_m"] = (shift, shift)
    try:
        return MapChanges(**kw)
    except LblError as exc:
        raise UsageError(f"--changes: {exc.message}") from None


def _write_changes(changes: list[Any], path: Path) -> None:
    rows = ["change,kind,row,x_m,y_m,dx_m,dy_m"]
    rows += [
        f"{c.change},{c.kind.value},{c.row},{c.x_m:.3f},{c.y_m:.3f},{c.dx_m:.3f},{c.dy_m:.3f}"
        for c in changes
    ]
    path.write_text("\n".join(rows) + "\n", encoding="utf-8")


@simulate.command("scenarios")
def scenarios_cmd() -> None:
    """List the scenarios of the localisation battery (`lbl simulate --scenario NAME`)."""
    from lbl.simulation.scenarios import SCENARIOS

    for s in SCENARIOS.values():
        click.echo(f"{s.letter}  {s.name:<14} {s.summary}  [vehicle {s.vehicle}]")


@simulate.command("params")
def params_cmd() -> None:
    """Print every simulation parameter with its default, as JSON (what --params reads)."""
    from lbl.simulation.params import SimParams, params_to_dict

    echo_json(params_to_dict(SimParams()))


@simulate.command("world")
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Map to write (.gpkg, .gml, .nds, .geojson, .csv); the route goes beside it as "
    "NAME.route.csv.",
)
@click.option(
    "--length-km",
    type=FiniteRange(min=0.2),
    default=None,
    help="Length of the road [default: 20, or --params world.length_km].",
)
@click.option("--seed", type=SEED, default=0, show_default=True, help="Seed of the world.")
@click.option(
    "--params",
    "params_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="JSON of simulation parameters; its `world` group shapes the road.",
)
@click.option(
    "--changes",
    "changes_text",
    metavar="removed=R,added=A,moved=M[,moved_m=D]",
    help="Also write a later version of the world: shares of the landmarks removed, added "
    "(shifted copies of poles and dashes) and moved by D metres (default 1–2 m), as "
    "NAME.later.EXT with its route, and the true changes as NAME.changes.csv.",
)
def world_cmd(
    output: Path,
    length_km: float | None,
    seed: int,
    params_path: Path | None,
    changes_text: str | None,
) -> None:
    """Generate a procedural German road (rural, towns, villages) as a landmark map.

    Markings by the German rules (dashes 6 m / 12 m outside towns, 3 m / 6 m inside, solid
    edge and centre lines, stop lines and arrows at junctions), lamp posts, delineators, signs
    and traffic lights; a village high street without markings. The driven lane's centreline
    is written beside the map as NAME.route.csv (a pose-track CSV with speed limit, urban flag,
    lane half width and opposite-lane offset), which `lbl simulate --map NAME…` drives by
    default.

    With --changes, a second version of the world as it is later — some landmarks gone, some
    new, some moved — beside it, for scoring map updates (`lbl map` of drives through each).

    \b
    Examples:
      lbl simulate world -o out/world.gpkg --length-km 20 --seed 1
      lbl simulate world -o out/w.gpkg --changes removed=0.05,added=0.05,moved=0.02,moved_m=1
    """
    from formats.io import atomic_set
    from formats.maps import map_format, write_map
    from formats.posetrack import write_route_csv
    from lbl.frames import LocalFrame
    from lbl.simulation.scenarios import changed_map
    from lbl.simulation.world import generate_world

    map_format(output, writing=True)
    csv = route_csv_for(output)
    changes = _parse_changes(changes_text) if changes_text is not None else None
    later = output.with_name(f"{output.stem}.later{output.suffix}")
    log_csv = output.with_name(f"{output.stem}.changes.csv")
    outputs = {"-o": output, "route": csv}
    if changes is not None:
        outputs |= {"later": later, "later route": route_csv_for(later), "changes": log_csv}
    check_paths(inputs={"--params": params_path}, outputs=outputs)
    params = _params(params_path, None, False)
    wp = params.world if length_km is None else replace(params.world, length_km=length_km)
    world = generate_world(
        wp, np.random.default_rng(seed), source=f"lbl simulate world --seed {seed}"
    )
    meta = replace(world.map.metadata, seed=seed)
    lmap = replace(world.map, metadata=meta)
    frame = LocalFrame(meta.lon0_deg, meta.lat0_deg)
    later_map, log = None, list[Any]()
    if changes is not None:  # a generator of its own: the world is the same with or without
        later_map, log = changed_map(lmap, changes, np.random.default_rng([seed, 1]))
    paths = (output, csv, *((later, route_csv_for(later), log_csv) if later_map else ()))
    with atomic_set(*paths) as tmps:  # the world(s), route(s) and changes: all or none
        t_map, t_csv, *t_later = tmps
        assert t_map is not None and t_csv is not None
        write_map(lmap, t_map)
        write_route_csv(world.route, frame, t_csv, params.t0_ns)
        if later_map is not None:
            t_lmap, t_lcsv, t_log = t_later
            assert t_lmap is not None and t_lcsv is not None and t_log is not None
            write_map(later_map, t_lmap)
            write_route_csv(world.route, frame, t_lcsv, params.t0_ns)
            _write_changes(log, t_log)
    km = world.route.length_m / 1000.0
    counts = lmap.counts()
    echo(
        f"world: {output} ({km:.2f} km, {len(lmap)} landmarks = {len(lmap) / km:.0f}/km: "
        + ", ".join(f"{k} {v}" for k, v in counts.items())
        + ")"
    )
    zones: dict[str, float] = {}
    for kind, (a, b) in zip(world.zone_kind, world.zone_range_m, strict=True):
        zones[str(kind)] = zones.get(str(kind), 0.0) + (b - a) / 1000.0
    echo("  zones: " + ", ".join(f"{k} {v:.1f} km" for k, v in zones.items()))
    echo(f"  route: {csv}")
    if later_map is not None:
        n = {c: sum(1 for x in log if x.change == c) for c in ("removed", "added", "moved")}
        echo(
            f"  later: {later} ({len(later_map)} landmarks: {n['removed']} removed, "
            f"{n['added']} added, {n['moved']} moved; changes: {log_csv})"
        )


__all__ = ["route_csv_for", "simulate"]
