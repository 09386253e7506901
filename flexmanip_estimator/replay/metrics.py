"""Match estimates with a reference force by header stamp and summarise the error (pure numpy)."""

from __future__ import annotations

import numpy as np

#: Default matching tolerance: an estimate is scored against the reference sample
#: whose header stamp is nearest, if it is within this many ns.
MATCH_TOL_NS = 1_000_000
AXES = ("x", "y", "z", "norm")


def match_stamps(est_ns: np.ndarray, ref_ns: np.ndarray, tol_ns: int = MATCH_TOL_NS) -> tuple[np.ndarray, np.ndarray]:
    """Indices ``(i_est, i_ref)`` pairing each estimate with the nearest reference stamp within ``tol_ns``.

    ``ref_ns`` need not be sorted. Estimates without a reference within the tolerance are dropped.
    """
    est_ns = np.asarray(est_ns, dtype=np.int64)
    ref_ns = np.asarray(ref_ns, dtype=np.int64)
    if est_ns.size == 0 or ref_ns.size == 0:
        empty = np.zeros(0, dtype=np.int64)
        return empty, empty
    order = np.argsort(ref_ns, kind="stable")
    ref_sorted = ref_ns[order]
    pos = np.searchsorted(ref_sorted, est_ns)
    lo = np.clip(pos - 1, 0, ref_sorted.size - 1)
    hi = np.clip(pos, 0, ref_sorted.size - 1)
    d_lo = np.abs(est_ns - ref_sorted[lo])
    d_hi = np.abs(ref_sorted[hi] - est_ns)
    best = np.where(d_hi < d_lo, hi, lo)
    d = np.minimum(d_lo, d_hi)
    keep = d <= tol_ns
    return np.nonzero(keep)[0], order[best[keep]]


def error_stats(err: np.ndarray) -> dict[str, dict[str, float]]:
    """Per-axis statistics of an ``(n, 3)`` error array in N.

    For ``x``, ``y``, ``z``: RMSE, max |e| and the 99th percentile of |e|. ``norm`` is
    the same for the magnitude of the error vector |e| (so its RMSE is
    sqrt(mean(|e|^2)) = sqrt(rmse_x^2 + rmse_y^2 + rmse_z^2)). Empty input gives NaN.
    """
    err = np.asarray(err, dtype=float).reshape(-1, 3)
    out: dict[str, dict[str, float]] = {}
    cols = [*(err[:, k] for k in range(3)), np.linalg.norm(err, axis=1)]
    for name, col in zip(AXES, cols, strict=True):
        if col.size == 0:
            out[name] = {"rmse": float("nan"), "max_abs": float("nan"), "p99_abs": float("nan")}
            continue
        a = np.abs(col)
        out[name] = {
            "rmse": float(np.sqrt(np.mean(col * col))),
            "max_abs": float(a.max()),
            "p99_abs": float(np.percentile(a, 99.0)),
        }
    return out


def signal_stats(force: np.ndarray) -> dict[str, dict[str, float]]:
    """RMS and standard deviation of an ``(n, 3)`` force per axis and of its magnitude (for scale)."""
    force = np.asarray(force, dtype=float).reshape(-1, 3)
    cols = [*(force[:, k] for k in range(3)), np.linalg.norm(force, axis=1)]
    out: dict[str, dict[str, float]] = {}
    for name, col in zip(AXES, cols, strict=True):
        if col.size == 0:
            out[name] = {"rms": float("nan"), "std": float("nan")}
        else:
            out[name] = {"rms": float(np.sqrt(np.mean(col * col))), "std": float(np.std(col))}
    return out


def compare(est_ns: np.ndarray, est: np.ndarray, ref_ns: np.ndarray, ref: np.ndarray,
            *, tol_ns: int = MATCH_TOL_NS, from_ns: int | None = None) -> dict:
    """Error of ``est`` against ``ref`` over the matched samples with stamp >= ``from_ns``.

    Returns ``{"matched": n, "error": error_stats, "reference": signal_stats,
    "i_est": indices, "err": (n,3)}``; the last two are arrays for plots, not JSON.
    """
    est_ns = np.asarray(est_ns, dtype=np.int64)
    est = np.asarray(est, dtype=float).reshape(-1, 3)
    ref = np.asarray(ref, dtype=float).reshape(-1, 3)
    i_est, i_ref = match_stamps(est_ns, ref_ns, tol_ns)
    if from_ns is not None:
        keep = est_ns[i_est] >= from_ns
        i_est, i_ref = i_est[keep], i_ref[keep]
    err = est[i_est] - ref[i_ref]
    return {
        "matched": int(i_est.size),
        "error": error_stats(err),
        "reference": signal_stats(ref[i_ref]),
        "i_est": i_est,
        "err": err,
    }


def latency_stats(latency_s: np.ndarray) -> dict[str, float]:
    """p50 / p99 / max / mean of latencies in s (NaN when empty)."""
    lat = np.asarray(latency_s, dtype=float)
    lat = lat[np.isfinite(lat)]
    if lat.size == 0:
        return {"p50": float("nan"), "p99": float("nan"), "max": float("nan"), "mean": float("nan"), "n": 0}
    return {"p50": float(np.percentile(lat, 50)), "p99": float(np.percentile(lat, 99)),
            "max": float(lat.max()), "mean": float(lat.mean()), "n": int(lat.size)}
