"""The model floor: the contact model fed the MuJoCo rig's true states, against its true λ (issue 21).

No filter, no noise: on a burst of the ``vigorous`` scenario the reference rig (:mod:`flexmanip_estimator.sim`,
a chain of rigid capsules that never imports ``model/``) is stepped; at every F/T sample the model's λ from
the simulator's true body state (R, V, ω), the applied wrench and the link's modal state is compared with the
rig's constraint force. (a, b) is the chain's first-mode amplitude: the tip's lateral offset in body axes
(φ(L_a) = 1, so the model's tip sits where the chain's does and the constraint holds), (ȧ, ḃ) its central
difference over the simulator's step. What remains is the model's own error: the floor no filter can get under.

The reference is refined (40 segments at the family's end-segment ratio, half the automatic step, as
:func:`flexmanip_estimator.validation.family.sim_accuracy`); its own discretisation error is the λ difference
to a finer one (56 segments, a quarter step), reported alongside.

    python -m flexmanip_estimator.validation.floor [--masses 0.076 0.12] [--seconds 2.5]
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import sys
import time
from pathlib import Path
from typing import Any

import mujoco
import numpy as np

from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.sim.config import SimSettings
from flexmanip_estimator.sim.convergence import graded_growth
from flexmanip_estimator.sim.rigmodel import RigSim, auto_timestep
from flexmanip_estimator.sim.scenarios import ContinuousYaw, HandScenario

REPO = Path(__file__).resolve().parents[2]
PAPER_RIG = REPO / "config" / "paper_rig.yaml"
END_RATIO = 1.2**19  # the bundled bags' and the family's end-segment ratio
DEFLECTION_BINS = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 1.0)  # tip deflection / L


def settings(n_segments: int, step_div: float, seconds: float, *, seed: int = 3) -> SimSettings:
    """The vigorous scenario at full amplitude after a short ramp, ``n_segments`` and auto step / ``step_div``."""
    base = SimSettings(scenario="vigorous", duration=seconds, hands_off=0.1, ramp=0.3, settle_time=0.3, seed=seed)
    return dataclasses.replace(base, n_segments=n_segments, growth=graded_growth(n_segments, END_RATIO),
                               timestep=auto_timestep(base) / step_div)


def true_states(rig: RigParams, s: SimSettings) -> dict[str, np.ndarray]:
    """Step the rig through ``s``'s scenario; at the F/T samples: R, V (body), ω, ab, ab_dot, τ (body), λ."""
    sim = RigSim(rig, s)
    m, d, dt = sim.model, sim.data, sim.dt
    keep_v = 1.0 - dt / s.settle_damping if s.settle_damping > 0 else 1.0  # as simulate.run: relax to rest
    for _ in range(round(s.settle_time / dt)):
        sim.step()
        if keep_v != 1.0:
            d.qvel[:] *= keep_v
    n_steps = round(s.duration / dt)
    scen = HandScenario(s.scenario, s.duration, hands_off=s.hands_off, ramp=s.ramp, seed=s.seed,
                        force_scale=s.force_scale, torque_scale=s.torque_scale)
    times = np.arange(n_steps) * dt
    env, ff = scen.envelope_many(times), scen.feedforward_many(times)
    yaw = ContinuousYaw()
    com_b = np.asarray(rig.body_first_moment, dtype=float) / rig.body_mass
    p_ft = np.asarray(rig.input_ft_position, dtype=float)
    root = rig.link_root
    L = rig.link_length
    Rs, Vs, Ws, tip, taus, lam = (np.empty((n_steps, 3, 3)), np.empty((n_steps, 3)), np.empty((n_steps, 3)),
                                  np.empty((n_steps, 2)), np.empty((n_steps, 6)), np.empty((n_steps, 3)))
    tip_z = np.empty(n_steps)
    R9 = np.empty(9)
    xfrc = d.xfrc_applied[sim.body_id]
    for k in range(n_steps):
        p = d.qpos[0:3].copy()
        mujoco.mju_quat2Mat(R9, d.qpos[3:7])
        R = R9.reshape(3, 3).copy()
        v = d.qvel[0:3].copy()
        om = d.qvel[3:6].copy()
        F, T = scen.hand(env[k], ff[k], (v, R, om), yaw(R))  # the hand of simulate.run
        p_h = p + R @ p_ft
        xfrc[:3] = F
        xfrc[3:] = T + np.cross(p_h - (p + R @ com_b), F)
        mujoco.mj_step(m, d)
        # after the step: kinematics and the constraint force of the pre-step state
        tip_b = R.T @ (sim.points_at(np.array([L]))[0] - p) - root
        Rs[k], Vs[k], Ws[k], tip[k], tip_z[k] = R, R.T @ v, om, tip_b[:2], tip_b[2]
        taus[k, :3] = R.T @ F
        taus[k, 3:] = R.T @ (T + np.cross(p_h - p, F))  # about the body origin
        lam[k] = sim.lam()
    abd = np.empty_like(tip)
    abd[1:-1] = (tip[2:] - tip[:-2]) / (2.0 * dt)
    abd[0], abd[-1] = abd[1], abd[-2]
    stride = max(1, round(1.0 / (s.sensors.ft_rate * dt)))
    keep = np.arange(0, n_steps, stride)
    keep = keep[(times[keep] >= s.hands_off + s.ramp) & (keep > 0) & (keep < n_steps - 1)]
    return {"t": times[keep], "R": Rs[keep], "V": Vs[keep], "w": Ws[keep], "ab": tip[keep], "abd": abd[keep],
            "tau": taus[keep], "lam": lam[keep], "tip_z": tip_z[keep], "dt": np.array(dt)}


