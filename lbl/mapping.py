"""The mapping phase: TFM over a drive, then the Map Management Layer (spec §6.7).

The MML receives confirmed tracks with the values of their highest LLR and places them on the
earth with the global pose of that moment: VRF→ENU→(WGS84 at the I/O edge). In ENU it then
(:func:`manage_map`) fuses PO/DL landmarks written more than once (:func:`merge_revisits`), drops
those that later passes did not confirm again (:func:`check_passes`), and joins the PL landmarks
that are fragments of one solid line (:func:`merge_polylines`): occlusion and FOV cuts end a
polyline track, and the next piece of the same line starts a new one.
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np
import shapely
from numpy.typing import NDArray
from scipy.spatial import cKDTree

from lbl import __version__
from lbl.association import greedy_pairs
from lbl.config import AssociationConfig, PlMergeConfig, PositionUpdate, VehicleConfig
from lbl.distances import (
    cost_matrix,
    euclidean_vertex_distance,
    pl_distances,
    point_at_arclength,
    polyline_geoms,
)
from lbl.drive import Drive, EgoMotion, GnssTrack
from lbl.errors import InputError
from lbl.frames import (
    LocalFrame,
    bearing_to_yaw,
    rotate_cov,
    se2_apply,
    se2_apply_inverse,
    wrap_angle,
)
from lbl.geometry import points_in_convex_polygon, rdp_indices, unit_rows
from lbl.innovation import UpdateRule, fuse_polylines
from lbl.landmarks import (
    FloatArray,
    IntArray,
    Kind,
    Landmark,
    LandmarkMap,
    LandmarkTable,
    Level,
    MapMetadata,
    polyline_length,
)
from lbl.motion import MotionBuffer, without_standstill_turns
from lbl.sml import prepare_cycles
from lbl.tfm import FinishedTrack, LlrHistory, TfmStats, TrackingModel

BoolArray = NDArray[np.bool_]

#: Below this speed (m/s) GNSS course over ground is meaningless and is held.
COURSE_MIN_SPEED = 0.5


class MotionSource(enum.Enum):
    """What moves the tracks and places the map (spec §1)."""

    REFERENCE = "reference"
    GNSS = "gnss"


def frame_for(drive: Drive) -> LocalFrame:
    """A local ENU frame at the centre of the drive (reference if present, else GNSS)."""
    track = drive.reference if drive.reference is not None and len(drive.reference) else drive.gnss
    return LocalFrame.around(track.lonlat_wgs84)


def pose_track_buffer(track: GnssTrack, frame: LocalFrame, name: str) -> MotionBuffer:
    """A GNSS-like track (fix + compass heading) as ENU poses.

    Where the heading is missing, the course over ground between consecutive fixes is used while
    moving faster than :data:`COURSE_MIN_SPEED` and held otherwise.
    """
    if len(track) == 0:
        raise InputError(f"{name}: no fixes")
    xy = frame.to_enu(track.lonlat_wgs84)
    yaw = bearing_to_yaw(track.heading_deg)
    missing = ~np.isfinite(yaw)
    if missing.any():
        yaw = np.where(missing, course_over_ground(track.t_ns, xy), yaw)
    return MotionBuffer(track.t_ns.copy(), np.column_stack([xy, yaw]), frame="enu")


def course_over_ground(t_ns: FloatArray | np.ndarray, xy_enu: FloatArray) -> FloatArray:
    """(N,) yaw of travel between consecutive positions, held at standstill.

    Args:
        t_ns: (N,) stamps.
        xy_enu: (N, 2) positions, metres.
    """
    n = xy_enu.shape[0]
    if n < 2:
        return np.zeros(n)
    d = np.diff(xy_enu, axis=0)
    dt = np.maximum(np.diff(np.asarray(t_ns, dtype=np.float64)) * 1e-9, 1e-9)
    speed = np.hypot(*d.T) / dt
    yaw = np.arctan2(d[:, 1], d[:, 0])
    valid = speed > COURSE_MIN_SPEED
    if not valid.any():
        return np.zeros(n)
    idx = np.where(valid, np.arange(n - 1), 0)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(valid))
    idx[:first] = first
    held = yaw[idx]
    return np.concatenate([held, held[-1:]])


def egomotion_buffer(ego: EgoMotion) -> MotionBuffer:
    """Ego-motion poses in OCCS."""
    if len(ego) == 0:
        raise InputError("egomotion: no states")
    return MotionBuffer(ego.t_ns.copy(), ego.pose_occs.copy(), frame="occs")


@dataclass(frozen=True, eq=False)
class MappingResult:
    """What ``lbl map`` produces.

    Attributes:
        map: the level-3 map in ENU of ``frame``.
        frame: the map's local frame.
        stats: track-management counts.
        llr: LLR history of a sample of tracks.
        finished: the confirmed tracks behind the map (one per map landmark, except that
            merged PL fragments share one map row: the row keeps the smallest track id).
        motion: the motion buffer used for tracking (frame F).
        global_motion: the global ENU poses the map was placed with.
        dropped: measurements dropped by the static filter per sensor.
        mml: landmarks per kind after each MML step (:data:`MML_STEPS`; a step lists only the
            kinds it works on).
    """

    map: LandmarkMap
    frame: LocalFrame
    stats: TfmStats
    llr: LlrHistory
    finished: tuple[FinishedTrack, ...]
    motion: MotionBuffer
    global_motion: MotionBuffer
    dropped: dict[str, int]
    mml: dict[str, dict[str, int]] = field(default_factory=dict)


def motion_buffers(
    drive: Drive, source: MotionSource, frame: LocalFrame
) -> tuple[MotionBuffer, MotionBuffer]:
    """(tracking frame F, global ENU) motion for a drive and a motion source."""
    if source is MotionSource.REFERENCE:
        if drive.reference is None or len(drive.reference) == 0:
            raise InputError(
                f"drive {drive.drive_id!r} has no reference poses",
                hint="map with --motion gnss, or ingest a drive with a reference stream",
            )
        ref = pose_track_buffer(drive.reference, frame, "reference")
        return ref, ref
    tracking = without_standstill_turns(egomotion_buffer(drive.egomotion))
    return tracking, pose_track_buffer(drive.gnss, frame, "gnss")


TrackCallback = Callable[[int, dict[Kind, LandmarkTable]], None]


def gnss_sigma(gnss: GnssTrack) -> float:
    """The per-axis σ of a drive's fixes, metres: the median the receiver reported, or the
    localiser's σ of a fix that reports none (:attr:`lbl.plm.PlmOptions.gnss_sigma_m`). A map
    placed by those fixes is off by their error where it was made — the error every landmark
    in view at once shares (its ``registration_sigma_m``)."""
    from lbl.plm import PlmOptions  # the one default, where the localiser keeps it

    s = gnss.sigma_m[np.isfinite(gnss.sigma_m) & (gnss.sigma_m > 0)]
    return float(np.median(s)) if s.size else PlmOptions().gnss_sigma_m


def build_map(
    drive: Drive,
    config: VehicleConfig,
    *,
    source: MotionSource = MotionSource.REFERENCE,
    frame: LocalFrame | None = None,
    progress: Callable[[float, float], None] | None = None,
    on_tracks: TrackCallback | None = None,
    output_rate_hz: float = 10.0,
) -> MappingResult:
    """Run the TFM over a drive and write every confirmed track into a map.

    Args:
        drive: the drive with detections.
        config: vehicle and algorithm configuration.
        source: motion from the reference (mapping phase) or from ego-motion + GNSS.
        frame: the map's local frame (default: the centre of the drive).
        progress: called with (drive seconds processed, drive seconds in all).
        on_tracks: called at ``output_rate_hz`` with (stamp, level-2 tracks in VRF): the track
            stream of ``lbl map --tracks``.
        output_rate_hz: rate of the track stream and of progress reports.

    Returns:
        The map and what the TFM did.
    """
    frame = frame or frame_for(drive)
    tracking, global_ = motion_buffers(drive, source, frame)
    cycles = prepare_cycles(drive.detections, config)
    tfm = TrackingModel(config, cycles, tracking)
    start = int(cycles.t_meas_ns[0]) if len(cycles) else tracking.start_ns
    end = int(cycles.t_meas_ns[-1]) if len(cycles) else tracking.end_ns
    step = max(int(1e9 / output_rate_hz), 1)
    total_s = (end - start) * 1e-9
    for t in range(start, end + step, step):
        tfm.run_until(t)
        if on_tracks is not None:
            on_tracks(t, tfm.tracks_vrf(t))
        if progress is not None:
            progress(min((t - start) * 1e-9, total_s), total_s)
    finished = tfm.finish()
    tables, mml = manage_map(place_tracks(finished, tracking, global_), global_, config)
    meta = MapMetadata(
        lon0_deg=frame.lon0_deg,
        lat0_deg=frame.lat0_deg,
        source=f"lbl map of drive {drive.drive_id} (motion: {source.value})",
        created_utc=drive.recorded_utc(),
        lbl_version=__version__,
        config_hash=config.sha256,
        seed=config.seed,
        registration_sigma_m=gnss_sigma(drive.gnss) if source is MotionSource.GNSS else 0.0,
    )
    return MappingResult(
        map=LandmarkMap(tables, meta),
        frame=frame,
        stats=tfm.stats,
        llr=tfm.llr_history(),
        finished=tuple(finished),
        motion=tracking,
        global_motion=global_,
        dropped=dict(cycles.dropped),
        mml=mml,
    )


#: The MML's steps after placing, in order, as named in :attr:`MappingResult.mml`.
MML_STEPS = (
    "placed",
    "revisits fused",
    "pass check",
    "PL fragments merged",
    "PL pass check",
    "short PL dropped",
)


def manage_map(
    placed: dict[Kind, LandmarkTable], trajectory: MotionBuffer, config: VehicleConfig
) -> tuple[dict[Kind, LandmarkTable], dict[str, dict[str, int]]]:
    """MML after placing (spec §6.7 and docs/tfm.md): PO and DL revisits fused and checked
    against the passes, PL fragments merged, short lines checked against the passes and short
    single-sensor lines dropped.

    Args:
        placed: the confirmed tracks in ENU, one table per kind (each track once).
        trajectory: the car's global poses in the same frame.
        config: the settings of every step.

    Returns:
        The map's tables, and the landmark count after every step (:data:`MML_STEPS`) of the
        kinds the step works on.
    """
    tables = dict(placed)
    counts: dict[str, dict[str, int]] = {step: {} for step in MML_STEPS}
    counts["placed"] = {k.value: len(placed[k]) for k in Kind}
    for kind in (Kind.PO, Kind.DL):
        fused, groups = merge_revisits(placed[kind], config.association)
        stamps = [placed[kind].timestamp_ns[g] for g in groups]
        tables[kind] = check_passes(fused, stamps, trajectory, config)
        counts["revisits fused"][kind.value] = len(fused)
        counts["pass check"][kind.value] = len(tables[kind])
    tfm = config.tfm
    merged, groups = merge_polylines_grouped(placed[Kind.PL], tfm.pl_merge, tfm.rdp_tolerance_m)
    short = merged.geometric_length() <= tfm.pass_check.pl_max_length_m
    stamps = [placed[Kind.PL].timestamp_ns[g] for g in groups]
    checked = check_passes(merged, stamps, trajectory, config, judge=short)
    tables[Kind.PL] = drop_short_polylines(checked, tfm.pl_merge.min_length_m)
    counts["PL fragments merged"]["PL"] = len(merged)
    counts["PL pass check"]["PL"] = len(checked)
    counts["short PL dropped"]["PL"] = len(tables[Kind.PL])
    return tables, counts


def place_tracks(
    finished: list[FinishedTrack], tracking: MotionBuffer, global_: MotionBuffer
) -> dict[Kind, LandmarkTable]:
    """MML: move finished tracks from frame F into ENU with the global pose at their peak time."""
    rows: dict[Kind, list[Landmark]] = {k: [] for k in Kind}
    for ft in finished:
        t = np.array([ft.t_ns])
        pose_f, pose_g = tracking.pose_at(t)[0], global_.pose_at(t)[0]
        xy_vrf = se2_apply_inverse(pose_f, ft.xy_f)
        xy_enu = se2_apply(pose_g, xy_vrf)
        cov = rotate_cov(ft.cov_f, float(wrap_angle(pose_g[2] - pose_f[2])))
        rows[ft.kind].append(
            Landmark(
                kind=ft.kind,
                subtype=ft.subtype,
                xy=xy_enu,
                cov=cov,
                timestamp_ns=ft.t_ns,
                sensor="+".join(ft.sensors),
                belief=ft.belief,
                id=ft.id,
                level=Level.MAP,
                width=ft.width,
                diameter=ft.diameter,
                height=ft.height,
            )
        )
    return {
        k: LandmarkTable.from_landmarks(k, sorted(v, key=lambda lm: lm.id), level=Level.MAP)
        for k, v in rows.items()
    }


# --------------------------------------------------------------------------------------------
# MML: merge of polyline fragments

#: Overlaps shorter than this (metres, on either line) are ends that touch, not overlaps: they
#: are judged by the end-to-end rule.
MERGE_MIN_OVERLAP_M = 0.5
#: Ends closer than this coincide: the shared node of two ways of a vector map, metres.
CHAIN_TOL_M = 1e-3


@dataclass(frozen=True, eq=False)
class _Piece:
    """A polyline being merged: vertices, covariances and the input rows it is made of."""

    xy: FloatArray
    cov: FloatArray
    rows: tuple[int, ...]


def _geometry_table(pieces: list[_Piece]) -> LandmarkTable:
    """A bare PL table of the pieces' geometry (for the vectorised distance functions)."""
    n = len(pieces)
    counts = np.array([p.xy.shape[0] for p in pieces], dtype=np.int64)
    nan = np.full(n, np.nan)
    return LandmarkTable(
        kind=Kind.PL,
        xy=np.concatenate([p.xy for p in pieces]) if n else np.zeros((0, 2)),
        cov=np.concatenate([p.cov for p in pieces]) if n else np.zeros((0, 2, 2)),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        ids=np.arange(n, dtype=np.int64),
        subtype=np.full(n, "solid"),
        timestamp_ns=np.zeros(n, dtype=np.int64),
        sensor=np.full(n, ""),
        belief=np.zeros(n),
        length=nan,
        width=nan.copy(),
        diameter=nan.copy(),
        height=nan.copy(),
        level=Level.MAP,
    )


