"""ROS 1 and ROS 2 bags (spec §5, §5.1), read and written with ``rosbags`` — no ROS installation.

Reading streams the bag in record order and appends each message's values to typed growable
buffers (8 bytes per value, see :class:`_Rows`), dropping the message at once: a bag of
millions of messages never lives in memory as message objects, and memory grows with the
drive's arrays (a few hundred bytes per message), not with the bag. The ``lbl_msgs`` types are
registered from the ``.msg`` text shipped in ``formats/msg/lbl_msgs/msg``.

Topics (defaults of spec §5.1, each configurable as ``STREAM=TOPIC``):

=================== ======================== ============================================
stream              default topic            type
=================== ======================== ============================================
gnss                /gnss/fix                sensor_msgs/NavSatFix (required)
gnss_heading        /gnss/heading            std_msgs/Float64, compass bearing, degrees
egomotion           /egomotion               nav_msgs/Odometry, frame occs (required)
reference           /reference/fix           NavSatFix, or Odometry in ENU (needs an origin)
reference_heading   /reference/heading       std_msgs/Float64
landmarks           /landmarks/*             lbl_msgs/LandmarkArray (glob; comma-separated)
metadata            /lbl/drive               std_msgs/String holding the drive.json object
=================== ======================== ============================================

Stamps are the message header stamps (the bag's record time where a header stamp is zero, and
always for the header-less Float64 headings, which are matched to the fix logged nearest).
"""

from __future__ import annotations

import array
import fnmatch
import json
import logging
import math
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray
from rosbags.highlevel import AnyReader, AnyReaderError
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import StoragePlugin
from rosbags.rosbag2 import Writer as Writer2
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from formats.io import atomic_path, json_loads
from lbl.config import VehicleConfig
from lbl.drive import (
    WEATHER,
    Detections,
    Drive,
    EgoMotion,
    GnssTrack,
    StreamInput,
    check_finite,
    check_lonlat,
    check_sensor_kinds,
    check_stamps,
)
from lbl.errors import InputError
from lbl.frames import LocalFrame, yaw_to_bearing
from lbl.landmarks import Kind, LandmarkTable

__all__ = [
    "DEFAULT_TOPICS",
    "STREAMS",
    "is_bag",
    "lbl_typestore",
    "load_bag",
    "read_bag",
    "resolve_topics",
    "write_ros1_bag",
    "write_ros2_bag",
]

NAVSATFIX = "sensor_msgs/msg/NavSatFix"
FLOAT64 = "std_msgs/msg/Float64"
ODOMETRY = "nav_msgs/msg/Odometry"
STRING = "std_msgs/msg/String"
LANDMARK = "lbl_msgs/msg/Landmark"
LANDMARK_ARRAY = "lbl_msgs/msg/LandmarkArray"

log = logging.getLogger(__name__)

DEFAULT_TOPICS: Mapping[str, str] = {
    "gnss": "/gnss/fix",
    "gnss_heading": "/gnss/heading",
    "egomotion": "/egomotion",
    "reference": "/reference/fix",
    "reference_heading": "/reference/heading",
    "landmarks": "/landmarks/*",
    "metadata": "/lbl/drive",
}
STREAMS = tuple(DEFAULT_TOPICS)
_TYPES: Mapping[str, tuple[str, ...]] = {
    "gnss": (NAVSATFIX,),
    "gnss_heading": (FLOAT64,),
    "egomotion": (ODOMETRY,),
    "reference": (NAVSATFIX, ODOMETRY),
    "reference_heading": (FLOAT64,),
    "landmarks": (LANDMARK_ARRAY,),
    "metadata": (STRING,),
}
_KINDS = (Kind.PO, Kind.DL, Kind.PL)  # Landmark.kind: POINT=0, LINE=1, POLYLINE=2
_PROGRESS_EVERY = 4096
_NAN4 = np.full(4, np.nan).tobytes()  # one unknown 2×2 covariance

ProgressFn = Callable[[int, int], None]


# --------------------------------------------------------------------------------------------
# Message types


@cache
def _lbl_types() -> dict[str, Any]:
    folder = resources.files("formats") / "msg" / "lbl_msgs" / "msg"
    types: dict[str, Any] = {}
    for name in ("Landmark", "LandmarkArray"):
        text = (folder / f"{name}.msg").read_text(encoding="utf-8")
        types.update(get_types_from_msg(text, f"lbl_msgs/msg/{name}"))
    return types


def lbl_typestore(*, ros1: bool = False) -> Any:
    """The standard typestore (ROS 1 Noetic or ROS 2 Humble) plus the ``lbl_msgs`` types."""
    store = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    store.register(_lbl_types())
    return store


# --------------------------------------------------------------------------------------------
# Topic mapping


def resolve_topics(overrides: Mapping[str, str] | None = None) -> dict[str, str]:
    """The default topics with ``STREAM=TOPIC`` overrides applied.

    Raises:
        InputError: an unknown stream name or an empty topic.
    """
    topics = dict(DEFAULT_TOPICS)
    for stream, topic in (overrides or {}).items():
        if stream not in topics:
            raise InputError(
                f"unknown stream {stream!r} in a topic mapping",
                hint=f"streams: {', '.join(STREAMS)}",
            )
        if not topic.strip():
            raise InputError(f"empty topic for stream {stream!r}")
        topics[stream] = topic.strip()
    return topics


