"""``make test`` runs every test folder exactly once: the computing ones on several processes, the live ones alone."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _list(name: str) -> list[str]:
    m = re.search(rf"^{name}\s*:=\s*(.*)$", (REPO / "Makefile").read_text(encoding="utf-8"), flags=re.M)
    assert m, f"no {name} in the Makefile"
    return m.group(1).split()


def test_every_test_folder_runs_once() -> None:
    parallel, serial = _list("TESTS_PARALLEL"), _list("TESTS_SERIAL")
    folders = sorted(str(p.parent.relative_to(REPO)) for p in REPO.glob("test/*/test_*.py"))
    assert sorted(parallel + serial) == sorted(set(folders)), (parallel, serial)
    assert not set(parallel) & set(serial)
    assert not list(REPO.glob("test/test_*.py")), "a test file at the top of test/ would run in neither list"


def test_no_live_node_in_the_parallel_folders() -> None:
    """Live nodes and players (ROS, timing) only run where nothing else of the suite runs beside them."""
    for folder in _list("TESTS_PARALLEL"):
        for f in (REPO / folder).glob("test_*.py"):
            text = f.read_text(encoding="utf-8")
            assert not re.search(r"^\s*(import rclpy|from rclpy|from helpers\.(ros|live_rig|player))", text, re.M), f
