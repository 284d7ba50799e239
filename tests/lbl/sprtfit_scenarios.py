"""Long simulated drives with known detection and clutter rates, and the SPRT rates they imply.

The world is a straight road along +x (ENU east): poles at y = +4 m, a dashed centre line at
y = 0 (3 m dashes, 6 m gaps) and a continuous solid line at y = −3.5 m. The car drives along
y = 0 at constant speed with one lidar-like sensor at the VRF origin whose FOV is the box
x ∈ [0, 20] m, y ∈ [−5, 5] m.

:func:`expected_rates` derives, from the simulator's documented model (``lbl.simulation``:
detection with probability P_D · f(r / r_max) of every landmark in view — PO: the point inside
the FOV, DL: both ends inside; transient clutter Poisson per cycle, uniform in the FOV; ghosts
born Poisson per cycle uniform in the FOV, fixed in the world, living an exponential time,
reported at birth and then with ``ghost_p_d`` per cycle while inside) and the true geometry of
every cycle, the expected per-bin P_D, precision, β_NT and β_FA that :mod:`lbl.sprtfit` should
estimate, with its bins over the distance from the sensor (at the VRF origin here):

* P_D per cycle and bin is the mean detection probability of the landmarks in view whose true
  anchor lies in the bin (the truth is binned without noise);
* per cycle and bin the real detections R are Poisson-binomial over the landmarks in view, the
  false ones F Poisson (thinning of the Poisson clutter and ghost processes);
* a detection is a re-detection iff the same object was reported in one of the previous k − 1
  cycles (independent draws per cycle), which splits R and F into new and repeated parts;
* the estimator is a mean of per-cycle ratios over the cycles with data, whose expectation is
  Σ_c E[ratio_c; data_c] / Σ_c P(data_c) for a long drive.

Ignored (small by construction: small noise, a near-certain gate P_G = 0.999): gate misses,
clutter falling into the gate of an undetected landmark, detections moved across a bin border
by noise.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy import stats

from lbl.config import (
    AssociationConfig,
    ErrorModel,
    KindConfig,
    SensorConfig,
    SprtParams,
    VehicleConfig,
)
from lbl.error_models import sensor_covariance
from lbl.frames import FloatArray, LocalFrame, Mounting, se2_apply_inverse
from lbl.landmarks import IntArray, Kind, Landmark, LandmarkMap, LandmarkTable, MapMetadata
from lbl.simulation.drive import SimResult, simulate
from lbl.simulation.params import (
    OcclusionParams,
    ReferenceParams,
    SensorSimParams,
    SimParams,
)
from lbl.simulation.trajectory import Trajectory
from lbl.sprtfit import CycleBinCounts
from lbl.tfm import FOV_MISS_MARGIN_M

FRAME = LocalFrame(10.67, 52.33)
FOV = np.array([[0.0, -5.0], [20.0, -5.0], [20.0, 5.0], [0.0, 5.0]])
POLE_Y, POLE_SPACING = 4.0, 12.0
DASH, GAP = 3.0, 6.0
SOLID_Y = -3.5
T0_NS = 1_600_000_000_000_000_000


def world(length_m: float) -> LandmarkMap:
    """The straight road's ground truth, ``length_m`` long."""
    poles = [
        Landmark(Kind.PO, "pole", np.array([[x, POLE_Y]]))
        for x in np.arange(15.0, length_m, POLE_SPACING)
    ]
    dashes = [
        Landmark(Kind.DL, "dashed", np.array([[x, 0.0], [x + DASH, 0.0]]))
        for x in np.arange(10.0, length_m, DASH + GAP)
    ]
    line = np.array([[0.0, SOLID_Y], [length_m / 2, SOLID_Y], [length_m, SOLID_Y]])
    solid = [Landmark(Kind.PL, "solid", line)]
    tables = {
        Kind.PO: LandmarkTable.from_landmarks(Kind.PO, poles),
        Kind.DL: LandmarkTable.from_landmarks(Kind.DL, dashes),
        Kind.PL: LandmarkTable.from_landmarks(Kind.PL, solid),
    }
    return LandmarkMap(tables, MapMetadata(FRAME.lon0_deg, FRAME.lat0_deg, source="sprtfit test"))


