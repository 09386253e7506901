"""Causal, self-tuning smoother of the input F/T channels (issue 12: where λ_z is won).

The link cannot stretch, so the handle's axial force reaches λ almost one to one: the F/T sensor's
white noise lands in λ_z unless it is filtered. Each of the six channels gets a constant-velocity
Kalman filter (state: value and rate), which follows ramps without lag. Its two noise levels are
measured from the data, never configured:

* measurement noise σ²: third differences of the raw samples (:class:`NoiseTracker`), which see the
  sensor's white noise and almost none of a smooth wrench;
* process noise q (white "jerk" of the wrench): covariance matching, q scaled until the normalised
  innovation squared averages 1. A wrench that changes faster than the filter assumes makes the
  innovations too large and q grows; a quiet one lets it fall. It starts wide open (large q: the
  output is then the raw signal) and settles within ~1 s.
"""

from __future__ import annotations

import math

import numpy as np

from flexmanip_estimator.estimation.state_filter import NoiseTracker

_Q0 = np.array([1e4, 1e4, 1e4, 1e2, 1e2, 1e2])  # N²/s³, (N m)²/s³: wide open
_VAR0 = np.array([0.05**2] * 3 + [2e-3**2] * 3)  # conservative prior noise (N², (N m)²)


class WrenchSmoother:
    """Six independent adaptive constant-velocity Kalman filters (vectorised)."""

    def __init__(self, *, nis_alpha: float = 0.01, gain: float = 0.05) -> None:
        self.nis_alpha = float(nis_alpha)
        self.gain = float(gain)
        self.reset()

    def reset(self) -> None:
        """Back to the priors (after a gap or a time reset)."""
        self._noise = NoiseTracker(6, _VAR0, alpha=0.002)
        self.x = np.zeros(6)
        self.v = np.zeros(6)
        self.p00 = np.zeros(6)
        self.p01 = np.zeros(6)
        self.p11 = np.zeros(6)
        self.q = _Q0.copy()
        self.c0 = np.ones(6)
        self.c1 = np.zeros(6)
        self.e_prev = np.zeros(6)
        self.t_ns: int | None = None

    @property
    def noise_sigma(self) -> np.ndarray:
        """Measured white-noise σ of each channel (N, N m)."""
        return np.sqrt(self._noise.var)

    def update(self, t_ns: int, z: np.ndarray) -> np.ndarray:
        """Add the raw sample ``z`` (6,) at ``t_ns``; returns the filtered wrench (6,)."""
        z = np.asarray(z, dtype=float)
        r = self._noise.update(t_ns, z)
        if self.t_ns is None or t_ns <= self.t_ns or (t_ns - self.t_ns) > 50_000_000:
            self.x = z.copy()
            self.v = np.zeros(6)
            self.p00 = r.copy()
            self.p01 = np.zeros(6)
            self.p11 = self.q * 0.05  # rate unknown: as if 50 ms of process noise
            self.t_ns = t_ns
            return self.x.copy()
        dt = (t_ns - self.t_ns) * 1e-9
        self.t_ns = t_ns
        q = self.q
        # predict
        x = self.x + dt * self.v
        p00 = self.p00 + dt * (2.0 * self.p01 + dt * self.p11) + q * dt**3 / 3.0
        p01 = self.p01 + dt * self.p11 + q * dt * dt / 2.0
        p11 = self.p11 + q * dt
        # update
        s = p00 + r
        nu = z - x
        k0, k1 = p00 / s, p01 / s
        self.x = x + k0 * nu
        self.v = self.v + k1 * nu
        self.p00 = (1.0 - k0) * p00
        self.p01 = (1.0 - k0) * p01
        self.p11 = p11 - k1 * p01
        # whiteness of the innovations tunes q: an optimal filter's are white; one too fast for the signal
        # (q too large) has negatively correlated innovations, one too slow positively (Mehra 1970)
        e = nu / np.sqrt(s)
        self.c0 += self.nis_alpha * (e * e - self.c0)
        self.c1 += self.nis_alpha * (e * self.e_prev - self.c1)
        self.e_prev = e
        rho = self.c1 / np.maximum(self.c0, 1e-12)
        self.q = np.clip(q * np.exp(self.gain * rho), _Q0 * 1e-8, _Q0 * 10.0)
        return self.x.copy()

    def bandwidth_hz(self, dt: float = 1e-3) -> np.ndarray:
        """Steady-state bandwidth per channel (Hz), ≈ (q / (σ² Δt))^(1/4) / 2π, for diagnostics."""
        return (self.q / np.maximum(self._noise.var * dt, 1e-30)) ** 0.25 / (2.0 * math.pi)
