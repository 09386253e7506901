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

The link's inertia (``inertia=`` / ``rig.link_inertia``, our extension; ``docs/model.md`` eqs. L0-L5): the
link's distributed mass m_l at the sections of :func:`~flexmanip_estimator.model.link.inertia_rule` and the tip
mass m_t at R_e, each element dm at p with J = ∂p/∂(a, b) and G = [I, -p̃, J], add T_L = ½ ∫ |G μ|² dm (L0) to
eq. (15): M += ∫ Gᵀ G dm (L1, the body-modal coupling blocks), N += ∫ Gᵀ b dm with b = ω×V + ω×(ω×p) + 2 ω×ṗ
+ J̇ (ȧ, ḃ) (L2, Kane's form of the quasi-Lagrange velocity products), and the weight becomes -∫ Gᵀ g_b dm (L3).
That path (``generic``: inertia with m_l + m_t > 0, or any tip mass) eliminates the constraint instead,
V̇ = R̃_e ω̇ - H (ä, b̈) - B_b, and solves the SPD 5 × 5 T_rᵀ M T_r (L4) by Cholesky; :meth:`matrices` and
:meth:`energy` give the same terms per element in numpy (the tests' reference).

Fast path (the numba kernel :func:`flexmanip_estimator.estimation.kernel.model.solve`): the 6 × 6
body mass matrix is constant per rig and inverted once; the body accelerations are eliminated (Schur
complement), leaving the symmetric 5 × 5 saddle system ``[[W, H], [Hᵀ, 0]]`` (W = Gᵀ M⁻¹ G,
G = [I; S(R_e)]) in (λ_b, ä, b̈), solved in closed form (3 × 3 adjugate, then 2 × 2). One sample
and a batch run the same kernel (bit for bit).

Condition number (``cond``): the exact 1-norm condition number ‖K‖₁ ‖K⁻¹‖₁ of that reduced
5 × 5 matrix K = [[W, H], [Hᵀ, 0]] in SI units (W in 1/kg and m²/(kg m²), H dimensionless),
computed from its closed-form inverse. It is ~10-100 for the seed rig; the caller may reject
samples above a threshold.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from flexmanip_estimator.estimation.kernel import model as kernel
from flexmanip_estimator.estimation.kernel.model_data import model_arrays
from flexmanip_estimator.model.errors import ModelError
from flexmanip_estimator.model.link import INERTIA_ORDER, LinkCoeffs, LinkModel, inertia_rule
from flexmanip_estimator.model.rotations import skew
from flexmanip_estimator.rig import RigParams

TENSION_ITERATIONS: int = kernel.TENSION_ITERATIONS  # solves per sample for the tensioned shape: fixed-point
# step, then secant steps


@dataclass(slots=True)
class Solution:
    """One solve of eqs. (19)-(20).

    Attributes:
        lam: (3,) λ, force the end-effector applies to the stand, world axes, N.
        lam_body: (3,) λ_b = Rᵀ λ, body axes, N.
        mu_dot: (8,) μ̇ = [V̇_o (m/s², body axes), ω̇ (rad/s², body axes), ä, b̈ (m/s²)].
        cond: 1-norm condition number of the reduced 5 × 5 saddle matrix (see module doc); on the path with
            the link's inertia (``generic``) of the reduced 5 × 5 mass matrix T_rᵀ M T_r (eq. L4).
        tension: axial link tension implied by this solution, max(0, -λ_b,z), N (what the next
            fixed-point step of the ``tensioned`` shape would use).
    """

    lam: np.ndarray
    lam_body: np.ndarray
    mu_dot: np.ndarray
    cond: float
    tension: float


def _cx(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The cross product a × b over the last axis (3), broadcast (np.cross costs ~40 µs a call here)."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack((a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0), axis=-1)


class ContactModel:
    """The paper's model of one rig, solved for λ (eqs. 19, 20).

    Args:
        rig: the rig.
        mode_shape: assumed mode (see :mod:`flexmanip_estimator.model.link`); None: ``rig.link_mode_shape``.
        link_weight: include the weight of link + end-effector (``rig.link_mass``) as a distributed
            load (our extension; False, or ``link.mass = 0``, reproduces the paper exactly).
        axial_shortening: ``second_order`` (the paper's eq. 5) or ``exact`` (our extension of eq. 5);
            None: ``rig.link_axial_shortening``.
        inertia: the kinetic energy of the link's distributed mass and of the tip mass in M and N (our
            extension, module doc "The link's inertia"); None: ``rig.link_inertia``. False (or both
            masses 0) with no tip mass runs today's closed-form solve unchanged, bit for bit.
    """

    def __init__(self, rig: RigParams, *, mode_shape: str | None = None, link_weight: bool = True,
                 axial_shortening: str | None = None, inertia: bool | None = None) -> None:
        self.rig = rig
        self.link = LinkModel(rig, mode_shape, axial_shortening=axial_shortening)
        self.axial_exact = self.link.axial_exact
        self.link_weight = bool(link_weight)
        self.m = float(rig.body_mass)
        self.S = np.array(rig.body_first_moment, dtype=float)
        self.I = np.array(rig.body_inertia, dtype=float)
        self.m_link = float(rig.link_mass) if self.link_weight else 0.0
        self.m_tip = float(getattr(rig, "link_tip_mass", 0.0)) if self.link_weight else 0.0
        self.inertia = bool(getattr(rig, "link_inertia", False) if inertia is None else inertia)
        # the generic solve (kernel.model.core_inertia) where the closed form does not hold
        self.generic = self.m_tip > 0.0 or (self.inertia and self.m_link > 0.0)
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
        # the kernels' constants, layout kernel.model.K_*: m, S, I, M6⁻¹, EI, m_link, g, z0, zb, then the
        # link's inertia (m_tip, flags, M6, the mass sections' rule) and core_inertia's scratch
        xs, ws, As, pw = inertia_rule()
        self._K = np.concatenate((np.array((
            self.m, *self.S.tolist(), *self.I.ravel().tolist(), *self.M6_inv.ravel().tolist(),
            self.link.ei, self.m_link, *self.g.tolist(), self._z0, self._zb,
            self.m_tip, 1.0 if self.inertia else 0.0, 1.0 if self.generic else 0.0, *M6.ravel().tolist(),
        )), xs, ws, As.ravel(), pw, ws[:INERTIA_ORDER] / pw[0], np.zeros(kernel.SCR_SIZE)))
        self._kernel_arrays: tuple = model_arrays(self)  # M of the kernels (the link's tables and _K)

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
            )
        except (ValueError, TypeError) as exc:
            raise ModelError(f"bad input shape: {exc}") from None
        if np.shape(R) != (3, 3):
            raise ModelError(f"R must have shape (3, 3), got {np.shape(R)}")
        return self._solve_x(x, tension)[0]

    def solve_floats(self, r: list[float], v: list[float], w: list[float], q: list[float],  # noqa: PLR0917
                     qd: list[float], t: list[float], tension: float | None = None,
                     ) -> tuple[Solution, list[float]]:
        """Hot path of :meth:`solve` for a caller that already holds Python floats (the state filter).

        ``r`` is R row-major (9,), the others as in :meth:`solve`; no shape checks (the caller builds
        the lists), the same finiteness checks and the same kernel. Returns the Solution and μ̇ as a
        list (the caller integrates with it, no array round trip).
        """
        return self._solve_x(np.array([*r, *v, *w, *q, *qd, *t], dtype=float), tension)

    def _solve_x(self, x: np.ndarray, tension: float | None) -> tuple[Solution, list[float]]:
        """The kernel on x (25,) = [R row-major, V, ω, ab, ab_dot, τ]; its status as ModelError."""
        out = np.empty(14)
        T0 = 0.0 if tension is None else float(tension)
        status, cond, T = kernel.solve_flat(self._kernel_arrays, x, T0, tension is not None, out)
        if status != kernel.OK:
            raise self._error(status, x, T, tension)
        md = out[6:14]
        return Solution(out[0:3], out[3:6], md, cond, T), md.tolist()

    def _error(self, status: int, x: np.ndarray, T: float, tension: float | None = None,
               what: str = "solve") -> ModelError:
        """The ModelError of a kernel status (x the sample's flat input, T the kernel's tension_out)."""
        if status == kernel.BEYOND_REACH:  # T: the tension at which the reach was exceeded
            return self.link._infeasible(float(x[15] * x[15] + x[16] * x[16]), self.link.dphi2_max(T))
        if status == kernel.NONFINITE_INPUT:
            if tension is not None and not math.isfinite(tension) and np.all(np.isfinite(x)):
                return ModelError("tension must be finite")
            return ModelError("non-finite input to ContactModel.solve")  # incl. a sum that overflows
        return ModelError(f"{what} produced a non-finite result (input out of range?)")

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
        """:meth:`solve` over n samples (the same kernel per sample, in one compiled loop).

        Args: R (n, 3, 3); V, omega (n, 3); ab, ab_dot (n, 2); tau (n, 6); tension None, scalar or (n,) N.

        Returns:
            dict with ``lam`` (n, 3) world N, ``lam_body`` (n, 3), ``mu_dot`` (n, 8), ``cond`` (n,),
            ``tension`` (n,) N. Raises ModelError if any input is non-finite or mis-shaped, or (first
            failing sample) a sample is beyond the link's reach or its solve is non-finite.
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
        X = np.ascontiguousarray(np.hstack((Ra.reshape(n, 9), Va, Wa, Qa, Qd, Ta)))
        given = tension is not None
        T0 = np.zeros(n) if tension is None else np.array(np.broadcast_to(np.asarray(tension, dtype=float), (n,)))
        if not np.all(np.isfinite(T0)):
            raise ModelError("tension must be finite")
        out = np.empty((n, 14))
        status = np.empty(n, dtype=np.int64)
        cond = np.empty(n)
        tens = np.empty(n)
        kernel.solve_many(self._kernel_arrays, X, T0, given, out, status, cond, tens)
        bad = np.flatnonzero(status != kernel.OK)
        if bad.size:
            k = int(bad[0])
            raise self._error(int(status[k]), X[k], float(tens[k]), float(T0[k]), "solve_batch")
        return {"lam": out[:, 0:3], "lam_body": out[:, 3:6], "mu_dot": out[:, 6:14], "cond": cond, "tension": tens}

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
        p = self.m * V + _cx(w, self.S)
        h = self.I @ w + _cx(self.S, V)
        ml = self.m_link
        M = np.zeros((8, 8))
        M[:6, :6] = self.M6
        N = np.zeros(8)
        q2 = float(q @ q)
        if self.generic:  # the link's and tip's weight (eq. L3) and, with inertia, their inertia (eqs. L1, L2)
            N[:3] = _cx(w, p) - self.m * gb
            N[3:6] = _cx(V, p) + _cx(w, h) - _cx(self.S, gb)
            N[6:] = self.link.ei * (co.h1 + 2.0 * co.h2 * q2) * q
            dm, P, J, u1, u2 = self._elements(co, q)
            sg = float(q @ qd)
            # every element at once (a loop over the ~37 elements cost 15 ms a call): G_k = [I, -S(p_k), J_k]
            n = dm.size
            G = np.zeros((n, 3, 8))
            G[:, 0, 0] = G[:, 1, 1] = G[:, 2, 2] = 1.0
            G[:, 0, 4], G[:, 0, 5] = P[:, 2], -P[:, 1]  # -S(p) = [[0, p_z, -p_y], [-p_z, 0, p_x], [p_y, -p_x, 0]]
            G[:, 1, 3], G[:, 1, 5] = -P[:, 2], P[:, 0]
            G[:, 2, 3], G[:, 2, 4] = P[:, 1], -P[:, 0]
            G[:, :, 6:] = J
            load = np.broadcast_to(-gb, (n, 3))  # the weight's generalised force, -∫ Gᵀ g_b dm (eq. L3)
            if self.inertia:
                pd = J @ qd
                bvec = _cx(w, V)[None, :] + _cx(w[None, :], _cx(w[None, :], P)) \
                    + 2.0 * _cx(w[None, :], pd)
                bvec[:, 2] += 2.0 * u1 * float(qd @ qd) + 4.0 * u2 * sg * sg  # J̇ (ȧ, ḃ)
                M += np.einsum("k,kia,kib->ab", dm, G, G)  # ∫ Gᵀ G dm (eq. L1)
                load = load + bvec  # ∫ Gᵀ b dm (eq. L2)
            N += np.einsum("k,kia,ki->a", dm, G, load)
        else:
            N[:3] = _cx(w, p) - (self.m + ml) * gb
            N[3:6] = _cx(V, p) + _cx(w, h) - _cx(self.S, gb) - ml * _cx(rbar, gb)
            drbar = self.link.mean_jacobian(co, q)
            N[6:] = self.link.ei * (co.h1 + 2.0 * co.h2 * q2) * q - ml * (drbar.T @ gb)
        Ab = np.hstack([np.eye(3), -skew(Re), H])
        A = R @ Ab
        F = A.T.copy()
        Bb = _cx(w, V) + _cx(w, _cx(w, Re)) + 2.0 * _cx(w, Red)
        Bb += self.link.tip_acceleration_bias(co, q, qd)  # [0, 0, -c (ȧ² + ḃ²)] (eq. 45c) or its exact form
        return M, N, F, A, R @ Bb

    def _elements(self, co: LinkCoeffs, q: np.ndarray) -> tuple[np.ndarray, ...]:
        """The link's mass elements and the tip mass (eq. L5): dm (kg), p (·, 3) m, J = ∂p/∂(a, b) (·, 3, 2), u', u''.

        The sections of :meth:`LinkModel.sections` carry m_l w_j, the last element the tip mass at R_e.
        """
        a, b = float(q[0]), float(q[1])
        rho = a * a + b * b
        s, wts, phi, u, u1, u2 = self.link.sections(co, rho)
        if self.axial_exact:
            _, c, c2 = self.link.tip_axial(co, rho)
        else:
            c, c2 = co.c_tip, 0.0
        Re = self.link.tip_position(co, q)
        n = s.size
        dm = np.append(self.m_link * wts, self.m_tip)
        U1 = np.append(u1, -0.5 * c)
        U2 = np.append(u2, -0.25 * c2)
        P = np.empty((n + 1, 3))
        P[:n, 0], P[:n, 1], P[:n, 2] = phi * a, phi * b, self.link.root_z + s + u
        P[n] = Re
        phis = np.append(phi, 1.0)
        J = np.zeros((n + 1, 3, 2))
        J[:, 0, 0] = J[:, 1, 1] = phis
        J[:, 2, 0], J[:, 2, 1] = 2.0 * a * U1, 2.0 * b * U1
        return dm, P, J, U1, U2

    def constraint(
        self, R_o: ArrayLike, R: ArrayLike, ab: ArrayLike, P_C: ArrayLike | None = None, *,
        tension: float | None = None,
    ) -> np.ndarray:
        """Ω = R R_e^B + R_o - P_C (3,) m, eq. (11); P_C None: ``rig.contact_point``."""
        pc = self.rig.contact_point if P_C is None else P_C
        R = self._vec(R, (3, 3), "R")
        return R @ self.link.tip_position(self._co(tension), ab) + self._vec(R_o, (3,), "R_o") - np.asarray(pc, float)

    def energy(  # noqa: PLR0917
        self, R_o: ArrayLike, R: ArrayLike, V: ArrayLike, omega: ArrayLike, ab: ArrayLike,
        ab_dot: ArrayLike | None = None, *, tension: float | None = None,
    ) -> tuple[float, float]:
        """(T, U) in J: kinetic energy eq. (15) and potential U_E + U_G (+ link weight) eqs. (16)-(18).

        With the link's inertia (``inertia``), T adds ½ ∫ |V + ω×p + ṗ|² dm over the link's sections and
        the tip mass (eq. L0), which needs ``ab_dot`` (m/s); the weight is then that of the same elements.
        """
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
        if not self.generic:
            UL = -self.m_link * float(self.g @ (R_o + R @ self.link.mean_position(co, q)))
            return T, UE + UG + UL
        qd = None if ab_dot is None else self._vec(ab_dot, (2,), "ab_dot")
        dm, P, J, _, _ = self._elements(co, q)
        UL = -float(dm @ (P @ (R.T @ self.g))) - float(dm.sum()) * float(self.g @ R_o)
        if self.inertia:
            if qd is None:
                raise ModelError("energy() with link inertia needs ab_dot")
            vel = V[None, :] + np.cross(w[None, :], P) + J @ qd  # each element's velocity, body axes (eq. L0)
            T += 0.5 * float(dm @ np.einsum("ij,ij->i", vel, vel))
        return T, UE + UG + UL
