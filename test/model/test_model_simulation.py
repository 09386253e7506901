"""Constrained forward simulation with the model itself: energy conserved, tip stays at P_C."""

import numpy as np
import pytest

from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.model.rotations import so3_exp
from flexmanip_estimator.rig import RigParams

RIG = RigParams.default()


def _project(cm, co, Ro, R, ab, V, w, abd):
    """Re-orthonormalise R, then project onto Ω = 0 (shift R_o) and Ω̇ = 0 (correct V)."""
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    Re = cm.link.tip_position(co, ab)
    Ro = cm.rig.contact_point - R @ Re
    V = -np.cross(w, Re) - cm.link.tip_jacobian(co, ab) @ abd
    return Ro, R, V


def simulate(shape, t_end=10.0, dt=2.5e-3, *, axial="second_order", ab0=(0.02, -0.015), abd0=(0.03, 0.02)):
    cm = ContactModel(RIG, mode_shape=shape, axial_shortening=axial)
    co = cm.link.coeffs()
    R = so3_exp([0.15, -0.1, 0.3])
    ab = np.array(ab0, dtype=float)
    w = np.array([0.4, -0.3, 0.5])
    abd = np.array(abd0, dtype=float)
    Ro, R, V = _project(cm, co, np.zeros(3), R, ab, np.zeros(3), w, abd)
    tau = np.zeros(6)

    def f(x):
        R, ab, V, w, abd = x[3:12].reshape(3, 3), x[12:14], x[14:17], x[17:20], x[20:22]
        s = cm.solve(R, V, w, ab, abd, tau)
        Rd = R @ np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.concatenate((R @ V, Rd.ravel(), abd, s.mu_dot))

    x = np.concatenate((Ro, R.ravel(), ab, V, w, abd))
    E0 = sum(cm.energy(Ro, R, V, w, ab, abd))
    n = round(t_end / dt)
    dE = drift = Tmax = qmax = 0.0
    for _ in range(n):
        k1 = f(x)
        k2 = f(x + 0.5 * dt * k1)
        k3 = f(x + 0.5 * dt * k2)
        k4 = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Ro, R, ab, V, w, abd = x[0:3], x[3:12].reshape(3, 3), x[12:14], x[14:17], x[17:20], x[20:22]
        drift = max(drift, np.abs(cm.constraint(Ro, R, ab)).max())  # before projection
        Ro, R, V = _project(cm, co, Ro, R, ab, V, w, abd)
        x = np.concatenate((Ro, R.ravel(), ab, V, w, abd))
        T, U = cm.energy(Ro, R, V, w, ab, abd)
        Tmax = max(Tmax, T)
        qmax = max(qmax, float(np.hypot(*ab)))
        dE = max(dE, abs(T + U - E0))
    return dE / Tmax, drift, Tmax, qmax


@pytest.mark.parametrize("shape", ["clamped_free", "cubic"])
def test_energy_conserved_and_tip_fixed(shape):
    rel, drift, Tmax, qmax = simulate(shape)
    assert Tmax > 1e-3 and qmax > 0.01  # the motion is not trivial
    assert rel < 1e-6  # max |E(t) - E(0)| / max kinetic energy over 10 s
    assert drift < 1e-9  # m, per RK4 step before projection


@pytest.mark.parametrize("shape", ["clamped_free", "cubic"])
def test_energy_conserved_and_tip_fixed_exact_shortening(shape):
    """Exact axial shortening (our extension of eq. 5) at large bending: still a conservative constrained system."""
    rel, drift, Tmax, qmax = simulate(shape, t_end=5.0, axial="exact", ab0=(0.06, -0.04), abd0=(0.05, 0.03))
    assert Tmax > 1e-3 and qmax > 0.06  # q/L > 0.24
    assert rel < 1e-6
    assert drift < 1e-9
