"""``lbl localise``: the localisation phase — TFM on ego-motion, particle filter in a map."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

import click
import numpy as np

from cli.common import (
    DEFAULT_RESAMPLE_MIN_M,
    SEED,
    DriveTimeBar,
    FiniteRange,
    check_paths,
    compile_notice,
    echo,
    echo_json,
    echo_written,
    gnss_model_option,
    load_config,
    written,
)

#: Pose outputs by extension.
POSE_SUFFIXES = (".csv", ".parquet")


@click.command("localise")
@click.argument("drive", type=click.Path(exists=True, file_okay=False, path_type=Path))
@click.option(
    "--map",
    "map_path",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="Landmark map to localise in (.gml .nds .csv .gpkg .geojson .osm). Without it the "
    "output is GNSS + odometry only.",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Pose track to write: .csv (spec §13.1, with a .csv.meta.json sidecar) or .parquet; "
    "a GeoPackage track (.gpkg) is written beside it.",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Vehicle config XML (default: the bundled test vehicle).",
)
@click.option(
    "--sensors", help="Comma-separated sensors to use (default: those enabled in the config)."
)
@click.option(
    "--particles",
    type=click.IntRange(min=1, max=1_000_000),
    help="Largest particle count F_max (F_min becomes min(F_min, N)); at most 10⁶, which "
    "already takes gigabytes (the sensor model keeps particles × observations × landmarks).",
)
@click.option("--seed", type=SEED, help="Seed of every random draw (default: the config's).")
@click.option(
    "--rate",
    type=FiniteRange(min=0.1, max=1000.0),
    help="Output rate, Hz (default: the config's PLM rate, 10 Hz).",
)
@click.option(
    "--gnss-latency",
    default="auto",
    show_default=True,
    callback=lambda _ctx, _param, value: _latency(value),
    help="How late the GNSS stamps are, seconds (0 … 1): a fix stamped t is valid at "
    "t − latency (a receiver's output delay; the comma2k19 u-blox shows about 0.1 s). 'auto' "
    "estimates it from the drive by aligning the fixes with the odometry, and uses it only "
    "where it clearly fits better than none.",
)
@click.option(
    "--gnss-sigma-scale",
    type=FiniteRange(min=0.0, min_open=True, max=100.0),
    default=1.0,
    show_default=True,
    help="Factor on the GNSS σ in the particle weights (> 1 weakens the GNSS further).",
)
@click.option(
    "--gnss-tau",
    "gnss_tau_s",
    type=FiniteRange(min=0.0, max=3600.0),
    default=30.0,
    show_default=True,
    help="Correlation time of the GNSS error, seconds (single-point receivers: tens of "
    "seconds; 0: white noise). The fixes are decorrelated with it, and multipath runs are told "
    "from its drift.",
)
@gnss_model_option
@click.option(
    "--gyro-bias/--no-gyro-bias",
    default=True,
    show_default=True,
    help="Estimate the odometry's yaw-rate bias from the GNSS's direction of travel (over "
    "minutes of driving) and take it out before tracking and localising; the tracker keeps its "
    "tracks in the odometry's frame, and a biased gyro turns them about the car.",
)
@click.option(
    "--resample-min",
    "resample_min_m",
    type=FiniteRange(min=0.0, max=1000.0),
    default=DEFAULT_RESAMPLE_MIN_M,
    show_default=True,
    help="Resample the particles only once the car has moved this far since the last time, "
    "metres (0: at every moving step); steps without landmarks resample regardless. Creeping "
    "at a junction, the same landmarks seen step after step otherwise collapse the cloud onto "
    "one mode.",
)
@click.option(
    "--map-out",
    type=click.Path(path_type=Path),
    help="Also write the map the TFM builds on the way, placed with the localised poses.",
)
@click.option(
    "--report",
    type=click.Path(path_type=Path),
    help="Write the evaluation report (PDF); needs a drive with a reference.",
)
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def localise(
    *,
    drive: Path,
    map_path: Path | None,
    output: Path,
    config_path: str | None,
    sensors: str | None,
    particles: int | None,
    seed: int | None,
    rate: float | None,
    gnss_latency: float | None,
    gnss_sigma_scale: float,
    gnss_tau_s: float,
    gnss_model: str,
    resample_min_m: float,
    gyro_bias: bool,
    map_out: Path | None,
    report: Path | None,
    as_json: bool,
) -> None:
    """Localise DRIVE in a landmark map from GNSS, odometry and the landmark sensors.

    DRIVE is an ingested NAME.drive folder or a plain-file drive folder (spec §5.1). The
    Tracking & Fusion Model builds the environment model from the detections, moved by the
    odometry; the particle filter registers it in the map and outputs a WGS84 pose with its
    covariance at every step (spec §7). If the drive has a reference, the evaluation of spec §8
    is printed (LbL beside raw GNSS).

    \b
    Example:
      lbl localise out/sim-2 --map out/map-1.gpkg -o out/poses-2.csv --report out/loc-2.pdf
    """
    from formats.maps import map_format
    from lbl.errors import InputError, UsageError
    from lbl.localisation import localise as run_localise
    from lbl.plm import PlmOptions

    if output.suffix.lower() not in POSE_SUFFIXES:
        raise UsageError(
            f"unknown pose-track extension {output.suffix!r}",
            where=str(output),
            hint="use .csv or .parquet",
        )
    if map_out is not None:
        map_format(map_out, writing=True)
    check_paths(
        inputs={"DRIVE": drive, "--map": map_path, "--config": config_path},
        outputs={"-o": output, "-o (its .gpkg)": output.with_suffix(".gpkg"),
                 "--map-out": map_out, "--report": report},
    )  # fmt: skip
    cfg = load_config(config_path, seed=seed, sensors=sensors, drives=[drive])
    compile_notice()
    if particles is not None:
        plm = dataclasses.replace(cfg.plm, f_max=particles, f_min=min(cfg.plm.f_min, particles))
        cfg = dataclasses.replace(cfg, plm=plm)
    data = read_any_drive(drive, cfg)
    if report is not None and data.reference is None:
        raise InputError(
            "--report needs a drive with a reference (the evaluation compares with it)",
            where=str(drive),
        )
    lmap = load_map(map_path, data)
    bar = DriveTimeBar("localising")
    try:
        result = run_localise(
            data,
            lmap,
            cfg,
            rng=np.random.default_rng(cfg.seed),
            rate_hz=rate,
            build_map=map_out is not None,
            progress=bar,
            options=PlmOptions(
                gnss_latency_s=gnss_latency,
                gnss_sigma_scale=gnss_sigma_scale,
                gnss_tau_s=gnss_tau_s,
                gnss_model=gnss_model,
                resample_min_m=resample_min_m,
                gyro_bias=gyro_bias,
            ),
        )
    finally:
        bar.close()
    meta = output_metadata(result, data.drive_id, map_path, cfg)
    gpkg = output.with_suffix(".gpkg")
    evaluation = evaluate_result(result, data) if data.reference is not None else None
    _write_outputs(result, meta, lmap, evaluation, (output, gpkg, map_out, report))
    summary = {
        "drive": data.drive_id,
        "poses": str(output),
        "track_gpkg": str(gpkg),
        "outputs": len(result),
        "seed": cfg.seed,
        "particles": {"f_min": cfg.plm.f_min, "f_max": cfg.plm.f_max},
        "rate_hz": result.rate_hz,
        "gnss_latency_s": result.gnss_latency_s,
        "gnss_latency_auto": result.gnss_latency_auto,
        "gyro_bias_dps": _num(result.gyro_bias_dps, 4),
        "drive_s": round(result.duration_s, 3),
        "wall_s": {k: round(v, 3) for k, v in result.timing_s.items()},
        "real_time_factor": _num(result.real_time_factor),
        "map_out": str(map_out) if map_out else None,
        "integrity": integrity_summary(result),
        "evaluation": evaluation.as_dict() if evaluation is not None else None,
        "written": (
            files := written(output, gpkg, map_out, report if evaluation is not None else None)
        ),
    }
    if as_json:
        echo_json(summary)
        return
    echo(
        f"localise: {output} ({len(result)} poses over {result.duration_s:.1f} s of "
        f"{data.drive_id}, {result.real_time_factor:.1f}× real time, seed {cfg.seed})"
    )
    if result.gnss_latency_auto and result.gnss_latency_s > 0:
        echo(f"GNSS latency {result.gnss_latency_s:.2f} s, found from the drive and compensated")
    if math.isfinite(result.gyro_bias_dps):
        echo(
            f"odometry yaw-rate bias {result.gyro_bias_dps:+.3f} °/s (median), found from the "
            "GNSS and taken out"
        )
    if evaluation is not None:
        for line in summary_lines(evaluation):
            echo(line)
    else:
        echo("no reference in the drive: no evaluation (and no report)")
    echo_written(files)


def _num(v: float, digits: int = 3) -> float | None:
    return round(v, digits) if math.isfinite(v) else None


# --------------------------------------------------------------------------------------------
# Helpers shared with ``lbl evaluate``


def _write_outputs(
    result: Any,
    meta: dict[str, Any],
    lmap: Any,
    evaluation: Any,
    paths: tuple[Path, Path, Path | None, Path | None],
) -> None:
    """Poses (+ sidecar), their GeoPackage, the built map and the report: all or none."""
    from formats.io import atomic_set
    from formats.maps import write_map
    from formats.posetrack import write_poses, write_track_gpkg
    from reports.localisation_report import write_localisation_report

    output, gpkg, map_out, report = paths
    built = map_out if map_out is not None and result.map is not None else None
    pdf = report if report is not None and evaluation is not None else None
    with atomic_set(output, gpkg, built, pdf) as (t_poses, t_gpkg, t_map, t_pdf):
        assert t_poses is not None and t_gpkg is not None
        write_poses(result, t_poses, meta)
        write_track_gpkg(result, t_gpkg, meta)
        if t_map is not None:
            write_map(result.map, t_map)
        if t_pdf is not None:
            write_localisation_report(
                evaluation,
                t_pdf,
                lmap=lmap,
                diagnostics=diagnostics_of(result),
                settings=meta,
                title=meta["drive"],
            )


def read_any_drive(path: Path, cfg: Any) -> Any:
    """A drive from an ingested ``NAME.drive`` dataset or a plain-file folder."""
    from formats.drive import is_drive_dataset, read_drive
    from formats.plainfiles import is_plainfiles, read_plainfiles
    from lbl.errors import InputError

    if is_drive_dataset(path):
        return read_drive(path)
    if is_plainfiles(path):
        return read_plainfiles(path, config=cfg)
    raise InputError(
        "not a drive: expected a NAME.drive dataset (lbl ingest) or a plain-file drive folder",
        where=str(path),
    )


def load_map(path: Path | None, drive: Any) -> Any:
    """The map of ``--map``, or an empty map in a frame at the drive's centre."""
    from formats.maps import read_map
    from lbl.landmarks import LandmarkMap, MapMetadata
    from lbl.mapping import frame_for

    if path is not None:
        return read_map(path)
    frame = frame_for(drive)
    return LandmarkMap({}, MapMetadata(frame.lon0_deg, frame.lat0_deg, source="no map"))


