"""Synthetic drives for the localisation tests and the benchmark.

A road of straights and arcs with a dashed centre line (DL dashes), solid edge lines broken into
pieces (PL) and poles beside it (PO); a car driving in the right lane; odometry with a speed scale
error and a yaw-rate bias; GNSS with a Gauss–Markov error of a given RMS, white noise, optional
constant offset and jumps; detections of the test vehicle's sensors (lidar: PO, DL; the four
fisheyes: DL, PL) in their own SRF, with misses, noise drawn from the sensors' error models and a
little clutter. Vectorised, so that kilometres of drive are made in seconds.

This is *not* ``lbl simulate`` (which models much more); it is the smallest world that exercises
every part of the localisation with known truth.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
import shapely
from scipy.spatial import cKDTree

from lbl.config import SensorConfig, VehicleConfig
from lbl.drive import Detections, Drive, EgoMotion, GnssTrack
from lbl.error_models import sensor_covariance
from lbl.frames import (
    FloatArray,
    LocalFrame,
    se2_apply,
    se2_apply_inverse,
    wrap_angle,
    yaw_to_bearing,
)
from lbl.geometry import arc_length, points_in_convex_polygon
from lbl.landmarks import IntArray, Kind, LandmarkMap, LandmarkTable, Level, MapMetadata
from lbl.motion import MotionBuffer

FRAME = LocalFrame(8.4, 49.0)
T0_NS = 1_000_000_000
LANE_WIDTH_M = 3.5


# --------------------------------------------------------------------------------------------
# World


@dataclass(frozen=True, eq=False)
class World:
    """A road in ENU of :data:`FRAME` with its landmarks (the ground truth)."""

    centre_enu: FloatArray  # (N, 2) road centreline, ~1 m spacing
    tables: dict[Kind, LandmarkTable]

    def ground_truth_map(self, sigma_m: float = 0.05) -> LandmarkMap:
        """The landmarks as a map with σ = ``sigma_m`` per vertex."""
        tables = {}
        for kind, t in self.tables.items():
            cov = np.tile(np.eye(2) * sigma_m**2, (t.xy.shape[0], 1, 1))
            tables[kind] = t.with_vertices(t.xy, cov)
        return LandmarkMap(tables, MapMetadata(FRAME.lon0_deg, FRAME.lat0_deg, source="synthetic"))


def _route(length_m: float, rng: np.random.Generator, curvy: bool) -> FloatArray:
    """(N, 2) centreline of straights and arcs, 1 m spacing, starting at the origin heading east."""
    curv: list[float] = []
    while len(curv) < length_m:
        curv += [0.0] * int(rng.uniform(80.0, 300.0))
        if curvy:
            radius = rng.uniform(60.0, 400.0)
            angle = np.radians(rng.uniform(20.0, 100.0))
            curv += [float(rng.choice([-1.0, 1.0])) / radius] * int(radius * angle)
    k = np.array(curv[: int(length_m) + 1])
    yaw = np.concatenate([[0.0], np.cumsum(k[:-1])])
    steps = np.column_stack([np.cos(yaw), np.sin(yaw)])
    return np.asarray(np.concatenate([[[0.0, 0.0]], np.cumsum(steps[:-1], axis=0)]))


def _normals(line: FloatArray) -> FloatArray:
    d = np.gradient(line, axis=0)
    d /= np.hypot(d[:, 0], d[:, 1])[:, None]
    return np.column_stack([-d[:, 1], d[:, 0]])


def _offset(line: FloatArray, off: float) -> FloatArray:
    return np.asarray(line + off * _normals(line))


def _table(kind: Kind, pieces: Sequence[FloatArray], subtype: str, **attrs: float) -> LandmarkTable:
    n = len(pieces)
    counts = np.array([p.shape[0] for p in pieces], dtype=np.int64)
    xy = np.concatenate(pieces) if n else np.zeros((0, 2))
    nan = np.full(n, np.nan)
    return LandmarkTable(
        kind=kind,
        xy=np.asarray(xy, dtype=np.float64),
        cov=np.full((xy.shape[0], 2, 2), np.nan),
        offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
        ids=np.arange(1, n + 1, dtype=np.int64),
        subtype=np.full(n, subtype, dtype=np.str_),
        timestamp_ns=np.zeros(n, dtype=np.int64),
        sensor=np.full(n, "", dtype=np.str_),
        belief=np.zeros(n),
        length=np.array([float(np.sum(np.hypot(*np.diff(p, axis=0).T))) for p in pieces])
        if kind is not Kind.PO
        else nan.copy(),
        width=np.full(n, attrs.get("width", np.nan)),
        diameter=np.full(n, attrs.get("diameter", np.nan)),
        height=np.full(n, attrs.get("height", np.nan)),
        level=Level.MAP,
    )


def make_world(
    length_m: float = 1000.0,
    *,
    seed: int = 0,
    curvy: bool = True,
    dash_m: tuple[float, float] = (3.0, 6.0),
    pole_spacing_m: tuple[float, float] = (20.0, 50.0),
    edge_piece_m: tuple[float, float] = (60.0, 160.0),
    edge_gap_m: float = 8.0,
) -> World:
    """A road of about ``length_m`` metres with markings and poles.

    Args:
        length_m: road length, metres.
        seed: seed of the layout.
        curvy: arcs between the straights (else one straight road).
        dash_m: dash length and gap of the centre line, metres.
        pole_spacing_m: [low, high] spacing of the poles on either side, metres.
        edge_piece_m: [low, high] length of the pieces of the solid edge lines, metres.
        edge_gap_m: gap between edge-line pieces (junctions), metres.
    """
    rng = np.random.default_rng(seed)
    centre = _route(length_m, rng, curvy)
    s = arc_length(centre)
    dashes = []
    period = dash_m[0] + dash_m[1]
    for s0 in np.arange(5.0, s[-1] - dash_m[0], period):
        idx = (s >= s0) & (s <= s0 + dash_m[0])
        if idx.sum() >= 2:
            p = centre[idx]
            dashes.append(np.array([p[0], p[-1]]))
    edges = []
    for side in (-1.0, 1.0):
        line = _offset(centre, side * LANE_WIDTH_M)
        ls = arc_length(line)
        start = float(rng.uniform(0.0, 20.0))
        while start < ls[-1] - 10.0:
            stop = min(start + float(rng.uniform(*edge_piece_m)), ls[-1])
            idx = (ls >= start) & (ls <= stop)
            piece = line[idx][::2] if idx.sum() > 4 else line[idx]
            if piece.shape[0] >= 2:
                if not np.array_equal(piece[-1], line[idx][-1]):
                    piece = np.vstack([piece, line[idx][-1]])
                edges.append(piece)
            start = stop + edge_gap_m
    poles = []
    for side, off in ((-1.0, 5.0), (1.0, 5.5)):
        line = _offset(centre, side * off)
        ls = arc_length(line)
        at = float(rng.uniform(*pole_spacing_m))
        while at < ls[-1]:
            i = int(np.searchsorted(ls, at))
            poles.append(line[min(i, line.shape[0] - 1)][None, :])
            at += float(rng.uniform(*pole_spacing_m))
    tables = {
        Kind.PO: _table(Kind.PO, poles, "pole", diameter=0.15, height=3.0),
        Kind.DL: _table(Kind.DL, dashes, "dashed", width=0.12),
        Kind.PL: _table(Kind.PL, edges, "solid", width=0.12),
    }
    return World(centre, tables)


# --------------------------------------------------------------------------------------------
# Drive


@dataclass(frozen=True)
class DriveSpec:
    """How the car drives and how bad its sensors are.

    Attributes:
        speed_mps: cruising speed.
        lane_offset_m: lateral offset of the driven path from the centreline (right lane < 0).
        stops: (start s, duration s) standstill periods.
        duration_s: drive length in time (None: to the end of the road).
        odo_scale: relative odometry speed error (−0.01 = 1 % too slow).
        yaw_rate_bias_dps, yaw_rate_sigma_dps, speed_sigma_mps: odometry errors.
        gnss_sigma_m: horizontal RMS of the correlated GNSS error, metres.
        gnss_tau_s: its correlation time.
        gnss_white_m: white noise σ per axis.
        gnss_offset_enu: constant offset added to every fix, metres.
        gnss_jumps: (start s, duration s, east m, north m) offsets of multipath jumps.
        gnss_heading: whether fixes carry a heading (σ 0.3°).
        gnss_report_sigma_m: the σ the fixes report (None: ``gnss_sigma_m``).
        gnss_latency_s: fix stamp minus the time the fix is valid for, seconds.
        noise_scale: sensor noise as a multiple of the error model (0 = perfect positions).
        p_detect: detection probability (None: the config's P_D).
        clutter_per_cycle: mean number of false detections per sensor cycle.
        seed: seed of every random draw of the drive.
    """

    speed_mps: float = 12.0
    lane_offset_m: float = -LANE_WIDTH_M / 2
    stops: tuple[tuple[float, float], ...] = ()
    duration_s: float | None = None
    odo_scale: float = -0.01
    yaw_rate_bias_dps: float = 0.02
    yaw_rate_sigma_dps: float = 0.05
    speed_sigma_mps: float = 0.02
    gnss_sigma_m: float = 1.5
    gnss_tau_s: float = 30.0
    gnss_white_m: float = 0.05
    gnss_offset_enu: tuple[float, float] = (0.0, 0.0)
    gnss_jumps: tuple[tuple[float, float, float, float], ...] = ()
    gnss_heading: bool = True
    gnss_report_sigma_m: float | None = None
    gnss_latency_s: float = 0.0
    noise_scale: float = 1.0
    p_detect: float | None = None
    clutter_per_cycle: float = 0.02
    seed: int = 1
    sensors: tuple[str, ...] = field(default=())


@dataclass(frozen=True, eq=False)
class SyntheticDrive:
    """A drive with its truth."""

    drive: Drive
    truth: MotionBuffer  # true poses in ENU of FRAME at 100 Hz


def _speed_profile(spec: DriveSpec, t: FloatArray) -> FloatArray:
    target = np.full(t.shape, spec.speed_mps)
    for start, dur in spec.stops:
        target[(t >= start) & (t < start + dur)] = 0.0
    v = np.empty_like(t)
    v[0] = target[0]
    dv = 2.0 * (t[1] - t[0])
    for i in range(1, t.shape[0]):
        v[i] = v[i - 1] + np.clip(target[i] - v[i - 1], -dv, dv)
    return v


def _truth(world: World, spec: DriveSpec) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    lane = _offset(world.centre_enu, spec.lane_offset_m)
    ls = arc_length(lane)
    length = float(ls[-1]) - 2.0
    dur = spec.duration_s or (length / spec.speed_mps + sum(d for _, d in spec.stops) + 2.0)
    t = np.arange(0.0, dur, 0.01)
    v = _speed_profile(spec, t)
    s = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * 0.01)])
    keep = s <= length
    t, v, s = t[keep], v[keep], s[keep]
    xy = np.column_stack([np.interp(s, ls, lane[:, 0]), np.interp(s, ls, lane[:, 1])])
    d = np.diff(lane, axis=0)
    seg_yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    mid = 0.5 * (ls[1:] + ls[:-1])
    yaw = np.interp(s, mid, seg_yaw)
    return t, np.column_stack([xy, wrap_angle(yaw)]), v, np.gradient(yaw, t)


def _egomotion(
    spec: DriveSpec, t: FloatArray, v: FloatArray, yr: FloatArray, rng: np.random.Generator
) -> EgoMotion:
    moving = v > 0.05
    n = t.shape[0]
    v_o = np.where(moving, v * (1.0 + spec.odo_scale) + rng.normal(0, spec.speed_sigma_mps, n), 0.0)
    bias = np.radians(spec.yaw_rate_bias_dps)
    yr_o = np.where(moving, yr + bias + rng.normal(0, np.radians(spec.yaw_rate_sigma_dps), n), 0.0)
    dt = np.diff(t)
    yaw = np.concatenate([[0.0], np.cumsum(0.5 * (yr_o[1:] + yr_o[:-1]) * dt)])
    mid = 0.5 * (yaw[1:] + yaw[:-1])
    step = 0.5 * (v_o[1:] + v_o[:-1]) * dt
    x = np.concatenate([[0.0], np.cumsum(step * np.cos(mid))])
    y = np.concatenate([[0.0], np.cumsum(step * np.sin(mid))])
    ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    return EgoMotion(ns, np.column_stack([x, y, wrap_angle(yaw)]), v_o, yr_o)


def _gnss(
    spec: DriveSpec,
    truth: MotionBuffer,
    v_true: FloatArray,
    t: FloatArray,
    rng: np.random.Generator,
) -> GnssTrack:
    tg = np.arange(0.05, t[-1] - spec.gnss_latency_s, 0.1)
    valid_ns = T0_NS + np.round(tg * 1e9).astype(np.int64)
    ns = valid_ns + round(spec.gnss_latency_s * 1e9)
    pose = truth.pose_at(valid_ns)
    sig = spec.gnss_sigma_m / np.sqrt(2.0)
    phi = np.exp(-0.1 / spec.gnss_tau_s)
    err = np.zeros((tg.shape[0], 2))
    err[0] = rng.normal(0.0, sig, 2)
    w = rng.normal(0.0, sig * np.sqrt(1.0 - phi**2), (tg.shape[0], 2))
    for i in range(1, tg.shape[0]):
        err[i] = phi * err[i - 1] + w[i]
    err += rng.normal(0.0, spec.gnss_white_m, err.shape) + np.asarray(spec.gnss_offset_enu)
    for start, dur, dx, dy in spec.gnss_jumps:
        err[(tg >= start) & (tg < start + dur)] += [dx, dy]
    xy = pose[:, :2] + err
    speed = np.interp(tg, t, v_true)
    heading = yaw_to_bearing(pose[:, 2]) + rng.normal(0.0, 0.3, tg.shape[0])
    heading = np.where(speed > 1.0, np.mod(heading, 360.0), np.nan)
    return GnssTrack.build(
        ns,
        FRAME.to_wgs84(xy),
        heading_deg=heading if spec.gnss_heading else None,
        speed_mps=speed + rng.normal(0.0, 0.05, tg.shape[0]),
        sigma_m=np.full(
            tg.shape[0],
            spec.gnss_sigma_m if spec.gnss_report_sigma_m is None else spec.gnss_report_sigma_m,
        ),
    )


@dataclass
class _Rows:
    xy: list[FloatArray] = field(default_factory=list)
    counts: list[IntArray] = field(default_factory=list)
    t: list[IntArray] = field(default_factory=list)
    sensor: list[str] = field(default_factory=list)
    n: list[int] = field(default_factory=list)

    def add(self, xy: FloatArray, counts: IntArray, t: IntArray, sensor: str) -> None:
        if counts.size:
            self.xy.append(xy)
            self.counts.append(counts)
            self.t.append(t)
            self.sensor.append(sensor)
            self.n.append(int(counts.size))

    def table(self, kind: Kind) -> LandmarkTable:
        if not self.counts:
            return LandmarkTable.empty(kind)
        counts = np.concatenate(self.counts)
        n = counts.size
        xy = np.concatenate(self.xy)
        attrs = {Kind.PO: (np.nan, 0.15), Kind.DL: (0.12, np.nan), Kind.PL: (0.12, np.nan)}[kind]
        t = np.concatenate(self.t)
        sensor = np.concatenate([np.full(k, s) for s, k in zip(self.sensor, self.n, strict=True)])
        table = LandmarkTable(
            kind=kind,
            xy=xy,
            cov=np.full((xy.shape[0], 2, 2), np.nan),
            offsets=np.concatenate([[0], np.cumsum(counts)]).astype(np.int64),
            ids=np.full(n, -1, dtype=np.int64),
            subtype=np.full(n, {Kind.PO: "pole", Kind.DL: "dashed", Kind.PL: "solid"}[kind]),
            timestamp_ns=t.astype(np.int64),
            sensor=sensor.astype(np.str_),
            belief=np.zeros(n),
            length=np.full(n, np.nan),
            width=np.full(n, attrs[0]),
            diameter=np.full(n, attrs[1]),
            height=np.full(n, np.nan),
        )
        return table.take(np.argsort(table.timestamp_ns, kind="stable"))


def _noisy(
    sensor: SensorConfig, xy_srf: FloatArray, scale: float, rng: np.random.Generator
) -> FloatArray:
    if scale == 0.0 or xy_srf.shape[0] == 0:
        return xy_srf
    cov = sensor_covariance(sensor, xy_srf)
    chol = np.linalg.cholesky(cov + 1e-12 * np.eye(2))
    z = rng.standard_normal(xy_srf.shape)
    return np.asarray(xy_srf + scale * np.einsum("nij,nj->ni", chol, z))


def _detect_points(
    world: World,
    kind: Kind,
    sensor: SensorConfig,
    *,
    poses: FloatArray,
    stamps: IntArray,
    spec: DriveSpec,
    rng: np.random.Generator,
    rows: _Rows,
) -> None:
    table = world.tables[kind]
    if len(table) == 0:
        return
    npts = 1 if kind is Kind.PO else 2
    anchors = table.anchor
    tree = cKDTree(anchors)
    near = tree.query_ball_point(poses[:, :2], r=40.0)
    cnt = np.array([len(n) for n in near])
    if cnt.sum() == 0:
        return
    cyc = np.repeat(np.arange(poses.shape[0]), cnt)
    lm = np.concatenate([np.asarray(n, dtype=np.int64) for n in near if n]).astype(np.int64)
    pts = table.xy.reshape(-1, npts, 2)[lm]  # (K, npts, 2)
    vrf = se2_apply_inverse(poses[cyc][:, None, :], pts)
    inside = points_in_convex_polygon(vrf.reshape(-1, 2), sensor.fov_vrf).reshape(-1, npts)
    p_d = spec.p_detect if spec.p_detect is not None else sensor.kinds[kind].sprt.p_d
    ok = inside.all(axis=1) & (rng.random(inside.shape[0]) < p_d)
    vrf, cyc = vrf[ok], cyc[ok]
    if spec.clutter_per_cycle > 0:
        nfa = rng.poisson(spec.clutter_per_cycle, poses.shape[0])
        ccyc = np.repeat(np.arange(poses.shape[0]), nfa)
        lo, hi = sensor.fov_vrf.min(axis=0), sensor.fov_vrf.max(axis=0)
        a = rng.uniform(lo, hi, (ccyc.size, 2))
        if npts == 2:
            ang = rng.uniform(-np.pi, np.pi, ccyc.size)
            b = a + 3.0 * np.column_stack([np.cos(ang), np.sin(ang)])
            fake = np.stack([a, b], axis=1)
        else:
            fake = a[:, None, :]
        inside_fake = points_in_convex_polygon(fake.reshape(-1, 2), sensor.fov_vrf)
        keep = inside_fake.reshape(-1, npts).all(axis=1)
        vrf = np.concatenate([vrf, fake[keep]])
        cyc = np.concatenate([cyc, ccyc[keep]])
    order = np.argsort(cyc, kind="stable")
    vrf, cyc = vrf[order], cyc[order]
    srf = se2_apply_inverse(sensor.mounting.pose_vrf, vrf.reshape(-1, 2))
    srf = _noisy(sensor, srf, spec.noise_scale, rng)
    rows.add(srf, np.full(cyc.size, npts, dtype=np.int64), stamps[cyc], sensor.name)


def _detect_lines(
    world: World,
    sensor: SensorConfig,
    *,
    poses: FloatArray,
    stamps: IntArray,
    spec: DriveSpec,
    rng: np.random.Generator,
    rows: _Rows,
) -> None:
    table = world.tables[Kind.PL]
    if len(table) == 0:
        return
    tree = cKDTree(table.xy)
    near = tree.query_ball_point(poses[:, :2], r=30.0)
    line_of = table.row_of_vertex
    pairs_c, pairs_l = [], []
    for c, n in enumerate(near):
        if n:
            u = np.unique(line_of[np.asarray(n)])
            pairs_c.append(np.full(u.size, c))
            pairs_l.append(u)
    if not pairs_c:
        return
    cyc = np.concatenate(pairs_c)
    lin = np.concatenate(pairs_l)
    p_d = spec.p_detect if spec.p_detect is not None else sensor.kinds[Kind.PL].sprt.p_d
    keep = rng.random(cyc.size) < p_d
    cyc, lin = cyc[keep], lin[keep]
    counts = table.counts[lin]
    vidx = np.concatenate(
        [np.arange(int(table.offsets[i]), int(table.offsets[i + 1])) for i in lin]
    )
    pair_of_v = np.repeat(np.arange(cyc.size), counts)
    vrf = se2_apply_inverse(poses[cyc[pair_of_v]], table.xy[vidx])
    geoms = shapely.linestrings(vrf, indices=pair_of_v)
    fov = shapely.Polygon(sensor.fov_vrf)
    clipped = shapely.intersection(geoms, fov)
    parts, part_of = shapely.get_parts(clipped, return_index=True)
    lengths = shapely.length(parts)
    is_line = shapely.get_type_id(parts) == 1
    best: dict[int, int] = {}
    for k in np.flatnonzero(is_line & (lengths >= 1.5)):
        j = int(part_of[k])
        if j not in best or lengths[k] > lengths[best[j]]:
            best[j] = int(k)
    if not best:
        return
    sel = np.array(sorted(best), dtype=np.int64)
    chosen = parts[[best[int(j)] for j in sel]]
    dens = [shapely.segmentize(g, 1.0) for g in chosen]
    coords, idx = shapely.get_coordinates(np.array(dens, dtype=object), return_index=True)
    cnt = np.bincount(idx, minlength=sel.size).astype(np.int64)
    srf = se2_apply_inverse(sensor.mounting.pose_vrf, coords)
    srf = _noisy(sensor, srf, spec.noise_scale, rng)
    rows.add(srf, cnt, stamps[cyc[sel]], sensor.name)


def make_drive(
    world: World, config: VehicleConfig, spec: DriveSpec | None = None
) -> SyntheticDrive:
    """A drive along ``world`` with the enabled sensors of ``config``."""
    spec = spec or DriveSpec()
    rng = np.random.default_rng(spec.seed)
    t, poses, v, yr = _truth(world, spec)
    ns = T0_NS + np.round(t * 1e9).astype(np.int64)
    truth = MotionBuffer(ns, poses, frame="enu")
    ego = _egomotion(spec, t, v, yr, rng)
    gnss = _gnss(spec, truth, v, t, rng)
    ref = GnssTrack.build(ns, FRAME.to_wgs84(poses[:, :2]), heading_deg=yaw_to_bearing(poses[:, 2]))
    rows = {k: _Rows() for k in Kind}
    cyc_t: list[IntArray] = []
    cyc_s: list[str] = []
    cyc_n: list[int] = []
    for sensor in config.enabled_sensors:
        if spec.sensors and sensor.name not in spec.sensors:
            continue
        tc = np.arange(0.02 + 0.01 * sensor.id, t[-1] - 0.2, 1.0 / sensor.rate_hz)
        t_meas = T0_NS + np.round(tc * 1e9).astype(np.int64)
        stamps = t_meas + sensor.latency_ns
        pc = truth.pose_at(t_meas)
        cyc_t.append(stamps)
        cyc_s.append(sensor.name)
        cyc_n.append(int(stamps.size))
        for kind in sensor.kinds:
            if kind is Kind.PL:
                _detect_lines(
                    world, sensor, poses=pc, stamps=stamps, spec=spec, rng=rng, rows=rows[kind]
                )
            else:
                _detect_points(
                    world,
                    kind,
                    sensor,
                    poses=pc,
                    stamps=stamps,
                    spec=spec,
                    rng=rng,
                    rows=rows[kind],
                )
    tables = {k: r.table(k) for k, r in rows.items()}
    ct = np.concatenate(cyc_t) if cyc_t else np.zeros(0, dtype=np.int64)
    cs = (
        np.concatenate([np.full(n, s) for s, n in zip(cyc_s, cyc_n, strict=True)])
        if cyc_s
        else np.zeros(0, dtype=np.str_)
    )
    det = Detections(tables, ct.astype(np.int64), cs.astype(np.str_)).canonical()
    drive = Drive(f"synthetic-{spec.seed}", gnss, ego, ref, det, extra={"seed": spec.seed})
    return SyntheticDrive(drive, truth)


def truth_error(truth: MotionBuffer, t_ns: IntArray, xy_enu: FloatArray) -> FloatArray:
    """(N,) distance of estimated positions from the truth at the same stamps, metres."""
    p = truth.pose_at(t_ns)
    return np.asarray(np.hypot(*(xy_enu - p[:, :2]).T))


__all__ = ["FRAME", "DriveSpec", "SyntheticDrive", "World", "make_drive", "make_world", "se2_apply"]
