"""Maps from many drives ([fleet]): drive maps aligned to one another and fused into one map
that carries, per landmark, its evidence across the drives (docs/fleet.md).

A map of one drive is placed with that drive's motion: the reference (centimetres) or GNSS
(metres, slowly varying). Drives of the same roads therefore disagree by a small rigid offset
each, and more where they were placed by GNSS. The fusion

1. **aligns** the drive maps: every drive's poles and dash midpoints are paired with the nearest
   landmark of the same kind in the other drives (within ``align_radius_m``), and a rigid motion
   (rotation about the drive's centroid, translation) is fitted to the pairs by iteratively
   reweighted least squares with Huber weights, so that a few wrong pairs cannot pull it; every
   drive moves (n − 1)/n of the way in each of a few rounds, so that the drives together
   define where the map is. Maps placed by GNSS may add a translation that varies along the
   drive (``align_window_s``), fitted the same way to the pairs of each window;
2. adds each drive's **placement σ** (what remains between its landmarks and the others' after
   the alignment, per axis) to its landmarks' covariances: a landmark of a GNSS-placed drive is
   known to metres, not to the centimetres of its track, and the fusion must weigh it so;
3. **fuses** the aligned tables with the map management of one drive (spec §6.3 gates:
   :func:`lbl.mapping.merge_revisits` for poles and dashes, the fragment merge for solid
   lines), as a balanced tree of pairwise fusions: a landmark's position is the
   information-weighted mean across the drives; the **consensus σ** (:func:`consensus_sigma`),
   the error of the drives' mean that all landmarks share, is the map's
   ``registration_sigma_m`` (:class:`lbl.landmarks.MapMetadata`), not part of any landmark's
   covariance: the landmarks hold their errors against one another, the metadata the one
   they share (the localiser adds it to its systematic σ, the comparison to both maps' gates);
4. counts the **evidence** per landmark: the drives in which it was in some sensor's view (FOV
   visits of the aligned trajectory, for as long as the sensor needs to confirm it:
   :func:`confirm_time_s`), the drives whose map has it, the first and last stamp it
   was seen, and a pass-level belief — the SPRT of spec §6.4 applied to passes: a drive that saw
   it is a hit, ln(P_pass/β_pass), a drive that had it in view and did not map it a miss,
   ln((1 − P_pass)/(1 − β_pass)). A landmark whose pass belief falls to the SPRT's deletion
   threshold B is not in the fused map (a ghost of one drive that the others drove past).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lbl.config import SensorConfig, VehicleConfig
from lbl.errors import InputError
from lbl.frames import FloatArray, rotate_cov
from lbl.landmarks import (
    EVIDENCE_COLUMNS,
    IntArray,
    Kind,
    LandmarkMap,
    LandmarkTable,
    Level,
    MapMetadata,
)
from lbl.mapping import MotionSource, fov_visits, merge_polylines_grouped, merge_revisits
from lbl.motion import MotionBuffer
from lbl.plm import PlmOptions
from lbl.sprt import SprtThresholds, hit_increment, initial_llr

__all__ = [
    "EVIDENCE_COLUMNS",
    "Alignment",
    "DriveMap",
    "FleetConfig",
    "FleetResult",
    "FusedRows",
    "Reduce",
    "align_drive_maps",
    "confirm_time_s",
    "consensus_sigma",
    "fuse_drive_maps",
    "fuse_pair",
    "fuse_tree",
    "fuse_trees",
]


@dataclass(frozen=True)
class FleetConfig:
    """Settings of the fusion of drive maps.

    Attributes:
        pass_p_d: probability that a real landmark in view on a drive is in that drive's map
            (a drive map's recall: 0.85–0.95 for poles and dashes on the battery's worlds).
        pass_beta: probability that a false landmark of one drive map is in another drive's
            map at the same place (a ghost that outlives a drive: rare).
        align: estimate and remove a rigid offset per drive.
        align_radius_m: landmarks of two drives closer than this may be one landmark when the
            offsets are estimated, metres: above a GNSS-placed drive's error (1–3 m), below
            half the shortest dash period (town dashes 3 m / gap 6 m: 9 m).
        align_rounds: rounds of estimating every drive's offset against the others.
        align_window_s: also fit a translation per window of this length along each drive
            (its knots half a window apart), seconds; 0: one rigid motion per drive. For maps
            placed by GNSS, whose error wanders over tens of seconds.
        huber_m: residual beyond which a pair's weight falls off (Huber), metres.
        min_pairs: fewer pairs than this leave a drive's offset at zero.
    """

    pass_p_d: float = 0.9
    pass_beta: float = 0.1
    align: bool = True
    align_radius_m: float = 4.0
    align_rounds: int = 3
    align_window_s: float = 0.0
    huber_m: float = 0.3
    min_pairs: int = 8

    def __post_init__(self) -> None:
        if not 0.0 < self.pass_beta < self.pass_p_d < 1.0:
            raise InputError(
                f"fleet: need 0 < pass_beta ({self.pass_beta}) < pass_p_d ({self.pass_p_d}) < 1"
            )
        if not (self.align_radius_m > 0 and self.huber_m > 0 and self.align_rounds >= 1):
            raise InputError("fleet: align_radius_m and huber_m must be > 0, align_rounds ≥ 1")

    @classmethod
    def for_motion(cls, source: MotionSource) -> FleetConfig:
        """The defaults for drive maps placed by ``source``: with GNSS, a translation per
        window of the GNSS error's correlation time (:attr:`lbl.plm.PlmOptions.gnss_tau_s`,
        within which the error hardly changes); with the reference, one rigid motion."""
        gnss = source is MotionSource.GNSS
        return cls(align_window_s=PlmOptions().gnss_tau_s if gnss else 0.0)

    @property
    def hit(self) -> float:
        """LLR increment of a drive that mapped the landmark."""
        return math.log(self.pass_p_d / self.pass_beta)

    @property
    def miss(self) -> float:
        """LLR increment of a drive that had it in view and did not map it."""
        return math.log((1.0 - self.pass_p_d) / (1.0 - self.pass_beta))


@dataclass(frozen=True, eq=False)
class DriveMap:
    """One drive's map and the trajectory it was placed with, in the fleet's ENU frame.

    Attributes:
        drive_id: the drive's id.
        map: its map (ENU of the fleet's frame).
        trajectory: the global poses that placed it (same frame).
    """

    drive_id: str
    map: LandmarkMap
    trajectory: MotionBuffer


@dataclass(frozen=True, eq=False)
class FleetResult:
    """A fused map and how it was made.

    Attributes:
        map: the fused map; every table carries :data:`EVIDENCE_COLUMNS` in ``extra``.
        alignments: the motion applied to each drive map.
        pairs: (D,) pairs the drive's offset was fitted to.
        placement_sigma_m: (D,) per-axis σ added to each drive's landmarks, metres.
        counts: landmarks per kind: ``"drives"`` (all drive maps together), ``"fused"``,
            ``"kept"`` (after the pass-level SPRT).
    """

    map: LandmarkMap
    alignments: tuple[Alignment, ...]
    pairs: IntArray
    placement_sigma_m: FloatArray
    counts: dict[str, dict[str, int]]


# --- alignment -------------------------------------------------------------------------------


@dataclass(frozen=True)
class Alignment:
    """The motion that brings one drive map onto the others: a rotation ``yaw_rad`` about
    ``centre`` and a translation that may vary along the drive (linear between ``knots_ns``;
    one knot: rigid).

    Attributes:
        centre: (2,) the drive map's landmark centroid, metres ENU.
        yaw_rad: rotation about ``centre``.
        knots_ns: (K,) stamps of the translation's knots (drive clock).
        shift_m: (K, 2) the translation at each knot, metres.
    """

    centre: FloatArray
    yaw_rad: float
    knots_ns: IntArray
    shift_m: FloatArray

    def apply(self, xy: FloatArray, t_ns: IntArray) -> FloatArray:
        """(N, 2) points seen at ``t_ns`` (N,) moved."""
        c, s = math.cos(self.yaw_rad), math.sin(self.yaw_rad)
        d = xy - self.centre
        turned = np.column_stack([c * d[:, 0] - s * d[:, 1], s * d[:, 0] + c * d[:, 1]])
        return np.asarray(turned + self.centre + self.shift_at(t_ns), dtype=np.float64)

    def shift_at(self, t_ns: IntArray) -> FloatArray:
        """(N, 2) the translation at ``t_ns``, metres."""
        t = np.asarray(t_ns, dtype=np.float64)
        k = self.knots_ns.astype(np.float64)
        return np.column_stack([np.interp(t, k, self.shift_m[:, j]) for j in range(2)])

    @property
    def mean_shift_m(self) -> FloatArray:
        """(2,) the translation averaged over the knots, metres."""
        return np.asarray(self.shift_m.mean(axis=0), dtype=np.float64)


@dataclass(frozen=True)
class _Features:
    """A drive map's alignment features (pole points, dash midpoints) with their stamps."""

    xy: dict[Kind, FloatArray]
    t_ns: dict[Kind, IntArray]

    @classmethod
    def of(cls, m: LandmarkMap) -> _Features:
        kinds = (Kind.PO, Kind.DL)
        return cls({k: m[k].anchor for k in kinds}, {k: m[k].timestamp_ns for k in kinds})

    def moved(self, a: Alignment) -> dict[Kind, FloatArray]:
        return {k: a.apply(v, self.t_ns[k]) for k, v in self.xy.items()}

    @property
    def centroid(self) -> FloatArray:
        pts = np.concatenate(list(self.xy.values()))
        return np.asarray(pts.mean(axis=0) if pts.shape[0] else np.zeros(2), dtype=np.float64)


@dataclass(frozen=True)
class _Pairs:
    """A drive's landmarks paired with the nearest landmark of the same kind of every other
    drive within the radius (each other drive at most once per landmark).

    Attributes:
        src: (P, 2) the drive's landmark of each pair; ``t_ns`` (P,) its stamp.
        dst: (P, 2) the other drive's landmark.
        row: (P,) which of the drive's landmarks (an index into its own list).
    """

    src: FloatArray
    dst: FloatArray
    t_ns: IntArray
    row: IntArray

    def targets(self) -> tuple[FloatArray, FloatArray, IntArray, FloatArray]:
        """Per paired landmark: its position, the mean of the other drives' (the others'
        consensus), its stamp and how many drives that mean rests on."""
        rows, inv, count = np.unique(self.row, return_inverse=True, return_counts=True)
        mean = np.column_stack([np.bincount(inv, weights=self.dst[:, j]) for j in range(2)])
        first = np.zeros(rows.size, dtype=np.int64)
        first[inv[::-1]] = np.arange(inv.size)[::-1]
        return self.src[first], mean / count[:, None], self.t_ns[first], count.astype(float)


def _all_pairs(
    moved: list[dict[Kind, FloatArray]], feats: list[_Features], radius: float
) -> list[_Pairs]:
    """:class:`_Pairs` of every drive, from one k-d tree per kind over all drives' landmarks:
    linear in the drives, where fitting every pair of drives would grow with their square."""
    n = len(moved)
    parts: list[list[tuple[FloatArray, FloatArray, IntArray, IntArray]]] = [[] for _ in range(n)]
    offset = np.zeros(n, dtype=np.int64)
    for kind in feats[0].xy:
        pts = [m[kind] for m in moved]
        sizes = np.array([p.shape[0] for p in pts])
        if sizes.sum() == 0:
            continue
        allpts = np.concatenate(pts)
        label = np.repeat(np.arange(n), sizes)
        tree = cKDTree(allpts)
        k = int(min(allpts.shape[0], 2 * n + 4))
        for i in range(n):
            if sizes[i] == 0:
                continue
            d, j = tree.query(pts[i], k=k, distance_upper_bound=radius)
            d, j = d.reshape(sizes[i], k), j.reshape(sizes[i], k)
            ok = np.isfinite(d)
            lab = np.where(ok, label[np.minimum(j, allpts.shape[0] - 1)], i)
            r, c = np.nonzero(ok & (lab != i))
            key = r * n + lab[r, c]  # the nearest of each other drive: the first of its key
            _, first = np.unique(key, return_index=True)
            r, c = r[first], c[first]
            parts[i].append((pts[i][r], allpts[j[r, c]], feats[i].t_ns[kind][r], r + offset[i]))
            offset[i] += sizes[i]
    out = []
    for pi in parts:
        if not pi:
            out.append(_Pairs(np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, np.int64),
                              np.zeros(0, np.int64)))  # fmt: skip
            continue
        src, dst, t, row = (np.concatenate(x) for x in zip(*pi, strict=True))
        out.append(_Pairs(src, dst, t, row))
    return out


