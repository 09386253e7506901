"""Offline replay: a bag -> the node's Estimator (and the naive baseline) -> estimates and metrics.

The messages are fed in log-time order through the same function as in the node,
:func:`flexmanip_estimator.feed.feed` (convert + dispatch); ``tare`` as the node's ``~/tare``.
The measured and true contact wrenches are only collected; they never reach an estimator. No ROS import here.

Tare: the bundled bags start hands-off with a constant bias on the input F/T.
With ``tare_window_s > 0`` the replay calls ``Estimator.tare(tare_window_s)``
just before the first input wrench, as a user calling the node's ``~/tare``
service at the start of a run. The bias is unknown until the window has passed,
so the error statistics are taken over estimates stamped at or after
``first wrench + tare_window_s`` (``scored_from_s`` in the report).
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator import convert
from flexmanip_estimator.estimation.interface import ContactEstimator, ForceEstimate, Input, Rejection
from flexmanip_estimator.feed import feed
from flexmanip_estimator.replay.bag import INPUT_ROLES, BagError, BagInfo, BagReader, role_topics
from flexmanip_estimator.replay.metrics import compare, signal_stats
from flexmanip_estimator.replay.progress import Progress
from flexmanip_estimator.rig import RigParams


class ReplayError(Exception):
    """The replay cannot run (not a bag problem: e.g. the estimator refuses the params); one line."""


@dataclass
class Track:
    """What one estimator produced: the estimates (arrays after :meth:`finish`) and rejections."""

    name: str
    stamps: Any = field(default_factory=list)   # (n,) int64 ns
    lam: Any = field(default_factory=list)      # (n, 3) N, world
    q: Any = field(default_factory=list)        # (n,) m (NaN for the baseline)
    alpha: Any = field(default_factory=list)    # (n,) rad
    rejections: Counter = field(default_factory=Counter)
    bias: list[float] | None = None
    counters: dict[str, int] = field(default_factory=dict)  # the estimator's own: every input, by reason

    def add(self, result: ForceEstimate | Rejection) -> None:
        """Record an estimate or a rejection (counted by reason)."""
        if isinstance(result, Rejection):
            self.rejections[result.reason.value] += 1
            return
        self.stamps.append(int(result.stamp_ns))
        self.lam.append(np.asarray(result.lam, dtype=float))
        self.q.append(float(result.q))
        self.alpha.append(float(result.alpha))

    def finish(self) -> Track:
        """Convert the lists to arrays (idempotent)."""
        self.stamps = np.asarray(self.stamps, dtype=np.int64).reshape(-1)
        self.lam = np.asarray(self.lam, dtype=float).reshape(-1, 3)
        self.q = np.asarray(self.q, dtype=float).reshape(-1)
        self.alpha = np.asarray(self.alpha, dtype=float).reshape(-1)
        return self

    @property
    def count(self) -> int:
        """Number of estimates."""
        return len(self.stamps)


@dataclass
class Series:
    """A stamped 3-vector signal (header stamps, ns)."""

    stamps: Any = field(default_factory=list)
    values: Any = field(default_factory=list)

    def finish(self) -> Series:
        """Lists -> arrays."""
        self.stamps = np.asarray(self.stamps, dtype=np.int64).reshape(-1)
        self.values = np.asarray(self.values, dtype=float).reshape(-1, 3)
        return self


@dataclass
class ReplayData:
    """Everything the offline replay collected."""

    info: BagInfo
    params_path: str
    inputs: int
    first_wrench_ns: int | None
    tare_window_s: float
    input_force: Series        # tared input force at the body origin, world axes (Fig. 5)
    input_torque: Series       # tared input torque at the body origin, world axes (Fig. 5)
    input_raw_mean: list[float] | None  # mean raw input F/T over the tare window (sensor frame)
    measured: Series | None
    truth: Series | None
    tracks: dict[str, Track]
    wall_s: float
    stop_ns: int | None = None

    @property
    def scored_from_ns(self) -> int | None:
        """Estimates stamped before this are not scored (the tare window)."""
        if self.first_wrench_ns is None:
            return None
        return self.first_wrench_ns + round(self.tare_window_s * 1e9)

    @property
    def t0_ns(self) -> int:
        """Time origin of plots: the first input wrench (or the bag start)."""
        return self.first_wrench_ns if self.first_wrench_ns is not None else self.info.start_ns


EstimatorFactory = Callable[[RigParams, Mapping[str, Any]], ContactEstimator]


def make_estimator(rig: RigParams, params: Mapping[str, Any]) -> ContactEstimator:
    """The node's Estimator, built exactly as the node builds it."""
    try:
        from flexmanip_estimator.estimation.estimator import Estimator
    except ImportError as exc:
        raise ReplayError(f"the estimator is not available: {exc}") from None
    try:
        return Estimator(rig, params)
    except (ValueError, TypeError, KeyError) as exc:
        raise ReplayError(f"bad params for the estimator: {' '.join(str(exc).split())}") from None


