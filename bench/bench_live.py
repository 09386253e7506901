"""Live benchmark: the node vs the pass-through floor, fed at 1-10 kHz by a separate process.

Starts every target node as its own process (all alive at once, each on its own remapped
topics, idle while another one is measured), then ``live_publisher.py``, which runs a rate
ladder and interleaves the targets at each rate so that they see the same machine load.
Targets:

- ``node``        the real node (``python -m flexmanip_estimator.ros.node``, its own executor)
- ``pt_single``   ``passthrough_node.py --executor single``
- ``pt_events``   ``passthrough_node.py --executor events``
- ``ptm_single``, ``ptm_events``  the same plus the three mocap subscriptions with no-op callbacks
                  (``--mocap``): the rclpy cost of the node's four inputs without any of its work
- ``ptr_single``  ``passthrough_node.py --raw``: the node's own I/O (raw takes, drain, CDR reading,
                  pre-serialized publish, poll timer) without the Estimator

After the ladder, the 1 kHz segments of ``node``, ``ptm_single`` and ``ptr_single`` run again with one
CPU-bound process (``python3 -c 'while True: pass'``) that the load process starts and kills afterwards
(segments with ``"load": "busy1"``). At the end, each target's VmRSS (``/proc/<pid>/status``).

Run alone: ``python bench/bench_live.py [--quick]`` (prints the segments, writes out/bench_live.json).
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import common

BENCH = Path(__file__).resolve().parent
TOPIC_KEYS = ("body_pose", "body_twist", "markers", "input_wrench", "estimate")
DEFAULT_TOPICS = {
    "body_pose": "/flexmanip/body/pose",
    "body_twist": "/flexmanip/body/twist",
    "markers": "/flexmanip/arm/markers",
    "input_wrench": "/flexmanip/input_wrench",
    "estimate": "/flexmanip/contact_wrench/estimate",
}
STANDARD_RATES = (1000.0, 2000.0, 5000.0)
# 250 Hz steps (issue 15: fine enough to tell a 0.8x loss-free rate), then coarse above 6 kHz
LADDER = (*(500.0 + 250.0 * k for k in range(23)), 8000.0, 10000.0)
# targets that climb the ladder; the others run the standard rates only (the EventsExecutor variants are
# there to show why the node does not use it, not as a floor)
SWEEP_TARGETS = ("node", "pt_single", "ptm_single")
# targets measured again at 1 kHz with one CPU-bound process beside them (issue 19)
LOADED_TARGETS = ("node", "ptm_single", "ptr_single")


def _topics(prefix: str | None) -> dict[str, str]:
    if prefix is None:
        return dict(DEFAULT_TOPICS)
    return {k: f"/bench/{prefix}/{k}" for k in TOPIC_KEYS}


def _topic_args(topics: dict[str, str]) -> list[str]:
    args: list[str] = []
    for k in TOPIC_KEYS:
        args += ["-p", f"topics.{k}:={topics[k]}"]
    return args


def node_available() -> str | None:
    """None if the real node can be started, else why not."""
    try:
        import flexmanip_estimator.estimation.estimator
        import flexmanip_estimator.ros.node  # noqa: F401
    except Exception as exc:
        return f"cannot import the node or the Estimator: {exc!r}"
    if not common.PARAMS_FILE.exists():
        return f"{common.PARAMS_FILE} missing"
    return None


def node_executor_name() -> str:
    """The node's default executor (parameter ``executor`` of the table)."""
    from flexmanip_estimator.params import SPECS

    return str(SPECS["executor"].default)


def target_commands(include_node: bool) -> dict[str, dict[str, Any]]:
    """Command line, topics and readiness rule of each target."""
    py = common.PY
    params = ["--params-file", str(common.PARAMS_FILE)]
    out: dict[str, dict[str, Any]] = {}
    if include_node:
        t = _topics(None)
        out["node"] = {"cmd": [py, "-m", "flexmanip_estimator.ros.node", "--ros-args", *params],
                       "topics": t, "wait_mocap": True}
    for pre, extra in (("pt", []), ("ptm", ["--mocap"])):
        for ex in ("single", "events"):
            name = f"{pre}_{ex}"
            t = _topics(name)
            out[name] = {"cmd": [py, str(BENCH / "passthrough_node.py"), "--executor", ex, *extra, "--ros-args",
                                 "-r", f"__node:=bench_{name}", *_topic_args(t)],
                         "topics": t, "wait_mocap": bool(extra)}
    t = _topics("ptr_single")
    out["ptr_single"] = {"cmd": [py, str(BENCH / "passthrough_node.py"), "--executor", "single", "--raw", "--ros-args",
                                 "-r", "__node:=bench_ptr_single", *_topic_args(t)],
                         "topics": t, "wait_mocap": True}
    return out


def _nice(nice: int) -> list[str]:
    """Command prefix that runs a child at niceness ``nice`` (nice(1) execs: the pid is the program's)."""
    return ["nice", "-n", str(nice)] if nice else []


