"""One simulated drive: trajectory → motion sources → sensors → a :class:`~lbl.drive.Drive`.

:func:`simulate` returns a :class:`SimResult` with the drive *and* the truth behind it (true
trajectory, every error drawn, which map landmark each detection is); :func:`simulate_drive`
returns only the drive. Random draws come from independent child generators spawned from the
one given (route, reference, GNSS, odometry, parked cars, wear, one per sensor), so equal seeds
give identical drives and changing, say, a sensor parameter leaves the trajectory unchanged.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Mapping
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from lbl.config import SensorConfig, VehicleConfig
from lbl.drive import Detections, Drive, EgoMotion, GnssTrack
from lbl.error_models import sensor_covariance
from lbl.errors import ConfigError
from lbl.frames import LocalFrame, yaw_to_bearing
from lbl.landmarks import IntArray, Kind, LandmarkMap, LandmarkTable, Level
from lbl.simulation.clutter import simulate_clutter
from lbl.simulation.motion import (
    GnssSim,
    OdometrySim,
    ReferenceSim,
    simulate_egomotion,
    simulate_gnss,
    simulate_reference,
)
from lbl.simulation.occlusion import ParkedCars, park_cars
from lbl.simulation.params import SimParams, WeatherEffect, params_to_dict
from lbl.simulation.route import RoutePath, stop_line_positions
from lbl.simulation.sensors import KindRows, SensorRun, prepare_world, simulate_sensor
from lbl.simulation.trajectory import Trajectory, plan_trajectory

__all__ = [
    "Progress",
    "SimResult",
    "front_camera_names",
    "seen_map",
    "simulate",
    "simulate_drive",
]

#: ``progress(stage, done, total)``: called as the simulation proceeds.
Progress = Callable[[str, int, int], None]


@dataclass(frozen=True, eq=False)
class SimResult:
    """A simulated drive and its truth.

    Attributes:
        drive: the drive, as a logger would have recorded it.
        trajectory: the true motion.
        frame: the ENU frame of the map (and of every ENU array here).
        reference, gnss, odometry: the motion sources with their errors.
        sensors: per sensor name, its run (cycles, real mounting, opportunities).
        cars: the parked cars.
        truth: per kind, (rows,) the map row each detection of ``drive.detections`` shows
            (−1 = false detection), aligned with the drive's tables.
        ghost: per kind, (rows,) the ghost id of persistent false detections (−1 = none).
        cycle_meas_t_ns: (C,) measurement time of each cycle of ``drive.detections``.
    """

    drive: Drive
    trajectory: Trajectory
    frame: LocalFrame
    reference: ReferenceSim
    gnss: GnssSim
    odometry: OdometrySim
    sensors: dict[str, SensorRun]
    cars: ParkedCars
    truth: dict[Kind, IntArray]
    ghost: dict[Kind, IntArray]
    cycle_meas_t_ns: IntArray


def front_camera_names(config: VehicleConfig, names: tuple[str, ...] = ()) -> set[str]:
    """The sensors the weather's ``front`` effect applies to (see ``SensorSimParams``)."""
    if names:
        unknown = sorted(set(names) - set(config.sensor_names))
        if unknown:
            raise ConfigError(f"front_camera names unknown sensors {unknown}")
        return set(names)
    return {
        s.name
        for s in config.sensors
        if s.error_model.model == "camera"
        and abs(((s.mounting.yaw_deg + 180.0) % 360.0) - 180.0) < 45.0
        and s.error_model.focal_px >= 1000.0
    }


def _sensors(config: VehicleConfig, params: SimParams) -> tuple[SensorConfig, ...]:
    only = params.sensors.sensors
    if not only:
        return config.sensors
    unknown = sorted(set(only) - set(config.sensor_names))
    if unknown:
        raise ConfigError(
            f"simulation parameter sensors.sensors names unknown sensors {unknown}",
            hint=f"known: {', '.join(config.sensor_names)}",
        )
    return tuple(s for s in config.sensors if s.name in only)


