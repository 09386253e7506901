"""Convergence of the discretised rig: ``python -m flexmanip_estimator.sim.convergence``.

Prints three tables:
1. statics of the clamped link vs theory: small tip load vs ``F L^3 / (3 EI)``, and tension +
   lateral tip load vs the exact elastica (tip and mid-point error), graded vs uniform chains;
2. the hanging rig's constraint force vs the total weight;
3. dynamics: the truth λ of a short vigorous run vs a fine reference (N = 40, dt = 1/24000 s).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence

import numpy as np

from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.sim.config import SimSettings
from flexmanip_estimator.sim.elastica import cantilever_tip_deflection, solve_elastica
from flexmanip_estimator.sim.rigmodel import RigSim
from flexmanip_estimator.sim.simulate import run
from flexmanip_estimator.sim.statics import clamped_chain_static

END_RATIO = 1.2**19   # l_last / l_first of the default chain (N = 20, growth 1.2)


def graded_growth(n: int, end_ratio: float = END_RATIO) -> float:
    """Growth factor giving the same last/first segment ratio for any N (refinement study)."""
    return float(end_ratio ** (1.0 / (n - 1)))


def static_errors(rig: RigParams, n: int, growth: float, *, lateral: float = 3.0, tension: float | None = None,
                  small: float = 1.0e-4) -> dict[str, float]:
    """Errors of the clamped chain: cantilever (relative) and tensioned elastica (tip, mid; m)."""
    L, EI = rig.link_length, rig.link_ei
    T = rig.total_mass * float(np.linalg.norm(rig.gravity)) if tension is None else tension
    s = SimSettings(n_segments=n, growth=growth)
    sim = clamped_chain_static(rig, s, np.array([small, 0.0, 0.0]))
    cant = (sim.points_at(np.array([L]))[0, 0] - cantilever_tip_deflection(L, EI, small)) / \
        cantilever_tip_deflection(L, EI, small)
    el = solve_elastica(L, EI, lateral, T)
    sim = clamped_chain_static(rig, s, np.array([lateral, 0.0, T]))
    arcs = np.array([L, 0.5 * L])
    err = np.linalg.norm(sim.points_at(arcs)[:, [0, 2]] - el.position(arcs), axis=1)
    return {"cantilever_rel": float(cant), "elastica_tip": float(err[0]), "elastica_mid": float(err[1]),
            "elastica_tip_deflection": float(el.position(np.array([L]))[0, 0])}


def hanging_error(rig: RigParams, n: int, dt: float, settle: float = 0.5) -> float:
    """|λ_z + total weight| / weight after ``settle`` s of the straight-hanging rig."""
    s = SimSettings(n_segments=n, growth=graded_growth(n), timestep=dt)
    sim = RigSim(rig, s)
    for _ in range(round(settle / sim.dt)):
        sim.step()
    W = rig.total_mass * float(np.linalg.norm(rig.gravity))
    lam = sim.lam()
    return float(np.linalg.norm(lam - np.array([0.0, 0.0, -W])) / W)


def dynamic_lambda(rig: RigParams, n: int, dt: float, duration: float = 2.0, seed: int = 5) -> np.ndarray:
    """Truth λ at 1 kHz of a short vigorous run (0.2 s settle, 0.1 s hands-off, 0.4 s ramp)."""
    s = SimSettings(n_segments=n, growth=graded_growth(n), timestep=dt, settle_time=0.2, scenario="vigorous",
                    duration=duration, hands_off=0.1, ramp=0.4, seed=seed)
    return run(rig, s).lam


def tables(rig: RigParams | None = None, *, ns: Sequence[int] = (8, 12, 16, 20, 24, 32, 40),
           dyn: Sequence[tuple[int, float]] = ((10, 1 / 6000), (20, 1 / 3000), (20, 1 / 6000), (20, 1 / 12000),
                                               (30, 1 / 12000), (40, 1 / 3000), (40, 1 / 6000), (40, 1 / 12000)),
           ref: tuple[int, float] = (40, 1 / 24000), duration: float = 2.0) -> dict[str, list[dict[str, float]]]:
    """Compute the three tables (see the module docstring)."""
    rig = RigParams.default() if rig is None else rig
    statics = []
    for n in ns:
        g = static_errors(rig, n, graded_growth(n))
        u = static_errors(rig, n, 1.0)
        statics.append({"N": n, "growth": graded_growth(n), "cant_rel_graded": g["cantilever_rel"],
                        "cant_rel_uniform": u["cantilever_rel"], "tip_graded": g["elastica_tip"],
                        "mid_graded": g["elastica_mid"], "tip_uniform": u["elastica_tip"],
                        "mid_uniform": u["elastica_mid"]})
    hanging = [{"N": n, "dt": dt, "rel": hanging_error(rig, n, dt)} for n, dt in ((8, 1 / 3000), (20, 1 / 6000),
                                                                                  (40, 1 / 12000))]
    lam_ref = dynamic_lambda(rig, *ref, duration=duration)
    dynamics = []
    for n, dt in dyn:
        lam = dynamic_lambda(rig, n, dt, duration=duration)
        m = min(lam.shape[0], lam_ref.shape[0])
        e = lam[:m] - lam_ref[:m]
        dynamics.append({"N": n, "dt": dt, "rms": float(np.sqrt(np.mean(np.sum(e**2, axis=1)))),
                         "max": float(np.abs(e).max()), "lam_span": float(np.ptp(lam_ref[:m], axis=0).max())})
    return {"statics": statics, "hanging": hanging, "dynamics": dynamics}


def format_tables(t: dict[str, list[dict[str, float]]]) -> str:
    """Markdown of :func:`tables`."""
    lines = ["Clamped link statics (lateral 3 N + tension = rig weight vs elastica; 1e-4 N vs F L^3/3EI)",
             "| N | growth | cantilever err graded | uniform | elastica tip err graded (mm) | mid | "
             "tip err uniform (mm) | mid |", "|---|---|---|---|---|---|---|---|"]
    for r in t["statics"]:
        lines.append(f"| {r['N']} | {r['growth']:.3f} | {100 * r['cant_rel_graded']:+.3f} % | "
                     f"{100 * r['cant_rel_uniform']:+.3f} % | {1e3 * r['tip_graded']:.4f} | "
                     f"{1e3 * r['mid_graded']:.4f} | "
                     f"{1e3 * r['tip_uniform']:.4f} | {1e3 * r['mid_uniform']:.4f} |")
    lines += ["", "Hanging rig: |λ - (0, 0, -W)| / W after 0.5 s", "| N | dt (s) | rel err |", "|---|---|---|"]
    for r in t["hanging"]:
        lines.append(f"| {r['N']} | {r['dt']:.3g} | {r['rel']:.2e} |")
    lines += ["", "Dynamics: truth λ vs reference N = 40, dt = 1/24000 s (vigorous, 2 s)",
              "| N | dt (s) | rms |λ - λ_ref| (N) | max (N) | λ span (N) |", "|---|---|---|---|---|"]
    for r in t["dynamics"]:
        lines.append(f"| {r['N']} | {r['dt']:.3g} | {r['rms']:.2e} | {r['max']:.2e} | {r['lam_span']:.2f} |")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Print the convergence tables."""
    del argv
    print(format_tables(tables()))
    return 0


if __name__ == "__main__":
    sys.exit(main())