def _huber_weights(r: FloatArray, huber: float) -> FloatArray:
    return np.asarray(np.where(r <= huber, 1.0, huber / np.maximum(r, 1e-12)), dtype=np.float64)


def _rigid_fit(
    src: FloatArray,
    dst: FloatArray,
    centre: FloatArray,
    huber: float,
    weights: FloatArray | None = None,
) -> FloatArray:
    """(dx, dy, dψ) moving ``src`` onto ``dst`` (rotation about ``centre``), robustly:
    weighted Kabsch with Huber weights (times ``weights``), re-weighted a few times."""
    base = np.ones(src.shape[0]) if weights is None else weights
    w = base.copy()
    off = np.zeros(3)
    for _ in range(8):
        p, q = src - centre, dst - centre
        pm, qm = np.average(p, axis=0, weights=w), np.average(q, axis=0, weights=w)
        pc, qc = p - pm, q - qm
        num = np.sum(w * (pc[:, 0] * qc[:, 1] - pc[:, 1] * qc[:, 0]))
        den = np.sum(w * (pc[:, 0] * qc[:, 0] + pc[:, 1] * qc[:, 1]))
        psi = math.atan2(num, den) if den > 0 else 0.0
        c, s = math.cos(psi), math.sin(psi)
        t = qm - np.array([c * pm[0] - s * pm[1], s * pm[0] + c * pm[1]])
        off = np.array([t[0], t[1], psi])
        moved = np.column_stack([c * p[:, 0] - s * p[:, 1], s * p[:, 0] + c * p[:, 1]]) + t
        w = base * _huber_weights(np.hypot(*(moved - q).T), huber)
    return off


