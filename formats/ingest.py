"""``lbl ingest``: read a drive log of any supported kind, validate it, report on it (spec §5).

The source kinds, chosen by what ``source`` is:

* a ROS 1 ``.bag`` file, a ROS 2 bag folder (with ``metadata.yaml``) or a ROS 2 storage file
  (``.db3``, ``.mcap``) — :mod:`formats.rosbag`;
* a plain-file folder (``gnss.csv``/``.parquet``, …) — :mod:`formats.plainfiles`;
* a canonical ``NAME.drive/`` dataset (re-checked against a vehicle config) — :mod:`formats.drive`.

Every reader rejects bad input with one line naming the file and the line, topic or stamp;
exact duplicate stamps are dropped and counted. :class:`IngestReport` says what was read:
message counts, rates, duration, distance driven, gaps longer than a second.
"""

from __future__ import annotations

import logging
from collections.abc import Callable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from formats import drive as drive_format
from formats import plainfiles, rosbag
from lbl.config import VehicleConfig
from lbl.drive import Drive, StreamInput, check_sensor_kinds, gaps, validate_drive
from lbl.errors import InputError, UsageError
from lbl.landmarks import LandmarkTable

log = logging.getLogger("lbl")

__all__ = ["GAP_S", "IngestReport", "SensorReport", "StreamReport", "ingest", "source_kind"]

#: Gaps between consecutive stamps longer than this are reported, seconds.
GAP_S = 1.0

SourceKind = Literal["ros1", "ros2", "plain", "drive"]
ProgressFn = Callable[[int, int], None]


@dataclass(frozen=True)
class StreamReport:
    """One stream as read.

    Attributes:
        stream: ``gnss``, ``egomotion``, ``reference``, ``detections``, ``gnss_heading``, …
        origin: file, or bag and topic.
        messages: records read.
        kept: records in the drive (after dropping).
        duplicates: exact duplicate stamps dropped.
        dropped: records skipped otherwise (see ``note``).
        note: why records were skipped.
        span_s: first to last stamp, seconds (0 if not a stamped stream).
        rate_hz: mean rate (records − 1) / span, NaN if it cannot be computed.
        gaps: ``(stamp, seconds)`` of each gap longer than :data:`GAP_S`.
    """

    stream: str
    origin: str
    messages: int
    kept: int
    duplicates: int
    dropped: int
    note: str
    span_s: float
    rate_hz: float
    gaps: tuple[tuple[int, float], ...]


@dataclass(frozen=True)
class SensorReport:
    """One landmark sensor's cycles and detections."""

    sensor: str
    cycles: int
    empty_cycles: int
    detections: Mapping[str, int]
    rate_hz: float
    gaps: tuple[tuple[int, float], ...]


@dataclass(frozen=True)
class IngestReport:
    """What ingest read (``as_dict`` is the ``--json`` output).

    Attributes:
        source: the source path.
        kind: ``ros1``, ``ros2``, ``plain`` or ``drive``.
        drive_id, weather, config: metadata of the drive.
        duration_s: first to last stamp over all streams.
        distance_m: geodesic distance driven, metres, on ``distance_from``.
        distance_from: ``reference`` or ``gnss``.
        streams: per stream/topic.
        sensors: per landmark sensor.
        duplicates_dropped: all duplicates over all streams.
        sources: the input files (for the dataset manifest).
    """

    source: str
    kind: SourceKind
    drive_id: str
    weather: str
    config: str
    duration_s: float
    distance_m: float
    distance_from: str
    streams: tuple[StreamReport, ...]
    sensors: tuple[SensorReport, ...]
    duplicates_dropped: int
    sources: tuple[str, ...]

    def as_dict(self) -> dict[str, Any]:
        """The report as JSON-ready data."""
        return asdict(self)

    def summary_lines(self) -> list[str]:
        """A human summary, a few lines."""
        lines = [
            f"drive {self.drive_id} ({self.kind}, {self.weather}): {self.duration_s:.1f} s, "
            f"{self.distance_m:,.0f} m (from {self.distance_from})",
        ]
        for s in self.streams:
            rate = f", {s.rate_hz:.1f} Hz" if np.isfinite(s.rate_hz) else ""
            extra = f", {s.duplicates} duplicates dropped" if s.duplicates else ""
            extra += f", {s.dropped} skipped ({s.note})" if s.dropped else ""
            extra += f", {len(s.gaps)} gaps > {GAP_S:g} s" if s.gaps else ""
            lines.append(f"  {s.stream:<18} {s.messages:>9,} from {s.origin}{rate}{extra}")
        for r in self.sensors:
            kinds = ", ".join(f"{n:,} {k}" for k, n in r.detections.items() if n) or "nothing"
            rate = f", {r.rate_hz:.1f} Hz" if np.isfinite(r.rate_hz) else ""
            gap = f", {len(r.gaps)} gaps > {GAP_S:g} s" if r.gaps else ""
            lines.append(
                f"  sensor {r.sensor:<11} {r.cycles:>9,} cycles ({r.empty_cycles:,} empty)"
                f"{rate}: {kinds}{gap}"
            )
        return lines


