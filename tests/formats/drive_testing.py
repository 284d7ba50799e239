"""Helpers for the drive-format tests: a small vehicle config, random drives, exact equality."""

from __future__ import annotations

import math
from dataclasses import fields

import numpy as np

from lbl.config import ErrorModel, KindConfig, SensorConfig, SprtParams, VehicleConfig
from lbl.drive import Detections, Drive, EgoMotion, GnssTrack
from lbl.frames import Mounting
from lbl.landmarks import Kind, Landmark, LandmarkTable

SENSORS = {"lidar": (Kind.PO, Kind.DL), "front_camera": (Kind.DL, Kind.PL)}


def vehicle_config() -> VehicleConfig:
    """Two sensors: a lidar seeing PO and DL, a camera seeing DL and PL."""
    sensors = []
    for i, (name, kinds) in enumerate(SENSORS.items()):
        sensors.append(
            SensorConfig(
                id=i,
                name=name,
                latency_s=0.05,
                rate_hz=25.0,
                mounting=Mounting(x=3.9),
                fov_vrf=np.array([[4.0, -5.0], [29.0, -5.0], [29.0, 5.0], [4.0, 5.0]]),
                error_model=ErrorModel(),
                kinds={k: KindConfig(k, SprtParams(0.7, 0.5, 0.25)) for k in kinds},
            )
        )
    return VehicleConfig(
        name="test-car", sensors=tuple(sensors), source="car.xml", sha256="ab" * 32
    )


def _track(rng: np.random.Generator, t0: int, n: int, dt: int) -> GnssTrack:
    t = t0 + np.arange(n, dtype=np.int64) * dt + rng.integers(0, dt // 10, n)
    lat = 49.0 + np.cumsum(rng.uniform(0.0, 1e-5, n))
    lon = 8.4 + np.cumsum(rng.uniform(0.0, 1e-5, n))
    heading = rng.uniform(0, 360, n)
    heading[::7] = np.nan
    return GnssTrack.build(
        t, np.column_stack([lon, lat]), heading_deg=heading, speed_mps=rng.uniform(0, 20, n)
    )


def make_drive(
    rng: np.random.Generator, *, n_gnss: int = 40, n_ego: int = 200, cycles: int = 30
) -> Drive:
    """A random drive in the canonical order, with every kind, empty cycles, NaNs, extras."""
    t0 = 1_700_000_000_000_000_000
    gnss = _track(rng, t0, n_gnss, 100_000_000)
    ref = _track(rng, t0 + 3, 2 * n_gnss, 50_000_000)
    te = t0 + np.arange(n_ego, dtype=np.int64) * 10_000_000 + 7
    pose = np.column_stack([np.cumsum(rng.uniform(0, 0.2, n_ego)), rng.normal(0, 1, (n_ego, 2))])
    speed = rng.uniform(0, 20, n_ego)
    speed[3] = np.nan
    ego = EgoMotion.build(te, pose, speed_mps=speed, yaw_rate_rps=rng.normal(0, 0.1, n_ego))
    rows: dict[Kind, list[Landmark]] = {k: [] for k in Kind}
    ct, cs = [], []
    for c in range(cycles):
        for sensor, kinds in SENSORS.items():
            t = t0 + c * 40_000_000 + (0 if sensor == "lidar" else 11)
            ct.append(t)
            cs.append(sensor)
            if c % 5 == 4:
                continue  # an empty cycle
            for kind in kinds:
                for _ in range(int(rng.integers(0, 3))):
                    n = {Kind.PO: 1, Kind.DL: 2, Kind.PL: int(rng.integers(2, 7))}[kind]
                    cov = np.tile(np.diag(rng.uniform(0.01, 0.1, 2)), (n, 1, 1))
                    rows[kind].append(
                        Landmark(
                            kind,
                            {Kind.PO: "pole", Kind.DL: "dashed", Kind.PL: "solid"}[kind],
                            rng.normal(10, 5, (n, 2)),
                            cov=None if rng.random() < 0.3 else cov,
                            timestamp_ns=t,
                            sensor=sensor,
                            width=float(rng.uniform(0.1, 0.2)),
                            diameter=float(rng.uniform(0.1, 0.3)) if kind is Kind.PO else math.nan,
                        )
                    )
    tables = {k: LandmarkTable.from_landmarks(k, r) for k, r in rows.items()}
    det = Detections(tables, np.array(ct, dtype=np.int64), np.array(cs, dtype=np.str_))
    return Drive(
        drive_id="test-drive",
        gnss=gnss,
        egomotion=ego,
        reference=ref,
        detections=det.canonical(),
        weather="wet",
        config_name="car.xml",
        notes="synthetic, ü",
        extra={"seed": 42, "simulator": {"version": "1"}},
        config_sha256="ab" * 32,
    )


def _same(a: object, b: object, what: str) -> None:
    if isinstance(a, np.ndarray):
        assert isinstance(b, np.ndarray), what
        assert a.dtype.kind == b.dtype.kind, f"{what}: dtype {a.dtype} vs {b.dtype}"
        assert a.shape == b.shape, f"{what}: shape {a.shape} vs {b.shape}"
        if a.dtype.kind == "f":
            assert np.array_equal(a, b, equal_nan=True), what
        else:
            assert np.array_equal(a, b), what
    elif isinstance(a, float) and isinstance(b, float) and math.isnan(a):
        assert math.isnan(b), what
    else:
        assert a == b, f"{what}: {a!r} != {b!r}"


def assert_tables_equal(a: LandmarkTable, b: LandmarkTable, what: str = "table") -> None:
    """Exact equality of two landmark tables (NaN equals NaN)."""
    for f in fields(LandmarkTable):
        if f.name == "extra":
            assert set(a.extra) == set(b.extra), what
            for k in a.extra:
                _same(np.asarray(a.extra[k]), np.asarray(b.extra[k]), f"{what}.extra.{k}")
        else:
            _same(getattr(a, f.name), getattr(b, f.name), f"{what}.{f.name}")


def assert_drives_equal(a: Drive, b: Drive) -> None:
    """Exact equality of two drives, stream by stream (NaN equals NaN)."""
    for name in ("drive_id", "weather", "config_name", "notes", "config_sha256"):
        _same(getattr(a, name), getattr(b, name), name)
    assert dict(a.extra) == dict(b.extra)
    tracks = [("gnss", a.gnss, b.gnss), ("reference", a.reference, b.reference)]
    for name, ta, tb in tracks:
        assert (ta is None) == (tb is None), name
        if ta is not None and tb is not None:
            for f in fields(GnssTrack):
                _same(getattr(ta, f.name), getattr(tb, f.name), f"{name}.{f.name}")
    for f in fields(EgoMotion):
        _same(getattr(a.egomotion, f.name), getattr(b.egomotion, f.name), f"egomotion.{f.name}")
    _same(a.detections.cycle_t_ns, b.detections.cycle_t_ns, "cycle_t_ns")
    _same(a.detections.cycle_sensor, b.detections.cycle_sensor, "cycle_sensor")
    for k in Kind:
        assert_tables_equal(a.detections.tables[k], b.detections.tables[k], k.value)
