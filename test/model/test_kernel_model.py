"""The numba model kernels (estimation.kernel.model): physics and consistency, all 6 configurations.

λ against the full 11 × 11 system of eqs. (19)-(20) built from ContactModel.matrices(), the tensioned
fixed point, the velocity constraint (eq. 11 differentiated), the Jacobians of eqs. (8), (43a) by
finite differences, the reach of the exact shortening, status codes, and the fixed signatures.
"""

import math

import numba
import numpy as np
import pytest

from flexmanip_estimator.estimation.kernel import model as km
from flexmanip_estimator.estimation.kernel.jit import DISABLED
from flexmanip_estimator.estimation.kernel.model_data import MODEL_T, model_arrays
from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.model.rotations import so3_exp
from flexmanip_estimator.rig import RigParams

# asymmetric rig: full inertia, CoM offset, tilted gravity, link weight, three markers
RIG = RigParams.from_params({
    "body.inertia": [0.0041, 0.0003, -0.0002, 0.0003, 0.0061, 0.0004, -0.0002, 0.0004, 0.0068],
    "body.first_moment": [0.004, -0.003, 0.006],
    "link.mass": 0.03,
    "gravity": [0.3, -0.2, -9.8],
    "markers.arclengths": [0.252, 0.126, 0.06],
})
CONFIGS = [(s, a) for s in ("clamped_free", "cubic", "tensioned") for a in ("second_order", "exact")]
_MODELS: dict = {}


def _model(shape, axial):
    if (shape, axial) not in _MODELS:
        _MODELS[shape, axial] = ContactModel(RIG, mode_shape=shape, axial_shortening=axial)
    return _MODELS[shape, axial]


def _state(rng, qmax=0.08):
    R = so3_exp(rng.normal(size=3) * 0.5)
    ab = rng.normal(size=2) * 0.04
    ab *= min(1.0, qmax / np.hypot(*ab))
    return (np.ascontiguousarray(R.ravel()), rng.normal(size=3) * 0.2, rng.normal(size=3), ab,
            rng.normal(size=2) * 0.2, np.r_[rng.normal(size=3) * 2, rng.normal(size=3) * 0.1])


def _solve(cm, x, tension=None):
    lam, lamb, md = np.empty(3), np.empty(3), np.empty(8)
    st, cond, T = km.solve(model_arrays(cm), *x, 0.0 if tension is None else tension, tension is not None,
                           lam, lamb, md)
    return st, cond, T, lam, lamb, md


@pytest.mark.parametrize(("shape", "axial"), CONFIGS)
def test_lambda_is_the_solution_of_the_full_system(shape, axial):
    """λ, μ̇ of the Schur-complement kernel = least squares of [[M, F], [A, 0]] (μ̇, λ) = ([τ; 0] - N, -B)."""
    cm = _model(shape, axial)
    rng = np.random.default_rng(11)
    worst_l = worst_md = 0.0
    for _ in range(40):
        x = _state(rng)
        T = float(rng.uniform(0.0, 60.0))
        st, cond, Tout, lam, lamb, md = _solve(cm, x, T)
        assert st == km.OK and 1.0 <= cond < 1e6
        r9, V, w, ab, abd, tau = x
        R = r9.reshape(3, 3)
        Mm, N, F, A, B = cm.matrices(R, V, w, ab, abd, tension=T)
        K = np.zeros((11, 11))
        K[:8, :8], K[:8, 8:], K[8:, :8] = Mm, F, A
        sol = np.linalg.lstsq(K, np.r_[np.r_[tau, 0.0, 0.0] - N, -B], rcond=None)[0]
        worst_l = max(worst_l, np.abs(lam - sol[8:]).max())
        worst_md = max(worst_md, np.abs(md - sol[:8]).max() / max(1.0, np.abs(sol[:8]).max()))
        assert np.allclose(lamb, R.T @ lam, atol=1e-12, rtol=0)
        assert Tout == max(0.0, -lamb[2])
    assert worst_l < 1e-9  # N
    assert worst_md < 1e-9


