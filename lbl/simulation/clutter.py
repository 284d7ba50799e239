"""False detections: transient clutter and persistent ghosts (spec §4, diss. §5.3).

Per sensor cycle and kind, the number of *transient* false detections (one cycle each) is
Poisson with mean λ = ``clutter_per_cycle`` (or its ``sensor/KIND`` override) × the weather's
clutter factor, at positions uniform in the FOV. *Ghosts* are born at ``ghosts_per_min`` per
sensor and kind (× the same factor), uniform in the FOV: false landmarks fixed in the world (a
headlight reflection on a wet road, a tar seam, a shadow) that live for an exponential time
(mean ``ghost_lifetime_s``) and are reported again by the same sensor in each later cycle, with
probability ``ghost_p_d``, while they stay in its FOV — carrying the error-model noise like real
detections.

Shapes follow the road: DL clutter is a 0.5–4 m dash roughly along the car (heading σ 15°), PL
clutter a 2–8 m slightly curved line of four vertices (σ 10°), PO clutter a point with a
0.05–0.5 m diameter; every shape lies wholly inside the FOV when it is born (a ghost may then
drift out of the FOV with the car's motion, and is reported while its centre is inside).
"""

from __future__ import annotations

import numpy as np

from lbl.frames import FloatArray, se2_apply, se2_apply_inverse
from lbl.landmarks import IntArray, Kind
from lbl.simulation.params import SensorSimParams, WeatherEffect
from lbl.simulation.sensors import KindRows, SensorRun, noisy_readings

__all__ = ["clutter_rate", "simulate_clutter", "uniform_in_polygon"]

_PL_VERTICES = 4
_SUBTYPE = {Kind.PO: "pole", Kind.DL: "dashed", Kind.PL: "solid"}


def clutter_rate(
    sensor_name: str, kind: Kind, sp: SensorSimParams, effect: WeatherEffect
) -> tuple[float, float]:
    """Transient false detections per cycle and ghost births per minute of one sensor and kind
    (weather included)."""
    key = f"{sensor_name}/{kind.value}"
    lam = sp.clutter_override.get(key, sp.clutter_per_cycle.get(kind.value, 0.0))
    ghosts = sp.ghost_override.get(key, sp.ghosts_per_min.get(kind.value, 0.0))
    return float(lam) * effect.clutter_factor, float(ghosts) * effect.clutter_factor


def uniform_in_polygon(poly: FloatArray, n: int, rng: np.random.Generator) -> FloatArray:
    """(n, 2) points uniform in a convex counter-clockwise polygon (rejection sampling)."""
    lo, hi = poly.min(axis=0), poly.max(axis=0)
    x, y = poly[:, 0], poly[:, 1]
    area = 0.5 * abs(float(np.sum(x * np.roll(y, -1) - np.roll(x, -1) * y)))
    box = float(np.prod(hi - lo))
    out: list[FloatArray] = []
    have = 0
    start, edge = np.roll(poly, 1, axis=0), poly - np.roll(poly, 1, axis=0)
    while have < n:
        m = int((n - have) * box / max(area, 1e-9) * 1.3) + 8
        q = lo + rng.random((m, 2)) * (hi - lo)
        ok = np.ones(m, dtype=bool)
        for k in range(poly.shape[0]):
            rel = q - start[k]
            ok &= edge[k, 0] * rel[:, 1] - edge[k, 1] * rel[:, 0] >= 0.0
        out.append(q[ok])
        have += int(ok.sum())
    return np.concatenate(out)[:n] if out else np.zeros((0, 2))


