"""Markdown table of the issue-19 targets from out/bench.json (this run and the run kept in it), for docs/benchmark.md.

``python bench/readme_table.py [out/bench.json]`` prints it; ``--write docs/benchmark.md`` adds it, dated, as
the first entry under that file's "## History" (newest first; the entries below are kept as they are).
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any

import run_all

HISTORY = "## History\n"


def _machine(res: dict[str, Any]) -> str:
    m = res.get("machine") or {}
    load = "/".join(f"{x:.1f}" for x in (m.get("loadavg_start") or [])[:1] + (m.get("loadavg_end") or [])[:1])
    return (f"{res.get('started', '?')}{' (--quick)' if res.get('quick') else ''} on {m.get('host', '?')}: "
            f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, Python {m.get('python', '?')}, "
            f"rclpy {m.get('rclpy', '?')} ({m.get('rmw', '?')}), numpy {m.get('numpy', '?')}; "
            f"1-min load average at start/end {load or '?'}")


def table(res: dict) -> str:
    """The machine line and the targets table of one ``run_all`` result (with its ``previous``)."""
    prev = res.get("previous") or {}
    now, before = run_all.headline(res), run_all.headline(prev) if prev else {}
    lines = [f"This run: {_machine(res)}.  ", f"Run before: {_machine(prev) if prev else 'none'}.", "",
             "| target (issue 19) | this run | target | verdict | run before |", "|---|---|---|---|---|"]
    for key, (label, want, ok_fn) in run_all.HEADLINE.items():
        got, text = now.get(key, (None, "-"))
        ok = None if got is None else ok_fn(got, now)
        lines.append(f"| {label} | {text} | {want.replace('<=', '≤').replace('>=', '≥')} | {run_all._verdict(ok)} | "
                     f"{before.get(key, (None, '-'))[1]} |")
    return "\n".join(lines)


def with_entry(doc: str, res: dict) -> str:
    """``doc`` (docs/benchmark.md) with this run's table as the first History entry."""
    if HISTORY not in doc:
        raise ValueError("no '## History' heading in the document")
    day = str(res.get("started", "?")).split(" ")[0]
    entry = f"### {day}: make bench\n\n{table(res)}\n\n"
    i = doc.index(HISTORY) + len(HISTORY)
    return doc[:i] + "\n" + entry + doc[i:].lstrip("\n")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("bench_json", nargs="?", default=str(run_all.common.ROOT / "out" / "bench.json"))
    ap.add_argument("--write", metavar="MD", default=None, help="add the table to this file's History")
    a = ap.parse_args(sys.argv[1:] if argv is None else argv)
    res = json.loads(Path(a.bench_json).read_text())
    if a.write:
        p = Path(a.write)
        p.write_text(with_entry(p.read_text(encoding="utf-8"), res), encoding="utf-8")
    else:
        print(table(res))
    return 0


if __name__ == "__main__":
    sys.exit(main())
