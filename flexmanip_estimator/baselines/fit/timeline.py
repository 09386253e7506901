"""Time alignment of the mocap streams to an F/T stamp (pre-allocated ring buffers).

Every stream is buffered by its header (capture) stamp. The state at an F/T
stamp t is

* interpolated between the two bracketing samples when the newer one has
  arrived: position and (a, b), (V_o, ω), (ȧ, ḃ) linearly, orientation by slerp
  (closed form, :mod:`flexmanip_estimator.model.rotations`). For a signal with bounded second derivative the
  error is at most h²/8 · max|ÿ| for a sample interval h (constant-ω rotation
  is reproduced exactly by slerp; the angle error is ≤ h²/8 · max|ω̇|);
* extrapolated from the newest sample otherwise: R_o + R V_o Δt, orientation
  q ⊗ exp(ω Δt) on SO(3), ab + ȧb Δt; twist + its filtered rate Δt. Error ≤ ½ Δt² max|ÿ|;
* refused (``stale_*``) when the nearest sample used is more than
  ``max_input_age`` from t, or (``too_old``) when t precedes the buffer.

Stamps within a stream must strictly increase; the caller (Estimator) drops
out-of-order / duplicate stamps and counts them.
"""

from __future__ import annotations

import numpy as np

from flexmanip_estimator.model.rotations import quat_integrate_body, slerp, unit_quat_to_matrix

_ZERO6 = np.zeros(6)


class Ring:
    """Fixed-capacity ring buffer of (stamp_ns, row (dim,)); stamps strictly increasing."""

    def __init__(self, capacity: int, dim: int) -> None:
        self.cap = int(capacity)
        self.t: list[int] = [0] * self.cap
        self.x = np.zeros((self.cap, dim))
        self.n = 0
        self.head = -1  # index of the newest row

    def clear(self) -> None:
        """Empty the buffer (storage kept)."""
        self.n = 0
        self.head = -1

    def push(self, t_ns: int, row: np.ndarray | tuple[float, ...]) -> None:
        """Append the newest sample."""
        self.head = (self.head + 1) % self.cap
        self.t[self.head] = t_ns
        self.x[self.head] = row
        if self.n < self.cap:
            self.n += 1

    @property
    def newest_ns(self) -> int | None:
        """Stamp of the newest sample, or None."""
        return self.t[self.head] if self.n else None

    def newest(self) -> np.ndarray:
        """Row of the newest sample (a view)."""
        return self.x[self.head]

    def locate(self, t_ns: int, horizon_ns: int | None = None) -> tuple[int, int, int, float]:
        """Where t falls: (kind, i0, i1, w).

        kind 0: empty; 1: interpolate x[i0]·(1−w) + x[i1]·w (i0 == i1, w = 0 on an exact hit);
        2: extrapolate from the newest i0 by w seconds; 3: before the oldest sample.
        ``horizon_ns``: ignore samples stamped after it (and extrapolate from the newest one before).
        """
        if not self.n:
            return 0, -1, -1, 0.0
        cap = self.cap
        i1 = self.head
        t1 = self.t[i1]
        if horizon_ns is not None and horizon_ns < t_ns:
            for _ in range(self.n):
                if t1 <= horizon_ns:
                    return 2, i1, i1, (t_ns - t1) * 1e-9
                i1 = (i1 - 1) % cap
                t1 = self.t[i1]
            return 3, -1, -1, 0.0
        if t_ns >= t1:
            if t_ns == t1:
                return 1, i1, i1, 0.0
            return 2, i1, i1, (t_ns - t1) * 1e-9
        for _ in range(self.n - 1):
            i0 = (i1 - 1) % cap
            t0 = self.t[i0]
            if t0 <= t_ns:
                if t0 == t_ns:
                    return 1, i0, i0, 0.0
                return 1, i0, i1, (t_ns - t0) / (t1 - t0)
            i1, t1 = i0, t0
        return 3, -1, -1, 0.0


