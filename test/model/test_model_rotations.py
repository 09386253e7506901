"""Rotations: Euler Z-Y-X (eq. 21a corrected), J_d (eq. 21b), quaternions."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexmanip_estimator.model import ModelError
from flexmanip_estimator.model.rotations import (
    J_c,
    J_d,
    euler_zyx_to_matrix,
    matrix_to_euler_zyx,
    matrix_to_quat,
    quat_to_matrix,
    skew,
    so3_exp,
)


def _paper_Jc_corrected(t):
    c1, s1, c2, s2, c3, s3 = (math.cos(t[0]), math.sin(t[0]), math.cos(t[1]), math.sin(t[1]),
                              math.cos(t[2]), math.sin(t[2]))
    # eq. (21a) with the typos fixed: cψ -> cθ3, cφ sθ -> cθ1 sθ2
    return np.array([
        [c2 * c3, c2 * s3, -s2],
        [s1 * s2 * c3 - c1 * s3, s1 * s2 * s3 + c1 * c3, s1 * c2],
        [c1 * s2 * c3 + s1 * s3, c1 * s2 * s3 - s1 * c3, c1 * c2],
    ])


def test_euler_matches_scipy_and_paper():
    rng = np.random.default_rng(1)
    for _ in range(20):
        t = rng.uniform([-3, -1.5, -3], [3, 1.5, 3])
        R = euler_zyx_to_matrix(t)
        ref = Rotation.from_euler("ZYX", [t[2], t[1], t[0]]).as_matrix()
        assert np.allclose(R, ref, atol=1e-14)
        assert np.allclose(J_c(t), _paper_Jc_corrected(t), atol=1e-14)
        assert np.allclose(matrix_to_euler_zyx(R), t, atol=1e-12)


def test_euler_gimbal_lock_roundtrip():
    for pitch in (math.pi / 2, -math.pi / 2):
        R = euler_zyx_to_matrix([0.3, pitch, -0.4])
        assert np.allclose(euler_zyx_to_matrix(matrix_to_euler_zyx(R)), R, atol=1e-12)


def test_J_d_is_body_angular_velocity():
    rng = np.random.default_rng(2)
    h = 1e-6
    for _ in range(10):
        t = rng.uniform(-1.2, 1.2, 3)
        td = rng.normal(size=3)
        Rp, Rm, R = euler_zyx_to_matrix(t + h * td), euler_zyx_to_matrix(t - h * td), euler_zyx_to_matrix(t)
        Om = R.T @ (Rp - Rm) / (2 * h)  # = S(ω)
        w = np.array([Om[2, 1], Om[0, 2], Om[1, 0]])
        assert np.allclose(w, J_d(t) @ td, atol=1e-8)


def test_quaternions_and_skew():
    rng = np.random.default_rng(3)
    for _ in range(10):
        q = rng.normal(size=4)
        q /= np.linalg.norm(q)
        R = quat_to_matrix(q)
        q2 = matrix_to_quat(R)
        assert q2[3] >= 0
        assert np.allclose(quat_to_matrix(q2), R, atol=1e-14)
        v, x = rng.normal(size=3), rng.normal(size=3)
        assert np.allclose(skew(v) @ x, np.cross(v, x))
        assert np.allclose(so3_exp(v), Rotation.from_rotvec(v).as_matrix(), atol=1e-14)
    assert np.allclose(so3_exp([1e-9, 0, 0]), np.eye(3), atol=1e-8)
    with pytest.raises(ModelError):
        quat_to_matrix([0, 0, 0, 0])
    with pytest.raises(ModelError):
        quat_to_matrix([np.nan, 0, 0, 1])
