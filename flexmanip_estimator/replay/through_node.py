"""``--through-node``: play a bag's input topics to the real node over DDS and record its estimates.

``ros2 bag play`` + ``ros2 bag record`` for machines without the ros2 CLI:

1. start the node as a subprocess (``python -m flexmanip_estimator.ros.node --ros-args
   --params-file PARAMS [-p tare.window:=W]``, or ``--node-exe``), in this process's
   ROS domain (``ROS_DOMAIN_ID`` etc. are inherited);
2. wait for discovery: the node's four input subscriptions, its estimate publisher and
   (with a tare) its ``~/tare`` service; the player's publishers copy the QoS the node's
   subscriptions ask for (reliability, durability, depth), the recorder copies the
   estimate publisher's reliability with a keep-all history;
3. with a tare window W > 0, call ``~/tare`` (std_srvs/Trigger; the node averages over
   its ``tare.window`` parameter, set to W on the command line) before the first
   message, so the node tares over the same first W seconds of input wrenches as the
   offline replay;
4. publish the bag's serialized input messages (CDR bytes, unchanged) in log-time
   order with their original spacing divided by ``rate``;
5. record the estimates with their arrival time; latency = arrival of the estimate
   minus the moment the input wrench with the same stamp was published (both
   ``time.monotonic_ns`` in this process);
6. stop the node (SIGINT to its pid) and compare with the offline replay's estimates.

rclpy is imported only here, lazily.
"""

from __future__ import annotations

import os
import shlex
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.params import NODE_NAME
from flexmanip_estimator.replay.bag import INPUT_ROLES, BagReader, one_line, role_topics
from flexmanip_estimator.replay.metrics import compare, latency_stats
from flexmanip_estimator.replay.progress import Progress
from flexmanip_estimator.replay.types import ReplayData, ReplayError, Track

_ESTIMATE_TYPE = "geometry_msgs/msg/WrenchStamped"


def _stamp_of_cdr(data: bytes) -> int | None:
    """header.stamp (ns) of a little-endian CDR message that starts with a std_msgs/Header."""
    if len(data) >= 12 and data[0] == 0 and data[1] == 1:
        sec, nsec = struct.unpack_from("<iI", data, 4)
        return sec * 1_000_000_000 + nsec
    return None


def _node_command(params_path: str | Path, node_exe: str | None, tare_window_s: float) -> list[str]:
    base = shlex.split(node_exe) if node_exe else [sys.executable, "-m", "flexmanip_estimator.ros.node"]
    cmd = [*base, "--ros-args", "--params-file", str(params_path)]
    if tare_window_s > 0:
        cmd += ["-p", f"tare.window:={float(tare_window_s)!r}"]
    return cmd


def _tail(path: Path, n: int = 3) -> str:
    try:
        lines = [ln.strip() for ln in path.read_text(errors="replace").splitlines() if ln.strip()]
    except OSError:
        return ""
    return " | ".join(lines[-n:])


class _Recorder:
    """Collects the node's estimates (raw CDR + arrival time) in the executor thread."""

    def __init__(self) -> None:
        self.rx: list[tuple[int, bytes]] = []

    def __call__(self, data: bytes) -> None:
        t = time.monotonic_ns()
        self.rx.append((t, data))


def _qos_like(info_list: list[Any], qos_mod: Any, *, keep_all: bool = False) -> Any:
    """A QoSProfile compatible with the first endpoint in ``info_list`` (same reliability, durability)."""
    QoSProfile = qos_mod.QoSProfile
    if not info_list:
        return QoSProfile(depth=1000, reliability=qos_mod.ReliabilityPolicy.RELIABLE)
    q = info_list[0].qos_profile
    if keep_all:
        return QoSProfile(history=qos_mod.HistoryPolicy.KEEP_ALL, reliability=q.reliability,
                          durability=q.durability)
    depth = max(int(q.depth or 10), 10)
    return QoSProfile(history=qos_mod.HistoryPolicy.KEEP_LAST, depth=depth, reliability=q.reliability,
                      durability=q.durability)


