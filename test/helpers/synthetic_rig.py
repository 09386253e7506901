"""Recordings of the model's own constrained motion with white sensor noise (for the filter tests).

The truth is the model itself (RK2 in minimal coordinates at ``dt``, 0.25 ms: R, (a, b), ω, (ȧ, ḃ) with
R_o and V_o from the constraint), so a filter built on that model must converge to it: what is
left is the effect of the noise and of the filter. Sensors: pose and markers at ``mocap_hz`` with
σ ``pose_sigma`` (m), ``rot_sigma`` (rad), ``marker_sigma`` (m); body twist by central differences
of the noisy poses; F/T (= τ at the body origin, sensor frame = body frame) at ``ft_hz`` with σ
``ft_sigma`` (N; torques σ/50 N m). Every sample is stamped when measured and delivered in stamp
order with the mocap ``delay`` (s) behind the F/T.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.model.rotations import so3_exp
from flexmanip_estimator.rig import RigParams

T0 = 1_700_000_000_000_000_000


@dataclass
class Recording:
    """Messages in delivery order and the truth at each F/T stamp."""

    events: list = field(default_factory=list)  # (delivery_ns, kind, args)
    truth: dict = field(default_factory=dict)  # F/T stamp -> λ (3,)
    truth_ab: dict = field(default_factory=dict)  # F/T stamp -> (a, b) (2,), m


def rig_params(**over) -> dict:
    """Params of the default rig with the F/T at the body origin (sensor frame = body frame)."""
    p = {"input_ft.pose_in_body": [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0], "link.mode_shape": "tensioned",
         "link.axial_shortening": "exact"}
    p.update(over)
    return p


def _quat(R: np.ndarray) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_matrix(R).as_quat()


def record(params: dict, *, seconds: float = 3.0, force: float = 1.0, freq: float = 1.3, mocap_hz: float = 240.0,
           ft_hz: float = 1000.0, pose_sigma: float = 2e-4, rot_sigma: float = np.radians(0.1),
           marker_sigma: float = 2e-4, ft_sigma: float = 0.02, delay: float = 0.005, markers: bool = True,
           seed: int = 1, dt: float = 2.5e-4) -> Recording:
    """Simulate, sample and add noise; a lateral sinusoidal hand force of amplitude ``force`` (N)."""
    rig = RigParams.from_params(params)
    cm = ContactModel(rig)
    link = cm.link
    rng = np.random.default_rng(seed)
    R = np.eye(3)
    ab = np.zeros(2)
    w = np.zeros(3)
    abd = np.zeros(2)
    tension = link.hanging_tension
    pc = np.asarray(rig.contact_point, dtype=float)

    def tau_at(t: float) -> np.ndarray:
        s = np.sin(2 * np.pi * freq * t) * min(t / 0.5, 1.0)
        c = np.cos(2 * np.pi * 0.7 * freq * t) * min(t / 0.5, 1.0)
        return np.array([force * s, 0.7 * force * c, 0.3 * force * s * c, 0.0, 0.0, 0.01 * force * c])

    def deriv(R, ab, w, abd, t):
        co = link.coeffs(tension)
        Re = link.tip_position(co, ab)
        H = link.tip_jacobian(co, ab)
        V = np.cross(Re, w) - H @ abd
        sol = cm.solve(R, V, w, ab, abd, R_body_tau(R, tau_at(t)), tension=tension)
        return sol

    def R_body_tau(R, tau_world_force):
        # the hand's force is given in world axes; τ in body axes
        out = np.zeros(6)
        out[:3] = R.T @ tau_world_force[:3]
        out[3:] = R.T @ tau_world_force[3:]
        return out

    rec = Recording()
    n = round(seconds / dt)
    mocap_every = 1.0 / mocap_hz
    ft_every = 1.0 / ft_hz
    next_mc, next_ft = 0.0, 0.0
    poses: list = []
    for k in range(n + 1):
        t = k * dt
        sol = deriv(R, ab, w, abd, t)
        tension = float(sol.tension)
        co = link.coeffs(tension)
        if t >= next_ft - 1e-12:
            st = T0 + round(t * 1e9)
            tau = R_body_tau(R, tau_at(t))
            noise = np.concatenate((rng.normal(0, ft_sigma, 3), rng.normal(0, ft_sigma / 50, 3)))
            rec.events.append((st, "wrench", (st, "handle_ft", tau[:3] + noise[:3], tau[3:] + noise[3:])))
            rec.truth[st] = np.asarray(sol.lam, dtype=float).copy()
            rec.truth_ab[st] = ab.copy()
            next_ft += ft_every
        if t >= next_mc - 1e-12:
            st = T0 + round(t * 1e9)
            Re = link.tip_position(co, ab)
            pos = pc - R @ Re
            Rn = R @ so3_exp(rng.normal(0, rot_sigma, 3))
            pn = pos + rng.normal(0, pose_sigma, 3)
            poses.append((st, pn, Rn))
            d = round(delay * 1e9)
            rec.events.append((st + d, "pose", (st, pn, _quat(Rn))))
            if markers:
                r = link.marker_positions(co, ab)
                pts = pc + (r - Re) @ R.T + rng.normal(0, marker_sigma, r.shape)
                rec.events.append((st + d + 1, "markers", (st, pts)))
            if len(poses) >= 3:  # central difference, stamped at the middle pose, delivered after the last
                (t0, p0, R0), (t1, _, R1), (t2, p2, R2) = poses[-3:]
                h = (t2 - t0) * 1e-9
                from scipy.spatial.transform import Rotation

                wv = Rotation.from_matrix(R0.T @ R2).as_rotvec() / h
                v = R1.T @ (p2 - p0) / h
                rec.events.append((t2 + d + 2, "twist", (t1, "body", v, wv)))
            next_mc += mocap_every
        # RK2 (midpoint) in minimal coordinates
        mu = np.asarray(sol.mu_dot)
        w_mid = w + 0.5 * dt * mu[3:6]
        abd_mid = abd + 0.5 * dt * mu[6:8]
        ab_mid = ab + 0.5 * dt * abd
        R_mid = R @ so3_exp(w * 0.5 * dt)
        sol2 = deriv(R_mid, ab_mid, w_mid, abd_mid, t + 0.5 * dt)
        mu2 = np.asarray(sol2.mu_dot)
        R = R @ so3_exp(w_mid * dt)
        ab = ab + dt * abd_mid
        w = w + dt * mu2[3:6]
        abd = abd + dt * mu2[6:8]
    rec.events.sort(key=lambda e: e[0])
    return rec


def feed(est, rec: Recording) -> dict:
    """Play ``rec`` into an Estimator; returns {stamp: λ} of the estimates."""
    from flexmanip_estimator.estimation.estimator import Estimate

    call = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers, "wrench": est.on_wrench}
    out = {}
    for _, kind, args in rec.events:
        r = call[kind](*args)
        if isinstance(r, Estimate):
            out[r.stamp_ns] = r.lam.copy()
    return out


def feed_events(est, events) -> dict:
    """Play (delivery, kind, args) events into an Estimator; returns {stamp: Estimate} of the estimates."""
    from flexmanip_estimator.estimation.estimator import Estimate

    call = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers, "wrench": est.on_wrench}
    out = {}
    for _, kind, args in events:
        r = call[kind](*args)
        if isinstance(r, Estimate):
            out[r.stamp_ns] = r
    return out
