"""Map comparison in circular windows along a trajectory (spec §9, diss. §4.4.2).

Map A is the reference, map B the map under test. Every ``step_m`` metres of travelled distance
along the trajectory a circle of radius ``radius_m`` is cut from both maps. A landmark belongs to
a circle if its point (PO) or the midpoint of its ends (DL) lies inside (distance ≤ radius);
polylines (PL) are clipped to the circle (the circle as a 256-gon, at most 6 mm inside the true
circle at 75 m; a line leaving and re-entering gives several pieces, each a landmark of that
window; covariances of the cut points are interpolated along the line). Per window and kind, A's
landmarks are matched one-to-one to B's with the distances and gates of spec §6.3 (A in the
role of the tracks; greedy nearest neighbour, or optimal assignment if the association config
asks for it):

* rp = matches, fp = B's unmatched, fn = A's unmatched;
* precision = rp/(rp+fp), recall = rp/(rp+fn), F1 = their harmonic mean, each 0 where its
  denominator is 0 — in particular all three are 0 in a window with no landmark in either map;
* the count difference |A| − |B|.

"All kinds" sums rp, fp, fn and the counts over the kinds compared, then forms P, R, F1.

**Global figures** (spec §9 deviation: each landmark counted once). The *examined area* is the
union of the windows; A* and B* are the landmarks of each map that belong to at least one
window (PL: whole polylines that touch a window). A* is matched to B* once, over the whole area,
with the same distances, gates and matcher (whole polylines, not clipped); rp, fp, fn, P, R, F1
follow as above. For matched pairs a subtype confusion table is kept.

**Chamfer AP** (second score, [beyond]). The vectorised-HD-map metric of HDMapNet (Li et al.,
ICRA 2022) and MapTR (Liao et al., ICLR 2023), following MapTR's evaluation code
(``datasets/map_utils/mean_ap.py`` and ``tpfp.py``): every line element of A* (ground truth) and
B* (prediction) is resampled to 100 points evenly spaced along its length; the Chamfer distance
of two elements is the mean of the two directed mean nearest-point distances,
CD = ½ (mean_{p∈P} min_{g∈G} |p−g| + mean_{g∈G} min_{p∈P} |p−g|) (for PO: the point distance).
Predictions, in order of decreasing confidence (the belief = LLR of B's landmarks; ties in map
order), are each compared with the ground-truth element of smallest CD: a true positive if
CD ≤ τ and that element is not yet taken, else a false positive. AP is the area under the
precision envelope over recall (``mode='area'``), at τ = 0.5, 1.0, 1.5 m, per kind; mAP per kind
averages the thresholds.

Without a trajectory, :func:`landmark_path` builds one through both maps' landmarks.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from numpy.typing import ArrayLike, NDArray
from scipy.spatial import cKDTree

from lbl.association import greedy_pairs, optimal_pairs
from lbl.config import AssociationConfig, CovarianceMode, PlMergeConfig
from lbl.distances import (
    CostResult,
    cost_matrix,
    euclidean_vertex_distance,
    fill_missing_cov,
    pair_costs,
    point_at_arclength,
    polyline_candidates,
    polyline_geoms,
    ragged_arange,
)
from lbl.errors import ConfigError, MapError
from lbl.frames import LocalFrame
from lbl.landmarks import FloatArray, IntArray, Kind, LandmarkMap, LandmarkTable, MapMetadata

__all__ = [
    "ALL",
    "ChamferAP",
    "CompareConfig",
    "CompareResult",
    "Confusion",
    "SubtypeConfusion",
    "WindowMetrics",
    "chamfer_ap",
    "compare_maps",
    "landmark_path",
    "prf",
    "reproject_map",
    "sample_path",
]

#: Key of the "all kinds combined" entries.
ALL = "ALL"

#: Segments per quarter circle of the window polygon (256-gon).
_QUAD_SEGS = 64

BoolArray = NDArray[np.bool_]


# --------------------------------------------------------------------------------------------
# Configuration and results


def _default_sigma() -> dict[Kind, float]:
    return {Kind.PO: 0.1, Kind.DL: 0.1, Kind.PL: 0.1}


@dataclass(frozen=True)
class CompareConfig:
    """Settings of a map comparison (spec §9, §15).

    Attributes:
        step_m: window spacing along the trajectory, metres of travelled distance.
        radius_m: window radius, metres.
        kinds: kinds to compare (the combined figures sum over these).
        default_sigma_m: σ per kind, metres, used for vertices without covariance
            (ground-truth maps).
        association: gates, covariance mode and matcher (``optimal``) of spec §6.3.
        chamfer_thresholds_m: Chamfer-AP thresholds τ, metres.
        chamfer_samples: points per line element for the Chamfer distance.
        chamfer: compute the Chamfer AP at all (it costs more than the windows).
        pl_join: before PL are compared, join the pieces of one solid line in *both* maps
            (:func:`lbl.mapping.merge_polylines` with these settings; None: compare the pieces
            as stored). Where a map cuts a line into pieces is arbitrary (a Lanelet2 map per
            lanelet, the simulated world every 50 m, a track where an occlusion ended it), and
            the one-to-one global counts would otherwise score the cutting, not the mapping.
        pl_join_rdp_m: RDP tolerance of the joined lines, metres.
        match_radius_m: a metric gate per kind (PO, DL), metres: every vertex covariance of
            both maps of that kind is replaced by σ²·I with σ = :func:`match_sigma` of the
            radius, so that the elliptic gate d² ≤ γ = χ²₂⁻¹(P_G) becomes "a pole within r", "a
            dash whose ends are off by r in the root mean square". For maps without
            covariances, where a σ is a stand-in anyway. (The PL gate is metric already:
            ``association.pl_gate_m``.)
    """

    step_m: float = 50.0
    radius_m: float = 75.0
    kinds: tuple[Kind, ...] = (Kind.PO, Kind.DL, Kind.PL)
    default_sigma_m: Mapping[Kind, float] = field(default_factory=_default_sigma)
    association: AssociationConfig = field(default_factory=AssociationConfig)
    chamfer_thresholds_m: tuple[float, ...] = (0.5, 1.0, 1.5)
    chamfer_samples: int = 100
    chamfer: bool = True
    pl_join: PlMergeConfig | None = field(default_factory=PlMergeConfig)
    pl_join_rdp_m: float = 0.02
    match_radius_m: Mapping[Kind, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not (self.step_m > 0 and self.radius_m > 0):
            raise ConfigError(
                f"compare step and radius must be > 0 (got {self.step_m}, {self.radius_m})"
            )
        if not self.kinds or len(set(self.kinds)) != len(self.kinds):
            raise ConfigError("compare needs one or more distinct kinds")
        for k in self.kinds:
            s = self.default_sigma_m.get(k)
            if s is None or not s > 0:
                raise ConfigError(f"default σ for {k.value} must be > 0, got {s}")
        for k, r in self.match_radius_m.items():
            if k is Kind.PL or not (r > 0 and math.isfinite(r)):
                raise ConfigError(
                    f"match radius for {k.value} must be a finite length > 0 for PO or DL"
                    f" (got {r}; the PL gate is association.pl_gate_m)"
                )
        if not self.chamfer_thresholds_m or min(self.chamfer_thresholds_m) <= 0:
            raise ConfigError("Chamfer thresholds must be > 0")
        if self.chamfer_samples < 2:
            raise ConfigError("Chamfer sampling needs at least 2 points per element")


def _json_num(v: float) -> float | None:
    return None if math.isnan(v) else v


def prf(rp: ArrayLike, fp: ArrayLike, fn: ArrayLike) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Precision, recall and F1 with 0 wherever a denominator is 0.

    >>> [round(float(x), 4) for x in prf(3, 1, 2)]
    [0.75, 0.6, 0.6667]
    >>> [float(x) for x in prf(0, 0, 0)]
    [0.0, 0.0, 0.0]
    """
    r, p_, n = (np.asarray(x, dtype=np.float64) for x in (rp, fp, fn))
    with np.errstate(invalid="ignore", divide="ignore"):
        prec = np.where(r + p_ > 0, r / (r + p_), 0.0)
        rec = np.where(r + n > 0, r / (r + n), 0.0)
        f1 = np.where(prec + rec > 0, 2 * prec * rec / (prec + rec), 0.0)
    return prec, rec, f1


