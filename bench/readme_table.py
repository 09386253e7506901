"""Markdown table of the issue-15 targets from out/bench.json (this run and the run kept in it), for the README.

``python bench/readme_table.py [out/bench.json]``
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import run_all


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    res = json.loads(Path(argv[0] if argv else run_all.common.ROOT / "out" / "bench.json").read_text())
    prev = res.get("previous") or {}
    now, before = run_all.headline(res), run_all.headline(prev) if prev else {}
    m = res["machine"]
    print(f"Machine: {m['cpu']}, {m['cores']} cores, Python {m['python']}, rclpy {m['rclpy']} ({m['rmw']}), "
          f"numpy {m['numpy']}; load average at start {m['loadavg_start'][0]:.2f}; run {res.get('started', '?')}, "
          f"run before {prev.get('started', '?')}.\n")
    print("| target (issue 15) | this run | target | verdict | run before |")
    print("|---|---|---|---|---|")
    for key, (label, want, ok_fn) in run_all.HEADLINE.items():
        got, text = now.get(key, (None, "-"))
        ok = None if got is None else ok_fn(got, now)
        print(f"| {label} | {text} | {want.replace('<=', '≤').replace('>=', '≥')} | {run_all._verdict(ok)} | "
              f"{before.get(key, (None, '-'))[1]} |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
