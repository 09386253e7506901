"""Link: mode shapes (BCs, ODEs), their integrals, and the link Jacobians against finite differences."""

import math

import numpy as np
import pytest
from helpers.link_polar import K1, K2, K3, H_alpha_e, H_qe

from flexmanip_estimator.model import LinkModel, ModelError
from flexmanip_estimator.model.link import BETA_L
from flexmanip_estimator.rig import RigParams

RIG = RigParams.default()
L = RIG.link_length
EI = RIG.link_ei


def _d(f, s, h, n):
    """n-th derivative of f at s by central differences (n = 1..4)."""
    if n == 1:
        return (f(s + h) - f(s - h)) / (2 * h)
    if n == 2:
        return (f(s + h) - 2 * f(s) + f(s - h)) / h**2
    if n == 3:
        return (f(s + 2 * h) - 2 * f(s + h) + 2 * f(s - h) - f(s - 2 * h)) / (2 * h**3)
    return (f(s + 2 * h) - 4 * f(s + h) + 6 * f(s) - 4 * f(s - h) + f(s - 2 * h)) / h**4


@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
def test_shape_bcs_and_derivatives(shape):
    lm = LinkModel(RIG, shape)
    T = lm.hanging_tension
    phi = lambda s: lm.shape(s, T)[0]  # noqa: E731
    p0, d0, _ = lm.shape(np.array([0.0, L]), T)
    assert abs(p0[0]) < 1e-14 and abs(d0[0]) < 1e-12 and abs(p0[1] - 1.0) < 1e-14
    assert abs(lm.shape(L, T)[2]) < 1e-10 * abs(lm.shape(0.0, T)[2])  # moment-free tip
    s = np.linspace(0.05, 0.95, 7) * L
    # returned derivatives agree with finite differences of phi
    h = 1e-5 * L
    assert np.allclose(lm.shape(s, T)[1], _d(phi, s, h, 1), rtol=1e-7, atol=1e-9)
    d2 = lambda x: lm.shape(x, T)[2]  # noqa: E731
    assert np.allclose(d2(s), _d(phi, s, 1e-4 * L, 2), rtol=1e-5, atol=1e-6 * np.abs(d2(s)).max())
    # ODEs by finite differences of phi''
    h4 = (2e-3 if shape != "tensioned" else 1e-4) * L
    d4 = _d(d2, s, h4, 2)
    tol = 1e-5 * np.abs(d4).max()
    if shape == "clamped_free":
        assert np.allclose(d4, (BETA_L / L) ** 4 * phi(s), rtol=1e-5, atol=tol)
        assert abs(_d(d2, L, 1e-4 * L, 1)) < 1e-6 * (BETA_L / L) ** 3  # shear-free tip
    elif shape == "cubic":
        assert np.allclose(d4, 0.0, atol=1e-6)
    else:
        k2 = T / EI
        assert np.allclose(d4, k2 * d2(s), rtol=1e-5, atol=tol)


def test_cubic_integrals_analytic():
    co = LinkModel(RIG, "cubic").coeffs()
    assert co.c_tip == pytest.approx(6 / (5 * L), rel=1e-13)
    assert co.h1 == pytest.approx(3 / L**3, rel=1e-13)
    # H2 = ∫ (3(L-s)/L³)² (3(2sL - s²)/(2L³))² ds = (81/4) (8/105) / L⁵... evaluated symbolically:
    x = np.polynomial.Polynomial([0, 2, -1])  # (2x - x²)
    integrand = (np.polynomial.Polynomial([1, -1]) ** 2) * x**2
    val = integrand.integ()(1.0) - integrand.integ()(0.0)
    assert co.h2 == pytest.approx(81 / 4 * val / L**5, rel=1e-12)
    assert co.phi_mean == pytest.approx(3 / 8, rel=1e-13)
    # C(s) at s = L/2 and the mean of C
    y = np.polynomial.Polynomial([0, 2, -1]) ** 2
    cm = 9 / 4 * (y.integ()(0.5)) / L
    assert co.c_m[1] == pytest.approx(cm, rel=1e-12)
    assert co.c_m[0] == pytest.approx(co.c_tip, rel=1e-13)
    assert co.phi_m[1] == pytest.approx((3 * 0.25 - 0.125) / 2, rel=1e-13)


