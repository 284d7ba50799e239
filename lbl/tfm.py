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
from itertools import accumulate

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
    C_ACTIVE,
    C_CAPPED,
    C_CONFIRMED,
    C_CREATED,
    C_DELETED,
    C_HITS,
    C_MISSES,
    C_SAMPLED,
    F_DIAMETER,
    F_HEIGHT,
    F_LLR,
    F_PEAK_LLR,
    F_WIDTH,
    FLAG_DELETED,
    FLAG_SAMPLED,
    I_CONFIRMED,
    I_HITS,
    I_ID,
    I_PEAK_T_NS,
    I_SEEN,
    I_SOURCE,
    I_T_NS,
    K_ALPHA,
    K_Q_ANG,
    K_Q_POS,
    K_RECT_LX,
    K_RECT_LY,
    O_INNOVATION,
    O_METHOD,
    O_MISS_ANY,
    O_RECT,
    bbox,
    box_pairs,
    boxes_near,
    convex_clip_lengths,
    greedy_dense,
    motion_noise,
    overhangs_continue,
    point_cycle,
    point_gate,
    point_noise,
    point_update,
    polygon_window,
    ragged_boxes,
    window_pieces,
    window_range,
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


#: Vertices per landmark of the kinds whose tracks are kept as arrays (:class:`_PointTracks`).
POINT_VERTICES = {Kind.PO: 1, Kind.DL: 2}


