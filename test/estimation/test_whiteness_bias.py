"""A slow bias of the pose measurement does not inflate the process noise (issue 21).

The filter's white-acceleration intensity is scaled until the pose innovations are white (filter.update_pose).
An error of the measurement model that varies slowly (an error of P_C's height, the link's shape between the
markers and the pose) keeps one or two of the six innovation components correlated at every lag, and no white
q removes it. The old statistic, the lag-1 correlation pooled over the six components, then raised q for every
state; the statistic is now per component, and the mean of the middle four of the six decides.

Here bags/vigorous's pose position gets a slow height bias (0.4 mm, 0.5 Hz), as a P_C error would. Measured
2026-12-18 (first 4 s, the median process-noise scale after 1.5 s, unbiased / biased): the pooled statistic
0.000924 / 1e4 (its clamp: 1.1e7x), the trimmed mean 0.000954 / 0.00259 (2.7x).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from flexmanip_estimator.estimation.estimator import Estimator
from flexmanip_estimator.estimation.kernel import layout as KL
from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.replay import core
from flexmanip_estimator.rig import RigParams

BAG = Path(__file__).resolve().parents[2] / "bags" / "vigorous"
UNTIL_S = 4.0
BIAS_M, BIAS_HZ = 4e-4, 0.5

pytestmark = pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="bags/vigorous not bundled")


class _Biased(Estimator):
    """The Estimator with a slow height bias on the pose; records the process-noise scale at every wrench."""

    def __init__(self, rig: RigParams, params: Any, bias: float) -> None:
        super().__init__(rig, params)
        self.bias = bias
        self.t0: int | None = None
        self.q: list[tuple[int, float]] = []

    def on_pose(self, stamp_ns: int, position: Any, quat: Any, frame_id: str | None = None) -> Any:
        if self.t0 is None:
            self.t0 = stamp_ns
        s = self.bias * math.sin(2.0 * math.pi * BIAS_HZ * (stamp_ns - self.t0) * 1e-9)
        p = np.asarray(position, dtype=float) + np.array([0.0, 0.0, s])
        return super().on_pose(stamp_ns, p, quat, frame_id)

    def on_wrench(self, stamp_ns: int, frame_id: str, force: Any, torque: Any) -> Any:
        out = super().on_wrench(stamp_ns, frame_id, force, torque)
        self.q.append((stamp_ns, float(self._kernel.F[KL.F_QSCALE])))
        return out


def _median_scale(bias: float) -> float:
    params = load_params_file(BAG.with_name("vigorous.params.yaml"))
    est = _Biased(RigParams.from_params(params), params, bias)
    core.run_replay(BAG, params, tare_window_s=0.5, until_s=UNTIL_S, estimators={"model": est})
    q = np.array(est.q)
    t = (q[:, 0] - q[0, 0]) * 1e-9
    return float(np.median(q[t > 1.5, 1]))


def test_slow_pose_bias_does_not_inflate_process_noise() -> None:
    plain, biased = _median_scale(0.0), _median_scale(BIAS_M)
    assert biased <= 4.0 * plain, f"a slow pose bias raised q {biased / plain:.3g}x ({plain:.4g} -> {biased:.4g})"
