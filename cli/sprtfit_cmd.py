"""``lbl sprt-fit``: SPRT parameters per sensor and kind from drives against a ground-truth map."""

from __future__ import annotations

import logging
import math
from pathlib import Path
from typing import Any

import click

from cli.common import (
    ProgressBar,
    check_paths,
    compile_notice,
    echo,
    echo_json,
    echo_written,
    load_config,
    select_sensors,
    written,
)

log = logging.getLogger("lbl")


class CycleBar:
    """A :class:`cli.common.ProgressBar` over the sensor cycles of all drives; each drive adds
    its cycles when it starts."""

    def __init__(self) -> None:
        self._bar = ProgressBar("sprt-fit", "cycles")
        self._before = 0  # cycles of the drives before this one
        self._done = 0
        self._total = 0

    def start(self, label: str) -> None:
        """A new drive begins."""
        self._before += self._total
        self._done = self._total = 0
        self._bar.describe(f"sprt-fit {label}")

    def __call__(self, done: int, total: int) -> None:
        self._done, self._total = done, total
        self._bar(self._before + done, self._before + total)

    def close(self) -> None:
        """Remove the bar."""
        self._bar.close()


def _summary(fit: Any, output: Path, prior: Any, fitted: Any) -> dict[str, Any]:
    from lbl.sprtfit import degenerate_keys, degenerate_kinds, fitted_rates
    from reports.sprtfit_report import status

    def num(v: float) -> float | None:
        return round(float(v), 6) if math.isfinite(v) else None  # NaN → null

    bad = degenerate_keys(fitted)
    entries = []
    for (sensor, kind), counts in fit.counts.items():
        r = fitted_rates(counts, fit.config)
        s = r.summary
        old = prior.sensor(sensor).kinds[kind].sprt
        entries.append(
            {
                "sensor": sensor,
                "kind": kind.value,
                "status": status(r, f"{sensor}/{kind.value}" in bad),
                "truth_cycles": r.truth_cycles,
                "unidentified": list(r.unidentified),
                "p_d": num(r.p_d),
                "precision": num(r.precision),
                "beta_nt": num(r.beta_nt),
                "beta_fa": num(r.beta_fa),
                "beta_fa_share": num(r.beta_fa_share),
                "prior": {"p_d": old.p_d, "beta_nt": old.beta_nt, "beta_fa": old.beta_fa},
                "cycles": counts.cycles,
                "bin_edges_m": [round(float(e), 6) for e in s.edges_m],
                "evident": [bool(v) for v in r.evident],
                "bins": {
                    name: [num(v) for v in getattr(r, f"{name}_bins")]
                    for name in ("p_d", "precision", "beta_nt", "beta_fa")
                },
                "spline": {
                    name: [num(v) for v in getattr(r, f"{name}_spline")]
                    for name in ("p_d", "beta_nt", "beta_fa")
                },
                "counts": {
                    name: [int(v) for v in getattr(s, name)]
                    for name in (
                        "pd_cycles",
                        "truth",
                        "truth_detected",
                        "prec_cycles",
                        "detections",
                        "real",
                        "nt_cycles",
                        "new",
                        "new_real",
                        "fa_cycles",
                        "redetections",
                        "redetections_false",
                        "fr_cycles",
                        "false_detections",
                    )
                },
            }
        )
    return {
        "output": str(output),
        "drives": list(fit.drives),
        "bins": fit.config.bins,
        "horizon": fit.config.horizon,
        "definition": fit.config.definition,
        "beta_fa_definition": fit.config.beta_fa_counting,
        "min_evidence": fit.config.min_evidence,
        "min_events": fit.config.min_events,
        "distance_dependent": fitted.sprt.distance_dependent,
        "degenerate": degenerate_kinds(fitted),
        "skipped_cycles": dict(fit.skipped_cycles),
        "rates": entries,
    }


#: The columns of the printed table (the report has all of them).
_TABLE = ("sensor", "kind", "status", "cycles in view", "P_D prior", "P_D fit", "precision",
          "β_NT prior", "β_NT fit", "β_FA prior", "β_FA fit", "β_FA share")  # fmt: skip


