"""The package's shape that issue 19 fixed: small ROS modules, main and node not importing each other."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[2] / "flexmanip_estimator"
MAX_ROS_LINES = 400


@pytest.mark.parametrize("path", sorted((PKG / "ros").glob("*.py")), ids=lambda p: p.name)
def test_no_ros_module_over_400_lines(path: Path) -> None:
    n = len(path.read_text(encoding="utf-8").splitlines())
    assert n <= MAX_ROS_LINES, f"ros/{path.name}: {n} lines (split it: the node is thin plumbing)"


def _imports(path: Path) -> set[str]:
    out: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.ImportFrom) and node.module:
            out.add(node.module)
            out.update(f"{node.module}.{a.name}" for a in node.names)
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names)
    return out


def test_node_does_not_import_main() -> None:
    """ros/main.py imports the node; the node never imports main (one way only)."""
    assert not any(m.endswith("ros.main") for m in _imports(PKG / "ros" / "node.py"))
    assert any(m.startswith("flexmanip_estimator.ros.") for m in _imports(PKG / "ros" / "main.py"))
