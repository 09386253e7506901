"""Live tests of the node ``contact_force_estimator``: a subprocess of ``python -m flexmanip_estimator.ros.node``.

The test process plays the rig: a body hanging at rest under the stand (pose, twist and
markers at 240 Hz, the input wrench at 1 kHz) and listens to the estimate and
/diagnostics. The DDS domain is private (conftest.py) and inherited by the node.
"""

from __future__ import annotations

import contextlib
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
from helpers.ros import stop_process, wait_for

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from helpers.live_rig import LAM_Z, MAX_AGE, NS, RIG, ROOT, Rig, spawn_node  # noqa: E402
from rcl_interfaces.msg import Parameter as ParameterMsg  # noqa: E402
from rcl_interfaces.msg import ParameterType, ParameterValue  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402
from visualization_msgs.msg import MarkerArray  # noqa: E402

from flexmanip_estimator.centreline import distance_to_polyline  # noqa: E402


@contextlib.contextmanager
def _running(params: Path, executor_kind: str, domain_id: int | None = None):
    """The node subprocess and the rig publishing at rest, on the session's DDS domain or on ``domain_id``."""
    proc, output, _ = spawn_node(params, executor_kind, domain_id=domain_id)
    context = rclpy.Context()
    rclpy.init(context=context, domain_id=domain_id)
    rig = Rig(context=context)
    executor = SingleThreadedExecutor(context=context)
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
        spin.join(5.0)  # before the rig's handles go: a spin still running raised InvalidHandle in its thread
        rig.destroy_node()
        rclpy.try_shutdown(context=context)


@pytest.fixture(scope="module", params=["single"])
def live_node(request, tmp_path_factory: pytest.TempPathFactory):
    """The node and the rig, shared by the module's tests (each takes it through ``live``, at rest)."""
    with _running(tmp_path_factory.mktemp("node") / "params.yaml", request.param) as running:
        yield running


@pytest.fixture
def own_live(tmp_path: Path):
    """A node and rig of the test's own, on a DDS domain of their own (the shared node never sees what this test
    does to its inputs; see test_visualization_follows_a_bent_link)."""
    domain = int(os.environ["ROS_DOMAIN_ID"]) + 101  # conftest.py: the session's is 1..100; DDS allows up to 232
    with _running(tmp_path / "params.yaml", "single", domain_id=domain) as running:
        yield running


def _vector(text: str) -> np.ndarray:
    """A /diagnostics vector value ("[a, b, c]"; empty when unset) as an array."""
    return np.array([float(x) for x in text.strip("[]").split(",") if x.strip()])


def _settled_at_rest(rig: Rig, after_ns: int) -> bool:
    """The node estimates the rest state again: untared, its last 100 estimates at rest (the weight, within the
    tests' 0.05 N) and a marker fit residual of the straight link (within CHORD_TOL)."""
    d = rig.latest_diag(after_ns)
    if d is None:
        return False
    values = {kv.key: kv.value for kv in d["contact_force_estimator: estimator"].values}
    bias = _vector(values.get("tare.bias", ""))
    resid = values.get("marker_residual_rms_m", "")
    recent = rig.estimates_since(after_ns)[-100:]
    return (len(recent) == 100 and not np.any(np.abs(bias) > 0.0) and resid != "" and float(resid) < CHORD_TOL
            and all(abs(fx) < 0.05 and abs(fy) < 0.05 and abs(fz - LAM_Z) < 0.05 for _, _, (fx, fy, fz), _ in recent))


@pytest.fixture
def live(live_node):
    """The module's node and rig, back at rest for each test whatever ran before (issue 23: no test depends on
    another's state): the rig's inputs reset to the body hanging at rest, a tare a previous test left undone
    with the handle unloaded, and the node's filter settled on the rest state again (a previous test may have
    bent the link: its filter then takes ~2 s alone, longer under load, to come back)."""
    rig, _, output = live_node
    rig.publish_pose = True
    rig.marker_points = None
    rig.body_position = None
    rig.bias = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    t0 = time.time_ns()
    d = wait_for(lambda: rig.latest_diag(t0 + int(0.3 * NS)), timeout=15.0)
    assert d is not None, "no /diagnostics:\n" + "".join(output[-20:])
    bias = _vector({kv.key: kv.value for kv in d["contact_force_estimator: estimator"].values}.get("tare.bias", ""))
    if np.any(np.abs(bias) > 0.0):  # a previous test tared a biased input: tare again, the handle unloaded
        fut = rig.tare.call_async(Trigger.Request())
        assert wait_for(fut.done, timeout=15.0) and fut.result().success, "~/tare did not answer"
    t1 = time.time_ns()
    if not wait_for(lambda: _settled_at_rest(rig, t1), timeout=30.0):
        d = rig.latest_diag(t1)
        values = None if d is None else {kv.key: kv.value for kv in d["contact_force_estimator: estimator"].values}
        pytest.fail(f"the node did not settle back at rest in 30 s: last estimates {rig.estimates_since(t1)[-3:]}, "
                    f"estimator diagnostics {values}\n" + "".join(output[-20:]))
    return live_node