def _shift_fit(d: FloatArray, huber: float, weights: FloatArray | None = None) -> FloatArray:
    """(2,) the robust mean of the differences ``d`` (P, 2): Huber (times ``weights``),
    re-weighted."""
    base = np.ones(d.shape[0]) if weights is None else weights
    m = np.median(d, axis=0)
    for _ in range(8):
        w = base * _huber_weights(np.hypot(*(d - m).T), huber)
        m = np.average(d, axis=0, weights=w)
    return np.asarray(m, dtype=np.float64)


def _knots(m: DriveMap, window_s: float) -> IntArray:
    """Knot stamps every half window over the drive (one knot: no window)."""
    start, end = m.trajectory.start_ns, m.trajectory.end_ns
    if window_s <= 0 or end - start <= window_s * 1e9:
        return np.array([start], dtype=np.int64)
    return np.arange(start, end + 1, max(round(window_s * 0.5e9), 1), dtype=np.int64)


def align_drive_maps(
    maps: Sequence[DriveMap], config: FleetConfig
) -> tuple[list[Alignment], IntArray, FloatArray]:
    """The motions that bring the drive maps onto one another (module docstring, step 1).

    First a rigid motion per drive, then (``align_window_s`` > 0) a translation per window of
    the drive, the slow part of a GNSS error. Each round fits every drive to each other drive
    and moves it (n − 1)/n of the way to their mean (weighted by the pairs) — the step that
    takes n drives of one landmark to their mean — so that the drives together, not the
    first one, say where the map is.

    Returns:
        The alignment of every drive, (D,) the pairs it was fitted to, and (D,) the per-axis σ
        of its aligned pairs (robust, MAD; each pair's difference shared by its two drives),
        metres.
    """
    n = len(maps)
    feats = [_Features.of(m.map) for m in maps]
    al = [Alignment(f.centroid, 0.0, np.array([m.trajectory.start_ns]), np.zeros((1, 2)))
          for f, m in zip(feats, maps, strict=True)]  # fmt: skip
    pairs = np.zeros(n, dtype=np.int64)
    if n < 2 or not config.align:
        return al, pairs, np.zeros(n)
    for _ in range(config.align_rounds):
        al, pairs = _rigid_round(feats, al, config)
    if config.align_window_s > 0:
        knots = [_knots(m, config.align_window_s) for m in maps]
        al = [replace(a, knots_ns=k, shift_m=np.repeat(a.shift_m[:1], k.size, axis=0))
              for a, k in zip(al, knots, strict=True)]  # fmt: skip
        for _ in range(config.align_rounds):
            al = _window_round(feats, al, config)
    return al, pairs, _placement_sigma(feats, al, config)


