"""The flexible link: assumed first mode φ(s), its integrals, and the link's kinematics (eqs. 3-5, 8, 43, 45).

Kinematics in the singularity-free Cartesian modal pair ``ab = (a, b) = (q cos α, q sin α)`` (m):
the lateral deflection is ``w(s) = φ(s) q`` along the bending direction (eqs. 3, 4), the neutral
axis is inextensible (eq. 5), ``u(s) = -½ (a² + b²) C(s)`` with ``C(s) = ∫0^s φ'² ds``, so a point
at arclength s is, in body axes (m),

    p(s) = [φ(s) a,  φ(s) b,  Lz/2 + s - ½ (a² + b²) C(s)]

and the tip ``R_e^B = p(L_a)`` (eq. 8) with ``φ(L_a) = 1``.

Mode shapes (``rig.link_mode_shape``), all normalised to φ(L_a) = 1:

* ``clamped_free``: the Euler-Bernoulli cantilever's first eigenmode (β L = 1.8751...), the paper's.
* ``cubic``: the static tip-load shape (3 s² L - s³) / (2 L³).
* ``tensioned`` (**our extension, not in the paper**): the static shape of the link clamped at the
  root with a moment-free tip (universal joint) under axial tension T and a lateral tip force,
  EI w'''' - T w'' = 0, w(0) = w'(0) = 0, w''(L) = 0, i.e.
  ``w ∝ s - sinh(ks)/k + tanh(kL)(cosh(ks) - 1)/k``, k = sqrt(T/EI) (T < 0 is treated as T = 0;
  k -> 0 is ``cubic``; k -> ∞ is the taut string φ = s/L). Evaluated with a power series for
  kL <= 1 and an overflow-free exponential form above. Its integrals are tabulated once per rig
  on a log-spaced grid of T in [0, 32 × total weight] and interpolated linearly; T beyond the grid
  is clamped to its end.

Integrals are computed by composite Gauss-Legendre quadrature on a geometrically graded grid
(clustered at the clamp, where the tensioned shape has its boundary layer of width sqrt(EI/T)).
"""

from __future__ import annotations

import math
from bisect import bisect_right
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from flexmanip_estimator.model.errors import ModelError
from flexmanip_estimator.rig import RigParams

MODE_SHAPES: tuple[str, ...] = ("clamped_free", "cubic", "tensioned")
BETA_L: float = 1.8751040687119611  # first root of 1 + cos x cosh x = 0
SERIES_KAPPA: float = 1.0  # kL at and below which the tensioned shape uses its power series
TENSION_GRID_FACTOR: float = 32.0  # the tension table spans [0, 32 × total weight]
TENSION_GRID_POINTS: int = 1024


@dataclass(frozen=True)
class LinkCoeffs:
    """Everything the equations need of φ(s) (SI units; s in m).

    Attributes:
        c_tip: C(L_a) = ∫0^La φ'² ds, 1/m (eqs. 5, 43a, 45).
        h1: H_φ1 = ∫0^La φ''² ds, 1/m³ (eq. 43d).
        h2: H_φ2 = ∫0^La φ''² φ'² ds, 1/m⁵ (eq. 43e).
        phi_m: (n,) φ(s_i) at the marker arclengths, dimensionless.
        c_m: (n,) C(s_i) = ∫0^{s_i} φ'² ds, 1/m.
        phi_mean: (1/L_a) ∫0^La φ ds, dimensionless (mean lateral deflection per unit q; link weight).
        c_mean: (1/L_a) ∫0^La C(s) ds = (1/L_a) ∫0^La (L_a - s) φ'² ds, 1/m (mean axial shortening; link weight).
        tension: axial tension T (N) the coefficients belong to (0 for the tension-independent shapes).
        phi_tip: φ(L_a) = 1 (normalisation).
    """

    c_tip: float
    h1: float
    h2: float
    phi_m: np.ndarray
    c_m: np.ndarray
    phi_mean: float
    c_mean: float
    tension: float = 0.0
    phi_tip: float = 1.0


# ---------------------------------------------------------------------------------------------
# mode shapes in the dimensionless x = s / L: g(x), g'(x), g''(x) (derivatives in x), unnormalised
# ---------------------------------------------------------------------------------------------