def model_lam(rig: RigParams, st: dict[str, np.ndarray], *, inertia: bool) -> np.ndarray:
    """The model's λ (world, N) at the true states."""
    from flexmanip_estimator.model import ContactModel

    cm = ContactModel(rig, inertia=inertia)
    return cm.solve_batch(st["R"], st["V"], st["w"], st["ab"], st["abd"], st["tau"])["lam"]


def rms(e: np.ndarray) -> list[float]:
    """Per-axis RMS (N)."""
    return [float(x) for x in np.sqrt(np.mean(e * e, axis=0))]


def floor(m_link: float, *, seconds: float = 2.5, check_reference: bool = True,
          params: Path = PAPER_RIG) -> dict[str, Any]:
    """The model floor of the shipped rig file with a link of ``m_link`` kg, inertia off and on (N per axis)."""
    values = load_params_file(params)
    values["link.mass"] = m_link
    rig = RigParams.from_params(values)
    t0 = time.perf_counter()
    ref = true_states(rig, settings(40, 2.0, seconds))
    out: dict[str, Any] = {"link_mass": m_link, "seconds": seconds, "n": int(ref["t"].size),
                           "lam_lateral_std": [float(x) for x in np.std(ref["lam"][:, :2], axis=0)]}
    for inertia in (False, True):
        e = model_lam(rig, ref, inertia=inertia) - ref["lam"]
        r = rms(e)
        out["inertia" if inertia else "massless"] = {"rms": r, "lateral": float(np.hypot(r[0], r[1]) / np.sqrt(2)),
                                                      "max_lateral": float(np.abs(e[:, :2]).max())}
    if check_reference:  # the reference's own discretisation: 40 segments / half step against 56 / quarter
        fine = true_states(rig, settings(56, 4.0, seconds))
        n = min(fine["t"].size, ref["t"].size)
        same = np.abs(fine["t"][:n] - ref["t"][:n]).max() < 1e-9
        e = fine["lam"][:n] - ref["lam"][:n] if same else np.full((n, 3), np.nan)
        out["reference_error_rms"] = rms(e)
        e2 = model_lam(rig, fine, inertia=True)[:n] - fine["lam"][:n]
        out["inertia_on_finer_reference"] = rms(e2)
    out["wall_s"] = time.perf_counter() - t0
    return out


def draw_settings(d: Any, n_segments: int, step_div: float, seconds: float | None = None) -> SimSettings:
    """A family draw's own recording (its scenario, hand amplitudes, settling, hands-off and ramp), refined.

    ``d``: a :class:`~flexmanip_estimator.validation.family.Draw`; ``n_segments`` at the family's end-segment
    ratio, the draw's automatic step / ``step_div``; ``seconds`` shortens the recording (None: as drawn). Not a
    short burst from t = 0.1 s: the scenario spreads its pushes over the recording, a short one piles them up.
    """
    base = d.sim if seconds is None else dataclasses.replace(d.sim, duration=seconds)
    return dataclasses.replace(base, n_segments=n_segments, growth=graded_growth(n_segments, END_RATIO),
                               timestep=auto_timestep(base) / step_div)


def axial_gap(rig: RigParams, st: dict[str, np.ndarray], tension: np.ndarray) -> np.ndarray:
    """The chain's tip axial position minus the model's L_a + f_La(ρ) (true (a, b), the model's tension), m."""
    from flexmanip_estimator.model.link import LinkModel

    lm = LinkModel(rig)
    rho = np.sum(st["ab"] ** 2, axis=1)
    out = np.empty(rho.size)
    for k in range(rho.size):
        co = lm.coeffs_exact(float(tension[k]))
        f = lm.tip_axial(co, float(rho[k]))[0] if lm.axial_exact else float(-0.5 * rho[k] * co.c_tip)
        out[k] = st["tip_z"][k] - (rig.link_length + f)
    return out


