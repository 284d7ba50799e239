"""The map index (spec §6.7, §7 step 3): window queries against brute force."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.mapindex import MapIndex, segment_distance


def _map(rng: np.random.Generator, extent: float) -> LandmarkMap:
    cov = np.eye(2) * 0.01
    po = [
        Landmark(Kind.PO, "pole", rng.uniform(-extent, extent, (1, 2)), cov[None], level=Level.MAP)
        for _ in range(int(rng.integers(0, 30)))
    ]
    dl = []
    for _ in range(int(rng.integers(0, 30))):
        a = rng.uniform(-extent, extent, 2)
        xy = np.array([a, a + rng.normal(0, 3, 2)])
        dl.append(Landmark(Kind.DL, "dashed", xy, np.tile(cov, (2, 1, 1)), level=Level.MAP))
    pl = []
    for _ in range(int(rng.integers(0, 6))):
        n = int(rng.integers(2, 8))
        # segments from a few metres to several grid cells long
        xy = rng.uniform(-extent, extent, 2) + np.cumsum(rng.normal(0, 15, (n, 2)), axis=0)
        pl.append(Landmark(Kind.PL, "solid", xy, np.tile(cov, (n, 1, 1)), level=Level.MAP))
    tables = {
        k: LandmarkTable.from_landmarks(k, v, level=Level.MAP)
        for k, v in ((Kind.PO, po), (Kind.DL, dl), (Kind.PL, pl))
    }
    return LandmarkMap(tables, MapMetadata(8.4, 49.0))


def _brute_rows(table: LandmarkTable, kind: Kind, c: np.ndarray, r: float) -> list[int]:
    rows = []
    for i in range(len(table)):
        v = table.vertices(i)
        a, b = (v[:-1], v[1:]) if kind is Kind.PL else (v[:1], v[-1:])
        if np.any(segment_distance(np.broadcast_to(c, a.shape), a, b) <= r):
            rows.append(i)
    return rows


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**31 - 1))
def test_window_queries_equal_brute_force(seed: int) -> None:
    """query_radius and the section's rows and PL segments are exactly the landmarks (segments)
    within the radius, for centres inside and outside the map and radii from 0 to beyond it."""
    rng = np.random.default_rng(seed)
    lmap = _map(rng, 60.0)
    index = MapIndex(lmap)
    for _ in range(5):
        c = rng.uniform(-120.0, 120.0, 2)
        r = float(rng.choice([0.0, rng.uniform(0, 30), rng.uniform(30, 300)]))
        got = index.query_radius(c, r)
        sec = index.section(c, r)
        for kind in Kind:
            want = _brute_rows(lmap[kind], kind, c, r)
            assert got[kind].tolist() == want
            assert sec.rows[kind].tolist() == want
        pl = lmap[Kind.PL]
        segs = [
            (i, k, v)
            for i in range(len(pl))
            for v in [pl.vertices(i)]
            for k in range(v.shape[0] - 1)
            if segment_distance(c, v[k], v[k + 1]) <= r
        ]
        assert sec.seg_a.shape[0] == len(segs)
        for s, (i, k, v) in enumerate(segs):
            assert np.array_equal(sec.seg_a[s], v[k]) and np.array_equal(sec.seg_b[s], v[k + 1])
            assert sec.rows[Kind.PL][sec.seg_line[s]] == i
            assert sec.seg_first[s] == (k == 0) and sec.seg_last[s] == (k == v.shape[0] - 2)
            cov = pl.cov[pl.offsets[i] + k : pl.offsets[i] + k + 2]
            assert np.allclose(sec.seg_cov[s], cov.mean(axis=0))
