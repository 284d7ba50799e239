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

The tracks of each kind are kept as arrays (:class:`_PointTracks` for PO and DL,
:class:`_LineTracks` for PL). With greedy association and constant SPRT rates (the default)
the whole cycle loop runs compiled, many cycles per call (:func:`lbl.kernels.run_cycles`);
otherwise each cycle of a kind is two compiled calls from Python (``point_gate`` and
``point_update``, ``line_gate`` and ``line_update``), with the optimal assignment or the
per-track rates in between. Both do the same arithmetic as the step-by-step NumPy they
replaced, and give the same tracks to the bit (``tests/lbl/test_tfm.py``).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from lbl.association import optimal_assignment
from lbl.config import CovarianceMode, FovRule, GateType, SensorConfig, SprtParams, VehicleConfig
from lbl.distances import CUT_EPS_M, MIN_OVERLAP_M, PolylineSet
from lbl.errors import ConfigError
from lbl.frames import FloatArray, rotate_cov, se2_apply, se2_apply_inverse
from lbl.innovation import MIN_VERTEX_SPACING_M, UpdateRule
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
    FIN_FLOATS,
    FIN_INTS,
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
    T_DELETED_CONFIRMED,
    T_DELETED_TENTATIVE,
    line_gate,
    line_noise,
    line_update,
    point_gate,
    point_noise,
    point_update,
    ragged_take,
    run_cycles,
)
from lbl.landmarks import IntArray, Kind, LandmarkTable, Level, TrackArrays
from lbl.motion import MotionBuffer
from lbl.sml import MeasurementCycles
from lbl.sprt import SprtThresholds, initial_llr, miss_increment, rate_at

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
#: The compiled cycle loop runs at most this many cycles per call (progress in between).
LOOP_CHUNK = 4096


