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

import math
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
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.params import NODE_NAME
from flexmanip_estimator.replay.bag import INPUT_ROLES, REQUIRED_ROLES, BagReader, one_line, role_topics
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


class NodeProcess:
    """The node as a subprocess (context manager): started with its log in a temporary folder, watched, stopped.

    ``check(what)`` raises :class:`ReplayError` (one line, with the log's tail) once the node has
    exited or ``timeout_s`` has passed since the start; on exit the node (its pid only) is stopped.
    """

    def __init__(self, cmd: list[str], timeout_s: float) -> None:
        self.cmd = cmd
        self.timeout_s = timeout_s
        self.log_dir = Path(tempfile.mkdtemp(prefix="flexmanip_replay_node_"))
        self.log_path = self.log_dir / "node.log"
        self.proc: subprocess.Popen[bytes] | None = None
        self.returncode: int | None = None
        self._deadline = math.inf

    def __enter__(self) -> NodeProcess:
        with self.log_path.open("wb") as log:
            # its own process group (a terminal's Ctrl-C reaches the replay, which stops the node), not its own
            # session: with the kernel's autogroup scheduling (the Linux default) a new session is a new CPU group,
            # which made the node share a core half and half with niced work of the caller's session (make test's
            # computing half) instead of preceding it. Seen: the node 2.2 s behind, 1792 of 2737 estimates missing.
            self.proc = subprocess.Popen(self.cmd, stdout=log, stderr=subprocess.STDOUT, env=os.environ.copy(),
                                         process_group=0)
        self._deadline = time.monotonic() + self.timeout_s
        return self

    def __exit__(self, *exc: object) -> None:
        self.returncode = _stop(self.proc)

    def exited(self) -> bool:
        """True once the node process has ended."""
        return self.proc is not None and self.proc.poll() is not None

    def check(self, what: str) -> None:
        """ReplayError if the node has exited or the start-up time is over (``what``: what we were waiting for)."""
        if self.proc is not None and self.proc.poll() is not None:
            raise ReplayError(f"the node exited with code {self.proc.returncode} while {what}: {_tail(self.log_path)}")
        if time.monotonic() > self._deadline:
            raise ReplayError(f"timed out after {self.timeout_s:g} s {what} (node log {self.log_path}: "
                              f"{_tail(self.log_path)})")

    def wait(self, ready: Callable[[], bool], what: str, poll_s: float = 0.05) -> None:
        """Poll ``ready()`` until it is true, :meth:`check` between polls."""
        while not ready():
            self.check(what)
            time.sleep(poll_s)


class Recorder:
    """The node's estimates (raw CDR + arrival time) and its /diagnostics, collected in the executor thread."""

    def __init__(self, node: Any, est_topic: str, est_qos: Any) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from geometry_msgs.msg import WrenchStamped

        self.rx: list[tuple[int, bytes]] = []
        self.diags: list[tuple[int, Any]] = []
        self.sub = node.create_subscription(WrenchStamped, est_topic, self._on_estimate, est_qos, raw=True)
        node.create_subscription(DiagnosticArray, "/diagnostics", self._on_diag, 10)

    def _on_estimate(self, data: bytes) -> None:
        self.rx.append((time.monotonic_ns(), data))

    def _on_diag(self, msg: Any) -> None:
        self.diags.append((time.monotonic_ns(), msg))

    def settle(self, want: int, settle_s: float) -> None:
        """Wait until ``want`` estimates arrived, or none for ``settle_s`` (at most 10 s without progress)."""
        last_n, last_change = -1, time.monotonic()
        while time.monotonic() - last_change < settle_s and time.monotonic() - last_change < 10.0:
            n = len(self.rx)
            if n != last_n:
                last_n, last_change = n, time.monotonic()
            if n >= want:
                time.sleep(0.05)
                break
            time.sleep(0.02)

    def diagnostics_after(self, t_ns: int, timeout_s: float = 2.5) -> Any:
        """The node's last DiagnosticArray, waiting up to ``timeout_s`` for one received after ``t_ns``."""
        wait_until = time.monotonic() + timeout_s
        while time.monotonic() < wait_until and not any(t > t_ns for t, _ in self.diags):
            time.sleep(0.05)
        return self.diags[-1][1] if self.diags else None


