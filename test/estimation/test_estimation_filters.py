"""The Kalman tracking differentiator (baselines/fit/filters.py): lag and noise gain vs its design.

Design (continuous-time steady state, ζ = 1/√2, ω_n = 2π f_c): rate = s ω_n²/(s² + 2ζω_n s + ω_n²) y,
group delay √2/(2π f_c) at low frequency, less half a sample for the discrete update
(Δt/2: the estimate at t_k already uses y_k); rate noise σ √(Δt ω_n³ / (4ζ)).
Measured at 240 Hz (asserted below): f_c = 15 Hz -> rate lag 13.1 ms (design 15.0 − 2.1), rate noise 35.0 σ
(design 35.1 σ), position noise 0.59 σ; f_c = 10 Hz -> 20.6 ms, 19.0 σ.

The constant-acceleration variant (AccelTrackingFilter, the estimator's default for (ȧ, ḃ)) is a
type-3 loop: no rate lag for ramps and parabolas; at 1 Hz and f_c = 15 Hz: rate lag 0.1 ms,
gain +0.7 %, rate noise 66.8 σ (10 Hz: 0.4 ms, +1.8 %, 37.1 σ).
"""

import math

import numpy as np
import pytest

from flexmanip_estimator.baselines.fit.filters import AccelTrackingFilter, TrackingFilter

FS = 240.0
DT = 1.0 / FS


def _run(f, t, y):
    out = [f.update(round(ti * 1e9), np.atleast_1d(yi)) for ti, yi in zip(t, y, strict=True)]
    return np.array([o[0][0] for o in out]), np.array([o[1][0] for o in out])


def _sine_fit(f, w: float):
    """Feed sin(w t) for 12 s; least-squares [cos, sin] coefficients of the rate and of the position after 3 s."""
    t = np.arange(int(12 * FS)) * DT
    pos, rate = _run(f, t, np.sin(w * t))
    m = t > 3
    X = np.c_[np.cos(w * t[m]), np.sin(w * t[m])]
    return np.linalg.lstsq(X, rate[m], rcond=None)[0], np.linalg.lstsq(X, pos[m], rcond=None)[0]


@pytest.mark.parametrize("fc", [10.0, 15.0])
def test_sinusoid_lag_and_gain(fc):
    w = 2 * math.pi * 1.0
    c, cp = _sine_fit(TrackingFilter(1, fc), w)
    lag = math.atan2(c[1], c[0]) / w
    design = math.sqrt(2) / (2 * math.pi * fc) - DT / 2
    assert lag == pytest.approx(design, abs=0.6e-3)
    assert math.hypot(*c) / w == pytest.approx(1.0, abs=2e-3)
    # the position output has (almost) no lag at low frequency (type-2 loop)
    assert abs(math.atan2(cp[0], cp[1]) / w) < 0.5e-3


def test_ramp_tracked_without_lag():
    t = np.arange(int(3 * FS)) * DT
    pos, rate = _run(TrackingFilter(1, 15.0), t, 0.2 * t + 0.01)
    np.testing.assert_allclose(rate[-100:], 0.2, atol=1e-9)
    np.testing.assert_allclose(pos[-100:], 0.2 * t[-100:] + 0.01, atol=1e-9)


@pytest.mark.parametrize("fc", [10.0, 15.0])
def test_noise_gain(fc):
    n = int(40 * FS)
    t = np.arange(n) * DT
    pos, rate = _run(TrackingFilter(1, fc), t, np.random.default_rng(3).normal(0.0, 1.0, n))
    wn, z = 2 * math.pi * fc, 1 / math.sqrt(2)
    design = math.sqrt(DT * wn**3 / (4 * z))
    assert np.std(rate[int(FS):]) == pytest.approx(design, rel=0.06)
    assert np.std(pos[int(FS):]) < 0.7


def test_irregular_and_missing_samples():
    rng = np.random.default_rng(4)
    t = np.cumsum(rng.uniform(0.5, 1.5, 2000) * DT)
    t = np.delete(t, np.arange(100, 2000, 37))  # dropouts
    _pos, rate = _run(TrackingFilter(1, 15.0), t, 0.3 * t)
    np.testing.assert_allclose(rate[200:], 0.3, atol=1e-7)


