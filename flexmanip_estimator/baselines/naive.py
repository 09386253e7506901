"""The naive rigid-body contact-force estimate, for comparison with the paper's model.

What a user would write instead of the flexible-link model: Newton's law for the
body alone, the link taken as massless (its and the end-effector's mass lumped into
the body by default, as weighing the mock-up gives), the body acceleration from
differentiated motion capture, and

    m a_world = R τ_f + m g − λ      ⇒      λ = R τ_f + m g − m a_world            (N, world)

where τ_f is the handle force mapped to the body origin in body axes and λ is the
force that the end-effector applies to the stand (contract sign: hanging at rest
λ_z = −m g). The link's bending, its elastic force and the body's rotation do not
enter; the markers are ignored.

The acceleration is a causal Savitzky–Golay estimate: a least-squares polynomial
(order 2 by default) fitted to the positions of the last ``window_s`` seconds of
pose samples (or order 1 to the world-frame linear velocity of the twist samples,
``source="twist"``), re-fitted whenever a mocap sample arrives and evaluated at the
F/T stamp. A causal window of length W lags by about W/2 and averages the noise
down as W^-2.5 (pose) or W^-1.5 (twist); that trade-off is the baseline's limit.
The default W = 0.1 s (pose) is the best of W in {0.05, 0.1, 0.2} s (pose) and
{0.03, 0.06, 0.12} s (twist) on both bundled simulated bags (mocap 240 Hz,
σ = 0.2 mm): W = 0.05 s is noise-bound (RMSE ≈ 0.75 N per axis), 0.2 s lag-bound,
so the comparison is against a fair, not a strawman, baseline.

Implements :class:`flexmanip_estimator.estimation.interface.ContactEstimator`, like the
Estimator, so the replay and the node drive both with the same calls. Pure numpy.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from flexmanip_estimator.estimation.interface import FloatArray, Health, Input, Reason, Rejection
from flexmanip_estimator.model.rotations import unit_quat_rows, unit_quat_to_matrix
from flexmanip_estimator.rig import RigParams

REASONS: tuple[Reason, ...] = (Reason.NO_POSE, Reason.NO_TWIST, Reason.STALE_POSE, Reason.STALE_TWIST,
                               Reason.TOO_FEW_SAMPLES, Reason.BAD_INPUT)


class NaiveError(ValueError):
    """Bad configuration of the naive baseline."""


@dataclass
class NaiveEstimate:
    """One naive estimate: λ in world (N), the mapped input τ at the body origin (body axes).

    The link's fields of :class:`~flexmanip_estimator.estimation.interface.ForceEstimate` are
    NaN / empty: the naive estimate does not look at the link.
    """

    stamp_ns: int
    lam: FloatArray
    tau: FloatArray
    accel: FloatArray  # a_world used, m/s^2
    q: float = math.nan
    alpha: float = math.nan
    alpha_defined: bool = False
    cond: float = math.nan
    marker_residual: FloatArray = field(default_factory=lambda: np.zeros(0))


#: The naive baseline's rejections are the interface's (``reason`` one of :data:`REASONS`).
NaiveRejection = Rejection


def _quat_to_matrix(q: np.ndarray) -> np.ndarray:
    q = np.asarray(q, dtype=float)
    return unit_quat_to_matrix(q / np.linalg.norm(q))


@dataclass
class _Tare:
    window_ns: int
    start_ns: int | None = None
    sum: np.ndarray = field(default_factory=lambda: np.zeros(6))
    n: int = 0


class NaiveEstimator:
    """Newton's law on the body with mocap-differentiated acceleration (see the module docstring).

    Args:
        rig: the rig (mass, gravity, F/T pose).
        config: flat params dict (``max_input_age``, ``frames.body``, ``frames.world`` are used).
        source: ``"pose"`` (second derivative of the pose positions) or ``"twist"``
            (first derivative of the twist's linear velocity, rotated to world).
        window_s: length of the causal fitting window, s.
        order: polynomial order of the fit (>= 2 for pose, >= 1 for twist).
        mass: ``"total"`` (body + link, default) or ``"body"`` (the massless-link paper value).
    """

    def __init__(self, rig: RigParams, config: Mapping[str, Any] | None = None, *, source: str = "pose",
                 window_s: float = 0.1, order: int | None = None, mass: str = "total") -> None:
        config = dict(config or {})
        if source not in ("pose", "twist"):
            raise NaiveError(f"source must be 'pose' or 'twist', got {source!r}")
        if not window_s > 0:
            raise NaiveError(f"window_s must be > 0, got {window_s!r}")
        self.order = int(order if order is not None else (2 if source == "pose" else 1))
        if self.order < (2 if source == "pose" else 1):
            raise NaiveError(f"order {self.order} too low to differentiate {source}")
        if mass not in ("total", "body"):
            raise NaiveError(f"mass must be 'total' or 'body', got {mass!r}")
        self.rig = rig
        self.source = source
        self.window_ns = round(window_s * 1e9)
        self.m = rig.total_mass if mass == "total" else rig.body_mass
        self.g = np.asarray(rig.gravity, dtype=float)
        self.max_age_ns = round(float(config.get("max_input_age", 0.05)) * 1e9)
        self.body_frame = str(config.get("frames.body", "body"))
        self.world_frame = str(config.get("frames.world", "world"))
        self.R_s = _quat_to_matrix(rig.input_ft_quat)
        self.p_s = np.asarray(rig.input_ft_position, dtype=float)
        self._R_s_f = tuple(map(tuple, self.R_s.tolist()))  # the same as floats for on_wrench
        self._p_s_f = tuple(self.p_s.tolist())
        self._g_f = tuple(self.g.tolist())
        # the window's samples: stamps and world positions (or velocities) in rows [_lo, _hi) of two buffers
        self._buf_t = np.zeros(64, np.int64)
        self._buf_x = np.zeros((64, 3))
        self._lo = self._hi = 0
        self._pows = np.arange(self.order + 1)
        self._R: np.ndarray | None = None
        self._pose_ns: int | None = None
        self._twist_ns: int | None = None
        self._accel: np.ndarray | None = None
        self._bias = np.zeros(6)
        self._bias_f: tuple[float, ...] = (0.0,) * 6
        self._R_f: tuple = ()
        self._accel_f: tuple = ()
        self._tare: _Tare | None = None
        self.counters: dict[str, int] = {"accepted": 0, **dict.fromkeys(REASONS, 0)}

    # --- inputs --------------------------------------------------------------------------
    def on_pose(self, stamp_ns: int, position: ArrayLike, quat: ArrayLike,
                frame_id: str | None = None) -> Rejection | None:
        """Mocap pose of the body in world (``frame_id`` None: not checked)."""
        if frame_id is not None and frame_id != self.world_frame:
            return Rejection(int(stamp_ns), Reason.BAD_FRAME, f"pose frame_id {frame_id!r}", Input.POSE)
        # Python floats, not numpy calls on 3-4 numbers: this runs at the mocap rate beside the estimator
        x, y, z = np.asarray(position, dtype=float).reshape(3).tolist()
        qx, qy, qz, qw = np.asarray(quat, dtype=float).reshape(4).tolist()
        if not all(map(math.isfinite, (x, y, z, qx, qy, qz, qw))):
            return Rejection(int(stamp_ns), Reason.BAD_INPUT, "pose not finite", Input.POSE)
        nq = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
        if not nq > 0.5:
            return Rejection(int(stamp_ns), Reason.BAD_INPUT, "pose quaternion norm <= 0.5", Input.POSE)
        if self._pose_ns is not None and stamp_ns <= self._pose_ns:
            return None
        self._R_f = unit_quat_rows(qx / nq, qy / nq, qz / nq, qw / nq)
        self._R = np.array(self._R_f)
        self._pose_ns = int(stamp_ns)
        if self.source == "pose":
            self._push(int(stamp_ns), [x, y, z])
        return None

    def on_twist(self, stamp_ns: int, frame_id: str, linear: ArrayLike, angular: ArrayLike) -> Rejection | None:
        """Body velocity; ``frame_id`` body: linear = V_o in body axes, else world axes."""
        v = np.asarray(linear, dtype=float)
        if not np.all(np.isfinite(v)):
            return Rejection(int(stamp_ns), Reason.BAD_INPUT, "twist not finite", Input.TWIST)
        if self._twist_ns is not None and stamp_ns <= self._twist_ns:
            return None
        self._twist_ns = int(stamp_ns)
        if self.source == "twist":
            if frame_id == self.body_frame:
                if self._R is None:
                    return None
                v = self._R @ v
            self._push(int(stamp_ns), v.tolist())
        return None

    def on_markers(self, stamp_ns: int, points: ArrayLike, frame_id: str | None = None) -> Rejection | None:
        """Ignored: the naive estimate does not look at the link."""
        return None

    def tare(self, window_s: float) -> None:
        """Average the raw input F/T over ``window_s`` from the next sample; subtract it afterwards."""
        if window_s <= 0:
            self._tare = None
            return
        self._tare = _Tare(round(window_s * 1e9))

    @property
    def bias(self) -> FloatArray:
        """Current tare bias (raw sensor frame: fx fy fz tx ty tz)."""
        return self._bias.copy()

    @property
    def tare_bias(self) -> FloatArray:
        """The tare bias of the interface (:attr:`bias`)."""
        return self._bias.copy()

    def on_wrench(self, stamp_ns: int, frame_id: str, force: ArrayLike, torque: ArrayLike) -> NaiveEstimate | Rejection:
        """One input F/T sample -> λ (world) or a rejection."""
        stamp_ns = int(stamp_ns)
        # Python floats, not 3-vector numpy calls: this runs at the F/T rate beside the estimator (the replay)
        fx, fy, fz = np.asarray(force, dtype=float).reshape(3).tolist()
        mx, my, mz = np.asarray(torque, dtype=float).reshape(3).tolist()
        if not all(map(math.isfinite, (fx, fy, fz, mx, my, mz))):
            return self._reject(stamp_ns, Reason.BAD_INPUT, "wrench not finite")
        t = self._tare
        if t is not None:
            if t.start_ns is None:
                t.start_ns = stamp_ns
            if stamp_ns < t.start_ns + t.window_ns:
                t.sum += np.array((fx, fy, fz, mx, my, mz))
                t.n += 1
            else:
                if t.n:
                    self._bias = t.sum / t.n
                    self._bias_f = tuple(self._bias.tolist())
                self._tare = None
        b = self._bias_f
        wx, wy, wz, vx, vy, vz = fx - b[0], fy - b[1], fz - b[2], mx - b[3], my - b[4], mz - b[5]
        (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = self._R_s_f
        F0 = r00 * wx + r01 * wy + r02 * wz
        F1 = r10 * wx + r11 * wy + r12 * wz
        F2 = r20 * wx + r21 * wy + r22 * wz
        M0 = r00 * vx + r01 * vy + r02 * vz
        M1 = r10 * vx + r11 * vy + r12 * vz
        M2 = r20 * vx + r21 * vy + r22 * vz
        p0, p1, p2 = self._p_s_f
        tau = np.array((F0, F1, F2,  # M_b + r x F_b
                        M0 + p1 * F2 - p2 * F1, M1 + p2 * F0 - p0 * F2, M2 + p0 * F1 - p1 * F0))
        if self._R is None or self._pose_ns is None:
            return self._reject(stamp_ns, Reason.NO_POSE)
        if stamp_ns - self._pose_ns > self.max_age_ns:
            return self._reject(stamp_ns, Reason.STALE_POSE, f"{(stamp_ns - self._pose_ns) * 1e-9:.3f} s")
        if self.source == "twist":
            if self._twist_ns is None:
                return self._reject(stamp_ns, Reason.NO_TWIST)
            if stamp_ns - self._twist_ns > self.max_age_ns:
                return self._reject(stamp_ns, Reason.STALE_TWIST)
        if self._accel is None:
            return self._reject(stamp_ns, Reason.TOO_FEW_SAMPLES, f"{self._hi - self._lo} mocap samples")
        (R00, R01, R02), (R10, R11, R12), (R20, R21, R22) = self._R_f
        a0, a1, a2 = self._accel_f
        m = self.m
        g0, g1, g2 = self._g_f
        lam = np.array((R00 * F0 + R01 * F1 + R02 * F2 + m * g0 - m * a0,
                        R10 * F0 + R11 * F1 + R12 * F2 + m * g1 - m * a1,
                        R20 * F0 + R21 * F1 + R22 * F2 + m * g2 - m * a2))
        self.counters["accepted"] += 1
        return NaiveEstimate(stamp_ns, lam, tau, self._accel.copy())

    def health(self) -> Health:
        """Counters and the tare (the baseline keeps no per-input health)."""
        state = "none" if self._tare is None else ("running" if self._tare.start_ns is not None else "armed")
        return Health(tare_state=state, tare_bias=self._bias.tolist(), counters=dict(self.counters))

    # --- internals -----------------------------------------------------------------------
    def _reject(self, stamp_ns: int, reason: Reason, detail: str = "") -> Rejection:
        self.counters[reason] += 1
        return Rejection(stamp_ns, reason, detail, Input.WRENCH)

    def _push(self, stamp_ns: int, x: list[float]) -> None:
        bt, bx = self._buf_t, self._buf_x
        if self._hi == len(bt):  # full: move the window to the front, or grow
            n = self._hi - self._lo
            if n > len(bt) // 2:
                bt = self._buf_t = np.concatenate((bt, np.zeros_like(bt)))
                bx = self._buf_x = np.concatenate((bx, np.zeros_like(bx)))
            bt[:n], bx[:n] = bt[self._lo:self._hi].copy(), bx[self._lo:self._hi].copy()
            self._lo, self._hi = 0, n
        bt[self._hi] = stamp_ns
        bx[self._hi] = x
        self._hi += 1
        lo = stamp_ns - self.window_ns
        while bt[self._lo] < lo:  # the newest sample is never older than the window
            self._lo += 1
        if self._hi - self._lo < self.order + 2:  # at least one more sample than coefficients
            self._accel = None
            return
        ts = (bt[self._lo:self._hi] - stamp_ns) * 1e-9
        xs = bx[self._lo:self._hi]
        scale = max(float(-ts[0]), 1e-6)
        V = (ts / scale)[:, None] ** self._pows  # columns 1, τ, τ², ... (np.vander's, at a third of its cost)
        # least squares by the normal equations: τ / scale in [-1, 0] keeps VᵀV well conditioned (~1e2 for
        # order 2), and a 3 x 3 solve costs a third of lstsq's SVD at 240 Hz
        try:
            coef = np.linalg.solve(V.T @ V, V.T @ xs)
        except np.linalg.LinAlgError:  # numerically coincident stamps: the minimum-norm fit
            coef = np.linalg.lstsq(V, xs, rcond=None)[0]
        # derivative at the newest sample (τ = 0): k! c_k / scale^k, k = 2 (pose) or 1 (twist)
        k = 2 if self.source == "pose" else 1
        self._accel = (2.0 if k == 2 else 1.0) * coef[k] / scale**k
        self._accel_f = tuple(self._accel.tolist())
