"""Offline replay throughput vs the rosbags read-only floor, same bag, same run.

- ``read_only``: rosbags AnyReader reads and deserializes the messages the replay reads
  (pose, twist, markers, input wrench, measured, truth) and does nothing else.
- ``replay``: ``flexmanip_estimator.replay.core.run_replay`` (the function behind
  ``flexmanip-replay``), model estimator only (``baseline=False``), and with the naive
  baseline as the CLI runs it, for information.
- ``whole_command``: the whole command as a user runs it, a subprocess
  ``python -m flexmanip_estimator.replay.cli BAG --params P --no-baseline --quiet --no-progress``
  (start-up, imports, Estimator construction, replay, report), vs rosbags AnyReader reading and
  deserializing every message of the same bag (all topics); both as input wrenches per second,
  ``ratio`` = command rate / read rate (target >= 0.3). Beside it ``kernel_start_s``: a fresh interpreter
  that only imports numba and loads the estimator's kernels from the warm cache (what any replay command
  pays before its first message), and ``ceiling_ratio`` = read / (kernel_start + read), the ratio a command
  that did nothing but that and rosbags' read would reach (information).
- ``demo``: ``make demo``'s replay, the command of the Makefile's ``demo`` recipe (read from the
  Makefile: its bag and params, the naive baseline on, ``--json`` and ``--plot``, the outputs
  redirected to a temp dir), vs rosbags reading every message of that bag (target >= 0.2).
- ``multi_bag``: the whole command over 4 bags (the bundled three plus a copy of ``gentle`` in a
  temp dir), ``--jobs 1`` vs ``--jobs 2``, each with ``--json``: wall times, ``speedup`` (target
  >= 1.6 on 2 cores) and whether the per-bag results (inputs, estimates, errors) are identical.

Samples = input wrenches. Each path runs twice, alternating, and the faster run counts
(the first read also warms the page cache); ``multi_bag`` runs once per job count.
Run alone: ``python bench/bench_replay.py [--repeats N] [--skip whole_command,multi_bag]`` (prints JSON).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import re
import resource
import shlex
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import common
from bench_core import bag_params, largest_bag

T_WHOLE_COMMAND_RATIO = 0.3
T_DEMO_RATIO = 0.2
T_MULTI_SPEEDUP = 1.6
CLI = (common.PY, "-m", "flexmanip_estimator.replay.cli")
# the per-bag results compared between --jobs 1 and --jobs 2
RESULT_KEYS = ("bag", "params", "inputs", "estimates", "matched", "rejections", "error", "error_truth", "failed")


def read_only(bag: Path, topics: list[str]) -> tuple[float, int, int]:
    """Seconds to read + deserialize every message on ``topics``; (seconds, messages, wrenches)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    t0 = time.perf_counter()
    n = n_w = 0
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic in topics]
        wrench_topic = topics[3]
        des = reader.deserialize
        for conn, _, data in reader.messages(connections=conns):
            des(data, conn.msgtype)
            n += 1
            n_w += conn.topic == wrench_topic
    return time.perf_counter() - t0, n, n_w