class Timeline:
    """The three mocap streams (pose, twist in body axes, link modes) and their lookups.

    Rows: pose [R_o (3), quat x y z w (4)]; twist [V_o (3), ω (3)] body axes;
    modes [a, b, ȧ, ḃ]. Each lookup returns (reason or "", values...).
    """

    def __init__(self, capacity: int, max_age_s: float) -> None:
        self.pose = Ring(capacity, 7)
        self.twist = Ring(capacity, 12)  # [V_o, ω, their rates] (rates 0 when not filtered)
        self.modes = Ring(capacity, 4)
        self.max_age_ns = round(max_age_s * 1e9)
        # Alignment lags (ns) of pose, twist, modes: a lookup for time t uses only samples
        # stamped at or before t - lag (0: whatever has arrived, interpolating when bracketed).
        self.lag_ns = (0, 0, 0)

    def set_lags(self, pose_s: float, twist_s: float, markers_s: float) -> None:
        """Set the alignment lags (s) of pose, twist and markers.

        With lags above the transport delays, estimates do not depend on the order in which
        messages of different topics arrive (live node == bag replay).
        """
        self.lag_ns = (round(pose_s * 1e9), round(twist_s * 1e9), round(markers_s * 1e9))

    def _horizon(self, which: int, t_ns: int) -> int | None:
        lag = self.lag_ns[which]
        return t_ns - lag if lag > 0 else None

    def clear(self) -> None:
        """Drop every buffered sample."""
        self.pose.clear()
        self.twist.clear()
        self.modes.clear()

    def push_pose(self, t_ns: int, position: np.ndarray, quat: np.ndarray) -> None:
        """Buffer a pose (quaternion sign made continuous with the previous one)."""
        q = quat
        if self.pose.n:
            prev = self.pose.newest()
            if prev[3] * q[0] + prev[4] * q[1] + prev[5] * q[2] + prev[6] * q[3] < 0.0:
                q = -q
        row = np.empty(7)
        row[:3] = position
        row[3:] = q
        self.pose.push(t_ns, row)

    def _age_ok(self, ring: Ring, kind: int, i0: int, i1: int, t_ns: int) -> bool:
        m = self.max_age_ns
        if kind == 2:
            return t_ns - ring.t[i0] <= m
        return t_ns - ring.t[i0] <= m or ring.t[i1] - t_ns <= m

    def push_twist(self, t_ns: int, twist: np.ndarray, rate: np.ndarray | None = None) -> None:
        """Append [V_o, ω] (6,) body axes and, if known, its rate (6,) used to extrapolate."""
        self.twist.push(t_ns, np.concatenate((twist, _ZERO6 if rate is None else rate)))

    def twist_at(self, t_ns: int, target_ns: int | None = None) -> tuple[str, np.ndarray | None]:
        """(reason, [V_o, ω] (6,)) at t: linear interpolation; extrapolated with the filtered rate.

        ``target_ns``: the estimate's time, which sets the lag horizon (default t).
        """
        r = self.twist
        kind, i0, i1, w = r.locate(t_ns, self._horizon(1, t_ns if target_ns is None else target_ns))
        if kind == 0:
            return "no_twist", None
        if kind == 3:
            return "too_old", None
        if not self._age_ok(r, kind, i0, i1, t_ns):
            return "stale_twist", None
        if kind == 2:
            # The twist arrives late (a tracker's finite difference is stamped mid-window), so
            # extrapolate with its filtered rate rather than hold it: ω enters λ directly.
            dt = (t_ns - r.t[i0]) * 1e-9
            return "", r.x[i0, :6] + dt * r.x[i0, 6:]
        if i0 == i1:
            return "", r.x[i0, :6].copy()
        return "", r.x[i0, :6] + w * (r.x[i1, :6] - r.x[i0, :6])

    def pose_at(self, t_ns: int, *, lagged: bool = True) -> tuple[str, np.ndarray | None, tuple[float, ...] | None]:
        """(reason, R_o (3,), quat (4,)) at t: lerp + slerp, or extrapolation with the twist."""
        r = self.pose
        kind, i0, i1, w = r.locate(t_ns, self._horizon(0, t_ns) if lagged else None)
        if kind == 0:
            return "no_pose", None, None
        if kind == 3:
            return "too_old", None, None
        if not self._age_ok(r, kind, i0, i1, t_ns):
            return "stale_pose", None, None
        x0 = r.x[i0]
        if kind == 1:
            if i0 == i1:
                return "", x0[:3].copy(), tuple(x0[3:])
            x1 = r.x[i1]
            return "", x0[:3] + w * (x1[:3] - x0[:3]), slerp(x0[3:], x1[3:], w)
        # extrapolate with the twist at the newest pose (if any; else hold)
        reason, tw = self.twist_at(r.t[i0], t_ns if lagged else r.t[i0])
        q0 = tuple(x0[3:])
        if reason or tw is None:
            return "", x0[:3].copy(), q0
        R0 = unit_quat_to_matrix(q0)
        return "", x0[:3] + (R0 @ tw[:3]) * w, quat_integrate_body(q0, tw[3:], w)

    def modes_at(self, t_ns: int) -> tuple[str, np.ndarray | None]:
        """(reason, [a, b, ȧ, ḃ] (4,)) at t: linear interpolation, or ab + ȧb Δt."""
        r = self.modes
        kind, i0, i1, w = r.locate(t_ns, self._horizon(2, t_ns))
        if kind == 0:
            return "no_markers", None
        if kind == 3:
            return "too_old", None
        if not self._age_ok(r, kind, i0, i1, t_ns):
            return "stale_markers", None
        x0 = r.x[i0]
        if kind == 2:
            out = x0.copy()
            out[0] += x0[2] * w
            out[1] += x0[3] * w
            return "", out
        if i0 == i1:
            return "", x0.copy()
        return "", x0 + w * (r.x[i1] - x0)