def _rigid_round(
    feats: list[_Features], al: list[Alignment], config: FleetConfig
) -> tuple[list[Alignment], IntArray]:
    """One round of rigid fits: every drive to the mean of the other drives' landmarks paired
    with its own (weighted by how many drives each mean rests on), moved (n − 1)/n of the way;
    and the pairs of every drive."""
    n = len(feats)
    moved = [f.moved(a) for f, a in zip(feats, al, strict=True)]
    found = _all_pairs(moved, feats, config.align_radius_m)
    new, pairs = [], np.array([p.row.size for p in found], dtype=np.int64)
    for a, p in zip(al, found, strict=True):
        src, target, _, count = p.targets()
        if src.shape[0] < config.min_pairs:
            new.append(a)
            continue
        d = _rigid_fit(src, target, a.centre + a.mean_shift_m, config.huber_m, count)
        d *= (n - 1) / n
        new.append(replace(a, yaw_rad=a.yaw_rad + d[2], shift_m=a.shift_m + d[:2]))
    return new, pairs


def _window_round(
    feats: list[_Features], al: list[Alignment], config: FleetConfig
) -> list[Alignment]:
    """One round of per-window translations, as :func:`_rigid_round` (the paired landmarks
    within half a window of each knot)."""
    n = len(feats)
    moved = [f.moved(a) for f, a in zip(feats, al, strict=True)]
    new = []
    for a, p in zip(al, _all_pairs(moved, feats, config.align_radius_m), strict=True):
        src, target, t, count = p.targets()
        corr = _knot_shifts(a, target - src, t, config, count)
        new.append(replace(a, shift_m=a.shift_m + corr * (n - 1) / n))
    return new