def _outward_tangents(geo: LandmarkTable, tangent_m: float) -> FloatArray:
    """(2N, 2) unit direction pointing out of every line at its start (row 2i) and end (2i+1).

    The direction is the chord over the last ``tangent_m`` metres (the whole line if shorter).
    """
    n = len(geo)
    length = geo.geometric_length()
    rows = np.arange(n)
    inner_start, _ = point_at_arclength(geo, rows, np.minimum(tangent_m, length))
    inner_end, _ = point_at_arclength(geo, rows, np.maximum(length - tangent_m, 0.0))
    ends = geo.ends
    out = np.empty((2 * n, 2))
    out[0::2] = unit_rows(ends[:, 0] - inner_start)
    out[1::2] = unit_rows(ends[:, 1] - inner_end)
    return out


@dataclass(frozen=True, eq=False)
class _Joins:
    """Valid merges of one round: pairs of pieces, how to join them and a score (lower first).

    ``end_a``/``end_b`` are the touching ends (0 start, 1 end) for end-to-end joins and −1 for
    overlaps.
    """

    a: IntArray
    b: IntArray
    end_a: IntArray
    end_b: IntArray
    score: FloatArray


def _no_joins() -> _Joins:
    empty = np.zeros(0, dtype=np.int64)
    return _Joins(empty, empty, empty, empty, np.zeros(0))


