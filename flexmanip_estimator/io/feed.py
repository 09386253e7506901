"""One path from a message to the estimator: convert, then dispatch; the node and the replay both call it.

``feed(estimator, role, msg)`` works on rclpy messages and on rosbags messages alike
(:mod:`flexmanip_estimator.io.convert` is duck-typed); ``convert_any(role, data)`` + ``dispatch`` on the
message's serialized CDR bytes (:mod:`flexmanip_estimator.io.cdr`: the node's ``raw=True``
subscriptions and a bag's records). Both produce the same tuple per input (:func:`convert_msg`,
:func:`convert_raw`) and hand it over with :func:`dispatch`, so that live and replay agree by
construction: the same numbers, the same call, the same frame ids handed over.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.interface import ContactEstimator, ForceEstimate, Input, Reason, Rejection
from flexmanip_estimator.io import cdr, convert

#: per input: WRENCH (stamp_ns, frame_id, force (3), torque (3)); POSE (stamp_ns, frame_id, position (3),
#: quaternion (4)); TWIST (stamp_ns, frame_id, linear (3), angular (3)); MARKERS (stamp_ns, frame_id, points (n, 3))
Converted = tuple[Any, ...]
Result = ForceEstimate | Rejection | None


def convert_msg(role: Input, msg: Any) -> Converted:
    """A message object -> the input's tuple; MessageError if its fields cannot be read."""
    if role is Input.WRENCH:
        return convert.wrench_from_msg(msg)
    if role is Input.POSE:
        stamp, p, q = convert.pose_from_msg(msg)
        return stamp, convert.frame_id(msg), p, q
    if role is Input.TWIST:
        return convert.twist_from_msg(msg)
    stamp, pts = convert.markers_from_msg(msg)
    return stamp, convert.frame_id(msg), pts


def convert_raw(role: Input, data: bytes) -> Converted:
    """Serialized CDR bytes -> the input's tuple; CdrError if they are not plain CDR of that type."""
    if role is Input.WRENCH:
        t, frame, v, _, _ = cdr.wrench(data)
        return t, frame, v[:3], v[3:]
    if role is Input.POSE:
        return cdr.pose(data)
    if role is Input.TWIST:
        return cdr.twist(data)
    t, frame, pts = cdr.pose_array(data)
    return t, frame, np.array(pts, dtype=float).reshape(-1, 3)


def dispatch(est: ContactEstimator, role: Input, c: Converted) -> Result:
    """Hand one converted input to the estimator; what it returns."""
    if role is Input.WRENCH:
        return est.on_wrench(c[0], c[1], c[2], c[3])
    if role is Input.POSE:
        return est.on_pose(c[0], c[2], c[3], c[1])
    if role is Input.TWIST:
        return est.on_twist(c[0], c[1], c[2], c[3])
    return est.on_markers(c[0], c[2], c[1])


def feed(est: ContactEstimator, role: Input, msg: Any) -> Result:
    """Convert ``msg`` of input ``role`` and hand it to ``est``; what the estimator returns.

    A message the converters cannot read (:class:`~flexmanip_estimator.io.convert.MessageError`)
    reaches no estimator; it is returned as a Rejection ``bad_message`` of that input.
    """
    try:
        c = convert_msg(role, msg)
    except convert.MessageError as exc:
        return Rejection(0, Reason.BAD_MESSAGE, str(exc), role)
    return dispatch(est, role, c)


def convert_any(role: Input, data: Any, fallback: Callable[[Input, bytes], Any] | None = None) -> Converted:
    """Bytes (CDR) or a message object -> the input's tuple.

    Bytes that are not plain CDR go to ``fallback(role, data)`` (the node: rclpy's deserializer, the
    reference) and its message is converted; without one, or if it fails too, MessageError.
    """
    if not isinstance(data, (bytes, bytearray, memoryview)):
        return convert_msg(role, data)
    try:
        return convert_raw(role, bytes(data) if not isinstance(data, bytes) else data)
    except cdr.CdrError as exc:
        if fallback is None:
            raise convert.MessageError(f"{role.value}: {exc}") from None
        try:
            msg = fallback(role, bytes(data))
        except Exception as exc2:  # whatever the deserializer raises on garbage
            raise convert.MessageError(f"{role.value}: not a message of this type ({exc}; {exc2})") from None
        return convert_msg(role, msg)

