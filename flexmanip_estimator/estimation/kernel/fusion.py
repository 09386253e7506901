"""Scheduling of the constrained-state filter against the F/T stream, compiled: one call per message.

Mocap samples (pose, markers, twist) are measurements of the filter at their capture stamps; F/T
samples drive it. At an F/T stamp t the estimate uses every mocap sample stamped at or before
t − lag and predicts the rest of the way with the model (eqs. 19-20) and the F/T samples in between,
so it only depends on samples that have surely arrived: the live node (arrival order) and the bag
replay (log order) compute the same thing. The lag is measured online (``mocap_lag < 0``): the
largest delay seen between a mocap stamp and the newest F/T stamp at its arrival, plus 2 ms, rounded
up to 5 ms steps, capped at ``mocap_lag_max``.

The mean is kept at the last correction (the *anchor*) and at the newest F/T stamp (the *head*); the
model's accelerations μ̇ solved at every F/T stamp since the anchor are kept, so that a correction at
t_m moves the anchor there and re-integrates the head from it with those accelerations (one solve per
F/T sample, whatever the lag). A mocap sample older than the anchor (it arrived later than the lag
allowed) is dropped and counted (``late_samples``).

Entry points, one per message (kernel/api.py calls them): :func:`k_reset`, :func:`k_pose`,
:func:`k_markers`, :func:`k_twist`, :func:`k_wrench`.
"""

from __future__ import annotations

import math

from numba import types

from flexmanip_estimator.estimation.kernel.filter import (
    ADAPT_ALPHA,
    Q_AB0,
    Q_W0,
    W_NU6,
    _dyn,
    floor_adaptation,
    free_contact_point,
    initialise,
    pose_model,
    propagate_cov,
    reset_adaptation,
    reset_model_error,
    sigma,
    step_mean,
    update_markers,
    update_pose,
    update_twist,
)
from flexmanip_estimator.estimation.kernel.jit import b1, f8, f8_1, f8_2, i8, i8_1, i8_2, kernel
from flexmanip_estimator.estimation.kernel.layout import (
    AB,
    ABD,
    AC_TAU,
    AC_X,
    ACC_KEEP,
    CF_BIAS,
    CF_COND_MAX,
    CF_CP_SIGMA,
    CF_FG_RATE,
    CF_HANG_T,
    CF_L_INIT,
    CF_LINK_LENGTH,
    CF_PC_GIVEN,
    CF_REF,
    CF_ROOT_Z,
    CF_RPOS,
    CF_RS,
    CF_WARM_ANG,
    CF_WARM_CP,
    CF_WARM_RATE,
    CI_CP_AUTO,
    CI_JAC_MODE,
    CI_LAG0,
    CI_LAG_CAP,
    CI_LAG_FIXED,
    CI_MAX_AGE,
    CI_N_MARKERS,
    CI_SMOOTHING,
    CI_TIP_INDEX,
    DL_CAP,
    F_ANC,
    F_C0,
    F_CM_R,
    F_CM_V,
    F_CP,
    F_HEAD,
    F_JAC,
    F_LASTQ,
    F_LCOV_X,
    F_LCOV_Z,
    F_OUT_COND,
    F_OUT_EZ,
    F_OUT_LAM,
    F_OUT_LAMB,
    F_OUT_LCOV,
    F_OUT_MD,
    F_OUT_POS,
    F_OUT_TAU,
    F_OUT_X,
    F_POSE_DT,
    F_QSCALE,
    F_SG_WK,
    F_SM_OUT,
    F_SM_P00,
    F_TENSION,
    F_X,
    I_ACC_HEAD,
    I_ACC_LEN,
    I_DL_HEAD,
    I_DL_LEN,
    I_FC_LOST,
    I_FC_PREDICTED,
    I_FG_HELD,
    I_FG_RUN_T,
    I_GAP_RESTARTS,
    I_HAS_ANCHOR,
    I_HAS_CP,
    I_HAS_FT,
    I_HAS_HEAD,
    I_HAS_LASTPOSE,
    I_HAS_LASTQ,
    I_HAS_POSE,
    I_HAS_X,
    I_INFEASIBLE,
    I_JAC_COL,
    I_JAC_N,
    I_JAC_T,
    I_JAC_TICK,
    I_LAG,
    I_LATE,
    I_LCOV_BAD,
    I_LCOV_FRESH,
    I_MARKER_OUTLIERS,
    I_MARKERS_SEEN,
    I_NEWEST_FT,
    I_NEWEST_POSE,
    I_PC_FREE,
    I_POSE_OUTLIERS,
    I_POSE_REJECT_RUN,
    I_POSE_UPDATES,
    I_PQ_HEAD,
    I_PQ_LEN,
    I_REINIT,
    I_RP_HEAD,
    I_RP_LEN,
    I_SEQ,
    I_T_ANCHOR,
    I_T_HEAD,
    I_T_LASTPOSE,
    I_UPDATES,
    I_WARM,
    I_WARM_DIRTY,
    JAC_N,
    KIND_MARKERS,
    KIND_POSE,
    KIND_TWIST,
    M_AB,
    M_ABD,
    M_FLOATS,
    M_PC,
    M_R,
    M_SIZE,
    M_W,
    NT_FT,
    NT_LEN,
    NT_MARKER0,
    NT_N,
    NT_POS,
    NT_QUAT,
    NT_T,
    NT_VAR,
    NX,
    PC,
    PK_KIND,
    PK_RANK,
    PK_SEQ,
    PK_T,
    PQ_KEEP,
    R_AWAITING_CP,
    R_FT_FAULT,
    R_ILL,
    R_NO_POSE,
    R_NON_FINITE,
    R_OK,
    R_STALE_POSE,
    R_TOO_OLD,
    R_WARMING_UP,
    RP_CAP,
    S_AM,
    S_AT,
    S_CF,
    S_CI,
    S_DL,
    S_F,
    S_I,
    S_NTF,
    S_NTI,
    S_P,
    S_PF,
    S_PK,
    S_RES,
    S_RPF,
    S_RPT,
    S_USED,
    S_WK,
    STATE_T,
    TH,
    W,
)
from flexmanip_estimator.estimation.kernel.model import clamp_ab, kinematics, solve, velocity
from flexmanip_estimator.estimation.kernel.model_data import MODEL_T
from flexmanip_estimator.estimation.kernel.noise import nt_init, nt_restart_window, nt_update
from flexmanip_estimator.estimation.kernel.smoother import sm_reset, sm_update
from flexmanip_estimator.estimation.kernel.so3 import load33, mul33, quat_to_matrix, so3_exp, store33

SIG_P0 = 0.5e-3  # m: conservative priors of the measurement noise (left within a few samples)
SIG_R0 = math.radians(0.3)
SIG_M0 = 0.5e-3
SIG_FLOOR = 1e-6  # noise-free (synthetic) input must not make the filter singular
LAG_STEP_NS = 5_000_000
REINIT_RUN = 5  # consecutive poses refused by the gate: re-initialise from the pose
REINIT_GAP_NS = 500_000_000  # a pose this long after the last one starts the filter afresh
TWIST_SIG_V = 0.05  # m/s, rad/s: the least noise a tracker's twist is given (it only speeds up the warm-up)
TWIST_SIG_W = 0.1
FIT_RESIDUAL_MAX = 5e-3  # m: contact_point.auto's marker fit
RESOLVE_NS = 50_000_000  # a head re-integrated over this long re-solves the kept μ̇ on its own chain


