"""Per-sample cost of the pure core: Estimator state update + solve, no ROS.

Two streams, both 240 Hz pose/twist/markers and 1 kHz wrench, fed in time order:

- ``bag``: the first ``--seconds`` of the largest bundled bag (real motion, noise, occlusions),
  messages pre-converted with ``convert.py`` so only the Estimator is timed;
- ``rest``: the rig hanging at rest (the live benchmark's data), every wrench an estimate.

For each: on_wrench median/p99 µs (state update + solve of one F/T sample), the mocap
callbacks' cost, and the total estimator time per F/T sample (all callbacks / wrenches).
The baseline in the same run is numpy's 11x11 ``np.linalg.solve``. ``bench/bench_model.py``
(the model author's script) is imported for ContactModel.solve itself.

Run alone: ``python bench/bench_core.py``.
"""

from __future__ import annotations

import contextlib
import io
import json
import sys
import time
from pathlib import Path
from typing import Any

import common
import numpy as np

_perf = time.perf_counter_ns


def largest_bag() -> Path | None:
    """The bundled bag folder with the most bytes."""
    bags = [p for p in (common.ROOT / "bags").glob("*") if (p / "metadata.yaml").exists()]
    if not bags:
        return None
    return max(bags, key=lambda p: sum(f.stat().st_size for f in p.rglob("*") if f.is_file()))


def bag_params(bag: Path) -> Path:
    """The params file recorded with a bundled bag (``bags/<name>.params.yaml``), else the paper rig."""
    p = bag.parent / f"{bag.name}.params.yaml"
    return p if p.exists() else common.PARAMS_FILE


def bag_stream(bag: Path, flat: dict[str, Any], seconds: float) -> list[tuple[str, tuple]]:
    """(kind, estimator-call args) in log-time order for the first ``seconds`` of the bag."""
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    from flexmanip_estimator.io import convert

    roles = {flat["topics.body_pose"]: "pose", flat["topics.body_twist"]: "twist",
             flat["topics.markers"]: "markers", flat["topics.input_wrench"]: "wrench"}
    out: list[tuple[str, tuple]] = []
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as reader:
        conns = [c for c in reader.connections if c.topic in roles]
        stop = reader.start_time + int(seconds * 1e9)
        for conn, _, data in reader.messages(connections=conns, stop=stop):
            kind = roles[conn.topic]
            msg = reader.deserialize(data, conn.msgtype)
            if kind == "pose":
                out.append((kind, convert.pose_from_msg(msg)))
            elif kind == "twist":
                out.append((kind, convert.twist_from_msg(msg)))
            elif kind == "markers":
                out.append((kind, convert.markers_from_msg(msg)))
            else:
                out.append((kind, convert.wrench_from_msg(msg)))
    return out


def rest_stream(flat: dict[str, Any], seconds: float, *, t0_ns: int = 1_700_000_000_000_000_000) -> list:
    """The rig hanging at rest, tiny sensor noise, 240 Hz mocap and 1 kHz wrench."""
    sc = common.rest_scene(flat)
    rng = np.random.default_rng(0)
    events: list[tuple[int, str, tuple]] = []
    n_m = int(seconds * 240)
    for k in range(n_m):
        t = t0_ns + round(k * 1e9 / 240)
        pos = np.array(sc.position) + rng.normal(scale=2e-4, size=3)
        events.append((t, "pose", (t, pos, np.array(sc.quat))))
        events.append((t, "twist", (t, "body", rng.normal(scale=1e-3, size=3), rng.normal(scale=1e-3, size=3))))
        events.append((t, "markers", (t, np.array(sc.markers) + rng.normal(scale=2e-4, size=(len(sc.markers), 3)))))
    for k in range(int(seconds * 1000)):
        t = t0_ns + k * 1_000_000 + 500_000
        events.append((t, "wrench", (t, "handle_ft", rng.normal(scale=0.02, size=3), rng.normal(scale=5e-4, size=3))))
    events.sort(key=lambda e: e[0])
    return [(k, a) for _, k, a in events]


def run_stream(make: Any, stream: list[tuple[str, tuple]]) -> dict[str, Any]:
    """Feed a fresh Estimator; time every call."""
    est = make()
    calls = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers, "wrench": est.on_wrench}
    t_w: list[int] = []
    t_m: list[int] = []
    n_est = 0
    for kind, args in stream:
        fn = calls[kind]
        t0 = _perf()
        r = fn(*args)
        dt = _perf() - t0
        if kind == "wrench":
            t_w.append(dt)
            n_est += getattr(r, "lam", None) is not None
        else:
            t_m.append(dt)
    n_w = max(1, len(t_w))
    return {
        "wrenches": len(t_w), "estimates": n_est, "mocap_messages": len(t_m),
        "on_wrench_us": common.stats_us(t_w),
        "mocap_call_us": common.stats_us(t_m),
        "total_per_wrench_us": (sum(t_w) + sum(t_m)) / n_w * 1e-3,
        "rejections": {k: v for k, v in getattr(est, "counters", {}).items() if v and not k.endswith("accepted")},
    }


def linalg_baseline(n: int = 5000) -> dict[str, float]:
    rng = np.random.default_rng(0)
    K = rng.normal(size=(n, 11, 11)) + 11 * np.eye(11)
    rhs = rng.normal(size=(n, 11))
    out = []
    for i in range(n):
        t0 = _perf()
        np.linalg.solve(K[i], rhs[i])
        out.append(_perf() - t0)
    return common.stats_us(out)


def model_bench(n: int = 3000) -> dict[str, Any]:
    """Run bench/bench_model.py's main() with ``n`` samples and parse its table (import, not a copy)."""
    try:
        import bench_model
    except Exception as exc:
        return {"error": f"bench_model.py not importable: {exc!r}"}
    buf = io.StringIO()
    argv = sys.argv
    try:
        sys.argv = ["bench_model.py", str(n)]
        with contextlib.redirect_stdout(buf):
            bench_model.main()
    except Exception as exc:
        return {"error": f"bench_model.main() failed: {exc!r}"}
    finally:
        sys.argv = argv
    rows = {}
    for line in buf.getvalue().splitlines()[1:]:
        parts = line.rsplit(None, 3)
        if len(parts) == 4:
            with contextlib.suppress(ValueError):
                rows[parts[0].strip()] = {"p50": float(parts[1]), "p99": float(parts[2]), "vs_linalg": float(parts[3])}
    return {"n": n, "rows": rows}


def run(*, seconds: float = 8.0, model_n: int = 3000) -> dict[str, Any]:
    """Everything above; returns a JSON-able dict."""
    from flexmanip_estimator.estimation.estimator import Estimator
    from flexmanip_estimator.params import load_params_file
    from flexmanip_estimator.rig import RigParams

    res: dict[str, Any] = {"linalg_11x11_us": linalg_baseline()}
    bag = largest_bag()
    if bag is not None:
        flat = load_params_file(bag_params(bag))
        rig = RigParams.from_params(flat)
        stream = bag_stream(bag, flat, seconds)
        run_stream(lambda: Estimator(rig, flat), stream[: len(stream) // 10])  # warm-up (imports, caches)
        res["bag"] = {"bag": bag.name, "seconds": seconds, **run_stream(lambda: Estimator(rig, flat), stream)}
    flat = common.load_flat_params()
    rig = RigParams.from_params(flat)
    res["rest"] = {"seconds": seconds / 2, **run_stream(lambda: Estimator(rig, flat), rest_stream(flat, seconds / 2))}
    res["model"] = model_bench(model_n)
    return res


if __name__ == "__main__":
    out = run()
    print(json.dumps(out, indent=1))