def floor_draw(d: Any, *, seconds: float | None = None, check_reference: bool = True) -> dict[str, Any]:
    """The model floor of one family draw (its rig, its recording's scenario, refined), all three axes (N).

    The model as the estimator runs it: the draw's params file (the shipped model options: mode shape, axial
    shortening, link inertia) with the TRUE rig's numbers (``d.rig`` alone would take the options' defaults).
    """
    rig = RigParams.from_params({**d.params, **d.rig})
    L = rig.link_length
    t0 = time.perf_counter()
    ref = true_states(rig, draw_settings(d, 40, 2.0, seconds))
    q = np.hypot(ref["ab"][:, 0], ref["ab"][:, 1])
    out: dict[str, Any] = {"name": d.name, "summary": d.summary(), "seconds": float(ref["t"][-1] - ref["t"][0]),
                           "n": int(q.size),
                           "deflection_over_L": {"max": float(q.max() / L), "rms": float(np.sqrt(np.mean(q * q)) / L),
                                                 "p95": float(np.percentile(q, 95) / L)},
                           "lam_std": [float(x) for x in np.std(ref["lam"], axis=0)]}
    errors = {inertia: model_lam(rig, ref, inertia=inertia) - ref["lam"] for inertia in (False, True)}
    for inertia, e in errors.items():
        out["inertia" if inertia else "massless"] = {"rms": rms(e), "max": [float(x) for x in np.abs(e).max(axis=0)]}
    e = errors[True]
    out["inertia_z_rms_by_deflection"] = {
        f"[{lo:.1f},{hi:.1f})": float(np.sqrt(np.mean(e[sel, 2] ** 2)))
        for lo, hi in itertools.pairwise(DEFLECTION_BINS)
        if (sel := (q / L >= lo) & (q / L < hi)).sum() >= 20}
    from flexmanip_estimator.model import ContactModel

    tens = ContactModel(rig, inertia=True).solve_batch(ref["R"], ref["V"], ref["w"], ref["ab"], ref["abd"],
                                                        ref["tau"])["tension"]
    gap = axial_gap(rig, ref, tens)
    out["tip_axial_gap_mm"] = {"rms": float(1e3 * np.sqrt(np.mean(gap * gap))), "max": float(1e3 * np.abs(gap).max())}
    if check_reference:  # the reference's own discretisation: 40 segments / half step against 56 / quarter
        fine = true_states(rig, draw_settings(d, 56, 4.0, seconds))
        n = min(fine["t"].size, ref["t"].size)
        same = np.abs(fine["t"][:n] - ref["t"][:n]).max() < 1e-9
        e = fine["lam"][:n] - ref["lam"][:n] if same else np.full((n, 3), np.nan)
        out["reference_error_rms"] = rms(e)
        out["reference_error_max"] = [float(x) for x in np.abs(e).max(axis=0)]
        out["inertia_on_finer_reference"] = rms(model_lam(rig, fine, inertia=True)[:n] - fine["lam"][:n])
    out["wall_s"] = time.perf_counter() - t0
    return out


def main(argv: list[str] | None = None) -> int:
    """CLI: the floors as JSON lines; exit 1 if a lateral floor with inertia misses its target."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--masses", type=float, nargs="+", default=[0.076, 0.12])
    ap.add_argument("--seconds", type=float, default=None, help="burst length (default 2.5; --long: as drawn)")
    ap.add_argument("--no-reference-check", action="store_true")
    ap.add_argument("--long", type=int, nargs="*", default=None, metavar="I",
                    help="instead: the floor of the long/soft sub-family's draws (family.draw_long), all axes")
    a = ap.parse_args(argv)
    if a.long is not None:
        from flexmanip_estimator.validation import family

        for i in a.long or range(family.N_LONG):
            print(json.dumps(floor_draw(family.draw_long(i), seconds=a.seconds,
                                        check_reference=not a.no_reference_check)), flush=True)
        return 0
    targets = {0.076: 0.004, 0.12: 0.006}  # N lateral (issue 21)
    ok = True
    for ml in a.masses:
        r = floor(ml, seconds=a.seconds or 2.5, check_reference=not a.no_reference_check)
        target = targets.get(round(ml, 3))
        worst = max(r["inertia"]["rms"][:2])
        r["target_lateral"] = target
        r["pass"] = None if target is None else bool(worst <= target)
        ok = ok and r["pass"] is not False
        print(json.dumps(r), flush=True)
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
