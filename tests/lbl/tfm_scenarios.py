"""Tiny hand-made drives for TFM tests: a car driving straight east past known landmarks."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from lbl.config import ErrorModel, KindConfig, SensorConfig, SprtParams, VehicleConfig
from lbl.drive import Detections, Drive, EgoMotion, GnssTrack
from lbl.frames import FloatArray, LocalFrame, Mounting, se2_apply_inverse, yaw_to_bearing
from lbl.geometry import points_in_convex_polygon
from lbl.landmarks import Kind, Landmark, LandmarkTable

FRAME = LocalFrame(8.4, 49.0)
BOX_FOV = [[0.0, -5.0], [20.0, -5.0], [20.0, 5.0], [0.0, 5.0]]


def sensor(
    name: str,
    kinds: Sequence[Kind],
    fov: Sequence[Sequence[float]] = BOX_FOV,
    *,
    sensor_id: int = 0,
    p_d: float = 0.8,
    beta_nt: float = 0.7,
    beta_fa: float = 0.2,
    rate_hz: float = 25.0,
) -> SensorConfig:
    """A lidar-like sensor mounted at the VRF origin (SRF = VRF)."""
    params = SprtParams(p_d=p_d, beta_nt=beta_nt, beta_fa=beta_fa)
    return SensorConfig(
        id=sensor_id,
        name=name,
        latency_s=0.0,
        rate_hz=rate_hz,
        mounting=Mounting(),
        fov_vrf=np.array(fov, dtype=float),
        error_model=ErrorModel("lidar", sigma_d_m=0.05, sigma_alpha_deg=0.3),
        kinds={k: KindConfig(k, params) for k in kinds},
    )


def config(*sensors: SensorConfig) -> VehicleConfig:
    return VehicleConfig(name="test", sensors=tuple(sensors))


@dataclass
class Scenario:
    """Straight drive along +x (ENU) at ``speed`` m/s for ``duration`` s."""

    landmarks: list[Landmark]
    speed: float = 10.0
    duration: float = 8.0
    y0: float = 0.0
    noise_m: float = 0.0
    seed: int = 0
    #: (sensor name, world landmark index, t) → detect?  default: always inside the FOV
    visible: Callable[[str, int, float], bool] = field(default=lambda s, i, t: True)
    #: (sensor name, t, VRF vertices) reported once: a PO if one vertex, else a PL
    clutter: list[tuple[str, float, FloatArray]] = field(default_factory=list)

    def pose(self, t: FloatArray) -> FloatArray:
        return np.column_stack([self.speed * t, np.full_like(t, self.y0), np.zeros_like(t)])

    def drive(self, cfg: VehicleConfig) -> Drive:
        rng = np.random.default_rng(self.seed)
        t_ref = np.arange(0.0, self.duration, 0.01)
        poses = self.pose(t_ref)
        ll = FRAME.to_wgs84(poses[:, :2])
        ns = (t_ref * 1e9).astype(np.int64) + 1_000_000_000
        ref = GnssTrack.build(ns, ll, heading_deg=yaw_to_bearing(poses[:, 2]))
        ego = EgoMotion(ns, poses.copy(), np.full(ns.shape, self.speed), np.zeros(ns.shape))
        rows: dict[Kind, list[Landmark]] = {k: [] for k in Kind}
        cyc_t: list[int] = []
        cyc_s: list[str] = []
        for s in cfg.sensors:
            for tc in np.arange(0.05, self.duration - 0.05, 1.0 / s.rate_hz):
                stamp = int(tc * 1e9) + 1_000_000_000
                cyc_t.append(stamp)
                cyc_s.append(s.name)
                pose = self.pose(np.array([tc]))[0]
                for i, lm in enumerate(self.landmarks):
                    if lm.kind not in s.kinds or not self.visible(s.name, i, float(tc)):
                        continue
                    xy = se2_apply_inverse(pose, lm.xy)
                    inside = points_in_convex_polygon(xy, s.fov_vrf)
                    if lm.kind is Kind.PL:
                        clipped = _clip_x(xy, s.fov_vrf)
                        if clipped is None:
                            continue
                        xy = clipped
                    elif not inside.any():
                        continue
                    xy = xy + rng.normal(0.0, self.noise_m, xy.shape) if self.noise_m else xy
                    rows[lm.kind].append(
                        Landmark(
                            lm.kind, lm.subtype, xy, timestamp_ns=stamp, sensor=s.name,
                            width=lm.width,
                        )
                    )  # fmt: skip
                for name, tcl, xy in self.clutter:
                    if name == s.name and abs(tcl - tc) < 0.5 / s.rate_hz:
                        kind, sub = (Kind.PO, "pole") if len(xy) == 1 else (Kind.PL, "solid")
                        clutter = Landmark(kind, sub, xy, timestamp_ns=stamp, sensor=s.name)
                        rows[kind].append(clutter)
        order = np.lexsort((np.array(cyc_s), np.array(cyc_t)))
        tables = {
            k: LandmarkTable.from_landmarks(k, sorted(v, key=lambda lm: lm.timestamp_ns))
            for k, v in rows.items()
        }
        det = Detections(tables, np.array(cyc_t)[order], np.array(cyc_s)[order])
        return Drive("scenario", ref, ego, ref, det)


def _clip_x(xy: FloatArray, fov: FloatArray) -> FloatArray | None:
    """Clip a polyline to the x range of a box FOV (enough for the straight test lines)."""
    x0, x1 = fov[:, 0].min(), fov[:, 0].max()
    y0, y1 = fov[:, 1].min(), fov[:, 1].max()
    if not ((xy[:, 1] >= y0) & (xy[:, 1] <= y1)).all():
        return None
    lo, hi = max(x0, xy[:, 0].min()), min(x1, xy[:, 0].max())
    if hi - lo < 1.0:
        return None
    y = np.interp([lo, hi], xy[:, 0], xy[:, 1])
    return np.column_stack([[lo, hi], y])
