"""``lbl map``: the Tracking & Fusion Model over a drive → a landmark map."""

from __future__ import annotations

import contextlib
from pathlib import Path

import click

from cli.common import (
    SEED,
    DriveTimeBar,
    FiniteRange,
    check_paths,
    compile_notice,
    echo,
    echo_json,
    echo_written,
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
@click.argument("drive", type=click.Path(exists=True, file_okay=False, path_type=Path))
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
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def map_(
    *,
    drive: Path,
    output: Path,
    config_path: str | None,
    motion: str,
    sensors: str | None,
    tracks: Path | None,
    tracks_rate: float,
    report: Path | None,
    seed: int | None,
    as_json: bool,
) -> None:
    """Build a landmark map from DRIVE (an ingested NAME.drive folder).

    Runs the Tracking & Fusion Model (spec §6): every sensor cycle is moved into the vehicle
    frame, associated with the tracks, and the SPRT decides which tracks are real. Confirmed
    tracks are written with the values of their highest belief, placed on the earth with the
    reference pose (or GNSS with --motion gnss). The map management then fuses landmarks
    written twice (revisits), drops poles and dashes that later passes did not confirm again,
    joins solid-line fragments and drops short single-sensor lines (settings: <tfm> in the
    vehicle config; docs/tfm.md); the summary line says how many each step kept.

    \b
    Example:
      lbl map out/karlsruhe.drive -o out/karlsruhe-map.gpkg --report out/map.pdf
    """
    from formats.drive import read_drive
    from formats.io import atomic_set
    from formats.maps import map_format, write_map
    from formats.tracks import TrackStreamWriter
    from lbl.mapping import MotionSource, build_map
    from lbl.sprt import SprtThresholds
    from reports.map_report import write_map_report

    map_format(output, writing=True)  # fail on a bad extension before the work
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