# ---------------------------------------------------------------- reset
@kernel(types.void(MODEL_T, STATE_T), inline=True)
def k_reset(M, S):
    """Forget everything but the settings and the counters of /diagnostics (time reset, start)."""
    F, I, P = S[S_F], S[S_I], S[S_P]
    NTF, NTI, CF, CI, RES, USED = S[S_NTF], S[S_NTI], S[S_CF], S[S_CI], S[S_RES], S[S_USED]
    n = CI[CI_N_MARKERS]
    for i in range(NX):
        for k in range(NX):
            P[i, k] = 0.0
    for i in range(M_SIZE):
        F[F_X + i] = 0.0
        F[F_ANC + i] = 0.0
    I[I_HAS_X] = 0
    I[I_PC_FREE] = 0
    I[I_POSE_OUTLIERS] = 0
    I[I_MARKER_OUTLIERS] = 0
    I[I_POSE_REJECT_RUN] = 0
    I[I_UPDATES] = 0
    reset_adaptation(S)
    reset_model_error(S)
    nt_init(NTF, NTI, NT_POS, 3, 0, 0.02, SIG_P0**2.0)
    nt_init(NTF, NTI, NT_QUAT, 4, 0, 0.02, 3.0 / 16.0 * SIG_R0**2.0)
    for i in range(n):
        nt_init(NTF, NTI, NT_MARKER0 + i, 3, 0, 0.02, SIG_M0**2.0)
    I[I_PQ_HEAD] = 0
    I[I_PQ_LEN] = 0
    I[I_SEQ] = 0
    I[I_ACC_HEAD] = 0
    I[I_ACC_LEN] = 0
    I[I_HAS_ANCHOR] = 0
    I[I_HAS_HEAD] = 0
    I[I_HAS_FT] = 0
    I[I_HAS_POSE] = 0
    I[I_DL_HEAD] = 0
    I[I_DL_LEN] = 0
    I[I_LAG] = CI[CI_LAG0]
    if CI[CI_CP_AUTO]:
        I[I_HAS_CP] = 0
    else:
        I[I_HAS_CP] = 1
        for i in range(3):
            F[F_CP + i] = CF[CF_PC_GIVEN + i]
    I[I_MARKERS_SEEN] = 0
    F[F_TENSION] = CF[CF_HANG_T]
    I[I_POSE_UPDATES] = 0
    I[I_HAS_LASTPOSE] = 0
    F[F_POSE_DT] = 0.0
    for i in range(n):
        RES[i] = 0.0
        USED[i] = 0
    I[I_HAS_LASTQ] = 0
    I[I_RP_HEAD] = 0
    I[I_RP_LEN] = 0
    I[I_WARM] = 0
    I[I_WARM_DIRTY] = 1
    I[I_JAC_N] = 0
    I[I_JAC_COL] = 0
    I[I_JAC_TICK] = 0
    I[I_LCOV_FRESH] = 0
    for i in range(9):
        F[F_OUT_LCOV + i] = 0.0
    sm_reset(F, I, NTF, NTI)