def _half_width(traj: Trajectory, path: RoutePath) -> NDArray[np.float64]:
    """Lane half width at each trajectory sample (nearest path vertex by distance driven)."""
    from lbl.markings import arc_length

    acc = arc_length(path.xy_enu)
    s = np.clip(traj.s_m * acc[-1] / max(float(traj.s_m[-1]), 1e-9), 0.0, acc[-1])
    return np.asarray(np.interp(s, acc, path.half_width_m), dtype=np.float64)


def _stop_distances(traj: Trajectory) -> NDArray[np.float64]:
    """Distance driven at each standstill, metres."""
    if traj.stops.size == 0:
        return np.zeros(0)
    t = traj.t_ns[0] + np.round(traj.stops[:, 0] * 1e9).astype(np.int64)
    i = np.clip(np.searchsorted(traj.t_ns, t), 0, len(traj) - 1)
    return np.asarray(traj.s_m[i], dtype=np.float64)


def _table(kind: Kind, runs: list[tuple[SensorRun, KindRows]], write_cov: bool) -> LandmarkTable:
    tabs = []
    for run, rows in runs:
        n = len(rows)
        if n == 0:
            continue
        offsets = np.concatenate([[0], np.cumsum(rows.counts)]).astype(np.int64)
        if write_cov:
            cov = sensor_covariance(run.sensor, rows.xy_srf)
        else:
            cov = np.full((rows.xy_srf.shape[0], 2, 2), np.nan)
        tabs.append(
            LandmarkTable(
                kind=kind,
                xy=rows.xy_srf.astype(np.float64),
                cov=cov,
                offsets=offsets,
                ids=np.full(n, -1, dtype=np.int64),
                subtype=rows.subtype.astype(np.str_),
                timestamp_ns=run.cycle_t_ns[rows.cycle].astype(np.int64),
                sensor=np.full(n, run.sensor.name),
                belief=np.zeros(n),
                length=rows.length.astype(np.float64),
                width=rows.width.astype(np.float64),
                diameter=rows.diameter.astype(np.float64),
                height=rows.height.astype(np.float64),
                level=Level.MEASUREMENT,
            )
        )
    return LandmarkTable.concat(tabs) if tabs else LandmarkTable.empty(kind)


def _detections(
    runs: list[tuple[SensorRun, dict[Kind, KindRows]]], write_cov: bool, rng: np.random.Generator
) -> tuple[Detections, dict[Kind, IntArray], dict[Kind, IntArray], IntArray]:
    tables: dict[Kind, LandmarkTable] = {}
    truth: dict[Kind, IntArray] = {}
    ghost: dict[Kind, IntArray] = {}
    for kind in Kind:
        pairs = [(run, rows[kind]) for run, rows in runs if kind in rows]
        table = _table(kind, pairs, write_cov)
        tr = np.concatenate([r.truth for _run, r in pairs if len(r)] or [np.zeros(0, np.int64)])
        gh = np.concatenate([r.ghost for _run, r in pairs if len(r)] or [np.zeros(0, np.int64)])
        # canonical order (stamp, sensor) with the rows of one cycle in random order
        order = np.lexsort((rng.random(len(table)), table.sensor, table.timestamp_ns))
        tables[kind] = table.take(order)
        truth[kind], ghost[kind] = tr[order], gh[order]
    ct = np.concatenate([run.cycle_t_ns for run, _rows in runs] or [np.zeros(0, np.int64)])
    cm = np.concatenate([run.meas_t_ns for run, _rows in runs] or [np.zeros(0, np.int64)])
    cs = np.concatenate(
        [np.full(run.cycle_t_ns.shape[0], run.sensor.name) for run, _r in runs]
        or [np.zeros(0, dtype=np.str_)]
    )
    order = np.lexsort((cs, ct))
    det = Detections(tables, ct[order].astype(np.int64), cs[order].astype(np.str_))
    return det, truth, ghost, cm[order].astype(np.int64)


