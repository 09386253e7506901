"""ros/outputs.py without a node: the contact-state message and its diagnostics, the MarkerArray and its rate."""

from __future__ import annotations

import numpy as np
import pytest

pytest.importorskip("visualization_msgs")

from builtin_interfaces.msg import Time
from visualization_msgs.msg import Marker

from flexmanip_estimator.params import defaults
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.ros.outputs import FORCE_SCALE, IDS, ContactStateOutput, LinkView

LAM = (0.0, 0.0, -13.66)


def test_contact_state_message_and_warning() -> None:
    v = defaults()
    out = ContactStateOutput(v)
    msg = out.update(LAM, Time(sec=5, nanosec=7))
    assert (msg.vector.x, msg.vector.y, msg.vector.z) == (pytest.approx(13.66), 0.0, 0.0)
    assert msg.header.frame_id == "world" and msg.header.stamp.nanosec == 7
    assert out.diagnostics()[0] == []  # mu = 0: no margin, no warning
    out.configure({**v, "contact.normal": [0.0, 0.0, -2.0], "contact.friction_coefficient": 0.5})
    assert out.update(LAM, Time()).vector.x == pytest.approx(-13.66)
    warnings, values = out.diagnostics()
    assert len(warnings) == 1 and "attachment" in warnings[0]
    assert dict(values)["contact.margin_min_N"] == f"{-0.5 * 13.66:.4g}"


def test_contact_state_without_subscriber_still_feeds_diagnostics() -> None:
    v = {**defaults(), "contact.friction_coefficient": 0.5}
    out = ContactStateOutput(v)
    msg = out.update(LAM, Time(sec=5), fill=False)
    assert (msg.vector.x, msg.vector.y, msg.vector.z) == (0.0, 0.0, 0.0) and msg.header.stamp.sec == 0
    assert out.last == (pytest.approx(13.66), 0.0, pytest.approx(0.5 * 13.66))
    assert dict(out.diagnostics()[1])["contact.margin_min_N"] == f"{0.5 * 13.66:.4g}"


def test_marker_array_content_and_rate() -> None:
    rig = RigParams.default()
    view = LinkView(rig, {**defaults(), "visualization.rate": 20.0})
    pc = np.array(rig.contact_point)
    markers = np.array([[0.0, 0.0, 0.307], [np.nan, np.nan, np.nan]])
    arr = view.update(Time(sec=1), ab=(0.0, 0.0), position=(0, 0, 0), quat=(0, 0, 0, 1), markers_world=markers,
                      contact_point=pc, lam=LAM, force_body=(0.0, 0.0, 13.66))
    by_id = {m.id: m for m in arr.markers}
    assert set(by_id) == set(IDS.values()) and all(m.header.frame_id == "world" for m in arr.markers)
    line = by_id[IDS["centreline"]]
    assert line.type == Marker.LINE_STRIP
    end = line.points[-1]
    assert np.allclose([end.x, end.y, end.z], pc)
    assert len(by_id[IDS["markers"]].points) == 1  # the occluded marker is not drawn
    tip = by_id[IDS["lambda"]].points[1]
    assert tip.z == pytest.approx(pc[2] + FORCE_SCALE * LAM[2])
    # at most one MarkerArray per 1/rate s of estimate stamps; a stamp jump back restarts the period
    due = [view.due(t * 1_000_000) for t in range(1000, 1200)]
    assert sum(due) == 4
    assert view.due(10_000_000)
    view.configure({**defaults(), "visualization.enabled": False})
    assert not view.due(10**12)