# ---------------------------------------------------------------- inputs
@kernel(types.void(STATE_T, i8))
def arrival(S, t):
    """A mocap sample stamped ``t`` arrived: the measured lag follows the largest recent arrival delay."""
    I, CI, DL = S[S_I], S[S_CI], S[S_DL]
    if I[I_HAS_FT] and CI[CI_LAG_FIXED] == 0:
        DL[I[I_DL_HEAD]] = max(0, I[I_NEWEST_FT] - t)
        I[I_DL_HEAD] = (I[I_DL_HEAD] + 1) % DL_CAP
        I[I_DL_LEN] = min(I[I_DL_LEN] + 1, DL_CAP)
        dmax = DL[0]
        for k in range(1, I[I_DL_LEN]):
            dmax = max(dmax, DL[k])
        # coarse steps: the live node and a replay of its recording then settle on the same lag
        d = dmax + 2_000_000
        I[I_LAG] = min(CI[CI_LAG_CAP], -(-d // LAG_STEP_NS) * LAG_STEP_NS)


@kernel(i8(STATE_T, i8, i8))
def pq_insert(S, t, kind):
    """Insert a key into the pending queue in (stamp, rank, seq) order; returns the payload row to fill.

    Same stamp: pose, then markers, then twist (rank = kind), whatever order they arrived in.
    """
    I, PK, PF = S[S_I], S[S_PK], S[S_PF]
    cap = PK.shape[0]
    h, n = I[I_PQ_HEAD], I[I_PQ_LEN]
    if h + n >= cap:  # compact to the front
        for r in range(n):
            for c in range(4):
                PK[r, c] = PK[h + r, c]
            for c in range(PF.shape[1]):
                PF[r, c] = PF[h + r, c]
        h = 0
        I[I_PQ_HEAD] = 0
    I[I_SEQ] += 1
    p = n  # the new seq is the largest: after every key with (stamp, rank) <= (t, kind)
    while p > 0 and (PK[h + p - 1, PK_T] > t or (PK[h + p - 1, PK_T] == t and PK[h + p - 1, PK_RANK] > kind)):
        p -= 1
    for r in range(n, p, -1):
        for c in range(4):
            PK[h + r, c] = PK[h + r - 1, c]
        for c in range(PF.shape[1]):
            PF[h + r, c] = PF[h + r - 1, c]
    PK[h + p, PK_T] = t
    PK[h + p, PK_RANK] = kind
    PK[h + p, PK_SEQ] = I[I_SEQ]
    PK[h + p, PK_KIND] = kind
    I[I_PQ_LEN] = n + 1
    return h + p


@kernel(types.void(STATE_T))
def pq_bound(S):
    """Nothing drives the filter (no F/T for seconds): keep the newest ``PQ_KEEP`` pending samples."""
    I = S[S_I]
    if I[I_PQ_LEN] > PQ_KEEP:
        I[I_PQ_HEAD] += 1
        I[I_PQ_LEN] -= 1


@kernel(types.void(MODEL_T, STATE_T, i8, f8, f8, f8, f8, f8, f8, f8, f8), inline=True)
def k_pose(M, S, t, px, py, pz, qx, qy, qz, qw, nq):
    """A validated body pose; the quaternion (x, y, z, w) is divided by its norm ``nq`` here."""
    I, PF, RPT, RPF = S[S_I], S[S_PF], S[S_RPT], S[S_RPF]
    arrival(S, t)
    I[I_NEWEST_POSE] = t if I[I_HAS_POSE] == 0 else max(I[I_NEWEST_POSE], t)
    I[I_HAS_POSE] = 1
    x, y, z, w = qx / nq, qy / nq, qz / nq, qw / nq
    R = quat_to_matrix(x, y, z, w)
    k = I[I_RP_HEAD]
    RPT[k] = t
    RPF[k, 0], RPF[k, 1], RPF[k, 2] = px, py, pz
    for c in range(9):
        RPF[k, 3 + c] = R[c]
    I[I_RP_HEAD] = (k + 1) % RP_CAP
    I[I_RP_LEN] = min(I[I_RP_LEN] + 1, RP_CAP)
    r = pq_insert(S, t, KIND_POSE)
    PF[r, 0], PF[r, 1], PF[r, 2] = px, py, pz
    store33(PF[r], 3, R)
    PF[r, 12], PF[r, 13], PF[r, 14], PF[r, 15] = x, y, z, w
    pq_bound(S)


@kernel(types.void(MODEL_T, STATE_T, i8, f8_2, b1), inline=True)
def k_markers(M, S, t, P, visible):
    """Validated marker positions (n, 3), NaN rows occluded; ``visible``: whether any row is."""
    PF = S[S_PF]
    arrival(S, t)
    if visible:
        r = pq_insert(S, t, KIND_MARKERS)
        for i in range(P.shape[0]):
            for c in range(3):
                PF[r, 3 * i + c] = P[i, c]
        pq_bound(S)


@kernel(types.void(MODEL_T, STATE_T, i8, b1, f8, f8, f8, f8, f8, f8), inline=True)
def k_twist(M, S, t, world, vx, vy, vz, wx, wy, wz):
    """A validated twist; it corrects the velocities during the warm-up only (see filter.py)."""
    PF = S[S_PF]
    r = pq_insert(S, t, KIND_TWIST)
    PF[r, 0] = 1.0 if world else 0.0
    PF[r, 1], PF[r, 2], PF[r, 3] = vx, vy, vz
    PF[r, 4], PF[r, 5], PF[r, 6] = wx, wy, wz
    pq_bound(S)


# ---------------------------------------------------------------- noise
@kernel(types.void(STATE_T, i8, i8, i8))
def measure_noise(S, t, kind, row):
    """Feed the noise trackers when a sample is applied, in stamp order (so they do not depend on arrival)."""
    F, I, PF, NTF, NTI = S[S_F], S[S_I], S[S_PF], S[S_NTF], S[S_NTI]
    if kind == KIND_POSE:
        y = PF[row]
        q0, q1, q2, q3 = y[12], y[13], y[14], y[15]
        if I[I_HAS_LASTQ] and q0 * F[F_LASTQ] + q1 * F[F_LASTQ + 1] + q2 * F[F_LASTQ + 2] + q3 * F[F_LASTQ + 3] < 0.0:
            q0, q1, q2, q3 = -q0, -q1, -q2, -q3  # same hemisphere, so that differences measure noise
        F[F_LASTQ], F[F_LASTQ + 1], F[F_LASTQ + 2], F[F_LASTQ + 3] = q0, q1, q2, q3
        I[I_HAS_LASTQ] = 1
        nt_update(NTF, NTI, NT_POS, t, y, 0)
        nt_update(NTF, NTI, NT_QUAT, t, F, F_LASTQ)
    elif kind == KIND_MARKERS:
        y = PF[row]
        for i in range(S[S_CI][CI_N_MARKERS]):
            if math.isfinite(y[3 * i]) and math.isfinite(y[3 * i + 1]) and math.isfinite(y[3 * i + 2]):
                nt_update(NTF, NTI, NT_MARKER0 + i, t, y, 3 * i)
            else:
                nt_restart_window(NTI, NT_MARKER0 + i)


@kernel(types.UniTuple(f8, 3)(STATE_T))
def sigmas(S):
    """Measured σ of pose position (m), pose rotation (rad), markers (m)."""
    NTF, NTI = S[S_NTF], S[S_NTI]
    n = S[S_CI][CI_N_MARKERS]
    sp = math.sqrt(max(NTF[NT_POS, NT_VAR], SIG_FLOOR**2.0))
    sr = math.sqrt(max(16.0 / 3.0 * NTF[NT_QUAT, NT_VAR], SIG_FLOOR**2.0))
    tot = 0.0
    cnt = 0
    for i in range(n):
        if NTI[NT_MARKER0 + i, NT_N] > 0:
            tot += NTF[NT_MARKER0 + i, NT_VAR]
            cnt += 1
    vm = tot / cnt if cnt > 0 else (NTF[NT_MARKER0, NT_VAR] if n > 0 else SIG_M0**2.0)
    sm = math.sqrt(max(vm, SIG_FLOOR**2.0))
    return sp, sr, sm


@kernel(types.UniTuple(f8, 2)(STATE_T))
def twist_sigmas(S):
    """σ of a tracker's twist (m/s, rad/s) for the warm-up: what a difference of the tracker's own poses has.

    The twist is differenced from the poses, so its noise is the poses' (measured, sigmas) over their interval:
    √2 σ / Δt for a backward difference, the most a tracker's twist has (a central difference, a fit or a
    low-pass has less), and at least TWIST_SIG_V / _W. Taking it lower let the first twist of a noisy 300 Hz
    tracker, 2.9 rad/s off while its differencing started up, set ω and (ȧ, ḃ) in one update and pass the
    warm-up gate with them: the first estimates 1.2 N off in z (held-out f23). Δt: the pose tracker's window,
    or after a restart the last normal interval; NaN before any (the twist is then not used).
    """
    NTI = S[S_NTI]
    n = NTI[NT_QUAT, NT_LEN]
    dt = 1e-9 * (NTI[NT_QUAT, NT_T + n - 1] - NTI[NT_QUAT, NT_T]) / (n - 1) if n >= 2 else S[S_F][F_POSE_DT]
    if not dt > 0.0:
        return math.nan, math.nan
    sp, sr, _ = sigmas(S)
    return max(TWIST_SIG_V, math.sqrt(2.0) * sp / dt), max(TWIST_SIG_W, math.sqrt(2.0) * sr / dt)


@kernel(f8(STATE_T))
def pc_sigma(S):
    """Prior σ of P_C when markers start refining it."""
    cs = S[S_CF][CF_CP_SIGMA]
    if S[S_CI][CI_CP_AUTO]:
        return max(cs, 2.0 * sigmas(S)[2])
    return cs


# ---------------------------------------------------------------- the model along the chain
@kernel(i8(STATE_T, i8))
def acc_bisect(S, t):
    """bisect_right over the stamps of the kept accelerations, minus 1 (index relative to the first)."""
    I, AT = S[S_I], S[S_AT]
    h, n = I[I_ACC_HEAD], I[I_ACC_LEN]
    lo, hi = 0, n
    while lo < hi:
        mid = (lo + hi) // 2
        if t < AT[h + mid]:
            hi = mid
        else:
            lo = mid + 1
    return lo - 1


@kernel(types.void(STATE_T, i8, f8_1, i8, i8))
def integrate(S, t0, X, o, T):
    """The mean ``X[o:o + 16]`` from ``t0`` to ``T`` in place, with the model's accelerations.

    Between F/T stamps the acceleration solved at the earlier one is held (zero before the first). The
    accelerations of the previous chain are reused after a correction: they depend on the state smoothly,
    and a correction moves it by the mocap noise, so re-solving them would change the mean by
    ~(∂μ̇/∂x) δx lag²/2, orders below that noise.
    """
    I, AT, AM, WK = S[S_I], S[S_AT], S[S_AM], S[S_WK]
    h, n = I[I_ACC_HEAD], I[I_ACC_LEN]
    j = acc_bisect(S, t0)
    t = t0
    zero = WK[0:8]
    while t < T:
        t_next = AT[h + j + 1] if j + 1 < n else T
        t_next = min(t_next, T)
        if t_next > t:
            if j >= 0:
                step_mean(X, o, AM[h + j], 0, (t_next - t) * 1e-9)
            else:
                for k in range(8):
                    zero[k] = 0.0
                step_mean(X, o, zero, 0, (t_next - t) * 1e-9)
            t = t_next
        j += 1


@kernel(types.void(STATE_T, i8))
def move_anchor(S, t):
    """Predict the filter (mean and covariance) from the anchor to ``t``."""
    F, I = S[S_F], S[S_I]
    for k in range(M_SIZE):
        F[F_X + k] = F[F_ANC + k]
    if t > I[I_T_ANCHOR]:
        integrate(S, I[I_T_ANCHOR], F, F_X, t)
    propagate_cov(S, (t - I[I_T_ANCHOR]) * 1e-9, F[F_X + M_W], F[F_X + M_W + 1], F[F_X + M_W + 2])
    I[I_T_ANCHOR] = t


@kernel(types.void(STATE_T, i8, f8_1, i8))
def set_anchor(S, t, X, o):
    """The anchor becomes the mean ``X[o:o + 19]`` at ``t``; the head is recomputed from it."""
    F, I = S[S_F], S[S_I]
    I[I_WARM_DIRTY] = 1  # the covariance changed
    I[I_T_ANCHOR] = t
    I[I_HAS_ANCHOR] = 1
    for k in range(M_SIZE):
        F[F_ANC + k] = X[o + k]
    I[I_HAS_HEAD] = 0


@kernel(types.void(STATE_T))
def trim(S):
    """Drop accelerations no integration can need any more (before the anchor's interval)."""
    I = S[S_I]
    if I[I_HAS_ANCHOR] == 0:
        return
    j = acc_bisect(S, I[I_T_ANCHOR])
    if j > 0:
        I[I_ACC_HEAD] += j
        I[I_ACC_LEN] -= j


@kernel(types.void(STATE_T, f8_2))
def lam_state_jac(S, A):
    """A (3, 10) = ∂λ_b/∂(δθ, δ(a, b), δω, δ(ȧ, ḃ)) of F_JAC, −[λ_b]× added on δθ (λ = R λ_b, R = R̂ Exp(δθ))."""
    F = S[S_F]
    for i in range(3):
        for k in range(10):
            A[i, k] = F[F_JAC + JAC_N * i + k]
    lb0, lb1, lb2 = F[F_OUT_LAMB], F[F_OUT_LAMB + 1], F[F_OUT_LAMB + 2]
    # + e_k × λ_b on δθ's columns (−[λ_b]×)
    A[1, 0] -= lb2
    A[2, 0] += lb1
    A[0, 1] += lb2
    A[2, 1] -= lb0
    A[0, 2] -= lb1
    A[1, 2] += lb0


@kernel(types.Tuple((b1, f8))(MODEL_T, STATE_T, f8_1, i8, f8_1))
def solve_at(M, S, X, o, tau):
    """The model (eqs. 19-20) at the mean ``X[o:]`` with input ``tau``: (ok, R_e,z); λ, λ_b, μ̇, cond to F_OUT_*.

    A mean outside the link's reach (the model refuses it) is pulled 2 % inward and solved again; the
    mean is then changed to that one.
    """
    F, WK = S[S_F], S[S_WK]
    V = WK[8:11]
    T = F[F_TENSION]
    lam = F[F_OUT_LAM:F_OUT_LAM + 3]
    lamb = F[F_OUT_LAMB:F_OUT_LAMB + 3]
    md = F[F_OUT_MD:F_OUT_MD + 8]
    for attempt in range(2):
        if attempt == 1:
            a, b = clamp_ab(M, T, X[o + M_AB] * 0.98, X[o + M_AB + 1] * 0.98)
            X[o + M_AB], X[o + M_AB + 1] = a, b
        ok, ez = velocity(M, T, X[o + M_AB], X[o + M_AB + 1], X[o + M_W], X[o + M_W + 1], X[o + M_W + 2],
                          X[o + M_ABD], X[o + M_ABD + 1], V)
        if not ok:
            if attempt == 1:
                return False, 0.0
            continue
        status, cond, tension = solve(M, X[o + M_R:o + M_R + 9], V, X[o + M_W:o + M_W + 3],
                                      X[o + M_AB:o + M_AB + 2], X[o + M_ABD:o + M_ABD + 2], tau, T, True,
                                      lam, lamb, md)
        if status == 0:
            F[F_TENSION] = tension
            F[F_OUT_COND] = cond
            return True, ez
        if attempt == 1:
            return False, 0.0
    return False, 0.0


# ---------------------------------------------------------------- λ's uncertainty (issue 21, part 2)
# ∂λ_b/∂(δθ, δ(a, b), δω, δ(ȧ, ḃ), τ_b): forward differences of the solve, steps well above rounding (λ ~ 10 N,
# ε |λ| / h ~ 1e-9) and below the curvature that matters (the state moves by mocap noise, ~1e-4)
FD_H = (1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-5, 1e-5, 1e-5, 1e-6, 1e-6, 1e-3, 1e-3, 1e-3, 1e-4, 1e-4, 1e-4)
JAC_EVERY = 2  # one Jacobian column refreshed every JAC_EVERY F/T samples (round robin; all JAC_N at a (re)start)
CM_Z = 1.0  # cm_scale: C0 at its upper confidence limit, one standard error above its average
HELD_DT = 1e-3  # s: the interval a held F/T sample stands for (the bags' and the family's F/T: 0.8-1.5 kHz)


@kernel(b1(MODEL_T, STATE_T, f8_1, f8_1, f8, i8))
def jac_column(M, S, X, tau, T, k):
    """Column ``k`` of F_JAC = ∂λ_b/∂(δθ, δ(a, b), δω, δ(ȧ, ḃ), τ_b) at the mean ``X`` (16) and ``tau`` (6).

    A forward difference of the solve of eqs. (19)-(20) at the tension ``T`` the estimate itself was solved at,
    against that solve's λ_b (F_OUT_LAMB): one extra solve a column. λ is affine in τ for a fixed state
    (eq. 19's right-hand side), so the six τ columns are exact. A step beyond the link's reach is taken backwards.
    False if the model refused both (the column is then left as it was).
    """
    F = S[S_F]
    W0 = F_SG_WK
    Xp = F[W0:W0 + M_FLOATS]
    tp = F[W0 + 16:W0 + 22]
    V = F[W0 + 22:W0 + 25]
    lam = F[W0 + 25:W0 + 28]
    lamb = F[W0 + 28:W0 + 31]
    md = F[W0 + 31:W0 + 39]
    for sgn in (1.0, -1.0):
        h = sgn * FD_H[k]
        for i in range(M_FLOATS):
            Xp[i] = X[i]
        for i in range(6):
            tp[i] = tau[i]
        if k < 3:
            store33(Xp, M_R, mul33(load33(X, M_R), so3_exp(h if k == 0 else 0.0, h if k == 1 else 0.0,
                                                             h if k == 2 else 0.0)))
        elif k < 5:
            Xp[M_AB + k - 3] += h
        elif k < 8:
            Xp[M_W + k - 5] += h
        elif k < 10:
            Xp[M_ABD + k - 8] += h
        else:
            tp[k - 10] += h
        ok, _ = velocity(M, T, Xp[M_AB], Xp[M_AB + 1], Xp[M_W], Xp[M_W + 1], Xp[M_W + 2], Xp[M_ABD],
                         Xp[M_ABD + 1], V)
        if not ok:
            continue
        status, _, _ = solve(M, Xp[M_R:M_R + 9], V, Xp[M_W:M_W + 3], Xp[M_AB:M_AB + 2], Xp[M_ABD:M_ABD + 2], tp,
                             T, True, lam, lamb, md)
        if status != 0:
            continue
        for i in range(3):
            F[F_JAC + JAC_N * i + k] = (lamb[i] - F[F_OUT_LAMB + i]) / h
        return True
    return False


@kernel(f8(STATE_T))
def cm_scale(S):
    """The factor s_cm ≤ 1 on λ's state part: the filter's actual over its claimed posterior covariance (eq. CM).

    Where the pose innovations show the filter significantly too cautious; 1 where they do not. Covariance
    matching (Mehra 1972, Myers & Tapley 1976): an accepted pose's innovation ν has the predicted covariance
    S = H P⁻ Hᵀ + R. C0 = Σ_i F_C0[i] averages the NIS terms Σ ν_i² / S_ii (6 for a consistent filter; the
    whiteness test's per-component averages, ADAPT_ALPHA, summed), c_r = F_CM_R the noise's share Σ r_i / S_ii
    of the same innovations. With the measured noise R right, the state part H P⁻ Hᵀ is in truth κ times what
    the filter claims,

        κ = (C0 − c_r) / (6 − c_r),

    and the gain p / (p + r) applied to such a prior leaves the posterior error at (1 − g)² κ p + g² r = p⁺ (κ (1 − g)
    + g), g = p / (p + r) the state's share of the innovation (scalar update). Pooled over the six channels
    (1 − g = c_r / 6):

        s_cm = 1 + (C0 − 6) c_r / (6 (6 − c_r)),   at least 1 − c_r / 6 (κ ≥ 0).

    The filter's share of the innovations is small once it has settled (c_r ≈ 5.3-5.6 on the development half), so
    C0's noise (sd_C0 = √(F_CM_V α / (2 − α)), F_CM_V the measured variance of its terms, prior that of a χ²(6))
    is amplified by up to ~15x: C0 enters at its upper confidence limit, C0 + CM_Z sd_C0, and only a filter
    significantly too cautious is scaled (s_cm ≤ 1). The filter too confident (C0 > 6: model error) is the business
    of the process-noise adaptation, and on a noise-free rig (c_r → 0) s_cm → 1 whatever C0. Measured 2026-12-18
    (offline on the development half, the same estimates, only this factor changed; quartiles / windows within
    the target of 144 / 93): none 107 / 56; two-sided without the confidence limit 104 / 74 (q1 too confident:
    the noise selected); shrink-only at CM_Z 1: 117 / 68, at CM_Z 2: 114 / 64.
    """
    F = S[S_F]
    cr = F[F_CM_R]
    if not (cr >= 0.0 and cr < 6.0):
        return 1.0
    c0 = 0.0  # the pooled NIS average: the per-component averages of the whiteness test, summed
    for i in range(6):
        c0 += F[F_C0 + i]
    d = c0 - 6.0 + CM_Z * math.sqrt(max(F[F_CM_V], 0.0) * ADAPT_ALPHA / (2.0 - ADAPT_ALPHA))
    if not d < 0.0:
        return 1.0
    return max(1.0 + d * cr / (6.0 * (6.0 - cr)), 1.0 - cr / 6.0)


@kernel(b1(MODEL_T, STATE_T, i8, f8_1, f8_1, f8))
def lam_cov(M, S, t, X, tau, T):
    """λ's covariance (world axes, N²) at the F/T stamp ``t`` into F_OUT_LCOV; False if it is not finite.

    Σ_λ = R [s_cm A (Φ P Φᵀ + Q) Aᵀ + B_s Σ_z B_sᵀ] Rᵀ, with

    * P the filter's error-state covariance at its last correction (the anchor), Φ and Q its constant-velocity
      transition and white accelerations over t − t_anchor (``filter.propagate_cov``, evaluated here on the
      10 states λ depends on: P_C does not enter the solve);
    * A = ∂λ_b/∂(δθ, δ(a, b), δω, δ(ȧ, ḃ)) of the constrained solve (eqs. 19-20) plus −[λ_b]× on δθ
      (λ = R λ_b, R = R̂ Exp(δθ)); B_s = ∂λ_b/∂τ_b ∂τ_b/∂z the sensor channels mapped by eq. 14 (F_b = R_s f,
      M_b = R_s m + r × F_b);
    * Σ_z the F/T smoother's per-channel variance of its output (smoother.py), or the measured raw noise with the
      smoother off; a channel predicted across a fault (I_FG_HELD) adds (r h)² / 3, r its gate's rate bound
      (CF_FG_RATE: the fastest change the gate lets through beyond the prediction) and h the time it has been held
      (plus HELD_DT, the sample it replaces): its truth is anywhere within ±r h of the prediction, uniformly.

    * s_cm ≤ 1 the covariance-matching factor of :func:`cm_scale` (eq. CM of docs/model.md), measured from the pose
      innovations: it takes the state part down where they show the filter significantly too cautious (the warm-up).

    No model-error term: the model's own error (the link's inertia, part 1 of issue 21) is invisible to this
    filter's innovations (the heavy body hides a 20 mN error in its kinematics). A λ-space covariance-matching scale
    of the state part (the λ change at each correction against its predicted variance) was built and measured
    (2026-12-18): ≤ 2 % on σ of the development half and the bundled bags, and on the noise-free live test rig,
    where both are near zero, 10x σ from their ratio; it was taken out.

    The Jacobian comes from :func:`jac_column`: all columns at a (re)start, then one column every ``JAC_EVERY``
    samples in round robin (``CI_JAC_MODE`` 0), each at its sample's own state: at 1 kHz the whole Jacobian is at
    most 32 ms old. A solve costs ~5 µs of the wrench kernel's ~19 µs (this machine, 2026-12-18), so FD of the ~16
    columns at every mocap correction (``CI_JAC_MODE`` 1; 4 extra solves a sample at 240 Hz mocap) cost +15 µs a
    sample on bags/vigorous, the round robin of one column a sample +5 µs (+26 %, beyond the issue's 30 % for both
    of its parts), one every other sample +2.5 µs (wrench kernel 17.2 -> 20.9 µs CPU, +21 %, best of 3 alternating
    runs against 86ae423; every entry point per F/T sample +18 %). Their σ agree: against every correction,
    the ratio of σ is median 1.000-1.006 per axis; 1st-99th percentile 0.88-1.14 lateral and 0.69-1.42 axial (fast
    transients) with a column every other sample, 0.94-1.08 and 0.76-1.27 with one a sample: the Jacobian moves
    little in 32 ms.
    """
    F, I, P, CF, CI, NTF = S[S_F], S[S_I], S[S_P], S[S_CF], S[S_CI], S[S_NTF]
    if I[I_JAC_N] < JAC_N or (CI[CI_JAC_MODE] == 1 and I[I_JAC_T] != I[I_T_ANCHOR]):
        for k in range(JAC_N):
            jac_column(M, S, X, tau, T, k)
        I[I_JAC_N] = JAC_N
        I[I_JAC_COL] = 0
        I[I_JAC_T] = I[I_T_ANCHOR]
    elif CI[CI_JAC_MODE] == 0:
        I[I_JAC_TICK] += 1
        if I[I_JAC_TICK] >= JAC_EVERY:
            I[I_JAC_TICK] = 0
            jac_column(M, S, X, tau, T, I[I_JAC_COL])
            I[I_JAC_COL] = (I[I_JAC_COL] + 1) % JAC_N
    J = F[F_JAC:F_JAC + 3 * JAC_N].reshape((3, JAC_N))
    W0 = F_SG_WK
    A = F[W0:W0 + 30].reshape((3, 10))
    G = F[W0 + 30:W0 + 60].reshape((3, 10))
    lam_state_jac(S, A)
    dt = max(0.0, (t - I[I_T_ANCHOR]) * 1e-9)
    E = so3_exp(-X[M_W] * dt, -X[M_W + 1] * dt, -X[M_W + 2] * dt)
    for i in range(3):  # G = A Φ
        for j in range(3):
            G[i, TH + j] = A[i, TH] * E[j] + A[i, TH + 1] * E[3 + j] + A[i, TH + 2] * E[6 + j]
            G[i, W + j] = A[i, W + j] + dt * A[i, TH + j]
        for j in range(2):
            G[i, AB + j] = A[i, AB + j]
            G[i, ABD + j] = A[i, ABD + j] + dt * A[i, AB + j]
    C = F[W0 + 60:W0 + 69].reshape((3, 3))  # Σ_b
    qs = F[F_QSCALE]
    qa, qw = Q_AB0 * qs, Q_W0 * qs
    d3, d2 = dt**3.0 / 3.0, dt * dt / 2.0
    scm = cm_scale(S)
    for i in range(3):
        for c in range(i, 3):
            s = 0.0
            for k in range(10):
                gk = 0.0
                for m in range(10):
                    gk += P[k, m] * G[c, m]
                s += G[i, k] * gk
            for j in range(3):
                s += qw * (d3 * A[i, TH + j] * A[c, TH + j] + dt * A[i, W + j] * A[c, W + j]
                           + d2 * (A[i, TH + j] * A[c, W + j] + A[i, W + j] * A[c, TH + j]))
            for j in range(2):
                s += qa * (d3 * A[i, AB + j] * A[c, AB + j] + dt * A[i, ABD + j] * A[c, ABD + j]
                           + d2 * (A[i, AB + j] * A[c, ABD + j] + A[i, ABD + j] * A[c, AB + j]))
            s *= scm
            C[i, c] = s
            F[F_LCOV_X + 3 * i + c] = s
            F[F_LCOV_X + 3 * c + i] = s
    # the wrench: B_s = ∂λ_b/∂z (sensor channels), eq. 14
    Rs = CF[CF_RS:CF_RS + 9]
    rx, ry, rz = CF[CF_RPOS], CF[CF_RPOS + 1], CF[CF_RPOS + 2]
    smooth = CI[CI_SMOOTHING] != 0
    held = I[I_FG_HELD]
    for i in range(3):
        bf0, bf1, bf2 = J[i, 10], J[i, 11], J[i, 12]
        bm0, bm1, bm2 = J[i, 13], J[i, 14], J[i, 15]
        # the lever arm: M_b = R_s m + r × F_b, so ∂λ_b/∂F_b = B_F + B_M [r]×
        g0 = bf0 + bm1 * rz - bm2 * ry
        g1 = bf1 - bm0 * rz + bm2 * rx
        g2 = bf2 + bm0 * ry - bm1 * rx
        for c in range(3):
            G[i, c] = g0 * Rs[c] + g1 * Rs[3 + c] + g2 * Rs[6 + c]
            G[i, 3 + c] = bm0 * Rs[c] + bm1 * Rs[3 + c] + bm2 * Rs[6 + c]
    for i in range(3):
        for c in range(i, 3):
            s = 0.0
            for k in range(6):
                v = F[F_SM_P00 + k] if smooth else NTF[NT_FT, NT_VAR + k]
                if (held >> k) & 1:  # predicted across a fault: the truth may have moved as fast as the gate allows
                    h = (t - I[I_FG_RUN_T + k]) * 1e-9 + HELD_DT
                    v += (CF[CF_FG_RATE + k] * h) ** 2.0 / 3.0
                s += G[i, k] * v * G[c, k]
            C[i, c] += s
            F[F_LCOV_Z + 3 * i + c] = s
            F[F_LCOV_Z + 3 * c + i] = s
    for i in range(3):
        for c in range(i):
            C[i, c] = C[c, i]
    # world axes: R Σ_b Rᵀ
    out = F[F_OUT_LCOV:F_OUT_LCOV + 9]
    ok = True
    for i in range(3):
        for c in range(3):
            s = 0.0
            for k in range(3):
                for m in range(3):
                    s += X[M_R + 3 * i + k] * C[k, m] * X[M_R + 3 * c + m]
            G[0, 3 * i + c] = s
            ok = ok and math.isfinite(s)
    if not ok:
        return False
    for i in range(3):
        if not G[0, 4 * i] >= 0.0:
            return False
    for i in range(3):
        for c in range(3):
            out[3 * i + c] = 0.5 * (G[0, 3 * i + c] + G[0, 3 * c + i])
    return True


@kernel(types.void(MODEL_T, STATE_T, i8, f8_1, i8, i8))
def integrate_chain(M, S, t0, X, o, T):
    """:func:`integrate`, re-solving the kept μ̇ at the chain's own states when the horizon is long.

    A μ̇ kept at F/T stamp s was solved at the head then, predicted from the anchor of that time, up to a
    lag older than the current one. Reusing it after a correction is exact enough over a short horizon
    (integrate's note); over a long one the corrections are no longer small and the reused μ̇ make the
    head a delayed feedback through the link's stiffness: at a fixed lag of 0.15 s and more on bags/gentle
    the head's (a, b) oscillated with growing amplitude (×2 per ~0.1 s, |λ| up to 1e217 N). From
    ``RESOLVE_NS`` on (longer than any measured lag, ``mocap_lag_max`` <= 0.03 s by default), each kept
    μ̇ whose state is not the chain's is solved again at the chain's state with its own τ, and kept.
    """
    if T - t0 < RESOLVE_NS:
        integrate(S, t0, X, o, T)
        return
    I, AT, AM, WK = S[S_I], S[S_AT], S[S_AM], S[S_WK]
    F = S[S_F]
    h, n = I[I_ACC_HEAD], I[I_ACC_LEN]
    j = acc_bisect(S, t0)
    t = t0
    zero = WK[0:8]
    md = F[F_OUT_MD:F_OUT_MD + 8]
    while t < T:
        t_next = AT[h + j + 1] if j + 1 < n else T
        t_next = min(t_next, T)
        if t_next > t:
            if j >= 0:
                row = AM[h + j]
                if t == AT[h + j]:
                    same = True
                    for k in range(M_FLOATS):
                        if X[o + k] != row[AC_X + k]:
                            same = False
                            break
                    if not same and solve_at(M, S, X, o, row[AC_TAU:AC_TAU + 6])[0]:
                        for k in range(8):
                            row[k] = md[k]
                        for k in range(M_FLOATS):
                            row[AC_X + k] = X[o + k]
                step_mean(X, o, row, 0, (t_next - t) * 1e-9)
            else:
                for k in range(8):
                    zero[k] = 0.0
                step_mean(X, o, zero, 0, (t_next - t) * 1e-9)
            t = t_next
        j += 1


# ---------------------------------------------------------------- initialisation
@kernel(types.UniTuple(b1, 2)(MODEL_T, STATE_T, i8, i8))
def initialise_at(M, S, t, row):
    """Start the filter from the pose of pending row ``row``: (model ok, started)."""
    F, I, CF, PF = S[S_F], S[S_I], S[S_CF], S[S_PF]
    if I[I_HAS_CP] == 0:
        return True, False
    sp, sr, _ = sigmas(S)
    mismatch = initialise(M, S, F[F_TENSION], PF[row], 0, F, F_CP, sp, sr, pc_sigma(S), I[I_MARKERS_SEEN] != 0)
    if mismatch != mismatch:
        return False, False
    reach = max(5e-3, 10.0 * (sp + sr * CF[CF_LINK_LENGTH]))
    if mismatch > reach:
        I[I_INFEASIBLE] += 1
        I[I_HAS_X] = 0
        return True, False
    I[I_POSE_UPDATES] = 1
    I[I_WARM] = 0
    I[I_JAC_N] = 0  # the state jumped: the whole Jacobian again at the next estimate
    set_anchor(S, t, F, F_X)
    return True, True


GAP_JUMP_MIN = 0.01  # m: a first pose after a tracking loss this close to the prediction always restarts


@kernel(b1(MODEL_T, STATE_T, i8, f8))
def restart_plausible(M, S, row, sp):
    """Whether the first pose after a tracking loss (pending row ``row``) agrees with the prediction across it.

    The filter restarts from that pose without its χ² gate (restart_after_gap), so a pose fault there (a 4.5 cm
    jump measured 2.6 N of λ on a family recording, issue 20) would become the state. Body position predicted
    by the constraint, R_o = P_C − R R_e(a, b), against the measured one, within 6 σ of the prediction's
    uncertainty and the pose noise (at least GAP_JUMP_MIN).
    """
    F, CF, PF, WK = S[S_F], S[S_CF], S[S_PF], S[S_WK]
    hm = _dyn(S[S_CI][CI_N_MARKERS])[0]  # update_pose's scratch for the Jacobian
    Hm = WK[hm:hm + 6 * 13].reshape((6, 13))
    pred = WK[W_NU6:W_NU6 + 6]
    if not pose_model(M, S, F[F_TENSION], F, F_X, pred, Hm):  # the pose update's own prediction (eq. 11)
        return True
    d2 = 0.0
    for i in range(3):
        d2 += (PF[row, i] - pred[i]) ** 2.0
    s_th = sigma(S, TH, TH + 3) * CF[CF_L_INIT]
    s2 = sp * sp + s_th * s_th + sigma(S, AB, AB + 2) ** 2.0
    if S[S_I][I_PC_FREE]:
        s2 += sigma(S, PC, PC + 3) ** 2.0
    return math.sqrt(d2) <= max(GAP_JUMP_MIN, 6.0 * math.sqrt(s2))


@kernel(types.UniTuple(b1, 2)(MODEL_T, STATE_T, i8, i8))
def restart_after_gap(M, S, t, row):
    """After a tracking loss the pose and P_C fix the shape again, the velocities are kept: (model ok, restarted).

    Over a loss of well under a second the model's prediction keeps the velocities to ~(model error) ×
    gap, so they start at half the warm-up thresholds instead of unknown: no second warm-up.
    """
    F, I, P, CF, PF, WK = S[S_F], S[S_I], S[S_P], S[S_CF], S[S_PF], S[S_WK]
    keep = WK[16:40]  # ω (3), (ȧ, ḃ) (2), P_C (3), P[PC, PC] (9)
    for k in range(3):
        keep[k] = F[F_X + M_W + k]
        keep[5 + k] = F[F_X + M_PC + k]
        for c in range(3):
            keep[8 + 3 * k + c] = P[PC + k, PC + c]
    keep[3], keep[4] = F[F_X + M_ABD], F[F_X + M_ABD + 1]
    pc_free = I[I_PC_FREE] != 0
    sp, sr, _ = sigmas(S)
    mismatch = initialise(M, S, F[F_TENSION], PF[row], 0, keep, 5, sp, sr, pc_sigma(S), pc_free)
    if mismatch != mismatch:
        return False, False
    if mismatch > max(5e-3, 10.0 * (sp + sr * CF[CF_LINK_LENGTH])):
        return True, False
    for k in range(3):
        F[F_X + M_W + k] = keep[k]
    F[F_X + M_ABD], F[F_X + M_ABD + 1] = keep[3], keep[4]
    va = (0.5 * CF[CF_WARM_ANG]) ** 2.0
    vr = (0.5 * CF[CF_WARM_RATE]) ** 2.0
    for k in range(3):
        for c in range(3):
            P[W + k, W + c] = va if k == c else 0.0
    for k in range(2):
        for c in range(2):
            P[ABD + k, ABD + c] = vr if k == c else 0.0
    if pc_free:
        for k in range(3):
            for c in range(3):
                P[PC + k, PC + c] = keep[8 + 3 * k + c]
    I[I_GAP_RESTARTS] += 1
    I[I_JAC_N] = 0
    return True, True


@kernel(b1(MODEL_T, STATE_T, i8, i8))
def auto_contact_point(M, S, t, row):
    """contact_point.auto: P_C from the first markers; False if the model refused the shape.

    A Gauss-Newton fit of (a, b) to the markers (eqs. 3-5, 8) in the body axes of the pose nearest their
    stamp (within 2 ms), started from the linear lateral solution; P_C is the tip's position in world.
    """
    F, I, CF, CI, PF, RPT, RPF, WK = (S[S_F], S[S_I], S[S_CF], S[S_CI], S[S_PF], S[S_RPT], S[S_RPF],
                                      S[S_WK])
    n = CI[CI_N_MARKERS]
    best = -1
    for j in range(I[I_RP_LEN]):
        k = (I[I_RP_HEAD] - I[I_RP_LEN] + j) % RP_CAP  # oldest first
        if abs(RPT[k] - t) <= 2_000_000 and (best < 0 or abs(RPT[k] - t) < abs(RPT[best] - t)):
            best = k
    if best < 0:
        return True
    pos = RPF[best, 0:3]
    R = RPF[best, 3:12]
    y = PF[row]
    base = 64
    mb = WK[base:base + 3 * n].reshape((n, 3))  # markers in body axes
    Re = WK[base + 3 * n:base + 3 * n + 3]
    H = WK[base + 3 * n + 3:base + 3 * n + 9].reshape((3, 2))
    r = WK[base + 3 * n + 9:base + 6 * n + 9].reshape((n, 3))
    J = WK[base + 6 * n + 9:base + 12 * n + 9].reshape((n, 3, 2))
    root_z = CF[CF_ROOT_Z]
    any_used = False
    for i in range(n):
        vis = math.isfinite(y[3 * i]) and math.isfinite(y[3 * i + 1]) and math.isfinite(y[3 * i + 2])
        for c in range(3):  # Rᵀ (P − R_o)
            mb[i, c] = ((y[3 * i] - pos[0]) * R[c] + (y[3 * i + 1] - pos[1]) * R[3 + c]
                        + (y[3 * i + 2] - pos[2]) * R[6 + c]) if vis else math.nan
        any_used = any_used or vis
    if not any_used:
        return True
    if not kinematics(M, 0.0, 0.0, 0.0, Re, H, r, J):
        return False
    # reach: the inextensible link cannot put s_i farther than s_i from its root
    over = -math.inf
    den = 0.0
    sx = sy = 0.0
    for i in range(n):
        if mb[i, 0] == mb[i, 0]:
            s_i = r[i, 2] - root_z  # at (a, b) = 0 the marker sits at its arclength above the root
            d = math.sqrt(mb[i, 0] ** 2.0 + mb[i, 1] ** 2.0 + (mb[i, 2] - root_z) ** 2.0)
            over = max(over, d - s_i)
            phi = J[i, 0, 0]
            den += phi * phi
            sx += phi * mb[i, 0]
            sy += phi * mb[i, 1]
    if over > FIT_RESIDUAL_MAX or not den > 0.0:
        return True
    a, b = sx / den, sy / den
    for _ in range(8):
        if not kinematics(M, 0.0, a, b, Re, H, r, J):
            return False
        j00 = j01 = j11 = g0 = g1 = 0.0
        for i in range(n):
            if mb[i, 0] == mb[i, 0]:
                for c in range(3):
                    e = r[i, c] - mb[i, c]
                    j00 += J[i, c, 0] * J[i, c, 0]
                    j01 += J[i, c, 0] * J[i, c, 1]
                    j11 += J[i, c, 1] * J[i, c, 1]
                    g0 += J[i, c, 0] * e
                    g1 += J[i, c, 1] * e
        det = j00 * j11 - j01 * j01
        if not det > 0.0:
            break
        da = -(j11 * g0 - j01 * g1) / det
        db = -(j00 * g1 - j01 * g0) / det
        a, b = a + da, b + db
        if abs(da) + abs(db) < 1e-10:  # m; far below any marker noise
            break
    if not (math.isfinite(a) and math.isfinite(b)):
        return True
    if not kinematics(M, 0.0, a, b, Re, H, r, J):
        return False
    for i in range(n):
        if mb[i, 0] == mb[i, 0]:
            e = math.sqrt((r[i, 0] - mb[i, 0]) ** 2.0 + (r[i, 1] - mb[i, 1]) ** 2.0 + (r[i, 2] - mb[i, 2]) ** 2.0)
            if e > FIT_RESIDUAL_MAX:
                return True
    k = CI[CI_TIP_INDEX]
    for c in range(3):
        F[F_CP + c] = R[3 * c] * r[k, 0] + R[3 * c + 1] * r[k, 1] + R[3 * c + 2] * r[k, 2] + pos[c]
    I[I_HAS_CP] = 1
    return True


# ---------------------------------------------------------------- corrections
@kernel(b1(MODEL_T, STATE_T, i8, i8), inline=True)
def apply_sample(M, S, t, row):
    """Apply the pending sample of row ``row`` (stamp ``t``) to the filter; False if the model refused it."""
    F, I, CI, PK, PF, WK = S[S_F], S[S_I], S[S_CI], S[S_PK], S[S_PF], S[S_WK]
    kind = PK[row, PK_KIND]
    measure_noise(S, t, kind, row)
    if kind == KIND_MARKERS and I[I_MARKERS_SEEN] == 0:
        I[I_MARKERS_SEEN] = 1
        if I[I_HAS_CP] == 0:
            if not auto_contact_point(M, S, t, row):
                return False
    if I[I_HAS_X] == 0:
        if kind == KIND_POSE:
            return initialise_at(M, S, t, row)[0]
        return True
    T = F[F_TENSION]
    if kind == KIND_TWIST:
        # warm-up only; a twist is stamped mid-window and arrives late: taken at the anchor (velocities
        # change little in a few ms) rather than lost
        if I[I_WARM] == 0:
            y = PF[row]
            vx, vy, vz, wx, wy, wz = y[1], y[2], y[3], y[4], y[5], y[6]
            if y[0] != 0.0:
                Xs = WK[40:56]
                if t <= I[I_T_ANCHOR]:
                    for k in range(9):
                        Xs[k] = F[F_X + k]
                else:
                    for k in range(M_FLOATS):
                        Xs[k] = F[F_ANC + k]
                    integrate(S, I[I_T_ANCHOR], Xs, 0, t)
                R = load33(Xs, 0)
                vx, vy, vz = (R[0] * y[1] + R[3] * y[2] + R[6] * y[3], R[1] * y[1] + R[4] * y[2] + R[7] * y[3],
                              R[2] * y[1] + R[5] * y[2] + R[8] * y[3])
                wx, wy, wz = (R[0] * y[4] + R[3] * y[5] + R[6] * y[6], R[1] * y[4] + R[4] * y[5] + R[7] * y[6],
                              R[2] * y[4] + R[5] * y[5] + R[8] * y[6])
            sig_v, sig_w = twist_sigmas(S)
            if sig_v != sig_v:
                return True
            if t > I[I_T_ANCHOR]:
                move_anchor(S, t)
            ok, _ = update_twist(M, S, F[F_TENSION], vx, vy, vz, wx, wy, wz, sig_v, sig_w)
            if not ok:
                return False
            set_anchor(S, I[I_T_ANCHOR], F, F_X)
        return True
    if t < I[I_T_ANCHOR]:
        I[I_LATE] += 1
        return True
    move_anchor(S, t)
    sp, sr, sm = sigmas(S)
    if kind == KIND_POSE:
        gap = t - (I[I_T_LASTPOSE] if I[I_HAS_LASTPOSE] else t)
        I[I_T_LASTPOSE] = t
        I[I_HAS_LASTPOSE] = 1
        if 0 < gap <= CI[CI_MAX_AGE]:
            F[F_POSE_DT] = 1e-9 * gap
        if gap > REINIT_GAP_NS:
            I[I_HAS_X] = 0
            return initialise_at(M, S, t, row)[0]
        if gap > CI[CI_MAX_AGE]:
            if not restart_plausible(M, S, row, sp):
                # an outlier where the loss ends: the prediction is kept, the next pose (a normal interval
                # later) is gated against it as usual
                I[I_POSE_OUTLIERS] += 1
                I[I_POSE_REJECT_RUN] += 1
                set_anchor(S, t, F, F_X)
                return True
            ok, restarted = restart_after_gap(M, S, t, row)
            if not ok:
                return False
            if not restarted:
                I[I_HAS_X] = 0
                return initialise_at(M, S, t, row)[0]
        ok, accepted = update_pose(M, S, F[F_TENSION], PF[row], 0, sp, sr)
        if not ok:
            return False
        if accepted:
            I[I_POSE_UPDATES] += 1
            floor_adaptation(S, gap * 1e-9, sr)
        elif I[I_POSE_REJECT_RUN] >= REINIT_RUN:
            I[I_REINIT] += 1
            I[I_HAS_X] = 0
            reset_adaptation(S)
            return initialise_at(M, S, t, row)[0]
    else:
        if I[I_PC_FREE] == 0:
            free_contact_point(S, pc_sigma(S))
        n = CI[CI_N_MARKERS]
        Pm = PF[row, 0:3 * n].reshape((n, 3))
        if not update_markers(M, S, T, Pm, sm):
            return False
    set_anchor(S, t, F, F_X)
    return True


@kernel(b1(STATE_T))
def warm_check(S):
    """Warm-up gate: the covariance of (ȧ, ḃ), ω (and P_C when estimated) below the thresholds."""
    I, CF = S[S_I], S[S_CF]
    if I[I_POSE_UPDATES] < 1:
        return False
    return (sigma(S, ABD, ABD + 2) <= CF[CF_WARM_RATE] and sigma(S, W, W + 3) <= CF[CF_WARM_ANG]
            and (I[I_PC_FREE] == 0 or sigma(S, PC, PC + 3) <= CF[CF_WARM_CP]) and sigma(S, AB, AB + 2) <= 5e-3)


# ---------------------------------------------------------------- the F/T step
@kernel(types.Tuple((i8, b1))(MODEL_T, STATE_T, i8, f8_1), inline=True)
def at_wrench(M, S, t, tau):
    """Drive the filter to the F/T stamp ``t`` with ``tau`` (6): (reason code, estimate computed)."""
    F, I, PK, AT, AM, CI = S[S_F], S[S_I], S[S_PK], S[S_AT], S[S_AM], S[S_CI]
    I[I_NEWEST_FT] = t if I[I_HAS_FT] == 0 else max(I[I_NEWEST_FT], t)
    I[I_HAS_FT] = 1
    limit = t - I[I_LAG]
    while I[I_PQ_LEN] > 0 and PK[I[I_PQ_HEAD], PK_T] <= limit:
        row = I[I_PQ_HEAD]
        I[I_PQ_HEAD] += 1
        I[I_PQ_LEN] -= 1
        if not apply_sample(M, S, PK[row, PK_T], row):
            return R_ILL, False
    if I[I_HAS_CP] == 0:
        return R_AWAITING_CP, False
    if I[I_HAS_POSE] == 0:
        return R_NO_POSE, False
    if I[I_HAS_X] == 0 or I[I_HAS_ANCHOR] == 0:
        return R_WARMING_UP, False
    n_acc = I[I_ACC_LEN]
    h = I[I_ACC_HEAD]
    if t < I[I_T_ANCHOR] or (n_acc > 0 and t <= AT[h + n_acc - 1]):
        return R_TOO_OLD, False
    X = F[F_OUT_X:F_OUT_X + M_SIZE]
    if I[I_HAS_HEAD]:
        for k in range(M_FLOATS):
            X[k] = F[F_HEAD + k]
        integrate(S, I[I_T_HEAD], X, 0, t)
    else:
        for k in range(M_FLOATS):
            X[k] = F[F_ANC + k]
        integrate_chain(M, S, I[I_T_ANCHOR], X, 0, t)
    for k in range(3):
        X[M_PC + k] = F[F_ANC + M_PC + k]
    T0 = F[F_TENSION]  # the tension the solve is made at (solve_at moves it to its output)
    ok, ez = solve_at(M, S, X, 0, tau)
    if not ok:
        return R_ILL, False
    F[F_OUT_EZ] = ez
    I[I_LCOV_FRESH] = 1 if lam_cov(M, S, t, X, tau, T0) else 0
    if I[I_LCOV_FRESH] == 0:
        I[I_LCOV_BAD] += 1
    # keep μ̇ (compact the table when it reaches its end)
    if h + n_acc >= AT.shape[0]:
        for r in range(n_acc):
            AT[r] = AT[h + r]
            for c in range(AM.shape[1]):
                AM[r, c] = AM[h + r, c]
        h = 0
        I[I_ACC_HEAD] = 0
    AT[h + n_acc] = t
    for c in range(8):
        AM[h + n_acc, c] = F[F_OUT_MD + c]
    for c in range(6):
        AM[h + n_acc, AC_TAU + c] = tau[c]
    for c in range(M_FLOATS):
        AM[h + n_acc, AC_X + c] = X[c]
    I[I_ACC_LEN] = n_acc + 1
    for k in range(M_FLOATS):
        F[F_HEAD + k] = X[k]
    I[I_HAS_HEAD] = 1
    I[I_T_HEAD] = t
    trim(S)
    if I[I_ACC_LEN] > ACC_KEEP:  # no correction for seconds (then stale anyway): bound the memory
        # the anchor moves to the head: its covariance with it (the reference left it behind; issue 20)
        propagate_cov(S, (t - I[I_T_ANCHOR]) * 1e-9, X[M_W], X[M_W + 1], X[M_W + 2])
        set_anchor(S, t, X, 0)
        trim(S)
    if t - I[I_NEWEST_POSE] > CI[CI_MAX_AGE]:
        return R_STALE_POSE, True
    if I[I_WARM_DIRTY] and I[I_WARM] == 0:  # latched until the filter starts afresh
        I[I_WARM] = 1 if warm_check(S) else 0
        I[I_WARM_DIRTY] = 0
    if I[I_WARM] == 0:
        return R_WARMING_UP, True
    return R_OK, True


@kernel(i8(MODEL_T, STATE_T, i8, f8, f8, f8, f8, f8, f8), inline=True)
def k_wrench(M, S, t, fx, fy, fz, mx, my, mz):
    """One F/T sample (sensor frame, raw) -> the estimate's reason code; λ and the state to F_OUT_*.

    During a tare the handle is released: the model is driven by the deviation from the tare's running
    mean (``CF_REF``), not by the bias being measured; the smoother sees the bias-corrected signal
    throughout, so the end of the tare is no step for it.
    """
    F, CF, CI, WK = S[S_F], S[S_CF], S[S_CI], S[S_WK]
    z = WK[56:62]
    raw = WK[62:68]
    raw[0], raw[1], raw[2], raw[3], raw[4], raw[5] = fx, fy, fz, mx, my, mz
    for i in range(6):
        z[i] = raw[i] - CF[CF_REF + i]
    S[S_I][I_FG_HELD] = 0
    if CI[CI_SMOOTHING]:
        if sm_update(F, S[S_I], S[S_NTF], S[S_NTI], CF, CI, t, z, raw) != 0:
            S[S_I][I_FC_LOST] += 1
            return R_FT_FAULT
        for i in range(6):
            z[i] = F[F_SM_OUT + i]
    for i in range(6):  # the map below subtracts the bias again
        z[i] = z[i] + CF[CF_BIAS + i]
    # τ at the body origin in body axes (eq. 14): F_b = R_s (F_s − b_F), M_b = R_s (M_s − b_M) + r × F_b
    f0, f1, f2 = z[0] - CF[CF_BIAS], z[1] - CF[CF_BIAS + 1], z[2] - CF[CF_BIAS + 2]
    m0, m1, m2 = z[3] - CF[CF_BIAS + 3], z[4] - CF[CF_BIAS + 4], z[5] - CF[CF_BIAS + 5]
    Rs = CF[CF_RS:CF_RS + 9]
    rx, ry, rz = CF[CF_RPOS], CF[CF_RPOS + 1], CF[CF_RPOS + 2]
    Fx = Rs[0] * f0 + Rs[1] * f1 + Rs[2] * f2
    Fy = Rs[3] * f0 + Rs[4] * f1 + Rs[5] * f2
    Fz = Rs[6] * f0 + Rs[7] * f1 + Rs[8] * f2
    tau = F[F_OUT_TAU:F_OUT_TAU + 6]
    tau[0], tau[1], tau[2] = Fx, Fy, Fz
    tau[3] = Rs[0] * m0 + Rs[1] * m1 + Rs[2] * m2 + ry * Fz - rz * Fy
    tau[4] = Rs[3] * m0 + Rs[4] * m1 + Rs[5] * m2 + rz * Fx - rx * Fz
    tau[5] = Rs[6] * m0 + Rs[7] * m1 + Rs[8] * m2 + rx * Fy - ry * Fx
    code, node = at_wrench(M, S, t, tau)
    if not node:
        return code
    lx, ly, lz = F[F_OUT_LAM], F[F_OUT_LAM + 1], F[F_OUT_LAM + 2]
    if not (math.isfinite(lx) and math.isfinite(ly) and math.isfinite(lz)):
        return R_NON_FINITE
    if not F[F_OUT_COND] <= CF[CF_COND_MAX]:
        return R_ILL
    if code != R_OK:
        return code
    # R_o from the constraint (eq. 11): P_C − R (a, b, R_e,z)
    X = F[F_OUT_X:F_OUT_X + M_SIZE]
    a, b, ez = X[M_AB], X[M_AB + 1], F[F_OUT_EZ]
    for i in range(3):
        F[F_OUT_POS + i] = X[M_PC + i] - (X[M_R + 3 * i] * a + X[M_R + 3 * i + 1] * b + X[M_R + 3 * i + 2] * ez)
    if S[S_I][I_FG_HELD] != 0:
        S[S_I][I_FC_PREDICTED] += 1
    return R_OK


# ---------------------------------------------------------------- packing (layout.py): four arrays per call
@kernel(f8_1(f8_1, i8_1, i8))
def _f1(B, H, k):
    return B[H[3 * k]:H[3 * k] + H[3 * k + 1]]


@kernel(f8_2(f8_1, i8_1, i8))
def _f2(B, H, k):
    return B[H[3 * k]:H[3 * k] + H[3 * k + 1] * H[3 * k + 2]].reshape((H[3 * k + 1], H[3 * k + 2]))


@kernel(i8_1(i8_1, i8))
def _i1(H, k):
    return H[H[3 * k]:H[3 * k] + H[3 * k + 1]]


@kernel(i8_2(i8_1, i8))
def _i2(H, k):
    return H[H[3 * k]:H[3 * k] + H[3 * k + 1] * H[3 * k + 2]].reshape((H[3 * k + 1], H[3 * k + 2]))


@kernel(STATE_T(f8_1, i8_1))
def state_views(SF, SI):
    """The state tuple as views of its two buffers (no copy)."""
    return (_f1(SF, SI, 0), _i1(SI, 1), _f2(SF, SI, 2), _f2(SF, SI, 3), _i2(SI, 4), _i2(SI, 5), _f2(SF, SI, 6),
            _i1(SI, 7), _f2(SF, SI, 8), _i1(SI, 9), _f2(SF, SI, 10), _f1(SF, SI, 11), _i1(SI, 12),
            _f1(SF, SI, 13), _i1(SI, 14), _f1(SF, SI, 15), _i1(SI, 16))


@kernel(MODEL_T(f8_1, i8_1))
def model_views(MF, MI):
    """The model tuple (lk, tgrid, ctab, cdtab, atab, adtab, wa, axw2, arcl, K) as views of its buffer."""
    return (_f1(MF, MI, 0), _f1(MF, MI, 1), _f2(MF, MI, 2), _f2(MF, MI, 3), _f2(MF, MI, 4), _f2(MF, MI, 5),
            _f1(MF, MI, 6), _f2(MF, MI, 7), _f1(MF, MI, 8), _f1(MF, MI, 9))


@kernel(types.void(f8_1, i8_1, f8_1, i8_1))
def e_reset(MF, MI, SF, SI):
    """:func:`k_reset` on the packed arrays."""
    k_reset(model_views(MF, MI), state_views(SF, SI))


@kernel(types.void(f8_1, i8_1, f8_1, i8_1, i8, f8, f8, f8, f8, f8, f8, f8, f8))
def e_pose(MF, MI, SF, SI, t, px, py, pz, qx, qy, qz, qw, nq):
    """:func:`k_pose` on the packed arrays."""
    k_pose(model_views(MF, MI), state_views(SF, SI), t, px, py, pz, qx, qy, qz, qw, nq)


@kernel(types.void(f8_1, i8_1, f8_1, i8_1, i8, f8_2, b1))
def e_markers(MF, MI, SF, SI, t, P, visible):
    """:func:`k_markers` on the packed arrays."""
    k_markers(model_views(MF, MI), state_views(SF, SI), t, P, visible)


@kernel(types.void(f8_1, i8_1, f8_1, i8_1, i8, b1, f8, f8, f8, f8, f8, f8))
def e_twist(MF, MI, SF, SI, t, world, vx, vy, vz, wx, wy, wz):
    """:func:`k_twist` on the packed arrays."""
    k_twist(model_views(MF, MI), state_views(SF, SI), t, world, vx, vy, vz, wx, wy, wz)


@kernel(i8(f8_1, i8_1, f8_1, i8_1, i8, f8, f8, f8, f8, f8, f8))
def e_wrench(MF, MI, SF, SI, t, fx, fy, fz, mx, my, mz):
    """:func:`k_wrench` on the packed arrays."""
    return k_wrench(model_views(MF, MI), state_views(SF, SI), t, fx, fy, fz, mx, my, mz)
