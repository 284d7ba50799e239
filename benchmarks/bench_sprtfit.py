"""``lbl sprt-fit``: fitting speed, and whether distance-dependent SPRT rates make better maps.

1. **Speed**: one simulated drive through a procedural world with the bundled test vehicle
   (lidar + four fisheyes enabled), fitted whole and one kind at a time; cycles per second
   (sensor cycles of the drive; each cycle is fitted for every kind its sensor observes).
2. **P_D recovery**: a drive whose simulator detects every landmark in view with the configured
   P_D (flat range curve, no wear, no occlusion) is fitted; fitted against configured P_D.
3. **Experiment** (spec §10 [beyond]): the rates are fitted on training drives (pooled), then
   held-out drives are mapped three times — with the bundled config's rates (dissertation
   Table 5.1), with the fitted constants, and with the fitted per-bin rates
   (``sprt.distance_dependent = true``) — and each map is compared with the truth
   (:func:`lbl.compare.compare_maps` along the drive's reference: global precision, recall, F1
   over all kinds and per kind).

Two more variants take L0 = 1 instead of β_NT/β_FA for new tracks (``sprt.l0 = 1``), which
separates the effect of distance-dependent rates from that of the initial belief.

``python -m benchmarks sprtfit``; ``LBL_BENCH_SPRTFIT_KM`` sets the world's length (default 2).
"""

from __future__ import annotations

import dataclasses
import os
import time

import numpy as np

from formats.vehicle_config import default_vehicle_config
from lbl.compare import ALL, CompareConfig, compare_maps
from lbl.config import KindConfig, VehicleConfig
from lbl.drive import Drive
from lbl.frames import LocalFrame
from lbl.landmarks import Kind, LandmarkMap
from lbl.mapping import build_map, frame_for
from lbl.simulation.drive import simulate
from lbl.simulation.params import SimParams, WorldParams
from lbl.simulation.world import World, generate_world
from lbl.sprtfit import SprtFit, SprtFitConfig, apply_fit, fit_drive, fitted_rates, pool

TRAIN_SEEDS = (11, 12)
TEST_SEEDS = (21, 22)


def _only(config: VehicleConfig, kind: Kind) -> VehicleConfig:
    """The config with every sensor reduced to one kind (sensors without it disabled)."""
    sensors = []
    for s in config.sensors:
        if kind in s.kinds:
            kinds: dict[Kind, KindConfig] = {kind: s.kinds[kind]}
            sensors.append(dataclasses.replace(s, kinds=kinds))
        else:
            sensors.append(dataclasses.replace(s, enabled=False))
    return dataclasses.replace(config, sensors=tuple(sensors))


def _drive(world: World, config: VehicleConfig, seed: int) -> Drive:
    res = simulate(
        world.map, world.route, config, SimParams(), np.random.default_rng(seed),
        drive_id=f"bench-{seed}",
    )  # fmt: skip
    return res.drive


def _cycles(drive: Drive, config: VehicleConfig) -> int:
    enabled = set(s.name for s in config.enabled_sensors)
    return int(np.isin(drive.detections.cycle_sensor, list(enabled)).sum())


def _speed(world: World, drive: Drive, config: VehicleConfig) -> list[str]:
    lines = []
    n = _cycles(drive, config)
    t0 = time.perf_counter()
    fit_drive(drive, world.map, config)
    dt = time.perf_counter() - t0
    lines.append(f"fit, all kinds: {n} cycles in {dt:.1f} s = {n / dt:.0f} cycles/s")
    for kind in Kind:
        cfg = _only(config, kind)
        n_k = _cycles(drive, cfg)
        if n_k == 0:
            continue
        t0 = time.perf_counter()
        fit_drive(drive, world.map, cfg)
        dt = time.perf_counter() - t0
        lines.append(f"  {kind.value} only: {n_k} cycles in {dt:.1f} s = {n_k / dt:.0f} cycles/s")
    return lines


def _score(truth: LandmarkMap, drive: Drive, config: VehicleConfig) -> dict[str, tuple[float, ...]]:
    frame = LocalFrame(truth.metadata.lon0_deg, truth.metadata.lat0_deg)
    result = build_map(drive, config, frame=frame)
    assert drive.reference is not None
    traj = frame.to_enu(drive.reference.lonlat_wgs84)
    cmp = compare_maps(truth, result.map, CompareConfig(), traj)
    out: dict[str, tuple[float, ...]] = {}
    for key in (ALL, *(k.value for k in Kind)):
        c = cmp.confusion[key]
        out[key] = (c.precision, c.recall, c.f1, float(c.n_b))
    return out


