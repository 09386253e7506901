"""The node's process: init rclpy, build the node, spin until SIGINT/SIGTERM (for :mod:`.main` and :mod:`.node`).

Executor: ``SingleThreadedExecutor``; the node's callbacks drain every input per wake-up
(:mod:`.drain`). No MultiThreadedExecutor: the Estimator is sequential by nature (every input
updates one state) and the GIL would serialise it anyway; one thread also needs no locks.
The measurements behind the choice are in bench/ (``bench_live.py``) and the README.
"""

from __future__ import annotations

import signal
import sys
from collections.abc import Callable
from types import FrameType

import rclpy
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.signals import SignalHandlerOptions

from flexmanip_estimator.params import NODE_NAME, ParamError


class StopOnSignal:
    """SIGINT/SIGTERM set a flag that the spin loop checks; a second signal raises KeyboardInterrupt.

    rclpy's own handler lets Python raise KeyboardInterrupt wherever the main thread is; inside a
    pybind11 call the pending exception turns into ``RuntimeError: Unable to convert call
    argument``, a traceback and exit 1 (seen in CI). A flag only ever stops the node between two
    wake-ups.
    """

    def __init__(self) -> None:
        self.stop = False
        self.executor: SingleThreadedExecutor | None = None
        self._previous = {sig: signal.signal(sig, self) for sig in (signal.SIGINT, signal.SIGTERM)}

    def __call__(self, signum: int, frame: FrameType | None) -> None:
        """The signal handler."""
        if self.stop:  # a second Ctrl-C: the user wants out now
            raise KeyboardInterrupt
        self.stop = True
        if self.executor is not None:
            self.executor.wake()  # return from the executor's wait now, not at the next timeout

    def restore(self) -> None:
        """Put the previous handlers back."""
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def load_kernels() -> None:
    """Compile or load the estimation kernels now, and log how (one INFO line: count, time, warm or cold, cache)."""
    from flexmanip_estimator.estimation.kernel.jit import load_info

    rclpy.logging.get_logger(NODE_NAME).info(load_info().describe())


def run(make_node: Callable[[], Node], args: list[str] | None = None) -> int:
    """Spin ``make_node()``; exit 0 on SIGINT/SIGTERM, 1 with one line on a bad parameter, 2 if rclpy cannot start."""
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:
        print(f"{NODE_NAME}: cannot start: {str(exc).strip().splitlines()[0]}", file=sys.stderr)
        return 2
    stopper = StopOnSignal()
    node = None
    try:
        load_kernels()  # before the node subscribes: no message waits for a compilation
        try:
            node = make_node()
        except ParamError as exc:
            rclpy.logging.get_logger(NODE_NAME).fatal(f"invalid parameter: {exc}")
            return 1
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        stopper.executor = executor
        # spin_once in a loop, not spin(): the loop is where the stop flag is seen. No timeout: rclpy builds
        # a timer for every wait with one (measured, docs/benchmark.md); the node's poll timer wakes the loop
        # at least every POLL_PERIOD_S, and a signal wakes it at once (executor.wake()).
        while not stopper.stop and rclpy.ok():
            executor.spin_once()
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
        stopper.restore()
    return 0
