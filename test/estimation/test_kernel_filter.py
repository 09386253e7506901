"""The compiled state filter (estimation/kernel/filter.py, fusion.py): its Jacobians, its rotations, its memory.

Numerics the estimator's behaviour tests cannot see: the pose and marker measurement Jacobians and the
velocity constraint against finite differences of the kernel's own models; Rodrigues and its inverse;
no allocation per message (numba's NRT statistics unchanged over 1000 kernel calls); compilation is
off after import (a call with other types raises instead of compiling on the hot path).
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.kernel_state import moving_mean
from helpers.synthetic_rig import rig_params
from scipy.spatial.transform import Rotation

from flexmanip_estimator.estimation.config import EstimatorConfig
from flexmanip_estimator.estimation.kernel import layout as L
from flexmanip_estimator.estimation.kernel.api import FilterKernel, KernelSettings
from flexmanip_estimator.estimation.kernel.filter import marker_model, pose_model, retract, step_mean
from flexmanip_estimator.estimation.kernel.jit import DISABLED
from flexmanip_estimator.estimation.kernel.model import velocity
from flexmanip_estimator.estimation.kernel.so3 import so3_exp, so3_log
from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.rig import RigParams

T = 13.0  # N, a link tension near the rig's hanging weight


def _kernel(shape="tensioned", axial="exact"):
    rig = RigParams.from_params(rig_params(**{"link.mode_shape": shape, "link.axial_shortening": axial}))
    k = FilterKernel(ContactModel(rig), rig, KernelSettings.of(EstimatorConfig()))
    k.I[L.I_PC_FREE] = 1  # P_C is a state: its columns of the Jacobians are exercised
    return rig, k


def _mean(rig) -> np.ndarray:
    return moving_mean(rig.contact_point)


def _pose(k, X):
    pred, Hm = np.zeros(3), np.zeros((6, 13))
    assert pose_model(k.M, k.S, T, X, 0, pred, Hm)
    return pred, Hm


def _markers(k, X):
    h, Hs = np.zeros((k.n, 3)), np.zeros((3 * k.n, 13))
    assert marker_model(k.M, k.S, T, X, 0, h, Hs)
    return h, Hs


@pytest.mark.parametrize("shape,axial", [("tensioned", "exact"), ("clamped_free", "second_order"), ("cubic", "exact")])
def test_measurement_jacobians_match_finite_differences(shape, axial):
    """∂(R_o, rotation)/∂x and ∂p_i/∂x of the error state (δθ, δa, δb, δω, δȧ, δḃ, δP_C) by central differences."""
    rig, k = _kernel(shape, axial)
    X = _mean(rig)
    _, Hp = _pose(k, X)
    _, Hm = _markers(k, X)
    eps = 1e-7
    R0 = X[L.M_R:L.M_R + 9].reshape(3, 3)
    for j in range(L.NX):
        dx = np.zeros(L.NX)
        dx[j] = eps
        Xp, Xm = X.copy(), X.copy()
        assert retract(k.M, k.S, T, Xp, 0, dx)
        assert retract(k.M, k.S, T, Xm, 0, -dx)
        np.testing.assert_allclose((_pose(k, Xp)[0] - _pose(k, Xm)[0]) / (2 * eps), Hp[:3, j], atol=1e-6)
        rp = so3_log(tuple((R0.T @ Xp[L.M_R:L.M_R + 9].reshape(3, 3)).ravel()))
        rm = so3_log(tuple((R0.T @ Xm[L.M_R:L.M_R + 9].reshape(3, 3)).ravel()))
        np.testing.assert_allclose((np.array(rp) - np.array(rm)) / (2 * eps), Hp[3:, j], atol=1e-6)
        dm = (_markers(k, Xp)[0] - _markers(k, Xm)[0]).ravel() / (2 * eps)
        np.testing.assert_allclose(dm, Hm[:, j], atol=1e-6)


def test_markers_follow_the_bent_link_not_the_contact_point():
    """The marker model is eq. (8) relative to the pinned tip: a straight link puts marker i at P_C − R (L − s_i) e_z;
    bending moves the markers off that line by φ(s_i) (a, b) and leaves the tip marker at P_C."""
    rig, k = _kernel()
    X = _mean(rig)
    X[L.M_AB:L.M_AB + 2] = 0.0
    R = X[L.M_R:L.M_R + 9].reshape(3, 3)
    h0, _ = _markers(k, X)
    s = np.asarray(rig.marker_arclengths)
    np.testing.assert_allclose(h0, rig.contact_point - (rig.link_length - s)[:, None] * R[:, 2], atol=1e-12)
    X[L.M_AB:L.M_AB + 2] = (0.03, -0.02)
    h1, _ = _markers(k, X)
    off = np.linalg.norm(h1 - h0, axis=1)
    tip = int(np.argmax(s))
    assert off[tip] < 1e-12 < off.min(initial=1.0, where=np.arange(s.size) != tip)


def test_velocity_constraint_is_the_derivative_of_the_pinned_pose():
    """V_o = R_e × ω − H (ȧ, ḃ) is Rᵀ d/dt R_o along the motion, R_o = P_C − R R_e (eq. 11 held at zero)."""
    rig, k = _kernel()
    X = _mean(rig)
    h = 1e-6
    mu = np.zeros(8)
    Xp, Xm = X.copy(), X.copy()
    step_mean(Xp, 0, mu, 0, h)
    step_mean(Xm, 0, mu, 0, -h)
    V = np.zeros(3)
    ok, _ = velocity(k.M, T, X[L.M_AB], X[L.M_AB + 1], *X[L.M_W:L.M_W + 3], *X[L.M_ABD:L.M_ABD + 2], V)
    assert ok
    R = X[L.M_R:L.M_R + 9].reshape(3, 3)
    np.testing.assert_allclose(R.T @ (_pose(k, Xp)[0] - _pose(k, Xm)[0]) / (2 * h), V, atol=1e-7)


def test_so3_exp_log_roundtrip_and_scipy():
    rng = np.random.default_rng(3)
    vs = [v / np.linalg.norm(v) * u for v, u in zip(rng.normal(0, 1.0, (20, 3)), rng.uniform(0, 3.1, 20), strict=True)]
    for v in [*vs, np.zeros(3), np.array([1e-9, 0, 0]), np.array([0, 3.1, 0]), np.array([0, 0, np.pi - 1e-7])]:
        R = np.array(so3_exp(*v)).reshape(3, 3)
        np.testing.assert_allclose(R, Rotation.from_rotvec(v).as_matrix(), atol=1e-12)
        tol = 1e-6 if np.linalg.norm(v) > 3.1 else 1e-8  # near π the axis comes from R's symmetric part
        np.testing.assert_allclose(np.array(so3_log(tuple(R.ravel()))), v, atol=tol)


def _rest(rig):
    """Body position and markers of the rig hanging at rest."""
    cm = ContactModel(rig)
    co = cm.link.coeffs(cm.link.hanging_tension)
    pc = np.asarray(rig.contact_point)
    Re = cm.link.tip_position(co, np.zeros(2))
    return pc - Re, np.ascontiguousarray(pc + cm.link.marker_positions(co, np.zeros(2)) - Re)


def _feed(k, n_msgs: int, t0: int, pos, P0) -> int:
    """n_msgs rounds of pose + markers + 4 wrenches of the rig at rest; returns the last stamp."""
    rng = np.random.default_rng(0)
    t = t0
    for _ in range(n_msgs):
        p = pos + rng.normal(0, 2e-4, 3)
        k.pose(t, p[0], p[1], p[2], 0.0, 0.0, 0.0, 1.0, 1.0)
        k.markers(t, P0 + rng.normal(0, 2e-4, P0.shape), True)
        for _ in range(4):
            t += 1_000_000
            k.wrench(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    return t


@pytest.mark.skipif(DISABLED, reason="NUMBA_DISABLE_JIT: no NRT")
def test_no_allocation_per_message():
    """Nothing is allocated inside the kernels: over 1000 rounds of kernel calls (pose, markers, 4 wrenches)
    numba's NRT statistics count exactly one meminfo per array argument, the wrapper numba makes when it
    takes an array from Python (freed at return), and nothing else."""
    from numba.core.runtime import _nrt_python, rtsys

    rig = RigParams.from_params(rig_params())
    k = FilterKernel(ContactModel(rig), rig, KernelSettings.of(EstimatorConfig()))
    pos, P0 = _rest(rig)
    t = _feed(k, 200, 1_700_000_000_000_000_000, pos, P0)  # warmed up, estimating
    assert k.wrench(t + 1_000_000, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0) == L.R_OK
    _nrt_python.memsys_enable_stats()  # off by default (NUMBA_NRT_STATS)
    before = rtsys.get_allocation_stats()
    _feed(k, 1000, t + 2_000_000, pos, P0)
    after = rtsys.get_allocation_stats()
    arrays = 4  # per call (the packed model and state, layout.py); the markers call passes the points too
    per_round = 6 * arrays + 1
    assert after.alloc - before.alloc == 1000 * per_round, (before, after)
    assert after.mi_alloc - before.mi_alloc == 1000 * per_round
    assert after.alloc - after.free == before.alloc - before.free  # and freed


@pytest.mark.skipif(DISABLED, reason="NUMBA_DISABLE_JIT: nothing is compiled")
def test_compilation_is_off_after_import():
    """A call with other argument types raises instead of compiling a new specialisation on the hot path."""
    rig = RigParams.from_params(rig_params())
    k = FilterKernel(ContactModel(rig), rig, KernelSettings.of(EstimatorConfig()))
    with pytest.raises(TypeError):
        k.markers(1, np.zeros((k.n, 3), dtype=np.float32), True)
    X = np.zeros(L.M_SIZE, dtype=np.float32)
    with pytest.raises(TypeError):
        step_mean(X, 0, np.zeros(8), 0, 1e-3)


def test_covariance_follows_the_anchor_when_no_correction_comes_for_seconds():
    """With no mocap for longer than the acceleration table (8192 F/T samples), the anchor moves to the head
    and the covariance is propagated with it (issue 20: it used to stay at the last correction's)."""
    rig = RigParams.from_params(rig_params())
    k = FilterKernel(ContactModel(rig), rig, KernelSettings.of(EstimatorConfig()))
    pos, P0 = _rest(rig)
    t = _feed(k, 200, 1_700_000_000_000_000_000, pos, P0)
    for _ in range(50):  # the last mocap samples are applied at t − lag
        t += 1_000_000
        k.wrench(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    sig0 = k.sigma(L.AB, L.AB + 2)
    P_last = k.covariance()
    for _ in range(L.ACC_KEEP + 1):
        t += 1_000_000
        k.wrench(t, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        if not np.array_equal(k.covariance(), P_last):
            break
    assert k.I[L.I_T_ANCHOR] == t  # moved to the head
    sig1 = k.sigma(L.AB, L.AB + 2)
    assert sig1 > 10 * sig0  # 8 s of white accelerations, not the last correction's σ
    np.testing.assert_allclose(k.covariance(), k.covariance().T, atol=0)
