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
    """Rotation matrix of the rotation vector ``v`` (3,) (Rodrigues)."""
    x, y, z = v.tolist()
    th2 = x * x + y * y + z * z
    if th2 < 1e-8:  # series to the last term that matters in double precision
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    return np.array([
        [1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y],
        [b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x],
        [b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy)],
    ])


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


def orthonormalise(R: np.ndarray) -> np.ndarray:
    """Nearest rotation (polar factor) of an almost orthonormal ``R``."""
    u, _, vt = np.linalg.svd(R)
    out = u @ vt
    if np.linalg.det(out) < 0:
        u[:, -1] = -u[:, -1]
        out = u @ vt
    return out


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
    variance per channel instead of their mean.
    """

    def __init__(self, k: int, var0: float | np.ndarray, alpha: float = 0.02) -> None:
        self.k = int(k)
        self.per_channel = np.ndim(var0) > 0
        self.var0: Any = np.array(var0, dtype=float) if self.per_channel else float(var0)
        self.alpha = float(alpha)
        self.reset()

    def reset(self) -> None:
        """Back to the prior."""
        self.var: Any = self.var0.copy() if self.per_channel else self.var0
        self.n = 0
        self._h: list[tuple[int, np.ndarray]] = []

    def update(self, t_ns: int, y: np.ndarray) -> Any:
        """Add sample ``y`` (k,) at ``t_ns``; returns the variance estimate (per channel: an array)."""
        h = self._h
        h.append((t_ns, np.array(y, dtype=float)))
        if len(h) > 4:
            h.pop(0)
        if len(h) == 4:
            d1, d2, d3 = h[1][0] - h[0][0], h[2][0] - h[1][0], h[3][0] - h[2][0]
            if d1 > 0 and abs(d2 - d1) <= 0.1 * d1 and abs(d3 - d1) <= 0.1 * d1:
                d = h[3][1] - 3.0 * h[2][1] + 3.0 * h[1][1] - h[0][1]
                # first samples: a faster average so the prior is left quickly
                a = max(self.alpha, 1.0 / (self.n + 2))
                if self.per_channel:
                    self.var += a * (np.minimum(d * d / 20.0, 16.0 * self.var) - self.var)
                else:
                    e = float(d @ d) / (20.0 * self.k)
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

    # ---------------------------------------------------------------- kinematics
    def coeffs(self, tension: float) -> LinkCoeffs:
        """Link coefficients at ``tension`` (N; only the ``tensioned`` shape depends on it)."""
        return self.link.coeffs(tension) if self.link.tension_dependent else self.link.coeffs()

    def tip_z_c(self, tension: float, ab: np.ndarray) -> tuple[float, float]:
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
        ez, c = self.tip_z_c(tension, s.ab)
        a, b = float(s.ab[0]), float(s.ab[1])
        wx, wy, wz = (float(v) for v in s.w)
        ad, bd = float(s.abd[0]), float(s.abd[1])
        return np.array([b * wz - ez * wy - ad, ez * wx - a * wz - bd, a * wy - b * wx + c * (a * ad + b * bd)])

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
        return float(self.coeffs(tension).dphi2_max)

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
        """Mean after ``dt`` (s) with constant accelerations μ̇ = (V̇_o, ω̇, ä, b̈) (eq. 19's solution)."""
        wd = mu_dot[3:6]
        abdd = mu_dot[6:8]
        w_new = s.w + dt * wd
        return State(s.R @ so3_exp((s.w + w_new) * (0.5 * dt)), s.ab + dt * s.abd + (0.5 * dt * dt) * abdd,
                     w_new, s.abd + dt * abdd, s.pc)

    def propagate_cov(self, dt: float, w: np.ndarray) -> None:
        """Covariance over ``dt`` (s): constant-velocity transition, white accelerations."""
        if dt <= 0.0:
            return
        F = np.eye(NX)
        F[TH, TH] = so3_exp(-w * dt)
        F[TH, W] = np.eye(3) * dt
        F[AB, ABD] = np.eye(2) * dt
        P = F @ self.P @ F.T
        qa, qw = self.q_ab0 * self.q_scale, self.q_w0 * self.q_scale
        d3, d2 = dt**3 / 3.0, dt * dt / 2.0
        for pos, vel, q in ((TH, W, qw), (AB, ABD, qa)):
            n = pos.stop - pos.start
            E = np.eye(n)
            P[pos, pos] += q * d3 * E
            P[pos, vel] += q * d2 * E
            P[vel, pos] += q * d2 * E
            P[vel, vel] += q * dt * E
        if self.pc_free:
            P[PC, PC] += self.q_pc * dt * np.eye(3)
        self.P = 0.5 * (P + P.T)

    # ---------------------------------------------------------------- corrections
    def retract(self, s: State, dx: np.ndarray, tension: float) -> State:
        """The state ``s`` moved by the error-state vector ``dx`` (13,) (R ← R Exp(δθ), the rest added)."""
        return self._apply(s, dx, tension)

    def _apply(self, s: State, dx: np.ndarray, tension: float) -> State:
        R = orthonormalise(s.R @ so3_exp(dx[TH])) if float(dx[TH] @ dx[TH]) > 0 else s.R
        ab = self.clamp_ab(s.ab + dx[AB], tension)
        pc = s.pc + dx[PC] if self.pc_free else s.pc
        return State(R, ab, s.w + dx[W], s.abd + dx[ABD], pc)

    def _kalman(self, s: State, nu: np.ndarray, Hm: np.ndarray, Rn: np.ndarray, tension: float) -> State:
        P = self.P
        PHt = P @ Hm.T
        S = Hm @ PHt + Rn
        K = np.linalg.solve(S, PHt.T).T
        if not self.pc_free:
            K[PC, :] = 0.0
        dx = K @ nu
        IKH = np.eye(NX) - K @ Hm
        P = IKH @ P @ IKH.T + K @ Rn @ K.T  # Joseph form: stays symmetric positive
        self.P = 0.5 * (P + P.T)
        self.updates += 1
        return self._apply(s, dx, tension)

    def pose_model(self, s: State, tension: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted body position R_o = P_C − R R_e(a, b) (eq. 11 solved for R_o), and its Jacobian.

        The Jacobian (6, 13) is of (R_o, rotation) with respect to the error state (rotation rows: δθ).
        """
        co = self.coeffs(tension)
        Re = self.link.tip_position(co, s.ab)
        H = self.link.tip_jacobian(co, s.ab)
        R = s.R
        Hm = np.zeros((6, NX))
        Hm[0:3, TH] = R @ skew(Re)
        Hm[0:3, AB] = -R @ H
        Hm[0:3, PC] = np.eye(3)
        Hm[3:6, TH] = np.eye(3)
        return s.pc - R @ Re, Hm

    def marker_model(self, s: State, tension: float) -> tuple[np.ndarray, np.ndarray]:
        """Predicted markers p_i = P_C + R (r_i − R_e) (n, 3), eq. (8) at s_i relative to the pinned tip.

        Returns them with their Jacobians (n, 3, 13) with respect to the error state.
        """
        link = self.link
        co = self.coeffs(tension)
        Re = link.tip_position(co, s.ab)
        H = link.tip_jacobian(co, s.ab)
        r = link.marker_positions(co, s.ab)
        J = link.marker_jacobian(co, s.ab)
        R = s.R
        n = r.shape[0]
        Hs = np.zeros((n, 3, NX))
        for i in range(n):
            d = r[i] - Re
            Hs[i][:, TH] = -R @ skew(d)
            Hs[i][:, AB] = R @ (J[i] - H)
            Hs[i][:, PC] = np.eye(3)
        return s.pc + (r - Re) @ R.T, Hs

    def update_pose(self, pos: np.ndarray, R_meas: np.ndarray, tension: float, sig_p: float,
                    sig_r: float) -> tuple[bool, float]:
        """Correct with a body pose; returns (accepted, normalised innovation squared)."""
        s = self.state
        assert s is not None
        pred, Hm = self.pose_model(s, tension)
        nu = np.concatenate((np.asarray(pos, dtype=float) - pred, so3_log(s.R.T @ R_meas)))
        Rn = np.diag([sig_p**2] * 3 + [sig_r**2] * 3)
        S = Hm @ self.P @ Hm.T + Rn
        nis = float(nu @ np.linalg.solve(S, nu))
        if not nis <= _CHI2_POSE:
            self.pose_outliers += 1
            self._pose_reject_run += 1
            return False, nis
        self._pose_reject_run = 0
        self.state = self._kalman(s, nu, Hm, Rn, tension)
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
        co = self.coeffs(tension)
        Re = self.link.tip_position(co, s.ab)
        H = self.link.tip_jacobian(co, s.ab)
        pred = np.concatenate((np.cross(Re, s.w) - H @ s.abd, s.w))
        nu = np.concatenate((np.asarray(V, dtype=float), np.asarray(w, dtype=float))) - pred
        Hm = np.zeros((6, NX))
        Hm[0:3, W] = skew(Re)
        Hm[0:3, ABD] = -H
        Hm[3:6, W] = np.eye(3)
        Rn = np.diag([sig_v**2] * 3 + [sig_w**2] * 3)
        S = Hm @ self.P @ Hm.T + Rn
        if not float(nu @ np.linalg.solve(S, nu)) <= _CHI2_POSE:
            return False
        self.state = self._kalman(s, nu, Hm, Rn, tension)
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
        for i in np.flatnonzero(vis):
            Hi = Hs[i]
            nu = P[i] - h[i]
            Si = Hi @ self.P @ Hi.T + np.eye(3) * sig_m**2
            d2 = float(nu @ np.linalg.solve(Si, nu))
            res[i] = float(np.linalg.norm(nu))
            if not d2 <= _CHI2_MARKER:
                self.marker_outliers += 1
                continue
            used[i] = True
            rows.append(Hi)
            nus.append(nu)
            Rn_diag += [sig_m**2] * 3
        if rows:
            self.state = self._kalman(s, np.concatenate(nus), np.vstack(rows), np.diag(Rn_diag), tension)
        self.last_marker_residual = res
        return res, used

    # ---------------------------------------------------------------- read-outs
    def sigma(self, sl: slice) -> float:
        """Largest standard deviation of the block ``sl`` of the error state."""
        return math.sqrt(max(float(np.max(np.diag(self.P)[sl])), 0.0))

    def covariance(self) -> np.ndarray:
        """The error-state covariance (13, 13) (copy)."""
        return self.P.copy()
