"""Load generator for the live benchmarks: publishes, receives and measures (one process).

Publishes, for one target node at a time, the consistent data of a body hanging at rest:
pose, twist and markers at the mocap rate and the input wrench at the F/T rate, every
header stamp = now (system clock = ROS time). It subscribes to the target's estimate
topic and matches each estimate to its wrench by header stamp, so latency is
wrench-published -> estimate-received on one clock. The CPU of the target process is
read from /proc/<pid>/stat at the edges of each measured window.

The schedule is timer-free: an absolute deadline per message, slept to ~200 µs before
it (never more than 1 ms at a time) and busy-waited for the rest. Messages are
pre-serialized once and only their stamps are patched, so the publisher costs ~10 µs
per message. There is no executor and no second thread: while waiting, the loop takes
the estimates off a raw subscription (reliable, keep last 1000), and the receive time
is the middleware's ``received_timestamp`` of each sample (system clock, stamped by
Fast DDS when the sample arrived), so the harness's own Python latency does not enter
the numbers. (An executor thread would compete with the publishing loop for the GIL,
and rclpy.experimental.EventsExecutor.spin() never dispatches in these wheels, see
passthrough_node.EventsLoop.)

Sweep rule: a sweep rate that misses anything is run once more at once; the rate counts
as "misses nothing" when one of the two runs missed nothing (a capacity, robust to one
burst of load from other processes). A target leaves the sweep after two failing rates in
a row. Standard rates (1/2/5 kHz) run ``standard_repeats`` times for every target.

Loaded phase (issue 19): after the ladder, the plan's ``loaded_targets`` run ``loaded_repeats`` times
at ``loaded_rate`` (interleaved, order alternating) while one CPU-bound process started here
(``python3 -c 'while True: pass'``) runs; it is killed right after. Those segments carry
``"load": "busy1"`` and are neither standard nor sweep segments.

Run by ``bench_live.py`` with a JSON plan; writes a JSON result. Not meant to be run by hand,
but it can be: ``python bench/live_publisher.py --plan plan.json --out result.json``.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import struct
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import common
import rclpy
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped, WrenchStamped
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import serialize_message

_STAMP = struct.Struct("<iI")
_perf = time.perf_counter_ns
_wall = time.time_ns


class Target:
    """Publishers and the estimate subscription of one node under test."""

    def __init__(self, node: Node, name: str, spec: dict[str, Any], payloads: dict[str, bytearray]) -> None:
        self.name = name
        self.pid: int = spec["pid"]
        self.wait_mocap = bool(spec.get("wait_mocap", True))
        t = spec["topics"]
        sd = qos_profile_sensor_data
        self.pub_wrench = node.create_publisher(WrenchStamped, t["input_wrench"], sd)
        self.pub_pose = node.create_publisher(PoseStamped, t["body_pose"], sd)
        self.pub_twist = node.create_publisher(TwistStamped, t["body_twist"], sd)
        self.pub_markers = node.create_publisher(PoseArray, t["markers"], sd)
        self.payloads = payloads
        self.recv_stamps: list[int] = []
        self.recv_times: list[int] = []
        self.fz_sum = 0.0
        qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
        self.sub = node.create_subscription(WrenchStamped, t["estimate"], lambda _: None, qos, raw=True)
        self._take = self.sub.handle.take_message

    def poll(self) -> None:
        """Take every estimate waiting in the reader; record its stamp and its DDS receive time."""
        take = self._take
        while True:
            r = take(WrenchStamped, True)
            if r is None:
                return
            data, info = r
            sec, nsec = _STAMP.unpack_from(data, 4)
            self.recv_stamps.append(sec * 1_000_000_000 + nsec)
            self.recv_times.append(info.get("received_timestamp") or _wall())
            self.fz_sum += _force_z(data)

    def ready(self) -> bool:
        subs = [self.pub_wrench] + ([self.pub_pose, self.pub_twist, self.pub_markers] if self.wait_mocap else [])
        return all(p.get_subscription_count() > 0 for p in subs) and self.sub.get_publisher_count() > 0


_U32 = struct.Struct("<I")
_F64 = struct.Struct("<d")


def _force_z(data: bytes) -> float:
    """wrench.force.z of a CDR WrenchStamped: after the frame_id string, 8-aligned from the CDR origin (byte 4)."""
    end = 16 + _U32.unpack_from(data, 12)[0]
    return _F64.unpack_from(data, 4 + ((end - 4 + 7) & ~7) + 16)[0]


def _payloads(scene: common.RestScene) -> dict[str, bytearray]:
    pose = PoseStamped()
    pose.header.frame_id = "world"
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = scene.position
    o = pose.pose.orientation
    o.x, o.y, o.z, o.w = scene.quat
    twist = TwistStamped()
    twist.header.frame_id = "body"
    markers = PoseArray()
    markers.header.frame_id = "world"
    for m in scene.markers:
        p = Pose()
        p.position.x, p.position.y, p.position.z = m
        markers.poses.append(p)
    wrench = WrenchStamped()
    wrench.header.frame_id = "handle_ft"
    f, tq = wrench.wrench.force, wrench.wrench.torque
    f.x, f.y, f.z = scene.force
    tq.x, tq.y, tq.z = scene.torque
    return {k: bytearray(serialize_message(m)) for k, m in
            (("pose", pose), ("twist", twist), ("markers", markers), ("wrench", wrench))}


def _stamp(buf: bytearray, t_ns: int) -> bytes:
    _STAMP.pack_into(buf, 4, t_ns // 1_000_000_000, t_ns % 1_000_000_000)
    return bytes(buf)


def _wait_until(deadline: int, poll: Any) -> None:
    while True:
        poll()
        rem = deadline - _perf()
        if rem <= 0:
            return
        if rem > 300_000:
            time.sleep(min(rem - 200_000, 1_000_000) * 1e-9)


def run_segment(tg: Target, rate: float, *, window: float, warm: float, lead: float, drain: float,
                mocap_rate: float) -> dict[str, Any]:
    """Publish to one target for lead + warm + window seconds, then drain; return the measurements."""
    period_w = 1e9 / rate
    period_m = 1e9 / mocap_rate
    pl = tg.payloads
    pw, pp, pt, pm = tg.pub_wrench.publish, tg.pub_pose.publish, tg.pub_twist.publish, tg.pub_markers.publish
    tg.poll()
    tg.recv_stamps, tg.recv_times, tg.fz_sum = [], [], 0.0
    poll = tg.poll
    t0 = _perf() + 2_000_000
    k_w = 0
    k_m = 0
    w_start = t0 + int(lead * 1e9)
    ws = w_start + int(warm * 1e9)             # measured window [ws, we) in scheduled time
    we = ws + int(window * 1e9)
    sent_stamps: list[int] = []
    lags: list[int] = []
    cpu0 = cpu1 = None
    self_cpu0 = self_cpu1 = 0
    wall0 = wall1 = 0
    n_pub_window = 0
    while True:
        due_w = w_start + int(k_w * period_w)
        due_m = t0 + int(k_m * period_m)
        if due_w <= due_m:
            if due_w >= we:
                break
            _wait_until(due_w, poll)
            if cpu0 is None and due_w >= ws:
                cpu0, self_cpu0, wall0 = common.cpu_ticks(tg.pid), common.cpu_ticks(os.getpid()), _perf()
            now = _wall()
            pw(_stamp(pl["wrench"], now))
            if due_w >= ws:
                sent_stamps.append(now)
                lags.append(_perf() - due_w)
                n_pub_window += 1
            k_w += 1
        else:
            _wait_until(due_m, poll)
            now = _wall()
            pp(_stamp(pl["pose"], now))
            pt(_stamp(pl["twist"], now))
            pm(_stamp(pl["markers"], now))
            k_m += 1
    wall1 = _perf()
    cpu1, self_cpu1 = common.cpu_ticks(tg.pid), common.cpu_ticks(os.getpid())
    t_drain = _perf() + int(drain * 1e9)
    while _perf() < t_drain:
        poll()
        time.sleep(0.001)
    poll()
    recv = dict(zip(tg.recv_stamps, tg.recv_times, strict=False))
    sent = set(sent_stamps)
    lat = [recv[s] - s for s in sent_stamps if s in recv]
    elapsed = (wall1 - wall0) * 1e-9 if wall0 else float("nan")
    ticks = common.CLK_TCK * elapsed
    return {
        "target": tg.name, "rate": rate, "window_s": elapsed,
        "published": n_pub_window,
        "publisher_rate": n_pub_window / elapsed if elapsed else float("nan"),
        "publisher_lag_us": common.stats_us(lags),
        "estimates": len(lat), "missing": n_pub_window - len(lat),
        "estimate_rate": len(lat) / elapsed if elapsed else float("nan"),
        "unmatched_received": sum(1 for s in tg.recv_stamps if s not in sent),
        "mean_force_z": tg.fz_sum / len(tg.recv_stamps) if tg.recv_stamps else float("nan"),
        "latency_us": common.stats_us(lat),
        "node_cpu_pct": 100.0 * (cpu1 - cpu0) / ticks if cpu0 is not None else float("nan"),
        "publisher_cpu_pct": 100.0 * (self_cpu1 - self_cpu0) / ticks if cpu0 is not None else float("nan"),
    }


def _log(r: dict[str, Any]) -> None:
    print(f"  {r['target']:>11s} {r['rate']:6.0f} Hz: published {r['publisher_rate']:6.0f}/s, "
          f"missing {r['missing']:5d}, p50 {r['latency_us']['p50']:6.0f} µs, "
          f"p99 {r['latency_us']['p99']:6.0f} µs, cpu {r['node_cpu_pct']:5.1f} %", file=sys.stderr, flush=True)


def main(argv: list[str] | None = None) -> int:
    """Run the plan: wait for every target, then the rate ladder, interleaving targets at each rate."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--plan", required=True)
    ap.add_argument("--out", required=True)
    args = ap.parse_args(argv)
    plan = json.loads(Path(args.plan).read_text())
    common.ros_env()
    rclpy.init()
    node = rclpy.create_node("bench_load")
    payloads = _payloads(common.rest_scene())
    targets = {name: Target(node, name, spec, {k: bytearray(v) for k, v in payloads.items()})
               for name, spec in plan["targets"].items()}
    out: dict[str, Any] = {"segments": [], "not_ready": []}
    deadline = time.monotonic() + plan.get("ready_timeout", 30.0)
    pending = set(targets)
    while pending and time.monotonic() < deadline:
        pending = {n for n in pending if not targets[n].ready()}
        time.sleep(0.05)
    out["not_ready"] = sorted(pending)
    active = [n for n in plan["targets"] if n not in pending]
    seg = plan["segment"]
    standard = set(plan["standard_rates"])
    fails = dict.fromkeys(active, 0)
    sweep = set(plan.get("sweep_targets", active))
    stopped: set[str] = {n for n in active if n not in sweep}  # standard rates only
    k = 0
    t_budget = time.monotonic() + plan.get("budget_s", 1e9)
    for rate in plan["ladder"]:
        if time.monotonic() > t_budget:  # out of time: only the standard rates from here on
            stopped.update(active)
        reps = plan.get("standard_repeats", 1) if rate in standard else 1
        for rep in range(reps):
            order = active if k % 2 == 0 else active[::-1]
            k += 1
            for name in order:
                if name in stopped and rate not in standard:
                    continue
                window = seg["window"] if rate in standard else seg["sweep_window"]
                r = run_segment(targets[name], rate, window=window, warm=seg["warm"], lead=seg["lead"],
                                drain=seg["drain"], mocap_rate=plan["mocap_rate"])
                r["standard"] = rate in standard
                r["rep"] = rep
                out["segments"].append(r)
                _log(r)
                if r["missing"] > 0 and rate not in standard:  # retry once (see the sweep rule)
                    r2 = run_segment(targets[name], rate, window=window, warm=seg["warm"], lead=seg["lead"],
                                     drain=seg["drain"], mocap_rate=plan["mocap_rate"])
                    r2["standard"], r2["rep"] = False, 1
                    out["segments"].append(r2)
                    _log(r2)
                    if r2["missing"] == 0:
                        r = r2
                if name not in stopped:
                    fails[name] = fails[name] + 1 if r["missing"] > 0 else 0
                    if fails[name] >= plan.get("stop_after_fails", 2):
                        stopped.add(name)
        if len(stopped) == len(active) and not any(s > rate for s in standard):
            break
    loaded = [n for n in plan.get("loaded_targets", []) if n in active]
    if loaded:
        busy = subprocess.Popen([shutil.which("python3") or sys.executable, "-c", "while True: pass"])
        try:
            time.sleep(0.5)  # let the scheduler see it
            for rep in range(plan.get("loaded_repeats", 1)):
                for name in loaded if rep % 2 == 0 else loaded[::-1]:
                    r = run_segment(targets[name], plan["loaded_rate"], window=seg["window"], warm=seg["warm"],
                                    lead=seg["lead"], drain=seg["drain"], mocap_rate=plan["mocap_rate"])
                    r["standard"], r["rep"], r["load"] = False, rep, "busy1"
                    out["segments"].append(r)
                    print("  (one busy process)", end="", file=sys.stderr)
                    _log(r)
        finally:
            busy.kill()
            busy.wait()
    Path(args.out).write_text(json.dumps(out, indent=1))
    node.destroy_node()
    rclpy.try_shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
