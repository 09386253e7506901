"""Causal constant-velocity Kalman tracking filter (differentiator and low-pass).

Used for the modal rates (ȧ, ḃ) of eq. (6) (here in the Cartesian pair
ab = (q cos α, q sin α)) from the fitted (a, b), and as the optional low-pass
of the mocap twist (V_o, ω of eq. 1).

Design. Each channel is a constant-velocity model x = (y, ẏ) driven by white
acceleration of spectral density Q, observed as y + noise of variance σ² at
every sample. Its (continuous-time) steady state is the second-order tracking
loop

    ŷ/y = (2ζω_n s + ω_n²) / (s² + 2ζω_n s + ω_n²),    ẏ̂/y = s ω_n² / (s² + 2ζω_n s + ω_n²),

with ζ = 1/√2 and ω_n = (Q / (σ² Δt))^(1/4). The filter is parametrised by
``cutoff_hz`` = ω_n / 2π, so Q = ω_n⁴ σ² Δt_ref (Δt_ref: running mean sample
interval; σ = 1 in normalised units since only Q/σ² matters). Hence

* position output: no lag for ramps (type-2 loop), noise gain ≈ √(Δt ω_n (1+4ζ²)/(4ζ));
* rate output: a second-order (Butterworth) low-pass differentiator with group
  delay 2ζ/ω_n = √2/(2π f_c) at low frequency (15 ms at 15 Hz) and noise
  σ_ẏ ≈ σ √(Δt ω_n³/(4ζ)).

Being a Kalman filter it handles irregular Δt and missing samples (predict only)
exactly. Measured numbers are asserted in ``test/estimation/test_estimation_filters.py``.
"""

from __future__ import annotations

import math

import numpy as np


