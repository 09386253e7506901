"""The markers' model error is measured online and discounted (issue 21, eq. MK of docs/model.md).

A marker is predicted from the first assumed mode, p_i = P_C + R (r_i(a, b) − R_e(a, b)) (eq. 8 at s_i). A heavy
link in vigorous motion bends beyond that mode, so the markers disagree with the prediction by more than their
noise, smoothly in time (the noise trackers' third differences do not see it). Taken at their noise alone, the
markers then pull (a, b) and the modal rates, and through the velocity products λ_z. ``filter.update_markers``
matches the accepted markers' innovations, E[ν νᵀ] = H P Hᵀ + (σ_m² + r_mk) I (Myers & Tapley 1976), and adds
the running r_mk to their variance.

Here bags/vigorous's markers get a smooth shape error beyond the first mode: a 5 Hz sinusoid of amplitude
``AMP`` per marker and axis, random phases (variance AMP² / 2 per axis, 3x the markers' 0.2 mm noise variance).
Measured 2026-12-18 (first 4 s, after 1.5 s): r_mk −2e-10 m² without the shape error, 1.19e-7 m² with it (injected
1.25e-7); λ_z RMSE against the truth 6.91 → 7.01 mN with the shape error, and 6.91 → 12.90 mN at 935a307, before
eq. MK (the marker variance its noise alone): the last assert fails there.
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
AMP, HZ = 5e-4, 5.0
SIG_M = 2e-4  # bags/vigorous.sim.yaml marker_sigma

pytestmark = pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="bags/vigorous not bundled")


class _Shaped(Estimator):
    """The Estimator with a smooth shape error on the markers; records r_mk and λ at every wrench."""

    def __init__(self, rig: RigParams, params: Any, amp: float) -> None:
        super().__init__(rig, params)
        self.amp = amp
        self.t0: int | None = None
        self.phase: np.ndarray | None = None
        self.ex: list[tuple[int, float]] = []

    def on_markers(self, stamp_ns: int, points: Any, frame_id: str | None = None) -> Any:
        p = np.array(points, dtype=float)
        if self.t0 is None:
            self.t0 = stamp_ns
            self.phase = np.random.default_rng(21).uniform(0.0, 2.0 * math.pi, p.shape)
        assert self.phase is not None
        p += self.amp * np.sin(2.0 * math.pi * HZ * (stamp_ns - self.t0) * 1e-9 + self.phase)
        return super().on_markers(stamp_ns, p, frame_id)

    def on_wrench(self, stamp_ns: int, frame_id: str, force: Any, torque: Any) -> Any:
        out = super().on_wrench(stamp_ns, frame_id, force, torque)
        self.ex.append((stamp_ns, float(self._kernel.F[KL.F_MK_EX])))
        return out


def _run(amp: float) -> tuple[float, float]:
    """(median r_mk after 1.5 s, m²; λ_z RMSE against the bag's truth after 1.5 s, N)."""
    params = load_params_file(BAG.with_name("vigorous.params.yaml"))
    est = _Shaped(RigParams.from_params(params), params, amp)
    data = core.run_replay(BAG, params, tare_window_s=0.5, until_s=UNTIL_S, estimators={"model": est})
    ex = np.array(est.ex)
    t = (ex[:, 0] - ex[0, 0]) * 1e-9
    tr = data.tracks["model"]
    assert data.truth is not None
    idx = np.searchsorted(data.truth.stamps, tr.stamps)
    ok = (idx < len(data.truth.stamps)) & (tr.stamps >= ex[0, 0] + 1.5e9)
    ok &= data.truth.stamps[np.minimum(idx, len(data.truth.stamps) - 1)] == tr.stamps
    err = tr.lam[ok, 2] - data.truth.values[idx[ok], 2]
    return float(np.median(ex[t > 1.5, 1])), float(np.sqrt(np.mean(err**2)))


def test_marker_model_error_is_measured_and_discounted() -> None:
    (ex0, rmse0), (ex1, rmse1) = _run(0.0), _run(AMP)
    print(f"r_mk {ex0:.3g} / {ex1:.3g} m² (injected {AMP**2 / 2:.3g}); "
          f"λ_z RMSE {1e3 * rmse0:.2f} / {1e3 * rmse1:.2f} mN")
    # a light link (bags/vigorous: massless) is described by its first mode: no model error beyond the noise
    assert abs(ex0) < 0.25 * SIG_M**2, f"r_mk {ex0:.3g} m² on a link the first mode describes"
    # the injected shape error is measured (the bag's own model error adds to it a little)
    assert 0.6 * AMP**2 / 2 < ex1 < 1.5 * AMP**2 / 2, f"r_mk {ex1:.3g} m², injected {AMP**2 / 2:.3g}"
    assert rmse1 < rmse0 + 2e-3, f"λ_z RMSE {1e3 * rmse0:.2f} -> {1e3 * rmse1:.2f} mN with the shape error"
