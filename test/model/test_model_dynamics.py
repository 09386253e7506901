"""ContactModel: physics checks of eqs. (11), (15)-(20), (41), (44) and of the fast solve.

The paper's massless-link kinetic energy (``link.inertia: false``): its Newton-Euler and polar-form
equivalences; the link's inertia is checked in ``test_model_inertia.py``.
"""

import math

import numpy as np
import pytest
from helpers import link_polar
from helpers.link_polar import H_alpha_e, H_qe

from flexmanip_estimator.model import ContactModel, ModelError
from flexmanip_estimator.model.rotations import J_d, euler_zyx_to_matrix, skew, so3_exp
from flexmanip_estimator.rig import RigParams

RIG = RigParams.from_params({"link.inertia": False})
G = 9.81
# a deliberately asymmetric rig: full inertia, CoM offset, tilted gravity, three markers
RIG2 = RigParams.from_params({
    "body.inertia": [0.0041, 0.0003, -0.0002, 0.0003, 0.0061, 0.0004, -0.0002, 0.0004, 0.0068],
    "body.first_moment": [0.004, -0.003, 0.006],
    "link.mass": 0.03,
    "gravity": [0.3, -0.2, -9.8],
    "markers.arclengths": [0.252, 0.126, 0.06],
    "link.inertia": False,
})


def _state(rng, scale=1.0):
    R = so3_exp(rng.normal(size=3) * 0.5 * scale)
    return (R, rng.normal(size=3) * 0.2 * scale, rng.normal(size=3) * scale, rng.normal(size=2) * 0.05 * scale,
            rng.normal(size=2) * 0.2 * scale, np.r_[rng.normal(size=3) * 2, rng.normal(size=3) * 0.1])


def _kkt_solve(cm, R, V, w, ab, abd, tau, tension=None):
    M, N, F, A, B = cm.matrices(R, V, w, ab, abd, tension=tension)
    K = np.zeros((11, 11))
    K[:8, :8], K[:8, 8:], K[8:, :8] = M, F, A
    x = np.linalg.solve(K, np.r_[np.r_[tau, 0, 0] - N, -B])
    return x[:8], x[8:]


@pytest.mark.parametrize("link_weight", [False, True])
def test_hanging_at_rest(link_weight):
    cm = ContactModel(RIG, link_weight=link_weight)
    z = np.zeros(3)
    s = cm.solve(np.eye(3), z, z, np.zeros(2), np.zeros(2), np.zeros(6))
    m = RIG.body_mass + (RIG.link_mass if link_weight else 0.0)
    assert np.allclose(s.lam, [0, 0, -m * G], atol=1e-9, rtol=0)
    assert np.allclose(s.mu_dot, 0, atol=1e-12)
    # rotated about the vertical: same world force
    s2 = cm.solve(so3_exp([0, 0, 1.1]), z, z, np.zeros(2), np.zeros(2), np.zeros(6))
    assert np.allclose(s2.lam, [0, 0, -m * G], atol=1e-9, rtol=0)
    # paper reproduction: link.mass = 0 equals link_weight=False
    rig0 = RigParams.from_params({"link.mass": 0.0})
    s0 = ContactModel(rig0).solve(np.eye(3), z, z, np.zeros(2), np.zeros(2), np.zeros(6))
    assert np.allclose(s0.lam, [0, 0, -RIG.body_mass * G], atol=1e-9, rtol=0)


def test_hanging_with_extra_force_and_torque():
    cm = ContactModel(RIG)
    m, mt = RIG.body_mass, RIG.total_mass
    z = np.zeros(3)
    F = np.array([0.7, -0.4, 2.5])
    tq = np.array([0.01, -0.02, 0.03])
    s = cm.solve(np.eye(3), z, z, np.zeros(2), np.zeros(2), np.r_[F, tq])
    # axial: the straight link is rigid along z, the extra upward force lifts the stand's load
    assert s.lam[2] == pytest.approx(F[2] - mt * G, abs=1e-9)
    assert s.mu_dot[2] == pytest.approx(0.0, abs=1e-12)
    # lateral: a straight massless link carries no lateral load, the body accelerates instead
    assert np.allclose(s.lam[:2], 0.0, atol=1e-12)
    assert np.allclose(s.mu_dot[:2], F[:2] / m, rtol=1e-12)
    assert np.allclose(s.mu_dot[3:6], np.linalg.solve(RIG.body_inertia, tq), rtol=1e-12)


