"""``lbl map``: the Tracking & Fusion Model over a drive → a landmark map."""

from __future__ import annotations

import contextlib
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import click

from cli.common import (
    SEED,
    DriveTimeBar,
    FiniteRange,
    ProgressBar,
    check_paths,
    compile_notice,
    dask_client_for,
    dask_options,
    echo,
    echo_json,
    echo_written,
    is_quiet,
    load_config,
    written,
)


def mml_line(mml: dict[str, dict[str, int]]) -> str:
    """What the MML did, one kind after the other: "PO 253 → 51 (revisits fused) → …"."""
    parts = []
    for kind in ("PO", "DL", "PL"):
        steps = [(step, n[kind]) for step, n in mml.items() if kind in n]
        if steps:
            chain = " → ".join(f"{n}" if step == "placed" else f"{n} ({step})" for step, n in steps)
            parts.append(f"{kind} {chain}")
    return "; ".join(parts)


@click.command("map")
@click.argument(
    "drives", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path)
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Map file to write; the format follows the extension: .gml .nds .csv .gpkg .geojson.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Vehicle config XML (default: the bundled test vehicle).",
)
@click.option(
    "--motion",
    type=click.Choice(["reference", "gnss"]),
    default="reference",
    show_default=True,
    help="What moves the tracks and places the map: the reference (mapping phase) or "
    "ego-motion with GNSS (much less precise).",
)
@click.option(
    "--sensors", help="Comma-separated sensors to use (default: those enabled in the config)."
)
@click.option(
    "--tracks",
    type=click.Path(path_type=Path),
    help="Also write the level-2 track stream (Parquet).",
)
@click.option(
    "--tracks-rate",
    type=FiniteRange(min=0.1, max=1000.0),
    default=10.0,
    show_default=True,
    help="Rate of the track stream, Hz.",
)
@click.option("--report", type=click.Path(path_type=Path), help="Write a PDF report.")
# the mapping draws no random numbers: a seed would change nothing. Kept, hidden, for the
# command lines that pass one; it is recorded in the map's metadata as before.
@click.option("--seed", type=SEED, hidden=True)
@dask_options
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def map_(
    *,
    drives: tuple[Path, ...],
    output: Path,
    config_path: str | None,
    motion: str,
    sensors: str | None,
    tracks: Path | None,
    tracks_rate: float,
    report: Path | None,
    seed: int | None,
    scheduler: str | None,
    workers: int | None,
    as_json: bool,
) -> None:
    """Build a landmark map from DRIVES (ingested NAME.drive folders): one drive, or several
    of the same roads fused into one map.

    Runs the Tracking & Fusion Model (spec §6): every sensor cycle is moved into the vehicle
    frame, associated with the tracks, and the SPRT decides which tracks are real. Confirmed
    tracks are written with the values of their highest belief, placed on the earth with the
    reference pose (or GNSS with --motion gnss). The map management then fuses landmarks
    written twice (revisits), drops poles and dashes that later passes did not confirm again,
    joins solid-line fragments and drops short single-sensor lines (settings: <tfm> in the
    vehicle config; docs/tfm.md); the summary line says how many each step kept.

    With several drives each is mapped on its own, then the drive maps are aligned (a rigid
    offset per drive, fitted robustly to the landmarks it shares with the others), fused
    (information-weighted, the same gates) and every landmark gets its evidence: in how many
    drives it was in view and was seen, first and last seen, and a pass-level SPRT belief; a
    landmark the other drives passed without seeing it is dropped (docs/fleet.md). The drives
    are mapped as Dask tasks, side by side (--workers, --scheduler; the same map, to the bit,
    as --workers 0), and the fusion runs as a tree of pairwise tasks; every drive map is kept in
    MAP.drive-maps/ until MAP is written, so that an interrupted run resumes from the drives
    already mapped.

    \b
    Examples:
      lbl map out/karlsruhe.drive -o out/karlsruhe-map.gpkg --report out/map.pdf
      lbl map out/day-*.drive -o out/fleet-map.gpkg --motion gnss
    """
    if len(drives) > 1:
        _map_fleet(
            drives, output, config_path=config_path, motion=motion, sensors=sensors,
            options=(tracks, report, seed), dask=(scheduler, workers), as_json=as_json,
        )  # fmt: skip
        return
    (drive,) = drives
    from formats.drive import read_drive
    from formats.io import atomic_set
    from formats.maps import write_map
    from formats.tracks import TrackStreamWriter
    from lbl.mapping import MotionSource, build_map
    from lbl.sprt import SprtThresholds
    from reports.map_report import write_map_report

    check_map_name(output)
    check_paths(
        inputs={"DRIVE": drive, "--config": config_path},
        outputs={"-o": output, "--tracks": tracks, "--report": report},
    )
    cfg = load_config(config_path, seed=seed, sensors=sensors, drives=[drive])
    compile_notice()
    data = read_drive(drive)
    bar = DriveTimeBar("mapping")
    with contextlib.ExitStack() as stack:
        writer = None
        if tracks is not None:
            meta = {"drive": data.drive_id, "config_sha256": cfg.sha256, "seed": str(cfg.seed)}
            writer = stack.enter_context(TrackStreamWriter(tracks, metadata=meta))
        try:
            result = build_map(
                data,
                cfg,
                source=MotionSource(motion),
                progress=bar,
                on_tracks=writer.add if writer else None,
                output_rate_hz=tracks_rate,
            )
        finally:
            bar.close()
    with atomic_set(output, report) as (t_map, t_pdf):
        assert t_map is not None
        write_map(result.map, t_map)
        if t_pdf is not None:
            thresholds = SprtThresholds.from_config(cfg.sprt)
            write_map_report(result, t_pdf, thresholds=thresholds, title=data.drive_id)
    s = result.stats
    summary = {
        "drive": data.drive_id,
        "map": str(output),
        "landmarks": result.map.counts(),
        "created": s.created,
        "confirmed": s.confirmed,
        "deleted_tentative": s.deleted_tentative,
        "deleted_confirmed": s.deleted_confirmed,
        "cycles": s.cycles,
        "mml": result.mml,
        "seed": cfg.seed,
        "written": (files := written(output, tracks, report)),
    }
    if as_json:
        echo_json(summary)
        return
    counts = ", ".join(f"{k} {v}" for k, v in result.map.counts().items())
    echo(f"map: {output} ({counts}) from {s.cycles} sensor cycles of {data.drive_id}")
    created = sum(s.created.values())
    confirmed, deleted = sum(s.confirmed.values()), sum(s.deleted_tentative.values())
    echo(f"tracks: {created} created, {confirmed} confirmed, {deleted} deleted unconfirmed")
    echo(f"map management: {mml_line(result.mml)}")
    echo_written(files)


