"""The paper's constrained model (eqs. 11, 15-20, 41, 44) solved for the contact force λ.

State: body position R_o (world, m), orientation R (3, 3, body -> world), link coordinates
ab = (a, b) (m). Quasi-velocities μ = (V_o, ω, ȧ, ḃ): V_o (m/s) and ω (rad/s) in body axes.
λ (N) is the force the end-effector applies to the stand, **world** axes (contract); the stand
acts with -λ on the tip. With g_b = Rᵀ g, S the body's first moment, p = m V + ω×S,
h = I ω + S×V, λ_b = Rᵀ λ, R_e = R_e^B(a, b) (eq. 8), H = ∂R_e/∂(a, b), and the link's weight
(when enabled) as a distributed load at r̄(a, b), the quasi-Lagrange equations (41a-d) are::

    m V̇ - S̃ ω̇ + ω×p - (m + m_l) g_b + λ_b                         = τ_f   (41a)
    S̃ V̇ + I ω̇ + V×p + ω×h - S×g_b - m_l r̄×g_b + R_e×λ_b          = τ_m   (41b)
    ∂U/∂(a, b) + Hᵀ λ_b                                               = 0     (41c, d; massless link)

i.e. ``M μ̇ + N + F λ = [τ; 0, 0]`` (eq. 19) with F = [Rᵀ; S(R_e) Rᵀ; Hᵀ Rᵀ], and the twice
differentiated constraint Ω = R R_e + R_o - P_C (eqs. 11, 20, 44)::

    A μ̇ + B = 0,  A = R [I, -S(R_e), H] = Fᵀ,
    B = R (ω×V + ω×(ω×R_e) + 2 ω×Ṙ_e + [0, 0, -c (ȧ² + ḃ²)]),  Ṙ_e = H (ȧ, ḃ).

Axial shortening (``axial_shortening=`` / ``rig.link_axial_shortening``): ``second_order`` is the
paper's eq. (5), c = C(L_a) constant. ``exact`` (our extension of eq. 5, see
:mod:`flexmanip_estimator.model.link`) uses u = f(ρ), ρ = a² + b², everywhere eq. (5) entered:
R_e,z = Lz/2 + L_a + f_La(ρ), c = -2 f_La'(ρ) in H and Ṙ_e, the extra term -c₂ (a ȧ + b ḃ)²
(c₂ = -4 f_La''(ρ)) in B_z (eq. 44/45c), and r̄_z, ∂r̄_z/∂(a, b) of the link weight from the mean of
f_s. U_E (eq. 16) is unchanged.

The rotational constraint term (J_dᵀ)⁻¹ (∂Ω/∂θ)ᵀ λ of eq. (41b) is written in its singularity-free
form R_e × λ_b. Potential: U = EI/2 (H_φ1 q² + H_φ2 q⁴) - m gᵀR_o - gᵀ R S - m_l gᵀ(R_o + R r̄)
(eqs. 16-18 plus the link weight, our extension; ``link_weight=False`` or ``link.mass = 0`` is the
paper). Kinetic energy (eq. 15): T = ½ m V·V - Vᵀ S̃ ω + ½ ωᵀ I ω (massless link).

Fast path: the 6 × 6 body mass matrix is constant per rig and inverted once; the body accelerations
are eliminated (Schur complement), leaving the symmetric 5 × 5 saddle system
``[[W, H], [Hᵀ, 0]]`` (W = Gᵀ M⁻¹ G, G = [I; S(R_e)]) in (λ_b, ä, b̈), solved in closed form
(3 × 3 adjugate, then 2 × 2). The same scalar arithmetic runs on Python floats (one sample) and on
numpy arrays (a batch), so per-sample and batch results agree to rounding (in fact bit for bit).

Condition number (``cond``): the exact 1-norm condition number ‖K‖₁ ‖K⁻¹‖₁ of that reduced
5 × 5 matrix K = [[W, H], [Hᵀ, 0]] in SI units (W in 1/kg and m²/(kg m²), H dimensionless),
computed from its closed-form inverse. It is ~10-100 for the seed rig; the caller may reject
samples above a threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import reduce
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from flexmanip_estimator.model.errors import ModelError
from flexmanip_estimator.model.link import LinkCoeffs, LinkModel
from flexmanip_estimator.model.rotations import skew
from flexmanip_estimator.rig import RigParams

TENSION_ITERATIONS: int = 4  # solves per sample for the tensioned shape: fixed-point step, then secant steps


@dataclass(slots=True)
class Solution:
    """One solve of eqs. (19)-(20).

    Attributes:
        lam: (3,) λ, force the end-effector applies to the stand, world axes, N.
        lam_body: (3,) λ_b = Rᵀ λ, body axes, N.
        mu_dot: (8,) μ̇ = [V̇_o (m/s², body axes), ω̇ (rad/s², body axes), ä, b̈ (m/s²)].
        cond: 1-norm condition number of the reduced 5 × 5 saddle matrix (see module doc).
        tension: axial link tension implied by this solution, max(0, -λ_b,z), N (what the next
            fixed-point step of the ``tensioned`` shape would use).
    """

    lam: np.ndarray
    lam_body: np.ndarray
    mu_dot: np.ndarray
    cond: float
    tension: float


def _vmax_batch(*xs: Any) -> Any:
    return reduce(np.maximum, xs)


def _core(r: Any, v: Any, w: Any, ab: Any, abd: Any, tau: Any, co: Any, K: Any, vmax: Any,  # noqa: PLR0917
          ax: Any = None) -> tuple:
    """Closed-form solve in scalar components; every argument is a float or an (n,) array.

    ``ax``: None for eq. (5), else ``LinkModel.dyn_axial`` terms (u_tip, c, c₂, u_mean, c_mean) of the
    exact shortening (our extension), which replace -½ c ρ, c, 0, -½ c_mean ρ and c_mean.
    """
    r00, r01, r02, r10, r11, r12, r20, r21, r22 = r
    vx, vy, vz = v
    wx, wy, wz = w
    a, b = ab
    ad, bd = abd
    f0, f1, f2, f3, f4, f5 = tau
    c, h1, h2, pb, cb = co
    (m, sx, sy, sz, ixx, ixy, ixz, iyx, iyy, iyz, izx, izy, izz, Mi, ei, ml, gx, gy, gz, z0, zb) = K
    # gravity in body axes
    gbx = r00 * gx + r10 * gy + r20 * gz
    gby = r01 * gx + r11 * gy + r21 * gz
    gbz = r02 * gx + r12 * gy + r22 * gz
    q2 = a * a + b * b
    if ax is None:  # eq. (5)
        c2 = None
        ez = z0 - 0.5 * c * q2
        rz = zb - 0.5 * cb * q2
    else:  # exact shortening (our extension of eq. 5)
        uz, c, c2, uzm, cb = ax
        ez = z0 + uz
        rz = zb + uzm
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
    # tau - N (body rows)
    e0 = f0 - ((wy * pz - wz * py) - mt * gbx)
    e1 = f1 - ((wz * px - wx * pz) - mt * gby)
    e2 = f2 - ((wx * py - wy * px) - mt * gbz)
    e3 = f3 - ((vy * pz - vz * py) + (wy * hz - wz * hy) - (sy * gbz - sz * gby) - ml * (ry * gbz - rz * gby))
    e4 = f4 - ((vz * px - vx * pz) + (wz * hx - wx * hz) - (sz * gbx - sx * gbz) - ml * (rz * gbx - rx * gbz))
    e5 = f5 - ((vx * py - vy * px) + (wx * hy - wy * hx) - (sx * gby - sy * gbx) - ml * (rx * gby - ry * gbx))
    # modal rows N_ab = ∂U/∂(a, b)
    kel = ei * (h1 + 2.0 * h2 * q2)
    na = kel * a - ml * (gbx * pb - gbz * cb * a)
    nb = kel * b - ml * (gby * pb - gbz * cb * b)
    # y = M⁻¹ (τ - N)
    y = [
        Mi[6 * i] * e0 + Mi[6 * i + 1] * e1 + Mi[6 * i + 2] * e2
        + Mi[6 * i + 3] * e3 + Mi[6 * i + 4] * e4 + Mi[6 * i + 5] * e5
        for i in range(6)
    ]
    # Y_k = M⁻¹ G e_k, G e_k = [e_k; R_e × e_k]: R_e×e_x = (0, ez, -ey), ×e_y = (-ez, 0, ex), ×e_z = (ey, -ex, 0)
    Y0 = [Mi[6 * i] + Mi[6 * i + 4] * ez - Mi[6 * i + 5] * ey for i in range(6)]
    Y1 = [Mi[6 * i + 1] - Mi[6 * i + 3] * ez + Mi[6 * i + 5] * ex for i in range(6)]
    Y2 = [Mi[6 * i + 2] + Mi[6 * i + 3] * ey - Mi[6 * i + 4] * ex for i in range(6)]
    # W = Gᵀ M⁻¹ G (symmetric), (G e_j)ᵀ Y = Y[j] + (R_e × e_j)·Y[3:6]
    w00 = Y0[0] + ez * Y0[4] - ey * Y0[5]
    w01 = Y1[0] + ez * Y1[4] - ey * Y1[5]
    w02 = Y2[0] + ez * Y2[4] - ey * Y2[5]
    w11 = Y1[1] - ez * Y1[3] + ex * Y1[5]
    w12 = Y2[1] - ez * Y2[3] + ex * Y2[5]
    w22 = Y2[2] + ey * Y2[3] - ex * Y2[4]
    # B_b = ω×(V + ω×R_e + 2 Ṙ_e) + [0, 0, -c(ȧ² + ḃ²)]
    tx = vx + (wy * ez - wz * ey) + 2.0 * ad
    ty = vy + (wz * ex - wx * ez) + 2.0 * bd
    tz = vz + (wx * ey - wy * ex) + 2.0 * edz
    Bx = wy * tz - wz * ty
    By = wz * tx - wx * tz
    Bz = wx * ty - wy * tx - c * (ad * ad + bd * bd)
    if c2 is not None:  # exact shortening: 4 f'' (a ȧ + b ḃ)²
        Bz = Bz - c2 * (a * ad + b * bd) ** 2
    # r1 = -B_b - Gᵀ y, Gᵀ y = y_V + y_ω × R_e
    r1x = -Bx - (y[0] + (y[4] * ez - y[5] * ey))
    r1y = -By - (y[1] + (y[5] * ex - y[3] * ez))
    r1z = -Bz - (y[2] + (y[3] * ey - y[4] * ex))
    # W⁻¹ by the adjugate
    A00 = w11 * w22 - w12 * w12
    A01 = w02 * w12 - w01 * w22
    A02 = w01 * w12 - w02 * w11
    A11 = w00 * w22 - w02 * w02
    A12 = w01 * w02 - w00 * w12
    A22 = w00 * w11 - w01 * w01
    idet = 1.0 / (w00 * A00 + w01 * A01 + w02 * A02)
    i00, i01, i02, i11, i12, i22 = A00 * idet, A01 * idet, A02 * idet, A11 * idet, A12 * idet, A22 * idet
    # Z = W⁻¹ H, H = [[1, 0], [0, 1], [-ca, -cb]]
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
    ids = 1.0 / (s00 * s11 - s01 * s01)
    j00, j01, j11 = s11 * ids, -s01 * ids, s00 * ids
    add = j00 * g0 + j01 * g1
    bdd = j01 * g0 + j11 * g1
    lx = z0x * add + z1x * bdd - u1x
    ly = z0y * add + z1y * bdd - u1y
    lz = z0z * add + z1z * bdd - u1z
    du = [y[i] - (Y0[i] * lx + Y1[i] * ly + Y2[i] * lz) for i in range(6)]
    Lx = r00 * lx + r01 * ly + r02 * lz
    Ly = r10 * lx + r11 * ly + r12 * lz
    Lz = r20 * lx + r21 * ly + r22 * lz
    # cond_1 of K = [[W, H], [Hᵀ, 0]]; K⁻¹ = [[W⁻¹ - Z S⁻¹ Zᵀ, Z S⁻¹], [S⁻¹ Zᵀ, -S⁻¹]]
    aca, acb = abs(ca), abs(cbb)
    nk = vmax(
        abs(w00) + abs(w01) + abs(w02) + 1.0,
        abs(w01) + abs(w11) + abs(w12) + 1.0,
        abs(w02) + abs(w12) + abs(w22) + aca + acb,
        1.0 + aca,
        1.0 + acb,
    )
    t0x, t0y, t0z = z0x * j00 + z1x * j01, z0y * j00 + z1y * j01, z0z * j00 + z1z * j01
    t1x, t1y, t1z = z0x * j01 + z1x * j11, z0y * j01 + z1y * j11, z0z * j01 + z1z * j11
    k00 = i00 - (t0x * z0x + t1x * z1x)
    k01 = i01 - (t0x * z0y + t1x * z1y)
    k02 = i02 - (t0x * z0z + t1x * z1z)
    k11 = i11 - (t0y * z0y + t1y * z1y)
    k12 = i12 - (t0y * z0z + t1y * z1z)
    k22 = i22 - (t0z * z0z + t1z * z1z)
    ni = vmax(
        abs(k00) + abs(k01) + abs(k02) + abs(t0x) + abs(t1x),
        abs(k01) + abs(k11) + abs(k12) + abs(t0y) + abs(t1y),
        abs(k02) + abs(k12) + abs(k22) + abs(t0z) + abs(t1z),
        abs(t0x) + abs(t0y) + abs(t0z) + abs(j00) + abs(j01),
        abs(t1x) + abs(t1y) + abs(t1z) + abs(j01) + abs(j11),
    )
    return (Lx, Ly, Lz), (lx, ly, lz), (*du, add, bdd), nk * ni


class ContactModel:
    """The paper's model of one rig, solved for λ (eqs. 19, 20).

    Args:
        rig: the rig.
        mode_shape: assumed mode (see :mod:`flexmanip_estimator.model.link`); None: ``rig.link_mode_shape``.
        link_weight: include the weight of link + end-effector (``rig.link_mass``) as a distributed
            load (our extension; False, or ``link.mass = 0``, reproduces the paper exactly).
        axial_shortening: ``second_order`` (the paper's eq. 5) or ``exact`` (our extension of eq. 5);
            None: ``rig.link_axial_shortening``.
    """

    def __init__(self, rig: RigParams, *, mode_shape: str | None = None, link_weight: bool = True,
                 axial_shortening: str | None = None) -> None:
        self.rig = rig
        self.link = LinkModel(rig, mode_shape, axial_shortening=axial_shortening)
        self.axial_exact = self.link.axial_exact
        self.link_weight = bool(link_weight)
        self.m = float(rig.body_mass)
        self.S = np.array(rig.body_first_moment, dtype=float)
        self.I = np.array(rig.body_inertia, dtype=float)
        self.m_link = float(rig.link_mass) if self.link_weight else 0.0
        self.g = np.array(rig.gravity, dtype=float)
        St = skew(self.S)
        M6 = np.zeros((6, 6))
        M6[:3, :3] = self.m * np.eye(3)
        M6[:3, 3:] = -St
        M6[3:, :3] = St
        M6[3:, 3:] = self.I
        self.M6 = M6
        Mi = np.linalg.inv(M6)
        self.M6_inv = 0.5 * (Mi + Mi.T)
        L = self.link.length
        self._z0 = self.link.root_z + L
        self._zb = self.link.root_z + 0.5 * L
        self._K = (
            self.m, *self.S.tolist(), *self.I.ravel().tolist(), self.M6_inv.ravel().tolist(),
            self.link.ei, self.m_link, *self.g.tolist(), self._z0, self._zb,
        )

    # -- helpers ------------------------------------------------------------------------------
    def _co(self, tension: float | None) -> LinkCoeffs:
        return self.link.coeffs(self.link.hanging_tension if tension is None else tension)

    @staticmethod
    def _vec(x: ArrayLike, shape: tuple[int, ...], name: str) -> np.ndarray:
        arr = np.asarray(x, dtype=float)
        if arr.shape != shape:
            raise ModelError(f"{name} must have shape {shape}, got {arr.shape}")
        if not np.all(np.isfinite(arr)):
            raise ModelError(f"{name} must be finite")
        return arr

    # -- the solve ----------------------------------------------------------------------------
    def solve(  # noqa: PLR0917
        self,
        R: ArrayLike,
        V: ArrayLike,
        omega: ArrayLike,
        ab: ArrayLike,
        ab_dot: ArrayLike,
        tau: ArrayLike,
        *,
        tension: float | None = None,
    ) -> Solution:
        """Solve eqs. (19)-(20) for μ̇ and λ at one sample.

        Args:
            R: (3, 3) body -> world rotation (orthonormal; not re-orthonormalised).
            V: (3,) V_o, m/s, body axes.
            omega: (3,) ω, rad/s, body axes.
            ab: (2,) (a, b), m.
            ab_dot: (2,) (ȧ, ḃ), m/s.
            tau: (6,) generalized force [force (N), torque (N m)] at the body origin, body axes.
            tension: axial link tension (N) for the ``tensioned`` shape; None: solve the fixed point
                T = max(0, -λ_b,z(T)) starting from the rig's hanging weight with
                :data:`TENSION_ITERATIONS` solves (one fixed-point step, then secant steps; a fixed
                count, so deterministic and without history). Ignored by the other shapes.

        Returns:
            :class:`Solution` (λ in world axes). Raises ModelError on wrong shapes or non-finite input.
        """
        try:
            x = np.concatenate(
                (np.reshape(R, 9), np.reshape(V, 3), np.reshape(omega, 3), np.reshape(ab, 2),
                 np.reshape(ab_dot, 2), np.reshape(tau, 6)),
                dtype=float,
            ).tolist()
        except (ValueError, TypeError) as exc:
            raise ModelError(f"bad input shape: {exc}") from None
        if np.shape(R) != (3, 3):
            raise ModelError(f"R must have shape (3, 3), got {np.shape(R)}")
        return self.solve_floats(x[0:9], x[9:12], x[12:15], x[15:17], x[17:19], x[19:25], tension)[0]

    def solve_floats(self, r: list[float], v: list[float], w: list[float], q: list[float],  # noqa: PLR0917
                     qd: list[float], t: list[float], tension: float | None = None,
                     ) -> tuple[Solution, list[float]]:
        """Hot path of :meth:`solve` for a caller that already holds Python floats (the state filter).

        ``r`` is R row-major (9,), the others as in :meth:`solve`; no shape checks (the caller builds
        the lists), the same finiteness checks and the same arithmetic. Returns the Solution and μ̇ as
        a list (the caller integrates with it, no array round trip).
        """
        if not math.isfinite(sum(r) + sum(v) + sum(w) + sum(q) + sum(qd) + sum(t)):
            raise ModelError("non-finite input to ContactModel.solve")
        try:
            L, lb, md, cond = self._solve_scalar(r, v, w, q, qd, t, tension)
        except ArithmeticError as exc:  # 1/0 of a degenerate (e.g. overflowed) saddle matrix
            raise ModelError(f"solve failed: {type(exc).__name__}: {exc} (input out of range?)") from None
        if not math.isfinite(sum(L) + sum(md) + cond):
            raise ModelError("solve produced a non-finite result (input out of range?)")
        return Solution(np.array(L), np.array(lb), np.array(md), cond, max(0.0, -lb[2])), md

    def _solve_scalar(self, r: list, v: list, w: list, q: list, qd: list, t: list,  # noqa: PLR0917
                      tension: float | None) -> tuple:
        link = self.link
        exact = link.axial_exact
        rho = q[0] * q[0] + q[1] * q[1]
        if link.tension_dependent and tension is None:
            T = link.hanging_tension
            T_prev = r_prev = 0.0
            for k in range(TENSION_ITERATIONS):
                ax = link.dyn_axial(T, rho) if exact else None
                L, lb, md, cond = _core(r, v, w, q, qd, t, link.dyn_coeffs(T), self._K, max, ax)
                if k == TENSION_ITERATIONS - 1:
                    break
                res = max(0.0, -lb[2]) - T
                den = res - r_prev
                T_next = T - res * (T - T_prev) / den if (k > 0 and den != 0.0) else T + res
                T_prev, r_prev, T = T, res, max(T_next, 0.0)
        else:
            if tension is not None and not math.isfinite(tension):
                raise ModelError("tension must be finite")
            T0 = 0.0 if tension is None else float(tension)
            ax = link.dyn_axial(T0, rho) if exact else None
            L, lb, md, cond = _core(r, v, w, q, qd, t, link.dyn_coeffs(T0), self._K, max, ax)
        return L, lb, md, cond

    def solve_batch(  # noqa: PLR0917
        self,
        R: ArrayLike,
        V: ArrayLike,
        omega: ArrayLike,
        ab: ArrayLike,
        ab_dot: ArrayLike,
        tau: ArrayLike,
        tension: ArrayLike | None = None,
    ) -> dict[str, np.ndarray]:
        """Vectorised :meth:`solve` over n samples (same arithmetic; equal to rounding).

        Args: R (n, 3, 3); V, omega (n, 3); ab, ab_dot (n, 2); tau (n, 6); tension None, scalar or (n,) N.

        Returns:
            dict with ``lam`` (n, 3) world N, ``lam_body`` (n, 3), ``mu_dot`` (n, 8), ``cond`` (n,),
            ``tension`` (n,) N. Raises ModelError if any input is non-finite or mis-shaped.
        """
        Ra = np.asarray(R, dtype=float)
        if Ra.ndim != 3 or Ra.shape[1:] != (3, 3):
            raise ModelError(f"R must have shape (n, 3, 3), got {Ra.shape}")
        n = Ra.shape[0]
        Va = self._vec(V, (n, 3), "V")
        Wa = self._vec(omega, (n, 3), "omega")
        Qa = self._vec(ab, (n, 2), "ab")
        Qd = self._vec(ab_dot, (n, 2), "ab_dot")
        Ta = self._vec(tau, (n, 6), "tau")
        if not np.all(np.isfinite(Ra)):
            raise ModelError("R must be finite")
        # component rows as contiguous (n,) arrays: the scalar arithmetic of _core then vectorises
        r = list(np.ascontiguousarray(Ra.reshape(n, 9).T))
        v, w, q, qd, t = (list(np.ascontiguousarray(z.T)) for z in (Va, Wa, Qa, Qd, Ta))
        link = self.link
        exact = link.axial_exact
        rho = q[0] * q[0] + q[1] * q[1]
        if link.tension_dependent and tension is None:
            T = np.full(n, link.hanging_tension)
            T_prev = r_prev = np.zeros(n)
            for k in range(TENSION_ITERATIONS):
                ax = link.dyn_axial_batch(T, rho) if exact else None
                L, lb, md, cond = _core(r, v, w, q, qd, t, link.dyn_coeffs_batch(T), self._K, _vmax_batch, ax)
                if k == TENSION_ITERATIONS - 1:
                    break
                res = np.maximum(0.0, -lb[2]) - T
                den = res - r_prev
                ok = (den != 0.0) & (k > 0)
                T_next = np.where(ok, T - res * (T - T_prev) / np.where(ok, den, 1.0), T + res)
                T_prev, r_prev, T = T, res, np.maximum(T_next, 0.0)
        else:
            T0 = np.zeros(n) if tension is None else np.broadcast_to(np.asarray(tension, dtype=float), (n,))
            if not np.all(np.isfinite(T0)):
                raise ModelError("tension must be finite")
            ax = link.dyn_axial_batch(T0, rho) if exact else None
            L, lb, md, cond = _core(r, v, w, q, qd, t, link.dyn_coeffs_batch(T0), self._K, _vmax_batch, ax)
        out = {
            "lam": np.stack(L, axis=-1).reshape(n, 3),
            "lam_body": np.stack(lb, axis=-1).reshape(n, 3),
            "mu_dot": np.stack([np.broadcast_to(z, (n,)) for z in md], axis=-1),
            "cond": np.broadcast_to(cond, (n,)).copy(),
            "tension": np.maximum(0.0, -np.broadcast_to(lb[2], (n,))),
        }
        if not (np.all(np.isfinite(out["lam"])) and np.all(np.isfinite(out["mu_dot"]))
                and np.all(np.isfinite(out["cond"]))):
            raise ModelError("solve_batch produced a non-finite result (input out of range?)")
        return out

    # -- the paper's matrices (readable numpy, for tests and for other solvers) ----------------------
    def matrices(
        self,
        R: ArrayLike,
        V: ArrayLike,
        omega: ArrayLike,
        ab: ArrayLike,
        ab_dot: ArrayLike,
        *,
        tension: float | None = None,
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """M (8, 8), N (8,), F (8, 3), A (3, 8), B (3,) of eqs. (19)-(20): M μ̇ + N + F λ = [τ; 0; 0], A μ̇ + B = 0.

        Inputs as in :meth:`solve`; λ in world axes (so F and A contain R). ``tension`` (N) selects
        the ``tensioned`` coefficients (None: the rig's hanging weight). Units: rows of N and F in
        N, N m and N (modal rows, per m of a, b); A dimensionless / m; B in m/s².
        """
        R = self._vec(R, (3, 3), "R")
        V = self._vec(V, (3,), "V")
        w = self._vec(omega, (3,), "omega")
        q = self._vec(ab, (2,), "ab")
        qd = self._vec(ab_dot, (2,), "ab_dot")
        co = self._co(tension)
        Re = self.link.tip_position(co, q)
        H = self.link.tip_jacobian(co, q)
        Red = H @ qd
        rbar = self.link.mean_position(co, q)
        gb = R.T @ self.g
        p = self.m * V + np.cross(w, self.S)
        h = self.I @ w + np.cross(self.S, V)
        ml = self.m_link
        M = np.zeros((8, 8))
        M[:6, :6] = self.M6
        N = np.zeros(8)
        N[:3] = np.cross(w, p) - (self.m + ml) * gb
        N[3:6] = np.cross(V, p) + np.cross(w, h) - np.cross(self.S, gb) - ml * np.cross(rbar, gb)
        q2 = float(q @ q)
        drbar = self.link.mean_jacobian(co, q)
        N[6:] = self.link.ei * (co.h1 + 2.0 * co.h2 * q2) * q - ml * (drbar.T @ gb)
        Ab = np.hstack([np.eye(3), -skew(Re), H])
        A = R @ Ab
        F = A.T.copy()
        Bb = np.cross(w, V) + np.cross(w, np.cross(w, Re)) + 2.0 * np.cross(w, Red)
        Bb += self.link.tip_acceleration_bias(co, q, qd)  # [0, 0, -c (ȧ² + ḃ²)] (eq. 45c) or its exact form
        return M, N, F, A, R @ Bb

    def constraint(
        self, R_o: ArrayLike, R: ArrayLike, ab: ArrayLike, P_C: ArrayLike | None = None, *,
        tension: float | None = None,
    ) -> np.ndarray:
        """Ω = R R_e^B + R_o - P_C (3,) m, eq. (11); P_C None: ``rig.contact_point``."""
        pc = self.rig.contact_point if P_C is None else P_C
        R = self._vec(R, (3, 3), "R")
        return R @ self.link.tip_position(self._co(tension), ab) + self._vec(R_o, (3,), "R_o") - np.asarray(pc, float)

    def energy(
        self, R_o: ArrayLike, R: ArrayLike, V: ArrayLike, omega: ArrayLike, ab: ArrayLike, *,
        tension: float | None = None,
    ) -> tuple[float, float]:
        """(T, U) in J: kinetic energy eq. (15) and potential U_E + U_G (+ link weight) eqs. (16)-(18)."""
        R_o = self._vec(R_o, (3,), "R_o")
        R = self._vec(R, (3, 3), "R")
        V = self._vec(V, (3,), "V")
        w = self._vec(omega, (3,), "omega")
        q = self._vec(ab, (2,), "ab")
        co = self._co(tension)
        T = 0.5 * self.m * float(V @ V) - float(V @ np.cross(self.S, w)) + 0.5 * float(w @ self.I @ w)
        q2 = float(q @ q)
        UE = 0.5 * self.link.ei * (co.h1 * q2 + co.h2 * q2 * q2)
        UG = -self.m * float(self.g @ R_o) - float(self.g @ (R @ self.S))
        UL = -self.m_link * float(self.g @ (R_o + R @ self.link.mean_position(co, q)))
        return T, UE + UG + UL