def run_through_node(bag: str | Path, params_path: str | Path, params: Mapping[str, Any], offline: ReplayData, *,
                     rate: float = 1.0, node_exe: str | None = None, tare_window_s: float = 0.5,
                     until_s: float | None = None, measured_topic: str | None = None,
                     truth_topic: str | None = None, timeout_s: float = 20.0, progress: bool = False,
                     settle_s: float = 1.0) -> dict[str, Any]:
    """Run the bag through the live node; returns the ``through_node`` section of the report.

    Raises :class:`ReplayError` (one line) if the node does not start or is not discovered.
    """
    import rclpy
    import rclpy.qos as rq
    from diagnostic_msgs.msg import DiagnosticArray
    from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped, WrenchStamped
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.signals import SignalHandlerOptions
    from std_srvs.srv import Trigger

    topics = role_topics(params, measured_topic, truth_topic)
    est_topic = str(params["topics.estimate"])
    types = {"pose": PoseStamped, "twist": TwistStamped, "markers": PoseArray, "input_wrench": WrenchStamped}

    # --- preload the input messages (raw CDR) so that reading does not disturb the timing ---
    with BagReader(bag, topics) as reader:
        info = reader.info(INPUT_ROLES)
        stop_ns = None if until_s is None else info.start_ns + round(until_s * 1e9)
        msgs = list(reader.raw_messages(INPUT_ROLES, stop_ns=stop_ns))
    if not msgs:
        raise ReplayError(f"bag {bag}: no input messages to play")

    log_dir = Path(tempfile.mkdtemp(prefix="flexmanip_replay_node_"))
    log_path = log_dir / "node.log"
    cmd = _node_command(params_path, node_exe, tare_window_s)
    ctx = rclpy.Context()
    rclpy.init(context=ctx, signal_handler_options=SignalHandlerOptions.NO)
    proc: subprocess.Popen | None = None
    executor = None
    spin_thread = None
    node = None
    try:
        node = rclpy.create_node("flexmanip_replay_player", context=ctx,
                                 start_parameter_services=False, enable_rosout=False)
        with log_path.open("wb") as log:
            proc = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy(),
                                    start_new_session=True)
        deadline = time.monotonic() + timeout_s

        def check_alive(what: str) -> None:
            if proc is not None and proc.poll() is not None:
                raise ReplayError(f"the node exited with code {proc.returncode} while {what}: {_tail(log_path)}")
            if time.monotonic() > deadline:
                raise ReplayError(f"timed out after {timeout_s:g} s {what} (node log {log_path}: {_tail(log_path)})")

        # discovery of the node's endpoints
        while True:
            subs = {r: node.get_subscriptions_info_by_topic(topics[r]) for r in INPUT_ROLES}
            pubs = node.get_publishers_info_by_topic(est_topic)
            if all(subs.values()) and pubs:
                break
            check_alive("waiting for the node's subscriptions and estimate publisher")
            time.sleep(0.05)
        players = {r: node.create_publisher(types[r], topics[r], _qos_like(subs[r], rq)) for r in INPUT_ROLES}
        recorder = _Recorder()
        rec_sub = node.create_subscription(WrenchStamped, est_topic, recorder, _qos_like(pubs, rq, keep_all=True),
                                           raw=True)
        diags: list[tuple[int, Any]] = []
        node.create_subscription(DiagnosticArray, "/diagnostics",
                                 lambda m: diags.append((time.monotonic_ns(), m)), 10)
        executor = SingleThreadedExecutor(context=ctx)
        executor.add_node(node)
        spin_thread = threading.Thread(target=executor.spin, name="replay-recorder", daemon=True)
        spin_thread.start()
        sub_qos = {r: str(subs[r][0].qos_profile.reliability.name).lower() for r in INPUT_ROLES}
        while not all(p.get_subscription_count() > 0 for p in players.values()):
            check_alive("waiting for the player's publishers to match the node's subscriptions")
            time.sleep(0.05)
        while rec_sub.get_publisher_count() == 0:
            check_alive("waiting for the recorder to match the estimate publisher")
            time.sleep(0.05)
        # The publishers' subscription counts say our writers matched the node's readers; a best-effort
        # sample is only kept once the node's reader has matched the writer as well (seconds later,
        # once, under CI load). The node's /diagnostics shows the publishers its graph knows per input.
        t_ask = time.monotonic_ns()
        while True:
            known = [_inputs_known(m) for t, m in list(diags) if t > t_ask]
            if any(k is not False for k in known):
                if None in known:  # a node without the "publishers" key: the old fixed wait
                    time.sleep(0.3)
                break
            check_alive("waiting for the node's /diagnostics to list a publisher on each input")
            time.sleep(0.05)
        tare_answer = None
        if tare_window_s > 0:
            client = node.create_client(Trigger, f"/{NODE_NAME}/tare")
            while not client.service_is_ready():
                check_alive(f"waiting for the service /{NODE_NAME}/tare")
                time.sleep(0.05)
            fut = client.call_async(Trigger.Request())
            while not fut.done():
                check_alive("waiting for the ~/tare answer")
                time.sleep(0.01)
            res = fut.result()
            if res is None or not res.success:
                raise ReplayError(f"~/tare failed: {getattr(res, 'message', '')}")
            tare_answer = res.message

        # --- play ---
        published: dict[int, int] = {}  # wrench stamp -> monotonic ns at publish
        n_pub = dict.fromkeys(INPUT_ROLES, 0)
        log0 = msgs[0][1]
        bar = Progress((msgs[-1][1] - log0) * 1e-9, progress, label="through node")
        t_start = time.monotonic_ns() + 50_000_000
        pub_fns = {r: p.publish for r, p in players.items()}
        late_ns = []
        for k, (role, log_ns, data) in enumerate(msgs):
            target = t_start + int((log_ns - log0) / rate)
            now = time.monotonic_ns()
            if target > now:  # sleep, never busy-wait: a spinning thread would hold the GIL from the recorder
                time.sleep((target - now) * 1e-9)
            if role == "input_wrench":
                st = _stamp_of_cdr(data)
                t_pub = time.monotonic_ns()
                pub_fns[role](data)
                if st is not None:
                    published[st] = t_pub
                late_ns.append(t_pub - target)
            else:
                pub_fns[role](data)
            n_pub[role] += 1
            if k % 500 == 0:
                bar.update((log_ns - log0) * 1e-9)
                if proc.poll() is not None:
                    raise ReplayError(f"the node exited with code {proc.returncode} during the play: "
                                      f"{_tail(log_path)}")
        bar.close()
        play_wall_s = (time.monotonic_ns() - t_start) * 1e-9
        # --- wait for the last estimates ---
        want = offline.tracks[next(iter(offline.tracks))].count
        last_n, last_change = -1, time.monotonic()
        while time.monotonic() - last_change < settle_s and time.monotonic() - last_change < 10.0:
            n = len(recorder.rx)
            if n != last_n:
                last_n, last_change = n, time.monotonic()
            if n >= want:
                time.sleep(0.05)
                break
            time.sleep(0.02)
        # the node's own counts (received / rejected / tare) from its next /diagnostics
        t_end = time.monotonic_ns()
        wait_until = time.monotonic() + 2.5
        while time.monotonic() < wait_until and not any(t > t_end for t, _ in diags):
            time.sleep(0.05)
        node_diag = _diag_summary(diags[-1][1]) if diags else None
    finally:
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if spin_thread is not None:
            spin_thread.join(timeout=2.0)
        node_rc = _stop(proc)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown(context=ctx)

    rep = _node_report(offline, recorder.rx, published, n_pub, late_ns, rate=rate, cmd=cmd, node_rc=node_rc,
                       log_path=log_path, tare_answer=tare_answer, sub_qos=sub_qos, play_wall_s=play_wall_s,
                       until_s=until_s)
    rep["node_diagnostics"] = node_diag
    if rep["missing"] == 0 and rep["extra"] == 0 and rep["n_diff_over_1e-6"] == 0:
        shutil.rmtree(log_dir, ignore_errors=True)  # keep the node's log only when something is off
        rep["node_log"] = None
    return rep