def is_bag(path: Path | str) -> bool:
    """Whether ``path`` is a ROS 1 ``.bag``, a ROS 2 storage file or a ROS 2 bag folder."""
    p = Path(path)
    if p.is_dir():
        return (p / "metadata.yaml").is_file()
    return p.is_file() and p.suffix in (".bag", ".db3", ".mcap")


def _bag_paths(path: Path) -> list[Path]:
    """What to hand to AnyReader: the bag folder of a storage file that belongs to one."""
    if path.is_file() and path.suffix in (".db3", ".mcap"):
        meta = path.parent / "metadata.yaml"
        if meta.is_file() and path.name in meta.read_text(encoding="utf-8", errors="replace"):
            return [path.parent]
    return [path]


# --------------------------------------------------------------------------------------------
# Typed growable buffers: 8 bytes per value, no Python object kept per message


class _Rows:
    """Rows of ``width`` numbers appended to one growable C buffer (:class:`array.array`).

    A row costs its 8-byte values and nothing else: no tuple, float or message object is kept,
    so memory stays that of the final (N, width) array, and the garbage collector has nothing
    to scan. ``add(row)`` appends a tuple; ``add_bytes`` appends packed float64 values.
    """

    def __init__(self, width: int, typecode: Literal["d", "q"] = "d") -> None:
        self.width = width
        self.buf: array.array[Any] = array.array(typecode)
        self.add: Callable[[Iterable[Any]], None] = self.buf.extend
        self.add_bytes: Callable[[bytes], None] = self.buf.frombytes

    def take(self) -> NDArray[Any]:
        """The (N, width) array, a view of the buffer, which this object then lets go of (so
        the memory is freed as soon as the caller drops the array)."""
        buf, self.buf = self.buf, array.array(self.buf.typecode)
        self.add, self.add_bytes = self.buf.extend, self.buf.frombytes
        dtype = np.float64 if buf.typecode == "d" else np.int64
        return np.frombuffer(buf, dtype=dtype).reshape(-1, self.width)


class _Names:
    """Interns strings as small integer codes."""

    def __init__(self) -> None:
        self.codes: dict[str, int] = {}

    def __call__(self, name: str) -> int:
        code = self.codes.get(name)
        if code is None:
            code = self.codes[name] = len(self.codes)
        return code

    def lookup(self, codes: NDArray[np.int64]) -> NDArray[np.str_]:
        names = np.array(list(self.codes) or [""], dtype=np.str_)
        return names[codes] if codes.size else np.zeros(0, dtype=np.str_)


def _stamp(header: Any, bag_t: int) -> int:
    t = int(header.stamp.sec) * 1_000_000_000 + int(header.stamp.nanosec)
    return t if t else bag_t


# --------------------------------------------------------------------------------------------
# Stream collectors


@dataclass
class _Topic:
    """One topic being read: its stream, message count, and per-stream buffers."""

    stream: str
    name: str
    msgtype: str
    messages: int = 0
    dropped: int = 0
    ints: _Rows = field(init=False)  # stamps and message indices, int64
    floats: _Rows = field(init=False)  # the values, float64

    def __post_init__(self) -> None:
        # fix: (t, bag t, index), (lon, lat, alt, sigma); odometry: (t, index), (x, y, yaw,
        # speed, yaw rate); heading: (bag t, index), (value)
        widths = {NAVSATFIX: (3, 4), ODOMETRY: (2, 5), FLOAT64: (2, 1)}.get(self.msgtype, (1, 1))
        self.ints = _Rows(widths[0], "q")
        self.floats = _Rows(widths[1])


