"""Is λ's published uncertainty honest? The calibration scorer of issue 21 (``Estimate.lam_cov``).

    python -m flexmanip_estimator.validation.calibration {bundled|dev|heldout} ... [--jobs 1]
        [--cache out/family] [--only f00 vigorous] [--json out/calibration.json]

For every recording (the bundled bags with their truth, replayed as ``flexmanip-replay`` does, tare window
0.5 s; the family's recordings from the cache, tare window 0 as the family scorer) and each world axis:

* **coverage**: the fraction of estimates with |λ − λ_true| ≤ 2σ, σ = √(lam_cov[k, k]); the target is
  [0.90, 0.99] (a Gaussian's is 0.954);
* the same in each quartile of σ (a constant σ cannot pass), and inside the windows where σ must grow:
  marker occlusions (the last marker message before the estimate had an occluded marker), tracking losses
  (a pose gap of more than 3 pose intervals, to :data:`AFTER_S` after the poses are back) and the warm-up
  (the first :data:`AFTER_S` of estimates after the filter started, or restarted after a gap of 0.5 s);
* **sharpness**: median σ ≤ 1.5 × RMSE (σ is not inflated).

A window or quartile with fewer than :data:`MIN_N` estimates is reported and not judged. Exit 0 when every
judged number meets its target, 1 on a miss, 2 on a usage error. The windows come from the recording's own
streams (pose and marker stamps), so the bundled bags and the family are scored the same way.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

COVER_LO, COVER_HI = 0.90, 0.99
SHARP_MAX = 1.5  # median σ / RMSE
AFTER_S = 1.0  # s: the warm-up window, and how long after a tracking loss its window lasts
GAP_INTERVALS = 3.0  # a pose gap of more than this many median intervals is a tracking loss
RESTART_GAP_S = 0.5  # estimates this far apart: the filter started afresh (fusion.REINIT_GAP_NS)
MIN_N = 100
MATCH_TOL_NS = 200_000
BUNDLED = ("gentle", "vigorous", "occluded_noisy")
BUNDLED_TARE_S, FAMILY_TARE_S = 0.5, 0.0
REPO = Path(__file__).resolve().parents[2]
AXES = ("x", "y", "z")
WINDOWS = ("occlusion", "tracking_loss", "warmup")


@dataclass
class Recording:
    """A recording to score: its bag, params file, tare window."""

    name: str
    set: str
    bag: str
    params: str
    tare_window_s: float


class _Taps:
    """The Estimator, with the pose stamps and the marker messages' occlusion recorded on the way."""

    def __init__(self, est: Any) -> None:
        self._est = est
        self.pose_ns: list[int] = []
        self.markers: list[tuple[int, bool]] = []  # (stamp, any marker occluded)

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)

    def on_pose(self, stamp_ns: int, position: Any, quat: Any, frame_id: str | None = None) -> Any:
        """Pose, its stamp kept."""
        self.pose_ns.append(int(stamp_ns))
        return self._est.on_pose(stamp_ns, position, quat, frame_id)

    def on_markers(self, stamp_ns: int, points: Any, frame_id: str | None = None) -> Any:
        """Markers, whether one was occluded kept."""
        self.markers.append((int(stamp_ns), bool(np.isnan(np.asarray(points, dtype=float)).any())))
        return self._est.on_markers(stamp_ns, points, frame_id)


def _intervals_mask(t: np.ndarray, intervals: Sequence[tuple[int, int]]) -> np.ndarray:
    m = np.zeros(t.size, dtype=bool)
    for lo, hi in intervals:
        m |= (t > lo) & (t <= hi)
    return m


