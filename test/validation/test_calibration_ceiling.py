"""The calibration ceiling (validation/calibration_ceiling.py): its surrogates keep the error's correlation, and a
perfect σ's pass probability falls as the errors' correlation time grows (no replay here)."""

from __future__ import annotations

import numpy as np
from scipy.signal import lfilter

from flexmanip_estimator.validation import calibration_ceiling as cc


def _ar1(rng: np.random.Generator, n: int, tau: float) -> np.ndarray:
    """Unit-variance AR(1) noise of correlation time ``tau`` samples."""
    a = np.exp(-1.0 / tau)
    x = lfilter([np.sqrt(1 - a * a)], [1.0, -a], rng.normal(size=n + 20 * int(tau)))
    return x[20 * int(tau):]


def test_surrogates_keep_the_autocorrelation_and_are_unit_normal():
    rng = np.random.default_rng(4)
    z = 0.3 + 2.0 * _ar1(rng, 20000, 25.0)
    s = cc.surrogates(z, 20, rng)
    assert s.shape == (20, z.size)
    assert np.allclose(s.mean(axis=1), 0.0, atol=1e-12) and np.allclose(s.std(axis=1), 1.0, rtol=1e-12)
    lag = [np.mean(x[:-10] * x[10:]) for x in s]
    assert abs(np.mean(lag) - np.exp(-10 / 25.0)) < 0.05          # ρ(10) of the AR(1): 0.67
    assert abs(np.mean(np.abs(s) <= 2.0) - 0.9545) < 0.01          # Gaussian: 95.4 % inside 2σ
    assert 15 < cc.integrated_time(z) < 80                         # 2τ - 1 = 49 for an AR(1)
    assert cc.integrated_time(rng.normal(size=20000)) < 1.5


def test_a_perfect_sigma_passes_white_errors_and_misses_correlated_ones():
    """Errors exactly N(0, σ²): white ones pass every check; with a 200-estimate correlation time the 1000-estimate
    warm-up window falls outside [0.90, 0.99] often (σ is right, the window holds ~3 independent errors)."""
    rng = np.random.default_rng(5)
    n = 20000
    sigma = 0.005 * (1.0 + np.sin(np.arange(n) / 3000.0) ** 2)
    warm = np.zeros(n, dtype=bool)
    warm[:1000] = True
    white = cc.ceiling_axis(sigma * rng.normal(size=n), sigma, {"warmup": warm}, 200, rng)
    slow = cc.ceiling_axis(sigma * _ar1(rng, n, 200.0), sigma, {"warmup": warm}, 200, rng)
    assert white["checks"] == 6 and white["perfect_all"] > 0.95
    assert slow["perfect_pass"]["warmup"] < 0.6 < white["perfect_pass"]["warmup"]
    assert slow["perfect_all"] < 0.5


def test_summary_counts_checks_axes_and_recordings():
    ax = {"checks": 2, "real_pass": {"coverage": True, "warmup": False}, "perfect_pass": {"coverage": 1.0,
                                                                                        "warmup": 0.5},
          "perfect_all": 0.5, "real_all": False}
    recs = [{"name": "a", "set": "dev", "axes": {"x": ax, "y": ax, "z": ax}, "perfect_all": 0.125, "real_all": False},
            {"name": "b", "set": "dev", "error": "no truth in the bag"}]
    s = cc.summary(recs)["dev"]
    assert s["checks"] == 6 and s["real_checks"] == 3 and s["perfect_checks"] == 4.5
    assert s["axes"] == 3 and s["perfect_axes"] == 1.5 and s["perfect_recordings"] == 0.125
    assert s["perfect_every_recording"] == 0.125 and s["recordings"] == 1
