"""Which term of λ's covariance dominates where: the σ budget of issue 21, per estimate (offline; no hot path).

    python -m flexmanip_estimator.validation.sigma_terms {bundled|dev} ... [--only f10 gentle] [--cache out/family]

Replays a recording as :mod:`.calibration` does and, after every estimate, splits the published covariance
(``fusion.lam_cov``, eq. Σλ of docs/model.md) into its terms, each in world axes (the diagonal, N²):

* ``state_p``: R A Φ P Φᵀ Aᵀ Rᵀ, the filter's covariance at its anchor carried to the F/T stamp, and its blocks
  ``th``, ``ab``, ``w``, ``abd`` (A_k P_kk A_kᵀ of δθ, δ(a, b), δω, δ(ȧ, ḃ) alone: their sum exceeds ``state_p`` by
  the cross terms, mostly the δθ-δ(a, b) correlation the pinned tip makes);
* ``state_q``: R A Q Aᵀ Rᵀ, the white accelerations over t − t_anchor;
* ``scm``: the covariance-matching factor on both (eq. CM);
* ``wrench``: the F/T part B_s Σ_z B_sᵀ (``F_LCOV_Z``); ``wrench_raw``: the same with the raw measured noise.

The state part is recomputed here from the kernel's own arrays (its Jacobian, P, the process-noise scale) and
checked against the kernel's (``F_LCOV_X``): :func:`terms` raises if they differ. The table gives, per axis and per
σ quartile / window of :mod:`.calibration`: the coverage of ±2σ, the RMS error, the median σ and the median of
each term; and the per-recording fit e² ≈ a · state + b · wrench + c (least squares over the estimates): a
consistent σ has a = b = 1, c = 0.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexmanip_estimator.validation import calibration as cal

TERMS = ("state_p", "state_q", "wrench", "wrench_raw", "th", "ab", "w", "abd")
_BLOCKS = ((0, 3), (3, 5), (5, 8), (8, 10))  # δθ, δ(a, b), δω, δ(ȧ, ḃ) in the kernel's error state
RECOMPUTE_RTOL = 1e-9


def _hat(v: NDArray[np.float64]) -> NDArray[np.float64]:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def terms(S: Any, t: int) -> tuple[float, NDArray[np.float64]]:
    """(s_cm, the terms (len(TERMS), 3), world diagonal, N²) of the last estimate at stamp ``t``, from the state ``S``.

    Follows ``fusion.lam_cov`` line by line (eq. Σλ); raises ``AssertionError`` if its state part differs from the
    kernel's (``F_LCOV_X``) by more than :data:`RECOMPUTE_RTOL`.
    """
    from flexmanip_estimator.estimation.kernel import layout as L  # noqa: N812
    from flexmanip_estimator.estimation.kernel.filter import Q_AB0, Q_W0
    from flexmanip_estimator.estimation.kernel.fusion import cm_scale
    from flexmanip_estimator.model.rotations import so3_exp

    F, IS, P, CF, NTF = S[L.S_F], S[L.S_I], S[L.S_P], S[L.S_CF], S[L.S_NTF]
    X = F[L.F_OUT_X:L.F_OUT_X + L.M_SIZE]
    R = X[L.M_R:L.M_R + 9].reshape(3, 3)
    J = F[L.F_JAC:L.F_JAC + 3 * L.JAC_N].reshape(3, L.JAC_N)
    A = J[:, :10].copy()
    A[:, 0:3] -= _hat(F[L.F_OUT_LAMB:L.F_OUT_LAMB + 3])  # −[λ_b]× on δθ (fusion.lam_state_jac)
    dt = max(0.0, (t - int(IS[L.I_T_ANCHOR])) * 1e-9)
    G = A.copy()  # A Φ (constant velocity)
    G[:, 0:3] = A[:, 0:3] @ so3_exp(-X[L.M_W:L.M_W + 3] * dt)
    G[:, 5:8] = A[:, 5:8] + dt * A[:, 0:3]
    G[:, 8:10] = A[:, 8:10] + dt * A[:, 3:5]
    P10 = P[:10, :10]
    qs = float(F[L.F_QSCALE])
    d3, d2 = dt**3 / 3.0, dt * dt / 2.0

    def white(Ap: NDArray[np.float64], Av: NDArray[np.float64], q: float) -> NDArray[np.float64]:
        return q * (d3 * Ap @ Ap.T + dt * Av @ Av.T + d2 * (Ap @ Av.T + Av @ Ap.T))

    SQ = white(A[:, 0:3], A[:, 5:8], Q_W0 * qs) + white(A[:, 3:5], A[:, 8:10], Q_AB0 * qs)
    SP = G @ P10 @ G.T
    scm = float(cm_scale(S))
    CX = F[L.F_LCOV_X:L.F_LCOV_X + 9].reshape(3, 3)
    assert np.allclose(scm * (SP + SQ), CX, rtol=RECOMPUTE_RTOL, atol=1e-15), "σ terms: state part differs"
    Rs = CF[L.CF_RS:L.CF_RS + 9].reshape(3, 3)
    BF, BM = J[:, 10:13], J[:, 13:16]
    # eq. 14: M_b = R_s m + r × F_b, so ∂λ_b/∂F_b = B_F + B_M [r]×
    Bs = np.hstack([(BF + BM @ _hat(CF[L.CF_RPOS:L.CF_RPOS + 3])) @ Rs, BM @ Rs])
    raw = NTF[L.NT_FT, L.NT_VAR:L.NT_VAR + 6]

    def wd(C: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.diag(R @ C @ R.T)

    out = [wd(SP), wd(SQ), wd(F[L.F_LCOV_Z:L.F_LCOV_Z + 9].reshape(3, 3)), wd(Bs @ np.diag(raw) @ Bs.T)]
    out += [wd(G[:, a:b] @ P10[a:b, a:b] @ G[:, a:b].T) for a, b in _BLOCKS]
    return scm, np.array(out)


def record(r: cal.Recording, until_s: float | None = None) -> dict[str, Any]:
    """Replay ``r`` (its first ``until_s`` s).

    Per matched estimate: its error ``e`` (n, 3), ``sigma``, ``scm``, ``terms`` (n, len(TERMS), 3), the windows.
    """
    rows: list[tuple[float, NDArray[np.float64]]] = []
    tapped_est: list[Any] = []

    def tap(est: Any) -> None:  # a σ-terms row at every estimate, from the kernel's state right after it
        kn = est._kernel
        wrench = kn.wrench
        tapped_est.append(est)

        def tapped(t: int, *f: float) -> int:
            code = int(wrench(t, *f))
            if code == 0:
                rows.append(terms(kn.S, t))
            return code

        kn.wrench = tapped

    got = cal.replay_matched(r, until_s=until_s, prepare=tap)
    if got is None:
        raise ValueError(f"{r.name}: no truth in the bag")
    assert len(rows) == tapped_est[0].counters["estimates"], "σ terms: one row per estimate"
    i_e, e, sigma, masks = got
    return {"name": r.name, "e": e, "sigma": sigma,
            "scm": np.array([rows[i][0] for i in i_e]), "terms": np.array([rows[i][1] for i in i_e]),
            "masks": masks}


def fit(e: NDArray[np.float64], state: NDArray[np.float64], wrench: NDArray[np.float64]) -> tuple[float, float, float]:
    """Least squares e² ≈ a · state + b · wrench + c: (a, b, c)."""
    X = np.vstack([state, wrench, np.ones(e.size)]).T
    a, b, c = np.linalg.lstsq(X, e * e, rcond=None)[0]
    return float(a), float(b), float(c)


def table(rec: dict[str, Any]) -> str:
    """Per axis and per σ quartile / window: coverage, RMS error, median σ and terms (mN², s_cm), then the fit."""
    lines = []
    e, sig, T, scm = rec["e"], rec["sigma"], rec["terms"], rec["scm"]
    for k, ax in enumerate(cal.AXES):
        state = scm * (T[:, 0, k] + T[:, 1, k])
        a, b, c = fit(e[:, k], state, T[:, 2, k])
        lines.append(f"{rec['name']} {ax}: e² ≈ {a:.2f} state + {b:.2f} wrench {'+' if c >= 0 else '-'} "
                     f"({math.sqrt(abs(c)) * 1e3:.1f} mN)²")
        b4 = cal.quartile_bins(sig[:, k])
        groups = [(f"q{i + 1}", b4 == i) for i in range(4)] + list(rec["masks"].items())
        for g, m in groups:
            if m.sum() < cal.MIN_N:
                continue
            med = "  ".join(f"{n} {np.median(T[m, j, k]) * 1e6:7.1f}" for j, n in enumerate(TERMS))
            lines.append(f"  {g:<14}n {int(m.sum()):6d} cover {cal.coverage(e[m, k], sig[m, k]):.3f} "
                         f"rms {math.sqrt(float(np.mean(e[m, k] ** 2))) * 1e3:5.1f} medσ "
                         f"{np.median(sig[m, k]) * 1e3:5.1f} mN  scm {np.median(scm[m]):.2f}  {med} (mN²)")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    p = argparse.ArgumentParser(prog="python -m flexmanip_estimator.validation.sigma_terms",
                                description="Split λ's σ into its terms per σ quartile and window.")
    cal.add_recording_args(p)
    got = cal.parse_recordings(p, argv)
    if isinstance(got, int):
        return got
    for r in got[1]:
        print(table(record(r)), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