def windows(est_ns: np.ndarray, pose_ns: Sequence[int], markers: Sequence[tuple[int, bool]]) -> dict[str, np.ndarray]:
    """Masks over the estimates of the occlusion, tracking-loss and warm-up windows (module doc)."""
    t = np.asarray(est_ns, dtype=np.int64)
    after = round(AFTER_S * 1e9)
    out: dict[str, np.ndarray] = {}
    if markers:
        mt = np.array([m[0] for m in markers], dtype=np.int64)
        occ = np.array([m[1] for m in markers], dtype=bool)
        order = np.argsort(mt, kind="stable")
        mt, occ = mt[order], occ[order]
        k = np.searchsorted(mt, t, side="right") - 1
        out["occlusion"] = (k >= 0) & occ[np.clip(k, 0, None)]
    else:
        out["occlusion"] = np.zeros(t.size, dtype=bool)
    ps = np.unique(np.asarray(pose_ns, dtype=np.int64))
    loss: list[tuple[int, int]] = []
    if ps.size > 2:
        d = np.diff(ps)
        gap = d > GAP_INTERVALS * float(np.median(d))
        loss = [(int(ps[i]), int(ps[i + 1]) + after) for i in np.nonzero(gap)[0]]
    out["tracking_loss"] = _intervals_mask(t, loss)
    starts = [int(t[0])] if t.size else []
    if t.size > 1:
        starts += [int(t[i + 1]) for i in np.nonzero(np.diff(t) > round(RESTART_GAP_S * 1e9))[0]]
    out["warmup"] = _intervals_mask(t, [(s - 1, s + after) for s in starts])
    return out


def coverage(e: np.ndarray, sigma: np.ndarray) -> float:
    """Fraction of |e| ≤ 2σ (NaN when empty)."""
    return float(np.mean(np.abs(e) <= 2.0 * sigma)) if e.size else math.nan


def quartile_bins(sigma: np.ndarray) -> np.ndarray:
    """Each estimate's σ quartile, 0-3 (of ``sigma``'s own quartiles)."""
    qs = np.quantile(sigma, [0.25, 0.5, 0.75]) if sigma.size else np.zeros(3)
    return np.digitize(sigma, qs)


def judged(sigma: np.ndarray, masks: dict[str, np.ndarray], bins: np.ndarray | None = None) -> dict[str, np.ndarray]:
    """The checks judged on one axis, as masks over its estimates.

    "coverage" (all), "quartile 1".."quartile 4" (of σ; ``bins``: :func:`quartile_bins` of it when the caller has
    them), the windows; those with fewer than :data:`MIN_N` estimates left out.
    """
    out = {"coverage": np.ones(sigma.size, dtype=bool)}
    b = quartile_bins(sigma) if bins is None else bins
    for k in range(4):
        out[f"quartile {k + 1}"] = b == k
    out.update(masks)
    return {k: m for k, m in out.items() if m.sum() >= MIN_N}


def score_axis(e: np.ndarray, sigma: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, Any]:
    """One axis: coverage overall, per σ quartile, per window (with counts), median σ, RMSE and the verdicts."""
    out: dict[str, Any] = {"n": int(e.size), "coverage": coverage(e, sigma)}
    rmse = float(np.sqrt(np.mean(e * e))) if e.size else math.nan
    med = float(np.median(sigma)) if e.size else math.nan
    out.update(rmse=rmse, median_sigma=med, sharpness=med / rmse if rmse > 0 else math.nan)
    b = quartile_bins(sigma)
    out["quartiles"] = [coverage(e[b == k], sigma[b == k]) for k in range(4)]
    out["quartile_n"] = [int((b == k).sum()) for k in range(4)]
    out["windows"] = {w: coverage(e[m], sigma[m]) for w, m in masks.items()}
    out["window_n"] = {w: int(m.sum()) for w, m in masks.items()}
    out["window_median_sigma"] = {w: float(np.median(sigma[m])) if m.any() else math.nan for w, m in masks.items()}
    misses: list[str] = []
    for label, m in judged(sigma, masks, b).items():
        c = coverage(e[m], sigma[m])
        if not COVER_LO <= c <= COVER_HI:
            misses.append(f"{label} {c:.3f}")
    if e.size and not med <= SHARP_MAX * rmse:
        misses.append(f"median σ {med * 1e3:.1f} mN > {SHARP_MAX} x RMSE {rmse * 1e3:.1f} mN")
    out["misses"] = misses
    out["ok"] = not misses
    return out