def _overlap_joins(
    geo: LandmarkTable, pairs: IntArray, cfg: PlMergeConfig
) -> tuple[_Joins, BoolArray]:
    """Overlapping pairs with a small d_PL over the overlap and the same direction there.

    Returns:
        The valid joins and, per pair, whether the two lines overlap at all (by at least
        :data:`MERGE_MIN_OVERLAP_M`).
    """
    pd = pl_distances(geo, geo, pairs[:, 0], pairs[:, 1])
    overlap_len = np.minimum(pd.length_track_m, pd.length_meas_m)
    overlapping = pd.overlap & (overlap_len >= MERGE_MIN_OVERLAP_M)
    pa, _ = point_at_arclength(geo, np.repeat(pairs[:, 0], 2), pd.s_track_m.reshape(-1))
    pb, _ = point_at_arclength(geo, np.repeat(pairs[:, 1], 2), pd.s_meas_m.reshape(-1))
    cos_dir = np.abs(
        np.einsum("ki,ki->k", unit_rows(pa[1::2] - pa[0::2]), unit_rows(pb[1::2] - pb[0::2]))
    )
    ok = (
        overlapping
        & (cos_dir >= np.cos(np.radians(cfg.max_angle_deg)))
        & (pd.distance_m <= cfg.max_offset_m)
    )
    none = np.full(int(ok.sum()), -1, dtype=np.int64)
    score = pd.distance_m[ok] / max(cfg.max_offset_m, 1e-9)
    return _Joins(pairs[ok, 0], pairs[ok, 1], none, none, score), overlapping


