"""ROS 1 / ROS 2 bags synthesised in tmp_path with rosbags' writers, read back and ingested."""

from __future__ import annotations

import math
import shutil
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from rosbags.rosbag1 import Writer as Writer1
from rosbags.rosbag2 import Writer as Writer2

from formats.ingest import ingest, source_kind
from formats.rosbag import (
    lbl_typestore,
    load_bag,
    read_bag,
    resolve_topics,
    write_ros1_bag,
    write_ros2_bag,
)
from lbl.drive import Drive
from lbl.errors import InputError
from lbl.frames import LocalFrame
from lbl.landmarks import Kind
from tests.formats.drive_testing import make_drive, vehicle_config

KINDS = ("ros1", "sqlite3", "mcap")


def _drive(seed: int = 5) -> Drive:
    return make_drive(np.random.default_rng(seed))


def _write(drive: Drive, tmp_path: Path, kind: str, **kw: Any) -> Path:
    if kind == "ros1":
        return write_ros1_bag(drive, tmp_path / "drive.bag", **kw)
    return write_ros2_bag(drive, tmp_path / f"drive-{kind}", kind, **kw)  # type: ignore[arg-type]


def _assert_same_content(drive: Drive, back: Drive) -> None:
    assert np.array_equal(back.gnss.t_ns, drive.gnss.t_ns)
    assert np.array_equal(back.gnss.lonlat_wgs84, drive.gnss.lonlat_wgs84)
    assert np.array_equal(back.gnss.heading_deg, drive.gnss.heading_deg, equal_nan=True)
    assert drive.reference is not None and back.reference is not None
    assert np.array_equal(back.reference.lonlat_wgs84, drive.reference.lonlat_wgs84)
    assert np.array_equal(back.egomotion.t_ns, drive.egomotion.t_ns)
    assert np.allclose(back.egomotion.pose_occs, drive.egomotion.pose_occs, rtol=0, atol=1e-12)
    assert np.array_equal(back.egomotion.speed_mps, drive.egomotion.speed_mps, equal_nan=True)
    det, got = drive.detections, back.detections
    assert np.array_equal(got.cycle_t_ns, det.cycle_t_ns)
    assert np.array_equal(got.cycle_sensor, det.cycle_sensor)
    for k in Kind:
        a, b = det.tables[k], got.tables[k]
        assert np.array_equal(a.offsets, b.offsets), k
        assert np.array_equal(a.xy, b.xy), k
        assert np.array_equal(a.cov, b.cov, equal_nan=True), k
        assert np.array_equal(a.timestamp_ns, b.timestamp_ns), k
        assert np.array_equal(a.sensor, b.sensor) and np.array_equal(a.subtype, b.subtype), k
        for attr in ("length", "width", "diameter", "height"):
            assert np.array_equal(getattr(a, attr), getattr(b, attr), equal_nan=True), (k, attr)
    assert (back.drive_id, back.weather, back.notes) == (drive.drive_id, "wet", drive.notes)
    assert dict(back.extra) == dict(drive.extra)


@pytest.mark.parametrize("kind", KINDS)
def test_bag_round_trip(tmp_path: Path, kind: str) -> None:
    drive = _drive()
    path = _write(drive, tmp_path, kind)
    back, inputs = load_bag(path, config=vehicle_config())
    _assert_same_content(drive, back)
    records = {i.origin.split(": ", 1)[1]: i.records for i in inputs}
    assert records == {
        "/gnss/fix": 40,
        "/gnss/heading": int((~np.isnan(drive.gnss.heading_deg)).sum()),
        "/reference/fix": 80,
        "/reference/heading": int((~np.isnan(drive.reference.heading_deg)).sum()),  # type: ignore[union-attr]
        "/egomotion": 200,
        "/landmarks/lidar": 30,
        "/landmarks/front_camera": 30,
        "/lbl/drive": 1,
    }


@pytest.mark.parametrize("kind", ["sqlite3", "mcap"])
def test_ros2_storage_file_is_accepted(tmp_path: Path, kind: str) -> None:
    drive = _drive()
    folder = _write(drive, tmp_path, kind)
    storage = next(p for p in folder.iterdir() if p.suffix in (".db3", ".mcap"))
    assert source_kind(storage) == "ros2" and source_kind(folder) == "ros2"
    _assert_same_content(drive, read_bag(storage))
    alone = tmp_path / f"alone{storage.suffix}"  # a storage file without its metadata.yaml
    shutil.copy(storage, alone)
    _assert_same_content(drive, read_bag(alone))


