"""package.xml declares what the installed code imports; optional modules are optional.

On a ROS machine ``rosdep install`` and ``colcon test`` rely on package.xml alone.
"""

from __future__ import annotations

import ast
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# Python modules -> rosdep keys (the ROS packages are their own keys).
PY_KEYS = {"numpy": "python3-numpy", "scipy": "python3-scipy", "yaml": "python3-yaml",
           "matplotlib": "python3-matplotlib", "numba": "python3-numba"}
# Imported by the installed code but without a rosdep key: documented in README and package.xml.
NO_KEY = {"rosbags", "mujoco"}
OPTIONAL = ("rosbags", "mujoco", "hypothesis", "matplotlib", "mcap", "mcap_ros2")


def _depends(tag: str) -> set[str]:
    return {e.text.strip() for e in ET.parse(ROOT / "package.xml").getroot().iter(tag) if e.text}


def _is_ros(mod: str) -> bool:
    return mod in ("rclpy", "launch", "launch_ros", "ament_index_python") or mod.endswith(
        ("_msgs", "_srvs", "_interfaces"))


def _imports(paths: list[Path]) -> set[str]:
    mods: set[str] = set()
    for path in paths:
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.Import):
                mods |= {a.name.split(".")[0] for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                mods.add(node.module.split(".")[0])
    return mods


def test_exec_depends_cover_the_installed_code() -> None:
    code = sorted((ROOT / "flexmanip_estimator").rglob("*.py")) + sorted((ROOT / "launch").glob("*.py"))
    mods = _imports(code)
    exec_deps = _depends("exec_depend")
    missing = sorted(m for m in mods if _is_ros(m) and m not in exec_deps)
    missing += sorted(PY_KEYS[m] for m in mods if m in PY_KEYS and PY_KEYS[m] not in exec_deps)
    assert not missing, f"imported but not an exec_depend of package.xml: {missing}"
    ros_stdlib = {"flexmanip_estimator", "__future__"} | set(sys.stdlib_module_names)
    unknown = sorted(m for m in mods - ros_stdlib if not _is_ros(m) and m not in PY_KEYS and m not in NO_KEY)
    assert not unknown, f"imported third-party modules with no rosdep decision: {unknown}"


def test_numba_minimum_is_one_version() -> None:
    """package.xml's python3-numba version_gte is setup.py's numba>= (rosdep and pip ask for the same numba)."""
    deps = [e for e in ET.parse(ROOT / "package.xml").getroot().iter("exec_depend") if e.text == "python3-numba"]
    assert len(deps) == 1 and deps[0].get("version_gte")
    tree = ast.parse((ROOT / "setup.py").read_text(encoding="utf-8"))
    reqs = [n.value for n in ast.walk(tree) if isinstance(n, ast.Constant) and isinstance(n.value, str)
            and n.value.replace(" ", "").startswith("numba>=")]
    assert reqs == [f"numba>={deps[0].get('version_gte')}"], reqs


def test_test_depends_cover_the_suite() -> None:
    assert {"python3-pytest", "python3-hypothesis"} <= _depends("test_depend")


def test_node_imports_no_plotting_or_bag_library() -> None:
    code = ("import sys, flexmanip_estimator.ros.main, flexmanip_estimator.ros.node\n"
            "import flexmanip_estimator.estimation.estimator\n"
            f"print(sorted(m for m in {OPTIONAL!r} if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, check=True, capture_output=True, text=True)
    assert out.stdout.strip() == "[]"


def test_suite_collects_without_the_optional_modules(tmp_path: Path) -> None:
    """Each optional module hidden (as on a ROS machine without pip extras): collection skips, never errors."""
    for name in OPTIONAL:
        (tmp_path / name).mkdir()
        (tmp_path / name / "__init__.py").write_text(
            f"raise ModuleNotFoundError('No module named {name} (hidden by the test)', name='{name}')\n")
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [str(tmp_path), os.environ.get("PYTHONPATH")])))
    res = subprocess.run([sys.executable, "-m", "pytest", "--collect-only", "-q", "-p", "no:hypothesispytest",
                          "-p", "no:cacheprovider", str(ROOT / "test")],
                         cwd=ROOT, env=env, capture_output=True, text=True, timeout=300, check=False)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-2000:]
    assert "error" not in res.stdout.splitlines()[-1], res.stdout[-3000:]