def _end_joins(
    geo: LandmarkTable, ep: IntArray, alone: BoolArray, width: FloatArray, cfg: PlMergeConfig
) -> _Joins:
    """End-to-end pairs: short gap, the same direction, small lateral offset mid-gap (or a
    shared node of two pieces alone, where the line may bend by ``chain_max_angle_deg``).
    Ends whose centres lie within the two pieces' mean width of each other are the same paint
    (the stripes touch: a vector map's pieces that jog by up to a line width at a border) and
    need no small lateral offset; a double line's two lines lie two widths apart.

    Args:
        geo: the pieces.
        ep: (K, 2) pairs of end indices (2i = start of i, 2i + 1 = its end), lower piece first.
        alone: (2N,) whether exactly one other end lies within :data:`CHAIN_TOL_M` of an end.
        width: (N,) the pieces' widths, metres (NaN: unknown).
        cfg: the thresholds.
    """
    ends = geo.ends.reshape(-1, 2)
    tan = _outward_tangents(geo, cfg.tangent_m)
    e1, e2 = ep[:, 0], ep[:, 1]
    o1, o2 = tan[e1], tan[e2]
    p1, p2 = ends[e1], ends[e2]
    gap = np.hypot(*(p2 - p1).T)
    turn_cos = np.einsum("ki,ki->k", o1, -o2)
    # the shared node of two ways (and of no third): the line may bend there
    chained = (gap <= CHAIN_TOL_M) & alone[e1] & alone[e2]
    aligned = (turn_cos >= np.cos(np.radians(cfg.max_angle_deg))) | (
        chained & (turn_cos >= np.cos(np.radians(cfg.chain_max_angle_deg)))
    )
    t = unit_rows(o1 - o2)
    along = np.einsum("ki,ki->k", p2 - p1, t)
    d = (p2 + o2 * (0.5 * along)[:, None]) - (p1 + o1 * (0.5 * along)[:, None])
    lateral = np.abs(t[:, 0] * d[:, 1] - t[:, 1] * d[:, 0])
    with np.errstate(invalid="ignore"):
        touching = gap <= 0.5 * (width[e1 // 2] + width[e2 // 2])  # NaN: False
    ok = (
        aligned
        & (gap <= cfg.max_gap_m)
        & (along >= -MERGE_MIN_OVERLAP_M)
        & ((lateral <= cfg.max_lateral_m) | touching)
    )
    score = gap[ok] / max(cfg.max_gap_m, 1e-9) + np.minimum(lateral[ok], cfg.max_lateral_m) / max(
        cfg.max_lateral_m, 1e-9
    )
    return _Joins(e1[ok] // 2, e2[ok] // 2, e1[ok] % 2, e2[ok] % 2, score)


def _piece_widths(table: LandmarkTable, lengths: FloatArray, pieces: list[_Piece]) -> FloatArray:
    """(P,) the length-weighted mean width of each piece's input rows, metres (NaN: none)."""
    out = np.full(len(pieces), np.nan)
    for k, p in enumerate(pieces):
        rows = np.asarray(p.rows, dtype=np.int64)
        w, ln = table.width[rows], lengths[rows]
        ok = np.isfinite(w)
        if ok.any():
            out[k] = float(np.average(w[ok], weights=np.maximum(ln[ok], 1e-9)))
    return out


def _find_joins(
    pieces: list[_Piece], subtype: list[str], width: FloatArray, cfg: PlMergeConfig
) -> _Joins:
    """All pairs of pieces that may be merged, end-to-end or overlapping (spatially indexed):
    of the same subtype and, with ``cfg.max_width_diff_m``, of about the same ``width``."""
    geo = _geometry_table(pieces)
    n = len(geo)
    sub = np.array(subtype)

    def same(a: IntArray, b: IntArray) -> BoolArray:  # NaN widths compare False: joinable
        gate = cfg.max_width_diff_m
        wide = (gate > 0) & (np.abs(width[a] - width[b]) > gate)
        return np.asarray((sub[a] == sub[b]) & ~wide, dtype=np.bool_)

    # candidates: ends within the gap (k-d tree) and lines within the offset (STR-tree)
    ends = geo.ends.reshape(-1, 2)
    tree = cKDTree(ends)
    ep = tree.query_pairs(cfg.max_gap_m, output_type="ndarray").astype(np.int64)
    ep = np.sort(ep, axis=1)  # the lower end index belongs to the lower piece
    ep = ep[(ep[:, 0] // 2 != ep[:, 1] // 2) & same(ep[:, 0] // 2, ep[:, 1] // 2)]
    geoms = polyline_geoms(geo)
    qa, qb = shapely.STRtree(geoms).query(geoms, predicate="dwithin", distance=cfg.max_offset_m)
    qa, qb = np.asarray(qa, dtype=np.int64), np.asarray(qb, dtype=np.int64)
    keep = (qa < qb) & same(qa, qb)
    lo = np.concatenate([ep[:, 0] // 2, qa[keep]])
    hi = np.concatenate([ep[:, 1] // 2, qb[keep]])
    if lo.size == 0:
        return _no_joins()
    pairs = np.unique(np.column_stack([lo, hi]), axis=0)
    ov, overlapping = _overlap_joins(geo, pairs, cfg)
    # pairs that overlap are judged by the overlap rule alone
    at = np.searchsorted(pairs[:, 0] * n + pairs[:, 1], (ep[:, 0] // 2) * n + ep[:, 1] // 2)
    if ep.size:
        alone = np.asarray(tree.query_ball_point(ends, CHAIN_TOL_M, return_length=True)) == 2
        end = _end_joins(geo, ep[~overlapping[at]], alone, width, cfg)
    else:
        end = _no_joins()
    return _Joins(
        np.concatenate([ov.a, end.a]),
        np.concatenate([ov.b, end.b]),
        np.concatenate([ov.end_a, end.end_a]),
        np.concatenate([ov.end_b, end.end_b]),
        np.concatenate([ov.score, end.score]),
    )


def _drop_repeats(xy: FloatArray, cov: FloatArray) -> tuple[FloatArray, FloatArray]:
    step = np.hypot(*np.diff(xy, axis=0).T)
    keep = np.concatenate([[True], step > 1e-9])
    return xy[keep], cov[keep]


def _join_ends(a: _Piece, b: _Piece, end_a: int, end_b: int, rdp_tolerance_m: float) -> _Piece:
    """Join b after a where a's end ``end_a`` touches b's end ``end_b`` (0 start, 1 end).

    The result runs in a's direction. Where the ends overlap a little, the vertices of either
    line beyond the middle of the junction are dropped.
    """
    axy, acov = (a.xy, a.cov) if end_a == 1 else (a.xy[::-1], a.cov[::-1])
    bxy, bcov = (b.xy, b.cov) if end_b == 0 else (b.xy[::-1], b.cov[::-1])
    mid = 0.5 * (axy[-1] + bxy[0])
    t = unit_rows((bxy[min(1, bxy.shape[0] - 1)] - axy[max(-2, -axy.shape[0])])[None])[0]
    na = axy.shape[0]
    while na > 1 and float((axy[na - 1] - mid) @ t) > 0.0:
        na -= 1
    nb = 0
    while nb < bxy.shape[0] - 1 and float((bxy[nb] - mid) @ t) < 0.0:
        nb += 1
    xy, cov = _drop_repeats(
        np.concatenate([axy[:na], bxy[nb:]]), np.concatenate([acov[:na], bcov[nb:]])
    )
    idx = rdp_indices(xy, rdp_tolerance_m)
    rows = tuple(sorted(a.rows + b.rows))
    return _Piece(np.asarray(xy[idx]), np.asarray(cov[idx]), rows)


def _fuse_overlap(a: _Piece, b: _Piece, rdp_tolerance_m: float) -> _Piece:
    """Fuse two overlapping pieces (spec §6.6's polyline update, a piece as the measurement).

    The longer piece plays the track and keeps its direction; positions are covariance
    weighted where both covariances are known and averaged otherwise; covariances follow the
    least-squares update.
    """
    if polyline_length(b.xy) > polyline_length(a.xy):
        a, b = b, a
    known = bool(np.all(np.isfinite(a.cov)) and np.all(np.isfinite(b.cov)))
    rule = UpdateRule(
        PositionUpdate.COVARIANCE_WEIGHTED if known else PositionUpdate.ARITHMETIC_MEAN
    )
    fused = fuse_polylines(
        a.xy, a.cov, b.xy, b.cov, rule, sightings=2, rdp_tolerance_m=rdp_tolerance_m
    )
    return _Piece(fused.xy, fused.cov, tuple(sorted(a.rows + b.rows)))


def _merged_table(
    table: LandmarkTable, pieces: list[_Piece]
) -> tuple[LandmarkTable, list[IntArray]]:
    """The output table: one row per piece, metadata combined from its input rows; and the
    input rows of every output row."""
    reps: list[int] = []
    ids: list[int] = []
    belief: list[float] = []
    sensor: list[str] = []
    width: list[float] = []
    length: list[float] = []
    lengths = table.geometric_length()
    for p in pieces:
        r = np.asarray(p.rows, dtype=np.int64)
        # the representative: the highest LLR (then the lowest id); its time and extras
        rep = int(r[np.lexsort((table.ids[r], -table.belief[r]))[0]])
        reps.append(rep)
        ids.append(int(table.ids[r].min()))
        belief.append(float(table.belief[r].max()))
        by_id = r[np.argsort(table.ids[r], kind="stable")]
        sensor.append(_union_sensors(*(str(table.sensor[k]) for k in by_id)))
        w, lw = table.width[r], lengths[r]
        ok = np.isfinite(w)
        if not ok.any():
            width.append(float("nan"))
        elif lw[ok].sum() > 0:
            width.append(float(np.average(w[ok], weights=lw[ok])))
        else:
            width.append(float(np.mean(w[ok])))
        length.append(polyline_length(p.xy))
    order = np.argsort(np.array(ids, dtype=np.int64), kind="stable")
    pieces = [pieces[int(i)] for i in order]
    rep_rows = np.asarray(reps, dtype=np.int64)[order]
    counts = np.array([p.xy.shape[0] for p in pieces], dtype=np.int64)
    groups = [np.asarray(p.rows, dtype=np.int64) for p in pieces]
    merged = LandmarkTable(
        kind=Kind.PL,
        xy=np.concatenate([p.xy for p in pieces]).astype(np.float64),
        cov=np.concatenate([p.cov for p in pieces]).astype(np.float64),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        ids=np.asarray(ids, dtype=np.int64)[order],
        subtype=table.subtype[rep_rows].copy(),
        timestamp_ns=table.timestamp_ns[rep_rows].copy(),
        sensor=np.asarray(sensor, dtype=np.str_)[order],
        belief=np.asarray(belief, dtype=np.float64)[order],
        length=np.asarray(length, dtype=np.float64)[order],
        width=np.asarray(width, dtype=np.float64)[order],
        diameter=table.diameter[rep_rows].copy(),
        height=table.height[rep_rows].copy(),
        level=table.level,
        extra={k: v[rep_rows].copy() for k, v in table.extra.items()},
    )
    return merged, groups


#: PO/DL landmarks of one subtype closer than this are one landmark, metres (PO: the points;
#: DL: the mean distance of the end points): distinct dashes lie metres apart, and poles closer
#: than this are one pole.
REVISIT_RADIUS_M = 0.3


def _union_sensors(*names: str) -> str:
    """Sensor names joined by "+" (each ``names`` entry may itself be such a join), each once,
    in order of first appearance."""
    return "+".join(dict.fromkeys(n for joined in names for n in joined.split("+") if n))


def merge_revisits(
    table: LandmarkTable, assoc: AssociationConfig, radius_m: float = REVISIT_RADIUS_M
) -> tuple[LandmarkTable, list[IntArray]]:
    """MML: fuse the map landmarks (PO, DL) that are one landmark written more than once.

    A track that left the environment model is in the map; when the car comes back, the same
    landmark starts a new track and would be written again. Within one pass, too, one landmark
    can end up as two confirmed tracks when two sensors disagree by more than their error models
    claim (the gate then keeps them apart). Landmarks of the same kind and subtype are therefore
    one when they pass the association gate of spec §6.3 with each other (a DL seen in part on
    one pass is shorter but still gates) or lie closer than ``radius_m`` (the fused covariances
    of well-observed landmarks, 1–3 cm, are smaller than the differences between passes, 5–20
    cm, each pass with its own sensor biases): rounds of greedy nearest-neighbour pairing fuse
    pairs until none is left. A fused landmark has the information-weighted mean of
    the vertices (DL aligned end to end), the fused covariance, the highest belief with its
    stamp, the smallest id and the union of the sensors.

    Args:
        table: PO or DL landmarks in a metric frame (ENU), metres, with covariances.
        assoc: the gate, covariance mode and P_G of the association.
        radius_m: the distance below which two landmarks are one, metres.

    Returns:
        The table with duplicates fused (the input itself if there were none), and for each of
        its rows the rows of ``table`` fused into it (sorted).
    """
    if table.kind is Kind.PL:
        raise InputError("merge_revisits is for PO and DL; polylines merge in merge_polylines")
    t = table
    groups = [np.array([i], dtype=np.int64) for i in range(len(table))]
    while len(t) > 1:
        r, c, d, sw = _close_pairs(t, radius_m, assoc)
        if r.size == 0:
            break
        ga, gb = _disjoint(*greedy_pairs(r, c, d), n=len(t))
        swap = dict(zip(zip(r.tolist(), c.tolist(), strict=True), sw.tolist(), strict=True))
        t = _fuse_pairs(t, ga, gb, [swap[(int(a), int(b))] for a, b in zip(ga, gb, strict=True)])
        for a, b in zip(ga.tolist(), gb.tolist(), strict=True):
            groups[a] = np.sort(np.concatenate([groups[a], groups[b]]))
        gone = set(gb.tolist())
        groups = [g for k, g in enumerate(groups) if k not in gone]
    return t, groups


def _disjoint(ga: IntArray, gb: IntArray, n: int) -> tuple[IntArray, IntArray]:
    """The matched pairs (in matching order) whose rows share no landmark with an earlier pair:
    rows and columns index the same table, so a bipartite matching may use one twice."""
    used = np.zeros(n, dtype=bool)
    keep = np.zeros(ga.size, dtype=bool)
    for k, (a, b) in enumerate(zip(ga.tolist(), gb.tolist(), strict=True)):
        if not (used[a] or used[b]):
            used[a] = used[b] = keep[k] = True
    return ga[keep], gb[keep]


def _close_pairs(
    t: LandmarkTable, radius_m: float, assoc: AssociationConfig
) -> tuple[IntArray, IntArray, FloatArray, BoolArray]:
    """Pairs i < j of one subtype that gate or lie closer than ``radius_m``: rows, columns,
    Euclidean distance, and for DL whether j runs the other way (its end meets i's start)."""
    nv = t.kind.min_points
    v = t.xy[t.offsets[:-1][:, None] + np.arange(nv)]  # (N, nv, 2)
    near = cKDTree(v.mean(axis=1)).query_pairs(radius_m, output_type="ndarray").astype(np.int64)
    cost = cost_matrix(t, t, assoc)
    gated = np.column_stack([cost.rows, cost.cols])[cost.rows < cost.cols].astype(np.int64)
    pairs = np.unique(np.concatenate([near.reshape(-1, 2), gated]), axis=0)
    r, c = pairs[:, 0], pairs[:, 1]
    d, swapped = euclidean_vertex_distance(v[r], v[c])
    ok = t.subtype[r] == t.subtype[c]
    return r[ok], c[ok], d[ok], swapped[ok]


def _fuse_pairs(t: LandmarkTable, ga: IntArray, gb: IntArray, swapped: list[bool]) -> LandmarkTable:
    """The table with every row gb[k] fused into row ga[k] and removed."""
    nv = t.kind.min_points
    va = t.offsets[ga][:, None] + np.arange(nv)
    vb = t.offsets[gb][:, None] + np.arange(nv)
    vb = np.where(np.asarray(swapped, dtype=bool)[:, None], vb[:, ::-1], vb)
    x, cov = UpdateRule(PositionUpdate.COVARIANCE_WEIGHTED).fuse_with_covariance(
        t.xy[va].reshape(-1, 2), t.xy[vb].reshape(-1, 2), sightings=2,
        track_cov=t.cov[va].reshape(-1, 2, 2), meas_cov=t.cov[vb].reshape(-1, 2, 2),
    )  # fmt: skip
    xy, cv = t.xy.copy(), t.cov.copy()
    xy[va.reshape(-1)], cv[va.reshape(-1)] = x, cov
    belief, stamp = t.belief.copy(), t.timestamp_ns.copy()
    later = t.belief[gb] > t.belief[ga]
    belief[ga] = np.maximum(t.belief[ga], t.belief[gb])
    stamp[ga] = np.where(later, t.timestamp_ns[gb], t.timestamp_ns[ga])
    ids = t.ids.copy()
    ids[ga] = np.minimum(t.ids[ga], t.ids[gb])
    length = t.length.copy()
    if nv == 2:  # a dash: its length is that of the fused geometry
        ends = x.reshape(-1, 2, 2)
        length[ga] = np.hypot(*(ends[:, 1] - ends[:, 0]).T)
    sensor = t.sensor.astype(object)
    for a, b in zip(ga.tolist(), gb.tolist(), strict=True):
        sensor[a] = _union_sensors(str(t.sensor[a]), str(t.sensor[b]))
    fused = replace(
        t, xy=xy, cov=cv, belief=belief, timestamp_ns=stamp, ids=ids, length=length,
        sensor=np.asarray(sensor.tolist(), dtype=np.str_),
    )  # fmt: skip
    keep = np.ones(len(t), dtype=bool)
    keep[gb] = False
    return fused.take(keep)


@dataclass(frozen=True)
class Visits:
    """The passes of a car by landmarks: when each lay inside a sensor's FOV.

    Attributes:
        offsets: (N + 1,) landmark i's visits are rows ``offsets[i]:offsets[i + 1]``.
        span_ns: (V, 2) first and last sample stamp inside the FOV of each visit, ns.
    """

    offsets: IntArray
    span_ns: IntArray

    def count(self) -> IntArray:
        """(N,) the number of visits of every landmark."""
        return np.diff(self.offsets)


def fov_visits(
    xy_enu: FloatArray,
    trajectory: MotionBuffer,
    fovs_vrf: list[FloatArray],
    *,
    step_s: float = 0.2,
    gap_s: float = 10.0,
    min_in_fov_s: float = 1.0,
) -> Visits:
    """When each point lay inside any of the FOVs, as separate visits (passes of the car).

    The trajectory is sampled every ``step_s``; the samples at which a point is inside an FOV
    (in the VRF of the sample's pose) form one visit until the next such sample is more than
    ``gap_s`` later. Visits shorter than ``min_in_fov_s`` (a corner of the FOV swept in a turn)
    are not counted.

    Args:
        xy_enu: (N, 2) points in the trajectory's frame, metres.
        trajectory: the car's poses (ENU, the frame of ``xy_enu``).
        fovs_vrf: convex counter-clockwise (K, 2) polygons in VRF, metres.
        step_s: sampling interval of the trajectory, seconds.
        gap_s: samples inside further apart than this belong to two visits, seconds.
        min_in_fov_s: shortest visit counted, seconds.

    Returns:
        The visits of every point, in time order.
    """
    n = xy_enu.shape[0]
    t = np.arange(trajectory.start_ns, trajectory.end_ns + 1, max(round(step_s * 1e9), 1))
    if n == 0 or not fovs_vrf or t.size == 0:
        return Visits(np.zeros(n + 1, dtype=np.int64), np.zeros((0, 2), dtype=np.int64))
    pose = trajectory.pose_at(t)
    reach = max(float(np.hypot(*np.asarray(f).T).max()) for f in fovs_vrf)
    near = cKDTree(pose[:, :2]).query_ball_point(xy_enu, reach)
    li = np.repeat(np.arange(n), [len(k) for k in near])
    si = np.fromiter((j for k in near for j in k), dtype=np.int64, count=li.size)
    order = np.lexsort((si, li))
    li, si = li[order], si[order]
    q = se2_apply_inverse(pose[si], xy_enu[li])
    inside = np.zeros(li.size, dtype=bool)
    for f in fovs_vrf:
        inside |= points_in_convex_polygon(q, f)
    li, ts = li[inside], t[si[inside]]
    new = np.ones(li.size, dtype=bool)
    new[1:] = (li[1:] != li[:-1]) | (np.diff(ts) > round(gap_s * 1e9))
    first = np.flatnonzero(new)
    last = np.append(first[1:] - 1, li.size - 1).astype(np.int64)
    span = np.column_stack([ts[first], ts[last]]).astype(np.int64)
    long_ = (span[:, 1] - span[:, 0]) >= round(min_in_fov_s * 1e9)
    owner = li[first][long_]
    offsets = np.concatenate([[0], np.cumsum(np.bincount(owner, minlength=n))]).astype(np.int64)
    return Visits(offsets, span[long_])


def supported_visits(visits: Visits, stamps: list[IntArray], slack_s: float = 2.0) -> IntArray:
    """(N,) how many visits of each landmark saw one of its tracks confirmed: a stamp (the
    track's peak-LLR time, ns) within the visit, widened by ``slack_s`` each side."""
    out = np.zeros(len(stamps), dtype=np.int64)
    slack = round(slack_s * 1e9)
    for i, st in enumerate(stamps):
        span = visits.span_ns[visits.offsets[i] : visits.offsets[i + 1]]
        if span.size == 0 or st.size == 0:
            continue
        hit = (st[None, :] >= span[:, :1] - slack) & (st[None, :] <= span[:, 1:] + slack)
        out[i] = int(hit.any(axis=1).sum())
    return out


def check_passes(
    table: LandmarkTable,
    stamps: list[IntArray],
    trajectory: MotionBuffer,
    config: VehicleConfig,
    *,
    judge: BoolArray | None = None,
) -> LandmarkTable:
    """MML: the landmarks without those a repeated drive past them did not confirm again
    (``config.tfm.pass_check``, :class:`lbl.config.PassCheckConfig`), each at its anchor.

    Args:
        table: the landmarks after the revisit fusion (PO, DL) or the fragment merge (PL), ENU
            metres.
        stamps: for each row, the peak-LLR stamps (ns) of the tracks fused into it.
        trajectory: the car's global poses in the same frame.
        config: the sensors (FOVs, observed kinds) and the check's settings.
        judge: (N,) the rows to check (default: all); the others are kept.

    Returns:
        The landmarks that pass (the input itself when the check is off or judges none).
    """
    cfg = config.tfm.pass_check
    fovs = [s.fov_vrf for s in config.enabled_sensors if table.kind in s.kinds]
    sel = np.ones(len(table), dtype=bool) if judge is None else judge
    if not cfg.enabled or not sel.any() or not fovs:
        return table
    visits = fov_visits(
        table.anchor, trajectory, fovs, gap_s=cfg.visit_gap_s, min_in_fov_s=cfg.min_in_fov_s
    )
    passes = visits.count()
    judged = sel & (passes >= cfg.min_visits)
    if not judged.any():
        return table
    confirmed = supported_visits(visits, stamps)
    enough = (confirmed >= cfg.min_confirmed) & (confirmed >= cfg.min_share * passes)
    keep = ~judged | enough
    return table if keep.all() else table.take(keep)


def drop_short_polylines(table: LandmarkTable, min_length_m: float) -> LandmarkTable:
    """The PL landmarks without those shorter than ``min_length_m`` (metres along the line; 0
    keeps all) that only one sensor saw: a short "solid line" of one sensor is the signature of
    its clutter or a misread dash, while a real short line beside the car is seen by several
    (the front, side and rear fisheyes as the car passes). ``sensor`` names are joined by "+"."""
    if min_length_m <= 0 or len(table) == 0:
        return table
    length = table.geometric_length()
    several = np.array(["+" in str(s) for s in table.sensor], dtype=bool)
    return table.take((length >= min_length_m) | several)


def merge_polylines(
    table: LandmarkTable, config: PlMergeConfig, rdp_tolerance_m: float
) -> LandmarkTable:
    """MML: join fragments of the same solid line into one PL landmark (docs/tfm.md); see
    :func:`merge_polylines_grouped`, of which this is the table."""
    return merge_polylines_grouped(table, config, rdp_tolerance_m)[0]


def merge_polylines_grouped(
    table: LandmarkTable, config: PlMergeConfig, rdp_tolerance_m: float
) -> tuple[LandmarkTable, list[IntArray]]:
    """MML: join fragments of the same solid line into one PL landmark (docs/tfm.md).

    Two polylines of the same subtype are joined when (a) an end of one meets an end of the
    other: the ends are at most ``max_gap_m`` apart, the directions out of the two lines (chords
    over ``tangent_m``) differ by at most ``max_angle_deg`` from opposite, and, each line
    extended to the middle of the gap, the two lateral positions differ by at most
    ``max_lateral_m`` — or the two ends coincide (within :data:`CHAIN_TOL_M`), no third end
    touches them and the line turns there by at most ``chain_max_angle_deg`` (the shared node of
    two ways of a vector map, which cuts a painted line also where it bends); or (b) they
    overlap by at least :data:`MERGE_MIN_OVERLAP_M`, run in the
    same direction (within ``max_angle_deg``, either orientation) and d_PL over the overlap is
    at most ``max_offset_m``. End-to-end pieces are concatenated (reversed where needed);
    overlapping pieces are fused with the polyline update of spec §6.6 (covariance weighted,
    least-squares covariances); both are simplified with RDP at ``rdp_tolerance_m``.

    Candidates come from a k-d tree on the end points and an STR-tree on the lines. Each round
    performs the best-scoring disjoint merges; rounds repeat until no pair qualifies, so a line
    cut into k pieces is whole after about log₂ k rounds, and merging a merged table again
    changes nothing.

    The merged row keeps the smallest id, the highest belief, the timestamp (and ``extra``
    columns) of the piece with the highest belief, the union of the sensors, the length-weighted
    mean width and the length of the new geometry. Rows are ordered by id.

    Args:
        table: PL landmarks in a metric frame (ENU), metres.
        config: the merge settings; ``enabled=False`` returns ``table`` unchanged.
        rdp_tolerance_m: RDP tolerance for the merged lines, metres.

    Returns:
        The PL table with fragments merged (the input itself if nothing was merged), and for
        each of its rows the input rows merged into it.
    """
    if table.kind is not Kind.PL:
        raise InputError(f"polyline merge needs a PL table, got {table.kind.value}")
    singles = [np.array([i], dtype=np.int64) for i in range(len(table))]
    if not config.enabled or len(table) < 2:
        return table, singles
    pieces = [
        _Piece(table.vertices(i).copy(), table.vertex_cov(i).copy(), (i,))
        for i in range(len(table))
    ]
    merged_any = False
    lengths = table.geometric_length()
    while len(pieces) > 1:
        subtype = [str(table.subtype[p.rows[0]]) for p in pieces]
        joins = _find_joins(pieces, subtype, _piece_widths(table, lengths, pieces), config)
        if joins.score.size == 0:
            break
        used = np.zeros(len(pieces), dtype=bool)
        new: list[_Piece] = []
        for k in np.argsort(joins.score, kind="stable"):
            i, j = int(joins.a[k]), int(joins.b[k])
            if used[i] or used[j]:
                continue
            used[i] = used[j] = True
            if joins.end_a[k] < 0:
                new.append(_fuse_overlap(pieces[i], pieces[j], rdp_tolerance_m))
            else:
                new.append(
                    _join_ends(
                        pieces[i],
                        pieces[j],
                        int(joins.end_a[k]),
                        int(joins.end_b[k]),
                        rdp_tolerance_m,
                    )
                )
        pieces = [p for p, u in zip(pieces, used, strict=True) if not u] + new
        merged_any = True
    if not merged_any:
        return table, singles
    return _merged_table(table, pieces)