@pytest.mark.parametrize("kind", KINDS)
def test_ingest_report_of_a_bag(tmp_path: Path, kind: str) -> None:
    drive = _drive()
    path = _write(drive, tmp_path, kind)
    calls: list[tuple[int, int]] = []
    back, report = ingest(path, config=vehicle_config(), progress=lambda d, t: calls.append((d, t)))
    total = 40 + 80 + 200 + 60 + 1
    total += int((~np.isnan(drive.gnss.heading_deg)).sum())
    total += int((~np.isnan(drive.reference.heading_deg)).sum())  # type: ignore[union-attr]
    assert calls[-1] == (total, total)
    assert report.kind == ("ros1" if kind == "ros1" else "ros2")
    assert report.sources == (str(path),)
    assert report.duplicates_dropped == 0
    assert report.distance_from == "reference"
    assert report.distance_m == pytest.approx(drive.reference.length_m())  # type: ignore[union-attr]
    assert report.duration_s == pytest.approx(drive.duration_s())
    lidar = next(s for s in report.sensors if s.sensor == "lidar")
    assert lidar.cycles == 30 and lidar.empty_cycles >= 6
    assert lidar.detections["PO"] == drive.detections.counts_by_sensor()["lidar"]["PO"]
    gnss = next(s for s in report.streams if s.stream == "gnss")
    assert gnss.messages == 40 and gnss.kept == 40 and gnss.rate_hz == pytest.approx(10, rel=0.1)
    assert back.config_name == "car.xml"  # from the log's own metadata
    assert report.as_dict()["streams"][0]["stream"] == "gnss"
    assert any("sensor lidar" in line for line in report.summary_lines())


def test_topic_mapping(tmp_path: Path) -> None:
    drive = _drive()
    topics = {"gnss": "/ublox/fix", "egomotion": "/odom", "landmarks": "/perception/*/landmarks"}
    path = write_ros2_bag(drive, tmp_path / "mapped", topics=topics)
    with pytest.raises(InputError, match="no topic /gnss/fix for the required gnss stream"):
        read_bag(path)
    back = read_bag(path, topics=topics)
    _assert_same_content(drive, back)
    with pytest.raises(InputError, match="unknown stream 'gps'"):
        resolve_topics({"gps": "/x"})


# --------------------------------------------------------------------------------------------
# Hand-made bags for bad input

Msg = tuple[str, str, int, Any]  # topic, type, record time, message


