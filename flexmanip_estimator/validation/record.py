"""The committed validation record, ``docs/validation.md``: written from the JSON of a validation run.

``make validate`` (held-out half + static) and ``make validate-dev`` (development half + static) each
rewrite their own section of the file, between ``<!-- validation:<half>:begin/end -->`` markers, with the
commit and date the run was measured at. Nothing in that file's sections is edited by hand.
"""

from __future__ import annotations

import datetime as _dt
import subprocess
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[2]


def provenance() -> dict[str, Any]:
    """Commit (``+dirty`` when tracked files differ from it) and UTC date of a run, for its JSON."""
    def git(*args: str) -> str:
        try:
            return subprocess.run(["git", *args], cwd=ROOT, capture_output=True, text=True, timeout=10,
                                  check=True).stdout.strip()
        except (OSError, subprocess.SubprocessError):
            return ""

    commit = git("rev-parse", "--short=12", "HEAD") or "unknown"
    if git("status", "--porcelain", "--untracked-files=no"):
        commit += "+dirty"
    return {"commit": commit, "measured_at": _dt.datetime.now(_dt.timezone.utc).strftime("%Y-%m-%d %H:%M UTC")}
