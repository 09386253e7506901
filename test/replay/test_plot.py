"""The replay's figure: the error against truth where the bag has it, rolling RMS, 800 px wide (issue 22)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flexmanip_estimator.replay.plot import rolling_rms

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / "bags" / "gentle"


def test_rolling_rms_is_centred_and_time_based() -> None:
    t = np.arange(0.0, 2.0, 0.001)
    e = np.where(t < 1.0, 0.0, 2.0)[:, None] * np.ones((1, 3))
    r = rolling_rms(t, e, 0.5)
    assert r.shape == e.shape
    assert np.allclose(r[t < 0.74], 0.0) and np.allclose(r[t > 1.26], 2.0)
    k = int(np.argmin(np.abs(t - 1.0)))
    assert r[k, 0] == pytest.approx(np.sqrt(2.0), rel=0.01)  # half the window on each side of the step
    # a gap shortens the window instead of reaching across it
    tg = np.concatenate([t[t < 0.5], t[t > 1.5]])
    eg = np.concatenate([np.zeros((np.sum(t < 0.5), 3)), np.ones((np.sum(t > 1.5), 3))])
    assert np.allclose(rolling_rms(tg, eg, 0.5)[tg < 0.5], 0.0)


@pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="bundled bag gentle missing")
def test_figure_against_truth_and_measured(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    pytest.importorskip("rosbags")
    from matplotlib.image import imread

    from flexmanip_estimator.params import load_params_file
    from flexmanip_estimator.replay import core
    from flexmanip_estimator.replay.plot import plot_replay

    params = load_params_file(ROOT / "bags" / "gentle.params.yaml")
    data = core.run_replay(BAG, params, tare_window_s=0.5, until_s=2.0)
    assert data.truth is not None
    assert plot_replay(tmp_path / "a.png", data) == "truth"
    assert imread(tmp_path / "a.png").shape[1] == 800  # the width it is read at
    data.truth = None  # a bag without a truth topic: the error against the measured force
    assert plot_replay(tmp_path / "b.png", data) == "measured"
