"""The error-state Kalman filter of the pinned rig, compiled: body + link as one system (see fusion.py).

The tip is pinned at P_C (eq. 11, Ω = R R_e(a, b) + R_o − P_C = 0), so the body pose and the link
shape are not independent: with minimal coordinates

    x = (R, a, b, ω, ȧ, ḃ, P_C)        R_o = P_C − R R_e(a, b)        V_o = R_e × ω − H (ȧ, ḃ)

(V_o from Ω̇ = 0, eq. 20 once integrated; H = ∂R_e/∂(a, b), eq. 43a) the constraint holds by
construction, and the constrained model (eqs. 19-20, ``model.solve``) gives the accelerations
μ̇ = (V̇_o, ω̇, ä, b̈) from the measured input wrench. The mean is propagated with them at every F/T
sample and corrected at every mocap sample with whatever evidence is there:

* the body pose (R_o, R): R_o = P_C − R R_e(a, b), the constraint as a measurement (:func:`update_pose`);
* each visible link marker: p_i = P_C + R (r_i(a, b) − R_e(a, b)) (eq. 8 at s_i, :func:`update_markers`);
* during the warm-up only, the tracker's twist (:func:`update_twist`): it is differenced from the same
  noisy poses, so it is no independent evidence once the filter knows the velocities.

Error state (13): δθ (R = R̂ Exp(δθ), body axes), δa, δb, δω, δȧ, δḃ, δP_C. The covariance uses the
kinematic (constant-velocity) transition between mocap samples with white accelerations q (m²/s³,
rad²/s³), scaled online until the pose innovations are white (the mean of their six components' lag-1
autocorrelations, trimmed by the largest and the smallest, is zero).
Every array is the caller's (``S``, layout.py); nothing is allocated.
"""

from __future__ import annotations

import math

from numba import types

from flexmanip_estimator.estimation.kernel.jit import b1, f8, f8_1, f8_2, i8, kernel
from flexmanip_estimator.estimation.kernel.layout import (
    AB,
    ABD,
    CF_L_INIT,
    CI_N_MARKERS,
    F_C0,
    F_C1,
    F_CM_R,
    F_CM_V,
    F_EPREV,
    F_MK_EX,
    F_PE_P,
    F_PE_R,
    F_PE_RUN,
    F_QSCALE,
    F_RHO,
    I_HAS_EPREV,
    I_HAS_X,
    I_MARKER_OUTLIERS,
    I_PC_FREE,
    I_POSE_OUTLIERS,
    I_POSE_REJECT_RUN,
    I_UPDATES,
    M_AB,
    M_ABD,
    M_PC,
    M_R,
    M_W,
    NX,
    PC,
    S_CF,
    S_CI,
    S_F,
    S_I,
    S_P,
    S_WK,
    STATE_T,
    TH,
    W,
)
from flexmanip_estimator.estimation.kernel.model import clamp_ab, kinematics, tip_z_c
from flexmanip_estimator.estimation.kernel.model_data import MODEL_T
from flexmanip_estimator.estimation.kernel.so3 import load33, mul33, so3_exp, so3_log, store33

CHI2_POSE = 36.0  # 6 dof: p ≈ 1e-5 outside for a consistent filter; a pose beyond it is an outlier
CHI2_MARKER = 25.0  # 3 dof, p ≈ 1.5e-5
Q_AB0, Q_W0, Q_PC = 1e-2, 0.2, 1e-12  # prior white-acceleration intensities (adapted with one factor)
ADAPT_ALPHA, ADAPT_GAIN = 0.02, 0.2
# eq. PE / MK's robust (Huber-type) bound: an innovation counts in the model-error averages with at most this many
# times its predicted variance per axis (χ²(3) beyond 27 has p ≈ 6e-6), so an outlier moves them by a bounded step
HUBER_C = 9.0
PE_WARM = 10  # updates after an initialisation before eq. PE learns: until then P is the prior's over-bound
PF_SHARE = 1.0 / 9.0  # eq. PF: the pose position's floor, this share of the markers' model error r_mk (σ: a third)
# The scale's floor (issue 20): the body's rotation filter never gets slower than TAU_MAX. A constant-velocity
# filter of white acceleration q with measurements of noise σ² every T has the time constant
# T / √Λ, Λ = √(q T³) / σ (the tracking index), so TAU_MAX bounds q ≥ T σ² / TAU_MAX⁴, with σ the pose's
# measured rotation noise: a long rest cannot adapt it away from what the next motion needs.
TAU_MAX = 0.1  # s: a vehicle changes its rotation rate within this (attitude bandwidth >= 10 rad/s)
CM_V0 = 12.0  # the variance of a χ²(6): the NIS terms of a consistent filter, the prior of F_CM_V
SV0, SW0 = 0.5, 2.0  # m/s, rad/s: the velocities' σ at initialisation (unknown)

# scratch memory WK (the dynamic part after W_DYN is sized by the number of markers n)
W_A13, W_B13, W_C13 = 0, 169, 338
W_DX = 507
W_RE, W_H, W_V = 520, 523, 529
W_NU6, W_RN6, W_E6 = 532, 538, 544
W_DYN = 550


def wk_size(n: int) -> int:
    """Floats of scratch memory for ``n`` markers."""
    mx = max(6, 3 * n)
    return W_DYN + 13 * mx * 3 + 3 * mx * mx + 2 * mx + n * 3 + n * 6 + 3 * n * 13