def _stop(procs: dict[str, subprocess.Popen]) -> None:
    for p in procs.values():
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
    t_end = time.monotonic() + 5.0
    for p in procs.values():
        try:
            p.wait(timeout=max(0.1, t_end - time.monotonic()))
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()


def run(*, quick: bool = False, include_node: bool | None = None, log_dir: Path | None = None,
        repeats: int = 2, nice: int = 0, extra_args: list[str] | None = None,
        only: list[str] | None = None) -> dict[str, Any]:
    """Run the live benchmark; return {'segments': [...], 'targets': {...}, 'notes': [...]}."""
    env = common.ros_env()
    notes: list[str] = []
    if include_node is None:
        why = node_available()
        include_node = why is None
        if why:
            notes.append(f"real node not measured: {why}")
    log_dir = log_dir or (common.ROOT / "out" / "bench_logs")
    log_dir.mkdir(parents=True, exist_ok=True)
    specs = target_commands(include_node)
    if only:
        specs = {n: s for n, s in specs.items() if n in only}
    for spec in specs.values():  # e.g. ["-p", "qos.depth:=100"]: same ROS args for every target
        spec["cmd"] += extra_args or []
    procs: dict[str, subprocess.Popen] = {}
    logs = {}
    try:
        for name, spec in specs.items():
            logs[name] = open(log_dir / f"{name}.log", "w")
            procs[name] = subprocess.Popen([*_nice(nice), *spec["cmd"]], cwd=common.ROOT, env=env, stdout=logs[name],
                                           stderr=subprocess.STDOUT)
        seg = {"lead": 0.15, "warm": 0.25, "window": 1.0 if quick else 1.5,
               "sweep_window": 0.6 if quick else 1.5, "drain": 0.3}
        plan = {
            "targets": {n: {"pid": procs[n].pid, "topics": s["topics"], "wait_mocap": s["wait_mocap"]}
                        for n, s in specs.items()},
            "standard_rates": list(STANDARD_RATES),
            "ladder": list(LADDER),
            "sweep_targets": [n for n in specs if n in SWEEP_TARGETS],
            "segment": seg,
            "mocap_rate": 240.0,
            "stop_after_fails": 2,
            "standard_repeats": 1 if quick else repeats,
            "ready_timeout": 40.0,
            "budget_s": 60.0 if quick else 150.0,
            "loaded_targets": [n for n in LOADED_TARGETS if n in specs],
            "loaded_rate": 1000.0,
            "loaded_repeats": 1 if quick else repeats,
        }
        with tempfile.TemporaryDirectory() as tmp:
            plan_path, out_path = Path(tmp) / "plan.json", Path(tmp) / "out.json"
            plan_path.write_text(json.dumps(plan))
            t0 = time.monotonic()
            rc = subprocess.run([*_nice(nice), common.PY, str(BENCH / "live_publisher.py"), "--plan", str(plan_path),
                                 "--out", str(out_path)], cwd=common.ROOT, env=env, timeout=420, check=False,
                                )
            if rc.returncode != 0 or not out_path.exists():
                raise RuntimeError(f"live_publisher.py failed (exit {rc.returncode})")
            result = json.loads(out_path.read_text())
            result["seconds"] = time.monotonic() - t0
        result["rss_kib"] = {name: common.vm_rss_kib(p.pid) for name, p in procs.items()}
        for name, p in procs.items():
            if p.poll() is not None:
                logs[name].flush()
                tail = [ln for ln in (log_dir / f"{name}.log").read_text(errors="replace").splitlines() if ln.strip()]
                notes.append(f"target {name} exited early with {p.returncode}: {tail[-1] if tail else '?'} "
                             f"(see {log_dir / (name + '.log')})")
    finally:
        _stop(procs)
        for f in logs.values():
            f.close()
    for n in result.get("not_ready", []):
        notes.append(f"target {n} never matched its topics; see {log_dir / (n + '.log')}")
    result["targets"] = {n: {"cmd": " ".join(s["cmd"][1:])} for n, s in specs.items()}
    result["node_executor"] = node_executor_name() if include_node else None
    result["notes"] = notes
    result["nice"] = nice
    result["expected_force_z"] = common.rest_scene().expected_lam_z
    return result


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-node", action="store_true", help="pass-through targets only")
    ap.add_argument("--nice", type=int, default=0, help="niceness increment of every process (e.g. -10)")
    ap.add_argument("--only", default="", help="comma-separated targets, e.g. node,pt_single")
    ap.add_argument("--ros-arg", action="append", default=[], help="extra ROS argument for every target, e.g. "
                    "--ros-arg=-p --ros-arg=qos.depth:=100")
    ap.add_argument("--out", default=str(common.ROOT / "out" / "bench_live.json"))
    args = ap.parse_args()
    res = run(quick=args.quick, include_node=False if args.no_node else None, nice=args.nice,
              extra_args=args.ros_arg, only=[t for t in args.only.split(",") if t] or None)
    out = Path(args.out)
    out.parent.mkdir(exist_ok=True)
    out.write_text(json.dumps(res, indent=1))
    print(json.dumps(res["notes"]), file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
