"""A long rest, then motion (issue 20): the adaptation must not run away while nothing moves.

Two simulated recordings of the paper rig (MuJoCo, :mod:`flexmanip_estimator.sim`), each hands-off for 60 s at
2x the rig's sensor noise and then in vigorous motion for 10 s, two noise seeds. Each is replayed through the
shipped estimator; scored against the simulator's true contact force from the first motion sample on:

* per-axis RMSE <= 0.035 N in every 1 s window of the motion, the first included, and max |e| <= 0.75 N;
* the pose filter's process-noise scale after the 60 s rest >= 0.1x its value after 5 s;
* the two seeds' scales at the end of the rest within 3x of each other.

``python -m flexmanip_estimator.validation.longrest [--cache out/family] [--json F]`` exits 1 when a target is
missed (``make validate-longrest``; recordings are cached by their configuration hash like the family's).
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.validation import family
from flexmanip_estimator.validation.family import Draw, SimSettings

REST_S = 60.0
MOTION_S = 10.0
SEEDS = (0x1A57, 0x2A57)
TARGET_WINDOW_RMSE = 0.035  # N per axis
TARGET_MAX = 0.75  # N
TARGET_SCALE_RATIO = 0.1  # scale after the rest / after 5 s
TARGET_SEED_SPREAD = 3.0


def draw_longrest(seed: int) -> Draw:
    """The paper rig, hands off for REST_S, then vigorous for MOTION_S; 2x its sensor noise; P_C exact."""
    s = SimSettings(scenario="vigorous", storage="mcap", duration=REST_S + MOTION_S, hands_off=REST_S, ramp=0.5,
                    settle_time=1.5, settle_damping=0.1, seed=seed)
    return family.paper_rig_draw(f"longrest{seed:x}", "longrest", s, archetype="paper_rig_long_rest",
                                 noise_level=2.0, seed=seed, sigmas=(0.4e-3, 0.2, 0.4e-3, 0.04, 1.0e-3))


class _Sampling:
    """The estimator, with its process-noise scale sampled at given seconds after the first wrench."""

    def __init__(self, est: Any, at_s: Sequence[float]) -> None:
        self._est = est
        self._at = list(at_s)
        self.scales: list[float] = []
        self._t0: int | None = None

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)

    def on_wrench(self, stamp_ns: int, *a: Any) -> Any:
        if self._t0 is None:
            self._t0 = stamp_ns
        while self._at and stamp_ns - self._t0 >= self._at[0] * 1e9:
            self._at.pop(0)
            self.scales.append(float(self._est.health().filter["process_noise_scale"]))
        return self._est.on_wrench(stamp_ns, *a)


def score(bag: Path, params_path: Path, sidecar: dict[str, Any]) -> dict[str, Any]:
    """Replay one recording; per-window errors of the motion and the scale at 5 s and at the end of the rest."""
    from flexmanip_estimator.replay.core import make_estimator, run_replay
    from flexmanip_estimator.replay.metrics import match_stamps
    from flexmanip_estimator.rig import RigParams
    from flexmanip_estimator.validation.score import load_params

    params = load_params(params_path)
    est = _Sampling(make_estimator(RigParams.from_params(params), params), (5.0, REST_S))
    data = run_replay(bag, params, tare_window_s=0.0, estimators={"model": est})
    tr = data.tracks["model"]
    assert data.truth is not None
    i, j = match_stamps(np.asarray(tr.stamps), np.asarray(data.truth.stamps))
    st = np.asarray(tr.stamps)[i]
    err = np.asarray(tr.lam)[i] - np.asarray(data.truth.values)[j]
    t_motion = int(sidecar["first_ft_ns"]) + round(REST_S * 1e9)
    windows = []
    for k in range(int(MOTION_S)):
        sel = (st >= t_motion + k * 10**9) & (st < t_motion + (k + 1) * 10**9)
        e = err[sel]
        windows.append({"window_s": [k, k + 1], "n": int(sel.sum()),
                        "rmse": np.sqrt((e**2).mean(axis=0)).tolist() if sel.any() else [None] * 3,
                        "max_abs": float(np.abs(e).max()) if sel.any() else None})
    scales = est.scales + [float("nan")] * (2 - len(est.scales))
    return {"name": sidecar["name"], "windows": windows, "scale_5s": scales[0], "scale_rest_end": scales[1],
            "rest_rmse": np.sqrt((err[st < t_motion] ** 2).mean(axis=0)).tolist()}


def judge(recs: list[dict[str, Any]]) -> dict[str, Any]:
    """The targets over all recordings: what passed, and the worst values."""
    worst_rmse = max(max(r for r in w["rmse"] if r is not None) for rec in recs for w in rec["windows"]
                     if w["n"])
    worst_max = max(w["max_abs"] for rec in recs for w in rec["windows"] if w["n"])
    ratios = [rec["scale_rest_end"] / rec["scale_5s"] for rec in recs]
    ends = [rec["scale_rest_end"] for rec in recs]
    spread = max(ends) / min(ends)
    every_window = all(w["n"] > 0 for rec in recs for w in rec["windows"])
    ok = {"window_rmse": worst_rmse <= TARGET_WINDOW_RMSE and every_window, "max_abs": worst_max <= TARGET_MAX,
          "scale_ratio": min(ratios) >= TARGET_SCALE_RATIO, "seed_spread": spread <= TARGET_SEED_SPREAD}
    return {"worst_window_rmse": worst_rmse, "worst_max_abs": worst_max, "scale_ratios": ratios,
            "seed_spread": spread, "pass": ok, "ok": all(ok.values())}


def main(argv: Sequence[str] | None = None) -> int:
    """Generate (cached), replay and score the long-rest recordings; exit 1 when a target is missed."""
    ap = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation.longrest", description=__doc__)
    ap.add_argument("--cache", default=str(family.DEFAULT_CACHE), help="recording cache (default out/family)")
    ap.add_argument("--json", default=None, help="write the records and the verdict")
    a = ap.parse_args(argv)
    recs = []
    for seed in SEEDS:
        d = draw_longrest(seed)
        side = family.generate(d, a.cache)
        p = family.paths(d, a.cache)
        rec = score(p["bag"], p["params"], side)
        recs.append(rec)
        worst = max(max(r for r in w["rmse"] if r is not None) for w in rec["windows"] if w["n"])
        print(f"{rec['name']}: scale after 5 s {rec['scale_5s']:.3g}, after {REST_S:.0f} s {rec['scale_rest_end']:.3g};"
              f" motion: worst 1 s window RMSE {1e3 * worst:.1f} mN, first window "
              + "/".join(f"{1e3 * r:.1f}" for r in rec["windows"][0]["rmse"]) + " mN")
    verdict = judge(recs)
    print(f"worst window RMSE {1e3 * verdict['worst_window_rmse']:.1f} mN (<= {1e3 * TARGET_WINDOW_RMSE:.0f}), "
          f"max |e| {verdict['worst_max_abs']:.3f} N (<= {TARGET_MAX}), scale ratios "
          + ", ".join(f"{r:.3f}" for r in verdict["scale_ratios"])
          + f" (>= {TARGET_SCALE_RATIO}), seed spread {verdict['seed_spread']:.2f} (<= {TARGET_SEED_SPREAD}): "
          + ("PASS" if verdict["ok"] else "FAIL " + ", ".join(k for k, v in verdict["pass"].items() if not v)))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"records": recs, "verdict": verdict}, indent=1), encoding="utf-8")
    return 0 if verdict["ok"] else 1


if __name__ == "__main__":
    sys.exit(main())