@kernel(types.UniTuple(i8, 11)(i8))
def _dyn(n):
    """Offsets of the dynamic scratch: HM, PHT, SM, SI, KG, NU, RN, R, J, CH (Cholesky), HA (all markers' H)."""
    mx = max(6, 3 * n)
    hm = W_DYN
    pht = hm + mx * 13
    sm = pht + 13 * mx
    si = sm + mx * mx
    kg = si + mx * mx
    nu = kg + 13 * mx
    rn = nu + mx
    r = rn + mx
    j = r + n * 3
    ch = j + n * 6
    ha = ch + mx * mx
    return hm, pht, sm, si, kg, nu, rn, r, j, ch, ha


# ---------------------------------------------------------------- kinematics
@kernel(b1(MODEL_T, f8, f8, f8, f8_1, f8_2))
def tip(M, T, a, b, Re, H):
    """R_e (3,) (eq. 8) and H = ∂R_e/∂(a, b) (3, 2) (eq. 43a) at (a, b); False beyond the link's reach."""
    ok, ez, c = tip_z_c(M, T, a, b)
    Re[0], Re[1], Re[2] = a, b, ez
    H[0, 0], H[0, 1], H[1, 0], H[1, 1] = 1.0, 0.0, 0.0, 1.0
    H[2, 0], H[2, 1] = -c * a, -c * b
    return ok


@kernel(b1(MODEL_T, STATE_T, f8, f8_1, i8, f8_1, f8_2))
def pose_model(M, S, T, X, o, pred, Hm):
    """Predicted body position R_o = P_C − R R_e(a, b) of the mean ``X[o:]`` (eq. 11 solved for R_o).

    ``Hm`` gets its Jacobian (6, 13) of (R_o, rotation) with respect to the error state (rotation rows: δθ).
    """
    WK = S[S_WK]
    Re = WK[W_RE:W_RE + 3]
    H = WK[W_H:W_H + 6].reshape((3, 2))
    ok = tip(M, T, X[o + M_AB], X[o + M_AB + 1], Re, H)
    for i in range(6):
        for k in range(NX):
            Hm[i, k] = 0.0
    for i in range(3):
        Hm[i, PC + i] = 1.0
        Hm[3 + i, TH + i] = 1.0
    r = o + M_R
    for i in range(3):
        R0, R1, R2 = X[r + 3 * i], X[r + 3 * i + 1], X[r + 3 * i + 2]
        # R skew(R_e), skew(v) = [[0, -z, y], [z, 0, -x], [-y, x, 0]]
        Hm[i, TH] = R1 * Re[2] - R2 * Re[1]
        Hm[i, TH + 1] = -R0 * Re[2] + R2 * Re[0]
        Hm[i, TH + 2] = R0 * Re[1] - R1 * Re[0]
        Hm[i, AB] = -(R0 * H[0, 0] + R1 * H[1, 0] + R2 * H[2, 0])
        Hm[i, AB + 1] = -(R0 * H[0, 1] + R1 * H[1, 1] + R2 * H[2, 1])
        pred[i] = X[o + M_PC + i] - (R0 * Re[0] + R1 * Re[1] + R2 * Re[2])
    return ok


@kernel(b1(MODEL_T, STATE_T, f8, f8_1, i8, f8_2, f8_2))
def marker_model(M, S, T, X, o, h, Hs):
    """Predicted markers p_i = P_C + R (r_i − R_e) (n, 3) of the mean ``X[o:]`` (eq. 8 at s_i, pinned tip).

    Their Jacobians go to row 3 i + j of ``Hs`` (3 n, 13), marker i's axis j.
    """
    WK = S[S_WK]
    n = S[S_CI][CI_N_MARKERS]
    ro, jo = _dyn(n)[7:9]
    Re = WK[W_RE:W_RE + 3]
    H = WK[W_H:W_H + 6].reshape((3, 2))
    r = WK[ro:ro + 3 * n].reshape((n, 3))
    J = WK[jo:jo + 6 * n].reshape((n, 3, 2))
    ok = kinematics(M, T, X[o + M_AB], X[o + M_AB + 1], Re, H, r, J)
    R = X[o + M_R:o + M_R + 9]
    for m in range(n):
        d0, d1, d2 = r[m, 0] - Re[0], r[m, 1] - Re[1], r[m, 2] - Re[2]
        for i in range(3):
            R0, R1, R2 = R[3 * i], R[3 * i + 1], R[3 * i + 2]
            row = 3 * m + i
            for k in range(NX):
                Hs[row, k] = 0.0
            # -(R skew(d))
            Hs[row, TH] = -(R1 * d2 - R2 * d1)
            Hs[row, TH + 1] = -(-R0 * d2 + R2 * d0)
            Hs[row, TH + 2] = -(R0 * d1 - R1 * d0)
            # R (J − H)
            Hs[row, AB] = (R0 * (J[m, 0, 0] - H[0, 0]) + R1 * (J[m, 1, 0] - H[1, 0])
                           + R2 * (J[m, 2, 0] - H[2, 0]))
            Hs[row, AB + 1] = (R0 * (J[m, 0, 1] - H[0, 1]) + R1 * (J[m, 1, 1] - H[1, 1])
                               + R2 * (J[m, 2, 1] - H[2, 1]))
            Hs[row, PC + i] = 1.0
            h[m, i] = X[o + M_PC + i] + (d0 * R0 + d1 * R1 + d2 * R2)
    return ok


