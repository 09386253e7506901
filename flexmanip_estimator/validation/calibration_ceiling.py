"""The pass probability of a perfectly calibrated σ under issue 21's calibration targets, on each recording.

    python -m flexmanip_estimator.validation.calibration_ceiling {bundled|dev|heldout} ... [--surrogates 200]
        [--cache out/family] [--only f00] [--jobs 1] [--json out/calibration_ceiling.json]

:mod:`calibration` judges every recording, axis, σ quartile and window against [0.90, 0.99]. The estimator's
errors are correlated in time (they are a filtered state's): a 1 s window at 1 kHz holds 1000 estimates but few
independent errors, so a σ that is exactly right still puts such a window outside the interval now and then.

This measures that chance on each recording, from the recording itself. z = e / σ (the estimate's error over its
published σ, per axis) keeps the error's correlation in time; a phase-randomised surrogate of z (its amplitude
spectrum, hence its autocorrelation, kept; its phases drawn uniformly; scaled to zero mean and unit variance) is a
Gaussian error process exactly N(0, σ²) at every estimate with the recording's own correlation. Each surrogate is
scored as :mod:`calibration` scores the real error, with the recording's own σ quartiles and windows (|e| ≤ 2σ is
|z| ≤ 2). The fraction of surrogates that pass is the pass probability of a perfect σ: the ceiling any estimator
with errors this correlated can reach. The axes are drawn independently (their cross-correlation is not kept).
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.validation import calibration as cal

SEED = 21


def surrogates(z: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
    """(n, len(z)) phase-randomised surrogates of ``z``: its amplitude spectrum, uniform phases, mean 0, RMS 1."""
    z = np.asarray(z, dtype=float)
    amp = np.abs(np.fft.rfft(z - z.mean()))
    amp[0] = 0.0
    phase = rng.uniform(0.0, 2.0 * np.pi, (n, amp.size))
    s = np.fft.irfft(amp * np.exp(1j * phase), n=z.size, axis=1)
    s -= s.mean(axis=1, keepdims=True)
    rms = np.sqrt(np.mean(s * s, axis=1, keepdims=True))
    return s / np.where(rms > 0, rms, 1.0)


def integrated_time(z: np.ndarray, max_lag: int = 20000) -> float:
    """Integrated autocorrelation time of ``z`` in samples (1 + 2 Σ ρ_k up to the first ρ_k < 0)."""
    z = np.asarray(z, dtype=float) - np.mean(z)
    f = np.fft.rfft(z, n=2 * z.size)
    ac = np.fft.irfft(f * np.conj(f))[: min(z.size, max_lag)]
    if ac[0] <= 0:
        return 1.0
    rho = ac / ac[0]
    neg = np.nonzero(rho < 0)[0]
    end = int(neg[0]) if neg.size else rho.size
    return float(1.0 + 2.0 * rho[1:end].sum())


def ceiling_axis(e: np.ndarray, sigma: np.ndarray, masks: dict[str, np.ndarray], n: int,
                 rng: np.random.Generator) -> dict[str, Any]:
    """One axis: the real verdict of each judged check, and a perfect σ's pass probability of each and of all."""
    z = e / sigma
    checks = cal.judged(sigma, masks)
    real = {k: bool(cal.COVER_LO <= float(np.mean(np.abs(z[m]) <= 2.0)) <= cal.COVER_HI) for k, m in checks.items()}
    inside = np.abs(surrogates(z, n, rng)) <= 2.0
    passed = {k: (cal.COVER_LO <= inside[:, m].mean(axis=1)) & (inside[:, m].mean(axis=1) <= cal.COVER_HI)
              for k, m in checks.items()}
    every = np.logical_and.reduce(list(passed.values())) if passed else np.ones(n, dtype=bool)
    return {"checks": len(checks), "real_pass": real, "perfect_pass": {k: float(v.mean()) for k, v in passed.items()},
            "perfect_all": float(every.mean()), "real_all": all(real.values()),
            "tau_samples": integrated_time(z), "n": int(z.size)}


