"""The localisation report of ``lbl localise --report`` and ``lbl evaluate`` (spec §8).

Pages, the localiser (LbL) and raw GNSS side by side wherever both exist:

1. at a glance: the verdict and the key figures, the trajectory coloured by the error and the
   error over time with the protection level, shaded where landmarks supported the pose;
2. the summary table (every figure of spec §8, the improvement over GNSS, the settings);
3. the error in the reference's vehicle frame (longitudinal × lateral scatter, lane bound);
4. the trajectory coloured by the absolute error over the map's landmarks (green < 0.6 m,
   yellow 0.6–0.7 m, orange 0.7–1.3 m, dark red above; the spec leaves 0.6–0.7 m open);
5. the error over time (absolute, longitudinal, lateral, heading) with the GNSS jumps, the
   convergence time, the protection level and the supported stretches marked;
6. the Stanford diagram (error against protection level, the four regions counted);
7. histograms and CDFs of the absolute and lateral error with the 68.3/95.5/99.7 % lines;
8. boxplots (quartiles, median, whiskers at 2.5/97.5 %);
9. particles, effective sample size and observations used over time, and the NEES;
10. the recovery after every GNSS jump.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure
from matplotlib.patches import Circle, Rectangle

from lbl.evaluation import LANE_BOUND_M, SIGMA_LEVELS, Evaluation, SourceEvaluation
from lbl.frames import FloatArray
from lbl.landmarks import IntArray, Kind, LandmarkMap
from reports.pdf import KIND_COLOURS, new_page, pdf_report, save_page, table_page

__all__ = ["Diagnostics", "write_localisation_report"]

#: Error classes of the trajectory plot, metres, and their colours.
ERROR_BOUNDS = (0.0, 0.6, 0.7, 1.3, math.inf)
ERROR_COLOURS = ("#2ca02c", "#d9c400", "#ff7f0e", "#8b0000")
_SOURCE_COLOURS = {"LbL": "#1f77b4", "GNSS": "#7f7f7f"}


@dataclass(frozen=True, eq=False)
class Diagnostics:
    """Per-output internals of a particle filter (all (K,), NaN where unknown)."""

    t_ns: IntArray
    particles: FloatArray
    ess: FloatArray
    observations: FloatArray


def _sources(ev: Evaluation) -> list[SourceEvaluation]:
    return [s for s in (ev.lbl, ev.gnss) if s is not None]


def _colour(s: SourceEvaluation, i: int) -> str:
    return _SOURCE_COLOURS.get(s.name, ("#1f77b4", "#7f7f7f")[min(i, 1)])


def _seconds(t_ns: IntArray, t0: int) -> FloatArray:
    return np.asarray((t_ns - t0) * 1e-9, dtype=np.float64)


def _t0(ev: Evaluation) -> int:
    return int(min(int(s.errors.t_ns[0]) for s in _sources(ev)))


# --------------------------------------------------------------------------------------------
# Pages


def _glance(pdf: PdfPages, ev: Evaluation, lmap: LandmarkMap | None, title: str) -> None:
    """Page 1: what a reader needs to judge the run, without turning the page."""
    fig = new_page(f"{title}: at a glance")
    text = fig.add_axes((0.03, 0.06, 0.30, 0.84))
    text.axis("off")
    text.text(0, 1, _key_figures(ev), va="top", family="monospace", fontsize=8.5)
    track = fig.add_axes((0.38, 0.47, 0.60, 0.43))
    e = ev.lbl.errors
    if lmap is not None:
        _draw_map(track, lmap, _box(e.ref_enu), legend_total=True)
    _error_track(fig, track, ev.lbl, colorbar=True)
    track.set_title(f"{ev.lbl.name}: trajectory coloured by the absolute error", fontsize=9)
    over = fig.add_axes((0.38, 0.07, 0.60, 0.32))
    t0 = _t0(ev)
    for i, src in enumerate(_sources(ev)[::-1]):
        over.plot(_seconds(src.errors.t_ns, t0), src.errors.absolute, lw=0.6,
                  color=_colour(src, 1 - i), label=src.name)  # fmt: skip
    _mark_integrity(over, ev, t0)
    over.set_ylim(0.0, _error_ylim(ev))
    over.set_xlabel("time [s]")
    over.set_ylabel("absolute error [m]")
    over.grid(True, lw=0.3)
    over.legend(fontsize=7, loc="upper right", ncol=4)
    save_page(pdf, fig)


def _key_figures(ev: Evaluation) -> str:
    s = ev.lbl
    lines = [_verdict(ev), ""]
    if s.converged_ns is not None:
        t_c = (s.converged_ns - _t0(ev)) * 1e-9
        lines.append(f"after convergence (at {t_c:.1f} s):")
        lines.append(f"  mean {s.after.mean:.3f} m, 99.7 % {s.after.q997:.3f} m")
        lines.append(f"  lateral 99.7 % {s.after_lateral.q997:.3f} m, max {s.after.max_abs:.2f} m")
    else:
        lines.append("never converged (< 0.5 m for 5 s)")
    if math.isfinite(s.supported_share):
        lines.append(f"landmarks supported {100 * s.supported_share:.1f} % of the poses")
        if s.supported_absolute.n:
            lines.append(
                f"  supported: mean {s.supported_absolute.mean:.3f} m, "
                f"99.7 % {s.supported_absolute.q997:.3f} m"
            )
    if math.isfinite(s.nees_mean):
        lines.append(
            f"NEES mean {s.nees_mean:.2f} (ideal 2), {100 * s.nees_in95:.1f} % in χ²₂(95 %)"
        )
    i = s.integrity
    if i is not None:
        lines += [
            f"error > HPL: {100 * i.risk:.2f} % of {i.n} (claimed ≤ 0.1 %)",
            f"HPL ≤ {i.alert_limit_m:g} m: {100 * i.availability:.1f} %, "
            f"≤ {LANE_BOUND_M} m: {100 * i.availability_lane:.1f} %",
        ]
    if s.recoveries:
        n = len(s.recoveries)
        worst = s.recovery_max_s
        if worst == 0.0:
            longest = "none left 0.5 m"
        elif math.isinf(worst):
            peak = max(r.peak_m for r in s.recoveries)
            longest = f"one unsettled at the end (peak {peak:.2f} m)"
        else:
            longest = f"longest recovery {worst:.1f} s"
        lines.append(f"{n} GNSS jump{'s' if n != 1 else ''}, {longest}")
    if s.reconvergence:
        lines.append(
            f"{len(s.reconvergence)} landmark gaps, longest re-convergence "
            f"{_fmt(s.reconvergence_max_s)} s"
        )
    return "\n".join(lines)


def _error_ylim(ev: Evaluation) -> float:
    top = max(float(np.quantile(src.errors.absolute, 0.999)) for src in _sources(ev))
    return max(1.1 * top, 1.0)


def _mark_integrity(ax: Axes, ev: Evaluation, t0: int) -> None:
    """Shade where landmarks supported the pose, draw the protection level and the
    convergence time on an absolute-error axis."""
    e = ev.lbl.errors
    t = _seconds(e.t_ns, t0)
    if e.supported.size and not e.supported.all():
        ax.fill_between(t, 0, 1, where=e.supported, transform=ax.get_xaxis_transform(),
                        color="#2ca02c", alpha=0.12, lw=0, label="landmarks seen")  # fmt: skip
    if e.hpl_m.size and np.isfinite(e.hpl_m).any():
        ax.plot(t, np.where(np.isfinite(e.hpl_m), e.hpl_m, np.nan), lw=0.6, ls="--",
                color="k", label="protection level")  # fmt: skip
    if ev.lbl.convergence_s is not None:
        tc = (int(e.t_ns[0]) - t0) * 1e-9 + ev.lbl.convergence_s
        ax.axvline(tc, color="g", lw=1.0, label=f"converged at {tc:.1f} s (pose time)")


def _box(ref_enu: FloatArray, pad: float = 20.0) -> tuple[float, float, float, float]:
    return (
        float(ref_enu[:, 0].min()) - pad,
        float(ref_enu[:, 1].min()) - pad,
        float(ref_enu[:, 0].max()) + pad,
        float(ref_enu[:, 1].max()) + pad,
    )


def _error_track(fig: Figure, ax: Axes, s: SourceEvaluation, *, colorbar: bool) -> None:
    """The reference track coloured by the error classes, on axes fitted to the track."""
    cmap = colors.ListedColormap(list(ERROR_COLOURS))
    norm = colors.BoundaryNorm([0.0, 0.6, 0.7, 1.3, 1e9], cmap.N)
    e = s.errors
    order = np.argsort(e.absolute)  # worst drawn last, on top
    sc = ax.scatter(e.ref_enu[order, 0], e.ref_enu[order, 1], c=e.absolute[order], cmap=cmap,
                    norm=norm, s=4, lw=0)  # fmt: skip
    x0, y0, x1, y1 = _box(e.ref_enu)
    ax.set_xlim(x0, x1)
    ax.set_ylim(y0, y1)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(True, lw=0.3, alpha=0.5)
    if ax.get_legend_handles_labels()[0]:
        ax.legend(fontsize=6, loc="best")
    if colorbar:
        cb = fig.colorbar(sc, ax=ax, shrink=0.8, ticks=[0.3, 0.65, 1.0, 1.6])
        cb.ax.set_yticklabels(list(_names()), fontsize=7)


def _summary(pdf: PdfPages, ev: Evaluation, settings: Mapping[str, object], title: str) -> None:
    g = ev.gnss
    header = ["figure", ev.lbl.name, g.name if g else "GNSS"]
    rows: list[list[str]] = [[name, _fmt(a), _fmt(b)] for name, a, b in ev.summary_rows()]
    rows.append(["outputs", str(len(ev.lbl.errors)), str(len(g.errors)) if g else "–"])
    rows.append(["GNSS jumps found", str(ev.jumps_t_ns.size), ""])
    rec = [r.recovery_s for r in ev.lbl.recoveries]
    done = [r for r in rec if r is not None]
    rows.append(
        [
            "recovery after jumps: mean / max [s]",
            f"{np.mean(done):.2f} / {np.max(done):.2f}" if done else "–",
            f"{len(rec) - len(done)} not recovered" if rec else "",
        ]
    )
    rows.append(["mean improvement over GNSS", _fmt(ev.improvement) + " ×", ""])
    fig = new_page(f"{title}: localisation summary")
    ax = fig.add_axes((0.04, 0.05, 0.56, 0.85))
    ax.axis("off")
    tab = ax.table(cellText=rows, colLabels=header, loc="upper center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)
    tab.scale(1.0, 1.15)
    side = fig.add_axes((0.63, 0.05, 0.35, 0.85))
    side.axis("off")
    text = "\n".join(f"{k}: {v}" for k, v in settings.items())
    verdict = _verdict(ev)
    side.text(0, 1, verdict + "\n\n" + text, va="top", family="monospace", fontsize=8, wrap=True)
    save_page(pdf, fig)


def _verdict(ev: Evaluation) -> str:
    s = ev.lbl
    lines = [
        f"{s.name}: mean {s.absolute.mean:.3f} m, 99.7 % {s.absolute.q997:.3f} m,",
        f"lateral 99.7 % {s.lateral.q997:.3f} m "
        f"({'within' if s.lateral.q997 <= LANE_BOUND_M else 'OUTSIDE'} ±{LANE_BOUND_M} m),",
        f"{100 * s.lane_share:.1f} % of the time within the lane bound.",
    ]
    if ev.gnss is not None:
        lines.append(f"GNSS: mean {ev.gnss.absolute.mean:.3f} m → {ev.improvement:.1f}× better.")
    return "\n".join(lines)


def _fmt(v: float) -> str:
    if not math.isfinite(v):
        return "–"
    return f"{v:.3f}" if abs(v) < 100 else f"{v:.1f}"


def _scatter(pdf: PdfPages, ev: Evaluation) -> None:
    srcs = _sources(ev)
    fig = new_page("Error in the reference's vehicle frame (each panel at its own scale)")
    for i, s in enumerate(srcs):
        ax = fig.add_subplot(1, len(srcs), i + 1)
        e = s.errors
        lim = max(float(np.quantile(np.abs(e.error_enu), 0.999)) * 1.15, 2.0 * LANE_BOUND_M)
        ax.scatter(e.longitudinal, e.lateral, s=2, alpha=0.3, color=_colour(s, i), lw=0)
        for q, ls in zip(
            (s.absolute.q683, s.absolute.q955, s.absolute.q997), (":", "--", "-"), strict=True
        ):
            ax.add_patch(
                _circle(q, ls, f"{ls} |e| quantile {q:.2f} m")  # 1σ/2σ/3σ circles
            )
        ax.axhline(LANE_BOUND_M, color="r", lw=0.8)
        ax.axhline(-LANE_BOUND_M, color="r", lw=0.8, label=f"lane bound ±{LANE_BOUND_M} m")
        ax.set_xlim(-lim, lim)
        ax.set_ylim(-lim, lim)
        ax.set_aspect("equal")
        ax.set_xlabel("longitudinal error [m] (+ ahead)")
        ax.set_ylabel("lateral error [m] (+ left)")
        ax.set_title(
            f"{s.name}: lon {s.longitudinal.mean:+.2f} ± {s.longitudinal.std:.2f} m, "
            f"lat {s.lateral.mean:+.2f} ± {s.lateral.std:.2f} m",
            fontsize=9,
        )
        ax.grid(True, lw=0.3)
        ax.legend(fontsize=7, loc="upper right")
    save_page(pdf, fig)


def _circle(r: float, ls: str, label: str) -> Circle:
    return Circle((0, 0), r, fill=False, ls=ls, lw=0.9, color="k", label=label)


def _draw_map(
    ax: Axes,
    lmap: LandmarkMap,
    box: tuple[float, float, float, float],
    *,
    legend_total: bool = True,
) -> None:
    """The map's landmarks inside a box (x0, y0, x1, y1), faint, one collection per kind; the
    legend counts those shown and the map's (``legend_total``)."""
    x0, y0, x1, y1 = box
    for kind in Kind:
        t = lmap[kind]
        if not len(t):
            continue
        a = t.anchor
        inside = (a[:, 0] >= x0) & (a[:, 0] <= x1) & (a[:, 1] >= y0) & (a[:, 1] <= y1)
        rows = np.flatnonzero(inside)
        if rows.size == 0:
            continue
        col = KIND_COLOURS[kind]
        shown = f"{rows.size} of {len(t)} shown" if legend_total and rows.size < len(t) else ""
        label = f"map {kind.value} ({shown or rows.size})"
        if kind is Kind.PO:
            ax.plot(a[rows, 0], a[rows, 1], "o", ms=1.5, color=col, alpha=0.5, label=label)
        else:
            segs = [t.vertices(int(i)) for i in rows]
            ax.add_collection(LineCollection(segs, colors=col, lw=0.6, alpha=0.5, label=label))


