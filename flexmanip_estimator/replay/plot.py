"""The replay's figure (``--plot``, ``make demo``): one PNG meant to be read at 800 px width.

Rows: the input wrench at the body origin (the paper's Fig. 5), the contact force per axis against the
bag's truth and measured force (Fig. 6), the error (Fig. 7) and the link's q and α. The error is the
estimate minus the bag's truth topic where it has one (the measured force carries the reference sensor's
own noise, which would hide the estimator's error), minus the measured force otherwise; the panel says
which. It is drawn as a 0.5 s centred rolling RMS per axis over the raw error (faint), with a histogram of
the raw error per axis beside it.
"""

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
RMS_WINDOW_S = 0.5
WIDTH_IN, DPI = 8.0, 100  # 800 px: the width it is read at (README, docs)


def _gaps(t: np.ndarray, *ys: np.ndarray, gap_s: float = 0.02) -> tuple[np.ndarray, ...]:
    """Insert NaN where consecutive samples are more than ``gap_s`` apart, so lines break at gaps."""
    t = np.asarray(t, dtype=float)
    if t.size < 2:
        return (t, *ys)
    cut = np.nonzero(np.diff(t) > gap_s)[0] + 1
    out = [np.insert(t, cut, np.nan)]
    out += [np.insert(np.asarray(y, dtype=float), cut, np.nan, axis=0) for y in ys]
    return tuple(out)


def rolling_rms(t_s: np.ndarray, e: np.ndarray, window_s: float = RMS_WINDOW_S) -> np.ndarray:
    """Centred rolling RMS of ``e`` (n,) or (n, k) over ``window_s`` of its sample times ``t_s`` (sorted, s).

    Time-based, so gaps (tracking losses, rejected samples) shrink the window instead of stretching it.
    """
    t = np.asarray(t_s, dtype=float)
    e2 = np.asarray(e, dtype=float) ** 2
    if t.size == 0:
        return np.sqrt(e2)
    csum = np.concatenate([np.zeros((1, *e2.shape[1:])), np.cumsum(e2, axis=0)])
    lo = np.searchsorted(t, t - window_s / 2, side="left")
    hi = np.searchsorted(t, t + window_s / 2, side="right")
    n = (hi - lo).reshape(-1, *([1] * (e2.ndim - 1)))
    return np.sqrt((csum[hi] - csum[lo]) / np.maximum(n, 1))


def _sym_ylim(ax: Axes, values: np.ndarray, q: float = 99.5, pad: float = 1.25) -> float:
    vals = np.abs(np.asarray(values, dtype=float)).ravel()
    vals = vals[np.isfinite(vals)]
    lim = max(float(np.percentile(vals, q)) * pad, 1e-3) if vals.size else 1.0
    ax.set_ylim(-lim, lim)
    return lim


