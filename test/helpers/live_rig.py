"""The live node's at-rest rig (test/ros): the node subprocess as the console script runs it, and a test
node that publishes the hanging-at-rest inputs in real time and records what the node publishes."""

from __future__ import annotations

import bisect
import os
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import rclpy
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rcl_interfaces.srv import SetParameters
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from flexmanip_estimator.rig import RigParams
from helpers.ros import wait_for

ROOT = Path(__file__).resolve().parents[2]
RIG = RigParams.default()
G = 9.81
LZ = float(RIG.body_size[2])
LA = RIG.link_length
LAM_Z = -(RIG.body_mass + RIG.link_mass) * G
MAX_AGE = 0.05
MOCAP_HZ = 240.0
FT_HZ = 1000.0
NS = 1_000_000_000

# The node, as the console script runs it. FLEXMANIP_TEST_NAIVE=1 swaps in the naive
# baseline (same interface) for developing the node before estimation/ exists.
NODE_CODE = (
    "import os, sys\n"
    "from flexmanip_estimator.ros import node\n"
    "if os.environ.get('FLEXMANIP_TEST_NAIVE') == '1':\n"
    "    from flexmanip_estimator.baselines.naive import NaiveEstimator\n"
    "    node.default_estimator_factory = lambda rig, values: NaiveEstimator(rig, values)\n"
    "sys.exit(node.main(sys.argv))\n"
)

PARAMS_YAML = f"""\
contact_force_estimator:
  ros__parameters:
    max_input_age: {MAX_AGE}
    qos:
      # the default best effort (a reliable stream stalls behind a lost sample until DDS retransmits it:
      # measured, >1 s of stale_pose on this loaded machine), with a deep queue so that a node that is
      # behind does not drop input wrenches
      inputs: sensor_data
      depth: 2000
      estimate_depth: 2000
    diagnostics:
      period: 0.25
    log:
      throttle: 0.5
    tare:
      window: 0.3
"""


def received_since(items: list, since_ns: int, rx: int = 1) -> list:
    """The tail of a list appended in order of receipt (``item[rx]``, this process's time.time_ns()) received at
    ``since_ns`` or later, found from the end (the lists grow at 1 kHz for as long as a module's node runs)."""
    i = len(items)
    while i > 0 and items[i - 1][rx] >= since_ns:
        i -= 1
    return items[i:]


