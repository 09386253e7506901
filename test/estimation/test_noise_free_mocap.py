"""Noise-free mocap does not break the filter (eqs. PE and PF of docs/model.md).

The noise trackers measure the mocap noise; with noise-free (or very-low-noise) mocap they settle at the floor
SIG_FLOOR = 1e-6 m, far below what the model itself does not describe (the assumed first mode, the
discretisation, the link's inertia). Before eqs. PE / PF the χ² gates then rejected nearly every pose and marker
and the filter re-initialised over and over. Here bags/vigorous is replayed with its mocap inputs replaced by the
simulator's truth at the same stamps (``validation.mocap_noise``, scale 0). Measured 2026-12-18: at 96f5072
(before) the first 8 s gave 16 re-initialisations, 87 pose and 1332 marker outliers (λ_z RMSE 8.69 mN against
7.36 at the bag's 1x noise), the whole bag 110 re-initialisations, 573 pose and 4107 marker outliers (RMSE 1.35 /
1.45 / 7.96 mN, against 5.01 / 4.73 / 8.57 at 1x); with eqs. PE / PF the first 8 s 0 re-initialisations, 0 pose
and 16 marker outliers, the whole bag 9, 46 and 48 (RMSE 1.33 / 1.40 / 7.84 mN).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flexmanip_estimator.estimation.estimator import Estimator
from flexmanip_estimator.estimation.kernel import layout as KL
from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.replay import core
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.validation.mocap_noise import MocapNoiseScaled, read_truth

BAG = Path(__file__).resolve().parents[2] / "bags" / "vigorous"
UNTIL_S = 8.0

pytestmark = pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="bags/vigorous not bundled")


def _run(scale: float | None) -> tuple[np.ndarray, dict[str, int]]:
    """(per-axis λ RMSE against the truth, N; the kernel's outlier and re-initialisation counters)."""
    params = load_params_file(BAG.with_name("vigorous.params.yaml"))
    est = Estimator(RigParams.from_params(params), params)
    model = est if scale is None else MocapNoiseScaled(est, read_truth(BAG), scale)
    data = core.run_replay(BAG, params, tare_window_s=0.5, until_s=UNTIL_S, estimators={"model": model})
    assert data.truth is not None
    tr = data.tracks["model"]
    idx = np.minimum(np.searchsorted(data.truth.stamps, tr.stamps), len(data.truth.stamps) - 1)
    ok = data.truth.stamps[idx] == tr.stamps
    err = tr.lam[ok] - data.truth.values[idx[ok]]
    ints = est._kernel.I
    counts = {"reinit": int(ints[KL.I_REINIT]), "pose_outliers": int(ints[KL.I_POSE_OUTLIERS]),
              "marker_outliers": int(ints[KL.I_MARKER_OUTLIERS]), "estimates": int(ok.sum())}
    return np.sqrt(np.mean(err**2, axis=0)), counts


def test_noise_free_mocap_keeps_the_filter() -> None:
    (r1, c1), (r0, c0) = _run(None), _run(0.0)
    print(f"1x: {np.round(1e3 * r1, 2)} mN {c1}; noise-free: {np.round(1e3 * r0, 2)} mN {c0}")
    assert c0["estimates"] >= 0.95 * c1["estimates"]
    # no re-initialisation storm: the gates hold the model's own mismatch (before: one every ~0.2 s)
    assert c0["reinit"] <= 1, c0
    assert c0["pose_outliers"] <= 10, c0
    # accuracy does not get worse as the mocap gets better
    assert np.all(r0 <= r1 + 0.5e-3), (r0, r1)
