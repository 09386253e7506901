"""Score the estimator on family recordings against the simulator's true contact force (issue 12, item 7).

Each recording is replayed with the offline replay's public API (:func:`flexmanip_estimator.replay.core.
run_replay`, tare window 0, the same code as ``flexmanip-replay --tare-window 0``) and every estimate,
from the first on, is compared with ``/truth/contact_wrench`` at the same F/T stamp.
"""

from __future__ import annotations

import json
import math
import time
from collections import Counter
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.params import load_params_file, validate

AXES = ("x", "y", "z")
MATCH_TOL_NS = 200_000          # estimates carry the F/T stamp itself; 0.2 ms is only float slack
LAG_MIN_STD = 0.1               # N: lag only where the lateral truth force moves this much
LAG_MAX_MS = 150
PAPER_MODEL = {"link.mode_shape": "clamped_free", "link.axial_shortening": "second_order", "link.inertia": False}
VARIANTS = ("model", "naive", "fit", "paper")


# ------------------------------------------------------------------------------------------------ targets
def targets(noise_factor: float) -> dict[str, float]:
    """Issue 12's targets at a noise factor in [1, 3] (linear between the 1x and 3x values)."""
    u = (min(3.0, max(1.0, noise_factor)) - 1.0) / 2.0
    return {"rmse": 0.02 + 0.03 * u, "mean": 0.008 + 0.012 * u, "max": 0.5 + 0.5 * u, "lag_ms": 3.0,
            "coverage": 0.99}


STATIC_BIAS = 0.002             # N per axis: |mean λ - truth| on the static recording (noise-induced bias)


# ------------------------------------------------------------------------------------------------ metrics
def error_metrics(err: np.ndarray) -> dict[str, list[float]]:
    """Per-axis RMSE, mean and max |e| of an (n, 3) error (NaN when empty)."""
    err = np.asarray(err, dtype=float).reshape(-1, 3)
    if err.shape[0] == 0:
        nan = [math.nan] * 3
        return {"rmse": nan, "mean": nan, "max": nan}
    return {"rmse": np.sqrt(np.mean(err * err, axis=0)).tolist(), "mean": err.mean(axis=0).tolist(),
            "max": np.abs(err).max(axis=0).tolist()}


def lag_ms(est_ns: np.ndarray, est: np.ndarray, ref_ns: np.ndarray, ref: np.ndarray, *,
           max_lag_ms: int = LAG_MAX_MS, subsample: bool = False) -> float:
    """Lag (ms, 1 ms steps) of ``est`` behind ``ref``: the d maximising corr(est(t), ref(t - d)).

    The correlation is normalised (Pearson's, means removed over the overlap at each d), so a slow axis whose
    overlap sum barely changes with d still peaks at its lag. ``ref`` is linearly interpolated at ``t - d``;
    positive: the estimate is late. ``subsample``: refine the peak by a parabola through the correlations at
    d - 1, d, d + 1 (a fraction of a ms). NaN if too few samples; ±inf when the best lag is at the edge of the
    search (the true lag is beyond it).
    """
    est_ns = np.asarray(est_ns, dtype=np.int64)
    ref_ns = np.asarray(ref_ns, dtype=np.int64)
    if est_ns.size < 10 or ref_ns.size < 10:
        return math.nan
    o = np.argsort(ref_ns)
    t_r = (ref_ns[o] - ref_ns[o][0]) * 1e-9
    r_v = np.asarray(ref, dtype=float)[o]
    t_e = (est_ns - ref_ns[o][0]) * 1e-9
    e_v = np.asarray(est, dtype=float)
    corr: dict[int, float] = {}
    best, best_c = math.nan, -math.inf
    for d in range(-max_lag_ms, max_lag_ms + 1):
        tq = t_e - d * 1e-3
        ok = (tq >= t_r[0]) & (tq <= t_r[-1])
        if ok.sum() < 10:
            continue
        a = e_v[ok] - e_v[ok].mean()
        b = np.interp(tq[ok], t_r, r_v)
        b = b - b.mean()
        den = math.sqrt(float(a @ a) * float(b @ b))
        c = float(a @ b) / den if den > 0 else -math.inf
        corr[d] = c
        if c > best_c:
            best, best_c = float(d), c
    if abs(best) >= max_lag_ms:
        return math.copysign(math.inf, best)
    if subsample and math.isfinite(best):
        d0 = int(best)
        cm, cp = corr.get(d0 - 1, -math.inf), corr.get(d0 + 1, -math.inf)
        curv = cm - 2.0 * best_c + cp
        if math.isfinite(cm) and math.isfinite(cp) and curv < 0:
            best += 0.5 * (cm - cp) / curv
    return best


