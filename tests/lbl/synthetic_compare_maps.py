"""Synthetic road maps and a naive reference comparison, shared by the comparison tests and
``benchmarks/bench_compare.py``.

A winding road: a dashed centre line (6 m dash, 12 m gap → DL), two solid edge lines broken into
pieces (PL) and poles beside the road (PO), all in ENU metres around a WGS84 origin.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import shapely

from lbl.association import greedy_assignment, optimal_assignment
from lbl.compare import CompareConfig, prf, sample_path
from lbl.distances import cost_matrix, fill_missing_cov
from lbl.landmarks import FloatArray, Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata

ORIGIN = (8.4, 49.0)


def centreline(length_m: float, winding: bool, step_m: float = 1.0) -> FloatArray:
    """(N, 2) road centre line, metres, starting at the origin heading east."""
    s = np.arange(0.0, length_m + step_m, step_m)
    yaw = (0.6 * np.sin(2 * np.pi * s / 3000.0) + 0.3 * np.sin(2 * np.pi * s / 700.0)) * winding
    xy = np.zeros((s.size, 2))
    xy[1:, 0] = np.cumsum(np.cos(yaw[:-1]) * step_m)
    xy[1:, 1] = np.cumsum(np.sin(yaw[:-1]) * step_m)
    return xy


def _offset(line: FloatArray, d: float) -> FloatArray:
    t = np.gradient(line, axis=0)
    t /= np.linalg.norm(t, axis=1, keepdims=True)
    out: FloatArray = line + d * np.column_stack([-t[:, 1], t[:, 0]])
    return out


def _cov(rng: np.random.Generator, n: int) -> FloatArray:
    s = rng.uniform(0.05, 0.12)
    return np.tile(s**2 * np.eye(2), (n, 1, 1))


def road_map(
    rng: np.random.Generator,
    length_m: float = 1000.0,
    *,
    winding: bool = True,
    pole_every_m: float = 40.0,
    pl_piece_m: float = 200.0,
    with_cov: bool = True,
) -> tuple[LandmarkMap, FloatArray]:
    """A synthetic map and its centre line (the trajectory that mapped it)."""
    c = centreline(length_m, winding)
    geom = shapely.LineString(c)
    rows: dict[Kind, list[Landmark]] = {k: [] for k in Kind}
    next_id = 0

    def add(kind: Kind, sub: str, xy: FloatArray) -> None:
        nonlocal next_id
        cov = _cov(rng, xy.shape[0]) if with_cov else None
        belief = float(rng.uniform(4.6, 9.2))
        rows[kind].append(Landmark(kind, sub, xy, cov, belief=belief, id=next_id, level=Level.MAP))
        next_id += 1

    for s0 in np.arange(5.0, length_m - 6.0, 18.0):
        a, b = geom.interpolate(s0), geom.interpolate(s0 + 6.0)
        add(Kind.DL, "dashed", np.array([[a.x, a.y], [b.x, b.y]]))
    for side in (-3.5, 3.5):
        edge = _offset(c, side)
        n = edge.shape[0]
        per = int(pl_piece_m)
        for start in range(0, n - 10, per):
            piece = edge[start : min(start + per - 15, n) : 5]  # 15 m gaps between pieces
            if piece.shape[0] >= 2:
                add(Kind.PL, "solid", piece)
    for side in (-5.5, 5.5):
        edge = shapely.LineString(_offset(c, side))
        for s0 in np.arange(rng.uniform(0, pole_every_m), length_m, pole_every_m):
            p = edge.interpolate(s0 + rng.uniform(-5, 5))
            add(Kind.PO, "pole", np.array([[p.x, p.y]]))
    tables = {k: LandmarkTable.from_landmarks(k, rows[k], level=Level.MAP) for k in Kind}
    return LandmarkMap(tables, MapMetadata(*ORIGIN, source="synthetic")), c


def _shifted(t: LandmarkTable, rows: np.ndarray, shift: FloatArray) -> LandmarkTable:
    """Move whole landmarks ``rows`` by per-row shifts (K, 2)."""
    xy = t.xy.copy()
    for r, d in zip(rows.tolist(), shift, strict=True):
        xy[t.offsets[r] : t.offsets[r + 1]] += d
    return t.with_vertices(xy)


@dataclass(frozen=True)
class Perturbation:
    """What :func:`perturb` did, per kind (row indices into the original map)."""

    removed: dict[Kind, np.ndarray]
    moved_far: dict[Kind, np.ndarray]
    added: dict[Kind, int]


def perturb(
    m: LandmarkMap,
    rng: np.random.Generator,
    *,
    jitter_m: float = 0.03,
    p_remove: float = 0.1,
    p_far: float = 0.05,
    add_fraction: float = 0.05,
    far_m: float = 3.0,
) -> tuple[LandmarkMap, Perturbation]:
    """A perturbed copy: every landmark jittered (well inside the gate), some removed, some
    moved by ``far_m`` (beyond every gate; polylines across their direction), and spurious copies
    added 30–60 m to the left of (north of, on a straight road) existing ones."""
    tables: dict[Kind, LandmarkTable] = {}
    removed, far, added = {}, {}, {}
    for k, orig in m.tables.items():
        n = len(orig)
        t = orig
        if k is Kind.PL:  # a rigid shift per line keeps the polyline's shape
            t = _shifted(t, np.arange(n), rng.normal(0, jitter_m, (n, 2)))
        else:
            t = t.with_vertices(t.xy + rng.normal(0, jitter_m, t.xy.shape))
        state = rng.uniform(size=n)
        rem = np.flatnonzero(state < p_remove)
        mov = np.flatnonzero((state >= p_remove) & (state < p_remove + p_far))
        if k is Kind.PL:  # sideways, across the line
            direction = np.array([_normal(t.vertices(int(r))) for r in mov]).reshape(-1, 2)
        else:
            direction = rng.normal(0, 1, (mov.size, 2))
            direction /= np.linalg.norm(direction, axis=1, keepdims=True)
        t = _shifted(t, mov, far_m * direction)
        keep = np.setdiff1d(np.arange(n), rem)
        n_add = round(add_fraction * n)
        extra = t.take(rng.choice(keep, size=min(n_add, keep.size), replace=False))
        shift = np.column_stack(
            [rng.uniform(-20.0, 20.0, len(extra)), rng.uniform(30.0, 60.0, len(extra))]
        )
        extra = _shifted(extra, np.arange(len(extra)), shift)
        tables[k] = LandmarkTable.concat([t.take(keep), extra]) if len(extra) else t.take(keep)
        removed[k], far[k], added[k] = rem, mov, len(extra)
    return LandmarkMap(tables, m.metadata), Perturbation(removed, far, added)


def _normal(xy: FloatArray) -> FloatArray:
    d = xy[-1] - xy[0]
    d = d / np.linalg.norm(d)
    return np.array([-d[1], d[0]])


# ---- naive reference ---------------------------------------------------------------------------


def naive_window_counts(
    map_a: LandmarkMap, map_b: LandmarkMap, centres: FloatArray, cfg: CompareConfig
) -> dict[Kind, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """Per window and kind (n_a, n_b, rp) with no spatial index and all-pairs distances: each
    window selects its landmarks by brute force, clips polylines with shapely one window at a
    time and matches on the dense all-pairs cost matrix."""
    out: dict[Kind, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
    solve = optimal_assignment if cfg.association.optimal else greedy_assignment
    for kind in cfg.kinds:
        a = fill_missing_cov(map_a[kind], cfg.default_sigma_m[kind])
        b = fill_missing_cov(map_b[kind], cfg.default_sigma_m[kind])
        w = centres.shape[0]
        n_a, n_b, rp = (np.zeros(w, dtype=np.int64) for _ in range(3))
        for i, c in enumerate(centres):
            wa, wb = _naive_select(a, c, cfg.radius_m), _naive_select(b, c, cfg.radius_m)
            n_a[i], n_b[i] = len(wa), len(wb)
            if len(wa) and len(wb):
                cost = cost_matrix(wa, wb, cfg.association, all_pairs=True).distance
                rp[i] = solve(cost)[0].size
        out[kind] = (n_a, n_b, rp)
    return out


def _naive_select(t: LandmarkTable, centre: FloatArray, radius: float) -> LandmarkTable:
    if t.kind is not Kind.PL:
        return t.take(np.hypot(*(t.anchor - centre).T) <= radius)
    circle = shapely.Point(centre).buffer(radius, quad_segs=64)
    pieces: list[Landmark] = []
    for i in range(len(t)):
        line = shapely.LineString(t.vertices(i))
        if not line.intersects(circle):
            continue
        cut = line.intersection(circle)
        for part in getattr(cut, "geoms", [cut]):
            if part.geom_type != "LineString" or part.length <= 0:
                continue
            xy = np.asarray(part.coords)
            s = np.array([line.project(shapely.Point(p)) for p in xy])
            sv = np.concatenate([[0], np.cumsum(np.hypot(*np.diff(t.vertices(i), axis=0).T))])
            cov = np.stack(
                [
                    np.stack([np.interp(s, sv, t.vertex_cov(i)[:, r, q]) for q in (0, 1)], axis=-1)
                    for r in (0, 1)
                ],
                axis=-2,
            )
            pieces.append(Landmark(Kind.PL, str(t.subtype[i]), xy, cov, id=int(t.ids[i])))
    return LandmarkTable.from_landmarks(Kind.PL, pieces)


def naive_compare(
    map_a: LandmarkMap, map_b: LandmarkMap, path_xy: FloatArray, cfg: CompareConfig
) -> dict[str, tuple[np.ndarray, ...]]:
    """Naive per-window P/R/F1 along a path (the benchmark baseline)."""
    centres, _ = sample_path(path_xy, cfg.step_m)
    counts = naive_window_counts(map_a, map_b, centres, cfg)
    out: dict[str, tuple[np.ndarray, ...]] = {}
    for k, (na, nb, rp) in counts.items():
        out[k.value] = (na, nb, rp, *prf(rp, nb - rp, na - rp))
    return out
