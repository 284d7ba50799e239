"""``lbl update``: a map brought up to date by new drives (docs/fleet.md)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click

from cli.common import (
    check_paths,
    compile_notice,
    dask_client_for,
    dask_options,
    echo,
    echo_json,
    echo_written,
    load_config,
    written,
)


@click.command("update")
@click.argument(
    "map_path", metavar="MAP", type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@click.argument(
    "drives", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path)
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="The updated map (.gml .nds .csv .gpkg .geojson).",
)
@click.option(
    "--changes",
    "changes_path",
    type=click.Path(path_type=Path),
    help="Also write every landmark's change (kept, removed, added, moved) as GeoJSON points.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Vehicle config XML (default: the one the drives record, else the bundled one).",
)
@click.option(
    "--motion",
    type=click.Choice(["reference", "gnss"]),
    default="reference",
    show_default=True,
    help="What placed the new drives' maps: the reference, or ego-motion with GNSS.",
)
@click.option(
    "--report", type=click.Path(path_type=Path), help="Write a PDF of the changes on the route."
)
@dask_options
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def update(
    *,
    map_path: Path,
    drives: tuple[Path, ...],
    output: Path,
    changes_path: Path | None,
    config_path: str | None,
    motion: str,
    report: Path | None,
    scheduler: str | None,
    workers: int | None,
    as_json: bool,
) -> None:
    """Update MAP with DRIVES (ingested NAME.drive folders) of the same roads.

    Each drive is mapped, aligned to MAP (which stays the frame) and fused with the others and
    with MAP. A landmark seen again keeps its id and its evidence grows; one the drives passed
    without seeing it three times in a row is removed (a change detector over the passes); one
    only the new drives have is added once three drives confirm it; a removed and an added one
    within 3 m are one that moved (it keeps its id). docs/fleet.md has the rules. The drives
    are mapped as Dask tasks (--workers, --scheduler; as in lbl map DRIVE…), each drive map
    kept in NEW_MAP.drive-maps/ until NEW_MAP is written: an interrupted run resumes there.

    \b
    Example:
      lbl update out/map.gpkg out/later-*.drive -o out/map-new.gpkg \
          --changes out/changes.geojson --report out/update.pdf
    """
    from cli.map_cmd import check_map_name, map_each, refuse_repeated
    from formats.changes import write_changes_geojson
    from formats.drivemaps import drive_maps_dir, remove_drive_maps
    from formats.io import atomic_set
    from formats.maps import read_map, write_map
    from lbl.fleet import FleetConfig
    from lbl.frames import LocalFrame
    from lbl.map_update import UpdateConfig, update_map
    from lbl.mapping import MotionSource

    check_map_name(output, command="lbl update")
    refuse_repeated(drives)
    inputs = {"MAP": map_path, **{f"DRIVE {i + 1}": d for i, d in enumerate(drives)}}
    check_paths(
        inputs={**inputs, "--config": config_path},
        outputs={"-o": output, "--changes": changes_path, "--report": report},
        suffixes={"--changes": (".geojson", ".json")},
    )
    cfg = load_config(config_path, drives=list(drives))
    old = read_map(map_path)
    frame = LocalFrame(old.metadata.lon0_deg, old.metadata.lat0_deg)
    compile_notice()
    with dask_client_for(scheduler, workers, tasks=len(drives)) as client:
        maps = map_each(drives, cfg, motion, frame=frame, output=output, client=client)
    result = update_map(
        old, maps, cfg, UpdateConfig(fleet=FleetConfig.for_motion(MotionSource(motion)))
    )
    with atomic_set(output, changes_path, report) as (t_map, t_changes, t_pdf):
        assert t_map is not None
        write_map(result.map, t_map)
        if t_changes is not None:
            write_changes_geojson(result.changes, frame, t_changes)
        if t_pdf is not None:
            from reports.update_report import write_update_report

            write_update_report(result, t_pdf, title=f"lbl update {map_path.name}")
    remove_drive_maps(drive_maps_dir(output))
    counts = result.counts()
    summary: dict[str, Any] = {
        "map": str(output),
        "landmarks": result.map.counts(),
        "changes": counts,
        "drives": [m.drive_id for m in maps],
        "written": (files := written(output, changes_path, report)),
    }
    if as_json:
        echo_json(summary)
        return
    echo(
        f"update: {map_path} with {len(maps)} drive(s): {counts['kept']} kept, "
        f"{counts['removed']} removed, {counts['added']} added, {counts['moved']} moved"
    )
    lm = result.map.counts()
    echo(f"map: {output} ({', '.join(f'{k} {v}' for k, v in lm.items())})")
    echo_written(files)