def excepted_intervals(losses: Sequence[Mapping[str, Any]], max_input_age: float) -> list[tuple[int, int]]:
    """(lo, hi] ns intervals of input wrenches no estimator can serve.

    Inside a tracking loss longer than ``max_input_age``: from the last frame before + max_input_age until
    mocap (pose and twist) is back.
    """
    age = round(max_input_age * 1e9)
    out = []
    for ls in losses:
        a, b = int(ls["last_before_ns"]), int(ls["first_after_ns"])
        if b - a <= age:
            continue
        back = max(b, int(ls.get("first_twist_after_ns") or b))
        out.append((a + age, back))
    return out


def in_intervals(stamps: np.ndarray, intervals: Sequence[tuple[int, int]]) -> np.ndarray:
    """Mask of the stamps inside any (lo, hi] interval."""
    stamps = np.asarray(stamps, dtype=np.int64)
    m = np.zeros(stamps.size, dtype=bool)
    for lo, hi in intervals:
        m |= (stamps > lo) & (stamps <= hi)
    return m


def score_track(est_ns: np.ndarray, lam: np.ndarray, truth_ns: np.ndarray, truth: np.ndarray, *,
                inputs: int, excepted: Sequence[tuple[int, int]] = ()) -> dict[str, Any]:
    """Coverage, per-axis RMSE / mean / max |e| and the lateral lag of one estimate track vs the truth.

    ``inputs``: input wrenches read (from the first on); those inside ``excepted`` intervals are not counted,
    nor estimates there.
    """
    from flexmanip_estimator.replay.metrics import match_stamps

    est_ns = np.asarray(est_ns, dtype=np.int64).reshape(-1)
    lam = np.asarray(lam, dtype=float).reshape(-1, 3)
    truth_ns = np.asarray(truth_ns, dtype=np.int64).reshape(-1)
    truth = np.asarray(truth, dtype=float).reshape(-1, 3)
    n_exc = int(in_intervals(truth_ns, excepted).sum())
    counted = est_ns[~in_intervals(est_ns, excepted)]
    denom = max(0, inputs - n_exc)
    i_e, i_r = match_stamps(est_ns, truth_ns, MATCH_TOL_NS)
    out: dict[str, Any] = {"inputs": int(inputs), "excepted_inputs": n_exc, "estimates": int(est_ns.size),
                           "coverage": (counted.size / denom) if denom else math.nan,
                           "matched": int(i_e.size), **error_metrics(lam[i_e] - truth[i_r])}
    # where the worst error is (s from the first F/T stamp): start-up, a loss, an occlusion, ...
    if i_e.size:
        k_max = np.abs(lam[i_e] - truth[i_r]).argmax(axis=0)
        out["t_max_s"] = ((est_ns[i_e][k_max] - truth_ns.min()) * 1e-9).tolist()
    else:
        out["t_max_s"] = [None, None, None]
    lags: list[float | None] = []
    for k in range(2):
        if i_r.size and float(np.std(truth[i_r, k])) > LAG_MIN_STD:
            lags.append(lag_ms(est_ns[i_e], lam[i_e, k], truth_ns, truth[:, k]))
        else:
            lags.append(None)
    out["lag_ms"] = lags
    return out


def judge(m: Mapping[str, Any], noise_factor: float, *, static: bool = False) -> dict[str, Any]:
    """Pass/fail per target (True/False; None where it does not apply) and overall."""
    t = targets(noise_factor)

    def allle(vals: Sequence[float], lim: float, absolute: bool = False) -> bool:
        v = [abs(x) if absolute else x for x in vals]
        return all(math.isfinite(x) and x <= lim for x in v)

    lags = [x for x in m.get("lag_ms", []) if x is not None]
    p: dict[str, bool | None] = {
        "coverage": bool(math.isfinite(m["coverage"]) and m["coverage"] >= t["coverage"]),
        "rmse": allle(m["rmse"], t["rmse"]),
        "mean": allle(m["mean"], t["mean"], absolute=True),
        "max": allle(m["max"], t["max"]),
        "lag": (all(math.isfinite(x) and x <= t["lag_ms"] for x in lags) if lags else None),
    }
    if static:
        p["bias"] = allle(m["mean"], STATIC_BIAS, absolute=True)
    return {"targets": t, "pass": p, "ok": all(v is not False for v in p.values())}


