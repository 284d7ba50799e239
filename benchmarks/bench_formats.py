"""Map size in every format, per landmark and per km (spec §13, dissertation Tab. 5.13).

Two maps:

* the real Karlsruhe Lanelet2 map (``fixtures/karlsruhe-lanelet2/mapping_example.osm``) read by
  ``formats.lanelet2.read_lanelet2`` — ground truth, so without covariances or beliefs; if the
  importer or the file is missing, this is said and skipped;
* a synthetic mapped road built here (seeded): the dissertation's density of ≈155 landmarks per
  km of road, with the per-vertex covariances, beliefs and timestamps a TFM map carries — the
  content the dissertation's map sizes refer to.

Figures per format: file size, bytes per landmark, kB per km of marking (total polyline length
of DL + PL) and kB per km at the dissertation's 155 landmarks/km (bytes per landmark × 155, the
figure comparable to its GML ≈ 690 kB/km, NDS ≈ 250 kB/km, CSV ≈ 150 kB/km). The NDS-like file
must be at least 5× smaller than GML for the same content.
"""

from __future__ import annotations

import tempfile
from pathlib import Path

import numpy as np

from formats.maps import WRITE_FORMATS, write_map
from lbl.frames import LocalFrame
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.markings import offset_polyline, synthesise_dashes

ROOT = Path(__file__).resolve().parents[1]
LANELET2 = Path("karlsruhe-lanelet2") / "mapping_example.osm"
#: Where the Lanelet2 map may be: the repository's fixtures, then the shared data folder.
LANELET2_CANDIDATES = (ROOT / "fixtures" / LANELET2, ROOT.parent / "shared" / "data" / LANELET2)
LANDMARKS_PER_KM = 155.0  # the dissertation's combined map (spec §13)
DISSERTATION_KB_PER_KM = {"gml": 690.0, "nds": 250.0, "csv": 150.0}
SUFFIX = {"gml": ".gml", "nds": ".nds", "csv": ".csv", "gpkg": ".gpkg", "geojson": ".geojson"}
TARGET_RATIO = 5.0


def synthetic_road_map(rng: np.random.Generator, road_km: float = 5.0) -> LandmarkMap:
    """A mapped two-lane urban road: centre dashes 3 m / 6 m, solid edges in 100 m pieces with a
    vertex every 5 m, poles every 40 m, all with per-vertex covariances, beliefs and stamps.

    Args:
        rng: the random generator (position noise, covariances, beliefs).
        road_km: road length, km.

    Returns:
        A level-3 map near Karlsruhe (≈ 156 landmarks per km of road).
    """
    s = np.arange(0.0, road_km * 1000.0 + 1.0, 5.0)
    centre = np.column_stack([s, 40.0 * np.sin(s / 400.0)])
    t0 = 1_700_000_000_000_000_000
    rows: list[Landmark] = []

    def cov(n: int) -> np.ndarray:
        sx, sy = rng.uniform(0.03, 0.15, n), rng.uniform(0.03, 0.15, n)
        rho = rng.uniform(-0.5, 0.5, n)
        return np.stack(
            [np.stack([sx * sx, rho * sx * sy], -1), np.stack([rho * sx * sy, sy * sy], -1)], -2
        )

    def add(
        kind: Kind,
        subtype: str,
        xy: np.ndarray,
        *,
        width: float = np.nan,
        diameter: float = np.nan,
        height: float = np.nan,
    ) -> None:
        xy = xy + rng.normal(0.0, 0.02, xy.shape)
        stamp = t0 + int(xy[0, 0] / 10.0 * 1e9) + int(rng.integers(0, 10**8))
        rows.append(
            Landmark(
                kind,
                subtype,
                xy,
                cov=cov(xy.shape[0]),
                timestamp_ns=stamp,
                belief=float(rng.uniform(4.6, 9.2)),
                id=len(rows) + 1,
                level=Level.MAP,
                width=width,
                diameter=diameter,
                height=height,
            )
        )

    for dash in synthesise_dashes(centre, 3.0, 6.0):
        add(Kind.DL, "dashed", dash, width=0.12)
    for side in (-3.25, 3.25):
        edge = offset_polyline(centre, side)
        for a in range(0, edge.shape[0] - 1, 20):
            add(Kind.PL, "solid", edge[a : a + 21], width=0.12)
    for k, x in enumerate(np.arange(20.0, s[-1], 40.0)):
        i = int(x / 5.0)
        p = offset_polyline(centre[max(i - 1, 0) : i + 2], 5.0 if k % 2 else -5.0)[1:2]
        add(Kind.PO, "pole", p, diameter=0.15, height=float(rng.uniform(3.0, 8.0)))
    tables = {k: LandmarkTable.from_landmarks(k, [r for r in rows if r.kind is k]) for k in Kind}
    origin = LocalFrame(8.40, 49.0)
    meta = MapMetadata(
        origin.lon0_deg,
        origin.lat0_deg,
        source="benchmarks.bench_formats synthetic road",
        seed=0,
        notes=f"{road_km:g} km road, dashes 3/6 m, edges, poles every 40 m",
    )
    return LandmarkMap(tables=tables, metadata=meta)


