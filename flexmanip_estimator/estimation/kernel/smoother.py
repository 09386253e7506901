"""Causal, self-tuning smoother of the six input F/T channels, compiled (where λ_z is won).

The link cannot stretch, so the handle's axial force reaches λ almost one to one: the F/T sensor's
white noise lands in λ_z unless it is filtered. Each channel gets a constant-velocity Kalman filter
(value and rate), which follows ramps without lag. Its two noise levels are measured, never configured:

* measurement noise σ²: third differences of the raw samples (the ``NT_FT`` tracker of noise.py);
* process noise q (white jerk of the wrench): scaled until the innovations are white (Mehra 1970:
  an optimal filter's innovations are uncorrelated; a filter too fast for the signal has negatively
  correlated ones, one too slow positively). It starts wide open (the output is the raw signal) and
  settles within about 1 s.

The same prediction screens each sample for sensor faults (the F/T fault gate, issue 20; ``CI_FG_ON``).
A channel is *held* (not used: the smoother predicts across it, and the model is driven by the prediction)
when

* its innovation ν = z − (x + Δt·v) exceeds ``k·√s + r·Δt`` (``s`` the innovation variance from the measured
  noise and the filter's own covariance, ``r`` the fastest change a sample may add beyond the prediction:
  ``CF_FG_RATE``), a spike or a glitch; a sample within 5σ of the measured noise is never held (k ≥ 5);
* or the packet is structurally bad: a non-finite channel, a channel at or above the sensor's range, all six
  channels exactly zero (a dropped packet) or an exact repeat of the previous packet (a frozen sensor), both
  only after the sensor showed noise on every channel for 8 packets: a noise-free simulation, whose wrench may
  be exactly zero or constant from its start, is never flagged.

A run of held samples on a channel ends as a fault when a sample is back inside the gate; the run's samples
are counted. A spike run that lasts ``CI_FG_BURST`` (the longest burst rejected) is a real change of the
wrench: the channel restarts at the newest sample, with the rate from the run's first held sample (the
confirmation delay is the burst length). A structural run that long gives no estimate (``R_FT_FAULT``) until
the sensor delivers again: there is nothing to confirm.
"""

from __future__ import annotations

import math

from numba import types

