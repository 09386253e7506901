"""The link's inertia's cost (issue 21): the estimator's per-sample time with ``link.inertia`` off and on.

One process, one stream (the first seconds of a bundled bag, messages pre-converted so only the
Estimator is timed), the two settings alternating (off, on, on, off, ...) on fresh Estimators; the best
run of each counts. Reports the median and the mean ``on_wrench`` time (state update + one constrained
solve per F/T sample) and the total estimator time per F/T sample (every callback / wrenches), µs.

    python -m flexmanip_estimator.validation.inertia_cost [bags/vigorous] [--seconds 8] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.replay.bag import estimator_calls

REPO = Path(__file__).resolve().parents[2]


def run(flat: dict[str, Any], events: list[tuple[str, tuple]]) -> dict[str, float]:
    """A fresh Estimator on ``events``: on_wrench median / mean µs and all callbacks per wrench µs."""
    from flexmanip_estimator.estimation.estimator import Estimator
    from flexmanip_estimator.rig import RigParams

    est = Estimator(RigParams.from_params(flat), flat)
    calls: dict[str, Any] = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers,
                             "wrench": est.on_wrench}
    tw: list[int] = []
    other = 0
    for kind, args in events:
        t0 = time.perf_counter_ns()
        calls[kind](*args)
        dt = time.perf_counter_ns() - t0
        if kind == "wrench":
            tw.append(dt)
        else:
            other += dt
    a = np.array(tw, dtype=float) * 1e-3
    return {"on_wrench_median_us": float(np.median(a)), "on_wrench_mean_us": float(a.mean()),
            "per_wrench_us": float((a.sum() + other * 1e-3) / a.size)}


def main(argv: list[str] | None = None) -> int:
    """CLI: JSON with both settings and the ratios."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("bag", nargs="?", default=str(REPO / "bags" / "vigorous"))
    ap.add_argument("--seconds", type=float, default=8.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args(argv)
    bag = Path(a.bag)
    flat = load_params_file(bag.parent / f"{bag.name}.params.yaml")
    events = estimator_calls(bag, flat, a.seconds)
    settings = {"off": {**flat, "link.inertia": False}, "on": {**flat, "link.inertia": True}}
    run(settings["on"], events[: len(events) // 10])  # warm-up (imports, kernels)
    best: dict[str, dict[str, float]] = {}
    order = ["off", "on", "on", "off"] * a.repeats
    for name in order:
        r = run(settings[name], events)
        b = best.setdefault(name, r)
        for k, v in r.items():
            b[k] = min(b[k], v)
    out = {"bag": str(bag), "seconds": a.seconds, "link_mass": flat.get("link.mass"), **best,
           "ratio": {k: best["on"][k] / best["off"][k] for k in best["off"]}}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