def _time(ns: int) -> Time:
    return Time(sec=ns // NS, nanosec=ns % NS)


def _ns(t: Time) -> int:
    return t.sec * NS + t.nanosec


class Rig(Node):
    """Publishes the hanging-at-rest inputs from a thread; records estimates and diagnostics."""

    def __init__(self, context: rclpy.context.Context | None = None, ft_hz: float = FT_HZ,
                 idle_unheard: bool = False) -> None:
        super().__init__("fake_rig", context=context)
        self.ft_hz = ft_hz
        # publish only while a node subscribes to the input wrench (checked every 50 ms), the streams restarting
        # from then on: a flood nobody hears would only take the CPU from the node that is starting
        self.idle_unheard = idle_unheard
        qos = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        self.pub_pose = self.create_publisher(PoseStamped, "/flexmanip/body/pose", qos)
        self.pub_twist = self.create_publisher(TwistStamped, "/flexmanip/body/twist", qos)
        self.pub_markers = self.create_publisher(PoseArray, "/flexmanip/arm/markers", qos)
        self.pub_wrench = self.create_publisher(WrenchStamped, "/flexmanip/input_wrench", qos)
        self.lock = threading.Lock()
        self.estimates: list[tuple[int, int, tuple[float, float, float], str]] = []  # stamp, rx ns, force, frame
        self.diags: list[tuple[int, dict[str, DiagnosticStatus]]] = []
        self.sent_wrench: list[int] = []
        self.pose_stamps: list[int] = []
        self.create_subscription(WrenchStamped, "/flexmanip/contact_wrench/estimate", self._on_estimate,
                                 QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE))
        self.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 100)
        self.tare = self.create_client(Trigger, "/contact_force_estimator/tare")
        self.set_params = self.create_client(SetParameters, "/contact_force_estimator/set_parameters")
        self.contact: list[tuple[int, tuple[float, float, float], str]] = []  # stamp, (F_n, F_t, margin), frame
        self._contact_rx: list[int] = []  # time.time_ns() each of self.contact was received at
        self.views: list[tuple[int, MarkerArray]] = []
        self._watching = False
        self.sigma: list[tuple[int, tuple[float, float, float], str]] = []  # ~/estimate_sigma: stamp, σ, frame
        self._sigma_rx: list[int] = []
        self._sigma_watched = False
        self.publish_pose = True
        self.marker_points: np.ndarray | None = None  # (2, 3) world markers instead of the straight link's
        self.body_position: np.ndarray | None = None  # body position in world instead of the origin
        self.bias = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None

    def _on_estimate(self, msg: WrenchStamped) -> None:
        rx = time.time_ns()
        f = msg.wrench.force
        with self.lock:
            self.estimates.append((_ns(msg.header.stamp), rx, (f.x, f.y, f.z), msg.header.frame_id))

    def watch_outputs(self) -> None:
        """Subscribe to ~/contact_state and ~/visualization (once; they double the messages this process takes,
        which the latency test must not see) and wait until both deliver."""
        if not self._watching:
            self._watching = True
            self.create_subscription(Vector3Stamped, "/contact_force_estimator/contact_state", self._on_contact,
                                     QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE))
            self.create_subscription(MarkerArray, "/contact_force_estimator/visualization", self._on_view, 100)
        assert wait_for(lambda: self.contact and self.views, timeout=20.0), "no ~/contact_state or ~/visualization"

    def watch_sigma(self) -> None:
        """Subscribe to ~/estimate_sigma (once, kept: see watch_outputs) and wait until it delivers."""
        if not self._sigma_watched:
            self._sigma_watched = True
            self.create_subscription(Vector3Stamped, "/contact_force_estimator/estimate_sigma", self._on_sigma,
                                     QoSProfile(depth=10000, reliability=ReliabilityPolicy.RELIABLE))
        assert wait_for(lambda: self.sigma, timeout=20.0), "no ~/estimate_sigma"

    def _on_sigma(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        with self.lock:
            self.sigma.append((_ns(msg.header.stamp), (v.x, v.y, v.z), msg.header.frame_id))
            self._sigma_rx.append(time.time_ns())

    def sigma_since(self, stamp_ns: int) -> list[tuple[int, tuple[float, float, float], str]]:
        """The ~/estimate_sigma messages stamped ``stamp_ns`` or later (from the list's tail, as contact_since)."""
        with self.lock:
            i = bisect.bisect_left(self._sigma_rx, stamp_ns)
            return [c for c in self.sigma[i:] if c[0] >= stamp_ns]

    def _on_contact(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        with self.lock:
            self.contact.append((_ns(msg.header.stamp), (v.x, v.y, v.z), msg.header.frame_id))
            self._contact_rx.append(time.time_ns())

    def contact_since(self, stamp_ns: int) -> list[tuple[int, tuple[float, float, float], str]]:
        """The ~/contact_state messages stamped ``stamp_ns`` or later (from the list's tail: see estimates_since)."""
        with self.lock:
            i = bisect.bisect_left(self._contact_rx, stamp_ns)
            return [c for c in self.contact[i:] if c[0] >= stamp_ns]

    def _on_view(self, msg: MarkerArray) -> None:
        with self.lock:
            self.views.append((_ns(msg.markers[0].header.stamp), msg))

    def _on_diag(self, msg: DiagnosticArray) -> None:
        with self.lock:
            self.diags.append((time.time_ns(), {s.name: s for s in msg.status}))

    def start(self) -> None:
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(5.0)

    def _run(self) -> None:
        pose, twist, markers, wrench = PoseStamped(), TwistStamped(), PoseArray(), WrenchStamped()
        pose.header.frame_id = "world"
        pose.pose.orientation.w = 1.0
        twist.header.frame_id = "body"
        markers.header.frame_id = "world"
        markers.poses = [Pose(), Pose()]
        markers.poses[0].position.z = LZ / 2 + LA
        markers.poses[1].position.z = LZ / 2 + LA / 2
        markers.poses[0].orientation.w = markers.poses[1].orientation.w = 1.0
        wrench.header.frame_id = "handle_ft"
        t0 = time.monotonic()
        k_ft = 0
        k_mocap = 0
        next_check = 0.0
        while not self._stop.is_set():
            now = time.monotonic()
            if self.idle_unheard and now >= next_check:
                next_check = now + 0.05
                if self.pub_wrench.get_subscription_count() == 0:
                    time.sleep(0.01)
                    t0, k_ft, k_mocap, next_check = time.monotonic(), 0, 0, 0.0
                    continue
            due_ft = t0 + k_ft / self.ft_hz
            due_mocap = t0 + k_mocap / MOCAP_HZ
            due = min(due_ft, due_mocap)
            if due > now:
                time.sleep(min(due - now, 0.005))
                continue
            stamp = time.time_ns()
            if due_mocap <= due_ft:
                k_mocap += 1
                st = _time(stamp)
                twist.header.stamp = markers.header.stamp = st
                pts = self.marker_points
                if pts is not None:
                    for mp, x in zip(markers.poses, pts.tolist(), strict=True):
                        mp.position.x, mp.position.y, mp.position.z = x
                bp = self.body_position
                p = pose.pose.position
                p.x, p.y, p.z = (0.0, 0.0, 0.0) if bp is None else bp.tolist()
                if self.publish_pose:
                    pose.header.stamp = st
                    self.pub_pose.publish(pose)
                    with self.lock:
                        self.pose_stamps.append(stamp)
                self.pub_twist.publish(twist)
                self.pub_markers.publish(markers)
            else:
                k_ft += 1
                wrench.header.stamp = _time(stamp)
                b = self.bias
                f, t = wrench.wrench.force, wrench.wrench.torque
                f.x, f.y, f.z, t.x, t.y, t.z = b
                self.pub_wrench.publish(wrench)
                with self.lock:
                    self.sent_wrench.append(stamp)

    def estimates_since(self, stamp_ns: int) -> list[tuple[int, int, tuple[float, float, float], str]]:
        """The estimates stamped ``stamp_ns`` or later, in arrival order. Only the list's tail is read: the rig
        stamps with this process's clock, so such an estimate was received at ``stamp_ns`` or later. (Reading the
        whole list, under the lock, every 20 ms of a wait_for took longer the longer the module's node had run:
        after ~2 min, 2-3 x 10^5 entries stalled the publishing thread ~1 s, the node reset on the jump, and the
        test that came late in a random order saw no estimate at all.)"""
        with self.lock:
            return [e for e in received_since(self.estimates, stamp_ns) if e[0] >= stamp_ns]

    def sent_wrench_between(self, lo_ns: int, hi_ns: int) -> list[int]:
        """The input wrench stamps in [lo_ns, hi_ns) (the list is in stamp order: bisected, not read whole)."""
        with self.lock:
            return self.sent_wrench[bisect.bisect_left(self.sent_wrench, lo_ns):
                                    bisect.bisect_left(self.sent_wrench, hi_ns)]

    def latest_diag(self, after_ns: int) -> dict[str, DiagnosticStatus] | None:
        with self.lock:
            for rx, d in reversed(self.diags):
                if rx >= after_ns:
                    return d
        return None


def spawn_node(params: Path, executor: str, domain_id: int | None = None,
               ) -> tuple[subprocess.Popen, list[str], threading.Thread]:
    """Start the node subprocess with ``params`` written from PARAMS_YAML (on the DDS domain ``domain_id``, else
    the session's); its output lines collect in a list."""
    params.write_text(PARAMS_YAML)
    env = dict(os.environ)
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    env.setdefault("PYTHONUNBUFFERED", "1")
    proc = subprocess.Popen(
        [sys.executable, "-c", NODE_CODE, "--ros-args", "--params-file", str(params),
         "-p", f"executor:={executor}"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    output: list[str] = []
    reader = threading.Thread(target=lambda: output.extend(proc.stdout), daemon=True)
    reader.start()
    return proc, output, reader
