"""The `ros2 run` path: colcon-build a copy of the package, start the installed executable.

This is what a user does on a Jazzy machine: put the repo into ``ws/src``, ``colcon build``,
``ros2 run flexmanip_estimator contact_force_estimator --ros-args --params-file ...``.
``ros2 run`` executes ``install/<pkg>/lib/<pkg>/<exe>``; we run that file directly with the
environment ``install/setup.bash`` would give it.
"""

from __future__ import annotations

import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
PKG = "flexmanip_estimator"
COLCON = shutil.which("colcon", path=str(Path(sys.executable).parent)) or shutil.which("colcon")

pytestmark = pytest.mark.skipif(COLCON is None, reason="colcon is not installed (scripts/setup.sh test installs it)")


def _copy_package(dst: Path) -> None:
    """Copy the files git tracks (or would track) into ``dst``, without venv and bags."""
    files = subprocess.run(
        ["git", "ls-files", "--cached", "--others", "--exclude-standard"],
        cwd=REPO, check=True, capture_output=True, text=True,
    ).stdout.split()
    for rel in files:
        if rel.startswith(("bags/", ".venv/")):
            continue
        src = REPO / rel
        if src.is_file():
            (dst / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dst / rel)


@pytest.fixture(scope="module")
def workspace(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ws = tmp_path_factory.mktemp("ws")
    _copy_package(ws / "src" / PKG)
    env = dict(os.environ, PATH=f"{Path(sys.executable).parent}{os.pathsep}{os.environ.get('PATH', '')}")
    proc = subprocess.run(
        [COLCON, "build", "--event-handlers", "console_direct-"],
        cwd=ws, env=env, capture_output=True, text=True, timeout=300, check=False,
    )
    assert proc.returncode == 0, proc.stdout[-3000:] + proc.stderr[-3000:]
    return ws


def _install_env(ws: Path) -> dict[str, str]:
    """The part of ``source install/setup.bash`` the executable needs."""
    prefix = ws / "install" / PKG
    site = prefix / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    env = dict(os.environ)
    env["AMENT_PREFIX_PATH"] = os.pathsep.join(filter(None, [str(prefix), env.get("AMENT_PREFIX_PATH")]))
    env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(site), env.get("PYTHONPATH")]))
    return env


def test_colcon_install_layout(workspace: Path) -> None:
    install = workspace / "install" / PKG
    assert (install / "share" / "ament_index" / "resource_index" / "packages" / PKG).is_file()
    assert (install / "share" / PKG / "package.xml").is_file()
    assert (install / "share" / PKG / "config" / "paper_rig.yaml").is_file()
    for exe in ("contact_force_estimator", "flexmanip-replay"):
        assert os.access(install / "lib" / PKG / exe, os.X_OK), exe
    # the numba kernels: every module, and the warm-up command (python -m ...estimation.kernel --warm)
    site = install / "lib" / f"python{sys.version_info.major}.{sys.version_info.minor}" / "site-packages"
    kernel = Path(PKG, "estimation", "kernel")
    want = {p.name for p in (REPO / kernel).glob("*.py")}
    assert "__main__.py" in want and want <= {p.name for p in (site / kernel).glob("*.py")}


def test_installed_launch_file_points_at_installed_files(workspace: Path) -> None:
    """``ros2 launch flexmanip_estimator contact_force_estimator.launch.py`` finds the installed file and params."""
    from helpers.launch_stub import command_line, load

    share = workspace / "install" / PKG / "share" / PKG
    launch_file = share / "launch" / "contact_force_estimator.launch.py"
    assert launch_file.is_file()
    compile(launch_file.read_text(encoding="utf-8"), str(launch_file), "exec")
    _, executable, args = command_line(load(launch_file, lambda pkg: str(share)))
    assert os.access(workspace / "install" / PKG / "lib" / PKG / executable, os.X_OK)
    assert Path(args[args.index("--params-file") + 1]) == share / "config" / "paper_rig.yaml"


def test_installed_executable_starts_and_stops_on_sigint(workspace: Path) -> None:
    env = _install_env(workspace)
    # The kernels compiled into the cache by this tree (`make test` did; else here, once): the installed copy,
    # the same sources at another path, must load them (a cold compile would outlast the waits below).
    from flexmanip_estimator.estimation.kernel.jit import load_info

    load_info()
    # Find the params file through the install share directory, as a launch file would.
    share = subprocess.run(
        [sys.executable, "-c",
         f"from ament_index_python.packages import get_package_share_directory as g; print(g('{PKG}'))"],
        env=env, check=True, capture_output=True, text=True,
    ).stdout.strip()
    assert Path(share).resolve() == (workspace / "install" / PKG / "share" / PKG).resolve()
    params = Path(share) / "config" / "paper_rig.yaml"
    exe = workspace / "install" / PKG / "lib" / PKG / "contact_force_estimator"

    node_proc = subprocess.Popen(
        [str(exe), "--ros-args", "--params-file", str(params)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True,
    )
    try:
        import rclpy
        from rclpy.node import Node

        rclpy.init()
        probe = Node("colcon_probe")
        seen = False
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and node_proc.poll() is None:
            rclpy.spin_once(probe, timeout_sec=0.2)
            if "contact_force_estimator" in probe.get_node_names():
                seen = True
                break
        probe.destroy_node()
        rclpy.shutdown()
        assert seen, "node did not come up on the graph; output:\n" + (
            node_proc.communicate(timeout=5)[0] if node_proc.poll() is not None else "(still running)")
        node_proc.send_signal(signal.SIGINT)
        out, _ = node_proc.communicate(timeout=20)
        assert node_proc.returncode == 0, out
        assert "Traceback" not in out, out
        assert re.search(r"kernels: \d+ ready in [0-9.]+ s \(warm cache; cache ", out), out
        # The installed copy, not the source tree, ran.
        assert str(workspace / "install") in _imported_from(env), "executable did not import the installed package"
    finally:
        if node_proc.poll() is None:
            node_proc.kill()
            node_proc.wait()


def _imported_from(env: dict[str, str]) -> str:
    return subprocess.run(
        [sys.executable, "-c", f"import {PKG}; print({PKG}.__file__)"],
        env=env, cwd="/", check=True, capture_output=True, text=True,
    ).stdout