# ---------------------------------------------------------------- propagation
@kernel(types.void(f8_1, i8, f8_1, i8, f8))
def step_mean(X, o, mu, mo, dt):
    """Mean ``X[o:o + 16]`` after ``dt`` (s) with constant accelerations μ̇ = ``mu[mo:mo + 8]`` (eq. 19's solution).

    ω and (ȧ, ḃ) change linearly, (a, b) quadratically, R by the midpoint rotation (exact for ω̇ ∥ ω).
    """
    wdx, wdy, wdz, add, bdd = mu[mo + 3], mu[mo + 4], mu[mo + 5], mu[mo + 6], mu[mo + 7]
    wx, wy, wz = X[o + M_W], X[o + M_W + 1], X[o + M_W + 2]
    nx, ny, nz = wx + dt * wdx, wy + dt * wdy, wz + dt * wdz
    h = 0.5 * dt
    store33(X, o + M_R, mul33(load33(X, o + M_R), so3_exp((wx + nx) * h, (wy + ny) * h, (wz + nz) * h)))
    h2 = 0.5 * dt * dt
    a, b, ad, bd = X[o + M_AB], X[o + M_AB + 1], X[o + M_ABD], X[o + M_ABD + 1]
    X[o + M_AB] = a + dt * ad + h2 * add
    X[o + M_AB + 1] = b + dt * bd + h2 * bdd
    X[o + M_W], X[o + M_W + 1], X[o + M_W + 2] = nx, ny, nz
    X[o + M_ABD] = ad + dt * add
    X[o + M_ABD + 1] = bd + dt * bdd


@kernel(types.void(f8_2))
def symmetrise(P):
    """P ← ½ (P + Pᵀ)."""
    n = P.shape[0]
    for i in range(n):
        for k in range(i + 1, n):
            v = 0.5 * (P[i, k] + P[k, i])
            P[i, k] = v
            P[k, i] = v
        P[i, i] = 0.5 * (P[i, i] + P[i, i])


@kernel(types.void(f8_2, f8_2, f8_2, f8_2))
def sandwich(A, P, T, out):
    """``out`` = A P Aᵀ (13 x 13) through ``T`` = A P; ``out`` may be ``P`` (it is read only in the first product)."""
    for i in range(NX):
        for k in range(NX):
            s = 0.0
            for j in range(NX):
                s += A[i, j] * P[j, k]
            T[i, k] = s
    for i in range(NX):
        for k in range(NX):
            s = 0.0
            for j in range(NX):
                s += T[i, j] * A[k, j]
            out[i, k] = s


@kernel(types.void(STATE_T, f8, f8, f8, f8))
def propagate_cov(S, dt, wx, wy, wz):
    """Covariance over ``dt`` (s): constant-velocity transition, white accelerations."""
    if dt <= 0.0:
        return
    F, I, P, WK = S[S_F], S[S_I], S[S_P], S[S_WK]
    Ft = WK[W_A13:W_A13 + 169].reshape((13, 13))
    A = WK[W_B13:W_B13 + 169].reshape((13, 13))
    for i in range(NX):
        for k in range(NX):
            Ft[i, k] = 1.0 if i == k else 0.0
    E = so3_exp(-wx * dt, -wy * dt, -wz * dt)
    for i in range(3):
        for k in range(3):
            Ft[i, k] = E[3 * i + k]
    Ft[0, 5] = Ft[1, 6] = Ft[2, 7] = dt  # δθ += δω dt
    Ft[3, 8] = Ft[4, 9] = dt  # δ(a, b) += δ(ȧ, ḃ) dt
    sandwich(Ft, P, A, P)  # P = F P Fᵀ
    qs = F[F_QSCALE]
    qa, qw = Q_AB0 * qs, Q_W0 * qs
    d3, d2 = dt**3.0 / 3.0, dt * dt / 2.0
    # white accelerations: q (dt³/3, dt²/2, dt) on the (position, cross, velocity) diagonals
    for i in range(3):
        P[TH + i, TH + i] += qw * d3
        P[TH + i, W + i] += qw * d2
        P[W + i, TH + i] += qw * d2
        P[W + i, W + i] += qw * dt
    for i in range(2):
        P[AB + i, AB + i] += qa * d3
        P[AB + i, ABD + i] += qa * d2
        P[ABD + i, AB + i] += qa * d2
        P[ABD + i, ABD + i] += qa * dt
    if I[I_PC_FREE]:
        for i in range(3):
            P[PC + i, PC + i] += Q_PC * dt
    symmetrise(P)


# ---------------------------------------------------------------- small linear algebra
@kernel(b1(f8_2, f8_2, i8))
def spd_inverse(A, Ai, m):
    """``Ai[:m, :m]`` = A⁻¹ of the symmetric positive definite ``A[:m, :m]`` (Cholesky); False if not SPD.

    ``A`` is overwritten by its Cholesky factor.
    """
    for j in range(m):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        if not s > 0.0:
            return False
        d = math.sqrt(s)
        A[j, j] = d
        for i in range(j + 1, m):
            s = A[i, j]
            for k in range(j):
                s -= A[i, k] * A[j, k]
            A[i, j] = s / d
    # columns of the inverse: L Lᵀ x = e_c
    for c in range(m):
        for i in range(m):  # forward: L y = e_c (y stored in Ai[:, c])
            s = 1.0 if i == c else 0.0
            for k in range(i):
                s -= A[i, k] * Ai[k, c]
            Ai[i, c] = s / A[i, i]
        for i in range(m - 1, -1, -1):  # back: Lᵀ x = y
            s = Ai[i, c]
            for k in range(i + 1, m):
                s -= A[k, i] * Ai[k, c]
            Ai[i, c] = s / A[i, i]
    for i in range(m):  # exactly symmetric
        for k in range(i + 1, m):
            v = 0.5 * (Ai[i, k] + Ai[k, i])
            Ai[i, k] = v
            Ai[k, i] = v
    return True


