"""The simulator's hand: its yaw spring acts on the body's continuous yaw (no torque step at ±180°)."""

from __future__ import annotations

import math

import numpy as np
from scipy.spatial.transform import Rotation

from flexmanip_estimator.sim.scenarios import ContinuousYaw, HandScenario


def test_continuous_yaw_follows_turns_through_the_wrap() -> None:
    # 2.5 turns about world z in 0.05 rad steps, on a body tilted 20 deg (yaw read from R10, R00)
    tilt = Rotation.from_euler("x", 20, degrees=True)
    unwrap = ContinuousYaw()
    angles = np.arange(0.0, 5.0 * math.pi, 0.05) - 0.3
    got = np.array([unwrap((Rotation.from_euler("z", a) * tilt).as_matrix()) for a in angles])
    assert np.allclose(got, angles, atol=1e-12)
    # inside +-180 deg it is atan2 itself, so a recording that never wraps is simulated exactly as before
    back = ContinuousYaw()
    for a in np.linspace(-3.1, 3.1, 50):
        R = Rotation.from_euler("z", a).as_matrix()
        assert back(R) == math.atan2(R[1, 0], R[0, 0])


def test_hand_torque_has_no_step_where_the_yaw_wraps() -> None:
    scen = HandScenario("vigorous", 5.0, hands_off=0.0, ramp=0.1, seed=3)
    k = scen.spec.yaw_stiffness
    unwrap = ContinuousYaw()
    ff, zero = np.zeros(6), np.zeros(3)
    tz = []
    for a in np.linspace(3.0, 3.3, 31):           # through +180 deg in 0.01 rad steps
        R = Rotation.from_euler("z", a).as_matrix()
        tz.append(scen.hand(1.0, ff, (zero, R, zero), unwrap(R))[1][2])
    steps = np.abs(np.diff(tz))
    assert steps.max() < 1.01 * k * 0.01          # the atan2 spring stepped by 2 pi k here
    assert math.isclose(tz[-1], -k * 3.3, rel_tol=1e-12)


def test_hand_is_zero_before_the_envelope() -> None:
    scen = HandScenario("gentle", 5.0, hands_off=1.0, ramp=0.5, seed=1)
    R = np.eye(3)
    F, T = scen.hand(0.0, np.ones(6), (np.ones(3), R, np.ones(3)), 1.0)
    assert not F.any() and not T.any()
