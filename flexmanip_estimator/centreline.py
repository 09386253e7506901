"""The link's centreline in world from the estimated (a, b): the model's own geometry, for visualization.

The point at arclength s is, in body axes (eqs. 3-5 of the paper, :mod:`flexmanip_estimator.model.link`),

    p(s) = [φ(s) a, φ(s) b, Lz/2 + s + u(s)],

with φ from ``LinkModel.shape`` (at the rig's hanging tension for the ``tensioned`` shape, as the
marker fit uses it) and the axial shortening u(s) of the rig's ``link.axial_shortening``:
−½ ρ ∫₀ˢ φ'² (eq. 5) or ∫₀ˢ (sqrt(1 − ρ φ'²) − 1) (exact), ρ = a² + b², integrated here on a fine
grid graded towards the clamp. The last point is ``LinkModel.tip_position``, so the line ends
exactly where the model's constraint puts the tip (P_C).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike

from flexmanip_estimator.model.link import LinkModel
from flexmanip_estimator.rig import RigParams

_FINE = 400  # quadrature intervals of u(s), graded towards the clamp (the tensioned shape's boundary layer)


class Centreline:
    """Points along the link for one rig; :meth:`world` costs ~20 µs (called at ≤ 30 Hz)."""

    def __init__(self, rig: RigParams, points: int = 32, link: LinkModel | None = None) -> None:
        self.link = LinkModel(rig) if link is None else link
        L = self.link.length
        tension = self.link.hanging_tension
        self._co = self.link.coeffs(tension)
        x = np.concatenate(([0.0], np.geomspace(1e-4, 1.0, _FINE)))
        s = L * x
        phi, dphi, _ = self.link.shape(s, tension)
        self._ds = np.diff(s)
        self._dphi2 = dphi * dphi
        self._c = np.concatenate(([0.0], np.cumsum(0.5 * (self._dphi2[1:] + self._dphi2[:-1]) * self._ds)))
        # output points: the fine grid nodes nearest to `points` equally spaced arclengths
        idx = np.unique(np.searchsorted(s, np.linspace(0.0, L, points)).clip(0, s.size - 1))
        self._idx = idx
        self.arclengths: np.ndarray = s[idx]
        self._phi = phi[idx]
        self._z0 = self.link.root_z + s[idx]

    def body(self, ab: ArrayLike) -> np.ndarray:
        """(k, 3) points from the root (s = 0) to the tip (s = L_a), body axes, m; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        rho = a * a + b * b
        if self.link.axial_exact:
            g = np.sqrt(np.maximum(1.0 - rho * self._dphi2, 0.0)) - 1.0
            u = np.concatenate(([0.0], np.cumsum(0.5 * (g[1:] + g[:-1]) * self._ds)))[self._idx]
        else:
            u = -0.5 * rho * self._c[self._idx]
        out = np.empty((self._idx.size, 3))
        out[:, 0] = self._phi * a
        out[:, 1] = self._phi * b
        out[:, 2] = self._z0 + u
        out[-1] = self.link.tip_position(self._co, (a, b))
        return out

    def world(self, ab: ArrayLike, R: np.ndarray, position: ArrayLike) -> np.ndarray:
        """(k, 3) centreline points in world, m: body pose R (3, 3) body -> world, position (3,)."""
        return self.body(ab) @ np.asarray(R, dtype=float).T + np.asarray(position, dtype=float)


def distance_to_polyline(x: ArrayLike, line: ArrayLike) -> float:
    """Shortest distance (m) from point ``x`` (3,) to the polyline through ``line`` (k, 3), k >= 2."""
    x = np.asarray(x, dtype=float)
    P = np.asarray(line, dtype=float)
    a, d = P[:-1], np.diff(P, axis=0)
    t = np.clip(np.einsum("ij,ij->i", x - a, d) / np.maximum(np.einsum("ij,ij->i", d, d), 1e-300), 0.0, 1.0)
    return float(np.min(np.linalg.norm(a + t[:, None] * d - x, axis=1)))
