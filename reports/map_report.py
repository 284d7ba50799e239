"""The ``lbl map`` report: the map over the trajectory, counts, and the LLR history (Fig. 4.5)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from matplotlib.backends.backend_pdf import PdfPages

from lbl.landmarks import Kind
from lbl.mapping import MappingResult
from lbl.sprt import SprtThresholds
from reports.pdf import KIND_COLOURS, draw_map, new_page, pdf_report, save_page, table_page


def write_map_report(
    result: MappingResult, path: Path | str, *, thresholds: SprtThresholds, title: str
) -> None:
    """Write the PDF report of a mapping run.

    Args:
        result: what :func:`lbl.mapping.build_map` returned.
        path: the PDF to write.
        thresholds: SPRT thresholds (drawn into the LLR history).
        title: report title (e.g. the drive id).
    """
    with pdf_report(path, title=title, subject="lbl map") as pdf:
        fig = new_page(f"{title}: map over the trajectory")
        ax = fig.add_subplot(111)
        traj = result.global_motion.poses
        ax.plot(traj[:, 0], traj[:, 1], "-", color="0.6", lw=0.8, label="trajectory")
        draw_map(ax, result.map)
        ax.legend(loc="best")
        save_page(pdf, fig)
        _counts_pages(pdf, result)
        _llr_page(pdf, result, thresholds)


def _counts_pages(pdf: PdfPages, result: MappingResult) -> None:
    s = result.stats
    rows = []
    for kind in Kind:
        k = kind.value
        rows.append(
            [
                k,
                s.created.get(k, 0),
                s.confirmed.get(k, 0),
                len(result.map[kind]),
                s.deleted_tentative.get(k, 0),
                s.deleted_confirmed.get(k, 0),
                s.tentative_at_end.get(k, 0),
                s.hits.get(k, 0),
                s.misses.get(k, 0),
            ]
        )
    header = [
        "kind",
        "created",
        "confirmed",
        "in map",
        "deleted (tent.)",
        "deleted (conf.)",
        "tentative at end",
        "hits",
        "misses",
    ]
    table_page(pdf, "Track management", header, rows)
    # map landmarks by kind and contributing sensor
    sensors: dict[str, dict[str, int]] = {}
    for kind in Kind:
        for names in result.map[kind].sensor:
            for name in str(names).split("+"):
                if name:
                    sensors.setdefault(name, {}).setdefault(kind.value, 0)
                    sensors[name][kind.value] += 1
    srows = [
        [n]
        + [sensors[n].get(k.value, 0) for k in Kind]
        + [s.created_by_sensor.get(n, 0), result.dropped.get(n, 0)]
        for n in sorted(sensors)
    ]
    table_page(
        pdf,
        "Map landmarks by contributing sensor",
        ["sensor", "PO", "DL", "PL", "tracks created", "dropped by static filter"],
        srows,
    )
    if result.mml:
        mrows: list[list[object]] = [
            [step, *(n.get(k.value, "") for k in Kind)] for step, n in result.mml.items()
        ]
        table_page(
            pdf,
            "Map Management Layer: landmarks after each step (docs/tfm.md)",
            ["step", "PO", "DL", "PL"],
            mrows,
        )


def _llr_page(pdf: PdfPages, result: MappingResult, th: SprtThresholds) -> None:
    h = result.llr
    fig = new_page("LLR history of a sample of tracks (cf. diss. Fig. 4.5)")
    ax = fig.add_subplot(111)
    if h.t_ns.size:
        t0 = h.t_ns.min()
        ids = np.unique(h.track_id)
        # the longest-lived sampled tracks of each kind, at most 8 per kind
        for kind in Kind:
            sel = [i for i in ids if h.kind[h.track_id == i][0] == kind.value]
            sel = sorted(sel, key=lambda i: -int(np.sum(h.track_id == i)))[:8]
            for n, i in enumerate(sel):
                m = h.track_id == i
                ax.step(
                    (h.t_ns[m] - t0) * 1e-9,
                    h.llr[m],
                    where="post",
                    color=KIND_COLOURS[kind],
                    alpha=0.8,
                    lw=1,
                    label=kind.value if n == 0 else None,
                )
    ax.axhline(th.confirm, color="k", ls="--", lw=1, label=f"A = {th.confirm:.2f} (confirm)")
    ax.axhline(th.delete, color="k", ls=":", lw=1, label=f"B = {th.delete:.2f} (delete)")
    ax.axhline(th.cap, color="0.5", ls="-.", lw=1, label=f"cap = {th.cap:.2f}")
    ax.set_xlabel("drive time [s]")
    ax.set_ylabel("LLR (belief)")
    ax.legend(loc="lower right")
    save_page(pdf, fig)
