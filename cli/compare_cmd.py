"""``lbl compare``: compare two landmark maps in windows along a trajectory (spec §9)."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import click
import numpy as np

from cli.common import (
    FiniteRange,
    ProgressBar,
    check_paths,
    compile_notice,
    echo,
    echo_json,
    echo_written,
    written,
)
from lbl.errors import InputError, LblError, UsageError
from lbl.landmarks import Kind, LandmarkMap

if TYPE_CHECKING:
    from lbl.compare import CompareResult

TABLE_SUFFIXES = (".csv", ".parquet")
_METRICS = ("n_a", "n_b", "rp", "fp", "fn", "precision", "recall", "f1", "count_diff")


# --------------------------------------------------------------------------------------------
# Option parsing


def parse_kinds(text: str) -> tuple[Kind, ...]:
    """``PO,DL,PL`` → kinds in the given order (no duplicates)."""
    try:
        kinds = tuple(Kind.parse(t) for t in text.split(",") if t.strip())
    except LblError as exc:
        raise UsageError(f"--kinds: {exc.message}", hint=exc.hint) from None
    if not kinds:
        raise UsageError("--kinds names no kind", hint="e.g. --kinds PO,DL,PL")
    if len(set(kinds)) != len(kinds):
        raise UsageError(f"--kinds {text!r} names a kind twice")
    return kinds


def _per_kind(text: str, value: Callable[[str], float]) -> dict[Kind, float]:
    """``KIND=NUMBER,…`` (the kinds named) or one number (every kind), each through ``value``
    (ValueError for a bad one)."""
    text = text.strip()
    if "=" not in text:
        return {k: value(text) for k in Kind}
    out: dict[Kind, float] = {}
    for item in text.split(","):
        if item.strip():
            name, _, number = item.partition("=")
            out[Kind.parse(name)] = value(number)
    return out


def parse_sigma(text: str) -> dict[Kind, float]:
    """``PO=0.1,DL=0.1,PL=0.1`` (or one number for all kinds) → σ per kind, metres."""
    try:
        return {**{k: 0.1 for k in Kind}, **_per_kind(text, _positive)}
    except ValueError:
        raise UsageError(
            f"--default-sigma {text!r} is not METRES or KIND=METRES,… (finite, > 0)",
            hint="e.g. PO=0.1,DL=0.1,PL=0.1",
        ) from None


def parse_match_radius(text: str) -> dict[Kind, float]:
    """``--match-radius``: one number for every kind, or ``KIND=METRES,…``."""
    try:
        return _per_kind(text, _positive)
    except ValueError:
        raise UsageError(
            f"--match-radius {text!r} is not METRES or KIND=METRES,… (> 0)",
            hint="e.g. 1.0 or PO=1.0,DL=0.5",
        ) from None


def _positive(text: str) -> float:
    v = float(text)
    if not (v > 0 and math.isfinite(v)):
        raise ValueError(v)
    return v


def _two_maps(maps: tuple[Path, ...], ground_truth: Path | None) -> tuple[Path, Path]:
    """(A, B) from ``MAPS`` and ``--ground-truth``."""
    if ground_truth is not None and len(maps) == 1:
        return ground_truth, maps[0]
    if ground_truth is None and len(maps) == 2:
        return maps[0], maps[1]
    raise UsageError(
        f"{len(maps)} map(s) given{' with --ground-truth' if ground_truth else ''}",
        hint="give A B (the reference first), or B --ground-truth A",
    )


# --------------------------------------------------------------------------------------------
# Trajectory


def read_trajectory(path: Path, lmap: LandmarkMap) -> np.ndarray:
    """(N, 2) ENU positions in ``lmap``'s frame from a drive folder (its reference, else its
    GNSS) or a pose-track CSV (spec §13.1)."""
    from lbl.frames import LocalFrame

    if path.is_dir():
        from formats.drive import read_drive

        drive = read_drive(path)
        track = drive.reference if drive.reference is not None else drive.gnss
        lonlat = track.lonlat_wgs84
    elif path.suffix.lower() == ".csv":
        from formats.posetrack import read_posetrack

        lonlat = read_posetrack(path).lonlat_wgs84
    else:
        raise InputError(
            "a trajectory is a drive folder (NAME.drive/) or a pose-track .csv", where=str(path)
        )
    if lonlat.shape[0] == 0:
        raise InputError("trajectory has no positions", where=str(path))
    frame = LocalFrame(lmap.metadata.lon0_deg, lmap.metadata.lat0_deg)
    return frame.to_enu(lonlat)


# --------------------------------------------------------------------------------------------
# Tables


def window_columns(result: CompareResult) -> dict[str, np.ndarray]:
    """The per-window table as columns: window, piece, s_m, lat, lon, then per kind and ``all``
    the counts, scores and count difference (``po_precision``, ``all_f1``, …)."""
    from lbl.frames import LocalFrame

    md = result.metadata
    lonlat = LocalFrame(md.lon0_deg, md.lat0_deg).to_wgs84(result.centres_xy_enu)
    cols: dict[str, np.ndarray] = {
        "window": np.arange(result.n_windows),
        "piece": result.piece,
        "s_m": result.s_m,
        "lat": lonlat[:, 1],
        "lon": lonlat[:, 0],
    }
    for key, m in result.windows.items():
        for name in _METRICS:
            cols[f"{key.lower()}_{name}"] = np.asarray(getattr(m, name))
    return cols


def write_window_table(result: CompareResult, path: Path) -> None:
    """Write the per-window table as CSV or Parquet (by extension), atomically."""
    import pandas as pd

    from formats.io import atomic_path

    df = pd.DataFrame(window_columns(result))
    with atomic_path(path) as tmp:
        if path.suffix.lower() == ".csv":
            df.to_csv(tmp, index=False, float_format="%.10g")
        else:
            df.to_parquet(tmp, index=False)


def write_window_gpkg(result: CompareResult, path: Path) -> None:
    """A GeoPackage with layer ``windows`` (circle polygons, EPSG:4326, the table's columns as
    attributes) and layer ``trajectory`` (the path the windows follow)."""
    import geopandas as gpd
    import shapely

    from formats.io import atomic_path
    from lbl.frames import LocalFrame

    md = result.metadata
    frame = LocalFrame(md.lon0_deg, md.lat0_deg)
    theta = np.linspace(0.0, 2.0 * np.pi, 73)[:-1]
    ring = np.column_stack([np.cos(theta), np.sin(theta)]) * result.config.radius_m
    polys = [shapely.Polygon(frame.to_wgs84(ring + c)) for c in result.centres_xy_enu]
    windows = gpd.GeoDataFrame(window_columns(result), geometry=polys, crs="EPSG:4326")
    lines = [shapely.LineString(frame.to_wgs84(p)) for p in result.paths_xy_enu if len(p) > 1]
    with atomic_path(path) as tmp:
        windows.to_file(tmp, layer="windows", driver="GPKG")
        if lines:
            traj = gpd.GeoDataFrame(
                {"piece": np.arange(len(lines))}, geometry=lines, crs="EPSG:4326"
            )
            traj.to_file(tmp, layer="trajectory", driver="GPKG", mode="a")


# --------------------------------------------------------------------------------------------
# Command


def _write_outputs(
    result: Any,
    maps: tuple[Any, Any],
    names: tuple[str, str],
    paths: tuple[Path, Path, Path | None],
) -> None:
    """The window table, its GeoPackage and the report: all or none."""
    from formats.io import atomic_set

    output, gpkg, report = paths
    with atomic_set(output, gpkg, report) as (t_table, t_gpkg, t_pdf):
        assert t_table is not None and t_gpkg is not None
        write_window_table(result, t_table)
        write_window_gpkg(result, t_gpkg)
        if t_pdf is not None:
            from reports.compare_report import write_compare_report

            write_compare_report(
                result,
                *maps,
                t_pdf,
                names=names,
                title=f"lbl compare {names[0]} vs {names[1]}",
            )


@click.command("compare")
@click.argument(
    "maps", nargs=-1, required=True, type=click.Path(exists=True, dir_okay=False, path_type=Path)
)
@click.option(
    "--ground-truth",
    "ground_truth",
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="The reference map A (as in sprt-fit); then MAPS is the one map B under test.",
)
@click.option(
    "--drive",
    type=click.Path(exists=True, path_type=Path),
    help="Drive folder (NAME.drive/: its reference, else its GNSS) or pose-track CSV "
    "(t_ns, lat, lon, heading_deg) the windows follow. Default: a path through both maps' "
    "landmarks (see above).",
)
@click.option("--trajectory", type=click.Path(exists=True, path_type=Path), hidden=True)
@click.option(
    "--match-radius",
    metavar="METRES|KIND=METRES,…",
    help="A metric gate instead of the covariances, for maps without them: a pole matches "
    "within this distance, a dash if its ends are off by this much in the root mean square "
    "(σ = r / √(2·χ²₂⁻¹(P_G)) replaces every covariance; 1 m is σ 0.233 m at P_G 0.99), a "
    "solid line if it is this close on average (the PL gate). E.g. 1.0 or PO=1.0,DL=0.5.",
)
@click.option(
    "--step",
    type=FiniteRange(min=0.1),
    default=50.0,
    show_default=True,
    help="Window spacing, metres of travelled distance.",
)
@click.option(
    "--radius",
    type=FiniteRange(min=0.1),
    default=75.0,
    show_default=True,
    help="Window radius, metres.",
)
@click.option(
    "--kinds",
    default="PO,DL,PL",
    show_default=True,
    help="Kinds to compare (the combined figures sum over these).",
)
@click.option(
    "--default-sigma",
    default="PO=0.1,DL=0.1,PL=0.1",
    show_default=True,
    help="σ in metres per kind for vertices without covariance (ground-truth maps).",
)
@click.option(
    "--p-g",
    type=FiniteRange(0.5, 1.0, max_open=True),
    default=0.99,
    show_default=True,
    help="Gate probability P_G (γ = χ²₂⁻¹(P_G) on d²).",
)
@click.option(
    "--covariance",
    type=click.Choice(["innovation", "track"]),
    default="innovation",
    show_default=True,
    help="S = Σ_A + Σ_B (innovation) or Σ_A alone (track).",
)
@click.option(
    "--pl-gate",
    type=FiniteRange(min=0.0, min_open=True),
    default=0.75,
    show_default=True,
    help="Polyline gate on d_PL, metres.",
)
@click.option("--optimal", is_flag=True, help="Optimal (Hungarian) matching instead of greedy.")
@click.option(
    "--chamfer/--no-chamfer",
    default=True,
    show_default=True,
    help="Also score the Chamfer-distance AP (MapTR/HDMapNet) at 0.5/1.0/1.5 m.",
)
@click.option(
    "--pl-join/--pl-pieces",
    default=True,
    show_default=True,
    help="Join the pieces of one solid line in both maps before comparing PL (where a map "
    "cuts its lines is arbitrary), or compare the pieces as stored.",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Per-window table, .csv or .parquet; a GeoPackage of the windows (.gpkg) is "
    "written next to it.",
)
@click.option("--report", type=click.Path(path_type=Path), help="Write a PDF report.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def compare(
    *,
    maps: tuple[Path, ...],
    ground_truth: Path | None,
    drive: Path | None,
    trajectory: Path | None,
    match_radius: str | None,
    step: float,
    radius: float,
    kinds: str,
    default_sigma: str,
    p_g: float,
    covariance: str,
    pl_gate: float,
    optimal: bool,
    chamfer: bool,
    pl_join: bool,
    output: Path,
    report: Path | None,
    as_json: bool,
) -> None:
    """Compare a map B with a reference map A (spec §9): MAPS is A B, or B alone with
    --ground-truth A.

    Every STEP metres along the trajectory a circle of RADIUS metres is cut from both maps;
    inside it A's landmarks are matched one-to-one to B's with the distances and gates of the
    tracking model (points: Mahalanobis; lines: DQVS; polylines, clipped to the circle: area
    between them per length). Per window and kind, and for all kinds combined: precision,
    recall, F1 (all 0 where neither map has a landmark) and the count difference |A| − |B|.
    Global figures match A to B once over the whole examined area, so every landmark counts
    once; a second score is the Chamfer-distance AP at 0.5/1.0/1.5 m (MapTR/HDMapNet).
    Before PL are compared, pieces that continue one another (same subtype, a gap ≤ 3 m, the
    same direction, ≤ 0.1 m sideways) are joined in both maps (--pl-pieces: as stored).

    Without --drive the windows follow a path through the landmarks of both maps: their
    anchors are binned into STEP-sized grid cells, the cell means are chained by greedy
    nearest neighbour from the outermost one, and the chain is split wherever a hop exceeds
    2·RADIUS.

    Maps in different frames are compared in A's frame. Formats follow the extension
    (.gml .nds .csv .gpkg .geojson .osm).

    \b
    Example:
      lbl compare out/map.gpkg --ground-truth ground_truth.osm --drive out/drive.drive \\
          -o out/compare.csv --report out/compare.pdf
    """
    from formats.maps import read_map
    from lbl.compare import ALL, CompareConfig, compare_maps, reproject_map
    from lbl.config import AssociationConfig, CovarianceMode, PlMergeConfig

    map_a, map_b = _two_maps(maps, ground_truth)
    trajectory = drive or trajectory
    if output.suffix.lower() not in TABLE_SUFFIXES:
        raise UsageError("the window table is .csv or .parquet", where=str(output))
    if report is not None and report.suffix.lower() != ".pdf":
        raise UsageError("the report is a .pdf", where=str(report))
    check_paths(
        inputs={"MAP_A": map_a, "MAP_B": map_b, "--drive": trajectory},
        outputs={"-o": output, "-o (its .gpkg)": output.with_suffix(".gpkg"), "--report": report},
    )
    compile_notice()
    radii = parse_match_radius(match_radius) if match_radius else {}
    if Kind.PL in radii:
        source = click.get_current_context().get_parameter_source("pl_gate")
        if source is not click.core.ParameterSource.DEFAULT:
            raise UsageError("--match-radius for PL and --pl-gate set the same gate: give one")
        pl_gate = radii.pop(Kind.PL)
    assoc = dataclasses.replace(
        AssociationConfig(),
        p_g=p_g,
        covariance=CovarianceMode(covariance),
        pl_gate_m=pl_gate,
        optimal=optimal,
    )
    cfg = CompareConfig(
        step_m=step,
        radius_m=radius,
        kinds=parse_kinds(kinds),
        default_sigma_m=parse_sigma(default_sigma),
        association=assoc,
        chamfer=chamfer,
        pl_join=PlMergeConfig() if pl_join else None,
        match_radius_m=radii,
    )
    a = read_map(map_a)
    b = read_map(map_b)
    b = reproject_map(b, a.metadata.lon0_deg, a.metadata.lat0_deg)
    traj = read_trajectory(trajectory, a) if trajectory is not None else None
    bar = ProgressBar("compare", "kinds")
    try:
        result = compare_maps(a, b, cfg, traj, progress=bar)
    finally:
        bar.close()
    gpkg = output.with_suffix(".gpkg")
    _write_outputs(result, (a, b), (map_a.name, map_b.name), (output, gpkg, report))
    summary = {
        "map_a": str(map_a),
        "map_b": str(map_b),
        "table": str(output),
        "gpkg": str(gpkg),
        "report": str(report) if report else None,
        "trajectory": str(trajectory) if trajectory else None,
        **result.summary(),
        "written": (files := written(output, gpkg, report)),
    }
    if as_json:
        echo_json(summary)
        return
    empty = int(result.windows[ALL].empty.sum())
    echo(
        f"compare: {result.n_windows} windows (step {step:g} m, radius {radius:g} m) → {output}"
        f"; window means over the {result.n_windows - empty} with a landmark in either map"
    )
    for key in [*(k.value for k in cfg.kinds), ALL]:
        c = result.confusion[key]
        w = result.windows[key]
        ap = result.chamfer.get(Kind(key)) if key != ALL else None
        extra = f", Chamfer mAP {ap.mean_ap:.2f}" if ap is not None else ""
        err = f", matched error {c.position_error_m:.3f} m" if c.rp else ""
        echo(
            f"  {key:>3}: A {c.n_a}, B {c.n_b}, rp {c.rp}, fp {c.fp}, fn {c.fn} → P "
            f"{c.precision:.2f} R {c.recall:.2f} F1 {c.f1:.2f}; mean window F1 "
            f"{w.mean('f1'):.2f}{err}{extra}"
        )
    echo_written(files)