def _trajectory(pdf: PdfPages, ev: Evaluation, lmap: LandmarkMap | None) -> None:
    srcs = _sources(ev)
    fig = new_page("Trajectory coloured by the absolute error")
    box = _box(ev.lbl.errors.ref_enu)
    wide = (box[2] - box[0]) > 1.5 * (box[3] - box[1])  # a wide track: panels one above another
    for i, s in enumerate(srcs):
        ax = fig.add_subplot(len(srcs), 1, i + 1) if wide else fig.add_subplot(1, len(srcs), i + 1)
        if lmap is not None:
            _draw_map(ax, lmap, box)
        _error_track(fig, ax, s, colorbar=True)
        e = s.errors
        shares = [np.mean((e.absolute >= lo) & (e.absolute < hi)) for lo, hi in _classes()]
        ax.set_title(
            f"{s.name}: "
            + ", ".join(f"{n} {100 * v:.1f} %" for n, v in zip(_names(), shares, strict=True)),
            fontsize=8,
        )
    save_page(pdf, fig)


def _classes() -> list[tuple[float, float]]:
    return list(itertools.pairwise(ERROR_BOUNDS))


def _names() -> tuple[str, ...]:
    return ("< 0.6 m", "0.6–0.7 m", "0.7–1.3 m", "> 1.3 m")