class _Make:
    """Builds messages of the ROS 2 (or ROS 1) typestore."""

    def __init__(self, ros1: bool = False) -> None:
        self.ros1 = ros1
        self.store = lbl_typestore(ros1=ros1)
        self.T = self.store.types

    def header(self, t: int, frame: str = "") -> Any:
        stamp = self.T["builtin_interfaces/msg/Time"](sec=t // 10**9, nanosec=t % 10**9)
        if self.ros1:
            return self.T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return self.T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    def fix(self, t: int, lat: float = 49.0, lon: float = 8.4, status: int = 0) -> Msg:
        T = self.T
        msg = T["sensor_msgs/msg/NavSatFix"](
            header=self.header(t, "gnss"),
            status=T["sensor_msgs/msg/NavSatStatus"](status=status, service=1),
            latitude=lat,
            longitude=lon,
            altitude=100.0,
            position_covariance=np.array([2.25, 0, 0, 0, 2.25, 0, 0, 0, 9.0]),
            position_covariance_type=2,
        )
        return ("/gnss/fix", "sensor_msgs/msg/NavSatFix", t, msg)

    def heading(self, t: int, value: float) -> Msg:
        return (
            "/gnss/heading",
            "std_msgs/msg/Float64",
            t,
            self.T["std_msgs/msg/Float64"](data=value),
        )

    def odom(
        self,
        t: int,
        x: float = 0.0,
        topic: str = "/egomotion",
        yaw: float = 0.0,
        stamp: int | None = None,
    ) -> Msg:
        """Odometry recorded at t, with header stamp t (or ``stamp``)."""
        T = self.T
        vec = T["geometry_msgs/msg/Vector3"]
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=x, y=1.0, z=0.0),
            orientation=T["geometry_msgs/msg/Quaternion"](
                x=0.0, y=0.0, z=math.sin(yaw / 2), w=math.cos(yaw / 2)
            ),
        )
        msg = T["nav_msgs/msg/Odometry"](
            header=self.header(t if stamp is None else stamp, "occs"),
            child_frame_id="vrf",
            pose=T["geometry_msgs/msg/PoseWithCovariance"](pose=pose, covariance=np.zeros(36)),
            twist=T["geometry_msgs/msg/TwistWithCovariance"](
                twist=T["geometry_msgs/msg/Twist"](
                    linear=vec(x=5.0, y=0.0, z=0.0), angular=vec(x=0.0, y=0.0, z=0.1)
                ),
                covariance=np.zeros(36),
            ),
        )
        return (topic, "nav_msgs/msg/Odometry", t, msg)

    def landmarks(
        self,
        t: int,
        sensor: str,
        marks: list[tuple[int, list[tuple[float, float]]]],
        cov: list[float] | None = None,
    ) -> Msg:
        T = self.T
        point = T["geometry_msgs/msg/Point"]
        lms = [
            T["lbl_msgs/msg/Landmark"](
                kind=k,
                subtype="x",
                points=[point(x=x, y=y, z=0.0) for x, y in pts],
                covariance=np.array(cov if cov is not None else [], dtype=np.float64),
                length=math.nan,
                width=0.12,
                diameter=math.nan,
                height=math.nan,
            )
            for k, pts in marks
        ]
        msg = T["lbl_msgs/msg/LandmarkArray"](header=self.header(t, sensor), landmarks=lms)
        return (f"/landmarks/{sensor}", "lbl_msgs/msg/LandmarkArray", t, msg)


def _raw_bag(path: Path, msgs: list[Msg], make: _Make) -> Path:
    writer: Any = Writer1(path) if make.ros1 else Writer2(path, version=9)
    conns: dict[str, Any] = {}
    with writer:
        for topic, msgtype, t, msg in msgs:
            if topic not in conns:
                conns[topic] = writer.add_connection(topic, msgtype, typestore=make.store)
            raw = (
                make.store.serialize_ros1(msg, msgtype)
                if make.ros1
                else make.store.serialize_cdr(msg, msgtype)
            )
            writer.write(conns[topic], t, raw)
    return path


T0 = 1_000_000_000_000


def _good(m: _Make) -> list[Msg]:
    msgs = [m.fix(T0 + i * 100_000_000, lat=49.0 + i * 1e-5) for i in range(5)]
    msgs += [m.odom(T0 + i * 20_000_000, x=0.1 * i) for i in range(25)]
    msgs += [m.landmarks(T0 + i * 40_000_000, "lidar", [(0, [(5.0, 1.0)])]) for i in range(12)]
    return sorted(msgs, key=lambda x: x[2])


def _replace(msgs: list[Msg], topic: str, index: int, new: Msg) -> list[Msg]:
    hits = [i for i, x in enumerate(msgs) if x[0] == topic]
    out = list(msgs)
    out[hits[index]] = new
    return out


BadBag = Callable[[_Make], tuple[list[Msg], str]]


def _no_egomotion(m: _Make) -> tuple[list[Msg], str]:
    return [x for x in _good(m) if x[0] != "/egomotion"], "no topic /egomotion for the required"


def _wrong_type(m: _Make) -> tuple[list[Msg], str]:
    msgs = [x for x in _good(m) if x[0] != "/gnss/fix"]
    msgs.append(("/gnss/fix", "std_msgs/msg/Float64", T0, m.T["std_msgs/msg/Float64"](data=1.0)))
    return msgs, "topic /gnss/fix has type std_msgs/msg/Float64, but the gnss stream needs"


def _non_monotonic(m: _Make) -> tuple[list[Msg], str]:
    msgs = _replace(
        _good(m), "/egomotion", 7, m.odom(T0 + 7 * 20_000_000, stamp=T0 + 5 * 20_000_000 - 1)
    )
    return msgs, f"topic /egomotion, message 8, stamp {T0 + 5 * 20_000_000 - 1}: stamp"