def _shapes(
    kind: Kind, anchor: FloatArray, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """(M, nv, 2) clutter geometry in VRF around anchors, and (M,) size (width or diameter)."""
    m = anchor.shape[0]
    if kind is Kind.PO:
        return anchor[:, None, :], np.asarray(rng.uniform(0.05, 0.5, m), dtype=np.float64)
    if kind is Kind.DL:
        h = rng.standard_normal(m) * np.radians(15.0)
        half = np.asarray(rng.uniform(0.5, 4.0, m), dtype=np.float64)[:, None] / 2.0
        d = np.column_stack([np.cos(h), np.sin(h)]) * half
        size = np.asarray(rng.uniform(0.08, 0.3, m), dtype=np.float64)
        return np.stack([anchor - d, anchor + d], axis=1), size
    h0 = np.asarray(rng.standard_normal(m), dtype=np.float64) * np.radians(10.0)
    curv = np.asarray(rng.standard_normal(m), dtype=np.float64) * 0.01
    length = np.asarray(rng.uniform(2.0, 8.0, m), dtype=np.float64)
    s = np.linspace(0.0, 1.0, _PL_VERTICES)[None, :] * length[:, None]
    h = h0[:, None] + curv[:, None] * s
    step = np.diff(s, axis=1, prepend=0.0)
    pts = anchor[:, None, :] + np.stack(
        [np.cumsum(step * np.cos(h), axis=1), np.cumsum(step * np.sin(h), axis=1)], axis=-1
    )
    return np.asarray(pts, dtype=np.float64), np.asarray(
        rng.uniform(0.08, 0.25, m), dtype=np.float64
    )


def _shapes_in_fov(
    kind: Kind, fov: FloatArray, n: int, rng: np.random.Generator
) -> tuple[FloatArray, FloatArray]:
    """``n`` clutter shapes (VRF) that lie wholly inside the FOV (rejection sampling)."""
    nv = {Kind.PO: 1, Kind.DL: 2, Kind.PL: _PL_VERTICES}[kind]
    pts_out, size_out = np.zeros((0, nv, 2)), np.zeros(0)
    start, edge = np.roll(fov, 1, axis=0), fov - np.roll(fov, 1, axis=0)
    for _try in range(50):
        need = n - pts_out.shape[0]
        if need <= 0:
            break
        pts, size = _shapes(kind, uniform_in_polygon(fov, 2 * need + 4, rng), rng)
        flat = pts.reshape(-1, 2)
        ok = np.ones(flat.shape[0], dtype=bool)
        for k in range(fov.shape[0]):
            rel = flat - start[k]
            ok &= edge[k, 0] * rel[:, 1] - edge[k, 1] * rel[:, 0] >= 0.0
        whole = ok.reshape(-1, nv).all(axis=1)
        pts_out = np.concatenate([pts_out, pts[whole][:need]])
        size_out = np.concatenate([size_out, size[whole][:need]])
    return pts_out, size_out


def _rows(
    kind: Kind,
    cycle: IntArray,
    pts_srf: FloatArray,
    size: FloatArray,
    ghost: IntArray,
) -> KindRows:
    m, nv = pts_srf.shape[0], pts_srf.shape[1]
    xy = pts_srf.reshape(-1, 2)
    nan = np.full(m, np.nan)
    length = (
        np.sum(np.hypot(*np.diff(pts_srf, axis=1).transpose(2, 0, 1)), axis=1) if nv > 1 else nan
    )
    return KindRows(
        cycle=cycle.astype(np.int64),
        counts=np.full(m, nv, dtype=np.int64),
        xy_srf=xy,
        subtype=np.full(m, _SUBTYPE[kind]),
        length=length,
        width=size if kind is not Kind.PO else nan,
        diameter=size if kind is Kind.PO else nan,
        height=nan,
        truth=np.full(m, -1, dtype=np.int64),
        ghost=ghost.astype(np.int64),
    )


def _transient(run: SensorRun, kind: Kind, lam: float, rng: np.random.Generator) -> KindRows:
    c = run.meas_t_ns.shape[0]
    counts = np.asarray(rng.poisson(lam, c), dtype=np.int64)
    cycle = np.repeat(np.arange(c), counts)
    pts, size = _shapes_in_fov(kind, run.sensor.fov_vrf, int(counts.sum()), rng)
    cycle = cycle[: pts.shape[0]]
    srf = run.frame.vrf_to_srf(pts.reshape(-1, 2)) + run.frame.bias_srf
    return _rows(kind, cycle, srf.reshape(pts.shape), size, np.full(cycle.shape[0], -1))


def _ghosts(
    run: SensorRun,
    kind: Kind,
    lam: float,
    poses: FloatArray,
    *,
    sp: SensorSimParams,
    noise: float,
    rng: np.random.Generator,
    first_id: int,
) -> KindRows:
    c = run.meas_t_ns.shape[0]
    births = np.repeat(np.arange(c), rng.poisson(lam, c))
    g = births.shape[0]
    if g == 0:
        return KindRows.empty()
    pts_vrf, size = _shapes_in_fov(kind, run.sensor.fov_vrf, g, rng)
    births = births[: pts_vrf.shape[0]]
    g = births.shape[0]
    nv = pts_vrf.shape[1]
    world = se2_apply(poses[births][:, None, :], pts_vrf)  # (G, nv, 2) fixed in ENU
    life = rng.exponential(sp.ghost_lifetime_s, g)
    n_cyc = np.floor(life * run.sensor.rate_hz).astype(np.int64) + 1
    n_cyc = np.minimum(n_cyc, c - births)
    gid = np.repeat(np.arange(g), n_cyc)
    k = np.arange(gid.shape[0]) - np.repeat(np.cumsum(n_cyc) - n_cyc, n_cyc)
    cyc = births[gid] + k
    vrf = se2_apply_inverse(poses[cyc][:, None, :], world[gid])
    anchor_now = vrf.mean(axis=1)
    seen = run.frame.inside(anchor_now) & ((k == 0) | (rng.random(gid.shape[0]) < sp.ghost_p_d))
    gid, cyc, vrf = gid[seen], cyc[seen], vrf[seen]
    srf = noisy_readings(run.frame, vrf.reshape(-1, 2), noise, rng).reshape(-1, nv, 2)
    return _rows(kind, cyc, srf, size[gid], first_id + gid)


def simulate_clutter(
    run: SensorRun,
    poses: FloatArray,
    sp: SensorSimParams,
    effect: WeatherEffect,
    rng: np.random.Generator,
    *,
    first_ghost_id: int = 0,
) -> tuple[dict[Kind, KindRows], int]:
    """False detections of one sensor over all its cycles.

    Args:
        run: the sensor's run (cycles, frame, kinds).
        poses: (C, 3) true vehicle poses at the cycles' measurement times.
        sp: detection parameters.
        effect: the weather's effect on this sensor.
        rng: random generator.
        first_ghost_id: id of this sensor's first ghost (ids are unique over a drive).

    Returns:
        Per kind the false detections (truth −1; ghosts carry their id), and the next free id.
    """
    out: dict[Kind, KindRows] = {}
    next_id = first_ghost_id
    noise = sp.noise_scale * effect.noise_factor
    for kind in Kind:
        if not run.sensor.observes(kind):
            continue
        lam, per_min = clutter_rate(run.sensor.name, kind, sp, effect)
        trans = _transient(run, kind, lam, rng)
        per_cycle = per_min / 60.0 / run.sensor.rate_hz
        ghosts = _ghosts(run, kind, per_cycle, poses, sp=sp, noise=noise, rng=rng, first_id=next_id)
        if len(ghosts):
            next_id = int(ghosts.ghost.max()) + 1
        out[kind] = KindRows.concat([trans, ghosts])
    return out, next_id
