"""The Tracking & Fusion Model (spec §6): SML → TML → MML over one drive.

Tracks are kept in the fixed frame F of the motion buffer (OCCS when the motion comes from
ego-motion, ENU when mapping with the reference). Expressing a track in F and projecting it into
the current vehicle frame VRF_τ whenever it is needed is the same as moving every track by every
motion step (spec §2: p_τ = T_τ⁻¹ · T_{τ−1} · p_{τ−1}); the motion-step noise Q is added to every
track for the path travelled between the cycles.

Cycles are processed in measurement-time order (reception stamp − latency). For each cycle and
each kind its sensor observes: gating, the distance of the kind, greedy nearest-neighbour (or
optimal) association, the SPRT update of the tracks inside the sensor's FOV, the innovation of
the associated tracks, new tracks from unassociated measurements. Confirmed tracks go to the
MML when they leave the tracking horizon, are deleted, or the drive ends — with the values they
had at their highest LLR.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from lbl.association import optimal_assignment
from lbl.config import CovarianceMode, FovRule, GateType, SensorConfig, SprtParams, VehicleConfig
from lbl.distances import (
    PlDistances,
    PolylineSet,
    pl_distances_sets,
)
from lbl.frames import FloatArray, rotate_cov, se2_apply, se2_apply_inverse
from lbl.innovation import UpdateRule, fuse_polylines
from lbl.kernels import (
    convex_clip_lengths,
    greedy_dense,
    overhangs_continue,
    point_cost_matrix,
    vertices_in_fov,
)
from lbl.landmarks import IntArray, Kind, LandmarkTable, Level
from lbl.motion import MotionBuffer
from lbl.sml import MeasurementCycles
from lbl.sprt import SprtThresholds, hit_increment, initial_llr, miss_increment, rate_at

BoolArray = NDArray[np.bool_]

#: Polyline tracks are compared on the part of them near a measurement: this margin, metres.
PL_WINDOW_MARGIN_M = 5.0
#: Tracks whose bounding box is farther than this from a sensor's FOV skip its cycle, metres.
NEAR_MARGIN_M = 3.0
#: A PO/DL track closer than this to a FOV border is not counted as missed, metres.
FOV_MISS_MARGIN_M = 0.3
#: A PL track counts as missed only with this much of it well inside the FOV, metres.
PL_MISS_MIN_M = 2.0
#: A PL measurement whose overhang beyond the overlap turns away from the track by more than
#: this is not associated with it, degrees **[beyond]**: a line that only touches a track's end
#: (clutter at a junction, a crossing or branching line) passes the area gate on its short
#: overlap, and the update would append its overhang as a hook.
PL_MAX_OVERHANG_TURN_DEG = 20.0
#: Overhangs shorter than this are not judged; the track's direction is taken over at least
#: this much of it around the overlap, metres.
PL_OVERHANG_MIN_M = 1.0
#: The tracking horizon is checked every time the car has moved this far, metres.
HORIZON_CHECK_M = 1.0
#: Q is added to a track once it has been carried this far (or turned this much) since it last
#: got Q; Q is a random walk in variance, so the result does not depend on these steps.
Q_STEP_M = 0.25
Q_STEP_RAD = math.radians(0.5)


@dataclass
class Track:
    """One level-2 track (mutable: the TFM's working state).

    Positions are in the frame F of the motion buffer. ``peak_*`` hold the values at the highest
    LLR so far (ties: the later one, which has fused more measurements).
    """

    id: int
    kind: Kind
    subtype: str
    xy: FloatArray
    cov: FloatArray
    llr: float
    t_ns: int
    sensor: int
    hits: int = 1
    confirmed: bool = False
    sensors_seen: set[int] = field(default_factory=set)
    width: float = float("nan")
    diameter: float = float("nan")
    height: float = float("nan")
    peak_llr: float = -math.inf
    peak_xy: FloatArray = field(default_factory=lambda: np.zeros((0, 2)))
    peak_cov: FloatArray = field(default_factory=lambda: np.zeros((0, 2, 2)))
    peak_t_ns: int = 0
    box: FloatArray = field(default_factory=lambda: np.zeros(4))
    q_s: float = 0.0
    q_turn: float = 0.0

    def refresh(self) -> None:
        """Recompute the bounding box after the vertices changed."""
        self.box = np.concatenate([self.xy.min(axis=0), self.xy.max(axis=0)])

    def remember_peak(self) -> None:
        """Keep the current values if the LLR is at its highest so far."""
        if self.llr >= self.peak_llr:
            self.peak_llr = self.llr
            self.peak_xy = self.xy.copy()
            self.peak_cov = self.cov.copy()
            self.peak_t_ns = self.t_ns


@dataclass(frozen=True, eq=False)
class FinishedTrack:
    """A confirmed track handed to the MML: its values at the highest LLR, in frame F."""

    id: int
    kind: Kind
    subtype: str
    xy_f: FloatArray
    cov_f: FloatArray
    belief: float
    t_ns: int
    sensors: tuple[str, ...]
    hits: int
    width: float
    diameter: float
    height: float


@dataclass
class TfmStats:
    """Counts of what happened to the tracks, per kind (and per creating sensor)."""

    created: dict[str, int] = field(default_factory=dict)
    confirmed: dict[str, int] = field(default_factory=dict)
    deleted_tentative: dict[str, int] = field(default_factory=dict)
    deleted_confirmed: dict[str, int] = field(default_factory=dict)
    tentative_at_end: dict[str, int] = field(default_factory=dict)
    created_by_sensor: dict[str, int] = field(default_factory=dict)
    hits: dict[str, int] = field(default_factory=dict)
    misses: dict[str, int] = field(default_factory=dict)
    cycles: int = 0
    llr_capped: int = 0

    @staticmethod
    def bump(d: dict[str, int], key: str, n: int = 1) -> None:
        """Add ``n`` to ``d[key]``."""
        d[key] = d.get(key, 0) + n


@dataclass(frozen=True, eq=False)
class LlrHistory:
    """The LLR of a sample of tracks over time (for the dissertation's Fig. 4.5).

    Attributes:
        t_ns, track_id, llr: (K,) one row per change.
        kind: (K,) kind of the track.
    """

    t_ns: IntArray
    track_id: IntArray
    llr: FloatArray
    kind: NDArray[np.str_]


class TrackingModel:
    """The TFM working through a drive's measurement cycles.

    Args:
        config: vehicle and algorithm configuration.
        cycles: SML output of the whole drive (:func:`lbl.sml.prepare_cycles`).
        motion: poses of the vehicle in the tracking frame F at every stamp.
        llr_sample_every: record the LLR history of every n-th track id (0: none).
    """

    def __init__(
        self,
        config: VehicleConfig,
        cycles: MeasurementCycles,
        motion: MotionBuffer,
        *,
        llr_sample_every: int = 25,
    ) -> None:
        self.config = config
        self.cycles = cycles
        self.motion = motion
        self.thresholds = SprtThresholds.from_config(config.sprt)
        self.gamma = config.association.gamma
        self.tracks: dict[Kind, list[Track]] = {k: [] for k in Kind}
        self.finished: list[FinishedTrack] = []
        self.stats = TfmStats()
        self._next_id = 1
        self._cursor = 0
        self._t_ns = cycles.t_meas_ns[0] if len(cycles) else motion.start_ns
        self._s = float(motion.path_length(self._t_ns))
        self._turn = float(motion.turn_angle(self._t_ns))
        self._s_pruned = self._s
        self._llr_every = llr_sample_every
        self._hist: list[tuple[int, int, float, str]] = []
        self._near_win: tuple[FloatArray, FloatArray] | None = None
        self._rules = {
            k: UpdateRule(config.tfm.update_for(k), config.tfm.exponential_alpha) for k in Kind
        }
        self._fov_edges = [_edges(s.fov_vrf) for s in cycles.sensors]
        # everything that does not depend on the tracks, for all cycles at once
        t_all = cycles.t_meas_ns
        self._pose = motion.pose_at(t_all) if len(cycles) else np.zeros((0, 3))
        self._path_s = motion.path_length(t_all)
        self._path_turn = motion.turn_angle(t_all)
        self._xy_f: dict[Kind, FloatArray] = {}
        self._cov_f: dict[Kind, FloatArray] = {}
        for kind, table in cycles.tables.items():
            rows = np.repeat(np.arange(len(cycles)), np.diff(cycles.row_offsets[kind]))
            vert_pose = self._pose[np.repeat(rows, table.counts)]
            self._xy_f[kind] = se2_apply(vert_pose, table.xy)
            self._cov_f[kind] = rotate_cov(table.cov, vert_pose[:, 2])
        # the PL measurements of every cycle as polyline sets (arc lengths per cycle, exactly as
        # a set of that cycle alone), taken per cycle by PolylineSet.subset
        self._pl_meas: PolylineSet | None = None
        if Kind.PL in cycles.tables:
            self._pl_meas = PolylineSet.from_arrays(
                self._xy_f[Kind.PL],
                self._cov_f[Kind.PL],
                cycles.tables[Kind.PL].offsets,
                groups=cycles.row_offsets[Kind.PL],
            )

    # ---- driving --------------------------------------------------------------------------

    @property
    def done(self) -> bool:
        """Whether every cycle has been processed."""
        return self._cursor >= len(self.cycles)

    @property
    def time_ns(self) -> int:
        """Stamp of the last processed cycle (or of the start)."""
        return int(self._t_ns)

    def run_until(self, t_ns: int, progress: Callable[[int], None] | None = None) -> None:
        """Process every cycle with measurement time ≤ ``t_ns``."""
        c = self.cycles
        while self._cursor < len(c) and c.t_meas_ns[self._cursor] <= t_ns:
            self.process_cycle(self._cursor)
            self._cursor += 1
            if progress is not None:
                progress(self._cursor)

    def run(self, progress: Callable[[int], None] | None = None) -> list[FinishedTrack]:
        """Process the whole drive and flush the MML; returns every finished track."""
        self.run_until(np.iinfo(np.int64).max, progress)
        return self.finish()

    def finish(self) -> list[FinishedTrack]:
        """Hand every remaining confirmed track to the MML (the drive ended)."""
        for kind, tracks in self.tracks.items():
            for tr in tracks:
                if tr.confirmed:
                    self._to_map(tr)
                else:
                    TfmStats.bump(self.stats.tentative_at_end, kind.value)
            self.tracks[kind] = []
        return self.finished

    # ---- one cycle ------------------------------------------------------------------------

    def process_cycle(self, c: int) -> None:
        """Gating → distances → association → SPRT → innovation for cycle ``c``."""
        t = int(self.cycles.t_meas_ns[c])
        si = int(self.cycles.sensor[c])
        sensor = self.cycles.sensors[si]
        pose = self._pose[c]
        self._advance(t, pose, float(self._path_s[c]), float(self._path_turn[c]))
        self.stats.cycles += 1
        self._near_win = None
        for kind, kind_cfg in sensor.kinds.items():
            lo, hi = self.cycles.rows(kind, c)
            meas = self.cycles.tables[kind]
            v0, v1 = meas.offsets[lo], meas.offsets[hi]
            rows = _Meas(
                xy=self._xy_f[kind][v0:v1],
                cov=self._cov_f[kind][v0:v1],
                offsets=meas.offsets[lo : hi + 1] - meas.offsets[lo],
                subtype=meas.subtype[lo:hi],
                width=meas.width[lo:hi],
                diameter=meas.diameter[lo:hi],
                height=meas.height[lo:hi],
                rows=(lo, hi),
            )
            self._cycle_kind(
                kind, params=kind_cfg.sprt, sensor=sensor, si=si, meas=rows, pose=pose, t=t
            )

    def _advance(self, t: int, pose: FloatArray, s: float, turn: float) -> None:
        """Move the clock; every metre travelled, drop the tracks behind the horizon."""
        self._t_ns, self._s, self._turn = t, s, turn
        if self._s - self._s_pruned < HORIZON_CHECK_M:
            return
        self._s_pruned = self._s
        horizon = self.config.tfm.horizon_x_m
        for kind, tracks in self.tracks.items():
            if not tracks:
                continue
            boxes = np.array([tr.box for tr in tracks])
            corners = boxes[:, [[0, 1], [0, 3], [2, 1], [2, 3]]]  # (T, 4, 2)
            x_vrf = se2_apply_inverse(pose, corners.reshape(-1, 2))[:, 0].reshape(-1, 4)
            behind = np.all(x_vrf < horizon, axis=1)
            if not behind.any():
                continue
            for i in np.flatnonzero(behind):
                tr = tracks[int(i)]
                if tr.confirmed:
                    self._to_map(tr)
                else:
                    TfmStats.bump(self.stats.deleted_tentative, kind.value)
            self.tracks[kind] = [tr for tr, b in zip(tracks, behind, strict=True) if not b]

    def _apply_q(self, tracks: list[Track], pose: FloatArray) -> None:
        """Add the motion-step noise Q for the path travelled since each track last got it.

        Q grows linearly in variance (a random walk, so it does not depend on how often it is
        applied): σ² = q_s² per metre travelled on both axes, and (q_ψ·1°)² per degree turned
        as a rotation about the vehicle (spec §15: 0.02 m per metre, 0.1° per degree).
        """
        q = self.config.tfm
        q_pos, q_ang = q.q_sigma_m_per_m**2, math.radians(q.q_deg_per_deg) ** 2
        due: list[Track] = []
        var_pos: list[float] = []
        var_ang: list[float] = []
        for tr in tracks:
            ds, dpsi = self._s - tr.q_s, self._turn - tr.q_turn
            if ds < Q_STEP_M and dpsi < Q_STEP_RAD:
                continue  # variance-additive: what is not applied now is applied later
            tr.q_s, tr.q_turn = self._s, self._turn
            due.append(tr)
            var_pos.append(q_pos * max(ds, 0.0))
            var_ang.append(q_ang * math.degrees(max(dpsi, 0.0)))
        if not due:
            return
        # all due tracks at once: per vertex the same arithmetic as track by track
        counts = [tr.xy.shape[0] for tr in due]
        xy = np.concatenate([tr.xy for tr in due])
        cov = np.concatenate([tr.cov for tr in due])
        vp = np.repeat(np.array(var_pos), counts)[:, None, None]
        va = np.repeat(np.array(var_ang), counts)[:, None, None]
        rel = xy - pose[:2]
        perp = np.stack([-rel[:, 1], rel[:, 0]], axis=-1)
        cov = cov + vp * np.eye(2) + va * perp[:, :, None] * perp[:, None, :]
        lo = 0
        for tr, n in zip(due, counts, strict=True):
            tr.cov = cov[lo : lo + n]
            lo += n

    def _near(self, tracks: list[Track], si: int, pose: FloatArray) -> BoolArray:
        """Tracks whose bounding box comes within the association margin of sensor ``si``'s FOV
        (a cheap pre-selection; the exact FOV test follows)."""
        if not tracks:
            return np.zeros(0, dtype=bool)
        if self._near_win is None:  # once per cycle, for all its kinds
            fov_f = se2_apply(pose, self.cycles.sensors[si].fov_vrf)
            self._near_win = (
                fov_f.min(axis=0) - NEAR_MARGIN_M,
                fov_f.max(axis=0) + NEAR_MARGIN_M,
            )
        lo, hi = self._near_win
        boxes = np.array([tr.box for tr in tracks])
        return np.asarray(np.all((boxes[:, :2] <= hi) & (boxes[:, 2:] >= lo), axis=1))

    def _cycle_kind(
        self,
        kind: Kind,
        *,
        params: SprtParams,
        sensor: SensorConfig,
        si: int,
        meas: _Meas,
        pose: FloatArray,
        t: int,
    ) -> None:
        every = self.tracks[kind]
        near = self._near(every, si, pose)
        if meas.n == 0 and not near.any():
            return
        near_l = near.tolist()
        tracks = [tr for tr, n in zip(every, near_l, strict=True) if n]
        others = [tr for tr, n in zip(every, near_l, strict=True) if not n]
        self._apply_q(tracks, pose)
        n_meas = meas.n
        pairs_t, pairs_m, resid = self._associate(kind, tracks, meas)
        swapped = resid.swapped
        hit = np.zeros(len(tracks), dtype=bool)
        hit[pairs_t] = True
        inside, inside_miss = self._inside_fov(kind, tracks, si, pose, hit)
        # SPRT: only tracks inside the processing sensor's FOV change their LLR
        if self.config.sprt.distance_dependent and params.p_d_bins and tracks:
            # the rates at each track's distance ahead (its VRF anchor x)
            x_anchor = np.array([se2_apply_inverse(pose, tr.xy).mean(axis=0)[0] for tr in tracks])
            p_d = rate_at(params.p_d_bins, params.distance_bins_m, params.p_d, x_anchor)
            b_fa = rate_at(params.beta_fa_bins, params.distance_bins_m, params.beta_fa, x_anchor)
        else:
            p_d = np.full(len(tracks), params.p_d)
            b_fa = np.full(len(tracks), params.beta_fa)
        inc = np.zeros(len(tracks))
        if pairs_t.size:
            inc[pairs_t] = hit_increment(resid.r, p_d[pairs_t], b_fa[pairs_t], self.gamma)
        miss = inside_miss & ~hit
        inc[miss] = miss_increment(p_d[miss], params.p_g)
        change = (inside & hit) | miss
        TfmStats.bump(self.stats.hits, kind.value, int(np.sum(hit & inside)))
        TfmStats.bump(self.stats.misses, kind.value, int(np.sum(miss)))
        # innovation of the associated tracks
        sw_l = swapped.tolist() if swapped.size else [False] * pairs_t.size
        for i, j, sw in zip(pairs_t.tolist(), pairs_m.tolist(), sw_l, strict=True):
            tr = tracks[i]
            self._innovate(tr, meas, j, bool(sw))
            tr.t_ns = t
            tr.sensors_seen.add(si)
        # LLR update, confirmation, deletion
        survivors: list[Track] = others
        for tr, ch, d_llr in zip(tracks, change.tolist(), inc.tolist(), strict=True):
            if ch:
                self._set_llr(tr, tr.llr + d_llr, t)
            if tr.llr <= self.thresholds.delete:
                if tr.confirmed:
                    self._to_map(tr)
                    TfmStats.bump(self.stats.deleted_confirmed, kind.value)
                else:
                    TfmStats.bump(self.stats.deleted_tentative, kind.value)
                continue
            survivors.append(tr)
        # new tracks from unassociated measurements
        used = np.zeros(n_meas, dtype=bool)
        used[pairs_m] = True
        l0 = initial_llr(params, self.config.sprt)
        for j in np.flatnonzero(~used):
            survivors.append(self._new_track(kind, meas, int(j), l0=l0, si=si, sensor=sensor, t=t))
        self.tracks[kind] = survivors

    # ---- pieces ---------------------------------------------------------------------------

    def _set_llr(self, tr: Track, llr: float, t: int) -> None:
        cap = self.thresholds.cap
        if llr > cap:
            llr = cap
            self.stats.llr_capped += 1
        tr.llr = llr
        tr.t_ns = t
        if not tr.confirmed and llr >= self.thresholds.confirm:
            tr.confirmed = True
            TfmStats.bump(self.stats.confirmed, tr.kind.value)
        tr.remember_peak()
        if self._llr_every and tr.id % self._llr_every == 0:
            self._hist.append((t, tr.id, llr, tr.kind.value))

    def _new_track(
        self, kind: Kind, meas: _Meas, j: int, *, l0: float, si: int, sensor: SensorConfig, t: int
    ) -> Track:
        lo, hi = int(meas.offsets[j]), int(meas.offsets[j + 1])
        tr = Track(
            id=self._next_id,
            kind=kind,
            subtype=str(meas.subtype[j]),
            xy=meas.xy[lo:hi].copy(),
            cov=meas.cov[lo:hi].copy(),
            llr=-math.inf,
            t_ns=t,
            sensor=si,
            sensors_seen={si},
            width=float(meas.width[j]),
            diameter=float(meas.diameter[j]),
            height=float(meas.height[j]),
        )
        tr.q_s, tr.q_turn = self._s, self._turn
        tr.refresh()
        self._next_id += 1
        TfmStats.bump(self.stats.created, kind.value)
        TfmStats.bump(self.stats.created_by_sensor, sensor.name)
        self._set_llr(tr, l0, t)
        return tr

    def _innovate(self, tr: Track, meas: _Meas, j: int, swapped: bool) -> None:
        lo, hi = int(meas.offsets[j]), int(meas.offsets[j + 1])
        b_xy, b_cov = meas.xy[lo:hi], meas.cov[lo:hi]
        tr.hits += 1
        rule = self._rules[tr.kind]
        if tr.kind is Kind.PL:
            # fuse on the part of the track near the measurement, then splice it back in
            lo, hi = _window(tr.xy, _bbox(b_xy), PL_WINDOW_MARGIN_M)
            fused = fuse_polylines(
                tr.xy[lo:hi],
                tr.cov[lo:hi],
                b_xy,
                b_cov,
                rule,
                sightings=tr.hits,
                rdp_tolerance_m=self.config.tfm.rdp_tolerance_m,
            )
            tr.xy = np.concatenate([tr.xy[:lo], fused.xy, tr.xy[hi:]])
            tr.cov = np.concatenate([tr.cov[:lo], fused.cov, tr.cov[hi:]])
        else:
            if swapped:
                b_xy, b_cov = b_xy[::-1], b_cov[::-1]
            ratio = 1.0
            if tr.kind is Kind.DL:
                lt = float(np.hypot(*(tr.xy[1] - tr.xy[0])))
                ratio = float(np.hypot(*(b_xy[1] - b_xy[0]))) / max(lt, 1e-9)
            tr.xy, tr.cov = rule.fuse_with_covariance(
                tr.xy, b_xy, sightings=tr.hits, track_cov=tr.cov, meas_cov=b_cov, length_ratio=ratio
            )
        tr.refresh()
        for name in ("width", "diameter", "height"):
            new = float(getattr(meas, name)[j])
            old = getattr(tr, name)
            if math.isfinite(new):
                setattr(tr, name, new if not math.isfinite(old) else old + (new - old) / tr.hits)

    def _inside_fov(
        self, kind: Kind, tracks: list[Track], si: int, pose: FloatArray, associated: BoolArray
    ) -> tuple[BoolArray, BoolArray]:
        """Which tracks are inside sensor ``si``'s FOV (spec §6.5): ``(any, for_miss)``.

        The caller uses ``any`` only for the tracks ``associated`` in this cycle and
        ``for_miss`` only for the others, and each is False elsewhere.

        ``any``: a vertex inside (PO, DL) or any part of the line inside (PL, which may be
        longer than the FOV). ``for_miss``: for PO/DL with ``tfm.miss_rule = all`` every vertex
        inside by at least :data:`FOV_MISS_MARGIN_M` (a landmark on the border, which a
        sensor reporting whole landmarks may or may not report, is not counted as missed — at
        a standstill it would be missed every cycle), with ``any`` the spec's rule; for PL at
        least :data:`PL_MISS_MIN_M` of the line inside the FOV shrunk by that margin (both for
        the whole line, by clipping its segments against the convex FOV's edges).
        """
        if not tracks:
            empty = np.zeros(0, dtype=bool)
            return empty, empty
        start, unit = self._fov_edges[si]
        if kind is Kind.PL:
            counts = np.array([tr.xy.shape[0] for tr in tracks], dtype=np.int64)
            offsets = np.zeros(counts.size + 1, dtype=np.int64)
            np.cumsum(counts, out=offsets[1:])
            xy = se2_apply_inverse(pose, np.concatenate([tr.xy for tr in tracks]))
            touches, seen = convex_clip_lengths(xy, offsets, start, unit, FOV_MISS_MARGIN_M)
            # ≥ 2 m inside the shrunk FOV implies touching the FOV itself
            return touches & associated, (seen >= PL_MISS_MIN_M) & ~associated
        n = tracks[0].xy.shape[0]
        q = se2_apply_inverse(pose, np.concatenate([tr.xy for tr in tracks]))
        any_, deep = vertices_in_fov(q, n, start, unit, FOV_MISS_MARGIN_M)
        if self.config.tfm.miss_rule is FovRule.ANY:
            return any_, any_
        return any_, deep

    def _associate(
        self, kind: Kind, tracks: list[Track], meas: _Meas
    ) -> tuple[IntArray, IntArray, _Residuals]:
        empty = (np.zeros(0, np.int64), np.zeros(0, np.int64), _Residuals.empty())
        if not tracks or meas.n == 0:
            return empty
        assoc = self.config.association
        if kind is Kind.PL:
            cost, resid, sw = self._pl_costs(tracks, meas)
        else:
            cost, resid, sw = self._point_costs(kind, tracks, meas)
            if assoc.gate is GateType.ELLIPTIC:
                cost = np.where(cost <= self.gamma, cost, np.inf)
        rows, cols = optimal_assignment(cost) if assoc.optimal else greedy_dense(cost)
        r = resid[rows, cols]
        swapped = sw[rows, cols] if sw is not None else np.zeros(rows.size, dtype=bool)
        return rows.astype(np.int64), cols.astype(np.int64), _Residuals(r, swapped)

    def _point_costs(
        self, kind: Kind, tracks: list[Track], meas: _Meas
    ) -> tuple[FloatArray, FloatArray, BoolArray | None]:
        mode = self.config.association.covariance
        t_xy = np.stack([tr.xy for tr in tracks])  # (T, n, 2)
        t_cov = np.stack([tr.cov for tr in tracks])
        n = t_xy.shape[1]
        m_xy = meas.xy.reshape(meas.n, n, 2)
        m_cov = meas.cov.reshape(meas.n, n, 2, 2)
        # every track against every measurement (the arithmetic of po/dl_distance_sq)
        d2, swapped = point_cost_matrix(t_xy, t_cov, m_xy, m_cov, mode is CovarianceMode.INNOVATION)
        sw: BoolArray | None = None if kind is Kind.PO else swapped
        if self.config.association.gate is GateType.RECTANGULAR:
            a = self.config.association
            dxy = np.abs(t_xy.mean(axis=1)[:, None, :] - m_xy.mean(axis=1)[None, :, :])
            ok = (dxy[..., 0] < a.rect_lx_m) & (dxy[..., 1] < a.rect_ly_m)
            d2 = np.where(ok, d2, np.inf)
        return d2, np.sqrt(d2), sw

    def _pl_costs(
        self, tracks: list[Track], meas: _Meas
    ) -> tuple[FloatArray, FloatArray, BoolArray | None]:
        assoc = self.config.association
        nt, nm = len(tracks), meas.n
        cost = np.full((nt, nm), np.inf)
        resid = np.full((nt, nm), np.inf)
        # candidate pairs: bounding boxes closer than the gate
        off = meas.offsets
        m_boxes = np.concatenate(
            [np.minimum.reduceat(meas.xy, off[:-1]), np.maximum.reduceat(meas.xy, off[:-1])],
            axis=1,
        )
        t_boxes = np.array([tr.box for tr in tracks])
        g = assoc.pl_gate_m
        near = (
            (t_boxes[:, None, 0] - g <= m_boxes[None, :, 2])
            & (m_boxes[None, :, 0] - g <= t_boxes[:, None, 2])
            & (t_boxes[:, None, 1] - g <= m_boxes[None, :, 3])
            & (m_boxes[None, :, 1] - g <= t_boxes[:, None, 3])
        )
        pair_t, pair_m = np.nonzero(near)
        if pair_t.size == 0:
            return cost, resid, None
        pieces: list[FloatArray] = []
        piece_cov: list[FloatArray] = []
        counts = np.empty(pair_t.size, dtype=np.int64)
        for k, (i, j) in enumerate(zip(pair_t.tolist(), pair_m.tolist(), strict=True)):
            tr = tracks[i]
            lo, hi = _window(tr.xy, m_boxes[j], PL_WINDOW_MARGIN_M)
            pieces.append(tr.xy[lo:hi])
            piece_cov.append(tr.cov[lo:hi])
            counts[k] = hi - lo
        t_off = np.zeros(pair_t.size + 1, dtype=np.int64)
        np.cumsum(counts, out=t_off[1:])
        t_lines = PolylineSet.from_arrays(np.concatenate(pieces), np.concatenate(piece_cov), t_off)
        if self._pl_meas is not None and meas.rows[1] - meas.rows[0] == nm:
            m_lines = self._pl_meas.subset(*meas.rows)
        else:
            m_lines = PolylineSet.from_arrays(meas.xy, meas.cov, off)
        res = pl_distances_sets(
            t_lines,
            m_lines,
            np.arange(pair_t.size, dtype=np.int64),
            pair_m.astype(np.int64),
            assoc.covariance,
        )
        d = res.distance_m
        ok = d <= assoc.pl_gate_m
        if ok.any():
            ok[ok] = _overhangs_continue(t_lines, m_lines, np.flatnonzero(ok), pair_m[ok], res)
        pt, pm = pair_t[ok], pair_m[ok]
        cost[pt, pm] = d[ok]
        r = res.residual[ok]
        resid[pt, pm] = np.where(np.isfinite(r), r, d[ok] / 0.1)
        return cost, resid, None

    def _to_map(self, tr: Track) -> None:
        names = tuple(sorted(self.cycles.sensors[i].name for i in tr.sensors_seen))
        self.finished.append(
            FinishedTrack(
                id=tr.id,
                kind=tr.kind,
                subtype=tr.subtype,
                xy_f=tr.peak_xy,
                cov_f=tr.peak_cov,
                belief=tr.peak_llr,
                t_ns=tr.peak_t_ns,
                sensors=names,
                hits=tr.hits,
                width=tr.width,
                diameter=tr.diameter,
                height=tr.height,
            )
        )

    # ---- outputs --------------------------------------------------------------------------

    def tracks_vrf(self, t_ns: int | None = None) -> dict[Kind, LandmarkTable]:
        """The environment model (level 2) in the vehicle frame at ``t_ns`` (default: the time
        of the last processed cycle): one table per kind with belief = LLR."""
        t = self.time_ns if t_ns is None else t_ns
        pose = self.motion.pose_at(np.array([t]))[0]
        out: dict[Kind, LandmarkTable] = {}
        for kind, tracks in self.tracks.items():
            if not tracks:
                out[kind] = LandmarkTable.empty(kind, Level.TRACK)
                continue
            self._apply_q(tracks, pose)
            xy = np.concatenate([tr.xy for tr in tracks])
            cov = np.concatenate([tr.cov for tr in tracks])
            counts = np.array([tr.xy.shape[0] for tr in tracks])
            out[kind] = LandmarkTable(
                kind=kind,
                xy=se2_apply_inverse(pose, xy),
                cov=rotate_cov(cov, -pose[2]),
                offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
                ids=np.array([tr.id for tr in tracks], dtype=np.int64),
                subtype=np.array([tr.subtype for tr in tracks], dtype=np.str_),
                timestamp_ns=np.array([tr.t_ns for tr in tracks], dtype=np.int64),
                sensor=np.array([""] * len(tracks), dtype=np.str_),
                belief=np.array([tr.llr for tr in tracks]),
                length=np.full(len(tracks), np.nan),
                width=np.array([tr.width for tr in tracks]),
                diameter=np.array([tr.diameter for tr in tracks]),
                height=np.array([tr.height for tr in tracks]),
                level=Level.TRACK,
            )
        return out

    def llr_history(self) -> LlrHistory:
        """The recorded LLR history of the sampled tracks."""
        if not self._hist:
            z = np.zeros(0, dtype=np.int64)
            return LlrHistory(z, z.copy(), np.zeros(0), np.zeros(0, dtype=np.str_))
        t, i, v, k = zip(*self._hist, strict=True)
        return LlrHistory(
            np.array(t, dtype=np.int64),
            np.array(i, dtype=np.int64),
            np.array(v, dtype=np.float64),
            np.array(k, dtype=np.str_),
        )


# ---- small helpers ----------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class _Meas:
    """The measurements of one kind of one cycle, in frame F."""

    xy: FloatArray
    cov: FloatArray
    offsets: IntArray
    subtype: NDArray[np.str_]
    width: FloatArray
    diameter: FloatArray
    height: FloatArray
    rows: tuple[int, int] = (0, 0)  # rows of the cycle's table of this kind

    @property
    def n(self) -> int:
        return int(self.offsets.shape[0] - 1)


@dataclass(frozen=True, eq=False)
class _Residuals:
    r: FloatArray
    swapped: BoolArray

    @classmethod
    def empty(cls) -> _Residuals:
        return cls(np.zeros(0), np.zeros(0, dtype=bool))


def _edges(polygon: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Start points and unit directions of a polygon's edges (p_{i−1} → p_i)."""
    start = np.roll(polygon, 1, axis=0)
    d = polygon - start
    return start, d / np.hypot(d[:, 0], d[:, 1])[:, None]


def _overhangs_continue(
    t_lines: PolylineSet, m_lines: PolylineSet, ti: IntArray, mi: IntArray, res: PlDistances
) -> BoolArray:
    """(K,) whether each measurement's overhangs (its parts before and after the overlap with
    the track, where ≥ :data:`PL_OVERHANG_MIN_M`) run within :data:`PL_MAX_OVERHANG_TURN_DEG`
    of the track's direction over the overlap (widened to that length within the track): the
    chord of each overhang against the chord of the track's overlap."""
    return np.asarray(
        overhangs_continue(
            t_lines.xy,
            t_lines.offsets,
            t_lines.s_vert,
            t_lines.length,
            m_lines.xy,
            m_lines.offsets,
            m_lines.s_vert,
            m_lines.length,
            ti,
            mi,
            np.ascontiguousarray(res.s_track_m[ti]),
            np.ascontiguousarray(res.s_meas_m[ti]),
            PL_OVERHANG_MIN_M,
            math.cos(math.radians(PL_MAX_OVERHANG_TURN_DEG)),
        ),
        dtype=bool,
    )


def _bbox(xy: FloatArray) -> FloatArray:
    return np.concatenate([xy.min(axis=0), xy.max(axis=0)])


def _window(xy: FloatArray, box: FloatArray, margin: float) -> tuple[int, int]:
    """Vertex range [lo, hi) of a polyline covering its part near a bounding box (plus one
    vertex either side, so that segments crossing the box are kept)."""
    near = (
        (xy[:, 0] >= box[0] - margin)
        & (xy[:, 0] <= box[2] + margin)
        & (xy[:, 1] >= box[1] - margin)
        & (xy[:, 1] <= box[3] + margin)
    )
    idx = np.flatnonzero(near)
    if idx.size == 0:
        return 0, xy.shape[0]
    lo, hi = max(int(idx[0]) - 1, 0), min(int(idx[-1]) + 2, xy.shape[0])
    if hi - lo < 2:
        lo, hi = max(hi - 2, 0), max(hi, 2)
    return lo, hi


__all__ = [
    "FinishedTrack",
    "LlrHistory",
    "TfmStats",
    "Track",
    "TrackingModel",
]
