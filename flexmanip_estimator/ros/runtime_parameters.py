"""The node's run-time parameter changes: applied in place where they can be, else the Estimator rebuilt.

``contact.*``, ``visualization.*``, ``log.throttle`` and ``diagnostics.*`` apply at once; ``max_input_age``
and ``estimator.*`` go to the estimator's ``reconfigure`` (buffers, filters and tare kept), or, if it
refuses them (filter settings), a new estimator is built, keeping the tare bias and restarting a tare in
progress. A base class of :class:`~flexmanip_estimator.ros.node.ContactForceEstimatorNode`, which sets
the attributes declared here.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from flexmanip_estimator.estimation.interface import ContactEstimator
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.ros.diagnostics import NodeCounters
from flexmanip_estimator.ros.outputs import ContactStateOutput, LinkView
from flexmanip_estimator.ros.parameters import check_set
from flexmanip_estimator.ros.throttle import Gate


class RuntimeParameters(Node):
    """The on-set / post-set parameter callbacks of the node (registered by its ``__init__``)."""

    rig: RigParams
    values: dict[str, Any]
    estimator: ContactEstimator
    counters: NodeCounters
    _factory: Callable[[RigParams, Mapping[str, Any]], ContactEstimator]
    _contact: ContactStateOutput
    _view: LinkView
    _gate: Gate
    _diag_timer: Any
    _tare_window: float

    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        return check_set(parameters)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        estimator = False
        for p in parameters:
            if p.name not in self.values:
                continue
            value = p.value
            self.values[p.name] = value
            if p.name == "max_input_age" or p.name.startswith("estimator."):
                estimator = True
            elif p.name.startswith("contact."):
                self._contact.configure(self.values)
            elif p.name.startswith("visualization."):
                self._view.configure(self.values)
            elif p.name == "log.throttle":
                self._gate.set_period(float(value))
            elif p.name == "diagnostics.period":
                self._diag_timer.timer_period_ns = int(float(value) * 1e9)
                self._diag_timer.reset()
            self.get_logger().info(f"parameter '{p.name}' set to {value!r}")
        if estimator:
            self._reconfigure_estimator()

    def _reconfigure_estimator(self) -> None:
        """Apply changed estimator settings in place if the Estimator allows, else rebuild it."""
        reconfigure = getattr(self.estimator, "reconfigure", None)
        if reconfigure is not None and reconfigure(self.values):
            self.get_logger().info("estimator settings applied live (buffers, filters and tare kept)")
            return
        self._rebuild_estimator()

    def _rebuild_estimator(self) -> None:
        """A new Estimator (filter settings changed), carrying the tare over.

        The mocap buffers and filters restart, so estimates pause for a few mocap samples. The tare
        bias is kept; a tare in progress starts again over its window (its samples so far were
        taken with the old settings' timing) and is reported as restarted, not as done.
        """
        old = self.estimator
        new = self._factory(self.rig, self.values)
        wm_old, wm_new = getattr(old, "wrench_map", None), getattr(new, "wrench_map", None)
        restarted = False
        if wm_old is not None and wm_new is not None:
            wm_new.bias = wm_old.bias
            wm_new.tare_samples = wm_old.tare_samples
            wm_new.tare_state = "done" if wm_old.tare_samples else "none"
            if wm_old.tare_state in ("armed", "running"):
                new.tare(self._tare_window)
                restarted = True
                self.counters.tare_restarts += 1
                self.counters.tare_restarted = True
        self.estimator = new
        self.get_logger().info("estimator rebuilt for the new filter settings (mocap buffers and filters restart; "
                               + ("the tare in progress restarted)" if restarted else "tare bias kept)"))