def _latency(value: str | float | None) -> float | None:
    """``--gnss-latency``: None for 'auto', else seconds in [0, 1]."""
    if value is None or (isinstance(value, str) and value.strip().lower() == "auto"):
        return None
    try:
        seconds = float(value)
    except ValueError:
        raise click.BadParameter(f"{value!r} is neither 'auto' nor a number of seconds") from None
    if not (math.isfinite(seconds) and 0.0 <= seconds <= 1.0):
        raise click.BadParameter(f"{value!r} is not in [0, 1] s")
    return seconds


def output_metadata(result: Any, drive_id: str, map_path: Path | None, cfg: Any) -> dict[str, Any]:
    """What every output of ``lbl localise`` records about how it was made."""
    from lbl import __version__

    opt = result.options
    return {
        "tool": f"lbl {__version__} localise",
        "drive": drive_id,
        "map": str(map_path) if map_path else "",
        "seed": cfg.seed,
        "config": cfg.source or "(bundled test vehicle)",
        "config_sha256": cfg.sha256,
        "f_min": cfg.plm.f_min,
        "f_max": cfg.plm.f_max,
        "rate_hz": result.rate_hz,
        "gnss_latency_s": result.gnss_latency_s,
        "gnss_latency_auto": result.gnss_latency_auto,
        "gyro_bias": opt.gyro_bias,
        "gyro_bias_dps": _num(result.gyro_bias_dps, 4),
        "gnss_sigma_scale": opt.gnss_sigma_scale,
        "gnss_model": opt.gnss_model,
        "gnss_tau_s": opt.gnss_tau_s,
        "gnss_heading_tau_s": opt.gnss_heading_tau_s,
        "gnss_speed_sigma_mps": opt.gnss_speed_sigma_mps,
        "resample_min_m": opt.resample_min_m,
        "systematic_sigma_m": opt.systematic_sigma_m,
        "origin_lon_deg": result.frame.lon0_deg,
        "origin_lat_deg": result.frame.lat0_deg,
    }


