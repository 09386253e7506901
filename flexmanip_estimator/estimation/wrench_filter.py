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
    """Six independent adaptive constant-velocity Kalman filters.

    In Python floats: six channels are too few for numpy's per-call cost to pay.
    """

    def __init__(self, *, nis_alpha: float = 0.01, gain: float = 0.05) -> None:
        self.nis_alpha = float(nis_alpha)
        self.gain = float(gain)
        self._qmin = (_Q0 * 1e-8).tolist()
        self._qmax = (_Q0 * 10.0).tolist()
        self.reset()

    def reset(self) -> None:
        """Back to the priors (after a gap or a time reset)."""
        self._noise = NoiseTracker(6, _VAR0, alpha=0.002)
        self.x, self.v = [0.0] * 6, [0.0] * 6
        self.p00, self.p01, self.p11 = [0.0] * 6, [0.0] * 6, [0.0] * 6
        self.q = _Q0.tolist()
        self.c0, self.c1, self.e_prev = [1.0] * 6, [0.0] * 6, [0.0] * 6
        self.t_ns: int | None = None

    @property
    def noise_sigma(self) -> np.ndarray:
        """Measured white-noise σ of each channel (N, N m)."""
        return np.sqrt(self._noise.var)

    def update_floats(self, t_ns: int, z: list[float]) -> list[float]:
        """Add the raw sample ``z`` (6 floats) at ``t_ns``; returns the filtered wrench (6 floats)."""
        r = self._noise.update(t_ns, z)
        if self.t_ns is None or t_ns <= self.t_ns or (t_ns - self.t_ns) > 50_000_000:
            self.x = list(z)
            self.v = [0.0] * 6
            self.p00 = list(r)
            self.p01 = [0.0] * 6
            self.p11 = [qi * 0.05 for qi in self.q]  # rate unknown: as if 50 ms of process noise
            self.t_ns = t_ns
            return list(self.x)
        dt = (t_ns - self.t_ns) * 1e-9
        self.t_ns = t_ns
        dt3 = dt**3
        al, gain = self.nis_alpha, self.gain
        X, Vv, P00, P01, P11, Q = self.x, self.v, self.p00, self.p01, self.p11, self.q
        C0, C1, E, qmin, qmax = self.c0, self.c1, self.e_prev, self._qmin, self._qmax
        for i in range(6):
            q = Q[i]
            # predict
            x = X[i] + dt * Vv[i]
            p01_, p11_ = P01[i], P11[i]
            p00 = P00[i] + dt * (2.0 * p01_ + dt * p11_) + q * dt3 / 3.0
            p01 = p01_ + dt * p11_ + q * dt * dt / 2.0
            p11 = p11_ + q * dt
            # update
            s = p00 + r[i]
            nu = z[i] - x
            k0, k1 = p00 / s, p01 / s
            X[i] = x + k0 * nu
            Vv[i] = Vv[i] + k1 * nu
            P00[i] = (1.0 - k0) * p00
            P01[i] = (1.0 - k0) * p01
            P11[i] = p11 - k1 * p01
            # whiteness of the innovations tunes q: an optimal filter's are white; one too fast for the signal
            # (q too large) has negatively correlated innovations, one too slow positively (Mehra 1970)
            e = nu / math.sqrt(s)
            C0[i] += al * (e * e - C0[i])
            C1[i] += al * (e * E[i] - C1[i])
            E[i] = e
            rho = C1[i] / max(C0[i], 1e-12)
            Q[i] = min(max(q * math.exp(gain * rho), qmin[i]), qmax[i])
        return list(X)

    def bandwidth_hz(self, dt: float = 1e-3) -> np.ndarray:
        """Steady-state bandwidth per channel (Hz), ≈ (q / (σ² Δt))^(1/4) / 2π, for diagnostics."""
        return (np.array(self.q) / np.maximum(np.array(self._noise.var) * dt, 1e-30)) ** 0.25 / (2.0 * math.pi)
