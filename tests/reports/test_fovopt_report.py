"""The ``lbl fov-opt`` PDF report, drawn from a hand-made result."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from lbl.fovopt import (
    STANDARD,
    FovOptResult,
    FovParams,
    HeldOutRun,
    RunScore,
    TrapezoidGeometry,
    category_fovs,
    drive_surface,
    held_out_table,
    parse_grid,
)
from reports.fovopt_report import surface_grid, write_fovopt_report

GEOM = TrapezoidGeometry(5.0, 5.0, 0.3)
STANDARD_FOV = np.array([[5.0, -5.0], [30.0, -12.5], [30.0, 12.5], [5.0, 5.0]])


def _result(with_table: bool) -> FovOptResult:
    grid = parse_grid("h=10:30:5,w=-12:2:2")
    points = grid.valid_points(GEOM)
    surfaces = []
    rng = np.random.default_rng(0)
    for k, weather in enumerate(["dry", "dry", "wet", "rain"]):
        best = np.array([15.0 + k, -2.0 - k])
        scores = []
        for p in points:
            d = np.hypot(*(np.array(p.params.as_tuple()) - best) / [10.0, 5.0])
            mu = 0.5 + 0.1 * k + 0.2 * d**2 + rng.normal(0, 0.005)
            scores.append(RunScore(mu, 0.02, 500) if p.index != 3 else RunScore.failed("x"))
        surfaces.append(drive_surface(f"{weather}-{k}", weather, points, scores))
    cats = category_fovs(surfaces, GEOM)
    held: list[HeldOutRun] = []
    if with_table:
        for c in ("dry", "wet", "rain"):
            for fov in ("dry", "wet", "rain", STANDARD):
                mu = 0.7 + (0.0 if fov == c else 0.1) + (0.15 if fov == STANDARD else 0.0)
                held.append(HeldOutRun(f"{c}-held", c, fov, RunScore(mu, 0.01, 400)))
    return FovOptResult(
        geometry=GEOM,
        grid=grid,
        standard=FovParams(25.0, 0.0),
        standard_fov_vrf=STANDARD_FOV,
        surfaces=tuple(surfaces),
        categories=cats,
        held_out=tuple(held),
        table=held_out_table(held, [c.weather for c in cats]) if with_table else None,
        seed=1,
    )


@pytest.mark.parametrize("with_table", [True, False])
def test_report_is_written(tmp_path: Path, with_table: bool) -> None:
    result = _result(with_table)
    out = tmp_path / "fovopt.pdf"
    write_fovopt_report(result, out, title="test")
    data = out.read_bytes()
    assert data.startswith(b"%PDF")
    # 4 drives → 2 surface pages; kept sets; FOVs; the two tables
    assert data.count(b"/Type /Page") - data.count(b"/Type /Pages") == 2 + 1 + 1 + 2
    assert not list(tmp_path.glob(".*tmp*"))


def test_surface_grid_places_every_run() -> None:
    result = _result(True)
    s = result.surfaces[0]
    hs, ws, mu, kept = surface_grid(result, s)
    assert mu.shape == kept.shape == (hs.size, ws.size) == (5, 8)
    for k, idx in enumerate(s.grid_index):
        i, j = divmod(int(idx), ws.size)
        assert (hs[i], ws[j]) == tuple(s.params[k])
        assert mu[i, j] == s.mu_m[k] or (np.isnan(mu[i, j]) and np.isnan(s.mu_m[k]))
        assert kept[i, j] == float(s.kept[k])
    # self-crossing sets were never run: NaN there (h 10 needs w > −16: all valid here)
    assert np.isnan(mu).sum() == 1  # the failed run
