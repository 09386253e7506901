"""The link's inertia in the model (issue 21; ``link.inertia``, ``docs/model.md`` "The link's inertia").

The compiled solve (``kernel.model.core_inertia``, Kane's form expanded into section moments) against the
readable per-element numpy form (``ContactModel.matrices``, an 11 × 11 saddle solve); the velocity products
against the quasi-Lagrange equations of the kinetic energy of ``ContactModel.energy`` by finite differences;
the massless link against today's closed form; energy conservation of the free constrained motion.
"""

import numpy as np
import pytest
from helpers.constrained_sim import simulate

from flexmanip_estimator.estimation.kernel import model as kernel
from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.model.rotations import so3_exp
from flexmanip_estimator.rig import RigParams

SHAPES = ("clamped_free", "cubic", "tensioned")
RULES = ("second_order", "exact")
T_FIX = 12.0  # N, the tensioned shape's coefficients (a given tension: one shape)


def _rig(shape: str, rule: str, m_link: float, m_tip: float, inertia: bool) -> RigParams:
    return RigParams.from_params({"link.mass": m_link, "link.tip_mass": m_tip, "link.mode_shape": shape,
                                  "link.axial_shortening": rule, "link.inertia": inertia})


def _sample(rng: np.random.Generator, scale: float = 0.05) -> tuple[np.ndarray, ...]:
    R = so3_exp(rng.normal(size=3) * 0.5)
    return (R, rng.normal(size=3) * 0.3, rng.normal(size=3), rng.normal(size=2) * scale,
            rng.normal(size=2) * 0.3, rng.normal(size=6))


def _saddle(cm: ContactModel, R, V, w, ab, abd, tau) -> tuple[np.ndarray, np.ndarray]:
    """λ (world) and μ̇ from M μ̇ + N + F λ = [τ; 0], A μ̇ + B = 0 by a dense 11 × 11 solve."""
    M, N, F, A, B = cm.matrices(R, V, w, ab, abd, tension=T_FIX)
    K = np.zeros((11, 11))
    K[:8, :8], K[:8, 8:], K[8:, :8] = M, F, A
    x = np.linalg.solve(K, np.concatenate((np.concatenate((tau, [0.0, 0.0])) - N, -B)))
    return x[8:], x[:8]


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("shape", SHAPES)
def test_kernel_matches_the_saddle_solve(shape, rule):
    rng = np.random.default_rng(21)
    for m_link, m_tip, inertia in ((0.12, 0.0, True), (0.08, 0.03, True), (0.05, 0.02, False)):
        cm = ContactModel(_rig(shape, rule, m_link, m_tip, inertia))
        assert cm.generic
        for _ in range(5):
            R, V, w, ab, abd, tau = _sample(rng)
            s = cm.solve(R, V, w, ab, abd, tau, tension=T_FIX)
            lam, md = _saddle(cm, R, V, w, ab, abd, tau)
            assert np.abs(s.lam - lam).max() < 1e-9  # N
            assert np.abs(s.mu_dot - md).max() < 1e-8
            assert np.isfinite(s.cond) and s.cond > 1.0


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("shape", SHAPES)
def test_inertia_terms_from_the_kinetic_energy(shape, rule):
    """M is the Hessian of T in μ, and N's velocity products are the quasi-Lagrange terms of T (FD in a, b)."""
    rng = np.random.default_rng(7)
    cm = ContactModel(_rig(shape, rule, 0.12, 0.03, True))
    for _ in range(3):
        _check_lagrange(cm, *_sample(rng, 0.06)[:5])


def _check_lagrange(cm: ContactModel, R, V, w, ab, abd) -> None:
    mu = np.concatenate((V, w, abd))

    def Mof(q):
        return cm.matrices(R, V, w, q, abd, tension=T_FIX)[0]

    def T(q, mu):
        return cm.energy(np.zeros(3), R, mu[:3], mu[3:6], q, mu[6:], tension=T_FIX)[0]

    def U(q):
        return cm.energy(np.zeros(3), R, V, w, q, abd, tension=T_FIX)[1]

    M = Mof(ab)
    assert abs(0.5 * mu @ M @ mu - T(ab, mu)) < 1e-14
    h = 1e-6
    E = np.eye(2)
    dM = sum((Mof(ab + h * E[k]) - Mof(ab - h * E[k])) / (2 * h) * abd[k] for k in range(2))
    dTq = np.array([(T(ab + h * E[k], mu) - T(ab - h * E[k], mu)) / (2 * h) for k in range(2)])
    p, hm = (M @ mu)[:3], (M @ mu)[3:6]
    # Boltzmann-Hamel: d/dt ∂T/∂μ (at μ̇ = 0) + [ω×p; ω×h + V×p; -∂T/∂(a, b)]
    n_lagrange = dM @ mu + np.concatenate((np.cross(w, p), np.cross(w, hm) + np.cross(V, p), -dTq))
    N1 = cm.matrices(R, V, w, ab, abd, tension=T_FIX)[1]
    N0 = cm.matrices(R, np.zeros(3), np.zeros(3), ab, np.zeros(2), tension=T_FIX)[1]
    assert np.abs(N1 - N0).max() > 0.05  # the velocity products are not trivial here
    assert np.abs(n_lagrange - (N1 - N0)).max() < 1e-9
    # the weight's modal rows are the gradient of the potential (N at rest: elastic force + weight)
    dU = np.array([(U(ab + h * E[k]) - U(ab - h * E[k])) / (2 * h) for k in range(2)])
    assert np.abs(N0[6:] - dU).max() < 1e-8


