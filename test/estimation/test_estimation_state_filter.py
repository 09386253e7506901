"""The constrained-state filter's internals (estimation/state_filter.py; issue 12): measurement Jacobians and
the velocity constraint against finite differences, the SO(3) exp/log pair. What the estimator makes of it,
through the public API, is test_estimation_accuracy.py.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.synthetic_rig import rig_params

from flexmanip_estimator.estimation.state_filter import NX, ConstrainedStateFilter, State, so3_exp, so3_log
from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.rig import RigParams


def _filter(shape="tensioned", axial="exact"):
    rig = RigParams.from_params(rig_params(**{"link.mode_shape": shape, "link.axial_shortening": axial}))
    f = ConstrainedStateFilter(ContactModel(rig))
    f.pc_free = True
    return rig, f


def _state(rig):
    R = so3_exp(np.array([0.2, -0.15, 0.4]))
    return State(R, np.array([0.03, -0.02]), np.array([0.4, -0.3, 0.2]), np.array([0.05, 0.02]),
                 np.array(rig.contact_point, dtype=float))


@pytest.mark.parametrize("shape,axial", [("tensioned", "exact"), ("clamped_free", "second_order")])
def test_measurement_jacobians_match_finite_differences(shape, axial):
    rig, f = _filter(shape, axial)
    s = _state(rig)
    T = 13.0
    _, Hp = f.pose_model(s, T)
    _, Hm = f.marker_model(s, T)
    eps = 1e-7
    for k in range(NX):
        dx = np.zeros(NX)
        dx[k] = eps
        sp, sm = f.retract(s, dx, T), f.retract(s, -dx, T)
        pp, pm = f.pose_model(sp, T)[0], f.pose_model(sm, T)[0]
        np.testing.assert_allclose((pp - pm) / (2 * eps), Hp[:3, k], atol=1e-6)
        rot = (so3_log(s.R.T @ sp.R) - so3_log(s.R.T @ sm.R)) / (2 * eps)
        np.testing.assert_allclose(rot, Hp[3:, k], atol=1e-6)
        mp, mm = f.marker_model(sp, T)[0], f.marker_model(sm, T)[0]
        np.testing.assert_allclose((mp - mm) / (2 * eps), Hm[:, :, k], atol=1e-6)


def test_velocity_constraint_is_the_derivative_of_the_pinned_pose():
    """V_o = R_e × ω − H (ȧ, ḃ) is Rᵀ d/dt R_o along the motion, R_o = P_C − R R_e (eq. 11 held at zero)."""
    rig, f = _filter()
    s = _state(rig)
    T = 13.0
    h = 1e-6
    mu = np.zeros(8)
    sp, sm = f.step_mean(s, mu, h), f.step_mean(s, mu, -h)
    Ro = [f.pose_model(x, T)[0] for x in (sp, sm)]
    np.testing.assert_allclose(s.R.T @ (Ro[0] - Ro[1]) / (2 * h), f.velocity(s, T), atol=1e-7)


def test_so3_exp_log_roundtrip():
    rng = np.random.default_rng(3)
    vs = [v / np.linalg.norm(v) * u for v, u in zip(rng.normal(0, 1.0, (20, 3)), rng.uniform(0, 3.1, 20), strict=True)]
    for v in [*vs, np.zeros(3), np.array([1e-9, 0, 0]), np.array([0, 3.1, 0])]:
        R = so3_exp(v)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(so3_log(R), v, atol=1e-8)
