"""The mapping phase: TFM over a drive, then the Map Management Layer (spec §6.7).

The MML receives confirmed tracks with the values of their highest LLR and places them on the
earth with the global pose of that moment: VRF→ENU→(WGS84 at the I/O edge).
"""

from __future__ import annotations

import enum
from collections.abc import Callable
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np

from lbl import __version__
from lbl.config import VehicleConfig
from lbl.drive import Drive, EgoMotion, GnssTrack
from lbl.errors import InputError
from lbl.frames import (
    FloatArray,
    LocalFrame,
    bearing_to_yaw,
    rotate_cov,
    se2_apply,
    se2_apply_inverse,
    wrap_angle,
)
from lbl.landmarks import Kind, Landmark, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.motion import MotionBuffer
from lbl.sml import prepare_cycles
from lbl.tfm import FinishedTrack, LlrHistory, TfmStats, TrackingModel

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
        finished: the confirmed tracks behind the map.
        motion: the motion buffer used for tracking (frame F).
        global_motion: the global ENU poses the map was placed with.
        dropped: measurements dropped by the static filter per sensor.
    """

    map: LandmarkMap
    frame: LocalFrame
    stats: TfmStats
    llr: LlrHistory
    finished: tuple[FinishedTrack, ...]
    motion: MotionBuffer
    global_motion: MotionBuffer
    dropped: dict[str, int]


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
    return egomotion_buffer(drive.egomotion), pose_track_buffer(drive.gnss, frame, "gnss")


TrackCallback = Callable[[int, dict[Kind, LandmarkTable]], None]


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
    tables = place_tracks(finished, tracking, global_)
    meta = MapMetadata(
        lon0_deg=frame.lon0_deg,
        lat0_deg=frame.lat0_deg,
        source=f"lbl map of drive {drive.drive_id} (motion: {source.value})",
        created_utc=datetime.now(UTC).strftime("%Y-%m-%dT%H:%M:%SZ"),
        lbl_version=__version__,
        config_hash=config.sha256,
        seed=config.seed,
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
    )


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
