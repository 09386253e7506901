"""Duck-typed ROS message -> numpy converters (no ROS import).

Work on rclpy messages and on ``rosbags``-deserialized messages alike: both
expose the same field names (``header.stamp.sec``, ``header.stamp.nanosec``,
``pose.position.x`` ...). They do only attribute access and one small array
construction each, so that they keep up with F/T rates of 1-7 kHz.
No validation here: :class:`flexmanip_estimator.estimation.estimator.Estimator`
checks every field (finite, magnitudes, quaternion norm, frames) so that the node
and the replay behave identically. A message whose fields cannot be read as numbers
(a missing field, a non-numeric value) raises :class:`MessageError`, the only error
this module raises (:func:`flexmanip_estimator.io.feed.feed` counts it as ``bad_message``).
"""

from __future__ import annotations

from collections.abc import Callable
from functools import wraps
from typing import Any, TypeVar

import numpy as np

_NS = 1_000_000_000
_T = TypeVar("_T")
# what reading a field that is missing or not a number raises (attribute access, int(), float arrays)
_READ_ERRORS = (AttributeError, TypeError, ValueError, OverflowError, IndexError)


class MessageError(ValueError):
    """A message's fields cannot be read (missing, or not numbers)."""


def _reads(fn: Callable[[Any], _T]) -> Callable[[Any], _T]:
    """``fn`` raising :class:`MessageError` (naming the message type) for whatever a bad field raises."""
    @wraps(fn)
    def read(msg: Any) -> _T:
        try:
            return fn(msg)
        except _READ_ERRORS as exc:
            raise MessageError(f"{fn.__name__}: cannot read {type(msg).__name__}: {exc}") from None

    return read


@_reads
def stamp_ns(header: Any) -> int:
    """``header.stamp`` (builtin_interfaces/Time) -> integer nanoseconds of ROS time."""
    st = header.stamp
    return int(st.sec) * _NS + int(st.nanosec)


@_reads
def frame_id(msg: Any) -> str:
    """``msg.header.frame_id`` as a str."""
    return str(msg.header.frame_id)


@_reads
def pose_from_msg(msg: Any) -> tuple[int, np.ndarray, np.ndarray]:
    """geometry_msgs/PoseStamped -> (stamp_ns, position (3,), quaternion (4,) x y z w, body -> world)."""
    p = msg.pose.position
    o = msg.pose.orientation
    return (
        stamp_ns(msg.header),
        np.array((p.x, p.y, p.z), dtype=float),
        np.array((o.x, o.y, o.z, o.w), dtype=float),
    )


@_reads
def twist_from_msg(msg: Any) -> tuple[int, str, np.ndarray, np.ndarray]:
    """geometry_msgs/TwistStamped -> (stamp_ns, frame_id, linear (3,), angular (3,)).

    The meaning of the vectors depends on ``frame_id`` (contract): body frame ->
    (V_o, ω) of eq. (1) in body axes; world frame -> (Ṙ_o, ω) in world axes.
    """
    lin = msg.twist.linear
    ang = msg.twist.angular
    return (
        stamp_ns(msg.header),
        str(msg.header.frame_id),
        np.array((lin.x, lin.y, lin.z), dtype=float),
        np.array((ang.x, ang.y, ang.z), dtype=float),
    )


@_reads
def markers_from_msg(msg: Any) -> tuple[int, np.ndarray]:
    """geometry_msgs/PoseArray -> (stamp_ns, points (n, 3) in world); NaN (occluded) kept."""
    poses = msg.poses
    pts = np.empty((len(poses), 3), dtype=float)
    for i, ps in enumerate(poses):
        p = ps.position
        pts[i, 0] = p.x
        pts[i, 1] = p.y
        pts[i, 2] = p.z
    return stamp_ns(msg.header), pts


@_reads
def wrench_from_msg(msg: Any) -> tuple[int, str, np.ndarray, np.ndarray]:
    """geometry_msgs/WrenchStamped -> (stamp_ns, frame_id, force (3,), torque (3,))."""
    f = msg.wrench.force
    t = msg.wrench.torque
    return (
        stamp_ns(msg.header),
        str(msg.header.frame_id),
        np.array((f.x, f.y, f.z), dtype=float),
        np.array((t.x, t.y, t.z), dtype=float),
    )