def _over_time(pdf: PdfPages, ev: Evaluation) -> None:
    srcs = _sources(ev)
    t0 = _t0(ev)
    fig = new_page("Error over time")
    specs = (
        ("absolute", "absolute error [m]"),
        ("longitudinal", "longitudinal [m]"),
        ("lateral", "lateral [m]"),
        ("heading_deg", "heading [deg]"),
    )
    axes = [fig.add_subplot(4, 1, k + 1) for k in range(4)]
    for k, (attr, label) in enumerate(specs):
        ax = axes[k]
        for i, s in enumerate(srcs[::-1]):
            e = s.errors
            ax.plot(
                _seconds(e.t_ns, t0),
                getattr(e, attr),
                lw=0.6,
                color=_colour(s, 1 - i),
                label=s.name,
            )
        for tj in ev.jumps_t_ns:
            ax.axvline((int(tj) - t0) * 1e-9, color="r", lw=0.4, alpha=0.5)
        if attr == "lateral":
            ax.axhline(LANE_BOUND_M, color="r", lw=0.8, ls="--")
            ax.axhline(-LANE_BOUND_M, color="r", lw=0.8, ls="--")
        if attr == "absolute":
            _mark_integrity(ax, ev, t0)
            ax.set_ylim(0.0, _error_ylim(ev))
        ax.set_ylabel(label, fontsize=8)
        ax.grid(True, lw=0.3)
        if k == 0:
            ax.legend(fontsize=7, loc="upper right", ncol=3)
            ax.set_title("red lines: GNSS jumps; green: landmarks seen", fontsize=8)
    axes[-1].set_xlabel("time [s]")
    save_page(pdf, fig)


