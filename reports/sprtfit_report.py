"""The ``lbl sprt-fit`` report: fitted SPRT rates per sensor over distance (diss. Fig. 5.3–5.8),
the table of constants (diss. Table 5.1) and the counts behind every value."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_pdf import PdfPages

from lbl.config import SprtParams, VehicleConfig
from lbl.landmarks import Kind
from lbl.sprtfit import FittedRates, SprtFit, degenerate_keys, fitted_rates
from reports.pdf import KIND_COLOURS, new_page, pdf_report, save_page, table_page

#: (attribute, label) of the three rates, in the order of the dissertation's figures.
RATES = (("p_d", "P_D"), ("beta_nt", "β_NT"), ("beta_fa", "β_FA"))
_LABEL = dict(RATES)
_MARKERS = {Kind.PO: "o", Kind.DL: "s", Kind.PL: "^"}


def _fmt(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{v:.3f}"


def status(rates: FittedRates, degenerate: bool = False) -> str:
    """What became of a sensor and kind's rates: ``fitted``, ``fitted, prior β_FA`` (a β with
    too few events to fit keeps the prior's value), ``kept (no evidence)`` (too few cycles
    with truth in view: the prior values stay) or ``degenerate`` (written with
    ``--allow-degenerate``)."""
    if degenerate:
        return "degenerate"
    if rates.kept:
        return "kept (no evidence)"
    if rates.unidentified:
        return "fitted, prior " + "/".join(_LABEL[n] for n in rates.unidentified)
    return "fitted"


def summary_rows(
    fit: SprtFit, prior: VehicleConfig | None = None, fitted: VehicleConfig | None = None
) -> list[list[object]]:
    """One row per (sensor, kind) (:data:`SUMMARY_HEADER`): what became of it, the cycles with
    truth in view, the prior and the fitted constants side by side (cf. diss. Table 5.1), the
    precision beside P_D and the counts behind them. Without the configs the prior and
    written columns are empty."""
    bad = degenerate_keys(fitted) if fitted else set()
    rows: list[list[object]] = []
    for (sensor, kind), counts in fit.counts.items():
        r = fitted_rates(counts, fit.config)
        s = r.summary
        old = _params(prior, sensor, kind)
        new = _params(fitted, sensor, kind)
        rows.append(
            [
                sensor,
                kind.value,
                status(r, f"{sensor}/{kind.value}" in bad),
                r.truth_cycles,
                _fmt(old.p_d if old else np.nan),
                _fmt(r.p_d),
                _fmt(new.p_d if new else np.nan),
                _fmt(r.precision),
                _fmt(old.beta_nt if old else np.nan),
                _fmt(r.beta_nt),
                _fmt(old.beta_fa if old else np.nan),
                _fmt(r.beta_fa),
                _fmt(r.beta_fa_share),
                int(s.truth.sum()),
                int(s.truth_detected.sum()),
                int(s.detections.sum()),
                int(s.real.sum()),
                int(s.new.sum()),
                int(s.new_real.sum()),
                int(s.redetections.sum()),
                int(s.redetections_false.sum()),
                int(s.false_detections.sum()),
            ]
        )
    return rows


def _params(config: VehicleConfig | None, sensor: str, kind: Kind) -> SprtParams | None:
    if config is None or sensor not in config.sensor_names:
        return None
    kc = config.sensor(sensor).kinds.get(kind)
    return kc.sprt if kc is not None else None


SUMMARY_HEADER = (
    "sensor",
    "kind",
    "status",
    "cycles in view",
    "P_D prior",
    "P_D fit",
    "P_D written",
    "precision",
    "β_NT prior",
    "β_NT fit",
    "β_FA prior",
    "β_FA fit",
    "β_FA share",
    "truth",
    "detected",
    "detections",
    "real",
    "new",
    "new real",
    "re-det.",
    "re-det. false",
    "false det.",
)


def write_sprtfit_report(
    fit: SprtFit,
    path: Path | str,
    *,
    title: str = "SPRT fit",
    prior: VehicleConfig | None = None,
    fitted: VehicleConfig | None = None,
) -> None:
    """Write the PDF report of a fit.

    Args:
        fit: the (pooled) fit.
        path: the PDF to write (atomically).
        title: report title.
        prior: the config the fit started from (its values beside the fitted ones).
        fitted: the config written (its P_D, the kinds found degenerate).
    """
    with pdf_report(path, title=title, subject="lbl sprt-fit") as pdf:
        drives = ", ".join(d for d in fit.drives if d) or "(unnamed)"
        cfg = fit.config
        what = (
            "P_D = detected / truth in view"
            if cfg.definition == "detection"
            else ("P_D = rp/(rp + fp) (the dissertation's counting)")
        )
        fa = (
            "β_FA = share of the false detections that re-detect an earlier one (how often a "
            "false track is hit again)"
            if cfg.beta_fa_counting == "repeat"
            else "β_FA = share of the re-detections that are false (spec §10)"
        )
        rows = summary_rows(fit, prior, fitted)
        cut = SUMMARY_HEADER.index("truth")  # the rates on one page, their counts on the next
        table_page(
            pdf,
            f"{title}: SPRT parameters (cf. diss. Table 5.1)",
            SUMMARY_HEADER[:cut],
            [r[:cut] for r in rows],
            note=(
                f"Drives: {drives}. {cfg.bins} distance bins (from each sensor's mounting "
                f"point), horizon k = {cfg.horizon}. {what}; precision = rp/(rp + fp). {fa}; "
                "β_FA share = false / all re-detections (spec §10), for comparison. "
                f"cycles in view: cycles with a truth landmark in the sensor's view; kinds with "
                f"fewer than {cfg.min_evidence} keep the prior ('kept (no evidence)'), and so "
                f"does a β resting on fewer than {cfg.min_events} real or false events "
                "(the counts are on the next page). P_D written: the value in the written "
                "config."
            ),
        )
        table_page(
            pdf,
            f"{title}: the counts behind the rates",
            SUMMARY_HEADER[:2] + SUMMARY_HEADER[cut:],
            [r[:2] + r[cut:] for r in rows],
            note=(
                "Over all cycles (β_NT and β_FA: the cycles with k − 1 earlier ones). truth / "
                "detected: truth landmarks in view, of which a detection matched (P_D). "
                "detections / real: all detections, of which matched the truth (precision). "
                "new / new real: detections matching none of the previous k − 1 cycles' (β_NT). "
                "re-det. / re-det. false / false det.: re-detections, of which false, and all "
                "false detections (β_FA = re-det. false / false det.; the spec's share = "
                "re-det. false / re-det.)."
            ),
        )
        sensors = list(dict.fromkeys(name for name, _ in fit.counts))
        for name in sensors:
            kinds = [k for (n, k) in fit.counts if n == name]
            rates = {k: fitted_rates(fit.counts[(name, k)], cfg) for k in kinds}
            _curves_page(pdf, name, rates)
            _counts_page(pdf, name, rates)


def _curves_page(pdf: PdfPages, sensor: str, rates: dict[Kind, FittedRates]) -> None:
    fig = new_page(f"{sensor}: SPRT rates over distance (cf. diss. Fig. 5.3–5.8)")
    axes: Sequence[Axes] = fig.subplots(1, 3, sharex=True)
    for ax, (attr, label) in zip(axes, RATES, strict=True):
        for kind, r in rates.items():
            _draw_rate(ax, kind, r, attr)
        ax.set_title(label)
        ax.set_xlabel("distance from the sensor [m] (bin centres)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("rate")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.text(
        0.05,
        0.015,
        "markers: per-bin value (mean over the cycles with data; hollow: too little truth in "
        "view to count); dashed: smoothing spline over the bins with evidence (written to the "
        "config); dotted: constant = mean over those bins (over all bins with data if none has "
        "enough). A kind kept for lack of evidence writes the prior's values.",
        fontsize=8,
        wrap=True,
    )
    save_page(pdf, fig)


def _draw_rate(ax: Axes, kind: Kind, r: FittedRates, attr: str) -> None:
    colour = KIND_COLOURS[kind]
    x = r.centres_m
    y = getattr(r, f"{attr}_bins")
    ev = r.evident
    label = f"{kind.value} per bin" + (" (kept: no evidence)" if r.kept else "")
    ax.plot(x[ev], y[ev], _MARKERS[kind], color=colour, ms=6, label=label if ev.any() else None)
    if not ev.all():
        ax.plot(
            x[~ev], y[~ev], _MARKERS[kind], mfc="none", color=colour, ms=6,
            label=None if ev.any() else label,
        )  # fmt: skip
    if r.kept:
        return
    spline = getattr(r, f"{attr}_spline")
    if np.isfinite(spline).all():
        ax.plot(x, spline, "--", color=colour, lw=1.2, label=f"{kind.value} spline")
    const = getattr(r, attr)
    if np.isfinite(const):
        ax.axhline(const, color=colour, ls=":", lw=1.0, label=f"{kind.value} = {const:.3f}")


def _counts_page(pdf: PdfPages, sensor: str, rates: dict[Kind, FittedRates]) -> None:
    """Per bin: the cycles with data and the counts behind each rate."""
    header = [
        "kind",
        "bin [m]",
        "P_D",
        "cycles in view",
        "truth",
        "detected",
        "precision",
        "cycles",
        "det.",
        "real",
        "β_NT",
        "cycles",
        "new",
        "new real",
        "β_FA",
        "cycles",
        "re-det.",
        "false",
        "false det.",
    ]
    rows: list[list[object]] = []
    for kind, r in rates.items():
        s = r.summary
        fa_cycles = s.beta_fa_counted(r.beta_fa_definition)[2]
        for i in range(r.centres_m.size):
            rows.append(
                [
                    kind.value,
                    f"{s.edges_m[i]:.1f}–{s.edges_m[i + 1]:.1f}",
                    _fmt(r.p_d_bins[i]) + ("" if r.evident[i] else " (few)"),
                    int(s.pd_cycles[i]),
                    int(s.truth[i]),
                    int(s.truth_detected[i]),
                    _fmt(r.precision_bins[i]),
                    int(s.prec_cycles[i]),
                    int(s.detections[i]),
                    int(s.real[i]),
                    _fmt(r.beta_nt_bins[i]),
                    int(s.nt_cycles[i]),
                    int(s.new[i]),
                    int(s.new_real[i]),
                    _fmt(r.beta_fa_bins[i]),
                    int(fa_cycles[i]),
                    int(s.redetections[i]),
                    int(s.redetections_false[i]),
                    int(s.false_detections[i]),
                ]
            )
    # long tables go over several pages
    per_page = 32
    for start in range(0, max(len(rows), 1), per_page):
        part = rows[start : start + per_page]
        suffix = f" ({start // per_page + 1})" if len(rows) > per_page else ""
        table_page(pdf, f"{sensor}: counts per distance bin{suffix}", header, part)
