"""validation.mocap_noise: the mocap deviation from the truth scaled (0: the truth, 1: as recorded)."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexmanip_estimator.validation.mocap_noise import MocapNoiseScaled, blend, blend_quat


class _Sink:
    def __init__(self) -> None:
        self.got: list[tuple[str, Any]] = []

    def on_pose(self, stamp_ns: int, position: Any, quat: Any, frame_id: str | None = None) -> None:
        self.got.append(("pose", (np.asarray(position), np.asarray(quat))))

    def on_twist(self, stamp_ns: int, frame_id: str, linear: Any, angular: Any) -> None:
        self.got.append(("twist", (np.asarray(linear), np.asarray(angular))))

    def on_markers(self, stamp_ns: int, points: Any, frame_id: str | None = None) -> None:
        self.got.append(("markers", np.asarray(points)))


def test_blend_scales_about_the_truth_and_keeps_nan() -> None:
    t, m = np.array([[1.0, 2.0, 3.0], [0.0, 0.0, 0.0]]), np.array([[1.2, 2.0, 2.0], [np.nan, np.nan, np.nan]])
    np.testing.assert_allclose(blend(t, m, 0.5)[0], [1.1, 2.0, 2.5])
    np.testing.assert_allclose(blend(t, m, 1.0)[0], m[0])
    np.testing.assert_allclose(blend(t, m, 0.0)[0], t[0])
    assert np.isnan(blend(t, m, 0.5)[1]).all()


def test_blend_quat_on_so3() -> None:
    rt = Rotation.from_rotvec([0.3, -0.2, 0.1])
    d = np.array([0.02, -0.01, 0.03])
    rm = rt * Rotation.from_rotvec(d)
    q = blend_quat(rt.as_quat(), rm.as_quat(), 0.25)
    np.testing.assert_allclose((rt.inv() * Rotation.from_quat(q)).as_rotvec(), 0.25 * d, atol=1e-12)
    np.testing.assert_allclose(Rotation.from_quat(blend_quat(rt.as_quat(), rm.as_quat(), 0.0)).as_rotvec(),
                               rt.as_rotvec(), atol=1e-12)


def test_wrapper_uses_the_truth_at_the_same_stamp_and_world_twist() -> None:
    R = Rotation.from_rotvec([0.0, 0.0, np.pi / 2])
    truth = {"pose": {10: (10, "world", np.zeros(3), R.as_quat())},
             "twist": {10: (10, "body", np.array([1.0, 0.0, 0.0]), np.array([0.0, 0.0, 1.0]))},
             "markers": {10: (10, "world", np.ones((2, 3)))}}
    sink = _Sink()
    w = MocapNoiseScaled(sink, truth, 0.0)
    w.on_pose(10, np.array([1.0, 1.0, 1.0]), Rotation.from_rotvec([0.1, 0.0, 0.0]).as_quat())
    w.on_pose(11, np.array([1.0, 1.0, 1.0]), R.as_quat())              # no truth at 11: as measured
    w.on_twist(10, "world", np.zeros(3), np.zeros(3))                    # world axes: R v_body, R ω_body
    w.on_markers(10, np.array([[2.0, 2.0, 2.0], [np.nan] * 3]))
    (_, (p0, q0)), (_, (p1, _)), (_, (v, om)), (_, mk) = sink.got
    np.testing.assert_allclose(p0, 0.0)
    np.testing.assert_allclose(Rotation.from_quat(q0).as_rotvec(), R.as_rotvec(), atol=1e-12)
    np.testing.assert_allclose(p1, 1.0)
    np.testing.assert_allclose(v, [0.0, 1.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(om, [0.0, 0.0, 1.0], atol=1e-12)
    np.testing.assert_allclose(mk[0], 1.0)
    assert np.isnan(mk[1]).all()
    assert w.blended == {"pose": 1, "twist": 1, "markers": 1} and w.passed["pose"] == 1
    with pytest.raises(ValueError):
        MocapNoiseScaled(sink, truth, -1.0)
