"""One path from a message to the estimator: convert, then dispatch; the node and the replay both call it.

``feed(estimator, role, msg)`` works on rclpy messages (the node) and on rosbags messages (the
replay) alike (:mod:`flexmanip_estimator.convert` is duck-typed), so that live and replay agree by
construction: the same conversion, the same call, the same frame ids handed over.
"""

from __future__ import annotations

from typing import Any

from flexmanip_estimator import convert
from flexmanip_estimator.estimation.interface import ContactEstimator, ForceEstimate, Input, Reason, Rejection


def feed(est: ContactEstimator, role: Input, msg: Any) -> ForceEstimate | Rejection | None:
    """Convert ``msg`` of input ``role`` and hand it to ``est``; what the estimator returns.

    A message the converters cannot read (:class:`~flexmanip_estimator.convert.MessageError`)
    reaches no estimator; it is returned as a Rejection ``bad_message`` of that input.
    """
    try:
        if role is Input.WRENCH:
            stamp, frame, force, torque = convert.wrench_from_msg(msg)
            return est.on_wrench(stamp, frame, force, torque)
        if role is Input.POSE:
            stamp, p, q = convert.pose_from_msg(msg)
            return est.on_pose(stamp, p, q, convert.frame_id(msg))
        if role is Input.TWIST:
            stamp, frame, lin, ang = convert.twist_from_msg(msg)
            return est.on_twist(stamp, frame, lin, ang)
        stamp, pts = convert.markers_from_msg(msg)
        return est.on_markers(stamp, pts, convert.frame_id(msg))
    except convert.MessageError as exc:
        return Rejection(0, Reason.BAD_MESSAGE, str(exc), role)
