"""The model tuple M of :mod:`flexmanip_estimator.estimation.kernel.model`, built from a ContactModel or LinkModel.

Plain numpy: the arrays are the tables :class:`~flexmanip_estimator.model.link.LinkModel` already
builds (tension grid, coefficient and exact-shortening tables, the rule's weights), as C-contiguous,
writable float64 arrays (copied where they are not: numba types a read-only array differently, and
the per-process table cache is read-only), and the ContactModel's constants ``_K``. The layout of
every member is documented at the top of ``model.py``.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np

from flexmanip_estimator.estimation.kernel.model import (
    K_SIZE,
    LK_C_MEAN,
    LK_C_TIP,
    LK_DPHI2_MAX,
    LK_EI,
    LK_EXACT,
    LK_H1,
    LK_H2,
    LK_HANGING,
    LK_LENGTH,
    LK_NMARK,
    LK_PHI_MEAN,
    LK_QMAX,
    LK_ROOT_Z,
    LK_SIZE,
    LK_TDEP,
    LK_TMAX,
    MODEL_T,
    ModelArrays,
)

if TYPE_CHECKING:
    from flexmanip_estimator.model.dynamics import ContactModel
    from flexmanip_estimator.model.link import LinkModel

__all__ = ["MODEL_T", "model_arrays"]

_ATTR = "_kernel_arrays"  # the memo on the model object


def _c(x: np.ndarray) -> np.ndarray:
    """``x`` itself if a writable C-contiguous float64 array, else such a copy (the tables are shared)."""
    if x.dtype == np.float64 and x.flags.c_contiguous and x.flags.writeable:
        return x
    return np.array(x, dtype=np.float64, order="C", copy=True)


def _link_arrays(link: LinkModel) -> tuple[np.ndarray, ...]:
    """(lk, tgrid, ctab, cdtab, atab, adtab, wa, axw2, arcl) of a link (see model.py)."""
    from flexmanip_estimator.model import link as link_mod  # model.link imports this module: late

    lk = np.zeros(LK_SIZE)
    lk[LK_LENGTH] = link.length
    lk[LK_EI] = link.ei
    lk[LK_ROOT_Z] = link.root_z
    lk[LK_HANGING] = link.hanging_tension
    lk[LK_TMAX] = link.tension_max
    lk[LK_TDEP] = 1.0 if link.tension_dependent else 0.0
    lk[LK_EXACT] = 1.0 if link.axial_exact else 0.0
    lk[LK_NMARK] = link.arclengths.size
    lk[LK_QMAX] = 0.9 * link.length
    lk[LK_DPHI2_MAX] = math.nan
    if link.tension_dependent:
        tgrid = _c(link._tgrid)
        ctab, cdtab = _c(link._table), _c(link._dtable)
        if link.axial_exact:
            atab, adtab = _c(link._ax_table), _c(link._ax_dtable)
    else:
        f = link._fixed
        lk[LK_C_TIP], lk[LK_H1], lk[LK_H2], lk[LK_PHI_MEAN], lk[LK_C_MEAN] = f.c_tip, f.h1, f.h2, f.phi_mean, f.c_mean
        tgrid = np.array([0.0, 1.0])  # never read: fixed shapes take row 0 with w = 0
        assert f.sec_phi is not None and f.sec_dphi2 is not None and f.sec_c is not None
        row = np.concatenate(([f.c_tip, f.h1, f.h2, f.phi_mean, f.c_mean], f.phi_m, f.c_m,
                              f.sec_phi, f.sec_dphi2, f.sec_c))  # then the mass sections (link.inertia)
        ctab, cdtab = _c(np.vstack((row, row))), np.zeros((1, row.size))
        if link.axial_exact:
            assert f.dphi2 is not None
            lk[LK_DPHI2_MAX] = f.dphi2_max
            arow = np.concatenate(([f.dphi2_max], f.dphi2.ravel()))
            atab, adtab = _c(np.vstack((arow, arow))), np.zeros((1, arow.size))
    if not link.axial_exact:
        atab, adtab = np.zeros((2, 1)), np.zeros((1, 1))
    return (lk, tgrid, ctab, cdtab, atab, adtab, _c(link_mod._WA), _c(link._ax_w2), _c(link.arclengths))


def model_arrays(model: ContactModel | LinkModel) -> ModelArrays:
    """The tuple M = (lk, tgrid, ctab, cdtab, atab, adtab, wa, axw2, arcl, K) of ``model`` (memoised on it).

    A bare :class:`LinkModel` gets K full of NaN: only the link kernels (not ``core``/``solve``) may use it.
    """
    M = getattr(model, _ATTR, None)
    if M is not None:
        return M
    from flexmanip_estimator.model.link import LinkModel

    if isinstance(model, LinkModel):
        K = np.full(K_SIZE, math.nan)
        M = (*_link_arrays(model), K)
    else:
        K = _c(model._K)
        assert K.size == K_SIZE
        M = (*model_arrays(model.link)[:9], K)  # the link's arrays, shared
    setattr(model, _ATTR, M)
    return M