def read_all(bag: Path, wrench_topic: str) -> tuple[float, int, int]:
    """Seconds to read + deserialize every message of the bag (all topics); (seconds, messages, wrenches)."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    t0 = time.perf_counter()
    n = n_w = 0
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        des = reader.deserialize
        for conn, _, data in reader.messages():
            des(data, conn.msgtype)
            n += 1
            n_w += conn.topic == wrench_topic
    return time.perf_counter() - t0, n, n_w


_CPU: list[float] = []  # CPU seconds (user + system) of each command run, in order (children's rusage)


def _command(args: Sequence[str | Path]) -> tuple[float, subprocess.CompletedProcess[str]]:
    """Wall seconds of ``flexmanip-replay ARGS`` as a subprocess of this checkout (its CPU seconds -> _CPU)."""
    env = {**os.environ, "PYTHONPATH": str(common.ROOT)}
    r0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    p = subprocess.run([*CLI, *map(str, args)], cwd=common.ROOT, env=env, capture_output=True, text=True,
                       check=False)
    dt = time.perf_counter() - t0
    r1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    _CPU.append(r1.ru_utime + r1.ru_stime - r0.ru_utime - r0.ru_stime)
    return dt, p


def _failed(p: subprocess.CompletedProcess[str]) -> str:
    return f"exit {p.returncode}: {(p.stderr.strip().splitlines() or [''])[-1]}"


def _alternating(bag: Path, wrench_topic: str, args: list[Any], shown: list[str], *, repeats: int,
                 target: float) -> dict[str, Any]:
    """The replay command ``args`` vs reading every message of ``bag``, alternating, best of ``repeats`` each."""
    cmd_s: list[float] = []
    cpu_s: list[float] = []
    read_s: list[float] = []
    n_msgs = n_w = 0
    for _ in range(repeats):
        s, n_msgs, n_w = read_all(bag, wrench_topic)
        read_s.append(s)
        s, p = _command(args)
        if p.returncode != 0:
            return {"bag": bag.name, "error": _failed(p)}
        cmd_s.append(s)
        cpu_s.append(_CPU[-1])
    out: dict[str, Any] = {
        "bag": bag.name, "command": " ".join(shown), "command_cpu_s": cpu_s,
        "messages_all_topics": n_msgs, "wrenches": n_w, "command_s": cmd_s, "read_all_s": read_s,
        "command_wrenches_per_s": n_w / min(cmd_s), "read_all_wrenches_per_s": n_w / min(read_s),
    }
    out["ratio"] = out["command_wrenches_per_s"] / out["read_all_wrenches_per_s"]
    out["target_ratio"] = target
    return out


def whole_command(bag: Path, pfile: Path, wrench_topic: str, *, repeats: int = 2) -> dict[str, Any]:
    """The whole command vs reading every message of the bag, best of ``repeats`` each (alternating)."""
    args: list[str | Path] = [bag, "--params", pfile, "--no-baseline", "--quiet", "--no-progress"]
    out = _alternating(bag, wrench_topic, args, ["python", *CLI[1:], *map(str, args)], repeats=repeats,
                       target=T_WHOLE_COMMAND_RATIO)
    if "error" not in out:
        out["meets_target"] = out["ratio"] >= T_WHOLE_COMMAND_RATIO
        out["kernel_start_s"] = kernel_start(repeats=repeats)
        read = min(out["read_all_s"])
        out["ceiling_ratio"] = read / (out["kernel_start_s"] + read)
    return out


def kernel_start(*, repeats: int = 3) -> float:
    """Best wall seconds of a fresh interpreter that imports numba and loads the kernels (warm cache)."""
    env = {**os.environ, "PYTHONPATH": str(common.ROOT)}
    code = "from flexmanip_estimator.estimation.kernel.jit import load_info; load_info()"
    best = math.inf
    for _ in range(repeats):
        t0 = time.perf_counter()
        subprocess.run([common.PY, "-c", code], cwd=common.ROOT, env=env, check=True, capture_output=True)
        best = min(best, time.perf_counter() - t0)
    return best


def demo_args(out_dir: Path, makefile: Path = common.ROOT / "Makefile") -> list[str]:
    """The CLI arguments of the Makefile's ``demo`` replay, its ``out/`` outputs moved to ``out_dir``.

    Reads the ``demo:`` recipe line that runs ``flexmanip_estimator.replay.cli`` and the ``VAR ?= value``
    defaults it uses (``$(BAG)``, ``$(PARAMS)``), so the bench follows the Makefile.
    """
    text = makefile.read_text()
    defaults = dict(re.findall(r"^(\w+)\s*\?=\s*(.*?)\s*$", text, flags=re.M))
    recipe = re.search(r"^demo:.*?\n((?:\t.*\n?)+)", text, flags=re.M)
    line = next((ln for ln in (recipe.group(1).splitlines() if recipe else []) if "replay.cli" in ln), None)
    if line is None:
        raise RuntimeError("no replay.cli line in the Makefile's demo recipe")
    line = re.sub(r"\$\((\w+)\)", lambda m: defaults.get(m.group(1), m.group(0)), line)
    toks = shlex.split(line)
    toks = toks[toks.index("flexmanip_estimator.replay.cli") + 1:]
    return [str(out_dir / Path(t).name) if t.startswith("out/") else t for t in toks]


def demo(*, repeats: int = 2) -> dict[str, Any]:
    """``make demo``'s replay vs rosbags reading every message of its bag, best of ``repeats`` each (alternating)."""
    with tempfile.TemporaryDirectory(prefix="bench_demo_") as tmp:
        try:
            args = demo_args(Path(tmp))
        except (OSError, RuntimeError) as exc:
            return {"error": str(exc)}
        bag = common.ROOT / args[0]
        from flexmanip_estimator.params import load_params_file
        from flexmanip_estimator.replay.bag import role_topics

        pfile = args[args.index("--params") + 1] if "--params" in args else None
        wrench_topic = role_topics(load_params_file(common.ROOT / pfile) if pfile
                                   else common.load_flat_params())["input_wrench"]
        shown = ["python", *CLI[1:], *(a.replace(tmp, "$TMP") for a in args)]
        return _alternating(bag, wrench_topic, list(args), shown, repeats=repeats, target=T_DEMO_RATIO)


