"""The one error class of :mod:`flexmanip_estimator.model`."""

from __future__ import annotations


class ModelError(ValueError):
    """Inadmissible input to the model (non-finite, wrong shape, unknown mode shape) or a failed solve."""
