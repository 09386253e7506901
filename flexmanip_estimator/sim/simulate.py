"""Run a scenario on the MuJoCo rig and sample the noise-free truth at the sensor rates."""

from __future__ import annotations

from dataclasses import dataclass, field

import mujoco
import numpy as np

from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.sim.config import SimSettings
from flexmanip_estimator.sim.rigmodel import RigSim, quat_xyzw_to_matrix
from flexmanip_estimator.sim.scenarios import ContinuousYaw, HandScenario


@dataclass
class Truth:
    """Noise-free samples (times in s since the start of the recording)."""

    ft_t: np.ndarray            # (n_ft,)
    lam: np.ndarray             # (n_ft, 3) world
    input_force: np.ndarray     # (n_ft, 3) sensor frame, wrench the handle applies to the body
    input_torque: np.ndarray    # (n_ft, 3) sensor frame, about the sensor origin
    mc_t: np.ndarray            # (n_mc,)
    pos: np.ndarray             # (n_mc, 3) body origin in world
    quat: np.ndarray            # (n_mc, 4) x y z w, body -> world
    vel_world: np.ndarray       # (n_mc, 3) velocity of the body origin, world
    omega_body: np.ndarray      # (n_mc, 3)
    markers: np.ndarray         # (n_mc, n_markers, 3) world
    tip_lateral: np.ndarray     # (n_mc,) lateral tip offset from the body's z axis through the root, m
    settle_lam: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))  # λ over the settle period
    dt: float = 0.0


def _sample_steps(rate: float, dt: float, n_steps: int) -> np.ndarray:
    """Step indices of a sensor of ``rate`` Hz (nearest step when the period is not a multiple of dt)."""
    n = int(np.floor(n_steps * dt * rate + 1e-9))
    idx = np.rint(np.arange(n) / (rate * dt)).astype(np.int64)
    return idx[idx < n_steps]


def run(rig: RigParams, s: SimSettings) -> Truth:
    """Simulate ``s.settle_time`` of zero wrench then ``s.duration`` of the scenario."""
    sim = RigSim(rig, s)
    m, d, dt = sim.model, sim.data, sim.dt
    n_settle = round(s.settle_time / dt)
    settle_lam = np.empty((n_settle, 3))
    # optional settle damping: scale every velocity by (1 - dt/τ) per step (a viscous relaxation to rest)
    keep = 1.0 - dt / s.settle_damping if s.settle_damping > 0 else 1.0
    for k in range(n_settle):
        sim.step()
        if keep != 1.0:
            d.qvel[:] *= keep
        settle_lam[k] = sim.lam()
    n_steps = round(s.duration / dt)
    ft_steps = _sample_steps(s.sensors.ft_rate, dt, n_steps)
    mc_steps = _sample_steps(s.sensors.mocap_rate, dt, n_steps)
    is_ft = np.zeros(n_steps, dtype=bool)
    is_ft[ft_steps] = True
    is_mc = np.zeros(n_steps, dtype=bool)
    is_mc[mc_steps] = True
    scen = HandScenario(s.scenario, s.duration, hands_off=s.hands_off, ramp=s.ramp, seed=s.seed,
                        force_scale=s.force_scale, torque_scale=s.torque_scale)
    Rsb = quat_xyzw_to_matrix(rig.input_ft_quat)
    p_ft = np.asarray(rig.input_ft_position, dtype=float)
    com_b = np.asarray(rig.body_first_moment, dtype=float) / rig.body_mass
    arcs = np.asarray(rig.marker_arclengths, dtype=float)
    root_b = rig.link_root
    nft, nmc = ft_steps.size, mc_steps.size
    out = Truth(ft_t=ft_steps * dt, lam=np.empty((nft, 3)), input_force=np.empty((nft, 3)),
                input_torque=np.empty((nft, 3)), mc_t=mc_steps * dt, pos=np.empty((nmc, 3)),
                quat=np.empty((nmc, 4)), vel_world=np.empty((nmc, 3)), omega_body=np.empty((nmc, 3)),
                markers=np.empty((nmc, arcs.size, 3)), tip_lateral=np.empty(nmc), settle_lam=settle_lam, dt=dt)
    times = np.arange(n_steps) * dt
    env = scen.envelope_many(times)
    ff = scen.feedforward_many(times)
    yaw = ContinuousYaw()
    R = np.empty(9)
    xfrc = d.xfrc_applied[sim.body_id]
    i_ft = i_mc = 0
    for k in range(n_steps):
        qpos, qvel = d.qpos, d.qvel
        p = qpos[0:3].copy()
        mujoco.mju_quat2Mat(R, qpos[3:7])
        Rm = R.reshape(3, 3).copy()
        v = qvel[0:3].copy()
        om_b = qvel[3:6].copy()
        F, T = scen.hand(env[k], ff[k], (v, Rm, om_b), yaw(Rm))
        com = p + Rm @ com_b
        p_h = p + Rm @ p_ft
        xfrc[:3] = F
        xfrc[3:] = T + np.cross(p_h - com, F)
        mujoco.mj_step(m, d)
        if is_ft[k]:
            Rs = Rm @ Rsb
            out.input_force[i_ft] = Rs.T @ F
            out.input_torque[i_ft] = Rs.T @ T
            out.lam[i_ft] = sim.lam()
            i_ft += 1
        if is_mc[k]:
            out.pos[i_mc] = p
            qw = np.empty(4)
            mujoco.mju_mat2Quat(qw, R)
            out.quat[i_mc] = [qw[1], qw[2], qw[3], qw[0]]
            out.vel_world[i_mc] = v
            out.omega_body[i_mc] = om_b
            pts = sim.points_at(arcs)          # kinematics of the pre-step state
            out.markers[i_mc] = pts
            tip_b = Rm.T @ (sim.points_at(np.array([rig.link_length]))[0] - p) - root_b
            out.tip_lateral[i_mc] = float(np.hypot(tip_b[0], tip_b[1]))
            i_mc += 1
    return out