def _knot_shifts(
    a: Alignment,
    diff: FloatArray,
    t_ns: IntArray,
    config: FleetConfig,
    weights: FloatArray | None = None,
) -> FloatArray:
    """(K, 2) the robust mean of the pairs' differences ``diff`` (P, 2; stamps ``t_ns``)
    within half a window of each of ``a``'s knots (0 where fewer than ``min_pairs``)."""
    corr = np.zeros_like(a.shift_m)
    near = np.abs(t_ns[None, :] - a.knots_ns[:, None]) <= config.align_window_s * 0.5e9  # (K, P)
    for k in np.flatnonzero(near.sum(axis=1) >= config.min_pairs):
        m = near[k]
        w = None if weights is None else weights[m]
        corr[k] = _shift_fit(diff[m], config.huber_m, w)
    return corr


def _placement_sigma(
    feats: list[_Features], al: list[Alignment], config: FleetConfig
) -> FloatArray:
    """(D,) per-axis σ of every drive's aligned pairs with the other drives (MAD about the
    median, each other drive's nearest landmark on its own — the nearest of all of them would
    be the closest of several errors, not one), metres; each pair's difference is shared by its
    two drives (÷ √2)."""
    moved = [f.moved(a) for f, a in zip(feats, al, strict=True)]
    sigma = np.zeros(len(feats))
    for i, p in enumerate(_all_pairs(moved, feats, config.align_radius_m)):
        if p.row.size >= config.min_pairs:
            sigma[i] = _mad_sigma(p.src - p.dst) / math.sqrt(2.0)
    return sigma