@dataclass
class Track:
    """One level-2 PL track (mutable: the TFM's working state; PO and DL tracks are kept as
    arrays, :class:`_PointTracks`).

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
        self.box = bbox(self.xy)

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
        self.tracks: list[Track] = []  # the PL tracks
        self.points = {k: _PointTracks.empty(n) for k, n in POINT_VERTICES.items()}
        if len(cycles.sensors) > 62:
            raise ValueError("the tracker supports at most 62 sensors")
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
        self._vrf = _pose4(np.zeros(3))  # the VRF of the current cycle
        self._rules = {
            k: UpdateRule(config.tfm.update_for(k), config.tfm.exponential_alpha) for k in Kind
        }
        self._fov_edges = [_edges(s.fov_vrf) for s in cycles.sensors]
        self._q_pos = config.tfm.q_sigma_m_per_m**2
        self._q_ang = math.radians(config.tfm.q_deg_per_deg) ** 2
        self._const_rates: dict[SprtParams, tuple[FloatArray, FloatArray, FloatArray]] = {}
        self._rate_vectors: dict[SprtParams, FloatArray] = {}
        self._greedy = not config.association.optimal
        self._consts, self._opts = self._point_options()
        self._meas_offsets = {k: t.offsets for k, t in cycles.tables.items()}
        self._attr = {
            k: np.stack([t.width, t.diameter, t.height]).astype(np.float64)
            for k, t in cycles.tables.items()
        }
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
        for kind in Kind:
            if kind is Kind.PL:
                confirmed = [tr.confirmed for tr in self.tracks]
            else:
                confirmed = self.points[kind].i[:, I_CONFIRMED].astype(bool).tolist()
            for r, conf in enumerate(confirmed):
                if conf:
                    self._to_map(kind, r)
                else:
                    TfmStats.bump(self.stats.tentative_at_end, kind.value)
        self.tracks = []
        self.points = {k: _PointTracks.empty(n) for k, n in POINT_VERTICES.items()}
        return self.finished

    def track_count(self, kind: Kind) -> int:
        """Number of level-2 tracks of ``kind`` (tentative and confirmed)."""
        return len(self.tracks) if kind is Kind.PL else len(self.points[kind])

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
        self._vrf = _pose4(pose)
        for kind, kind_cfg in sensor.kinds.items():
            lo, hi = self.cycles.rows(kind, c)
            if kind is not Kind.PL:
                self._cycle_points(
                    kind, params=kind_cfg.sprt, sensor=sensor, si=si, rows=(lo, hi), pose=pose, t=t
                )
                continue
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
        for kind in Kind:
            if kind is Kind.PL:
                boxes = np.array([tr.box for tr in self.tracks]).reshape(-1, 4)
            else:
                boxes = self.points[kind].box
            if not boxes.shape[0]:
                continue
            corners = boxes[:, [[0, 1], [0, 3], [2, 1], [2, 3]]]  # (T, 4, 2)
            x_vrf = se2_apply_inverse(pose, corners.reshape(-1, 2))[:, 0].reshape(-1, 4)
            behind = np.all(x_vrf < horizon, axis=1)
            if not behind.any():
                continue
            for i in np.flatnonzero(behind).tolist():
                if self._confirmed(kind, i):
                    self._to_map(kind, i)
                else:
                    TfmStats.bump(self.stats.deleted_tentative, kind.value)
            if kind is Kind.PL:
                self.tracks = [tr for tr, b in zip(self.tracks, behind, strict=True) if not b]
            else:
                self.points[kind] = self.points[kind].take(~behind)

    def _confirmed(self, kind: Kind, row: int) -> bool:
        if kind is Kind.PL:
            return self.tracks[row].confirmed
        return bool(self.points[kind].i[row, I_CONFIRMED])

    def _apply_q(self, tracks: list[Track], packed: _Packed, pose: FloatArray) -> None:
        """Add the motion-step noise Q for the path travelled since each track last got it.

        Q grows linearly in variance (a random walk, so it does not depend on how often it is
        applied): σ² = q_s² per metre travelled on both axes, and (q_ψ·1°)² per degree turned
        as a rotation about the vehicle (spec §15: 0.02 m per metre, 0.1° per degree).
        ``packed`` holds the tracks' geometry; its covariances are updated with the tracks'.
        """
        if not tracks:
            return
        q = self.config.tfm
        q_s = np.array([tr.q_s for tr in tracks])
        q_turn = np.array([tr.q_turn for tr in tracks])
        due = motion_noise(
            packed.xy, packed.cov, packed.offsets, q_s, q_turn, self._s, self._turn,
            q.q_sigma_m_per_m**2, math.radians(q.q_deg_per_deg) ** 2,
            float(pose[0]), float(pose[1]), Q_STEP_M, Q_STEP_RAD,
        )  # fmt: skip
        off = packed.offsets
        for i in due.tolist():
            tr = tracks[i]
            tr.q_s, tr.q_turn = self._s, self._turn
            tr.cov = packed.cov[off[i] : off[i + 1]]

    def _window(self, si: int) -> tuple[FloatArray, FloatArray]:
        """The bounding box ``(lo, hi)`` of sensor ``si``'s FOV grown by the association
        margin, in frame F (once per cycle, for all its kinds)."""
        if self._near_win is None:
            fov = self.cycles.sensors[si].fov_vrf
            self._near_win = polygon_window(fov, self._vrf, NEAR_MARGIN_M)
        return self._near_win

    def _near(self, boxes: FloatArray, si: int) -> BoolArray:
        """Which tracks' bounding boxes (T, 4) come within the association margin of sensor
        ``si``'s FOV (a cheap pre-selection; the exact FOV test follows)."""
        lo, hi = self._window(si)
        return np.asarray(boxes_near(boxes, lo, hi), dtype=bool)

    def _cycle_points(
        self,
        kind: Kind,
        *,
        params: SprtParams,
        sensor: SensorConfig,
        si: int,
        rows: tuple[int, int],
        pose: FloatArray,
        t: int,
    ) -> None:
        """One cycle of the PO or DL tracks: :meth:`_cycle_kind` for the kinds of fixed vertex
        count, compiled (:func:`lbl.kernels.point_cycle`; with optimal association or
        distance-dependent rates :func:`~lbl.kernels.point_gate`, the assignment and the rates
        here, then :func:`~lbl.kernels.point_update`)."""
        st, (lo, hi) = self.points[kind], rows
        m_n, v0 = hi - lo, int(self._meas_offsets[kind][lo])
        if self._greedy and not (self.config.sprt.distance_dependent and params.p_d_bins):
            win_lo, win_hi = self._window(si)
            start, unit = self._fov_edges[si]
            out = point_cycle(
                st.xy, st.cov, st.box, st.peak_xy, st.peak_cov, st.f, st.i, self._xy_f[kind],
                self._cov_f[kind], self._attr[kind], win_lo, win_hi, self._vrf, start, unit,
                self._consts[kind], self._opts[kind], self._rate_vector(params), self._s,
                self._turn, t, si, lo, v0, m_n, self._next_id,
            )  # fmt: skip
        else:
            out = self._points_split(kind, params=params, si=si, meas=(lo, v0, m_n), pose=pose, t=t)
        xy, cov, box, pxy, pcov, f, i, flags, counts = out
        if not counts[C_ACTIVE]:
            return
        new = _PointTracks(xy, cov, box, pxy, pcov, f, i)
        n_sampled, n_deleted = self._count_point_cycle(kind, sensor, counts)
        if n_sampled:
            for r in np.flatnonzero(flags & FLAG_SAMPLED).tolist():
                self._hist.append((t, int(i[r, I_ID]), float(f[r, F_LLR]), kind.value))
        if n_deleted:
            keep = (flags & FLAG_DELETED) == 0
            for r in np.flatnonzero(~keep).tolist():
                if i[r, I_CONFIRMED]:
                    self._point_to_map(kind, new, r)
                    TfmStats.bump(self.stats.deleted_confirmed, kind.value)
                else:
                    TfmStats.bump(self.stats.deleted_tentative, kind.value)
            new = new.take(keep)
        self.points[kind] = new

    def _points_split(
        self,
        kind: Kind,
        *,
        params: SprtParams,
        si: int,
        meas: tuple[int, int, int],
        pose: FloatArray,
        t: int,
    ) -> tuple[FloatArray, ...]:
        """:func:`lbl.kernels.point_cycle` in two halves, for optimal association or
        distance-dependent SPRT rates; ``meas`` = (first row, first point, count)."""
        st, assoc, (lo, v0, m_n) = self.points[kind], self.config.association, meas
        c, o = self._consts[kind], self._opts[kind]
        xy_all, cov_all = self._xy_f[kind], self._cov_f[kind]
        win_lo, win_hi = self._window(si)
        near, cost, resid, swapped, pt, pm = point_gate(
            st.xy, st.cov, st.box, st.f, win_lo, win_hi, self._s, self._turn, c[K_Q_POS],
            c[K_Q_ANG], float(pose[0]), float(pose[1]), Q_STEP_M, Q_STEP_RAD, xy_all, cov_all,
            v0, m_n, bool(o[O_INNOVATION]), bool(o[O_RECT]), c[K_RECT_LX], c[K_RECT_LY],
            self.gamma, not assoc.optimal,
        )  # fmt: skip
        if assoc.optimal and near.size and m_n:
            pt, pm = (a.astype(np.int64) for a in optimal_assignment(cost))
        log_hit, log_fa, miss_inc = self._rates(params, st, near, pose)
        start, unit = self._fov_edges[si]
        th = self.thresholds
        out: tuple[FloatArray, ...] = point_update(
            st.xy, st.cov, st.box, st.peak_xy, st.peak_cov, st.f, st.i, near, pt, pm, resid,
            swapped, xy_all, cov_all, self._attr[kind], lo, v0, m_n, self._vrf, start, unit,
            FOV_MISS_MARGIN_M, bool(o[O_MISS_ANY]), log_hit, log_fa, miss_inc, t, si,
            th.delete, th.confirm, th.cap, int(o[O_METHOD]), c[K_ALPHA],
            float(self._rate_vector(params)[3]), self._next_id, self._s, self._turn,
            self._llr_every,
        )  # fmt: skip
        out[8][C_ACTIVE] = m_n > 0 or near.size > 0
        return out

    def _rate_vector(self, params: SprtParams) -> FloatArray:
        """(4,) the constant SPRT terms of :func:`lbl.kernels.point_cycle`: ln P_D + ln(γ/2),
        ln β_FA, the miss increment (:meth:`_rates`) and ln L0."""
        if params not in self._rate_vectors:
            log_hit, log_fa, miss_inc = self._rates(params, self.points[Kind.PO], _NONE, _POSE0)
            l0 = initial_llr(params, self.config.sprt)
            self._rate_vectors[params] = np.array([log_hit[0], log_fa[0], miss_inc[0], l0])
        return self._rate_vectors[params]

    def _point_options(self) -> tuple[dict[Kind, FloatArray], dict[Kind, IntArray]]:
        """The constants and options of :func:`lbl.kernels.point_cycle` per kind."""
        a, th, consts, opts = self.config.association, self.thresholds, {}, {}
        for kind in POINT_VERTICES:
            rule = self._rules[kind]
            consts[kind] = np.array([
                self._q_pos, self._q_ang, Q_STEP_M, Q_STEP_RAD, a.rect_lx_m, a.rect_ly_m,
                self.gamma, FOV_MISS_MARGIN_M, th.delete, th.confirm, th.cap, float(rule.alpha),
            ])  # fmt: skip
            opts[kind] = np.array([
                a.covariance is CovarianceMode.INNOVATION, a.gate is GateType.RECTANGULAR,
                self.config.tfm.miss_rule is FovRule.ANY, rule.code, self._llr_every,
            ], dtype=np.int64)  # fmt: skip
        return consts, opts

    def _count_point_cycle(
        self, kind: Kind, sensor: SensorConfig, counts: IntArray
    ) -> tuple[int, int]:
        """The statistics of a :meth:`_cycle_points` (``counts`` by the kernels' ``C_*``);
        returns the numbers of LLR changes to record and of deleted tracks."""
        st, k, c = self.stats, kind.value, counts.tolist()
        TfmStats.bump(st.hits, k, c[C_HITS])
        TfmStats.bump(st.misses, k, c[C_MISSES])
        st.llr_capped += c[C_CAPPED]
        if c[C_CONFIRMED]:
            TfmStats.bump(st.confirmed, k, c[C_CONFIRMED])
        if c[C_CREATED]:
            TfmStats.bump(st.created, k, c[C_CREATED])
            TfmStats.bump(st.created_by_sensor, sensor.name, c[C_CREATED])
            self._next_id += c[C_CREATED]
        return c[C_SAMPLED], c[C_DELETED]

    def _rates(
        self, params: SprtParams, st: _PointTracks, near: IntArray, pose: FloatArray
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """The SPRT terms of the PO/DL tracks ``near`` of ``st`` for
        :func:`lbl.kernels.point_update`: ln P_D + ln(γ/2), ln β_FA and the miss increment,
        per track with distance-dependent rates (at the track's VRF anchor x) or else one
        constant each (the arithmetic of
        :func:`lbl.sprt.hit_increment` and :func:`lbl.sprt.miss_increment`)."""
        if self.config.sprt.distance_dependent and params.p_d_bins and near.size:
            xy_near = st.xy[near]
            x_vrf = se2_apply_inverse(pose, xy_near.reshape(-1, 2)).reshape(xy_near.shape)
            x_anchor = x_vrf.mean(axis=1)[:, 0]
            p_d = rate_at(params.p_d_bins, params.distance_bins_m, params.p_d, x_anchor)
            b_fa = rate_at(params.beta_fa_bins, params.distance_bins_m, params.beta_fa, x_anchor)
            return _log_rates(p_d, b_fa, params.p_g, self.gamma)
        if params not in self._const_rates:
            self._const_rates[params] = _log_rates(
                np.array([params.p_d]), np.array([params.beta_fa]), params.p_g, self.gamma
            )
        return self._const_rates[params]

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
        every = self.tracks
        boxes = np.array([tr.box for tr in every]).reshape(-1, 4)
        near = self._near(boxes, si)
        near_l = near.tolist()
        if meas.n == 0 and True not in near_l:
            return
        tracks = [tr for tr, n in zip(every, near_l, strict=True) if n]
        others = [tr for tr, n in zip(every, near_l, strict=True) if not n]
        packed = _Packed.of(tracks, boxes[near])
        self._apply_q(tracks, packed, pose)
        n_meas = meas.n
        pairs_t, pairs_m, resid = self._associate(packed, meas)
        hit = np.zeros(len(tracks), dtype=bool)
        hit[pairs_t] = True
        inside, inside_miss = self._inside_fov(packed, si, hit)
        # SPRT: only tracks inside the processing sensor's FOV change their LLR
        miss = inside_miss & ~hit
        inc = self._increments(params, tracks, pose, hits=pairs_t, r=resid.r, miss=miss)
        change = (inside & hit) | miss
        TfmStats.bump(self.stats.hits, kind.value, int(np.count_nonzero(hit & inside)))
        TfmStats.bump(self.stats.misses, kind.value, int(np.count_nonzero(miss)))
        # innovation of the associated tracks
        for i, j in zip(pairs_t.tolist(), pairs_m.tolist(), strict=True):
            tr = tracks[i]
            self._innovate_pl(tr, meas, j)
            _fuse_attributes(tr, meas, j)
            tr.t_ns = t
            tr.sensors_seen.add(si)
        # LLR update, confirmation, deletion
        survivors: list[Track] = others
        for tr, ch, d_llr in zip(tracks, change.tolist(), inc.tolist(), strict=True):
            if ch:
                self._set_llr(tr, tr.llr + d_llr, t)
            if tr.llr <= self.thresholds.delete:
                if tr.confirmed:
                    self._track_to_map(tr)
                    TfmStats.bump(self.stats.deleted_confirmed, kind.value)
                else:
                    TfmStats.bump(self.stats.deleted_tentative, kind.value)
                continue
            survivors.append(tr)
        # new tracks from unassociated measurements
        if n_meas > pairs_m.size:
            used = np.zeros(n_meas, dtype=bool)
            used[pairs_m] = True
            l0 = initial_llr(params, self.config.sprt)
            for j in np.flatnonzero(~used).tolist():
                survivors.append(self._new_track(kind, meas, j, l0=l0, si=si, sensor=sensor, t=t))
        self.tracks = survivors

    def _increments(
        self,
        params: SprtParams,
        tracks: list[Track],
        pose: FloatArray,
        *,
        hits: IntArray,
        r: FloatArray,
        miss: BoolArray,
    ) -> FloatArray:
        """(T,) LLR increments of the tracks: the ``hits`` with residuals ``r``, the ``miss``ed.

        P_D and β_FA are constants, or with distance-dependent rates taken at each track's
        distance ahead (its VRF anchor x).
        """
        inc = np.zeros(len(tracks))
        p_d: FloatArray | float = params.p_d
        b_fa: FloatArray | float = params.beta_fa
        if self.config.sprt.distance_dependent and params.p_d_bins and tracks:
            x_anchor = np.array([se2_apply_inverse(pose, tr.xy).mean(axis=0)[0] for tr in tracks])
            p_d = rate_at(params.p_d_bins, params.distance_bins_m, params.p_d, x_anchor)
            b_fa = rate_at(params.beta_fa_bins, params.distance_bins_m, params.beta_fa, x_anchor)
        if hits.size:
            inc[hits] = hit_increment(r, _take(p_d, hits), _take(b_fa, hits), self.gamma)
        if miss.any():
            inc[miss] = miss_increment(_take(p_d, miss), params.p_g)
        return inc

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

    def _innovate_pl(self, tr: Track, meas: _Meas, j: int) -> None:
        """Fuse a PL track with measurement ``j`` on the track's part near the measurement,
        spliced back into the whole line."""
        lo, hi = int(meas.offsets[j]), int(meas.offsets[j + 1])
        b_xy, b_cov = meas.xy[lo:hi], meas.cov[lo:hi]
        tr.hits += 1
        lo, hi = window_range(tr.xy, 0, tr.xy.shape[0], bbox(b_xy), PL_WINDOW_MARGIN_M)
        fused = fuse_polylines(
            tr.xy[lo:hi],
            tr.cov[lo:hi],
            b_xy,
            b_cov,
            self._rules[Kind.PL],
            sightings=tr.hits,
            rdp_tolerance_m=self.config.tfm.rdp_tolerance_m,
        )
        tr.xy = np.concatenate([tr.xy[:lo], fused.xy, tr.xy[hi:]])
        tr.cov = np.concatenate([tr.cov[:lo], fused.cov, tr.cov[hi:]])
        tr.refresh()

    def _inside_fov(
        self, packed: _Packed, si: int, associated: BoolArray
    ) -> tuple[BoolArray, BoolArray]:
        """Which PL tracks are inside sensor ``si``'s FOV (spec §6.5): ``(any, for_miss)``.

        ``any`` (used only for the tracks ``associated`` in this cycle, False elsewhere): any
        part of the line inside (it may be longer than the FOV). ``for_miss`` (only for the
        others): at least :data:`PL_MISS_MIN_M` of the line inside the FOV shrunk by
        :data:`FOV_MISS_MARGIN_M` (both for the whole line, by clipping its segments against the
        convex FOV's edges). PO/DL tracks: :func:`lbl.kernels.point_update`.
        """
        if packed.n == 0:
            empty = np.zeros(0, dtype=bool)
            return empty, empty
        start, unit = self._fov_edges[si]
        touches, seen = convex_clip_lengths(
            packed.xy, packed.offsets, self._vrf, start, unit, FOV_MISS_MARGIN_M
        )
        # ≥ 2 m inside the shrunk FOV implies touching the FOV itself
        return touches & associated, (seen >= PL_MISS_MIN_M) & ~associated

    def _associate(self, packed: _Packed, meas: _Meas) -> tuple[IntArray, IntArray, _Residuals]:
        if packed.n == 0 or meas.n == 0:
            return np.zeros(0, np.int64), np.zeros(0, np.int64), _Residuals.empty()
        cost, resid = self._pl_costs(packed, meas)
        rows, cols = (
            optimal_assignment(cost) if self.config.association.optimal else greedy_dense(cost)
        )
        return rows.astype(np.int64), cols.astype(np.int64), _Residuals(resid[rows, cols])

    def _pl_costs(self, packed: _Packed, meas: _Meas) -> tuple[FloatArray, FloatArray]:
        assoc = self.config.association
        nt, nm = packed.n, meas.n
        cost = np.full((nt, nm), np.inf)
        resid = np.full((nt, nm), np.inf)
        # candidate pairs: bounding boxes closer than the gate
        off = meas.offsets
        m_boxes = ragged_boxes(meas.xy, off)
        pair_t, pair_m = box_pairs(packed.box, m_boxes, assoc.pl_gate_m)
        if pair_t.size == 0:
            return cost, resid
        # each track compared on its part near the measurement
        p_xy, p_cov, p_off = window_pieces(
            packed.xy, packed.cov, packed.offsets, pair_t, m_boxes[pair_m], PL_WINDOW_MARGIN_M
        )
        t_lines = PolylineSet.from_arrays(p_xy, p_cov, p_off)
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
        return cost, resid

    def _to_map(self, kind: Kind, row: int) -> None:
        """Hand track ``row`` of ``kind`` (in :attr:`tracks` or :attr:`points`) to the MML."""
        if kind is Kind.PL:
            self._track_to_map(self.tracks[row])
        else:
            self._point_to_map(kind, self.points[kind], row)

    def _track_to_map(self, tr: Track) -> None:
        self.finished.append(
            FinishedTrack(
                id=tr.id,
                kind=tr.kind,
                subtype=tr.subtype,
                xy_f=tr.peak_xy,
                cov_f=tr.peak_cov,
                belief=tr.peak_llr,
                t_ns=tr.peak_t_ns,
                sensors=self._sensor_names(tr.sensors_seen),
                hits=tr.hits,
                width=tr.width,
                diameter=tr.diameter,
                height=tr.height,
            )
        )

    def _point_to_map(self, kind: Kind, st: _PointTracks, row: int) -> None:
        i, f = st.i[row], st.f[row]
        seen = int(i[I_SEEN])
        self.finished.append(
            FinishedTrack(
                id=int(i[I_ID]),
                kind=kind,
                subtype=str(self.cycles.tables[kind].subtype[i[I_SOURCE]]),
                xy_f=st.peak_xy[row].copy(),
                cov_f=st.peak_cov[row].copy(),
                belief=float(f[F_PEAK_LLR]),
                t_ns=int(i[I_PEAK_T_NS]),
                sensors=self._sensor_names({b for b in range(62) if seen >> b & 1}),
                hits=int(i[I_HITS]),
                width=float(f[F_WIDTH]),
                diameter=float(f[F_DIAMETER]),
                height=float(f[F_HEIGHT]),
            )
        )

    def _sensor_names(self, seen: set[int]) -> tuple[str, ...]:
        return tuple(sorted(self.cycles.sensors[i].name for i in seen))

    # ---- outputs --------------------------------------------------------------------------

    def tracks_vrf(self, t_ns: int | None = None) -> dict[Kind, LandmarkTable]:
        """The environment model (level 2) in the vehicle frame at ``t_ns`` (default: the time
        of the last processed cycle): one table per kind with belief = LLR."""
        t = self.time_ns if t_ns is None else t_ns
        pose = self.motion.pose_at(np.array([t]))[0]
        return {kind: self._kind_vrf(kind, pose) for kind in Kind}

    def _kind_vrf(self, kind: Kind, pose: FloatArray) -> LandmarkTable:
        """:meth:`tracks_vrf` of one kind, after giving its tracks their motion noise Q."""
        q = (self._s, self._turn, self._q_pos, self._q_ang, float(pose[0]), float(pose[1]))
        if kind is Kind.PL:
            tracks = self.tracks
            if not tracks:
                return LandmarkTable.empty(kind, Level.TRACK)
            packed = _Packed.of(tracks)
            self._apply_q(tracks, packed, pose)
            xy, cov, offsets = packed.xy, packed.cov, packed.offsets
            ids = np.array([tr.id for tr in tracks], dtype=np.int64)
            subtype = np.array([tr.subtype for tr in tracks], dtype=np.str_)
            stamp = np.array([tr.t_ns for tr in tracks], dtype=np.int64)
            belief = np.array([tr.llr for tr in tracks])
            attr = np.array([[tr.width, tr.diameter, tr.height] for tr in tracks]).T
        else:
            st = self.points[kind]
            if not len(st):
                return LandmarkTable.empty(kind, Level.TRACK)
            xy, cov = point_noise(st.xy, st.cov, st.f, np.arange(len(st)), *q, Q_STEP_M, Q_STEP_RAD)
            offsets = np.arange(len(st) + 1) * st.xy.shape[1]
            ids, stamp = st.i[:, I_ID].copy(), st.i[:, I_T_NS].copy()
            subtype = np.asarray(self.cycles.tables[kind].subtype[st.i[:, I_SOURCE]], dtype=np.str_)
            belief, attr = st.f[:, F_LLR].copy(), st.f[:, F_WIDTH : F_HEIGHT + 1].T.copy()
        n = ids.shape[0]
        return LandmarkTable(
            kind=kind,
            xy=se2_apply_inverse(pose, xy),
            cov=rotate_cov(cov, -pose[2]),
            offsets=offsets,
            ids=ids,
            subtype=subtype,
            timestamp_ns=stamp,
            sensor=np.array([""] * n, dtype=np.str_),
            belief=belief,
            length=np.full(n, np.nan),
            width=attr[0],
            diameter=attr[1],
            height=attr[2],
            level=Level.TRACK,
        )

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


@dataclass(eq=False, slots=True)  # not frozen: built several times per cycle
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


@dataclass(eq=False, slots=True)  # not frozen: built several times per cycle
class _Packed:
    """The geometry of a list of tracks, concatenated (frame F).

    Attributes:
        xy, cov: (V, 2), (V, 2, 2) vertices and their covariances.
        offsets: (T + 1,) first vertex of each track.
        box: (T, 4) bounding boxes.
    """

    xy: FloatArray
    cov: FloatArray
    offsets: IntArray
    box: FloatArray

    @classmethod
    def of(cls, tracks: list[Track], box: FloatArray | None = None) -> _Packed:
        """Pack ``tracks`` (``box``: their boxes, when already at hand)."""
        if not tracks:
            z = np.zeros
            return cls(z((0, 2)), z((0, 2, 2)), z(1, dtype=np.int64), z((0, 4)))
        offsets = np.array(list(accumulate([tr.xy.shape[0] for tr in tracks], initial=0)))
        return cls(
            np.concatenate([tr.xy for tr in tracks]),
            np.concatenate([tr.cov for tr in tracks]),
            offsets,
            np.array([tr.box for tr in tracks]) if box is None else box,
        )

    @property
    def n(self) -> int:
        """Number of tracks T."""
        return int(self.offsets.shape[0] - 1)

    @property
    def vertices(self) -> int:
        """Vertices per track of a PO/DL pack (all tracks of a kind have the same number)."""
        return int(self.offsets[1]) if self.n else 0


@dataclass(eq=False, slots=True)  # not frozen: built several times per cycle
class _Residuals:
    r: FloatArray

    @classmethod
    def empty(cls) -> _Residuals:
        return cls(np.zeros(0))


@dataclass(eq=False, slots=True)  # not frozen: replaced every cycle
class _PointTracks:
    """The PO or DL tracks of one kind as arrays (struct of arrays), in track order, frame F.

    Attributes:
        xy, cov: (T, n, 2), (T, n, 2, 2) vertices and covariances (n = 1 for PO, 2 for DL).
        box: (T, 4) bounding boxes.
        peak_xy, peak_cov: the vertices and covariances at the highest LLR so far.
        f: (T, 7) float state by the ``lbl.kernels.F_*`` columns: path length and turn angle at
            the last Q, LLR, peak LLR, width, diameter, height.
        i: (T, 8) int state by the ``lbl.kernels.I_*`` columns: hits, confirmed, stamp of the
            last change, stamp of the peak (ns), id, creating sensor, the sensors that saw it
            (bit mask), the measurement row that created it.
    """

    xy: FloatArray
    cov: FloatArray
    box: FloatArray
    peak_xy: FloatArray
    peak_cov: FloatArray
    f: FloatArray
    i: IntArray

    @classmethod
    def empty(cls, n: int) -> _PointTracks:
        """No tracks of ``n`` vertices."""
        z = np.zeros
        return cls(
            z((0, n, 2)), z((0, n, 2, 2)), z((0, 4)), z((0, n, 2)), z((0, n, 2, 2)),
            z((0, 7)), z((0, 8), dtype=np.int64),
        )  # fmt: skip

    def __len__(self) -> int:
        return int(self.f.shape[0])

    def take(self, rows: BoolArray | IntArray) -> _PointTracks:
        """The tracks ``rows`` (a mask or indices), copied."""
        return _PointTracks(
            self.xy[rows], self.cov[rows], self.box[rows], self.peak_xy[rows],
            self.peak_cov[rows], self.f[rows], self.i[rows],
        )  # fmt: skip


_NONE = np.zeros(0, dtype=np.int64)
_POSE0 = np.zeros(3)


def _log_rates(
    p_d: FloatArray, beta_fa: FloatArray, p_g: float, gamma: float
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """ln P_D + ln(γ/2), ln β_FA and ln(1 − P_D·P_G) (:func:`lbl.sprt.hit_increment`,
    :func:`lbl.sprt.miss_increment`), element by element."""
    log_hit = np.log(p_d) + np.log(0.5 * gamma)
    return log_hit, np.log(beta_fa), miss_increment(p_d, p_g)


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


def _fuse_attributes(tr: Track, meas: _Meas, j: int) -> None:
    """Running means of a track's width, diameter and height with measurement ``j``'s."""
    for name in ("width", "diameter", "height"):
        new = float(getattr(meas, name)[j])
        old = getattr(tr, name)
        if math.isfinite(new):
            setattr(tr, name, new if not math.isfinite(old) else old + (new - old) / tr.hits)


def _pose4(pose: FloatArray) -> FloatArray:
    """(4,) x, y, cos ψ, sin ψ of a pose, for the kernels' frame changes (:func:`to_local`; an
    array, which numba takes in far less time than a tuple)."""
    yaw = float(pose[2])
    return np.array([float(pose[0]), float(pose[1]), math.cos(yaw), math.sin(yaw)])


def _take(x: FloatArray | float, idx: IntArray | BoolArray) -> FloatArray | float:
    """``x[idx]`` of a per-track array; a constant stays a constant."""
    return x if isinstance(x, float) else x[idx]


__all__ = [
    "FinishedTrack",
    "LlrHistory",
    "TfmStats",
    "Track",
    "TrackingModel",
]
