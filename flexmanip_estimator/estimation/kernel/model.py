"""numba kernels of the contact model: the link's tables (eqs. 5, 8, 43, 45) and the solve of eqs. (19)-(20).

Faithful ports of :class:`~flexmanip_estimator.model.link.LinkModel` (``dyn_coeffs``, ``dphi2_max``,
``dyn_axial``, ``kinematics``), of :class:`~flexmanip_estimator.model.dynamics.ContactModel`'s solve
(closed-form Schur complement, eqs. 19-20) and of the state filter's ``tip_z_c``, ``velocity_floats`` and
``clamp_ab``: the same formulas in the same order; only the dot products of the exact-shortening rule
(BLAS in numpy) are sequential loops here, so those differ from numpy by rounding.

Python's ``max(x, y)`` / ``min(x, y)`` keep their first argument unless the second is strictly larger /
smaller; with NaN that is not what a float ``max`` does, so :func:`pmax` / :func:`pmin` reproduce it
(a NaN tension propagates through the clamp exactly as in the reference).

The model tuple ``M`` (built by :func:`~flexmanip_estimator.estimation.kernel.model_data.model_arrays`),
every member a C-contiguous float64 array:

====== ================= ===========================================================================
member shape             content
====== ================= ===========================================================================
lk     (LK_SIZE,)        link scalars, indices ``LK_*`` below
tgrid  (nT,)             tension grid (N); ``tensioned`` only, else (2,) [0, 1] (never read)
ctab   (nT, 5 + 2n)      coefficient rows [c_tip, h1, h2, phi_mean, c_mean, phi_m (n), c_m (n)]
                         (units of :class:`~flexmanip_estimator.model.link.LinkCoeffs`); fixed
                         shapes: two identical rows
cdtab  (nT - 1, 5 + 2n)  ``diff(ctab, axis=0)`` (fixed shapes: one row of zeros)
atab   (nT, 1 + (1+n) N) exact shortening: [max φ'², φ'² at the rule's N nodes on [0, L_a], then
                         on [0, s_i] per marker] (1/m²); fixed shapes two identical rows;
                         ``second_order``: (2, 1) zeros (never read)
adtab  (nT - 1, ...)     ``diff(atab, axis=0)``
wa     (N,)              weights of the exact-shortening rule on [0, 1] (``link._WA``)
axw2   (2, N)            row 0: L_a × wa (tip integral), row 1: L_a × wa × (1 - x) (mean over s)
arcl   (n,)              marker arclengths s_i (m)
K      (K_SIZE,)         the ContactModel's constants, indices ``K_*`` below (NaN for a bare link)
====== ================= ===========================================================================

n = markers, N = nodes of the exact-shortening rule, nT = tension grid points. Tension lookups
clamp T to [0, tension_max] and interpolate linearly between the rows i, i + 1 of the grid
(``ctab[i] + w * cdtab[i]``); fixed shapes read row 0 with w = 0 (bit-identical to the constants).

Kernels (all take M first): :func:`interp_index`, :func:`tension_index`, :func:`dyn_coeffs`,
:func:`dphi2_max`, :func:`dyn_axial` (into an array) / :func:`axial_terms` (the same as a tuple, for
compiled callers), :func:`tip_z_c`, :func:`velocity`, :func:`clamp_ab`, :func:`kinematics`,
:func:`core` (one solve at given coefficients), :func:`solve`, and for Python callers
:func:`solve_flat` (one flat input and output array) and :func:`solve_many` (a batch loop).

Status codes of :func:`solve`: :data:`OK`, :data:`BEYOND_REACH` (exact shortening, ρ max φ'² >= 1),
:data:`NONFINITE_INPUT`, :data:`NONFINITE_RESULT` (incl. a division by zero or an overflow where the
Python reference raised ZeroDivisionError / OverflowError).
"""

from __future__ import annotations

import math

import numpy as np
from numba import types

from flexmanip_estimator.estimation.kernel.jit import b1, f8, f8_1, f8_2, f8_3, i8, i8_1, kernel

# -- lk: link scalars -------------------------------------------------------------------------
LK_LENGTH = 0  # L_a (m)
LK_EI = 1  # EI (N m²)
LK_ROOT_Z = 2  # Lz/2, the clamp's body z (m)
LK_HANGING = 3  # hanging tension = total weight (N), start of the tensioned fixed point
LK_TMAX = 4  # end of the tension grid (N); inf for the fixed shapes
LK_TDEP = 5  # 1.0: tensioned (tables in T), 0.0: fixed shape
LK_EXACT = 6  # 1.0: exact axial shortening, 0.0: eq. (5)
LK_NMARK = 7  # n, number of markers
LK_QMAX = 8  # 0.9 L_a: the state filter's bound on q = |(a, b)| (m)
LK_C_TIP = 9  # fixed shapes' C(L_a) (1/m)
LK_H1 = 10  # fixed shapes' H_φ1 (1/m³)
LK_H2 = 11  # fixed shapes' H_φ2 (1/m⁵)
LK_PHI_MEAN = 12  # fixed shapes' mean φ
LK_C_MEAN = 13  # fixed shapes' mean C (1/m)
LK_DPHI2_MAX = 14  # fixed shapes' max φ'² (1/m²); NaN unless exact
LK_SIZE = 15

# -- K: the ContactModel's constants (ContactModel._K) -----------------------------------------
K_M = 0  # body mass m (kg)
K_S = 1  # first moment S (3,), kg m
K_I = 4  # inertia I (9,) row-major, kg m²
K_MI = 13  # M6⁻¹ (36,) row-major (symmetrised)
K_EI = 49  # EI (N m²)
K_ML = 50  # link mass m_l (kg; 0 without link weight)
K_G = 51  # gravity g (3,), world, m/s²
K_Z0 = 54  # Lz/2 + L_a (m)
K_ZB = 55  # Lz/2 + L_a/2 (m)
# the link's kinetic energy (link.inertia, our extension; model.dynamics "The link's inertia")
K_MT = 56  # end-effector point mass m_t at the tip (kg; 0 without link weight)
K_KIN = 57  # 1.0: the link's and tip mass's kinetic energy enters M and N; 0.0: their weight only
K_GEN = 58  # 1.0: solve by core_inertia (kinetic energy on with m_l + m_t > 0, or a tip mass); 0.0: core
K_M6 = 59  # the body's 6 × 6 mass matrix (36,) row-major
IN_ORDER = 6  # = model.link.INERTIA_ORDER
IN_PANELS = 6  # = len(model.link.INERTIA_EDGES) - 1
IN_NODES = IN_ORDER * IN_PANELS
K_SX = 95  # the mass sections' x_j = s_j / L_a (IN_NODES,)
K_SW = K_SX + IN_NODES  # their weights w_j (Σ = 1)
K_SA = K_SW + IN_NODES  # the cumulative rule A (IN_ORDER²) row-major on the reference panel
K_SP = K_SA + IN_ORDER * IN_ORDER  # the panels' widths (IN_PANELS,)
K_SR = K_SP + IN_PANELS  # the reference panel's weights (IN_ORDER,)
K_SCR = K_SR + IN_ORDER  # scratch of core_inertia (not constants): M (64), T_r (40), M T_r (40), reduced (25),
SCR_M, SCR_T, SCR_MT, SCR_R, SCR_B, SCR_Y, SCR_INV, SCR_H = 0, 64, 104, 144, 169, 177, 182, 207  # r (8), y (5),
SCR_SIZE = 207 + 3 * IN_ORDER  # inverse (25), the panel's integrands (3 × IN_ORDER)
K_SIZE = K_SCR + SCR_SIZE

