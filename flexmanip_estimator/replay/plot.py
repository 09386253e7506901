"""Plots in the manner of the paper's Figs. 5-7 (matplotlib, Agg backend)."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from flexmanip_estimator.replay.metrics import match_stamps
from flexmanip_estimator.replay.types import ReplayData

if TYPE_CHECKING:  # matplotlib is imported lazily (only with --plot)
    from matplotlib.axes import Axes

_AX = ("x", "y", "z")
_COLORS = ("tab:red", "tab:green", "tab:blue")


def _gaps(t: np.ndarray, *ys: np.ndarray, gap_s: float = 0.02) -> tuple[np.ndarray, ...]:
    """Insert NaN where consecutive samples are more than ``gap_s`` apart, so lines break at gaps."""
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return (t, *ys)
    cut = np.nonzero(np.diff(t) > gap_s)[0] + 1
    out = [np.insert(t, cut, np.nan)]
    out += [np.insert(np.asarray(y, dtype=float), cut, np.nan, axis=0) for y in ys]
    return tuple(out)


def _robust_ylim(ax: Axes, values: list[np.ndarray], q: float = 99.9, pad: float = 1.3) -> None:
    vals = np.concatenate([np.abs(np.asarray(v, dtype=float)).ravel() for v in values if np.size(v)] or [np.zeros(1)])
    vals = vals[np.isfinite(vals)]
    if vals.size:
        lim = max(float(np.percentile(vals, q)) * pad, 1e-3)
        ax.set_ylim(-lim, lim)


def plot_replay(path: str | Path, data: ReplayData, *, title: str | None = None, max_points: int = 20000) -> None:
    """Write one PNG in the manner of the paper's figures.

    Input wrench (Fig. 5), measured vs estimated contact force per axis (Fig. 6), the error
    (Fig. 7), and the link coordinates q and α over time.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    t0 = data.t0_ns
    names = list(data.tracks)
    model = data.tracks[names[0]]
    baselines = [data.tracks[n] for n in names[1:]]

    def tt(st: np.ndarray) -> np.ndarray:
        return (np.asarray(st, dtype=np.int64) - t0) * 1e-9

    def thin(n: int) -> slice:
        return slice(None, None, max(1, n // max_points))

    fig, axes = plt.subplots(4, 2, figsize=(14, 13), sharex=True)
    fig.suptitle(title or f"{Path(str(data.info.path)).name}: contact-force estimate (world)")
    # Fig. 5: input force/torque at the body origin, world axes (tared)
    s = thin(len(data.input_force.stamps))
    for a, series, sym, what, unit in ((axes[0, 0], data.input_force, "F", "force", "N"),
                                       (axes[1, 0], data.input_torque, "M", "torque", "N m")):
        for k in range(3):
            a.plot(tt(series.stamps)[s], series.values[s, k], color=_COLORS[k], lw=0.8, label=f"{sym}{_AX[k]}")
        a.set_ylabel(f"input {what} [{unit}]")
        a.set_title(f"Fig. 5: input {what} at the body origin (world, tared)")
        a.legend(loc="upper right", fontsize=8)
    # q and alpha
    sm = thin(model.count)
    tq, qq, aa = _gaps(tt(model.stamps)[sm], model.q[sm], model.alpha[sm])
    axes[2, 0].plot(tq, 1e3 * qq, color="k", lw=0.8)
    axes[2, 0].set_ylabel("q [mm]")
    axes[2, 0].set_title("link modal coordinate q")
    axes[3, 0].plot(tq, np.degrees(aa), color="k", lw=0.8)
    axes[3, 0].set_ylabel("α [deg]")
    axes[3, 0].set_title("bending-plane angle α")
    axes[3, 0].set_xlabel("t [s]")
    # Fig. 6: contact force per axis
    for k in range(3):
        a = axes[k, 1]
        if data.measured is not None and len(data.measured.stamps):
            sr = thin(len(data.measured.stamps))
            a.plot(tt(data.measured.stamps)[sr], data.measured.values[sr, k], color="0.55", lw=1.2, label="measured")
        if data.truth is not None and len(data.truth.stamps):
            sr = thin(len(data.truth.stamps))
            a.plot(tt(data.truth.stamps)[sr], data.truth.values[sr, k], color="k", lw=0.6, ls="--", label="truth")
        for b in baselines:
            sb = thin(b.count)
            a.plot(*_gaps(tt(b.stamps)[sb], b.lam[sb, k]), color="tab:orange", lw=0.5, alpha=0.5, label=b.name)
        a.plot(*_gaps(tt(model.stamps)[sm], model.lam[sm, k]), color=_COLORS[k], lw=0.8, label="model estimate")
        if data.measured is not None and len(data.measured.stamps):
            m = data.measured.values[:, k]
            lo, hi = np.percentile(m, [0.1, 99.9])
            span = max(hi - lo, 0.5)
            a.set_ylim(lo - 0.3 * span, hi + 0.3 * span)
        a.set_ylabel(f"λ{_AX[k]} [N]")
        a.set_title(f"Fig. 6: contact force {_AX[k]}")
        a.legend(loc="upper right", fontsize=8)
    # Fig. 7: error (estimate - measured), model solid, baseline faint
    a = axes[3, 1]
    ref = data.measured if data.measured is not None and len(data.measured.stamps) else data.truth
    if ref is not None and len(ref.stamps):
        errs = []
        for tr, kw in [(b, {"lw": 0.4, "alpha": 0.3}) for b in baselines] + [(model, {"lw": 0.7})]:
            i_e, i_r = match_stamps(tr.stamps, ref.stamps)
            err = tr.lam[i_e] - ref.values[i_r]
            if tr is model:
                errs.append(err)
            se = thin(len(i_e))
            for k in range(3):
                a.plot(*_gaps(tt(tr.stamps[i_e])[se], err[se, k]), color=_COLORS[k], label=f"{tr.name} e{_AX[k]}",
                       **kw)
        _robust_ylim(a, errs)
        if data.scored_from_ns is not None and data.tare_window_s > 0:
            a.axvspan(0.0, data.tare_window_s, color="0.9", label="tare window")
        which = "measured" if ref is data.measured else "truth"
        a.set_title(f"Fig. 7: contact force error (estimate - {which})")
        a.legend(loc="upper right", fontsize=7, ncol=2)
    else:
        a.set_title("no measured contact force in the bag")
    a.set_ylabel("error [N]")
    a.set_xlabel("t [s]")
    for row in axes:
        for a in row:
            a.grid(True, lw=0.3)
    fig.tight_layout()
    fig.savefig(str(path), dpi=110)
    plt.close(fig)