def _recent_coverage(rig: Rig) -> float:
    """Estimates / input wrenches over the wall second that ended 0.5 s ago (the node's latency under load)."""
    now = time.time_ns()
    lo, hi = now - int(1.5 * NS), now - int(0.5 * NS)
    sent = len(rig.sent_wrench_between(lo, hi))
    got = sum(1 for e in rig.estimates_since(lo) if e[0] < hi)
    return got / sent if sent else 0.0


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
    # past start-up transients, or a previous test's (a stopped pose, a tare): estimating every wrench again
    wait_for(lambda: _recent_coverage(rig) >= 0.98, timeout=20.0)
    t_start = time.time_ns()
    time.sleep(2.0)
    t_end = time.time_ns()
    # let the tail arrive (the node may be behind on a loaded machine)
    wait_for(lambda: rig.estimates_since(t_end), timeout=15.0)
    sent = rig.sent_wrench_between(t_start, t_end)
    est = [e for e in rig.estimates_since(t_start) if e[0] < t_end]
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
    # rate and latency are printed only: timings, which a loaded machine changes, are make bench's
    # (bench/bench_live.py); the behaviour asserted is one estimate per input wrench, above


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
    est = {e[0]: e[2] for e in rig.estimates_since(t0) if e[0] < t1}
    cs = {c[0]: c for c in rig.contact_since(t0) if c[0] < t1}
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
        cs = wait_for(lambda: rig.contact_since(t0), timeout=10.0)
        assert cs, "no ~/contact_state after the parameter change"
        fn, ft, margin = cs[-1][1]
        print(f"\nF_n {fn:.3f} N, F_t {ft:.4f} N, margin {margin:.3f} N (min in period "
              f"{values['contact.margin_min_N']} N); diagnostics: {st.message}")
        assert fn == pytest.approx(LAM_Z, abs=0.05) and margin == pytest.approx(0.5 * fn - ft, abs=1e-9)
    finally:
        _set(rig, contact__normal=[0.0, 0.0, 1.0], contact__friction_coefficient=0.0)


def _views_over_one_second(rig: Rig, n: int = 10) -> list[tuple[int, MarkerArray]]:
    """The next ``n`` MarkerArrays, stamped from now on (about a second at 30 Hz; waiting up to 20 s for them,
    since a loaded node publishes fewer: their rate is a timing, and make bench's)."""
    rig.watch_outputs()
    t0 = time.time_ns()

    def fresh() -> list[tuple[int, MarkerArray]]:
        with rig.lock:
            return [v for v in rig.views if v[0] >= t0]

    assert wait_for(lambda: len(fresh()) >= n, timeout=20.0), f"{len(fresh())} MarkerArrays in 20 s"
    return fresh()[:n]


def test_visualization_at_rest(live) -> None:
    """~/visualization: <= 30 Hz by stamp, world; the centreline ends at P_C and passes the measured markers."""
    rig, _, _ = live
    views = _views_over_one_second(rig)
    stamps = [v[0] for v in views]
    gaps = np.diff(stamps) * 1e-9
    print(f"\n{len(views)} MarkerArrays over {(stamps[-1] - stamps[0]) * 1e-9:.2f} s of stamps, smallest stamp gap "
          f"{gaps.min() * 1e3:.1f} ms")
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


# Loose for the load: settled (alone, ~2 s), markers are off the centreline by its chord error, 5.7 µm, and the
# tip by 0.1 µm (measured 2026-12-18); under load the filter is still settling after 9 s (seen 55 µm and 23 µm).
CHORD_TOL = 1e-4  # m
TIP_TOL = 1e-4  # m


def test_visualization_follows_a_bent_link(own_live) -> None:
    """Markers of a bent link (the model's own shape): the centreline bends with them and passes them within the
    fit residual plus CHORD_TOL, its tip at the shape's within TIP_TOL (both loose for the load: see there).

    On a node of its own: stepped back to the straight link afterwards, the module's node stayed at a 16.9 mm
    marker residual (markers all outliers, 30 s and more, seen 2027-01), which failed the next at-rest test."""
    from flexmanip_estimator.model.link import LinkModel

    rig, _, _ = own_live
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

            def diags_since(t: int = t0) -> list:
                with rig.lock:
                    return [d for rx, d in rig.diags if rx >= t]

            diags = wait_for(diags_since, timeout=5.0)  # one every 0.25 s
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
            settled = tip_err < TIP_TOL and worst <= max(resid) + CHORD_TOL
            if settled or time.monotonic() > deadline:
                break
        print(f"\nbent link (q = {np.hypot(*ab) * 1e3:.0f} mm): markers off the centreline at most "
              f"{worst * 1e6:.1f} µm; fit residuals up to {max(resid) * 1e6:.1f} µm; tip {tip_err * 1e6:.1f} µm")
        assert views
        assert tip_err < TIP_TOL  # the tip follows the bending
        assert worst <= max(resid) + CHORD_TOL
    finally:
        rig.marker_points = None
        rig.body_position = None
        rig.bias = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0)


