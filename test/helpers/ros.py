"""Helpers shared by the live-ROS tests."""

import signal
import subprocess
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


def stop_process(proc: subprocess.Popen, timeout: float = 15.0) -> None:
    """SIGINT a node subprocess still running, as Ctrl-C would; SIGKILL it if it does not exit in ``timeout`` s."""
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(5.0)