# s without a new estimate before the node is taken to be done, while estimates are still missing. Longer than
# Fast DDS's reliable heartbeat period (3 s, WriterTimes::heartbeat_period): a burst of samples dropped between
# the processes (a loaded machine) is re-sent only after the writer's next heartbeat when nothing follows it.
# A CI run beside other work saw the node receive nothing for 1.8 s, and 1792 of 2737 estimates were then
# counted missing after the old 1 s. A run where every estimate arrives does not wait for it.
SETTLE_S = 4.0


class Player:
    """An rclpy node in its own context: publishers that copy the node's input QoS, the tare client, the play."""

    def __init__(self, topics: Mapping[str, str], est_topic: str) -> None:
        import rclpy
        from rclpy.signals import SignalHandlerOptions

        self._rclpy = rclpy
        self.topics = topics
        self.est_topic = est_topic
        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("flexmanip_replay_player", context=self.ctx,
                                      start_parameter_services=False, enable_rosout=False)
        self.executor: Any = None
        self._spin: threading.Thread | None = None
        self.recorder: Recorder | None = None
        self.sub_qos: dict[str, str] = {}
        self._pubs: dict[str, Any] = {}

    def connect(self, proc: NodeProcess) -> Recorder:
        """Discover the node's endpoints, match publishers and the recorder to them, spin the recorder."""
        import rclpy.qos as rq
        from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped, WrenchStamped
        from rclpy.executors import SingleThreadedExecutor

        node, topics = self.node, self.topics
        types = {"pose": PoseStamped, "twist": TwistStamped, "markers": PoseArray, "input_wrench": WrenchStamped}
        found: dict[str, Any] = {}

        def discovered() -> bool:
            found.update({r: node.get_subscriptions_info_by_topic(topics[r]) for r in INPUT_ROLES})
            found["estimate"] = node.get_publishers_info_by_topic(self.est_topic)
            return all(found.values())

        proc.wait(discovered, "waiting for the node's subscriptions and estimate publisher")
        self._pubs = {r: node.create_publisher(types[r], topics[r], _qos_like(found[r], rq)) for r in INPUT_ROLES}
        rec = self.recorder = Recorder(node, self.est_topic, _qos_like(found["estimate"], rq, keep_all=True))
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(node)
        self._spin = threading.Thread(target=self.executor.spin, name="replay-recorder", daemon=True)
        self._spin.start()
        self.sub_qos = {r: str(found[r][0].qos_profile.reliability.name).lower() for r in INPUT_ROLES}
        proc.wait(lambda: all(p.get_subscription_count() > 0 for p in self._pubs.values()),
                  "waiting for the player's publishers to match the node's subscriptions")
        proc.wait(lambda: rec.sub.get_publisher_count() > 0, "waiting for the recorder to match the estimate publisher")
        # The publishers' subscription counts say our writers matched the node's readers; a best-effort
        # sample is only kept once the node's reader has matched the writer as well (seconds later,
        # once, under CI load). The node's /diagnostics shows the publishers its graph knows per input.
        t_ask = time.monotonic_ns()
        known: list[bool | None] = []

        def listed() -> bool:
            known[:] = [_inputs_known(m) for t, m in list(rec.diags) if t > t_ask]
            return any(k is not False for k in known)

        proc.wait(listed, "waiting for the node's /diagnostics to list a publisher on each input")
        if None in known:  # a node without the "publishers" key: the old fixed wait
            time.sleep(0.3)
        return rec

    def tare(self, proc: NodeProcess) -> str:
        """Call the node's ``~/tare``; its answer (ReplayError if it refuses)."""
        from std_srvs.srv import Trigger

        client = self.node.create_client(Trigger, f"/{NODE_NAME}/tare")
        proc.wait(client.service_is_ready, f"waiting for the service /{NODE_NAME}/tare")
        fut = client.call_async(Trigger.Request())
        proc.wait(fut.done, "waiting for the ~/tare answer", poll_s=0.01)
        res = fut.result()
        if res is None or not res.success:
            raise ReplayError(f"~/tare failed: {getattr(res, 'message', '')}")
        return str(res.message)

    def play(self, msgs: list[tuple[str, int, bytes]], rate: float, proc: NodeProcess,
             progress: bool) -> tuple[dict[int, int], dict[str, int], list[int], float]:
        """Publish ``msgs`` (role, log ns, CDR) with their log spacing / ``rate``.

        Returns (wrench stamp -> monotonic ns at publish, messages per role, publish lateness ns, wall s).
        """
        published: dict[int, int] = {}
        n_pub = dict.fromkeys(INPUT_ROLES, 0)
        log0 = msgs[0][1]
        bar = Progress((msgs[-1][1] - log0) * 1e-9, progress, label="through node")
        t_start = time.monotonic_ns() + 50_000_000
        pub_fns = {r: p.publish for r, p in self._pubs.items()}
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
                if proc.exited():
                    proc.check("during the play")
        bar.close()
        return published, n_pub, late_ns, (time.monotonic_ns() - t_start) * 1e-9

    def close(self) -> None:
        """Stop the recorder's executor and leave the context."""
        if self.executor is not None:
            self.executor.shutdown(timeout_sec=1.0)
        if self._spin is not None:
            self._spin.join(timeout=2.0)
        self.node.destroy_node()
        self._rclpy.try_shutdown(context=self.ctx)


