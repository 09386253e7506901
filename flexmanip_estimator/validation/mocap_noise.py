"""Replay a simulated recording with its mocap noise scaled: ``y = y_true + s (y_measured − y_true)``.

The family's recordings (and the bundled bags) carry the simulator's truth beside every measurement:
``/truth/body/pose``, ``/truth/body/twist`` and ``/truth/arm/markers`` at the mocap frames' stamps (the measured
frames have the same stamps; only the transport delay differs). :class:`MocapNoiseScaled` wraps an estimator and
rescales the deviation of each measured pose, twist and marker set from the truth at its stamp: ``s = 0`` feeds the
truth itself (a noise-free mocap), ``s = 1`` the recording as it is; 0 < s < 1 a better mocap than simulated (its
noise, its twist tracker's error and its marker noise all scaled; occlusions and tracking losses as recorded). The
rotation is scaled on SO(3): ``R = R_true Exp(s Log(R_trueᵀ R_measured))``. A measured sample without a truth sample
at its stamp (a bag whose truth is thinned, ``truth_mocap_stride``) is passed as measured.

Only the validation tooling uses this; the estimator is the one under test, unchanged.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from flexmanip_estimator.io.feed import convert_any
from flexmanip_estimator.replay.bag import BagReader

TRUTH_TOPICS = {"pose": "/truth/body/pose", "twist": "/truth/body/twist", "markers": "/truth/arm/markers"}


def read_truth(bag: str | Path) -> dict[str, dict[int, tuple[Any, ...]]]:
    """The truth mocap topics of ``bag``: role -> {stamp ns: converted tuple} (empty where the bag has none)."""
    from flexmanip_estimator.estimation.interface import Input

    inputs = {"pose": Input.POSE, "twist": Input.TWIST, "markers": Input.MARKERS}
    out: dict[str, dict[int, tuple[Any, ...]]] = {k: {} for k in TRUTH_TOPICS}
    with BagReader(bag, TRUTH_TOPICS) as reader:
        present = tuple(r for r in TRUTH_TOPICS if r in reader.info(()).topics)

        def fallback(inp: Any, data: bytes) -> Any:
            return reader.deserialize(data, {v: k for k, v in inputs.items()}[inp])

        for role, _, data in reader.raw_messages(present):
            c = convert_any(inputs[role], data, fallback)
            out[role][int(c[0])] = c
    return out


def blend(true: np.ndarray, measured: np.ndarray, scale: float) -> np.ndarray:
    """``true + scale (measured − true)``; NaN where the measurement is NaN (an occluded marker stays occluded)."""
    t = np.asarray(true, dtype=float)
    m = np.asarray(measured, dtype=float)
    return np.where(np.isfinite(m), t + scale * (m - t), m)


def blend_quat(true_xyzw: np.ndarray, measured_xyzw: np.ndarray, scale: float) -> np.ndarray:
    """``R_true Exp(scale Log(R_trueᵀ R_measured))`` as a quaternion (x, y, z, w)."""
    rt = Rotation.from_quat(np.asarray(true_xyzw, dtype=float))
    rm = Rotation.from_quat(np.asarray(measured_xyzw, dtype=float))
    q: np.ndarray = (rt * Rotation.from_rotvec(scale * (rt.inv() * rm).as_rotvec())).as_quat()
    return q


class MocapNoiseScaled:
    """An estimator whose mocap inputs have their deviation from the recording's truth scaled by ``scale``."""

    def __init__(self, est: Any, truth: dict[str, dict[int, tuple[Any, ...]]], scale: float) -> None:
        if not scale >= 0.0:
            raise ValueError(f"mocap noise scale {scale!r}: expected >= 0")
        self._est = est
        self._truth = truth
        self.scale = float(scale)
        self.blended = {k: 0 for k in TRUTH_TOPICS}
        self.passed = {k: 0 for k in TRUTH_TOPICS}

    def __getattr__(self, name: str) -> Any:
        return getattr(self._est, name)

    def _true(self, role: str, stamp_ns: int) -> tuple[Any, ...] | None:
        t = self._truth[role].get(int(stamp_ns))
        if t is None:
            self.passed[role] += 1
        else:
            self.blended[role] += 1
        return t

    def on_pose(self, stamp_ns: int, position: Any, quat: Any, frame_id: str | None = None) -> Any:
        """Pose: position and rotation scaled about the truth at ``stamp_ns``."""
        t = self._true("pose", stamp_ns)
        if t is not None:
            position = blend(t[2], position, self.scale)
            quat = blend_quat(t[3], quat, self.scale)
        return self._est.on_pose(stamp_ns, position, quat, frame_id)

    def on_twist(self, stamp_ns: int, frame_id: str, linear: Any, angular: Any) -> Any:
        """Twist: scaled about the truth, body axes (V_o, ω), or world axes (Ṙ_o, ω) by the true rotation."""
        t = self._true("twist", stamp_ns)
        if t is not None:
            v, w = np.asarray(t[2], dtype=float), np.asarray(t[3], dtype=float)
            if frame_id != t[1]:
                p = self._truth["pose"].get(int(stamp_ns))
                if p is None:
                    return self._est.on_twist(stamp_ns, frame_id, linear, angular)
                R = Rotation.from_quat(np.asarray(p[3], dtype=float))
                v, w = R.apply(v), R.apply(w)
            linear = blend(v, linear, self.scale)
            angular = blend(w, angular, self.scale)
        return self._est.on_twist(stamp_ns, frame_id, linear, angular)

    def on_markers(self, stamp_ns: int, points: Any, frame_id: str | None = None) -> Any:
        """Markers: every visible marker scaled about its true position; occluded ones stay NaN."""
        t = self._true("markers", stamp_ns)
        if t is not None and np.shape(t[2]) == np.shape(points):
            points = blend(t[2], points, self.scale)
        return self._est.on_markers(stamp_ns, points, frame_id)

    def on_wrench(self, stamp_ns: int, frame_id: str, force: Any, torque: Any) -> Any:
        """F/T: unchanged."""
        return self._est.on_wrench(stamp_ns, frame_id, force, torque)

    def tare(self, window_s: float) -> None:
        """Tare: unchanged."""
        self._est.tare(window_s)