def _stanford(pdf: PdfPages, ev: Evaluation) -> None:
    """Error against protection level, log–log, the four regions of the alert limit counted."""
    i = ev.lbl.integrity
    assert i is not None
    e = ev.lbl.errors
    ok = np.isfinite(e.hpl_m) & ~np.isnan(e.hpl_m)
    fig = new_page("Stanford diagram: error against protection level")
    ax = fig.add_axes((0.08, 0.09, 0.55, 0.8))
    al = i.alert_limit_m
    err = np.maximum(e.absolute[ok], 1e-3)
    hpl = np.maximum(e.hpl_m[ok], 1e-3)
    lo = min(float(err.min()), float(hpl.min()), 0.01) if err.size else 0.01
    hi = max(float(err.max()) if err.size else 1.0, float(hpl.max()) if hpl.size else 1.0, 3 * al)
    ax.add_patch(Rectangle((lo, lo), al - lo, al - lo, color="#2ca02c", alpha=0.08))
    ax.add_patch(Rectangle((lo, al), al - lo, hi - al, color="#d62728", alpha=0.08))
    ax.add_patch(Rectangle((al, lo), hi - al, hi - lo, color="#7f7f7f", alpha=0.08))
    ax.scatter(hpl, err, s=3, lw=0, alpha=0.4, color="C0")
    ax.plot([lo, hi], [lo, hi], color="k", lw=0.8, label="error = HPL")
    ax.axvline(al, color="r", lw=0.8, ls="--", label=f"alert limit {al:g} m")
    ax.axhline(al, color="r", lw=0.8, ls="--")
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlim(lo, hi)
    ax.set_ylim(lo, hi)
    ax.set_xlabel("horizontal protection level [m]")
    ax.set_ylabel("absolute error [m]")
    ax.grid(True, which="both", lw=0.3)
    ax.legend(fontsize=7, loc="upper left")
    none = int(np.sum(np.isinf(e.hpl_m)))
    lines = [
        f"{i.n} outputs with a protection level",
        f"({none} without landmarks claim none: unavailable)",
        "",
        f"nominal (error ≤ HPL ≤ AL):    {i.nominal}",
        f"misleading (HPL < error ≤ AL): {i.misleading}",
        f"hazardous (HPL ≤ AL < error):  {i.hazardous}",
        f"unavailable (HPL > AL):        {i.unavailable}",
        "",
        f"error > HPL: {100 * i.risk:.2f} % (claimed ≤ 0.1 %)",
        f"availability: HPL ≤ {al:g} m {100 * i.availability:.1f} %,",
        f"  ≤ {LANE_BOUND_M} m {100 * i.availability_lane:.1f} %",
    ]
    side = fig.add_axes((0.67, 0.09, 0.3, 0.8))
    side.axis("off")
    side.text(0, 1, "\n".join(lines), va="top", family="monospace", fontsize=8.5)
    save_page(pdf, fig)


