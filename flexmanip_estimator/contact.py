"""Contact state at the end-effector from λ: normal and tangential force and the friction-cone margin.

λ is the force the end-effector applies to the stand (world axes). With n the contact surface's
outward unit normal (world), the end-effector presses into the surface with

    F_n = −λ·n                      (N, > 0 pressing, < 0 pulling),
    F_t = ‖λ − (λ·n) n‖             (N, the tangential force's magnitude),
    margin = μ F_n − F_t            (N, > 0 inside the Coulomb cone: sticks; < 0: would slip).

With μ = 0 the margin is not computed and is 0. A pulling contact (F_n < 0, e.g. the rig hanging
under its stand) is an attachment, not a friction contact: its margin is negative by construction
and says nothing about slipping. Pure Python floats: a few flops per estimate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

from flexmanip_estimator.params import ParamError


def unit_normal(normal: Sequence[float]) -> tuple[float, float, float]:
    """``normal`` (3,) scaled to unit length; ParamError if it is (near) zero."""
    x, y, z = (float(v) for v in normal)
    norm = math.sqrt(x * x + y * y + z * z)
    if not norm > 1e-6:
        raise ParamError(f"parameter 'contact.normal' must not be zero, got {[x, y, z]}")
    return x / norm, y / norm, z / norm


def contact_state(lam: Sequence[float], normal: Sequence[float], mu: float) -> tuple[float, float, float]:
    """(F_n, F_t, margin) in N from λ (3,) world and the unit normal (3,) world; margin 0 when μ = 0."""
    lx, ly, lz = lam
    nx, ny, nz = normal
    d = lx * nx + ly * ny + lz * nz
    tx, ty, tz = lx - d * nx, ly - d * ny, lz - d * nz
    ft = math.sqrt(tx * tx + ty * ty + tz * tz)
    fn = -d
    return fn, ft, (mu * fn - ft) if mu > 0.0 else 0.0
