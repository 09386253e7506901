"""Pass-through node: the floor of what an rclpy node can do at sensor rate.

Subscribes to the input wrench with sensor-data QoS (best effort, volatile, keep last
``qos.depth``), republishes every message unchanged on the estimate topic with reliable
QoS (keep last ``qos.estimate_depth``), exactly as the real node ``contact_force_estimator``
does (the depths default to the node's own defaults from ``params.py``), and does
nothing else. The executor is chosen on the command line so that the real
node's executor choice can be justified by measurement::

    python bench/passthrough_node.py --executor events --ros-args -r /flexmanip/input_wrench:=/x

The topics are the contract's defaults; remap them with ``-r`` or set the
parameters ``topics.input_wrench`` / ``topics.estimate``.

``--raw`` is the node's own I/O without the estimator (issue 19's second floor): the node's four
subscriptions taken as serialized bytes (``raw=True``), the three mocap ones in the node's
:class:`~flexmanip_estimator.ros.drain.DrainedGroup` and every message handled through the node's
:class:`~flexmanip_estimator.ros.drain.Drain` (receive-order merge), each input read with
``feed.convert_any`` (:mod:`flexmanip_estimator.cdr`, rclpy's deserializer as the fallback), and each
wrench republished as pre-serialized bytes from ``cdr.WrenchWriter`` (stamp and force of the input),
with the node's 50 ms poll timer. Those are the node's modules, imported, not copies; what is left out
is the Estimator (and the optional outputs and diagnostics, which publish nothing without subscribers).
"""

from __future__ import annotations

import argparse
import signal
import sys
from typing import Any

import rclpy
import rclpy.utilities
from geometry_msgs.msg import WrenchStamped
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data

EXECUTORS = ("single", "events")
POLL_PERIOD_S = 0.05  # flexmanip_estimator.ros.node.POLL_PERIOD_S (not imported: ros.node loads the estimator)


def _node_default(name: str, fallback: int) -> int:
    try:
        from flexmanip_estimator.params import SPECS

        return int(SPECS[name].default)
    except (ImportError, KeyError):
        return fallback


