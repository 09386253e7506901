"""docs/benchmark.md holds the benchmark's method and history; bench/readme_table.py adds a run to it (issue 22)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "benchmark.md"


@pytest.fixture()
def readme_table(monkeypatch: pytest.MonkeyPatch):
    monkeypatch.syspath_prepend(str(ROOT / "bench"))
    import readme_table as mod

    yield mod
    for name in ("readme_table", "run_all", "common"):
        sys.modules.pop(name, None)


def test_a_new_run_becomes_the_first_history_entry(readme_table, monkeypatch: pytest.MonkeyPatch) -> None:
    doc = DOC.read_text(encoding="utf-8")
    monkeypatch.setattr(readme_table, "table", lambda res: "Machine: test.\n\n| target | this run |")
    new = readme_table.with_entry(doc, {"started": "2027-01-02 10:00"})
    history = new.split(readme_table.HISTORY, 1)[1]
    assert history.lstrip().startswith("### 2027-01-02: make bench\n\nMachine: test.")
    assert history.count("### ") == doc.split(readme_table.HISTORY, 1)[1].count("### ") + 1  # nothing lost


def test_bench_readme_points_at_the_doc() -> None:
    text = (ROOT / "bench" / "README.md").read_text(encoding="utf-8")
    assert "docs/benchmark.md" in text and len(text.splitlines()) <= 5
    for script in ("bench_core.py", "bench_callbacks.py", "bench_live.py", "bench_replay.py", "run_all.py"):
        assert f"bench/{script}" in DOC.read_text(encoding="utf-8"), script
