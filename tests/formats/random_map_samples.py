"""Seeded random landmark maps and a map comparison for the map-format tests.

The maps are deliberately awkward: NaN covariances (whole landmarks and single vertices), NaN
beliefs and attributes, ids of −1, 64-bit timestamps, long polylines, sensor names, and
subtypes with XML/CSV/JSON special characters and non-ASCII letters.
"""

from __future__ import annotations

import re

import numpy as np

import lbl
from lbl.landmarks import Kind, LandmarkMap, LandmarkTable, Level, MapMetadata

SUBTYPES = {
    Kind.PO: ("pole", "sign", "traffic_light", "Laterne ä/ö", 'a<b & "c"'),
    Kind.DL: ("dashed", "arrow", "stop", "with,comma"),
    Kind.PL: ("solid", "solid 'curb'"),
}
ISO_UTC = re.compile(r"^\d{4}-\d\d-\d\dT\d\d:\d\d:\d\dZ$")


def _cov(rng: np.random.Generator, n: int, nan_share: float) -> np.ndarray:
    sx, sy = rng.uniform(0.005, 0.5, n), rng.uniform(0.005, 0.5, n)
    rho = rng.uniform(-0.9, 0.9, n)
    cov = np.stack(
        [np.stack([sx * sx, rho * sx * sy], -1), np.stack([rho * sx * sy, sy * sy], -1)], -2
    )
    u = rng.uniform()
    if u < nan_share:
        cov[:] = np.nan
    elif u < nan_share + 0.1:
        cov[rng.integers(0, n)] = np.nan
    return cov


def _geometry(rng: np.random.Generator, kind: Kind, extent_m: float) -> np.ndarray:
    start = rng.uniform(-extent_m / 2, extent_m / 2, 2)
    if kind is Kind.PO:
        return start[None, :]
    if kind is Kind.DL:
        angle, length = rng.uniform(-np.pi, np.pi), rng.uniform(0.5, 6.0)
        return np.stack([start, start + length * np.array([np.cos(angle), np.sin(angle)])])
    n = int(rng.integers(2, 30))
    heading = rng.uniform(-np.pi, np.pi) + np.cumsum(rng.normal(0.0, 0.1, n - 1))
    steps = rng.uniform(0.5, 5.0, n - 1)[:, None] * np.column_stack(
        [np.cos(heading), np.sin(heading)]
    )
    return np.vstack([start, start + np.cumsum(steps, axis=0)])


