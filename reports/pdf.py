"""Shared pieces of every PDF report: an atomic multi-page PDF, a table page, map drawing."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Sequence
from pathlib import Path

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt
from matplotlib.axes import Axes
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.figure import Figure

from formats.io import atomic_path
from lbl.landmarks import Kind, LandmarkMap

#: One colour per landmark kind, used by every report.
KIND_COLOURS = {Kind.PO: "#d62728", Kind.DL: "#1f77b4", Kind.PL: "#2ca02c"}
A4_LANDSCAPE = (11.69, 8.27)


@contextlib.contextmanager
def pdf_report(path: Path | str, *, title: str, subject: str = "") -> Iterator[PdfPages]:
    """A multi-page PDF written atomically: the file appears only once the report is complete."""
    with atomic_path(path) as tmp, PdfPages(tmp) as pdf:
        info = pdf.infodict()
        info["Title"] = title
        info["Subject"] = subject
        info["Creator"] = "lbl"
        # no clock in the file: equal inputs give equal bytes (SOURCE_DATE_EPOCH still sets one)
        info["CreationDate"] = None
        yield pdf


def new_page(title: str) -> Figure:
    """A landscape A4 figure with a title."""
    fig = plt.figure(figsize=A4_LANDSCAPE)
    fig.suptitle(title, fontsize=14, fontweight="bold")
    return fig


def save_page(pdf: PdfPages, fig: Figure) -> None:
    """Add a page and free the figure."""
    pdf.savefig(fig)  # type: ignore[no-untyped-call]
    plt.close(fig)


def table_page(
    pdf: PdfPages,
    title: str,
    header: Sequence[str],
    rows: Sequence[Sequence[object]],
    note: str | None = None,
) -> None:
    """A page holding one table (values formatted by ``str``/``:.3g``), with an optional
    ``note`` in small print at the foot of the page (what the columns mean, settings)."""
    fig = new_page(title)
    if note:
        fig.text(0.05, 0.04, note, fontsize=8, va="bottom", wrap=True)
    ax = fig.add_subplot(111)
    ax.axis("off")
    cells = [[f"{v:.3g}" if isinstance(v, float) else str(v) for v in r] for r in rows]
    if cells:
        tab = ax.table(cellText=cells, colLabels=list(header), loc="upper center", cellLoc="center")
        tab.auto_set_font_size(False)
        tab.set_fontsize(9 if len(header) <= 12 else 7)
        tab.auto_set_column_width(list(range(len(header))))  # whole names, nothing cut
        tab.scale(1.0, 1.3)
    else:
        ax.text(0.5, 0.5, "(no data)", ha="center", va="center")
    save_page(pdf, fig)


def draw_map(ax: Axes, lmap: LandmarkMap, *, alpha: float = 1.0, label: bool = True) -> None:
    """Draw a map's landmarks in its ENU frame: poles as dots, lines as segments."""
    for kind in Kind:
        table = lmap[kind]
        if len(table) == 0:
            continue
        colour = KIND_COLOURS[kind]
        name = f"{kind.value} ({len(table)})" if label else None
        if kind is Kind.PO:
            ax.plot(
                table.xy[:, 0], table.xy[:, 1], "o", ms=3, color=colour, alpha=alpha, label=name
            )
            continue
        for i in range(len(table)):
            v = table.vertices(i)
            ax.plot(
                v[:, 0],
                v[:, 1],
                "-",
                lw=1.0,
                color=colour,
                alpha=alpha,
                label=name if i == 0 else None,
            )
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
