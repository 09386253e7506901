"""A bent, moving filter mean for the kernel tests (test_kernel_filter.py, test_lam_cov.py): one copy of it."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from flexmanip_estimator.estimation.kernel import layout as L


def moving_mean(contact_point) -> np.ndarray:
    """The mean ``X`` (``L.M_SIZE``): tilted body, bent link (a, b) = (30, −20) mm, rotating, bending; P_C given."""
    X = np.zeros(L.M_SIZE)
    X[L.M_R:L.M_R + 9] = Rotation.from_rotvec([0.2, -0.15, 0.4]).as_matrix().ravel()
    X[L.M_AB:L.M_AB + 2] = (0.03, -0.02)
    X[L.M_W:L.M_W + 3] = (0.4, -0.3, 0.2)
    X[L.M_ABD:L.M_ABD + 2] = (0.05, 0.02)
    X[L.M_PC:L.M_PC + 3] = contact_point
    return X