def _tracks(frame: LocalFrame, ref: ReferenceSim, gnss: GnssSim) -> tuple[GnssTrack, GnssTrack]:
    reference = GnssTrack.build(
        ref.t_ns,
        frame.to_wgs84(ref.pose_enu[:, :2]),
        heading_deg=yaw_to_bearing(ref.pose_enu[:, 2]),
    )
    fixes = GnssTrack.build(
        gnss.t_ns,
        frame.to_wgs84(gnss.xy_enu),
        heading_deg=yaw_to_bearing(gnss.yaw_rad),
        speed_mps=gnss.speed_mps,
        sigma_m=gnss.sigma_m,
    )
    return reference, fixes


def _metadata(
    params: SimParams,
    traj: Trajectory,
    frame: LocalFrame,
    *,
    runs: list[tuple[SensorRun, dict[Kind, KindRows]]],
    gnss: GnssSim,
    cars: ParkedCars,
) -> dict[str, object]:
    return {
        "weather": params.weather,
        "frame": frame.as_dict(),
        "duration_s": round(traj.duration_s, 3),
        "distance_m": round(float(traj.s_m[-1]), 3),
        "unmapped_distance_m": round(float(np.sum(np.diff(traj.s_m)[~traj.mapped[1:]])), 3),
        "stops": int(traj.stops.shape[0]),
        "parked_cars": len(cars),
        "gnss_multipath_events": int(gnss.multipath.shape[0]),
        "gnss_outages": int(gnss.outages.shape[0]),
        "sensors": {
            run.sensor.name: {
                "bias_srf_m": [round(float(v), 6) for v in run.frame.bias_srf],
                "mount_yaw_error_deg": round(float(np.degrees(run.frame.yaw_error_rad)), 6),
                "cycles": int(run.cycle_t_ns.shape[0]),
            }
            for run, _rows in runs
        },
        "params": params_to_dict(params),
    }


def simulate(
    lmap: LandmarkMap,
    route: RoutePath | Trajectory,
    config: VehicleConfig,
    params: SimParams,
    rng: np.random.Generator,
    *,
    drive_id: str = "simulated",
    config_name: str = "",
    config_sha256: str = "",
    extra: Mapping[str, object] | None = None,
    progress: Progress | None = None,
) -> SimResult:
    """Simulate a drive through a ground-truth map.

    Args:
        lmap: the ground truth (ENU of its origin); every landmark the sensors can see.
        route: the lane-centre path to drive (the driver model times it), or a ready
            trajectory in the same frame (a replayed track).
        config: the vehicle: its sensors, mountings, FOVs, rates, latencies, error models and
            SPRT P_D (the base detection probabilities).
        params: every simulation parameter.
        rng: the one random generator; independent children are spawned from it.
        drive_id, config_name, config_sha256: drive metadata.
        extra: further metadata for ``drive.extra["simulation"]`` (seed, map file, …).
        progress: optional callback ``(stage, done, total)``.

    Returns:
        The drive and its truth.
    """
    frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
    streams = rng.spawn(7)
    sensors = _sensors(config, params)
    if progress:
        progress("route", 0, 1)
    if isinstance(route, Trajectory):
        traj, path = route, None
    else:
        stops = stop_line_positions(route, lmap)
        traj = plan_trajectory(
            route,
            stops,
            params.route,
            streams[0],
            t0_ns=params.t0_ns,
            rate_hz=params.reference.rate_hz,
        )
        path = route
    ref = simulate_reference(traj, params.reference, streams[1])
    gnss = simulate_gnss(traj, params.gnss, streams[2])
    odo = simulate_egomotion(traj, params.egomotion, streams[3])
    hw = _half_width(traj, path) if path is not None else np.full(len(traj), 1.75)
    cars = park_cars(traj, hw, params.occlusion, streams[4], _stop_distances(traj))
    world = prepare_world(lmap, cars, params.sensors, streams[5])
    front = front_camera_names(config, params.sensors.front_camera)
    preset = params.weather_preset
    sensor_rngs = streams[6].spawn(len(sensors))
    total = sum(int(traj.duration_s * s.rate_hz) + 1 for s in sensors)
    done = 0
    runs: list[tuple[SensorRun, dict[Kind, KindRows]]] = []
    next_ghost = 0
    for s, srng in zip(sensors, sensor_rngs, strict=True):
        effect: WeatherEffect = preset.front if s.name in front else preset.other

        def tick(n: int, _s: str = s.name) -> None:
            nonlocal done
            done += n
            if progress:
                progress(f"sensor {_s}", done, total)

        run = simulate_sensor(s, world, traj, params.sensors, effect, rng=srng, progress=tick)
        false, next_ghost = simulate_clutter(
            run, traj.at(run.meas_t_ns), params.sensors, effect, srng, first_ghost_id=next_ghost
        )
        rows = {k: KindRows.concat([run.rows[k], false[k]]) for k in false}
        runs.append((run, rows))
    det, truth, ghost, meas = _detections(runs, params.sensors.write_cov, streams[6])
    reference, fixes = _tracks(frame, ref, gnss)
    meta: dict[str, object] = dict(extra or {})
    meta.update(_metadata(params, traj, frame, runs=runs, gnss=gnss, cars=cars))
    drive = Drive(
        drive_id=drive_id,
        gnss=fixes,
        egomotion=EgoMotion.build(
            odo.t_ns, odo.pose_occs, speed_mps=odo.speed_mps, yaw_rate_rps=odo.yaw_rate_rps
        ),
        reference=reference,
        detections=det,
        weather=params.weather,
        config_name=config_name,
        notes="simulated by lbl simulate (ground truth known; see extra.simulation)",
        extra={"simulation": meta},
        config_sha256=config_sha256,
    )
    return SimResult(
        drive,
        traj,
        frame,
        ref,
        gnss,
        odo,
        {r.sensor.name: r for r, _ in runs},
        cars,
        truth,
        ghost,
        meas,
    )


