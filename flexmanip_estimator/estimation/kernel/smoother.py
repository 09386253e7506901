"""Causal, self-tuning smoother of the six input F/T channels, compiled (where λ_z is won).

The link cannot stretch, so the handle's axial force reaches λ almost one to one: the F/T sensor's
white noise lands in λ_z unless it is filtered. Each channel gets a constant-velocity Kalman filter
(value and rate), which follows ramps without lag. Its two noise levels are measured, never configured:

* measurement noise σ²: third differences of the raw samples (the ``NT_FT`` tracker of noise.py);
* process noise q (white jerk of the wrench): scaled until the innovations are white (Mehra 1970:
  an optimal filter's innovations are uncorrelated; a filter too fast for the signal has negatively
  correlated ones, one too slow positively). It starts wide open (the output is the raw signal) and
  settles within about 1 s.
"""

from __future__ import annotations

import math

from numba import types

from flexmanip_estimator.estimation.kernel.jit import f8_1, f8_2, i8, i8_1, i8_2, kernel
from flexmanip_estimator.estimation.kernel.layout import (
    F_SM_C0,
    F_SM_C1,
    F_SM_E,
    F_SM_OUT,
    F_SM_P00,
    F_SM_P01,
    F_SM_P11,
    F_SM_Q,
    F_SM_QMAX,
    F_SM_QMIN,
    F_SM_V,
    F_SM_X,
    I_SM_HAS_T,
    I_SM_T,
    NT_FT,
    NT_VAR,
    NT_VAR0,
)
from flexmanip_estimator.estimation.kernel.noise import nt_init, nt_reset, nt_update

Q0 = (1e4, 1e4, 1e4, 1e2, 1e2, 1e2)  # N²/s³, (N m)²/s³: wide open
VAR0 = (0.05**2, 0.05**2, 0.05**2, 2e-3**2, 2e-3**2, 2e-3**2)  # conservative prior noise (N², (N m)²)
NOISE_ALPHA = 0.002
NIS_ALPHA = 0.01
GAIN = 0.05
GAP_NS = 50_000_000  # a longer gap (or a stamp going back) restarts the smoother at the sample


@kernel(types.void(f8_1, i8_1, f8_2, i8_2))
def sm_reset(F, I, NTF, NTI):
    """Back to the priors (start, gap, time reset)."""
    nt_init(NTF, NTI, NT_FT, 6, 1, NOISE_ALPHA, 0.0)
    for i in range(6):
        NTF[NT_FT, NT_VAR0 + i] = VAR0[i]
    nt_reset(NTF, NTI, NT_FT)
    for i in range(6):
        F[F_SM_X + i] = 0.0
        F[F_SM_V + i] = 0.0
        F[F_SM_P00 + i] = 0.0
        F[F_SM_P01 + i] = 0.0
        F[F_SM_P11 + i] = 0.0
        F[F_SM_Q + i] = Q0[i]
        F[F_SM_C0 + i] = 1.0
        F[F_SM_C1 + i] = 0.0
        F[F_SM_E + i] = 0.0
        F[F_SM_QMIN + i] = Q0[i] * 1e-8
        F[F_SM_QMAX + i] = Q0[i] * 10.0
    I[I_SM_HAS_T] = 0
    I[I_SM_T] = 0


@kernel(types.void(f8_1, i8_1, f8_2, i8_2, i8, f8_1))
def sm_update(F, I, NTF, NTI, t, z):
    """Add the raw sample ``z`` (6) at ``t`` (ns); the filtered wrench is written to ``F[F_SM_OUT:+6]``."""
    nt_update(NTF, NTI, NT_FT, t, z, 0)
    if I[I_SM_HAS_T] == 0 or t <= I[I_SM_T] or (t - I[I_SM_T]) > GAP_NS:
        for i in range(6):
            F[F_SM_X + i] = z[i]
            F[F_SM_V + i] = 0.0
            F[F_SM_P00 + i] = NTF[NT_FT, NT_VAR + i]
            F[F_SM_P01 + i] = 0.0
            F[F_SM_P11 + i] = F[F_SM_Q + i] * 0.05  # rate unknown: as if 50 ms of process noise
            F[F_SM_OUT + i] = z[i]
        I[I_SM_HAS_T] = 1
        I[I_SM_T] = t
        return
    dt = (t - I[I_SM_T]) * 1e-9
    I[I_SM_T] = t
    dt3 = dt**3.0
    for i in range(6):
        q = F[F_SM_Q + i]
        r = NTF[NT_FT, NT_VAR + i]
        # predict
        x = F[F_SM_X + i] + dt * F[F_SM_V + i]
        p01_, p11_ = F[F_SM_P01 + i], F[F_SM_P11 + i]
        p00 = F[F_SM_P00 + i] + dt * (2.0 * p01_ + dt * p11_) + q * dt3 / 3.0
        p01 = p01_ + dt * p11_ + q * dt * dt / 2.0
        p11 = p11_ + q * dt
        # update
        s = p00 + r
        nu = z[i] - x
        k0, k1 = p00 / s, p01 / s
        F[F_SM_X + i] = x + k0 * nu
        F[F_SM_V + i] = F[F_SM_V + i] + k1 * nu
        F[F_SM_P00 + i] = (1.0 - k0) * p00
        F[F_SM_P01 + i] = (1.0 - k0) * p01
        F[F_SM_P11 + i] = p11 - k1 * p01
        # innovation whiteness tunes q
        e = nu / math.sqrt(s)
        F[F_SM_C0 + i] += NIS_ALPHA * (e * e - F[F_SM_C0 + i])
        F[F_SM_C1 + i] += NIS_ALPHA * (e * F[F_SM_E + i] - F[F_SM_C1 + i])
        F[F_SM_E + i] = e
        rho = F[F_SM_C1 + i] / max(F[F_SM_C0 + i], 1e-12)
        F[F_SM_Q + i] = min(max(q * math.exp(GAIN * rho), F[F_SM_QMIN + i]), F[F_SM_QMAX + i])
        F[F_SM_OUT + i] = F[F_SM_X + i]
