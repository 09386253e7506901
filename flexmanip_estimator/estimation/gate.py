"""The input gate: every check an input passes before an estimator uses it, and its counters.

One gate for the state-filter Estimator and the fit baseline, so both refuse the same samples with
the same :class:`Rejection`. Per input: frame id, finiteness, magnitudes (and the quaternion's
norm, the marker count, the markers' reach from P_C), then the stamp rules of :meth:`InputGate.stamp`.
A ``check_*`` returns a Rejection, or the normalised values and whether the stamp reset time
(the owner's ``on_reset`` has then already cleared its state).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.config import EstimatorConfig
from flexmanip_estimator.estimation.interface import (
    ESTIMATOR_REASONS,
    FloatArray,
    Input,
    InputHealth,
    Reason,
    Rejection,
)
from flexmanip_estimator.rig import RigParams

REASONS: tuple[Reason, ...] = ESTIMATOR_REASONS
INPUTS = ("pose", "twist", "markers", "wrench")
_FUTURE_RESET_COUNT = 20  # consecutive future stamps accepted as a forward time jump
_STREAM_JUMP_COUNT = 3  # consecutive samples of one input far ahead of its last, taken as a gap in it


def _vec3(x: Any) -> FloatArray:
    """``x`` as a float64 array of shape (3,): itself when it is one already (the converters' output)."""
    if type(x) is np.ndarray and x.shape == (3,) and x.dtype == np.float64:
        return x
    return np.asarray(x, dtype=float).reshape(3)


def _all_finite(vals: list[float]) -> bool:
    """Whether every value is finite.

    Their sum first (one check), each only when it is not: a finite sum that overflows is no NaN (too_large's).
    """
    return math.isfinite(sum(vals)) or all(math.isfinite(v) for v in vals)


def _beyond(x: float, y: float, z: float, bound: float) -> bool:
    """Whether the vector (x, y, z) is longer than ``bound``.

    Element bounds first, so that the squared norm cannot overflow (no RuntimeWarning for 1e300).
    """
    return max(abs(x), abs(y), abs(z)) > bound or x * x + y * y + z * z > bound**2


@dataclass
class PoseIn:
    """A pose that passed: position (3,), unit quaternion (4,) x y z w; ``reset``: its stamp reset time."""

    t: int
    position: FloatArray
    quat: FloatArray
    reset: bool
    floats: list[float] = field(default_factory=list)  # position and unit quaternion, 7 Python floats


@dataclass
class TwistIn:
    """A twist that passed; ``world``: world axes (else body axes); ``floats``: (v, ω) as 6 Python floats."""

    t: int
    world: bool
    linear: FloatArray
    angular: FloatArray
    reset: bool
    floats: list[float] = field(default_factory=list)


@dataclass
class MarkersIn:
    """Markers that passed: (n, 3), NaN rows occluded; ``visible``: whether any row is not."""

    t: int
    points: FloatArray
    visible: bool
    reset: bool


@dataclass
class WrenchIn:
    """A wrench that passed: force, torque (3,) and the same 6 numbers as floats (fx fy fz tx ty tz)."""

    t: int
    force: FloatArray
    torque: FloatArray
    floats: list[float]
    reset: bool
    fault: bool = False  # non-finite or beyond force_max/torque_max: for the kernel's F/T gate to predict across


class InputGate:
    """Validation and stamp rules of the four inputs; counts every rejection by reason and input.

    Args:
        rig: the rig (marker count, link length for the reach check).
        config: the limits, frames and stamp tolerances.
        on_reset: called on a time reset (after the gate cleared its own stamps), to clear the owner's state.
    """

    def __init__(self, rig: RigParams, config: EstimatorConfig, on_reset: Callable[[], None], *,
                 predicts_ft_faults: bool = False) -> None:
        self.on_reset = on_reset
        self._predicts_ft_faults = predicts_ft_faults  # its owner's kernel runs the F/T fault gate
        self.n_markers = int(rig.marker_arclengths.size)
        # the tip is pinned at P_C: a marker at arclength s is at most L - s from it (any pose)
        self._reach: list[float] = (rig.link_length - np.asarray(rig.marker_arclengths, dtype=float)).tolist()
        self.counters: dict[str, int] = {r: 0 for r in REASONS}
        for k in INPUTS:
            self.counters[k + "_accepted"] = 0
            self.counters[k + "_rejected"] = 0
        self.counters["estimates"] = 0
        self.counters["pending_dropped"] = 0
        # rejections of queued samples found later (counted by reason, never returned to a caller)
        self.counters["deferred_rejections"] = 0
        # marker samples with every marker occluded (NaN): neither used nor refused, the last fit is held
        self.counters["markers_occluded"] = 0
        self.last_reset: dict[str, Any] | None = None
        self.time_resets = 0
        self.configure(config)
        self.clear()

    def configure(self, config: EstimatorConfig) -> None:
        """New limits and tolerances, from the next sample."""
        self.config = config
        # the kernel's F/T gate predicts across bad wrenches (it needs the smoother's prediction)
        self.ft_faults_predicted = bool(self._predicts_ft_faults and config.ft_gate and config.input_smoothing)
        self._future_ns = round(config.future_tolerance * 1e9)
        self._reset_ns = round(config.time_reset_threshold * 1e9)

    def clear(self) -> None:
        """Forget every stamp (time reset)."""
        self.last: dict[str, int | None] = dict.fromkeys(INPUTS)
        self._dt: dict[str, float] = dict.fromkeys(INPUTS, 0.0)
        self.newest: int | None = None
        self._future_run = 0
        self._jump: dict[str, tuple[int, int]] = {}  # input -> (count, stamp) of its run of stamps far ahead of it

    def reset(self, stamp_ns: int, why: str) -> None:
        """A time reset: stamps forgotten, the owner's state cleared (``on_reset``), counted."""
        self.last_reset = {"stamp_ns": stamp_ns, "from_ns": self.newest, "why": why}
        self.clear()
        self.on_reset()
        self.time_resets += 1
        self.counters["time_reset"] += 1

    def reject(self, stamp_ns: int, reason: str, detail: str, kind: str) -> Rejection:
        """A counted :class:`Rejection` of input ``kind``."""
        r = Reason(reason)
        self.counters[r] += 1
        self.counters[kind + "_rejected"] += 1
        return Rejection(stamp_ns, r, detail, Input(kind))

    def reset_rejection(self, t: int, kind: str) -> Rejection:
        """What a sample whose stamp reset time returns (it is kept; not counted again)."""
        d = self.last_reset or {}
        return Rejection(t, Reason.TIME_RESET, f"buffers and filters reset ({d.get('why', '')}); sample kept",
                         Input(kind))

    def inputs_health(self) -> dict[Input, InputHealth]:
        """Per input: last stamp, age behind the newest stamp seen, rate."""
        newest = self.newest
        out = {}
        for k in INPUTS:
            last = self.last[k]
            dt = self._dt[k]
            out[Input(k)] = InputHealth(last, None if last is None or newest is None else (newest - last) * 1e-9,
                                        1.0 / dt if dt > 0.0 else 0.0)
        return out

    # ---------------------------------------------------------------- stamps
    def stamp(self, kind: str, t: int) -> Rejection | bool:
        """Stamp checks; returns a Rejection, or whether a time reset happened (the sample is accepted)."""
        newest = self.newest
        reset = False
        own = self.last[kind]
        if newest is not None:
            # A jump back is judged against the stream's *own* last stamp: a stream that merely lags the
            # others (a node's executor draining one subscription late, a bag whose topics are logged with
            # different delays) must not reset everything, and then lock the leading streams out as
            # future_stamp (measured in test_robust_node.py: a 1 s skew killed the estimates for good).
            if own is not None and t < own - self._reset_ns:
                self.reset(t, f"{kind} stamp jumped back {(own - t) * 1e-9:.3f} s")
                reset = True
            elif t > newest + self._future_ns:
                # A forward jump is confirmed by _FUTURE_RESET_COUNT future stamps in a row only. (Tried and
                # dropped: "3 inputs agreeing" recovers a restarted publisher in ~1 mocap period instead of
                # ~20 messages, but the node's stamp-sorted batches put corrupt future stamps of several
                # inputs next to each other, and those then reset the filters again and again.)
                self._future_run += 1
                if self._future_run < _FUTURE_RESET_COUNT:
                    return self.reject(t, "future_stamp",
                                       f"{kind} stamp {(t - newest) * 1e-9:.3f} s ahead of the newest seen", kind)
                self.reset(t, f"{kind} stamps jumped ahead {(t - newest) * 1e-9:.3f} s")
                reset = True
        if not reset and own is not None and t > own + self._future_ns:
            # Ahead of its *own* stream by more than the tolerance, though not of the newest stamp seen
            # (the node handled other inputs ahead of this one): one such outlier accepted would refuse
            # the stream's next future_tolerance of samples as out_of_order (measured in
            # test_robust_node.py: 400 ms of wrenches lost to one corrupt stamp). Taken as the stream
            # resuming after a gap only when _STREAM_JUMP_COUNT consecutive samples of it agree.
            n, t_prev = self._jump.get(kind, (0, 0))
            n = n + 1 if 0 < t - t_prev <= self._future_ns else 1
            if n < _STREAM_JUMP_COUNT:
                self._jump[kind] = (n, t)
                return self.reject(t, "future_stamp",
                                   f"{kind} stamp {(t - own) * 1e-9:.3f} s ahead of the stream's last", kind)
        if self._jump:
            self._jump.pop(kind, None)
        if not reset:
            last = self.last[kind]
            if last is not None and t <= last:
                if t == last:
                    return self.reject(t, "duplicate", f"{kind} stamp repeated", kind)
                return self.reject(t, "out_of_order", f"{kind} stamp {(last - t) * 1e-6:.3f} ms older than last",
                                   kind)
        self._future_run = 0
        last = self.last[kind]
        if last is not None:
            dt = (t - last) * 1e-9
            d = self._dt[kind]  # running mean interval; a gap counts at most 4 intervals
            self._dt[kind] = dt if d == 0.0 else d + 0.05 * (min(dt, 4.0 * d) - d)
        self.last[kind] = t
        if self.newest is None or t > self.newest:
            self.newest = t
        return reset

    # ---------------------------------------------------------------- inputs
    def check_pose(self, stamp_ns: int, position: Any, quat: Any, frame_id: str | None = None) -> Rejection | PoseIn:
        """Body pose in world; ``frame_id`` None: not checked. The quaternion comes back normalised."""
        t = int(stamp_ns)
        cfg = self.config
        if frame_id is not None and frame_id != cfg.frame_world:
            return self.reject(t, "bad_frame", f"pose frame_id {frame_id!r}, expected {cfg.frame_world!r}", "pose")
        p = _vec3(position)
        q = np.asarray(quat, dtype=float).reshape(4)
        # checks on Python floats: a few numpy reductions on 3-4 numbers cost more than the rest of the call
        x, y, z = pl = p.tolist()
        ql = q.tolist()
        if not _all_finite(pl + ql):
            return self.reject(t, "non_finite", "pose", "pose")
        if _beyond(x, y, z, cfg.position_max):
            return self.reject(t, "too_large", f"|position| {float(np.hypot.reduce(p)):.3g} m", "pose")
        qmax = max(abs(v) for v in ql)
        if qmax > 2.0:
            return self.reject(t, "bad_quaternion", f"|q| >= {qmax:.6g}", "pose")
        nq = math.sqrt(ql[0] * ql[0] + ql[1] * ql[1] + ql[2] * ql[2] + ql[3] * ql[3])
        if abs(nq - 1.0) > cfg.quat_norm_tol:
            return self.reject(t, "bad_quaternion", f"|q| = {nq:.6g}", "pose")
        s = self.stamp("pose", t)
        if isinstance(s, Rejection):
            return s
        qn = [ql[0] / nq, ql[1] / nq, ql[2] / nq, ql[3] / nq]
        return PoseIn(t, p, np.array(qn), s, [x, y, z, *qn])

    def check_twist(self, stamp_ns: int, frame_id: str, linear: Any, angular: Any) -> Rejection | TwistIn:
        """Body twist; ``frame_id`` frames.body (body axes) or frames.world (world axes)."""
        t = int(stamp_ns)
        cfg = self.config
        v, w = _vec3(linear), _vec3(angular)
        if frame_id == cfg.frame_body:
            world = False
        elif frame_id == cfg.frame_world:
            world = True
        else:
            return self.reject(t, "bad_frame", f"twist frame_id {frame_id!r}", "twist")
        # checks on Python floats, as check_pose (numpy's reductions on 3 numbers cost ~10 µs a twist)
        fl = v.tolist() + w.tolist()
        vx, vy, vz, wx, wy, wz = fl
        if not _all_finite(fl):
            return self.reject(t, "non_finite", "twist", "twist")
        if _beyond(vx, vy, vz, cfg.linear_velocity_max) or _beyond(wx, wy, wz, cfg.angular_velocity_max):
            return self.reject(t, "too_large",
                               f"twist |v| {float(np.hypot.reduce(v)):.3g}, |w| {float(np.hypot.reduce(w)):.3g}",
                               "twist")
        s = self.stamp("twist", t)
        if isinstance(s, Rejection):
            return s
        return TwistIn(t, world, v, w, s, fl)

    def check_markers(self, stamp_ns: int, points: Any, frame_id: str | None = None,
                      contact_point: Callable[[], FloatArray | None] | None = None) -> Rejection | MarkersIn:
        """Link markers in world (n, 3), NaN rows occluded; ``frame_id`` None: not checked.

        ``contact_point``: P_C (read after the stamp check, which may reset it); when given and known,
        a visible marker farther from it than the link's reach is ``out_of_reach``.
        """
        t = int(stamp_ns)
        cfg = self.config
        if frame_id is not None and frame_id != cfg.frame_world:
            return self.reject(t, "bad_frame", f"markers frame_id {frame_id!r}, expected {cfg.frame_world!r}",
                               "markers")
        P = np.asarray(points, dtype=float)
        n = self.n_markers
        if P.shape != (n, 3):
            return self.reject(t, "bad_markers", f"expected ({n}, 3) marker positions, got {P.shape}", "markers")
        rows = P.tolist()  # checks on Python floats (a handful of markers: numpy's per-call cost dominates)
        visible: list[int] = []
        big = 0.0
        for i, (a, b, c) in enumerate(rows):
            if math.isinf(a) or math.isinf(b) or math.isinf(c):
                return self.reject(t, "non_finite", "marker position is infinite", "markers")
            if not (math.isnan(a) or math.isnan(b) or math.isnan(c)):  # visible (a NaN row is occluded)
                visible.append(i)
                big = max(big, abs(a), abs(b), abs(c))
        if visible and big > cfg.position_max:
            return self.reject(t, "too_large", "marker position", "markers")
        s = self.stamp("markers", t)
        if isinstance(s, Rejection):
            return s
        cp = contact_point() if contact_point is not None else None
        if cp is not None and visible:
            cx, cy, cz = cp.tolist()
            reach = self._reach
            over, i = max((math.sqrt((rows[k][0] - cx) ** 2 + (rows[k][1] - cy) ** 2 + (rows[k][2] - cz) ** 2)
                           - reach[k], k) for k in visible)
            if over > cfg.marker_residual_max:
                return self.reject(t, "out_of_reach",
                                   f"marker {i} is {over * 1e3:.1f} mm beyond the link's reach from P_C", "markers")
        return MarkersIn(t, P, bool(visible), s)

    def check_wrench(self, stamp_ns: int, frame_id: str, force: Any, torque: Any) -> Rejection | WrenchIn:
        """Handle F/T sample (sensor frame); ``frame_id`` must be estimator.input_ft_frame."""
        t = int(stamp_ns)
        cfg = self.config
        if frame_id != cfg.input_ft_frame:
            return self.reject(t, "bad_frame", f"wrench frame_id {frame_id!r}, expected {cfg.input_ft_frame!r}",
                               "wrench")
        f, m = _vec3(force), _vec3(torque)
        fx, fy, fz = f.tolist()
        mx, my, mz = m.tolist()
        ff = fx * fx + fy * fy + fz * fz
        mm = mx * mx + my * my + mz * mz
        fault = False
        if not (math.isfinite(fx + fy + fz + mx + my + mz) and math.isfinite(ff + mm)):
            fault = True
            if not self.ft_faults_predicted:
                if not (np.isfinite(f).all() and np.isfinite(m).all()):
                    return self.reject(t, "non_finite", "wrench", "wrench")
                return self.reject(t, "too_large", "wrench overflows", "wrench")
        elif ff > cfg.force_max**2 or mm > cfg.torque_max**2:
            fault = True
            if not self.ft_faults_predicted:
                return self.reject(t, "too_large", f"|F| {math.sqrt(ff):.3g} N, |M| {math.sqrt(mm):.3g} N m",
                                   "wrench")
        s = self.stamp("wrench", t)
        if isinstance(s, Rejection):
            return s
        # with the F/T gate on, a non-finite or too large sample goes on to the kernel, which predicts across it
        return WrenchIn(t, f, m, [fx, fy, fz, mx, my, mz], s, fault)