def _inputs_known(arr: Any) -> bool | None:
    """Whether the node's DiagnosticArray lists ≥ 1 publisher on each of its inputs (None: no such key)."""
    counts = [kv.value for st in arr.status if st.name.startswith(NODE_NAME)
              for kv in st.values if kv.key == "publishers"]
    if not counts:
        return None
    return len(counts) == len(INPUT_ROLES) and all(c.isdigit() and int(c) > 0 for c in counts)


_DIAG_KEYS = ("received", "rejected", "estimates_published", "input_wrenches_dropped", "tare",
              "input_wrenches_dropped_for_it")


def _diag_summary(arr: Any) -> dict[str, dict[str, str]]:
    """The node's DiagnosticArray -> {status name: {key: value}} for the counting keys."""
    out: dict[str, dict[str, str]] = {}
    for st in arr.status:
        if not st.name.startswith(NODE_NAME):
            continue
        vals = {kv.key: kv.value for kv in st.values
                if kv.key in _DIAG_KEYS or kv.key.startswith(("dropped.", "rejected."))}
        vals["message"] = st.message
        out[st.name.split(": ", 1)[-1]] = vals
    return out


def _stop(proc: subprocess.Popen | None) -> int | None:
    """SIGINT the node we started (its pid only), then SIGTERM, then SIGKILL."""
    if proc is None:
        return None
    if proc.poll() is None:
        for sig, wait in ((signal.SIGINT, 5.0), (signal.SIGTERM, 3.0), (signal.SIGKILL, 3.0)):
            try:
                proc.send_signal(sig)
            except ProcessLookupError:
                break
            try:
                proc.wait(timeout=wait)
                break
            except subprocess.TimeoutExpired:
                continue
    return proc.returncode


