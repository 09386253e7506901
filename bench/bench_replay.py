"""Offline replay throughput vs the rosbags read-only floor, same bag, same run.

- ``read_only``: rosbags AnyReader reads and deserializes the messages the replay reads
  (pose, twist, markers, input wrench, measured, truth) and does nothing else.
- ``replay``: ``flexmanip_estimator.replay.core.run_replay`` (the function behind
  ``flexmanip-replay``), model estimator only (``baseline=False``), and with the naive
  baseline as the CLI runs it, for information.

Samples = input wrenches. Each path runs twice, alternating, and the faster run counts
(the first read also warms the page cache). Run alone: ``python bench/bench_replay.py``.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

from bench_core import bag_params, largest_bag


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


def run(*, repeats: int = 2, with_baseline: bool = True) -> dict[str, Any]:
    """Read-only and replay rates of the largest bundled bag."""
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
    out = {
        "bag": bag.name, "bag_bytes": sum(f.stat().st_size for f in bag.rglob("*") if f.is_file()),
        "messages": n_msgs, "wrenches": n_w, "inputs": inputs, "estimates": estimates,
        "read_only_s": ro, "replay_s": rp, "replay_with_baseline_s": rpb,
        "read_only_samples_per_s": n_w / t_ro,
        "replay_samples_per_s": inputs / t_rp,
        "replay_with_baseline_samples_per_s": inputs / min(rpb) if rpb else None,
    }
    out["ratio"] = out["replay_samples_per_s"] / out["read_only_samples_per_s"]
    out["estimator_us_per_sample"] = (t_rp - t_ro) / max(1, inputs) * 1e6
    return out


if __name__ == "__main__":
    print(json.dumps(run(), indent=1))
