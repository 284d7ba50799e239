"""``lbl evaluate``: spec §8 for poses from any localiser, against a drive's reference."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import numpy as np

from cli.common import check_paths, echo, echo_json, echo_written, written


@click.command("evaluate")
@click.argument("poses", type=click.Path(exists=True, dir_okay=False, path_type=Path))
@click.option(
    "--drive",
    "drive_path",
    required=True,
    type=click.Path(exists=True, file_okay=False, path_type=Path),
    help="The drive the poses are of (NAME.drive or plain-file folder) with its reference.",
)
@click.option(
    "--map",
    "map_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Draw this map under the trajectory in the report.",
)
@click.option("--name", default="LbL", show_default=True, help="Name of the localiser.")
@click.option("--report", type=click.Path(path_type=Path), help="Write the report (PDF).")
@click.option("--json", "as_json", is_flag=True, help="Print the figures as JSON.")
def evaluate(
    *,
    poses: Path,
    drive_path: Path,
    map_path: Path | None,
    name: str,
    report: Path | None,
    as_json: bool,
) -> None:
    """Evaluate POSES against the reference of a drive (spec §8), raw GNSS beside them.

    POSES is a pose track (spec §13.1): CSV with t_ns, lat, lon, heading_deg and optionally
    cov_xx, cov_xy, cov_yy, cov_hh and hpl_m, supported (the protection level and whether
    landmarks supported the pose) — written by `lbl localise` or by any other localiser — or
    the same columns as Parquet. Every pose is compared with the reference interpolated at its
    stamp; errors are split into longitudinal and lateral in the reference's vehicle frame.

    \b
    Example:
      lbl evaluate out/other-localiser.csv --drive out/sim-2 --report out/other.pdf
    """
    from cli.localise_cmd import read_any_drive, summary_lines
    from formats.maps import read_map
    from formats.posetrack import read_poses
    from formats.vehicle_config import default_vehicle_config
    from lbl.errors import InputError
    from lbl.evaluation import PoseSeries, gnss_series
    from lbl.evaluation import evaluate as run_evaluate
    from lbl.frames import LocalFrame
    from lbl.mapping import pose_track_buffer
    from reports.localisation_report import write_localisation_report

    check_paths(
        inputs={"POSES": poses, "--drive": drive_path, "--map": map_path},
        outputs={"--report": report},
    )
    track, extras = read_poses(poses)
    drive = read_any_drive(drive_path, default_vehicle_config())
    if drive.reference is None or len(drive.reference) == 0:
        raise InputError(
            "the drive has no reference: nothing to evaluate against", where=str(drive_path)
        )
    lmap = read_map(map_path) if map_path is not None else None
    if lmap is not None:
        frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
    else:
        frame = LocalFrame.around(drive.reference.lonlat_wgs84)
    series = PoseSeries.from_wgs84(
        name,
        frame,
        t_ns=track.t_ns,
        lonlat_wgs84=track.lonlat_wgs84,
        heading_deg=track.heading_deg,
        cov4=track.cov,
        hpl_m=extras.get("hpl_m"),
        supported=None if "supported" not in extras else extras["supported"] > 0.5,
    )
    ref = pose_track_buffer(drive.reference, frame, "reference")
    g = drive.gnss
    gnss = None
    if len(g):
        gnss = gnss_series(
            frame,
            t_ns=g.t_ns,
            lonlat_wgs84=g.lonlat_wgs84,
            heading_deg=g.heading_deg,
            sigma_m=g.sigma_m,
        )
    ev = run_evaluate(series, ref, gnss)
    if report is not None:
        write_localisation_report(
            ev,
            report,
            lmap=lmap,
            diagnostics=_diagnostics(track.t_ns, extras),
            settings={"poses": str(poses), "drive": drive.drive_id, "map": str(map_path or "")},
            title=f"{name} on {drive.drive_id}",
        )
    if as_json:
        echo_json({"poses": str(poses), "drive": drive.drive_id, **ev.as_dict()})
        return
    echo(f"evaluate: {len(ev.lbl.errors)} poses of {poses.name} against {drive.drive_id}")
    for line in summary_lines(ev):
        echo(line)
    echo_written(written(report))


def _diagnostics(t_ns: np.ndarray, extras: dict[str, np.ndarray]) -> Any:
    from reports.localisation_report import Diagnostics

    if not extras:
        return None
    nan = np.full(t_ns.shape[0], np.nan)
    return Diagnostics(
        t_ns=t_ns,
        particles=extras.get("particles", nan),
        ess=extras.get("ess", nan),
        observations=extras.get("observations", nan),
    )
