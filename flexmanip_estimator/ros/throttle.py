"""A cheap per-key log throttle for the node's hot-path warnings."""

from __future__ import annotations

import math
import time
from typing import Any

from rclpy.node import Node


class Gate:
    """Per-key log throttle costing one dict lookup per suppressed call.

    rclpy's ``throttle_duration_sec`` inspects the caller's stack on *every* call, logged or
    not, which is far too slow for a 1-7 kHz callback (docs/benchmark.md). The logger is called
    only when due (still with ``throttle_duration_sec`` as a backstop, on a per-key child logger).
    """

    def __init__(self, node: Node, period_s: float) -> None:
        self._node = node
        self._last: dict[str, float] = {}
        self._loggers: dict[str, Any] = {}
        self.period_s = period_s

    def set_period(self, period_s: float) -> None:
        """Change the period (``log.throttle``)."""
        # rclpy refuses to change throttle parameters of an existing logging call site: new child loggers.
        self.period_s = period_s
        self._loggers.clear()

    def due(self, key: str) -> bool:
        """True (and restart the period) if ``key`` was last due more than a period ago."""
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < self.period_s:
            return False
        self._last[key] = now
        return True

    def warn(self, key: str, message: str) -> None:
        """Log ``message`` as a warning if ``key`` is due."""
        if not self.due(key):
            return
        logger = self._loggers.get(key)
        if logger is None:
            logger = self._loggers[key] = self._node.get_logger().get_child(key)
        if self.period_s > 0.0:
            logger.warning(message, throttle_duration_sec=0.9 * self.period_s)
        else:
            logger.warning(message)