def matched(est_ns: np.ndarray, lam: np.ndarray, lam_cov: np.ndarray, truth_ns: np.ndarray, truth: np.ndarray, *,
            pose_ns: Sequence[int], markers: Sequence[tuple[int, bool]], scored_from_ns: int | None = None
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The estimates matched to the truth, from ``scored_from_ns`` (the tare window left out).

    (indices into the track, error (m, 3) N, σ (m, 3) N per axis, the windows' masks of the matched ones).
    """
    from flexmanip_estimator.replay.metrics import match_stamps

    est_ns = np.asarray(est_ns, dtype=np.int64)
    masks_all = windows(est_ns, pose_ns, markers)
    i_e, i_r = match_stamps(est_ns, np.asarray(truth_ns, dtype=np.int64), MATCH_TOL_NS)
    if scored_from_ns is not None:
        keep = est_ns[i_e] >= scored_from_ns
        i_e, i_r = i_e[keep], i_r[keep]
    e = np.asarray(lam, dtype=float)[i_e] - np.asarray(truth, dtype=float)[i_r]
    cov = np.asarray(lam_cov, dtype=float).reshape(-1, 3, 3)[i_e]
    sigma = np.sqrt(np.clip(np.diagonal(cov, axis1=1, axis2=2), 0.0, None))
    return i_e, e, sigma, {w: m[i_e] for w, m in masks_all.items()}


def score(est_ns: np.ndarray, lam: np.ndarray, lam_cov: np.ndarray, truth_ns: np.ndarray, truth: np.ndarray, *,
          pose_ns: Sequence[int], markers: Sequence[tuple[int, bool]], scored_from_ns: int | None = None
          ) -> dict[str, Any]:
    """Score one track against the truth (estimates before ``scored_from_ns``, the tare window, left out)."""
    _, e, sigma, masks = matched(est_ns, lam, lam_cov, truth_ns, truth, pose_ns=pose_ns, markers=markers,
                                 scored_from_ns=scored_from_ns)
    return score_matched(e, sigma, masks)


def replay_matched(r: Recording, *, until_s: float | None = None, prepare: Callable[[Any], None] | None = None
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, dict[str, np.ndarray]] | None:
    """Replay one recording through the shipped Estimator (its first ``until_s`` s); its estimates matched to the truth.

    (indices of the matched estimates, error (m, 3) N, σ (m, 3) N, the windows' masks), as :func:`matched`; None
    when the bag has no truth. ``prepare(estimator)`` runs before the replay (a caller's tap).
    """
    from flexmanip_estimator.params import load_params_file
    from flexmanip_estimator.replay.core import make_estimator, run_replay
    from flexmanip_estimator.rig import RigParams

    params = load_params_file(r.params)
    est = make_estimator(RigParams.from_params(params), params)
    if prepare is not None:
        prepare(est)
    taps = _Taps(est)
    data = run_replay(r.bag, params, tare_window_s=r.tare_window_s, until_s=until_s, estimators={"model": taps})
    if data.truth is None or len(data.truth.stamps) == 0:
        return None
    tr = data.tracks["model"]
    return matched(tr.stamps, tr.lam, tr.lam_cov, data.truth.stamps, data.truth.values, pose_ns=taps.pose_ns,
                   markers=taps.markers, scored_from_ns=data.scored_from_ns)


def score_matched(e: np.ndarray, sigma: np.ndarray, masks: dict[str, np.ndarray]) -> dict[str, Any]:
    """Score matched errors and σ (:func:`matched`'s output) per axis."""
    axes = {AXES[k]: score_axis(e[:, k], sigma[:, k], masks) for k in range(3)}
    return {"axes": axes, "ok": all(a["ok"] for a in axes.values()), "matched": int(e.shape[0]),
            "nan_sigma": int((~np.isfinite(sigma)).sum())}


def score_recording(r: Recording) -> dict[str, Any]:
    """Replay one recording through the shipped Estimator and score its uncertainty."""
    got = replay_matched(r)
    if got is None:
        return {"name": r.name, "set": r.set, "ok": False, "error": "no truth in the bag"}
    return {"name": r.name, "set": r.set, **score_matched(*got[1:])}


def recordings(sets: Sequence[str], cache: str | Path, only: Sequence[str] | None = None) -> list[Recording]:
    """The recordings of ``sets``: ``bundled`` (bags/), ``dev`` / ``heldout`` (the family's cache, not generated)."""
    out: list[Recording] = []
    if "bundled" in sets:
        for b in BUNDLED:
            out.append(Recording(b, "bundled", str(REPO / "bags" / b), str(REPO / "bags" / f"{b}.params.yaml"),
                                 BUNDLED_TARE_S))
    for s in ("dev", "heldout"):
        if s in sets:
            from flexmanip_estimator.validation import family

            for d in family.draws(s):
                p = family.paths(d, cache)
                if not Path(p["bag"]).exists():
                    raise FileNotFoundError(f"{p['bag']}: not in the cache (python -m flexmanip_estimator."
                                            f"validation {s} --generate-only)")
                out.append(Recording(d.name, s, str(p["bag"]), str(p["params"]), FAMILY_TARE_S))
    return [r for r in out if not only or r.name in only]


def _c(x: float) -> str:
    return "  -  " if not math.isfinite(x) else f"{x:.3f}"


def table(records: Sequence[dict[str, Any]]) -> str:
    """A text table: per recording and axis, coverage overall / quartiles / windows, median σ vs RMSE."""
    head = (f"{'recording':<16}{'ax':<3}{'cover':>7} {'q1':>6}{'q2':>6}{'q3':>6}{'q4':>6} {'occl':>6}{'loss':>6}"
            f"{'warm':>6} {'medσ':>7}{'rmse':>7}{'ratio':>6}  verdict")
    lines = [head]
    for rec in records:
        if "axes" not in rec:
            lines.append(f"{rec['name']:<16}error: {rec.get('error')}")
            continue
        for ax, a in rec["axes"].items():
            w = a["windows"]
            wn = a["window_n"]
            ws = [_c(w[k]) if wn[k] >= MIN_N else ("(" + _c(w[k]).strip() + ")" if wn[k] else "  -  ")
                  for k in WINDOWS]
            lines.append(f"{rec['name'] + ' ' + rec['set'][:3]:<16}{ax:<3}{_c(a['coverage']):>7} "
                         + "".join(f"{_c(c):>6}" for c in a["quartiles"])
                         + " " + "".join(f"{s:>6}" for s in ws)
                         + f" {a['median_sigma'] * 1e3:>6.1f}m{a['rmse'] * 1e3:>6.1f}m{a['sharpness']:>6.2f}  "
                         + ("ok" if a["ok"] else "MISS: " + "; ".join(a["misses"])))
    lines.append(f"coverage of |e| <= 2σ, target [{COVER_LO}, {COVER_HI}]; windows in () have < {MIN_N} estimates "
                 f"(not judged); medσ <= {SHARP_MAX} x rmse")
    return "\n".join(lines)


def add_recording_args(p: argparse.ArgumentParser) -> None:
    """The recording selection of the calibration tools' CLIs: sets, --cache, --only."""
    from flexmanip_estimator.validation import family

    p.add_argument("sets", nargs="+", choices=("bundled", "dev", "heldout"))
    p.add_argument("--cache", default=str(family.DEFAULT_CACHE))
    p.add_argument("--only", nargs="*", default=None, metavar="NAME")


def parse_recordings(p: argparse.ArgumentParser, argv: Sequence[str] | None
                     ) -> tuple[argparse.Namespace, list[Recording]] | int:
    """Parse ``argv`` (with :func:`add_recording_args`'s arguments) and select the recordings.

    An exit code (2) instead on a usage error or a recording missing from the cache.
    """
    try:
        a = p.parse_args(argv)
        return a, recordings(a.sets, a.cache, a.only)
    except SystemExit as e:
        return int(e.code or 0) and 2
    except FileNotFoundError as e:
        print(f"{p.prog}: {e}", file=sys.stderr)
        return 2


def map_recordings(fn: Any, recs: Sequence[Recording], jobs: int) -> list[Any]:
    """``fn`` over the recordings, in ``jobs`` processes when more than one."""
    if jobs > 1:
        with ProcessPoolExecutor(jobs) as ex:
            return list(ex.map(fn, recs))
    return [fn(r) for r in recs]


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    p = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation.calibration",
                                description="Score λ's published uncertainty (coverage of ±2σ, sharpness).")
    add_recording_args(p)
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--json", default=None, help="write the records as JSON")
    got = parse_recordings(p, argv)
    if isinstance(got, int):
        return got
    a, recs = got
    out = map_recordings(score_recording, recs, a.jobs)
    print(table(out))
    if a.json:
        Path(a.json).parent.mkdir(parents=True, exist_ok=True)
        Path(a.json).write_text(json.dumps(out, indent=1, default=float))
    ok = all(r.get("ok") for r in out)
    print("calibration:", "PASS" if ok else "MISS", f"({sum(bool(r.get('ok')) for r in out)}/{len(out)} recordings)")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