def integrity_summary(result: Any) -> dict[str, Any]:
    """What the poses claim about themselves, with or without a reference: the share with
    landmark support and the protection level's distribution (``inf``: none claimed)."""
    import numpy as np

    hpl = np.asarray(result.hpl_m, dtype=np.float64)
    n = max(hpl.size, 1)
    finite = hpl[np.isfinite(hpl)]

    def q(p: float) -> float | None:
        return _num(float(np.quantile(finite, p))) if finite.size else None

    return {
        "supported_share": _num(float(np.mean(result.supported))) if hpl.size else None,
        "hpl_m": {"median": q(0.5), "q95": q(0.95), "max_finite": q(1.0)},
        "hpl_none_share": float(np.sum(~np.isfinite(hpl)) / n),
        "hpl_le_1m_share": float(np.sum(hpl <= 1.0) / n),
        "hpl_le_lane_share": float(np.sum(hpl <= 0.725) / n),
    }


def evaluate_result(result: Any, drive: Any) -> Any:
    """Spec §8 for a localisation result against the drive's reference, GNSS beside it."""
    from lbl.evaluation import PoseSeries, evaluate, gnss_series
    from lbl.mapping import pose_track_buffer

    ref = pose_track_buffer(drive.reference, result.frame, "reference")
    lbl_series = PoseSeries.build(
        "LbL", result.t_ns, result.pose_enu, result.cov,
        hpl_m=result.hpl_m, supported=result.supported,
    )  # fmt: skip
    g = drive.gnss
    gnss = gnss_series(
        result.frame,
        t_ns=g.t_ns,
        lonlat_wgs84=g.lonlat_wgs84,
        heading_deg=g.heading_deg,
        sigma_m=g.sigma_m,
    )
    return evaluate(lbl_series, ref, gnss)


def diagnostics_of(result: Any) -> Any:
    """The particle-filter internals of a result for the report."""
    from reports.localisation_report import Diagnostics

    return Diagnostics(
        t_ns=result.t_ns,
        particles=result.particles.astype(np.float64),
        ess=result.ess,
        observations=result.observations.astype(np.float64),
    )


def summary_lines(evaluation: Any) -> list[str]:
    """The summary table as text lines (figure, localiser, GNSS)."""
    name_g = evaluation.gnss.name if evaluation.gnss is not None else "GNSS"
    lines = [f"{'':<30} {evaluation.lbl.name:>10} {name_g:>10}"]
    for name, a, b in evaluation.summary_rows():
        lines.append(f"{name:<30} {_cell(a):>10} {_cell(b):>10}")
    lines.append(f"{'mean improvement over GNSS':<30} {_cell(evaluation.improvement):>10}")
    return lines


def _cell(v: float) -> str:
    return f"{v:.3f}" if math.isfinite(v) else "–"
