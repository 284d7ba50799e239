"""Landmark records and tables (spec §3)."""

from __future__ import annotations

import numpy as np
import pytest

from lbl.errors import LblError
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata


def _pl(i: int, n: int) -> Landmark:
    xy = np.column_stack([np.arange(n, dtype=float), np.full(n, float(i))])
    return Landmark(Kind.PL, "solid", xy, id=i, level=Level.MAP, width=0.12)


def test_landmark_validation() -> None:
    with pytest.raises(LblError):
        Landmark(Kind.DL, "dashed", np.array([[0, 0]], dtype=float))
    with pytest.raises(LblError):
        Landmark(Kind.PO, "pole", np.array([[0, 0], [1, 1]], dtype=float))
    with pytest.raises(LblError):
        Landmark(Kind.PO, "pole", np.array([[np.nan, 0]], dtype=float))
    dl = Landmark(Kind.DL, "dashed", np.array([[0, 0], [3, 4]], dtype=float))
    assert dl.length == 5.0
    assert dl.covariance.shape == (2, 2, 2) and np.isnan(dl.covariance).all()
    with pytest.raises(ValueError):
        dl.xy[0, 0] = 1.0  # read-only


def test_kind_parse() -> None:
    assert Kind.parse("dl") is Kind.DL and Kind.parse("2") is Kind.PL
    with pytest.raises(LblError, match="unknown landmark kind"):
        Kind.parse("XX")


def test_table_round_trip_and_take() -> None:
    rows = [_pl(i, n) for i, n in enumerate([2, 5, 3])]
    t = LandmarkTable.from_landmarks(Kind.PL, rows)
    assert len(t) == 3 and t.xy.shape == (10, 2) and list(t.counts) == [2, 5, 3]
    assert t.level is Level.MAP
    back = list(t)
    assert all(np.array_equal(a.xy, b.xy) and a.id == b.id for a, b in zip(rows, back, strict=True))
    sub = t.take([2, 0])
    assert list(sub.ids) == [2, 0] and list(sub.counts) == [3, 2]
    assert np.array_equal(sub.vertices(0), rows[2].xy)
    mask = t.take(np.array([False, True, False]))
    assert list(mask.ids) == [1]
    cat = LandmarkTable.concat([t, sub])
    assert len(cat) == 5 and np.array_equal(cat.vertices(3), rows[2].xy)
    assert np.allclose(t.anchor[1], rows[1].xy.mean(axis=0))
    assert t.ends.shape == (3, 2, 2) and np.array_equal(t.ends[1], rows[1].xy[[0, -1]])


def test_table_rejects_mixed_kinds_and_bad_offsets() -> None:
    with pytest.raises(LblError):
        LandmarkTable.from_landmarks(Kind.PO, [_pl(0, 2)])
    t = LandmarkTable.from_landmarks(Kind.PL, [_pl(0, 2)])
    with pytest.raises(LblError):
        t.with_columns(ids=np.array([1, 2]))


def test_dl_table_ends_are_a_reshape() -> None:
    rows = [
        Landmark(Kind.DL, "dashed", np.array([[i, 0], [i, 3]], dtype=float), id=i) for i in range(4)
    ]
    t = LandmarkTable.from_landmarks(Kind.DL, rows)
    assert np.array_equal(t.ends, t.xy.reshape(4, 2, 2))
    assert np.allclose(t.anchor[:, 1], 1.5)


def test_map_fills_missing_kinds() -> None:
    m = LandmarkMap(
        {Kind.PL: LandmarkTable.from_landmarks(Kind.PL, [_pl(0, 2)])}, MapMetadata(8.4, 49.0)
    )
    assert m.counts() == {"PO": 0, "DL": 0, "PL": 1} and len(m) == 1
    assert m[Kind.PO].kind is Kind.PO and m.all_xy().shape == (2, 2)