def trajectory(length_m: float, speed_mps: float, x0_m: float = 5.0) -> Trajectory:
    """Constant speed along y = 0 from ``x0_m`` until 30 m before the end."""
    duration = (length_m - 30.0 - x0_m) / speed_mps
    t = np.arange(0.0, duration, 0.01)
    n = t.size
    pose = np.column_stack([x0_m + speed_mps * t, np.zeros(n), np.zeros(n)])
    return Trajectory(
        t_ns=(T0_NS + np.round(t * 1e9)).astype(np.int64),
        pose_enu=pose,
        speed_mps=np.full(n, speed_mps),
        yaw_rate_rps=np.zeros(n),
        s_m=speed_mps * t,
        urban=np.zeros(n, dtype=bool),
        mapped=np.ones(n, dtype=bool),
        lateral_m=np.zeros(n),
        stops=np.zeros((0, 2)),
    )


def vehicle(kinds: tuple[Kind, ...] = (Kind.PO, Kind.DL), rate_hz: float = 25.0) -> VehicleConfig:
    """One lidar-like sensor at the VRF origin (SRF = VRF) with a small-noise error model."""
    params = SprtParams(p_d=0.8, beta_nt=0.6, beta_fa=0.2)
    sensor = SensorConfig(
        id=1,
        name="lidar",
        latency_s=0.02,
        rate_hz=rate_hz,
        mounting=Mounting(),
        fov_vrf=FOV,
        error_model=ErrorModel("lidar", sigma_d_m=0.05, sigma_alpha_deg=0.3),
        kinds={k: KindConfig(k, params) for k in kinds},
    )
    return VehicleConfig(
        name="sprtfit-test", sensors=(sensor,), association=AssociationConfig(p_g=0.999)
    )


#: Three sensors looking three ways (name, mounting x, y, yaw°, FOV box x0, x1, y0, y1, rate
#: Hz, kinds): the rear one's distances run backwards, the left one never sees the solid line
#: on the right (its PL has clutter and no truth: nothing to fit).
MULTI = (
    ("lidar", 0.0, 0.0, 0.0, (0.0, 20.0, -5.0, 5.0), 25.0, (Kind.PO, Kind.DL, Kind.PL)),
    ("rear", -1.0, 0.0, 180.0, (-16.0, -1.0, -5.0, 5.0), 20.0, (Kind.PO, Kind.DL)),
    ("left", 0.0, 1.0, 90.0, (-4.0, 6.0, 1.0, 8.0), 15.0, (Kind.PO, Kind.PL)),
)


def multi_vehicle(prior: SprtParams | None = None) -> VehicleConfig:
    """The three sensors of :data:`MULTI`, every kind with the same ``prior`` rates."""
    params = prior or SprtParams(p_d=0.8, beta_nt=0.6, beta_fa=0.2)
    sensors = []
    for i, (name, mx, my, yaw, (x0, x1, y0, y1), rate, kinds) in enumerate(MULTI):
        sensors.append(
            SensorConfig(
                id=i + 1,
                name=name,
                latency_s=0.02,
                rate_hz=rate,
                mounting=Mounting(x=mx, y=my, yaw_deg=yaw),
                fov_vrf=np.array([[x0, y0], [x1, y0], [x1, y1], [x0, y1]]),
                error_model=ErrorModel("lidar", sigma_d_m=0.05, sigma_alpha_deg=0.3),
                kinds={k: KindConfig(k, params) for k in kinds},
            )
        )
    return VehicleConfig(
        name="sprtfit-multi", sensors=tuple(sensors), association=AssociationConfig(p_g=0.999)
    )


def multi_params(p_d: dict[str, float], clutter_per_cycle: float = 0.3) -> SimParams:
    """Simulator parameters for :func:`multi_vehicle`: the given P_D per ``sensor/KIND``, a
    flat range curve (so the detection probability of a landmark in view *is* that P_D),
    transient clutter of every kind, no ghosts, wear, occlusion or bias."""
    base = sim_params({})
    sensors = dataclasses.replace(
        base.sensors,
        p_d_override=dict(p_d),
        clutter_per_cycle={k.value: clutter_per_cycle for k in Kind},
        ghosts_per_min={k.value: 0.0 for k in Kind},
    )
    return dataclasses.replace(base, sensors=sensors)