def _floats(x: Any) -> list[float]:
    if isinstance(x, dict):
        return [f for v in x.values() for f in _floats(v)]
    if isinstance(x, list):
        return [f for v in x for f in _floats(v)]
    return [float(x)] if isinstance(x, float) else []


def compare_rows(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> tuple[bool, float]:
    """(identical, largest relative difference of the error numbers) of two runs' per-bag reports."""
    pick = [[{k: r.get(k) for k in RESULT_KEYS} for r in rows] for rows in (a, b)]
    identical = pick[0] == pick[1]
    fa, fb = _floats(pick[0]), _floats(pick[1])
    if len(fa) != len(fb):
        return identical, math.inf
    rel = [abs(x - y) / max(abs(x), abs(y)) for x, y in zip(fa, fb, strict=True) if x != y]
    return identical, max(rel, default=0.0)


def multi_bag(bags: list[Path], *, repeats: int = 2) -> dict[str, Any]:
    """The bundled bags plus a copy of the first (4 distinct paths), whole command, --jobs 1 vs --jobs 2.

    Each run ``repeats`` times, alternating, and the faster counts: on a shared 2-core VM one run of
    either can lose a third of its speed to a neighbour (seen: speed-ups of 1.37 and 1.76 in two runs).
    """
    with tempfile.TemporaryDirectory(prefix="bench_replay_") as tmp:
        copy = Path(tmp) / bags[0].name
        shutil.copytree(bags[0], copy)
        paths = [*bags, copy]
        args: list[str | Path] = [*paths]
        for b in paths:
            args += ["--params", bag_params(bags[0] if b == copy else b)]
        args += ["--no-baseline", "--quiet", "--no-progress"]
        out: dict[str, Any] = {"bags": [str(p) for p in paths], "cpu_count": os.cpu_count(),
                               "loadavg_before": os.getloadavg()}
        docs: dict[int, Any] = {}
        times: dict[int, list[float]] = {1: [], 2: []}
        cpu: dict[int, list[float]] = {1: [], 2: []}
        for _ in range(repeats):
            for jobs in (1, 2):
                js = Path(tmp) / f"jobs{jobs}.json"
                s, p = _command([*args, "--jobs", str(jobs), "--json", js])
                times[jobs].append(s)
                cpu[jobs].append(_CPU[-1])
                out[f"jobs{jobs}_exit"] = p.returncode
                if p.returncode != 0 or not js.exists():
                    out["error"] = f"--jobs {jobs}: {_failed(p)}"
                    return out
                doc = json.loads(js.read_text())
                if jobs in docs and compare_rows(docs[jobs]["bags"], doc["bags"])[0] is False:
                    out["error"] = f"--jobs {jobs}: two runs gave different results"
                    return out
                docs[jobs] = doc
        for jobs in (1, 2):
            out[f"jobs{jobs}_s"] = min(times[jobs])
            out[f"jobs{jobs}_runs_s"] = times[jobs]
            out[f"jobs{jobs}_cpu_s"] = cpu[jobs]
        out["loadavg_after"] = os.getloadavg()
    out["inputs"] = docs[1]["summary"]["inputs"]
    out["speedup"] = out["jobs1_s"] / out["jobs2_s"]
    out["target_speedup"] = T_MULTI_SPEEDUP
    out["meets_target"] = out["speedup"] >= T_MULTI_SPEEDUP
    out["per_bag_wall_s"] = {str(j): [r["wall_seconds"] for r in docs[j]["summary"]["rows"]] for j in (1, 2)}
    out["identical"], out["max_rel_diff"] = compare_rows(docs[1]["bags"], docs[2]["bags"])
    return out


def run(*, repeats: int = 2, with_baseline: bool = True, skip: Sequence[str] = ()) -> dict[str, Any]:
    """Read-only and replay rates of the largest bundled bag; the whole command; several bags at once.

    ``skip``: any of ``whole_command``, ``demo``, ``multi_bag``.
    """
    bag = largest_bag()
    if bag is None:
        return {"error": "no bundled bag in bags/"}
    from flexmanip_estimator.params import load_params_file

    pfile = bag_params(bag)
    flat = load_params_file(pfile)
    try:
        from flexmanip_estimator.replay.bag import role_topics
        from flexmanip_estimator.replay.core import run_replay
    except Exception as exc:
        return {"bag": bag.name, "error": f"replay not importable: {exc!r}"}
    roles = role_topics(flat)
    topics = [roles[r] for r in ("pose", "twist", "markers", "input_wrench", "measured", "truth")]
    ro: list[float] = []
    rp: list[float] = []
    rpb: list[float] = []
    n_msgs = n_w = inputs = estimates = 0
    for _ in range(repeats):
        s, n_msgs, n_w = read_only(bag, topics)
        ro.append(s)
        t0 = time.perf_counter()
        data = run_replay(bag, flat, params_path=str(pfile), baseline=False)
        rp.append(time.perf_counter() - t0)
        inputs = data.inputs
        estimates = len(data.tracks["model"].stamps)
    if with_baseline:
        t0 = time.perf_counter()
        run_replay(bag, flat, params_path=str(pfile), baseline=True)
        rpb.append(time.perf_counter() - t0)
    t_ro, t_rp = min(ro), min(rp)
    out: dict[str, Any] = {
        "bag": bag.name, "bag_bytes": sum(f.stat().st_size for f in bag.rglob("*") if f.is_file()),
        "messages": n_msgs, "wrenches": n_w, "inputs": inputs, "estimates": estimates,
        "read_only_s": ro, "replay_s": rp, "replay_with_baseline_s": rpb,
        "read_only_samples_per_s": n_w / t_ro,
        "replay_samples_per_s": inputs / t_rp,
        "replay_with_baseline_samples_per_s": inputs / min(rpb) if rpb else None,
    }
    out["ratio"] = out["replay_samples_per_s"] / out["read_only_samples_per_s"]
    out["estimator_us_per_sample"] = (t_rp - t_ro) / max(1, inputs) * 1e6
    if "whole_command" not in skip:
        out["whole_command"] = whole_command(bag, pfile, roles["input_wrench"], repeats=repeats + 1)
    if "demo" not in skip:
        out["demo"] = demo(repeats=repeats)
    if "multi_bag" not in skip:
        bundled = sorted(p for p in (common.ROOT / "bags").iterdir() if (p / "metadata.yaml").is_file())
        out["multi_bag"] = multi_bag(bundled)
    return out


def main(argv: Sequence[str] | None = None) -> int:
    """Print the results as JSON."""
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=2, help="runs of each timed path, the best counts (default 2)")
    ap.add_argument("--skip", default="", help="comma-separated: whole_command,demo,multi_bag")
    ap.add_argument("--no-baseline", action="store_true", help="skip the in-process replay with the naive baseline")
    a = ap.parse_args(argv)
    skip = tuple(s.strip() for s in a.skip.split(",") if s.strip())
    print(json.dumps(run(repeats=a.repeats, with_baseline=not a.no_baseline, skip=skip), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
