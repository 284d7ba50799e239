"""SPRT track management arithmetic (spec §6.4).

Hypotheses H0 "all observations of the track are false" and H1 "all are true"; each track keeps
the log-likelihood ratio LLR (its *belief*). Pure functions over arrays so that the TFM updates
all tracks of a cycle at once.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from lbl.config import SprtConfig, SprtParams
from lbl.frames import FloatArray


@dataclass(frozen=True)
class SprtThresholds:
    """A (confirm), B (delete) and the LLR cap.

    >>> t = SprtThresholds.from_config(SprtConfig())
    >>> round(t.confirm, 3), round(t.delete, 3), round(t.cap, 3)
    (4.595, -4.595, 9.19)
    """

    confirm: float
    delete: float
    cap: float

    @classmethod
    def from_config(cls, cfg: SprtConfig) -> SprtThresholds:
        """Thresholds from α, β and the cap factor."""
        return cls(cfg.threshold_a, cfg.threshold_b, cfg.llr_max)


def initial_llr(params: SprtParams, cfg: SprtConfig) -> float:
    """ln L0 with L0 = β_NT / β_FA of the creating sensor and kind (or L0 = 1).

    >>> round(initial_llr(SprtParams(p_d=0.73, beta_nt=0.698, beta_fa=0.254), SprtConfig()), 4)
    1.0109
    """
    return math.log(params.beta_nt / params.beta_fa) if cfg.l0_from_rates else 0.0


def likelihood_g(r: ArrayLike, gamma: float) -> FloatArray:
    """The dimensionless measurement likelihood g = (γ/2)·exp(−r²/2) (spec §6.4 deviation).

    Args:
        r: normalised residuals (Mahalanobis distance, DQVS, or d_PL/σ_lat), any shape.
        gamma: the squared gate γ = χ²₂⁻¹(P_G).
    """
    rr = np.asarray(r, dtype=np.float64)
    return np.asarray(0.5 * gamma * np.exp(-0.5 * rr * rr), dtype=np.float64)


def hit_increment(r: ArrayLike, p_d: ArrayLike, beta_fa: ArrayLike, gamma: float) -> FloatArray:
    """LLR increment of an associated track: ln(P_D · g(r) / β_FA).

    >>> round(float(hit_increment(0.0, 0.73, 0.254, 9.21)), 4)
    2.5829
    """
    rr = np.asarray(r, dtype=np.float64)
    pd, bfa = np.asarray(p_d, dtype=np.float64), np.asarray(beta_fa, dtype=np.float64)
    return np.asarray(
        np.log(pd) + np.log(0.5 * gamma) - 0.5 * rr * rr - np.log(bfa), dtype=np.float64
    )


def miss_increment(p_d: ArrayLike, p_g: ArrayLike) -> FloatArray:
    """LLR increment of a track in the FOV that was not associated: ln(1 − P_D · P_G).

    >>> round(float(miss_increment(0.73, 0.99)), 4)
    -1.2827
    """
    pd, pg = np.asarray(p_d, dtype=np.float64), np.asarray(p_g, dtype=np.float64)
    return np.asarray(np.log1p(-np.minimum(pd * pg, 1.0 - 1e-12)), dtype=np.float64)


def rate_at(
    values: tuple[float, ...], edges: tuple[float, ...], constant: float, x: ArrayLike
) -> FloatArray:
    """A distance-dependent SPRT rate at distances ``x`` from the sensor (spec §10 beyond).

    Per-bin values with bin ``edges`` (Euclidean distance from the sensor's mounting point,
    metres), linear between the bin centres; outside them the nearest bin's value; with no
    bins the constant.
    """
    xx = np.asarray(x, dtype=np.float64)
    if not values:
        return np.full(xx.shape, constant)
    centres = 0.5 * (np.asarray(edges[:-1]) + np.asarray(edges[1:]))
    return np.asarray(np.interp(xx, centres, np.asarray(values)), dtype=np.float64)


def probability(llr: ArrayLike) -> FloatArray:
    """P_T = e^LLR / (1 + e^LLR), the probability that a track is real."""
    return np.asarray(1.0 / (1.0 + np.exp(-np.asarray(llr, dtype=np.float64))), dtype=np.float64)
