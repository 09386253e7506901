"""``make test`` runs every test folder exactly once: the computing ones on several processes, the live ones alone."""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def _list(name: str) -> list[str]:
    text = (REPO / "Makefile").read_text(encoding="utf-8").replace("\\\n", " ")
    m = re.search(rf"^{name}\s*:=\s*(.*)$", text, flags=re.M)
    assert m, f"no {name} in the Makefile"
    return m.group(1).split()


def _files(entries: list[str]) -> list[str]:
    """The test files an entry list runs: a folder's test_*.py, or a file itself."""
    out = []
    for e in entries:
        p = REPO / e
        assert p.exists(), e
        out += [str(f.relative_to(REPO)) for f in sorted(p.glob("test_*.py"))] if p.is_dir() else [e]
    return out


def test_every_test_file_runs_once() -> None:
    parallel, serial = _files(_list("TESTS_PARALLEL")), _files(_list("TESTS_SERIAL"))
    every = sorted(str(p.relative_to(REPO)) for p in REPO.glob("test/*/test_*.py"))
    assert sorted(parallel + serial) == every, sorted(set(every) ^ set(parallel + serial))
    assert not list(REPO.glob("test/test_*.py")), "a test file at the top of test/ would run in neither list"


def test_no_live_node_in_the_parallel_list() -> None:
    """Live nodes and players (ROS, timing) only run where nothing else of the suite runs beside them."""
    live = re.compile(r"^\s*(import rclpy|from rclpy|from helpers\.(ros|live_rig|player)|.*run_through_node)", re.M)
    for f in _files(_list("TESTS_PARALLEL")):
        if f.endswith("test_make_test.py"):  # its own pattern
            continue
        assert not live.search((REPO / f).read_text(encoding="utf-8")), f