# -- status codes of solve ---------------------------------------------------------------------
OK = 0
BEYOND_REACH = 1
NONFINITE_INPUT = 2
NONFINITE_RESULT = 3

TENSION_ITERATIONS = 4  # = model.dynamics.TENSION_ITERATIONS (fixed-point step, then secant steps)

#: numba type of the model tuple M (see the module doc)
MODEL_T = types.Tuple((f8_1, f8_1, f8_2, f8_2, f8_2, f8_2, f8_1, f8_2, f8_1, f8_1))
_F5 = types.UniTuple(f8, 5)
ModelArrays = tuple  # M at the Python level (a tuple of numpy arrays)


@kernel(f8(f8, f8))
def pmax(x: float, y: float) -> float:
    """Python's ``max(x, y)``: x unless y > x (so max(NaN, 0) is NaN, max(0, NaN) is 0)."""
    return y if y > x else x


@kernel(f8(f8, f8))
def pmin(x: float, y: float) -> float:
    """Python's ``min(x, y)``: x unless y < x."""
    return y if y < x else x


@kernel(types.Tuple((i8, f8))(f8_1, f8))
def interp_index(tgrid: np.ndarray, t: float) -> tuple[int, float]:
    """(i, w) of linear interpolation at t: bisect_right(tgrid, t) - 1 clipped to [0, nT - 2]."""
    lo, hi = 0, tgrid.size
    while lo < hi:  # bisect_right: a NaN t compares False and ends at the top, as in the reference
        mid = (lo + hi) // 2
        if t < tgrid[mid]:
            hi = mid
        else:
            lo = mid + 1
    i = min(max(lo - 1, 0), tgrid.size - 2)
    return i, (t - tgrid[i]) / (tgrid[i + 1] - tgrid[i])


@kernel(types.Tuple((i8, f8))(MODEL_T, f8))
def tension_index(M: ModelArrays, T: float) -> tuple[int, float]:
    """(i, w) of the tables at T clamped to [0, tension_max]; (0, 0.0) for a fixed shape."""
    lk, tgrid = M[0], M[1]
    if lk[LK_TDEP] == 0.0:
        return 0, 0.0
    return interp_index(tgrid, pmin(pmax(T, 0.0), lk[LK_TMAX]))


@kernel(_F5(MODEL_T, f8))
def dyn_coeffs(M: ModelArrays, T: float) -> tuple[float, float, float, float, float]:
    """(c_tip, h1, h2, phi_mean, c_mean) at T (N, clamped) (eqs. 5, 43d, 43e, link weight)."""
    lk, ctab, cdtab = M[0], M[2], M[3]
    if lk[LK_TDEP] == 0.0:
        return lk[LK_C_TIP], lk[LK_H1], lk[LK_H2], lk[LK_PHI_MEAN], lk[LK_C_MEAN]
    i, w = tension_index(M, T)
    return (ctab[i, 0] + w * cdtab[i, 0], ctab[i, 1] + w * cdtab[i, 1], ctab[i, 2] + w * cdtab[i, 2],
            ctab[i, 3] + w * cdtab[i, 3], ctab[i, 4] + w * cdtab[i, 4])


@kernel(f8(MODEL_T, f8))
def dphi2_max(M: ModelArrays, T: float) -> float:
    """The maximum of φ'² (1/m²) at T (N, clamped); NaN unless the exact shortening (its only user)."""
    lk, atab, adtab = M[0], M[4], M[5]
    if lk[LK_EXACT] == 0.0:
        return math.nan
    if lk[LK_TDEP] == 0.0:
        return lk[LK_DPHI2_MAX]
    i, w = tension_index(M, T)
    return atab[i, 0] + w * adtab[i, 0]


@kernel(types.Tuple((b1, _F5))(MODEL_T, f8, f8))
def axial_terms(M: ModelArrays, T: float, rho: float) -> tuple[bool, tuple[float, float, float, float, float]]:
    """(ok, (u_tip, c_tip, c2_tip, u_mean, c_mean)) of :func:`dyn_axial` as a tuple (no output array)."""
    lk, atab, adtab, axw2 = M[0], M[4], M[5], M[7]
    i, w = tension_index(M, T)
    dmax = lk[LK_DPHI2_MAX] if lk[LK_TDEP] == 0.0 else atab[i, 0] + w * adtab[i, 0]
    if not rho * dmax < 1.0:  # the inextensible link would have to stretch (also NaN)
        return False, (math.nan, math.nan, math.nan, math.nan, math.nan)
    u_tip = c_tip = c2 = u_mean = c_mean = 0.0
    for j in range(axw2.shape[1]):
        d = atab[i, 1 + j] + w * adtab[i, 1 + j]
        # integrands of (-f, -2 f', -4 f'') at x = ρ φ'², d = φ'²: 1 - sqrt(1 - x), d / √(1 - x), d² / (1 - x)^1.5
        x = rho * d
        y = 1.0 - x
        sq = math.sqrt(y)
        g0 = x / (1.0 + sq)
        g1 = d / sq
        g2 = g1 * d / y
        wt, wm = axw2[0, j], axw2[1, j]
        u_tip += wt * g0
        c_tip += wt * g1
        c2 += wt * g2
        u_mean += wm * g0
        c_mean += wm * g1
    return True, (-u_tip, c_tip, c2, -u_mean, c_mean)


@kernel(b1(MODEL_T, f8, f8, f8_1))
def dyn_axial(M: ModelArrays, T: float, rho: float, out5: np.ndarray) -> bool:
    """Exact shortening (our extension of eq. 5) at T (N, clamped) and ρ = a² + b² (m²).

    Writes (u_tip (m), c_tip (1/m), c2_tip (1/m³), u_mean (m), c_mean (1/m)) into ``out5``; returns
    False (``out5`` untouched) where ρ max φ'² >= 1 (the reference raises ModelError).
    """
    ok, v = axial_terms(M, T, rho)
    if ok:
        out5[0], out5[1], out5[2], out5[3], out5[4] = v
    return ok


@kernel(types.Tuple((b1, f8, f8))(MODEL_T, f8, f8, f8))
def tip_z_c(M: ModelArrays, T: float, a: float, b: float) -> tuple[bool, float, float]:
    """(ok, R_e,z (m), c (1/m)): the tip's body z (eq. 8) and H's third-row factor (eq. 43a) at (a, b)."""
    lk = M[0]
    rho = a * a + b * b
    if lk[LK_EXACT] != 0.0:
        ok, v = axial_terms(M, T, rho)
        if not ok:
            return False, math.nan, math.nan
        return True, lk[LK_ROOT_Z] + lk[LK_LENGTH] + v[0], v[1]
    c = dyn_coeffs(M, T)[0]
    return True, lk[LK_ROOT_Z] + lk[LK_LENGTH] - 0.5 * c * rho, c


@kernel(types.Tuple((b1, f8))(MODEL_T, f8, f8, f8, f8, f8, f8, f8, f8, f8_1))
def velocity(M: ModelArrays, T: float, a: float, b: float, wx: float, wy: float, wz: float,
             ad: float, bd: float, V_out: np.ndarray) -> tuple[bool, float]:
    """(ok, R_e,z): V_o = R_e × ω − H (ȧ, ḃ) (body axes, m/s; eq. 11 differentiated) into ``V_out`` (3,).

    ``V_out`` is untouched when not ok (beyond the exact shortening's reach).
    """
    ok, ez, c = tip_z_c(M, T, a, b)
    if not ok:
        return False, math.nan
    V_out[0] = b * wz - ez * wy - ad
    V_out[1] = ez * wx - a * wz - bd
    V_out[2] = a * wy - b * wx + c * (a * ad + b * bd)
    return True, ez


