"""The ``lbl sprt-fit`` PDF report: pages, the Table 5.1 rows, counts behind every value."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from lbl.landmarks import Kind
from lbl.sprtfit import (
    CycleBinCounts,
    SensorKindCounts,
    SprtFit,
    SprtFitConfig,
    apply_fit,
    fit_drive,
)
from reports.sprtfit_report import SUMMARY_HEADER, summary_rows, write_sprtfit_report
from tests.lbl import sprtfit_scenarios as ss


@pytest.fixture(scope="module")
def fit() -> SprtFit:
    rates = {Kind.PO: ss.Rates(0.8, 0.2, 10.0), Kind.DL: ss.Rates(0.7, 0.2, 10.0)}
    res, truth, cfg = ss.run(400.0, 10.0, ss.sim_params(rates), 4, (Kind.PO, Kind.DL))
    return fit_drive(res.drive, truth, cfg)


def _pages(pdf: Path) -> int:
    return len(re.findall(rb"/Type\s*/Page[^s]", pdf.read_bytes()))


def test_report_has_the_table_curves_and_counts(fit: SprtFit, tmp_path: Path) -> None:
    out = tmp_path / "sprt.pdf"
    write_sprtfit_report(fit, out, title="test")
    assert out.read_bytes()[:4] == b"%PDF"
    # the rates' table and their counts' + per sensor one page of curves and ≥ 1 page of
    # counts per bin (2 kinds × 10 bins)
    assert _pages(out) == 4
    assert not list(tmp_path.glob(".*tmp*"))  # written atomically


def test_summary_rows_hold_the_constants_and_their_counts(fit: SprtFit) -> None:
    cfg = ss.vehicle((Kind.PO, Kind.DL))
    fitted = apply_fit(cfg, fit)
    rows = summary_rows(fit, cfg, fitted)
    assert [r[:2] for r in rows] == [["lidar", "PO"], ["lidar", "DL"]]
    assert all(str(r[2]).startswith("fitted") for r in rows)
    for row, (key, counts) in zip(rows, fit.counts.items(), strict=True):
        cells = dict(zip(SUMMARY_HEADER, row, strict=True))
        s = counts.summary()
        assert cells["detections"] == int(s.detections.sum()) > 0
        assert cells["real"] == int(s.real.sum())
        assert cells["truth"] == int(s.truth.sum()) > 0
        assert int(str(cells["cycles in view"])) >= 200
        assert int(str(cells["new"])) + int(str(cells["re-det."])) <= int(s.detections.sum())
        assert cells["re-det. false"] == int(s.redetections_false.sum())
        assert cells["false det."] == int(s.false_detections.sum()) >= cells["re-det. false"]
        assert 0.0 < float(str(cells["P_D fit"])) < 1.0, key
        assert cells["P_D prior"] == "0.800" and cells["P_D written"] == cells["P_D fit"]
        assert float(str(cells["precision"])) < 1.0  # clutter


def test_report_copes_with_rates_without_data(tmp_path: Path) -> None:
    z = np.zeros(1, dtype=np.int64)
    cells = CycleBinCounts(
        z, z, z, z + 2, z + 2, z + 2, z + 2, np.zeros(1, dtype=bool), z, z, z, z
    )  # one cycle, no history: only P_D has a value
    counts = SensorKindCounts("cam", Kind.PL, np.linspace(0.0, 10.0, 6), 1, cells)
    empty = SensorKindCounts("cam", Kind.DL, np.linspace(0.0, 10.0, 6), 1, CycleBinCounts.empty())
    fit = SprtFit(
        SprtFitConfig(bins=5, min_evidence=0),
        ("d",),
        {("cam", Kind.PL): counts, ("cam", Kind.DL): empty},
        {},
    )
    rows = summary_rows(fit)
    col = {h: i for i, h in enumerate(SUMMARY_HEADER)}
    fit_cols = [col["P_D fit"], col["β_NT fit"], col["β_FA fit"]]
    assert [rows[0][i] for i in fit_cols] == ["1.000", "–", "–"]
    assert [rows[1][i] for i in fit_cols] == ["–", "–", "–"]
    assert rows[0][col["P_D prior"]] == "–"  # no config given
    out = tmp_path / "r.pdf"
    write_sprtfit_report(fit, out)
    assert _pages(out) == 4
