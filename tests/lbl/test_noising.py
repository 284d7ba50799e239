"""Reference-pose noising (spec §12)."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from lbl.frames import rotation, se2_relative, wrap_angle
from lbl.landmarks import Kind
from lbl.noising import NoiseParams, noise_drive, noise_poses, smoothstep
from tests.lbl import tfm_scenarios as sc


def _circle(n: int) -> np.ndarray:
    a = np.linspace(0, 2 * np.pi, n)
    return np.column_stack([100 * np.cos(a), 100 * np.sin(a), wrap_angle(a + np.pi / 2)])


def _offsets_vrf(ref: np.ndarray, noised: np.ndarray) -> np.ndarray:
    """Per-sample offsets of noised poses in the reference vehicle frame."""
    d = np.einsum("nji,nj->ni", rotation(ref[:, 2]), noised[:, :2] - ref[:, :2])
    return np.column_stack([d, wrap_angle(noised[:, 2] - ref[:, 2])])


def test_sigma_per_axis_and_piecewise_constancy() -> None:
    ref = _circle(200_000)
    p = NoiseParams(sigma_long_m=0.5, sigma_lat_m=1.0, sigma_heading_deg=2.0, interval=50)
    out = noise_poses(ref, p, np.random.default_rng(3))
    off = _offsets_vrf(ref, out.absolute)
    blocks = off.reshape(-1, 50, 3)
    assert np.allclose(blocks, blocks[:, :1, :], atol=1e-9)  # constant within every interval
    draws = blocks[:, 0, :]
    assert not np.allclose(draws[1:], draws[:-1])  # and new at every border
    n = draws.shape[0]
    for axis, sigma in enumerate([0.5, 1.0, np.radians(2.0)]):
        s = draws[:, axis].std(ddof=1)
        lo, hi = stats.chi2.ppf([0.0005, 0.9995], n - 1)
        assert sigma**2 * lo / (n - 1) < s**2 < sigma**2 * hi / (n - 1)


def test_relative_signal_is_smooth_and_reaches_the_draws() -> None:
    ref = _circle(20_000)
    p = NoiseParams(interval=1000)
    out = noise_poses(ref, p, np.random.default_rng(1))
    rel = _offsets_vrf(ref, out.relative)
    # at the end of interval k the relative offset equals the absolute offset of interval k
    assert np.allclose(rel[1999], out.offsets[1], atol=1e-3)
    # no jumps: the per-sample change is bounded by the smoothstep's slope 1.5·Δ/I
    step = np.abs(np.diff(rel, axis=0))
    bound = 1.5 * np.abs(np.diff(out.offsets, axis=0)).max(axis=0) / 1000 + 1e-6
    assert (step <= bound * 1.01).all()
    # the absolute signal does jump
    assert np.abs(np.diff(_offsets_vrf(ref, out.absolute), axis=0)).max() > 0.05


def test_smoothstep_and_seeds() -> None:
    g = np.linspace(0, 1, 11)
    s = smoothstep(g)
    assert s[0] == 0 and s[-1] == 1 and np.all(np.diff(s) > 0)
    ref = _circle(5000)
    a = noise_poses(ref, NoiseParams(interval=100), np.random.default_rng(5))
    b = noise_poses(ref, NoiseParams(interval=100), np.random.default_rng(5))
    c = noise_poses(ref, NoiseParams(interval=100), np.random.default_rng(6))
    assert np.array_equal(a.absolute, b.absolute) and not np.array_equal(a.absolute, c.absolute)


def test_noise_drive_replaces_gnss_and_egomotion() -> None:
    cfg = sc.config(sc.sensor("lidar", [Kind.PO]))
    drive = sc.Scenario([], duration=30.0).drive(cfg)
    assert drive.reference is not None
    out = noise_drive(drive, NoiseParams(interval=500), np.random.default_rng(0), frame=sc.FRAME)
    assert out.reference is drive.reference and out.detections is drive.detections
    assert len(out.gnss) == pytest.approx(len(drive.reference) / 10, abs=2)
    assert np.array_equal(out.egomotion.t_ns, drive.reference.t_ns)
    # ego-motion starts at the OCCS origin and has the reference's length within the noise
    assert np.allclose(out.egomotion.pose_occs[0], 0.0)
    travelled = np.hypot(*np.diff(out.egomotion.pose_occs[:, :2], axis=0).T).sum()
    assert travelled == pytest.approx(300.0, rel=0.05)
    rel = se2_relative(out.egomotion.pose_occs[0], out.egomotion.pose_occs[-1])
    assert np.isfinite(rel).all()
    assert out.extra["noising"]["interval"] == 500  # type: ignore[index]
