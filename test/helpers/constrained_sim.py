"""Forward simulation of the model's own constrained equations (eqs. 19-20), for the energy tests.

RK4 on (R_o, R, a, b, V, ω, ȧ, ḃ) with μ̇ from ``ContactModel.solve`` (the kernel) and zero applied wrench;
after each step R is re-orthonormalised and the state projected onto Ω = 0, Ω̇ = 0 (R_o and V moved).
"""

from __future__ import annotations

import numpy as np

from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.model.rotations import skew, so3_exp


def project(cm: ContactModel, co, R: np.ndarray, ab: np.ndarray, w: np.ndarray, abd: np.ndarray):
    """(R_o, R, V) with R orthonormal and the tip at P_C at rest (Ω = 0, Ω̇ = 0)."""
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    Re = cm.link.tip_position(co, ab)
    Ro = cm.rig.contact_point - R @ Re
    V = -np.cross(w, Re) - cm.link.tip_jacobian(co, ab) @ abd
    return Ro, R, V


def simulate(cm: ContactModel, *, t_end: float, dt: float, ab0=(0.02, -0.015), abd0=(0.03, 0.02),
             w0=(0.4, -0.3, 0.5), tension: float | None = None) -> dict[str, float]:
    """Free constrained motion from a bent, moving start: max |E - E0| / max T, constraint drift, max T, max q.

    ``tension`` fixes the coefficients of the ``tensioned`` shape (a fixed shape: a conservative system);
    None lets the solve iterate it (and needs a tension-independent shape for energy to be conserved).
    """
    co = cm.link.coeffs(cm.link.hanging_tension if tension is None else tension)
    R = so3_exp([0.15, -0.1, 0.3])
    ab = np.array(ab0, dtype=float)
    w = np.array(w0, dtype=float)
    abd = np.array(abd0, dtype=float)
    Ro, R, V = project(cm, co, R, ab, w, abd)
    tau = np.zeros(6)

    def f(x: np.ndarray) -> np.ndarray:
        R, ab, V, w, abd = x[3:12].reshape(3, 3), x[12:14], x[14:17], x[17:20], x[20:22]
        s = cm.solve(R, V, w, ab, abd, tau, tension=tension)
        return np.concatenate((R @ V, (R @ skew(w)).ravel(), abd, s.mu_dot))

    def energy(Ro, R, V, w, ab, abd) -> tuple[float, float]:
        return cm.energy(Ro, R, V, w, ab, abd, tension=tension)

    x = np.concatenate((Ro, R.ravel(), ab, V, w, abd))
    E0 = sum(energy(Ro, R, V, w, ab, abd))
    dE = drift = Tmax = qmax = 0.0
    for _ in range(round(t_end / dt)):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Ro, R, ab, V, w, abd = x[0:3], x[3:12].reshape(3, 3), x[12:14], x[14:17], x[17:20], x[20:22]
        drift = max(drift, float(np.abs(cm.constraint(Ro, R, ab, tension=tension)).max()))
        Ro, R, V = project(cm, co, R, ab, w, abd)
        x = np.concatenate((Ro, R.ravel(), ab, V, w, abd))
        T, U = energy(Ro, R, V, w, ab, abd)
        Tmax = max(Tmax, T)
        qmax = max(qmax, float(np.hypot(*ab)))
        dE = max(dE, abs(T + U - E0))
    return {"rel": dE / Tmax, "drift": drift, "Tmax": Tmax, "qmax": qmax}