# --------------------------------------------------------------------------------------------
# Dispatch


def source_kind(source: Path | str) -> SourceKind:
    """What kind of drive log ``source`` is.

    Raises:
        InputError: it does not exist or is none of the supported kinds.
    """
    p = Path(source)
    if not p.exists():
        raise InputError("no such file or folder", where=str(p))
    if p.is_file() and p.suffix == ".bag":
        return "ros1"
    if rosbag.is_bag(p):
        return "ros2"
    if drive_format.is_drive_dataset(p):
        return "drive"
    if plainfiles.is_plainfiles(p):
        return "plain"
    raise InputError(
        "not a drive log: expected a .bag, a ROS 2 bag (folder, .db3, .mcap), a folder of plain "
        "tables (gnss.csv, egomotion.csv, …) or a NAME.drive dataset",
        where=str(p),
    )


def _from_dataset(
    path: Path, config: VehicleConfig | None
) -> tuple[Drive, list[StreamInput], list[str]]:
    drive = drive_format.read_drive(path)
    if config is not None:
        det = drive.detections
        where_c = str(path / "cycles.parquet")
        check_sensor_kinds(
            config,
            det.cycle_sensor,
            np.full(det.cycle_sensor.shape[0], "", dtype=np.str_),
            lambda i: f"{where_c}: row {i + 1}, stamp {det.cycle_t_ns[i]}",
        )
        for kind, table in det.tables.items():

            def where(i: int, t: LandmarkTable = table) -> str:
                return f"{path / 'detections.parquet'}: stamp {t.timestamp_ns[i]}"

            kinds = np.full(len(table), kind.value, dtype=np.str_)
            check_sensor_kinds(config, table.sensor, kinds, where)
    inputs = [
        StreamInput("gnss", str(path / "gnss.parquet"), len(drive.gnss)),
        StreamInput("egomotion", str(path / "egomotion.parquet"), len(drive.egomotion)),
        StreamInput("detections", str(path / "detections.parquet"), len(drive.detections)),
    ]
    if drive.reference is not None:
        inputs.insert(
            2, StreamInput("reference", str(path / "reference.parquet"), len(drive.reference))
        )
    return drive, inputs, [str(f) for f in sorted(path.iterdir()) if f.is_file()]