def _nan_lat(m: _Make) -> tuple[list[Msg], str]:
    return _replace(_good(m), "/gnss/fix", 2, m.fix(T0 + 200_000_000, lat=math.nan)), (
        f"topic /gnss/fix, message 3, stamp {T0 + 200_000_000}: lon/lat is [8.4, nan]"
    )


def _lat_range(m: _Make) -> tuple[list[Msg], str]:
    return _replace(_good(m), "/gnss/fix", 1, m.fix(T0 + 100_000_000, lat=95.0)), (
        "topic /gnss/fix, message 2, stamp 1000100000000: latitude 95.0 is outside ±90°"
    )


def _nan_pose(m: _Make) -> tuple[list[Msg], str]:
    return _replace(_good(m), "/egomotion", 3, m.odom(T0 + 60_000_000, x=math.inf)), (
        "topic /egomotion, message 4, stamp 1000060000000: pose (x, y, yaw) is [inf, 1.0, 0.0]"
    )


def _unknown_sensor(m: _Make) -> tuple[list[Msg], str]:
    msgs = [*_good(m), m.landmarks(T0 + 10, "radar", [(0, [(1.0, 1.0)])])]
    return msgs, "topic /landmarks/radar, message 1, stamp 1000000000010: unknown sensor frame"


def _not_observable(m: _Make) -> tuple[list[Msg], str]:
    msgs = _replace(
        _good(m),
        "/landmarks/lidar",
        4,
        m.landmarks(T0 + 160_000_000, "lidar", [(0, [(1.0, 1.0)]), (2, [(1, 1), (2, 2)])]),
    )
    return msgs, (
        "topic /landmarks/lidar, message 5, stamp 1000160000000, landmark 2: sensor 'lidar' "
        "cannot observe PL"
    )


def _bad_kind(m: _Make) -> tuple[list[Msg], str]:
    msgs = _replace(
        _good(m), "/landmarks/lidar", 2, m.landmarks(T0 + 80_000_000, "lidar", [(7, [(1.0, 1.0)])])
    )
    return msgs, "message 3, stamp 1000080000000, landmark 1: unknown landmark kind 7"


def _dl_points(m: _Make) -> tuple[list[Msg], str]:
    msgs = _replace(
        _good(m), "/landmarks/lidar", 0, m.landmarks(T0, "lidar", [(1, [(1, 1), (2, 2), (3, 3)])])
    )
    return msgs, "landmark 1: a DL landmark cannot have 3 points"


def _cov_count(m: _Make) -> tuple[list[Msg], str]:
    msgs = _replace(
        _good(m),
        "/landmarks/lidar",
        0,
        m.landmarks(T0, "lidar", [(0, [(1.0, 1.0)])], cov=[1.0, 0.0]),
    )
    return msgs, "landmark 1: covariance has 2 values for 1 points"


def _only_no_fix(m: _Make) -> tuple[list[Msg], str]:
    msgs = [x for x in _good(m) if x[0] != "/gnss/fix"]
    msgs += [m.fix(T0 + i, status=-1) for i in range(3)]
    return msgs, "topic /gnss/fix: the required gnss stream is empty"


@pytest.mark.parametrize(
    "bad",
    [
        _no_egomotion,
        _wrong_type,
        _non_monotonic,
        _nan_lat,
        _lat_range,
        _nan_pose,
        _unknown_sensor,
        _not_observable,
        _bad_kind,
        _dl_points,
        _cov_count,
        _only_no_fix,
    ],
)
def test_bad_bag_is_one_line(tmp_path: Path, bad: BadBag) -> None:
    m = _Make()
    msgs, expect = bad(m)
    path = _raw_bag(tmp_path / "bad", msgs, m)
    with pytest.raises(InputError) as exc:
        ingest(path, config=vehicle_config())
    text = exc.value.one_line()
    assert "\n" not in text and text.startswith(str(path)), text
    assert expect in text, text


def test_ros1_missing_topic(tmp_path: Path) -> None:
    m = _Make(ros1=True)
    msgs = [x for x in _good(m) if x[0] != "/gnss/fix"]
    path = _raw_bag(tmp_path / "x.bag", msgs, m)
    with pytest.raises(
        InputError,
        match=r"x\.bag: no topic /gnss/fix .*topics in the bag: "
        r"/egomotion, /landmarks/lidar",
    ):
        ingest(path, config=vehicle_config())


