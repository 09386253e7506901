"""Markdown table of the issue-19 targets from out/bench.json (this run and the run kept in it), for the README.

``python bench/readme_table.py [out/bench.json]``: the machine (host, CPU, cores, versions, load average at
the start and end of each run), then one row per target: this run, the target, the verdict, the run before.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any

import run_all


def _machine(res: dict[str, Any]) -> str:
    m = res.get("machine") or {}
    load = "/".join(f"{x:.1f}" for x in (m.get("loadavg_start") or [])[:1] + (m.get("loadavg_end") or [])[:1])
    return (f"{res.get('started', '?')}{' (--quick)' if res.get('quick') else ''} on {m.get('host', '?')}: "
            f"{m.get('cpu', '?')}, {m.get('cores', '?')} cores, Python {m.get('python', '?')}, "
            f"rclpy {m.get('rclpy', '?')} ({m.get('rmw', '?')}), numpy {m.get('numpy', '?')}; "
            f"1-min load average at start/end {load or '?'}")


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    res = json.loads(Path(argv[0] if argv else run_all.common.ROOT / "out" / "bench.json").read_text())
    prev = res.get("previous") or {}
    now, before = run_all.headline(res), run_all.headline(prev) if prev else {}
    print(f"This run: {_machine(res)}.  ")
    print(f"Run before: {_machine(prev) if prev else 'none'}.\n")
    print("| target (issue 19) | this run | target | verdict | run before |")
    print("|---|---|---|---|---|")
    for key, (label, want, ok_fn) in run_all.HEADLINE.items():
        got, text = now.get(key, (None, "-"))
        ok = None if got is None else ok_fn(got, now)
        print(f"| {label} | {text} | {want.replace('<=', '≤').replace('>=', '≥')} | {run_all._verdict(ok)} | "
              f"{before.get(key, (None, '-'))[1]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