def consensus_sigma(alignments: Sequence[Alignment]) -> float:
    """The per-axis σ of where the drives together put the map, metres: the alignment takes
    every drive to the mean of all, so what is left of their placement errors is that mean's,
    common to every landmark of the fused map and in none of the per-drive covariances (the
    fused map's ``registration_sigma_m``) —
    the spread of the drives' shifts (each a drive's error against the mean, over its knots;
    n − 1 degrees of freedom, as the mean is estimated from them) over √n. GNSS-placed drives
    of 1.5 m leave twenty of them 0.2–0.3 m off together; drives placed by the reference,
    millimetres. One drive: 0 (its own covariances say it)."""
    n = len(alignments)
    if n < 2:
        return 0.0
    var = float(np.mean([np.mean(np.square(a.shift_m)) for a in alignments])) * n / (n - 1)
    return math.sqrt(var / n)


def _mad_sigma(diff: FloatArray) -> float:
    """The per-axis σ of differences (P, 2), robustly: 1.4826 × the median absolute deviation
    about the median, averaged over the two axes, metres."""
    mad = np.median(np.abs(diff - np.median(diff, axis=0)), axis=0)
    return float(np.mean(1.4826 * mad))


def _moved_table(t: LandmarkTable, a: Alignment, sigma: float) -> LandmarkTable:
    """A drive's table after its alignment (each row at its stamp), with its placement σ
    added to every covariance."""
    cov = rotate_cov(t.cov, a.yaw_rad) + sigma**2 * np.eye(2)
    return t.with_vertices(a.apply(t.xy, np.repeat(t.timestamp_ns, t.counts)), cov)


def _moved_trajectory(m: MotionBuffer, a: Alignment) -> MotionBuffer:
    poses = m.poses.copy()
    poses[:, :2] = a.apply(poses[:, :2], m.t_ns)
    poses[:, 2] = poses[:, 2] + a.yaw_rad
    return MotionBuffer(m.t_ns, poses, m.frame)


# --- fusion and evidence ---------------------------------------------------------------------


def fuse_drive_maps(
    maps: Sequence[DriveMap],
    vehicle: VehicleConfig,
    config: FleetConfig | None = None,
    *,
    metadata: MapMetadata | None = None,
    reduce: Reduce | None = None,
) -> FleetResult:
    """One map from several drive maps (module docstring).

    Args:
        maps: the drive maps, each with the trajectory that placed it, all in one ENU frame.
        vehicle: the sensors (FOVs, observed kinds), the association gate, the MML settings
            and the SPRT thresholds (the pass-level SPRT deletes at B).
        config: the fusion's settings.
        metadata: the fused map's metadata (default: the first map's, with a new source).
        reduce: what fuses the aligned drive tables of every kind into one each
            (:func:`fuse_trees`, the default, here; a task scheduler may run the same pairwise
            fusions elsewhere — ``lbl map --workers`` on Dask — as long as it pairs them
            alike: the result is then the same to the bit).

    Returns:
        The fused map with its evidence columns, and the alignment.

    Raises:
        InputError: no drive map.
    """
    cfg = config or FleetConfig()
    if not maps:
        raise InputError("fleet: no drive map to fuse")
    alignments, pairs, sigma = align_drive_maps(maps, cfg)
    trajectories = [
        _moved_trajectory(m.trajectory, a) for m, a in zip(maps, alignments, strict=True)
    ]
    thresholds = SprtThresholds.from_config(vehicle.sprt)
    out: dict[Kind, LandmarkTable] = {}
    counts: dict[str, dict[str, int]] = {"drives": {}, "fused": {}, "kept": {}}
    leaves = [
        [
            FusedRows.leaf(_moved_table(m.map[k], alignments[i], sigma[i]), i, len(maps))
            for i, m in enumerate(maps)
        ]
        for k in Kind
    ]
    roots = (reduce or fuse_trees)(leaves, vehicle)
    shared = consensus_sigma(alignments)
    for k, fused in zip(Kind, roots, strict=True):
        evidence = _evidence(fused, trajectories=trajectories, vehicle=vehicle, cfg=cfg)
        keep = evidence["pass_belief"] > thresholds.delete
        counts["drives"][k.value] = sum(len(m.map[k]) for m in maps)
        counts["fused"][k.value] = len(fused.table)
        counts["kept"][k.value] = int(keep.sum())
        kept = replace(fused.table, extra=evidence, level=Level.MAP).take(keep)
        out[k] = kept.with_columns(ids=np.arange(1, len(kept) + 1, dtype=np.int64))
    meta = metadata or replace(
        maps[0].map.metadata,
        source=f"lbl map of {len(maps)} drives: " + ", ".join(m.drive_id for m in maps),
        created_utc=max(m.map.metadata.created_utc for m in maps),
    )
    meta = replace(meta, registration_sigma_m=shared)
    return FleetResult(LandmarkMap(out, meta), tuple(alignments), pairs, sigma, counts)