def _rates_lines(fit: SprtFit) -> list[str]:
    lines = [
        "fitted rates (pooled training drives): sensor/kind status (cycles with truth in view) "
        "P_D precision β_NT β_FA, P_D per bin"
    ]
    for (sensor, kind), counts in fit.counts.items():
        r = fitted_rates(counts, fit.config)
        bins = " ".join("  – " if not np.isfinite(v) else f"{v:.2f}" for v in r.p_d_bins)
        state = "kept" if r.kept else "fitted"
        lines.append(
            f"  {sensor}/{kind.value}: {state} ({r.truth_cycles}) {r.p_d:.3f} {r.precision:.3f} "
            f"{r.beta_nt:.3f} {r.beta_fa:.3f} | {bins}"
        )
    return lines


def _recovery(world: World, config: VehicleConfig) -> list[str]:
    """Fitted P_D against the simulator's configured detection probability, on a drive whose
    simulator makes that the probability of detecting a landmark in view: a flat range curve,
    no worn markings, no parked cars (the fit cannot know what they hide), exact reported
    sizes (a noisy diameter drops some thin poles at the static filter: misses the SPRT sees,
    but not the simulator's P_D)."""
    base = SimParams()
    sp = dataclasses.replace(
        base.sensors, range_curve=((0.0, 1.0), (1.0, 1.0)), worn_share=0.0, size_sigma_m=0.0
    )
    occ = dataclasses.replace(base.occlusion, rows_per_km_urban=0.0, rows_per_km_rural=0.0)
    res = simulate(
        world.map, world.route, config, dataclasses.replace(base, sensors=sp, occlusion=occ),
        np.random.default_rng(31), drive_id="bench-pd",
    )  # fmt: skip
    fit = fit_drive(res.drive, world.map, config)
    lines = ["P_D recovery (flat range curve, no wear, no occlusion, exact sizes): sensor/kind "
             "configured, fitted, difference (cycles with truth in view)"]  # fmt: skip
    worst = 0.0
    for (sensor, kind), counts in fit.counts.items():
        r = fitted_rates(counts, fit.config)
        want = config.sensor(sensor).kinds[kind].sprt.p_d
        if r.kept:
            lines.append(f"  {sensor}/{kind.value}: {want:.3f} kept ({r.truth_cycles})")
            continue
        worst = max(worst, abs(r.p_d - want))
        lines.append(
            f"  {sensor}/{kind.value}: {want:.3f} {r.p_d:.3f} {r.p_d - want:+.3f} "
            f"({r.truth_cycles})"
        )
    lines.append(f"  worst |fitted − configured| = {worst:.3f}")
    return lines


def _experiment(world: World, config: VehicleConfig) -> list[str]:
    fits = [fit_drive(_drive(world, config, s), world.map, config) for s in TRAIN_SEEDS]
    fit = pool(fits)
    const = apply_fit(config, fit, distance_dependent=False)
    per_bin = apply_fit(config, fit, distance_dependent=True)

    def l0_one(c: VehicleConfig) -> VehicleConfig:
        return dataclasses.replace(c, sprt=dataclasses.replace(c.sprt, l0_from_rates=False))

    variants = {
        "Table 5.1 rates": config,
        "fitted constants": const,
        "fitted per bin": per_bin,
        "fitted const, L0=1": l0_one(const),
        "fitted bin, L0=1": l0_one(per_bin),
    }
    lines = _rates_lines(fit)
    lines.append(
        f"maps of {len(TEST_SEEDS)} held-out drives vs truth (global P / R / F1, landmarks in map)"
    )
    totals: dict[str, list[dict[str, tuple[float, ...]]]] = {k: [] for k in variants}
    for seed in TEST_SEEDS:
        drive = _drive(world, config, seed)
        for name, cfg in variants.items():
            totals[name].append(_score(world.map, drive, cfg))
    for name, scores in totals.items():
        parts = []
        for key in (ALL, *(k.value for k in Kind)):
            p, r, f1, nb = (float(np.mean([s[key][i] for s in scores])) for i in range(4))
            parts.append(f"{key} {p:.3f}/{r:.3f}/{f1:.3f} ({nb:.0f})")
        lines.append(f"  {name:18s}: " + "; ".join(parts))
    return lines


def run() -> list[str]:
    """Speed and the constants-vs-distance-dependent experiment (see the module notes)."""
    km = float(os.environ.get("LBL_BENCH_SPRTFIT_KM", "2"))
    world = generate_world(WorldParams(length_km=km), np.random.default_rng(1))
    config = default_vehicle_config()
    drive = _drive(world, config, 5)
    lines = [
        f"world: {km:g} km, truth {world.map.counts()}; drive {drive.duration_s():.0f} s, "
        f"frame {frame_for(drive).as_dict()}",
        *_speed(world, drive, config),
    ]
    lines.extend(_recovery(world, config))
    lines.extend(_experiment(world, config))
    fit_cfg = SprtFitConfig()
    cc = CompareConfig()
    lines.append(
        f"(fit: bins {fit_cfg.bins}, horizon {fit_cfg.horizon}; compare: step {cc.step_m:g} m, "
        f"radius {cc.radius_m:g} m)"
    )
    return lines