class _Collector:
    """Turns deserialised messages into rows of typed buffers, one handler per stream."""

    def __init__(self, bag: str) -> None:
        self.bag = bag
        self.sensors = _Names()
        self.subtypes = _Names()
        self.topics = _Names()
        # landmarks: per cycle (t, sensor, topic, message index in topic, landmark count)
        self.cycles = _Rows(5, "q")
        # per landmark (kind code, subtype code, point count, covariance count)
        self.lm_int = _Rows(4, "q")
        self.lm_attr = _Rows(4)  # length, width, diameter, height
        self.points = _Rows(2)  # x, y in SRF
        self.cov = _Rows(4)  # per point, row-major 2×2
        self.metadata: dict[str, Any] | None = None

    def handle(self, topic: _Topic, msg: Any, bag_t: int) -> None:
        i = topic.messages
        topic.messages += 1
        s = topic.stream
        if s in ("gnss", "reference") and topic.msgtype == NAVSATFIX:
            if int(msg.status.status) < 0:  # STATUS_NO_FIX: no position at all
                topic.dropped += 1
                return
            c = msg.position_covariance
            sigma = (
                math.sqrt(max(0.5 * (c[0] + c[4]), 0.0))
                if msg.position_covariance_type
                else math.nan
            )
            topic.ints.add((_stamp(msg.header, bag_t), bag_t, i))
            topic.floats.add((msg.longitude, msg.latitude, msg.altitude, sigma))
        elif s in ("egomotion", "reference"):
            p, q = msg.pose.pose.position, msg.pose.pose.orientation
            yaw = math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))
            tw = msg.twist.twist
            topic.ints.add((_stamp(msg.header, bag_t), i))
            topic.floats.add((p.x, p.y, yaw, tw.linear.x, tw.angular.z))
        elif s in ("gnss_heading", "reference_heading"):
            topic.ints.add((bag_t, i))
            topic.floats.add((msg.data,))
        elif s == "landmarks":
            self._landmarks(topic, msg, bag_t, i)
        elif s == "metadata":
            self._metadata(topic, msg.data, i)

    def _landmarks(self, topic: _Topic, msg: Any, bag_t: int, i: int) -> None:
        sensor = msg.header.frame_id or topic.name.rsplit("/", 1)[-1]
        lms = msg.landmarks
        self.cycles.add(
            (_stamp(msg.header, bag_t), self.sensors(sensor), self.topics(topic.name), i, len(lms))
        )
        for lm in lms:
            pts = lm.points
            cov = lm.covariance
            self.lm_int.add((lm.kind, self.subtypes(lm.subtype), len(pts), len(cov)))
            self.lm_attr.add((lm.length, lm.width, lm.diameter, lm.height))
            self.points.add([c for p in pts for c in (p.x, p.y)])
            if len(cov) == 4 * len(pts):
                self.cov.add_bytes(np.asarray(cov, dtype=np.float64).tobytes())
            else:  # empty (= use the error model) or a wrong count, which is checked later
                self.cov.add_bytes(_NAN4 * len(pts))

    def _metadata(self, topic: _Topic, text: str, i: int) -> None:
        try:
            meta = json_loads(text)
        except json.JSONDecodeError as exc:
            raise InputError(
                f"drive metadata is not JSON: {exc.msg}",
                where=f"{self.bag}: topic {topic.name}, message {i + 1}",
            ) from None
        if not isinstance(meta, dict) or meta.get("weather", "dry") not in WEATHER:
            raise InputError(
                "drive metadata must be a JSON object with weather dry, wet or rain",
                where=f"{self.bag}: topic {topic.name}, message {i + 1}",
            )
        self.metadata = meta


# --------------------------------------------------------------------------------------------
# Reading


def _select(reader: AnyReader, topics: Mapping[str, str], bag: str) -> dict[str, _Topic]:
    """Map the bag's topics to streams, checking types and the required streams."""
    available = reader.topics
    chosen: dict[str, _Topic] = {}
    for stream, name in topics.items():
        if stream == "landmarks":
            patterns = [p.strip() for p in name.split(",") if p.strip()]
            names = [t for t in available if any(fnmatch.fnmatchcase(t, p) for p in patterns)]
        else:
            names = [name] if name in available else []
        if not names and name != DEFAULT_TOPICS[stream]:  # asked for (--topic), not there
            log.warning(
                "%s: no topic matches --topic %s=%s: the drive has no %s stream (topics in the "
                "bag: %s)", bag, stream, name, stream, ", ".join(sorted(available)) or "none",
            )  # fmt: skip
        for t in names:
            msgtype = available[t].msgtype or ""
            if msgtype not in _TYPES[stream]:
                raise InputError(
                    f"topic {t} has type {msgtype}, but the {stream} stream needs "
                    f"{' or '.join(_TYPES[stream])}",
                    where=bag,
                    hint=f"map another topic with --topic {stream}=TOPIC",
                )
            chosen[t] = _Topic(stream, t, msgtype)
    for stream in ("gnss", "egomotion"):
        if not any(t.stream == stream for t in chosen.values()):
            raise InputError(
                f"no topic {topics[stream]} for the required {stream} stream "
                f"(topics in the bag: {', '.join(sorted(available)) or 'none'})",
                where=bag,
                hint=f"map it with --topic {stream}=TOPIC",
            )
    return chosen


def _where(
    bag: str, topic: str, index: NDArray[np.int64], t: NDArray[np.int64]
) -> Callable[[int], str]:
    return lambda i: f"{bag}: topic {topic}, message {int(index[i]) + 1}, stamp {int(t[i])}"


def _one(chosen: Mapping[str, _Topic], stream: str) -> _Topic | None:
    found = [t for t in chosen.values() if t.stream == stream]
    return found[0] if found else None


def _headings(
    fix_bag_t: NDArray[np.int64], heading: _Topic | None, bag: str
) -> NDArray[np.float64] | None:
    """Headings matched to the fixes by bag record time (nearest within half a fix period)."""
    if heading is None or not heading.messages:
        return None
    ints = heading.ints.take()
    ht, hv = ints[:, 0], heading.floats.take()[:, 0]
    check_finite("heading", hv, _where(bag, heading.name, ints[:, 1], ht), allow_nan=True)
    order = np.argsort(ht, kind="stable")
    ht, hv = ht[order], hv[order]
    period = np.median(np.diff(fix_bag_t)) if fix_bag_t.shape[0] > 1 else 1e8
    j = np.clip(np.searchsorted(ht, fix_bag_t), 1, max(ht.shape[0] - 1, 1))
    lo = np.clip(j - 1, 0, ht.shape[0] - 1)
    hi = np.clip(j, 0, ht.shape[0] - 1)
    near = np.where(np.abs(ht[hi] - fix_bag_t) < np.abs(ht[lo] - fix_bag_t), hi, lo)
    ok = np.abs(ht[near] - fix_bag_t) <= 0.5 * period
    return np.where(ok, hv[near], np.nan)


