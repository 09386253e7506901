r"""``flexmanip-simulate``: run the MuJoCo reference rig and record a rosbag2 folder.

    flexmanip-simulate --params PARAMS.yaml --scenario {gentle,vigorous,occluded_noisy} \\
        --duration S --out DIR [--storage mcap|sqlite3] [--seed N] [--twist-frame body|world] \\
        [--sim-config SIM.yaml]

Writes ``DIR`` (the bag), ``DIR.params.yaml`` (the estimator's params file for it) and
``DIR.sim.yaml`` (the simulator settings used).
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import yaml

from flexmanip_estimator.sim.config import SCENARIOS, STORAGES, TWIST_FRAMES, SimSettings, preset


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="flexmanip-simulate", description=__doc__.split("\n")[0])
    p.add_argument("--params", required=True, help="estimator params file (/**: ros__parameters:)")
    p.add_argument("--scenario", required=True, choices=SCENARIOS)
    p.add_argument("--duration", type=float, default=None, help="recorded seconds (default 22; 20 for occluded_noisy)")
    p.add_argument("--out", required=True, help="bag folder to create (must not exist)")
    p.add_argument("--storage", choices=STORAGES, default=None,
                   help="default: the scenario's (mcap; sqlite3 for occluded_noisy)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--twist-frame", choices=TWIST_FRAMES, default=None)
    p.add_argument("--sim-config", default=None, help="YAML of SimSettings (overrides the scenario preset)")
    p.add_argument("--n-segments", type=int, default=None)
    p.add_argument("--quiet", action="store_true")
    return p


def nest(flat: dict[str, Any]) -> dict[str, Any]:
    """Flat dotted names -> nested mapping."""
    out: dict[str, Any] = {}
    for name, value in flat.items():
        node = out
        *head, last = name.split(".")
        for h in head:
            node = node.setdefault(h, {})
        node[last] = value
    return out


def settings_from_args(a: argparse.Namespace) -> SimSettings:
    """SimSettings of the CLI arguments."""
    s = SimSettings.load(a.sim_config) if a.sim_config else preset(a.scenario)
    s.scenario = a.scenario
    for attr, val in (("duration", a.duration), ("storage", a.storage), ("seed", a.seed),
                      ("twist_frame", a.twist_frame), ("n_segments", a.n_segments)):
        if val is not None:
            setattr(s, attr, val)
    return s.check()


def write_bag_params(out: str | Path, params: str | Path) -> Path:
    """Write ``<out>.params.yaml``: the estimator's params (every parameter, from ``params``), keyed ``/**``."""
    from flexmanip_estimator.params import load_params_file, params_document

    flat = load_params_file(params)
    source = Path(params).resolve()
    try:  # name the source inside the repository relative to it, never by a machine's absolute path
        source = source.relative_to(Path(__file__).resolve().parents[2])
    except ValueError:
        source = Path(source.name)
    header = (f"# Estimator params for the simulated bag {Path(out).name} "
              f"(written by flexmanip-simulate from {source}).\n")
    path = Path(f"{out}.params.yaml")
    path.write_text(header + yaml.safe_dump(params_document(nest(flat)), sort_keys=False), encoding="utf-8")
    return path


def generate(params: str | Path, settings: SimSettings, out: str | Path, *, quiet: bool = True) -> dict[str, Any]:
    """Simulate, measure, record; returns a summary (counts, sizes, truth ranges)."""
    import numpy as np

    from flexmanip_estimator.rig import RigParams
    from flexmanip_estimator.sim.recorder import TOPICS, build_messages, write_bag
    from flexmanip_estimator.sim.sensors import measure
    from flexmanip_estimator.sim.simulate import run

    out = Path(out)
    if out.exists():
        raise FileExistsError(f"output {out} exists")
    t0 = time.perf_counter()
    rig = RigParams.from_file(params)
    truth = run(rig, settings)
    t1 = time.perf_counter()
    meas = measure(truth, settings)
    msgs = build_messages(truth, meas, epoch=settings.epoch, truth_topics=settings.truth,
                          input_stride=settings.truth_input_stride, mocap_stride=settings.truth_mocap_stride)
    out.parent.mkdir(parents=True, exist_ok=True)
    counts = write_bag(out, msgs, storage=settings.storage)
    write_bag_params(out, params)
    settings.save(f"{out}.sim.yaml")
    size = sum(f.stat().st_size for f in out.rglob("*") if f.is_file())
    summary = {
        "bag": str(out), "storage": settings.storage, "bytes": size, "counts": counts,
        "lam_min": truth.lam.min(axis=0).tolist(), "lam_max": truth.lam.max(axis=0).tolist(),
        "tip_lateral_max": float(truth.tip_lateral.max()),
        "settle_lam_first": truth.settle_lam[0].tolist() if truth.settle_lam.size else None,
        "sim_seconds": t1 - t0, "total_seconds": time.perf_counter() - t0, "dt": truth.dt,
        "topics": {k: v[0] for k, v in TOPICS.items()},
        "input_force_min": truth.input_force.min(axis=0).tolist(),
        "input_force_max": truth.input_force.max(axis=0).tolist(),
        "marker_nan_fraction": float(np.isnan(meas.markers[..., 0]).mean()),
    }
    if not quiet:
        print(yaml.safe_dump(summary, sort_keys=False), end="")
    return summary


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point."""
    a = _parser().parse_args(argv)
    try:
        import mujoco  # noqa: F401
    except ImportError:
        print("flexmanip-simulate: MuJoCo is not installed; install the extra: pip install 'flexmanip_estimator[sim]'",
              file=sys.stderr)
        return 2
    try:
        s = settings_from_args(a)
        generate(a.params, s, a.out, quiet=a.quiet)
    except (ValueError, FileExistsError, OSError, RuntimeError) as exc:
        print(f"flexmanip-simulate: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
