"""White-noise trackers (third differences), compiled: the measurement noise of every input, measured online.

The third difference of equally spaced samples has variance 20 σ² from white noise and only y'''Δt³ from
smooth motion, so an exponential average of |d|²/(20 k) estimates σ² whatever the rate or the noise
level. It starts at a conservative prior, follows with time constant ``1/alpha`` samples (faster for the
first samples), clips single values above 16 × the estimate (outliers, occlusion edges) and skips
windows whose spacing is not uniform (a dropped sample). A tracker is one row of the bank
(``NTF``/``NTI``, layout.py): k channels, one variance (their mean) or one per channel.
"""

from __future__ import annotations

from numba import types

from flexmanip_estimator.estimation.kernel.jit import f8, f8_1, f8_2, i8, i8_2, kernel
from flexmanip_estimator.estimation.kernel.layout import (
    NT_ALPHA,
    NT_HIST,
    NT_K,
    NT_LEN,
    NT_N,
    NT_PER,
    NT_T,
    NT_VAR,
    NT_VAR0,
)


@kernel(types.void(f8_2, i8_2, i8))
def nt_reset(NTF, NTI, j):
    """Tracker ``j`` back to its prior, history forgotten."""
    k = NTI[j, NT_K]
    if NTI[j, NT_PER]:
        for c in range(k):
            NTF[j, NT_VAR + c] = NTF[j, NT_VAR0 + c]
    else:
        NTF[j, NT_VAR] = NTF[j, NT_VAR0]
    NTI[j, NT_N] = 0
    NTI[j, NT_LEN] = 0


@kernel(types.void(f8_2, i8_2, i8, i8, i8, f8, f8))
def nt_init(NTF, NTI, j, k, per_channel, alpha, var0):
    """Set tracker ``j`` up: ``k`` channels, per-channel variances or one, prior ``var0``.

    Per channel, ``var0`` is every channel's prior; set ``NTF[j, NT_VAR0 + c]`` and call :func:`nt_reset`
    for others.
    """
    NTI[j, NT_K] = k
    NTI[j, NT_PER] = per_channel
    NTF[j, NT_ALPHA] = alpha
    for c in range(6):
        NTF[j, NT_VAR0 + c] = var0
    nt_reset(NTF, NTI, j)


@kernel(types.void(i8_2, i8))
def nt_restart_window(NTI, j):
    """Forget the last samples (after a gap) but keep the estimate."""
    NTI[j, NT_LEN] = 0


@kernel(types.void(f8_2, i8_2, i8, i8, f8_1, i8))
def nt_update(NTF, NTI, j, t, y, off):
    """Add the sample ``y[off:off + k]`` at ``t`` (ns) to tracker ``j``."""
    k = NTI[j, NT_K]
    n_h = NTI[j, NT_LEN]
    if n_h == 4:  # keep the newest four
        for h in range(3):
            NTI[j, NT_T + h] = NTI[j, NT_T + h + 1]
            for c in range(k):
                NTF[j, NT_HIST + 6 * h + c] = NTF[j, NT_HIST + 6 * (h + 1) + c]
        n_h = 3
    NTI[j, NT_T + n_h] = t
    for c in range(k):
        NTF[j, NT_HIST + 6 * n_h + c] = y[off + c]
    n_h += 1
    NTI[j, NT_LEN] = n_h
    if n_h < 4:
        return
    t0, t1, t2, t3 = NTI[j, NT_T], NTI[j, NT_T + 1], NTI[j, NT_T + 2], NTI[j, NT_T + 3]
    d1, d2, d3 = t1 - t0, t2 - t1, t3 - t2
    if not (d1 > 0 and abs(d2 - d1) <= 0.1 * d1 and abs(d3 - d1) <= 0.1 * d1):
        return
    # first samples: a faster average so the prior is left quickly
    a = max(NTF[j, NT_ALPHA], 1.0 / (NTI[j, NT_N] + 2))
    if NTI[j, NT_PER]:
        for c in range(k):
            d = (NTF[j, NT_HIST + 18 + c] - 3.0 * NTF[j, NT_HIST + 12 + c] + 3.0 * NTF[j, NT_HIST + 6 + c]
                 - NTF[j, NT_HIST + c])
            v = NTF[j, NT_VAR + c]
            NTF[j, NT_VAR + c] = v + a * (min(d * d / 20.0, 16.0 * v) - v)
    else:
        e = 0.0
        for c in range(k):
            d = (NTF[j, NT_HIST + 18 + c] - 3.0 * NTF[j, NT_HIST + 12 + c] + 3.0 * NTF[j, NT_HIST + 6 + c]
                 - NTF[j, NT_HIST + c])
            e += d * d
        e /= 20.0 * k
        v = NTF[j, NT_VAR]
        NTF[j, NT_VAR] = v + a * (min(e, 16.0 * v) - v)
    NTI[j, NT_N] += 1