@dataclass(frozen=True, eq=False)
class WindowMetrics:
    """Per-window counts and scores of one kind (or all kinds combined), arrays of shape (W,).

    Attributes:
        n_a, n_b: landmarks of A and B in the window.
        rp, fp, fn: matches, B's unmatched, A's unmatched.
        precision, recall, f1: scores in [0, 1]; NaN in a window where neither map has a
            landmark (nothing to score: an empty window scored 0 pulled the mean window F1 of
            a 0.86-F1 map to 0.42), so that window means are over the others. A window with
            landmarks in one map only scores 0.
    """

    n_a: IntArray
    n_b: IntArray
    rp: IntArray
    fp: IntArray
    fn: IntArray
    precision: FloatArray
    recall: FloatArray
    f1: FloatArray

    @classmethod
    def from_counts(cls, n_a: IntArray, n_b: IntArray, rp: IntArray) -> WindowMetrics:
        """Derive fp, fn and the scores from the counts."""
        fp, fn = n_b - rp, n_a - rp
        p, r, f = prf(rp, fp, fn)
        empty = (np.asarray(n_a) == 0) & (np.asarray(n_b) == 0)
        p, r, f = (np.where(empty, np.nan, x) for x in (p, r, f))
        return cls(n_a, n_b, rp, fp, fn, p, r, f)

    def mean(self, name: str) -> float:
        """The mean of ``precision``, ``recall`` or ``f1`` over the windows with a landmark in
        either map (NaN if there is none)."""
        values = getattr(self, name)[~self.empty]
        return float(np.mean(values)) if values.size else math.nan

    @property
    def count_diff(self) -> IntArray:
        """(W,) |A| − |B| per window."""
        return np.asarray(self.n_a - self.n_b, dtype=np.int64)

    @property
    def empty(self) -> BoolArray:
        """(W,) True where neither map has a landmark in the window."""
        return np.asarray((self.n_a == 0) & (self.n_b == 0), dtype=np.bool_)

    def __len__(self) -> int:
        return int(self.n_a.shape[0])


@dataclass(frozen=True)
class Confusion:
    """Global counts and scores, each landmark of the examined area counted once."""

    n_a: int
    n_b: int
    rp: int
    fp: int
    fn: int
    precision: float
    recall: float
    f1: float
    position_error_m: float = math.nan

    @classmethod
    def from_counts(
        cls, n_a: int, n_b: int, rp: int, position_error_m: float = math.nan
    ) -> Confusion:
        """Derive fp, fn and the scores from the counts; ``position_error_m`` is the mean
        position error of the matched pairs, metres (:func:`match_errors`)."""
        p, r, f = prf(rp, n_b - rp, n_a - rp)
        return cls(n_a, n_b, rp, n_b - rp, n_a - rp, float(p), float(r), float(f), position_error_m)

    def as_dict(self) -> dict[str, float | int]:
        """Plain dict for JSON."""
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


