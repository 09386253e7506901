"""``python -m flexmanip_estimator.validation {dev|heldout|all|static} ...``: generate (cached) and score.

    python -m flexmanip_estimator.validation dev [--jobs 2] [--json out/validate_dev.json]
        [--markdown out/validate_dev.md] [--params-override estimator.twist_cutoff=8 ...]
        [--variants model,naive,fit,paper] [--cache out/family] [--only f00 f02]

Several sets may be given (``heldout static`` is what ``make validate`` runs). Exit 0 when every
recording passes every target, 1 otherwise, 2 on a usage error.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Any

import yaml

from flexmanip_estimator.validation import family, record, score

SETS = ("dev", "heldout", "all", "static", *family.HEAVY_SETS, *family.LONG_SETS)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation",
                                description="Score the estimator on the seeded family of simulated recordings.")
    p.add_argument("sets", nargs="+", choices=SETS, help="dev (even indices), heldout (odd), all, static; heavy_dev, "
                                                          "heavy_heldout: the heavy sub-family (60-120 g links); "
                                                          "long: the long/soft sub-family (vigorous)")
    p.add_argument("--jobs", type=int, default=2, help="parallel processes (default 2)")
    p.add_argument("--json", default=None, help="write every record (default out/validate_<sets>.json)")
    p.add_argument("--markdown", default=None, help="write the tables as Markdown")
    p.add_argument("--params-override", nargs="*", default=[], metavar="K=V",
                   help="estimator parameter for every recording (value parsed as YAML)")
    p.add_argument("--mocap-noise-scale", type=float, default=None, metavar="S",
                   help="scale the mocap inputs' deviation from the recording's truth topics by S (0: noise-free "
                        "mocap, 1: as recorded; validation.mocap_noise); default: as recorded")
    p.add_argument("--variants", default="model",
                   help="comma list of model (the shipped params), naive (rigid-body baseline, same pass), fit "
                        "(per-sample marker fit baseline, same pass), paper "
                        "(link.mode_shape clamped_free + axial_shortening second_order, a second pass); default model")
    p.add_argument("--cache", default=str(family.DEFAULT_CACHE), help="recording cache (default out/family)")
    p.add_argument("--seed", type=int, default=family.FAMILY_SEED)
    p.add_argument("--only", nargs="*", default=None, metavar="NAME", help="only these recordings (f00, static)")
    p.add_argument("--commit", default=None,
                   help="the commit measured, recorded in the JSON and docs/validation.md (make validate passes it)")
    p.add_argument("--generate-only", action="store_true", help="generate missing recordings, score nothing")
    p.add_argument("--check-sim", action="store_true",
                   help="only check that the MuJoCo rig simulates each draw accurately (vs N = 28, dt / 2)")
    return p


def _overrides(items: Sequence[str]) -> dict[str, Any]:
    out: dict[str, Any] = {}
    for it in items:
        if "=" not in it:
            raise ValueError(f"--params-override {it!r}: expected K=V")
        k, v = it.split("=", 1)
        out[k.strip()] = yaml.safe_load(v)
    return out


def _task(d: family.Draw, opts: dict[str, Any]) -> dict[str, Any]:
    """Generate (if not cached) and score one recording (runs in a worker process)."""
    if opts["check_sim"]:
        return {"name": d.name, "check_sim": family.sim_accuracy(d)}
    t0 = time.perf_counter()
    side = family.generate(d, opts["cache"])
    gen_s = time.perf_counter() - t0
    if opts["generate_only"]:
        return {"name": d.name, "generated_s": gen_s, "sidecar": side}
    p = family.paths(d, opts["cache"])
    rec = score.score_recording(p["bag"], p["params"], side, variants=opts["variants"], overrides=opts["overrides"],
                                mocap_noise_scale=opts["mocap_noise_scale"])
    rec["generate_s"] = gen_s
    rec["generate_seconds_when_made"] = side.get("generate_seconds")
    rec["bag"] = str(p["bag"])
    return rec


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    a = _parser().parse_args(argv)
    try:
        overrides = _overrides(a.params_override)
        variants = tuple(v.strip() for v in a.variants.split(",") if v.strip())
        bad = set(variants) - set(score.VARIANTS)
        if bad:
            raise ValueError(f"unknown variants {sorted(bad)}")
    except ValueError as exc:
        print(f"validation: {exc}", file=sys.stderr)
        return 2
    draws: list[family.Draw] = []
    for s in a.sets:
        for d in (family.draws("all", a.seed) + family.draws("static", a.seed) if s == "all"
                  else family.draws(s, a.seed)):
            if d.name not in {x.name for x in draws} and (not a.only or d.name in a.only):
                draws.append(d)
    if not draws:
        print("validation: nothing selected", file=sys.stderr)
        return 2
    t0 = time.perf_counter()
    started = record.provenance(a.commit)      # the code measured: taken before the run, not when it ends
    records: dict[str, dict[str, Any]] = {}
    jobs = max(1, min(a.jobs, len(draws), os.cpu_count() or 1))
    opts = {"cache": a.cache, "variants": variants, "overrides": overrides, "generate_only": a.generate_only,
            "check_sim": a.check_sim, "mocap_noise_scale": a.mocap_noise_scale}
    print(f"validation: {len(draws)} recordings ({', '.join(a.sets)}), {jobs} jobs, cache {a.cache}", flush=True)
    if jobs == 1:
        for d in draws:
            records[d.name] = _task(d, opts)
            _progress(records[d.name], t0)
    else:
        if not a.generate_only:
            from flexmanip_estimator.estimation.kernel.jit import load_info

            load_info()  # once here: the workers inherit the kernels (fork) or load them, instead of each compiling
        with ProcessPoolExecutor(max_workers=jobs) as ex:
            futs = {ex.submit(_task, d, opts): d.name for d in draws}
            for f in as_completed(futs):
                records[futs[f]] = f.result()
                _progress(records[futs[f]], t0)
    ordered = [records[d.name] for d in draws]
    wall = time.perf_counter() - t0
    if a.generate_only:
        print(f"generated in {wall:.0f} s")
        return 0
    if a.check_sim:
        print("| rec | dt | RMS diff x/y/z mN | max diff x/y/z mN | tip lateral / L | accurate |")
        print("|---|---|---|---|---|---|")
        for r in ordered:
            c = r["check_sim"]
            print(f"| {r['name']} | {c['dt']:.2e} | {'/'.join(f'{1e3 * x:.2f}' for x in c['rms'])} | "
                  f"{'/'.join(f'{1e3 * x:.1f}' for x in c['max'])} | {c['tip_lateral_max_over_L']:.2f} | "
                  f"{'yes' if c['accurate'] else 'NO'} |")
        return 0 if all(r["check_sim"]["accurate"] for r in ordered) else 1
    text = _report(ordered, variants, a, overrides, wall)
    print(text)
    tag = "_".join(a.sets)
    json_path = a.json or f"out/validate_{tag}.json"
    score.write_json(json_path, {**started, "sets": a.sets, "seed": a.seed, "variants": variants,
                                 "overrides": overrides, "mocap_noise_scale": a.mocap_noise_scale,
                                 "wall_seconds": wall, "records": ordered,
                                 "distribution": {v: score.distribution(ordered, v) for v in variants}})
    if a.markdown:
        Path(a.markdown).parent.mkdir(parents=True, exist_ok=True)
        Path(a.markdown).write_text(text + "\n", encoding="utf-8")
    return 0 if all(r.get("ok") for r in ordered) else 1


def _progress(rec: dict[str, Any], t0: float) -> None:
    if "check_sim" in rec:
        print(f"  {rec['name']}: sim check {rec['check_sim']['seconds']:.1f} s", flush=True)
        return
    if "variants" not in rec:
        print(f"  {rec['name']}: generated in {rec['generated_s']:.1f} s", flush=True)
        return
    m = rec["variants"].get("model") or next(iter(rec["variants"].values()))
    print(f"  [{time.perf_counter() - t0:5.0f} s] {rec['name']}: gen {rec['generate_s']:.1f} s, score "
          f"{rec['wall_s']:.1f} s, coverage {m['coverage']:.3f}, "
          f"{'PASS' if rec.get('ok') else 'FAIL'}{' ' + rec['error'] if rec.get('error') else ''}", flush=True)


def _report(records: list[dict[str, Any]], variants: tuple[str, ...], a: argparse.Namespace,
            overrides: dict[str, Any], wall: float) -> str:
    parts = [f"## Validation: {' + '.join(a.sets)} (seed {a.seed}, {len(records)} recordings, {wall:.0f} s)"]
    if overrides:
        parts.append(f"params overrides: {overrides}")
    if a.mocap_noise_scale is not None:
        parts.append(f"mocap noise scaled by {a.mocap_noise_scale:g} about the truth topics")
    family_recs = [r for r in records if r.get("set") != "static"]
    static_recs = [r for r in records if r.get("set") == "static"]
    for v in variants:
        parts.append(f"\n### {v}\n")
        parts.append(score.table(records, v))
    if family_recs:
        parts.append("\n### Distribution over the family recordings (mN; lag ms)\n")
        parts.append(score.summary_table(family_recs, variants))
    if static_recs:
        m = static_recs[0]["variants"].get("model")
        if m:
            parts.append(f"\nstatic (noise-bias test, |mean| <= {1e3 * score.STATIC_BIAS:.0f} mN per axis): mean "
                         + "/".join(f"{1e3 * x:+.1f}" for x in m["mean"]) + " mN, "
                         + ("PASS" if m["pass"].get("bias") else "FAIL"))
    fails = [r["name"] for r in records if not r.get("ok")]
    parts.append(f"\n{len(records) - len(fails)}/{len(records)} recordings pass every target"
                 + (f"; failing: {', '.join(fails)}" if fails else ""))
    return "\n".join(parts)


if __name__ == "__main__":
    sys.exit(main())
