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
    has_markers: bool = True   # False: the recorder writes no marker topic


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


def backward_difference_twist(t: np.ndarray, pos: np.ndarray, quat: np.ndarray,
                              frame: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(p[i] - p[i-1]) / (t[i] - t[i-1]) and the rotation increment, stamped at i (a causal tracker).

    Returns (index i, linear, angular) for i = 1 .. n-1; frames as :func:`finite_difference_twist`
    (body: axes of pose i).
    """
    idx = np.arange(1, t.size)
    if idx.size == 0:
        return idx, np.zeros((0, 3)), np.zeros((0, 3))
    rot = Rotation.from_quat(quat)
    dt = (t[idx] - t[idx - 1])[:, None]
    lin = (pos[idx] - pos[idx - 1]) / dt
    ang = (rot[idx - 1].inv() * rot[idx]).as_rotvec() / dt     # body-frame increment
    if frame == "body":
        lin = rot[idx].inv().apply(lin)
    else:
        ang = rot[idx].apply(ang)
    return idx, lin, ang


def _lowpass(x: np.ndarray, rate: float, cutoff: float, order: int) -> np.ndarray:
    """Causal Butterworth along axis 0, started at rest on the first sample (a tracker's filter)."""
    from scipy.signal import butter, lfilter, lfilter_zi

    if x.shape[0] == 0 or cutoff <= 0:
        return x
    b, a = butter(order, min(cutoff, 0.45 * rate), fs=rate)
    zi = lfilter_zi(b, a)
    return np.column_stack([lfilter(b, a, x[:, j], zi=zi * x[0, j])[0] for j in range(x.shape[1])])


def tracked_mask(t: np.ndarray, losses: list[list[float]]) -> np.ndarray:
    """True where a mocap frame at time ``t`` is published (outside every tracking loss [t0, t1])."""
    keep = np.ones(t.size, dtype=bool)
    for t0, t1 in losses:
        keep &= ~((t >= t0) & (t <= t1))
    return keep


def tracker_twist(t: np.ndarray, pos: np.ndarray, quat: np.ndarray, log: np.ndarray, s: SimSettings, *,
                  runs: list[tuple[int, int]]) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The tracker's twist over each run of tracked frames (restarted after a loss).

    Returns (stamp, log time before FIFO, linear, angular).
    """
    ss = s.sensors
    h = 1 if ss.twist_method == "central" else int(ss.twist_half_window)
    stamps, logs, lins, angs = [], [], [], []
    for a, b in runs:
        if ss.twist_method == "backward":
            i, lin, ang = backward_difference_twist(t[a:b], pos[a:b], quat[a:b], s.twist_frame)
            pub = i                                   # published with its own (last) pose
        else:
            # central = the 3-pose least-squares slope ((p[i+1] - p[i-1]) / 2Δt at uniform stamps)
            i, lin, ang = finite_difference_twist(t[a:b], pos[a:b], quat[a:b], h, s.twist_frame)
            pub = i + h
        if ss.twist_lowpass_hz > 0:
            lin = _lowpass(lin, ss.mocap_rate, ss.twist_lowpass_hz, ss.twist_lowpass_order)
            ang = _lowpass(ang, ss.mocap_rate, ss.twist_lowpass_hz, ss.twist_lowpass_order)
        stamps.append(t[a:b][i])
        logs.append(log[a:b][pub] + 1.0e-5)
        lins.append(lin)
        angs.append(ang)
    if not stamps:
        z = np.zeros((0, 3))
        return np.zeros(0), np.zeros(0), z, z
    return np.concatenate(stamps), np.concatenate(logs), np.concatenate(lins), np.concatenate(angs)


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
                if ss.occlusion_both > 0 and rng.uniform() < ss.occlusion_both:
                    mk[sel, :, :] = np.nan
                else:
                    mk[sel, j, :] = np.nan
                t0 += dur
    # --- tracking losses: those frames are never published (no pose, twist or markers)
    mc_t = truth.mc_t
    if ss.tracking_losses:
        keep = tracked_mask(mc_t, ss.tracking_losses)
        mc_t, mc_log, pos, quat, mk = mc_t[keep], mc_log[keep], pos[keep], quat[keep], mk[keep]
    # --- twist from the noisy poses; published when the last pose of the window is in
    if ss.twist_method == "lsq" and ss.twist_lowpass_hz <= 0 and not ss.tracking_losses:
        h = int(ss.twist_half_window)
        centres, lin, ang = finite_difference_twist(mc_t, pos, quat, h, s.twist_frame)
        tw_stamp = mc_t[centres]
        tw_log = _fifo(mc_log[centres + h] + 1.0e-5)
    else:
        runs = _runs_between_losses(mc_t, ss.tracking_losses)
        tw_stamp, tw_log, lin, ang = tracker_twist(mc_t, pos, quat, mc_log, s, runs=runs)
        tw_log = _fifo(tw_log)
    # --- F/T sensors
    nft = truth.ft_t.size
    in_force = truth.input_force + np.asarray(ss.input_force_bias) + rng.normal(0, k * ss.input_force_sigma, (nft, 3))
    in_torque = (truth.input_torque + np.asarray(ss.input_torque_bias)
                 + rng.normal(0, k * ss.input_torque_sigma, (nft, 3)))
    in_log = _fifo(truth.ft_t + rng.uniform(ss.ft_delay[0], ss.ft_delay[1], size=nft))
    ct_force = truth.lam + rng.normal(0, k * ss.contact_force_sigma, (nft, 3))
    ct_torque = rng.normal(0, k * ss.contact_torque_sigma, (nft, 3))
    ct_log = _fifo(truth.ft_t + rng.uniform(ss.ft_delay[0], ss.ft_delay[1], size=nft))
    return Measured(mc_stamp=mc_t, mc_log=mc_log, pos=pos, quat=quat, markers=mk, tw_stamp=tw_stamp,
                    tw_log=tw_log, tw_linear=lin, tw_angular=ang, tw_frame=s.twist_frame, ft_stamp=truth.ft_t,
                    in_log=in_log, in_force=in_force, in_torque=in_torque, ct_log=ct_log, ct_force=ct_force,
                    ct_torque=ct_torque, has_markers=ss.markers)


def _runs_between_losses(t: np.ndarray, losses: list[list[float]]) -> list[tuple[int, int]]:
    """Runs of the published frames ``t`` (losses removed) split at every loss."""
    cuts = np.zeros(t.size, dtype=bool)
    for t0, _ in losses:
        i = int(np.searchsorted(t, t0))
        if 0 < i < t.size:
            cuts[i] = True
    starts = [0, *np.flatnonzero(cuts).tolist()]
    stops = [*starts[1:], t.size]
    return [(a, b) for a, b in zip(starts, stops, strict=True) if b > a]