@pytest.mark.parametrize("shape", SHAPES)
def test_exact_sections_derivatives(shape):
    """The exact shortening at the mass sections: u' = du/dρ and u'' = du'/dρ (FD)."""
    lm = ContactModel(_rig(shape, "exact", 0.1, 0.0, True)).link
    co = lm.coeffs(T_FIX)
    rho, h = 0.004, 1e-7
    _, w, _, _, u1, u2 = lm.sections(co, rho)
    up, um = lm.sections(co, rho + h), lm.sections(co, rho - h)
    assert np.abs((up[3] - um[3]) / (2 * h) - u1).max() < 1e-7 * np.abs(u1).max()
    assert np.abs((up[4] - um[4]) / (2 * h) - u2).max() < 1e-6 * np.abs(u2).max()
    # ρ -> 0: eq. (5)'s u' = -½ C(s); and the sections integrate the mean shortening's derivative
    assert np.allclose(lm.sections(co, 1e-14)[4], -0.5 * co.sec_c, rtol=1e-9)
    assert abs(w @ co.sec_c - co.c_mean) < 1e-6 * co.c_mean


@pytest.mark.parametrize("rule", RULES)
@pytest.mark.parametrize("shape", SHAPES)
def test_massless_link_is_todays_model(shape, rule):
    """Link and tip mass 0 with inertia on: today's closed form bit for bit; the generic solve itself within 1e-9 N."""
    rng = np.random.default_rng(3)
    on = ContactModel(_rig(shape, rule, 0.0, 0.0, True))
    off = ContactModel(_rig(shape, rule, 0.0, 0.0, False))
    forced = ContactModel(_rig(shape, rule, 0.0, 0.0, True))
    forced._kernel_arrays[9][kernel.K_GEN] = 1.0  # core_inertia with zero link masses
    assert not on.generic
    for _ in range(20):
        x = _sample(rng)
        a, b, c = on.solve(*x), off.solve(*x), forced.solve(*x)
        assert np.array_equal(a.lam, b.lam) and np.array_equal(a.mu_dot, b.mu_dot)
        assert np.abs(c.lam - b.lam).max() < 1e-9
        assert np.abs(c.mu_dot - b.mu_dot).max() < 1e-8
    # and a light link's inertia is proportionally small: continuous in the mass
    light_on = ContactModel(_rig(shape, rule, 1e-6, 0.0, True))
    light_off = ContactModel(_rig(shape, rule, 1e-6, 0.0, False))
    x = _sample(rng)
    assert np.abs(light_on.solve(*x).lam - light_off.solve(*x).lam).max() < 1e-5


@pytest.mark.parametrize(("shape", "rule", "tension"), [
    ("clamped_free", "second_order", None), ("cubic", "exact", None),
    ("tensioned", "second_order", 14.0), ("tensioned", "exact", 14.0)])
def test_energy_conserved_heavy_link(shape, rule, tension):
    """A 120 g link with a 30 g tip mass in free constrained motion: energy drift small, shrinking with dt.

    Measured 2026-12-18: max |ΔE| / max T 3e-7 to 2.6e-6 at dt = 5 ms, 1.4e-8 to 8.6e-8 at 2.5 ms (ratio ~30).
    """
    cm = ContactModel(_rig(shape, rule, 0.12, 0.03, True))
    coarse = simulate(cm, t_end=5.0, dt=5e-3, ab0=(0.05, -0.03), abd0=(0.05, 0.03), tension=tension)
    fine = simulate(cm, t_end=5.0, dt=2.5e-3, ab0=(0.05, -0.03), abd0=(0.05, 0.03), tension=tension)
    assert fine["Tmax"] > 0.1 and fine["qmax"] > 0.06  # J, m: q/L > 0.24, the link's energy matters
    assert fine["rel"] < 2e-7
    assert coarse["rel"] > 8.0 * fine["rel"]  # RK4: the drift is the integrator's, not the model's
    assert fine["drift"] < 1e-9