#: Vertices per landmark of PO and DL.
POINT_VERTICES = {Kind.PO: 1, Kind.DL: 2}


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
        if len(cycles.sensors) > MAX_SENSORS:
            raise ConfigError(
                f"{len(cycles.sensors)} sensors configured; the tracker supports at most "
                f"{MAX_SENSORS}"
            )
        self.config = config
        self.cycles = cycles
        self.motion = motion
        self.thresholds = SprtThresholds.from_config(config.sprt)
        self.gamma = config.association.gamma
        self.tracks = _no_tracks()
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
        self._rate_vectors: dict[int, tuple[SprtParams, FloatArray]] = {}
        self._greedy = not config.association.optimal
        self._consts, self._opts = self._kernel_options()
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
        # the per-cycle values as Python scalars and each sensor's kinds with their SPRT
        # parameters and row offsets (the loop over the cycles reads them without NumPy)
        self._cyc_t: list[int] = cycles.t_meas_ns.tolist()
        self._cyc_sensor: list[int] = cycles.sensor.tolist()
        self._cyc_s: list[float] = np.asarray(self._path_s).tolist()
        self._cyc_turn: list[float] = np.asarray(self._path_turn).tolist()
        self._vrf_all = np.column_stack(
            [self._pose[:, 0], self._pose[:, 1], np.cos(self._pose[:, 2]), np.sin(self._pose[:, 2])]
        )
        self._win_lo, self._win_hi = self._all_windows()
        row_lists = {k: off.tolist() for k, off in cycles.row_offsets.items()}
        self._plan = [
            tuple((kind, kc.sprt, row_lists[kind]) for kind, kc in s.kinds.items())
            for s in cycles.sensors
        ]
        # the PL measurements of every cycle as polyline sets (arc lengths per cycle, exactly as
        # a set of that cycle alone), sliced per cycle by the PL kernels
        self._pl_meas = self._line_set()
        # the whole cycle loop compiled where the configuration allows it
        self._loop = self._loop_arrays()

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
        if self._loop is not None:
            end = int(np.searchsorted(c.t_meas_ns, t_ns, side="right"))
            while self._cursor < end:
                self._run_compiled(min(end, self._cursor + LOOP_CHUNK))
                if progress is not None:
                    progress(self._cursor)
            return
        while self._cursor < len(c) and c.t_meas_ns[self._cursor] <= t_ns:
            self.process_cycle(self._cursor)
            self._cursor += 1
            if progress is not None:
                progress(self._cursor)

    def _run_compiled(self, end: int) -> None:
        """Cycles ``_cursor`` … ``end − 1`` in one compiled call (:func:`run_cycles`): the
        same work as :meth:`process_cycle` on each, for greedy association and constant SPRT
        rates."""
        assert self._loop is not None
        tr = self.tracks
        po, dl, pl = (_state_tuple(tr[k]) for k in Kind)
        horizon = np.array([self.config.tfm.horizon_x_m, HORIZON_CHECK_M, self._s_pruned])
        by_sensor = np.zeros(len(self.cycles.sensors), dtype=np.int64)
        po, dl, pl, next_id, pruned, totals, flat = run_cycles(
            po, dl, pl, self._cursor, end, self._loop, horizon, self._next_id, by_sensor
        )
        self.tracks = {Kind.PO: _PointTracks(*po), Kind.DL: _PointTracks(*dl),
                       Kind.PL: _LineTracks(*pl)}  # fmt: skip
        self._next_id, self._s_pruned = int(next_id), float(pruned)
        last = end - 1
        self._t_ns, self._s, self._turn = self._cyc_t[last], self._cyc_s[last], self._cyc_turn[last]
        self.stats.cycles += end - self._cursor
        self._cursor = end
        self._add_totals(totals, by_sensor)
        hist_i, hist_f, fin_i, fin_f = flat
        kinds = list(Kind)
        for (t, i, k), v in zip(hist_i.reshape(-1, 3).tolist(), hist_f.tolist(), strict=True):
            self._hist.append((t, i, v, kinds[k].value))
        self._finish_flat(fin_i, fin_f)

    def _finish_flat(self, fin_i: IntArray, fin_f: FloatArray) -> None:
        """Hand the tracks :func:`run_cycles` finished to the MML, decoding its flat ints and
        floats (``lbl.kernels._finish``)."""
        kinds, a, b = list(Kind), 0, 0
        while a < fin_i.size:
            kind, _, n = fin_i[a : a + 3].tolist()
            ints = fin_i[a + 3 : a + FIN_INTS]
            f = fin_f[b : b + FIN_FLOATS]
            xy = fin_f[b + FIN_FLOATS : b + FIN_FLOATS + 2 * n].reshape(n, 2)
            cov = fin_f[b + FIN_FLOATS + 2 * n : b + FIN_FLOATS + 6 * n].reshape(n, 2, 2)
            self._finish_track(kinds[kind], xy, cov, f, ints)
            a, b = a + FIN_INTS, b + FIN_FLOATS + 6 * n

    def _add_totals(self, totals: IntArray, by_sensor: IntArray) -> None:
        """Add the per-kind totals of :func:`run_cycles` to the statistics (the bumps of
        :meth:`_end_cycle`, in kind order)."""
        st = self.stats
        for kind, row in zip(Kind, totals.tolist(), strict=True):
            k = kind.value
            if row[C_ACTIVE]:
                TfmStats.bump(st.hits, k, row[C_HITS])
                TfmStats.bump(st.misses, k, row[C_MISSES])
            st.llr_capped += row[C_CAPPED]
            named = ((st.confirmed, C_CONFIRMED), (st.created, C_CREATED),
                     (st.deleted_tentative, T_DELETED_TENTATIVE),
                     (st.deleted_confirmed, T_DELETED_CONFIRMED))  # fmt: skip
            for d, col in named:
                if row[col]:
                    TfmStats.bump(d, k, row[col])
        for sensor, n in zip(self.cycles.sensors, by_sensor.tolist(), strict=True):
            if n:
                TfmStats.bump(st.created_by_sensor, sensor.name, n)

    def _loop_arrays(self) -> tuple[Any, ...] | None:
        """The drive's arguments of :func:`run_cycles` (None: the configuration needs the
        per-cycle path: optimal association or distance-dependent SPRT rates)."""
        cycles, kinds = self.cycles, list(Kind)
        if not self._greedy or any(self._rates_per_track(p) for e in self._plan for _, p, _ in e):
            return None
        n_s, n_c = len(cycles.sensors), len(cycles)
        plan = np.full((n_s, len(kinds)), -1, dtype=np.int64)
        rates = np.zeros((n_s, len(kinds), 4))
        for si, entries in enumerate(self._plan):
            for p, (kind, params, _) in enumerate(entries):
                plan[si, p] = kinds.index(kind)
                rates[si, kinds.index(kind)] = self._rate_vector(params)
        row_off = np.zeros((len(kinds), n_c + 1), dtype=np.int64)
        for kind, off in cycles.row_offsets.items():
            row_off[kinds.index(kind)] = off
        start = [e[0] for e in self._fov_edges]
        edge_off = np.concatenate([[0], np.cumsum([len(e) for e in start])]).astype(np.int64)
        cyc = np.column_stack([cycles.t_meas_ns, cycles.sensor]).astype(np.int64)
        path = np.column_stack([self._path_s, self._path_turn]).astype(np.float64)
        pts = [self._meas_arrays(k) for k in (Kind.PO, Kind.DL)]
        consts_pt = np.stack([self._consts[Kind.PO], self._consts[Kind.DL]])
        opts = np.stack([self._opts[k] for k in kinds])
        return (
            cyc, path, np.ascontiguousarray(self._pose, dtype=np.float64), self._vrf_all,
            self._win_lo, self._win_hi, plan, row_off, rates,
            np.concatenate([np.zeros((0, 2)), *start]),
            np.concatenate([np.zeros((0, 2)), *(e[1] for e in self._fov_edges)]), edge_off,
            *pts, self._line_meas_arrays(), consts_pt, self._consts[Kind.PL], opts,
        )  # fmt: skip

    def run(self, progress: Callable[[int], None] | None = None) -> list[FinishedTrack]:
        """Process the whole drive and flush the MML; returns every finished track."""
        self.run_until(np.iinfo(np.int64).max, progress)
        return self.finish()

    def finish(self) -> list[FinishedTrack]:
        """Hand every remaining confirmed track to the MML (the drive ended)."""
        for kind in Kind:
            st = self.tracks[kind]
            for r, confirmed in enumerate(st.i[:, I_CONFIRMED].tolist()):
                if confirmed:
                    self._to_map(kind, st, r)
                else:
                    TfmStats.bump(self.stats.tentative_at_end, kind.value)
        self.tracks = _no_tracks()
        return self.finished

    def track_count(self, kind: Kind) -> int:
        """Number of level-2 tracks of ``kind`` (tentative and confirmed)."""
        return len(self.tracks[kind])

    # ---- one cycle ------------------------------------------------------------------------

    def process_cycle(self, c: int) -> None:
        """Gating → distances → association → SPRT → innovation for cycle ``c``."""
        t, si = self._cyc_t[c], self._cyc_sensor[c]
        sensor = self.cycles.sensors[si]
        pose = self._pose[c]
        self._advance(pose, self._cyc_s[c], self._cyc_turn[c], t)
        self.stats.cycles += 1
        self._near_win = (self._win_lo[c], self._win_hi[c])
        self._vrf = self._vrf_all[c]
        for kind, params, off in self._plan[si]:
            rows = (off[c], off[c + 1])
            if kind is Kind.PL:
                out = self._cycle_lines(params, si, rows, pose, t)
            else:
                out = self._cycle_points(kind, params=params, si=si, rows=rows, pose=pose, t=t)
            if out is not None:
                self._end_cycle(kind, sensor, out, t)

    def _advance(self, pose: FloatArray, s: float, turn: float, t: int) -> None:
        """Move the clock; every metre travelled, drop the tracks behind the horizon."""
        self._t_ns, self._s, self._turn = t, s, turn
        if self._s - self._s_pruned < HORIZON_CHECK_M:
            return
        self._s_pruned = self._s
        horizon = self.config.tfm.horizon_x_m
        for kind in Kind:
            st = self.tracks[kind]
            if not len(st):
                continue
            # x_VRF = cos ψ (x − x₀) + sin ψ (y − y₀) of the box corner farthest ahead: the
            # larger term of either x and of either y (the corners are all pairs)
            dx, dy = st.box[:, 0::2] - float(pose[0]), st.box[:, 1::2] - float(pose[1])
            c, sn = math.cos(float(pose[2])), math.sin(float(pose[2]))
            behind = (c * dx).max(axis=1) + (sn * dy).max(axis=1) < horizon
            if not behind.any():
                continue
            for i in np.flatnonzero(behind).tolist():
                if st.i[i, I_CONFIRMED]:
                    self._to_map(kind, st, i)
                else:
                    TfmStats.bump(self.stats.deleted_tentative, kind.value)
            self.tracks[kind] = st.take(~behind)

    def _window(self, si: int) -> tuple[FloatArray, FloatArray]:
        """The bounding box ``(lo, hi)`` of sensor ``si``'s FOV grown by the association
        margin, in frame F (once per cycle, for all its kinds): tracks whose boxes do not meet
        it skip the cycle (a cheap pre-selection; the exact FOV test follows)."""
        assert self._near_win is not None  # set by process_cycle (:meth:`_all_windows`)
        return self._near_win

    def _all_windows(self) -> tuple[FloatArray, FloatArray]:
        """:meth:`_window` of every cycle at once, (C, 2) lo and hi: the bounding box of the
        sensor's FOV placed with the cycle's pose (the arithmetic of
        :func:`lbl.frames.se2_apply`), grown by ``NEAR_MARGIN_M``."""
        n = len(self.cycles)
        lo, hi = np.full((n, 2), np.inf), np.full((n, 2), -np.inf)
        v = self._vrf_all
        for si, sensor in enumerate(self.cycles.sensors):
            c = np.flatnonzero(self.cycles.sensor == si)
            fov = np.asarray(sensor.fov_vrf, dtype=np.float64)
            if not (c.size and fov.size):
                continue
            px, py, co, sn = (v[c, k, None] for k in range(4))
            x = px + co * fov[:, 0] - sn * fov[:, 1]
            y = py + sn * fov[:, 0] + co * fov[:, 1]
            lo[c] = np.column_stack([x.min(axis=1), y.min(axis=1)]) - NEAR_MARGIN_M
            hi[c] = np.column_stack([x.max(axis=1), y.max(axis=1)]) + NEAR_MARGIN_M
        return lo, hi

    def _cycle_points(
        self,
        kind: Kind,
        *,
        params: SprtParams,
        si: int,
        rows: tuple[int, int],
        pose: FloatArray,
        t: int,
    ) -> _CycleResult | None:
        """One cycle of the PO or DL tracks, called from Python (optimal association or
        distance-dependent SPRT rates; :func:`lbl.kernels.run_cycles` runs the others):
        :func:`~lbl.kernels.point_gate` (near-FOV pick, Q, costs, greedy association), the
        optimal assignment and the rates here, then :func:`~lbl.kernels.point_update` (FOV
        test, SPRT, innovation, attributes, LLR with peaks, new tracks). ``None`` when nothing
        was near and nothing seen."""
        st, (lo, hi) = self.tracks[kind], rows
        assert isinstance(st, _PointTracks)
        m_n, v0 = hi - lo, int(self._meas_offsets[kind][lo])
        c, o = self._consts[kind], self._opts[kind]
        xy_all, cov_all = self._xy_f[kind], self._cov_f[kind]
        win_lo, win_hi = self._window(si)
        near, cost, resid, swapped, pt, pm = point_gate(
            st.xy, st.cov, st.box, st.f, win_lo, win_hi, self._s, self._turn, c[K_Q_POS],
            c[K_Q_ANG], float(pose[0]), float(pose[1]), Q_STEP_M, Q_STEP_RAD, xy_all, cov_all,
            v0, m_n, bool(o[O_INNOVATION]), bool(o[O_RECT]), c[K_RECT_LX], c[K_RECT_LY],
            self.gamma, self._greedy,
        )  # fmt: skip
        if m_n == 0 and near.size == 0:
            return None
        if not self._greedy and near.size and m_n:
            pt, pm = (a.astype(np.int64) for a in optimal_assignment(cost))
        log_hit, log_fa, miss_inc = self._rate_arrays(params, st, near, pose, si)
        start, unit = self._fov_edges[si]
        th = self.thresholds
        out = point_update(
            _state_tuple(st), near, pt, pm, resid, swapped, (xy_all, cov_all, self._attr[kind]),
            lo, v0, m_n, self._vrf, start, unit, FOV_MISS_MARGIN_M, bool(o[O_MISS_ANY]),
            log_hit, log_fa, miss_inc, t, si, (th.delete, th.confirm, th.cap), int(o[O_METHOD]),
            c[K_ALPHA], float(self._rate_vector(params)[3]), self._next_id, self._s, self._turn,
            self._llr_every,
        )  # fmt: skip
        return _PointTracks(*out[:7]), out[7], out[8]

    def _cycle_lines(
        self, params: SprtParams, si: int, rows: tuple[int, int], pose: FloatArray, t: int
    ) -> _CycleResult | None:
        """One cycle of the PL tracks, called from Python (as :meth:`_cycle_points`):
        :func:`lbl.kernels.line_gate` (near-FOV pick,
        Q, the PL distance on each track's part near a measurement, gate and overhang rule,
        greedy association), the optimal assignment and the rates here when asked, then
        :func:`lbl.kernels.line_update` (FOV test, SPRT, the PL update with overhangs,
        attributes, LLR with peaks, new tracks)."""
        st, pl, (lo, hi) = self.tracks[Kind.PL], self._pl_meas, rows
        assert isinstance(st, _LineTracks) and pl is not None
        innovation = self.config.association.covariance is CovarianceMode.INNOVATION
        win_lo, win_hi = self._window(si)
        consts, off_all = self._consts[Kind.PL], self._meas_offsets[Kind.PL]
        near, cost, resid, pt, pm = line_gate(
            st.xy, st.cov, st.off, st.box, st.f, win_lo, win_hi, self._vrf, self._s,
            self._turn, consts, pl.xy, pl.cov, off_all, pl.s_vert, pl.seg_dir, pl.tangent,
            pl.length, self._attr[Kind.PL][0], lo, hi, innovation, self._greedy,
        )  # fmt: skip
        if hi == lo and near.size == 0:
            return None
        if not self._greedy and near.size and hi > lo:
            pt, pm = (a.astype(np.int64) for a in optimal_assignment(cost))
        log_hit, log_fa, miss_inc = self._rate_arrays(params, st, near, pose, si)
        start, unit = self._fov_edges[si]
        out = line_update(
            _state_tuple(st), near, pt, pm, resid, (pl.xy, pl.cov, off_all, self._attr[Kind.PL]),
            lo, hi, self._vrf, start, unit, consts, log_hit, log_fa, miss_inc,
            float(self._rate_vector(params)[3]), int(self._opts[Kind.PL][O_METHOD]),
            self._llr_every, t, si, self._next_id, self._s, self._turn,
        )  # fmt: skip
        return _LineTracks(*out[:9]), out[9], out[10]

    def _end_cycle(self, kind: Kind, sensor: SensorConfig, out: _CycleResult, t: int) -> None:
        """Statistics, LLR history and deletions of a cycle of ``kind``; its new tracks."""
        new, flags, counts = out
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
        if c[C_SAMPLED]:
            for r in np.flatnonzero(flags & FLAG_SAMPLED).tolist():
                self._hist.append((t, int(new.i[r, I_ID]), float(new.f[r, F_LLR]), k))
        if c[C_DELETED]:
            keep = (flags & FLAG_DELETED) == 0
            for r in np.flatnonzero(~keep).tolist():
                if new.i[r, I_CONFIRMED]:
                    self._to_map(kind, new, r)
                    TfmStats.bump(st.deleted_confirmed, k)
                else:
                    TfmStats.bump(st.deleted_tentative, k)
            new = new.take(keep)
        self.tracks[kind] = new

    def _kernel_options(self) -> tuple[dict[Kind, FloatArray], dict[Kind, IntArray]]:
        """The constants (``lbl.kernels.K_*`` for PO/DL, ``L_*`` for PL) and options
        (``O_*``) of the cycle kernels, per kind."""
        a, th, tfm = self.config.association, self.thresholds, self.config.tfm
        consts: dict[Kind, FloatArray] = {}
        opts: dict[Kind, IntArray] = {}
        for kind in Kind:
            rule = self._rules[kind]
            opts[kind] = np.array([
                a.covariance is CovarianceMode.INNOVATION, a.gate is GateType.RECTANGULAR,
                tfm.miss_rule is FovRule.ANY, rule.code, self._llr_every,
            ], dtype=np.int64)  # fmt: skip
            if kind is Kind.PL:
                continue
            consts[kind] = np.array([
                self._q_pos, self._q_ang, Q_STEP_M, Q_STEP_RAD, a.rect_lx_m, a.rect_ly_m,
                self.gamma, FOV_MISS_MARGIN_M, th.delete, th.confirm, th.cap, float(rule.alpha),
            ])  # fmt: skip
        consts[Kind.PL] = np.array([
            self._q_pos, self._q_ang, Q_STEP_M, Q_STEP_RAD, a.pl_gate_m, PL_WINDOW_MARGIN_M,
            PL_OVERHANG_MIN_M, math.cos(math.radians(PL_MAX_OVERHANG_TURN_DEG)),
            FOV_MISS_MARGIN_M, PL_MISS_MIN_M, th.delete, th.confirm, th.cap,
            float(self._rules[Kind.PL].alpha), tfm.rdp_tolerance_m, MIN_VERTEX_SPACING_M,
            CUT_EPS_M, MIN_OVERLAP_M, a.pl_width_gate_m,
        ])  # fmt: skip
        return consts, opts

    def _rate_arrays(
        self,
        params: SprtParams,
        st: _PointTracks | _LineTracks,
        near: IntArray,
        pose: FloatArray,
        si: int,
    ) -> tuple[FloatArray, FloatArray, FloatArray]:
        """ln P_D + ln(γ/2), ln β_FA and the miss increment for the cycle kernels: with
        distance-dependent rates per track ``near`` of ``st``, taken at the distance of its
        anchor (the mean of its vertices) from the mounting point of sensor ``si`` (the bins
        of :mod:`lbl.sprtfit`), else one constant each (the arithmetic of
        :func:`lbl.sprt.hit_increment` and :func:`lbl.sprt.miss_increment`)."""
        if not self._rates_per_track(params):
            rv = self._rate_vector(params)
            return rv[0:1], rv[1:2], rv[2:3]
        m = self.cycles.sensors[si].mounting
        anchor = np.array(
            [se2_apply_inverse(pose, st.vertices(int(t))).mean(axis=0) for t in near]
        ).reshape(-1, 2)
        r = np.hypot(anchor[:, 0] - m.x, anchor[:, 1] - m.y)
        p_d = rate_at(params.p_d_bins, params.distance_bins_m, params.p_d, r)
        b_fa = rate_at(params.beta_fa_bins, params.distance_bins_m, params.beta_fa, r)
        return _log_rates(p_d, b_fa, params.p_g, self.gamma)

    def _rates_per_track(self, params: SprtParams) -> bool:
        """Whether the SPRT rates of ``params`` depend on each track's distance (else they are
        one constant vector, :meth:`_rate_vector`)."""
        return bool(self.config.sprt.distance_dependent and params.p_d_bins)

    def _rate_vector(self, params: SprtParams) -> FloatArray:
        """(4,) the constant SPRT terms of the cycle kernels: ln P_D + ln(γ/2), ln β_FA, the
        miss increment and ln L0."""
        entry = self._rate_vectors.get(id(params))  # by identity: hashing the fields is slow
        if entry is not None and entry[0] is params:
            return entry[1]
        log_hit, log_fa, miss_inc = _log_rates(
            np.array([params.p_d]), np.array([params.beta_fa]), params.p_g, self.gamma
        )
        rv = np.array([log_hit[0], log_fa[0], miss_inc[0], initial_llr(params, self.config.sprt)])
        self._rate_vectors[id(params)] = (params, rv)
        return rv

    def _line_set(self) -> PolylineSet | None:
        """The PL measurements of every cycle in F as one polyline set (arc lengths per cycle,
        exactly as a set of that cycle alone; None without PL measurements)."""
        if Kind.PL not in self.cycles.tables:
            return None
        return PolylineSet.from_arrays(
            self._xy_f[Kind.PL],
            self._cov_f[Kind.PL],
            self.cycles.tables[Kind.PL].offsets,
            groups=self.cycles.row_offsets[Kind.PL],
        )

    def _meas_arrays(self, kind: Kind) -> tuple[FloatArray, FloatArray, FloatArray, IntArray]:
        """The measurements of a PO or DL kind for :func:`run_cycles`: vertices and
        covariances in F, attributes (3, R) and vertex offsets (empty without the kind)."""
        if kind not in self._xy_f:
            return np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros((3, 0)), np.zeros(1, np.int64)
        return self._xy_f[kind], self._cov_f[kind], self._attr[kind], self._meas_offsets[kind]

    def _line_meas_arrays(self) -> tuple[Any, ...]:
        """The PL measurements for :func:`run_cycles`: the polyline set's vertices,
        covariances, offsets, arc lengths, directions, tangents, lengths, and the attributes."""
        pl = self._pl_meas
        if pl is None:
            z2 = np.zeros((0, 2))
            return (z2, np.zeros((0, 2, 2)), np.zeros(1, np.int64), np.zeros(0), z2, z2,
                    np.zeros(0), np.zeros((3, 0)))  # fmt: skip
        off = self._meas_offsets[Kind.PL]
        return (pl.xy, pl.cov, off, pl.s_vert, pl.seg_dir, pl.tangent, pl.length,
                self._attr[Kind.PL])  # fmt: skip

    def _to_map(self, kind: Kind, st: _PointTracks | _LineTracks, row: int) -> None:
        """Hand track ``row`` of ``st`` to the MML with its values at the highest LLR."""
        xy, cov = st.peak(row)
        self._finish_track(kind, xy, cov, st.f[row], st.i[row])

    def _finish_track(
        self, kind: Kind, xy: FloatArray, cov: FloatArray, f: FloatArray, i: IntArray
    ) -> None:
        """Hand a track to the MML: its peak vertices and covariances, float and int state."""
        seen = int(i[I_SEEN])
        self.finished.append(
            FinishedTrack(
                id=int(i[I_ID]),
                kind=kind,
                subtype=str(self.cycles.tables[kind].subtype[i[I_SOURCE]]),
                xy_f=xy,
                cov_f=cov,
                belief=float(f[F_PEAK_LLR]),
                t_ns=int(i[I_PEAK_T_NS]),
                sensors=tuple(
                    sorted(s.name for b, s in enumerate(self.cycles.sensors) if seen >> b & 1)
                ),
                hits=int(i[I_HITS]),
                width=float(f[F_WIDTH]),
                diameter=float(f[F_DIAMETER]),
                height=float(f[F_HEIGHT]),
            )
        )

    # ---- outputs --------------------------------------------------------------------------

    def tracks_vrf(self, t_ns: int | None = None) -> dict[Kind, LandmarkTable]:
        """The environment model (level 2) in the vehicle frame at ``t_ns`` (default: the time
        of the last processed cycle): one table per kind with belief = LLR, after giving every
        track its motion noise Q."""
        t = self.time_ns if t_ns is None else t_ns
        pose = self.motion.pose_at(np.array([t]))[0]
        return {kind: self._kind_vrf(kind, pose) for kind in Kind}

    def observed_vrf(self, t_ns: int, min_llr: float) -> dict[Kind, TrackArrays]:
        """The tracks with LLR ≥ ``min_llr`` in the vehicle frame at ``t_ns``, with their
        motion noise Q, as plain arrays per kind (what the particle filter reads each step;
        :meth:`tracks_vrf` without building tables)."""
        pose = np.array(self.motion.pose_of(t_ns))
        picked = []
        for kind, st in self.tracks.items():  # items: no enum hashing (a few µs each)
            if len(st):
                rows = np.flatnonzero(st.f[:, F_LLR] >= min_llr)
                if rows.size:
                    picked.append((kind, rows))
        return self._arrays_vrf(pose, picked)

    def _arrays_vrf(
        self, pose: FloatArray, picked: list[tuple[Kind, IntArray]]
    ) -> dict[Kind, TrackArrays]:
        """The tracks ``rows`` of each picked kind after Q, moved into the vehicle frame at
        ``pose`` (one frame change for all kinds: the arithmetic is per vertex)."""
        out = _NO_TRACKS_OBSERVED.copy()
        if not picked:
            return out
        noised = [self._noised(kind, pose, rows) for kind, rows in picked]
        xy = se2_apply_inverse(pose, _joined([n[0] for n in noised]))
        cov = rotate_cov(_joined([n[1] for n in noised]), -pose[2])
        v = 0
        for (kind, rows), (k_xy, _, offsets) in zip(picked, noised, strict=True):
            n = k_xy.shape[0]
            belief = self.tracks[kind].f[rows, F_LLR]
            out[kind] = TrackArrays(xy[v : v + n], cov[v : v + n], offsets, belief)
            v += n
        return out

    def _noised(
        self, kind: Kind, pose: FloatArray, rows: IntArray
    ) -> tuple[FloatArray, FloatArray, IntArray]:
        """The vertices, covariances and vertex offsets of the tracks ``rows`` of ``kind`` in
        frame F after their motion noise Q (given in place)."""
        st = self.tracks[kind]
        q = (self._s, self._turn, self._q_pos, self._q_ang, float(pose[0]), float(pose[1]))
        if isinstance(st, _LineTracks):
            xy, cov, off = line_noise(st.xy, st.cov, st.off, st.f, rows, *q, Q_STEP_M, Q_STEP_RAD)
            return xy, cov, off
        xy, cov = point_noise(st.xy, st.cov, st.f, rows, *q, Q_STEP_M, Q_STEP_RAD)
        return xy, cov, np.arange(rows.size + 1) * st.xy.shape[1]

    def _kind_vrf(self, kind: Kind, pose: FloatArray) -> LandmarkTable:
        st = self.tracks[kind]
        n = len(st)
        if not n:
            return _NO_TRACKS_VRF[kind]
        a = self._arrays_vrf(pose, [(kind, np.arange(n))])[kind]
        table = self.cycles.tables.get(kind)
        subtype = np.zeros(n, dtype=np.str_) if table is None else table.subtype[st.i[:, I_SOURCE]]
        return LandmarkTable(
            kind=kind,
            xy=a.xy,
            cov=a.cov,
            offsets=a.offsets,
            ids=st.i[:, I_ID].copy(),
            subtype=np.asarray(subtype, dtype=np.str_),
            timestamp_ns=st.i[:, I_T_NS].copy(),
            sensor=np.array([""] * n, dtype=np.str_),
            belief=a.belief,
            length=np.full(n, np.nan),
            width=st.f[:, F_WIDTH].copy(),
            diameter=st.f[:, F_DIAMETER].copy(),
            height=st.f[:, F_HEIGHT].copy(),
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


# ---- the tracks as arrays ---------------------------------------------------------------

#: Bits of the sensor mask of a track (``lbl.kernels.I_SEEN``).
MAX_SENSORS = 62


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

    def vertices(self, row: int) -> FloatArray:
        """(n, 2) the vertices of track ``row``."""
        return np.asarray(self.xy[row], dtype=np.float64)

    def peak(self, row: int) -> tuple[FloatArray, FloatArray]:
        """(n, 2), (n, 2, 2) copies of track ``row``'s vertices and covariances at its peak."""
        return self.peak_xy[row].copy(), self.peak_cov[row].copy()

    def take(self, rows: BoolArray) -> _PointTracks:
        """The tracks where ``rows`` is True, copied."""
        return _PointTracks(
            self.xy[rows], self.cov[rows], self.box[rows], self.peak_xy[rows],
            self.peak_cov[rows], self.f[rows], self.i[rows],
        )  # fmt: skip


@dataclass(eq=False, slots=True)  # not frozen: replaced every cycle
class _LineTracks:
    """The PL tracks as ragged arrays, in track order, frame F.

    Attributes:
        xy, cov, off: (V, 2), (V, 2, 2) vertices and covariances; (T + 1,) first vertex of
            every track.
        peak_xy, peak_cov, peak_off: the same of the lines at their highest LLR so far.
        box, f, i: as :class:`_PointTracks`.
    """

    xy: FloatArray
    cov: FloatArray
    off: IntArray
    peak_xy: FloatArray
    peak_cov: FloatArray
    peak_off: IntArray
    box: FloatArray
    f: FloatArray
    i: IntArray

    @classmethod
    def empty(cls) -> _LineTracks:
        """No tracks."""
        z, zi = np.zeros, np.zeros(1, dtype=np.int64)
        return cls(
            z((0, 2)), z((0, 2, 2)), zi, z((0, 2)), z((0, 2, 2)), zi.copy(), z((0, 4)),
            z((0, 7)), z((0, 8), dtype=np.int64),
        )  # fmt: skip

    def __len__(self) -> int:
        return int(self.f.shape[0])

    def vertices(self, row: int) -> FloatArray:
        """(n, 2) the vertices of track ``row``."""
        return self.xy[self.off[row] : self.off[row + 1]]

    def peak(self, row: int) -> tuple[FloatArray, FloatArray]:
        """Copies of track ``row``'s vertices and covariances at its peak."""
        a, b = self.peak_off[row], self.peak_off[row + 1]
        return self.peak_xy[a:b].copy(), self.peak_cov[a:b].copy()

    def take(self, rows: BoolArray) -> _LineTracks:
        """The tracks where ``rows`` is True, copied."""
        idx = np.flatnonzero(rows)
        xy, cov, off = ragged_take(self.xy, self.cov, self.off, idx)
        pxy, pcov, poff = ragged_take(self.peak_xy, self.peak_cov, self.peak_off, idx)
        return _LineTracks(xy, cov, off, pxy, pcov, poff, self.box[idx], self.f[idx], self.i[idx])


#: The result of a cycle of one kind: the new tracks, their ``FLAG_*`` and the ``C_*`` counts.
_CycleResult = tuple[_PointTracks | _LineTracks, IntArray, IntArray]


def _no_tracks() -> dict[Kind, _PointTracks | _LineTracks]:
    tracks: dict[Kind, _PointTracks | _LineTracks] = {
        k: _PointTracks.empty(n) for k, n in POINT_VERTICES.items()
    }
    tracks[Kind.PL] = _LineTracks.empty()
    return tracks


#: The tracks of a kind when none is observed (arrays are not written to, so one serves all).
_NO_TRACK_ARRAYS = TrackArrays(
    np.zeros((0, 2)), np.zeros((0, 2, 2)), np.zeros(1, np.int64), np.zeros(0)
)

#: :meth:`TrackingModel.observed_vrf` when no kind has tracks above the threshold.
_NO_TRACKS_OBSERVED = dict.fromkeys(Kind, _NO_TRACK_ARRAYS)


def _joined(parts: list[FloatArray]) -> FloatArray:
    """The arrays concatenated along their first axis (the one array itself when alone)."""
    return parts[0] if len(parts) == 1 else np.concatenate(parts)


#: The environment model of a kind without tracks (tables are immutable, so one serves all).
_NO_TRACKS_VRF = {k: LandmarkTable.empty(k, Level.TRACK) for k in Kind}


# ---- small helpers ----------------------------------------------------------------------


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


def _state_tuple(st: _PointTracks | _LineTracks) -> tuple[Any, ...]:
    """The state arrays of a kind's tracks in field order (the state tuples of
    :func:`run_cycles`)."""
    if isinstance(st, _LineTracks):
        return (st.xy, st.cov, st.off, st.peak_xy, st.peak_cov, st.peak_off, st.box, st.f, st.i)
    return (st.xy, st.cov, st.box, st.peak_xy, st.peak_cov, st.f, st.i)


def _pose4(pose: FloatArray) -> FloatArray:
    """(4,) x, y, cos ψ, sin ψ of a pose, for the kernels' frame changes (:func:`to_local`; an
    array, which numba takes in far less time than a tuple)."""
    yaw = float(pose[2])
    return np.array([float(pose[0]), float(pose[1]), math.cos(yaw), math.sin(yaw)])


__all__ = [
    "FinishedTrack",
    "LlrHistory",
    "TfmStats",
    "TrackingModel",
]
