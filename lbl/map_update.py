"""Map updates ([fleet], ``lbl update``): an existing map brought up to date by new drives.

The map stays the frame: every new drive map is aligned to it (the rigid motion, and with GNSS
placement the translation along the drive, of :mod:`lbl.fleet`, here fitted to the map itself,
which does not move), the new drive maps are fused among themselves (the tree of
:func:`lbl.fleet.fuse_drive_maps`) and then with the map under the same gates. Per landmark:

* **kept** — in the map and seen again, or not in view: its id stays, its position becomes the
  information-weighted mean of the map's and the new drives', its evidence grows (drives in
  view and seen, last seen, the pass-level SPRT belief of docs/fleet.md, capped at the SPRT's
  cap so that a long history can still fall);
* **removed** — a landmark of the map that the new drives passed without seeing it: a change,
  so not the SPRT's "is it real" (a long history would outvote any number of misses) but a
  change detector, Page's CUSUM over the passes with the landmark's own pass rate p (its
  history, seen / in view, with P_pass as a prior of two passes, and never above P_pass) — a
  miss adds ln((1 − β_pass)/(1 − p)), a hit subtracts ln(p/β_pass), the sum never falls below
  0 — removed once it reaches −B (4.6: three misses in a row for a landmark every pass mapped,
  seven for one mapped on a pass of three);
* **added** — in the new drives only, once its pass belief reaches the SPRT's confirmation
  threshold A (three drives of three; a new id above the map's);
* **moved** — a removed landmark and an added one of the same kind and subtype within
  ``move_radius_m``: one landmark, moved; it keeps its id and takes the new position. So is a
  landmark of the map that the new drives had in view and never saw, with an added one that
  near: it moved before its misses made a removal (one mapped on one pass of three needs
  seven), and is not left standing beside its new place.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree

from lbl.config import VehicleConfig
from lbl.errors import InputError
from lbl.fleet import (
    Alignment,
    DriveMap,
    FleetConfig,
    FusedRows,
    _Features,
    _fuse_rows,
    _in_view,
    _knot_shifts,
    _knots,
    _mad_sigma,
    _moved_table,
    _moved_trajectory,
    _rigid_fit,
    fuse_tree,
)
from lbl.frames import FloatArray
from lbl.landmarks import Kind, LandmarkMap, LandmarkTable, Level
from lbl.motion import MotionBuffer
from lbl.sprt import SprtThresholds

__all__ = ["CHANGE_KINDS", "MapChangeRecord", "UpdateConfig", "UpdateResult", "update_map"]

#: Weight, in passes, of ``P_pass`` as the prior of a landmark's own pass rate.
PRIOR_PASSES = 2.0

#: The change of every landmark an update reports.
CHANGE_KINDS = ("kept", "removed", "added", "moved")


@dataclass(frozen=True)
class UpdateConfig:
    """Settings of a map update (those of the alignment and the passes: ``fleet``).

    Attributes:
        fleet: alignment and pass rates (:class:`lbl.fleet.FleetConfig`).
        move_radius_m: a removed and an added landmark closer than this are one that moved,
            metres (a repainted marking, a moved sign: a metre or two).
    """

    fleet: FleetConfig = field(default_factory=FleetConfig)
    move_radius_m: float = 3.0


@dataclass(frozen=True)
class MapChangeRecord:
    """One landmark's fate in an update.

    Attributes:
        change: one of :data:`CHANGE_KINDS`.
        kind: its kind.
        id: its id (the map's; a new one for an added landmark; the old one for a removed).
        x_m, y_m: its anchor now (removed: where it was), ENU metres.
        old_x_m, old_y_m: its anchor in the map before (NaN for an added landmark).
        drives_in_view, drives_seen: of the new drives.
        last_seen_ns: its last sighting (−1: never in the new drives).
        pass_belief: its pass-level belief after the update.
        change_score: the CUSUM of "it is gone" after the update.
    """

    change: str
    kind: Kind
    id: int
    x_m: float
    y_m: float
    old_x_m: float
    old_y_m: float
    drives_in_view: int
    drives_seen: int
    last_seen_ns: int
    pass_belief: float
    change_score: float


@dataclass(frozen=True, eq=False)
class UpdateResult:
    """An updated map and what changed.

    Attributes:
        map: the map after the update (kept, moved and added landmarks, with their evidence and
            ``change_score``).
        changes: every landmark of the map before and every added one.
        alignments: the motion applied to each new drive map.
        trajectories: the new drives' poses after it (ENU of the map), for a report.
    """

    map: LandmarkMap
    changes: tuple[MapChangeRecord, ...]
    alignments: tuple[Alignment, ...]
    trajectories: tuple[MotionBuffer, ...] = ()

    def counts(self) -> dict[str, int]:
        """How many landmarks had each change."""
        return {c: sum(1 for r in self.changes if r.change == c) for c in CHANGE_KINDS}


def _align_to(ref: _Features, drive: DriveMap, config: FleetConfig) -> tuple[Alignment, float]:
    """The motion that brings a drive map onto a fixed map (rigid, then per knot), and the
    per-axis σ of what is left between its landmarks and the map's (MAD), metres."""
    f = _Features.of(drive.map)
    a = Alignment(f.centroid, 0.0, np.array([drive.trajectory.start_ns]), np.zeros((1, 2)))
    trees = {k: cKDTree(v) for k, v in ref.xy.items() if v.shape[0]}

    def pairs(al: Alignment) -> tuple[FloatArray, FloatArray, np.ndarray]:
        src, dst, t = [], [], []
        for k, pts in f.moved(al).items():
            if k not in trees or pts.shape[0] == 0:
                continue
            d, j = trees[k].query(pts, distance_upper_bound=config.align_radius_m)
            ok = np.isfinite(d)
            src.append(pts[ok])
            dst.append(ref.xy[k][j[ok]])
            t.append(f.t_ns[k][ok])
        if not src:
            return np.zeros((0, 2)), np.zeros((0, 2)), np.zeros(0, dtype=np.int64)
        return np.concatenate(src), np.concatenate(dst), np.concatenate(t)

    for _ in range(config.align_rounds):
        src, dst, _t = pairs(a)
        if src.shape[0] < config.min_pairs:
            break
        d = _rigid_fit(src, dst, a.centre + a.mean_shift_m, config.huber_m)
        a = replace(a, yaw_rad=a.yaw_rad + d[2], shift_m=a.shift_m + d[:2])
    if config.align_window_s > 0:
        k = _knots(drive, config.align_window_s)
        a = replace(a, knots_ns=k, shift_m=np.repeat(a.shift_m[:1], k.size, axis=0))
        for _ in range(config.align_rounds):
            src, dst, t = pairs(a)
            a = replace(a, shift_m=a.shift_m + _knot_shifts(a, dst - src, t, config))
    src, dst, _t = pairs(a)
    return a, (_mad_sigma(src - dst) if src.shape[0] >= config.min_pairs else 0.0)


def _history(old: LandmarkTable, cfg: FleetConfig) -> dict[str, np.ndarray]:
    """The map's own evidence (a map of one drive: seen once, in view once)."""
    n, ex = len(old), old.extra
    defaults: dict[str, tuple[Any, type]] = {
        "drives_in_view": (1, np.int64),
        "drives_seen": (1, np.int64),
        "first_seen_ns": (old.timestamp_ns, np.int64),
        "last_seen_ns": (old.timestamp_ns, np.int64),
        "pass_belief": (cfg.hit, np.float64),
        "change_score": (0.0, np.float64),
    }
    return {
        name: np.array(np.broadcast_to(ex.get(name, default), (n,)), dtype=dtype)
        for name, (default, dtype) in defaults.items()
    }


def update_map(
    lmap: LandmarkMap,
    drives: Sequence[DriveMap],
    vehicle: VehicleConfig,
    config: UpdateConfig | None = None,
) -> UpdateResult:
    """A map updated by new drives (module docstring).

    Args:
        lmap: the map (in the ENU frame of its metadata, which the drive maps share).
        drives: the new drives' maps with the trajectories that placed them.
        vehicle: sensors (FOVs), association gates, MML settings, SPRT thresholds and cap.
        config: the update's settings.

    Returns:
        The updated map and every landmark's change.

    Raises:
        InputError: no drive.
    """
    cfg = config or UpdateConfig()
    fc = cfg.fleet
    if not drives:
        raise InputError("update: no drive to update the map with")
    ref = _Features.of(lmap)
    fits = [_align_to(ref, d, fc) for d in drives]
    alignments = [a for a, _ in fits]
    trajectories = [
        _moved_trajectory(d.trajectory, a) for d, a in zip(drives, alignments, strict=True)
    ]
    thr = SprtThresholds.from_config(vehicle.sprt)
    tables: dict[Kind, LandmarkTable] = {}
    changes: list[MapChangeRecord] = []
    for kind in Kind:
        leaves = [FusedRows.leaf(_moved_table(d.map[kind], a, sigma), i, len(drives))
                  for i, (d, (a, sigma)) in enumerate(zip(drives, fits, strict=True))]  # fmt: skip
        new = fuse_tree(leaves, vehicle)
        table, recs = _update_kind(
            lmap[kind], new, trajectories=trajectories, vehicle=vehicle, cfg=cfg, thr=thr
        )
        tables[kind] = table
        changes += recs
    meta = replace(
        lmap.metadata,
        source=f"{lmap.metadata.source} · updated by {len(drives)} drive(s): "
        + ", ".join(d.drive_id for d in drives),
        created_utc=max([lmap.metadata.created_utc, *(d.map.metadata.created_utc for d in drives)]),
    )
    return UpdateResult(
        LandmarkMap(tables, meta), tuple(changes), tuple(alignments), tuple(trajectories)
    )


def _update_kind(
    old: LandmarkTable,
    new: FusedRows,
    *,
    trajectories: list[MotionBuffer],
    vehicle: VehicleConfig,
    cfg: UpdateConfig,
    thr: SprtThresholds,
) -> tuple[LandmarkTable, list[MapChangeRecord]]:
    """One kind: the map's landmarks and the new drives' fused ones matched, judged, moved."""
    hist = _history(old, cfg.fleet)
    both, old_of = _match(old, new, hist, vehicle)
    view = _in_view(both.table, trajectories, vehicle) | both.seen
    order = np.argsort([t.start_ns for t in trajectories], kind="stable")
    belief, score = _judge(both.seen, view, old_of, hist, order=order, fc=cfg.fleet, cap=thr.cap)
    is_old = old_of >= 0
    removed = is_old & (score >= -thr.delete)
    added = ~is_old & (belief >= thr.confirm)
    # a landmark of the map that no new drive saw though some had it in view may have moved
    # before its misses add up to a removal: a new one confirmed near it is that one, moved
    unseen = is_old & ~both.seen.any(axis=1) & view.any(axis=1)
    moved = _moves(both.table, np.flatnonzero(removed | unseen), np.flatnonzero(added), cfg)
    change = np.where(is_old, "kept", "candidate").astype(object)
    change[added], change[removed] = "added", "removed"
    keep = (is_old & ~removed) | added
    ids = np.where(is_old, old.ids[np.maximum(old_of, 0)], -1).astype(np.int64)
    old_anchor = np.full((len(both.table), 2), np.nan)
    old_anchor[is_old] = old.anchor[old_of[is_old]]
    for r_old, r_new in moved:  # the old id and history, the new place and sightings
        change[r_new], change[r_old] = "moved", "moved-from"
        keep[r_old] = False  # removed already, or one that was still believed there
        ids[r_new], old_anchor[r_new] = ids[r_old], old_anchor[r_old]
        belief[r_new], score[r_new] = max(belief[r_new], belief[r_old]), 0.0
        old_of[r_new] = old_of[r_old]
    next_id = int(old.ids.max()) + 1 if len(old) else 1
    fresh = np.flatnonzero((ids < 0) & keep)
    ids[fresh] = np.arange(next_id, next_id + fresh.size)
    prior = np.maximum(old_of, 0)
    has = old_of >= 0
    extra = {
        "drives_in_view": np.where(has, hist["drives_in_view"][prior], 0) + view.sum(axis=1),
        "drives_seen": np.where(has, hist["drives_seen"][prior], 0) + both.seen.sum(axis=1),
        "first_seen_ns": both.first_ns,
        "last_seen_ns": both.last_ns,
        "pass_belief": belief,
        "change_score": score,
    }
    table = replace(both.table, extra=extra, level=Level.MAP).with_columns(ids=ids)
    records = _records(table, change, old_anchor, view, both.seen)
    out = table.take(np.flatnonzero(keep))
    return out.take(np.argsort(out.ids, kind="stable")), records


def _match(
    old: LandmarkTable, new: FusedRows, hist: dict[str, np.ndarray], vehicle: VehicleConfig
) -> tuple[FusedRows, np.ndarray]:
    """The map's landmarks fused with the new drives' under the map management's gates, and
    (N,) the map row each fused row holds (−1: only new drives')."""
    n_old, d = len(old), new.seen.shape[1]
    both, groups = _fuse_rows(
        LandmarkTable.concat([old, new.table]),
        np.concatenate([np.zeros((n_old, d), dtype=bool), new.seen]),
        np.concatenate([hist["first_seen_ns"], new.first_ns]),
        np.concatenate([hist["last_seen_ns"], new.last_ns]),
        vehicle,
    )
    old_of = np.array([int(g[0]) if g[0] < n_old else -1 for g in groups], dtype=np.int64)
    return both, old_of


def _judge(
    seen: np.ndarray,
    view: np.ndarray,
    old_of: np.ndarray,
    hist: dict[str, np.ndarray],
    *,
    order: np.ndarray,
    fc: FleetConfig,
    cap: float,
) -> tuple[FloatArray, FloatArray]:
    """(N,) pass belief (capped) and (N,) change score (CUSUM of "gone", pass by pass in the
    drives' order) after the new drives."""
    prior = np.maximum(old_of, 0)
    has = old_of >= 0
    belief = np.where(has, hist["pass_belief"][prior], 0.0)
    score = np.where(has, hist["change_score"][prior], 0.0)
    # each landmark's own pass rate from its history, P_pass the prior of weight PRIOR_PASSES:
    # one at the edge of the sensors' reach, mapped on one pass of three, is not gone after
    # three misses; one mapped on every pass is
    seen_before = np.where(has, hist["drives_seen"][prior], 0)
    view_before = np.maximum(np.where(has, hist["drives_in_view"][prior], 0), seen_before)
    rate = (seen_before + PRIOR_PASSES * fc.pass_p_d) / (view_before + PRIOR_PASSES)
    rate = np.clip(rate, fc.pass_beta + 1e-3, fc.pass_p_d)  # never surer than P_pass
    gone_if_missed = np.log((1.0 - fc.pass_beta) / (1.0 - rate))
    there_if_seen = np.log(rate / fc.pass_beta)
    for j in order:
        step = np.where(seen[:, j], -there_if_seen, np.where(view[:, j], gone_if_missed, 0.0))
        score = np.maximum(0.0, score + step)
    hits, misses = seen.sum(axis=1), (view & ~seen).sum(axis=1)
    belief = np.minimum(belief + hits * fc.hit + misses * fc.miss, cap)
    return np.asarray(belief, dtype=np.float64), np.asarray(score, dtype=np.float64)


def _moves(
    table: LandmarkTable, removed: np.ndarray, added: np.ndarray, cfg: UpdateConfig
) -> list[tuple[int, int]]:
    """(removed row, added row) pairs of one subtype within ``move_radius_m``, one-to-one by
    least total distance."""
    if removed.size == 0 or added.size == 0:
        return []
    a, b = table.anchor[removed], table.anchor[added]
    dist = np.hypot(*(a[:, None, :] - b[None, :, :]).transpose(2, 0, 1))
    same = table.subtype[removed][:, None] == table.subtype[added][None, :]
    big = 1e9
    cost = np.where(same & (dist <= cfg.move_radius_m), dist, big)
    r, c = linear_sum_assignment(cost)
    return [(int(removed[i]), int(added[j])) for i, j in zip(r, c, strict=True) if cost[i, j] < big]


def _records(
    table: LandmarkTable,
    change: np.ndarray,
    old_anchor: FloatArray,
    view: np.ndarray,
    seen: np.ndarray,
) -> list[MapChangeRecord]:
    out = []
    ex = table.extra
    anchor = table.anchor
    for r in range(len(table)):
        c = str(change[r])
        if c in ("moved-from", "candidate"):
            continue  # reported with its new place; not (yet) confirmed
        last = int(ex["last_seen_ns"][r]) if seen[r].any() else -1
        out.append(
            MapChangeRecord(
                change=c,
                kind=table.kind,
                id=int(table.ids[r]),
                x_m=float(anchor[r, 0]),
                y_m=float(anchor[r, 1]),
                old_x_m=float(old_anchor[r, 0]),
                old_y_m=float(old_anchor[r, 1]),
                drives_in_view=int(view[r].sum()),
                drives_seen=int(seen[r].sum()),
                last_seen_ns=last,
                pass_belief=float(ex["pass_belief"][r]),
                change_score=float(ex["change_score"][r]),
            )
        )
    return out
