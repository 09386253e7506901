"""Rotations: skew matrices, quaternions (x, y, z, w) and the paper's Z-Y-X Euler angles.

The Euler angles θ = (roll θ1, pitch θ2, yaw θ3) with ``R(θ) = Rz(θ3) Ry(θ2) Rx(θ1)`` (body -> world)
exist for the paper's equations (21a, 21b) and for tests only: they are singular at pitch ±90° and
nothing in the hot path uses them. ``J_c = Rᵀ`` is the corrected eq. (21a) (the printed matrix has
the typos ``cψ`` and ``cφ sθ``).
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from flexmanip_estimator.model.errors import ModelError


def skew(v: ArrayLike) -> np.ndarray:
    """Skew-symmetric matrix S(v) (3, 3) with ``S(v) @ x == cross(v, x)``; v (3,) in any unit."""
    x, y, z = np.asarray(v, dtype=float).reshape(3)
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def quat_to_matrix(q_xyzw: ArrayLike) -> np.ndarray:
    """Unit quaternion (4,) (x, y, z, w), body -> world, to the rotation matrix R (3, 3).

    The quaternion is normalised; a zero or non-finite quaternion raises ModelError.
    """
    q = np.asarray(q_xyzw, dtype=float).reshape(4)
    n = float(np.linalg.norm(q))
    if not (math.isfinite(n) and n > 0.0):
        raise ModelError(f"quaternion must be finite and non-zero, got {q.tolist()}")
    from scipy.spatial.transform import Rotation  # imported when used: scipy.spatial costs 0.4 s at start-up

    return Rotation.from_quat(q / n).as_matrix()


def matrix_to_quat(R: ArrayLike) -> np.ndarray:
    """Rotation matrix R (3, 3) to the unit quaternion (4,) (x, y, z, w) with w >= 0."""
    M = np.asarray(R, dtype=float).reshape(3, 3)
    if not np.all(np.isfinite(M)):
        raise ModelError("rotation matrix must be finite")
    from scipy.spatial.transform import Rotation  # imported when used (see quat_to_matrix)

    q = Rotation.from_matrix(M).as_quat()
    return -q if q[3] < 0.0 else q


def euler_zyx_to_matrix(theta: ArrayLike) -> np.ndarray:
    """R(θ) = Rz(θ3) Ry(θ2) Rx(θ1) (3, 3), body -> world; θ (3,) = (roll, pitch, yaw) in rad (eq. 21a)."""
    t1, t2, t3 = np.asarray(theta, dtype=float).reshape(3)
    c1, s1 = math.cos(t1), math.sin(t1)
    c2, s2 = math.cos(t2), math.sin(t2)
    c3, s3 = math.cos(t3), math.sin(t3)
    return np.array(
        [
            [c2 * c3, s1 * s2 * c3 - c1 * s3, c1 * s2 * c3 + s1 * s3],
            [c2 * s3, s1 * s2 * s3 + c1 * c3, c1 * s2 * s3 - s1 * c3],
            [-s2, s1 * c2, c1 * c2],
        ]
    )


def matrix_to_euler_zyx(R: ArrayLike) -> np.ndarray:
    """Inverse of :func:`euler_zyx_to_matrix`: θ (3,) rad, pitch in [-π/2, π/2].

    At gimbal lock (|pitch| = 90°) only θ3 - θ1 (or θ3 + θ1) is defined; roll is then set to 0.
    """
    M = np.asarray(R, dtype=float).reshape(3, 3)
    cp = math.hypot(M[0, 0], M[1, 0])
    pitch = math.atan2(-M[2, 0], cp)
    if cp > 1e-12:
        roll = math.atan2(M[2, 1], M[2, 2])
        yaw = math.atan2(M[1, 0], M[0, 0])
    else:
        roll = 0.0
        yaw = math.atan2(-M[0, 1], M[1, 1])
    return np.array([roll, pitch, yaw])


def J_c(theta: ArrayLike) -> np.ndarray:
    """World -> body rotation J_c = R(θ)ᵀ (3, 3) (eq. 21a, corrected); θ (3,) rad."""
    return euler_zyx_to_matrix(theta).T


def J_d(theta: ArrayLike) -> np.ndarray:
    """Euler-rate Jacobian (3, 3) with ω_body = J_d θ̇ (eq. 21b); θ (3,) rad; singular at cos θ2 = 0."""
    t1, t2, _ = np.asarray(theta, dtype=float).reshape(3)
    c1, s1 = math.cos(t1), math.sin(t1)
    c2, s2 = math.cos(t2), math.sin(t2)
    return np.array([[1.0, 0.0, -s2], [0.0, c1, s1 * c2], [0.0, -s1, c1 * c2]])


def so3_exp(phi: ArrayLike) -> np.ndarray:
    """Rotation matrix exp(S(φ)) (3, 3) of the rotation vector φ (3,) in rad (Rodrigues, stable at 0)."""
    v = np.asarray(phi, dtype=float).reshape(3)
    th2 = float(v @ v)
    K = skew(v)
    if th2 < 1e-12:
        A = 1.0 - th2 / 6.0 + th2 * th2 / 120.0
        B = 0.5 - th2 / 24.0 + th2 * th2 / 720.0
    else:
        th = math.sqrt(th2)
        A = math.sin(th) / th
        B = (1.0 - math.cos(th)) / th2
    return np.eye(3) + A * K + B * (K @ K)