def plot_replay(path: str | Path, data: ReplayData, *, title: str | None = None, max_points: int = 6000) -> str:
    """Write the figure to ``path`` (PNG, 800 px wide); returns what the error is against: truth or measured."""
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

    with plt.rc_context({"font.size": 9, "axes.titlesize": 9.5, "legend.fontsize": 8, "axes.titlepad": 3}):
        fig = plt.figure(figsize=(WIDTH_IN, 11.5), dpi=DPI)
        gs = fig.add_gridspec(6, 4, height_ratios=(1, 1, 1, 1, 1.25, 0.9), hspace=0.36, wspace=0.5)
        ax_f, ax_m = fig.add_subplot(gs[0, :2]), fig.add_subplot(gs[0, 2:])
        ax_lam = [fig.add_subplot(gs[1 + k, :], sharex=ax_f) for k in range(3)]
        ax_e = fig.add_subplot(gs[4, :3], sharex=ax_f)
        ax_h = fig.add_subplot(gs[4, 3], sharey=ax_e)
        ax_q, ax_a = fig.add_subplot(gs[5, :2], sharex=ax_f), fig.add_subplot(gs[5, 2:], sharex=ax_f)
        ax_m.sharex(ax_f)
        fig.suptitle(title or f"{Path(str(data.info.path)).name}: contact force estimate (world axes)", y=0.995)

        # Fig. 5: input force / torque at the body origin, world axes (tared)
        s = thin(len(data.input_force.stamps))
        for a, series, sym, what, unit in ((ax_f, data.input_force, "F", "force", "N"),
                                           (ax_m, data.input_torque, "M", "torque", "N m")):
            for k in range(3):
                a.plot(tt(series.stamps)[s], series.values[s, k], color=_COLORS[k], lw=0.7, label=f"{sym}{_AX[k]}")
            a.set_title(f"input {what} at the body origin [{unit}]")
            lo, hi = a.get_ylim()
            a.set_ylim(lo, hi + 0.35 * (hi - lo))  # headroom for the legend
            a.legend(loc="upper left", ncol=3, handlelength=1.2, columnspacing=0.8, framealpha=0.9)

        # Fig. 6: contact force per axis
        sm = thin(model.count)
        have_meas = data.measured is not None and len(data.measured.stamps) > 0
        have_truth = data.truth is not None and len(data.truth.stamps) > 0
        for k, a in enumerate(ax_lam):
            if have_meas:
                assert data.measured is not None
                sr = thin(len(data.measured.stamps))
                a.plot(tt(data.measured.stamps)[sr], data.measured.values[sr, k], color="0.7", lw=0.8, label="measured")
            for b in baselines:
                sb = thin(b.count)
                a.plot(*_gaps(tt(b.stamps)[sb], b.lam[sb, k]), color="tab:orange", lw=0.5, alpha=0.45,
                       label=f"{b.name} baseline")
            if model.finish().has_sigma:  # ±2σ of the published covariance (issue 21)
                tb, lo2, hi2 = _gaps(tt(model.stamps)[sm], model.lam[sm, k] - 2.0 * model.sigma[sm, k],
                                     model.lam[sm, k] + 2.0 * model.sigma[sm, k])
                a.fill_between(tb, lo2, hi2, color=_COLORS[k], alpha=0.22, lw=0, label="±2σ")
            a.plot(*_gaps(tt(model.stamps)[sm], model.lam[sm, k]), color=_COLORS[k], lw=1.0, label="estimate")
            if have_truth:
                assert data.truth is not None
                sr = thin(len(data.truth.stamps))
                a.plot(tt(data.truth.stamps)[sr], data.truth.values[sr, k], color="k", lw=0.7, ls="--", label="truth")
            ref_vals = (data.truth if have_truth else data.measured)
            if ref_vals is not None and len(ref_vals.stamps):
                lo, hi = np.percentile(ref_vals.values[:, k], [0.1, 99.9])
                span = max(hi - lo, 0.5)
                a.set_ylim(lo - 0.15 * span, hi + 0.5 * span)  # headroom for the legend
            a.set_title(f"contact force λ{_AX[k]} [N]")
            a.legend(loc="upper left", ncol=4, handlelength=1.2, columnspacing=0.8, framealpha=0.9)

        # Fig. 7: the error, rolling RMS over the raw error, and its histogram
        ref = data.truth if have_truth else (data.measured if have_meas else None)
        which = "truth" if have_truth else "measured"
        if ref is not None:
            i_e, i_r = match_stamps(model.stamps, ref.stamps)
            te = tt(model.stamps[i_e])
            err = 1e3 * (model.lam[i_e] - ref.values[i_r])  # mN
            frm = data.scored_from_ns
            scored = model.stamps[i_e] >= (frm if frm is not None else 0)
            lim = _sym_ylim(ax_e, err[scored] if scored.any() else err)
            rms = rolling_rms(te, err)
            se = thin(len(te))
            for k in range(3):
                ax_e.plot(*_gaps(te[se], err[se, k]), color=_COLORS[k], lw=0.4, alpha=0.25)
            for k in range(3):
                total = float(np.sqrt(np.mean(err[scored, k] ** 2))) if scored.any() else float("nan")
                ax_e.plot(*_gaps(te[se], rms[se, k]), color=_COLORS[k], lw=1.6,
                          label=f"e{_AX[k]} RMS {total:.0f} mN")
                ax_h.hist(np.clip(err[scored, k], -lim, lim), bins=41, range=(-lim, lim), orientation="horizontal",
                          histtype="step", color=_COLORS[k], lw=1.2, density=True)
            if frm is not None and data.tare_window_s > 0:
                ax_e.axvspan(0.0, data.tare_window_s, color="0.88", zorder=0, label="tare window")
            ax_e.axhline(0.0, color="0.4", lw=0.5)
            note = "" if have_truth else " (no truth topic: includes the sensor's noise)"
            ax_e.set_title(f"error = estimate − {which} [mN]{note}; lines: {RMS_WINDOW_S:g} s rolling RMS")
            ax_e.legend(loc="lower left", ncol=4, handlelength=1.2, columnspacing=0.8, framealpha=0.9)
            ax_h.set_title("error histogram")
            ax_h.tick_params(labelleft=False)
            ax_h.set_xticks([])
        else:
            ax_e.set_title("no truth or measured contact force in the bag")
            ax_h.set_axis_off()

        # the link: q and alpha
        tq, qq, aa = _gaps(tt(model.stamps)[sm], model.q[sm], model.alpha[sm])
        ax_q.plot(tq, 1e3 * qq, color="k", lw=0.8)
        ax_q.set_title("link modal coordinate q [mm]")
        ax_a.plot(tq, np.degrees(aa), color="k", lw=0.8)
        ax_a.set_title("bending-plane angle α [deg]")
        for a in (ax_q, ax_a):  # the error panel's ticks are labelled; its x label would hit q's title
            a.set_xlabel("t [s]")
        for a in (ax_f, ax_m, *ax_lam, ax_e, ax_h, ax_q, ax_a):
            a.grid(True, lw=0.3)
        for a in (ax_f, ax_m, *ax_lam):
            a.tick_params(labelbottom=False)
        fig.subplots_adjust(left=0.08, right=0.98, top=0.965, bottom=0.04)
        fig.savefig(str(path), dpi=DPI)
        plt.close(fig)
    return which if ref is not None else "none"