@dataclass(frozen=True, eq=False)
class SubtypeConfusion:
    """Subtypes of globally matched pairs: ``counts[i, j]`` pairs of A-subtype i with B-subtype
    j; ``unmatched_a[i]`` / ``unmatched_b[j]`` landmarks without a partner."""

    labels_a: tuple[str, ...]
    labels_b: tuple[str, ...]
    counts: IntArray
    unmatched_a: IntArray
    unmatched_b: IntArray


@dataclass(frozen=True, eq=False)
class ChamferAP:
    """Chamfer-distance average precision of one kind.

    Attributes:
        thresholds_m: (T,) thresholds τ, metres.
        ap: (T,) AP at each threshold.
        n_gt, n_pred: elements of A* and B*.
    """

    thresholds_m: FloatArray
    ap: FloatArray
    n_gt: int
    n_pred: int

    @property
    def mean_ap(self) -> float:
        """AP averaged over the thresholds."""
        return float(np.mean(self.ap)) if self.ap.size else 0.0


@dataclass(frozen=True, eq=False)
class CompareResult:
    """Everything :func:`compare_maps` found.

    Attributes:
        config: the settings used.
        metadata: map A's metadata (its origin is the ENU frame of all coordinates here).
        paths_xy_enu: the trajectory pieces the windows follow, each (N_i, 2) metres.
        centres_xy_enu: (W, 2) window centres, metres.
        s_m: (W,) travelled distance of each centre along its piece, metres.
        piece: (W,) index of the piece of each window.
        windows: per kind value (``"PO"``, ``"DL"``, ``"PL"``) and :data:`ALL`.
        confusion: global figures per kind value and :data:`ALL`.
        subtypes: subtype confusion of the global matches per kind.
        chamfer: Chamfer AP per kind (empty if ``config.chamfer`` is off).
        map_counts: total landmarks per map and kind, ``{"A": {...}, "B": {...}}``.
    """

    config: CompareConfig
    metadata: MapMetadata
    paths_xy_enu: tuple[FloatArray, ...]
    centres_xy_enu: FloatArray
    s_m: FloatArray
    piece: IntArray
    windows: Mapping[str, WindowMetrics]
    confusion: Mapping[str, Confusion]
    subtypes: Mapping[Kind, SubtypeConfusion]
    chamfer: Mapping[Kind, ChamferAP]
    map_counts: Mapping[str, Mapping[str, int]]

    @property
    def n_windows(self) -> int:
        """Number of windows W."""
        return int(self.centres_xy_enu.shape[0])

    def summary(self) -> dict[str, object]:
        """A JSON-ready summary: settings, global figures, window means, Chamfer AP."""
        cfg = self.config
        win: dict[str, object] = {}
        for key, m in self.windows.items():
            win[key] = {
                "mean_precision": _json_num(m.mean("precision")),
                "mean_recall": _json_num(m.mean("recall")),
                "mean_f1": _json_num(m.mean("f1")),
                "empty_windows": int(m.empty.sum()),
                "mean_count_diff": float(np.mean(m.count_diff)) if len(m) else 0.0,
            }
        ap = {
            k.value: {
                "thresholds_m": c.thresholds_m.tolist(),
                "ap": c.ap.tolist(),
                "mean_ap": c.mean_ap,
                "n_gt": c.n_gt,
                "n_pred": c.n_pred,
            }
            for k, c in self.chamfer.items()
        }
        with_gt = [c.mean_ap for c in self.chamfer.values() if c.n_gt > 0]
        return {
            "step_m": cfg.step_m,
            "radius_m": cfg.radius_m,
            "kinds": [k.value for k in cfg.kinds],
            "default_sigma_m": {k.value: v for k, v in cfg.default_sigma_m.items()},
            "match_radius_m": {k.value: v for k, v in cfg.match_radius_m.items()},
            "pl_gate_m": cfg.association.pl_gate_m,
            "gate": cfg.association.gate.value,
            "p_g": cfg.association.p_g,
            "covariance": cfg.association.covariance.value,
            "matcher": "optimal" if cfg.association.optimal else "greedy",
            "origin": {"lon0_deg": self.metadata.lon0_deg, "lat0_deg": self.metadata.lat0_deg},
            "n_windows": self.n_windows,
            "map_counts": {k: dict(v) for k, v in self.map_counts.items()},
            "global": {k: c.as_dict() for k, c in self.confusion.items()},
            "windows": win,
            "chamfer_ap": ap,
            "chamfer_map": float(np.mean(with_gt)) if with_gt else 0.0,
        }


# --------------------------------------------------------------------------------------------
# Frames


def reproject_map(m: LandmarkMap, lon0_deg: float, lat0_deg: float) -> LandmarkMap:
    """The same map in the ENU frame of another origin.

    Vertices go ENU → WGS84 → ENU; covariances are kept as they are (the tangent planes of two
    origins d km apart differ by a rotation of about d/6371 · sin φ rad — 0.07° at 10 km, which
    changes no σ noticeably).
    """
    md = m.metadata
    if (md.lon0_deg, md.lat0_deg) == (lon0_deg, lat0_deg):
        return m
    src, dst = LocalFrame(md.lon0_deg, md.lat0_deg), LocalFrame(lon0_deg, lat0_deg)
    tables = {k: t.with_vertices(dst.to_enu(src.to_wgs84(t.xy))) for k, t in m.tables.items()}
    return LandmarkMap(tables, replace(md, lon0_deg=lon0_deg, lat0_deg=lat0_deg))


# --------------------------------------------------------------------------------------------
# Windows