def _distributions(pdf: PdfPages, ev: Evaluation) -> None:
    srcs = _sources(ev)
    fig = new_page("Distribution of the errors")
    for row, attr in enumerate(("absolute", "lateral")):
        hist = fig.add_subplot(2, 2, 2 * row + 1)
        cdf = fig.add_subplot(2, 2, 2 * row + 2)
        data = [np.abs(getattr(s.errors, attr)) for s in srcs]
        hi = max(float(np.quantile(d, 0.999)) for d in data) * 1.05
        bins = [float(b) for b in np.linspace(0.0, max(hi, 0.1), 60)]
        for i, (s, d) in enumerate(zip(srcs, data, strict=True)):
            col = _colour(s, i)
            hist.hist(d, bins=bins, color=col, alpha=0.5, label=s.name, density=True)
            x = np.sort(d)
            cdf.plot(x, np.arange(1, x.size + 1) / x.size, color=col, label=s.name)
            for q in np.quantile(d, SIGMA_LEVELS):
                cdf.axvline(float(q), color=col, lw=0.6, ls="--")
        for lvl, name in zip(SIGMA_LEVELS, ("1σ 68.3 %", "2σ 95.5 %", "3σ 99.7 %"), strict=True):
            cdf.axhline(lvl, color="k", lw=0.5, ls=":")
            cdf.text(bins[-1], lvl, name, fontsize=6, ha="right", va="bottom")
        if attr == "lateral":
            cdf.axvline(LANE_BOUND_M, color="r", lw=0.8, label=f"{LANE_BOUND_M} m")
        hist.set_xlabel(f"|{attr} error| [m]")
        hist.set_ylabel("density")
        cdf.set_xlabel(f"|{attr} error| [m]")
        cdf.set_ylabel("share ≤ x")
        cdf.set_xlim(0, bins[-1])
        for ax in (hist, cdf):
            ax.grid(True, lw=0.3)
            ax.legend(fontsize=7)
    save_page(pdf, fig)