def _table(
    rng: np.random.Generator,
    kind: Kind,
    *,
    n: int,
    extent_m: float,
    nan_share: float,
    ids: np.ndarray,
    extras: bool,
) -> LandmarkTable:
    geoms = [_geometry(rng, kind, extent_m) for _ in range(n)]
    counts = np.array([g.shape[0] for g in geoms], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    xy = np.concatenate(geoms) if n else np.zeros((0, 2))
    cov = (
        np.concatenate([_cov(rng, g.shape[0], nan_share) for g in geoms])
        if n
        else np.zeros((0, 2, 2))
    )

    def maybe_nan(values: np.ndarray, share: float) -> np.ndarray:
        values[rng.uniform(size=values.shape) < share] = np.nan
        return values

    if kind is Kind.PO:
        length = maybe_nan(rng.uniform(0.1, 1.0, n), 0.8)
    else:
        length = np.array([float(np.sum(np.hypot(*np.diff(g, axis=0).T))) for g in geoms])
    stamps = rng.integers(1_600_000_000_000_000_000, 1_800_000_000_000_000_000, n, dtype=np.int64)
    stamps[rng.uniform(size=n) < 0.1] = 0
    sensors = np.array(["", "", "lidar", "fisheye_front"], dtype=np.str_)[rng.integers(0, 4, n)]
    extra: dict[str, np.ndarray] = {}
    if extras:
        lane = np.empty(n, dtype=object)
        lane[:] = [int(v) if v >= 0 else None for v in rng.integers(-1, 5, n)]
        note = np.empty(n, dtype=object)
        note[:] = [f"note {i} ü" if i % 3 else None for i in range(n)]
        extra = {"lane": lane, "note": note}
    return LandmarkTable(
        kind=kind,
        xy=xy,
        cov=cov,
        offsets=offsets,
        ids=ids,
        subtype=np.array(SUBTYPES[kind], dtype=np.str_)[rng.integers(0, len(SUBTYPES[kind]), n)],
        timestamp_ns=stamps,
        sensor=sensors,
        belief=maybe_nan(rng.normal(0.0, 4.0, n), nan_share / 3),
        length=length,
        width=maybe_nan(rng.uniform(0.1, 0.3, n), 0.3),
        diameter=maybe_nan(rng.uniform(0.05, 0.5, n), 0.3 if kind is Kind.PO else 1.0),
        height=maybe_nan(rng.uniform(0.5, 10.0, n), 0.5),
        level=Level.MAP,
        extra=extra,
    )


def random_map(
    seed: int,
    n: tuple[int, int, int] = (20, 40, 15),
    *,
    origin: tuple[float, float] = (8.43, 49.005),
    extent_m: float = 3000.0,
    nan_share: float = 0.3,
    extras: bool = False,
) -> LandmarkMap:
    """A random level-3 map: ``n`` = (PO, DL, PL) counts, vertices within ``extent_m`` square
    around the origin, unique ids (a few −1)."""
    rng = np.random.default_rng(seed)
    total = sum(n)
    ids = rng.permutation(np.arange(1, 10 * total + 1))[:total].astype(np.int64)
    ids[rng.uniform(size=total) < 0.05] = -1
    ids[0] = 2**62 + seed  # a large id
    tables = {}
    start = 0
    for kind, count in zip(Kind, n, strict=True):
        tables[kind] = _table(
            rng,
            kind,
            n=count,
            extent_m=extent_m,
            nan_share=nan_share,
            ids=ids[start : start + count],
            extras=extras,
        )
        start += count
    meta = MapMetadata(
        lon0_deg=origin[0],
        lat0_deg=origin[1],
        source=f"random_map(seed={seed}) <test> & 'quotes'",
        config_hash="sha256:0123abcd",
        seed=seed,
        notes="Notizen: Straße ü, line\nbreak",
    )
    return LandmarkMap(tables=tables, metadata=meta)


def canonical(table: LandmarkTable) -> LandmarkTable:
    """Rows sorted by id, then first vertex (file formats may reorder landmarks)."""
    first = table.xy[table.offsets[:-1]] if len(table) else np.zeros((0, 2))
    order = np.lexsort((first[:, 1], first[:, 0], table.ids)) if len(table) else np.zeros(0, int)
    return table.take(order)


def _same_nan(a: np.ndarray, b: np.ndarray, what: str) -> None:
    assert np.array_equal(np.isnan(a), np.isnan(b)), f"{what}: NaN positions differ"


def assert_maps_equal(
    got: LandmarkMap,
    want: LandmarkMap,
    *,
    xy_tol_m: float,
    quantised: bool = False,
    extras: bool = False,
) -> None:
    """Assert ``got`` (read back) holds ``want``'s landmarks.

    Ids, subtypes, timestamps and sensors must be exact; vertices within ``xy_tol_m``; NaN
    where ``want`` has NaN. Without ``quantised`` beliefs, attributes and covariances are exact,
    with it within the NDS-like quantisation (belief 1/512, attributes 0.5 mm, σ 0.05 mm,
    ρ 0.0005).
    """
    assert got.counts() == want.counts()
    for kind in Kind:
        g, w = canonical(got[kind]), canonical(want[kind])
        assert np.array_equal(g.ids, w.ids), kind
        assert list(g.subtype) == list(w.subtype), kind
        assert np.array_equal(g.timestamp_ns, w.timestamp_ns), kind
        assert list(g.sensor) == list(w.sensor), kind
        assert np.array_equal(g.offsets, w.offsets), kind
        if len(w):
            err = np.hypot(*(g.xy - w.xy).T).max()
            assert err <= xy_tol_m, f"{kind.value}: vertex moved {err * 1000:.3f} mm"
        for name in ("belief", "length", "width", "diameter", "height"):
            a, b = getattr(g, name), getattr(w, name)
            _same_nan(a, b, f"{kind.value} {name}")
            ok = ~np.isnan(b)
            if quantised:
                tol = 1 / 512 + 1e-9 if name == "belief" else 0.0005 + 1e-9
                assert np.all(np.abs(a[ok] - b[ok]) <= tol), f"{kind.value} {name}"
            else:
                assert np.array_equal(a[ok], b[ok]), f"{kind.value} {name}"
        _assert_cov(g.cov, w.cov, quantised, kind.value)
        if extras:
            for name, values in w.extra.items():
                assert name in g.extra, f"{kind.value}: extra {name} lost"
                assert list(g.extra[name]) == list(values), f"{kind.value} extra {name}"
    _assert_metadata(got.metadata, want.metadata)


def _assert_cov(g: np.ndarray, w: np.ndarray, quantised: bool, what: str) -> None:
    _same_nan(g.reshape(-1), w.reshape(-1), f"{what} cov")
    ok = ~np.isnan(w[:, 0, 0])
    if not quantised:
        assert np.array_equal(g[ok], w[ok]), f"{what} cov"
        return
    sg, sw = np.sqrt(g[ok][:, [0, 1], [0, 1]]), np.sqrt(w[ok][:, [0, 1], [0, 1]])
    assert np.all(np.abs(sg - sw) <= 0.5e-4 + 1e-12), f"{what} sigma"
    rho_g = g[ok][:, 0, 1] / (sg[:, 0] * sg[:, 1])
    rho_w = w[ok][:, 0, 1] / (sw[:, 0] * sw[:, 1])
    assert np.all(np.abs(rho_g - rho_w) <= 0.0005 + 1e-4), f"{what} rho"
    assert np.allclose(g[ok][:, 0, 1], g[ok][:, 1, 0]), f"{what} symmetric"


def _assert_metadata(got: MapMetadata, want: MapMetadata) -> None:
    assert (got.lon0_deg, got.lat0_deg) == (want.lon0_deg, want.lat0_deg)
    assert (got.source, got.config_hash, got.seed, got.notes) == (
        want.source,
        want.config_hash,
        want.seed,
        want.notes,
    )
    assert got.registration_sigma_m == want.registration_sigma_m
    assert got.lbl_version == lbl.__version__
    assert ISO_UTC.match(got.created_utc), got.created_utc
