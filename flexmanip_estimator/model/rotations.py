"""Rotations: skew matrices, SO(3) exp/log, quaternions (x, y, z, w) and the paper's Z-Y-X Euler angles.

The quaternion helpers on plain floats (:func:`unit_quat_to_matrix`, :func:`slerp`, :func:`quat_mul`, ...)
serve the per-sample hot path: for one sample at a time they are cheaper than ``scipy.spatial.transform``
(``test/estimation/test_estimation_timeline.py`` asserts it), which matters at 1-7 kHz.

The Euler angles θ = (roll θ1, pitch θ2, yaw θ3) with ``R(θ) = Rz(θ3) Ry(θ2) Rx(θ1)`` (body -> world)
exist for the paper's equations (21a, 21b) and for tests only: they are singular at pitch ±90° and
nothing in the hot path uses them. ``J_c = Rᵀ`` is the corrected eq. (21a) (the printed matrix has
the typos ``cψ`` and ``cφ sθ``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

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


def so3_log(R: np.ndarray) -> np.ndarray:
    """Rotation vector (3,) of the rotation matrix ``R`` (|angle| < π)."""
    c = max(-1.0, min(1.0, 0.5 * (float(R[0, 0] + R[1, 1] + R[2, 2]) - 1.0)))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    th = math.acos(c)
    if th < 1e-6:
        return 0.5 * w
    s = math.sin(th)
    if s < 1e-6:  # near π: from the symmetric part
        B = 0.5 * (R + np.eye(3))
        i = int(np.argmax(np.diag(B)))
        v = B[:, i] / math.sqrt(max(B[i, i], 1e-300))
        return th * v
    return (0.5 * th / s) * w


# ---------------------------------------------------------------- closed forms on floats (hot path)
Quat = tuple[float, float, float, float]
# a quaternion or vector: a tuple of floats or a 1-d float array (both index to floats)
Vec = Sequence[float] | np.ndarray


def unit_quat_rows(x: float, y: float, z: float, w: float) -> tuple[tuple[float, float, float], ...]:
    """Unit quaternion (x, y, z, w) -> the rows of R (body -> world) as Python floats (:func:`unit_quat_to_matrix`).

    Closed form, neither normalised nor checked, for callers that go on with floats (the naive baseline).
    """
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (
        (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
        (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
        (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
    )


def unit_quat_to_matrix(q: Vec) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix R (3, 3), body -> world (R = J_cᵀ, eq. 9).

    Closed form, neither normalised nor checked (:func:`quat_to_matrix` does both): the per-sample hot path.
    """
    return np.array(unit_quat_rows(float(q[0]), float(q[1]), float(q[2]), float(q[3])))


def quat_mul(p: Vec, q: Vec) -> Quat:
    """Hamilton product p ⊗ q of (x, y, z, w) quaternions."""
    px, py, pz, pw = p[0], p[1], p[2], p[3]
    qx, qy, qz, qw = q[0], q[1], q[2], q[3]
    return (
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
        pw * qw - px * qx - py * qy - pz * qz,
    )


def quat_exp(rotvec: Vec) -> Quat:
    """Rotation vector φ (rad) -> unit quaternion exp(φ/2)."""
    x, y, z = float(rotvec[0]), float(rotvec[1]), float(rotvec[2])
    th = math.sqrt(x * x + y * y + z * z)
    if th < 1e-8:
        k = 0.5 - th * th / 48.0
        return (k * x, k * y, k * z, 1.0 - th * th / 8.0)
    k = math.sin(0.5 * th) / th
    return (k * x, k * y, k * z, math.cos(0.5 * th))


def quat_integrate_body(q: Vec, omega_body: Vec, dt: float) -> Quat:
    """Orientation after rotating for ``dt`` s at constant body-axes angular velocity ω: q ⊗ exp(ω dt)."""
    return quat_mul(q, quat_exp((omega_body[0] * dt, omega_body[1] * dt, omega_body[2] * dt)))


def slerp(q0: Vec, q1: Vec, w: float) -> Quat:
    """Spherical linear interpolation from q0 (w = 0) to q1 (w = 1), shortest arc, unit result."""
    x0, y0, z0, w0 = q0[0], q0[1], q0[2], q0[3]
    x1, y1, z1, w1 = q1[0], q1[1], q1[2], q1[3]
    d = x0 * x1 + y0 * y1 + z0 * z1 + w0 * w1
    if d < 0.0:
        x1, y1, z1, w1, d = -x1, -y1, -z1, -w1, -d
    if d > 0.9999995:
        c0, c1 = 1.0 - w, w
    else:
        th = math.acos(d)
        s = math.sin(th)
        c0 = math.sin((1.0 - w) * th) / s
        c1 = math.sin(w * th) / s
    x, y, z, ww = c0 * x0 + c1 * x1, c0 * y0 + c1 * y1, c0 * z0 + c1 * z1, c0 * w0 + c1 * w1
    n = 1.0 / math.sqrt(x * x + y * y + z * z + ww * ww)
    return (x * n, y * n, z * n, ww * n)


def quat_angle(q0: Vec, q1: Vec) -> float:
    """Rotation angle (rad) between two unit quaternions (atan2 form, accurate near 0)."""
    x, y, z, w = quat_mul((-q0[0], -q0[1], -q0[2], q0[3]), q1)
    return 2.0 * math.atan2(math.sqrt(x * x + y * y + z * z), abs(w))