def _boxplots(pdf: PdfPages, ev: Evaluation) -> None:
    srcs = _sources(ev)
    fig = new_page("Boxplots (box: quartiles, line: median, whiskers: 2.5 / 97.5 %)")
    for k, attr in enumerate(("absolute", "longitudinal", "lateral")):
        ax = fig.add_subplot(1, 3, k + 1)
        data = [getattr(s.errors, attr) for s in srcs]
        bp = ax.boxplot(data, whis=(2.5, 97.5), showfliers=False, patch_artist=True, widths=0.5)
        ax.set_xticks(range(1, len(srcs) + 1), [s.name for s in srcs])
        for i, (patch, s) in enumerate(zip(bp["boxes"], srcs, strict=True)):
            patch.set_facecolor(_colour(s, i))
            patch.set_alpha(0.5)
        if attr == "lateral":
            ax.axhline(LANE_BOUND_M, color="r", lw=0.8, ls="--")
            ax.axhline(-LANE_BOUND_M, color="r", lw=0.8, ls="--")
        ax.set_title(f"{attr} error [m]", fontsize=9)
        ax.grid(True, lw=0.3, axis="y")
    save_page(pdf, fig)


def _internals(pdf: PdfPages, ev: Evaluation, diag: Diagnostics) -> None:
    t0 = _t0(ev)
    t = _seconds(diag.t_ns, t0)
    fig = new_page("Particle filter internals")
    ax1 = fig.add_subplot(3, 1, 1)
    ax1.plot(t, diag.particles, lw=0.8, label="particles F")
    ax1.plot(t, diag.ess, lw=0.6, label="effective sample size")
    ax1.set_ylabel("count")
    ax1.legend(fontsize=7)
    ax2 = fig.add_subplot(3, 1, 2, sharex=ax1)
    ax2.plot(t, diag.observations, lw=0.6, color="C2")
    ax2.set_ylabel("observations used")
    ax3 = fig.add_subplot(3, 1, 3, sharex=ax1)
    e = ev.lbl.errors
    if np.isfinite(e.nees).any():
        ax3.semilogy(_seconds(e.t_ns, t0), np.maximum(e.nees, 1e-3), lw=0.5, color="C3")
        ax3.axhline(5.99, color="k", ls="--", lw=0.8, label="χ²₂(95 %) = 5.99")
        ax3.axhline(2.0, color="g", ls=":", lw=0.8, label="ideal mean 2")
        ax3.set_title(
            f"position NEES: mean {ev.lbl.nees_mean:.2f}, "
            f"{100 * ev.lbl.nees_in95:.1f} % within the 95 % bound",
            fontsize=8,
        )
        ax3.legend(fontsize=7)
    ax3.set_ylabel("NEES")
    ax3.set_xlabel("time [s]")
    for ax in (ax1, ax2, ax3):
        ax.grid(True, lw=0.3)
    save_page(pdf, fig)