def _fix_track(topic: _Topic, heading: _Topic | None, bag: str) -> tuple[GnssTrack, StreamInput]:
    ints, rows = topic.ints.take(), topic.floats.take()
    t, bag_t, idx = ints[:, 0], ints[:, 1], ints[:, 2]
    where = _where(bag, topic.name, idx, t)
    lonlat = rows[:, 0:2]
    check_lonlat(lonlat, where)
    check_finite("altitude", rows[:, 2], where, allow_nan=True)
    keep = check_stamps(t, where)
    hd = _headings(bag_t, heading, bag)
    track = GnssTrack.build(
        t[keep],
        lonlat[keep],
        alt_m=rows[keep, 2],
        sigma_m=rows[keep, 3],
        heading_deg=None if hd is None else hd[keep],
    )
    origin = topic.name
    note = "messages without a fix skipped" if topic.dropped else ""
    info = StreamInput(
        topic.stream, f"{bag}: {origin}", topic.messages, int((~keep).sum()), topic.dropped, note
    )
    return track, info


def _odometry(
    topic: _Topic, bag: str
) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.bool_], StreamInput]:
    ints, rows = topic.ints.take(), topic.floats.take()
    t, idx = ints[:, 0], ints[:, 1]
    where = _where(bag, topic.name, idx, t)
    check_finite("pose (x, y, yaw)", rows[:, 0:3], where)
    check_finite("twist", rows[:, 3:5], where, allow_nan=True)
    keep = check_stamps(t, where)
    info = StreamInput(topic.stream, f"{bag}: {topic.name}", topic.messages, int((~keep).sum()))
    return rows, t, keep, info


def _ego(topic: _Topic, bag: str) -> tuple[EgoMotion, StreamInput]:
    rows, t, keep, info = _odometry(topic, bag)
    ego = EgoMotion.build(
        t[keep], rows[keep, 0:3], speed_mps=rows[keep, 3], yaw_rate_rps=rows[keep, 4]
    )
    return ego, info


def _enu_reference(
    topic: _Topic, bag: str, origin: tuple[float, float] | None
) -> tuple[GnssTrack, StreamInput]:
    if origin is None:
        raise InputError(
            f"the reference topic {topic.name} is nav_msgs/Odometry in ENU: its origin is needed",
            where=bag,
            hint="give --reference-origin LON,LAT",
        )
    rows, t, keep, info = _odometry(topic, bag)
    frame = LocalFrame(*origin)
    track = GnssTrack.build(
        t[keep],
        frame.to_wgs84(rows[keep, 0:2]),
        heading_deg=yaw_to_bearing(rows[keep, 2]),
        speed_mps=rows[keep, 3],
    )
    return track, info


@dataclass
class _Landmarks:
    """The landmark arrays of a bag after streaming (codes, not strings, to stay small)."""

    cycle: NDArray[np.int64]  # (L,) the cycle (message) each landmark came in
    kind: NDArray[np.int64]  # (L,) 0 PO, 1 DL, 2 PL
    subtype: NDArray[np.int64]  # (L,) subtype codes
    npts: NDArray[np.int64]  # (L,)
    attrs: NDArray[np.float64]  # (L, 4) length, width, diameter, height
    xy: NDArray[np.float64]  # (P, 2)
    cov: NDArray[np.float64]  # (P, 4)


