"""Shared helpers of the benchmark scripts: environment, statistics, machine, test data."""

from __future__ import annotations

import os
import platform
import random
import sys
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
PARAMS_FILE = ROOT / "config" / "paper_rig.yaml"
if not PARAMS_FILE.exists():  # until config/ lands: the params the bundled bags were made with
    PARAMS_FILE = ROOT / "bags" / "gentle.params.yaml"
PY = sys.executable

if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))


def ros_env() -> dict[str, str]:
    """A private DDS domain on loopback for this process and its children (set once, inherited)."""
    if "BENCH_ROS_DOMAIN_ID" not in os.environ:
        os.environ["BENCH_ROS_DOMAIN_ID"] = str(random.SystemRandom().randint(101, 200))
    os.environ["ROS_DOMAIN_ID"] = os.environ["BENCH_ROS_DOMAIN_ID"]
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("RCUTILS_LOGGING_USE_STDOUT", "0")
    return dict(os.environ)


def stats_us(values_ns: Any) -> dict[str, float]:
    """Median, p90, p99, max and mean of durations given in ns, in µs (NaN if empty)."""
    a = np.asarray(values_ns, dtype=float) * 1e-3
    if a.size == 0:
        nan = float("nan")
        return {"n": 0, "p50": nan, "p90": nan, "p99": nan, "max": nan, "mean": nan}
    p50, p90, p99 = np.percentile(a, [50, 90, 99])
    return {"n": int(a.size), "p50": float(p50), "p90": float(p90), "p99": float(p99),
            "max": float(a.max()), "mean": float(a.mean())}


def cpu_ticks(pid: int) -> int:
    """utime + stime of a process (all its threads) in clock ticks, from /proc/<pid>/stat."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    # fields[0] is field 3 (state); utime and stime are fields 14 and 15
    return int(fields[11]) + int(fields[12])


def children_cpu_ticks(pid: int) -> int:
    """cutime + cstime of a process: the CPU of the children it has waited for (the cold compile's helpers)."""
    with open(f"/proc/{pid}/stat", encoding="ascii") as f:
        fields = f.read().rsplit(")", 1)[1].split()
    return int(fields[13]) + int(fields[14])


CLK_TCK = os.sysconf("SC_CLK_TCK")


def machine_info() -> dict[str, Any]:
    """CPU model, cores, Python, rclpy and numpy versions, load average."""
    model = platform.processor() or "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    try:
        from importlib.metadata import version

        rclpy_version = version("rclpy") if _has_dist("rclpy") else version("ros-jazzy-rclpy")
    except Exception:
        rclpy_version = "?"
    rmw = os.environ.get("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp (default)")
    return {
        "host": platform.node(),
        "cpu": model,
        "cores": os.cpu_count(),
        "python": platform.python_version(),
        "rclpy": rclpy_version,
        "rmw": rmw,
        "numpy": np.__version__,
        "loadavg_start": os.getloadavg(),
        "kernel": platform.release(),
    }


def _has_dist(name: str) -> bool:
    from importlib.metadata import PackageNotFoundError, version

    try:
        version(name)
    except PackageNotFoundError:
        return False
    return True


# ---------------------------------------------------------------------------------------------
# A body hanging at rest under the stand, consistent with the rig in the params file.
# ---------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RestScene:
    """Pose, markers and the (zero) handle wrench of the rig hanging at rest, link straight up."""

    position: tuple[float, float, float]
    quat: tuple[float, float, float, float]
    markers: tuple[tuple[float, float, float], ...]
    force: tuple[float, float, float]
    torque: tuple[float, float, float]
    expected_lam_z: float


def load_flat_params(path: Path = PARAMS_FILE) -> dict[str, Any]:
    """The params file as a flat dict of dotted names (the defaults if the file is missing)."""
    from flexmanip_estimator.params import defaults, load_params_file

    return load_params_file(path) if path.exists() else defaults()


def rest_scene(params: dict[str, Any] | None = None) -> RestScene:
    """The body hangs from P_C through the undeformed link: origin at P_C - [0, 0, Lz/2 + L_a]."""
    p = load_flat_params() if params is None else params
    pc = np.array(p["contact_point.position"], dtype=float)
    lz = float(p["body.size"][2])
    la = float(p["link.length"])
    origin = pc - np.array([0.0, 0.0, 0.5 * lz + la])
    up = np.array([0.0, 0.0, 1.0])
    markers = tuple(tuple(float(v) for v in origin + (0.5 * lz + s) * up) for s in p["markers.arclengths"])
    g = float(np.linalg.norm(p["gravity"]))
    return RestScene(
        position=tuple(float(v) for v in origin),
        quat=(0.0, 0.0, 0.0, 1.0),
        markers=markers,
        force=(0.0, 0.0, 0.0),
        torque=(0.0, 0.0, 0.0),
        expected_lam_z=-(float(p["body.mass"]) + float(p["link.mass"])) * g,
    )


def vm_rss_kib(pid: int) -> int | None:
    """VmRSS of a process in KiB (/proc/<pid>/status), None if it is gone."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    except OSError:
        return None
    return None
