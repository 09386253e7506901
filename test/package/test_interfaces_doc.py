"""docs/interfaces.md documents the whole interface, and the repository refers to nothing outside it."""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

from flexmanip_estimator.params import PARAMETERS, SPECS, with_table

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "interfaces.md"


def test_parameter_table_is_the_generated_one() -> None:
    text = DOC.read_text(encoding="utf-8")
    assert with_table(text) == text, "run: python -m flexmanip_estimator.params docs/interfaces.md"
    for spec in PARAMETERS:
        assert f"| `{spec.name}` |" in text, spec.name


def test_every_default_topic_is_documented() -> None:
    text = DOC.read_text(encoding="utf-8")
    for name, spec in SPECS.items():
        if name.startswith("topics."):
            assert f"`{spec.default}` (`{name}`)" in text, name


def test_nothing_refers_outside_the_repository() -> None:
    files = subprocess.run(["git", "ls-files", "--cached", "--others", "--exclude-standard"], cwd=ROOT,
                           check=True, capture_output=True, text=True).stdout.split()
    outside = re.compile(r"\.\./shared|shared/contract|/work/|/home/|/root/")  # sibling trees, machine paths
    hits = []
    for rel in files:
        path = ROOT / rel
        if rel == "test/package/test_interfaces_doc.py" or not path.is_file() \
                or path.suffix in (".mcap", ".db3", ".png"):
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        hits += [f"{rel}:{i}" for i, line in enumerate(text.splitlines(), 1) if outside.search(line)]
    assert not hits, hits