def seen_map(
    res: SimResult,
    lmap: LandmarkMap,
    sensors: Iterable[str] | None = None,
    min_cycles: int = 3,
) -> LandmarkMap:
    """The ground truth restricted to what the sensors could have mapped.

    A landmark is kept if, in at least ``min_cycles`` cycles of the given sensors together, it
    was inside a FOV and not hidden by a parked car (for PL: some piece of it). This is the
    fair reference for mapping scores (precision/recall): a landmark of the map that no sensor
    ever saw — the far side of a dual carriageway, a side road — cannot be in a mapped map.

    Args:
        res: a simulation result.
        lmap: the map it was simulated with.
        sensors: sensor names (default: every simulated sensor).
        min_cycles: cycles in view needed.

    Raises:
        ConfigError: a sensor that was not simulated.
    """
    names = list(res.sensors) if sensors is None else list(sensors)
    unknown = sorted(set(names) - set(res.sensors))
    if unknown:
        raise ConfigError(
            f"sensors {unknown} were not simulated", hint=f"known: {sorted(res.sensors)}"
        )
    tables = {}
    for kind in Kind:
        count = np.zeros(len(lmap[kind]), dtype=np.int64)
        for n in names:
            count += res.sensors[n].seen[kind]
        tables[kind] = lmap[kind].take(count >= min_cycles)
    return LandmarkMap(
        tables,
        replace(
            lmap.metadata,
            notes=(lmap.metadata.notes + "; " if lmap.metadata.notes else "")
            + f"restricted to landmarks seen by {', '.join(names)} in ≥ {min_cycles} cycles",
        ),
    )


def simulate_drive(
    lmap: LandmarkMap,
    route: RoutePath | Trajectory,
    config: VehicleConfig,
    params: SimParams,
    rng: np.random.Generator,
    **kwargs: object,
) -> Drive:
    """The drive of :func:`simulate` without the truth (same arguments)."""
    return simulate(lmap, route, config, params, rng, **kwargs).drive  # type: ignore[arg-type]