def run_through_node(bag: str | Path, params_path: str | Path, params: Mapping[str, Any], offline: ReplayData, *,
                     rate: float = 1.0, node_exe: str | None = None, tare_window_s: float = 0.5,
                     until_s: float | None = None, measured_topic: str | None = None,
                     truth_topic: str | None = None, timeout_s: float = 20.0, progress: bool = False,
                     settle_s: float = SETTLE_S) -> dict[str, Any]:
    """Run the bag through the live node; returns the ``through_node`` section of the report.

    Raises :class:`ReplayError` (one line) if the node does not start or is not discovered.
    """
    topics = role_topics(params, measured_topic, truth_topic)
    # preload the input messages (raw CDR) so that reading does not disturb the timing
    with BagReader(bag, topics) as reader:
        info = reader.info(REQUIRED_ROLES)
        stop_ns = None if until_s is None else info.start_ns + round(until_s * 1e9)
        msgs = list(reader.raw_messages(tuple(r for r in INPUT_ROLES if r in info.topics), stop_ns=stop_ns))
    if not msgs:
        raise ReplayError(f"bag {bag}: no input messages to play")
    world_copy = _world_axes_copy(params_path) if params.get("output_frame", "world") != "world" else None
    cmd = _node_command(world_copy or params_path, node_exe, tare_window_s)
    player = Player(topics, str(params["topics.estimate"]))
    try:
        with NodeProcess(cmd, timeout_s) as proc:
            rec = player.connect(proc)
            tare_answer = player.tare(proc) if tare_window_s > 0 else None
            published, n_pub, late_ns, play_wall_s = player.play(msgs, rate, proc, progress)
            rec.settle(offline.tracks[next(iter(offline.tracks))].count, settle_s)
            # the node's own counts (received / rejected / tare) from its next /diagnostics
            last = rec.diagnostics_after(time.monotonic_ns())
            node_diag = _diag_summary(last) if last is not None else None
    finally:
        player.close()
        if world_copy is not None:
            world_copy.unlink(missing_ok=True)
    rep = _node_report(offline, rec.rx, published, n_pub, late_ns, rate=rate, cmd=cmd, node_rc=proc.returncode,
                       log_path=proc.log_path, tare_answer=tare_answer, sub_qos=player.sub_qos,
                       play_wall_s=play_wall_s, until_s=until_s)
    rep["node_diagnostics"] = node_diag
    if rep["missing"] == 0 and rep["extra"] == 0 and rep["n_diff_over_1e-6"] == 0:
        shutil.rmtree(proc.log_dir, ignore_errors=True)  # keep the node's log only when something is off
        rep["node_log"] = None
    return rep


def _world_axes_copy(params_path: str | Path) -> Path:
    """A temporary copy of the params file with ``output_frame: world``: the report compares λ in world axes."""
    import yaml

    from flexmanip_estimator.params import params_section

    doc = yaml.safe_load(Path(params_path).read_text(encoding="utf-8"))
    section = params_section(doc)
    if section is None:
        raise ReplayError(f"{params_path}: no ros__parameters section")
    section["output_frame"] = "world"
    fd, name = tempfile.mkstemp(prefix="flexmanip_world_axes_", suffix=".yaml")
    with os.fdopen(fd, "w", encoding="utf-8") as f:
        yaml.safe_dump(doc, f)
    return Path(name)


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