def test_clamped_free_reference_values():
    co = LinkModel(RIG, "clamped_free").coeffs()
    # known for the first cantilever mode normalised to phi(L)=1: ∫phi''² = β⁴/(4 L³) · ... check by ODE identity
    # ∫phi''² ds = (β/L)⁴ ∫phi² ds (integration by parts with the cantilever BCs)
    lm = LinkModel(RIG, "clamped_free")
    s = np.linspace(0, L, 200001)
    p = lm.shape(s)[0]
    int_phi2 = float(np.sum((p[1:] ** 2 + p[:-1] ** 2) * np.diff(s)) / 2)  # the trapezoid rule (numpy 1.x and 2)
    assert co.h1 == pytest.approx((BETA_L / L) ** 4 * int_phi2, rel=1e-8)
    assert co.c_tip * L == pytest.approx(1.1619445797, rel=1e-9)


def test_tensioned_limits():
    lm = LinkModel(RIG, "tensioned")
    cub = LinkModel(RIG, "cubic").coeffs()
    tiny = lm.coeffs_exact(1e-12)
    for name in ("c_tip", "h1", "h2", "phi_mean", "c_mean"):
        assert getattr(tiny, name) == pytest.approx(getattr(cub, name), rel=1e-9)
    assert lm.coeffs(0.0).c_tip == pytest.approx(cub.c_tip, rel=1e-13)
    # compression is treated as T = 0
    assert lm.coeffs(-5.0).c_tip == pytest.approx(cub.c_tip, rel=1e-13)
    # taut string: c L -> 1 like 1 + 1/(2 kL); no overflow at kL = 200
    for kl in (50.0, 200.0):
        T = EI * (kl / L) ** 2
        co = lm.coeffs_exact(T)
        assert np.isfinite(co.h1) and np.isfinite(co.h2)
        assert co.c_tip * L - 1 == pytest.approx(0.5 / kl, rel=0.1)
        assert co.phi_mean == pytest.approx(0.5, abs=1.5 / kl)
    # series / exponential branches agree at kL = 1
    T1 = EI / L**2
    a = lm.shape(np.linspace(0, L, 11), T1 * (1 - 1e-12))
    b = lm.shape(np.linspace(0, L, 11), T1 * (1 + 1e-12))
    for x, y in zip(a, b, strict=True):
        assert np.allclose(x, y, rtol=1e-10, atol=1e-10)
    # the seed rig hanging: cantilever modes overestimate c_tip by 15-20 %
    ch = lm.coeffs(lm.hanging_tension)
    assert 1.10 < LinkModel(RIG, "clamped_free").coeffs().c_tip / ch.c_tip < 1.25


def test_tension_table_interpolation_accuracy():
    lm = LinkModel(RIG, "tensioned")
    W = lm.hanging_tension
    worst = 0.0
    for T in np.geomspace(1e-4 * W, 30 * W, 23):
        a, b = lm.coeffs(T), lm.coeffs_exact(T)
        for name in ("c_tip", "h1", "h2", "phi_mean", "c_mean"):
            worst = max(worst, abs(getattr(a, name) / getattr(b, name) - 1))
        worst = max(worst, np.abs(a.c_m / b.c_m - 1).max(), np.abs(a.phi_m / b.phi_m - 1).max())
    assert worst < 2e-5
    c = lm.coeffs(W)
    assert lm.dyn_coeffs(W) == pytest.approx((c.c_tip, c.h1, c.h2, c.phi_mean, c.c_mean), rel=1e-15)


