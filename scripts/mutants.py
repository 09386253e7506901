#!/usr/bin/env python3
"""Deliberately broken estimators (issue 23, item 6): run a test selection against each and list what caught it.

Each mutant is applied at the estimator's public level, in the test process and in every Python subprocess it
starts (the node, the replay CLI): this script writes a ``sitecustomize.py`` into a temporary folder put first on
``PYTHONPATH``, and ``FLEXMANIP_MUTANT`` names the mutant.

* ``freeze``: every estimate's λ is (0, 0, −(m + m_l) g), the hanging weight (``Estimator.on_wrench`` wrapped);
* ``ab0``: every estimate's (a, b) and (ȧ, ḃ) are 0 (the link reported straight);
* ``lag10``: λ delayed by 10 ms (each estimate carries the λ of the newest estimate at least 10 ms older);
* ``nosmooth``: the F/T smoother off (``estimator.input_smoothing: false`` forced in ``EstimatorConfig``);
* ``nogate``: the F/T fault gate off (``estimator.ft_gate: false`` forced; issue 20);
* ``none``: the control, nothing changed (``on_wrench`` wrapped and the result passed on): what fails here fails
  for the mechanism's sake, not the mutant's.

Usage: ``python scripts/mutants.py [--mutants freeze,ab0] [pytest args ...]`` (default: every mutant on the
tests of issue 23). Prints a table: mutant, failed tests. Not collected by pytest (not under test/).
"""

from __future__ import annotations

import argparse
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MUTANTS = ("freeze", "ab0", "lag10", "nosmooth", "nogate")
SELECTION = [
    "test/estimation/test_estimation_accuracy.py",
    "test/validation/test_validation_family.py",
    "test/replay/test_replay_acceptance.py",
    "test/ros/test_node_live.py",
    "test/estimation/test_fault_injection.py",
    "test/estimation/test_ft_faults.py",
]

SITECUSTOMIZE = r'''
import os

_M = os.environ.get("FLEXMANIP_MUTANT")
if _M:
    import collections
    import dataclasses

    import numpy as np

    from flexmanip_estimator.estimation import estimator as _e

    if _M in ("nosmooth", "nogate"):
        _from = _e.EstimatorConfig.from_params.__func__
        _off = {"input_smoothing": False} if _M == "nosmooth" else {"ft_gate": False}

        def _switched_off(cls, values):
            return dataclasses.replace(_from(cls, values), **_off)

        _e.EstimatorConfig.from_params = classmethod(_switched_off)
        _init = _e.Estimator.__init__

        def _init_off(self, rig, config=None, **kw):  # Estimator(rig) and Estimator(rig, EstimatorConfig()) too
            _init(self, rig, dataclasses.replace(_e.EstimatorConfig.of(config), **_off), **kw)

        _e.Estimator.__init__ = _init_off
    else:
        _on_wrench = _e.Estimator.on_wrench

        def on_wrench(self, stamp_ns, frame_id, force, torque):
            r = _on_wrench(self, stamp_ns, frame_id, force, torque)
            if not isinstance(r, _e.Estimate):
                return r
            if _M == "freeze":
                r.lam = np.array([0.0, 0.0, -(self.rig.body_mass + self.rig.link_mass) * 9.81])
            elif _M == "ab0":
                r.ab = np.zeros(2)
                r.ab_dot = np.zeros(2)
            elif _M == "none":
                pass
            elif _M == "lag10":
                hist = self.__dict__.setdefault("_mutant_hist", collections.deque())
                hist.append((r.stamp_ns, r.lam.copy()))
                while len(hist) > 1 and hist[1][0] <= r.stamp_ns - 10_000_000:
                    hist.popleft()
                r.lam = hist[0][1].copy()
            return r

        _e.Estimator.on_wrench = on_wrench
'''


def run(mutant: str, args: list[str], site: Path) -> tuple[list[str], str, float]:
    """Run pytest on ``args`` with ``mutant`` applied: (failed test ids, pytest's last line, wall s)."""
    env = dict(os.environ)
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), str(ROOT), env.get("PYTHONPATH")]))
    env["FLEXMANIP_MUTANT"] = mutant
    t0 = time.monotonic()
    res = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:randomly", "-p", "no:cacheprovider",
                          "-o", "addopts=-ra --import-mode=importlib", *args], cwd=ROOT, env=env,
                         capture_output=True, text=True, check=False)
    failed = sorted(set(re.findall(r"^(?:FAILED|ERROR) (\S+)", res.stdout, flags=re.M)))
    summary = res.stdout.strip().splitlines()[-1] if res.stdout.strip() else res.stderr[-300:]
    return failed, summary, time.monotonic() - t0


def main(argv: list[str] | None = None) -> int:
    """Every mutant on the selection; exit 1 if one is caught by no test."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--mutants", default=",".join(MUTANTS))
    ns, rest = ap.parse_known_args(argv)
    args = rest or SELECTION
    with tempfile.TemporaryDirectory() as tmp:
        site = Path(tmp)
        (site / "sitecustomize.py").write_text(SITECUSTOMIZE, encoding="utf-8")
        rows = []
        for m in ns.mutants.split(","):
            failed, summary, wall = run(m, args, site)
            rows.append((m, failed, summary, wall))
            print(f"{m}: {len(failed)} failed ({summary}; {wall:.0f} s)", flush=True)
            for f in failed:
                print(f"    {f}", flush=True)
    print("\n| mutant | caught by |\n|---|---|")
    for m, failed, summary, _ in rows:
        print(f"| {m} | {', '.join(failed) if failed else 'NOT CAUGHT (' + summary + ')'} |")
    return 0 if all(r[1] for r in rows) else 1


if __name__ == "__main__":
    sys.exit(main())
