"""Start-up of the node: process start to subscriptions ready, warm and cold numba cache; RSS.

The node logs one INFO line, ``estimating <estimate topic> from <inputs> ...``, at the end of
``ContactForceEstimatorNode.__init__``, after its four subscriptions, publishers, timers and the
``~/tare`` service exist (ros/node.py): that line is "ready". Start-up = the line's own rcutils
timestamp (system clock) minus the system time just before ``Popen``: interpreter start, imports
(numba and the kernels: compiled, or loaded from the disk cache), parameters, the Estimator,
the ROS entities. ``VmRSS`` is read from ``/proc/<pid>/status`` right after the line, and the
process's CPU time so far (``cpu_s``, utime + stime; ``cpu_children_s``, that of the cold compile's helper
processes, kernel/coop.py): on a shared machine the wall time is the target, the CPU time says how much of
it was the node's own work.

- ``warm``: the kernels' disk cache as the bench left it (the core benchmark imported them before);
  ``repeats`` runs, the best and all of them reported;
- ``cold``: ``FLEXMANIP_NUMBA_CACHE`` = a new empty temporary directory (removed afterwards), so every
  kernel is compiled (one run: about a minute of CPU, shared with the helper processes the node starts);
- baselines in the same run: ``passthrough_node.py --mocap`` and ``--raw`` (their ``ready:`` line).

Every process runs on its own remapped topics in the bench's private ROS domain and is stopped with
SIGINT once measured. Run alone: ``python bench/bench_startup.py [--no-cold]`` (prints JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import common

BENCH = Path(__file__).resolve().parent
T_WARM_S = 3.0
T_COLD_S = 60.0
_STAMP = re.compile(r"\[(\d+\.\d+)\]")


def time_to_ready(cmd: list[str], marker: str, *, env: dict[str, str] | None = None,
                  timeout: float = 300.0) -> dict[str, Any]:
    """Start ``cmd``; seconds from just before Popen to the log line containing ``marker``; VmRSS then."""
    env = {**(env or os.environ), "RCUTILS_LOGGING_USE_STDOUT": "0", "RCUTILS_LOGGING_BUFFERED_STREAM": "0",
           "PYTHONUNBUFFERED": "1"}
    t0_wall, t0 = time.time(), time.monotonic()
    p = subprocess.Popen(cmd, cwd=common.ROOT, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                         text=True)
    out: dict[str, Any] = {"cmd": " ".join(cmd[1:])}
    tail: list[str] = []
    try:
        assert p.stderr is not None
        for line in p.stderr:
            tail = [*tail[-5:], line.rstrip()]
            if marker in line:
                t_read = time.monotonic() - t0
                m = _STAMP.search(line)
                out["seconds"] = float(m.group(1)) - t0_wall if m else t_read
                out["seconds_read"] = t_read
                out["rss_kib"] = common.vm_rss_kib(p.pid)
                try:  # CPU of the process until then: start-up's own cost, less sensitive to the machine's load
                    out["cpu_s"] = common.cpu_ticks(p.pid) / common.CLK_TCK
                    # a cold start's compile helpers (kernel/coop.py), waited for before the kernels are ready
                    out["cpu_children_s"] = common.children_cpu_ticks(p.pid) / common.CLK_TCK
                except OSError:
                    pass
                break
            if time.monotonic() - t0 > timeout:
                break
        if "seconds" not in out:
            out["error"] = f"no '{marker}' line (exit {p.poll()}): {tail[-1] if tail else '?'}"
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGINT)
        try:
            p.wait(timeout=10)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait()
        if p.stderr is not None:
            p.stderr.close()
    return out


def node_cmd(tag: str) -> list[str]:
    return [common.PY, "-m", "flexmanip_estimator.ros.node", "--ros-args", "--params-file", str(common.PARAMS_FILE),
            "-r", f"__node:=bench_startup_{tag}", *_topics(tag)]


def _topics(tag: str) -> list[str]:
    out: list[str] = []
    for k in ("body_pose", "body_twist", "markers", "input_wrench", "estimate"):
        out += ["-p", f"topics.{k}:=/bench/startup_{tag}/{k}"]
    return out


def run(*, repeats: int = 2, cold: bool = True) -> dict[str, Any]:
    """Warm (``repeats`` runs), cold (one run) start-up of the node; the pass-throughs' start-up for scale."""
    env = common.ros_env()
    res: dict[str, Any] = {"ready_line": "estimating", "target_warm_s": T_WARM_S, "target_cold_s": T_COLD_S}
    warm = [time_to_ready(node_cmd(f"warm{k}"), "estimating", env=env) for k in range(repeats)]
    res["warm_runs"] = warm
    ok = [r for r in warm if "seconds" in r]
    res["warm"] = min(ok, key=lambda r: r["seconds"]) if ok else warm[0]
    for name, flag in (("ptm_single", "--mocap"), ("ptr_single", "--raw")):
        res[name] = time_to_ready([common.PY, str(BENCH / "passthrough_node.py"), flag, "--ros-args",
                                   "-r", f"__node:=bench_startup_{name}", *_topics(name)], "ready:", env=env)
    if cold:
        cache = tempfile.mkdtemp(prefix="flexmanip_numba_cold_")
        try:
            res["cold"] = time_to_ready(node_cmd("cold"), "estimating", env={**env, "FLEXMANIP_NUMBA_CACHE": cache})
            res["cold"]["cache_dir"] = cache
        finally:
            shutil.rmtree(cache, ignore_errors=True)
    return res


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--no-cold", action="store_true")
    a = ap.parse_args(argv)
    print(json.dumps(run(repeats=a.repeats, cold=not a.no_cold), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