@kernel(types.void(STATE_T, f8_2, i8, f8_1, f8_1, f8_2, f8_2))
def innovation_cov(S, Hm, m, rn, unused, PHt, Sm):
    """PHt = P Hᵀ (13, m) and Sm = H P Hᵀ + diag(rn) (m, m) for the first ``m`` rows of ``Hm``."""
    P = S[S_P]
    for i in range(NX):
        for r in range(m):
            s = 0.0
            for k in range(NX):
                s += P[i, k] * Hm[r, k]
            PHt[i, r] = s
    for r in range(m):
        for c in range(m):
            s = 0.0
            for k in range(NX):
                s += Hm[r, k] * PHt[k, c]
            Sm[r, c] = s
        Sm[r, r] += rn[r]


@kernel(b1(MODEL_T, STATE_T, f8, f8_1, i8, f8_1))
def retract(M, S, T, X, o, dx):
    """The mean ``X[o:]`` moved by the error-state vector ``dx`` (13): R ← R Exp(δθ), the rest added."""
    I = S[S_I]
    if dx[0] * dx[0] + dx[1] * dx[1] + dx[2] * dx[2] > 0:
        # one Newton step of the polar decomposition keeps R orthonormal to rounding (R Exp(δθ) is already
        # orthonormal to ~1e-16 each time: only the accumulated drift has to go)
        R = mul33(load33(X, o + M_R), so3_exp(dx[0], dx[1], dx[2]))
        G = mul33((R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8]), R)  # RᵀR
        E = (1.5 - 0.5 * G[0], -0.5 * G[1], -0.5 * G[2],
             -0.5 * G[3], 1.5 - 0.5 * G[4], -0.5 * G[5],
             -0.5 * G[6], -0.5 * G[7], 1.5 - 0.5 * G[8])
        store33(X, o + M_R, mul33(R, E))
    a, b = clamp_ab(M, T, X[o + M_AB] + dx[AB], X[o + M_AB + 1] + dx[AB + 1])
    X[o + M_AB], X[o + M_AB + 1] = a, b
    if I[I_PC_FREE]:
        for i in range(3):
            X[o + M_PC + i] += dx[PC + i]
    for i in range(3):
        X[o + M_W + i] += dx[W + i]
    for i in range(2):
        X[o + M_ABD + i] += dx[ABD + i]
    return True


@kernel(b1(MODEL_T, STATE_T, f8, f8_2, i8, f8_1, f8_1, f8_2, f8_2))
def kalman(M, S, T, Hm, m, nu, rn, PHt, Si):
    """Correct the mean with innovation ``nu``, Jacobian ``Hm`` (first m rows), variances ``rn`` (diagonal R).

    PHt = P Hᵀ and Si = S⁻¹ come from the caller (its gate needed them); Joseph form (stays symmetric
    positive). False beyond the link's reach.
    """
    F, I, P, WK = S[S_F], S[S_I], S[S_P], S[S_WK]
    n = S[S_CI][CI_N_MARKERS]
    kg = _dyn(n)[4]
    mx = max(6, 3 * n)
    K = WK[kg:kg + 13 * mx].reshape((13, mx))
    A = WK[W_A13:W_A13 + 169].reshape((13, 13))
    B = WK[W_B13:W_B13 + 169].reshape((13, 13))
    C = WK[W_C13:W_C13 + 169].reshape((13, 13))
    dx = WK[W_DX:W_DX + 13]
    pc_free = I[I_PC_FREE] != 0
    for i in range(NX):
        for c in range(m):
            s = 0.0
            for k in range(m):
                s += PHt[i, k] * Si[k, c]
            K[i, c] = 0.0 if (not pc_free and i >= PC) else s
    for i in range(NX):
        s = 0.0
        for c in range(m):
            s += K[i, c] * nu[c]
        dx[i] = s
    # A = I − K H
    for i in range(NX):
        for k in range(NX):
            s = 0.0
            for c in range(m):
                s += K[i, c] * Hm[c, k]
            A[i, k] = (1.0 if i == k else 0.0) - s
    # P = A P Aᵀ + (K rn) Kᵀ
    sandwich(A, P, B, C)
    for i in range(NX):
        for k in range(NX):
            t = 0.0
            for c in range(m):
                t += (K[i, c] * rn[c]) * K[k, c]
            C[i, k] = C[i, k] + t
    for i in range(NX):
        for k in range(NX):
            P[i, k] = C[i, k]
    symmetrise(P)
    I[I_UPDATES] += 1
    return retract(M, S, T, F, 0, dx)


# ---------------------------------------------------------------- corrections
@kernel(f8(f8, f8, f8, f8), inline=True)
def bounded_excess(nn, ss, hph, v):
    """Eqs. PE and MK's term of one 3-vector innovation: (min(|ν|², C tr S) − tr H P Hᵀ) / 3 − σ² (per axis).

    ``nn`` = |ν|², ``ss`` = tr S (its predicted covariance, H P Hᵀ + the measurement's variance), ``hph`` =
    tr H P Hᵀ, ``v`` = σ² the measured noise; C = HUBER_C bounds what one outlier adds.
    """
    return (min(nn, HUBER_C * ss) - hph) / 3.0 - v


@kernel(f8(f8_1, f8_2, f8_1, i8, f8), inline=True)
def pose_excess(nu, Sm, rn, o, v):
    """Eq. PE's term of the pose block ``o:o+3`` (:func:`bounded_excess`).

    ``nu`` the pose innovation, ``Sm`` its predicted covariance H P Hᵀ + diag(rn), ``v`` = σ_b².
    """
    nn = nu[o] * nu[o] + nu[o + 1] * nu[o + 1] + nu[o + 2] * nu[o + 2]
    ss = Sm[o, o] + Sm[o + 1, o + 1] + Sm[o + 2, o + 2]
    return bounded_excess(nn, ss, ss - 3.0 * rn[o], v)