def _newton_euler_residual(rig, cm, R, V, w, ab, abd, tau, s, tension=0.0):
    """Independent Newton-Euler balance of the rigid body (force, moment about the body origin)."""
    m, S, Ib = rig.body_mass, np.asarray(rig.body_first_moment), np.asarray(rig.body_inertia)
    co = cm.link.coeffs(tension)
    gb = R.T @ rig.gravity
    lam_b = R.T @ s.lam
    Re = cm.link.tip_position(co, ab)
    rbar = cm.link.mean_position(co, ab)
    ml = cm.m_link
    dV, dw = s.mu_dot[:3], s.mu_dot[3:6]
    a_o = dV + np.cross(w, V)  # acceleration of the body origin, body axes
    c = S / m
    a_c = a_o + np.cross(dw, c) + np.cross(w, np.cross(w, c))
    # the massless link transmits the stand's force -λ and its own weight to the body
    f_res = m * a_c - (tau[:3] + m * gb - lam_b + ml * gb)
    m_res = (Ib @ dw + np.cross(w, Ib @ w) + m * np.cross(c, a_o)
             - (tau[3:] + np.cross(S, gb) - np.cross(Re, lam_b) + ml * np.cross(rbar, gb)))
    # the link's own (massless) equilibrium in its modal coordinates: virtual work of the tip force
    # -λ_b, the link weight and the elastic restoring force vanishes
    H = cm.link.tip_jacobian(co, ab)
    q2 = float(ab @ ab)
    dU_el = rig.link_ei * (co.h1 + 2 * co.h2 * q2) * np.asarray(ab)
    drbar = np.array([[co.phi_mean, 0], [0, co.phi_mean], [-co.c_mean * ab[0], -co.c_mean * ab[1]]])
    l_res = -H.T @ lam_b + ml * drbar.T @ gb - dU_el
    # and the constraint acceleration: the tip does not move
    Red = H @ abd
    tip_acc = (dV + np.cross(dw, Re) + H @ s.mu_dot[6:] + np.cross(w, V) + np.cross(w, np.cross(w, Re))
               + 2 * np.cross(w, Red) + np.array([0, 0, -co.c_tip * float(abd @ abd)]))
    return f_res, m_res, l_res, tip_acc


@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
@pytest.mark.parametrize("rig", [RIG, RIG2], ids=["seed", "asym"])
def test_newton_euler_and_kkt(shape, rig):
    cm = ContactModel(rig, mode_shape=shape)
    rng = np.random.default_rng(11)
    worst = 0.0
    for _ in range(20):
        R, V, w, ab, abd, tau = _state(rng)
        T = rng.uniform(0.0, 30.0)  # explicit tension: the `tensioned` coefficients are then known exactly
        s = cm.solve(R, V, w, ab, abd, tau, tension=T)
        for r in _newton_euler_residual(rig, cm, R, V, w, ab, abd, tau, s, tension=T):
            worst = max(worst, np.abs(r).max())
        mu_dot, lam = _kkt_solve(cm, R, V, w, ab, abd, tau, tension=T)
        assert np.allclose(lam, s.lam, atol=1e-10 * (1 + np.abs(lam).max()))
        assert np.allclose(mu_dot, s.mu_dot, atol=1e-9 * (1 + np.abs(mu_dot).max()))
        assert np.isfinite(s.cond) and 1 < s.cond < 1e5
    assert worst < 1e-10


def test_tensioned_fixed_point_and_explicit_tension():
    cm = ContactModel(RIG, mode_shape="tensioned")
    rng = np.random.default_rng(5)
    worst = 0.0
    for _ in range(50):
        R, V, w, ab, abd, tau = _state(rng)
        s = cm.solve(R, V, w, ab, abd, tau)
        s2 = cm.solve(R, V, w, ab, abd, tau, tension=s.tension)
        worst = max(worst, abs(s2.tension - s.tension), np.abs(s2.lam - s.lam).max())
        assert np.array_equal(cm.solve(R, V, w, ab, abd, tau).lam, s.lam)  # no hidden history
    assert worst < 1e-3  # fixed-point residual in N (typically < 1e-8; ~1e-4 when the link is nearly slack)


