"""The node's own callbacks, called in-process without an executor or DDS receive.

Decomposes the live node's per-message cost: builds ``ContactForceEstimatorNode`` (the real
node class, real parameters) and calls ``_on_pose``/``_on_twist``/``_on_markers``/``_on_wrench``
directly with rclpy messages of the rig hanging at rest, at 240 Hz/1 kHz stamps (the publish
of each estimate goes to DDS with no subscriber). Baselines in the same run: rclpy's
deserialization of one WrenchStamped and the pass-through's work (one publish).

Run alone: ``python bench/bench_callbacks.py``.
"""

from __future__ import annotations

import json
import time
from typing import Any

import common

_perf = time.perf_counter_ns


def run(seconds: float = 3.0) -> dict[str, Any]:
    """Median/p99 µs of each callback, deserialize and publish."""
    common.ros_env()
    import rclpy
    from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped, WrenchStamped
    from rclpy.serialization import deserialize_message, serialize_message

    from flexmanip_estimator.params import NODE_NAME
    from flexmanip_estimator.ros.node import ContactForceEstimatorNode

    ctx = rclpy.Context()
    rclpy.init(context=ctx, args=["bench", "--ros-args", "--params-file", str(common.PARAMS_FILE),
                                  "-p", "topics.estimate:=/bench/callbacks/estimate"])
    try:
        node = ContactForceEstimatorNode(context=ctx)
        assert node.get_name() == NODE_NAME
        sc = common.rest_scene(node.values)
        pose, twist, markers, wrench = PoseStamped(), TwistStamped(), PoseArray(), WrenchStamped()
        pose.header.frame_id = "world"
        pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = sc.position
        pose.pose.orientation.w = 1.0
        twist.header.frame_id = "body"
        markers.header.frame_id = "world"
        for m in sc.markers:
            p = Pose()
            p.position.x, p.position.y, p.position.z = m
            markers.poses.append(p)
        wrench.header.frame_id = "handle_ft"
        t0 = time.time_ns()
        events = [(t0 + round(k * 1e9 / 240), "m") for k in range(int(seconds * 240))]
        events += [(t0 + k * 1_000_000 + 300_000, "w") for k in range(int(seconds * 1000))]
        events.sort()
        tw: list[int] = []
        tm: list[int] = []
        # the node's per-message handlers (after any executor-side batching): name them as the node does
        on_pose, on_twist, on_markers = node._on_pose, node._on_twist, node._on_markers
        on_wrench = getattr(node, "_one_wrench", None) or node._on_wrench

        def stamp(msg: Any, t: int) -> None:
            msg.header.stamp.sec, msg.header.stamp.nanosec = divmod(t, 1_000_000_000)

        # the handlers get what the node's raw=True subscriptions take: the serialized bytes (made untimed)
        for t, kind in events:
            if kind == "m":
                for msg, cb in ((pose, on_pose), (twist, on_twist), (markers, on_markers)):
                    stamp(msg, t)
                    data = serialize_message(msg)
                    a = _perf()
                    cb(data)
                    tm.append(_perf() - a)
            else:
                stamp(wrench, t)
                data = serialize_message(wrench)
                a = _perf()
                on_wrench(data)
                tw.append(_perf() - a)
        published = node.counters.published
        data = serialize_message(wrench)
        td, tp, tr, tq = [], [], [], []
        pub = node._pub
        from flexmanip_estimator.io import cdr

        writer = cdr.WrenchWriter("world")
        for _ in range(3000):
            a = _perf()
            deserialize_message(data, WrenchStamped)
            td.append(_perf() - a)
            a = _perf()
            cdr.wrench(data)
            tr.append(_perf() - a)
            a = _perf()
            pub.publish(wrench)
            tp.append(_perf() - a)
            a = _perf()
            pub.publish(writer.pack(1, 2, (0.0, 0.0, -13.6)))
            tq.append(_perf() - a)
        deser = {}
        for name, msg in (("pose", pose), ("twist", twist), ("markers", markers)):
            raw, typ, ts = serialize_message(msg), type(msg), []
            for _ in range(2000):
                a = _perf()
                deserialize_message(raw, typ)
                ts.append(_perf() - a)
            deser[name] = common.stats_us(ts)
        node.destroy_node()
    finally:
        rclpy.try_shutdown(context=ctx)
    return {"wrenches": len(tw), "published": published, "wrench_handler": on_wrench.__name__,
            "on_wrench_us": common.stats_us(tw), "mocap_callback_us": common.stats_us(tm),
            "deserialize_wrench_us": common.stats_us(td), "publish_wrench_us": common.stats_us(tp),
            "struct_parse_wrench_us": common.stats_us(tr), "publish_raw_wrench_us": common.stats_us(tq),
            "deserialize_mocap_us": deser}


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
