"""A minimal progress bar on stderr (no dependency), throttled to a few updates per second."""

from __future__ import annotations

import sys
import time
from typing import TextIO


class Progress:
    """``Progress(total, enabled)``; ``update(done)`` redraws at most every ``interval_s``; ``close()``."""

    def __init__(self, total: float, enabled: bool, *, label: str = "replay", unit: str = "s",
                 stream: TextIO | None = None, interval_s: float = 0.2) -> None:
        self.total = max(float(total), 1e-9)
        self.enabled = enabled
        self.label = label
        self.unit = unit
        self.stream = stream or sys.stderr
        self.interval_s = interval_s
        self._last = 0.0
        self._t0 = time.monotonic()
        self._drawn = False

    def update(self, done: float) -> None:
        """Report progress ``done`` (same unit as ``total``)."""
        if not self.enabled:
            return
        now = time.monotonic()
        if now - self._last < self.interval_s:
            return
        self._last = now
        frac = min(max(done / self.total, 0.0), 1.0)
        width = 30
        bar = "#" * int(frac * width)
        elapsed = now - self._t0
        eta = elapsed * (1 - frac) / frac if frac > 1e-6 else float("nan")
        self.stream.write(f"\r{self.label} [{bar:<{width}}] {100 * frac:5.1f}% "
                          f"{done:.1f}/{self.total:.1f} {self.unit}  eta {eta:4.0f} s ")
        self.stream.flush()
        self._drawn = True

    def close(self) -> None:
        """End the bar's line."""
        if self.enabled and self._drawn:
            self.stream.write("\n")
            self.stream.flush()


def want_progress(flag: bool | None, duration_s: float, *, min_duration_s: float = 3.0,
                  stream: TextIO | None = None) -> bool:
    """Show a bar if forced (``flag``), else only on a TTY and for bags longer than ``min_duration_s``."""
    if flag is not None:
        return flag
    stream = stream or sys.stderr
    try:
        tty = stream.isatty()
    except (AttributeError, ValueError):
        tty = False
    return tty and duration_s > min_duration_s