def _clamped_free_g(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    b = BETA_L
    sig = (math.cosh(b) + math.cos(b)) / (math.sinh(b) + math.sin(b))
    bx = b * x
    ch, sh, co, si = np.cosh(bx), np.sinh(bx), np.cos(bx), np.sin(bx)
    g = ch - co - sig * (sh - si)
    g1 = b * (sh + si - sig * (ch - co))
    g2 = b * b * (ch + co - sig * (sh + si))
    return g, g1, g2


def _cubic_g(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    return 0.5 * (3.0 * x * x - x**3), 0.5 * (6.0 * x - 3.0 * x * x), 3.0 - 3.0 * x


def _tensioned_g(x: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tensioned shape for one κ = kL >= 0 (any overall scale; x may be an array)."""
    x = np.asarray(x, dtype=float)
    if kappa <= SERIES_KAPPA:
        # g / κ² as a power series; every term carries κ^(2j-2), no cancellation for κ <= 1
        t = math.tanh(kappa) / kappa if kappa > 0.0 else 1.0
        k2 = kappa * kappa
        g = np.zeros_like(x)
        g1 = np.zeros_like(x)
        g2 = np.zeros_like(x)
        kp = 1.0
        for j in range(1, 16):
            f2j_2 = math.factorial(2 * j - 2)
            f2j_1 = math.factorial(2 * j - 1)
            f2j = math.factorial(2 * j)
            f2j1 = math.factorial(2 * j + 1)
            g += kp * (t * x ** (2 * j) / f2j - x ** (2 * j + 1) / f2j1)
            g1 += kp * (t * x ** (2 * j - 1) / f2j_1 - x ** (2 * j) / f2j)
            g2 += kp * (t * x ** (2 * j - 2) / f2j_2 - x ** (2 * j - 1) / f2j_1)
            kp *= k2
        return g, g1, g2
    den = 1.0 + math.exp(-2.0 * kappa)
    e1 = np.exp(-kappa * x)
    e2 = np.exp(-kappa * (2.0 - x))
    g = x + (e1 - e2) / (kappa * den) - math.tanh(kappa) / kappa
    g1 = 1.0 - (e1 + e2) / den
    g2 = kappa * (e1 - e2) / den
    return g, g1, g2


def _graded_rule(n_int: int = 48, order: int = 12, x_first: float = 1e-6) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre nodes/weights on [0, 1], intervals graded geometrically towards 0."""
    edges = np.concatenate(([0.0], np.geomspace(x_first, 1.0, n_int)))
    xg, wg = np.polynomial.legendre.leggauss(order)
    lo, hi = edges[:-1, None], edges[1:, None]
    x = (lo + 0.5 * (hi - lo) * (xg + 1.0)).ravel()
    w = (0.5 * (hi - lo) * wg).ravel()
    return x, w


_XQ, _WQ = _graded_rule()
# tension tables are pure functions of (L, EI, hanging weight, marker arclengths): built once per process
_TABLE_CACHE: dict[tuple, np.ndarray] = {}


class LinkModel:
    """The link of a rig with one assumed mode shape (eqs. 3-5, 8, 43, 45).

    Args:
        rig: the rig (uses link_length, link_ei, body_size[2], marker_arclengths, total_mass, gravity).
        mode_shape: one of :data:`MODE_SHAPES`; ``None`` takes ``rig.link_mode_shape``.
    """

    def __init__(self, rig: RigParams, mode_shape: str | None = None) -> None:
        name = rig.link_mode_shape if mode_shape is None else mode_shape
        if name not in MODE_SHAPES:
            raise ModelError(f"unknown link mode shape {name!r}; expected one of {list(MODE_SHAPES)}")
        self.rig = rig
        self.mode_shape: str = name
        self.length: float = float(rig.link_length)
        self.ei: float = float(rig.link_ei)
        self.root_z: float = 0.5 * float(rig.body_size[2])
        self.arclengths: np.ndarray = np.array(rig.marker_arclengths, dtype=float)
        self.hanging_tension: float = float(rig.total_mass * np.linalg.norm(rig.gravity))
        self.tension_dependent: bool = name == "tensioned"
        if self.tension_dependent:
            tmax = TENSION_GRID_FACTOR * self.hanging_tension
            grid = np.concatenate(([0.0], np.geomspace(1e-5 * self.hanging_tension, tmax, TENSION_GRID_POINTS - 1)))
            key = (self.length, self.ei, self.hanging_tension, tuple(self.arclengths.tolist()))
            table = _TABLE_CACHE.get(key)
            if table is None:
                table = np.array([self._coeff_vector(float(t)) for t in grid])
                table.setflags(write=False)
                _TABLE_CACHE[key] = table
            self._tgrid = grid
            self._tgrid_list: list[float] = grid.tolist()
            self._table = table
            self._dtable = np.diff(self._table, axis=0)
            self._table_list: list[list[float]] = self._table.tolist()
            self._dtable_list: list[list[float]] = self._dtable.tolist()
            self.tension_max: float = float(grid[-1])
        else:
            self._fixed = self._make_coeffs(self._coeff_vector(0.0), 0.0)
            self.tension_max = math.inf

    # -- shape --------------------------------------------------------------------------------
    def kappa(self, tension: float) -> float:
        """κ = k L_a = L_a sqrt(max(T, 0) / EI) (dimensionless) for the tensioned shape."""
        return self.length * math.sqrt(max(float(tension), 0.0) / self.ei)

    def shape(self, s: ArrayLike, tension: float = 0.0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """φ(s), φ'(s) (1/m), φ''(s) (1/m²) at arclengths s (any shape, m); φ(L_a) = 1.

        ``tension`` (N) matters only for the ``tensioned`` shape (evaluated exactly, not from the table).
        """
        x = np.asarray(s, dtype=float) / self.length
        g, g1, g2 = self._g(x, tension)
        g_end = self._g(np.array(1.0), tension)[0]
        L = self.length
        return g / g_end, g1 / (L * g_end), g2 / (L * L * g_end)

    def _g(self, x: np.ndarray, tension: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        if self.mode_shape == "clamped_free":
            return _clamped_free_g(x)
        if self.mode_shape == "cubic":
            return _cubic_g(x)
        return _tensioned_g(x, self.kappa(tension))

    # -- integrals ----------------------------------------------------------------------------
    def _coeff_vector(self, tension: float) -> np.ndarray:
        """[c_tip, h1, h2, phi_mean, c_mean, phi_m..., c_m...] by quadrature at one tension."""
        L = self.length
        s = L * _XQ
        phi, d1, d2 = self.shape(s, tension)
        c_tip = L * float(_WQ @ (d1 * d1))
        h1 = L * float(_WQ @ (d2 * d2))
        h2 = L * float(_WQ @ (d2 * d2 * d1 * d1))
        phi_mean = float(_WQ @ phi)
        c_mean = L * float(_WQ @ ((1.0 - _XQ) * d1 * d1))
        si = self.arclengths
        phi_m = self.shape(si, tension)[0]
        d1m = self.shape(si[:, None] * _XQ[None, :], tension)[1]
        c_m = si * ((d1m * d1m) @ _WQ)
        return np.concatenate(([c_tip, h1, h2, phi_mean, c_mean], phi_m, c_m))

    def _make_coeffs(self, v: np.ndarray, tension: float) -> LinkCoeffs:
        n = self.arclengths.size
        phi_m = np.array(v[5 : 5 + n])
        c_m = np.array(v[5 + n : 5 + 2 * n])
        phi_m.setflags(write=False)
        c_m.setflags(write=False)
        return LinkCoeffs(
            c_tip=float(v[0]), h1=float(v[1]), h2=float(v[2]), phi_m=phi_m, c_m=c_m,
            phi_mean=float(v[3]), c_mean=float(v[4]), tension=float(tension),
        )

    def coeffs(self, tension: float = 0.0) -> LinkCoeffs:
        """The shape's coefficients (constant unless ``mode_shape == "tensioned"``).

        For ``tensioned``: interpolated linearly in T from the per-rig table; T < 0 -> 0,
        T > :attr:`tension_max` -> clamped. ``tension`` in N.
        """
        if not self.tension_dependent:
            return self._fixed
        t = self._clamp_tension(tension)
        i, w = self._interp_index(t)
        v = self._table[i] + w * self._dtable[i]
        return self._make_coeffs(v, t)

    def coeffs_exact(self, tension: float = 0.0) -> LinkCoeffs:
        """As :meth:`coeffs` but by quadrature at exactly ``tension`` (N), no table."""
        if not self.tension_dependent:
            return self._fixed
        t = max(float(tension), 0.0)
        return self._make_coeffs(self._coeff_vector(t), t)

    def _clamp_tension(self, tension: float) -> float:
        t = float(tension)
        if not math.isfinite(t):
            raise ModelError(f"link tension must be finite, got {tension!r}")
        return min(max(t, 0.0), self.tension_max)

    def _interp_index(self, t: float) -> tuple[int, float]:
        g = self._tgrid_list
        i = min(max(bisect_right(g, t) - 1, 0), len(g) - 2)
        return i, (t - g[i]) / (g[i + 1] - g[i])

    def dyn_coeffs(self, tension: float) -> tuple[float, float, float, float, float]:
        """Hot path: (c_tip, h1, h2, phi_mean, c_mean) as floats at ``tension`` (N, clamped)."""
        if not self.tension_dependent:
            f = self._fixed
            return f.c_tip, f.h1, f.h2, f.phi_mean, f.c_mean
        t = min(max(tension, 0.0), self.tension_max)
        i, w = self._interp_index(t)
        r0, d = self._table_list[i], self._dtable_list[i]
        return (r0[0] + w * d[0], r0[1] + w * d[1], r0[2] + w * d[2], r0[3] + w * d[3], r0[4] + w * d[4])

    def dyn_coeffs_batch(self, tension: np.ndarray) -> tuple[np.ndarray, ...]:
        """Vectorised :meth:`dyn_coeffs` (identical arithmetic); tension (n,) N -> five (n,) arrays."""
        t = np.minimum(np.maximum(np.asarray(tension, dtype=float), 0.0), self.tension_max)
        if not self.tension_dependent:
            f = self._fixed
            return tuple(np.full(t.shape, v) for v in (f.c_tip, f.h1, f.h2, f.phi_mean, f.c_mean))
        g = self._tgrid
        i = np.clip(np.searchsorted(g, t, side="right") - 1, 0, g.size - 2)
        w = (t - g[i]) / (g[i + 1] - g[i])
        r0, d = self._table[i], self._dtable[i]
        return tuple(r0[:, k] + w * d[:, k] for k in range(5))

    # -- kinematics ---------------------------------------------------------------------------
    def tip_position(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """R_e^B (3,) m, eq. (8), body axes, incl. the root [0, 0, Lz/2]; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        return np.array([a, b, self.root_z + self.length - 0.5 * co.c_tip * (a * a + b * b)])

    def tip_jacobian(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """H = [∂R_e^B/∂a, ∂R_e^B/∂b] (3, 2), dimensionless; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        c = co.c_tip
        return np.array([[1.0, 0.0], [0.0, 1.0], [-c * a, -c * b]])

    def marker_positions(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """Points p(s_i) (n, 3) m at the marker arclengths, body axes; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        out = np.empty((self.arclengths.size, 3))
        out[:, 0] = co.phi_m * a
        out[:, 1] = co.phi_m * b
        out[:, 2] = self.root_z + self.arclengths - 0.5 * co.c_m * (a * a + b * b)
        return out

    def marker_jacobian(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """∂p(s_i)/∂(a, b) (n, 3, 2), dimensionless; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        n = self.arclengths.size
        out = np.zeros((n, 3, 2))
        out[:, 0, 0] = co.phi_m
        out[:, 1, 1] = co.phi_m
        out[:, 2, 0] = -co.c_m * a
        out[:, 2, 1] = -co.c_m * b
        return out

    def mean_position(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """r̄(a, b) (3,) m: the mean over s of p(s), body axes (the link's centre of weight)."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        zb = self.root_z + 0.5 * self.length - 0.5 * co.c_mean * (a * a + b * b)
        return np.array([co.phi_mean * a, co.phi_mean * b, zb])

    # -- the paper's polar forms (q, α), for equivalence tests -----------------------------------
    def H_qe(self, co: LinkCoeffs, q: float, alpha: float) -> np.ndarray:
        """H_qe = ∂R_e^B/∂q (3,), eq. (43a), dimensionless; q in m, α in rad (equals K1 of eq. 45a)."""
        return np.array([co.phi_tip * math.cos(alpha), co.phi_tip * math.sin(alpha), -q * co.c_tip])

    def H_alpha_e(self, co: LinkCoeffs, q: float, alpha: float) -> np.ndarray:
        """H_αe = ∂R_e^B/∂α (3,) m/rad, eq. (43b) (equals K2 of eq. 45b)."""
        return np.array([-co.phi_tip * q * math.sin(alpha), co.phi_tip * q * math.cos(alpha), 0.0])

    def K1(self, co: LinkCoeffs, q: float, alpha: float) -> np.ndarray:
        """K1 (3,), eq. (45a): coefficient of q̈ in d²R_e^B/dt²."""
        return self.H_qe(co, q, alpha)

    def K2(self, co: LinkCoeffs, q: float, alpha: float) -> np.ndarray:
        """K2 (3,) m/rad, eq. (45b): coefficient of α̈ in d²R_e^B/dt²."""
        return self.H_alpha_e(co, q, alpha)

    def K3(self, co: LinkCoeffs, q: float, alpha: float, q_dot: float, alpha_dot: float) -> np.ndarray:
        """K3 (3,) m/s², eq. (45c): the velocity-quadratic part of d²R_e^B/dt²."""
        pe, sa, ca = co.phi_tip, math.sin(alpha), math.cos(alpha)
        return np.array(
            [
                -pe * (2.0 * q_dot * alpha_dot * sa + q * alpha_dot**2 * ca),
                pe * (2.0 * q_dot * alpha_dot * ca - q * alpha_dot**2 * sa),
                -(q_dot**2) * co.c_tip,
            ]
        )