@dataclass(frozen=True, eq=False)
class FusedRows:
    """Landmarks of one kind fused from some of the drives, with what each row rests on.

    Attributes:
        table: the landmarks.
        seen: (N, D) which drives' maps each row fuses.
        first_ns, last_ns: (N,) the first and last stamp among them.
    """

    table: LandmarkTable
    seen: NDArray[np.bool_]
    first_ns: IntArray
    last_ns: IntArray

    @classmethod
    def leaf(cls, table: LandmarkTable, drive: int, drives: int) -> FusedRows:
        seen = np.zeros((len(table), drives), dtype=bool)
        seen[:, drive] = True
        return cls(table, seen, table.timestamp_ns.copy(), table.timestamp_ns.copy())


#: Fuses the leaves of every kind (a list per kind) into one root per kind (:func:`fuse_trees`).
Reduce = Callable[[list[list[FusedRows]], VehicleConfig], list[FusedRows]]


def fuse_trees(leaves: list[list[FusedRows]], vehicle: VehicleConfig) -> list[FusedRows]:
    """The root of :func:`fuse_tree` for the leaves of every kind, in this process."""
    return [fuse_tree(nodes, vehicle) for nodes in leaves]


def fuse_tree(nodes: list[FusedRows], vehicle: VehicleConfig) -> FusedRows:
    """The drive maps fused as a balanced tree of pairwise fusions: each fusion meets a
    landmark at most twice (once from each side), where fusing all drives at once would pair
    every copy with every other one. Information-weighted means compose, so the tree gives the
    batch result up to the order of ties."""
    while len(nodes) > 1:
        nodes = [
            fuse_pair(nodes[i], nodes[i + 1], vehicle) if i + 1 < len(nodes) else nodes[i]
            for i in range(0, len(nodes), 2)
        ]
    return nodes[0]


def fuse_pair(a: FusedRows, b: FusedRows, vehicle: VehicleConfig) -> FusedRows:
    """One pairwise fusion of the tree: the rows of ``a`` and ``b`` under the gates of one
    drive's map management (module docstring, 3.)."""
    table = LandmarkTable.concat([a.table, b.table])
    seen = np.concatenate([a.seen, b.seen])
    first, last = np.concatenate([a.first_ns, b.first_ns]), np.concatenate([a.last_ns, b.last_ns])
    return _fuse_rows(table, seen, first, last, vehicle)[0]