def sample_path(path_xy_enu: ArrayLike, step_m: float) -> tuple[FloatArray, FloatArray]:
    """Points every ``step_m`` metres of travelled distance along a path, starting at its start.

    Args:
        path_xy_enu: (N, 2) positions in travel order, metres (standstill repeats are fine).
        step_m: spacing, metres.

    Returns:
        ``(xy, s)``: (W, 2) positions and (W,) their travelled distance, metres.

    >>> xy, s = sample_path([[0, 0], [120, 0]], 50.0)
    >>> xy[:, 0].tolist(), s.tolist()
    ([0.0, 50.0, 100.0], [0.0, 50.0, 100.0])
    """
    p = np.asarray(path_xy_enu, dtype=np.float64).reshape(-1, 2)
    if p.shape[0] == 0:
        return np.zeros((0, 2)), np.zeros(0)
    if not np.all(np.isfinite(p)):
        raise MapError("trajectory has non-finite positions")
    step = np.hypot(*np.diff(p, axis=0).T)
    keep = np.concatenate([[True], step > 0])
    p = p[keep]
    cum = np.concatenate([[0.0], np.cumsum(step[step > 0])])
    s = np.arange(0.0, cum[-1] + 1e-9, step_m)
    return np.column_stack([np.interp(s, cum, p[:, 0]), np.interp(s, cum, p[:, 1])]), s


def _landmark_points(tables: Sequence[LandmarkTable], spacing_m: float) -> FloatArray:
    pts: list[FloatArray] = []
    for t in tables:
        if not len(t):
            continue
        if t.kind is Kind.PL:
            geoms = polyline_geoms(t)
            lengths = shapely.length(geoms)
            n = np.maximum(np.ceil(lengths / spacing_m).astype(np.int64), 1) + 1
            rows = np.repeat(np.arange(len(t)), n)
            frac = ragged_arange(np.zeros(len(t), dtype=np.int64), n) / (n[rows] - 1)
            pts.append(
                shapely.get_coordinates(
                    shapely.line_interpolate_point(geoms[rows], frac, normalized=True)
                )
            )
        else:
            pts.append(t.anchor)
    return np.concatenate(pts) if pts else np.zeros((0, 2))


def landmark_path(
    maps: Sequence[LandmarkMap], kinds: Sequence[Kind], step_m: float, radius_m: float
) -> list[FloatArray]:
    """A trajectory through the landmarks of the maps, for comparisons without a drive.

    The anchors of every landmark of the given kinds in all maps (PO points, DL midpoints, PL
    resampled every step/2) are snapped to a square grid of cell size ``step_m``; each occupied
    cell is represented by the mean of its points. Starting at the cell farthest from the
    centroid, the path repeatedly moves to the nearest cell not yet visited (greedy nearest
    neighbour). It is split into pieces wherever a hop exceeds 2·``radius_m``, so no window is
    placed in the empty space between separate parts of a map.

    Returns:
        The pieces, each (N_i, 2) ENU metres, longest first.
    """
    tables = [m[k] for m in maps for k in kinds]
    pts = _landmark_points(tables, step_m / 2.0)
    if pts.shape[0] == 0:
        return []
    cell = np.floor(pts / step_m).astype(np.int64)
    _, inv = np.unique(cell, axis=0, return_inverse=True)
    inv = inv.reshape(-1)
    counts = np.bincount(inv)
    centres = np.column_stack([np.bincount(inv, weights=pts[:, i]) / counts for i in (0, 1)])
    n = centres.shape[0]
    start = int(np.argmax(np.hypot(*(centres - centres.mean(axis=0)).T)))
    order = [start]
    visited = np.zeros(n, dtype=bool)
    visited[start] = True
    for _ in range(n - 1):
        d = np.hypot(*(centres - centres[order[-1]]).T)
        d[visited] = np.inf
        nxt = int(np.argmin(d))
        visited[nxt] = True
        order.append(nxt)
    path = centres[order]
    hops = np.hypot(*np.diff(path, axis=0).T)
    cuts = np.flatnonzero(hops > 2.0 * radius_m) + 1
    pieces = [p for p in np.split(path, cuts) if p.shape[0]]
    lengths = [float(np.hypot(*np.diff(p, axis=0).T).sum()) for p in pieces]
    return [pieces[i] for i in np.argsort(lengths, kind="stable")[::-1]]


def _circles(centres: FloatArray, radius_m: float) -> NDArray[np.object_]:
    return np.asarray(
        shapely.buffer(shapely.points(centres), radius_m, quad_segs=_QUAD_SEGS), dtype=object
    )


def _point_membership(
    anchors: FloatArray, centres: FloatArray, radius_m: float
) -> tuple[IntArray, IntArray]:
    """(window, landmark) pairs with the anchor inside the circle, sorted by (window, row)."""
    if anchors.shape[0] == 0 or centres.shape[0] == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    sdm = cKDTree(centres).sparse_distance_matrix(cKDTree(anchors), radius_m, output_type="ndarray")
    w, i = np.asarray(sdm["i"], dtype=np.int64), np.asarray(sdm["j"], dtype=np.int64)
    order = np.lexsort((i, w))
    return w[order], i[order]


@dataclass(frozen=True, eq=False)
class _Pieces:
    """Polylines clipped to windows: one row per piece."""

    table: LandmarkTable
    window: IntArray
    parent: IntArray