class PassThrough(Node):
    """Republish each input wrench unchanged on the estimate topic."""

    def __init__(self, *, raw: bool = False, mocap: bool = False) -> None:
        """``raw``: the node's I/O path (implies the four inputs); ``mocap``: four inputs, message objects."""
        super().__init__("bench_passthrough")
        wrench_topic = self.declare_parameter("topics.input_wrench", "/flexmanip/input_wrench").value
        estimate_topic = self.declare_parameter("topics.estimate", "/flexmanip/contact_wrench/estimate").value
        depth = self.declare_parameter("qos.depth", _node_default("qos.depth", 10)).value
        out_depth = self.declare_parameter("qos.estimate_depth", _node_default("qos.estimate_depth", 100)).value
        in_qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST,
                            reliability=qos_profile_sensor_data.reliability,
                            durability=qos_profile_sensor_data.durability)
        out_qos = QoSProfile(depth=out_depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
        self._pub = self.create_publisher(WrenchStamped, estimate_topic, out_qos)
        self._publish = self._pub.publish
        self.count = 0
        if raw:
            self._raw_io(wrench_topic, in_qos)
            self.get_logger().info(f"ready: raw node I/O, {wrench_topic} -> {estimate_topic}")
            return
        self.create_subscription(WrenchStamped, wrench_topic, self._on_wrench, in_qos)
        if mocap:  # the node's other three inputs too, with a no-op callback (the rclpy cost of receiving them)
            from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped

            for msg_type, key, default in ((PoseStamped, "body_pose", "/flexmanip/body/pose"),
                                           (TwistStamped, "body_twist", "/flexmanip/body/twist"),
                                           (PoseArray, "markers", "/flexmanip/arm/markers")):
                topic = self.declare_parameter(f"topics.{key}", default).value
                self.create_subscription(msg_type, topic, self._drop, in_qos)
        self.get_logger().info(f"ready: {wrench_topic} -> {estimate_topic}" + (" (+ mocap)" if mocap else ""))

    def _raw_io(self, wrench_topic: str, in_qos: QoSProfile) -> None:
        """The node's input and output path without the Estimator (see the module doc)."""
        from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped
        from rclpy.serialization import deserialize_message

        from flexmanip_estimator.estimation.interface import Input
        from flexmanip_estimator.io import cdr, convert
        from flexmanip_estimator.io.feed import convert_any
        from flexmanip_estimator.ros.drain import Drain, DrainedGroup

        types = {Input.POSE: PoseStamped, Input.TWIST: TwistStamped, Input.MARKERS: PoseArray,
                 Input.WRENCH: WrenchStamped}

        def fallback(role: Input, data: bytes) -> Any:  # as ros/node.py's _deserialize
            return deserialize_message(data, types[role])

        self.bad = 0
        out = cdr.WrenchWriter("world")
        publish, pack, bad_message = self._publish, out.pack, convert.MessageError

        def mocap(role: Input) -> Any:
            def handle(data: Any) -> None:
                try:
                    convert_any(role, data, fallback)
                except bad_message:
                    self.bad += 1

            return handle

        def wrench(data: Any) -> None:
            try:
                c = convert_any(Input.WRENCH, data, fallback)
            except bad_message:
                self.bad += 1
                return
            sec, nsec = divmod(c[0], 1_000_000_000)
            publish(pack(sec, nsec, c[2]))
            self.count += 1

        self._drain = Drain((mocap(Input.POSE), mocap(Input.TWIST), mocap(Input.MARKERS), wrench))
        drained = DrainedGroup()
        topics = [self.declare_parameter(f"topics.{key}", default).value for key, default in
                  (("body_pose", "/flexmanip/body/pose"), ("body_twist", "/flexmanip/body/twist"),
                   ("markers", "/flexmanip/arm/markers"))] + [wrench_topic]
        subs = [self.create_subscription(types[inp], topic, self._drain.callback(kind), in_qos,
                                         callback_group=None if inp is Input.WRENCH else drained, raw=True)
                for kind, (inp, topic) in enumerate(zip((Input.POSE, Input.TWIST, Input.MARKERS, Input.WRENCH),
                                                        topics, strict=True))]
        self._drain.attach(subs)
        self.create_timer(POLL_PERIOD_S, self._drain.poll)

    def _drop(self, msg: Any) -> None:
        pass

    def _on_wrench(self, msg: Any) -> None:
        self._publish(msg)
        self.count += 1


class EventsLoop:
    """rclpy.experimental.EventsExecutor driven by ``spin_once`` in a loop.

    In the rclpy 7.1.5 wheels on this machine ``EventsExecutor.spin()`` (and
    ``spin_until_future_complete``) never dispatches a callback: it busy-loops at ~40 % CPU
    with a due timer or waiting messages, while ``spin_once`` works. So ``spin`` here is
    ``while ok: spin_once(0.1)``; everything else is the EventsExecutor's.
    """

    def __init__(self) -> None:
        from rclpy.experimental import EventsExecutor

        self._ex = EventsExecutor()
        self._context = rclpy.get_default_context()

    def __getattr__(self, name: str) -> Any:
        return getattr(self._ex, name)

    def add_node(self, node: Node) -> None:
        self._ex.add_node(node)

    def spin(self) -> None:
        spin_once, ok = self._ex.spin_once, self._context.ok
        while ok():
            spin_once(0.1)


def make_executor(name: str) -> Any:
    """``single`` -> SingleThreadedExecutor, ``events`` -> rclpy.experimental.EventsExecutor (see EventsLoop)."""
    if name == "single":
        return SingleThreadedExecutor()
    if name == "events":
        return EventsLoop()
    raise ValueError(f"unknown executor {name!r}, expected one of {EXECUTORS}")


def main(argv: list[str] | None = None) -> int:
    """Run the pass-through node until SIGINT/SIGTERM."""
    argv = sys.argv if argv is None else argv
    ros_args = rclpy.utilities.remove_ros_args(argv)
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--executor", choices=EXECUTORS, default="single")
    parser.add_argument("--raw", action="store_true", help="the node's own I/O without estimating: four raw inputs, "
                        "the node's drain, CDR reading and pre-serialized publish (see the module doc)")
    parser.add_argument("--mocap", action="store_true", help="also subscribe to pose/twist/markers (no-op callbacks)")
    args = parser.parse_args(ros_args[1:])
    rclpy.init(args=argv)
    node = PassThrough(raw=args.raw, mocap=args.mocap)
    executor = make_executor(args.executor)
    executor.add_node(node)
    signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
    try:
        executor.spin()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