# ------------------------------------------------------------------------------------------------ replay
@dataclass
class _Failed:
    """What a guarded estimator returns for an input that raised (a rejection, as the node counts it)."""

    stamp_ns: int
    reason: str


class Guarded:
    """An estimator whose on_* never raise: an exception becomes a counted rejection ``exception:<Type>``.

    Mirrors the node's outermost guard, so one bad sample costs that sample, not the whole replay.
    """

    def __init__(self, est: Any) -> None:
        self._est = est
        self.exceptions: Counter = Counter()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)

    def _call(self, stamp: int, fn: Any, *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:
            key = f"exception:{type(exc).__name__}"
            self.exceptions[key] += 1
            return _Failed(int(stamp), key)

    def on_pose(self, stamp_ns: int, position: Any, quat: Any, frame_id: str | None = None) -> Any:
        """Pose, guarded."""
        return self._call(stamp_ns, self._est.on_pose, stamp_ns, position, quat, frame_id)

    def on_markers(self, stamp_ns: int, points: Any, frame_id: str | None = None) -> Any:
        """Markers, guarded."""
        return self._call(stamp_ns, self._est.on_markers, stamp_ns, points, frame_id)

    def on_twist(self, stamp_ns: int, frame_id: str, linear: Any, angular: Any) -> Any:
        """Twist, guarded."""
        return self._call(stamp_ns, self._est.on_twist, stamp_ns, frame_id, linear, angular)

    def on_wrench(self, stamp_ns: int, frame_id: str, force: Any, torque: Any) -> Any:
        """Input wrench -> the estimator's result, or a rejection if it raised."""
        return self._call(stamp_ns, self._est.on_wrench, stamp_ns, frame_id, force, torque)

    def tare(self, window_s: float) -> None:
        """Tare, guarded."""
        self._call(0, self._est.tare, window_s)


def load_params(path: str | Path, overrides: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """The recording's params file with ``overrides`` (dotted names) applied and validated."""
    flat = load_params_file(path)
    if overrides:
        flat = validate({**flat, **overrides})
    return flat


def replay_tracks(bag: str | Path, params: Mapping[str, Any], *, variants: Sequence[str] = ("model", "naive"),
                  markers: bool = True,
                  mocap_noise_scale: float | None = None) -> tuple[Any, dict[str, Any], dict[str, Counter]]:
    """Replay ``bag`` (tare window 0) -> (ReplayData of the first pass, tracks by variant, exceptions).

    ``mocap_noise_scale``: the mocap inputs' deviation from the bag's truth topics scaled by it
    (:mod:`flexmanip_estimator.validation.mocap_noise`; None: as recorded).
    """
    from flexmanip_estimator.replay.core import make_baseline, make_estimator, make_fit, run_replay
    from flexmanip_estimator.rig import RigParams

    wrap: Any = lambda e: e  # noqa: E731
    if mocap_noise_scale is not None:
        from flexmanip_estimator.validation.mocap_noise import MocapNoiseScaled, read_truth

        truth = read_truth(bag)
        wrap = lambda e: MocapNoiseScaled(e, truth, float(mocap_noise_scale))  # noqa: E731
    passes: list[dict[str, Any]] = []
    first: dict[str, Any] = {}
    rig = RigParams.from_params(params)
    if "model" in variants:
        first["model"] = (Guarded(wrap(make_estimator(rig, params))), params)
    if "naive" in variants:
        first["naive"] = (Guarded(wrap(make_baseline(rig, params))), params)
    if "fit" in variants:
        first["fit"] = (Guarded(wrap(make_fit(rig, params))), params)
    if first:
        passes.append(first)
    if "paper" in variants:
        pp = validate({**params, **PAPER_MODEL})
        passes.append({"paper": (Guarded(wrap(make_estimator(RigParams.from_params(pp), pp))), pp)})
    data0 = None
    tracks: dict[str, Any] = {}
    exc: dict[str, Counter] = {}
    for ests in passes:
        pparams = next(iter(ests.values()))[1]
        data = run_replay(bag, pparams, tare_window_s=0.0, estimators={k: v[0] for k, v in ests.items()})
        data0 = data0 or data
        for k, (g, _) in ests.items():
            tracks[k] = data.tracks[k]
            exc[k] = g.exceptions
    return data0, tracks, exc


def score_recording(bag: str | Path, params_path: str | Path, sidecar: Mapping[str, Any], *,
                    variants: Sequence[str] = ("model", "naive"),
                    overrides: Mapping[str, Any] | None = None,
                    mocap_noise_scale: float | None = None) -> dict[str, Any]:
    """Replay one family recording and score every variant; never raises for the estimator's sake."""
    t0 = time.perf_counter()
    nf = float(sidecar["noise_factor"])
    static = sidecar.get("set") == "static"
    rec: dict[str, Any] = {k: sidecar.get(k) for k in ("name", "index", "set", "summary", "archetype",
                                                        "noise_factor", "markers", "contact_point_auto",
                                                        "pc_error_m", "problems")}
    rec["variants"] = {}
    try:
        params = load_params(params_path, overrides)
        data, tracks, exc = replay_tracks(bag, params, variants=variants, markers=bool(sidecar.get("markers", True)),
                                          mocap_noise_scale=mocap_noise_scale)
        if data.truth is None or len(data.truth.stamps) == 0:
            raise ValueError("the bag has no /truth/contact_wrench")
    except Exception as e:   # a replay that cannot run is a result, not a crash of the validation
        rec["error"] = f"{type(e).__name__}: {' '.join(str(e).split())}"[:300]
        for v in variants:
            rec["variants"][v] = {"coverage": 0.0, **error_metrics(np.zeros((0, 3))), "lag_ms": [None, None],
                                  **judge({"coverage": 0.0, **error_metrics(np.zeros((0, 3)))}, nf, static=static)}
        rec["ok"] = False
        rec["wall_s"] = time.perf_counter() - t0
        return rec
    excepted = excepted_intervals(sidecar.get("tracking_losses", []), float(params["max_input_age"]))
    for v, tr in tracks.items():
        m = score_track(tr.stamps, tr.lam, data.truth.stamps, data.truth.values, inputs=data.inputs,
                        excepted=excepted)
        m["rejections"] = dict(Counter(tr.rejections).most_common(6))
        m["exceptions"] = int(sum(exc[v].values()))
        m.update(judge(m, nf, static=static))
        rec["variants"][v] = m
    rec["ok"] = bool(rec["variants"].get("model", {}).get("ok", False))
    rec["truth_at_every_ft_stamp"] = len(data.truth.stamps) == int(sidecar.get("n_ft", -1))
    rec["wall_s"] = time.perf_counter() - t0
    return rec


# ------------------------------------------------------------------------------------------------ tables
def _f(x: Any, fmt: str) -> str:
    if isinstance(x, float) and math.isinf(x):
        return "inf"           # no estimates on some recording, or a lag beyond the search
    return "-" if x is None or (isinstance(x, float) and not math.isfinite(x)) else format(x, fmt)


def _pf(p: bool | None) -> str:
    return "n/a" if p is None else ("ok" if p else "FAIL")


def table(records: Sequence[Mapping[str, Any]], variant: str = "model") -> str:
    """Markdown table, one row per recording (errors in mN, lag in ms)."""
    head = ("| rec | rig | nf | RMSE x/y/z mN | mean x/y/z mN | max x/y/z mN | worst at s | lag x/y ms | coverage | "
            "rmse | mean | max | lag | cov | pass |")
    lines = [head, "|" + "---|" * 15]
    for r in records:
        m = r["variants"].get(variant)
        if m is None:
            continue
        p = m["pass"]

        def tri(k: str, absolute: bool = False, mm: Mapping[str, Any] = m) -> str:
            return "/".join(_f(1e3 * (abs(x) if absolute else x), ".0f") if math.isfinite(x) else "-" for x in mm[k])

        lag = "/".join(f">{LAG_MAX_MS}" if isinstance(x, float) and math.isinf(x) else _f(x, ".0f")
                       for x in m.get("lag_ms", [None, None]))
        mx = [x if math.isfinite(x) else -1.0 for x in m["max"]]
        at = _f((m.get("t_max_s") or [None] * 3)[int(np.argmax(mx))], ".2f")
        note = f" ({r['error'][:40]})" if r.get("error") else ""
        extra = f" bias {_pf(p['bias'])}" if "bias" in p else ""
        lines.append(f"| {r['name']} | {r['summary']}{note} | {r['noise_factor']:.2f} | {tri('rmse')} | "
                     f"{tri('mean')} | {tri('max')} | {at} | {lag} | {_f(m['coverage'], '.4f')} | {_pf(p['rmse'])} | "
                     f"{_pf(p['mean'])} | {_pf(p['max'])} | {_pf(p['lag'])} | {_pf(p['coverage'])} | "
                     f"{'PASS' if m['ok'] else 'FAIL'}{extra} |")
    return "\n".join(lines)


def distribution(records: Sequence[Mapping[str, Any]], variant: str = "model") -> dict[str, dict[str, float]]:
    """Median and worst per metric over the recordings (worst = max error, min coverage, max lag)."""
    ms = [r["variants"][variant] for r in records if variant in r["variants"]]
    out: dict[str, dict[str, float]] = {}
    if not ms:
        return out

    def put(name: str, vals: list[float], worst_is_min: bool = False) -> None:
        # a recording without estimates has NaN errors: it is the worst (inf), and counted as such
        v = np.array([x if x is not None else math.nan for x in vals], dtype=float)
        fin = v[np.isfinite(v)]
        med = float(np.median(np.where(np.isfinite(v), v, -math.inf if worst_is_min else math.inf)))
        if worst_is_min:
            worst = float(np.nanmin(np.where(np.isfinite(v), v, 0.0))) if v.size else math.nan
        else:
            worst = math.inf if fin.size < v.size else (float(fin.max()) if fin.size else math.nan)
        finite_worst = (float(fin.min() if worst_is_min else fin.max()) if fin.size else math.nan)
        out[name] = {"median": med, "worst": worst, "worst_with_estimates": finite_worst, "n": int(v.size),
                     "no_estimates": int(v.size - fin.size)}

    for k, ax in enumerate(AXES):
        put(f"rmse_{ax}", [m["rmse"][k] for m in ms])
        put(f"abs_mean_{ax}", [abs(m["mean"][k]) for m in ms])
        put(f"max_{ax}", [m["max"][k] for m in ms])
    lags = [x for m in ms for x in m.get("lag_ms", []) if x is not None]
    if lags:
        put("lag_ms", lags)
    put("coverage", [m["coverage"] for m in ms], worst_is_min=True)
    out["passed"] = {"median": math.nan, "worst": math.nan, "n": sum(bool(m["ok"]) for m in ms)}
    out["coverage"]["worst_with_estimates"] = min((m["coverage"] for m in ms if m.get("estimates", 0) > 0),
                                                  default=math.nan)
    return out


def summary_table(records: Sequence[Mapping[str, Any]], variants: Sequence[str]) -> str:
    """Median / worst per metric for each variant (errors in mN)."""
    lines = ["| variant | recordings passed | metric | median | worst | worst of those with estimates |",
             "|---|---|---|---|---|---|"]
    for v in variants:
        d = distribution(records, v)
        if not d:
            continue
        n = sum(1 for r in records if v in r["variants"])
        for k, st in d.items():
            if k == "passed":
                continue
            scale = 1.0 if k in ("coverage", "lag_ms") else 1e3
            fmt = ".4f" if k == "coverage" else ".1f"
            lines.append(f"| {v} | {d['passed']['n']}/{n} | {k} | {_f(scale * st['median'], fmt)} | "
                         f"{_f(scale * st['worst'], fmt)} | "
                         f"{_f(scale * st.get('worst_with_estimates', math.nan), fmt)} |")
    return "\n".join(lines)


def write_json(path: str | Path, doc: Any) -> None:
    """JSON with NaN/inf as null."""

    def clean(x: Any) -> Any:
        if isinstance(x, float):
            return x if math.isfinite(x) else None
        if isinstance(x, Mapping):
            return {str(k): clean(v) for k, v in x.items()}
        if isinstance(x, list | tuple):
            return [clean(v) for v in x]
        if isinstance(x, np.generic):
            return clean(x.item())
        return x

    Path(path).parent.mkdir(parents=True, exist_ok=True)
    Path(path).write_text(json.dumps(clean(doc), indent=1), encoding="utf-8")