@kernel(types.UniTuple(f8, 2)(MODEL_T, f8, f8, f8))
def clamp_ab(M: ModelArrays, T: float, a: float, b: float) -> tuple[float, float]:
    """(a, b) brought inside q <= 0.9 L_a and, for the exact shortening, q <= 0.95 / max φ'."""
    lk = M[0]
    q = math.hypot(a, b)
    qmax = lk[LK_QMAX]
    if lk[LK_EXACT] != 0.0:
        qmax = pmin(qmax, 0.95 / math.sqrt(pmax(dphi2_max(M, T), 1e-12)))
    if q > qmax:
        s = qmax / q
        return a * s, b * s
    return a, b


@kernel(b1(MODEL_T, f8, f8, f8, f8_1, f8_2, f8_2, f8_3))
def kinematics(M: ModelArrays, T: float, a: float, b: float,
               Re: np.ndarray, H: np.ndarray, r: np.ndarray, J: np.ndarray) -> bool:
    """R_e (3,) (eq. 8), H = ∂R_e/∂(a, b) (3, 2) (eq. 43a), p(s_i) (n, 3), ∂p(s_i)/∂(a, b) (n, 3, 2), body axes.

    eq. (5) or the exact shortening (our extension); False (outputs untouched) beyond the exact
    shortening's reach (ρ max φ'² >= 1).
    """
    lk, ctab, cdtab, atab, adtab, wa, s = M[0], M[2], M[3], M[4], M[5], M[6], M[8]
    n = s.size
    rho = a * a + b * b
    L = lk[LK_LENGTH]
    rz = lk[LK_ROOT_Z]
    z0 = rz + L
    i, w = tension_index(M, T)
    if lk[LK_EXACT] != 0.0:
        dmax = lk[LK_DPHI2_MAX] if lk[LK_TDEP] == 0.0 else atab[i, 0] + w * adtab[i, 0]
        if not rho * dmax < 1.0:
            return False
        N = wa.size
        for k in range(n + 1):  # row 0: ∫ over [0, L_a]; row 1 + m: over [0, s_m] (times the length below)
            F = C = 0.0
            off = 1 + k * N
            for j in range(N):
                d = atab[i, off + j] + w * adtab[i, off + j]
                x = rho * d
                sq = math.sqrt(1.0 - x)
                F += (x / (1.0 + sq)) * wa[j]
                C += (d / sq) * wa[j]
            if k == 0:
                c = C * L
                Re[2] = z0 - F * L
            else:
                sm = s[k - 1]
                r[k - 1, 2] = rz + sm - F * sm
                cm = C * sm
                J[k - 1, 2, 0] = -cm * a
                J[k - 1, 2, 1] = -cm * b
    else:
        c = ctab[i, 0] + w * cdtab[i, 0]
        Re[2] = z0 - 0.5 * c * rho
        for m in range(n):
            cm = ctab[i, 5 + n + m] + w * cdtab[i, 5 + n + m]
            r[m, 2] = rz + s[m] - 0.5 * cm * rho
            J[m, 2, 0] = -cm * a
            J[m, 2, 1] = -cm * b
    Re[0] = a
    Re[1] = b
    H[0, 0], H[0, 1] = 1.0, 0.0
    H[1, 0], H[1, 1] = 0.0, 1.0
    H[2, 0], H[2, 1] = -c * a, -c * b
    for m in range(n):
        phi = ctab[i, 5 + m] + w * cdtab[i, 5 + m]
        r[m, 0] = phi * a
        r[m, 1] = phi * b
        J[m, 0, 0] = phi
        J[m, 0, 1] = 0.0
        J[m, 1, 0] = 0.0
        J[m, 1, 1] = phi
    return True


@kernel(types.UniTuple(f8, 6)(f8_1, f8, f8, f8, f8, f8, f8))
def _minv_times(K: np.ndarray, e0: float, e1: float, e2: float, e3: float, e4: float,
                e5: float) -> tuple[float, float, float, float, float, float]:
    """The product y = M⁻¹ e (6,) with M⁻¹ = K[K_MI:K_MI + 36] row-major (summed left to right, as the reference)."""
    o = K_MI
    return (
        K[o] * e0 + K[o + 1] * e1 + K[o + 2] * e2 + K[o + 3] * e3 + K[o + 4] * e4 + K[o + 5] * e5,
        K[o + 6] * e0 + K[o + 7] * e1 + K[o + 8] * e2 + K[o + 9] * e3 + K[o + 10] * e4 + K[o + 11] * e5,
        K[o + 12] * e0 + K[o + 13] * e1 + K[o + 14] * e2 + K[o + 15] * e3 + K[o + 16] * e4 + K[o + 17] * e5,
        K[o + 18] * e0 + K[o + 19] * e1 + K[o + 20] * e2 + K[o + 21] * e3 + K[o + 22] * e4 + K[o + 23] * e5,
        K[o + 24] * e0 + K[o + 25] * e1 + K[o + 26] * e2 + K[o + 27] * e3 + K[o + 28] * e4 + K[o + 29] * e5,
        K[o + 30] * e0 + K[o + 31] * e1 + K[o + 32] * e2 + K[o + 33] * e3 + K[o + 34] * e4 + K[o + 35] * e5,
    )


@kernel(types.UniTuple(f8, 3)(f8_1, i8, f8, f8, f8))
def _y_row(K: np.ndarray, i: int, ex: float, ey: float, ez: float) -> tuple[float, float, float]:
    """Row i of Y = M⁻¹ G, G = [I; S(R_e)]: (Y_x[i], Y_y[i], Y_z[i]).

    G e_k = [e_k; R_e × e_k]: R_e×e_x = (0, ez, -ey), ×e_y = (-ez, 0, ex), ×e_z = (ey, -ex, 0).
    """
    o = K_MI + 6 * i
    return (K[o] + K[o + 4] * ez - K[o + 5] * ey,
            K[o + 1] - K[o + 3] * ez + K[o + 5] * ex,
            K[o + 2] + K[o + 3] * ey - K[o + 4] * ex)