@pytest.mark.parametrize("axial", ["second_order", "exact"])
def test_tensioned_fixed_point(axial):
    """Without a tension the tensioned shape solves T = max(0, -λ_b,z(T)) (secant steps from the hanging weight)."""
    cm = _model("tensioned", axial)
    rng = np.random.default_rng(12)
    res = []
    for _ in range(60):
        x = _state(rng)
        st, _, T, lam, _, _ = _solve(cm, x)
        assert st == km.OK
        st2, _, T2, lam2, _, _ = _solve(cm, x, T)  # a solve at the fixed point returns it
        assert st2 == km.OK
        res.append(abs(T2 - T))
        assert np.abs(lam2 - lam).max() < 1e-3
    res = np.array(res)
    assert res.max() < 1e-3  # N (nearly slack links converge slowest)
    assert np.median(res) < 1e-8


@pytest.mark.parametrize(("shape", "axial"), CONFIGS)
def test_fixed_shapes_ignore_the_tension(shape, axial):
    cm = _model(shape, axial)
    x = _state(np.random.default_rng(13))
    st, _, _, lam, _, md = _solve(cm, x)
    st2, _, _, lam2, _, md2 = _solve(cm, x, 37.0)
    assert st == st2 == km.OK
    if shape == "tensioned":
        assert np.abs(lam - lam2).max() > 1e-6
    else:
        assert np.array_equal(lam, lam2) and np.array_equal(md, md2)


@pytest.mark.parametrize(("shape", "axial"), CONFIGS)
def test_velocity_satisfies_the_differentiated_constraint(shape, axial):
    """V_o of velocity() makes Ω̇ = R (V_o + ω × R_e + H (ȧ, ḃ)) vanish with R_e, H of kinematics()."""
    cm = _model(shape, axial)
    M = model_arrays(cm)
    n = cm.link.arclengths.size
    Re, H, r, J, V = np.empty(3), np.empty((3, 2)), np.empty((n, 3)), np.empty((n, 3, 2)), np.empty(3)
    rng = np.random.default_rng(14)
    for _ in range(20):
        _, _, w, ab, abd, _ = _state(rng)
        T = float(rng.uniform(0.0, 60.0))
        ok, ez = km.velocity(M, T, ab[0], ab[1], w[0], w[1], w[2], abd[0], abd[1], V)
        assert ok and km.kinematics(M, T, ab[0], ab[1], Re, H, r, J)
        assert ez == pytest.approx(Re[2], abs=1e-15)
        assert np.abs(V + np.cross(w, Re) + H @ abd).max() < 1e-14
        ok, ez2, c = km.tip_z_c(M, T, ab[0], ab[1])
        assert ok and ez2 == ez and H[2, 0] == pytest.approx(-c * ab[0], rel=1e-14)


@pytest.mark.parametrize(("shape", "axial"), CONFIGS)
def test_kinematics_jacobians_by_finite_differences(shape, axial):
    """H = ∂R_e/∂(a, b) (eqs. 8, 43a) and ∂p(s_i)/∂(a, b) against central differences."""
    cm = _model(shape, axial)
    M = model_arrays(cm)
    n = cm.link.arclengths.size

    def kin(a, b):
        out = np.empty(3), np.empty((3, 2)), np.empty((n, 3)), np.empty((n, 3, 2))
        assert km.kinematics(M, 20.0, a, b, *out)
        return out

    h = 1e-6
    for a, b in ((0.03, -0.05), (0.0, 0.07), (1e-4, 2e-4)):
        _, H, _, J = kin(a, b)
        for k, (da, db) in enumerate(((h, 0.0), (0.0, h))):
            p, m = kin(a + da, b + db), kin(a - da, b - db)
            assert np.abs((p[0] - m[0]) / (2 * h) - H[:, k]).max() < 1e-8
            assert np.abs((p[2] - m[2]) / (2 * h) - J[:, :, k]).max() < 1e-8