from flexmanip_estimator.estimation.kernel.jit import f8, f8_1, f8_2, i8, i8_1, i8_2, kernel
from flexmanip_estimator.estimation.kernel.layout import (
    CF_FG_K,
    CF_FG_RANGE,
    CF_FG_RATE,
    CI_FG_BURST,
    CI_FG_ON,
    F_FG_RAW,
    F_FG_Z0,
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
    I_FC_LONGEST,
    I_FC_NAN,
    I_FC_REPEAT,
    I_FC_SAT,
    I_FC_SPIKE,
    I_FC_STEPS,
    I_FC_ZERO,
    I_FG_DIFFRUN,
    I_FG_HAS_RAW,
    I_FG_HELD,
    I_FG_RUN_N,
    I_FG_RUN_S,
    I_FG_RUN_T,
    I_FG_STALE,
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
# The smoother's q never falls below what keeps its time constant at TAU_FT (issue 20): a hand or the vehicle's
# thrust changes the wrench within tens of ms, and during a long rest the whiteness test alone drove q of the
# axial channel from ~1e3 to its 1e-4 clamp, so the first second of motion after it lagged (λ_z 0.13 N RMSE).
TAU_FT = 0.02  # s
NOISY_PACKETS = 8  # an exact repeat is a frozen sensor only after this many packets with noise on every channel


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
    for i in range(6):
        I[I_FG_RUN_T + i] = 0
        I[I_FG_RUN_N + i] = 0
        I[I_FG_RUN_S + i] = 0
        F[F_FG_Z0 + i] = 0.0
    I[I_FG_HAS_RAW] = 0
    I[I_FG_DIFFRUN] = 0
    I[I_FG_STALE] = 0
    I[I_FG_HELD] = 0


@kernel(types.void(f8_1, i8, f8, f8, f8))
def sm_start(F, i, z, v, r):
    """Channel ``i`` starts afresh at ``z`` with rate ``v``.

    Its variance is the measured noise ``r``, the rate's as if 50 ms of process noise (the rate is unknown): at a
    start or gap, a confirmed step, the sensor back after a long fault.
    """
    F[F_SM_X + i] = z
    F[F_SM_V + i] = v
    F[F_SM_P00 + i] = r
    F[F_SM_P01 + i] = 0.0
    F[F_SM_P11 + i] = F[F_SM_Q + i] * 0.05
    F[F_SM_OUT + i] = z


@kernel(i8(f8_1, i8_1, f8_1, i8_1, f8_1))
def fg_screen(F, I, CF, CI, raw):
    """The structural checks of a raw packet: the bit mask of its bad channels (the counters by kind)."""
    bad = 0
    zero = True
    same = I[I_FG_HAS_RAW] == 1
    differs = I[I_FG_HAS_RAW] == 1
    for i in range(6):
        v = raw[i]
        if v != 0.0:
            zero = False
        if v != F[F_FG_RAW + i]:
            same = False
        else:
            differs = False
        F[F_FG_RAW + i] = v
    I[I_FG_HAS_RAW] = 1
    nan = False
    sat = False
    for i in range(6):
        if not math.isfinite(raw[i]):
            bad |= 1 << i
            nan = True
        elif abs(raw[i]) >= CF[CF_FG_RANGE + i]:
            bad |= 1 << i
            sat = True
    noisy = I[I_FG_STALE] == 1 or I[I_FG_DIFFRUN] >= NOISY_PACKETS  # a real sensor never repeats or reads 0
    if zero and noisy:
        bad = 63
        I[I_FG_STALE] = 1  # a run of zero packets stays a fault
        I[I_FC_ZERO] += 1
    elif same and noisy:
        bad = 63
        I[I_FG_STALE] = 1
        I[I_FC_REPEAT] += 1
    else:
        I[I_FG_STALE] = 0
        if nan:
            I[I_FC_NAN] += 1
        if sat:
            I[I_FC_SAT] += 1
    I[I_FG_DIFFRUN] = min(I[I_FG_DIFFRUN] + 1, NOISY_PACKETS) if differs else 0
    return bad


@kernel(types.void(i8_1, i8, i8))
def fg_close(I, i, t_end):
    """Channel ``i``'s held run ended as a fault at the last held stamp ``t_end``: count it."""
    if I[I_FG_RUN_S + i] == 0:
        I[I_FC_SPIKE] += I[I_FG_RUN_N + i]
    I[I_FC_LONGEST] = max(I[I_FC_LONGEST], t_end - I[I_FG_RUN_T + i])
    I[I_FG_RUN_T + i] = 0
    I[I_FG_RUN_N + i] = 0
    I[I_FG_RUN_S + i] = 0


@kernel(i8(f8_1, i8_1, f8_2, i8_2, f8_1, i8_1, i8, f8_1, f8_1))
def sm_update(F, I, NTF, NTI, CF, CI, t, z, raw):
    """Add the sample ``z`` (6, bias-corrected ``raw``) at ``t`` (ns); the filtered wrench to ``F[F_SM_OUT:+6]``.

    Returns 0, or 1 when a structural fault has lasted longer than a burst (no estimate: ``R_FT_FAULT``).
    ``I[I_FG_HELD]``: the channels predicted across at this sample.
    """
    gate = CI[CI_FG_ON] == 1
    bad = fg_screen(F, I, CF, CI, raw) if gate else 0
    I[I_FG_HELD] = 0
    restart = I[I_SM_HAS_T] == 0 or t <= I[I_SM_T] or (t - I[I_SM_T]) > GAP_NS
    if restart and bad != 0:
        return 1  # nothing to start from: wait for a good packet
    held = 0
    if gate and not restart:
        # the gate's decision with the noise measured so far (the tracker is fed only samples that pass it)
        dt = (t - I[I_SM_T]) * 1e-9
        dt3 = dt**3.0
        k = CF[CF_FG_K]
        for i in range(6):
            if (bad >> i) & 1:
                held |= 1 << i
                continue
            if I[I_FG_RUN_S + i] == 1 and I[I_SM_T] - I[I_FG_RUN_T + i] >= CI[CI_FG_BURST]:
                continue  # back after a long structural fault: the prediction is stale, the sample restarts it
            q = F[F_SM_Q + i]
            p01_, p11_ = F[F_SM_P01 + i], F[F_SM_P11 + i]
            p00 = F[F_SM_P00 + i] + dt * (2.0 * p01_ + dt * p11_) + q * dt3 / 3.0
            nu = z[i] - (F[F_SM_X + i] + dt * F[F_SM_V + i])
            if abs(nu) > k * math.sqrt(p00 + NTF[NT_FT, NT_VAR + i]) + CF[CF_FG_RATE + i] * dt:
                held |= 1 << i
    if held == 0:
        nt_update(NTF, NTI, NT_FT, t, z, 0)
    if restart:
        for i in range(6):
            sm_start(F, i, z[i], 0.0, NTF[NT_FT, NT_VAR + i])
            I[I_FG_RUN_T + i] = 0
            I[I_FG_RUN_N + i] = 0
            I[I_FG_RUN_S + i] = 0
        I[I_SM_HAS_T] = 1
        I[I_SM_T] = t
        return 0
    dt = (t - I[I_SM_T]) * 1e-9
    t_prev = I[I_SM_T]
    I[I_SM_T] = t
    dt3 = dt**3.0
    lost = 0
    for i in range(6):
        q = F[F_SM_Q + i]
        r = NTF[NT_FT, NT_VAR + i]
        # predict
        x = F[F_SM_X + i] + dt * F[F_SM_V + i]
        p01_, p11_ = F[F_SM_P01 + i], F[F_SM_P11 + i]
        p00 = F[F_SM_P00 + i] + dt * (2.0 * p01_ + dt * p11_) + q * dt3 / 3.0
        p01 = p01_ + dt * p11_ + q * dt * dt / 2.0
        p11 = p11_ + q * dt
        if (held >> i) & 1:
            if I[I_FG_RUN_T + i] == 0:
                I[I_FG_RUN_T + i] = t
                F[F_FG_Z0 + i] = z[i]
            I[I_FG_RUN_N + i] += 1
            if (bad >> i) & 1:
                I[I_FG_RUN_S + i] = 1
            run = t - I[I_FG_RUN_T + i]
            if run >= CI[CI_FG_BURST]:
                if I[I_FG_RUN_S + i] == 0:
                    # a spike run this long is a real change: restart the channel at the newest sample
                    sm_start(F, i, z[i], (z[i] - F[F_FG_Z0 + i]) / (run * 1e-9) if run > 0 else 0.0, r)
                    I[I_FC_STEPS] += 1
                    I[I_FG_RUN_T + i] = 0
                    I[I_FG_RUN_N + i] = 0
                    continue
                lost = 1
            # held: the prediction, its covariance grown; the whiteness statistics untouched
            F[F_SM_X + i] = x
            F[F_SM_P00 + i] = p00
            F[F_SM_P01 + i] = p01
            F[F_SM_P11 + i] = p11
            F[F_SM_OUT + i] = x
            I[I_FG_HELD] |= 1 << i
            continue
        if I[I_FG_RUN_T + i] != 0:
            long_structural = I[I_FG_RUN_S + i] == 1 and t_prev - I[I_FG_RUN_T + i] >= CI[CI_FG_BURST]
            fg_close(I, i, t_prev)
            if long_structural:
                sm_start(F, i, z[i], 0.0, r)
                continue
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
        # floor: never slower than TAU_FT (a CV filter's time constant is dt / √Λ, Λ = √(q dt³ / r))
        qmin = max(F[F_SM_QMIN + i], r * dt / TAU_FT**4.0)
        F[F_SM_Q + i] = min(max(q * math.exp(GAIN * rho), qmin), F[F_SM_QMAX + i])
        F[F_SM_OUT + i] = F[F_SM_X + i]
    return lost
