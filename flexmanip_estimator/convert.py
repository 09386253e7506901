"""Duck-typed ROS message -> numpy converters (no ROS import).

Work on rclpy messages and on ``rosbags``-deserialized messages alike: both
expose the same field names (``header.stamp.sec``, ``header.stamp.nanosec``,
``pose.position.x`` ...). They do only attribute access and one small array
construction each, so that they keep up with F/T rates of 1-7 kHz.
No validation here: :class:`flexmanip_estimator.estimation.estimator.Estimator`
checks every field (finite, magnitudes, quaternion norm, frames) so that the node
and the replay behave identically.
"""

from __future__ import annotations

from typing import Any

import numpy as np

_NS = 1_000_000_000


def stamp_ns(header: Any) -> int:
    """``header.stamp`` (builtin_interfaces/Time) -> integer nanoseconds of ROS time."""
    st = header.stamp
    return int(st.sec) * _NS + int(st.nanosec)


def frame_id(msg: Any) -> str:
    """``msg.header.frame_id`` as a str."""
    return str(msg.header.frame_id)


def pose_from_msg(msg: Any) -> tuple[int, np.ndarray, np.ndarray]:
    """geometry_msgs/PoseStamped -> (stamp_ns, position (3,), quaternion (4,) x y z w, body -> world)."""
    p = msg.pose.position
    o = msg.pose.orientation
    return (
        stamp_ns(msg.header),
        np.array((p.x, p.y, p.z), dtype=float),
        np.array((o.x, o.y, o.z, o.w), dtype=float),
    )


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
