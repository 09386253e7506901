"""Model-driven filter of the constrained rig's state (issue 12): body + link as one system.

The tip is pinned at P_C (eq. 11, Ω = R R_e(a, b) + R_o − P_C = 0), so the body pose and the link
shape are not independent: with minimal coordinates

    x = (R, a, b, ω, ȧ, ḃ, P_C)        R_o = P_C − R R_e(a, b)        V_o = R_e × ω − H (ȧ, ḃ)

(V_o from Ω̇ = 0, eq. 20 once integrated; H = ∂R_e/∂(a, b), eq. 43a) the constraint holds by
construction, and the constrained model itself (eqs. 19-20, :class:`ContactModel.solve`) gives the
accelerations μ̇ = (V̇_o, ω̇, ä, b̈) from the measured input wrench τ. The filter propagates the mean
with those accelerations at every F/T sample (zero-order hold of τ) and corrects it at every mocap
sample with whatever evidence is there:

* the body pose (R_o, R): R_o = P_C − R R_e(a, b) — the constraint as a measurement;
* each visible link marker: p_i = P_C + R (r_i(a, b) − R_e(a, b)) (eq. 8 at s_i);

so (a, b) come from the pose and P_C alone when every marker is occluded, and the markers refine them
and P_C when they are there. The tracker's twist is *not* a correction: a tracker differences it from
the same noisy poses (correlated with them, and delayed when low-passed), so it only corrects the
velocities during the warm-up (:meth:`update_twist`, conservative σ), when the poses alone do not yet
know them. Error state (13): δθ (R = R̂ Exp(δθ), body axes), δa, δb, δω, δȧ, δḃ, δP_C; the
covariance uses the kinematic (constant-velocity) transition between mocap samples, white
accelerations q (m²/s³, rad²/s³), scaled online until the pose innovations are white
(their lag-1 autocorrelation is zero). Measurement noise comes from :class:`NoiseTracker`.

Pure numpy; the caller (the estimator) owns scheduling, stamps and the F/T history.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexmanip_estimator.model.dynamics import ContactModel
from flexmanip_estimator.model.link import LinkCoeffs
from flexmanip_estimator.model.rotations import skew

# error-state layout
TH, AB, W, ABD, PC = slice(0, 3), slice(3, 5), slice(5, 8), slice(8, 10), slice(10, 13)
NX = 13
_CHI2_POSE = 36.0  # 6 dof: p ≈ 1e-5 outside for a consistent filter; a pose beyond it is an outlier
_CHI2_MARKER = 25.0  # 3 dof, p ≈ 1.5e-5


def so3_exp(v: np.ndarray) -> np.ndarray:
    """Rotation matrix of the rotation vector ``v`` (3,) (Rodrigues; :func:`so3_exp_floats` as an array)."""
    x, y, z = np.asarray(v, dtype=float).reshape(3).tolist()
    return np.array(so3_exp_floats(x, y, z)).reshape(3, 3)


def so3_exp_floats(x: float, y: float, z: float) -> list[float]:
    """:func:`so3_exp` of the rotation vector (x, y, z) as a row-major list of 9 floats (hot path)."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-8:  # series to the last term that matters in double precision
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    return [1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y,
            b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x,
            b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy)]