@kernel(types.Tuple((b1, f8))(MODEL_T, f8_1, f8_1, f8_1, f8_1, f8_1, f8_1, _F5, b1, _F5, f8_1, f8_1, f8_1))
def core(M: ModelArrays, rr: np.ndarray, v: np.ndarray, om: np.ndarray, ab: np.ndarray,
         abd: np.ndarray, tau: np.ndarray, co: tuple, exact: bool, ax: tuple,
         lam: np.ndarray, lamb: np.ndarray, md: np.ndarray) -> tuple[bool, float]:
    """Closed-form solve of eqs. (19)-(20) (Schur complement, module doc of model.dynamics) at given coefficients.

    ``rr`` R row-major (9,), ``v`` V_o, ``om`` ω (body axes), ``ab``, ``abd``, ``tau`` (6,) body axes;
    ``co`` = :func:`dyn_coeffs`; ``exact``: ``ax`` = :func:`axial_terms`' values replace -½ c ρ, c, 0,
    -½ c_mean ρ and c_mean (our extension of eq. 5). Writes λ (world) into ``lam``, λ_b into ``lamb``,
    μ̇ (8,) into ``md``; returns (ok, cond_1 of the reduced 5 × 5 saddle matrix). ok is False on a
    division by zero or an overflowing square (the reference raises an ArithmeticError there).
    """
    K = M[9]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rr[0], rr[1], rr[2], rr[3], rr[4], rr[5], rr[6], rr[7], rr[8]
    vx, vy, vz = v[0], v[1], v[2]
    wx, wy, wz = om[0], om[1], om[2]
    a, b = ab[0], ab[1]
    ad, bd = abd[0], abd[1]
    f0, f1, f2, f3, f4, f5 = tau[0], tau[1], tau[2], tau[3], tau[4], tau[5]
    c, h1, h2, pb, cb = co
    m = K[K_M]
    sx, sy, sz = K[K_S], K[K_S + 1], K[K_S + 2]
    ixx, ixy, ixz = K[K_I], K[K_I + 1], K[K_I + 2]
    iyx, iyy, iyz = K[K_I + 3], K[K_I + 4], K[K_I + 5]
    izx, izy, izz = K[K_I + 6], K[K_I + 7], K[K_I + 8]
    ei, ml = K[K_EI], K[K_ML]
    gx, gy, gz = K[K_G], K[K_G + 1], K[K_G + 2]
    z0, zb = K[K_Z0], K[K_ZB]
    # gravity in body axes
    gbx = r00 * gx + r10 * gy + r20 * gz
    gby = r01 * gx + r11 * gy + r21 * gz
    gbz = r02 * gx + r12 * gy + r22 * gz
    q2 = a * a + b * b
    c2 = 0.0
    if exact:  # exact shortening (our extension of eq. 5)
        uz, c, c2, uzm, cb = ax
        ez = z0 + uz
        rz = zb + uzm
    else:  # eq. (5)
        ez = z0 - 0.5 * c * q2
        rz = zb - 0.5 * cb * q2
    ca = c * a
    cbb = c * b
    # tip R_e^B (eq. 8) and its rate H ab_dot
    ex, ey = a, b
    edz = -(ca * ad + cbb * bd)
    # momenta p = m V + ω×S, h = I ω + S×V
    px = m * vx + (wy * sz - wz * sy)
    py = m * vy + (wz * sx - wx * sz)
    pz = m * vz + (wx * sy - wy * sx)
    hx = ixx * wx + ixy * wy + ixz * wz + (sy * vz - sz * vy)
    hy = iyx * wx + iyy * wy + iyz * wz + (sz * vx - sx * vz)
    hz = izx * wx + izy * wy + izz * wz + (sx * vy - sy * vx)
    mt = m + ml
    # link weight centre r̄ (rz above)
    rx, ry = pb * a, pb * b
    # tau - N (body rows, eq. 41a-b)
    e0 = f0 - ((wy * pz - wz * py) - mt * gbx)
    e1 = f1 - ((wz * px - wx * pz) - mt * gby)
    e2 = f2 - ((wx * py - wy * px) - mt * gbz)
    e3 = f3 - ((vy * pz - vz * py) + (wy * hz - wz * hy) - (sy * gbz - sz * gby) - ml * (ry * gbz - rz * gby))
    e4 = f4 - ((vz * px - vx * pz) + (wz * hx - wx * hz) - (sz * gbx - sx * gbz) - ml * (rz * gbx - rx * gbz))
    e5 = f5 - ((vx * py - vy * px) + (wx * hy - wy * hx) - (sx * gby - sy * gbx) - ml * (rx * gby - ry * gbx))
    # modal rows N_ab = ∂U/∂(a, b) (eqs. 41c-d, 16)
    kel = ei * (h1 + 2.0 * h2 * q2)
    na = kel * a - ml * (gbx * pb - gbz * cb * a)
    nb = kel * b - ml * (gby * pb - gbz * cb * b)
    # y = M⁻¹ (τ - N); q_i = row i of Y = M⁻¹ G (tuples: no arrays)
    y0, y1, y2, y3, y4, y5 = _minv_times(K, e0, e1, e2, e3, e4, e5)
    q0, q1, q2_, q3, q4, q5 = (_y_row(K, 0, ex, ey, ez), _y_row(K, 1, ex, ey, ez), _y_row(K, 2, ex, ey, ez),
                               _y_row(K, 3, ex, ey, ez), _y_row(K, 4, ex, ey, ez), _y_row(K, 5, ex, ey, ez))
    # W = Gᵀ M⁻¹ G (symmetric), (G e_j)ᵀ Y_j = Y_j[j] + (R_e × e_j)·Y_j[3:6]
    w00 = q0[0] + ez * q4[0] - ey * q5[0]
    w01 = q0[1] + ez * q4[1] - ey * q5[1]
    w02 = q0[2] + ez * q4[2] - ey * q5[2]
    w11 = q1[1] - ez * q3[1] + ex * q5[1]
    w12 = q1[2] - ez * q3[2] + ex * q5[2]
    w22 = q2_[2] + ey * q3[2] - ex * q4[2]
    # B_b = ω×(V + ω×R_e + 2 Ṙ_e) + [0, 0, -c(ȧ² + ḃ²)] (eqs. 20, 44, 45c)
    tx = vx + (wy * ez - wz * ey) + 2.0 * ad
    ty = vy + (wz * ex - wx * ez) + 2.0 * bd
    tz = vz + (wx * ey - wy * ex) + 2.0 * edz
    Bx = wy * tz - wz * ty
    By = wz * tx - wx * tz
    Bz = wx * ty - wy * tx - c * (ad * ad + bd * bd)
    if exact:  # exact shortening: 4 f'' (a ȧ + b ḃ)²
        sr = a * ad + b * bd
        sr2 = sr * sr
        if math.isfinite(sr) and not math.isfinite(sr2):  # Python's float ** raises OverflowError
            return False, math.nan
        Bz = Bz - c2 * sr2
    # r1 = -B_b - Gᵀ y, Gᵀ y = y_V + y_ω × R_e
    r1x = -Bx - (y0 + (y4 * ez - y5 * ey))
    r1y = -By - (y1 + (y5 * ex - y3 * ez))
    r1z = -Bz - (y2 + (y3 * ey - y4 * ex))
    # W⁻¹ by the adjugate
    A00 = w11 * w22 - w12 * w12
    A01 = w02 * w12 - w01 * w22
    A02 = w01 * w12 - w02 * w11
    A11 = w00 * w22 - w02 * w02
    A12 = w01 * w02 - w00 * w12
    A22 = w00 * w11 - w01 * w01
    det = w00 * A00 + w01 * A01 + w02 * A02
    if det == 0.0:  # Python: ZeroDivisionError
        return False, math.nan
    idet = 1.0 / det
    i00, i01, i02, i11, i12, i22 = A00 * idet, A01 * idet, A02 * idet, A11 * idet, A12 * idet, A22 * idet
    # Z = W⁻¹ H, H = [[1, 0], [0, 1], [-ca, -cb]] (eq. 43a)
    z0x, z0y, z0z = i00 - ca * i02, i01 - ca * i12, i02 - ca * i22
    z1x, z1y, z1z = i01 - cbb * i02, i11 - cbb * i12, i12 - cbb * i22
    s00 = z0x - ca * z0z
    s01 = z1x - ca * z1z
    s11 = z1y - cbb * z1z
    # w1 = W⁻¹ r1
    u1x = i00 * r1x + i01 * r1y + i02 * r1z
    u1y = i01 * r1x + i11 * r1y + i12 * r1z
    u1z = i02 * r1x + i12 * r1y + i22 * r1z
    g0 = -na + (u1x - ca * u1z)
    g1 = -nb + (u1y - cbb * u1z)
    sdet = s00 * s11 - s01 * s01
    if sdet == 0.0:  # Python: ZeroDivisionError
        return False, math.nan
    ids = 1.0 / sdet
    j00, j01, j11 = s11 * ids, -s01 * ids, s00 * ids
    add = j00 * g0 + j01 * g1
    bdd = j01 * g0 + j11 * g1
    lx = z0x * add + z1x * bdd - u1x
    ly = z0y * add + z1y * bdd - u1y
    lz = z0z * add + z1z * bdd - u1z
    md[0] = y0 - (q0[0] * lx + q0[1] * ly + q0[2] * lz)
    md[1] = y1 - (q1[0] * lx + q1[1] * ly + q1[2] * lz)
    md[2] = y2 - (q2_[0] * lx + q2_[1] * ly + q2_[2] * lz)
    md[3] = y3 - (q3[0] * lx + q3[1] * ly + q3[2] * lz)
    md[4] = y4 - (q4[0] * lx + q4[1] * ly + q4[2] * lz)
    md[5] = y5 - (q5[0] * lx + q5[1] * ly + q5[2] * lz)
    md[6] = add
    md[7] = bdd
    lamb[0], lamb[1], lamb[2] = lx, ly, lz
    lam[0] = r00 * lx + r01 * ly + r02 * lz
    lam[1] = r10 * lx + r11 * ly + r12 * lz
    lam[2] = r20 * lx + r21 * ly + r22 * lz
    # cond_1 of K = [[W, H], [Hᵀ, 0]]; K⁻¹ = [[W⁻¹ - Z S⁻¹ Zᵀ, Z S⁻¹], [S⁻¹ Zᵀ, -S⁻¹]]
    aca, acb = abs(ca), abs(cbb)
    nk = pmax(pmax(pmax(pmax(
        abs(w00) + abs(w01) + abs(w02) + 1.0,
        abs(w01) + abs(w11) + abs(w12) + 1.0),
        abs(w02) + abs(w12) + abs(w22) + aca + acb),
        1.0 + aca),
        1.0 + acb)
    t0x, t0y, t0z = z0x * j00 + z1x * j01, z0y * j00 + z1y * j01, z0z * j00 + z1z * j01
    t1x, t1y, t1z = z0x * j01 + z1x * j11, z0y * j01 + z1y * j11, z0z * j01 + z1z * j11
    k00 = i00 - (t0x * z0x + t1x * z1x)
    k01 = i01 - (t0x * z0y + t1x * z1y)
    k02 = i02 - (t0x * z0z + t1x * z1z)
    k11 = i11 - (t0y * z0y + t1y * z1y)
    k12 = i12 - (t0y * z0z + t1y * z1z)
    k22 = i22 - (t0z * z0z + t1z * z1z)
    ni = pmax(pmax(pmax(pmax(
        abs(k00) + abs(k01) + abs(k02) + abs(t0x) + abs(t1x),
        abs(k01) + abs(k11) + abs(k12) + abs(t0y) + abs(t1y)),
        abs(k02) + abs(k12) + abs(k22) + abs(t0z) + abs(t1z)),
        abs(t0x) + abs(t0y) + abs(t0z) + abs(j00) + abs(j01)),
        abs(t1x) + abs(t1y) + abs(t1z) + abs(j01) + abs(j11))
    return True, nk * ni