def test_multichannel_and_reset():
    f = TrackingFilter(2, 15.0)
    assert not f.initialised
    f.update(0, np.array([1.0, 2.0]))
    _y, v = f.update(round(DT * 1e9), np.array([1.1, 1.9]))
    assert f.initialised
    np.testing.assert_allclose(v, [0.1 / DT, -0.1 / DT])
    f.reset()
    assert not f.initialised
    with pytest.raises(ValueError):
        TrackingFilter(1, 0.0)


@pytest.mark.parametrize(("fc", "lag_max", "noise"), [(10.0, 0.6e-3, 37.1), (15.0, 0.3e-3, 66.8)])
def test_accel_filter_lag_and_noise(fc, lag_max, noise):
    w = 2 * math.pi * 1.0
    c, _ = _sine_fit(AccelTrackingFilter(1, fc), w)
    assert abs(math.atan2(c[1], c[0]) / w) < lag_max
    assert math.hypot(*c) / w == pytest.approx(1.0, abs=0.02)
    n = int(40 * FS)
    tn = np.arange(n) * DT
    _, rn = _run(AccelTrackingFilter(1, fc), tn, np.random.default_rng(5).normal(0.0, 1.0, n))
    assert np.std(rn[int(FS):]) == pytest.approx(noise, rel=0.06)


def test_accel_filter_parabola_exact_and_gaps():
    rng = np.random.default_rng(6)
    t = np.cumsum(rng.uniform(0.5, 1.5, 1500) * DT)
    t = np.delete(t, np.arange(100, 1500, 41))
    pos, rate = _run(AccelTrackingFilter(1, 15.0), t, 0.01 + 0.3 * t - 0.4 * t**2)
    np.testing.assert_allclose(rate[300:], 0.3 - 0.8 * t[300:], atol=1e-7)
    np.testing.assert_allclose(pos[300:], 0.01 + 0.3 * t[300:] - 0.4 * t[300:] ** 2, atol=1e-9)


def test_noise_estimator_recovers_white_noise_on_smooth_motion():
    from flexmanip_estimator.baselines.fit.filters import NoiseEstimator

    rng = np.random.default_rng(3)
    dt = 1.0 / 240.0
    for sigma in (2e-4, 1.2e-3):
        ne = NoiseEstimator(2, (4e-4) ** 2, alpha=0.01)
        for k in range(4000):
            t = k * dt
            y = np.array([0.05 * np.sin(2 * np.pi * 1.5 * t), 0.03 * np.cos(2 * np.pi * 0.7 * t)])
            var = ne.update(round(t * 1e9), y + rng.normal(0.0, sigma, 2))
        assert abs(np.sqrt(var) / sigma - 1.0) < 0.15, (sigma, np.sqrt(var))


def test_adaptive_bandwidth_follows_noise_like_a_kalman_filter():
    """Fixed process noise: 9x the variance at half the rate is the loop of 15 Hz / 18^(1/6) = 9.3 Hz."""
    from flexmanip_estimator.baselines.fit.filters import AccelTrackingFilter

    rng = np.random.default_rng(5)
    adapted = AccelTrackingFilter(1, 15.0, dt_nominal=1.0 / 240.0)
    adapted.set_noise_var(9.0)
    fixed = AccelTrackingFilter(1, 15.0 / 18.0 ** (1.0 / 6.0))
    dt = 1.0 / 120.0
    for k in range(600):
        t = k * dt
        z = np.array([np.sin(2 * np.pi * 2.0 * t) + rng.normal(0.0, 0.01)])
        a = adapted.update(round(t * 1e9), z)
        b = fixed.update(round(t * 1e9), z)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-9)
    # and with the nominal noise at the nominal rate it is the 15 Hz loop
    nominal = AccelTrackingFilter(1, 15.0, dt_nominal=1.0 / 240.0)
    plain = AccelTrackingFilter(1, 15.0)
    for k in range(600):
        t = k / 240.0
        z = np.array([np.sin(2 * np.pi * 2.0 * t)])
        a, b = nominal.update(round(t * 1e9), z), plain.update(round(t * 1e9), z)
    np.testing.assert_allclose(a[1], b[1], rtol=1e-9)