@kernel(types.void(f8_1, f8_1, f8_2, f8_1, f8, f8), inline=True)
def pose_model_error(F, nu, Sm, rn, vp, vr):
    """Eq. PE: the pose's model error per axis, position (F_PE_P, m²) and rotation (F_PE_R, rad²).

    Covariance matching (Myers & Tapley 1976) of the pose innovation ``nu`` (6) with its predicted covariance
    ``Sm`` = H P Hᵀ + (σ² + r_pe) I: E[ν_b ν_bᵀ] = H_b P H_bᵀ + (σ_b² + r_pe,b) I per block b (position,
    rotation), so r_pe,b ← r_pe,b + α ((min(|ν_b|², C tr S_b) − tr H_b P H_bᵀ) / 3 − σ_b² − r_pe,b). Every pose
    counts, the gated-out ones too (what the model does not describe is learnt even when it is larger than
    the gate), each by at most C = HUBER_C times its predicted variance: one outlier moves r_pe by at most
    α (C − 1) tr S_b / 3 and a burst of them is forgotten at the rate α once it ends.
    """
    for b in range(2):
        v = vp if b == 0 else vr
        j = F_PE_P if b == 0 else F_PE_R
        # bounded below by −σ²: the measurement's part of the innovation variance, σ² + r_pe, is not negative (an
        # over-bounding P, as after an initialisation, cannot drive r_pe far below zero and hold it there)
        F[j] = max(F[j] + ADAPT_ALPHA * (pose_excess(nu, Sm, rn, 3 * b, v) - F[j]), -v)


@kernel(types.Tuple((b1, b1))(MODEL_T, STATE_T, f8, f8_1, i8, f8, f8))
def update_pose(M, S, T, Y, yo, sig_p, sig_r):
    """Correct with a body pose (position ``Y[yo:yo+3]``, R ``Y[yo+3:yo+12]``); returns (model ok, accepted).

    The pose innovations' whiteness tunes the process noise (Mehra 1970): an optimal filter's are white;
    one that trusts the model too little (q too large) has negatively correlated successive innovations,
    one that trusts it too much (model error, q too small) positively correlated ones. Per component, and the
    mean of the middle four of the six decides: a slow bias of the measurement model in one component does not.
    """
    F, I, WK = S[S_F], S[S_I], S[S_WK]
    n = S[S_CI][CI_N_MARKERS]
    hm, pht, sm, si = _dyn(n)[:4]
    Hm = WK[hm:hm + 6 * 13].reshape((6, 13))
    PHt = WK[pht:pht + 13 * 6].reshape((13, 6))
    Sm = WK[sm:sm + 36].reshape((6, 6))
    Si = WK[si:si + 36].reshape((6, 6))
    nu = WK[W_NU6:W_NU6 + 6]
    rn = WK[W_RN6:W_RN6 + 6]
    e = WK[W_E6:W_E6 + 6]
    if not pose_model(M, S, T, F, 0, nu, Hm):
        return False, False
    for i in range(3):
        nu[i] = Y[yo + i] - nu[i]
    R = load33(F, M_R)
    Rm = load33(Y, yo + 3)
    lx, ly, lz = so3_log(mul33((R[0], R[3], R[6], R[1], R[4], R[7], R[2], R[5], R[8]), Rm))
    nu[3], nu[4], nu[5] = lx, ly, lz
    vp, vr = sig_p * sig_p, sig_r * sig_r
    xp, xr = max(F[F_PE_P], 0.0), max(F[F_PE_R], 0.0)  # + the pose's model error (eq. PE)
    # eq. PF: the position no better than the link's first-mode model resolves the link (r_mk, eq. MK)
    pp = max(vp + xp, PF_SHARE * F[F_MK_EX])
    for i in range(3):
        rn[i] = pp
        rn[3 + i] = vr + xr
    innovation_cov(S, Hm, 6, rn, rn, PHt, Sm)
    for i in range(6):
        e[i] = Sm[i, i]
    for i in range(6):
        for k in range(6):
            Si[i, k] = Sm[i, k]
    C = WK[W_C13:W_C13 + 36].reshape((6, 6))
    for i in range(6):
        for k in range(6):
            C[i, k] = Sm[i, k]
    if not spd_inverse(C, Si, 6):
        nis = math.inf
    else:
        nis = 0.0
        for i in range(6):
            s = 0.0
            for k in range(6):
                s += nu[k] * Si[k, i]
            nis += s * nu[i]
    if I[I_UPDATES] >= PE_WARM:
        pose_model_error(F, nu, Sm, rn, vp, vr)
    if not nis <= CHI2_POSE:
        I[I_POSE_OUTLIERS] += 1
        I[I_POSE_REJECT_RUN] += 1
        for b in range(2):  # the run's bounded excess (eq. PE's term): a re-initialisation after it seeds eq. PE
            F[F_PE_RUN + b] += pose_excess(nu, Sm, rn, 3 * b, vp if b == 0 else vr)
        return True, False
    I[I_POSE_REJECT_RUN] = 0
    F[F_PE_RUN] = F[F_PE_RUN + 1] = 0.0
    if not kalman(M, S, T, Hm, 6, nu, rn, PHt, Si):
        return False, True
    # the whiteness statistic per component and its mean over the middle four of the six (issue 21). An error of the
    # measurement model that varies slowly (an error of P_C, the link's shape between the markers and the pose) keeps
    # a component correlated at every lag, which no white q removes; in the pooled ratio of before it raised q for
    # all of them (a 0.4 mm slow height bias drove q to its clamp, 1e7x; test_whiteness_bias.py). The trimmed mean
    # follows the components the process noise explains (the median of the six did too, but its noise let q wander
    # 3.4x between two seeds of a long rest, test_ft_faults.py).
    a = ADAPT_ALPHA
    has_prev = I[I_HAS_EPREV] != 0
    c0_prev = 0.0  # the pooled NIS average Σ_i F_C0[i] before this pose (λ's covariance matching below)
    c00 = 0.0
    cr = 0.0
    for i in range(6):
        c0_prev += F[F_C0 + i]
        cr += (vp if i < 3 else vr) / e[i]  # the measured noise part (eq. CM's input, without eq. PE)
        ei = nu[i] / math.sqrt(e[i])
        c00 += ei * ei
        F[F_C0 + i] += a * (ei * ei - F[F_C0 + i])
        if has_prev:
            F[F_C1 + i] += a * (ei * F[F_EPREV + i] - F[F_C1 + i])
        e[i] = ei
        r = F[F_C1 + i] / max(F[F_C0 + i], 1e-12)
        j = i
        while j > 0 and F[F_RHO + j - 1] > r:  # insertion into the sorted ratios
            F[F_RHO + j] = F[F_RHO + j - 1]
            j -= 1
        F[F_RHO + j] = r
    # λ's covariance matching (fusion.cm_scale): the spread of the NIS terms about their pooled average, and the noise
    # part of the same innovations averaged alike (the first one taken as is: the pooled average's prior, a consistent
    # filter, then weighs as much in both)
    F[F_CM_V] += a * ((c00 - c0_prev) ** 2.0 - F[F_CM_V])
    F[F_CM_R] = cr if F[F_CM_R] < 0.0 else F[F_CM_R] + a * (cr - F[F_CM_R])
    for i in range(6):
        F[F_EPREV + i] = e[i]
    I[I_HAS_EPREV] = 1
    rho = 0.25 * (F[F_RHO + 1] + F[F_RHO + 2] + F[F_RHO + 3] + F[F_RHO + 4])  # the six trimmed by one each side
    F[F_QSCALE] = min(max(F[F_QSCALE] * math.exp(ADAPT_GAIN * rho), 1e-6), 1e4)
    return True, True


