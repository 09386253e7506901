"""The replay's report: counts and per-axis errors of each track (JSON) and the printed table."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from flexmanip_estimator.replay.metrics import compare, match_stamps
from flexmanip_estimator.replay.types import ReplayData, Track

AXES = ("x", "y", "z")


def uncertainty_report(data: ReplayData, track: Track) -> dict[str, Any] | None:
    """λ's covariance over the track (world, N²): median and last 3 x 3, σ percentiles, ±2σ coverage of the truth.

    None when the estimator gives no covariance (the naive baseline).
    """
    track.finish()
    if not track.has_sigma:
        return None
    cov = np.asarray(track.lam_cov, dtype=float)
    sig = track.sigma
    out: dict[str, Any] = {
        "lam_cov_median": np.median(cov, axis=0).tolist(), "lam_cov_last": cov[-1].tolist(),
        "sigma_median": dict(zip(AXES, np.median(sig, axis=0).tolist(), strict=True)),
        "sigma_p95": dict(zip(AXES, np.percentile(sig, 95, axis=0).tolist(), strict=True)),
        "units": "N^2 (covariance), N (sigma), world axes"}
    if data.truth is not None and len(data.truth.stamps):
        i_e, i_r = match_stamps(track.stamps, data.truth.stamps)
        frm = data.scored_from_ns
        if frm is not None:
            keep = track.stamps[i_e] >= frm
            i_e, i_r = i_e[keep], i_r[keep]
        if i_e.size:
            inside = np.abs(track.lam[i_e] - data.truth.values[i_r]) <= 2.0 * sig[i_e]
            out["coverage_2sigma_truth"] = dict(zip(AXES, inside.mean(axis=0).tolist(), strict=True))
    return out


def track_report(data: ReplayData, track: Track) -> dict[str, Any]:
    """Counts and errors of one track against the measured force and the truth; its uncertainty (or null)."""
    out: dict[str, Any] = {"estimates": track.count, "rejections": dict(sorted(track.rejections.items()))}
    unc = uncertainty_report(data, track)
    out["uncertainty"] = unc
    if unc is None:
        out["uncertainty_note"] = "this estimator gives no covariance (the naive baseline): no σ"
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
        "uncertainty": rep["uncertainty"],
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
