"""Helpers shared by the live-ROS tests."""

import time


def wait_for(pred, timeout: float, period: float = 0.02):
    """Poll ``pred`` until it returns something truthy or ``timeout`` s pass; return its last value."""
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        value = pred()
        if value:
            return value
        time.sleep(period)
    return pred()