def _print_table(fit: Any, prior: Any, fitted: Any) -> None:
    from reports.sprtfit_report import SUMMARY_HEADER, summary_rows

    pick = [SUMMARY_HEADER.index(h) for h in _TABLE]
    rows = [[str(r[i]) for i in pick] for r in summary_rows(fit, prior, fitted)]
    header = list(_TABLE)
    widths = [max(len(h), *(len(r[i]) for r in rows)) for i, h in enumerate(header)]
    echo("  ".join(h.ljust(w) for h, w in zip(header, widths, strict=True)))
    for r in rows:
        echo("  ".join(c.ljust(w) for c, w in zip(r, widths, strict=True)))


@click.command("sprt-fit")
@click.argument(
    "drives", nargs=-1, required=True, type=click.Path(exists=True, file_okay=False, path_type=Path)
)
@click.option(
    "--ground-truth",
    "truth_path",
    required=True,
    type=click.Path(exists=True, path_type=Path),
    help="Ground-truth map (.gml .nds .csv .gpkg .geojson .osm).",
)
@click.option(
    "--config",
    "config_path",
    type=click.Path(exists=True, dir_okay=False),
    help="Vehicle config XML the drives were recorded with (default: the bundled test vehicle).",
)
@click.option(
    "-o",
    "--output",
    required=True,
    type=click.Path(dir_okay=False, path_type=Path),
    help="Vehicle config XML to write: a copy of --config with the fitted rates.",
)
@click.option(
    "--bins", type=click.IntRange(1, 1000), default=10, show_default=True, help="Distance bins."
)
@click.option(
    "--horizon",
    type=click.IntRange(min=2, max=100),
    default=5,
    show_default=True,
    help="k: a detection matching one of the previous k−1 cycles is a re-detection.",
)
@click.option(
    "--distance-dependent",
    is_flag=True,
    help="Switch the written config to the per-bin rates (sprt distanceDependent = true).",
)
@click.option(
    "--default-sigma",
    default="0.1",
    show_default=True,
    help="σ of truth vertices without covariance, metres: one number or PO=…,DL=…,PL=….",
)
@click.option(
    "--sensors", help="Comma-separated sensors to fit (default: those enabled in the config)."
)
@click.option(
    "--definition",
    type=click.Choice(["detection", "dissertation"]),
    default="detection",
    show_default=True,
    help="What P_D is: detection = truth landmarks in view that were detected / truth in view "
    "(what the SPRT's hit and miss terms mean); dissertation = share of detections that are "
    "real, rp/(rp+fp) (diss. §4.4.1, to compare with its Table 5.1; not for mapping).",
)
@click.option(
    "--beta-fa",
    "beta_fa",
    type=click.Choice(["repeat", "share"]),
    help="What β_FA is: repeat = share of false detections that repeat an earlier one (the "
    "probability that a false track is hit again, what the SPRT's hit term divides by); "
    "share = share of re-detections that are false (spec §10; always reported beside). "
    "Default: repeat, or share with --definition dissertation.",
)
@click.option(
    "--min-evidence",
    type=click.IntRange(min=0),
    default=200,
    show_default=True,
    help="Cycles with truth in view a kind (and a distance bin) needs to be fitted; with fewer "
    "it keeps the values of --config (reported as 'kept (no evidence)').",
)
@click.option(
    "--min-events",
    type=click.IntRange(min=0),
    default=10,
    show_default=True,
    help="Events of either outcome β_NT (new detections real or false) or β_FA (false "
    "detections repeated or not) needs to be fitted; with fewer it keeps the value of "
    "--config (e.g. 2 repeats among 400 false detections).",
)
@click.option(
    "--allow-degenerate",
    is_flag=True,
    help="Write a fitted config even if a kind can never confirm a track (ln L0 ≤ B, or a hit "
    "that lowers the belief); refused by default.",
)
@click.option("--report", type=click.Path(path_type=Path), help="Write a PDF report.")
@click.option("--json", "as_json", is_flag=True, help="Print the result as JSON.")
def sprt_fit(
    *,
    drives: tuple[Path, ...],
    truth_path: Path,
    config_path: str | None,
    output: Path,
    bins: int,
    horizon: int,
    distance_dependent: bool,
    default_sigma: str,
    sensors: str | None,
    definition: str,
    beta_fa: str | None,
    min_evidence: int,
    min_events: int,
    allow_degenerate: bool,
    report: Path | None,
    as_json: bool,
) -> None:
    """Estimate SPRT parameters from DRIVE… (ingested NAME.drive folders with a reference).

    For every sensor cycle the ground-truth map is moved into the vehicle frame with the
    reference pose and matched with the detections (spec §10). Per sensor, kind and distance
    bin (Euclidean distance from the sensor's mounting point): P_D = share of the truth
    landmarks in view that were detected (the precision rp/(rp+fp) beside it), β_NT = share
    of new detections that are real, β_FA = share of false detections that are
    re-detections (how often a false track is hit again; spec §10's share of re-detections
    that are false is reported beside it, --beta-fa share writes it). Several
    drives pool their counts. A kind with too little truth in view keeps the values of
    --config, and so does a β resting on too few events; a fit that could never confirm a
    track is refused. Writes a copy of the vehicle
    config with the fitted constants and per-bin values, so that
    `lbl map --config FITTED.xml` uses them.

    \b
    Example:
      lbl sprt-fit out/a.drive out/b.drive --ground-truth truth.gpkg \\
          --config vehicle.xml -o fitted.xml --distance-dependent --report out/sprt.pdf
    """
    from cli.compare_cmd import parse_sigma
    from formats.drive import read_drive
    from formats.io import atomic_set
    from formats.maps import read_map
    from formats.vehicle_config import write_vehicle_config
    from lbl.sprtfit import SprtFitConfig, apply_fit, degenerate_kinds, fit_drive, pool
    from reports.sprtfit_report import write_sprtfit_report

    sigma = parse_sigma(default_sigma)  # a usage error before anything is read
    check_paths(
        inputs={
            **{f"DRIVE {p}": p for p in drives},
            "--ground-truth": truth_path,
            "--config": config_path,
        },
        outputs={"-o": output, "--report": report},
        suffixes={"-o": (".xml",)},
    )
    base = load_config(config_path, drives=drives)  # written back: --sensors only selects
    cfg = select_sensors(base, sensors)
    compile_notice()
    fit_cfg = SprtFitConfig(
        bins=bins,
        horizon=horizon,
        default_sigma_m=sigma,
        definition=definition,
        beta_fa=beta_fa,
        min_evidence=min_evidence,
        min_events=min_events,
    )
    truth = read_map(truth_path)
    bar = CycleBar()
    fits = []
    try:
        for path in drives:
            drive = read_drive(path)
            if drive.config_sha256 and cfg.sha256 and drive.config_sha256 != cfg.sha256:
                log.warning("%s was recorded with another vehicle config than %s", path, cfg.source)
            bar.start(drive.drive_id)
            fits.append(fit_drive(drive, truth, cfg, fit_cfg, progress=bar))
    finally:
        bar.close()
    fit = pool(fits)
    fitted = apply_fit(
        base,
        fit,
        distance_dependent=True if distance_dependent else None,
        allow_degenerate=allow_degenerate,
    )
    for line in degenerate_kinds(fitted):
        log.warning("written although degenerate (--allow-degenerate): %s", line)
    if definition == "dissertation":
        log.warning(
            "P_D by the dissertation's counting (a precision) is written into %s: the SPRT "
            "takes it for a detection probability",
            output,
        )
    with atomic_set(output, report) as (t_config, t_pdf):
        assert t_config is not None
        write_vehicle_config(fitted, t_config)
        if t_pdf is not None:
            title = f"SPRT fit of {len(drives)} drive(s)"
            write_sprtfit_report(fit, t_pdf, title=title, prior=base, fitted=fitted)
    if as_json:
        echo_json({**_summary(fit, output, base, fitted), "written": written(output, report)})
        return
    _print_table(fit, base, fitted)
    skipped = sum(fit.skipped_cycles.values())
    if skipped:
        echo(f"skipped {skipped} cycles outside the reference's time span")
    mode = "distance-dependent" if fitted.sprt.distance_dependent else "constant"
    echo(f"fitted config: {output} ({mode} rates; per-bin values written for every fit)")
    echo_written(written(output, report))