@pytest.mark.parametrize("axial", ["second_order", "exact"])
@pytest.mark.parametrize("shape", ["clamped_free", "tensioned"])
def test_batch_equals_per_sample(shape, axial):
    exact = axial == "exact"
    cm = ContactModel(RIG2, mode_shape=shape, axial_shortening="exact" if exact else None)
    rng = np.random.default_rng(16 if exact else 6)
    states = [(_state_big if exact else _state)(rng) for _ in range(50)]
    arr = [np.array([st[k] for st in states]) for k in range(6)]
    out = cm.solve_batch(*arr)
    for i, st in enumerate(states):
        s = cm.solve(*st)
        assert np.allclose(out["lam"][i], s.lam, atol=1e-12, rtol=0)
        assert np.allclose(out["lam_body"][i], s.lam_body, atol=1e-12, rtol=0)
        assert np.allclose(out["mu_dot"][i], s.mu_dot, atol=1e-12, rtol=0)
        assert abs(out["cond"][i] - s.cond) <= 1e-12 * s.cond
        assert abs(out["tension"][i] - s.tension) <= 1e-12
    T = rng.uniform(0, 30, 50)
    out = cm.solve_batch(*arr, tension=T)
    for i in (3, 17) if exact else (3,):
        s = cm.solve(*states[i], tension=T[i])
        assert np.allclose(out["lam"][i], s.lam, atol=1e-12, rtol=0)
    if exact:  # an over-stretched sample is rejected in both paths
        arr[3] = arr[3].copy()
        arr[3][5] = [0.3, 0.0]
        with pytest.raises(ModelError, match="stretch"):
            cm.solve_batch(*arr)
        with pytest.raises(ModelError, match="stretch"):
            cm.solve(*(x[5] for x in arr))


@pytest.mark.parametrize("axial", ["second_order", "exact"])
def test_constraint_jacobian_fd(axial):
    """∂Ω/∂δ: body-frame translation, rotation vector and (a, b) against central differences = A."""
    for rig, shape in ((RIG, "clamped_free"), (RIG2, "tensioned")):
        cm = ContactModel(rig, mode_shape=shape, axial_shortening=axial)
        rng = np.random.default_rng(7 if axial == "second_order" else 17)
        for _ in range(5):
            # exact: large bending (q up to 9 cm), where it differs from the paper's eq. (5)
            R, V, w, ab, abd, _ = _state(rng) if axial == "second_order" else _state_big(rng)
            Ro = rng.normal(size=3)
            _, _, _, A, _ = cm.matrices(R, V, w, ab, abd)
            h = 1e-6
            J = np.zeros((3, 8))
            for j in range(8):
                e = np.zeros(8)
                e[j] = h
                def om(e, cm=cm, Ro=Ro, R=R, ab=ab):
                    return cm.constraint(Ro + R @ e[:3], R @ so3_exp(e[3:6]), ab + e[6:])
                J[:, j] = (om(e) - om(-e)) / (2 * h)
            assert np.allclose(J, A, atol=1e-9)


def test_rotational_constraint_term_equals_euler_form():
    """(J_dᵀ)⁻¹ (∂Ω/∂θ)ᵀ λ = R_e × (Rᵀ λ) and (J_dᵀ)⁻¹ ∂U/∂θ = -S×g_b - m_l r̄×g_b where J_d is invertible."""
    cm = ContactModel(RIG2)
    co = cm.link.coeffs()
    rng = np.random.default_rng(8)
    for _ in range(10):
        th = rng.uniform([-2, -1.3, -3], [2, 1.3, 3])
        R = euler_zyx_to_matrix(th)
        ab = rng.normal(size=2) * 0.05
        lam = rng.normal(size=3) * 5
        Ro = rng.normal(size=3)
        h = 1e-6
        dOm = np.zeros((3, 3))
        dU = np.zeros(3)
        for j in range(3):
            e = np.zeros(3)
            e[j] = h
            dOm[:, j] = (cm.constraint(Ro, euler_zyx_to_matrix(th + e), ab)
                         - cm.constraint(Ro, euler_zyx_to_matrix(th - e), ab)) / (2 * h)
            dU[j] = (cm.energy(Ro, euler_zyx_to_matrix(th + e), np.zeros(3), np.zeros(3), ab)[1]
                     - cm.energy(Ro, euler_zyx_to_matrix(th - e), np.zeros(3), np.zeros(3), ab)[1]) / (2 * h)
        JdT = J_d(th).T
        Re = cm.link.tip_position(co, ab)
        assert np.allclose(np.linalg.solve(JdT, dOm.T @ lam), np.cross(Re, R.T @ lam), atol=1e-8)
        gb = R.T @ RIG2.gravity
        ref = -np.cross(RIG2.body_first_moment, gb) - cm.m_link * np.cross(cm.link.mean_position(co, ab), gb)
        assert np.allclose(np.linalg.solve(JdT, dU), ref, atol=1e-8)


