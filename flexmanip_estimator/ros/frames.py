"""The axes the estimate is published in (``output_frame``): world, or body for controllers that work in body axes.

The estimator's contract is λ in world; :class:`OutputFrame` rotates it into body axes with the
estimator's own body rotation at the wrench's stamp (``Estimate.body_rotation``, body -> world), so
λ_body = Rᵀ λ. Only the published estimate changes: ``~/contact_state`` stays in world (the contact
normal is the stand's), and the replay scores λ in world whatever the setting.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np


class OutputFrame:
    """``output_frame`` of the node's parameters: the estimate's ``frame_id`` and its force in those axes."""

    def __init__(self, values: Mapping[str, Any]) -> None:
        self.body = values["output_frame"] == "body"
        self.frame_id = str(values["frames.body" if self.body else "frames.world"])

    def force(self, est: Any, lam: list[float]) -> list[float]:
        """λ (``lam``, world, as a list) in the published axes; ValueError if body axes lack a rotation."""
        if not self.body:
            return lam
        R = getattr(est, "body_rotation", None)
        if R is None:
            raise ValueError("output_frame body: the estimate carries no body rotation")
        r = R.tolist()  # Rᵀ λ on floats: three dot products, cheaper than numpy at 1 kHz
        return [r[0][i] * lam[0] + r[1][i] * lam[1] + r[2][i] * lam[2] for i in range(3)]

    def sigma(self, est: Any) -> list[float] | None:
        """1σ of λ per axis (N) in the published axes, from ``Estimate.lam_cov``; None without a usable covariance.

        None when the estimator gives none (the naive baseline), when it is not finite, or when this estimate's
        covariance was not its own (``lam_cov_fresh`` False): the caller warns and publishes no σ for it.
        """
        C = getattr(est, "lam_cov", None)
        if C is None or not getattr(est, "lam_cov_fresh", True):
            return None
        C = np.asarray(C, dtype=float)
        if self.body:
            R = getattr(est, "body_rotation", None)
            if R is None:
                return None
            C = R.T @ C @ R
        d = np.diagonal(C)
        if not (np.isfinite(d).all() and (d >= 0.0).all()):
            return None
        return [math.sqrt(float(v)) for v in d]