def make_baseline(rig: RigParams, params: Mapping[str, Any], **kw: Any) -> ContactEstimator:
    """The naive rigid-body baseline (:mod:`flexmanip_estimator.baselines.naive`)."""
    from flexmanip_estimator.baselines.naive import NaiveEstimator

    return NaiveEstimator(rig, params, **kw)


def run_replay(bag: str | Path, params: Mapping[str, Any], *, params_path: str = "",
               tare_window_s: float = 0.5, until_s: float | None = None,
               estimators: Mapping[str, ContactEstimator] | None = None, baseline: bool = True,
               baseline_kw: Mapping[str, Any] | None = None, measured_topic: str | None = None,
               truth_topic: str | None = None, progress: bool = False) -> ReplayData:
    """Replay ``bag`` through the Estimator (``model``) and the naive baseline (``naive``).

    ``estimators`` overrides the set (name -> object with the on_* interface).
    ``until_s`` stops after that many seconds of log time from the bag start.
    Raises :class:`BagError` for bag problems, :class:`ReplayError` otherwise.
    """
    t_wall = time.monotonic()
    rig = RigParams.from_params(params)
    if estimators is None:
        estimators = {"model": make_estimator(rig, params)}
        if baseline:
            estimators = {**estimators, "naive": make_baseline(rig, params, **dict(baseline_kw or {}))}
    tracks = {name: Track(name) for name in estimators}
    ests = list(estimators.items())
    topics = role_topics(params, measured_topic, truth_topic)
    from flexmanip_estimator.estimation.so3 import quat_to_matrix  # closed form: scipy costs ~50 µs a call

    with BagReader(bag, topics) as reader:
        info = reader.info(INPUT_ROLES)
        stop_ns = None if until_s is None else info.start_ns + round(until_s * 1e9)
        roles = tuple(r for r in ("pose", "twist", "markers", "input_wrench", "measured", "truth")
                      if r in info.topics)
        measured = Series() if "measured" in info.topics else None
        truth = Series() if "truth" in info.topics else None
        fin, tin = Series(), Series()
        total_s = info.duration_s if stop_ns is None else min(info.duration_s, until_s or 0.0)
        bar = Progress(total_s, progress)
        R = None
        inputs = 0
        first_ns: int | None = None
        tare_ns = round(tare_window_s * 1e9)
        raw_sum = np.zeros(6)
        raw_n = 0
        model_name = next(iter(estimators))
        n_msg = 0
        for role, log_ns, msg in reader.messages(roles, stop_ns=stop_ns):
            n_msg += 1
            if role == "input_wrench":
                st, _, force, torque = convert.wrench_from_msg(msg)  # for the tare window and Fig. 5
                if first_ns is None:
                    first_ns = st
                    if tare_window_s > 0:
                        for _, est in ests:
                            est.tare(tare_window_s)
                if tare_window_s > 0 and st - first_ns < tare_ns:
                    raw_sum[:3] += force
                    raw_sum[3:] += torque
                    raw_n += 1
                inputs += 1
                for name, est in ests:
                    res = feed(est, Input.WRENCH, msg)
                    if res is None:  # not for a wrench (the protocol)
                        continue
                    tracks[name].add(res)
                    if name == model_name and R is not None and not isinstance(res, Rejection):
                        tau = np.asarray(res.tau, dtype=float)
                        fin.stamps.append(st)
                        fin.values.append(R @ tau[:3])
                        tin.stamps.append(st)
                        tin.values.append(R @ tau[3:])
            elif role == "pose":
                for _, est in ests:
                    feed(est, Input.POSE, msg)
                quat = convert.pose_from_msg(msg)[2]
                n = float(np.linalg.norm(quat))
                if 0.5 < n < 1.5:  # a bad quaternion is the estimator's business; keep the last R
                    R = quat_to_matrix(quat / n)
            elif role == "twist":
                for _, est in ests:
                    feed(est, Input.TWIST, msg)
            elif role == "markers":
                for _, est in ests:
                    feed(est, Input.MARKERS, msg)
            else:
                st, _, force, _ = convert.wrench_from_msg(msg)
                ser = measured if role == "measured" else truth
                assert ser is not None
                ser.stamps.append(st)
                ser.values.append(force)
            if n_msg % 2000 == 0:
                bar.update((log_ns - info.start_ns) * 1e-9)
        bar.close()
    for name, est in ests:
        tracks[name].finish()
        tracks[name].bias = [float(b) for b in est.tare_bias]
        tracks[name].counters = {str(k): int(v) for k, v in est.counters.items()}
    return ReplayData(
        info=info, params_path=params_path, inputs=inputs, first_wrench_ns=first_ns,
        tare_window_s=max(0.0, tare_window_s), input_force=fin.finish(), input_torque=tin.finish(),
        input_raw_mean=(raw_sum / raw_n).tolist() if raw_n else None,
        measured=measured.finish() if measured is not None else None,
        truth=truth.finish() if truth is not None else None,
        tracks=tracks, wall_s=time.monotonic() - t_wall, stop_ns=stop_ns)


