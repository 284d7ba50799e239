"""The ``lbl sprt-fit`` report: fitted SPRT rates per sensor over distance (diss. Fig. 5.3–5.8),
the table of constants (diss. Table 5.1) and the counts behind every value."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_pdf import PdfPages

from lbl.landmarks import Kind
from lbl.sprtfit import FittedRates, SprtFit, fitted_rates
from reports.pdf import KIND_COLOURS, new_page, pdf_report, save_page, table_page

#: (attribute, label) of the three rates, in the order of the dissertation's figures.
RATES = (("p_d", "P_D"), ("beta_nt", "β_NT"), ("beta_fa", "β_FA"))
_MARKERS = {Kind.PO: "o", Kind.DL: "s", Kind.PL: "^"}


def _fmt(v: float) -> str:
    return "–" if not np.isfinite(v) else f"{v:.3f}"


def summary_rows(fit: SprtFit) -> list[list[object]]:
    """One row per (sensor, kind): the constants and the counts behind them (Table 5.1)."""
    rows: list[list[object]] = []
    for (sensor, kind), counts in fit.counts.items():
        r = fitted_rates(counts, fit.config.smoothing)
        s = r.summary
        rows.append(
            [
                sensor,
                kind.value,
                _fmt(r.p_d),
                _fmt(r.beta_nt),
                _fmt(r.beta_fa),
                counts.cycles,
                int(s.detections.sum()),
                int(s.real.sum()),
                int(s.new.sum()),
                int(s.new_real.sum()),
                int(s.redetections.sum()),
                int(s.redetections_false.sum()),
            ]
        )
    return rows


SUMMARY_HEADER = (
    "sensor",
    "kind",
    "P_D",
    "β_NT",
    "β_FA",
    "cycles",
    "detections",
    "real",
    "new",
    "new real",
    "re-det.",
    "re-det. false",
)


def write_sprtfit_report(fit: SprtFit, path: Path | str, *, title: str = "SPRT fit") -> None:
    """Write the PDF report of a fit.

    Args:
        fit: the (pooled) fit.
        path: the PDF to write (atomically).
        title: report title.
    """
    with pdf_report(path, title=title, subject="lbl sprt-fit") as pdf:
        drives = ", ".join(d for d in fit.drives if d) or "(unnamed)"
        cfg = fit.config
        table_page(
            pdf,
            f"{title}: SPRT parameters (cf. diss. Table 5.1) — drives: {drives}; "
            f"{cfg.bins} bins, horizon k = {cfg.horizon}",
            SUMMARY_HEADER,
            summary_rows(fit),
        )
        sensors = list(dict.fromkeys(name for name, _ in fit.counts))
        for name in sensors:
            kinds = [k for (n, k) in fit.counts if n == name]
            rates = {k: fitted_rates(fit.counts[(name, k)], cfg.smoothing) for k in kinds}
            _curves_page(pdf, name, rates)
            _counts_page(pdf, name, rates)


def _curves_page(pdf: PdfPages, sensor: str, rates: dict[Kind, FittedRates]) -> None:
    fig = new_page(f"{sensor}: SPRT rates over distance (cf. diss. Fig. 5.3–5.8)")
    axes: Sequence[Axes] = fig.subplots(1, 3, sharex=True)
    for ax, (attr, label) in zip(axes, RATES, strict=True):
        for kind, r in rates.items():
            _draw_rate(ax, kind, r, attr)
        ax.set_title(label)
        ax.set_xlabel("VRF x [m] (bin centres)")
        ax.set_ylim(-0.02, 1.02)
        ax.grid(True, alpha=0.3)
    axes[0].set_ylabel("rate")
    axes[0].legend(loc="lower left", fontsize=8)
    fig.text(
        0.5,
        0.02,
        "markers: per-bin value (mean over the cycles with data); dashed: smoothing spline "
        "(written to the config); dotted: constant = mean over the bins with data",
        ha="center",
        fontsize=8,
    )
    save_page(pdf, fig)


def _draw_rate(ax: Axes, kind: Kind, r: FittedRates, attr: str) -> None:
    colour = KIND_COLOURS[kind]
    x = r.centres_m
    y = getattr(r, f"{attr}_bins")
    ax.plot(x, y, _MARKERS[kind], color=colour, ms=6, label=f"{kind.value} per bin")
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
    ]
    rows: list[list[object]] = []
    for kind, r in rates.items():
        s = r.summary
        for i in range(r.centres_m.size):
            rows.append(
                [
                    kind.value,
                    f"{s.edges_m[i]:.1f}–{s.edges_m[i + 1]:.1f}",
                    _fmt(r.p_d_bins[i]),
                    int(s.pd_cycles[i]),
                    int(s.detections[i]),
                    int(s.real[i]),
                    _fmt(r.beta_nt_bins[i]),
                    int(s.nt_cycles[i]),
                    int(s.new[i]),
                    int(s.new_real[i]),
                    _fmt(r.beta_fa_bins[i]),
                    int(s.fa_cycles[i]),
                    int(s.redetections[i]),
                    int(s.redetections_false[i]),
                ]
            )
    # long tables go over several pages
    per_page = 32
    for start in range(0, max(len(rows), 1), per_page):
        part = rows[start : start + per_page]
        suffix = f" ({start // per_page + 1})" if len(rows) > per_page else ""
        table_page(pdf, f"{sensor}: counts per distance bin{suffix}", header, part)
