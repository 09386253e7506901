"""The flexible link: assumed first mode φ(s), its integrals, and the link's kinematics (eqs. 3-5, 8, 43, 45).

Kinematics in the singularity-free Cartesian modal pair ``ab = (a, b) = (q cos α, q sin α)`` (m):
the lateral deflection is ``w(s) = φ(s) q`` along the bending direction (eqs. 3, 4), the neutral
axis is inextensible (eq. 5), ``u(s) = -½ (a² + b²) C(s)`` with ``C(s) = ∫0^s φ'² ds``, so a point
at arclength s is, in body axes (m),

    p(s) = [φ(s) a,  φ(s) b,  Lz/2 + s - ½ (a² + b²) C(s)]

and the tip ``R_e^B = p(L_a)`` (eq. 8) with ``φ(L_a) = 1``.

Axial shortening (``rig.link_axial_shortening`` / ``axial_shortening=``), with ρ = a² + b² = q²:

* ``second_order`` (default): the paper's eq. (5), ``u(s) = -½ ρ C(s)``, the second-order
  truncation of the inextensibility condition.
* ``exact`` (**our extension of eq. 5, not in the paper**): the exact inextensibility of the
  assumed lateral shape w = φ q, ``u(s) = f_s(ρ) = ∫0^s (sqrt(1 - ρ φ'(σ)²) - 1) dσ``, with
  ``f_s'(ρ) = -½ ∫0^s φ'² / sqrt(1 - ρ φ'²)`` and ``f_s''(ρ) = -¼ ∫0^s φ'⁴ / (1 - ρ φ'²)^{3/2}``,
  so p_z(s) = Lz/2 + s + f_s(ρ), ∂p_z/∂a = 2 a f_s'(ρ) and
  d²p_z/dt² = 2 f_s' (a ä + b b̈ + ȧ² + ḃ²) + 4 f_s'' (a ȧ + b ḃ)². For a straight (taut) link
  this is the chord z = sqrt(L² - q²), where eq. (5) gives L - q²/(2L). Configurations with
  ρ max φ'² >= 1 (the link would have to stretch) raise :class:`ModelError`. The elastic energy
  U_E (eq. 16) is unchanged. f, f', f'' are evaluated by a fixed composite Gauss-Legendre rule
  (:data:`AXIAL_RULE_LEVELS` intervals graded towards the clamp, :data:`AXIAL_RULE_TIP_LEVELS`
  towards s, order :data:`AXIAL_RULE_ORDER`) on precomputed φ'² nodes, one rule on [0, L_a] and
  one on [0, s_i] per marker; for ``tensioned`` the φ'² nodes are tabulated on the tension grid
  and interpolated linearly in T (so f'(0) stays -½ × the interpolated C).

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
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from flexmanip_estimator.estimation.kernel import model as kernel
from flexmanip_estimator.estimation.kernel.model_data import model_arrays
from flexmanip_estimator.model.errors import ModelError
from flexmanip_estimator.model.table_cache import cached_table
from flexmanip_estimator.rig import RigParams

MODE_SHAPES: tuple[str, ...] = ("clamped_free", "cubic", "tensioned")
AXIAL_SHORTENINGS: tuple[str, ...] = ("second_order", "exact")  # eq. (5) / our exact extension of it
AXIAL_RULE_LEVELS: int = 10  # intervals [2^-k, 2^-(k-1)], k = 10..2, graded towards the clamp
AXIAL_RULE_TIP_LEVELS: int = 6  # intervals [1 - 2^-(k-1), 1 - 2^-k], k = 2..6, graded towards s
AXIAL_RULE_ORDER: int = 10  # Gauss-Legendre points per interval
BETA_L: float = 1.8751040687119611  # first root of 1 + cos x cosh x = 0
SERIES_KAPPA: float = 1.0  # kL at and below which the tensioned shape uses its power series
TENSION_GRID_FACTOR: float = 32.0  # the tension table spans [0, 32 × total weight]
TENSION_GRID_POINTS: int = 1024
# the link's sections for its kinetic energy (link.inertia, our extension): composite Gauss-Legendre on
# [0, 1], panels graded towards the clamp (the tensioned shape's boundary layer, width sqrt(EI/T))
INERTIA_EDGES: tuple[float, ...] = (0.0, 1.0 / 64.0, 1.0 / 16.0, 0.25, 0.5, 0.75, 1.0)
INERTIA_ORDER: int = 6  # Gauss points per panel
INERTIA_NODES: int = (len(INERTIA_EDGES) - 1) * INERTIA_ORDER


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
        dphi2: (1 + n, N) φ'² (1/m²) at the nodes of the exact-shortening rule: row 0 on [0, L_a],
            row 1 + i on [0, s_i]; None unless the LinkModel uses ``axial_shortening="exact"``.
        dphi2_max: max over [0, L_a] of φ'² (1/m²) (NaN with ``dphi2`` None); ρ dphi2_max < 1 is required.
        sec_phi, sec_dphi2, sec_c: (N_s,) φ, φ'² (1/m²) and C(s) = ∫0^s φ'² (1/m, by the sections' own
            cumulative rule) at the link's mass sections s_j = L_a x_j (:func:`inertia_rule`; the
            link's kinetic energy, our extension).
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
    dphi2: np.ndarray | None = None
    dphi2_max: float = math.nan
    sec_phi: np.ndarray | None = None
    sec_dphi2: np.ndarray | None = None
    sec_c: np.ndarray | None = None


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


_SERIES_TERMS = 15
_SERIES_CACHE: dict[tuple[tuple[int, ...], bytes], np.ndarray] = {}


def _series_powers(x: np.ndarray) -> np.ndarray:
    """E[..., n] = xⁿ / n! for n = 0 .. 2 J + 1 (J = series terms), memoised per x (a few fixed node sets)."""
    key = (x.shape, x.tobytes())
    E = _SERIES_CACHE.get(key)
    if E is None:
        E = np.empty((*x.shape, 2 * _SERIES_TERMS + 2))
        E[..., 0] = 1.0
        for n in range(1, E.shape[-1]):
            E[..., n] = E[..., n - 1] * x / n
        E.setflags(write=False)
        if len(_SERIES_CACHE) < 64:
            _SERIES_CACHE[key] = E
    return E


def _tensioned_g(x: np.ndarray, kappa: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Tensioned shape for one κ = kL >= 0 (any overall scale; x may be an array)."""
    x = np.asarray(x, dtype=float)
    if kappa <= SERIES_KAPPA:
        # g / κ² as a power series; every term carries κ^(2j-2), no cancellation for κ <= 1:
        # g = Σ_j κ^(2j-2) (t x^2j/(2j)! - x^(2j+1)/(2j+1)!), j = 1..J, and its x-derivatives
        t = math.tanh(kappa) / kappa if kappa > 0.0 else 1.0
        kp = (kappa * kappa) ** np.arange(_SERIES_TERMS)
        E = _series_powers(x)
        top = 2 * _SERIES_TERMS + 2
        g = t * (E[..., 2:top:2] @ kp) - E[..., 3:top:2] @ kp
        g1 = t * (E[..., 1:top - 1:2] @ kp) - E[..., 2:top:2] @ kp
        g2 = t * (E[..., 0:top - 2:2] @ kp) - E[..., 1:top - 1:2] @ kp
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