def _clean(stats: Mapping[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in stats.items() if k not in ("i_est", "err")}


def track_report(data: ReplayData, track: Track) -> dict[str, Any]:
    """Counts and errors of one track against the measured force and the truth."""
    out: dict[str, Any] = {"estimates": track.count, "rejections": dict(sorted(track.rejections.items()))}
    frm = data.scored_from_ns
    if data.measured is not None:
        c = compare(track.stamps, track.lam, data.measured.stamps, data.measured.values, from_ns=frm)
        out["matched"] = c["matched"]
        out["error"] = c["error"]
        out["measured"] = c["reference"]
    if data.truth is not None:
        c = compare(track.stamps, track.lam, data.truth.stamps, data.truth.values, from_ns=frm)
        out["matched_truth"] = c["matched"]
        out["error_truth"] = c["error"]
        out["truth"] = c["reference"]
    return out


def build_report(data: ReplayData) -> dict[str, Any]:
    """The JSON report: the contract's keys for the model, plus the baseline, truth and tare."""
    names = list(data.tracks)
    model = data.tracks[names[0]]
    rep = track_report(data, model)
    seconds = data.info.duration_s
    if data.stop_ns is not None:
        seconds = min(seconds, (data.stop_ns - data.info.start_ns) * 1e-9)
    out: dict[str, Any] = {
        "bag": str(data.info.path),
        "storage": data.info.storage,
        "params": data.params_path,
        "inputs": data.inputs,
        "estimates": model.count,
        "rejections": rep["rejections"],
        "counters": dict(model.counters),
        "seconds": seconds,
        "wall_seconds": data.wall_s,
        "matched": rep.get("matched", 0),
        "scored_from_s": (None if data.scored_from_ns is None
                          else (data.scored_from_ns - data.t0_ns) * 1e-9),
        "tare": {
            "window_s": data.tare_window_s,
            "bias": model.bias,
            "input_mean_over_window": data.input_raw_mean,
            "note": "bias fx fy fz tx ty tz of the input F/T in its own frame (N, N m), subtracted after the window",
        },
        "topics": dict(data.info.topics),
    }
    if "error" in rep:
        out["error"] = rep["error"]
        out["measured_force"] = rep["measured"]
    else:
        out["error"] = None
        out["note"] = "the bag has no measured contact wrench: estimates only"
    if "error_truth" in rep:
        out["error_truth"] = rep["error_truth"]
        out["matched_truth"] = rep["matched_truth"]
    for name in names[1:]:
        out.setdefault("baselines", {})[name] = track_report(data, data.tracks[name])
    if data.measured is not None and "naive" in data.tracks and "error" in rep:
        nv = out["baselines"]["naive"].get("error")
        if nv:
            out["rmse_ratio_model_over_naive"] = {
                ax: (rep["error"][ax]["rmse"] / nv[ax]["rmse"] if nv[ax]["rmse"] > 0 else float("nan"))
                for ax in ("x", "y", "z", "norm")}
    return out


def format_table(report: Mapping[str, Any]) -> str:
    """Human-readable per-axis error table (model, baselines; against measured and truth)."""
    lines = [f"bag {report['bag']} ({report.get('storage', '?')}): {report['inputs']} input wrenches, "
             f"{report['estimates']} estimates, {report['seconds']:.2f} s of bag in {report['wall_seconds']:.1f} s"]
    if report.get("rejections"):
        lines.append("  rejections: " + ", ".join(f"{k} {v}" for k, v in report["rejections"].items()))
    tare = report.get("tare") or {}
    if tare.get("window_s"):
        b = tare.get("bias") or tare.get("input_mean_over_window")
        src = "estimator" if tare.get("bias") else "mean raw input over the window"
        if b:
            lines.append(f"  tare over {tare['window_s']:.3g} s ({src}): force bias "
                         f"[{b[0]:+.4f} {b[1]:+.4f} {b[2]:+.4f}] N, torque bias "
                         f"[{b[3]:+.5f} {b[4]:+.5f} {b[5]:+.5f}] N m")
    if report.get("scored_from_s"):
        lines.append(f"  scored from t = {report['scored_from_s']:.3f} s (after the tare window)")

    rows: list[tuple[str, str, Mapping[str, Any], Mapping[str, Any] | None]] = []
    if report.get("error"):
        rows.append(("model", "measured", report["error"], report.get("measured_force")))
    if report.get("error_truth"):
        rows.append(("model", "truth", report["error_truth"], None))
    for name, b in (report.get("baselines") or {}).items():
        if b.get("error"):
            rows.append((name, "measured", b["error"], b.get("measured")))
        if b.get("error_truth"):
            rows.append((name, "truth", b["error_truth"], None))
    if not rows:
        lines.append("  no measured contact wrench in the bag: no errors")
        return "\n".join(lines)
    lines.append(f"  {'estimator':<9} {'vs':<9} {'axis':<5} {'RMSE N':>9} {'max|e| N':>9} {'p99|e| N':>9}"
                 f" {'ref RMS N':>10} {'ref std N':>10}")
    for name, ref, err, sig in rows:
        for ax in ("x", "y", "z", "norm"):
            e = err[ax]
            s = sig[ax] if sig else None
            rms = f"{s['rms']:10.4f} {s['std']:10.4f}" if s else f"{'':10} {'':10}"
            lines.append(f"  {name:<9} {ref:<9} {ax:<5} {e['rmse']:9.4f} {e['max_abs']:9.4f} {e['p99_abs']:9.4f} {rms}")
    ratio = report.get("rmse_ratio_model_over_naive")
    if ratio:
        lines.append("  RMSE model/naive: " + "  ".join(f"{ax} {ratio[ax]:.3f}" for ax in ("x", "y", "z", "norm")))
    return "\n".join(lines)


def signal_report(series: Series | None) -> dict[str, Any] | None:
    """RMS/std of a stamped force signal, or None."""
    if series is None or len(series.stamps) == 0:
        return None
    return signal_stats(series.values)


__all__ = ["BagError", "ReplayData", "ReplayError", "Series", "Track", "build_report", "format_table",
           "run_replay"]