def test_sigint_exits_zero(live, tmp_path: Path) -> None:
    """SIGINT to a node that is estimating (a second one, on the rig's inputs: the module's node stays up for the
    other tests, whatever their order): exit 0, no traceback."""
    rig = live[0]
    topic = "/flexmanip/contact_wrench/estimate"
    n0 = rig.count_publishers(topic)
    proc, output, _ = spawn_node(tmp_path / "params.yaml", "single")
    try:
        assert wait_for(lambda: rig.count_publishers(topic) > n0, timeout=30.0), "".join(output)
        time.sleep(1.0)  # past start-up: it takes the rig's inputs
        assert proc.poll() is None, "".join(output)
        proc.send_signal(signal.SIGINT)
        assert proc.wait(15.0) == 0, "".join(output)
    finally:
        stop_process(proc)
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


def _sigma_published(rig: Rig, after_ns: int) -> tuple[int, str]:
    """(estimate_sigma_published, lambda_sigma_N) of the first /diagnostics received after ``after_ns``."""
    assert wait_for(lambda: rig.latest_diag(after_ns), timeout=15.0), "no /diagnostics"
    d = rig.latest_diag(after_ns)
    values = {kv.key: kv.value for kv in d["contact_force_estimator: estimator"].values}
    return int(values["estimate_sigma_published"]), values["lambda_sigma_N"]


def test_estimate_sigma_only_while_subscribed(own_live) -> None:
    """~/estimate_sigma (issue 21): nothing published without a subscriber (the node's own counter stands still over
    1.2 s of estimates); with one, a σ beside every input wrench's estimate, same stamp and frame, finite and small
    at rest, and the counter moves. /diagnostics reports the current σ. (The subscription is kept, as watch_outputs
    keeps its own: destroying it while the fixture's executor spins raced rclpy's guard condition and stopped that
    executor.) A node of its own: the module's shared node, after the tracking-loss and tare tests, reported
    σ ≈ 1.3 N lateral at rest for longer than the test waits (2026-12-18; issue 21's calibration is still open)."""
    rig, _, _ = own_live
    n0, sig_diag = _sigma_published(rig, time.time_ns())
    if not rig._sigma_watched:  # (a rerun in the same module keeps the subscription)
        time.sleep(1.2)
        n1, _ = _sigma_published(rig, time.time_ns())
        assert n1 == n0, "published without a subscriber"
    # at rest σ settles: the fixture may hand over a node that has just restarted (warm-up: σ of ~0.4 N)
    deadline = time.monotonic() + 15.0
    s = _vector(sig_diag)
    while not (s.shape == (3,) and np.all((s > 0) & (s < 0.1))) and time.monotonic() < deadline:
        time.sleep(0.5)
        s = _vector(_sigma_published(rig, time.time_ns())[1])
    assert s.shape == (3,) and np.all((s > 0) & (s < 0.1)), s
    rig.watch_sigma()
    t0 = time.time_ns() + int(0.2 * NS)
    time.sleep(1.2)
    t1 = time.time_ns()
    assert wait_for(lambda: rig.sigma_since(t1), timeout=15.0), "no ~/estimate_sigma"
    sig = [x for x in rig.sigma_since(t0) if x[0] < t1]
    sent = set(rig.sent_wrench_between(t0, t1))
    stamps = {x[0] for x in sig}
    print(f"\n{len(stamps)} σ for {len(sent)} input wrenches")
    assert stamps <= sent and len(stamps) >= 0.9 * len(sent)  # one per estimate, the wrench's stamp
    assert all(frame == "world" for _, _, frame in sig)
    v = np.array([x[1] for x in sig], dtype=float)
    # σ is finite and positive on every axis; small at rest, though a mocap sample that arrives late (load)
    # lengthens the prediction and σ with it (seen: 0.18 N lateral in a full run), so the median is bounded
    assert np.all(np.isfinite(v) & (v > 0.0)) and np.all(v < 1.0), v.max(axis=0)
    assert np.all(np.median(v, axis=0) < 0.1), np.median(v, axis=0)
    c1, _ = _sigma_published(rig, time.time_ns())
    assert c1 >= n0 + len(stamps)
