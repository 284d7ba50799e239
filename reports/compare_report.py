"""The ``lbl compare`` report (spec §9; dissertation Fig. 5.10–5.25 style).

Pages: both maps over the trajectory with the window circles; per kind and for all kinds
combined the trajectory coloured by precision, recall, F1 (0 … 1) and by the count difference
|A| − |B| (diverging, centred on 0); histograms of the window values; the global confusion
table, the subtype confusion, the Chamfer AP and the settings.
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib import colors
from matplotlib.axes import Axes
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.collections import LineCollection
from matplotlib.figure import Figure

from lbl.compare import ALL, CompareResult, WindowMetrics
from lbl.landmarks import Kind, LandmarkMap
from reports.pdf import KIND_COLOURS, new_page, pdf_report, save_page, table_page

_NAMES = {"PO": "points (PO)", "DL": "lines (DL)", "PL": "polylines (PL)", ALL: "all kinds"}
_SCORES = (("precision", "precision"), ("recall", "recall"), ("f1", "F1 (similarity)"))


def _draw_map(ax: Axes, lmap: LandmarkMap, *, alpha: float, suffix: str) -> None:
    """Landmarks in ENU: poles as dots, lines as one collection per kind (fast for big maps)."""
    for kind in Kind:
        t = lmap[kind]
        if not len(t):
            continue
        label = f"{kind.value} {suffix} ({len(t)})"
        col = KIND_COLOURS[kind]
        if kind is Kind.PO:
            ax.plot(t.xy[:, 0], t.xy[:, 1], "o", ms=2, color=col, alpha=alpha, label=label)
        else:
            segs = [t.vertices(i) for i in range(len(t))]
            ax.add_collection(
                LineCollection(segs, colors=col, linewidths=0.8, alpha=alpha, label=label)
            )
    ax.autoscale_view()


def _equal(ax: Axes) -> None:
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.grid(True, lw=0.3, alpha=0.5)


def _paths(ax: Axes, result: CompareResult) -> None:
    for i, p in enumerate(result.paths_xy_enu):
        ax.plot(
            p[:, 0],
            p[:, 1],
            "-",
            color="0.55",
            lw=0.8,
            zorder=1,
            label="trajectory" if i == 0 else None,
        )


def _overview(
    pdf: PdfPages, result: CompareResult, a: LandmarkMap, b: LandmarkMap, names: tuple[str, str]
) -> None:
    fig = new_page(f"Maps A ({names[0]}) and B ({names[1]}) over the trajectory")
    ax = fig.add_subplot(111)
    _paths(ax, result)
    _draw_map(ax, a, alpha=0.9, suffix="A")
    _draw_map(ax, b, alpha=0.45, suffix="B")
    c = result.centres_xy_enu
    r = result.config.radius_m
    theta = np.linspace(0, 2 * np.pi, 65)
    circle = np.column_stack([np.cos(theta), np.sin(theta)]) * r
    ax.add_collection(
        LineCollection(
            [circle + p for p in c],
            colors="k",
            linewidths=0.3,
            alpha=0.35,
            label=f"windows ({c.shape[0]}, r = {r:g} m)",
        )
    )
    _equal(ax)
    ax.legend(loc="best", fontsize=8)
    save_page(pdf, fig)


def _coloured(
    fig: Figure,
    ax: Axes,
    result: CompareResult,
    values: np.ndarray,
    *,
    title: str,
    cmap: str,
    norm: colors.Normalize,
    label: str,
    ticks: np.ndarray | None = None,
    empty: np.ndarray | None = None,
) -> None:
    """Window centres coloured by ``values``; windows flagged ``empty`` (no landmark in either
    map, scored 0 by definition) drawn as grey crosses instead."""
    _paths(ax, result)
    c = result.centres_xy_enu
    hollow = np.zeros(c.shape[0], dtype=bool) if empty is None else empty
    if hollow.any():
        ax.plot(
            c[hollow, 0],
            c[hollow, 1],
            "x",
            color="0.45",
            ms=4,
            zorder=2,
            label=f"empty window, scored 0 ({int(hollow.sum())})",
        )
        ax.legend(loc="best", fontsize=7)
    c, values = c[~hollow], values[~hollow]
    sc = ax.scatter(
        c[:, 0],
        c[:, 1],
        c=values,
        cmap=cmap,
        norm=norm,
        s=22,
        edgecolors="k",
        linewidths=0.2,
        zorder=3,
    )
    fig.colorbar(sc, ax=ax, label=label, shrink=0.85, ticks=ticks)
    ax.set_title(title, fontsize=10)
    _equal(ax)


def _kind_page(pdf: PdfPages, result: CompareResult, key: str) -> None:
    m = result.windows[key]
    conf = result.confusion[key]
    fig = new_page(
        f"{_NAMES[key]}: window scores along the trajectory — global P {conf.precision:.2f}, "
        f"R {conf.recall:.2f}, F1 {conf.f1:.2f}"
    )
    axes = fig.subplots(2, 2)
    unit = colors.Normalize(0.0, 1.0)
    for ax, (attr, name) in zip(axes.flat[:3], _SCORES, strict=True):
        vals = getattr(m, attr)
        _coloured(
            fig,
            ax,
            result,
            vals,
            title=f"{name} per window (mean {np.mean(vals):.2f})",
            cmap="RdYlGn",
            norm=unit,
            label=f"{name} [0–1]",
            empty=m.empty,
        )
    diff = m.count_diff
    lim = max(1, int(np.max(np.abs(diff))) if diff.size else 1)
    width = max(1, int(np.ceil(lim / 10)))  # integer bins, at most ~21 colours
    edges = np.arange(-lim - 0.5, lim + 0.5 + width, width, dtype=float)
    _coloured(
        fig,
        axes[1, 1],
        result,
        diff,
        title=f"landmark count difference |A| − |B| (mean {np.mean(diff):+.2f})",
        cmap="coolwarm",
        norm=colors.BoundaryNorm(edges, 256),
        label="|A| − |B| [landmarks]",
        ticks=(edges[:-1] + 0.5 * width).round(),
    )
    fig.subplots_adjust(left=0.07, right=0.95, bottom=0.07, top=0.9, wspace=0.25, hspace=0.3)
    save_page(pdf, fig)


def _hist_page(pdf: PdfPages, result: CompareResult, key: str) -> None:
    m: WindowMetrics = result.windows[key]
    n = len(m)
    fig = new_page(
        f"{_NAMES[key]}: distribution over the {n} windows "
        f"({int(m.empty.sum())} hold no landmark in either map and score 0)"
    )
    axes = fig.subplots(2, 2)
    bins = np.linspace(0.0, 1.0, 21)
    for ax, (attr, name) in zip(axes.flat[:3], _SCORES, strict=True):
        vals = getattr(m, attr)
        ax.hist(vals, bins=bins, color="#4c72b0", edgecolor="white")
        ax.axvline(
            float(np.mean(vals)), color="k", ls="--", lw=1, label=f"mean {np.mean(vals):.2f}"
        )
        ax.set_xlabel(f"{name} [0–1]")
        ax.set_ylabel("windows")
        ax.set_title(f"{name} per window", fontsize=10)
        ax.legend(fontsize=8)
    diff = m.count_diff
    lo, hi = (int(diff.min()), int(diff.max())) if n else (0, 0)
    ax = axes[1, 1]
    ax.hist(diff, bins=np.arange(lo - 0.5, hi + 1.5, 1.0), color="#dd8452", edgecolor="white")
    ax.set_xlabel("|A| − |B| [landmarks]")
    ax.set_ylabel("windows")
    ax.set_title("landmark count difference per window", fontsize=10)
    fig.subplots_adjust(left=0.07, right=0.95, bottom=0.07, top=0.9, wspace=0.25, hspace=0.3)
    save_page(pdf, fig)


def _table(ax: Axes, title: str, header: Sequence[str], rows: Sequence[Sequence[object]]) -> None:
    ax.axis("off")
    ax.set_title(title, fontsize=10, loc="left")
    if not rows:
        ax.text(0.5, 0.5, "(no data)", ha="center", va="center")
        return
    cells = [[f"{v:.3f}" if isinstance(v, float) else str(v) for v in r] for r in rows]
    tab = ax.table(cellText=cells, colLabels=list(header), loc="upper center", cellLoc="center")
    tab.auto_set_font_size(False)
    tab.set_fontsize(8)
    tab.scale(1.0, 1.25)


def _summary_page(pdf: PdfPages, result: CompareResult) -> None:
    fig = new_page("Global figures")
    ax1, ax2, ax3 = fig.subplots(3, 1, gridspec_kw={"height_ratios": [1.2, 1.0, 1.0]})
    keys = [*(k.value for k in result.config.kinds), ALL]
    rows: list[list[object]] = []
    for key in keys:
        c = result.confusion[key]
        w = result.windows[key]
        rows.append(
            [
                _NAMES[key],
                c.n_a,
                c.n_b,
                c.rp,
                c.fp,
                c.fn,
                c.precision,
                c.recall,
                c.f1,
                w.mean("f1"),
            ]
        )
    empty = int(result.windows[ALL].empty.sum())
    _table(
        ax1,
        "Confusion: each landmark of the examined area counted once (one matching "
        "over the whole area; A* / B* = landmarks in some window). Mean window F1: over the "
        "windows with a landmark of that kind in either map (of any kind: "
        f"{result.n_windows - empty} of {result.n_windows})",
        ["kind", "|A*|", "|B*|", "rp", "fp", "fn", "precision", "recall", "F1", "mean window F1"],
        rows,
    )
    thr = result.config.chamfer_thresholds_m
    ap_rows = [
        [k.value, ap.n_gt, ap.n_pred, *(float(v) for v in ap.ap), ap.mean_ap]
        for k, ap in result.chamfer.items()
    ]
    _table(
        ax2,
        "Chamfer-distance AP (MapTR / HDMapNet): A = ground truth, B = prediction, "
        "confidence = belief",
        ["kind", "GT", "pred", *(f"AP@{t:g} m" for t in thr), "mAP"],
        ap_rows,
    )
    s = result.summary()
    cfg_rows = [
        [k, str(s[k])]
        for k in (
            "step_m",
            "radius_m",
            "kinds",
            "default_sigma_m",
            "match_radius_m",
            "pl_gate_m",
            "gate",
            "p_g",
            "covariance",
            "matcher",
            "n_windows",
            "map_counts",
        )
    ]
    _table(ax3, "Settings", ["setting", "value"], cfg_rows)
    save_page(pdf, fig)


def _subtype_rows(result: CompareResult) -> list[list[object]]:
    rows: list[list[object]] = []
    for kind, st in result.subtypes.items():
        for i, la in enumerate(st.labels_a):
            for j, lb in enumerate(st.labels_b):
                if st.counts[i, j]:
                    rows.append([kind.value, la, lb, int(st.counts[i, j])])
            if st.unmatched_a[i]:
                rows.append([kind.value, la, "(none: fn)", int(st.unmatched_a[i])])
        for j, lb in enumerate(st.labels_b):
            if st.unmatched_b[j]:
                rows.append([kind.value, "(none: fp)", lb, int(st.unmatched_b[j])])
    return rows


def write_compare_report(
    result: CompareResult,
    map_a: LandmarkMap,
    map_b: LandmarkMap,
    path: Path | str,
    *,
    names: tuple[str, str] = ("A", "B"),
    title: str = "lbl compare",
) -> None:
    """Write the comparison PDF (atomically).

    Args:
        result: what :func:`lbl.compare.compare_maps` returned.
        map_a, map_b: the compared maps in the result's ENU frame.
        path: the PDF to write.
        names: how to call the two maps (e.g. their file names).
        title: document title.
    """
    with pdf_report(path, title=title, subject="lbl compare") as pdf:
        _summary_page(pdf, result)  # the answer first: the global figures
        _overview(pdf, result, map_a, map_b, names)
        keys = [*(k.value for k in result.config.kinds), ALL]
        for key in keys:
            _kind_page(pdf, result, key)
        for key in keys:
            _hist_page(pdf, result, key)
        rows = _subtype_rows(result)
        for start in range(0, max(len(rows), 1), 30):
            table_page(
                pdf,
                "Subtype confusion of the global matching (pairs; fn/fp unmatched)",
                ["kind", "subtype in A", "subtype in B", "landmarks"],
                rows[start : start + 30],
            )
