"""``lbl fov-opt``: weather-dependent field-of-view optimisation of the front camera (spec §11)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Any

import click

from cli.common import (
    SEED,
    check_paths,
    compile_notice,
    dask_client_for,
    dask_options,
    echo,
    echo_json,
    echo_written,
    gnss_model_option,
    load_config,
    written,
)

if TYPE_CHECKING:
    from cli.fovopt_engine import Experiment, OnDone
    from lbl.config import VehicleConfig
    from lbl.fovopt import FovGrid, FovOptResult
    from lbl.noising import NoiseParams


#: :data:`lbl.fovopt.DEFAULT_GRID` and :data:`~lbl.fovopt.FRONT_CAMERA`, repeated so that the CLI
#: starts without importing the tracker (a test checks that they agree).
DEFAULT_GRID = "h=10:60:0.5,w=-23.5:2:0.5"
FRONT_CAMERA = "front_camera"


@click.command("fov-opt")
@click.argument(
    "drives", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path)
)
@click.option(
    "--map",
    "map_path",
    required=True,
    type=click.Path(exists=True, dir_okay=False, path_type=Path),
    help="The map to localise in (.gml .nds .csv .gpkg .geojson).",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Vehicle config XML (default: the bundled test vehicle); its front camera's FOV is the "
    "standard one.",
)
@click.option(
    "--weather-from-manifest",
    is_flag=True,
    default=True,
    hidden=True,  # what happens without --weather anyway; kept for old command lines
)
@click.option(
    "--weather",
    "weather_list",
    help="Comma-separated weather (dry, wet, rain), one per drive, instead of the manifests'.",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(path_type=Path),
    help="Result file, .json or .parquet; the per-weather configs and the checkpoint go beside it.",
)
@click.option(
    "--grid",
    default=DEFAULT_GRID,
    show_default=True,
    help="Search grid h=START:STOP:STEP,w=START:STOP:STEP (metres).",
)
@click.option(
    "--hold-out",
    type=click.IntRange(min=0),
    default=0,
    show_default=True,
    help="Per weather, the last N drives are not optimised on but score every FOV (the table).",
)
@click.option(
    "--eval-seeds",
    type=click.IntRange(min=1),
    default=3,
    show_default=True,
    help="Seeds per held-out drive: every FOV is run with each (the same seeds for every FOV) "
    "and the table averages μ over them, so it compares FOVs rather than one run's luck.",
)
@dask_options
@click.option("--seed", type=SEED, help="Seed of every run (default: the config's).")
@click.option(
    "--camera", default=FRONT_CAMERA, show_default=True, help="The sensor whose FOV is optimised."
)
@gnss_model_option
@click.option("--restart", is_flag=True, help="Discard the checkpoint of an earlier run.")
@click.option("--report", type=click.Path(path_type=Path), help="Write a PDF report.")
@click.option("--json", "as_json", is_flag=True, help="Print the summary as JSON.")
def fov_opt(
    *,
    drives: tuple[Path, ...],
    map_path: Path,
    config_path: str | None,
    weather_from_manifest: bool,
    weather_list: str | None,
    output: Path,
    grid: str,
    hold_out: int,
    eval_seeds: int,
    scheduler: str | None,
    workers: int | None,
    seed: int | None,
    camera: str,
    gnss_model: str,
    restart: bool,
    report: Path | None,
    as_json: bool,
) -> None:
    """Optimise the front camera's FOV per weather category on DRIVES (spec §11, diss. §5.3).

    For every training drive and every trapezoid of the grid (near edge fixed, far edge at
    h_fix + h, width W(h) + w), one localisation with only the camera, the noised reference as
    motion input (drives not yet noised are noised here, spec §12) and μ = mean absolute error
    against the reference. Per drive the sets with μ ≤ μ_min + 2σ are kept and averaged with
    weights 1/μ; per weather the drives' optima are averaged. Held-out drives then score every
    weather's FOV and the standard one, each FOV with the same --eval-seeds seeds (the table
    averages over them). All grid points of a drive use the same random numbers (common random
    numbers), so the surface compares FOVs, not particle-filter luck.

    The runs go to a Dask cluster (local cores by default, --scheduler for a running one); each
    finished run is appended to RESULT.checkpoint.jsonl, so an interrupted run resumes.

    \b
    Example:
      lbl fov-opt out/sim/*.drive --map out/sim/world.gml --hold-out 2 \\
          -o out/fovopt.json --grid h=10:60:5,w=-20:2:2 --report out/fovopt.pdf
    """
    import dataclasses

    from formats.vehicle_config import vehicle_config_to_xml
    from lbl.fovopt import parse_grid

    suffix = output.suffix
    if suffix not in (".json", ".parquet"):
        raise click.BadParameter("the result must end in .json or .parquet", param_hint="-o")
    check_paths(
        inputs={**{f"DRIVE {d}": d for d in drives}, "--map": map_path, "--config": config_path},
        outputs={"-o": output, "--report": report},
    )
    grid_spec = parse_grid(grid)
    cfg = load_config(config_path, seed=seed, drives=drives)
    compile_notice()
    del weather_from_manifest  # the default; --weather overrides it
    weathers = _weathers(weather_list, len(drives))
    exp, inputs = _experiment(
        drives, map_path, cfg, camera=camera, grid=grid_spec, hold_out=hold_out, weathers=weathers
    )
    ctx = dataclasses.replace(exp.ctx, gnss_model=gnss_model)
    exp = dataclasses.replace(exp, eval_seeds=eval_seeds, ctx=ctx)
    inputs["gnss_model"] = gnss_model
    from cli.fovopt_engine import Checkpoint, checkpoint_path, run_experiment, run_header

    header = run_header(exp.ctx, vehicle_config_to_xml(exp.ctx.config), _noise())
    checkpoint = Checkpoint.open(checkpoint_path(output), header, restart=restart)
    n_done = len(checkpoint.records)
    if n_done:
        echo(f"resuming: {n_done} run(s) in {checkpoint.path}")
    with dask_client_for(scheduler, workers) as client:
        result, records = run_experiment(exp, checkpoint, client=client, progress=_bar)
    _write_outputs(
        result, exp, records, cfg, inputs=inputs, output=output, report=report, as_json=as_json
    )


def _weathers(text: str | None, n: int) -> list[str] | None:
    from lbl.drive import WEATHER

    if text is None:
        return None
    items = [w.strip() for w in text.split(",")]
    if len(items) != n:
        raise click.BadParameter(
            f"{len(items)} weather(s) for {n} drive(s)", param_hint="--weather"
        )
    bad = sorted(set(items) - set(WEATHER))
    if bad:
        raise click.BadParameter(
            f"unknown weather {bad}; use dry, wet, rain", param_hint="--weather"
        )
    return items


def _noise() -> NoiseParams:
    from lbl.noising import NoiseParams

    return NoiseParams()


def _experiment(
    drives: tuple[Path, ...],
    map_path: Path,
    cfg: VehicleConfig,
    *,
    camera: str,
    grid: FovGrid,
    hold_out: int,
    weathers: list[str] | None,
) -> tuple[Experiment, dict[str, Any]]:
    """Read the manifests and the map, and build the experiment."""
    from cli.fovopt_engine import DriveInput, Experiment, RunContext
    from formats.drive import read_manifest
    from formats.io import sha256_file
    from formats.maps import read_map
    from lbl.errors import InputError
    from lbl.fovopt import N_BINS, TrapezoidGeometry, front_camera_only, split_hold_out

    inputs: list[DriveInput] = []
    for i, path in enumerate(drives):
        manifest = read_manifest(path)
        where = str(path / "manifest.json")
        if "reference.parquet" not in manifest["files"]:
            raise InputError(
                "drive has no reference to score the FOV against",
                where=where,
                hint="fov-opt needs drives with a reference (e.g. from lbl simulate)",
            )
        extra = manifest.get("extra") or {}
        weather = weathers[i] if weathers else str(manifest.get("weather", "dry"))
        if weather not in ("dry", "wet", "rain"):
            raise InputError(f"unknown weather {weather!r} in the manifest", where=where)
        inputs.append(
            DriveInput(
                index=i,
                path=str(path.resolve()),
                drive_id=str(manifest.get("drive_id", path.stem)),
                weather=weather,
                fingerprint=sha256_file(path / "manifest.json"),
                noise=None if "noising" in extra else _noise(),
            )
        )
    ids = [d.drive_id for d in inputs]
    dup = sorted({x for x in ids if ids.count(x) > 1})
    if dup:
        raise InputError(
            f"drive id(s) {dup} given twice", hint="every drive must be a different one"
        )
    read_map(map_path)  # fail here, with one line, rather than on every worker
    cam = cfg.sensor(camera)
    geometry = TrapezoidGeometry.from_fov(cam.fov_vrf, camera)
    train, held = split_hold_out([d.weather for d in inputs], hold_out)
    ctx = RunContext(
        map_path=str(map_path.resolve()),
        map_sha256=sha256_file(map_path),
        config=front_camera_only(cfg, camera),
        camera=camera,
        seed=cfg.seed,
        n_bins=N_BINS,
    )
    exp = Experiment(tuple(inputs), train, held, ctx, grid, geometry, cam.fov_vrf.copy())
    provenance = {
        "map": {"path": str(map_path), "sha256": ctx.map_sha256},
        "config": {
            "path": cfg.source or "(bundled test vehicle)",
            "sha256": cfg.sha256,
        },
        "noise": {
            k: getattr(_noise(), k)
            for k in ("sigma_long_m", "sigma_lat_m", "sigma_heading_deg", "interval")
        },
    }
    return exp, provenance


def _bar(stage: str) -> OnDone:
    """A :class:`cli.common.ProgressBar` over the runs of one stage."""
    from cli.common import ProgressBar

    bar = ProgressBar({"grid": "grid runs", "eval": "held-out runs"}[stage], "runs")

    def on_done(done: int, total: int) -> None:
        bar(done, total)
        if done >= total:
            bar.close()

    return on_done


def _write_outputs(
    result: FovOptResult,
    exp: Experiment,
    records: dict[str, dict[str, Any]],
    cfg: VehicleConfig,
    *,
    inputs: dict[str, Any],
    output: Path,
    report: Path | None,
    as_json: bool,
) -> None:
    import dataclasses

    from cli.fovopt_engine import result_document, write_result
    from formats.vehicle_config import write_vehicle_config
    from lbl.fovopt import with_fov

    files = {}
    for c in result.categories:
        path = output.with_name(f"{output.stem}-{c.weather}.xml")
        new = with_fov(cfg, c.fov_vrf, result.camera)
        new = dataclasses.replace(
            new,
            name=f"{cfg.name} ({c.weather} FOV)",
            sensors=tuple(
                dataclasses.replace(s, enabled=True) if s.name == result.camera else s
                for s in new.sensors
            ),
        )
        write_vehicle_config(new, path)
        files[c.weather] = str(path)
    doc = result_document(result, exp, inputs=inputs, config_files=files)
    write_result(output, doc, records)
    if report is not None:
        from reports.fovopt_report import write_fovopt_report

        write_fovopt_report(result, report, title=f"FOV optimisation ({output.name})")
    wrote = written(output, report, *files.values())
    if as_json:
        doc = result_document(result, exp, inputs=inputs, config_files=files, runs=False)
        echo_json({**doc, "written": wrote})
        return
    _print_summary(result, files, output, exp.eval_seeds)
    echo_written(wrote)


def _print_summary(
    result: FovOptResult, files: dict[str, str], output: Path, eval_seeds: int
) -> None:
    g = result.geometry
    n_runs = sum(s.mu_m.size for s in result.surfaces) + len(result.held_out)
    echo(f"fov-opt: {output} ({n_runs} localisation runs, grid {result.grid.spec()})")
    std = result.standard
    echo(
        f"standard FOV: h {std.h_trap_m:g} m, w {std.w_m:g} m "
        f"(near edge x {g.h_fix_m:g} m, {2 * g.near_half_width_m:g} m wide)"
    )
    for s in result.surfaces:
        b = s.best
        echo(
            f"  {s.drive_id} ({s.weather}): μ_min {s.mu_m[b]:.3f} m ± {s.sigma_m[b]:.3f} at "
            f"h {s.params[b, 0]:g}, w {s.params[b, 1]:g}; {int(s.kept.sum())} kept → optimum "
            f"h {s.optimum[0]:.2f} m, w {s.optimum[1]:.2f} m"
        )
    for c in result.categories:
        far = g.far_width(c.params)
        echo(
            f"{c.weather} FOV: h {c.params.h_trap_m:.2f} m, w {c.params.w_m:.2f} m "
            f"(far edge x {g.h_fix_m + c.params.h_trap_m:.1f} m, {far:.1f} m wide) → "
            f"{files.get(c.weather, '')}"
        )
    t = result.table
    if t is None:
        echo("no held-out drives (--hold-out N): no table of mean errors")
        return
    echo(
        f"mean error on held-out drives [m], mean over {eval_seeds} seed(s) per drive "
        "(rows: weather of the drives, columns: FOV used)"
    )
    echo("          " + "".join(f"{f:>10}" for f in t.fovs))
    for i, cat in enumerate(t.categories):
        cells = "".join(f"{v:10.3f}" for v in t.mean_m[i])
        echo(f"{cat:<10}{cells}   (own − standard {-t.improvement(cat):+.3f} m)")