@kernel(types.Tuple((b1, b1))(MODEL_T, STATE_T, f8, f8, f8, f8, f8, f8, f8, f8, f8))
def update_twist(M, S, T, vx, vy, vz, wx, wy, wz, sig_v, sig_w):
    """Correct the velocities with a body twist (V_o, ω), body axes (warm-up only); (model ok, accepted).

    V_o = R_e × ω − H (ȧ, ḃ) (the velocity constraint); gated like a pose.
    """
    F, WK = S[S_F], S[S_WK]
    n = S[S_CI][CI_N_MARKERS]
    hm, pht, sm, si = _dyn(n)[:4]
    Hm = WK[hm:hm + 6 * 13].reshape((6, 13))
    PHt = WK[pht:pht + 13 * 6].reshape((13, 6))
    Sm = WK[sm:sm + 36].reshape((6, 6))
    Si = WK[si:si + 36].reshape((6, 6))
    nu = WK[W_NU6:W_NU6 + 6]
    rn = WK[W_RN6:W_RN6 + 6]
    Re = WK[W_RE:W_RE + 3]
    H = WK[W_H:W_H + 6].reshape((3, 2))
    if not tip(M, T, F[M_AB], F[M_AB + 1], Re, H):
        return False, False
    sw0, sw1, sw2 = F[M_W], F[M_W + 1], F[M_W + 2]
    ad, bd = F[M_ABD], F[M_ABD + 1]
    # pred = [R_e × ω − H (ȧ, ḃ), ω]
    p0 = (Re[1] * sw2 - Re[2] * sw1) - (H[0, 0] * ad + H[0, 1] * bd)
    p1 = (Re[2] * sw0 - Re[0] * sw2) - (H[1, 0] * ad + H[1, 1] * bd)
    p2 = (Re[0] * sw1 - Re[1] * sw0) - (H[2, 0] * ad + H[2, 1] * bd)
    nu[0], nu[1], nu[2] = vx - p0, vy - p1, vz - p2
    nu[3], nu[4], nu[5] = wx - sw0, wy - sw1, wz - sw2
    for i in range(6):
        for k in range(NX):
            Hm[i, k] = 0.0
    Hm[0, W + 1], Hm[0, W + 2] = -Re[2], Re[1]
    Hm[1, W], Hm[1, W + 2] = Re[2], -Re[0]
    Hm[2, W], Hm[2, W + 1] = -Re[1], Re[0]
    for i in range(3):
        Hm[i, ABD] = -H[i, 0]
        Hm[i, ABD + 1] = -H[i, 1]
        Hm[3 + i, W + i] = 1.0
    for i in range(3):
        rn[i] = sig_v * sig_v
        rn[3 + i] = sig_w * sig_w
    innovation_cov(S, Hm, 6, rn, rn, PHt, Sm)
    C = WK[W_C13:W_C13 + 36].reshape((6, 6))
    for i in range(6):
        for k in range(6):
            C[i, k] = Sm[i, k]
    if not spd_inverse(C, Si, 6):
        return True, False
    d2 = 0.0
    for i in range(6):
        s = 0.0
        for k in range(6):
            s += Si[i, k] * nu[k]
        d2 += nu[i] * s
    if not d2 <= CHI2_POSE:
        return True, False
    return kalman(M, S, T, Hm, 6, nu, rn, PHt, Si), True


@kernel(f8(f8, f8, f8, f8, f8, f8, f8, f8, f8))
def mahalanobis3(a, b, c, d, e, f, x, y, z):
    """vᵀ S⁻¹ v of a symmetric positive 3 x 3 S = [[a, b, c], [b, d, e], [c, e, f]] (adjugate)."""
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * B + c * C
    if not det > 0.0:
        return math.inf
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    return (A * x * x + D * y * y + F * z * z + 2.0 * (B * x * y + C * x * z + E * y * z)) / det


