"""Ctrl-C and SIGTERM stop the node cleanly while it is busy: exit 0, no traceback.

CI once caught the EventsExecutor node exiting 1 on SIGINT: rclpy's handler let a
KeyboardInterrupt land inside a pybind11 call, which turned it into ``RuntimeError: Unable
to convert call argument``. Each case here floods the node at 5 kHz so that the signal lands
while a message is being taken, and repeats so a race has several chances to show.
"""

from __future__ import annotations

import os
import random
import signal
import threading
import time

import pytest
from helpers.ros import wait_for

rclpy = pytest.importorskip("rclpy")

from helpers.live_rig import Rig, spawn_node  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402

REPEATS = int(os.environ.get("FLEXMANIP_SIGNAL_REPEATS", "3"))


@pytest.fixture(scope="module")
def flood():
    """A rig publishing the at-rest inputs with a 5 kHz input wrench, in its own rclpy context."""
    ctx = rclpy.context.Context()
    rclpy.init(context=ctx)
    rig = Rig(context=ctx, ft_hz=5000.0, idle_unheard=True)  # flooding only a node that is up
    executor = SingleThreadedExecutor(context=ctx)
    executor.add_node(rig)
    spin = threading.Thread(target=executor.spin, daemon=True)
    spin.start()
    rig.start()
    try:
        yield rig
    finally:
        rig.stop()
        executor.shutdown()
        spin.join(5.0)
        rig.destroy_node()
        rclpy.try_shutdown(context=ctx)


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
@pytest.mark.parametrize("executor", ["single"])
def test_signal_while_flooded_exits_zero(flood, tmp_path, executor: str, sig: int) -> None:
    rnd = random.Random(f"{executor}{sig}")
    for attempt in range(REPEATS):
        t_spawn = time.time_ns()
        proc, output, reader = spawn_node(tmp_path / "params.yaml", executor)
        try:
            # stamped after the spawn: this node's estimates, not a backlog of the previous one's
            busy = wait_for(lambda t=t_spawn: len(flood.estimates_since(t)) > 200, timeout=30.0)
            assert busy, "the node never estimated:\n" + "".join(output)
            time.sleep(rnd.uniform(0.0, 0.3))
            proc.send_signal(sig)
            rc = proc.wait(15.0)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(5.0)
        reader.join(5.0)
        text = "".join(output)
        assert rc == 0, f"attempt {attempt}: exit {rc}\n{text}"
        assert "Traceback" not in text, f"attempt {attempt}:\n{text}"