def ingest(
    source: Path | str,
    *,
    config: VehicleConfig | None,
    topics: Mapping[str, str] | None = None,
    reference_origin: tuple[float, float] | None = None,
    progress: ProgressFn | None = None,
    strict: bool = False,
) -> tuple[Drive, IngestReport]:
    """Read and validate a drive log of any supported kind.

    Args:
        source: a bag, a ROS 2 bag folder or storage file, a plain-file folder or a
            ``NAME.drive`` dataset.
        config: the vehicle config: detections of sensors it does not know, or of kinds a
            sensor cannot observe, are errors. ``None`` skips those two checks.
        topics: ``{stream: topic}`` overrides for bags (see :data:`formats.rosbag.STREAMS`).
        reference_origin: (lon, lat) of the ENU frame of a reference logged as Odometry.
        progress: ``progress(done, total)`` while reading (messages for bags, tables for
            plain files).
        strict: the suspicious values :func:`lbl.drive.validate_drive` warns about
            (detections out of range or outside every field of view) are errors.

    Returns:
        The drive (its config name and hash filled from ``config`` where the log names none)
        and the report.

    Raises:
        InputError: bad input, as one line naming the file and the row/topic/stamp.
        FormatError: a damaged ``NAME.drive`` dataset.
    """
    path = Path(source)
    kind = source_kind(path)
    if topics and kind not in ("ros1", "ros2"):
        raise UsageError("--topic: topic mappings apply to bags only", where=str(path))
    if kind in ("ros1", "ros2"):
        drive, inputs = rosbag.load_bag(
            path,
            config=config,
            topics=topics,
            reference_origin=reference_origin,
            progress=progress,
        )
        sources = [str(path)]
    elif kind == "plain":
        drive, inputs = plainfiles.load_plainfiles(path, config=config)
        sources = sorted({i.origin for i in inputs})
    else:
        drive, inputs, sources = _from_dataset(path, config)
    if progress is not None and kind not in ("ros1", "ros2"):
        progress(len(inputs), len(inputs))
    if config is not None:
        drive = drive.with_(
            config_name=drive.config_name or Path(config.source).name or config.name,
            config_sha256=drive.config_sha256 or config.sha256,
        )
    for warning in validate_drive(drive, str(path), config):
        if strict:
            raise InputError(f"{warning} (--strict)")
        log.warning("%s", warning)
    return drive, _report(path, kind, drive, inputs, sources)


# --------------------------------------------------------------------------------------------
# Report


def _timing(t_ns: np.ndarray[Any, Any]) -> tuple[float, float, tuple[tuple[int, float], ...]]:
    span = float(t_ns[-1] - t_ns[0]) / 1e9 if t_ns.shape[0] else 0.0
    rate = (t_ns.shape[0] - 1) / span if span > 0 else float("nan")
    found = tuple((t, d / 1e9) for t, d in gaps(t_ns, int(GAP_S * 1e9)))
    return span, rate, found


def _stream_report(info: StreamInput, drive: Drive) -> StreamReport:
    stamps = {
        "gnss": drive.gnss.t_ns,
        "egomotion": drive.egomotion.t_ns,
        "reference": drive.reference.t_ns if drive.reference is not None else None,
    }.get(info.stream)
    kept = info.records - info.duplicates - info.dropped
    span, rate, found = (0.0, float("nan"), ()) if stamps is None else _timing(stamps)
    return StreamReport(
        stream=info.stream,
        origin=info.origin,
        messages=info.records,
        kept=kept,
        duplicates=info.duplicates,
        dropped=info.dropped,
        note=info.note,
        span_s=span,
        rate_hz=rate,
        gaps=found,
    )


def _sensor_reports(drive: Drive) -> tuple[SensorReport, ...]:
    det = drive.detections
    counts = det.counts_by_sensor()
    out = []
    for sensor, n in det.cycles_by_sensor().items():
        stamps = det.cycle_t_ns[det.cycle_sensor == sensor]
        seen = [t.timestamp_ns[t.sensor == sensor] for t in det.tables.values()]
        empty = int((~np.isin(stamps, np.concatenate(seen))).sum())
        _span, rate, found = _timing(stamps)
        kinds = {k: counts.get(sensor, {}).get(k, 0) for k in ("PO", "DL", "PL")}
        out.append(SensorReport(sensor, n, empty, kinds, rate, found))
    return tuple(out)


def _report(
    path: Path, kind: SourceKind, drive: Drive, inputs: list[StreamInput], sources: list[str]
) -> IngestReport:
    distance, source = drive.distance_m()
    return IngestReport(
        source=str(path),
        kind=kind,
        drive_id=drive.drive_id,
        weather=drive.weather,
        config=drive.config_name,
        duration_s=drive.duration_s(),
        distance_m=distance,
        distance_from=source,
        streams=tuple(_stream_report(i, drive) for i in inputs),
        sensors=_sensor_reports(drive),
        duplicates_dropped=sum(i.duplicates for i in inputs),
        sources=tuple(sources),
    )