@kernel(b1(MODEL_T, STATE_T, f8, f8_2, f8))
def update_markers(M, S, T, Pm, sig_m):
    """Correct with the visible markers ``Pm`` (n, 3; NaN rows skipped); residuals and use to RES/USED.

    Each marker is gated on its own (χ², 3 dof); the accepted ones correct together. Their variance is the
    measured noise σ_m² plus the markers' model error r_mk (eq. MK, docs/model.md: covariance matching of the
    accepted markers' innovations, E[ν νᵀ] = H P Hᵀ + (σ_m² + r_mk) I, running mean in F_MK_EX): what the first
    mode does not describe of a heavy link's shape in vigorous motion, smooth in time, so the noise trackers'
    third differences do not see it. False beyond the link's reach.
    """
    F, I, P, WK = S[S_F], S[S_I], S[S_P], S[S_WK]
    res, used = S[11], S[12]
    n = S[S_CI][CI_N_MARKERS]
    hm, pht, sm, si, _, nuo, rno, ro, _, ch, ha = _dyn(n)
    mx = max(6, 3 * n)
    Hs = WK[hm:hm + mx * 13].reshape((mx, 13))
    PHt = WK[pht:pht + 13 * mx].reshape((13, mx))
    Sm = WK[sm:sm + mx * mx].reshape((mx, mx))
    Si = WK[si:si + mx * mx].reshape((mx, mx))
    nu = WK[nuo:nuo + mx]
    rn = WK[rno:rno + mx]
    h = WK[ro:ro + 3 * n].reshape((n, 3))  # the predicted markers (r is consumed by marker_model first)
    for i in range(n):
        res[i] = 0.0
        used[i] = 0
    any_vis = False
    for i in range(n):
        if math.isfinite(Pm[i, 0]) and math.isfinite(Pm[i, 1]) and math.isfinite(Pm[i, 2]):
            any_vis = True
    if not any_vis:
        return True
    # Jacobians of all markers into Hs's rows (3 i + j); the accepted ones are compacted to the top below
    HsAll = WK[ha:ha + 3 * n * 13].reshape((3 * n, 13))
    if not marker_model(M, S, T, S[S_F], 0, h, HsAll):
        return False
    vn = sig_m * sig_m  # the markers' measured noise
    var = vn + max(F[F_MK_EX], 0.0)  # + their model error (eq. MK)
    ex = 0.0
    m = 0
    mv = 0
    A = WK[W_A13:W_A13 + 39].reshape((3, 13))
    for i in range(n):
        if not (math.isfinite(Pm[i, 0]) and math.isfinite(Pm[i, 1]) and math.isfinite(Pm[i, 2])):
            continue
        n0, n1, n2 = Pm[i, 0] - h[i, 0], Pm[i, 1] - h[i, 1], Pm[i, 2] - h[i, 2]
        # Si = Hi P Hiᵀ + var I
        for r in range(3):
            for k in range(NX):
                s = 0.0
                for j in range(NX):
                    s += HsAll[3 * i + r, j] * P[j, k]
                A[r, k] = s
        s00 = s01 = s02 = s11 = s12 = s22 = 0.0
        for k in range(NX):
            s00 += A[0, k] * HsAll[3 * i, k]
            s01 += A[0, k] * HsAll[3 * i + 1, k]
            s02 += A[0, k] * HsAll[3 * i + 2, k]
            s11 += A[1, k] * HsAll[3 * i + 1, k]
            s12 += A[1, k] * HsAll[3 * i + 2, k]
            s22 += A[2, k] * HsAll[3 * i + 2, k]
        d2 = mahalanobis3(s00 + var, s01, s02, s11 + var, s12, s22 + var, n0, n1, n2)
        nn = n0 * n0 + n1 * n1 + n2 * n2
        res[i] = math.sqrt(nn)
        # eq. MK from every visible marker, the gated-out ones too, each by at most HUBER_C x its predicted variance
        hph = s00 + s11 + s22
        ex += bounded_excess(nn, hph + 3.0 * var, hph, vn)
        mv += 1
        if not d2 <= CHI2_MARKER:
            I[I_MARKER_OUTLIERS] += 1
            continue
        used[i] = 1
        for r in range(3):
            for k in range(NX):
                Hs[3 * m + r, k] = HsAll[3 * i + r, k]
            rn[3 * m + r] = var
        nu[3 * m], nu[3 * m + 1], nu[3 * m + 2] = n0, n1, n2
        m += 1
    # eq. MK (covariance matching, Myers & Tapley 1976): E[ν νᵀ] = H P Hᵀ + σ_m² I + r_mk I for a visible marker,
    # r_mk the variance of what the first mode does not describe (the heavy link's shape in vigorous motion); the
    # gated-out markers count with their bounded (Huber) share, so r_mk also grows when the gate rejects them all
    if mv > 0:
        F[F_MK_EX] = max(F[F_MK_EX] + ADAPT_ALPHA * (ex / mv - F[F_MK_EX]), -vn)  # σ_m² + r_mk ≥ 0 (eq. PE)
    if m == 0:
        return True
    rows = 3 * m
    innovation_cov(S, Hs, rows, rn, rn, PHt, Sm)
    C = WK[ch:ch + mx * mx].reshape((mx, mx))
    for i in range(rows):
        for k in range(rows):
            C[i, k] = Sm[i, k]
    if not spd_inverse(C, Si, rows):
        return True
    return kalman(M, S, T, Hs, rows, nu, rn, PHt, Si)


