"""Exact planar elastica of a clamped rod with a moment-free tip under a dead end force.

Rod clamped at s = 0 with tangent +z, length L, bending stiffness EI; a constant force
``P = (P_x, P_z)`` acts on the tip (``P_z > 0`` pulls the tip away from the clamp: tension).
State ``y = (x, z, θ, m)``, θ the tangent angle from +z towards +x, m the bending moment:

    x' = sin θ,  z' = cos θ,  θ' = m / EI,  m' = P_z sin θ - P_x cos θ,
    x(0) = z(0) = θ(0) = 0,   m(L) = 0.

Solved with :func:`scipy.integrate.solve_bvp` on a mesh graded towards the clamp (the tension
boundary layer ``sqrt(EI / P_z)``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from scipy.integrate import solve_bvp


@dataclass(frozen=True)
class ElasticaSolution:
    """Solution of the elastica BVP; ``position(s)`` -> (n, 2) points (x, z)."""

    s: np.ndarray
    y: np.ndarray
    sol: Any  # scipy's BVP result (untyped)

    def position(self, s: np.ndarray | float) -> np.ndarray:
        """(x, z) at arclength(s)."""
        y = self.sol.sol(np.atleast_1d(np.asarray(s, dtype=float)))
        return y[:2].T


def solve_elastica(length: float, ei: float, force_x: float, force_z: float, *, tol: float = 1e-10,
                   nodes: int = 400) -> ElasticaSolution:
    """Solve the clamped / moment-free elastica under the tip force (force_x, force_z)."""
    L, px, pz = float(length), float(force_x), float(force_z)

    def bc(ya: np.ndarray, yb: np.ndarray) -> np.ndarray:
        return np.array([ya[0], ya[1], ya[2], yb[3]])

    u = np.linspace(0.0, 1.0, nodes)
    s = L * u**3 * 0.5 + L * 0.5 * u                    # denser at the clamp
    s[-1] = L
    # start from the linear (tensioned) beam solution, continued in the load if needed
    y0 = np.zeros((4, s.size))
    y0[1] = s
    y0[3] = px * (L - s)
    sol = None
    for frac in (0.25, 0.5, 0.75, 1.0):
        pxf, pzf = px * frac, pz

        def rhs_f(_s: np.ndarray, y: np.ndarray, pxf: float = pxf, pzf: float = pzf) -> np.ndarray:
            th, m = y[2], y[3]
            return np.vstack([np.sin(th), np.cos(th), m / ei, pzf * np.sin(th) - pxf * np.cos(th)])

        sol = solve_bvp(rhs_f, bc, s, y0, tol=tol, max_nodes=200000)
        if not sol.success:
            raise RuntimeError(f"elastica BVP failed: {sol.message}")
        s, y0 = sol.x, sol.y
    assert sol is not None
    return ElasticaSolution(s=sol.x, y=sol.y, sol=sol)


def cantilever_tip_deflection(length: float, ei: float, force: float) -> float:
    """Small-deflection tip deflection F L^3 / (3 EI)."""
    return force * length**3 / (3.0 * ei)