@dataclass(frozen=True)
class Rates:
    """Simulator settings of one kind (per sensor cycle / per minute)."""

    p_d: float
    clutter_per_cycle: float = 0.0
    ghosts_per_min: float = 0.0


def sim_params(
    rates: dict[Kind, Rates],
    *,
    range_curve: tuple[tuple[float, float], ...] = ((0.0, 1.0), (1.0, 1.0)),
    ghost_lifetime_s: float = 1.0,
    ghost_p_d: float = 0.7,
    noise_scale: float = 1.0,
) -> SimParams:
    """Simulator parameters: the given rates; no wear, occlusion, bias or stamp jitter."""
    sensors = SensorSimParams(
        p_d_override={f"lidar/{k.value}": r.p_d for k, r in rates.items()},
        range_curve=range_curve,
        worn_share=0.0,
        clutter_per_cycle={
            k.value: rates[k].clutter_per_cycle if k in rates else 0.0 for k in Kind
        },
        ghosts_per_min={k.value: rates[k].ghosts_per_min if k in rates else 0.0 for k in Kind},
        ghost_lifetime_s=ghost_lifetime_s,
        ghost_p_d=ghost_p_d,
        noise_scale=noise_scale,
        bias_sigma_m=0.0,
        mount_yaw_sigma_deg=0.0,
        stamp_jitter_s=0.0,
    )
    return SimParams(
        t0_ns=T0_NS,
        sensors=sensors,
        occlusion=OcclusionParams(rows_per_km_urban=0.0, rows_per_km_rural=0.0),
        reference=ReferenceParams(sigma_m=0.005, sigma_yaw_deg=0.005),
    )


def run(
    length_m: float, speed_mps: float, params: SimParams, seed: int, kinds: tuple[Kind, ...]
) -> tuple[SimResult, LandmarkMap, VehicleConfig]:
    """Simulate one drive; returns the result, the truth map and the vehicle config."""
    truth = world(length_m)
    cfg = vehicle(kinds)
    res = simulate(
        truth, trajectory(length_m, speed_mps), cfg, params, np.random.default_rng(seed),
        drive_id=f"straight-{seed}",
    )  # fmt: skip
    return res, truth, cfg


# --------------------------------------------------------------------------------------------
# The implied rates


@dataclass(frozen=True)
class Expected:
    """Expected per-bin rates and their standard errors (independent-cycle approximation)."""

    p_d: FloatArray
    precision: FloatArray
    beta_nt: FloatArray
    beta_fa: FloatArray
    beta_fa_share: FloatArray
    se_p_d: FloatArray
    se_precision: FloatArray
    se_beta_nt: FloatArray
    se_beta_fa: FloatArray
    se_beta_fa_share: FloatArray


#: Documented clutter shapes (lbl.simulation.clutter): DL dashes 0.5–4 m long, heading σ 15°.
DL_CLUTTER_LENGTH_M = (0.5, 4.0)
DL_CLUTTER_HEADING_SIGMA_DEG = 15.0


def clutter_anchors(kind: Kind, n: int = 200_000) -> FloatArray:
    """(M, 2) VRF anchors of clutter shapes, a Monte Carlo sample of their distribution.

    The simulator draws every clutter shape wholly inside the FOV (rejection sampling of
    uniform anchors), so a dash's midpoint keeps half its length away from the borders (the
    documented shape distribution). Points (PO) are uniform in the FOV box.
    """
    rng = np.random.default_rng(20240601)
    lo, hi = FOV.min(axis=0), FOV.max(axis=0)
    a = lo + rng.random((n, 2)) * (hi - lo)
    if kind is not Kind.DL:
        return np.asarray(a, dtype=np.float64)
    half = rng.uniform(*DL_CLUTTER_LENGTH_M, n) / 2.0
    h = rng.standard_normal(n) * math.radians(DL_CLUTTER_HEADING_SIGMA_DEG)
    d = np.column_stack([np.cos(h), np.sin(h)]) * half[:, None]
    ok = np.all((a - np.abs(d) >= lo) & (a + np.abs(d) <= hi), axis=1)
    return np.asarray(a[ok], dtype=np.float64)