@pytest.mark.parametrize("shape", ["clamped_free", "tensioned"])
def test_link_jacobians_fd(shape):
    lm = LinkModel(RIG, shape)
    co = lm.coeffs(lm.hanging_tension)
    rng = np.random.default_rng(4)
    h = 1e-6
    for _ in range(5):
        ab = rng.normal(size=2) * 0.05
        J = np.zeros((3, 2))
        Jm = np.zeros((lm.arclengths.size, 3, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            J[:, j] = (lm.tip_position(co, ab + e) - lm.tip_position(co, ab - e)) / (2 * h)
            Jm[:, :, j] = (lm.marker_positions(co, ab + e) - lm.marker_positions(co, ab - e)) / (2 * h)
        assert np.allclose(J, lm.tip_jacobian(co, ab), atol=1e-9)
        assert np.allclose(Jm, lm.marker_jacobian(co, ab), atol=1e-9)
        assert np.allclose(lm.marker_positions(co, ab)[0], lm.tip_position(co, ab), atol=1e-15)
        # polar forms
        q, al = math.hypot(*ab), math.atan2(ab[1], ab[0])
        tip = lambda q_, a_: lm.tip_position(co, [q_ * math.cos(a_), q_ * math.sin(a_)])  # noqa: E731
        assert np.allclose((tip(q + h, al) - tip(q - h, al)) / (2 * h), H_qe(lm, co, q, al), atol=1e-9)
        assert np.allclose((tip(q, al + h) - tip(q, al - h)) / (2 * h), H_alpha_e(lm, co, q, al), atol=1e-9)
        # K1, K2, K3 from d²R_e/dt² along q(t), α(t)
        qd, ad, qdd, add = rng.normal(size=4) * 0.1
        dt = 1e-4
        f = lambda t, tip=tip, q=q, al=al, qd=qd, ad=ad, qdd=qdd, add=add: tip(  # noqa: E731
            q + qd * t + 0.5 * qdd * t * t, al + ad * t + 0.5 * add * t * t)
        acc = (f(dt) - 2 * f(0.0) + f(-dt)) / dt**2
        ref = K1(lm, co, q, al) * qdd + K2(lm, co, q, al) * add + K3(lm, co, q, al, qd, ad)
        assert np.allclose(acc, ref, atol=1e-7)


def test_unknown_shape_raises():
    with pytest.raises(ModelError):
        LinkModel(RIG, "bogus")


# ---------------------------------------------------------------------------------------------
# exact axial shortening (our extension of eq. 5)
# ---------------------------------------------------------------------------------------------


def _quad_shortening(lm, T, s_end, rho, weight=None):
    """f_s(ρ), f_s'(ρ), f_s''(ρ) by adaptive quadrature (scipy.integrate.quad) of the definition."""
    from scipy.integrate import quad

    def d2(x):
        return float(lm.shape(x, T)[1]) ** 2

    wfun = (lambda x: 1.0) if weight is None else weight
    pts = [s_end * 2.0**-k for k in range(1, 12)] + [s_end * (1 - 2.0**-k) for k in range(2, 10)]
    kw = {"epsabs": 1e-300, "epsrel": 1e-13, "limit": 1000, "points": pts}
    f0 = quad(lambda x: wfun(x) * (math.sqrt(1 - rho * d2(x)) - 1), 0, s_end, **kw)[0]
    f1 = quad(lambda x: wfun(x) * -0.5 * d2(x) / math.sqrt(1 - rho * d2(x)), 0, s_end, **kw)[0]
    f2 = quad(lambda x: wfun(x) * -0.25 * d2(x) ** 2 / (1 - rho * d2(x)) ** 1.5, 0, s_end, **kw)[0]
    return np.array([f0, f1, f2])


@pytest.mark.parametrize(("shape", "tension"), [("clamped_free", 0.0), ("cubic", 0.0), ("tensioned", 0.05),
                                                ("tensioned", 13.66), ("tensioned", 300.0)])
def test_exact_shortening_against_adaptive_quadrature(shape, tension):
    rig = RigParams.from_params({"markers.arclengths": [0.252, 0.126, 0.03]})
    lm = LinkModel(rig, shape, axial_shortening="exact")
    co = lm.coeffs_exact(tension)
    dmax = float(lm.shape(L, tension)[1]) ** 2
    assert co.dphi2_max == pytest.approx(dmax, rel=1e-12)
    worst = 0.0
    for frac in (0.01, 0.2, 0.5, 0.9):
        rho = frac / dmax
        f, f1, f2 = lm.shortening(co, rho)
        ends = [L, *rig.marker_arclengths]
        refs = [_quad_shortening(lm, tension, se, rho) for se in ends]
        refs.append(_quad_shortening(lm, tension, L, rho, weight=lambda x: (L - x) / L))  # mean over s
        for k, ref in enumerate(refs):
            worst = max(worst, *(abs(v / r - 1) for v, r in zip((f[k], f1[k], f2[k]), ref, strict=True)))
        # the kinematics use the same f
        ab = math.sqrt(rho) * np.array([0.6, -0.8])
        assert lm.tip_position(co, ab)[2] == pytest.approx(lm.root_z + L + f[0], abs=1e-15)
        assert np.allclose(lm.marker_positions(co, ab)[:, 2], lm.root_z + np.asarray(ends[1:]) + f[1:-1],
                           atol=1e-15, rtol=0)
        assert lm.mean_position(co, ab)[2] == pytest.approx(lm.root_z + L / 2 + f[-1], abs=1e-15)
    print(f"max relative error of f, f', f'' vs scipy quad: {worst:.2e}")
    assert worst < 1e-10  # measured ~1e-13


def test_exact_hot_path_equals_kinematics_and_table():
    lm = LinkModel(RIG, "tensioned", axial_shortening="exact")
    rng = np.random.default_rng(21)
    for _ in range(5):
        T = rng.uniform(0.0, 60.0)
        rho = rng.uniform(0.0, 0.02)
        co = lm.coeffs(T)
        f, f1, f2 = lm.shortening(co, rho)
        u, c, c2, um, cm = lm.dyn_axial(T, rho)
        assert np.allclose([u, c, c2, um, cm], [f[0], -2 * f1[0], -4 * f2[0], f[-1], -2 * f1[-1]], rtol=1e-13, atol=0)
        # table (linear in T) against exact nodes at T: as accurate as the other tension coefficients
        ce = lm.coeffs_exact(T)
        fe = lm.shortening(ce, rho)[0]
        assert np.allclose(f, fe, rtol=2e-5, atol=0)
    # at ρ -> 0 the exact terms reduce to the tabulated second-order coefficients (same linear interpolation)
    for T in (0.0, 1.0, lm.hanging_tension, 200.0):
        co = lm.coeffs(T)
        u, c, c2, um, cm = lm.dyn_axial(T, 0.0)
        assert u == 0.0 and um == 0.0
        assert c == pytest.approx(co.c_tip, rel=1e-12) and cm == pytest.approx(co.c_mean, rel=1e-12)


@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
def test_exact_reduces_to_second_order_as_q_to_0(shape):
    """z_exact - z_eq5 = -⅛ q⁴ ∫0^s φ'⁴ + O(q⁶): the paper's eq. (5) is the second-order truncation."""
    from scipy.integrate import quad

    ex = LinkModel(RIG, shape, axial_shortening="exact")
    so = LinkModel(RIG, shape)
    T = ex.hanging_tension
    ce, cs = ex.coeffs_exact(T), so.coeffs_exact(T)
    m4 = [quad(lambda x: float(ex.shape(x, T)[1]) ** 4, 0, se, epsrel=1e-13, limit=500)[0]
          for se in (L, *RIG.marker_arclengths)]
    d = np.array([0.6, 0.8])
    prev = None
    for qL in (0.02, 0.01, 0.005):
        ab = qL * L * d
        q4 = (qL * L) ** 4
        dz = np.r_[ex.tip_position(ce, ab)[2] - so.tip_position(cs, ab)[2],
                   ex.marker_positions(ce, ab)[:, 2] - so.marker_positions(cs, ab)[:, 2]]
        # lateral coordinates are identical; the difference is fourth order
        assert np.array_equal(ex.tip_position(ce, ab)[:2], so.tip_position(cs, ab)[:2])
        assert np.allclose(dz / q4, -np.array(m4) / 8, rtol=20 * qL**2)
        if prev is not None:
            assert abs(prev / dz[0]) == pytest.approx(16.0, rel=0.01)  # halving q: /16
        prev = dz[0]
        # Jacobians differ at third order
        dH = ex.tip_jacobian(ce, ab) - so.tip_jacobian(cs, ab)
        assert np.abs(dH).max() < 2 * (qL * L) ** 3 * m4[0]


@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
def test_exact_link_jacobians_fd(shape):
    rig = RigParams.from_params({"markers.arclengths": [0.252, 0.126, 0.05]})
    lm = LinkModel(rig, shape, axial_shortening="exact")
    co = lm.coeffs(lm.hanging_tension)
    rng = np.random.default_rng(14)
    h = 1e-6
    for _ in range(6):
        ab = rng.normal(size=2) * 0.04
        ab *= min(1.0, 0.1 / np.hypot(*ab))  # q <= 0.1 m, q/L <= 0.4
        J = np.zeros((3, 2))
        Jm = np.zeros((lm.arclengths.size, 3, 2))
        Jr = np.zeros((3, 2))
        for j in range(2):
            e = np.zeros(2)
            e[j] = h
            J[:, j] = (lm.tip_position(co, ab + e) - lm.tip_position(co, ab - e)) / (2 * h)
            Jm[:, :, j] = (lm.marker_positions(co, ab + e) - lm.marker_positions(co, ab - e)) / (2 * h)
            Jr[:, j] = (lm.mean_position(co, ab + e) - lm.mean_position(co, ab - e)) / (2 * h)
        assert np.allclose(J, lm.tip_jacobian(co, ab), atol=1e-9, rtol=0)
        assert np.allclose(Jm, lm.marker_jacobian(co, ab), atol=1e-9, rtol=0)
        assert np.allclose(Jr, lm.mean_jacobian(co, ab), atol=1e-9, rtol=0)
        assert np.allclose(lm.marker_positions(co, ab)[0], lm.tip_position(co, ab), atol=1e-15)
        # second time derivative along ab(t) = ab + ȧb t + ½ äb t² (4th-order stencil)
        abd, abdd = rng.normal(size=2) * 0.3, rng.normal(size=2) * 2.0
        dt = 1e-3

        def tip_t(t, ab=ab, abd=abd, abdd=abdd):
            return lm.tip_position(co, ab + abd * t + 0.5 * abdd * t * t)

        acc = (-tip_t(2 * dt) + 16 * tip_t(dt) - 30 * tip_t(0) + 16 * tip_t(-dt) - tip_t(-2 * dt)) / (12 * dt * dt)
        ref = lm.tip_jacobian(co, ab) @ abdd + lm.tip_acceleration_bias(co, ab, abd)
        assert np.allclose(acc, ref, atol=1e-8, rtol=0)
        # polar forms (eqs. 43a-b, 45a-c) with the exact shortening
        q, al = math.hypot(*ab), math.atan2(ab[1], ab[0])
        tip = lambda q_, a_: lm.tip_position(co, [q_ * math.cos(a_), q_ * math.sin(a_)])  # noqa: E731
        assert np.allclose((tip(q + h, al) - tip(q - h, al)) / (2 * h), H_qe(lm, co, q, al), atol=1e-9)
        assert np.allclose((tip(q, al + h) - tip(q, al - h)) / (2 * h), H_alpha_e(lm, co, q, al), atol=1e-9)
        qd, ad, qdd, add = rng.normal(size=4) * 0.1
        f = lambda t, tip=tip, q=q, al=al, qd=qd, ad=ad, qdd=qdd, add=add: tip(  # noqa: E731
            q + qd * t + 0.5 * qdd * t * t, al + ad * t + 0.5 * add * t * t)
        acc = (-f(2 * dt) + 16 * f(dt) - 30 * f(0.0) + 16 * f(-dt) - f(-2 * dt)) / (12 * dt * dt)
        ref = K1(lm, co, q, al) * qdd + K2(lm, co, q, al) * add + K3(lm, co, q, al, qd, ad)
        assert np.allclose(acc, ref, atol=1e-8)


def test_exact_taut_string_is_the_chord():
    """Large kL: the tensioned shape is the straight chord; exact gives z = sqrt(L² - q²), eq. (5) L - q²/(2L)."""
    rig = RigParams.from_params({"link.flexural_rigidity": 1e-5})
    ex = LinkModel(rig, "tensioned", axial_shortening="exact")
    so = LinkModel(rig, "tensioned")
    T = 400.0  # kL ~ 1600
    for qL in (0.2, 0.4, 0.6):
        q = qL * L
        ze = ex.tip_position(ex.coeffs(T), [q, 0.0])[2] - ex.root_z
        zs = so.tip_position(so.coeffs(T), [q, 0.0])[2] - so.root_z
        assert ze == pytest.approx(math.sqrt(L * L - q * q), rel=2e-3)
        assert zs == pytest.approx(L - q * q / (2 * L), rel=2e-3)


def test_exact_rejects_overstretch_and_bad_names():
    lm = LinkModel(RIG, "clamped_free", axial_shortening="exact")
    co = lm.coeffs()
    qmax = 1.0 / math.sqrt(co.dphi2_max)  # = 1 / φ'(L)
    assert qmax == pytest.approx(L / 1.3765, rel=1e-3)
    ok, bad = [0.999 * qmax, 0.0], [1.0001 * qmax, 0.0]
    lm.tip_position(co, ok)
    for fn in (lm.tip_position, lm.tip_jacobian, lm.marker_positions, lm.marker_jacobian, lm.mean_position):
        with pytest.raises(ModelError, match="stretch"):
            fn(co, bad)
    with pytest.raises(ModelError):
        lm.dyn_axial(0.0, qmax**2)
    with pytest.raises(ModelError, match="stretch"):
        lm.kinematics(0.0, [1.5 * qmax, 0.0])
    with pytest.raises(ModelError):  # coefficients of a second-order model carry no exact nodes
        lm.tip_position(LinkModel(RIG, "clamped_free").coeffs(), [0.01, 0.0])
    with pytest.raises(ModelError):
        LinkModel(RIG, "clamped_free", axial_shortening="third_order")
    # rig parameter threads through; default is the paper's eq. (5)
    assert not LinkModel(RIG).axial_exact
    assert RIG.link_axial_shortening == "second_order"
    assert LinkModel(RigParams.from_params({"link.axial_shortening": "exact"})).axial_exact
    assert not LinkModel(RigParams.from_params({"link.axial_shortening": "exact"}),
                         axial_shortening="second_order").axial_exact
    from flexmanip_estimator.params import ParamError

    with pytest.raises(ParamError):
        RigParams.from_params({"link.axial_shortening": "exactly"})


@pytest.mark.parametrize("axial", ["exact", "second_order"])
@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
def test_kinematics_hot_path_equals_the_four_kinematic_functions(shape, axial):
    """LinkModel.kinematics (the state filter's marker model) = tip_position, tip_jacobian, marker_positions,
    marker_jacobian of coeffs(T), for any tension and bending (it reads the same tables once)."""
    lm = LinkModel(RIG, shape, axial_shortening=axial)
    rng = np.random.default_rng(5)
    for _ in range(6):
        T = rng.uniform(0.0, 80.0)
        ab = rng.normal(scale=0.03, size=2)
        co = lm.coeffs(T)
        Re, H, r, J = lm.kinematics(T, ab)
        np.testing.assert_allclose(Re, lm.tip_position(co, ab), rtol=0, atol=1e-15)
        np.testing.assert_allclose(H, lm.tip_jacobian(co, ab), rtol=0, atol=1e-14)
        np.testing.assert_allclose(r, lm.marker_positions(co, ab), rtol=0, atol=1e-15)
        np.testing.assert_allclose(J, lm.marker_jacobian(co, ab), rtol=0, atol=1e-14)
    if axial == "exact":  # the same feasibility rule: a bending beyond the link's length is refused
        with pytest.raises(ModelError):
            lm.kinematics(10.0, np.array([L, 0.0]))


def test_tensioned_series_matches_the_closed_form_where_both_hold():
    """The power series of the tensioned shape (κ <= 1, memoised powers) and its closed form (κ > 1)
    meet at κ = 1: evaluated on both sides of the switch they agree to rounding."""
    from flexmanip_estimator.model.link import _tensioned_g

    x = np.linspace(0.0, 1.0, 101)
    below = _tensioned_g(x, 1.0)
    above = _tensioned_g(x, 1.0 + 1e-9)
    for a, b in zip(below, above, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9)
