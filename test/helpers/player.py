"""A test node that publishes (stamp, kind, payload) events of the rig stream as ROS messages and records
the node's estimates and /diagnostics, and the node subprocess (test/ros, issue 8)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy

from helpers.robust_stream import KINDS, NS
from helpers.ros import wait_for

# Topics and hardware_id of this process's nodes: another test process on this machine that drew the same
# random ROS_DOMAIN_ID (conftest.py) must not feed them (seen once: 1200 foreign wrenches).
REL = f"/r{os.getpid()}"
REL_HW = f"robust{os.getpid()}"
ROOT = Path(__file__).resolve().parents[2]
TOPICS = {"pose": "/flexmanip/body/pose", "twist": "/flexmanip/body/twist", "markers": "/flexmanip/arm/markers",
          "wrench": "/flexmanip/input_wrench"}
TYPES = {"pose": PoseStamped, "twist": TwistStamped, "markers": PoseArray, "wrench": WrenchStamped}
EST_TOPIC = "/flexmanip/contact_wrench/estimate"
STATUS = {"pose": "body pose", "twist": "body twist", "markers": "arm markers", "wrench": "input wrench"}


def _time(ns: int) -> Time:
    return Time(sec=ns // NS, nanosec=ns % NS)


def _ns(t: Time) -> int:
    return t.sec * NS + t.nanosec


def to_msg(t: int, kind: str, payload):
    """(stamp, kind, payload) of the rig stream -> a ROS message."""
    m = TYPES[kind]()
    m.header.stamp = _time(t)
    if kind == "pose":
        p, q = payload[0], payload[1]
        m.header.frame_id = payload[2] if len(payload) > 2 else "world"
        pp, o = m.pose.position, m.pose.orientation
        pp.x, pp.y, pp.z = (float(v) for v in p)
        o.x, o.y, o.z, o.w = (float(v) for v in q)
    elif kind == "twist":
        m.header.frame_id = payload[0]
        lin, ang = m.twist.linear, m.twist.angular
        lin.x, lin.y, lin.z = (float(v) for v in payload[1])
        ang.x, ang.y, ang.z = (float(v) for v in payload[2])
    elif kind == "markers":
        P, frame = payload if isinstance(payload, tuple) else (payload, "world")
        m.header.frame_id = frame
        poses = []
        for row in P:
            ps = Pose()
            ps.position.x, ps.position.y, ps.position.z = (float(v) for v in row)
            ps.orientation.w = 1.0
            poses.append(ps)
        m.poses = poses
    else:
        m.header.frame_id = payload[0]
        f, tq = m.wrench.force, m.wrench.torque
        f.x, f.y, f.z = (float(v) for v in payload[1])
        tq.x, tq.y, tq.z = (float(v) for v in payload[2])
    return m


class Player(Node):
    """Publishes rig messages; records the node's estimates and /diagnostics."""

    def __init__(self, name: str, qos, prefix: str = REL, hw: str = REL_HW) -> None:
        super().__init__(name)
        self.prefix = prefix
        self.hw = hw
        self.pubs = {k: self.create_publisher(TYPES[k], prefix + TOPICS[k], qos) for k in KINDS}
        self.lock = threading.Lock()
        self.estimates: list[tuple[int, float, tuple[float, float, float], str]] = []
        self.diags: list[tuple[float, dict]] = []
        self.create_subscription(WrenchStamped, prefix + EST_TOPIC, self._on_est,
                                 QoSProfile(depth=20000, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)

    def _on_est(self, m: WrenchStamped) -> None:
        f = m.wrench.force
        with self.lock:
            self.estimates.append((_ns(m.header.stamp), time.monotonic(), (f.x, f.y, f.z), m.header.frame_id))

    def _on_diag(self, m: DiagnosticArray) -> None:
        hw = self.hw
        d = {s.name.split(": ", 1)[-1]: (s.level, s.message, {kv.key: kv.value for kv in s.values})
             for s in m.status if s.hardware_id == hw}
        if not d:
            return
        with self.lock:
            self.diags.append((time.monotonic(), d))

    def matched(self) -> bool:
        return all(p.get_subscription_count() > 0 for p in self.pubs.values()) and \
            self.count_publishers(self.prefix + EST_TOPIC) > 0

    def estimates_after(self, wall: float):
        """The estimates received at ``wall`` (time.monotonic()) or later: the list's tail, found from its end
        (it is in order of receipt; tests poll this every 20 ms, and reading the whole list under the lock
        took the longer the longer the node had run)."""
        with self.lock:
            i = len(self.estimates)
            while i > 0 and self.estimates[i - 1][1] >= wall:
                i -= 1
            return self.estimates[i:]

    def diag_after(self, wall: float) -> dict | None:
        with self.lock:
            for t, d in reversed(self.diags):
                if t >= wall:
                    return d
        return None

    def recent_diag(self, age: float = 0.3, timeout: float = 5.0) -> dict:
        """The newest /diagnostics array received at most ``age`` s before now, waiting up to ``timeout`` for one
        (they come every 0.25 s; a loaded machine can delay one past the moment a test looks)."""
        wall = time.monotonic() - age
        d = wait_for(lambda: self.diag_after(wall), timeout)
        assert d, f"no /diagnostics array within {timeout} s"
        return d

    def play(self, events, rate_msgs: float = 4000.0, chunk: int = 50) -> int:
        """Publish (stamp, kind, payload) events in order, paced to ``rate_msgs`` messages/s (``chunk`` at once)."""
        t0 = time.monotonic()
        for i, (t, kind, payload) in enumerate(events):
            self.pubs[kind].publish(to_msg(t, kind, payload))
            if i % chunk == chunk - 1:
                lag = t0 + (i + 1) / rate_msgs - time.monotonic()
                if lag > 0:
                    time.sleep(lag)
        return len(events)


class LiveNode:
    """The node subprocess plus its output."""

    def __init__(self, params: Path) -> None:
        env = dict(os.environ)
        env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
        env["PYTHONUNBUFFERED"] = "1"
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "flexmanip_estimator.ros.node", "--ros-args", "--params-file", str(params)],
            cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        self.output: list[str] = []
        threading.Thread(target=lambda: self.output.extend(self.proc.stdout), daemon=True).start()

    def text(self) -> str:
        return "".join(self.output)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def stop(self) -> int | None:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
            try:
                self.proc.wait(15.0)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5.0)
        return self.proc.returncode