def _bin(edges: FloatArray, r: FloatArray) -> IntArray:
    n_bins = edges.shape[0] - 1
    return np.clip(np.searchsorted(edges, r, side="right") - 1, 0, n_bins - 1).astype(np.int64)


def _pb_pmf(p: FloatArray) -> FloatArray:
    """Poisson-binomial pmf of rows of probabilities: (N, M) → (N, M + 1)."""
    pmf = np.zeros((p.shape[0], p.shape[1] + 1))
    pmf[:, 0] = 1.0
    for j in range(p.shape[1]):
        q = p[:, j : j + 1]
        pmf[:, 1:] = pmf[:, 1:] * (1 - q) + pmf[:, :-1] * q
        pmf[:, :1] = pmf[:, :1] * (1 - q)
    return pmf


def _ratio_moments(
    p_real: FloatArray, mu_false: FloatArray, *, false_share: bool
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """For R ~ PB(p_real rows), F ~ Poisson(mu_false): E[g; R+F>0], E[g²; R+F>0], P(R+F>0) with
    g = R/(R+F) (or F/(R+F) when ``false_share``)."""
    pr = _pb_pmf(p_real)
    n_f = 25
    pf = stats.poisson.pmf(np.arange(n_f)[None, :], mu_false[:, None])
    r = np.arange(pr.shape[1])[:, None]
    f = np.arange(n_f)[None, :]
    tot = r + f
    with np.errstate(invalid="ignore", divide="ignore"):
        g = np.where(tot > 0, (f if false_share else r) / np.maximum(tot, 1), 0.0)
    joint = pr[:, :, None] * pf[:, None, :]
    data = 1.0 - pr[:, 0] * pf[:, 0]
    return (
        np.einsum("nrf,rf->n", joint, g),
        np.einsum("nrf,rf->n", joint, g * g),
        data,
    )


def _thinning_moments(
    mu_part: FloatArray, mu_rest: FloatArray
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """For F = A + B with A ~ Poisson(mu_part), B ~ Poisson(mu_rest) independent: E[g; F>0],
    E[g²; F>0], P(F>0) with g = A/F (given F = n, A is binomial(n, mu_part / mu))."""
    mu = mu_part + mu_rest
    with np.errstate(invalid="ignore", divide="ignore"):
        q = np.where(mu > 0, mu_part / mu, 0.0)
    n = np.arange(
        1, max(40, int(np.max(mu, initial=0.0) + 10 * np.sqrt(np.max(mu, initial=0.0))) + 10)
    )
    pn = stats.poisson.pmf(n[None, :], mu[:, None])
    data = 1.0 - np.exp(-mu)
    e2 = np.sum(pn * (q[:, None] * (1 - q[:, None]) / n[None, :] + q[:, None] ** 2), axis=1)
    return q * data, e2, data


def _estimate(
    e1: FloatArray, e2: FloatArray, d: FloatArray, b: IntArray, n_bins: int
) -> tuple[FloatArray, FloatArray]:
    """Per bin Σ E[g] / Σ P(data) and its delta-method standard error."""
    s1 = np.bincount(b, weights=e1, minlength=n_bins)
    sd = np.bincount(b, weights=d, minlength=n_bins)
    mean = s1 / sd
    var = e2 - 2 * mean[b] * e1 + mean[b] ** 2 * d - (e1 - mean[b] * d) ** 2
    se = np.sqrt(np.maximum(np.bincount(b, weights=var, minlength=n_bins), 0.0)) / sd
    return mean, se


def _landmark_probabilities(
    res: SimResult, truth: LandmarkMap, kind: Kind, params: SimParams
) -> tuple[FloatArray, FloatArray, FloatArray, NDArray[np.bool_]]:
    """(C, N) detection probability of every landmark in every cycle (0 out of view), (C, N)
    the distance of its anchor (PO point, DL midpoint) from the sensor and (C, N) the σ of the
    detected anchor's distance (error model), and (C, N) whether it counts as in view for P_D
    (both ends inside the FOV by the TFM's miss margin, as :mod:`lbl.sprtfit` counts it)."""
    run_ = res.sensors["lidar"]
    poses = res.trajectory.at(run_.meas_t_ns)
    ends = truth[kind].ends  # (N, 2, 2)
    a = se2_apply_inverse(poses[:, None, :], ends[None, :, 0, :])
    e = se2_apply_inverse(poses[:, None, :], ends[None, :, 1, :])

    def inside(q: FloatArray) -> NDArray[np.bool_]:
        return np.asarray(
            (q[..., 0] >= FOV[:, 0].min())
            & (q[..., 0] <= FOV[:, 0].max())
            & (q[..., 1] >= FOV[:, 1].min())
            & (q[..., 1] <= FOV[:, 1].max())
        )

    vis = inside(a) & inside(e)
    lo, hi = FOV.min(axis=0) + FOV_MISS_MARGIN_M, FOV.max(axis=0) - FOV_MISS_MARGIN_M
    well = np.all((a >= lo) & (a <= hi) & (e >= lo) & (e <= hi), axis=-1)
    mid = 0.5 * (a + e)
    r = np.hypot(mid[..., 0], mid[..., 1])
    r_max = float(np.max(np.hypot(FOV[:, 0], FOV[:, 1])))
    knots = np.array(params.sensors.range_curve)
    f = np.interp(r / r_max, knots[:, 0], knots[:, 1])
    p = params.sensors.p_d_override[f"lidar/{kind.value}"] * f * vis
    sensor = run_.sensor
    u = mid / np.maximum(r, 1e-9)[..., None]  # radial unit vector

    def radial_var(q: FloatArray) -> FloatArray:
        cov = sensor_covariance(sensor, q.reshape(-1, 2)).reshape(*q.shape[:2], 2, 2)
        return np.asarray(np.einsum("cni,cnij,cnj->cn", u, cov, u), dtype=np.float64)

    n_pts = 1.0 if kind is Kind.PO else 2.0
    sigma = np.sqrt((radial_var(a) + radial_var(e)) / 2.0 / n_pts) * params.sensors.noise_scale
    return np.clip(p, 0.0, 1.0), r, sigma, well


def _ghost_means(
    rate_hz: float,
    speed_mps: float,
    horizon: int,
    params: SimParams,
    *,
    kind: Kind,
    edges: FloatArray,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Steady-state mean ghost reports per cycle and bin: all, new, repeated."""
    sp = params.sensors
    mu = sp.ghosts_per_min[kind.value] / 60.0 / rate_hz
    n_bins = edges.shape[0] - 1
    x_lo, x_hi = FOV[:, 0].min(), FOV[:, 0].max()
    born = clutter_anchors(kind, 40_000)  # where ghosts are born, in the VRF of their birth
    w0 = np.full(born.shape[0], 1.0 / born.shape[0])
    step = speed_mps / rate_hz
    m_max = math.ceil((x_hi - x_lo) / step) + 2
    tot, new, rep = (np.zeros(n_bins) for _ in range(3))
    q = sp.ghost_p_d
    for m in range(m_max):
        surv = math.exp(-m / (rate_hz * sp.ghost_lifetime_s))
        xm = born[:, 0] - step * m
        ok = xm >= x_lo
        rho = 1.0 if m == 0 else q
        none_before = np.ones(born.shape[0])
        for j in range(1, min(horizon - 1, m) + 1):
            age = m - j
            if age == 0:
                none_before[:] = 0.0
            else:
                none_before *= 1.0 - q * ((born[:, 0] - step * age) >= x_lo)
        b = _bin(edges, np.hypot(xm, born[:, 1]))
        w = mu * surv * rho * ok * w0
        tot += np.bincount(b, weights=w, minlength=n_bins)
        new += np.bincount(b, weights=w * none_before, minlength=n_bins)
        rep += np.bincount(b, weights=w * (1 - none_before), minlength=n_bins)
    return tot, new, rep


def _padded(p: FloatArray, x: FloatArray, sigma: FloatArray, edges: FloatArray) -> FloatArray:
    """(C·I, M) probabilities that each landmark is detected with its anchor in each
    (cycle, bin) — the detected distance is normal around the true one — 0-padded."""
    n_bins = edges.shape[0] - 1
    c_idx, l_idx = np.nonzero(p > 0)
    xs, sg, pv = x[c_idx, l_idx], np.maximum(sigma[c_idx, l_idx], 1e-9), p[c_idx, l_idx]
    b0 = np.clip(np.searchsorted(edges, xs, side="right") - 1, 0, n_bins - 1)
    keys, vals = [], []
    for shift in (-1, 0, 1):
        b = b0 + shift
        ok = (b >= 0) & (b < n_bins)
        lo = np.where(b <= 0, -np.inf, edges[np.clip(b, 0, n_bins)])
        hi = np.where(b >= n_bins - 1, np.inf, edges[np.clip(b + 1, 0, n_bins)])
        w = stats.norm.cdf((hi - xs) / sg) - stats.norm.cdf((lo - xs) / sg)
        keys.append((c_idx * n_bins + b)[ok])
        vals.append((pv * w)[ok])
    key, val = np.concatenate(keys), np.concatenate(vals)
    order = np.argsort(key, kind="stable")
    key, val = key[order], val[order]
    n_cells = p.shape[0] * n_bins
    counts = np.bincount(key, minlength=n_cells)
    m = max(int(counts.max()) if counts.size else 0, 1)
    rank = np.arange(key.size) - np.repeat(np.cumsum(counts) - counts, counts)
    out = np.zeros((n_cells, m))
    out[key, rank] = val
    return out


def expected_rates(
    res: SimResult,
    truth: LandmarkMap,
    kind: Kind,
    params: SimParams,
    edges: FloatArray,
    *,
    speed_mps: float,
    horizon: int = 5,
) -> Expected:
    """The per-bin rates the simulator's settings imply for one kind (see the module notes)."""
    rate_hz = res.sensors["lidar"].sensor.rate_hz
    n_bins = edges.shape[0] - 1
    p, x, sigma, well = _landmark_probabilities(res, truth, kind, params)
    c = p.shape[0]
    miss_before = np.ones_like(p)
    for j in range(1, horizon):
        shifted = np.zeros_like(p)
        shifted[j:] = p[:-j]
        miss_before *= 1.0 - shifted
    anchors = clutter_anchors(kind)
    share = np.bincount(_bin(edges, np.hypot(*anchors.T)), minlength=n_bins) / anchors.shape[0]
    lam = params.sensors.clutter_per_cycle[kind.value] * share
    g_all, g_new, g_rep = _ghost_means(rate_hz, speed_mps, horizon, params, kind=kind, edges=edges)
    hist = np.repeat(np.arange(c) >= horizon - 1, n_bins)
    out = [_detection_probability(p, well, x, edges)]
    cell_bin = np.tile(np.arange(n_bins), c)
    for p_real, mu, false_share, use in (
        (p, lam + g_all, False, np.ones(c * n_bins, dtype=bool)),
        (p * miss_before, lam + g_new, False, hist),
        (p * (1.0 - miss_before), g_rep, True, hist),
    ):
        pad = _padded(p_real, x, sigma, edges)
        e1, e2, d = _ratio_moments(pad, np.tile(mu, c), false_share=false_share)
        out.append(_estimate(e1[use], e2[use], d[use], cell_bin[use], n_bins))
    # β_FA: of the false detections (clutter and ghosts, new or repeated), the repeated share
    e1, e2, d = _thinning_moments(np.tile(g_rep, c), np.tile(lam + g_new, c))
    (pd, se_pd), (prec, se_prec), (nt, se_nt), (share, se_share) = out
    fa, se_fa = _estimate(e1[hist], e2[hist], d[hist], cell_bin[hist], n_bins)
    return Expected(pd, prec, nt, fa, share, se_pd, se_prec, se_nt, se_fa, se_share)


def _detection_probability(
    p: FloatArray, in_view: NDArray[np.bool_], r: FloatArray, edges: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Per bin: the mean over the cycles with a landmark in view of the mean detection
    probability of the landmarks in view there (the truth binned by its true distance), and
    its standard error (independent cycles)."""
    n_bins = edges.shape[0] - 1
    c_idx, l_idx = np.nonzero(in_view)
    key = c_idx * n_bins + _bin(edges, r[c_idx, l_idx])
    pv = p[c_idx, l_idx]
    n_cells = p.shape[0] * n_bins
    n = np.bincount(key, minlength=n_cells).astype(np.float64)
    mean = np.bincount(key, weights=pv, minlength=n_cells) / np.maximum(n, 1)
    var = np.bincount(key, weights=pv * (1 - pv), minlength=n_cells) / np.maximum(n, 1) ** 2
    have = n > 0
    cell_bin = np.tile(np.arange(n_bins), p.shape[0])
    cycles = np.bincount(cell_bin[have], minlength=n_bins).astype(np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        pd = np.bincount(cell_bin[have], weights=mean[have], minlength=n_bins) / cycles
        se = np.sqrt(np.bincount(cell_bin[have], weights=var[have], minlength=n_bins)) / cycles
    return np.where(cycles > 0, pd, np.nan), np.where(cycles > 0, se, np.nan)


def with_rates(params: SimParams, kind: Kind, **changes: float) -> SimParams:
    """A copy of the parameters with one kind's P_D / clutter / ghost rate changed."""
    sp = params.sensors
    kw: dict[str, object] = {}
    if "p_d" in changes:
        kw["p_d_override"] = {**sp.p_d_override, f"lidar/{kind.value}": changes["p_d"]}
    if "clutter_per_cycle" in changes:
        kw["clutter_per_cycle"] = {**sp.clutter_per_cycle, kind.value: changes["clutter_per_cycle"]}
    return dataclasses.replace(params, sensors=dataclasses.replace(sp, **kw))  # type: ignore[arg-type]


def batch_se(
    cells: CycleBinCounts, rate: str, n_bins: int, block: int = 200
) -> tuple[FloatArray, float]:
    """Standard errors of the per-bin values and of the constant (the mean over bins) of one
    rate, by batch means over blocks of ``block`` cycles: robust to the correlation between
    neighbouring cycles (persistent ghosts, shared history).

    Args:
        cells: the fit's counts per (drive, cycle, bin).
        rate: ``p_d``, ``precision``, ``beta_nt``, ``beta_fa`` (the repeated share of the
            false detections) or ``beta_fa_share`` (the false share of the re-detections).
        n_bins: number of bins.
        block: cycles per batch.
    """
    if rate == "p_d":
        num, den, use = cells.truth_detected, cells.truth, np.ones(len(cells), dtype=bool)
    elif rate == "precision":
        num, den, use = cells.real, cells.detections, np.ones(len(cells), dtype=bool)
    elif rate == "beta_nt":
        num, den, use = cells.new_real, cells.new, cells.history
    elif rate == "beta_fa":
        num, den, use = cells.redetections_false, cells.detections - cells.real, cells.history
    else:
        num, den, use = cells.redetections_false, cells.redetections, cells.history
    ok = use & (den > 0)
    x = num[ok] / den[ok]
    b = cells.bin[ok]
    batch = (cells.drive[ok] * 10**9 + cells.cycle[ok]) // block
    n_b = np.bincount(b, minlength=n_bins).astype(float)
    mu = np.bincount(b, weights=x, minlength=n_bins) / np.maximum(n_b, 1)
    infl = (x - mu[b]) / n_b[b]  # influence of each cell on its bin's mean
    _, inv = np.unique(batch, return_inverse=True)
    per_bin = np.zeros((inv.max() + 1, n_bins))
    np.add.at(per_bin, (inv, b), infl)
    se_bins = np.sqrt((per_bin**2).sum(axis=0))
    have = n_b > 0
    se_const = float(np.sqrt((per_bin[:, have].sum(axis=1) ** 2).sum()) / have.sum())
    return se_bins, se_const
