"""Live tests of the node ``contact_force_estimator``: a subprocess of ``python -m flexmanip_estimator.ros.node``.

The test process plays the rig: a body hanging at rest under the stand (pose, twist and
markers at 240 Hz, the input wrench at 1 kHz) and listens to the estimate and
/diagnostics. The DDS domain is private (conftest.py) and inherited by the node.
"""

from __future__ import annotations

import os
import re
import signal
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from ros_helpers import stop_process, wait_for

rclpy = pytest.importorskip("rclpy")

from builtin_interfaces.msg import Time  # noqa: E402
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus  # noqa: E402
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from flexmanip_estimator.centreline import distance_to_polyline  # noqa: E402
from flexmanip_estimator.rig import RigParams  # noqa: E402

ROOT = Path(__file__).resolve().parent.parent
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


def _time(ns: int) -> Time:
    return Time(sec=ns // NS, nanosec=ns % NS)


def _ns(t: Time) -> int:
    return t.sec * NS + t.nanosec


class Rig(Node):
    """Publishes the hanging-at-rest inputs from a thread; records estimates and diagnostics."""

    def __init__(self, context: rclpy.context.Context | None = None, ft_hz: float = FT_HZ) -> None:
        super().__init__("fake_rig", context=context)
        self.ft_hz = ft_hz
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
        self.views: list[tuple[int, MarkerArray]] = []
        self._watching = False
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

    def _on_contact(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        with self.lock:
            self.contact.append((_ns(msg.header.stamp), (v.x, v.y, v.z), msg.header.frame_id))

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
        while not self._stop.is_set():
            now = time.monotonic()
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
        with self.lock:
            return [e for e in self.estimates if e[0] >= stamp_ns]

    def latest_diag(self, after_ns: int) -> dict[str, DiagnosticStatus] | None:
        with self.lock:
            for rx, d in reversed(self.diags):
                if rx >= after_ns:
                    return d
        return None


def spawn_node(params: Path, executor: str) -> tuple[subprocess.Popen, list[str], threading.Thread]:
    """Start the node subprocess with ``params`` written from PARAMS_YAML; its output lines collect in a list."""
    params.write_text(PARAMS_YAML)
    env = dict(os.environ)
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


@pytest.fixture(scope="module", params=["single"])
def live(request, tmp_path_factory: pytest.TempPathFactory):
    proc, output, _ = spawn_node(tmp_path_factory.mktemp("node") / "params.yaml", request.param)
    rclpy.init()
    rig = Rig()
    executor = SingleThreadedExecutor()
    executor.add_node(rig)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    try:
        matched = wait_for(
            lambda: all(p.get_subscription_count() > 0 for p in
                        (rig.pub_pose, rig.pub_twist, rig.pub_markers, rig.pub_wrench))
            and rig.count_publishers("/flexmanip/contact_wrench/estimate") > 0
            and rig.tare.service_is_ready(),
            timeout=30.0,
        )
        assert matched, "node did not come up:\n" + "".join(output)
        rig.start()
        first = wait_for(lambda: rig.estimates_since(0), timeout=15.0)
        assert first, "no estimate within 15 s:\n" + "".join(output)
        yield rig, proc, output
    finally:
        rig.stop()
        stop_process(proc)
        executor.shutdown()
        rig.destroy_node()
        rclpy.try_shutdown()


def test_kernels_loaded_before_subscribing(live) -> None:
    """One INFO line: the kernels' count, time, warm or cold cache and where, before the node's own start line."""
    _, _, output = live
    kernels = [i for i, line in enumerate(output) if "INFO" in line and " kernels: " in line]
    start = [i for i, line in enumerate(output) if "INFO" in line and "estimating /" in line]
    assert len(kernels) == 1 and start and kernels[0] < start[0], "".join(output)
    assert re.search(r"kernels: \d+ ready in [0-9.]+ s \((warm cache|cold cache, compiled|cache partly warm)"
                     r".*; (cache /|no writable cache directory)", output[kernels[0]]), output[kernels[0]]


def test_one_estimate_per_wrench_at_rest(live) -> None:
    rig, _, output = live
    time.sleep(0.3)  # past start-up transients (first mocap samples, derivative windows)
    t_start = time.time_ns()
    time.sleep(2.0)
    t_end = time.time_ns()
    # let the tail arrive (the node may be behind on a loaded machine)
    wait_for(lambda: rig.estimates_since(t_end), timeout=15.0)
    with rig.lock:
        sent = [s for s in rig.sent_wrench if t_start <= s < t_end]
        est = [e for e in rig.estimates if t_start <= e[0] < t_end]
    stamps = [e[0] for e in est]
    assert len(set(stamps)) == len(stamps), "duplicate estimates for one input wrench"
    assert set(stamps) <= set(sent), "an estimate carries a stamp that no input wrench had"
    # One estimate per input wrench. On a loaded machine a best-effort sample can be lost, or a mocap
    # sample reach the node more than max_input_age after the wrenches that follow it: those wrenches
    # are rightly refused as stale_pose and warned about; allow 2 % for that.
    missed = len(sent) - len(est)
    print(f"\n{missed} of {len(sent)} input wrenches without an estimate")
    assert missed <= 0.02 * len(sent), (
        f"{missed} of {len(sent)} input wrenches got no estimate:\n" + "".join(output[-20:]))
    for _, _, (fx, fy, fz), frame in est:
        assert frame == "world"
        assert abs(fx) < 0.05 and abs(fy) < 0.05
        assert fz == pytest.approx(LAM_Z, abs=0.05)
    rate = len(est) / ((t_end - t_start) * 1e-9)
    lat_ms = [(rx - s) * 1e-6 for s, rx, _, _ in est]
    med = statistics.median(lat_ms)
    p99 = sorted(lat_ms)[int(0.99 * (len(lat_ms) - 1))]
    print(f"\nestimates/s sustained {rate:.0f} (input 1000 Hz); wrench->estimate latency "
          f"median {med:.2f} ms, p99 {p99:.2f} ms, max {max(lat_ms):.2f} ms over {len(est)} samples")
    assert rate > 0.8 * FT_HZ
    assert med < 50.0


def test_diagnostics_count_each_inputs_publishers(live) -> None:
    """Each input's status lists the publishers the node's graph knows: the rig's one on each topic."""
    rig, _, _ = live
    d = wait_for(lambda: rig.latest_diag(time.time_ns() - int(0.3 * NS)), timeout=15.0)
    assert d is not None, "no /diagnostics"
    for human in ("body pose", "body twist", "arm markers", "input wrench"):
        values = {kv.key: kv.value for kv in d[f"contact_force_estimator: {human}"].values}
        assert values.get("publishers") == "1", (human, values)


def test_stale_pose_stops_estimates_and_reports_error(live) -> None:
    rig, _, output = live
    rig.publish_pose = False
    try:
        t_stop = time.time_ns()
        time.sleep(0.05)
        with rig.lock:
            last_pose = max(rig.pose_stamps)
        # diagnostics: the pose turns ERROR and is named
        def status(name: str):
            d = rig.latest_diag(t_stop + int(0.3 * NS))
            st = None if d is None else d.get(f"contact_force_estimator: {name}")
            return st if st is not None and st.level == DiagnosticStatus.ERROR else None

        st = wait_for(lambda: status("body pose"), timeout=15.0)
        assert st is not None, "no ERROR diagnostics for the stopped pose"
        assert st.hardware_id == "flexmanip" and "/flexmanip/body/pose" in st.message
        # a period that straddles the stop still has estimates; a later one is all ERROR
        found = wait_for(lambda: status("estimator"), timeout=15.0)
        assert found, "estimator diagnostics did not turn ERROR"
        assert "stale_pose" in found.message
        # no estimate stamped later than max_input_age after the last pose
        late = [e for e in rig.estimates_since(last_pose) if e[0] > last_pose + int(MAX_AGE * NS) + 1]
        assert not late, f"{len(late)} estimates with a stale pose"
        assert any("pose" in line and "WARN" in line for line in output), "no warning naming the pose"
    finally:
        rig.publish_pose = True
    t_back = time.time_ns()
    assert wait_for(lambda: rig.estimates_since(t_back), timeout=15.0), "estimates did not resume"

    def pose_ok():
        d = rig.latest_diag(time.time_ns() - int(0.2 * NS))
        return d is not None and d["contact_force_estimator: body pose"].level == DiagnosticStatus.OK

    assert wait_for(pose_ok, timeout=15.0), "pose diagnostics did not return to OK"


def test_tare_removes_constant_input_bias(live) -> None:
    rig, _, _ = live
    bias = (0.8, -0.5, 2.0, 0.01, 0.02, -0.03)
    rig.bias = bias
    time.sleep(0.3)
    t0 = time.time_ns()
    biased = wait_for(lambda: (e := rig.estimates_since(t0)) and len(e) >= 100 and e, timeout=15.0)
    assert biased, "no estimates with the biased input"
    fz = statistics.mean(e[2][2] for e in biased)
    assert abs(fz - LAM_Z) > 1.0, "the injected bias did not show in the estimate"
    fut = rig.tare.call_async(Trigger.Request())
    assert wait_for(fut.done, timeout=15.0), "~/tare did not answer"
    resp = fut.result()
    assert resp.success, resp.message
    assert "tare" in resp.message
    time.sleep(0.3 + 0.4)  # tare window + margin
    t1 = time.time_ns()
    tared = wait_for(lambda: (e := rig.estimates_since(t1)) and len(e) >= 100 and e, timeout=15.0)
    assert tared, "no estimates after the tare"
    for _, _, (fx, fy, fz), _ in tared:
        assert abs(fx) < 0.05 and abs(fy) < 0.05
        assert fz == pytest.approx(LAM_Z, abs=0.05)


def test_contact_state_beside_every_estimate(live) -> None:
    """~/contact_state: one per estimate, same stamp, world; default n = +z, mu = 0: (F_n = -lambda_z, 0, 0)."""
    rig, _, _ = live
    rig.watch_outputs()
    t0 = time.time_ns() + int(0.2 * NS)
    time.sleep(1.2)
    t1 = time.time_ns()
    wait_for(lambda: rig.estimates_since(t1), timeout=15.0)
    time.sleep(0.2)
    with rig.lock:
        est = {e[0]: e[2] for e in rig.estimates if t0 <= e[0] < t1}
        cs = {c[0]: c for c in rig.contact if t0 <= c[0] < t1}
    print(f"\n{len(cs)} contact states for {len(est)} estimates")
    assert est and set(cs) == set(est)
    for stamp, (_, (fn, ft, margin), frame) in cs.items():
        assert frame == "world"
        assert fn == pytest.approx(-est[stamp][2], abs=1e-9) and fn == pytest.approx(-LAM_Z, abs=0.05)
        assert ft < 0.05 and margin == 0.0


def _set(rig: Rig, **values: object) -> None:
    params = []
    for name, value in values.items():
        v = (ParameterValue(type=ParameterType.PARAMETER_DOUBLE_ARRAY, double_array_value=value)
             if isinstance(value, list) else ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value))
        params.append(ParameterMsg(name=name.replace("__", "."), value=v))
    assert rig.set_params.wait_for_service(timeout_sec=10.0)
    fut = rig.set_params.call_async(SetParameters.Request(parameters=params))
    assert wait_for(fut.done, timeout=15.0), "set_parameters did not answer"
    assert all(r.successful for r in fut.result().results), fut.result().results


def test_friction_margin_warns_for_a_pulling_contact(live) -> None:
    """The hanging rig's stand underside (n = -z) with mu = 0.5: F_n < 0, margin mu F_n < margin_warn: WARN."""
    rig, _, _ = live
    rig.watch_outputs()
    _set(rig, contact__normal=[0.0, 0.0, -1.0], contact__friction_coefficient=0.5)
    try:
        t0 = time.time_ns() + int(0.1 * NS)

        def warned():
            d = rig.latest_diag(t0 + int(0.3 * NS))
            st = None if d is None else d["contact_force_estimator: estimator"]
            return st if st is not None and st.level == DiagnosticStatus.WARN and "margin" in st.message else None

        st = wait_for(warned, timeout=15.0)
        assert st is not None, "no WARN for the friction margin"
        assert "attachment" in st.message
        values = {kv.key: kv.value for kv in st.values}
        def since_change():
            with rig.lock:
                return [c for c in rig.contact if c[0] >= t0]

        cs = wait_for(since_change, timeout=10.0)
        assert cs, "no ~/contact_state after the parameter change"
        fn, ft, margin = cs[-1][1]
        print(f"\nF_n {fn:.3f} N, F_t {ft:.4f} N, margin {margin:.3f} N (min in period "
              f"{values['contact.margin_min_N']} N); diagnostics: {st.message}")
        assert fn == pytest.approx(LAM_Z, abs=0.05) and margin == pytest.approx(0.5 * fn - ft, abs=1e-9)
    finally:
        _set(rig, contact__normal=[0.0, 0.0, 1.0], contact__friction_coefficient=0.0)


def _views_over_one_second(rig: Rig) -> list[tuple[int, MarkerArray]]:
    """The MarkerArrays stamped in the next second (waiting for them: a loaded node may lag)."""
    rig.watch_outputs()
    t0 = time.time_ns()
    t1 = t0 + NS
    assert wait_for(lambda: rig.views and rig.views[-1][0] >= t1, timeout=20.0), "no ~/visualization"
    with rig.lock:
        views = [v for v in rig.views if t0 <= v[0] < t1]
    assert len(views) >= 10, f"{len(views)} MarkerArrays in 1 s"
    return views


def test_visualization_at_rest(live) -> None:
    """~/visualization: <= 30 Hz by stamp, world; the centreline ends at P_C and passes the measured markers."""
    rig, _, _ = live
    views = _views_over_one_second(rig)
    stamps = [v[0] for v in views]
    gaps = np.diff(stamps) * 1e-9
    print(f"\n{len(views)} MarkerArrays in 1 s, smallest stamp gap {gaps.min() * 1e3:.1f} ms")
    assert gaps.min() >= 1.0 / 30.0 - 1e-9
    d = wait_for(lambda: rig.latest_diag(stamps[0]), timeout=15.0)
    resid = float({kv.key: kv.value for kv in d["contact_force_estimator: estimator"].values}["marker_residual_rms_m"])
    pc = np.array(RIG.contact_point)
    worst_end = worst_marker = 0.0
    for _, arr in views:
        by = {m.ns + str(m.id): m for m in arr.markers}
        assert all(m.header.frame_id == "world" for m in arr.markers)
        line = np.array([[p.x, p.y, p.z] for p in by["flexmanip1"].points])
        measured = np.array([[p.x, p.y, p.z] for p in by["flexmanip2"].points])
        assert len(measured) == 2
        worst_end = max(worst_end, float(np.linalg.norm(line[-1] - pc)))
        worst_marker = max(worst_marker, *(distance_to_polyline(m, line) for m in measured))
    print(f"centreline end vs P_C: {worst_end * 1e3:.4f} mm; markers off the line: {worst_marker * 1e3:.4f} mm "
          f"(fit residual RMS {resid * 1e3:.4f} mm)")
    assert worst_end < 1e-3
    assert worst_marker <= resid + 1e-4


def _holding_wrench(ab: np.ndarray) -> np.ndarray:
    """The handle F/T (sensor frame) that holds the body at rest (R = I) with the link bent to ``ab``."""
    from scipy.spatial.transform import Rotation

    from flexmanip_estimator.model import ContactModel

    cm = ContactModel(RIG)
    z = np.zeros(3)
    _, N, F, _, _ = cm.matrices(np.eye(3), z, z, ab, np.zeros(2))
    lam = np.linalg.solve(np.vstack((F[6:8], [0.0, 0.0, 1.0])),
                          np.concatenate((-N[6:8], [-(RIG.body_mass + RIG.link_mass) * 9.81])))
    tau = N[:6] + F[:6] @ lam
    Rs = Rotation.from_quat(RIG.input_ft_quat).as_matrix()
    r = np.asarray(RIG.input_ft_position, dtype=float)
    return np.concatenate((Rs.T @ tau[:3], Rs.T @ (tau[3:] - np.cross(r, tau[:3]))))


def test_visualization_follows_a_bent_link(live) -> None:
    """Markers of a bent link (the model's own shape): the centreline bends with them and passes them within the
    fit residual (plus the 32-point polyline's chord error, ~15 µm)."""
    from flexmanip_estimator.model.link import LinkModel

    rig, _, _ = live
    link = LinkModel(RIG)
    ab = np.array([0.03, -0.02])
    co = link.coeffs(link.hanging_tension)
    # the tip stays pinned at P_C: the body moves so that R_o + R_e(a, b) = P_C (R = I)
    body = np.asarray(RIG.contact_point) - link.tip_position(co, ab)
    rig.body_position = body
    rig.marker_points = body + link.marker_positions(co, ab)
    rig.bias = tuple(_holding_wrench(ab))  # the hand holds the bent link at rest (inverse dynamics, eq. 19)
    try:
        # The state filter settles on the new shape (a 36 mm step of the pose and markers): how fast depends
        # on how loaded the machine is (~2 s alone; seen 0.17 mm off after 2 s with a second suite running),
        # so the one-second windows are taken until one is settled, for at most 8 s.
        time.sleep(1.0)
        deadline = time.monotonic() + 8.0
        while True:
            t0 = time.time_ns()
            views = _views_over_one_second(rig)
            with rig.lock:
                diags = [d for rx, d in rig.diags if rx >= t0]
            assert diags
            resid = [float(x) for d in diags for x in
                     {kv.key: kv.value for kv in d["contact_force_estimator: arm markers"].values}["marker_residual"]
                     .strip("[]").split(",")]
            worst, tip_err = 0.0, 0.0
            for _, arr in views:
                by = {m.id: m for m in arr.markers}
                line = np.array([[p.x, p.y, p.z] for p in by[1].points])
                measured = np.array([[p.x, p.y, p.z] for p in by[2].points])
                worst = max(worst, *(distance_to_polyline(m, line) for m in measured))
                tip_err = max(tip_err, float(np.linalg.norm(line[-1, :2] - line[0, :2] - ab)))
            settled = tip_err < 1e-4 and worst <= max(resid) + 1e-4
            if settled or time.monotonic() > deadline:
                break
        print(f"\nbent link (q = {np.hypot(*ab) * 1e3:.0f} mm): markers off the centreline at most "
              f"{worst * 1e6:.1f} µm; fit residuals up to {max(resid) * 1e6:.1f} µm; tip {tip_err * 1e6:.1f} µm")
        assert views
        assert tip_err < 1e-4  # the tip follows the bending
        # within the residual plus 0.1 mm (seen: 5-54 µm once settled)
        assert worst <= max(resid) + 1e-4
    finally:
        rig.marker_points = None
        rig.body_position = None
        rig.bias = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_sigint_exits_zero(live) -> None:
    _, proc, output = live
    proc.send_signal(signal.SIGINT)
    assert proc.wait(15.0) == 0, "".join(output)
    assert not any("Traceback" in line for line in output), "".join(output)


def test_bad_parameter_stops_startup_with_one_line(tmp_path: Path) -> None:
    params = tmp_path / "bad.yaml"
    params.write_text("contact_force_estimator:\n  ros__parameters:\n    body:\n      mass: -1.0\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run(
        [sys.executable, "-m", "flexmanip_estimator.ros.node", "--ros-args", "--params-file", str(params)],
        cwd=ROOT, env=env, capture_output=True, text=True, timeout=60, check=False,
    )
    text = res.stdout + res.stderr
    assert res.returncode != 0
    assert "body.mass" in text
    assert "Traceback" not in text
    assert len([line for line in text.splitlines() if "body.mass" in line]) == 1