def _check_config(
    config: VehicleConfig,
    col: _Collector,
    sensor: NDArray[np.int64],
    kind: NDArray[np.int64],
    where: Callable[[int], str],
) -> None:
    """Check each distinct (sensor, kind) once, reporting its first occurrence; kind −1 checks
    only the sensor."""
    pairs = sensor * 4 + (kind + 1)
    uniq, first = np.unique(pairs, return_index=True)
    order = np.argsort(first)
    uniq, first = uniq[order], first[order]
    names = col.sensors.lookup(uniq // 4)
    kinds = np.array(["", *(k.value for k in _KINDS)], dtype=np.str_)[uniq % 4]
    check_sensor_kinds(config, names, kinds, lambda i: where(int(first[i])))


def _check_landmarks(
    col: _Collector,
    n_lm: NDArray[np.int64],
    sensor: NDArray[np.int64],
    config: VehicleConfig | None,
    where_cycle: Callable[[int], str],
) -> _Landmarks:
    """Validate the landmark arrays: kinds (also against the config), point and covariance
    counts, finite values."""
    lm = col.lm_int.take()
    lms = _Landmarks(
        np.repeat(np.arange(n_lm.shape[0]), n_lm),
        lm[:, 0],
        lm[:, 1],
        lm[:, 2],
        col.lm_attr.take(),
        col.points.take(),
        col.cov.take(),
    )
    ncov = lm[:, 3]
    starts = np.concatenate([[0], np.cumsum(n_lm)])

    def where_lm(j: int) -> str:
        c = int(lms.cycle[j])
        return f"{where_cycle(c)}, landmark {j - starts[c] + 1}"

    bad = np.flatnonzero(lms.kind > 2)
    if bad.size:
        raise InputError(
            f"unknown landmark kind {lms.kind[bad[0]]}",
            where=where_lm(int(bad[0])),
            hint="0 = POINT, 1 = LINE, 2 = POLYLINE",
        )
    if config is not None:
        _check_config(config, col, sensor[lms.cycle], lms.kind, where_lm)
    lo = np.where(lms.kind == 0, 1, 2)
    hi = np.where(lms.kind == 2, np.iinfo(np.int64).max, lo)
    bad = np.flatnonzero((lms.npts < lo) | (lms.npts > hi))
    if bad.size:
        j = int(bad[0])
        raise InputError(
            f"a {_KINDS[lms.kind[j]].value} landmark cannot have {lms.npts[j]} points",
            where=where_lm(j),
        )
    bad = np.flatnonzero((ncov != 0) & (ncov != 4 * lms.npts))
    if bad.size:
        j = int(bad[0])
        raise InputError(
            f"covariance has {ncov[j]} values for {lms.npts[j]} points (4 per point)",
            where=where_lm(j),
        )
    pt_starts = np.concatenate([[0], np.cumsum(lms.npts)])

    def where_pt(p: int) -> str:
        return where_lm(int(np.searchsorted(pt_starts, p, side="right")) - 1)

    check_finite("point", lms.xy, where_pt)
    check_finite("covariance", lms.cov, where_pt, allow_nan=True)
    check_finite("length/width/diameter/height", lms.attrs, where_lm, allow_nan=True)
    return lms


def _tables(
    col: _Collector,
    lms: _Landmarks,
    keep: NDArray[np.bool_],
    t: NDArray[np.int64],
    sensor: NDArray[np.int64],
) -> dict[Kind, LandmarkTable]:
    """One table per kind of the landmarks of the kept cycles, in canonical order."""
    starts = np.cumsum(lms.npts) - lms.npts
    lm_t, lm_s = t[lms.cycle], sensor[lms.cycle]
    kept = keep[lms.cycle]
    # canonical order: stamp, then sensor name (codes are in order of first appearance)
    rank = np.argsort(np.argsort(col.sensors.lookup(np.arange(len(col.sensors.codes)))))
    order = np.lexsort((rank[lm_s], lm_t))
    order = order[kept[order]]
    tables = {}
    for code, k in enumerate(_KINDS):
        rows = order[lms.kind[order] == code]
        vert = _ranges(starts[rows], lms.npts[rows])
        attrs = lms.attrs[rows]
        tables[k] = LandmarkTable(
            kind=k,
            xy=lms.xy[vert],
            cov=lms.cov[vert].reshape(-1, 2, 2),
            offsets=np.concatenate([[0], np.cumsum(lms.npts[rows])]).astype(np.int64),
            ids=np.full(rows.shape[0], -1, dtype=np.int64),
            subtype=col.subtypes.lookup(lms.subtype[rows]),
            timestamp_ns=lm_t[rows],
            sensor=col.sensors.lookup(lm_s[rows]),
            belief=np.zeros(rows.shape[0]),
            length=attrs[:, 0].copy(),
            width=attrs[:, 1].copy(),
            diameter=attrs[:, 2].copy(),
            height=attrs[:, 3].copy(),
        )
    return tables


def _detections(
    col: _Collector, bag: str, config: VehicleConfig | None
) -> tuple[Detections, list[StreamInput]]:
    cyc = col.cycles.take()
    if cyc.shape[0] == 0:
        return Detections.empty(), []
    ct, sensor, topic, msg_i, n_lm = (np.ascontiguousarray(cyc[:, k]) for k in range(5))
    topic_names = col.topics.lookup(np.arange(len(col.topics.codes)))

    def where_cycle(c: int) -> str:
        return f"{bag}: topic {topic_names[topic[c]]}, message {msg_i[c] + 1}, stamp {ct[c]}"

    keep = np.ones(ct.shape[0], dtype=bool)
    infos = []
    for code, name in enumerate(topic_names.tolist()):
        rows = np.flatnonzero(topic == code)

        def where(i: int, rows: NDArray[np.int64] = rows) -> str:
            return where_cycle(int(rows[i]))

        keep[rows] = check_stamps(ct[rows], where)
        dups = int((~keep[rows]).sum())
        infos.append(StreamInput("detections", f"{bag}: {name}", rows.shape[0], dups))
    if config is not None:
        _check_config(config, col, sensor, np.full(ct.shape[0], -1), where_cycle)
    tables = _tables(
        col, _check_landmarks(col, n_lm, sensor, config, where_cycle), keep, ct, sensor
    )
    names = col.sensors.lookup(sensor[keep])
    ct = ct[keep]
    order = np.lexsort((names, ct))
    ct, names = ct[order], names[order]
    first = np.ones(ct.shape[0], dtype=bool)
    first[1:] = (ct[1:] != ct[:-1]) | (names[1:] != names[:-1])
    return Detections(tables, ct[first], names[first]), infos


def _ranges(starts: NDArray[np.int64], counts: NDArray[np.int64]) -> NDArray[np.int64]:
    """Concatenated ``arange(s, s + c)`` for every (s, c), vectorised.

    >>> _ranges(np.array([5, 0]), np.array([2, 3])).tolist()
    [5, 6, 0, 1, 2]
    """
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    shift = starts - (np.cumsum(counts) - counts)
    out: NDArray[np.int64] = (np.repeat(shift, counts) + np.arange(total)).astype(np.int64)
    return out


def _read_errors() -> tuple[type[BaseException], ...]:
    """What a damaged bag can raise while being read (rosbags' sqlite3 storage uses apsw)."""
    import apsw
    from rosbags.rosbag1 import ReaderError as ReaderError1
    from rosbags.rosbag2 import ReaderError as ReaderError2
    from rosbags.serde import SerdeError
    from rosbags.typesys import TypesysError

    return (
        AnyReaderError,
        ReaderError1,
        ReaderError2,
        SerdeError,
        TypesysError,
        OSError,
        apsw.Error,
        UnicodeDecodeError,
    )


def _stream(
    reader: AnyReader, chosen: Mapping[str, _Topic], col: _Collector, progress: ProgressFn | None
) -> None:
    conns = [c for c in reader.connections if c.topic in chosen]
    total = sum(c.msgcount for c in conns)
    done = 0
    for conn, bag_t, raw in reader.messages(connections=conns):
        topic = chosen[conn.topic]
        try:
            msg = reader.deserialize(raw, conn.msgtype)
        except AnyReaderError as exc:
            raise InputError(
                f"cannot decode message {topic.messages + 1}: {exc}",
                where=f"{col.bag}: topic {conn.topic}, record time {bag_t}",
            ) from None
        col.handle(topic, msg, bag_t)
        done += 1
        if progress is not None and done % _PROGRESS_EVERY == 0:
            progress(done, total)
    if progress is not None:
        progress(done, total)


def load_bag(
    path: Path | str,
    *,
    config: VehicleConfig | None = None,
    topics: Mapping[str, str] | None = None,
    reference_origin: tuple[float, float] | None = None,
    progress: ProgressFn | None = None,
) -> tuple[Drive, list[StreamInput]]:
    """Read a ROS 1 ``.bag``, or a ROS 2 bag (folder, ``.db3`` or ``.mcap``), streaming.

    Args:
        path: the bag file or ROS 2 bag folder.
        config: if given, detections of sensors it does not know, or of kinds a sensor cannot
            observe, are errors.
        topics: ``{stream: topic}`` overrides of :data:`DEFAULT_TOPICS`.
        reference_origin: (lon, lat) degrees of the ENU frame of a reference given as
            ``nav_msgs/Odometry``.
        progress: called as ``progress(messages done, messages total)`` every few thousand
            messages.

    Returns:
        The drive (canonical order, duplicate stamps dropped) and how each stream was read.

    Raises:
        InputError: unreadable bag, a missing required topic, a wrong message type, stamps
            going back, non-finite values, coordinates out of range, unknown sensors or
            unobservable kinds — one line naming the bag, topic, message and stamp.
    """
    p = Path(path)
    bag = str(p)
    if not p.exists():
        raise InputError("no such bag", where=bag)
    mapping = resolve_topics(topics)
    col = _Collector(bag)
    try:
        with AnyReader(_bag_paths(p), default_typestore=lbl_typestore()) as reader:
            chosen = _select(reader, mapping, bag)
            _stream(reader, chosen, col, progress)
    except RecursionError:  # a metadata.yaml nested 100 000 deep (the YAML parser recurses)
        raise InputError("cannot read bag: its metadata is nested too deeply", where=bag) from None
    except _read_errors() as exc:  # a YAML parser's message spans lines: its first is enough
        text = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise InputError(f"cannot read bag: {text}", where=bag) from None
    return _assemble(col, chosen, p, config, reference_origin)


def _assemble(
    col: _Collector,
    chosen: Mapping[str, _Topic],
    path: Path,
    config: VehicleConfig | None,
    reference_origin: tuple[float, float] | None,
) -> tuple[Drive, list[StreamInput]]:
    bag = col.bag
    inputs: list[StreamInput] = []
    tracks: dict[str, GnssTrack | None] = {"gnss": None, "reference": None}
    for stream in tracks:
        topic = _one(chosen, stream)
        if topic is None:
            continue
        if topic.msgtype == ODOMETRY:
            tracks[stream], info = _enu_reference(topic, bag, reference_origin)
        else:
            heading = _one(chosen, f"{stream}_heading")
            tracks[stream], info = _fix_track(topic, heading, bag)
            if heading is not None:
                inputs.append(info)
                info = StreamInput(heading.stream, f"{bag}: {heading.name}", heading.messages)
        inputs.append(info)
    ego_topic = _one(chosen, "egomotion")
    assert ego_topic is not None
    ego, info = _ego(ego_topic, bag)
    inputs.append(info)
    gnss = tracks["gnss"]
    for name, stream_len in (("gnss", len(gnss) if gnss else 0), ("egomotion", len(ego))):
        if stream_len == 0:
            topic = _one(chosen, name)
            raise InputError(
                f"the required {name} stream is empty (no usable messages)",
                where=f"{bag}: topic {topic.name if topic else '?'}",
            )
    assert gnss is not None
    detections, det_inputs = _detections(col, bag, config)
    inputs.extend(det_inputs)
    meta = dict(col.metadata or {})
    meta_topic = _one(chosen, "metadata")
    if meta_topic is not None and meta_topic.messages:
        inputs.append(StreamInput("metadata", f"{bag}: {meta_topic.name}", meta_topic.messages))
    extra = meta.get("extra", {})
    drive = Drive(
        drive_id=str(meta.get("drive_id") or (path.stem if path.is_file() else path.name)),
        gnss=gnss,
        egomotion=ego,
        reference=tracks["reference"],
        detections=detections,
        weather=str(meta.get("weather", "dry")),
        config_name=str(meta.get("vehicle_config", "")),
        notes=str(meta.get("notes", "")),
        extra=extra if isinstance(extra, dict) else {"extra": extra},
        config_sha256=str(meta.get("config_sha256", "")),
    )
    return drive, inputs


def read_bag(path: Path | str, **kwargs: Any) -> Drive:
    """Read a bag (see :func:`load_bag` for the arguments)."""
    return load_bag(path, **kwargs)[0]


# --------------------------------------------------------------------------------------------
# Writing


class _Messages:
    """Builds the messages of one typestore (ROS 1 headers carry a ``seq``)."""

    def __init__(self, ros1: bool) -> None:
        self.ros1 = ros1
        self.store = lbl_typestore(ros1=ros1)
        self.T = self.store.types
        self.seq = 0

    def header(self, t_ns: int, frame: str) -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](
            sec=t_ns // 1_000_000_000, nanosec=t_ns % 1_000_000_000
        )
        if self.ros1:
            self.seq += 1
            return self.T["std_msgs/msg/Header"](seq=self.seq, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def serialize(self, msg: Any, msgtype: str) -> bytes:
        if self.ros1:
            return bytes(self.store.serialize_ros1(msg, msgtype))
        return bytes(self.store.serialize_cdr(msg, msgtype))

    def fix(self, track: GnssTrack, i: int, frame: str) -> Any:
        T = self.T
        sigma = float(track.sigma_m[i])
        cov = np.zeros(9)
        if not math.isnan(sigma):
            cov[[0, 4, 8]] = sigma * sigma
        return T[NAVSATFIX](
            header=self.header(int(track.t_ns[i]), frame),
            status=T["sensor_msgs/msg/NavSatStatus"](status=0, service=1),
            latitude=float(track.lonlat_wgs84[i, 1]),
            longitude=float(track.lonlat_wgs84[i, 0]),
            altitude=float(track.alt_m[i]),
            position_covariance=cov,
            position_covariance_type=0 if math.isnan(sigma) else 2,
        )

    def float64(self, value: float) -> Any:
        return self.T[FLOAT64](data=float(value))

    def odometry(self, ego: EgoMotion, i: int) -> Any:
        T = self.T
        x, y, yaw = (float(v) for v in ego.pose_occs[i])
        vec = T["geometry_msgs/msg/Vector3"]
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=y, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
            ),
        )
        twist = T["geometry_msgs/msg/Twist"](
            linear=vec(x=float(ego.speed_mps[i]), y=0.0, z=0.0),
            angular=vec(x=0.0, y=0.0, z=float(ego.yaw_rate_rps[i])),
        )
        return T[ODOMETRY](
            header=self.header(int(ego.t_ns[i]), "occs"),
            child_frame_id="vrf",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](twist=twist, covariance=np.zeros(36)),
        )

    def landmarks(self, t_ns: int, sensor: str, rows: Sequence[tuple[LandmarkTable, int]]) -> Any:
        T = self.T
        point = T["geometry_msgs/msg/Point"]
        out = []
        for table, i in rows:
            cov = table.vertex_cov(i).reshape(-1)
            out.append(
                T[LANDMARK](
                    kind=_KINDS.index(table.kind),
                    subtype=str(table.subtype[i]),
                    points=[point(x=x, y=y, z=0.0) for x, y in table.vertices(i).tolist()],
                    covariance=np.zeros(0) if np.isnan(cov).all() else cov.copy(),
                    length=float(table.length[i]),
                    width=float(table.width[i]),
                    diameter=float(table.diameter[i]),
                    height=float(table.height[i]),
                )
            )
        return T[LANDMARK_ARRAY](header=self.header(t_ns, sensor), landmarks=out)


