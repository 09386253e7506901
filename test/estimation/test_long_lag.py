"""A long fixed mocap lag (issue: absurd λ at estimator.mocap_lag >= 0.15 s) on an excerpt of bags/gentle.

The estimate at t is the model integrated from the last correction (at t - lag) with the accelerations μ̇ kept
at the F/T stamps since. Those μ̇ were solved at the heads of earlier chains (predicted from anchors up to a
lag older); reused after a correction they made the head a delayed feedback through the link's stiffness:
from a fixed lag of 0.15 s on, (a, b) oscillated with growing amplitude and |λ| reached 1e217 N (0.25 s, 62
estimates > 100 N, 898 ill_conditioned in these 2.5 s). fusion.integrate_chain re-solves them on the chain
from the new anchor. Measured 2026-12-18 on this excerpt, RMSE against the truth topic (x, y, z): lag 0.1 s
25.6 / 25.7 / 8.4 mN, 0.25 s 40.6 / 41.6 / 8.3 mN (0.02 s: 9.8 / 10.1 / 8.5 mN; the growth with the lag is
the open-loop prediction across it, see docs/interfaces.md, estimator.mocap_lag).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from flexmanip_estimator.params import load_params_file, params_section
from flexmanip_estimator.replay import core
from flexmanip_estimator.replay.metrics import compare
from flexmanip_estimator.replay.types import ReplayData

BAG = Path(__file__).resolve().parents[2] / "bags" / "gentle"
UNTIL_S = 2.5  # the first divergence on the old code was 0.9 s after the first estimate
SHORT_LAG, LONG_LAG = 0.1, 0.25  # 0.1 s: the longest lag the old code handled

pytestmark = pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="bags/gentle not bundled")


def _run(lag: float, tmp: Path) -> tuple[ReplayData, dict[str, float]]:
    doc = yaml.safe_load(BAG.with_name("gentle.params.yaml").read_text(encoding="utf-8"))
    sec = params_section(doc)
    sec.setdefault("estimator", {})["mocap_lag"] = lag
    sec["max_input_age"] = 0.5
    pfile = tmp / f"lag{lag}.yaml"
    pfile.write_text(yaml.safe_dump(doc), encoding="utf-8")
    data = core.run_replay(BAG, load_params_file(pfile), tare_window_s=0.5, until_s=UNTIL_S, baseline=False)
    m = data.tracks["model"]
    assert data.truth is not None
    e = compare(m.stamps, m.lam, data.truth.stamps, data.truth.values)["error"]
    return data, {ax: e[ax]["rmse"] for ax in ("x", "y", "z")}


def test_long_fixed_lag_is_stable_and_accurate(tmp_path: Path) -> None:
    short, e_short = _run(SHORT_LAG, tmp_path)
    long_, e_long = _run(LONG_LAG, tmp_path)
    m = long_.tracks["model"]
    assert long_.truth is not None
    truth_max = float(np.abs(long_.truth.values).max())
    lam = np.abs(np.asarray(m.lam))
    assert lam.size > 0
    assert float(lam.max()) <= 2.0 * truth_max, f"max |λ| {lam.max():.3g} N (truth max {truth_max:.3g} N)"
    assert "ill_conditioned" not in m.rejections, dict(m.rejections)
    # every wrench after the lag (no estimate before a first correction) and the warm-up gives an estimate
    assert m.count >= short.tracks["model"].count - 1000 * (LONG_LAG - SHORT_LAG) - 5
    fails = [f"{ax}: {1e3 * e_long[ax]:.1f} mN > 2 x {1e3 * e_short[ax]:.1f}" for ax in e_long
             if not e_long[ax] <= 2.0 * e_short[ax]]
    assert not fails, "RMSE vs truth at lag 0.25 s over twice the 0.1 s one: " + "; ".join(fails)