# ---------------------------------------------------------------- initialisation
@kernel(f8(MODEL_T, STATE_T, f8, f8_1, i8, f8_1, i8, f8, f8, f8, b1))
def initialise(M, S, T, Y, yo, pc, po, sig_p, sig_r, pc_sigma, pc_free):
    """Start from one pose and P_C, velocities unknown; returns the axial mismatch (m; NaN: model refused).

    The pose is position ``Y[yo:yo+3]``, R ``Y[yo+3:yo+12]``; P_C is ``pc[po:po+3]``. R_e = Rᵀ (P_C − R_o)
    and R_e,x = a, R_e,y = b (eq. 8): the constraint fixes (a, b) directly; its z row is the check that the
    body is at the link's reach from P_C.
    """
    F, I, P = S[S_F], S[S_I], S[S_P]
    R = load33(Y, yo + 3)
    q0, q1, q2 = pc[po] - Y[yo], pc[po + 1] - Y[yo + 1], pc[po + 2] - Y[yo + 2]
    e0 = R[0] * q0 + R[3] * q1 + R[6] * q2
    e1 = R[1] * q0 + R[4] * q1 + R[7] * q2
    e2 = R[2] * q0 + R[5] * q1 + R[8] * q2
    a, b = clamp_ab(M, T, e0, e1)
    ok, ez, _ = tip_z_c(M, T, a, b)
    mismatch = math.hypot(e2 - ez, math.hypot(e0 - a, e1 - b)) if ok else math.nan
    store33(F, M_R, R)
    F[M_AB], F[M_AB + 1] = a, b
    for i in range(3):
        F[M_W + i] = 0.0
        F[M_PC + i] = pc[po + i]
    F[M_ABD] = F[M_ABD + 1] = 0.0
    L = S[S_CF][CF_L_INIT]
    for i in range(NX):
        for k in range(NX):
            P[i, k] = 0.0
    for i in range(3):
        P[TH + i, TH + i] = sig_r**2.0
        P[W + i, W + i] = SW0**2.0
    for i in range(2):
        P[AB + i, AB + i] = sig_p**2.0 + (L * sig_r) ** 2.0 + pc_sigma**2.0
        P[ABD + i, ABD + i] = SV0**2.0 + (L * SW0) ** 2.0
    I[I_PC_FREE] = 1 if pc_free else 0
    if pc_free:
        for i in range(3):
            P[PC + i, PC + i] = pc_sigma**2.0
    I[I_HAS_X] = 1
    I[I_POSE_REJECT_RUN] = 0
    F[F_PE_RUN] = F[F_PE_RUN + 1] = 0.0
    I[I_UPDATES] = 0
    return mismatch


@kernel(types.void(STATE_T, f8, f8))
def floor_adaptation(S, T, sig_r):
    """Keep the process-noise scale above the TAU_MAX floor for poses every ``T`` s of rotation noise ``sig_r``."""
    F = S[S_F]
    if T > 0.0:
        F[F_QSCALE] = max(F[F_QSCALE], T * sig_r * sig_r / (Q_W0 * TAU_MAX**4.0))


@kernel(types.void(STATE_T))
def reset_adaptation(S):
    """The process-noise scale and its whiteness statistics back to their start.

    At a re-initialisation after the pose gate kept rejecting: the scale that let the filter diverge is not kept.
    """
    F, I = S[S_F], S[S_I]
    # eq. PE seeded by the run of gated-out poses that forced the re-initialisation: their mean excess over what the
    # filter predicted is the model error it did not allow for (noise-free mocap: all of it); forgotten at the rate
    # α afterwards if it was an outlier burst instead (the run itself is cleared by the initialise that follows)
    k = I[I_POSE_REJECT_RUN]
    if k > 0:
        F[F_PE_P] = max(F[F_PE_P], F[F_PE_RUN] / k)
        F[F_PE_R] = max(F[F_PE_R], F[F_PE_RUN + 1] / k)
    F[F_QSCALE] = 1.0
    for i in range(6):
        F[F_C0 + i] = 1.0
        F[F_C1 + i] = 0.0
    F[F_CM_R] = -1.0
    F[F_CM_V] = CM_V0
    I[I_HAS_EPREV] = 0


@kernel(types.void(STATE_T))
def reset_model_error(S):
    """The markers' and the pose's model errors (eqs. MK, PE) back to zero (a time reset, the start).

    Not at a re-initialisation: what the model does not describe is a property of the rig and its motion,
    not of the divergence, and it is what the gate needs to stop the next one (noise-free mocap).
    """
    F = S[S_F]
    F[F_MK_EX] = 0.0
    F[F_PE_P] = 0.0
    F[F_PE_R] = 0.0
    F[F_PE_RUN] = F[F_PE_RUN + 1] = 0.0


@kernel(types.void(STATE_T, f8))
def free_contact_point(S, pc_sigma):
    """Start estimating P_C (first markers): prior σ ``pc_sigma`` (m) about its current value."""
    I, P = S[S_I], S[S_P]
    if I[I_PC_FREE]:
        return
    I[I_PC_FREE] = 1
    for i in range(PC, NX):
        for k in range(NX):
            P[i, k] = 0.0
            P[k, i] = 0.0
    for i in range(3):
        P[PC + i, PC + i] = pc_sigma**2.0


@kernel(f8(STATE_T, i8, i8))
def sigma(S, lo, hi):
    """Largest standard deviation of the error-state block ``lo:hi``."""
    P = S[S_P]
    v = P[lo, lo]
    for i in range(lo + 1, hi):
        v = max(v, P[i, i])
    return math.sqrt(max(v, 0.0))