class TrackingFilter:
    """Constant-velocity Kalman filter over ``k`` channels sharing one time base.

    ``cutoff_hz`` > 0 sets ω_n = 2π f_c (see the module docstring). ``update``
    returns (filtered value (k,), rate (k,)).
    """

    def __init__(self, k: int, cutoff_hz: float) -> None:
        if not cutoff_hz > 0.0:
            raise ValueError("cutoff_hz must be > 0")
        self.k = int(k)
        self.cutoff_hz = float(cutoff_hz)
        self._wn4 = (2.0 * math.pi * self.cutoff_hz) ** 4
        self.reset()

    def reset(self) -> None:
        """Forget the state (next sample re-initialises)."""
        self.y = np.zeros(self.k)
        self.v = np.zeros(self.k)
        self._p00 = self._p01 = self._p11 = 0.0
        self._t_ns: int | None = None
        self._n = 0
        self._dt_ref = 0.0

    @property
    def initialised(self) -> bool:
        """True once two samples have been seen (the rate is meaningful)."""
        return self._n >= 2

    def update(self, t_ns: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fuse measurement ``z`` (k,) taken at ``t_ns`` (strictly after the previous one)."""
        z = np.asarray(z, dtype=float)
        if self._t_ns is None:
            self.y = z.copy()
            self.v = np.zeros(self.k)
            self._p00, self._p01, self._p11 = 1.0, 0.0, 1e12
            self._t_ns = t_ns
            self._n = 1
            return self.y.copy(), self.v.copy()
        dt = (t_ns - self._t_ns) * 1e-9
        if dt <= 0.0:
            return self.y.copy(), self.v.copy()
        if self._n == 1:
            # two-point initialisation: exact finite difference, its covariance (σ = 1)
            self.v = (z - self.y) / dt
            self.y = z.copy()
            self._p00, self._p01, self._p11 = 1.0, 1.0 / dt, 2.0 / (dt * dt)
            self._dt_ref = dt
            self._t_ns = t_ns
            self._n = 2
            return self.y.copy(), self.v.copy()
        # running mean interval (robust to a long gap: clamp its weight)
        self._dt_ref += 0.05 * (min(dt, 4.0 * self._dt_ref) - self._dt_ref)
        q = self._wn4 * self._dt_ref
        # predict
        y = self.y + dt * self.v
        p00 = self._p00 + 2.0 * dt * self._p01 + dt * dt * self._p11 + q * dt**3 / 3.0
        p01 = self._p01 + dt * self._p11 + q * dt * dt / 2.0
        p11 = self._p11 + q * dt
        # update (σ = 1)
        s = p00 + 1.0
        k0 = p00 / s
        k1 = p01 / s
        innov = z - y
        self.y = y + k0 * innov
        self.v = self.v + k1 * innov
        self._p00 = (1.0 - k0) * p00
        self._p01 = (1.0 - k0) * p01
        self._p11 = p11 - k1 * p01
        self._t_ns = t_ns
        self._n += 1
        return self.y.copy(), self.v.copy()


class AccelTrackingFilter:
    """Constant-acceleration Kalman filter over ``k`` channels (white jerk, third-order tracking loop).

    Steady state: a third-order (Butterworth) loop with ω_n = (Q / (σ² Δt))^(1/6) = 2π f_c.
    Its rate output has no lag for ramps and parabolas (type-3 loop), at the price of more
    noise than :class:`TrackingFilter` at the same f_c (measured in test_estimation_filters.py).
    ``update`` returns (filtered value (k,), rate (k,)).
    """

    def __init__(self, k: int, cutoff_hz: float, dt_nominal: float | None = None) -> None:
        if not cutoff_hz > 0.0:
            raise ValueError("cutoff_hz must be > 0")
        self.k = int(k)
        self.cutoff_hz = float(cutoff_hz)
        self._wn6 = (2.0 * math.pi * self.cutoff_hz) ** 6
        # dt_nominal given: the process noise (the motion's jerk spectrum) is fixed at the value that
        # gives cutoff_hz at that sample interval and unit noise; the bandwidth then follows the data
        # as (var·Δt)^(-1/6), as a Kalman filter's should (see set_noise_var).
        self._dt_nominal = dt_nominal
        self.noise_var = 1.0
        self.reset()

    def set_noise_var(self, var_ratio: float) -> None:
        """Measurement variance relative to the one cutoff_hz was set for (only with dt_nominal)."""
        self.noise_var = max(float(var_ratio), 1e-6)

    def reset(self) -> None:
        """Forget the state (next samples re-initialise)."""
        self.x = np.zeros((3, self.k))
        self.P = np.zeros((3, 3))
        self._t_ns: int | None = None
        self._n = 0
        self._dt_ref = 0.0
        self._hist: list[tuple[float, np.ndarray]] = []

    @property
    def initialised(self) -> bool:
        """True once three samples have been seen."""
        return self._n >= 3

    def update(self, t_ns: int, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Fuse measurement ``z`` (k,) taken at ``t_ns`` (strictly after the previous one)."""
        z = np.asarray(z, dtype=float)
        if self._t_ns is not None and t_ns <= self._t_ns:
            return self.x[0].copy(), self.x[1].copy()
        if self._n < 3:
            # exact polynomial through the first samples; covariance of that fit (σ = 1)
            t = 0.0 if self._t_ns is None else self._hist[-1][0] + (t_ns - self._t_ns) * 1e-9
            self._hist.append((t, z.copy()))
            self._n += 1
            if self._t_ns is not None:
                dt = (t_ns - self._t_ns) * 1e-9
                self._dt_ref = dt if self._dt_ref == 0.0 else 0.5 * (self._dt_ref + dt)
            self._t_ns = t_ns
            ts = np.array([h[0] for h in self._hist]) - t
            Z = np.array([h[1] for h in self._hist])
            if self._n == 1:
                self.x[0] = z
                self.x[1:] = 0.0
            elif self._n == 2:
                self.x[0] = z
                self.x[1] = (Z[1] - Z[0]) / (ts[1] - ts[0])
                self.x[2] = 0.0
            else:
                A = np.stack((np.ones(3), ts, 0.5 * ts**2), axis=1)  # y(τ) = y + v τ + a τ²/2 at τ = t_i - t
                Ai = np.linalg.inv(A)
                self.x = Ai @ Z
                self.P = Ai @ Ai.T
                self._hist = []
            return self.x[0].copy(), self.x[1].copy()
        dt = (t_ns - self._t_ns) * 1e-9
        self._dt_ref += 0.05 * (min(dt, 4.0 * self._dt_ref) - self._dt_ref)
        if self._dt_nominal is None:
            q = self._wn6 * self._dt_ref
        else:
            q = self._wn6 * self._dt_nominal / self.noise_var
        F = np.array(((1.0, dt, 0.5 * dt * dt), (0.0, 1.0, dt), (0.0, 0.0, 1.0)))
        d2, d3, d4, d5 = dt * dt, dt**3, dt**4, dt**5
        Q = q * np.array(((d5 / 20, d4 / 8, d3 / 6), (d4 / 8, d3 / 3, d2 / 2), (d3 / 6, d2 / 2, dt)))
        x = F @ self.x
        P = F @ self.P @ F.T + Q
        s = P[0, 0] + 1.0
        K = P[:, 0] / s
        x = x + np.outer(K, z - x[0])
        IKH = np.eye(3)
        IKH[:, 0] -= K
        self.P = IKH @ P @ IKH.T + np.outer(K, K)  # Joseph form (σ = 1)
        self.x = x
        self._t_ns = t_ns
        self._n += 1
        return self.x[0].copy(), self.x[1].copy()


class NoiseEstimator:
    """Running estimate of the white measurement noise of a smooth k-channel signal.

    The second difference of equally spaced samples, d = y₊ − 2y + y₋, has variance 6σ² from the
    noise and only ÿΔt² from the motion (≈ 10⁻⁵ m for this rig's modes at 240 Hz, far below σ),
    so an exponential average of |d|²/(6k) estimates σ². Unequal spacing (an occlusion gap) skips
    a sample; a single |d|² above 25 × the estimate is clipped so that outliers cannot run away.
    """

    def __init__(self, k: int, var0: float, alpha: float = 0.01) -> None:
        self.k = int(k)
        self.var0 = float(var0)
        self.alpha = float(alpha)
        self.reset()

    def reset(self) -> None:
        """Back to the prior variance."""
        self.var = self.var0
        self._hist: list[tuple[int, np.ndarray]] = []

    def update(self, t_ns: int, y: np.ndarray) -> float:
        """Add sample ``y`` (k,) at ``t_ns``; returns the current variance estimate."""
        h = self._hist
        h.append((t_ns, np.array(y, dtype=float)))
        if len(h) > 3:
            h.pop(0)
        if len(h) == 3:
            dt1, dt2 = h[1][0] - h[0][0], h[2][0] - h[1][0]
            if dt1 > 0 and abs(dt2 - dt1) <= 0.1 * dt1:
                d = h[2][1] - 2.0 * h[1][1] + h[0][1]
                e = float(d @ d) / (6.0 * self.k)
                self.var += self.alpha * (min(e, 25.0 * self.var) - self.var)
        return self.var
