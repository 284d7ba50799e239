"""``lbl evaluate``: spec §8 for poses from any localiser, against a drive's reference."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import click
import numpy as np

from cli.common import check_paths, echo, echo_json, echo_written, written

#: Optional diagnostic columns a pose track may carry (``lbl localise`` writes them).
DIAGNOSTIC_COLUMNS = ("particles", "ess", "observations")
#: The integrity columns of `lbl localise` (spec §8 **[beyond]**), read when present.
INTEGRITY_COLUMNS = ("hpl_m", "supported")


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


def read_poses(path: Path) -> tuple[Any, dict[str, np.ndarray]]:
    """A pose track (CSV or Parquet) and its diagnostic columns, if any."""
    import pandas as pd

    from formats.posetrack import COV_COLUMNS, REQUIRED, PoseTrack, read_posetrack
    from lbl.errors import FormatError, InputError

    suffix = path.suffix.lower()
    if suffix == ".csv":
        track = read_posetrack(path)
        header = pd.read_csv(path, nrows=0).columns
        cols = [c for c in DIAGNOSTIC_COLUMNS + INTEGRITY_COLUMNS if c in header]
        df = pd.read_csv(path, usecols=cols) if cols else pd.DataFrame()
    elif suffix == ".parquet":
        try:
            df = pd.read_parquet(path)
        except (OSError, ValueError) as exc:
            raise FormatError(f"cannot read pose track: {exc}", where=str(path)) from None
        missing = [c for c in REQUIRED if c not in df.columns]
        if missing:
            raise InputError(f"missing column(s) {', '.join(missing)}", where=str(path))
        cov = np.column_stack(
            [
                df[c].to_numpy(float) if c in df.columns else np.full(len(df), np.nan)
                for c in COV_COLUMNS
            ]
        )
        track = PoseTrack.build(
            df["t_ns"].to_numpy(np.int64),
            np.column_stack([df["lon"].to_numpy(float), df["lat"].to_numpy(float)]),
            df["heading_deg"].to_numpy(float),
            cov,
        )
        if not np.all(np.isfinite(track.lonlat_wgs84)):
            raise InputError("non-finite lat/lon in the pose track", where=str(path))
    else:
        raise InputError(
            f"unknown pose-track extension {path.suffix!r}",
            where=str(path),
            hint="use .csv or .parquet",
        )
    extras = {
        c: df[c].to_numpy(float) for c in DIAGNOSTIC_COLUMNS + INTEGRITY_COLUMNS if c in df.columns
    }
    return track, extras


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