@kernel(types.void(f8_1, f8_1))
def _chol_solve5(Lm: np.ndarray, y: np.ndarray) -> None:
    """Solve (L Lᵀ) x = y in place, L the lower triangle of the 5 × 5 ``Lm`` (row-major)."""
    for r in range(5):
        acc = y[r]
        for j in range(r):
            acc -= Lm[r * 5 + j] * y[j]
        y[r] = acc / Lm[r * 5 + r]
    for r in range(4, -1, -1):
        acc = y[r]
        for j in range(r + 1, 5):
            acc -= Lm[j * 5 + r] * y[j]
        y[r] = acc / Lm[r * 5 + r]


@kernel(types.Tuple((b1, f8))(MODEL_T, f8_1, f8_1, f8_1, f8_1, f8_1, f8_1, f8, _F5, b1, _F5, f8_1, f8_1, f8_1))
def core_inertia(M: ModelArrays, rr: np.ndarray, v: np.ndarray, om: np.ndarray, ab: np.ndarray,
                 abd: np.ndarray, tau: np.ndarray, T: float, co: tuple, exact: bool, ax: tuple,
                 lam: np.ndarray, lamb: np.ndarray, md: np.ndarray) -> tuple[bool, float]:
    """Solve eqs. (19)-(20) with the link's and the tip mass's inertia (our extension; ``link.inertia``).

    Arguments as :func:`core` plus T (N), the tension of the tables. The link's distributed mass m_l sits
    at the sections of :func:`~flexmanip_estimator.model.link.inertia_rule`, the tip mass m_t at R_e; each
    mass element dm at p (body axes), ∂p/∂(a, b) = J, adds (Kane's form of the quasi-Lagrange eqs. 41a-d,
    ``docs/model.md``, "The link's inertia"): to M the block ∫ Gᵀ G dm, G = [I, -p̃, J] (eq. L1), to N the
    velocity products ∫ Gᵀ b dm, b = ω×V + ω×(ω×p) + 2 ω×ṗ + J̇ ȧb (eq. L2), and its weight -∫ Gᵀ g_b dm
    (eq. L3). The constraint (eq. 20) is eliminated, V̇ = R̃_e ω̇ - H (ä, b̈) - B_b, leaving the SPD 5 × 5
    system T_rᵀ M T_r (ω̇, ä, b̈) = T_rᵀ (τ - N - M t) (eq. L4), solved by Cholesky; λ_b from the force
    rows, λ_b = τ_f - N_V - M_V μ̇. Returns (ok, cond_1 of that 5 × 5 matrix in SI).
    Uses K's scratch (one caller at a time per model tuple; the estimator is sequential).
    """
    K = M[9]
    lk, ctab, cdtab = M[0], M[2], M[3]
    X = K[K_SCR:K_SCR + SCR_SIZE]
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = rr[0], rr[1], rr[2], rr[3], rr[4], rr[5], rr[6], rr[7], rr[8]
    vx, vy, vz = v[0], v[1], v[2]
    wx, wy, wz = om[0], om[1], om[2]
    a, b = ab[0], ab[1]
    ad, bd = abd[0], abd[1]
    c, h1, h2, _, _ = co
    m = K[K_M]
    sx, sy, sz = K[K_S], K[K_S + 1], K[K_S + 2]
    ixx, ixy, ixz = K[K_I], K[K_I + 1], K[K_I + 2]
    iyx, iyy, iyz = K[K_I + 3], K[K_I + 4], K[K_I + 5]
    izx, izy, izz = K[K_I + 6], K[K_I + 7], K[K_I + 8]
    ei, ml, mtip, kin = K[K_EI], K[K_ML], K[K_MT], K[K_KIN]
    gx, gy, gz = K[K_G], K[K_G + 1], K[K_G + 2]
    z0 = K[K_Z0]
    L = lk[LK_LENGTH]
    zr = lk[LK_ROOT_Z]
    gbx = r00 * gx + r10 * gy + r20 * gz
    gby = r01 * gx + r11 * gy + r21 * gz
    gbz = r02 * gx + r12 * gy + r22 * gz
    q2 = a * a + b * b
    c2 = 0.0
    if exact:
        uz, c, c2, _, _ = ax
        ez = z0 + uz
    else:
        ez = z0 - 0.5 * c * q2
    ca = c * a
    cbb = c * b
    ex, ey = a, b
    edz = -(ca * ad + cbb * bd)
    # -- the link's moments over its mass sections and the tip mass (eq. L5): Φ1 = ∫φ, Φ2 = ∫φ², Z1 = ∫z,
    # Z2 = ∫z², PZ = ∫φz, U1 = ∫u', PU = ∫φu', UU = ∫u'², ZU = ∫zu', U2 = ∫u'', PU2 = ∫φu'', UU2 = ∫u'u'' (dm)
    n = int(lk[LK_NMARK])
    off = 5 + 2 * n
    i, wt = tension_index(M, T)
    P1 = P2 = Z1 = Z2 = PZ = U1 = PU = UU = ZU = U2 = PU2 = UU2 = 0.0
    base0 = base1 = base2 = 0.0
    for p in range(IN_PANELS):
        width = K[K_SP + p]
        if exact:
            for k in range(IN_ORDER):
                col = off + IN_NODES + p * IN_ORDER + k
                d = ctab[i, col] + wt * cdtab[i, col]
                x = q2 * d
                y = 1.0 - x
                sq = math.sqrt(y)
                g1 = d / sq
                X[SCR_H + k] = x / (1.0 + sq)
                X[SCR_H + IN_ORDER + k] = g1
                X[SCR_H + 2 * IN_ORDER + k] = g1 * d / y
        for j in range(IN_ORDER):
            nd = p * IN_ORDER + j
            col = off + nd
            phi = ctab[i, col] + wt * cdtab[i, col]
            if exact:
                f0 = f1 = f2 = 0.0
                for k in range(IN_ORDER):
                    A = K[K_SA + j * IN_ORDER + k]
                    f0 += A * X[SCR_H + k]
                    f1 += A * X[SCR_H + IN_ORDER + k]
                    f2 += A * X[SCR_H + 2 * IN_ORDER + k]
                u = -L * (base0 + width * f0)
                u1 = -0.5 * L * (base1 + width * f1)
                u2 = -0.25 * L * (base2 + width * f2)
            else:
                col = off + 2 * IN_NODES + nd
                C = ctab[i, col] + wt * cdtab[i, col]
                u = -0.5 * q2 * C
                u1 = -0.5 * C
                u2 = 0.0
            dm = ml * K[K_SW + nd]
            z = zr + L * K[K_SX + nd] + u
            P1 += dm * phi
            P2 += dm * phi * phi
            Z1 += dm * z
            Z2 += dm * z * z
            PZ += dm * phi * z
            U1 += dm * u1
            PU += dm * phi * u1
            UU += dm * u1 * u1
            ZU += dm * z * u1
            U2 += dm * u2
            PU2 += dm * phi * u2
            UU2 += dm * u1 * u2
        if exact:
            s0 = s1 = s2 = 0.0
            for k in range(IN_ORDER):
                wr = K[K_SR + k]
                s0 += wr * X[SCR_H + k]
                s1 += wr * X[SCR_H + IN_ORDER + k]
                s2 += wr * X[SCR_H + 2 * IN_ORDER + k]
            base0 += width * s0
            base1 += width * s1
            base2 += width * s2
    # the tip mass: φ = 1, z = R_e,z, u' = -c/2, u'' = -c₂/4
    t1 = -0.5 * c
    t2 = -0.25 * c2
    mL = ml + mtip
    P1 += mtip
    P2 += mtip
    Z1 += mtip * ez
    Z2 += mtip * ez * ez
    PZ += mtip * ez
    U1 += mtip * t1
    PU += mtip * t1
    UU += mtip * t1 * t1
    ZU += mtip * ez * t1
    U2 += mtip * t2
    PU2 += mtip * t2
    UU2 += mtip * t1 * t2
    # first moment S_L = ∫p dm and P = ∫J dm (eq. L5)
    slx, sly, slz = P1 * a, P1 * b, Z1
    pza, pzb = 2.0 * a * U1, 2.0 * b * U1
    # -- N: the body's velocity products and weight (eqs. 41a-b), the elastic force (41c-d), the link's weight
    # (eq. L3: -[m_L g_b; S_L × g_b; Pᵀ g_b])
    px = m * vx + (wy * sz - wz * sy)
    py = m * vy + (wz * sx - wx * sz)
    pz = m * vz + (wx * sy - wy * sx)
    hx = ixx * wx + ixy * wy + ixz * wz + (sy * vz - sz * vy)
    hy = iyx * wx + iyy * wy + iyz * wz + (sz * vx - sx * vz)
    hz = izx * wx + izy * wy + izz * wz + (sx * vy - sy * vx)
    mt = m + mL
    n0 = (wy * pz - wz * py) - mt * gbx
    n1 = (wz * px - wx * pz) - mt * gby
    n2 = (wx * py - wy * px) - mt * gbz
    n3 = (vy * pz - vz * py) + (wy * hz - wz * hy) - (sy * gbz - sz * gby) - (sly * gbz - slz * gby)
    n4 = (vz * px - vx * pz) + (wz * hx - wx * hz) - (sz * gbx - sx * gbz) - (slz * gbx - slx * gbz)
    n5 = (vx * py - vy * px) + (wx * hy - wy * hx) - (sx * gby - sy * gbx) - (slx * gby - sly * gbx)
    kel = ei * (h1 + 2.0 * h2 * q2)
    n6 = kel * a - (P1 * gbx + pza * gbz)
    n7 = kel * b - (P1 * gby + pzb * gbz)
    Mm = X[SCR_M:SCR_M + 64]
    for k in range(36):
        Mm[(k // 6) * 8 + k % 6] = K[K_M6 + k]
    for k in range(6):
        Mm[k * 8 + 6] = Mm[k * 8 + 7] = Mm[48 + k] = Mm[56 + k] = 0.0
    Mm[54] = Mm[55] = Mm[62] = Mm[63] = 0.0
    if kin != 0.0:
        # -- the link's velocity products ∫ Gᵀ b dm (eq. L2), b = ω×V + ω×(ω×p) + 2 ω×ṗ + e_z β,
        # ṗ = J (ȧ, ḃ), β = 2 u' (ȧ² + ḃ²) + 4 u'' σ², σ = a ȧ + b ḃ
        sg = a * ad + b * bd
        qd2 = ad * ad + bd * bd
        cvx, cvy, cvz = wy * vz - wz * vy, wz * vx - wx * vz, wx * vy - wy * vx  # ω×V
        ww = wx * wx + wy * wy + wz * wz
        bet = 2.0 * U1 * qd2 + 4.0 * U2 * sg * sg  # ∫β
        pbet = 2.0 * PU * qd2 + 4.0 * PU2 * sg * sg  # ∫φβ
        ubet = 2.0 * UU * qd2 + 4.0 * UU2 * sg * sg  # ∫u'β
        # force rows: m_L ω×V + ω(ω·S_L) - |ω|² S_L + 2 ω×∫ṗ + e_z ∫β
        ws = wx * slx + wy * sly + wz * slz
        qx, qy, qz = P1 * ad, P1 * bd, 2.0 * U1 * sg  # ∫ṗ dm
        n0 += mL * cvx + wx * ws - ww * slx + 2.0 * (wy * qz - wz * qy)
        n1 += mL * cvy + wy * ws - ww * sly + 2.0 * (wz * qx - wx * qz)
        n2 += mL * cvz + wz * ws - ww * slz + 2.0 * (wx * qy - wy * qx) + bet
        # torque rows: S_L×(ω×V) + ω×(I_L ω) + 2 (ω tr D - D ω) + (b ∫φβ, -a ∫φβ, 0), D = ∫ ṗ pᵀ dm
        lxx, lyy, lzz = P2 * b * b + Z2, P2 * a * a + Z2, P2 * q2
        lxy, lxz, lyz = -P2 * a * b, -PZ * a, -PZ * b
        Iwx = lxx * wx + lxy * wy + lxz * wz
        Iwy = lxy * wx + lyy * wy + lyz * wz
        Iwz = lxz * wx + lyz * wy + lzz * wz
        trD = sg * (P2 + 2.0 * ZU)
        aw = a * wx + b * wy
        Dwx = ad * (P2 * aw + PZ * wz)
        Dwy = bd * (P2 * aw + PZ * wz)
        Dwz = 2.0 * sg * (PU * aw + ZU * wz)
        n3 += (sly * cvz - slz * cvy) + (wy * Iwz - wz * Iwy) + 2.0 * (wx * trD - Dwx) + b * pbet
        n4 += (slz * cvx - slx * cvz) + (wz * Iwx - wx * Iwz) + 2.0 * (wy * trD - Dwy) - a * pbet
        n5 += (slx * cvy - sly * cvx) + (wx * Iwy - wy * Iwx) + 2.0 * (wz * trD - Dwz)
        # modal rows: ∫φ b_x,y + 2 (a, b) ∫u' b_z
        fpx, fpy, fpz = P2 * a, P2 * b, PZ  # ∫φ p
        wf = wx * fpx + wy * fpy + wz * fpz
        fdx, fdy, fdz = P2 * ad, P2 * bd, 2.0 * PU * sg  # ∫φ ṗ
        phbx = P1 * cvx + wx * wf - ww * fpx + 2.0 * (wy * fdz - wz * fdy)
        phby = P1 * cvy + wy * wf - ww * fpy + 2.0 * (wz * fdx - wx * fdz)
        upx, upy, upz = PU * a, PU * b, ZU  # ∫u' p
        wu = wx * upx + wy * upy + wz * upz
        udx, udy = PU * ad, PU * bd  # ∫u' ṗ (x, y)
        ubz = U1 * cvz + wz * wu - ww * upz + 2.0 * (wx * udy - wy * udx) + ubet
        n6 += phbx + 2.0 * a * ubz
        n7 += phby + 2.0 * b * ubz
        # -- M += ∫ Gᵀ G dm (eq. L1): [[m_L I, -S̃_L, P], [S̃_L, I_L, Q], [Pᵀ, Qᵀ, Φ2 I + 4 UU (a, b)(a, b)ᵀ]]
        for k in range(3):
            Mm[k * 9] += mL
        # -S̃_L in (V, ω); (ω, V) is its transpose, S̃_L (the body's block is symmetric too)
        Mm[4] += slz
        Mm[5] -= sly
        Mm[8 + 3] -= slz
        Mm[8 + 5] += slx
        Mm[16 + 3] += sly
        Mm[16 + 4] -= slx
        for r in range(3):
            for cc in range(3, 6):
                Mm[cc * 8 + r] = Mm[r * 8 + cc]
        Mm[6] += P1
        Mm[8 + 7] += P1
        Mm[16 + 6] += pza
        Mm[16 + 7] += pzb
        Mm[3 * 8 + 3] += lxx
        Mm[3 * 8 + 4] += lxy
        Mm[3 * 8 + 5] += lxz
        Mm[4 * 8 + 3] += lxy
        Mm[4 * 8 + 4] += lyy
        Mm[4 * 8 + 5] += lyz
        Mm[5 * 8 + 3] += lxz
        Mm[5 * 8 + 4] += lyz
        Mm[5 * 8 + 5] += lzz
        Mm[3 * 8 + 6] += 2.0 * a * b * PU
        Mm[4 * 8 + 6] += PZ - 2.0 * a * a * PU
        Mm[5 * 8 + 6] += -P2 * b
        Mm[3 * 8 + 7] += 2.0 * b * b * PU - PZ
        Mm[4 * 8 + 7] += -2.0 * a * b * PU
        Mm[5 * 8 + 7] += P2 * a
        for r in range(6):
            Mm[48 + r] = Mm[r * 8 + 6]
            Mm[56 + r] = Mm[r * 8 + 7]
        Mm[54] = P2 + 4.0 * UU * a * a
        Mm[55] = Mm[62] = 4.0 * UU * a * b
        Mm[63] = P2 + 4.0 * UU * b * b
    # B_b (eqs. 20, 44, 45c) as in core
    tx = vx + (wy * ez - wz * ey) + 2.0 * ad
    ty = vy + (wz * ex - wx * ez) + 2.0 * bd
    tz = vz + (wx * ey - wy * ex) + 2.0 * edz
    Bx = wy * tz - wz * ty
    By = wz * tx - wx * tz
    Bz = wx * ty - wy * tx - c * (ad * ad + bd * bd)
    if exact:
        sr = a * ad + b * bd
        Bz = Bz - c2 * (sr * sr)
    # rhs r = τ - N - M t, t = [-B_b; 0; 0] (eq. L4)
    rv = X[SCR_B:SCR_B + 8]
    rv[0], rv[1], rv[2] = tau[0] - n0, tau[1] - n1, tau[2] - n2
    rv[3], rv[4], rv[5] = tau[3] - n3, tau[4] - n4, tau[5] - n5
    rv[6], rv[7] = -n6, -n7
    for r in range(8):
        rv[r] += Mm[r * 8] * Bx + Mm[r * 8 + 1] * By + Mm[r * 8 + 2] * Bz
    # T_r (8 × 5): columns ω̇_k -> [R_e × e_k; e_k; 0], (ä, b̈) -> [-H; 0; I]
    Tr = X[SCR_T:SCR_T + 40]
    for k in range(40):
        Tr[k] = 0.0
    Tr[0 * 5 + 1], Tr[0 * 5 + 2] = -ez, ey
    Tr[1 * 5 + 0], Tr[1 * 5 + 2] = ez, -ex
    Tr[2 * 5 + 0], Tr[2 * 5 + 1] = -ey, ex
    Tr[0 * 5 + 3] = -1.0
    Tr[1 * 5 + 4] = -1.0
    Tr[2 * 5 + 3], Tr[2 * 5 + 4] = ca, cbb
    Tr[3 * 5 + 0] = Tr[4 * 5 + 1] = Tr[5 * 5 + 2] = Tr[6 * 5 + 3] = Tr[7 * 5 + 4] = 1.0
    MT = X[SCR_MT:SCR_MT + 40]
    for r in range(8):
        for k in range(5):
            acc = 0.0
            for j in range(8):
                acc += Mm[r * 8 + j] * Tr[j * 5 + k]
            MT[r * 5 + k] = acc
    Rd = X[SCR_R:SCR_R + 25]
    y = X[SCR_Y:SCR_Y + 5]
    for r in range(5):
        acc = 0.0
        for j in range(8):
            acc += Tr[j * 5 + r] * rv[j]
        y[r] = acc
        for k in range(r, 5):
            acc = 0.0
            for j in range(8):
                acc += Tr[j * 5 + r] * MT[j * 5 + k]
            Rd[r * 5 + k] = acc
            Rd[k * 5 + r] = acc
    nk = 0.0  # ‖Rd‖₁ before the factorisation overwrites it
    for k in range(5):
        acc = 0.0
        for r in range(5):
            acc += abs(Rd[r * 5 + k])
        nk = pmax(nk, acc)
    # Cholesky Rd = L Lᵀ in place (lower triangle)
    for k in range(5):
        dkk = Rd[k * 5 + k]
        for j in range(k):
            dkk -= Rd[k * 5 + j] * Rd[k * 5 + j]
        if not dkk > 0.0:
            return False, math.nan
        lkk = math.sqrt(dkk)
        Rd[k * 5 + k] = lkk
        for r in range(k + 1, 5):
            acc = Rd[r * 5 + k]
            for j in range(k):
                acc -= Rd[r * 5 + j] * Rd[k * 5 + j]
            Rd[r * 5 + k] = acc / lkk
    _chol_solve5(Rd, y)
    # the inverse's 1-norm for cond (columns of Rd⁻¹)
    Iv = X[SCR_INV:SCR_INV + 25]
    ni = 0.0
    for k in range(5):
        col = Iv[k * 5:k * 5 + 5]
        for r in range(5):
            col[r] = 1.0 if r == k else 0.0
        _chol_solve5(Rd, col)
        acc = 0.0
        for r in range(5):
            acc += abs(col[r])
        ni = pmax(ni, acc)
    # μ̇ = T_r ν̇ + t
    for r in range(8):
        acc = 0.0
        for k in range(5):
            acc += Tr[r * 5 + k] * y[k]
        md[r] = acc
    md[0] -= Bx
    md[1] -= By
    md[2] -= Bz
    # λ_b = τ_f - N_V - M_V μ̇ (G's force rows are I)
    lv = (tau[0] - n0, tau[1] - n1, tau[2] - n2)
    for r in range(3):
        acc = lv[r]
        for j in range(8):
            acc -= Mm[r * 8 + j] * md[j]
        lamb[r] = acc
    lx, ly, lz = lamb[0], lamb[1], lamb[2]
    lam[0] = r00 * lx + r01 * ly + r02 * lz
    lam[1] = r10 * lx + r11 * ly + r12 * lz
    lam[2] = r20 * lx + r21 * ly + r22 * lz
    return True, nk * ni

@kernel(types.Tuple((b1, f8))(MODEL_T, f8_1, f8_1, f8_1, f8_1, f8_1, f8_1, f8, b1, _F5, f8_1, f8_1, f8_1))
def core_any(M: ModelArrays, rr: np.ndarray, v: np.ndarray, om: np.ndarray, ab: np.ndarray,
             abd: np.ndarray, tau: np.ndarray, T: float, exact: bool, ax: tuple,
             lam: np.ndarray, lamb: np.ndarray, md: np.ndarray) -> tuple[bool, float]:
    """:func:`core_inertia` if the model tuple asks for it (K_GEN), else the closed form :func:`core`, at T."""
    if M[9][K_GEN] != 0.0:
        return core_inertia(M, rr, v, om, ab, abd, tau, T, dyn_coeffs(M, T), exact, ax, lam, lamb, md)
    return core(M, rr, v, om, ab, abd, tau, dyn_coeffs(M, T), exact, ax, lam, lamb, md)


@kernel(f8(f8_1))
def _sum(x: np.ndarray) -> float:
    """Python's ``sum`` of a float list (3.11: left to right from 0)."""
    s = 0.0
    for k in range(x.size):
        s += x[k]
    return s


@kernel(types.Tuple((i8, f8, f8))(MODEL_T, f8_1, f8_1, f8_1, f8_1, f8_1, f8_1, f8, b1, f8_1, f8_1, f8_1))
def solve(M: ModelArrays, R9: np.ndarray, V: np.ndarray, w: np.ndarray, ab: np.ndarray,
          abd: np.ndarray, tau: np.ndarray, tension: float, given: bool,
          lam: np.ndarray, lamb: np.ndarray, md: np.ndarray) -> tuple[int, float, float]:
    """Solve eqs. (19)-(20) for μ̇ and λ at one sample: ``ContactModel.solve_floats``.

    Args: ``R9`` R row-major (9,); V_o (3,), ω (3,) body axes; ab, abd (2,); tau (6,) body axes;
    ``given`` False: the ``tensioned`` shape solves its fixed point T = max(0, -λ_b,z(T)) with
    :data:`TENSION_ITERATIONS` solves from the hanging tension (other shapes use T = 0);
    ``given`` True: solve at ``tension`` (N). Writes λ (world, N) into ``lam`` (3,), λ_b into
    ``lamb`` (3,), μ̇ into ``md`` (8,) (meaningful only with status OK).

    Returns:
        (status, cond, tension_out): status :data:`OK`, :data:`BEYOND_REACH`, :data:`NONFINITE_INPUT`
        (also a non-finite given tension) or :data:`NONFINITE_RESULT`; cond the 1-norm condition
        number of the reduced saddle matrix; tension_out = max(0, -λ_b,z) (N), or with
        BEYOND_REACH the tension at which the reach was exceeded (for the message).
    """
    lk = M[0]
    nan = math.nan
    tot = _sum(R9) + _sum(V) + _sum(w) + _sum(ab) + _sum(abd) + _sum(tau)
    if not math.isfinite(tot):
        return NONFINITE_INPUT, nan, nan
    exact = lk[LK_EXACT] != 0.0
    rho = ab[0] * ab[0] + ab[1] * ab[1]
    ax = (0.0, 0.0, 0.0, 0.0, 0.0)
    if lk[LK_TDEP] != 0.0 and not given:
        T = lk[LK_HANGING]
        T_prev = r_prev = 0.0
        cond = nan
        for k in range(TENSION_ITERATIONS):
            if exact:
                ok, ax = axial_terms(M, T, rho)
                if not ok:
                    return BEYOND_REACH, nan, T
            ok, cond = core_any(M, R9, V, w, ab, abd, tau, T, exact, ax, lam, lamb, md)
            if not ok:
                return NONFINITE_RESULT, nan, nan
            if k == TENSION_ITERATIONS - 1:
                break
            res = pmax(0.0, -lamb[2]) - T
            den = res - r_prev
            T_next = T - res * (T - T_prev) / den if (k > 0 and den != 0.0) else T + res
            T_prev, r_prev, T = T, res, pmax(T_next, 0.0)
    else:
        if given and not math.isfinite(tension):
            return NONFINITE_INPUT, nan, nan
        T0 = tension if given else 0.0
        if exact:
            ok, ax = axial_terms(M, T0, rho)
            if not ok:
                return BEYOND_REACH, nan, T0
        ok, cond = core_any(M, R9, V, w, ab, abd, tau, T0, exact, ax, lam, lamb, md)
        if not ok:
            return NONFINITE_RESULT, nan, nan
    if not math.isfinite(_sum(lam) + _sum(md) + cond):
        return NONFINITE_RESULT, cond, nan
    return OK, cond, pmax(0.0, -lamb[2])


@kernel(types.Tuple((i8, f8, f8))(MODEL_T, f8_1, f8, b1, f8_1))
def solve_flat(M: ModelArrays, x: np.ndarray, tension: float, given: bool, out: np.ndarray) -> tuple[int, float, float]:
    """:func:`solve` on one flat input and output (one array each way for a Python caller).

    ``x`` (25,) = [R row-major (9), V_o (3), ω (3), ab (2), abd (2), τ (6)];
    ``out`` (14,) = [λ (3), λ_b (3), μ̇ (8)].
    """
    return solve(M, x[0:9], x[9:12], x[12:15], x[15:17], x[17:19], x[19:25], tension, given,
                 out[0:3], out[3:6], out[6:14])


@kernel(types.void(MODEL_T, f8_2, f8_1, b1, f8_2, i8_1, f8_1, f8_1))
def solve_many(M: ModelArrays, X: np.ndarray, tension: np.ndarray, given: bool,
               out: np.ndarray, status: np.ndarray, cond: np.ndarray, tension_out: np.ndarray) -> None:
    """:func:`solve_flat` per row: X (n, 25), tension (n,) -> out (n, 14), status, cond, tension_out (n,)."""
    for k in range(X.shape[0]):
        status[k], cond[k], tension_out[k] = solve_flat(M, X[k], tension[k], given, out[k])