def _landmark_topic(pattern: str, sensor: str) -> str:
    first = pattern.split(",", maxsplit=1)[0].strip()
    return first.replace("*", sensor) if "*" in first else first


def _events(
    drive: Drive, topics: Mapping[str, str], m: _Messages
) -> Iterator[tuple[str, str, int, Callable[[int], Any], int]]:
    """Every message of the drive as (topic, type, stamp, build, i), in stamp order; the
    message is ``build(i)``."""
    det = drive.detections.canonical()
    by_cycle: dict[tuple[int, str], list[tuple[LandmarkTable, int]]] = {}
    for table in det.tables.values():
        for i, (t, s) in enumerate(
            zip(table.timestamp_ns.tolist(), table.sensor.tolist(), strict=True)
        ):
            by_cycle.setdefault((t, s), []).append((table, i))
    sources: list[tuple[str, str, NDArray[np.int64], Callable[[int], Any]]] = []

    def track(stream: str, tr: GnssTrack | None, frame: str) -> None:
        if tr is None:
            return
        sources.append((topics[stream], NAVSATFIX, tr.t_ns, lambda i: m.fix(tr, i, frame)))
        has = np.flatnonzero(~np.isnan(tr.heading_deg))
        sources.append(
            (
                topics[f"{stream}_heading"],
                FLOAT64,
                tr.t_ns[has],
                lambda i: m.float64(tr.heading_deg[has[i]]),
            )
        )

    def cycle(sensor: str, ts: NDArray[np.int64]) -> Callable[[int], Any]:
        def build(i: int) -> Any:
            t = int(ts[i])
            return m.landmarks(t, sensor, by_cycle.get((t, sensor), []))

        return build

    track("gnss", drive.gnss, "gnss")
    track("reference", drive.reference, "reference")
    ego = drive.egomotion
    sources.append((topics["egomotion"], ODOMETRY, ego.t_ns, lambda i: m.odometry(ego, i)))
    for sensor in np.unique(det.cycle_sensor).tolist():
        rows = np.flatnonzero(det.cycle_sensor == sensor)
        ts = det.cycle_t_ns[rows]
        sources.append(
            (_landmark_topic(topics["landmarks"], sensor), LANDMARK_ARRAY, ts, cycle(sensor, ts))
        )
    meta = {
        "drive_id": drive.drive_id,
        "weather": drive.weather,
        "notes": drive.notes,
        "vehicle_config": drive.config_name,
        "config_sha256": drive.config_sha256,
        "extra": dict(drive.extra),
    }
    t0 = drive.time_span_ns()[0]
    text = json.dumps(meta, sort_keys=True, ensure_ascii=False)
    sources.append(
        (
            topics["metadata"],
            STRING,
            np.array([t0], dtype=np.int64),
            lambda _i: m.T[STRING](data=text),
        )
    )
    sources = [s for s in sources if s[2].shape[0]]
    stamps = np.concatenate([s[2] for s in sources])
    which = np.concatenate([np.full(s[2].shape[0], k) for k, s in enumerate(sources)])
    index = np.concatenate([np.arange(s[2].shape[0]) for s in sources])
    for j in np.lexsort((which, stamps)).tolist():
        topic, msgtype, _ts, build = sources[which[j]]
        yield topic, msgtype, int(stamps[j]), build, int(index[j])