def mul33(A: list[float], B: list[float]) -> list[float]:
    """Product of two 3 x 3 matrices given as row-major lists of 9 floats."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return [a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8]


#: The mean in Python floats, for the per-F/T-sample chain: (R row-major (9,), ab (2,), ω (3,), (ȧ, ḃ) (2,)).
Floats = tuple[list[float], list[float], list[float], list[float]]


def step_floats(m: Floats, mu: Any, dt: float) -> Floats:
    """:meth:`ConstrainedStateFilter.step_mean` on the float form (P_C is not part of it: constant)."""
    R, ab, w, abd = m
    wdx, wdy, wdz, add, bdd = mu[3], mu[4], mu[5], mu[6], mu[7]
    wx, wy, wz = w
    nx, ny, nz = wx + dt * wdx, wy + dt * wdy, wz + dt * wdz
    h = 0.5 * dt
    R = mul33(R, so3_exp_floats((wx + nx) * h, (wy + ny) * h, (wz + nz) * h))
    h2 = 0.5 * dt * dt
    return (R, [ab[0] + dt * abd[0] + h2 * add, ab[1] + dt * abd[1] + h2 * bdd], [nx, ny, nz],
            [abd[0] + dt * add, abd[1] + dt * bdd])


def to_floats(s: State) -> Floats:
    """The float form of a mean."""
    return s.R.ravel().tolist(), s.ab.tolist(), s.w.tolist(), s.abd.tolist()


def from_floats(m: Floats, pc: np.ndarray) -> State:
    """A :class:`State` from the float form and P_C (shared, not copied: it is never changed in place)."""
    return State(np.array(m[0]).reshape(3, 3), np.array(m[1]), np.array(m[2]), np.array(m[3]), pc)


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of the rotation matrix ``R`` (|angle| < π)."""
    c = max(-1.0, min(1.0, 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    th = math.acos(c)
    if th < 1e-6:
        return 0.5 * w
    s = math.sin(th)
    if s < 1e-6:  # near π: from the symmetric part
        B = 0.5 * (R + np.eye(3))
        i = int(np.argmax(np.diag(B)))
        v = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
        return th * v
    return (0.5 * th / s) * w


def _mahalanobis3(S: list[list[float]], v: list[float]) -> float:
    """vᵀ S⁻¹ v of a symmetric positive 3 x 3 ``S`` (adjugate; a marker's gate, cheaper than a LAPACK call)."""
    (a, b, c), (_, d, e), (_, _, f) = S
    x, y, z = v
    A, B, C = d * f - e * e, c * e - b * f, b * e - c * d
    det = a * A + b * B + c * C
    if not det > 0.0:
        return math.inf
    D, E, F = a * f - c * c, b * c - a * e, a * d - b * b
    return (A * x * x + D * y * y + F * z * z + 2.0 * (B * x * y + C * x * z + E * y * z)) / det


@dataclass
class State:
    """Mean of the filter: R (3, 3) body -> world, ab (2,), w (3,) body axes, abd (2,), pc (3,) world."""

    R: np.ndarray
    ab: np.ndarray
    w: np.ndarray
    abd: np.ndarray
    pc: np.ndarray

    def copy(self) -> State:
        """A deep copy."""
        return State(self.R.copy(), self.ab.copy(), self.w.copy(), self.abd.copy(), self.pc.copy())


class NoiseTracker:
    """Running white-noise variance of a k-channel signal sampled at a steady rate.

    The third difference of equally spaced samples has variance 20 σ² from white noise and only
    y'''Δt³ from smooth motion, so an exponential average of |d|²/(20 k) estimates σ² whatever the
    rate or the noise level. It starts at a conservative prior, follows with time constant
    ``1/alpha`` samples, clips single values above 16 × the estimate (outliers, occlusion edges)
    and skips windows whose spacing is not uniform (a dropped sample). ``var0`` an array (k,): one
    variance per channel instead of their mean (``var`` is then a list of k floats).

    Python floats throughout: it runs per sample on 3-6 channels, where numpy's per-call cost would
    be most of the work.
    """

    def __init__(self, k: int, var0: float | np.ndarray, alpha: float = 0.02) -> None:
        self.k = int(k)
        self.per_channel = np.ndim(var0) > 0
        self.var0: Any = np.asarray(var0, dtype=float).tolist() if self.per_channel else float(var0)
        self.alpha = float(alpha)
        self.reset()

    def reset(self) -> None:
        """Back to the prior."""
        self.var: Any = list(self.var0) if self.per_channel else self.var0
        self.n = 0
        self._h: list[tuple[int, list[float]]] = []

    def update(self, t_ns: int, y: Any) -> Any:
        """Add sample ``y`` (k,) at ``t_ns``; returns the variance estimate (per channel: a list)."""
        h = self._h
        h.append((t_ns, y.tolist() if isinstance(y, np.ndarray) else [float(v) for v in y]))
        if len(h) > 4:
            del h[0]
        if len(h) == 4:
            (t0, y0), (t1, y1), (t2, y2), (t3, y3) = h
            d1, d2, d3 = t1 - t0, t2 - t1, t3 - t2
            if d1 > 0 and abs(d2 - d1) <= 0.1 * d1 and abs(d3 - d1) <= 0.1 * d1:
                # first samples: a faster average so the prior is left quickly
                a = max(self.alpha, 1.0 / (self.n + 2))
                if self.per_channel:
                    var = self.var
                    for i in range(self.k):
                        d = y3[i] - 3.0 * y2[i] + 3.0 * y1[i] - y0[i]
                        v = var[i]
                        var[i] = v + a * (min(d * d / 20.0, 16.0 * v) - v)
                else:
                    e = 0.0
                    for i in range(self.k):
                        d = y3[i] - 3.0 * y2[i] + 3.0 * y1[i] - y0[i]
                        e += d * d
                    e /= 20.0 * self.k
                    self.var += a * (min(e, 16.0 * self.var) - self.var)
                self.n += 1
        return self.var

    def restart_window(self) -> None:
        """Forget the last samples (after a gap) but keep the estimate."""
        self._h = []


class ConstrainedStateFilter:
    """Error-state Kalman filter of the pinned rig; see the module doc.

    Args:
        model: the :class:`~flexmanip_estimator.model.dynamics.ContactModel`.
        q_ab: prior white-acceleration intensity of (a, b), m²/s³ (adapted online).
        q_w: prior white-acceleration intensity of ω, rad²/s³ (adapted with the same factor).
        q_pc: random-walk intensity of P_C, m²/s.
    """

    def __init__(self, model: ContactModel, *, q_ab: float = 1e-2, q_w: float = 0.2, q_pc: float = 1e-12) -> None:
        self.model = model
        self.link = model.link
        self.q_ab0, self.q_w0, self.q_pc = float(q_ab), float(q_w), float(q_pc)
        self.q_scale = 1.0
        self.adapt_alpha = 0.02
        self.adapt_gain = 0.2
        self._c0 = 6.0
        self._c1 = 0.0
        self._e_prev: np.ndarray | None = None
        self.state: State | None = None
        self.P = np.zeros((NX, NX))
        self.pc_free = False  # P_C estimated (markers seen) or held at its given value
        L = self.link.length
        self._q_max = 0.9 * L
        self.pose_outliers = 0
        self.marker_outliers = 0
        self._pose_reject_run = 0
        self.updates = 0
        self.last_marker_residual: np.ndarray | None = None
        self._co_last: tuple[float, LinkCoeffs] | None = None
        self._eye = np.eye(NX)
        self._eye3 = np.eye(3)
        self._eye3_15 = 1.5 * np.eye(3)
        # the pose Jacobian's constant entries (eq. 11: ∂R_o/∂P_C = I, the rotation rows δθ)
        self._h_pose = np.zeros((6, NX))
        self._h_pose[0:3, PC] = np.eye(3)
        self._h_pose[3:6, TH] = np.eye(3)
        # flat indices of the white-acceleration terms in P (diagonal blocks): position, cross, velocity
        n = NX

        def flat(rows: range, cols: range) -> list[int]:
            return [r * n + c for r, c in zip(rows, cols, strict=True)]

        th, w, ab, abd = range(0, 3), range(5, 8), range(3, 5), range(8, 10)
        self._q_idx = np.array(flat(th, th) + flat(th, w) + flat(w, th) + flat(w, w)
                               + flat(ab, ab) + flat(ab, abd) + flat(abd, ab) + flat(abd, abd))
        self._pc_idx = np.array(flat(range(10, 13), range(10, 13)))

    # ---------------------------------------------------------------- kinematics
    def coeffs(self, tension: float) -> LinkCoeffs:
        """Link coefficients at ``tension`` (N; only the ``tensioned`` shape depends on it); the last is memoised."""
        last = self._co_last
        if last is not None and last[0] == tension:
            return last[1]
        co = self.link.coeffs(tension) if self.link.tension_dependent else self.link.coeffs()
        self._co_last = (tension, co)
        return co

    def tip(self, tension: float, ab: Any) -> tuple[np.ndarray, np.ndarray]:
        """R_e (3,) (eq. 8) and H = ∂R_e/∂(a, b) (3, 2) (eq. 43a) at (a, b), from :meth:`tip_z_c`."""
        ez, c = self.tip_z_c(tension, ab)
        a, b = float(ab[0]), float(ab[1])
        return np.array((a, b, ez)), np.array(((1.0, 0.0), (0.0, 1.0), (-c * a, -c * b)))

    def tip_z_c(self, tension: float, ab: Any) -> tuple[float, float]:
        """(R_e,z, c): the tip's body z (eq. 8) and H's third-row factor at (a, b)."""
        rho = float(ab[0] * ab[0] + ab[1] * ab[1])
        link = self.link
        if link.axial_exact:
            u, c, _, _, _ = link.dyn_axial(tension, rho)
            return link.root_z + link.length + u, c
        c = link.dyn_coeffs(tension)[0]
        return link.root_z + link.length - 0.5 * c * rho, c

    def velocity(self, s: State, tension: float) -> np.ndarray:
        """V_o (3,) body axes implied by the velocity constraint: R_e × ω − H (ȧ, ḃ)."""
        return np.array(self.velocity_floats(s.ab.tolist(), s.w.tolist(), s.abd.tolist(), tension)[0])

    def velocity_floats(self, ab: list[float], w: list[float], abd: list[float],
                        tension: float) -> tuple[list[float], float]:
        """:meth:`velocity` on floats; returns (V_o, R_e,z): the tip's body z comes with it (eq. 8)."""
        ez, c = self.tip_z_c(tension, ab)
        a, b = ab
        wx, wy, wz = w
        ad, bd = abd
        return [b * wz - ez * wy - ad, ez * wx - a * wz - bd, a * wy - b * wx + c * (a * ad + b * bd)], ez

    def clamp_ab(self, ab: np.ndarray, tension: float) -> np.ndarray:
        """(a, b) brought inside the inextensible link's reach (exact shortening: ρ max φ'² < 1)."""
        q = math.hypot(float(ab[0]), float(ab[1]))
        qmax = self._q_max
        if self.link.axial_exact:
            qmax = min(qmax, 0.95 / math.sqrt(max(self._dphi2_max(tension), 1e-12)))
        if q > qmax:
            return ab * (qmax / q)
        return ab

    def _dphi2_max(self, tension: float) -> float:
        return self.link.dphi2_max(tension)

    # ---------------------------------------------------------------- initialisation
    def ab_from_pose(self, R: np.ndarray, pos: np.ndarray, pc: np.ndarray, tension: float) -> tuple[np.ndarray, float]:
        """(a, b) that put the tip at P_C for the pose (R, R_o), and the axial mismatch (m).

        R_e = Rᵀ (P_C − R_o) and R_e,x = a, R_e,y = b (eq. 8): the constraint fixes (a, b) directly;
        its z row is the check that the body is at the link's reach from P_C.
        """
        e = R.T @ (pc - pos)
        ab = self.clamp_ab(e[:2].copy(), tension)
        ez, _ = self.tip_z_c(tension, ab)
        return ab, float(math.hypot(float(e[2] - ez), float(np.hypot(*(e[:2] - ab)))))

    def initialise(self, R: np.ndarray, pos: np.ndarray, pc: np.ndarray, tension: float, *,
                   sig_p: float, sig_r: float, pc_sigma: float, pc_free: bool) -> float:
        """Start from one pose, velocities unknown; returns the axial mismatch (m)."""
        ab, mismatch = self.ab_from_pose(R, pos, pc, tension)
        s = State(R.copy(), ab, np.zeros(3), np.zeros(2), np.array(pc, dtype=float))
        L = self.link.length + self.link.root_z
        sv, sw = 0.5, 2.0  # m/s, rad/s: velocities unknown (a twist, if any, corrects them next)
        P = np.zeros((NX, NX))
        P[TH, TH] = np.eye(3) * sig_r**2
        P[AB, AB] = np.eye(2) * (sig_p**2 + (L * sig_r) ** 2 + pc_sigma**2)
        P[W, W] = np.eye(3) * sw**2
        P[ABD, ABD] = np.eye(2) * (sv**2 + (L * sw) ** 2)
        self.pc_free = bool(pc_free)
        if pc_free:
            P[PC, PC] = np.eye(3) * pc_sigma**2
        self.state, self.P = s, P
        self._pose_reject_run = 0
        self.updates = 0
        return mismatch

    def free_contact_point(self, pc_sigma: float) -> None:
        """Start estimating P_C (first markers): prior σ ``pc_sigma`` (m) about its current value."""
        if not self.pc_free:
            self.pc_free = True
            self.P[PC, :] = 0.0
            self.P[:, PC] = 0.0
            self.P[PC, PC] = np.eye(3) * pc_sigma**2

    # ---------------------------------------------------------------- propagation
    @staticmethod
    def step_mean(s: State, mu_dot: np.ndarray, dt: float) -> State:
        """Mean after ``dt`` (s) with constant accelerations μ̇ = (V̇_o, ω̇, ä, b̈) (eq. 19's solution).

        ω and (ȧ, ḃ) change linearly, (a, b) quadratically, R by the midpoint rotation (exact for ω̇ ∥ ω);
        computed by :func:`step_floats`.
        """
        return from_floats(step_floats(to_floats(s), np.asarray(mu_dot, dtype=float).tolist(), dt), s.pc)

    def propagate_cov(self, dt: float, w: np.ndarray) -> None:
        """Covariance over ``dt`` (s): constant-velocity transition, white accelerations."""
        if dt <= 0.0:
            return
        F = self._eye.copy()
        F[TH, TH] = so3_exp(-w * dt)
        F[0, 5] = F[1, 6] = F[2, 7] = dt  # δθ += δω dt
        F[3, 8] = F[4, 9] = dt  # δ(a, b) += δ(ȧ, ḃ) dt
        P = F @ self.P @ F.T
        qa, qw = self.q_ab0 * self.q_scale, self.q_w0 * self.q_scale
        d3, d2 = dt**3 / 3.0, dt * dt / 2.0
        # white accelerations: q (dt³/3, dt²/2, dt) on the (position, cross, velocity) diagonals
        P.flat[self._q_idx] += np.array([qw * d3] * 3 + [qw * d2] * 6 + [qw * dt] * 3
                                        + [qa * d3] * 2 + [qa * d2] * 4 + [qa * dt] * 2)
        if self.pc_free:
            P.flat[self._pc_idx] += self.q_pc * dt
        self.P = 0.5 * (P + P.T)

    # ---------------------------------------------------------------- corrections
    def retract(self, s: State, dx: np.ndarray, tension: float) -> State:
        """The state ``s`` moved by the error-state vector ``dx`` (13,) (R ← R Exp(δθ), the rest added)."""
        return self._apply(s, dx, tension)

    def _apply(self, s: State, dx: np.ndarray, tension: float) -> State:
        th = dx[TH]
        if float(th @ th) > 0:
            # one Newton step of the polar decomposition keeps R orthonormal to rounding (R Exp(δθ) is already
            # orthonormal to ~1e-16 each time: only the accumulated drift has to go; an SVD costs 5x more)
            R = s.R @ so3_exp(th)
            R = R @ (self._eye3_15 - 0.5 * (R.T @ R))
        else:
            R = s.R
        ab = self.clamp_ab(s.ab + dx[AB], tension)
        pc = s.pc + dx[PC] if self.pc_free else s.pc
        return State(R, ab, s.w + dx[W], s.abd + dx[ABD], pc)

    def _kalman(self, s: State, nu: np.ndarray, Hm: np.ndarray, rn: np.ndarray, tension: float, *,
                PHt: np.ndarray | None = None, S: np.ndarray | None = None,
                S_inv: np.ndarray | None = None) -> State:
        """Correct ``s`` with innovation ``nu``, Jacobian ``Hm`` and measurement variances ``rn`` (diagonal R).

        ``PHt`` = P Hmᵀ and ``S`` = Hm P Hmᵀ + R (or its inverse ``S_inv``) when the caller has them already
        (its gate needed them).
        """
        rn = np.asarray(rn, dtype=float)
        if rn.ndim == 2:
            rn = np.diag(rn).copy()
        P = self.P
        if PHt is None or (S is None and S_inv is None):
            PHt = P @ Hm.T
            S = Hm @ PHt
            S.flat[:: S.shape[0] + 1] += rn
        if S_inv is not None:
            K = PHt @ S_inv
        else:
            assert S is not None
            K = np.linalg.solve(S, PHt.T).T
        if not self.pc_free:
            K[PC, :] = 0.0
        dx = K @ nu
        IKH = self._eye - K @ Hm
        P = IKH @ P @ IKH.T + (K * rn) @ K.T  # Joseph form: stays symmetric positive
        self.P = 0.5 * (P + P.T)
        self.updates += 1
        return self._apply(s, dx, tension)

    def pose_model(self, s: State, tension: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted body position R_o = P_C − R R_e(a, b) (eq. 11 solved for R_o), and its Jacobian.

        The Jacobian (6, 13) is of (R_o, rotation) with respect to the error state (rotation rows: δθ).
        """
        Re, H = self.tip(tension, s.ab)
        R = s.R
        Hm = self._h_pose.copy()
        Hm[0:3, TH] = R @ skew(Re)
        Hm[0:3, AB] = -R @ H
        return s.pc - R @ Re, Hm

    def marker_model(self, s: State, tension: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted markers p_i = P_C + R (r_i − R_e) (n, 3), eq. (8) at s_i relative to the pinned tip.

        Returns them with their Jacobians (n, 3, 13) with respect to the error state.
        """
        Re, H, r, J = self.link.kinematics(tension, s.ab)
        R = s.R
        n = r.shape[0]
        d = r - Re
        Sd = np.zeros((n, 3, 3))  # skew(d_i)
        Sd[:, 0, 1], Sd[:, 0, 2], Sd[:, 1, 2] = -d[:, 2], d[:, 1], -d[:, 0]
        Sd[:, 1, 0], Sd[:, 2, 0], Sd[:, 2, 1] = d[:, 2], -d[:, 1], d[:, 0]
        Hs = np.zeros((n, 3, NX))
        Hs[:, :, TH] = -(R @ Sd)
        Hs[:, :, AB] = R @ (J - H)
        Hs[:, :, PC] = self._eye3
        return s.pc + d @ R.T, Hs

    def update_pose(self, pos: np.ndarray, R_meas: np.ndarray, tension: float, sig_p: float,
                    sig_r: float) -> tuple[bool, float]:
        """Correct with a body pose; returns (accepted, normalised innovation squared)."""
        s = self.state
        assert s is not None
        pred, Hm = self.pose_model(s, tension)
        nu = np.concatenate((np.asarray(pos, dtype=float) - pred, so3_log(s.R.T @ R_meas)))
        rn = np.array([sig_p**2] * 3 + [sig_r**2] * 3)
        PHt = self.P @ Hm.T
        S = Hm @ PHt
        S.flat[::7] += rn
        Si = np.linalg.inv(S)  # one factorisation for the gate and the gain
        nis = float(nu @ Si @ nu)
        if not nis <= _CHI2_POSE:
            self.pose_outliers += 1
            self._pose_reject_run += 1
            return False, nis
        self._pose_reject_run = 0
        self.state = self._kalman(s, nu, Hm, rn, tension, PHt=PHt, S_inv=Si)
        # Whiteness of the pose innovations tunes the process noise (Mehra 1970): an optimal filter's are
        # white; one that trusts the model too little (q too large) has negatively correlated successive
        # innovations, one that trusts it too much (model error, q too small) positively correlated ones.
        e = nu / np.sqrt(np.diag(S))
        a = self.adapt_alpha
        self._c0 += a * (float(e @ e) - self._c0)
        if self._e_prev is not None:
            self._c1 += a * (float(e @ self._e_prev) - self._c1)
        self._e_prev = e
        rho = self._c1 / max(self._c0, 1e-12)
        self.q_scale = min(max(self.q_scale * math.exp(self.adapt_gain * rho), 1e-6), 1e4)
        return True, nis

    def update_twist(self, V: np.ndarray, w: np.ndarray, tension: float, sig_v: float, sig_w: float) -> bool:
        """Correct the velocities with a body twist (V_o, ω) in body axes (warm-up only, see the module doc).

        V_o = R_e × ω − H (ȧ, ḃ) (the velocity constraint); gated like a pose.
        """
        s = self.state
        assert s is not None
        Re, H = self.tip(tension, s.ab)
        pred = np.concatenate((np.cross(Re, s.w) - H @ s.abd, s.w))
        nu = np.concatenate((np.asarray(V, dtype=float), np.asarray(w, dtype=float))) - pred
        Hm = np.zeros((6, NX))
        Hm[0:3, W] = skew(Re)
        Hm[0:3, ABD] = -H
        Hm[3:6, W] = np.eye(3)
        rn = np.array([sig_v**2] * 3 + [sig_w**2] * 3)
        PHt = self.P @ Hm.T
        S = Hm @ PHt
        S.flat[::7] += rn
        if not float(nu @ np.linalg.solve(S, nu)) <= _CHI2_POSE:
            return False
        self.state = self._kalman(s, nu, Hm, rn, tension, PHt=PHt, S=S)
        return True

    @property
    def pose_reject_run(self) -> int:
        """Consecutive poses refused by the innovation gate (a jump or a diverged filter)."""
        return self._pose_reject_run

    def update_markers(self, points: np.ndarray, tension: float, sig_m: float) -> tuple[np.ndarray, np.ndarray]:
        """Correct with the visible markers (NaN rows skipped); returns (residuals (n,) m, used (n,))."""
        s = self.state
        assert s is not None
        n = self.link.arclengths.size
        P = np.asarray(points, dtype=float)
        vis = np.isfinite(P).all(axis=1)
        res = np.zeros(n)
        used = np.zeros(n, bool)
        if not vis.any():
            return res, used
        h, Hs = self.marker_model(s, tension)
        rows, nus = [], []
        Rn_diag: list[float] = []
        var = sig_m**2
        for i in np.flatnonzero(vis).tolist():
            Hi = Hs[i]
            nu = P[i] - h[i]
            Si = Hi @ self.P @ Hi.T
            Si.flat[::4] += var
            d2 = _mahalanobis3(Si.tolist(), nu.tolist())
            res[i] = math.sqrt(float(nu @ nu))
            if not d2 <= _CHI2_MARKER:
                self.marker_outliers += 1
                continue
            used[i] = True
            rows.append(Hi)
            nus.append(nu)
            Rn_diag += [sig_m**2] * 3
        if rows:
            self.state = self._kalman(s, np.concatenate(nus), np.vstack(rows), np.array(Rn_diag), tension)
        self.last_marker_residual = res
        return res, used

    # ---------------------------------------------------------------- read-outs
    def sigma(self, sl: slice) -> float:
        """Largest standard deviation of the block ``sl`` of the error state."""
        return math.sqrt(max(float(np.max(np.diag(self.P)[sl])), 0.0))

    def covariance(self) -> np.ndarray:
        """The error-state covariance (13, 13) (copy)."""
        return self.P.copy()
