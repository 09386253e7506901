"""Rotations inside the kernels (compiled): Rodrigues' formula, its inverse, 3 x 3 products on 9 floats.

Row-major 3 x 3 matrices as 9 floats (tuples or array slices); body -> world (contract). The numpy
versions for everything outside the kernels are in :mod:`flexmanip_estimator.model.rotations`.
"""

from __future__ import annotations

import math

from numba import types

from flexmanip_estimator.estimation.kernel.jit import f8, f8_1, i8, kernel

T9 = types.UniTuple(f8, 9)
T4 = types.UniTuple(f8, 4)


@kernel(T9(f8, f8, f8))
def so3_exp(x, y, z):
    """Rotation matrix of the rotation vector (x, y, z), row-major (Rodrigues)."""
    th2 = x * x + y * y + z * z
    if th2 < 1e-8:  # series to the last term that matters in double precision
        a, b = 1.0 - th2 / 6.0, 0.5 - th2 / 24.0
    else:
        th = math.sqrt(th2)
        a, b = math.sin(th) / th, (1.0 - math.cos(th)) / th2
    xx, yy, zz, xy, xz, yz = x * x, y * y, z * z, x * y, x * z, y * z
    return (1.0 - b * (yy + zz), b * xy - a * z, b * xz + a * y,
            b * xy + a * z, 1.0 - b * (xx + zz), b * yz - a * x,
            b * xz - a * y, b * yz + a * x, 1.0 - b * (xx + yy))


@kernel(T9(T9, T9))
def mul33(A, B):
    """A B of two row-major 3 x 3 matrices."""
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = A
    b0, b1, b2, b3, b4, b5, b6, b7, b8 = B
    return (a0 * b0 + a1 * b3 + a2 * b6, a0 * b1 + a1 * b4 + a2 * b7, a0 * b2 + a1 * b5 + a2 * b8,
            a3 * b0 + a4 * b3 + a5 * b6, a3 * b1 + a4 * b4 + a5 * b7, a3 * b2 + a4 * b5 + a5 * b8,
            a6 * b0 + a7 * b3 + a8 * b6, a6 * b1 + a7 * b4 + a8 * b7, a6 * b2 + a7 * b5 + a8 * b8)


@kernel(T9(f8_1, i8))
def load33(X, o):
    """The 9 floats of ``X[o:o + 9]`` as a tuple."""
    return (X[o], X[o + 1], X[o + 2], X[o + 3], X[o + 4], X[o + 5], X[o + 6], X[o + 7], X[o + 8])


@kernel(types.void(f8_1, i8, T9))
def store33(X, o, A):
    """Write the 9 floats of ``A`` to ``X[o:o + 9]``."""
    for k in range(9):
        X[o + k] = A[k]


@kernel(T9(f8, f8, f8, f8))
def quat_to_matrix(x, y, z, w):
    """Unit quaternion (x, y, z, w) -> R, body -> world (R = J_cᵀ, eq. 9)."""
    xx, yy, zz = x * x, y * y, z * z
    xy, xz, yz = x * y, x * z, y * z
    wx, wy, wz = w * x, w * y, w * z
    return (1.0 - 2.0 * (yy + zz), 2.0 * (xy - wz), 2.0 * (xz + wy),
            2.0 * (xy + wz), 1.0 - 2.0 * (xx + zz), 2.0 * (yz - wx),
            2.0 * (xz - wy), 2.0 * (yz + wx), 1.0 - 2.0 * (xx + yy))


@kernel(types.UniTuple(f8, 3)(T9))
def so3_log(R):
    """Rotation vector of R (|angle| < π)."""
    c = max(-1.0, min(1.0, 0.5 * ((R[0] + R[4] + R[8]) - 1.0)))
    wx, wy, wz = R[7] - R[5], R[2] - R[6], R[3] - R[1]
    th = math.acos(c)
    if th < 1e-6:
        return 0.5 * wx, 0.5 * wy, 0.5 * wz
    s = math.sin(th)
    if s < 1e-6:  # near π: from the symmetric part B = (R + I) / 2
        d0, d1, d2 = 0.5 * (R[0] + 1.0), 0.5 * (R[4] + 1.0), 0.5 * (R[8] + 1.0)
        i = 0
        if d1 > d0:
            i = 1
        if d2 > max(d0, d1):
            i = 2
        bii = (d0, d1, d2)[i]
        # column i of B
        b0 = d0 if i == 0 else 0.5 * R[i]
        b1 = d1 if i == 1 else 0.5 * R[3 + i]
        b2 = d2 if i == 2 else 0.5 * R[6 + i]
        sq = math.sqrt(max(bii, 1e-300))
        return th * (b0 / sq), th * (b1 / sq), th * (b2 / sq)
    k = 0.5 * th / s
    return k * wx, k * wy, k * wz
