"""The report of a map update (``lbl update --report``): what changed, drawn on the route.

Page 1: the whole route with every change — removed red crosses, added green dots, moved blue
arrows from the old place to the new one, kept landmarks faint — and the counts. Page 2: the
table of the changes per kind. Pages 3…: the stretches with the most changes, up close
(windows of 150 m around each cluster of changes, at most six).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.axes import Axes

from lbl.landmarks import Kind
from lbl.map_update import CHANGE_KINDS, MapChangeRecord, UpdateResult
from lbl.motion import MotionBuffer
from reports.pdf import new_page, pdf_report, save_page, table_page

__all__ = ["write_update_report"]

_STYLE: dict[str, dict[str, Any]] = {
    "kept": {"marker": ".", "color": "#999999", "ms": 2, "alpha": 0.4},
    "removed": {"marker": "x", "color": "#d62728", "ms": 7, "alpha": 1.0},
    "added": {"marker": "o", "color": "#2ca02c", "ms": 5, "alpha": 1.0},
    "moved": {"marker": "o", "color": "#1f77b4", "ms": 5, "alpha": 1.0},
}
WINDOW_M = 150.0
MAX_CLOSE_UPS = 6


def write_update_report(result: UpdateResult, path: Path | str, *, title: str) -> None:
    """Write the update's PDF (module docstring), atomically; the route is the new drives'
    aligned poses (``result.trajectories``).

    Args:
        result: the update.
        path: the PDF.
        title: the report's title.
    """
    trajectories = result.trajectories
    with pdf_report(path, title=title, subject="lbl update") as pdf:
        fig = new_page(f"{title}: changes on the route")
        ax = fig.add_subplot(1, 1, 1)
        _draw(ax, result.changes, trajectories)
        counts = result.counts()
        ax.set_title(", ".join(f"{counts[c]} {c}" for c in CHANGE_KINDS), fontsize=11)
        ax.legend(loc="best", fontsize=8)
        save_page(pdf, fig)
        rows = []
        for kind in Kind:
            recs = [r for r in result.changes if r.kind is kind]
            if recs:
                rows.append([kind.value, *(sum(r.change == c for r in recs) for c in CHANGE_KINDS)])
        table_page(
            pdf,
            "Changes per kind",
            ["kind", *CHANGE_KINDS],
            rows,
            note="removed: passed unseen until the change detector (CUSUM over the passes) "
            "reached 4.6; added: confirmed by the new drives (pass belief ≥ 4.6); moved: a "
            "removed and an added landmark of one subtype within 3 m (docs/fleet.md).",
        )
        for centre in _clusters(result.changes):
            fig = new_page(f"{title}: around ({centre[0]:.0f}, {centre[1]:.0f}) m")
            ax = fig.add_subplot(1, 1, 1)
            _draw(ax, result.changes, trajectories)
            ax.set_xlim(centre[0] - WINDOW_M / 2, centre[0] + WINDOW_M / 2)
            ax.set_ylim(centre[1] - WINDOW_M / 2, centre[1] + WINDOW_M / 2)
            ax.legend(loc="best", fontsize=8)
            save_page(pdf, fig)


def _draw(
    ax: Axes, changes: Sequence[MapChangeRecord], trajectories: Sequence[MotionBuffer]
) -> None:
    for k, traj in enumerate(trajectories):
        xy = traj.poses[:, :2]
        ax.plot(xy[:, 0], xy[:, 1], "-", lw=0.6, color="#555555", alpha=0.5,
                label="new drives" if k == 0 else None)  # fmt: skip
    for change in ("kept", "removed", "added", "moved"):
        recs = [r for r in changes if r.change == change]
        if not recs:
            continue
        xy = np.array([[r.x_m, r.y_m] for r in recs])
        st = _STYLE[change]
        ax.plot(xy[:, 0], xy[:, 1], st["marker"], ms=st["ms"], color=st["color"],
                alpha=st["alpha"], ls="none", label=f"{change} ({len(recs)})")  # fmt: skip
        if change == "moved":
            arrow = {"arrowstyle": "->", "color": st["color"], "lw": 1.2}
            for r in recs:
                ax.annotate("", xy=(r.x_m, r.y_m), xytext=(r.old_x_m, r.old_y_m), arrowprops=arrow)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")


def _clusters(changes: Sequence[MapChangeRecord]) -> list[tuple[float, float]]:
    """Centres of the windows with the most changes (greedy: the densest first, each window
    taking its changes away), at most :data:`MAX_CLOSE_UPS`."""
    pts = np.array([[r.x_m, r.y_m] for r in changes if r.change != "kept"]).reshape(-1, 2)
    out: list[tuple[float, float]] = []
    while pts.shape[0] and len(out) < MAX_CLOSE_UPS:
        near = np.all(np.abs(pts[:, None, :] - pts[None, :, :]) <= WINDOW_M / 2, axis=2)
        best = int(np.argmax(near.sum(axis=1)))
        inside = near[best]
        centre = pts[inside].mean(axis=0)
        out.append((float(centre[0]), float(centre[1])))
        pts = pts[~inside]
    return out
