"""Marker inference: least-squares fit of the link's modal pair ab = (a, b) to the markers.

The deformed link of the assumed-mode model (eqs. 3-5, 8) puts the point at
arclength s at (body axes)

    p(s) = [φ(s) a, φ(s) b, L_z/2 + s − ½ (a² + b²) C(s)],   C(s) = ∫₀ˢ φ'² ds,

with a = q cos α, b = q sin α. Each finite marker (world) is taken into body
axes with the body pose at the marker's stamp, m = Rᵀ (P − R_o), and (a, b) is
the Gauss-Newton least-squares solution of Σ |p(s_i; a, b) − m_i|², started
from the linear lateral solution (a₀, b₀) = Σ φ_i (m_ix, m_iy) / Σ φ_i². The
model's own ``LinkModel.marker_positions`` / ``marker_jacobian`` / ``coeffs``
are used, so the fit always agrees with the dynamics' geometry.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np


class LinkLike(Protocol):
    """What the fit needs of ``model.link.LinkModel`` (docs/architecture.md)."""

    def coeffs(self, tension: float = 0.0) -> Any:
        """LinkCoeffs (phi_m, c_m, ...)."""

    def marker_positions(self, co: Any, ab: Any) -> np.ndarray:
        """(n, 3) marker points in body axes."""

    def marker_jacobian(self, co: Any, ab: Any) -> np.ndarray:
        """(n, 3, 2) their derivative in (a, b)."""


@dataclass
class MarkerFit:
    """One fit. ``residual`` (n,): |p(s_i) − m_i| per marker in m, 0 where unused."""

    ab: np.ndarray
    q: float
    alpha: float
    alpha_defined: bool
    residual: np.ndarray
    used: np.ndarray
    iterations: int
    ok: bool = True
    reason: str = ""
    detail: str = ""
    tip_world: np.ndarray = field(default_factory=lambda: np.full(3, np.nan))


class MarkerFitter:
    """Fit (a, b) to body-axes marker positions (eqs. 3-5, 8).

    Args:
        link: the model's LinkModel (or anything with the same three methods).
        arclengths: (n,) marker arclengths s_i (rig.marker_arclengths).
        link_root: (3,) link root [0, 0, Lz/2] in body axes.
        q_eps: below this q (m), α is undefined and held at its last defined value.
        residual_max: a marker residual above this (m) rejects the fit (``out_of_reach``).
        max_iter: Gauss-Newton iterations at most.
    """

    def __init__(
        self,
        link: LinkLike,
        arclengths: np.ndarray,
        link_root: np.ndarray,
        *,
        q_eps: float = 1e-3,
        residual_max: float = 5e-3,
        max_iter: int = 8,
        tension: float | None = None,
    ) -> None:
        self.link = link
        self.co = link.coeffs() if tension is None else link.coeffs(tension)
        self.s = np.asarray(arclengths, dtype=float)
        self.root = np.asarray(link_root, dtype=float)
        self.phi = np.asarray(self.co.phi_m, dtype=float)
        self.q_eps = float(q_eps)
        self.residual_max = float(residual_max)
        self.max_iter = int(max_iter)
        self.alpha_last = 0.0
        self.tip_index = int(np.argmax(self.s))

    def reset(self) -> None:
        """Forget the held α."""
        self.alpha_last = 0.0

    def fit_body(self, m: np.ndarray) -> MarkerFit:
        """Fit to markers ``m`` (n, 3) already in body axes (NaN rows skipped)."""
        n = self.s.size
        m = np.asarray(m, dtype=float).reshape(-1, 3)
        if m.shape[0] != n:
            return self._fail(n, "bad_markers", f"expected {n} markers, got {m.shape[0]}")
        used = np.isfinite(m).all(axis=1)
        if not used.any():
            return self._fail(n, "no_markers", "no finite marker")
        mu = m[used]
        # reach: the inextensible link cannot put s_i farther than s_i from its root
        dist = np.linalg.norm(mu - self.root, axis=1)
        over = dist - self.s[used]
        if over.max() > self.residual_max:
            i = int(np.flatnonzero(used)[int(np.argmax(over))])
            return self._fail(n, "out_of_reach",
                              f"marker {i} is {over.max() * 1e3:.1f} mm beyond the link's reach", used)
        phi = self.phi[used]
        den = float(phi @ phi)
        if not den > 0.0:
            return self._fail(n, "ill_conditioned", "markers with phi(s) = 0 only", used)
        ab = np.array((phi @ mu[:, 0], phi @ mu[:, 1])) / den
        it = 0
        for it in range(1, self.max_iter + 1):  # noqa: B007
            r = (self.link.marker_positions(self.co, ab)[used] - mu).reshape(-1)
            J = np.asarray(self.link.marker_jacobian(self.co, ab))[used].reshape(-1, 2)
            jtj = J.T @ J
            g = J.T @ r
            det = jtj[0, 0] * jtj[1, 1] - jtj[0, 1] * jtj[1, 0]
            if not det > 0.0:
                break
            da = -(jtj[1, 1] * g[0] - jtj[0, 1] * g[1]) / det
            db = -(jtj[0, 0] * g[1] - jtj[1, 0] * g[0]) / det
            ab = np.array((ab[0] + da, ab[1] + db))
            if abs(da) + abs(db) < 1e-10:  # m; far below any marker noise
                break
        res = np.zeros(n)
        res[used] = np.linalg.norm(self.link.marker_positions(self.co, ab)[used] - mu, axis=1)
        if not np.all(np.isfinite(ab)):
            return self._fail(n, "non_finite", "fit diverged", used)
        q = math.hypot(ab[0], ab[1])
        defined = q >= self.q_eps
        if defined:
            self.alpha_last = math.atan2(ab[1], ab[0])
        fit = MarkerFit(ab=ab, q=q, alpha=self.alpha_last, alpha_defined=defined,
                        residual=res, used=used, iterations=it)
        if res.max() > self.residual_max:
            fit.ok = False
            fit.reason = "out_of_reach"
            fit.detail = f"marker residual {res.max() * 1e3:.2f} mm > {self.residual_max * 1e3:.2f} mm"
        return fit

    def fit_world(self, points: np.ndarray, position: np.ndarray, R: np.ndarray) -> MarkerFit:
        """Fit to world markers ``points`` (n, 3) with the body pose (R_o, R) at their stamp."""
        m = (np.asarray(points, dtype=float) - position) @ R  # rows: Rᵀ (P − R_o)
        fit = self.fit_body(m)
        if fit.ok:
            tip_b = self.link.marker_positions(self.co, fit.ab)[self.tip_index]
            fit.tip_world = R @ tip_b + position
        return fit

    def covariance(self, ab: np.ndarray, sigma: float, used: np.ndarray | None = None) -> np.ndarray:
        """Propagated covariance σ² (JᵀJ)⁻¹ of (a, b) for isotropic marker noise σ (m)."""
        J = np.asarray(self.link.marker_jacobian(self.co, np.asarray(ab, dtype=float)))
        if used is not None:
            J = J[used]
        J = J.reshape(-1, 2)
        return sigma * sigma * np.linalg.inv(J.T @ J)

    def _fail(self, n: int, reason: str, detail: str, used: np.ndarray | None = None) -> MarkerFit:
        return MarkerFit(ab=np.zeros(2), q=0.0, alpha=self.alpha_last, alpha_defined=False,
                         residual=np.zeros(n), used=np.zeros(n, bool) if used is None else used,
                         iterations=0, ok=False, reason=reason, detail=detail)
