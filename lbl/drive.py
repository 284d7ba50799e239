"""The in-memory drive: the five streams of spec §5 as typed arrays.

``formats.drive`` reads and writes it as the canonical ``NAME.drive/`` dataset; ``lbl ingest``
builds it from bags or plain files; the simulator produces it. Positions stay in WGS84 here (as
logged); algorithms move them into a :class:`~lbl.frames.LocalFrame` themselves.

Besides the records, this module holds the pure checks every drive reader applies (stamps,
non-finite values, coordinate ranges, sensors and kinds against the vehicle config). They find
the first offending row and let the reader name it (``file:line`` or ``topic, stamp``) through a
``where`` callback, so that every reader reports bad input the same way.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from datetime import UTC, datetime

import numpy as np
import pyproj
from numpy.typing import ArrayLike, NDArray

from lbl.config import VehicleConfig
from lbl.errors import InputError
from lbl.frames import FloatArray
from lbl.landmarks import IntArray, Kind, LandmarkTable, Level

WEATHER = ("dry", "wet", "rain")

BoolArray = NDArray[np.bool_]
#: Names a row of a stream for an error message, e.g. ``gnss.csv:17`` or ``x.bag: /egomotion, …``.
Where = Callable[[int], str]

_GEOD = pyproj.Geod(ellps="WGS84")


def _check_lengths(stream: str, n: int, **cols: NDArray[np.generic]) -> None:
    for name, col in cols.items():
        if col.shape[0] != n:
            raise InputError(f"{stream}: column {name} has {col.shape[0]} rows, t_ns has {n}")


def _check_monotonic(stream: str, t_ns: IntArray) -> None:
    bad = np.flatnonzero(np.diff(t_ns) <= 0)
    if bad.size:
        i = int(bad[0]) + 1
        raise InputError(
            f"{stream}: stamps not strictly increasing at row {i} (t_ns {t_ns[i - 1]} → {t_ns[i]})"
        )


# --------------------------------------------------------------------------------------------
# Checks shared by the readers


def duplicate_stamps(t_ns: ArrayLike) -> BoolArray:
    """Mark stamps equal to their predecessor (exact duplicates, to be dropped).

    >>> duplicate_stamps([1, 2, 2, 3, 3, 3]).tolist()
    [False, False, True, False, True, True]
    """
    t = np.asarray(t_ns)
    out = np.zeros(t.shape[0], dtype=bool)
    if t.shape[0] > 1:
        out[1:] = t[1:] == t[:-1]
    return out


def first_decrease(t_ns: ArrayLike) -> int | None:
    """Index of the first stamp smaller than its predecessor, None if the stamps never go back.

    >>> first_decrease([1, 2, 2, 5, 4]), first_decrease([1, 1, 2])
    (4, None)
    """
    t = np.asarray(t_ns)
    bad = np.flatnonzero(t[1:] < t[:-1]) if t.shape[0] > 1 else np.zeros(0, dtype=np.int64)
    return int(bad[0]) + 1 if bad.size else None


def check_stamps(t_ns: ArrayLike, where: Where) -> BoolArray:
    """Reject stamps that go back in time; return the mask of the rows to keep.

    Exact duplicate stamps (equal to the previous row's) are not an error: they are dropped,
    and the caller counts them (``(~keep).sum()``).

    Args:
        t_ns: (N,) int64 stamps in the order they were logged.
        where: names row i for the error message.

    Raises:
        InputError: a stamp is smaller than the one before it.
    """
    t = np.asarray(t_ns, dtype=np.int64)
    i = first_decrease(t)
    if i is not None:
        raise InputError(
            f"stamp {t[i]} is earlier than the previous one ({t[i - 1]}): stamps must not go back",
            where=where(i),
            hint="sort the log by time",
        )
    keep: BoolArray = ~duplicate_stamps(t)
    return keep


def check_finite(name: str, values: ArrayLike, where: Where, *, allow_nan: bool = False) -> None:
    """Reject NaN (unless ``allow_nan``, where NaN means "unknown") and infinite values.

    Args:
        name: column or field name for the message.
        values: (N,) or (N, k) values, one row per record.
        where: names row i for the error message.
        allow_nan: accept NaN, reject only ±inf.
    """
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return
    bad = np.asarray(np.isinf(v) if allow_nan else ~np.isfinite(v))
    rows = np.flatnonzero(bad.reshape(v.shape[0], -1).any(axis=1))
    if rows.size:
        i = int(rows[0])
        raise InputError(f"{name} is {v[i].tolist()}, not a finite number", where=where(i))


def check_lonlat(lonlat_wgs84: ArrayLike, where: Where) -> None:
    """Reject non-finite coordinates and latitudes/longitudes outside ±90°/±180°.

    Args:
        lonlat_wgs84: (N, 2) degrees.
        where: names row i for the error message.
    """
    ll = np.asarray(lonlat_wgs84, dtype=np.float64).reshape(-1, 2)
    check_finite("lon/lat", ll, where)
    for col, name, lim in ((1, "latitude", 90.0), (0, "longitude", 180.0)):
        rows = np.flatnonzero(np.abs(ll[:, col]) > lim)
        if rows.size:
            i = int(rows[0])
            raise InputError(f"{name} {float(ll[i, col])!r} is outside ±{lim:g}°", where=where(i))


def check_sensor_kinds(
    config: VehicleConfig, sensor: ArrayLike, kind: ArrayLike, where: Where
) -> None:
    """Reject detections of sensors the vehicle config does not know, or of kinds they cannot see.

    Args:
        config: the vehicle config.
        sensor: (N,) sensor names.
        kind: (N,) kind codes ``PO``/``DL``/``PL``; "" marks a sensor cycle without detections
            (only the sensor is checked).
        where: names row i for the error message.
    """
    s = np.asarray(sensor, dtype=np.str_)
    k = np.asarray(kind, dtype=np.str_)
    known = np.array(config.sensor_names, dtype=np.str_)
    rows = np.flatnonzero(~np.isin(s, known))
    if rows.size:
        i = int(rows[0])
        raise InputError(
            f"unknown sensor frame {str(s[i])!r}: not in vehicle config {config.name!r}",
            where=where(i),
            hint=f"known sensors: {', '.join(config.sensor_names) or 'none'}",
        )
    for sc in config.sensors:
        for kd in Kind:
            if sc.observes(kd):
                continue
            rows = np.flatnonzero((s == sc.name) & (k == kd.value))
            if rows.size:
                seen = ", ".join(x.value for x in sc.kinds) or "nothing"
                raise InputError(
                    f"sensor {sc.name!r} cannot observe {kd.value} landmarks (it observes {seen})",
                    where=where(int(rows[0])),
                    hint="fix the vehicle config or the log",
                )


def gaps(t_ns: ArrayLike, min_gap_ns: int) -> list[tuple[int, int]]:
    """Gaps between consecutive stamps longer than ``min_gap_ns``.

    Returns:
        ``[(stamp before the gap, gap length), …]`` in nanoseconds.

    >>> gaps([0, 10, 50, 55], 20)
    [(10, 40)]
    """
    t = np.asarray(t_ns, dtype=np.int64)
    d = np.diff(t)
    idx = np.flatnonzero(d > min_gap_ns)
    return [(int(t[i]), int(d[i])) for i in idx]


# --------------------------------------------------------------------------------------------
# Records


@dataclass(frozen=True, eq=False)
class GnssTrack:
    """GNSS fixes (or the reference, which has the same shape).

    Attributes:
        t_ns: (N,) int64 stamps, strictly increasing.
        lonlat_wgs84: (N, 2) degrees.
        alt_m: (N,) metres, NaN where unknown.
        heading_deg: (N,) compass bearing, degrees, NaN where unknown.
        speed_mps: (N,) m/s, NaN where unknown.
        sigma_m: (N,) reported horizontal σ, metres, NaN where unknown.
    """

    t_ns: IntArray
    lonlat_wgs84: FloatArray
    alt_m: FloatArray
    heading_deg: FloatArray
    speed_mps: FloatArray
    sigma_m: FloatArray

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        _check_lengths(
            "gnss",
            n,
            lonlat_wgs84=self.lonlat_wgs84,
            alt_m=self.alt_m,
            heading_deg=self.heading_deg,
            speed_mps=self.speed_mps,
            sigma_m=self.sigma_m,
        )
        _check_monotonic("gnss", self.t_ns)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def build(
        cls,
        t_ns: NDArray[np.generic],
        lonlat_wgs84: NDArray[np.generic],
        *,
        alt_m: NDArray[np.generic] | None = None,
        heading_deg: NDArray[np.generic] | None = None,
        speed_mps: NDArray[np.generic] | None = None,
        sigma_m: NDArray[np.generic] | None = None,
    ) -> GnssTrack:
        """Build with optional columns filled with NaN."""
        n = np.asarray(t_ns).shape[0]

        def opt(a: NDArray[np.generic] | None) -> FloatArray:
            return np.full(n, np.nan) if a is None else np.asarray(a, dtype=np.float64)

        return cls(
            t_ns=np.asarray(t_ns, dtype=np.int64),
            lonlat_wgs84=np.asarray(lonlat_wgs84, dtype=np.float64).reshape(n, 2),
            alt_m=opt(alt_m),
            heading_deg=opt(heading_deg),
            speed_mps=opt(speed_mps),
            sigma_m=opt(sigma_m),
        )

    def length_m(self) -> float:
        """Geodesic length of the track on the WGS84 ellipsoid, metres (0 for < 2 fixes)."""
        if len(self) < 2:
            return 0.0
        ll = self.lonlat_wgs84
        return float(_GEOD.line_length(ll[:, 0], ll[:, 1]))

    def course_over_ground(self, min_speed_mps: float = 1.0) -> FloatArray:
        """Compass bearing of travel from consecutive fixes (spec §5: GNSS without heading).

        The bearing at fix i is the geodesic azimuth from fix i−1 to fix i+1 (forward and
        backward differences at the ends); it is NaN where the car moves slower than
        ``min_speed_mps`` over that interval, since the direction of noise is not a heading.

        Returns:
            (N,) bearings in degrees in [0, 360), NaN where standing.
        """
        n = len(self)
        out = np.full(n, np.nan)
        if n < 2:
            return out
        i0 = np.clip(np.arange(n) - 1, 0, n - 1)
        i1 = np.clip(np.arange(n) + 1, 0, n - 1)
        ll = self.lonlat_wgs84
        az, _back, dist = _GEOD.inv(ll[i0, 0], ll[i0, 1], ll[i1, 0], ll[i1, 1])
        dt_s = (self.t_ns[i1] - self.t_ns[i0]) / 1e9
        moving = np.asarray(dist) > min_speed_mps * dt_s
        out[moving] = np.mod(np.asarray(az)[moving], 360.0)
        return out


@dataclass(frozen=True, eq=False)
class EgoMotion:
    """Odometry in the OCCS frame (spec §2, §5).

    Attributes:
        t_ns: (N,) int64 stamps, strictly increasing.
        pose_occs: (N, 3) x, y metres and yaw radians (CCW) in OCCS.
        speed_mps: (N,) m/s, NaN where unknown.
        yaw_rate_rps: (N,) rad/s, NaN where unknown.
    """

    t_ns: IntArray
    pose_occs: FloatArray
    speed_mps: FloatArray
    yaw_rate_rps: FloatArray

    def __post_init__(self) -> None:
        n = self.t_ns.shape[0]
        _check_lengths(
            "egomotion",
            n,
            pose_occs=self.pose_occs,
            speed_mps=self.speed_mps,
            yaw_rate_rps=self.yaw_rate_rps,
        )
        _check_monotonic("egomotion", self.t_ns)

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    @classmethod
    def build(
        cls,
        t_ns: ArrayLike,
        pose_occs: ArrayLike,
        *,
        speed_mps: ArrayLike | None = None,
        yaw_rate_rps: ArrayLike | None = None,
    ) -> EgoMotion:
        """Build with the optional columns filled with NaN.

        Args:
            t_ns: (N,) stamps, nanoseconds.
            pose_occs: (N, 3) x, y metres, yaw radians.
            speed_mps: (N,) m/s or None.
            yaw_rate_rps: (N,) rad/s or None.
        """
        t = np.asarray(t_ns, dtype=np.int64).reshape(-1)
        n = t.shape[0]

        def opt(a: ArrayLike | None) -> FloatArray:
            return np.full(n, np.nan) if a is None else np.asarray(a, dtype=np.float64)

        return cls(
            t_ns=t,
            pose_occs=np.asarray(pose_occs, dtype=np.float64).reshape(n, 3),
            speed_mps=opt(speed_mps),
            yaw_rate_rps=opt(yaw_rate_rps),
        )


@dataclass(frozen=True, eq=False)
class Detections:
    """Landmark detections of all sensors, in each sensor's SRF (level 1).

    Attributes:
        tables: one table per kind; ``timestamp_ns`` is the *reception* stamp and ``sensor`` the
            frame id. Rows are sorted by stamp.
        cycle_t_ns: (C,) reception stamps of every sensor cycle, including cycles that reported
            nothing (the TFM needs them for SPRT misses).
        cycle_sensor: (C,) sensor name of each cycle.
    """

    tables: Mapping[Kind, LandmarkTable]
    cycle_t_ns: IntArray
    cycle_sensor: NDArray[np.str_]

    def __post_init__(self) -> None:
        full = {k: self.tables.get(k, LandmarkTable.empty(k, Level.MEASUREMENT)) for k in Kind}
        object.__setattr__(self, "tables", full)
        if self.cycle_t_ns.shape != self.cycle_sensor.shape:
            raise InputError("detections: cycle stamps and sensors differ in length")

    def __len__(self) -> int:
        return sum(len(t) for t in self.tables.values())

    @classmethod
    def empty(cls) -> Detections:
        """No detections and no cycles."""
        return cls({}, np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.str_))

    def counts_by_sensor(self) -> dict[str, dict[str, int]]:
        """``{sensor: {kind: count}}`` for every sensor that reported something."""
        out: dict[str, dict[str, int]] = {}
        for kind, table in self.tables.items():
            names, counts = np.unique(table.sensor, return_counts=True)
            for name, c in zip(names, counts, strict=True):
                out.setdefault(str(name), {})[kind.value] = int(c)
        return out

    def counts_by_kind(self) -> dict[str, int]:
        """``{"PO": n, "DL": n, "PL": n}``."""
        return {k.value: len(t) for k, t in self.tables.items()}

    def cycles_by_sensor(self) -> dict[str, int]:
        """``{sensor: number of cycles}``, empty cycles included."""
        names, counts = np.unique(self.cycle_sensor, return_counts=True)
        return {str(n): int(c) for n, c in zip(names, counts, strict=True)}

    def canonical(self) -> Detections:
        """The same detections in the canonical order every reader produces.

        Table rows are sorted stably by (stamp, sensor); cycles by (stamp, sensor) without
        repeats, and every (stamp, sensor) that has detections is a cycle.
        """
        tables = {}
        for k, t in self.tables.items():
            tables[k] = t.take(np.lexsort((t.sensor, t.timestamp_ns))) if len(t) else t
        ct = np.concatenate([self.cycle_t_ns, *(t.timestamp_ns for t in tables.values())])
        cs = np.concatenate([self.cycle_sensor, *(t.sensor for t in tables.values())])
        cs = cs.astype(np.str_)
        order = np.lexsort((cs, ct))
        ct, cs = ct[order], cs[order]
        first = np.ones(ct.shape[0], dtype=bool)
        first[1:] = (ct[1:] != ct[:-1]) | (cs[1:] != cs[:-1])
        return Detections(tables, ct[first].astype(np.int64), cs[first])


@dataclass(frozen=True)
class StreamInput:
    """How one stream of a drive was read: from where, how many records, what was dropped.

    Attributes:
        stream: ``gnss``, ``egomotion``, ``reference``, ``detections``, ``gnss_heading``, …
        origin: the file or the bag topic(s) it came from.
        records: rows or messages read (before dropping).
        duplicates: records dropped as exact duplicate stamps.
        dropped: records skipped for another reason (e.g. a NavSatFix without a fix).
        note: the reason for ``dropped``, or other remarks.
    """

    stream: str
    origin: str
    records: int
    duplicates: int = 0
    dropped: int = 0
    note: str = ""


@dataclass(frozen=True, eq=False)
class Drive:
    """One drive: all streams plus metadata (spec §5).

    Attributes:
        drive_id: identifier.
        gnss: single-point GNSS fixes.
        egomotion: odometry.
        reference: the high-grade reference pose (None if the log has none).
        detections: landmark detections.
        weather: ``dry``, ``wet`` or ``rain``.
        config_name: vehicle config file name the drive was logged with.
        notes: free text.
        extra: further manifest entries (provenance, seed, …); JSON-serialisable values.
        config_sha256: hash of that vehicle config file ("" if unknown).
    """

    drive_id: str
    gnss: GnssTrack
    egomotion: EgoMotion
    reference: GnssTrack | None
    detections: Detections
    weather: str = "dry"
    config_name: str = ""
    notes: str = ""
    extra: Mapping[str, object] = field(default_factory=dict)
    config_sha256: str = ""

    def __post_init__(self) -> None:
        if self.weather not in WEATHER:
            raise InputError(f"unknown weather {self.weather!r}", hint="use dry, wet or rain")

    def time_span_ns(self) -> tuple[int, int]:
        """Earliest and latest stamp over all streams."""
        stamps = [self.gnss.t_ns, self.egomotion.t_ns, self.detections.cycle_t_ns]
        if self.reference is not None:
            stamps.append(self.reference.t_ns)
        nonempty = [s for s in stamps if s.size]
        if not nonempty:
            return (0, 0)
        return (int(min(s[0] for s in nonempty)), int(max(s[-1] for s in nonempty)))

    def recorded_utc(self) -> str:
        """The drive's last stamp as ISO-8601 UTC (``2020-09-13T12:26:40Z``): what outputs made
        from it record as their creation time, so that equal inputs give equal files."""
        end_ns = self.time_span_ns()[1]
        when = datetime.fromtimestamp(end_ns // 1_000_000_000, UTC)
        return when.strftime("%Y-%m-%dT%H:%M:%SZ")

    def duration_s(self) -> float:
        """Seconds from the earliest to the latest stamp over all streams."""
        t0, t1 = self.time_span_ns()
        return (t1 - t0) / 1e9

    def distance_m(self) -> tuple[float, str]:
        """Distance driven, metres, and the stream it was measured on.

        Geodesic along the reference if the drive has one (it is the better track), else
        along the GNSS fixes.
        """
        if self.reference is not None and len(self.reference) > 1:
            return self.reference.length_m(), "reference"
        return self.gnss.length_m(), "gnss"

    def with_(self, **changes: object) -> Drive:
        """A copy with some fields replaced."""
        return replace(self, **changes)  # type: ignore[arg-type]


# --------------------------------------------------------------------------------------------
# Plausibility of a whole drive (issue [hostile] 4.)

#: Largest plausible |altitude|, metres (the Dead Sea to the highest passes, with margin).
MAX_ALTITUDE_M = 10_000.0
#: Largest plausible speed of a car, m/s (540 km/h).
MAX_SPEED_MPS = 150.0
#: Largest plausible distance of a detection from its sensor, metres.
MAX_RANGE_M = 1_000.0
#: Fixes closer than this in time, in the median, mean the stamps are not nanoseconds.
MIN_FIX_INTERVAL_NS = 1_000_000


#: A detection this far outside every field of view is counted as outside, metres: sensors
#: report a little beyond the polygons their FOVs are drawn as (a dash's end, a ghost, a large
#: error at a fisheye's edge: up to 2.5 m in the simulator's drives); what this check is for —
#: a wrong config, a wrong frame, garbage — lies far beyond.
FOV_OUTSIDE_M = 5.0


def validate_drive(drive: Drive, where: str, config: VehicleConfig | None = None) -> list[str]:
    """Refuse values no real drive holds; return warnings for the suspicious ones.

    Errors (one line, naming the stream and the stamp): a negative GNSS/reference σ or speed,
    a speed beyond :data:`MAX_SPEED_MPS`, a heading outside ±360°, an altitude beyond
    :data:`MAX_ALTITUDE_M`, stamps that cannot be nanoseconds (fixes under a millisecond apart
    in the median: microseconds?), GNSS and odometry that do not overlap in time, detection
    covariances that are not symmetric positive semi-definite, negative detection lengths,
    widths, diameters or heights. Warnings: a reference that does not overlap the GNSS in
    time, detections beyond
    :data:`MAX_RANGE_M` of their sensor, and (with a ``config``) point and line detections
    more than :data:`FOV_OUTSIDE_M` outside every field of view.

    Args:
        drive: the drive as read.
        where: the source, for the messages.
        config: the vehicle config the drive is checked against (None: no FOV count).

    Raises:
        InputError: the first implausible value.
    """
    for name, track in (("gnss", drive.gnss), ("reference", drive.reference)):
        if track is None or len(track) == 0:
            continue
        _check_track(name, track, where)
    _check_overlap(drive, where)
    warnings = _check_detections(drive, where) + _reference_overlap(drive, where)
    if config is not None:
        warnings += _outside_fov(drive, where, config)
    return warnings


def _outside_fov(drive: Drive, where: str, config: VehicleConfig) -> list[str]:
    """Warnings counting, per kind, the detections (PO, DL; PL are clipped lines) none of
    whose vertices lies in any sensor's field of view grown by :data:`FOV_OUTSIDE_M`: what no
    sensor of this car can have seen (a wrong config, a wrong frame, garbage). Against the
    union, not the detection's own sensor: a pole a lidar reports 3 m beside its polygon
    (noise, a calibration error, a ghost) lies in the fisheye beside it."""
    import shapely

    seen = shapely.union_all([shapely.Polygon(s.fov_vrf) for s in config.sensors])
    seen = seen.buffer(FOV_OUTSIDE_M)
    out: list[str] = []
    for kind in (Kind.PO, Kind.DL):
        table = drive.detections.tables.get(kind)
        if table is None or len(table) == 0:
            continue
        inside = shapely.contains_xy(seen, table.xy[:, 0], table.xy[:, 1])
        per_row = np.zeros(len(table), dtype=np.int64)
        np.add.at(per_row, table.row_of_vertex, inside.astype(np.int64))
        outside = np.flatnonzero(per_row == 0)
        if outside.size:
            first = int(outside[0])
            out.append(
                f"{where}: {outside.size} of {len(table)} {kind.value} detections lie outside "
                f"every field of view of the vehicle config (by more than {FOV_OUTSIDE_M:g} m; "
                f"the first: sensor {table.sensor[first]}, stamp {table.timestamp_ns[first]})"
            )
    return out


def _first(mask: BoolArray) -> int | None:
    rows = np.flatnonzero(mask)
    return int(rows[0]) if rows.size else None


def _check_track(name: str, track: GnssTrack, where: str) -> None:
    t = track.t_ns
    checks = (
        ("sigma_m", track.sigma_m, track.sigma_m < 0, "is negative"),
        ("speed_mps", track.speed_mps, track.speed_mps < 0, "is negative"),
        ("speed_mps", track.speed_mps, track.speed_mps > MAX_SPEED_MPS,
         f"is beyond {MAX_SPEED_MPS:g} m/s"),
        ("heading_deg", track.heading_deg, np.abs(track.heading_deg) > 360.0,
         "is outside ±360°"),
        ("alt", track.alt_m, np.abs(track.alt_m) > MAX_ALTITUDE_M,
         f"is beyond ±{MAX_ALTITUDE_M:g} m"),
    )  # fmt: skip
    for column, values, bad, what in checks:
        i = _first(bad)
        if i is not None:
            raise InputError(
                f"{name} {column} {float(values[i])!r} {what}",
                where=f"{where}: {name}, stamp {t[i]}",
            )
    if t.size >= 3 and np.median(np.diff(t)) < MIN_FIX_INTERVAL_NS:
        gap = float(np.median(np.diff(t)))
        raise InputError(
            f"{name} fixes {gap / 1e3:g} µs apart in the median: the stamps are not nanoseconds",
            where=f"{where}: {name}",
            hint="write t_ns in nanoseconds since the epoch (microseconds × 1000)",
        )


def _check_overlap(drive: Drive, where: str) -> None:
    g, e = drive.gnss.t_ns, drive.egomotion.t_ns
    if g.size and e.size and (g[-1] < e[0] or e[-1] < g[0]):
        raise InputError(
            f"GNSS ({g[0]}–{g[-1]} ns) and odometry ({e[0]}–{e[-1]} ns) do not overlap in time",
            where=where,
            hint="are both streams from the same drive, in the same time base?",
        )


def _reference_overlap(drive: Drive, where: str) -> list[str]:
    """A warning when the reference and the GNSS do not overlap in time: a drive may be
    mapped with its reference alone, but no localisation of it can be evaluated."""
    ref, g = drive.reference, drive.gnss.t_ns
    if ref is None or len(ref) == 0 or g.size == 0:
        return []
    r = ref.t_ns
    if r[-1] < g[0] or g[-1] < r[0]:
        return [
            f"{where}: the reference ({r[0]}–{r[-1]} ns) and the GNSS ({g[0]}–{g[-1]} ns) do "
            "not overlap in time: a localisation of this drive cannot be evaluated against it"
        ]
    return []


def _check_detections(drive: Drive, where: str) -> list[str]:
    warnings: list[str] = []
    for kind, table in drive.detections.tables.items():
        if len(table) == 0:
            continue
        c = table.cov
        known = np.isfinite(c).all(axis=(1, 2))
        a, b, b2, d = c[:, 0, 0], c[:, 0, 1], c[:, 1, 0], c[:, 1, 1]
        tol = 1e-9 * np.maximum(np.abs(a) + np.abs(d), 1e-12)
        with np.errstate(invalid="ignore"):
            bad = known & (
                (np.abs(b - b2) > tol) | (a < -tol) | (d < -tol) | (a * d - b * b < -tol * tol)
            )
        i = _first(bad)
        if i is not None:
            row = int(table.row_of_vertex[i])
            raise InputError(
                f"{kind.value} detection covariance {c[i].tolist()} is not symmetric positive "
                "semi-definite",
                where=f"{where}: detections, sensor {table.sensor[row]}, stamp "
                f"{table.timestamp_ns[row]}",
            )
        for column in ("length", "width", "diameter", "height"):
            values = getattr(table, column)
            row_bad = _first(values < 0)
            if row_bad is not None:
                raise InputError(
                    f"{kind.value} detection {column} {float(values[row_bad])!r} is negative",
                    where=f"{where}: detections, sensor {table.sensor[row_bad]}, stamp "
                    f"{table.timestamp_ns[row_bad]}",
                )
        far = np.hypot(table.xy[:, 0], table.xy[:, 1]) > MAX_RANGE_M
        if far.any():
            warnings.append(
                f"{where}: {int(far.sum())} {kind.value} detection vertices lie beyond "
                f"{MAX_RANGE_M:g} m of their sensor"
            )
    return warnings