def _rk4_traj(V, w, abf, t_end, n):
    """R_o, R along prescribed quasi-velocities (Ṙ_o = R V, Ṙ = R S(ω)) by fine RK4."""
    def f(t, x):
        R = x[3:].reshape(3, 3)
        return np.r_[R @ V(t), (R @ skew(w(t))).ravel()]
    x = np.r_[0.1, -0.2, 0.05, so3_exp([0.3, -0.2, 0.4]).ravel()]
    dt = t_end / n
    out = [x]
    for i in range(n):
        t = i * dt
        k1 = f(t, x)
        k2 = f(t + dt / 2, x + dt / 2 * k1)
        k3 = f(t + dt / 2, x + dt / 2 * k2)
        k4 = f(t + dt, x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        out.append(x)
    return np.array(out), dt


def _omega_ddot_vs_model(cm, V, dV, w, dw, ab, abd, abdd, k: int = 20):
    """(t, max |Ω̈ − (A μ̇ + B)|) at three instants of the RK4 body trajectory driven by V, w.

    Ω̈ by the 5-point second difference of cm.constraint over k RK4 steps (5 ms), eqs. (11), (19).
    """
    xs, dt = _rk4_traj(V, w, ab, 1.0, 4000)
    h = k * dt
    out = []
    for i0 in (800, 2000, 3100):
        om = [cm.constraint(xs[i0 + j * k][:3], xs[i0 + j * k][3:].reshape(3, 3), ab((i0 + j * k) * dt))
              for j in (-2, -1, 0, 1, 2)]
        acc = (-om[0] + 16 * om[1] - 30 * om[2] + 16 * om[3] - om[4]) / (12 * h * h)
        t = i0 * dt
        R = xs[i0][3:].reshape(3, 3)
        _, _, _, A, B = cm.matrices(R, V(t), w(t), ab(t), abd(t))
        out.append((t, float(np.abs(acc - A @ np.r_[dV(t), dw(t), abdd(t)] - B).max())))
    return out


def test_constraint_second_derivative_along_trajectory():
    """A μ̇ + B equals Ω̈ of a smooth (unconstrained) trajectory, differentiated numerically."""
    cm = ContactModel(RIG2, mode_shape="cubic")
    V = lambda t: np.array([0.2 * math.sin(2 * t), -0.1 + 0.3 * t, 0.15 * math.cos(3 * t)])  # noqa: E731
    dV = lambda t: np.array([0.4 * math.cos(2 * t), 0.3, -0.45 * math.sin(3 * t)])  # noqa: E731
    w = lambda t: np.array([1.0 * math.cos(t), 0.5 + 0.4 * math.sin(2 * t), -0.8 * t])  # noqa: E731
    dw = lambda t: np.array([-1.0 * math.sin(t), 0.8 * math.cos(2 * t), -0.8])  # noqa: E731
    ab = lambda t: np.array([0.04 * math.sin(3 * t), 0.03 * math.cos(2 * t) - 0.01])  # noqa: E731
    abd = lambda t: np.array([0.12 * math.cos(3 * t), -0.06 * math.sin(2 * t)])  # noqa: E731
    abdd = lambda t: np.array([-0.36 * math.sin(3 * t), -0.12 * math.cos(2 * t)])  # noqa: E731
    worst = max(err for _, err in _omega_ddot_vs_model(cm, V, dV, w, dw, ab, abd, abdd))
    assert worst < 1e-8


def test_invariance_rotation_about_world_z():
    cm = ContactModel(RIG2)
    # gravity of RIG2 is tilted: use the seed gravity for the world-Z rotation symmetry
    cm0 = ContactModel(RIG)
    rng = np.random.default_rng(9)
    for _ in range(5):
        R, V, w, ab, abd, tau = _state(rng)
        Q = so3_exp([0, 0, rng.uniform(-3, 3)])
        s, sq = cm0.solve(R, V, w, ab, abd, tau), cm0.solve(Q @ R, V, w, ab, abd, tau)
        assert np.allclose(sq.lam, Q @ s.lam, atol=1e-12)
        assert np.allclose(sq.mu_dot, s.mu_dot, atol=1e-12)
    assert cm.link.arclengths.size == 3


def test_mirror_symmetry():
    Mx = np.diag([-1.0, 1.0, 1.0])
    Ib = np.asarray(RIG2.body_inertia)
    rigm = RigParams.from_params({
        "body.inertia": (Mx @ Ib @ Mx).ravel().tolist(),
        "body.first_moment": (Mx @ RIG2.body_first_moment).tolist(),
        "link.mass": 0.03,
        "gravity": (Mx @ RIG2.gravity).tolist(),
        "markers.arclengths": [0.252, 0.126, 0.06],
    })
    for inertia in (False, True):  # the link's inertia (test_model_inertia.py) is mirror-symmetric too
        _check_mirror(ContactModel(RIG2, inertia=inertia), ContactModel(rigm, inertia=inertia), Mx)


def _check_mirror(cm: ContactModel, cmm: ContactModel, Mx: np.ndarray) -> None:
    rng = np.random.default_rng(10)
    for _ in range(5):
        R, V, w, ab, abd, tau = _state(rng)
        s = cm.solve(R, V, w, ab, abd, tau)
        sm = cmm.solve(Mx @ R @ Mx, Mx @ V, -Mx @ w, ab * [-1, 1], abd * [-1, 1], np.r_[Mx @ tau[:3], -Mx @ tau[3:]])
        assert np.allclose(sm.lam, Mx @ s.lam, atol=1e-12)
        assert np.allclose(sm.mu_dot[:3], Mx @ s.mu_dot[:3], atol=1e-10)
        assert np.allclose(sm.mu_dot[3:6], -Mx @ s.mu_dot[3:6], atol=1e-10)
        assert np.allclose(sm.mu_dot[6:], s.mu_dot[6:] * [-1, 1], atol=1e-10)


def test_continuity_through_straight_link_and_pitch_90():
    cm = ContactModel(RIG2)
    rng = np.random.default_rng(12)
    _, V, w, _, abd, tau = _state(rng)
    u = np.linspace(-1, 1, 201)  # passes exactly through ab = 0
    lams = np.array([cm.solve(so3_exp([0.2, 0.1, 0]), V, w, x * np.array([0.02, -0.01]), abd, tau).lam for x in u])
    assert np.all(np.isfinite(lams))
    steps = np.abs(np.diff(lams, axis=0)).max(axis=1)
    assert steps.max() < 3 * np.median(steps) + 1e-12
    # pitch through +-90 deg (Euler singular, model not)
    for p0 in (math.pi / 2, -math.pi / 2):
        ps = p0 + np.linspace(-1e-3, 1e-3, 21)
        lams = np.array([cm.solve(euler_zyx_to_matrix([0.3, p, -0.2]), V, w, [0.01, 0.02], abd, tau).lam for p in ps])
        assert np.all(np.isfinite(lams))
        d = np.abs(np.diff(lams, axis=0)).max(axis=1)
        assert d.max() < 3 * np.median(d) + 1e-12


def test_polar_form_equivalence():
    """The paper's (q, α) form (eqs. 41c-d, 43a-b, 44-45) gives the same λ for q != 0."""
    for shape in ("clamped_free", "cubic"):
        cm = ContactModel(RIG2, mode_shape=shape)
        lk = cm.link
        co = lk.coeffs()
        rng = np.random.default_rng(13)
        for _ in range(5):
            R, V, w, _, _, tau = _state(rng)
            Ro = rng.normal(size=3)
            q, al, qd, ald = 0.03 + 0.02 * rng.random(), rng.uniform(-3, 3), rng.normal() * 0.2, rng.normal()
            ab = np.array([q * math.cos(al), q * math.sin(al)])
            abd = np.array([qd * math.cos(al) - q * ald * math.sin(al), qd * math.sin(al) + q * ald * math.cos(al)])
            s = cm.solve(R, V, w, ab, abd, tau)
            # polar system
            M, N, _, _, _ = cm.matrices(R, V, w, ab, abd)
            U = lambda q_, a_, cm=cm, Ro=Ro, R=R, V=V, w=w: cm.energy(  # noqa: E731
                Ro, R, V, w, [q_ * math.cos(a_), q_ * math.sin(a_)])[1]
            h = 1e-7
            dUq = (U(q + h, al) - U(q - h, al)) / (2 * h)
            dUa = (U(q, al + h) - U(q, al - h)) / (2 * h)
            Re = lk.tip_position(co, ab)
            K1, K2 = link_polar.K1(lk, co, q, al), link_polar.K2(lk, co, q, al)
            K3 = link_polar.K3(lk, co, q, al, qd, ald)
            Ap = R @ np.column_stack([np.eye(3), -skew(Re), K1, K2])
            Red = K1 * qd + K2 * ald
            Bp = R @ (np.cross(w, V) + np.cross(w, np.cross(w, Re)) + 2 * np.cross(w, Red) + K3)
            Np = np.r_[N[:6], dUq, dUa]
            Kp = np.zeros((11, 11))
            Kp[:8, :8], Kp[:8, 8:], Kp[8:, :8] = M, Ap.T, Ap
            x = np.linalg.solve(Kp, np.r_[np.r_[tau, 0, 0] - Np, -Bp])
            assert np.allclose(x[8:], s.lam, atol=1e-6 * (1 + np.abs(s.lam).max()))
            # polar modal equations satisfied by the Cartesian solution
            lb = s.lam_body
            assert abs(dUq + H_qe(lk, co, q, al) @ lb) < 1e-6
            assert abs(dUa + H_alpha_e(lk, co, q, al) @ lb) < 1e-6
            # accelerations map: ä = q̈ cos α - 2 q̇ α̇ sin α - q α̇² cos α - q α̈ sin α, ...
            qdd, aldd = x[6], x[7]
            ca_, sa_ = math.cos(al), math.sin(al)
            a_dd = qdd * ca_ - 2 * qd * ald * sa_ - q * ald**2 * ca_ - q * aldd * sa_
            b_dd = qdd * sa_ + 2 * qd * ald * ca_ - q * ald**2 * sa_ + q * aldd * ca_
            assert np.allclose([a_dd, b_dd], s.mu_dot[6:], atol=1e-5)


def test_non_finite_and_bad_shapes_raise():
    cm = ContactModel(RIG)
    z = np.zeros(3)
    with pytest.raises(ModelError):
        cm.solve(np.eye(3), [np.nan, 0, 0], z, np.zeros(2), np.zeros(2), np.zeros(6))
    with pytest.raises(ModelError):
        cm.solve(np.eye(3), z, z, [np.inf, 0], np.zeros(2), np.zeros(6))
    with pytest.raises(ModelError):
        cm.solve(np.eye(3), z, z, np.zeros(3), np.zeros(2), np.zeros(6))
    with pytest.raises(ModelError):
        cm.solve(np.eye(3).ravel(), z, z, np.zeros(2), np.zeros(2), np.zeros(6))
    with pytest.raises(ModelError):
        cm.solve_batch(np.eye(3)[None], np.full((1, 3), np.nan), np.zeros((1, 3)), np.zeros((1, 2)),
                       np.zeros((1, 2)), np.zeros((1, 6)))
    with pytest.raises(ModelError):
        ContactModel(RIG, mode_shape="tensioned").solve(np.eye(3), z, z, np.zeros(2), np.zeros(2), np.zeros(6),
                                                        tension=math.nan)
    with pytest.raises(ModelError):
        cm.solve(np.eye(3), np.full(3, 1e200), z, np.zeros(2), np.zeros(2), np.zeros(6))  # overflows inside


# ---------------------------------------------------------------------------------------------
# exact axial shortening (our extension of eq. 5)
# ---------------------------------------------------------------------------------------------


def _state_big(rng, qmax=0.09):
    """As _state but with large bending (q up to qmax, q/L up to ~0.36), where eq. (5) is off."""
    R, V, w, ab, abd, tau = _state(rng)
    ab = rng.normal(size=2) * 0.05
    ab *= min(1.0, qmax / np.hypot(*ab))
    return R, V, w, ab, abd, tau


@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
@pytest.mark.parametrize("link_weight", [False, True])
def test_exact_hanging_at_rest(shape, link_weight):
    cm = ContactModel(RIG, mode_shape=shape, link_weight=link_weight, axial_shortening="exact")
    z = np.zeros(3)
    m = RIG.body_mass + (RIG.link_mass if link_weight else 0.0)
    for R in (np.eye(3), so3_exp([0, 0, 1.1])):
        s = cm.solve(R, z, z, np.zeros(2), np.zeros(2), np.zeros(6))
        assert np.allclose(s.lam, [0, 0, -m * G], atol=1e-9, rtol=0)
        assert np.allclose(s.mu_dot, 0, atol=1e-12)


def _newton_euler_residual_fd(rig, cm, R, V, w, ab, abd, tau, s, tension):
    """Newton-Euler balance with the link geometry differentiated numerically (no c, c₂ formulas)."""
    m, S, Ib = rig.body_mass, np.asarray(rig.body_first_moment), np.asarray(rig.body_inertia)
    lk = cm.link
    co = lk.coeffs(tension)
    gb = R.T @ rig.gravity
    lam_b = R.T @ s.lam
    Re = lk.tip_position(co, ab)
    rbar = lk.mean_position(co, ab)
    ml = cm.m_link
    dV, dw, abdd = s.mu_dot[:3], s.mu_dot[3:6], s.mu_dot[6:]
    a_o = dV + np.cross(w, V)
    c = S / m
    a_c = a_o + np.cross(dw, c) + np.cross(w, np.cross(w, c))
    f_res = m * a_c - (tau[:3] + m * gb - lam_b + ml * gb)
    m_res = (Ib @ dw + np.cross(w, Ib @ w) + m * np.cross(c, a_o)
             - (tau[3:] + np.cross(S, gb) - np.cross(Re, lam_b) + ml * np.cross(rbar, gb)))
    h = 1e-6
    H, dr = np.zeros((3, 2)), np.zeros((3, 2))
    for j in range(2):
        e = np.zeros(2)
        e[j] = h
        H[:, j] = (lk.tip_position(co, ab + e) - lk.tip_position(co, ab - e)) / (2 * h)
        dr[:, j] = (lk.mean_position(co, ab + e) - lk.mean_position(co, ab - e)) / (2 * h)
    q2 = float(ab @ ab)
    dU_el = rig.link_ei * (co.h1 + 2 * co.h2 * q2) * np.asarray(ab)  # eq. (16), unchanged
    l_res = -H.T @ lam_b + ml * dr.T @ gb - dU_el
    # the tip does not move: d²/dt² of R (R_e(ab(t))) with the body terms, R_e'' by a 4th-order stencil
    dt = 1e-3

    def tip_t(t):
        return lk.tip_position(co, ab + abd * t + 0.5 * abdd * t * t)

    Redd = (-tip_t(2 * dt) + 16 * tip_t(dt) - 30 * tip_t(0) + 16 * tip_t(-dt) - tip_t(-2 * dt)) / (12 * dt * dt)
    tip_acc = (dV + np.cross(dw, Re) + Redd + np.cross(w, V) + np.cross(w, np.cross(w, Re))
               + 2 * np.cross(w, H @ abd))
    return f_res, m_res, l_res, tip_acc


@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
@pytest.mark.parametrize("rig", [RIG, RIG2], ids=["seed", "asym"])
def test_exact_newton_euler_and_kkt(shape, rig):
    cm = ContactModel(rig, mode_shape=shape, axial_shortening="exact")
    rng = np.random.default_rng(31)
    worst = np.zeros(4)
    for _ in range(20):
        R, V, w, ab, abd, tau = _state_big(rng)
        T = rng.uniform(0.0, 30.0)
        s = cm.solve(R, V, w, ab, abd, tau, tension=T)
        res = _newton_euler_residual_fd(rig, cm, R, V, w, ab, abd, tau, s, T)
        worst = np.maximum(worst, [np.abs(r).max() for r in res])
        mu_dot, lam = _kkt_solve(cm, R, V, w, ab, abd, tau, tension=T)
        assert np.allclose(lam, s.lam, atol=1e-10 * (1 + np.abs(lam).max()))
        assert np.allclose(mu_dot, s.mu_dot, atol=1e-9 * (1 + np.abs(mu_dot).max()))
        assert np.isfinite(s.cond) and 1 < s.cond < 1e6
    # force, moment (N, N m): exact; modal (N, FD Jacobians) and tip acceleration (m/s², FD) to FD accuracy
    assert worst[0] < 1e-10 and worst[1] < 1e-10
    assert worst[2] < 1e-7 and worst[3] < 1e-6


def test_exact_differs_from_second_order_at_large_bending():
    cm_s, cm_e = ContactModel(RIG), ContactModel(RIG, axial_shortening="exact")
    z = np.zeros(3)
    ab = np.array([0.08, 0.0])  # q/L = 0.32
    tau = np.r_[0.5, 0, 0, 0, 0, 0]
    ls, le = cm_s.solve(np.eye(3), z, z, ab, z[:2], tau).lam, cm_e.solve(np.eye(3), z, z, ab, z[:2], tau).lam
    assert np.abs(le - ls).max() > 1e-2  # N: a real difference at this bending
    small = np.array([1e-3, 0.0])
    ls, le = cm_s.solve(np.eye(3), z, z, small, z[:2], tau).lam, cm_e.solve(np.eye(3), z, z, small, z[:2], tau).lam
    assert np.abs(le - ls).max() < 1e-6


@pytest.mark.parametrize("shape", ["cubic", "tensioned"])
def test_exact_constraint_second_derivative_along_trajectory(shape):
    """A μ̇ + B equals Ω̈ of a smooth trajectory with large bending (q up to ~0.09 m), exact shortening."""
    cm = ContactModel(RIG2, mode_shape=shape, axial_shortening="exact")
    V = lambda t: np.array([0.2 * math.sin(2 * t), -0.1 + 0.3 * t, 0.15 * math.cos(3 * t)])  # noqa: E731
    dV = lambda t: np.array([0.4 * math.cos(2 * t), 0.3, -0.45 * math.sin(3 * t)])  # noqa: E731
    w = lambda t: np.array([1.0 * math.cos(t), 0.5 + 0.4 * math.sin(2 * t), -0.8 * t])  # noqa: E731
    dw = lambda t: np.array([-1.0 * math.sin(t), 0.8 * math.cos(2 * t), -0.8])  # noqa: E731
    ab = lambda t: np.array([0.07 * math.sin(3 * t) + 0.02, 0.05 * math.cos(2 * t) - 0.01])  # noqa: E731
    abd = lambda t: np.array([0.21 * math.cos(3 * t), -0.1 * math.sin(2 * t)])  # noqa: E731
    abdd = lambda t: np.array([-0.63 * math.sin(3 * t), -0.2 * math.cos(2 * t)])  # noqa: E731
    cs = ContactModel(RIG2, mode_shape=shape)
    worst = 0.0
    for t, err in _omega_ddot_vs_model(cm, V, dV, w, dw, ab, abd, abdd):
        worst = max(worst, err)
        # the bending is large enough for eq. (5) and the exact shortening to differ (tip z, m)
        assert np.abs(cs.link.tip_position(cs.link.coeffs(), ab(t))
                      - cm.link.tip_position(cm.link.coeffs(), ab(t))).max() > 1e-5
    assert worst < 1e-8


@pytest.mark.parametrize("qL", [0.2, 0.35, 0.5])
def test_taut_string_force_ratio(qL):
    """Straight tensioned rod at angle θ (sin θ = q/L): λ_lateral/λ_axial = tan θ (exact), ≈ sin θ (eq. 5)."""
    rig = RigParams.from_params({"link.flexural_rigidity": 1e-5, "link.mass": 0.0})
    L = rig.link_length
    q = qL * L
    T = 100.0
    z = np.zeros(3)
    tau = np.r_[0.0, 0.0, -(T - rig.body_mass * G), 0.0, 0.0, 0.0]  # pull the body away from the stand
    th = math.asin(qL)
    ratios = {}
    for axial in ("second_order", "exact"):
        cm = ContactModel(rig, mode_shape="tensioned", axial_shortening=axial)
        assert cm.link.kappa(T) > 500
        lb = cm.solve(np.eye(3), z, z, np.array([q, 0.0]), np.zeros(2), tau, tension=T).lam_body
        assert lb[2] < -0.5 * T and abs(lb[1]) < 1e-12
        ratios[axial] = lb[0] / lb[2]
    assert ratios["exact"] / math.tan(th) == pytest.approx(1.0, abs=0.01)
    assert ratios["second_order"] / math.sin(th) == pytest.approx(1.0, abs=0.01)
    assert ratios["second_order"] / math.tan(th) < 0.985  # eq. (5) is low by ~1 - cos θ


def test_axial_shortening_from_rig_and_kwarg():
    rig = RigParams.from_params({"link.axial_shortening": "exact"})
    assert ContactModel(rig).link.axial_exact
    assert not ContactModel(rig, axial_shortening="second_order").link.axial_exact
    assert not ContactModel(RIG).link.axial_exact
    with pytest.raises(ModelError):
        ContactModel(RIG, axial_shortening="bogus")