def _fuse_rows(
    table: LandmarkTable,
    seen: NDArray[np.bool_],
    first: IntArray,
    last: IntArray,
    vehicle: VehicleConfig,
) -> tuple[FusedRows, list[IntArray]]:
    """The rows of ``table`` (each with the drives it rests on and its first and last stamp)
    fused with the map management's gates (PO, DL: revisits; PL: the fragment merge), and for
    each fused row the input rows in it."""
    if table.kind is Kind.PL:
        tfm = vehicle.tfm
        fused, groups = merge_polylines_grouped(table, tfm.pl_merge, tfm.rdp_tolerance_m)
    else:
        fused, groups = merge_revisits(table, vehicle.association)
    out = FusedRows(
        fused,
        np.array([seen[g].any(axis=0) for g in groups], dtype=bool).reshape(-1, seen.shape[1]),
        np.array([first[g].min() for g in groups], dtype=np.int64),
        np.array([last[g].max() for g in groups], dtype=np.int64),
    )
    return out, groups


def _in_view(
    table: LandmarkTable, trajectories: Sequence[MotionBuffer], vehicle: VehicleConfig
) -> NDArray[np.bool_]:
    """(N, D) whether each landmark was in view on each drive: inside a sensor's FOV that
    observes its kind for at least the time that sensor needs to map it
    (:func:`confirm_time_s`). A pass that short cannot have mapped it, and its not mapping it
    is no miss; the front and rear fisheyes' 6 m deep views hold a marking 0.4 s at 50 km/h,
    so a fixed second (the single drive's pass check) counted no pass of theirs at all, and a
    ghost line of one drive stayed for ever."""
    out = np.zeros((len(table), len(trajectories)), dtype=bool)
    sensors = [s for s in vehicle.enabled_sensors if table.kind in s.kinds]
    if not len(table) or not sensors:
        return out
    gap = vehicle.tfm.pass_check.visit_gap_s
    for sensor in sensors:
        need = confirm_time_s(sensor, table.kind, vehicle)
        if not math.isfinite(need):
            continue
        step = min(VIEW_STEP_S, need)
        for j, traj in enumerate(trajectories):
            # a visit of k samples lasts (k − 1)·step: k samples, k·step ≥ need
            v = fov_visits(table.anchor, traj, [sensor.fov_vrf], step_s=step, gap_s=gap,
                           min_in_fov_s=max(need - step, 0.0))  # fmt: skip
            out[:, j] |= v.count() > 0
    return out


#: Sampling interval of the trajectories for :func:`_in_view`, seconds (at most).
VIEW_STEP_S = 0.2


def confirm_time_s(sensor: SensorConfig, kind: Kind, vehicle: VehicleConfig) -> float:
    """The shortest time in ``sensor``'s FOV in which it confirms a landmark of ``kind``,
    seconds: the hits from ln L0 to the confirmation threshold A at the best likelihood (a
    residual of 0), at the sensor's cycle rate, over its P_D. Infinite if a hit adds nothing.
    """
    p = sensor.kinds[kind].sprt
    hit = float(hit_increment(0.0, p.p_d, p.beta_fa, vehicle.association.gamma))
    if hit <= 0.0:
        return math.inf
    rise = SprtThresholds.from_config(vehicle.sprt).confirm - initial_llr(p, vehicle.sprt)
    hits = max(1, math.ceil(rise / hit))
    return hits / (sensor.rate_hz * p.p_d)


def _evidence(
    fused: FusedRows,
    *,
    trajectories: list[MotionBuffer],
    vehicle: VehicleConfig,
    cfg: FleetConfig,
) -> dict[str, np.ndarray]:
    """The evidence columns of the fused rows (module docstring, step 4)."""
    seen = fused.seen
    in_view = _in_view(fused.table, trajectories, vehicle) | seen
    hits = seen.sum(axis=1)
    misses = (in_view & ~seen).sum(axis=1)
    return {
        "drives_in_view": in_view.sum(axis=1).astype(np.int64),
        "drives_seen": hits.astype(np.int64),
        "first_seen_ns": fused.first_ns,
        "last_seen_ns": fused.last_ns,
        "pass_belief": (hits * cfg.hit + misses * cfg.miss).astype(np.float64),
    }