def _clip_to_windows(table: LandmarkTable, circles: NDArray[np.object_]) -> _Pieces:
    """Clip every polyline to every window circle it touches."""
    empty = _Pieces(
        LandmarkTable.empty(table.kind, table.level), np.zeros(0, np.int64), np.zeros(0, np.int64)
    )
    if not len(table) or not circles.size:
        return empty
    geoms = polyline_geoms(table)
    iw, il = shapely.STRtree(geoms).query(circles, predicate="intersects")
    if iw.size == 0:
        return empty
    inter = shapely.intersection(geoms[il], circles[iw])
    parts, src = shapely.get_parts(inter, return_index=True)
    keep = (shapely.get_type_id(parts) == 1) & (shapely.length(parts) > 0)
    parts, src = parts[keep], src[keep]
    if parts.size == 0:
        return empty
    coords, cidx = shapely.get_coordinates(parts, return_index=True)
    parent = il[src]
    s = shapely.line_locate_point(geoms[parent[cidx]], shapely.points(coords))
    _, cov = point_at_arclength(table, parent[cidx], s)
    counts = np.bincount(cidx, minlength=parts.size)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int64)
    base = table.take(parent)
    pieces = LandmarkTable(
        kind=table.kind,
        xy=np.asarray(coords, dtype=np.float64),
        cov=np.asarray(cov, dtype=np.float64),
        offsets=offsets,
        ids=base.ids,
        subtype=base.subtype,
        timestamp_ns=base.timestamp_ns,
        sensor=base.sensor,
        belief=base.belief,
        length=np.asarray(shapely.length(parts), dtype=np.float64),
        width=base.width,
        diameter=base.diameter,
        height=base.height,
        level=table.level,
    )
    return _Pieces(pieces, np.asarray(iw[src], dtype=np.int64), np.asarray(parent, np.int64))


# --------------------------------------------------------------------------------------------
# Matching


def _solve(rows: IntArray, cols: IntArray, cost: FloatArray, optimal: bool) -> IntArray:
    """Matched row indices of a one-to-one matching."""
    r, _c = (optimal_pairs if optimal else greedy_pairs)(rows, cols, cost)
    return r


def _window_rp_points(
    cost: CostResult,
    mem_a: tuple[IntArray, IntArray],
    mem_b: tuple[IntArray, IntArray],
    n_windows: int,
    optimal: bool,
) -> IntArray:
    """Matches per window for PO/DL: every (window, landmark) membership is an instance; pairs
    of the global cost matrix whose members share a window become entries of one
    block-diagonal problem (one block per window), solved in a single call."""
    wa, ia = mem_a
    wb, jb = mem_b
    n_a, n_b = cost.shape
    if cost.rows.size == 0 or wa.size == 0 or wb.size == 0:
        return np.zeros(n_windows, dtype=np.int64)
    by_a = np.argsort(ia, kind="stable")
    cnt_a = np.bincount(ia, minlength=n_a)
    start_a = np.concatenate([[0], np.cumsum(cnt_a)[:-1]])
    cnt = cnt_a[cost.rows]
    pair = np.repeat(np.arange(cost.rows.size), cnt)
    inst_a = by_a[ragged_arange(start_a[cost.rows], cnt)]
    w = wa[inst_a]
    keys_b = wb * n_b + jb  # sorted, since memberships are sorted by (window, row)
    key = w * n_b + cost.cols[pair]
    loc = np.minimum(np.searchsorted(keys_b, key), keys_b.size - 1)
    ok = keys_b[loc] == key
    matched = _solve(inst_a[ok], loc[ok], cost.pair_distance[pair[ok]], optimal)
    return np.bincount(wa[matched], minlength=n_windows).astype(np.int64)


def _pl_window_costs(
    pa: _Pieces, pb: _Pieces, candidates: tuple[IntArray, IntArray], assoc: AssociationConfig
) -> CostResult:
    """Costs between the clipped pieces of A and B that share a window and whose parents are
    candidate pairs."""
    ti: list[IntArray] = []
    mi: list[IntArray] = []
    if pa.window.size and pb.window.size and candidates[0].size:
        n_w = int(max(pa.window.max(), pb.window.max())) + 1
        a_of = np.split(
            np.argsort(pa.window, kind="stable"),
            np.cumsum(np.bincount(pa.window, minlength=n_w))[:-1],
        )
        b_of = np.split(
            np.argsort(pb.window, kind="stable"),
            np.cumsum(np.bincount(pb.window, minlength=n_w))[:-1],
        )
        n_pb = int(max(pb.parent.max(), candidates[1].max())) + 1
        cand_keys = np.unique(candidates[0] * n_pb + candidates[1])
        for a_idx, b_idx in zip(a_of, b_of, strict=True):
            if a_idx.size == 0 or b_idx.size == 0:
                continue
            aa = np.repeat(a_idx, b_idx.size)
            bb = np.tile(b_idx, a_idx.size)
            keys = pa.parent[aa] * n_pb + pb.parent[bb]
            ok = np.isin(keys, cand_keys)
            ti.append(aa[ok])
            mi.append(bb[ok])
    t = np.concatenate(ti) if ti else np.zeros(0, dtype=np.int64)
    m = np.concatenate(mi) if mi else np.zeros(0, dtype=np.int64)
    return pair_costs(pa.table, pb.table, t, m, assoc)


@dataclass(frozen=True, eq=False)
class _KindResult:
    windows: WindowMetrics
    confusion: Confusion
    subtypes: SubtypeConfusion
    in_area_a: BoolArray
    in_area_b: BoolArray


def _pair_values(cost: CostResult, rows: IntArray, cols: IntArray) -> FloatArray:
    """(K,) the cost matrix's pair distance of the pairs (rows[k], cols[k]) it holds (its
    entries are sorted by (row, column))."""
    n = max(int(cost.shape[1]), 1)
    pos = np.searchsorted(
        cost.rows.astype(np.int64) * n + cost.cols, rows.astype(np.int64) * n + cols
    )
    return np.asarray(cost.pair_distance[pos], dtype=np.float64)