def _map_fleet(
    drives: tuple[Path, ...],
    output: Path,
    *,
    config_path: str | None,
    motion: str,
    sensors: str | None,
    options: tuple[Path | None, Path | None, int | None],
    dask: tuple[str | None, int | None],
    as_json: bool,
) -> None:
    """``lbl map`` of several drives: one map each, aligned and fused (lbl.fleet)."""
    from cli.fleet_engine import dask_reduce
    from formats.drivemaps import drive_maps_dir, remove_drive_maps
    from formats.maps import write_map
    from lbl.errors import UsageError
    from lbl.fleet import FleetConfig, fuse_drive_maps
    from lbl.mapping import MotionSource

    tracks, report, seed = options
    if tracks is not None or report is not None:
        flag = "--tracks" if tracks is not None else "--report"
        raise UsageError(f"{flag} is for one drive: map the drives one by one for it")
    refuse_repeated(drives)
    check_map_name(output)
    inputs = {f"DRIVE {i + 1}": d for i, d in enumerate(drives)}
    check_paths(inputs={**inputs, "--config": config_path}, outputs={"-o": output})
    cfg = load_config(config_path, seed=seed, sensors=sensors, drives=list(drives))
    compile_notice()
    scheduler, workers = dask
    with dask_client_for(scheduler, workers, tasks=len(drives)) as client:
        drive_maps = map_each(drives, cfg, motion, frame=None, output=output, client=client)
        fleet = fuse_drive_maps(
            drive_maps, cfg, FleetConfig.for_motion(MotionSource(motion)),
            reduce=dask_reduce(client) if client is not None else None,
        )  # fmt: skip
    write_map(fleet.map, output)
    remove_drive_maps(drive_maps_dir(output))
    drives_info: list[dict[str, Any]] = [
        {
            "drive": m.drive_id,
            "landmarks": m.map.counts(),
            "offset_m": [round(float(v), 3) for v in fleet.alignments[i].mean_shift_m],
            "offset_deg": round(math.degrees(fleet.alignments[i].yaw_rad), 4),
            "pairs": int(fleet.pairs[i]),
            "placement_sigma_m": round(float(fleet.placement_sigma_m[i]), 3),
        }
        for i, m in enumerate(drive_maps)
    ]
    summary = {
        "drives": drives_info,
        "map": str(output),
        "landmarks": fleet.map.counts(),
        "fusion": fleet.counts,
        "registration_sigma_m": round(fleet.map.metadata.registration_sigma_m, 4),
        "seed": cfg.seed,
        "written": (files := written(output)),
    }
    if as_json:
        echo_json(summary)
        return
    for d in drives_info:
        echo(
            f"drive {d['drive']}: {_counts(d['landmarks'])}; offset {d['offset_m'][0]:+.2f} "
            f"{d['offset_m'][1]:+.2f} m {d['offset_deg']:+.3f}° from {d['pairs']} pairs, "
            f"placement σ {d['placement_sigma_m']:.2f} m"
        )
    steps = " → ".join(f"{_counts(fleet.counts[s])} ({s})" for s in ("drives", "fused", "kept"))
    echo(f"fusion: {steps}")
    echo(
        f"map: {output} ({_counts(fleet.map.counts())}) from {len(drives)} drives, placed to "
        f"{fleet.map.metadata.registration_sigma_m:.3f} m per axis as a whole (their mean's σ)"
    )
    echo_written(files)


