"""The paper's polar forms (q, α) of the tip kinematics (eqs. 43a-b, 45a-c), for equivalence tests only.

The package works in the Cartesian pair (a, b); these check it against the paper's equations.
"""

from __future__ import annotations

import math

import numpy as np

from flexmanip_estimator.model.link import LinkCoeffs, LinkModel


def H_qe(lm: LinkModel, co: LinkCoeffs, q: float, alpha: float) -> np.ndarray:
    """H_qe = ∂R_e^B/∂q (3,), eq. (43a) (= K1 of eq. 45a); for ``exact`` the third entry is 2 q f_La'(q²)."""
    c = lm.tip_axial(co, q * q)[1] if lm.axial_exact else co.c_tip
    return np.array([co.phi_tip * math.cos(alpha), co.phi_tip * math.sin(alpha), -q * c])


def H_alpha_e(lm: LinkModel, co: LinkCoeffs, q: float, alpha: float) -> np.ndarray:
    """H_αe = ∂R_e^B/∂α (3,) m/rad, eq. (43b) (= K2 of eq. 45b)."""
    return np.array([-co.phi_tip * q * math.sin(alpha), co.phi_tip * q * math.cos(alpha), 0.0])


K1 = H_qe  # eq. (45a): coefficient of q̈ in d²R_e^B/dt²
K2 = H_alpha_e  # eq. (45b): coefficient of α̈


def K3(lm: LinkModel, co: LinkCoeffs, q: float, alpha: float, q_dot: float, alpha_dot: float) -> np.ndarray:
    """K3 (3,) m/s², eq. (45c): the velocity-quadratic part of d²R_e^B/dt² ((2 f' + 4 f'' q²) q̇² for ``exact``)."""
    pe, sa, ca = co.phi_tip, math.sin(alpha), math.cos(alpha)
    if lm.axial_exact:
        _, c, c2 = lm.tip_axial(co, q * q)
        kz = -(c + c2 * q * q) * q_dot**2
    else:
        kz = -(q_dot**2) * co.c_tip
    return np.array([
        -pe * (2.0 * q_dot * alpha_dot * sa + q * alpha_dot**2 * ca),
        pe * (2.0 * q_dot * alpha_dot * ca - q * alpha_dot**2 * sa),
        kz,
    ])