def _axial_rule(levels: int = AXIAL_RULE_LEVELS, tip_levels: int = AXIAL_RULE_TIP_LEVELS,
                order: int = AXIAL_RULE_ORDER) -> tuple[np.ndarray, np.ndarray]:
    """Composite Gauss-Legendre nodes/weights on [0, 1] for the exact shortening (our extension of eq. 5).

    Graded geometrically towards 0 (the tensioned shape's boundary layer) and towards 1 (where φ'²
    has its maximum, so 1 - ρ φ'² is smallest).
    """
    lo_edges = [2.0**-k for k in range(levels, 1, -1)]
    hi_edges = [1.0 - 2.0**-k for k in range(2, tip_levels + 1)]
    edges = np.array([0.0, *lo_edges, 0.5, *hi_edges, 1.0])
    xg, wg = np.polynomial.legendre.leggauss(order)
    lo, hi = edges[:-1, None], edges[1:, None]
    x = (lo + 0.5 * (hi - lo) * (xg + 1.0)).ravel()
    w = (0.5 * (hi - lo) * wg).ravel()
    return x, w


def inertia_rule() -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The link's mass sections on [0, 1] (its kinetic energy, our extension): (x, w, A, widths).

    x, w (N_s,): composite Gauss-Legendre nodes and weights (panels :data:`INERTIA_EDGES`,
    :data:`INERTIA_ORDER` points each; Σ w = 1). A (order, order): the cumulative rule on the reference
    panel [0, 1], ∫0^{x_j} f ≈ Σ_k A_jk f(x_k) (the Lagrange interpolant through the panel's nodes,
    integrated), so the axial shortening f_s(ρ) = ∫0^s (...) is known at every section from the integrands at
    the sections themselves. widths (panels,).
    """
    order = INERTIA_ORDER
    t, wg = np.polynomial.legendre.leggauss(order)
    V = np.polynomial.legendre.legvander(t, order - 1)  # V[j, n] = P_n(t_j)
    coef = np.linalg.inv(V)  # column k: Legendre coefficients of the Lagrange basis ℓ_k
    A = np.empty((order, order))
    for k in range(order):
        ci = np.polynomial.legendre.legint(coef[:, k], lbnd=-1.0)
        A[:, k] = 0.5 * np.polynomial.legendre.legval(t, ci)  # dx = dt / 2 on [0, 1]
    edges = np.array(INERTIA_EDGES)
    widths = np.diff(edges)
    x = (edges[:-1, None] + widths[:, None] * 0.5 * (t[None, :] + 1.0)).ravel()
    w = (widths[:, None] * 0.5 * wg[None, :]).ravel()
    return x, w, A, widths


_XQ, _WQ = _graded_rule()
_XA, _WA = _axial_rule()
_XS, _WS, _AS, _PW = inertia_rule()
# tension tables are pure functions of (L, EI, hanging weight, marker arclengths): built once per process
_TABLE_CACHE: dict[tuple, np.ndarray] = {}


class LinkModel:
    """The link of a rig with one assumed mode shape (eqs. 3-5, 8, 43, 45).

    Args:
        rig: the rig (uses link_length, link_ei, body_size[2], marker_arclengths, total_mass, gravity).
        mode_shape: one of :data:`MODE_SHAPES`; ``None`` takes ``rig.link_mode_shape``.
        axial_shortening: one of :data:`AXIAL_SHORTENINGS`: ``second_order`` (the paper's eq. 5) or
            ``exact`` (our extension of eq. 5, see the module doc); ``None`` takes
            ``rig.link_axial_shortening``.
    """

    def __init__(self, rig: RigParams, mode_shape: str | None = None, *,
                 axial_shortening: str | None = None) -> None:
        name = rig.link_mode_shape if mode_shape is None else mode_shape
        if name not in MODE_SHAPES:
            raise ModelError(f"unknown link mode shape {name!r}; expected one of {list(MODE_SHAPES)}")
        axial = getattr(rig, "link_axial_shortening", "second_order") if axial_shortening is None else axial_shortening
        if axial not in AXIAL_SHORTENINGS:
            raise ModelError(f"unknown axial shortening {axial!r}; expected one of {list(AXIAL_SHORTENINGS)}")
        self.axial_shortening: str = axial
        self.axial_exact: bool = axial == "exact"
        self.rig = rig
        self.mode_shape: str = name
        self.length: float = float(rig.link_length)
        self.ei: float = float(rig.link_ei)
        self.root_z: float = 0.5 * float(rig.body_size[2])
        self.arclengths: np.ndarray = np.array(rig.marker_arclengths, dtype=float)
        self.hanging_tension: float = float(rig.total_mass * np.linalg.norm(rig.gravity))
        self.tension_dependent: bool = name == "tensioned"
        # exact-shortening rule (our extension of eq. 5): row 0 on [0, L], row 1 + i on [0, s_i]
        self._ax_w: np.ndarray = np.concatenate(([self.length], self.arclengths))[:, None] * _WA[None, :]
        self._ax_w_tip: np.ndarray = np.ascontiguousarray(self._ax_w[0])
        self._ax_w_mean: np.ndarray = self.length * _WA * (1.0 - _XA)  # (1/L) ∫0^L (L - σ) (.) dσ
        self._ax_w2: np.ndarray = np.vstack((self._ax_w_tip, self._ax_w_mean))
        self._ax_m_last: tuple | None = None
        if self.tension_dependent:
            tmax = TENSION_GRID_FACTOR * self.hanging_tension
            grid = np.concatenate(([0.0], np.geomspace(1e-5 * self.hanging_tension, tmax, TENSION_GRID_POINTS - 1)))
            key = (self.length, self.ei, self.hanging_tension, tuple(self.arclengths.tolist()))
            table = _TABLE_CACHE.get(key)
            if table is None:
                table = cached_table("coeffs", key, lambda: np.array([self._coeff_vector(float(t)) for t in grid]))
                table.setflags(write=False)
                _TABLE_CACHE[key] = table
            self._tgrid = grid
            self._table = table
            self._dtable = np.diff(self._table, axis=0)
            self.tension_max: float = float(grid[-1])
            if self.axial_exact:
                akey = (*key, "axial", _XA.size)
                atab = _TABLE_CACHE.get(akey)
                if atab is None:
                    atab = cached_table("axial", akey, lambda: np.array([self._axial_vector(float(t)) for t in grid]))
                    atab.setflags(write=False)
                    _TABLE_CACHE[akey] = atab
                self._ax_table = atab  # (nT, 1 + (1 + n) N): [dphi2_max, dphi2 rows...]
                self._ax_dtable = np.diff(atab, axis=0)
        else:
            v = self._coeff_vector(0.0)
            self._fixed = self._make_coeffs(v, 0.0, self._axial_vector(0.0) if self.axial_exact else None)
            self.tension_max = math.inf
        # the hot paths (dyn_coeffs, dphi2_max, dyn_axial, kinematics) run the numba kernels on these tables
        self._kernel_arrays: tuple = model_arrays(self)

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
        phs, d1s, _ = self.shape(L * _XS, tension)  # the mass sections (link.inertia)
        ds = d1s * d1s
        return np.concatenate(([c_tip, h1, h2, phi_mean, c_mean], phi_m, c_m, phs, ds, self._cumulative(ds)))

    def _cumulative(self, h: np.ndarray) -> np.ndarray:
        """∫0^{s_j} h (N_s,) at the mass sections from h at the sections (:func:`inertia_rule`), units of h × m."""
        L = self.length
        H = h.reshape(_PW.size, INERTIA_ORDER)
        panel = (H @ _WS[:INERTIA_ORDER] / _PW[0])  # Σ_k ŵ_k h_k per panel (reference weights)
        base = np.concatenate(([0.0], np.cumsum(_PW * panel)[:-1]))
        return (L * (base[:, None] + _PW[:, None] * (H @ _AS.T))).ravel()

    def _axial_vector(self, tension: float) -> np.ndarray:
        """[max φ'², φ'² at the exact-shortening nodes (row 0 on [0, L], then [0, s_i])...] at one tension."""
        s = np.concatenate(([self.length], self.arclengths))[:, None] * _XA[None, :]
        d1 = self.shape(s, tension)[1]
        d1_tip = float(self.shape(self.length, tension)[1])  # φ' is largest at the (moment-free) tip
        d2 = d1 * d1
        return np.concatenate(([max(d1_tip * d1_tip, float(d2.max()))], d2.ravel()))

    def _make_coeffs(self, v: np.ndarray, tension: float, ax: np.ndarray | None = None) -> LinkCoeffs:
        n = self.arclengths.size
        phi_m = np.array(v[5 : 5 + n])
        c_m = np.array(v[5 + n : 5 + 2 * n])
        phi_m.setflags(write=False)
        c_m.setflags(write=False)
        dphi2, dmax = None, math.nan
        if ax is not None:
            dphi2 = np.array(ax[1:]).reshape(1 + n, _XA.size)
            dphi2.setflags(write=False)
            dmax = float(ax[0])
        ns = INERTIA_NODES
        o = 5 + 2 * n
        sec = [np.array(v[o + k * ns:o + (k + 1) * ns]) for k in range(3)]
        for x in sec:
            x.setflags(write=False)
        return LinkCoeffs(
            c_tip=float(v[0]), h1=float(v[1]), h2=float(v[2]), phi_m=phi_m, c_m=c_m,
            phi_mean=float(v[3]), c_mean=float(v[4]), tension=float(tension), dphi2=dphi2, dphi2_max=dmax,
            sec_phi=sec[0], sec_dphi2=sec[1], sec_c=sec[2],
        )

    def coeffs(self, tension: float = 0.0) -> LinkCoeffs:
        """The shape's coefficients (constant unless ``mode_shape == "tensioned"``).

        For ``tensioned``: interpolated linearly in T from the per-rig table; T < 0 -> 0,
        T > :attr:`tension_max` -> clamped. ``tension`` in N.
        """
        if not self.tension_dependent:
            return self._fixed
        t = self._clamp_tension(tension)
        i, w = kernel.interp_index(self._tgrid, t)
        v = self._table[i] + w * self._dtable[i]
        ax = self._ax_table[i] + w * self._ax_dtable[i] if self.axial_exact else None
        return self._make_coeffs(v, t, ax)

    def coeffs_exact(self, tension: float = 0.0) -> LinkCoeffs:
        """As :meth:`coeffs` but by quadrature at exactly ``tension`` (N), no table."""
        if not self.tension_dependent:
            return self._fixed
        t = max(float(tension), 0.0)
        return self._make_coeffs(self._coeff_vector(t), t, self._axial_vector(t) if self.axial_exact else None)

    def _clamp_tension(self, tension: float) -> float:
        t = float(tension)
        if not math.isfinite(t):
            raise ModelError(f"link tension must be finite, got {tension!r}")
        return min(max(t, 0.0), self.tension_max)

    def dyn_coeffs(self, tension: float) -> tuple[float, float, float, float, float]:
        """Hot path: (c_tip, h1, h2, phi_mean, c_mean) as floats at ``tension`` (N, clamped); the kernel."""
        return kernel.dyn_coeffs(self._kernel_arrays, float(tension))

    # -- exact axial shortening (our extension of eq. 5) ---------------------------------------
    # One rule for f_s(ρ) = ∫0^s (sqrt(1 - ρ φ'²) - 1) dσ and its ρ-derivatives: the integrands at
    # the rule's nodes come from _integrands (after _feasible); the callers only weight and sum them.
    def _infeasible(self, rho: float, dmax: float) -> ModelError:
        return ModelError(
            f"link bent beyond its length: rho = a^2 + b^2 = {rho:.6g} m^2, rho * max phi'^2 = {rho * dmax:.6g} >= 1 "
            "(exact axial shortening; the inextensible link would have to stretch)")

    def _feasible(self, rho: float, dmax: float) -> None:
        """ModelError unless ρ max φ'² < 1."""
        if not rho * dmax < 1.0:
            raise self._infeasible(rho, dmax)

    @staticmethod
    def _integrands(x: np.ndarray, d: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Integrands of (-f, -2 f', -4 f'') at x = ρ φ'², d = φ'²: 1 - sqrt(1 - x), d / √(1 - x), d² / (1 - x)^1.5."""
        y = 1.0 - x
        sq = np.sqrt(y)
        g1 = d / sq
        return x / (1.0 + sq), g1, g1 * d / y

    def dphi2_max(self, tension: float) -> float:
        """Hot path: max φ'² (1/m²) at ``tension`` (N, clamped like :meth:`dyn_coeffs`), as ``coeffs(T).dphi2_max``.

        NaN unless ``axial_shortening == "exact"`` (the only shortening that needs it).
        """
        return kernel.dphi2_max(self._kernel_arrays, float(tension))

    def dyn_axial(self, tension: float, rho: float) -> tuple[float, float, float, float, float]:
        """Hot path of the ``exact`` shortening at one sample (our extension of eq. 5); the kernel.

        Args:
            tension: T (N, clamped like :meth:`dyn_coeffs`; ignored unless ``tensioned``).
            rho: ρ = a² + b² (m²).

        Returns:
            ``(u_tip, c_tip, c2_tip, u_mean, c_mean)`` as floats: u_tip = f_La(ρ) (m), c_tip =
            -2 f_La'(ρ) (1/m; the ``c`` of H's third row, eq. 43a), c2_tip = -4 f_La''(ρ) (1/m³),
            u_mean = (1/L_a) ∫ f_s(ρ) ds (m; link weight r̄_z) and c_mean = -2 u_mean'(ρ) (1/m).
            As ρ -> 0 they tend to (-½ ρ c_tip, c_tip, ∫φ'⁴, -½ ρ c_mean, c_mean) of eq. (5).
            Raises ModelError if ρ max φ'² >= 1.
        """
        out = np.empty(5)
        if not kernel.dyn_axial(self._kernel_arrays, float(tension), float(rho), out):
            raise self._infeasible(float(rho), self.dphi2_max(tension))
        u, c, c2, um, cm = out.tolist()
        return u, c, c2, um, cm

    def shortening(self, co: LinkCoeffs, rho: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The axial shortening u = f(ρ) and its ρ-derivatives, at the tip, the markers and on average.

        Rows ``[tip (s = L_a), marker s_1, ..., marker s_n, mean over s]``; ρ = a² + b² (m²).
        ``second_order`` (eq. 5): f = -½ ρ C(s), f' = -½ C(s), f'' = 0. ``exact`` (our extension
        of eq. 5): f_s(ρ) = ∫0^s (sqrt(1 - ρ φ'²) - 1) dσ and its derivatives by the fixed rule
        (ModelError if ρ max φ'² >= 1). Returns (f (m), f' (1/m), f'' (1/m³)), each (n + 2,).
        """
        rho = float(rho)
        if not self.axial_exact:
            C = np.concatenate(([co.c_tip], co.c_m, [co.c_mean]))
            return -0.5 * C * rho, -0.5 * C, np.zeros_like(C)
        D = self._dphi2(co)
        self._feasible(rho, co.dphi2_max)
        g, g1, g2 = self._integrands(rho * D, D)
        f = -np.einsum("ij,ij->i", self._ax_w, g)
        f1 = -0.5 * np.einsum("ij,ij->i", self._ax_w, g1)
        f2 = -0.25 * np.einsum("ij,ij->i", self._ax_w, g2)
        wm = self._ax_w_mean
        return (np.append(f, -(wm @ g[0])), np.append(f1, -0.5 * (wm @ g1[0])), np.append(f2, -0.25 * (wm @ g2[0])))

    @staticmethod
    def _dphi2(co: LinkCoeffs) -> np.ndarray:
        if co.dphi2 is None:
            raise ModelError("these LinkCoeffs carry no exact-shortening nodes; take them from coeffs() of a "
                             "LinkModel with axial_shortening='exact'")
        return co.dphi2

    def tip_axial(self, co: LinkCoeffs, rho: float) -> tuple[float, float, float]:
        """(f_La(ρ), -2 f_La'(ρ), -4 f_La''(ρ)) for the ``exact`` shortening (our extension of eq. 5)."""
        d = self._dphi2(co)[0]
        self._feasible(rho, co.dphi2_max)
        g0, g1, g2 = self._integrands(rho * d, d)
        w = self._ax_w_tip
        return -float(w @ g0), float(w @ g1), float(w @ g2)

    def _axial_markers(self, co: LinkCoeffs, rho: float) -> tuple[np.ndarray, np.ndarray]:
        """(f_si(ρ), -2 f_si'(ρ)) (n,) at the marker arclengths (exact shortening).

        The last (co, ρ) is memoised: the marker fit asks for positions and Jacobian at the same point.
        """
        last = self._ax_m_last
        if last is not None and last[0] is co and last[1] == rho:
            return last[2], last[3]
        D = self._dphi2(co)[1:]
        self._feasible(rho, co.dphi2_max)
        g0, g1, _ = self._integrands(rho * D, D)
        s = self.arclengths
        f = -(g0 @ _WA) * s
        c = (g1 @ _WA) * s
        f.setflags(write=False)
        c.setflags(write=False)
        self._ax_m_last = (co, rho, f, c)  # one tuple store: safe to share between threads
        return f, c

    def _axial_mean(self, co: LinkCoeffs, rho: float) -> tuple[float, float]:
        """((1/L) ∫ f_s(ρ) ds, -2 d/dρ of it) for the link weight (exact shortening)."""
        d = self._dphi2(co)[0]
        self._feasible(rho, co.dphi2_max)
        g0, g1, _ = self._integrands(rho * d, d)
        w = self._ax_w_mean
        return -float(w @ g0), float(w @ g1)

    # -- the link's mass sections (its kinetic energy, link.inertia; our extension) -------------
    def sections(self, co: LinkCoeffs, rho: float) -> tuple[np.ndarray, ...]:
        """The link's mass sections at ρ = a² + b² (m²): (s, w, φ, u, u', u''), each (N_s,).

        s = L_a x_j (m) and w_j (Σ w = 1, the share of the distributed mass) from :func:`inertia_rule`;
        φ(s_j); the axial shortening u = f_s(ρ) (m) and its ρ-derivatives u' (1/m), u'' (1/m³) at s_j:
        ``second_order`` (eq. 5) u = -½ ρ C(s_j), u' = -½ C(s_j), u'' = 0; ``exact`` (our extension of eq.
        5) the integrands 1 - sqrt(1 - ρ φ'²), φ'²/sqrt(1 - ρ φ'²), φ'⁴/(1 - ρ φ'²)^{3/2} at the sections,
        integrated to each s_j by the sections' cumulative rule. A section at arclength s sits at
        p(s) = [φ a, φ b, Lz/2 + s + u] (body axes) with ∂p/∂(a, b) = [[φ, 0], [0, φ], [2 a u', 2 b u']].
        """
        if co.sec_phi is None or co.sec_dphi2 is None or co.sec_c is None:
            raise ModelError("these LinkCoeffs carry no mass sections")
        s = self.length * _XS
        rho = float(rho)
        if not self.axial_exact:
            C = co.sec_c
            return s, _WS, co.sec_phi, -0.5 * rho * C, -0.5 * C, np.zeros_like(C)
        self._feasible(rho, co.dphi2_max)
        d = co.sec_dphi2
        g0, g1, g2 = self._integrands(rho * d, d)
        return s, _WS, co.sec_phi, -self._cumulative(g0), -0.5 * self._cumulative(g1), -0.25 * self._cumulative(g2)

    # -- kinematics ---------------------------------------------------------------------------
    def kinematics(self, tension: float, ab: ArrayLike) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Hot path: (R_e (3,), H (3, 2), p(s_i) (n, 3), ∂p(s_i)/∂(a, b) (n, 3, 2)) at (T, a, b), body axes.

        The same quantities as :meth:`tip_position`, :meth:`tip_jacobian`, :meth:`marker_positions` and
        :meth:`marker_jacobian` of ``coeffs(tension)`` (eqs. 5, 8, 43a; the exact shortening's tip and
        marker integrals in one evaluation of the rule), without building the coefficients; the kernel.
        """
        a, b = (float(v) for v in np.asarray(ab, dtype=float).reshape(2))
        n = self.arclengths.size
        Re, H, r, J = np.empty(3), np.empty((3, 2)), np.empty((n, 3)), np.empty((n, 3, 2))
        if not kernel.kinematics(self._kernel_arrays, float(tension), a, b, Re, H, r, J):
            raise self._infeasible(a * a + b * b, self.dphi2_max(tension))
        return Re, H, r, J

    def tip_position(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """R_e^B (3,) m, eq. (8), body axes, incl. the root [0, 0, Lz/2]; ab (2,) m.

        z = Lz/2 + L_a + u(L_a): u of eq. (5), or f_La(ρ) for ``exact`` (our extension).
        """
        a, b = np.asarray(ab, dtype=float).reshape(2)
        if self.axial_exact:
            return np.array([a, b, self.root_z + self.length + self.tip_axial(co, a * a + b * b)[0]])
        return np.array([a, b, self.root_z + self.length - 0.5 * co.c_tip * (a * a + b * b)])

    def tip_jacobian(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """H = [∂R_e^B/∂a, ∂R_e^B/∂b] (3, 2), dimensionless; ab (2,) m.

        Third row [-c a, -c b]: c = C(L_a) (eq. 5), or c = -2 f_La'(ρ) for ``exact``.
        """
        a, b = np.asarray(ab, dtype=float).reshape(2)
        c = self.tip_axial(co, a * a + b * b)[1] if self.axial_exact else co.c_tip
        return np.array([[1.0, 0.0], [0.0, 1.0], [-c * a, -c * b]])

    def tip_acceleration_bias(self, co: LinkCoeffs, ab: ArrayLike, ab_dot: ArrayLike) -> np.ndarray:
        """d²R_e^B/dt² - H (ä, b̈) (3,) m/s²: the velocity-quadratic term of eq. (45c) in (a, b).

        [0, 0, -c (ȧ² + ḃ²)] for eq. (5); [0, 0, 2 f' (ȧ² + ḃ²) + 4 f'' (a ȧ + b ḃ)²] for ``exact``.
        """
        a, b = np.asarray(ab, dtype=float).reshape(2)
        ad, bd = np.asarray(ab_dot, dtype=float).reshape(2)
        if self.axial_exact:
            _, c, c2 = self.tip_axial(co, a * a + b * b)
            return np.array([0.0, 0.0, -c * (ad * ad + bd * bd) - c2 * (a * ad + b * bd) ** 2])
        return np.array([0.0, 0.0, -co.c_tip * (ad * ad + bd * bd)])

    def marker_positions(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """Points p(s_i) (n, 3) m at the marker arclengths, body axes; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        out = np.empty((self.arclengths.size, 3))
        out[:, 0] = co.phi_m * a
        out[:, 1] = co.phi_m * b
        if self.axial_exact:
            out[:, 2] = self.root_z + self.arclengths + self._axial_markers(co, a * a + b * b)[0]
        else:
            out[:, 2] = self.root_z + self.arclengths - 0.5 * co.c_m * (a * a + b * b)
        return out

    def marker_jacobian(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """∂p(s_i)/∂(a, b) (n, 3, 2), dimensionless; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        n = self.arclengths.size
        c = self._axial_markers(co, a * a + b * b)[1] if self.axial_exact else co.c_m
        out = np.zeros((n, 3, 2))
        out[:, 0, 0] = co.phi_m
        out[:, 1, 1] = co.phi_m
        out[:, 2, 0] = -c * a
        out[:, 2, 1] = -c * b
        return out

    def mean_position(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """r̄(a, b) (3,) m: the mean over s of p(s), body axes (the link's centre of weight)."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        if self.axial_exact:
            zb = self.root_z + 0.5 * self.length + self._axial_mean(co, a * a + b * b)[0]
        else:
            zb = self.root_z + 0.5 * self.length - 0.5 * co.c_mean * (a * a + b * b)
        return np.array([co.phi_mean * a, co.phi_mean * b, zb])

    def mean_jacobian(self, co: LinkCoeffs, ab: ArrayLike) -> np.ndarray:
        """∂r̄/∂(a, b) (3, 2), dimensionless; ab (2,) m."""
        a, b = np.asarray(ab, dtype=float).reshape(2)
        c = self._axial_mean(co, a * a + b * b)[1] if self.axial_exact else co.c_mean
        return np.array([[co.phi_mean, 0.0], [0.0, co.phi_mean], [-c * a, -c * b]])