def match_errors(
    a: LandmarkTable, b: LandmarkTable, ia: IntArray, ib: IntArray, d_pl_m: FloatArray
) -> FloatArray:
    """(K,) position error of matched pairs (a[ia[k]], b[ib[k]]), metres: PO the distance of
    the points; DL the mean distance of the end points (either orientation, the smaller); PL
    d_PL, the mean distance between the lines over their overlap (``d_pl_m``, from the gate)."""
    if a.kind is Kind.PL:
        return np.asarray(d_pl_m, dtype=np.float64)
    nv = np.arange(a.kind.min_points)
    return euclidean_vertex_distance(
        a.xy[a.offsets[ia][:, None] + nv], b.xy[b.offsets[ib][:, None] + nv]
    )[0]


def _subtype_confusion(
    a: LandmarkTable,
    b: LandmarkTable,
    matched: tuple[IntArray, IntArray],
    in_area: tuple[BoolArray, BoolArray],
) -> SubtypeConfusion:
    ma, mb = matched
    in_a, in_b = in_area
    la = tuple(sorted({str(s) for s in a.subtype[in_a]}))
    lb = tuple(sorted({str(s) for s in b.subtype[in_b]}))
    ia = {s: i for i, s in enumerate(la)}
    ib = {s: i for i, s in enumerate(lb)}
    counts = np.zeros((len(la), len(lb)), dtype=np.int64)
    for x, y in zip(a.subtype[ma].tolist(), b.subtype[mb].tolist(), strict=True):
        counts[ia[x], ib[y]] += 1
    used_a = np.zeros(len(a), dtype=bool)
    used_b = np.zeros(len(b), dtype=bool)
    used_a[ma] = True
    used_b[mb] = True
    un_a = np.zeros(len(la), dtype=np.int64)
    un_b = np.zeros(len(lb), dtype=np.int64)
    for x in a.subtype[in_a & ~used_a].tolist():
        un_a[ia[x]] += 1
    for y in b.subtype[in_b & ~used_b].tolist():
        un_b[ib[y]] += 1
    return SubtypeConfusion(la, lb, counts, un_a, un_b)


def _compare_kind(
    a: LandmarkTable,
    b: LandmarkTable,
    centres: FloatArray,
    circles: NDArray[np.object_],
    cfg: CompareConfig,
) -> _KindResult:
    assoc = cfg.association
    n_w = centres.shape[0]
    full = cost_matrix(a, b, assoc)  # whole landmarks, spatial index
    if a.kind is Kind.PL:
        pa, pb = _clip_to_windows(a, circles), _clip_to_windows(b, circles)
        if len(a) and len(b):
            cand = polyline_candidates(a, b, assoc)
        else:
            cand = (np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64))
        win_cost = _pl_window_costs(pa, pb, cand, assoc)
        matched = _solve(win_cost.rows, win_cost.cols, win_cost.pair_distance, assoc.optimal)
        n_a = np.bincount(pa.window, minlength=n_w)
        n_b = np.bincount(pb.window, minlength=n_w)
        rp = np.bincount(pa.window[matched], minlength=n_w)
        in_a = np.zeros(len(a), dtype=bool)
        in_b = np.zeros(len(b), dtype=bool)
        in_a[pa.parent] = True
        in_b[pb.parent] = True
    else:
        mem_a = _point_membership(a.anchor, centres, cfg.radius_m)
        mem_b = _point_membership(b.anchor, centres, cfg.radius_m)
        n_a = np.bincount(mem_a[0], minlength=n_w)
        n_b = np.bincount(mem_b[0], minlength=n_w)
        rp = _window_rp_points(full, mem_a, mem_b, n_w, assoc.optimal)
        in_a = np.zeros(len(a), dtype=bool)
        in_b = np.zeros(len(b), dtype=bool)
        in_a[mem_a[1]] = True
        in_b[mem_b[1]] = True
    windows = WindowMetrics.from_counts(
        n_a.astype(np.int64), n_b.astype(np.int64), rp.astype(np.int64)
    )
    area = full.subset(in_a, in_b)
    ga, gb = (optimal_pairs if assoc.optimal else greedy_pairs)(
        area.rows, area.cols, area.pair_distance
    )
    idx_a, idx_b = np.flatnonzero(in_a), np.flatnonzero(in_b)
    err = match_errors(a, b, idx_a[ga], idx_b[gb], _pair_values(area, ga, gb))
    conf = Confusion.from_counts(
        int(in_a.sum()), int(in_b.sum()), int(ga.size), float(err.mean()) if err.size else math.nan
    )
    subtypes = _subtype_confusion(a, b, (idx_a[ga], idx_b[gb]), (in_a, in_b))
    return _KindResult(windows, conf, subtypes, in_a, in_b)


# --------------------------------------------------------------------------------------------
# Chamfer AP


def _resample(table: LandmarkTable, n: int) -> FloatArray:
    """(N, n, 2) points evenly spaced along every element (PO: the point repeated)."""
    if not len(table):
        return np.zeros((0, n, 2))
    if table.kind is Kind.PO:
        return np.repeat(table.xy[:, None, :], n, axis=1)
    rows = np.repeat(np.arange(len(table)), n)
    length = np.add.reduceat(
        np.hypot(*np.diff(table.xy, axis=0, append=table.xy[-1:]).T) * _not_last(table),
        table.offsets[:-1],
    )
    s = np.tile(np.linspace(0.0, 1.0, n), len(table)) * length[rows]
    xy, _ = point_at_arclength(table, rows, s)
    return xy.reshape(len(table), n, 2)