def _recovery_table(pdf: PdfPages, ev: Evaluation, t0: int) -> None:
    rows: Sequence[Sequence[object]] = [
        [
            f"{(r.t_ns - t0) * 1e-9:.1f}",
            "–" if r.recovery_s is None else f"{r.recovery_s:.2f}",
            _fmt(r.peak_m),
        ]
        for r in ev.lbl.recoveries[:40]
    ]
    table_page(
        pdf,
        f"{ev.lbl.name} after the GNSS jumps ({len(rows)} of {len(ev.lbl.recoveries)})",
        ["jump at [s]", "recovery [s]", "peak error within 10 s [m]"],
        rows,
    )


def write_localisation_report(
    evaluation: Evaluation,
    path: Path | str,
    *,
    lmap: LandmarkMap | None = None,
    diagnostics: Diagnostics | None = None,
    settings: Mapping[str, object] | None = None,
    title: str = "lbl localise",
) -> None:
    """Write the localisation report (spec §8) as one PDF, atomically.

    Args:
        evaluation: the evaluation (localiser and, if given, GNSS).
        path: the PDF to write.
        lmap: the map to draw under the trajectory (optional).
        diagnostics: particle counts, ESS and observations over time (optional).
        settings: key/value lines for the summary page (drive, map, seed, …).
        title: the report's title.
    """
    with pdf_report(path, title=title, subject="lbl localisation evaluation (spec §8)") as pdf:
        _glance(pdf, evaluation, lmap, title)
        _summary(pdf, evaluation, settings or {}, title)
        _scatter(pdf, evaluation)
        _trajectory(pdf, evaluation, lmap)
        _over_time(pdf, evaluation)
        if evaluation.lbl.integrity is not None:
            _stanford(pdf, evaluation)
        _distributions(pdf, evaluation)
        _boxplots(pdf, evaluation)
        if diagnostics is not None and diagnostics.t_ns.size:
            _internals(pdf, evaluation, diagnostics)
        if evaluation.lbl.recoveries:
            _recovery_table(pdf, evaluation, _t0(evaluation))
