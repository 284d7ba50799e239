"""``lbl simulate``: the GNSS and odometry models against a real receiver, and simulation speed.

* **GNSS**: the comma2k19 example drive (fixtures/comma2k19-example-1: a u-blox receiver and
  comma's fused pose as reference, 60 s, 1 km). The real error = fix − reference interpolated at
  the fix stamp. The simulator replays the same reference track (``--keep-timing``) and draws
  fixes with its default model (1.5 m RMS Gauss–Markov, τ 30 s, plus multipath and outages),
  with the real receiver's latency (83 ms, from its mean along-track error) and stamp jitter
  (16 ms) added, and with σ lowered to 0.45 m (what is left of the real error once the latency is
  explained); quantiles (68 %, 95 %, max) side by side, pooled over 200 seeds because one 60 s
  drive samples a τ = 30 s process only twice.
* **Odometry**: distance and heading drift of the real CAN-speed + gyro integration against the
  reference, and of the simulator's default odometry on the same track.
* **Speed**: a 20 km procedural drive with the bundled vehicle (six sensors), simulated seconds
  per wall second, and the time to write it as plain files.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from formats.plainfiles import read_plainfiles, write_plainfiles
from formats.vehicle_config import default_vehicle_config
from lbl.drive import Drive
from lbl.frames import LocalFrame, bearing_to_yaw, se2_interpolate
from lbl.simulation import SimParams, WorldParams, generate_world, simulate
from lbl.simulation.motion import simulate_egomotion, simulate_gnss
from lbl.simulation.params import GnssParams
from lbl.simulation.trajectory import retime_track

ROOT = Path(__file__).resolve().parents[1]
COMMA = ROOT / "fixtures" / "comma2k19-example-1"
QUANTILES = (0.68, 0.95, 1.0)


def _q(err: np.ndarray) -> str:
    d = np.hypot(err[:, 0], err[:, 1])
    return " / ".join(f"{np.quantile(d, q):.2f}" for q in QUANTILES) + f" m (mean {d.mean():.2f})"


def _comma() -> tuple[list[str], Drive, np.ndarray, LocalFrame]:
    drive = read_plainfiles(COMMA)
    ref = drive.reference
    assert ref is not None
    frame = LocalFrame.around(ref.lonlat_wgs84)
    ref_xy = frame.to_enu(ref.lonlat_wgs84)
    fix_xy = frame.to_enu(drive.gnss.lonlat_wgs84)
    t_ref = (ref.t_ns - ref.t_ns[0]).astype(np.float64)
    yaw = np.unwrap(bearing_to_yaw(ref.heading_deg))
    poses = np.column_stack([ref_xy, yaw])
    truth = se2_interpolate((drive.gnss.t_ns - ref.t_ns[0]).astype(np.float64), t_ref, poses)
    real = fix_xy - truth[:, :2]
    along = real[:, 0] * np.cos(truth[:, 2]) + real[:, 1] * np.sin(truth[:, 2])
    dt = np.diff(drive.gnss.t_ns) / 1e6
    speed = float(np.mean(drive.gnss.speed_mps))
    lines = [
        f"comma2k19 example: {len(drive.gnss)} fixes over {drive.duration_s():.0f} s; fix period "
        f"{dt.mean():.1f} ± {dt.std():.1f} ms; along-track error {along.mean():+.2f} m at "
        f"{speed:.1f} m/s ≈ {-along.mean() / speed * 1e3:.0f} ms latency",
        f"GNSS error quantiles 68 % / 95 % / max:  real u-blox                  {_q(real)}",
    ]
    return lines, drive, ref_xy, frame


def _gnss(drive: Drive, ref_xy: np.ndarray) -> list[str]:
    ref = drive.reference
    assert ref is not None
    traj = retime_track(ref.t_ns, ref_xy, rate_hz=200.0)
    fitted = replace(GnssParams(), latency_s=0.083, stamp_jitter_s=0.016)
    small = replace(fitted, sigma_m=0.45)
    out = []
    cases = (
        ("simulated, defaults         ", GnssParams()),
        ("simulated, + latency/jitter ", fitted),
        ("simulated, + σ 0.45 m       ", small),
    )
    for name, p in cases:
        errs = [simulate_gnss(traj, p, np.random.default_rng(s)).error_enu for s in range(200)]
        one = errs[0]
        out.append(
            f"GNSS error quantiles 68 % / 95 % / max:  {name} {_q(np.concatenate(errs))}"
            f"; one seed {_q(one)}"
        )
    return out


def _odometry(drive: Drive, ref_xy: np.ndarray) -> list[str]:
    ego = drive.egomotion
    ref = drive.reference
    assert ref is not None
    dist_ref = float(np.sum(np.hypot(*np.diff(ref_xy, axis=0).T)))
    dist_real = float(np.sum(np.hypot(*np.diff(ego.pose_occs[:, :2], axis=0).T)))
    yaw_ref = np.unwrap(bearing_to_yaw(ref.heading_deg))
    turn_ref = yaw_ref[-1] - yaw_ref[0]
    turn_real = float(np.unwrap(ego.pose_occs[:, 2])[-1] - ego.pose_occs[0, 2])
    traj = retime_track(ref.t_ns, ref_xy, rate_hz=200.0)
    sim = simulate_egomotion(traj, SimParams().egomotion, np.random.default_rng(0))
    dist_sim = float(np.sum(np.hypot(*np.diff(sim.pose_occs[:, :2], axis=0).T)))
    turn_sim = float(np.unwrap(sim.pose_occs[:, 2])[-1])
    sim_turn_truth = float(np.unwrap(traj.pose_enu[:, 2])[-1] - traj.pose_enu[0, 2])
    dur = (ref.t_ns[-1] - ref.t_ns[0]) / 1e9
    scale = SimParams().egomotion.speed_scale
    return [
        f"odometry distance / reference distance: real {dist_real / dist_ref - 1:+.2%}, simulated "
        f"{dist_sim / float(traj.s_m[-1]) - 1:+.2%} (configured {scale:+.1%})",
        f"odometry heading drift over {dur:.0f} s: real {np.degrees(turn_real - turn_ref):+.2f}°, "
        f"simulated {np.degrees(turn_sim - sim_turn_truth):+.2f}° "
        f"(bias {SimParams().egomotion.yaw_rate_bias_dps}°/s)",
    ]


def _speed() -> list[str]:
    world = generate_world(WorldParams(length_km=20.0), np.random.default_rng(1))
    config = default_vehicle_config()
    t0, c0 = time.perf_counter(), time.process_time()
    res = simulate(world.map, world.route, config, SimParams(), np.random.default_rng(1))
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    drive = res.drive
    sim_s = drive.duration_s()
    with tempfile.TemporaryDirectory() as tmp:
        t1 = time.perf_counter()
        write_plainfiles(drive, Path(tmp) / "d")
        write = time.perf_counter() - t1
    cycles = len(drive.detections.cycle_t_ns)
    return [
        f"20 km procedural drive ({len(world.map) / 20:.0f} landmarks/km, six sensors): "
        f"{sim_s:.0f} s of driving, {cycles} sensor cycles, {len(drive.detections)} detections",
        f"simulation {wall:.1f} s wall ({cpu:.1f} s CPU) = {sim_s / wall:.0f} simulated s per "
        f"wall s, {sim_s / cpu:.0f} per CPU s ({cycles / wall:,.0f} cycles/s); writing plain "
        f"files {write:.1f} s",
    ]


def run() -> list[str]:
    """The GNSS/odometry comparison with the real receiver, and simulation speed."""
    lines, drive, ref_xy, _frame = _comma()
    lines += _gnss(drive, ref_xy)
    lines += _odometry(drive, ref_xy)
    lines += _speed()
    return lines


if __name__ == "__main__":
    for line in run():
        print(line)