def marking_km(lmap: LandmarkMap) -> float:
    """Total polyline length of all DL and PL vertices, km."""
    total = 0.0
    for kind in (Kind.DL, Kind.PL):
        t = lmap[kind]
        for i in range(len(t)):
            v = t.vertices(i)
            total += float(np.sum(np.hypot(*np.diff(v, axis=0).T)))
    return total / 1000.0


def sizes(lmap: LandmarkMap, folder: Path) -> dict[str, int]:
    """Bytes of the map written in every format (the CSV sidecar not included)."""
    out = {}
    for fmt in WRITE_FORMATS:
        path = folder / f"map{SUFFIX[fmt]}"
        write_map(lmap, path)
        out[fmt] = path.stat().st_size
    return out


def report(title: str, lmap: LandmarkMap, road_km: float | None) -> list[str]:
    """The table of sizes for one map, with the NDS/GML ratio."""
    n = len(lmap)
    km = marking_km(lmap)
    counts = ", ".join(f"{k} {v}" for k, v in lmap.counts().items())
    lines = [f"{title}: {n} landmarks ({counts}), {km:.2f} km of marking"]
    if road_km is not None:
        lines[-1] += f", {road_km:g} km of road ({n / road_km:.0f} landmarks/km)"
    with tempfile.TemporaryDirectory(prefix="lbl-bench-formats-") as tmp:
        got = sizes(lmap, Path(tmp))
    head = f"{'format':<8} {'bytes':>10} {'B/landmark':>11} {'kB/km marking':>14} "
    head += f"{'kB/km @155/km':>14}"
    if road_km is not None:
        head += f" {'kB/km road':>11}"
    lines.append(head)
    for fmt, size in got.items():
        per_lm = size / n
        row = f"{fmt:<8} {size:>10} {per_lm:>11.1f} {size / 1000 / km:>14.1f} "
        row += f"{per_lm * LANDMARKS_PER_KM / 1000:>14.1f}"
        if road_km is not None:
            row += f" {size / 1000 / road_km:>11.1f}"
        lines.append(row)
    ratio = got["gml"] / got["nds"]
    verdict = "met" if ratio >= TARGET_RATIO else "NOT MET"
    lines.append(
        f"NDS-like is {ratio:.1f}x smaller than GML (target >= {TARGET_RATIO:g}x: {verdict}); "
        f"CSV/NDS {got['csv'] / got['nds']:.2f}"
    )
    return lines


def _lanelet2_map() -> tuple[LandmarkMap | None, str]:
    path = next((p for p in LANELET2_CANDIDATES if p.exists()), None)
    if path is None:
        return None, f"{LANELET2} not found in fixtures/ or ../shared/data/"
    try:
        from formats.lanelet2 import read_lanelet2
    except ImportError as exc:
        return None, f"formats.lanelet2 not importable ({exc})"
    try:
        shown = path.relative_to(ROOT) if path.is_relative_to(ROOT) else path
        return read_lanelet2(path), str(shown)
    except Exception as exc:  # the importer is someone else's; report and fall back
        return None, f"read_lanelet2 failed: {type(exc).__name__}: {exc}"


def run() -> list[str]:
    """Sizes of the real Lanelet2 map (if available) and of the synthetic road map."""
    ref = ", ".join(f"{k.upper()} ~{v:g}" for k, v in DISSERTATION_KB_PER_KM.items())
    lines = [f"dissertation Tab. 5.13 (kB/km, ~155 landmarks/km): {ref}"]
    real, what = _lanelet2_map()
    if real is not None:
        lines += report(
            f"Karlsruhe Lanelet2 map ({what}; ground truth, no covariances)", real, None
        )
    else:
        lines.append(f"real map unavailable: {what}; only the synthetic map is measured")
    road_km = 5.0
    synth = synthetic_road_map(np.random.default_rng(0), road_km)
    lines += report("synthetic mapped road (seed 0, with covariances)", synth, road_km)
    return lines


if __name__ == "__main__":
    print("\n".join(run()))
