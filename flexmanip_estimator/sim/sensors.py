"""Seeded sensor models: mocap (pose, finite-difference twist, link markers) and the two F/T sensors.

All times are seconds since the start of the recording; the recorder adds the epoch. ``log``
times are capture + transport delay (jittered, FIFO per topic).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from flexmanip_estimator.sim.config import SimSettings
from flexmanip_estimator.sim.simulate import Truth


@dataclass
class Measured:
    """What the sensors publish (arrays aligned with their stamps)."""

    mc_stamp: np.ndarray       # (n,) capture time of pose / markers
    mc_log: np.ndarray
    pos: np.ndarray            # (n, 3)
    quat: np.ndarray           # (n, 4) x y z w
    markers: np.ndarray        # (n, m, 3), NaN when occluded
    tw_stamp: np.ndarray       # (k,) twist capture time (centre of the difference window)
    tw_log: np.ndarray
    tw_linear: np.ndarray      # (k, 3)
    tw_angular: np.ndarray     # (k, 3)
    tw_frame: str
    ft_stamp: np.ndarray       # (n_ft,)
    in_log: np.ndarray
    in_force: np.ndarray
    in_torque: np.ndarray
    ct_log: np.ndarray
    ct_force: np.ndarray
    ct_torque: np.ndarray


def _fifo(log: np.ndarray, min_gap: float = 1.0e-6) -> np.ndarray:
    """Make a topic's log times strictly increasing (transport is first-in first-out)."""
    out = log.copy()
    for i in range(1, out.size):
        out[i] = max(out[i], out[i - 1] + min_gap)
    return out


def finite_difference_twist(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, half: int,
                            frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Least-squares slope over 2*half+1 poses, as a tracker computes it from its own (noisy) poses.

    Returns (index of the centre sample, linear, angular) for every centre with a full window;
    ``frame == "body"``: V_o and ω in body axes; ``"world"``: Ṙ_o and ω in world axes.
    """
    n = t.size
    centres = np.arange(half, n - half)
    offs = np.arange(-half, half + 1)
    rot = Rotation.from_quat(quat)          # scipy uses x y z w
    lin = np.zeros((centres.size, 3))
    ang = np.zeros((centres.size, 3))
    Rc_inv = rot[centres].inv()
    for o in offs:
        dt = t[centres + o] - t[centres]
        lin += dt[:, None] * pos[centres + o]
        rv = (Rc_inv * rot[centres + o]).as_rotvec()     # body-frame increment from the centre
        ang += dt[:, None] * rv
    den = np.zeros(centres.size)
    for o in offs:
        den += (t[centres + o] - t[centres]) ** 2
    mean_t = np.zeros(centres.size)
    for o in offs:
        mean_t += t[centres + o] - t[centres]
    mean_t /= offs.size
    # slope = Σ (dt - mean)(y) / Σ (dt - mean)^2 ; with a symmetric window mean ≈ 0 but keep it exact
    mean_p = np.mean([pos[centres + o] for o in offs], axis=0)
    lin = lin - offs.size * mean_t[:, None] * mean_p
    den = den - offs.size * mean_t**2
    lin /= den[:, None]
    ang /= den[:, None]       # rotation vectors are ~0 at the centre; the mean term is second order
    if frame == "body":
        lin = Rc_inv.apply(lin)
    else:
        ang = rot[centres].apply(ang)
    return centres, lin, ang


def measure(truth: Truth, s: SimSettings, *, seed: int | None = None) -> Measured:
    """Apply the sensor models of ``s.sensors`` to the truth (deterministic for a seed)."""
    ss = s.sensors
    rng = np.random.default_rng(np.random.SeedSequence([s.seed if seed is None else seed, 0x5E45]))
    k = ss.noise_scale
    n = truth.mc_t.size
    # --- mocap frame: pose noise, one transport delay per frame
    pos = truth.pos + rng.normal(0.0, k * ss.pose_pos_sigma, size=(n, 3))
    drot = Rotation.from_rotvec(rng.normal(0.0, k * np.deg2rad(ss.pose_rot_sigma_deg), size=(n, 3)))
    rq = Rotation.from_quat(truth.quat) * drot
    quat = rq.as_quat()
    quat[quat[:, 3] < 0] *= -1.0
    mc_log = _fifo(truth.mc_t + rng.uniform(ss.mocap_delay[0], ss.mocap_delay[1], size=n))
    # --- markers: noise + occlusion bursts
    mk = truth.markers + rng.normal(0.0, k * ss.marker_sigma, size=truth.markers.shape)
    if ss.occlusion:
        T = truth.mc_t[-1] if n else 0.0
        for j in range(mk.shape[1]):
            t0 = 0.0
            while True:
                t0 += rng.exponential(1.0 / ss.occlusion_rate)
                if t0 >= T:
                    break
                dur = rng.uniform(ss.occlusion_duration[0], ss.occlusion_duration[1])
                sel = (truth.mc_t >= t0) & (truth.mc_t < t0 + dur)
                mk[sel, j, :] = np.nan
                t0 += dur
    # --- twist from the noisy poses; published when the last pose of the window is in
    h = int(ss.twist_half_window)
    centres, lin, ang = finite_difference_twist(truth.mc_t, pos, quat, h, s.twist_frame)
    tw_stamp = truth.mc_t[centres]
    tw_log = _fifo(mc_log[centres + h] + 1.0e-5)
    # --- F/T sensors
    nft = truth.ft_t.size
    in_force = truth.input_force + np.asarray(ss.input_force_bias) + rng.normal(0, k * ss.input_force_sigma, (nft, 3))
    in_torque = (truth.input_torque + np.asarray(ss.input_torque_bias)
                 + rng.normal(0, k * ss.input_torque_sigma, (nft, 3)))
    in_log = _fifo(truth.ft_t + rng.uniform(ss.ft_delay[0], ss.ft_delay[1], size=nft))
    ct_force = truth.lam + rng.normal(0, k * ss.contact_force_sigma, (nft, 3))
    ct_torque = rng.normal(0, k * ss.contact_torque_sigma, (nft, 3))
    ct_log = _fifo(truth.ft_t + rng.uniform(ss.ft_delay[0], ss.ft_delay[1], size=nft))
    return Measured(mc_stamp=truth.mc_t, mc_log=mc_log, pos=pos, quat=quat, markers=mk, tw_stamp=tw_stamp,
                    tw_log=tw_log, tw_linear=lin, tw_angular=ang, tw_frame=s.twist_frame, ft_stamp=truth.ft_t,
                    in_log=in_log, in_force=in_force, in_torque=in_torque, ct_log=ct_log, ct_force=ct_force,
                    ct_torque=ct_torque)