@pytest.mark.parametrize("shape", ["clamped_free", "cubic", "tensioned"])
def test_reach_of_the_exact_shortening(shape):
    """ρ max φ'² >= 1 is refused by every exact-shortening kernel; clamp_ab brings (a, b) back inside."""
    cm = _model(shape, "exact")
    M = model_arrays(cm)
    T = 15.0
    qreach = 1.0 / math.sqrt(km.dphi2_max(M, T))
    out5 = np.empty(5)
    n = cm.link.arclengths.size
    kin = np.empty(3), np.empty((3, 2)), np.empty((n, 3)), np.empty((n, 3, 2))
    inside, outside = 0.999 * qreach, 1.001 * qreach
    assert km.dyn_axial(M, T, inside**2, out5) and not km.dyn_axial(M, T, outside**2, out5)
    assert km.tip_z_c(M, T, inside, 0.0)[0] and not km.tip_z_c(M, T, 0.0, outside)[0]
    assert km.kinematics(M, T, inside, 0.0, *kin) and not km.kinematics(M, T, outside, 0.0, *kin)
    x = list(_state(np.random.default_rng(15)))
    x[3] = np.array([0.0, outside])
    st, _, Tfail, *_ = _solve(cm, x, T)
    assert st == km.BEYOND_REACH and Tfail == T
    x[3] = np.array([inside, 0.0])
    assert _solve(cm, x, T)[0] == km.OK
    # clamp: within 0.9 L and 0.95 of the reach, direction kept; inside points untouched
    a, b = km.clamp_ab(M, T, 3.0 * qreach, -4.0 * qreach)
    q = math.hypot(a, b)
    assert q == pytest.approx(min(0.9 * cm.link.length, 0.95 * qreach), rel=1e-12)
    assert a / b == pytest.approx(-0.75, rel=1e-12)
    assert km.clamp_ab(M, T, 0.01, 0.02) == (0.01, 0.02)


@pytest.mark.parametrize(("shape", "axial"), CONFIGS)
def test_status_codes(shape, axial):
    cm = _model(shape, axial)
    x0 = _state(np.random.default_rng(16))
    for k in range(6):  # a NaN or an inf in any input
        for bad in (math.nan, math.inf):
            x = [v.copy() for v in x0]
            x[k][0] = bad
            assert _solve(cm, x)[0] == km.NONFINITE_INPUT
    for T in (math.nan, math.inf, -math.inf):
        assert _solve(cm, x0, T)[0] == km.NONFINITE_INPUT
    for k, big in ((1, 1e200), (2, 1e200), (4, 1e160)):  # V_o, ω: the momenta overflow; ȧ² + ḃ² overflows
        x = [v.copy() for v in x0]
        x[k][:] = big
        assert _solve(cm, x)[0] == km.NONFINITE_RESULT


@pytest.mark.skipif(DISABLED, reason="NUMBA_DISABLE_JIT: nothing is compiled")
def test_other_types_raise_instead_of_compiling():
    M = model_arrays(_model("tensioned", "exact"))
    with pytest.raises(TypeError):
        km.dyn_axial(M, 1.0, 1e-3, np.empty(5, dtype=np.float32))
    x = _state(np.random.default_rng(17))
    with pytest.raises(TypeError):  # float32 outputs
        km.solve(M, *x, 0.0, False, np.empty(3, np.float32), np.empty(3, np.float32), np.empty(8, np.float32))
    with pytest.raises(TypeError):  # not C-contiguous
        km.solve(M, np.empty(18)[::2], *x[1:], 0.0, False, np.empty(3), np.empty(3), np.empty(8))
    with pytest.raises(TypeError):  # a float32 table
        km.dyn_coeffs((M[0].astype(np.float32), *M[1:]), 1.0)


def test_kernels_compose_in_compiled_code():
    """The lead's kernels call these with M passed through: a compiled caller gets the same numbers."""
    assert numba.typeof(model_arrays(_model("cubic", "exact"))) == MODEL_T

    @numba.njit
    def caller(M, x, lam, lamb, md, V):
        ok, ez = km.velocity(M, 0.0, x[15], x[16], x[12], x[13], x[14], x[17], x[18], V)
        st, cond, _ = km.solve(M, x[0:9], V, x[12:15], x[15:17], x[17:19], x[19:25], 0.0, False, lam, lamb, md)
        return ok, ez, st, cond

    cm = _model("tensioned", "exact")
    M = model_arrays(cm)
    r9, _, w, ab, abd, tau = _state(np.random.default_rng(18))
    x = np.concatenate((r9, np.zeros(3), w, ab, abd, tau))
    lam, lamb, md, V = np.empty(3), np.empty(3), np.empty(8), np.empty(3)
    ok, ez, st, cond = caller(M, x, lam, lamb, md, V)
    V2 = np.empty(3)
    assert ok and km.velocity(M, 0.0, *ab, *w, *abd, V2) == (True, ez) and np.array_equal(V, V2)
    st2, cond2, _, lam2, _, md2 = _solve(cm, (r9, V2, w, ab, abd, tau))
    assert st == st2 == km.OK and cond == cond2 and np.array_equal(lam, lam2) and np.array_equal(md, md2)