def _node_report(offline: ReplayData, rx: list[tuple[int, bytes]], published: dict[int, int],
                 n_pub: dict[str, int], late_ns: list[int], *, rate: float, cmd: list[str], node_rc: int | None,
                 log_path: Path, tare_answer: str | None, sub_qos: dict[str, str], play_wall_s: float,
                 until_s: float | None) -> dict[str, Any]:
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_JAZZY)
    track = Track("node")
    arrival: list[int] = []
    for t_rx, data in rx:
        msg: Any = ts.deserialize_cdr(data, _ESTIMATE_TYPE)
        st = msg.header.stamp.sec * 1_000_000_000 + msg.header.stamp.nanosec
        f = msg.wrench.force
        track.stamps.append(st)
        track.lam.append(np.array([f.x, f.y, f.z]))
        track.q.append(np.nan)
        track.alpha.append(np.nan)
        arrival.append(t_rx)
    track.finish()
    arrival_a = np.asarray(arrival, dtype=np.int64)
    model = offline.tracks[next(iter(offline.tracks))]
    off_idx = {int(s): i for i, s in enumerate(model.stamps)}
    node_idx: dict[int, int] = {}
    duplicates = 0
    for i, s in enumerate(track.stamps):
        if int(s) in node_idx:
            duplicates += 1
        node_idx[int(s)] = i
    missing = sorted(set(off_idx) - set(node_idx))
    extra = sorted(set(node_idx) - set(off_idx))
    common = sorted(set(off_idx) & set(node_idx))
    if common:
        d = np.array([track.lam[node_idx[s]] - model.lam[off_idx[s]] for s in common])
        dmax = float(np.abs(d).max())
        n_diff = int(np.sum(np.abs(d).max(axis=1) > 1e-6))
    else:
        dmax, n_diff = float("nan"), 0
    lat = [(arrival_a[i] - published[int(s)]) * 1e-9 for i, s in enumerate(track.stamps) if int(s) in published]
    out: dict[str, Any] = {
        "command": " ".join(shlex.quote(c) for c in cmd),
        "rate": rate,
        "until_s": until_s,
        "node_exit_code": node_rc,
        "node_log": str(log_path),
        "input_qos": sub_qos,
        "tare_answer": tare_answer,
        "published": n_pub,
        "play_wall_seconds": play_wall_s,
        "publish_lateness_s": latency_stats(np.asarray(late_ns, dtype=float) * 1e-9),
        "estimates": track.count,
        "offline_estimates": model.count,
        "missing": len(missing),
        "missing_first_stamps_ns": missing[:10],
        "extra": len(extra),
        "duplicates": duplicates,
        "common": len(common),
        "max_abs_diff_vs_offline": dmax,
        "n_diff_over_1e-6": n_diff,
        "latency_s": latency_stats(np.asarray(lat)),
    }
    frm = offline.scored_from_ns
    if offline.measured is not None:
        c = compare(track.stamps, track.lam, offline.measured.stamps, offline.measured.values, from_ns=frm)
        out["matched"] = c["matched"]
        out["error"] = c["error"]
    if offline.truth is not None:
        c = compare(track.stamps, track.lam, offline.truth.stamps, offline.truth.values, from_ns=frm)
        out["error_truth"] = c["error"]
    return out


def format_through_node(rep: Mapping[str, Any]) -> str:
    """Human-readable summary of the through-node section."""
    lat = rep["latency_s"]
    lines = [
        f"through the node (rate {rep['rate']:g}, inputs QoS {', '.join(sorted(set(rep['input_qos'].values())))}): "
        f"{rep['estimates']} estimates vs {rep['offline_estimates']} offline; missing {rep['missing']}, "
        f"extra {rep['extra']}, differing > 1e-6 N {rep['n_diff_over_1e-6']} "
        f"(max |Δλ| {rep['max_abs_diff_vs_offline']:.3g} N)",
        f"  latency wrench published -> estimate received: p50 {1e3 * lat['p50']:.3f} ms, "
        f"p99 {1e3 * lat['p99']:.3f} ms, max {1e3 * lat['max']:.3f} ms (n {lat['n']})",
    ]
    diag = rep.get("node_diagnostics") or {}
    w = diag.get("input wrench", {})
    e = diag.get("estimator", {})
    if w or e:
        lines.append(f"  node's /diagnostics: input wrenches received {w.get('received', '?')} of "
                     f"{rep['published'].get('input_wrench', '?')} published; estimates published "
                     f"{e.get('estimates_published', '?')}; rejected by the estimator "
                     f"{e.get('input_wrenches_dropped', '?')}")
    for key, ref in (("error", "measured"), ("error_truth", "truth")):
        err = rep.get(key)
        if err:
            lines.append(f"  node vs {ref}: " + "  ".join(
                f"{ax} RMSE {err[ax]['rmse']:.4f} max {err[ax]['max_abs']:.4f} p99 {err[ax]['p99_abs']:.4f}"
                for ax in ("x", "y", "z", "norm")))
    return "\n".join(lines)


__all__ = ["format_through_node", "one_line", "run_through_node"]
