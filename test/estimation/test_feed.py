"""feed(): the one convert + dispatch path of the node and the replay."""

from __future__ import annotations

from types import SimpleNamespace as NS

import numpy as np

from flexmanip_estimator.estimation.estimator import Estimator
from flexmanip_estimator.estimation.interface import Input, Reason, Rejection
from flexmanip_estimator.io.feed import feed
from flexmanip_estimator.rig import RigParams


def _hdr(frame: str) -> NS:
    return NS(stamp=NS(sec=1, nanosec=0), frame_id=frame)


def _v(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> NS:
    return NS(x=x, y=y, z=z)


class Recorder:
    """Records each call of the protocol's input methods."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def on_pose(self, *a):
        self.calls.append(("pose", *a))

    def on_twist(self, *a):
        self.calls.append(("twist", *a))

    def on_markers(self, *a):
        self.calls.append(("markers", *a))

    def on_wrench(self, *a):
        self.calls.append(("wrench", *a))
        return Rejection(a[0], Reason.NO_POSE)


def test_feed_converts_and_hands_over_the_frame_ids() -> None:
    rec = Recorder()
    feed(rec, Input.POSE, NS(header=_hdr("world"), pose=NS(position=_v(1, 2, 3), orientation=NS(x=0, y=0, z=0, w=1))))
    feed(rec, Input.TWIST, NS(header=_hdr("body"), twist=NS(linear=_v(), angular=_v())))
    feed(rec, Input.MARKERS, NS(header=_hdr("world"), poses=[NS(position=_v(0, 0, 1))]))
    out = feed(rec, Input.WRENCH, NS(header=_hdr("handle_ft"), wrench=NS(force=_v(0, 0, 1), torque=_v())))
    assert [c[0] for c in rec.calls] == ["pose", "twist", "markers", "wrench"]
    assert rec.calls[0][1] == 1_000_000_000 and rec.calls[0][4] == "world"
    assert rec.calls[1][2] == "body" and rec.calls[2][3] == "world" and rec.calls[3][2] == "handle_ft"
    np.testing.assert_array_equal(rec.calls[3][3], [0, 0, 1])
    assert isinstance(out, Rejection)


def test_an_unreadable_message_is_a_bad_message_of_its_input() -> None:
    est = Estimator(RigParams.default(), {})
    out = feed(est, Input.POSE, NS(header=_hdr("world"), pose=NS(position=_v("a", 2, 3), orientation=None)))
    assert isinstance(out, Rejection) and out.reason is Reason.BAD_MESSAGE and out.input is Input.POSE
    assert out.reason not in est.counters  # no estimator saw it