def _not_last(table: LandmarkTable) -> FloatArray:
    """(P,) 1 for vertices that start a segment of their own line, 0 for each line's last."""
    w = np.ones(table.xy.shape[0])
    w[table.offsets[1:] - 1] = 0.0
    return w


def _chamfer_pairs(pred: FloatArray, gt: FloatArray, ip: IntArray, ig: IntArray) -> FloatArray:
    """CD of the pairs (pred[ip[k]], gt[ig[k]]) of sampled elements (N, n, 2), metres."""
    out = np.empty(ip.size)
    n_p, n_g = pred.shape[1], gt.shape[1]
    chunk = max(1, 4_000_000 // max(n_p * n_g, 1))
    for s in range(0, ip.size, chunk):
        a, b = ip[s : s + chunk], ig[s : s + chunk]
        # squared distances |p|² + |g|² − 2 p·g by batched matrix products; relative to the
        # first point of the ground truth to keep the cancellation small
        ref = gt[b, :1, :]
        p, g = pred[a] - ref, gt[b] - ref
        d2 = (
            (p**2).sum(-1)[:, :, None] + (g**2).sum(-1)[:, None, :] - 2.0 * p @ g.transpose(0, 2, 1)
        )
        np.maximum(d2, 0.0, out=d2)
        out[s : s + chunk] = 0.5 * (
            np.sqrt(d2.min(axis=2)).mean(axis=1) + np.sqrt(d2.min(axis=1)).mean(axis=1)
        )
    return out


def _average_precision(recall: FloatArray, precision: FloatArray) -> float:
    """Area under the precision envelope (VOC 'area' mode, as in MapTR's ``average_precision``)."""
    mrec = np.concatenate([[0.0], recall, [1.0]])
    mpre = np.concatenate([[0.0], precision, [0.0]])
    mpre = np.maximum.accumulate(mpre[::-1])[::-1]
    i = np.flatnonzero(mrec[1:] != mrec[:-1])
    return float(np.sum((mrec[i + 1] - mrec[i]) * mpre[i + 1]))


def chamfer_ap(
    gt: LandmarkTable,
    pred: LandmarkTable,
    thresholds_m: Sequence[float] = (0.5, 1.0, 1.5),
    samples: int = 100,
) -> ChamferAP:
    """Chamfer-distance AP of predicted elements against ground truth (see the module notes).

    Args:
        gt: ground-truth elements (map A*), one kind.
        pred: predicted elements (map B*), same kind; ``belief`` is the confidence.
        thresholds_m: CD thresholds τ, metres.
        samples: points per element.

    Returns:
        AP per threshold (0 where there is no ground truth or no prediction).
    """
    thr = np.asarray(thresholds_m, dtype=np.float64)
    n_gt, n_pred = len(gt), len(pred)
    if n_gt == 0 or n_pred == 0:
        return ChamferAP(thr, np.zeros(thr.size), n_gt, n_pred)
    pg, pp = _resample(gt, samples), _resample(pred, samples)
    # CD ≥ the geometric distance of the elements: farther pairs cannot be true positives
    reach = float(thr.max())
    if gt.kind is Kind.PO:
        sdm = cKDTree(pred.xy).sparse_distance_matrix(cKDTree(gt.xy), reach, output_type="ndarray")
        ip, ig = np.asarray(sdm["i"], np.int64), np.asarray(sdm["j"], np.int64)
        cd = np.asarray(sdm["v"], dtype=np.float64)
    else:
        tree = shapely.STRtree(polyline_geoms(gt))
        ip, ig = tree.query(polyline_geoms(pred), predicate="dwithin", distance=reach)
        ip, ig = np.asarray(ip, np.int64), np.asarray(ig, np.int64)
        cd = _chamfer_pairs(pp, pg, ip, ig)
    best_cd = np.full(n_pred, np.inf)
    best_gt = np.full(n_pred, -1, dtype=np.int64)
    if ip.size:
        order = np.lexsort((ig, cd, ip))  # per prediction: smallest CD first
        first = np.ones(order.size, dtype=bool)
        first[1:] = ip[order][1:] != ip[order][:-1]
        sel = order[first]
        best_cd[ip[sel]], best_gt[ip[sel]] = cd[sel], ig[sel]
    by_conf = np.argsort(-pred.belief, kind="stable")
    aps = np.zeros(thr.size)
    for t_i, tau in enumerate(thr.tolist()):
        ok = best_cd[by_conf] <= tau
        gts = np.where(ok, best_gt[by_conf], -1)
        tp = np.zeros(n_pred, dtype=bool)
        cand = np.flatnonzero(ok)
        _, first_idx = np.unique(gts[cand], return_index=True)
        tp[cand[first_idx]] = True
        ctp = np.cumsum(tp)
        cfp = np.cumsum(~tp)
        aps[t_i] = _average_precision(ctp / n_gt, ctp / np.maximum(ctp + cfp, 1))
    return ChamferAP(thr, aps, n_gt, n_pred)


# --------------------------------------------------------------------------------------------
# Entry point


def match_sigma(radius_m: float, association: AssociationConfig) -> float:
    """σ per axis, metres, that makes the elliptic gate a metric one of ``radius_m``: with
    S = Σ_A + Σ_B = 2σ²·I (innovation) d² = |Δ|² / 2σ² ≤ γ ⇔ |Δ| ≤ σ·√(2γ); with S = Σ_A =
    σ²·I (track) |Δ| ≤ σ·√γ. γ = χ²₂⁻¹(P_G): 9.21 at P_G = 0.99, so a 1 m radius is
    σ = 0.233 m (innovation).

    >>> round(match_sigma(1.0, AssociationConfig()), 3)
    0.233
    """
    n = 2.0 if association.covariance is CovarianceMode.INNOVATION else 1.0
    return radius_m / math.sqrt(n * association.gamma)


def _prepared(m: LandmarkMap, kind: Kind, cfg: CompareConfig) -> LandmarkTable:
    radius = cfg.match_radius_m.get(kind)
    if radius is not None:
        sigma = match_sigma(radius, cfg.association)
        table = m[kind]
        cov = np.broadcast_to(sigma**2 * np.eye(2), table.cov.shape).copy()
        table = table.with_vertices(table.xy, cov)
    else:
        table = fill_missing_cov(m[kind], cfg.default_sigma_m[kind])
        reg = m.metadata.registration_sigma_m
        if reg:  # the error all its landmarks share, in none of their covariances
            table = table.with_vertices(table.xy, table.cov + reg**2 * np.eye(2))
    if kind is Kind.PL and cfg.pl_join is not None and len(table) > 1:
        from lbl.mapping import merge_polylines  # the MML's merge; mapping imports the TFM

        table = merge_polylines(table, cfg.pl_join, cfg.pl_join_rdp_m)
    return table


def compare_maps(
    map_a: LandmarkMap,
    map_b: LandmarkMap,
    config: CompareConfig | None = None,
    trajectory_xy_enu: FloatArray | Sequence[FloatArray] | None = None,
    progress: Callable[[int, int], None] | None = None,
) -> CompareResult:
    """Compare map B with reference map A in windows along a trajectory (spec §9).

    Args:
        map_a: the reference map.
        map_b: the map under test, in the same ENU frame (see :func:`reproject_map`).
        config: settings (defaults of spec §15).
        trajectory_xy_enu: (N, 2) positions in travel order in map A's ENU frame, metres, or a
            sequence of such pieces; None → :func:`landmark_path` through both maps.
        progress: ``progress(done, total)`` after every landmark kind compared.

    Returns:
        The :class:`CompareResult`.

    Raises:
        MapError: the maps are in different frames, or there is nothing to compare.
    """
    cfg = config or CompareConfig()
    ma, mb = map_a.metadata, map_b.metadata
    if not (
        math.isclose(ma.lon0_deg, mb.lon0_deg, abs_tol=1e-12)
        and math.isclose(ma.lat0_deg, mb.lat0_deg, abs_tol=1e-12)
    ):
        raise MapError(
            "maps A and B are in different ENU frames",
            hint="reproject B with lbl.compare.reproject_map first",
        )
    if trajectory_xy_enu is None:
        paths = landmark_path([map_a, map_b], cfg.kinds, cfg.step_m, cfg.radius_m)
    else:
        traj = trajectory_xy_enu
        pieces = [traj] if isinstance(traj, np.ndarray) else list(traj)
        paths = [np.asarray(p, dtype=np.float64).reshape(-1, 2) for p in pieces]
    samples = [sample_path(p, cfg.step_m) for p in paths]
    centres = np.concatenate([c for c, _ in samples]) if samples else np.zeros((0, 2))
    s_m = np.concatenate([s for _, s in samples]) if samples else np.zeros(0)
    piece = (
        np.concatenate([np.full(s.size, i, dtype=np.int64) for i, (_, s) in enumerate(samples)])
        if samples
        else np.zeros(0, dtype=np.int64)
    )
    if centres.shape[0] == 0:
        raise MapError("nothing to compare: no window (empty maps or empty trajectory)")
    circles = _circles(centres, cfg.radius_m)
    windows: dict[str, WindowMetrics] = {}
    confusion: dict[str, Confusion] = {}
    subtypes: dict[Kind, SubtypeConfusion] = {}
    chamfer: dict[Kind, ChamferAP] = {}
    for k, kind in enumerate(cfg.kinds):
        if progress is not None:
            progress(k, len(cfg.kinds))
        a, b = _prepared(map_a, kind, cfg), _prepared(map_b, kind, cfg)
        kr = _compare_kind(a, b, centres, circles, cfg)
        windows[kind.value] = kr.windows
        confusion[kind.value] = kr.confusion
        subtypes[kind] = kr.subtypes
        if cfg.chamfer:
            chamfer[kind] = chamfer_ap(
                a.take(kr.in_area_a),
                b.take(kr.in_area_b),
                cfg.chamfer_thresholds_m,
                cfg.chamfer_samples,
            )
    if progress is not None:
        progress(len(cfg.kinds), len(cfg.kinds))
    windows[ALL] = WindowMetrics.from_counts(
        sum(windows[k.value].n_a for k in cfg.kinds),  # type: ignore[arg-type]
        sum(windows[k.value].n_b for k in cfg.kinds),  # type: ignore[arg-type]
        sum(windows[k.value].rp for k in cfg.kinds),  # type: ignore[arg-type]
    )
    matched = [confusion[k.value] for k in cfg.kinds if confusion[k.value].rp > 0]
    rp_all = sum(c.rp for c in matched)
    confusion[ALL] = Confusion.from_counts(
        sum(confusion[k.value].n_a for k in cfg.kinds),
        sum(confusion[k.value].n_b for k in cfg.kinds),
        sum(confusion[k.value].rp for k in cfg.kinds),
        sum(c.position_error_m * c.rp for c in matched) / rp_all if rp_all else math.nan,
    )
    return CompareResult(
        config=cfg,
        metadata=ma,
        paths_xy_enu=tuple(paths),
        centres_xy_enu=centres,
        s_m=s_m,
        piece=piece,
        windows=windows,
        confusion=confusion,
        subtypes=subtypes,
        chamfer=chamfer,
        map_counts={"A": map_a.counts(), "B": map_b.counts()},
    )
