"""Input wrench (estimation/wrench.py): F_b = R_s F_s, M_b = R_s M_s + r × F_b; tare."""

import math

import numpy as np

from flexmanip_estimator.estimation.wrench import WrenchMap


def test_rotated_offset_sensor_hand_computed():
    s = math.sqrt(0.5)
    wm = WrenchMap(np.array([0.01, 0.02, -0.085]), np.array([s, 0.0, 0.0, s]))  # +90° about x
    tau = wm.tau(np.array([1.0, 2.0, 3.0]), np.array([0.1, 0.2, 0.3]))
    # R_s: x->x, y->z, z->-y.  F_b = (1, -3, 2); R_s M_s = (0.1, -0.3, 0.2)
    # r x F_b = (0.02*2 - (-0.085)(-3), (-0.085)(1) - 0.01*2, 0.01*(-3) - 0.02*1) = (-0.215, -0.105, -0.05)
    np.testing.assert_allclose(tau, [1.0, -3.0, 2.0, -0.115, -0.405, 0.15], atol=1e-14)


def test_identity_mount_is_a_shift_only():
    wm = WrenchMap(np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
    np.testing.assert_allclose(wm.tau(np.array([1.0, 2, 3]), np.array([4.0, 5, 6])), [1, 2, 3, 4, 5, 6])


def test_tare_removes_constant_bias():
    wm = WrenchMap(np.array([0.0, 0.0, -0.085]), np.array([0.0, 0.0, 0.38268343, 0.92387953]))
    bias_f, bias_m = np.array([0.7, -1.3, 2.1]), np.array([0.05, -0.02, 0.01])
    wm.tare(0.5)
    assert wm.tare_state == "armed"
    t = 0
    done = False
    while not done:
        done = wm.accumulate(t, bias_f, bias_m)
        t += 1_000_000
    assert wm.tare_state == "done" and wm.tare_samples == 500
    np.testing.assert_array_equal(wm.bias, np.concatenate((bias_f, bias_m)))  # exact
    f, m = np.array([3.0, 1.0, -9.0]), np.array([0.1, 0.2, -0.3])
    ref = WrenchMap(np.array([0.0, 0.0, -0.085]), np.array([0.0, 0.0, 0.38268343, 0.92387953]))
    np.testing.assert_allclose(wm.tau(f + bias_f, m + bias_m), ref.tau(f, m), atol=1e-14)