def map_each(
    drives: Sequence[Path],
    cfg: Any,
    motion: str,
    *,
    frame: Any,
    output: Path,
    client: Any | None,
) -> list[Any]:
    """Every drive mapped on its own in one ENU frame (``None``: the first drive's): the
    :class:`lbl.fleet.DriveMap` of each, for a fusion or an update. Serially with a progress bar
    per drive (``client`` None) or as Dask tasks with a bar over the drives; each drive map is
    kept beside ``output`` until the result is written, so that a run interrupted resumes from
    the drives already mapped (:mod:`cli.fleet_engine`)."""
    from cli.fleet_engine import FleetContext, map_drive, map_drives
    from formats.drivemaps import drive_maps_dir, prepare_drive_maps_dir

    if frame is None:  # the first drive's, as lbl.mapping.frame_for
        from formats.drive import read_placement_track
        from lbl.frames import LocalFrame

        frame = LocalFrame.around(read_placement_track(drives[0]).lonlat_wgs84)
    ctx = FleetContext(cfg, motion, frame)
    folder = drive_maps_dir(output)
    prepare_drive_maps_dir(folder)
    bar = ProgressBar("mapping drives", "drives") if client is not None else None

    def on_done(done: int, total: int) -> None:
        if done and not started and not is_quiet():
            click.echo(f"resuming: {done} of {total} drives mapped already ({folder})", err=True)
        started.append(True)
        if bar is not None:
            bar(done, total)

    def with_bar(task: Any, ctx: Any) -> Any:
        drive_bar = DriveTimeBar(f"mapping {task.index + 1}/{len(drives)}")
        try:
            return map_drive(task, ctx, progress=drive_bar)
        finally:
            drive_bar.close()

    started: list[bool] = []
    try:
        return map_drives(drives, ctx, cache_dir=folder, client=client, on_done=on_done,
                          run_one=map_drive if client is not None else with_bar)  # fmt: skip
    finally:
        if bar is not None:
            bar.close()
        with contextlib.suppress(OSError):  # nothing kept: no folder left behind
            folder.rmdir()


def refuse_repeated(drives: Sequence[Path]) -> None:
    """A usage error for a drive given twice, however spelled (../x, ./x/ and a symlink to x
    are all x)."""
    from lbl.errors import UsageError

    real = [d.resolve() for d in drives]
    dupes = [d for d, r in zip(drives, real, strict=True) if real.count(r) > 1]
    if dupes:
        raise UsageError(f"drive given twice: {dupes[0]} ({real[drives.index(dupes[0])]})")


def check_map_name(output: Path, command: str = "lbl map") -> None:
    """A map file name with a known extension, before the work (``-`` is no file here)."""
    from formats.maps import map_format
    from lbl.errors import UsageError

    if str(output) == "-":
        raise UsageError(
            f"{command} writes a file, not standard output",
            hint="give -o a name ending in .gml .nds .csv .gpkg or .geojson; "
            "`lbl convert MAP - --to geojson` prints a map",
        )
    map_format(output, writing=True)


def _counts(c: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in c.items())
