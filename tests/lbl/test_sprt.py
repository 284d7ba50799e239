"""SPRT arithmetic against hand values (spec §6.4, §15)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from lbl.config import AssociationConfig, SprtConfig, SprtParams
from lbl.sprt import (
    SprtThresholds,
    hit_increment,
    initial_llr,
    likelihood_g,
    miss_increment,
    probability,
    rate_at,
)


def test_thresholds_default() -> None:
    t = SprtThresholds.from_config(SprtConfig())
    assert t.confirm == pytest.approx(math.log(0.99 / 0.01))  # A ≈ 4.595
    assert t.delete == pytest.approx(math.log(0.01 / 0.99))  # B ≈ −4.595
    assert t.cap == pytest.approx(2 * t.confirm)
    t2 = SprtThresholds.from_config(SprtConfig(alpha=0.05, beta=0.2))
    assert t2.confirm == pytest.approx(math.log(0.8 / 0.05))
    assert t2.delete == pytest.approx(math.log(0.2 / 0.95))


def test_gamma_is_the_chi2_quantile() -> None:
    assert AssociationConfig().gamma == pytest.approx(9.2103, abs=1e-4)
    assert AssociationConfig(p_g=0.9).gamma == pytest.approx(-2 * math.log(0.1))


def test_initial_llr() -> None:
    p = SprtParams(p_d=0.73, beta_nt=0.698, beta_fa=0.254)  # lidar DL, Table 5.1
    assert initial_llr(p, SprtConfig()) == pytest.approx(math.log(0.698 / 0.254))
    assert initial_llr(p, SprtConfig(l0_from_rates=False)) == 0.0


def test_hit_and_miss_increments() -> None:
    gamma = AssociationConfig().gamma
    # a perfect hit: ln(P_D · γ/2 / β_FA)
    assert float(hit_increment(0.0, 0.73, 0.254, gamma)) == pytest.approx(
        math.log(0.73 * gamma / 2 / 0.254)
    )
    # at r = 2 the Gaussian factor e^(−2) enters
    assert float(hit_increment(2.0, 0.73, 0.254, gamma)) == pytest.approx(
        math.log(0.73 * gamma / 2 * math.exp(-2.0) / 0.254)
    )
    assert float(likelihood_g(0.0, gamma)) == pytest.approx(gamma / 2)
    assert float(miss_increment(0.73, 0.99)) == pytest.approx(math.log(1 - 0.73 * 0.99))
    # a perfect detector cannot produce −inf
    assert np.isfinite(miss_increment(1.0, 1.0))


def test_probability_and_rates() -> None:
    assert float(probability(0.0)) == 0.5
    assert float(probability(math.log(3.0))) == pytest.approx(0.75)
    edges = (0.0, 10.0, 20.0)
    assert rate_at((), edges, 0.7, [5.0]).tolist() == [0.7]
    assert rate_at((0.9, 0.5), edges, 0.7, [5.0, 15.0, 10.0]).tolist() == pytest.approx(
        [0.9, 0.5, 0.7]
    )
