"""Scripted, seeded hand wrenches on the handle.

The hand's wrench (world axes, at the handle F/T origin) is a smooth feed-forward (multi-sine
0.2-3 Hz plus, in ``vigorous``, smooth pushes and twists) plus a light hand impedance (damping of
the body's velocity, a weak spring on the body's continuous yaw: the universal joint leaves yaw free). The whole
wrench is
multiplied by an envelope that is exactly zero for the first ``hands_off`` seconds of the
recording and ramps in with a C² smoothstep, so every signal is smooth and a tare window exists.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class ScenarioSpec:
    """Amplitudes of one scenario (world axes)."""

    lateral: float          # N, peak of the multi-sine in x and in y
    vertical: float         # N
    torque: float           # N m, peak of the tilt torques (x, y)
    yaw_torque: float       # N m
    pushes: int = 0         # number of smooth push pulses
    push_force: float = 0.0
    twist_torque: float = 0.0
    lin_damping: float = 2.0     # N s/m, hand damping of the body's linear velocity
    rot_damping: float = 0.004   # N m s, of the angular velocity
    yaw_stiffness: float = 0.05  # N m/rad, weak hand spring on yaw


SPECS: dict[str, ScenarioSpec] = {
    "gentle": ScenarioSpec(lateral=1.2, vertical=1.0, torque=0.02, yaw_torque=0.02),
    "vigorous": ScenarioSpec(lateral=3.0, vertical=2.5, torque=0.06, yaw_torque=0.05, pushes=7,
                             push_force=1.5, twist_torque=0.06, lin_damping=4.0, rot_damping=0.01),
    "occluded_noisy": ScenarioSpec(lateral=1.3, vertical=1.0, torque=0.025, yaw_torque=0.02),
    # hands off the whole time: no script and no hand impedance (the noise-bias recording)
    "static": ScenarioSpec(lateral=0.0, vertical=0.0, torque=0.0, yaw_torque=0.0, lin_damping=0.0,
                           rot_damping=0.0, yaw_stiffness=0.0),
}


def scaled_spec(name: str, force_scale: float = 1.0, torque_scale: float = 1.0) -> ScenarioSpec:
    """The named spec with its force and torque amplitudes scaled (the hand impedance is kept)."""
    sp = SPECS[name]
    if force_scale == 1.0 and torque_scale == 1.0:
        return sp
    return dataclasses.replace(sp, lateral=sp.lateral * force_scale, vertical=sp.vertical * force_scale,
                               push_force=sp.push_force * force_scale, torque=sp.torque * torque_scale,
                               yaw_torque=sp.yaw_torque * torque_scale, twist_torque=sp.twist_torque * torque_scale)


def _smoothstep(u: np.ndarray | float) -> np.ndarray:
    u = np.clip(u, 0.0, 1.0)
    return u * u * u * (10.0 + u * (-15.0 + 6.0 * u))


class HandScenario:
    """Deterministic (seeded) hand wrench as a function of time and body state."""

    def __init__(self, name: str, duration: float, *, hands_off: float, ramp: float, seed: int,
                 n_sines: int = 6, force_scale: float = 1.0, torque_scale: float = 1.0) -> None:
        self.spec = scaled_spec(name, force_scale, torque_scale)
        self.hands_off, self.ramp, self.duration = hands_off, ramp, duration
        rng = np.random.default_rng(seed)
        sp = self.spec
        amps = np.array([sp.lateral, sp.lateral, sp.vertical, sp.torque, sp.torque, sp.yaw_torque])
        # 6 channels x n_sines: log-uniform frequencies in [0.2, 3] Hz, amplitude ~ 1/sqrt(f)
        self.freq = np.exp(rng.uniform(np.log(0.2), np.log(3.0), size=(6, n_sines)))
        self.phase = rng.uniform(0.0, 2 * np.pi, size=(6, n_sines))
        w = 1.0 / np.sqrt(self.freq)
        t = np.linspace(hands_off, duration, 4000)
        raw = np.einsum("cn,cnt->ct", w, np.sin(2 * np.pi * self.freq[..., None] * t + self.phase[..., None]))
        peak = np.abs(raw).max(axis=1)
        self.weight = w * (amps / np.where(peak > 0, peak, 1.0))[:, None]
        # smooth pushes (lateral + vertical) and twists (yaw): raised-cosine pulses
        t0 = hands_off + ramp
        n = sp.pushes
        self.p_t = rng.uniform(t0, max(t0, duration - 1.0), size=n) if n else np.zeros(0)
        self.p_w = rng.uniform(0.3, 0.8, size=n)
        ang = rng.uniform(0, 2 * np.pi, size=n)
        self.p_dir = np.column_stack([np.cos(ang), np.sin(ang), rng.uniform(-0.6, 0.6, size=n)])
        self.p_twist = rng.choice([-1.0, 1.0], size=n) * sp.twist_torque

    def envelope(self, t: float) -> float:
        """0 during hands-off, smooth ramp to 1."""
        return float(_smoothstep((t - self.hands_off) / self.ramp))

    def feedforward(self, t: float) -> np.ndarray:
        """(6,) world force and torque of the script at time t (s since the start of the recording)."""
        arg = 2 * np.pi * self.freq * t + self.phase
        w = np.sum(self.weight * np.sin(arg), axis=1)
        if self.p_t.size:
            u = (t - self.p_t) / self.p_w
            bump = np.where(np.abs(u) < 0.5, 0.5 * (1 + np.cos(2 * np.pi * u)), 0.0)
            w[:3] += self.spec.push_force * (bump @ self.p_dir)
            w[5] += bump @ self.p_twist
        return w

    def feedforward_many(self, t: np.ndarray) -> np.ndarray:
        """(n, 6) envelope * feed-forward at the times ``t`` (vectorised; for the simulation loop)."""
        t = np.asarray(t, dtype=float)
        out = np.empty((t.size, 6))
        for c in range(6):
            out[:, c] = np.sin(2 * np.pi * self.freq[c][None, :] * t[:, None] + self.phase[c][None, :]) @ self.weight[c]
        for j in range(self.p_t.size):
            u = (t - self.p_t[j]) / self.p_w[j]
            bump = np.where(np.abs(u) < 0.5, 0.5 * (1 + np.cos(2 * np.pi * u)), 0.0)
            out[:, :3] += self.spec.push_force * bump[:, None] * self.p_dir[j][None, :]
            out[:, 5] += bump * self.p_twist[j]
        return out

    def envelope_many(self, t: np.ndarray) -> np.ndarray:
        """Vectorised :meth:`envelope`."""
        return _smoothstep((np.asarray(t, dtype=float) - self.hands_off) / self.ramp)

    def hand(self, env: float, ff: np.ndarray, state: tuple[np.ndarray, np.ndarray, np.ndarray],
             yaw: float) -> tuple[np.ndarray, np.ndarray]:
        """The hand's world force and torque at the handle, for one simulation step.

        ``env`` × (the feed-forward ``ff`` (6,) − damping of the body's velocity − the yaw spring on the body's
        continuous yaw ``yaw``, from :class:`ContinuousYaw`); ``state`` = (v world, R body→world, ω body).
        """
        v_world, R, omega_body = state
        if env <= 0.0:
            return np.zeros(3), np.zeros(3)
        sp = self.spec
        F = env * (ff[:3] - sp.lin_damping * v_world)
        T = env * (ff[3:] - sp.rot_damping * (R @ omega_body))
        T[2] -= env * sp.yaw_stiffness * yaw
        return F, T


class ContinuousYaw:
    """The body's yaw about world z, unwrapped along the simulation (rad; call once per step).

    The hand's yaw spring acts on this, not on atan2(R10, R00): that one jumps by 2π where the body yaws
    through ±180°, and the spring's torque with it by 2π k (0.31 N m at k = 0.05), an impulse that no hand
    gives and that rang the chain in its higher modes. Identical to atan2 while the yaw stays inside ±180°.
    """

    def __init__(self) -> None:
        self._last: float | None = None
        self._yaw = 0.0

    def __call__(self, R: np.ndarray) -> float:
        """The continuous yaw of the body→world rotation ``R`` (3, 3), this step."""
        y = math.atan2(R[1, 0], R[0, 0])
        if self._last is None:
            self._yaw = y
        else:
            d = y - self._last
            self._yaw += d - 2.0 * math.pi * round(d / (2.0 * math.pi))
        self._last = y
        return self._yaw
