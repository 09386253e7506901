"""Closed-form quaternion helpers for the per-sample hot path (plain floats, no scipy).

Quaternions are (x, y, z, w), body -> world (contract). For one sample at a time these
are cheaper than ``scipy.spatial.transform`` (``test/test_estimation_timeline.py`` asserts
it), which matters at 1-7 kHz.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

Quat = tuple[float, float, float, float]
# a quaternion or vector: a tuple of floats or a 1-d float array (both index to floats)
Vec = Sequence[float] | np.ndarray


def quat_to_matrix(q: Vec) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix R (3, 3), body -> world (R = J_cᵀ, eq. 9)."""
    x, y, z, w = float(q[0]), float(q[1]), float(q[2]), float(q[3])
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return np.array(
        (
            (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy)),
            (2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx)),
            (2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy)),
        )
    )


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
