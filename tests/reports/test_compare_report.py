"""The ``lbl compare`` PDF report."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from lbl.compare import CompareConfig, compare_maps
from lbl.errors import FormatError
from lbl.landmarks import Kind, LandmarkMap, MapMetadata
from reports.compare_report import write_compare_report
from tests.lbl.synthetic_compare_maps import ORIGIN, perturb, road_map


def pages(pdf: Path) -> int:
    return len(re.findall(rb"/Type\s*/Page[^s]", pdf.read_bytes()))


def test_report_pages(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    a, path = road_map(rng, 800.0)
    b, _ = perturb(a, rng)
    res = compare_maps(a, b, CompareConfig(), path)
    out = tmp_path / "r.pdf"
    write_compare_report(res, a, b, out, names=("a.gml", "b.gml"), title="t")
    data = out.read_bytes()
    assert data[:5] == b"%PDF-"
    # overview + 4 coloured-trajectory pages + 4 histogram pages + summary + subtypes
    assert pages(out) == 11
    assert b"lbl compare" in data  # document subject


def test_report_of_one_kind_with_empty_windows(tmp_path: Path) -> None:
    a, path = road_map(np.random.default_rng(6), 300.0)
    empty = LandmarkMap({}, MapMetadata(*ORIGIN))
    far = np.vstack([path, path[-1] + np.array([[500.0, 0.0]])])
    res = compare_maps(a, empty, CompareConfig(kinds=(Kind.PL,)), far)
    assert res.windows["PL"].empty.any()
    out = tmp_path / "r.pdf"
    write_compare_report(res, a, empty, out)
    assert pages(out) == 1 + 2 + 2 + 1 + 1


def test_report_is_atomic(tmp_path: Path) -> None:
    a, path = road_map(np.random.default_rng(7), 200.0)
    res = compare_maps(a, a, CompareConfig(kinds=(Kind.PO,)), path)
    with pytest.raises(FormatError):
        write_compare_report(res, a, a, tmp_path / "no-such-dir" / "r.pdf")
    assert not list(tmp_path.iterdir())