def ceiling_recording(r: cal.Recording, n: int = 200) -> dict[str, Any]:
    """Replay one recording; per axis its real checks and a perfect σ's pass probabilities (module doc)."""
    got = cal.replay_matched(r)
    if got is None:
        return {"name": r.name, "set": r.set, "error": "no truth in the bag"}
    _, e, sigma, masks = got
    ok = np.isfinite(sigma).all(axis=1) & (sigma > 0).all(axis=1)
    e, sigma, masks = e[ok], sigma[ok], {k: m[ok] for k, m in masks.items()}
    rng = np.random.default_rng([SEED, *r.name.encode()])
    axes = {cal.AXES[k]: ceiling_axis(e[:, k], sigma[:, k], masks, n, rng) for k in range(3)}
    return {"name": r.name, "set": r.set, "axes": axes,
            "perfect_all": math.prod(a["perfect_all"] for a in axes.values()),
            "real_all": all(a["real_all"] for a in axes.values())}


def summary(records: Sequence[dict[str, Any]]) -> dict[str, dict[str, float]]:
    """Per set: judged checks, real passes and a perfect σ's expected ones; the same for axes and recordings.

    And a perfect σ's probability that every recording of the set passes (the recordings independent).
    """
    out: dict[str, dict[str, float]] = {}
    for rec in records:
        if "axes" not in rec:
            continue
        s = out.setdefault(rec["set"], {"recordings": 0, "checks": 0, "real_checks": 0, "perfect_checks": 0.0,
                                        "axes": 0, "real_axes": 0, "perfect_axes": 0.0, "real_recordings": 0,
                                        "perfect_recordings": 0.0, "perfect_every_recording": 1.0})
        s["recordings"] += 1
        s["real_recordings"] += int(rec["real_all"])
        s["perfect_recordings"] += rec["perfect_all"]
        s["perfect_every_recording"] *= rec["perfect_all"]  # the recordings are independent draws
        for a in rec["axes"].values():
            s["checks"] += a["checks"]
            s["real_checks"] += sum(a["real_pass"].values())
            s["perfect_checks"] += sum(a["perfect_pass"].values())
            s["axes"] += 1
            s["real_axes"] += int(a["real_all"])
            s["perfect_axes"] += a["perfect_all"]
    return out


def table(records: Sequence[dict[str, Any]]) -> str:
    """Per recording and axis: τ, the checks a perfect σ fails most often, P(all pass); then the sums per set."""
    lines = [f"{'recording':<16}{'ax':<3}{'tau ms*':>8} {'real':>9} {'perfect':>8}  weakest checks (perfect σ's P)"]
    for rec in records:
        if "axes" not in rec:
            lines.append(f"{rec['name']:<16}error: {rec.get('error')}")
            continue
        for ax, a in rec["axes"].items():
            weak = sorted(a["perfect_pass"].items(), key=lambda kv: kv[1])[:3]
            real = f"{sum(a['real_pass'].values())}/{a['checks']}"
            lines.append(f"{rec['name'] + ' ' + rec['set'][:3]:<16}{ax:<3}{a['tau_samples']:>8.0f} {real:>9} "
                         f"{a['perfect_all']:>8.2f}  " + ", ".join(f"{k} {p:.2f}" for k, p in weak))
    lines.append("tau: the normalised error's integrated autocorrelation time, in estimates; real: checks passed; "
                 "perfect: P(every check of the axis passes) with σ exact")
    for name, s in summary(records).items():
        lines.append(f"{name}: checks passed {s['real_checks']}/{s['checks']} (perfect σ {s['perfect_checks']:.1f}); "
                     f"axes passing all {s['real_axes']}/{s['axes']} (perfect σ {s['perfect_axes']:.1f}); "
                     f"recordings {s['real_recordings']}/{s['recordings']} (perfect σ {s['perfect_recordings']:.1f}; "
                     f"P(every one) {s['perfect_every_recording']:.3f})")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code (0, or 2 on a usage error)."""
    p = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation.calibration_ceiling",
                                description="The pass probability of a perfectly calibrated σ on each recording.")
    cal.add_recording_args(p)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--surrogates", type=int, default=200)
    p.add_argument("--json", default=None, help="write the records as JSON")
    got = cal.parse_recordings(p, argv)
    if isinstance(got, int):
        return got
    a, recs = got
    out = cal.map_recordings(partial(ceiling_recording, n=a.surrogates), recs, a.jobs)
    print(table(out))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps({"records": out, "summary": summary(out)}, indent=1, default=float))
    return 0


if __name__ == "__main__":
    sys.exit(main())
