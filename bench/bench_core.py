"""Per-sample cost of the pure core: Estimator state update + solve, no ROS.

Two streams, both 240 Hz pose/twist/markers and 1 kHz wrench, fed in time order:

- ``bag``: the first ``--seconds`` of the largest bundled bag (real motion, noise, occlusions),
  messages pre-converted with ``convert.py`` so only the Estimator is timed;
- ``rest``: the rig hanging at rest (the live benchmark's data), every wrench an estimate.

For each: on_wrench median/p99 µs (state update + solve of one F/T sample), each mocap
callback's cost (pose, twist, markers), and the total estimator time per F/T sample (all
callbacks / wrenches; beside it the process's CPU time over the loop per wrench, which leaves out
the time the process was preempted on a busy machine).

Baselines in the same run: the reference estimator, commit :data:`REFERENCE_COMMIT` (the
pure-Python chain that the numba kernel replaced), extracted with ``git archive`` into a temporary
directory (removed afterwards), and numpy's 11x11 ``np.linalg.solve``. The streams are built once
and pickled; each measurement is a subprocess (``bench_core.py --measure``) with that tree's
package first on ``sys.path``, the current and the reference code alternating (current, reference,
reference, current, ...); the best run of each counts. ``bench/bench_model.py`` (the model author's
script) is imported for ContactModel.solve itself.

Run alone: ``python bench/bench_core.py [--repeats N] [--seconds S]`` (prints JSON).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import pickle
import shutil
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path
from typing import Any

import common
import numpy as np

_perf = time.perf_counter_ns
#: the pure-Python estimator that the compiled kernel replaced (issue 19's baseline)
REFERENCE_COMMIT = "400a2ad"
KINDS = ("pose", "twist", "markers", "wrench")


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
    from flexmanip_estimator.replay.bag import estimator_calls

    return estimator_calls(bag, flat, seconds)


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
    per: dict[str, list[int]] = {k: [] for k in KINDS}
    n_est = 0
    cpu0 = time.process_time_ns()
    for kind, args in stream:
        fn = calls[kind]
        t0 = _perf()
        r = fn(*args)
        dt = _perf() - t0
        per[kind].append(dt)
        if kind == "wrench":
            n_est += getattr(r, "lam", None) is not None
    cpu = time.process_time_ns() - cpu0
    t_w = per["wrench"]
    t_m = per["pose"] + per["twist"] + per["markers"]
    n_w = max(1, len(t_w))
    return {
        "wrenches": len(t_w), "estimates": n_est, "mocap_messages": len(t_m),
        "on_wrench_us": common.stats_us(t_w),
        "mocap_call_us": common.stats_us(t_m),
        "per_call_us": {k: common.stats_us(v) for k, v in per.items()},
        "total_per_wrench_us": (sum(t_w) + sum(t_m)) / n_w * 1e-3,
        # the process's CPU time over the whole loop / wrenches: without the time this process was preempted
        "cpu_per_wrench_us": cpu / n_w * 1e-3,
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


def reference_tree(dest: Path, commit: str = REFERENCE_COMMIT) -> Path:
    """The package ``flexmanip_estimator`` of ``commit`` under ``dest`` (``git archive``, no worktree metadata)."""
    with tempfile.TemporaryFile() as f:
        subprocess.run(["git", "-C", str(common.ROOT), "archive", "--format=tar", commit, "flexmanip_estimator"],
                       stdout=f, check=True)
        f.seek(0)
        with tarfile.open(fileobj=f) as tar:
            tar.extractall(dest, filter="data")
    return dest


def make_streams(path: Path, seconds: float) -> dict[str, Any]:
    """Build the two streams once (current code's converters) and pickle them with their params to ``path``."""
    out: dict[str, Any] = {}
    from flexmanip_estimator.params import load_params_file

    bag = largest_bag()
    if bag is not None:
        flat = load_params_file(bag_params(bag))
        out["bag"] = {"bag": bag.name, "seconds": seconds, "flat": flat, "stream": bag_stream(bag, flat, seconds)}
    flat = common.load_flat_params()
    out["rest"] = {"seconds": seconds / 2, "flat": flat, "stream": rest_stream(flat, seconds / 2)}
    path.write_bytes(pickle.dumps(out, protocol=pickle.HIGHEST_PROTOCOL))
    return {k: {"seconds": v["seconds"], "messages": len(v["stream"])} for k, v in out.items()}


def measure(streams_path: Path, package_root: Path) -> dict[str, Any]:
    """In a subprocess: the Estimator of ``package_root`` (first on sys.path) on the pickled streams."""
    sys.path.insert(0, str(package_root))
    import flexmanip_estimator
    from flexmanip_estimator.estimation.estimator import Estimator
    from flexmanip_estimator.rig import RigParams

    where = Path(flexmanip_estimator.__file__).resolve()
    if not where.is_relative_to(package_root.resolve()):
        raise RuntimeError(f"flexmanip_estimator imported from {where}, not from {package_root}")
    data = pickle.loads(streams_path.read_bytes())
    out: dict[str, Any] = {"package": str(where.parent)}
    for key, d in data.items():
        flat, stream = d["flat"], d["stream"]
        rig = RigParams.from_params(flat)
        def make(rig: Any = rig, flat: dict[str, Any] = flat) -> Any:
            return Estimator(rig, flat)

        run_stream(make, stream[: len(stream) // 10])  # warm-up (imports, caches)
        out[key] = {"seconds": d["seconds"], **({"bag": d["bag"]} if "bag" in d else {}), **run_stream(make, stream)}
    return out


def _measure_subprocess(streams_path: Path, package_root: Path) -> dict[str, Any]:
    env = {**os.environ, "PYTHONPATH": str(package_root)}
    p = subprocess.run([common.PY, str(Path(__file__).resolve()), "--measure", str(streams_path),
                        "--package-root", str(package_root)], cwd=common.ROOT, env=env, capture_output=True,
                       text=True, timeout=600, check=False)
    if p.returncode != 0:
        raise RuntimeError(f"measurement of {package_root} failed (exit {p.returncode}): "
                           f"{(p.stderr.strip().splitlines() or [''])[-1]}")
    return json.loads(p.stdout)


def versus_reference(*, seconds: float = 8.0, repeats: int = 2) -> dict[str, Any]:
    """Current code vs :data:`REFERENCE_COMMIT` on the same pickled streams, alternating; the best run counts."""
    with tempfile.TemporaryDirectory(prefix="bench_core_") as tmp:
        streams = Path(tmp) / "streams.pickle"
        info = make_streams(streams, seconds)
        ref_root = reference_tree(Path(tmp) / "reference")
        roots = {"current": common.ROOT, "reference": ref_root}
        runs: dict[str, list[dict[str, Any]]] = {"current": [], "reference": []}
        order = []
        for k in range(repeats):
            for name in ("current", "reference") if k % 2 == 0 else ("reference", "current"):
                runs[name].append(_measure_subprocess(streams, roots[name]))
                order.append(name)
        shutil.rmtree(ref_root, ignore_errors=True)
    out: dict[str, Any] = {"reference_commit": REFERENCE_COMMIT, "streams": info, "order": order,
                           "repeats": repeats, "runs": runs}
    for key in info:
        best = {name: min(rs, key=lambda r, key=key: r[key]["total_per_wrench_us"])[key] for name, rs in runs.items()}
        a, b = best["current"]["total_per_wrench_us"], best["reference"]["total_per_wrench_us"]
        out[key] = {"current": best["current"], "reference": best["reference"], "ratio": a / b,
                    "all_current_us": [r[key]["total_per_wrench_us"] for r in runs["current"]],
                    "all_reference_us": [r[key]["total_per_wrench_us"] for r in runs["reference"]],
                    "same_estimates": best["current"]["estimates"] == best["reference"]["estimates"]}
    return out


def run(*, seconds: float = 8.0, model_n: int = 3000, repeats: int = 2) -> dict[str, Any]:
    """Everything above; returns a JSON-able dict.

    ``bag``/``rest``: the current code's best run (as before); ``vs_reference``: both codes, the ratios.
    """
    res: dict[str, Any] = {"linalg_11x11_us": linalg_baseline()}
    vs = versus_reference(seconds=seconds, repeats=repeats)
    res["vs_reference"] = vs
    for key in ("bag", "rest"):
        if key in vs:
            res[key] = vs[key]["current"]
    res["model"] = model_bench(model_n)
    return res


def main(argv: list[str] | None = None) -> int:
    """``--measure STREAMS --package-root DIR``: one measurement (JSON on stdout); else everything."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--measure", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--package-root", type=Path, help=argparse.SUPPRESS)
    ap.add_argument("--seconds", type=float, default=8.0, help="seconds of the bag (the rest stream: half)")
    ap.add_argument("--repeats", type=int, default=2, help="alternations of current and reference code")
    a = ap.parse_args(argv)
    if a.measure is not None:
        print(json.dumps(measure(a.measure, a.package_root or common.ROOT)))
        return 0
    print(json.dumps(run(seconds=a.seconds, repeats=a.repeats), indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
