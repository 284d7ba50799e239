"""The ``lbl fov-opt`` report (diss. §5.3): μ surfaces, kept sets, the FOVs, the cross table.

Pages:

1. per training drive the μ surface over (h_trap, w) (Fig. 5.36), the standard FOV marked by a
   circle, the drive's optimum by a triangle, the kept sets by white dots;
2. per weather the kept parameter sets of its drives with marker area ∝ 1/μ, the drives'
   optima (squares) and the category's FOV (star) (Fig. 5.37);
3. the FOVs drawn over the vehicle outline (Fig. 5.38);
4. the table "weather × FOV used" of mean errors on held-out drives (Table 5.15) and the FOV
   parameters per weather (Table 5.16).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.backends.backend_pdf import PdfPages
from matplotlib.patches import Rectangle

from lbl.config import polygon_signed_area
from lbl.fovopt import STANDARD, DriveSurface, FovOptResult
from lbl.frames import FloatArray
from reports.pdf import new_page, pdf_report, save_page, table_page

#: One colour per weather, as in the dissertation's Fig. 5.38 (black dry, blue wet, red rain).
WEATHER_COLOURS = {"dry": "black", "wet": "tab:blue", "rain": "tab:red", STANDARD: "0.45"}
#: Outline of the test vehicle in VRF (rear axle centre): bumpers at x −1.1 / 3.9 m, 1.9 m wide.
VEHICLE_OUTLINE = (-1.1, 3.9, -0.95, 0.95)
SURFACES_PER_PAGE = 3


def write_fovopt_report(result: FovOptResult, path: Path | str, *, title: str) -> None:
    """Write the PDF report of a FOV optimisation.

    Args:
        result: what the optimisation found.
        path: the PDF to write (atomically).
        title: report title.
    """
    with pdf_report(path, title=title, subject="lbl fov-opt") as pdf:
        surfaces = list(result.surfaces)
        for start in range(0, len(surfaces), SURFACES_PER_PAGE):
            _surface_page(pdf, result, surfaces[start : start + SURFACES_PER_PAGE], title)
        _kept_page(pdf, result, title)
        _fov_page(pdf, result, title)
        _tables(pdf, result, title)


def surface_grid(
    result: FovOptResult, surface: DriveSurface
) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """A drive's μ and kept flags on the full grid (NaN where no run was made).

    Returns:
        (h values (n_h,), w values (n_w,), μ (n_h, n_w) metres, kept (n_h, n_w) as 0/1/NaN).
    """
    hs, ws = result.grid.h.values(), result.grid.w.values()
    mu = np.full((hs.size, ws.size), np.nan)
    kept = np.full((hs.size, ws.size), np.nan)
    i, j = np.divmod(surface.grid_index, ws.size)
    mu[i, j] = surface.mu_m
    kept[i, j] = surface.kept.astype(np.float64)
    return hs, ws, mu, kept


def _edges(v: FloatArray) -> FloatArray:
    """Cell edges around centres (for pcolormesh)."""
    if v.size == 1:
        return np.array([v[0] - 0.5, v[0] + 0.5])
    mid = 0.5 * (v[1:] + v[:-1])
    return np.concatenate([[2 * v[0] - mid[0]], mid, [2 * v[-1] - mid[-1]]])


def _surface_page(
    pdf: PdfPages, result: FovOptResult, surfaces: Sequence[DriveSurface], title: str
) -> None:
    fig = new_page(f"{title}: localisation error over the FOV parameters (Fig. 5.36)")
    fig.subplots_adjust(wspace=0.35)
    for k, s in enumerate(surfaces):
        ax = fig.add_subplot(1, SURFACES_PER_PAGE, k + 1)
        hs, ws, mu, _ = surface_grid(result, s)
        finite = mu[np.isfinite(mu)]
        if finite.size == 0:
            ax.text(0.5, 0.5, "(every run failed)", ha="center", transform=ax.transAxes)
            continue
        mesh = ax.pcolormesh(
            _edges(hs), _edges(ws), mu.T, cmap="viridis_r", shading="flat", vmin=finite.min()
        )
        fig.colorbar(mesh, ax=ax, orientation="horizontal", pad=0.12, label="μ [m]")
        kp = s.params[s.kept]
        ax.plot(kp[:, 0], kp[:, 1], ".", color="white", ms=4, label="kept (μ ≤ μ_min + 2σ)")
        std = result.standard
        ax.plot(std.h_trap_m, std.w_m, "o", ms=10, mfc="none", mec="black", mew=2,
                label="standard FOV")  # fmt: skip
        ax.plot(s.optimum[0], s.optimum[1], "^", ms=10, color="black", label="optimum")
        b = s.best
        ax.set_title(
            f"{s.drive_id} ({s.weather})\nμ_min {s.mu_m[b]:.3f} ± {s.sigma_m[b]:.3f} m, "
            f"{int(s.kept.sum())} kept",
            fontsize=9,
        )
        ax.set_xlabel("h_trap [m]")
        ax.set_ylabel("w [m]")
        if k == 0:
            ax.legend(loc="lower right", fontsize=7)
    save_page(pdf, fig)


def _kept_page(pdf: PdfPages, result: FovOptResult, title: str) -> None:
    fig = new_page(f"{title}: kept parameter sets per weather (Fig. 5.37)")
    cats = result.categories
    for k, c in enumerate(cats):
        ax = fig.add_subplot(len(cats), 1, k + 1)
        mine = [s for s in result.surfaces if s.weather == c.weather]
        mu_all = np.concatenate([s.mu_m[s.kept] for s in mine])
        ref = float(np.min(mu_all)) if mu_all.size else 1.0
        for s in mine:
            p, mu = s.params[s.kept], s.mu_m[s.kept]
            ax.scatter(p[:, 0], p[:, 1], s=120.0 * ref / mu, facecolors="none",
                       edgecolors="tab:red", linewidths=0.8)  # fmt: skip
        opt = c.drive_optima
        ax.plot(opt[:, 0], opt[:, 1], "s", color="black", ms=6, label="drive optima")
        ax.plot(c.params.h_trap_m, c.params.w_m, "*", color="black", ms=14,
                label=f"{c.weather} FOV ({c.params.h_trap_m:.2f}, {c.params.w_m:.2f})")  # fmt: skip
        ax.set_ylabel(f"{c.weather}: w [m]")
        ax.grid(True, alpha=0.3)
        ax.legend(loc="best", fontsize=8)
    if cats:
        fig.axes[-1].set_xlabel("h_trap [m] (circle area ∝ 1/μ)")
    save_page(pdf, fig)


def _draw_vehicle(ax: Axes) -> None:
    x0, x1, y0, y1 = VEHICLE_OUTLINE
    ax.add_patch(Rectangle((y0, x0), y1 - y0, x1 - x0, facecolor="tab:green", alpha=0.5))
    ax.annotate("", xy=(0.0, x1 - 0.6), xytext=(0.0, x0 + 0.6),
                arrowprops={"arrowstyle": "->", "color": "black"})  # fmt: skip


def _fov_page(pdf: PdfPages, result: FovOptResult, title: str) -> None:
    fig = new_page(f"{title}: the FOVs over the vehicle (Fig. 5.38)")
    ax = fig.add_subplot(111)
    _draw_vehicle(ax)
    polys = [(STANDARD, result.standard_fov_vrf)]
    polys += [(c.weather, c.fov_vrf) for c in result.categories]
    for name, poly in polys:
        closed = np.vstack([poly, poly[:1]])
        style = "--" if name in (STANDARD, "dry") else "-"
        # plotted with y (left) to the left: horizontal axis −y, vertical axis x
        ax.plot(-closed[:, 1], closed[:, 0], style, color=WEATHER_COLOURS.get(name, "tab:purple"),
                lw=2 if name != STANDARD else 1.2, label=name)  # fmt: skip
    g = result.geometry
    ax.axhline(g.h_fix_m, color="0.7", lw=0.6)
    ax.text(-0.2, g.h_fix_m + 0.3, f"h_fix = {g.h_fix_m:g} m", fontsize=8, ha="right")
    ax.set_aspect("equal")
    ax.set_xlabel("−y (VRF, right) [m]")
    ax.set_ylabel("x (VRF, forward) [m]")
    ax.grid(True, alpha=0.3)
    ax.legend(loc="upper right")
    save_page(pdf, fig)


def _tables(pdf: PdfPages, result: FovOptResult, title: str) -> None:
    t = result.table
    if t is None:
        table_page(pdf, f"{title}: mean error on held-out drives (Table 5.15)", ["note"],
                   [["no held-out drives (run with --hold-out N)"]])  # fmt: skip
    else:
        rows = []
        for i, cat in enumerate(t.categories):
            cells = [
                f"{v:.3f} ({n})" if np.isfinite(v) else "–"
                for v, n in zip(t.mean_m[i], t.counts[i], strict=True)
            ]
            rows.append([cat, *cells, f"{t.improvement(cat):+.3f}"])
        header = ["weather \\ FOV used", *(f"{f} FOV" for f in t.fovs), "standard − own"]
        table_page(pdf, f"{title}: mean error [m] on held-out drives (Table 5.15)", header, rows)
    g = result.geometry
    rows2: list[list[object]] = [
        [
            STANDARD,
            f"{result.standard.h_trap_m:.2f}",
            f"{result.standard.w_m:.2f}",
            f"{g.far_width(result.standard):.2f}",
            f"{polygon_signed_area(result.standard_fov_vrf):.1f}",
            "–",
        ]
    ]
    for c in result.categories:
        rows2.append(
            [
                c.weather,
                f"{c.params.h_trap_m:.2f}",
                f"{c.params.w_m:.2f}",
                f"{g.far_width(c.params):.2f}",
                f"{polygon_signed_area(c.fov_vrf):.1f}",
                ", ".join(c.drive_ids),
            ]
        )
    header2 = ["FOV", "h_trap [m]", "w [m]", "far width [m]", "area [m²]", "training drives"]
    table_page(pdf, f"{title}: FOV parameters per weather (Table 5.16)", header2, rows2)
