"""Regenerate the bundled bags: ``python -m flexmanip_estimator.sim.make_bags [--out bags]``.

Deterministic: fixed seeds, same messages on every run. Uses ``config/paper_rig.yaml`` when it
exists (its rig values are the contract's defaults), else the contract's defaults.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from collections.abc import Sequence
from pathlib import Path

import yaml

from flexmanip_estimator.params import defaults, params_document
from flexmanip_estimator.sim.cli import generate, nest, write_bag_params
from flexmanip_estimator.sim.config import preset

REPO = Path(__file__).resolve().parents[2]

BAGS = {
    # name: (scenario, seed)
    "gentle": ("gentle", 11),
    "vigorous": ("vigorous", 22),
    "occluded_noisy": ("occluded_noisy", 33),
}


def params_file(tmpdir: Path) -> Path:
    """config/paper_rig.yaml, or a params file of the contract's defaults."""
    p = REPO / "config" / "paper_rig.yaml"
    if p.exists():
        return p
    q = tmpdir / "contract_defaults.yaml"
    q.write_text(yaml.safe_dump(params_document(nest(defaults()))), encoding="utf-8")
    return q


def main(argv: Sequence[str] | None = None) -> int:
    """Write bags/<name> (+ .params.yaml, .sim.yaml) for every bundled bag, replacing old ones."""
    ap = argparse.ArgumentParser(prog="make_bags", description=__doc__.split("\n")[0])
    ap.add_argument("--out", default=str(REPO / "bags"))
    ap.add_argument("--only", nargs="*", choices=sorted(BAGS), default=None)
    ap.add_argument("--params-only", action="store_true",
                    help="rewrite only the <name>.params.yaml files (the bag data stays as it is)")
    a = ap.parse_args(argv)
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory() as td:
        params = params_file(Path(td))
        for name in a.only or BAGS:
            if a.params_only:
                print(write_bag_params(out / name, params), flush=True)
                continue
            scenario, seed = BAGS[name]
            bag = out / name
            if bag.exists():
                shutil.rmtree(bag)
            s = preset(scenario, seed=seed)
            summary = generate(params, s, bag)
            counts = ", ".join(f"{k} {v}" for k, v in summary["counts"].items())
            print(f"{name}: {summary['bytes'] / 1e6:.2f} MB, {summary['total_seconds']:.1f} s, {counts}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