def write_ros2_bag(
    drive: Drive,
    path: Path | str,
    storage: Literal["sqlite3", "mcap"] = "sqlite3",
    *,
    topics: Mapping[str, str] | None = None,
) -> Path:
    """Write a drive as a ROS 2 bag folder (sqlite3 ``.db3`` or ``.mcap`` storage), atomically.

    Every stream goes to its default topic (or ``topics`` overrides); detections go to
    ``/landmarks/<sensor>``, one LandmarkArray per sensor cycle (empty cycles included); the
    drive's metadata to ``/lbl/drive``. GNSS speed is not part of NavSatFix and is not written.

    Returns:
        The bag folder.
    """
    if storage not in ("sqlite3", "mcap"):
        raise InputError(f"unknown ROS 2 storage {storage!r}", hint="use sqlite3 or mcap")
    target = Path(path)
    mapping = resolve_topics(topics)
    m = _Messages(ros1=False)
    plugin = StoragePlugin.SQLITE3 if storage == "sqlite3" else StoragePlugin.MCAP
    with atomic_path(target, directory=True) as tmp:
        # rosbags names the storage file after its folder plus the storage's suffix: the
        # folder's stem, so that out/x.mcap/ holds x.mcap (not x.mcap.mcap)
        stem = target.stem if target.suffix.lower() in (".db3", ".mcap") else target.name
        inner = tmp / stem
        writer = Writer2(inner, version=9, storage_plugin=plugin)
        _write(writer, drive, mapping, m)
        for f in inner.iterdir():
            f.rename(tmp / f.name)
        inner.rmdir()
    return target


def write_ros1_bag(
    drive: Drive, path: Path | str, *, topics: Mapping[str, str] | None = None
) -> Path:
    """Write a drive as a ROS 1 ``.bag``, atomically (topics as :func:`write_ros2_bag`)."""
    target = Path(path)
    mapping = resolve_topics(topics)
    m = _Messages(ros1=True)
    with atomic_path(target) as tmp:
        _write(Writer1(tmp), drive, mapping, m)
    return target


def _write(writer: Any, drive: Drive, topics: Mapping[str, str], m: _Messages) -> None:
    conns: dict[str, Any] = {}
    with writer:
        for topic, msgtype, t_ns, build, i in _events(drive, topics, m):
            conn = conns.get(topic)
            if conn is None:
                conn = conns[topic] = writer.add_connection(topic, msgtype, typestore=m.store)
            writer.write(conn, t_ns, m.serialize(build(i), msgtype))
