"""Input wrench: handle F/T reading (sensor frame) -> generalized force τ at the body origin.

τ = [τ_v1, τ_v2] of eq. (14) in body axes: with the sensor frame's pose in body
(r = rig.input_ft_position, R_s from rig.input_ft_quat)

    F_b = R_s (F_s − b_F),    M_b = R_s (M_s − b_M) + r × F_b,

where (b_F, b_M) is the tare bias, averaged in the sensor frame over a window
while the handle is at rest (on demand only; never forced at start-up).
"""

from __future__ import annotations

import numpy as np

from flexmanip_estimator.model.rotations import Vec, unit_quat_to_matrix


class WrenchMap:
    """Sensor-frame wrench -> τ (6,) = [force, torque] at the body origin, body axes; with tare."""

    def __init__(self, position: np.ndarray, quat: np.ndarray) -> None:
        self.r = np.asarray(position, dtype=float).copy()
        self.Rs = unit_quat_to_matrix(quat)
        self._Rs_list = self.Rs.tolist()
        self._r_list = self.r.tolist()
        self.bias = np.zeros(6)
        self._tare_window_ns = 0
        self._tare_t0: int | None = None
        self._tare_sum = np.zeros(6)
        self._tare_n = 0
        self._tare_ref = np.zeros(6)
        self.tare_state = "none"  # none | armed | running | done
        self.tare_samples = 0

    def tare(self, window_s: float) -> None:
        """Average the raw sensor wrench over the next ``window_s`` s of F/T stamps; subtract it after."""
        if not window_s > 0.0:
            raise ValueError("tare window must be > 0 s")
        self._tare_window_ns = round(window_s * 1e9)
        self._tare_t0 = None
        self._tare_sum[:] = 0.0
        self._tare_n = 0
        self.tare_state = "armed"

    def cancel_tare(self) -> None:
        """Abandon a tare in progress (keeps the previous bias)."""
        if self.tare_state in ("armed", "running"):
            self.tare_state = "none" if self.tare_samples == 0 else "done"

    def accumulate(self, stamp_ns: int, force: np.ndarray, torque: np.ndarray) -> bool:
        """Feed a raw sample to a tare in progress; True when this sample completed it."""
        if self.tare_state == "armed":
            self._tare_t0 = stamp_ns
            self._tare_ref = np.concatenate((force, torque))  # mean taken about the first sample
            self.tare_state = "running"
        if self.tare_state != "running":
            return False
        assert self._tare_t0 is not None
        if stamp_ns - self._tare_t0 >= self._tare_window_ns and self._tare_n > 0:
            self.bias = self._tare_ref + self._tare_sum / self._tare_n
            self.tare_samples = self._tare_n
            self.tare_state = "done"
            return True
        self._tare_sum[:3] += force - self._tare_ref[:3]
        self._tare_sum[3:] += torque - self._tare_ref[3:]
        self._tare_n += 1
        return False

    def retract(self, force: np.ndarray, torque: np.ndarray) -> None:
        """Take back the last sample fed to a running tare (the F/T gate held it: a fault, not the bias)."""
        if self.tare_state == "running" and self._tare_n > 0:
            self._tare_sum[:3] -= force - self._tare_ref[:3]
            self._tare_sum[3:] -= torque - self._tare_ref[3:]
            self._tare_n -= 1

    def running_mean(self) -> np.ndarray | None:
        """Mean raw wrench (6,) of the tare in progress so far, or None (no tare running)."""
        if self.tare_state != "running":
            return None
        return self._tare_ref + self._tare_sum / max(self._tare_n, 1)

    def tau(self, force: Vec, torque: Vec) -> np.ndarray:
        """τ (6,) at the body origin in body axes from the raw sensor-frame force / torque."""
        b = self._bias_list
        fx, fy, fz = force[0] - b[0], force[1] - b[1], force[2] - b[2]
        mx, my, mz = torque[0] - b[3], torque[1] - b[4], torque[2] - b[5]
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._Rs_list
        Fx = r00 * fx + r01 * fy + r02 * fz
        Fy = r10 * fx + r11 * fy + r12 * fz
        Fz = r20 * fx + r21 * fy + r22 * fz
        rx, ry, rz = self._r_list
        return np.array((
            Fx, Fy, Fz,
            r00 * mx + r01 * my + r02 * mz + ry * Fz - rz * Fy,
            r10 * mx + r11 * my + r12 * mz + rz * Fx - rx * Fz,
            r20 * mx + r21 * my + r22 * mz + rx * Fy - ry * Fx,
        ))

    @property
    def bias_list(self) -> list[float]:
        """Tare bias as a list of 6 floats (for the hot path; do not modify it)."""
        return self._bias_list

    @property
    def bias(self) -> np.ndarray:
        """Tare bias (6,) [force, torque] in the sensor frame."""
        return np.array(self._bias_list)

    @bias.setter
    def bias(self, value: np.ndarray) -> None:
        self._bias_list = [float(v) for v in np.asarray(value, dtype=float).reshape(6)]
        self.bias_version = getattr(self, "bias_version", 0) + 1  # the estimator re-sends the tare when it moves
