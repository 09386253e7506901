"""The one error class of :mod:`flexmanip_estimator.model`."""

from __future__ import annotations

import numpy as np


class ModelError(ValueError):
    """Inadmissible input to the model (non-finite, wrong shape, unknown mode shape) or a failed solve."""


# What a solve may raise for a degenerate state, refused as ill_conditioned by the estimators
# (ArithmeticError: ZeroDivisionError / OverflowError / FloatingPointError of a degenerate solve).
MODEL_ERRORS: tuple[type[BaseException], ...] = (ModelError, np.linalg.LinAlgError, ArithmeticError)