def test_not_a_bag(tmp_path: Path) -> None:
    (tmp_path / "junk.bag").write_bytes(b"#ROSBAG V2.0\nnot really")
    with pytest.raises(InputError, match=r"junk\.bag: cannot read bag"):
        ingest(tmp_path / "junk.bag", config=None)
    with pytest.raises(InputError, match="no such file"):
        ingest(tmp_path / "missing.bag", config=None)


def test_duplicates_and_no_fix_are_dropped_and_counted(tmp_path: Path) -> None:
    m = _Make()
    msgs = _good(m)
    msgs += [m.fix(T0 + 100_000_000, lat=49.00001), m.fix(T0 + 100_000_000, lat=49.00001)]
    msgs += [m.fix(T0 + 150_000_000, status=-1)]
    msgs += [m.landmarks(T0 + 40_000_000, "lidar", [(0, [(5.0, 1.0)])])]
    msgs += [m.odom(T0 + 20_000_000, x=0.1)]
    msgs.sort(key=lambda x: x[2])
    path = _raw_bag(tmp_path / "dups", msgs, m)
    drive, report = ingest(path, config=vehicle_config())
    assert len(drive.gnss) == 5 and len(drive.egomotion) == 25
    assert drive.detections.cycle_t_ns.shape == (12,) and len(drive.detections) == 12
    by = {s.stream: s for s in report.streams}
    assert by["gnss"].messages == 8 and by["gnss"].duplicates == 2 and by["gnss"].dropped == 1
    assert by["gnss"].kept == 5 and "without a fix" in by["gnss"].note
    assert by["egomotion"].duplicates == 1 and by["detections"].duplicates == 1
    assert report.duplicates_dropped == 4
    assert drive.gnss.sigma_m[0] == pytest.approx(1.5)


def test_heading_matched_by_record_time(tmp_path: Path) -> None:
    m = _Make()
    msgs = _good(m)
    for i in range(5):  # headings recorded 3 ms after their fixes, one missing
        if i != 3:
            msgs.append(m.heading(T0 + i * 100_000_000 + 3_000_000, 10.0 * i))
    msgs.sort(key=lambda x: x[2])
    drive = read_bag(_raw_bag(tmp_path / "hd", msgs, m))
    assert drive.gnss.heading_deg[[0, 1, 2, 4]].tolist() == [0.0, 10.0, 20.0, 40.0]
    assert math.isnan(drive.gnss.heading_deg[3])


def test_reference_as_enu_odometry(tmp_path: Path) -> None:
    m = _Make()
    msgs = _good(m) + [
        m.odom(T0 + i * 50_000_000, x=2.0 * i, topic="/reference/fix", yaw=0.1) for i in range(8)
    ]
    msgs.sort(key=lambda x: x[2])
    path = _raw_bag(tmp_path / "enu", msgs, m)
    with pytest.raises(InputError, match="--reference-origin"):
        read_bag(path)
    drive = read_bag(path, reference_origin=(8.4, 49.0))
    ref = drive.reference
    assert ref is not None and len(ref) == 8
    xy = LocalFrame(8.4, 49.0).to_enu(ref.lonlat_wgs84)
    assert np.allclose(xy, np.column_stack([2.0 * np.arange(8), np.ones(8)]), atol=1e-6)
    assert np.allclose(ref.heading_deg, 90.0 - math.degrees(0.1))


def test_metadata_nested_too_deeply_is_one_line(tmp_path: Path) -> None:
    bag = tmp_path / "deep"
    bag.mkdir()
    (bag / "metadata.yaml").write_text("a: " + "[" * 5_000 + "]" * 5_000 + "\n")
    with pytest.raises(InputError, match="nested too deeply") as e:
        ingest(bag, config=None)
    assert str(bag) in e.value.one_line()


def test_a_topic_asked_for_that_is_not_in_the_bag_is_told(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    path = _write(_drive(), tmp_path, "ros1")
    back, _ = load_bag(path, config=vehicle_config(), topics={"landmarks": "/nomatch/*"})
    assert len(back.detections) == 0
    msgs = [r.getMessage() for r in caplog.records]
    assert any("no topic matches --topic landmarks=/nomatch/*" in m for m in msgs), msgs
    caplog.clear()
    load_bag(path, config=vehicle_config())  # the defaults: nothing to say
    assert not [r for r in caplog.records if "no topic matches" in r.getMessage()]
