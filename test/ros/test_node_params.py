"""The node's ROS parameters (declared from params.py), run-time changes and the diagnostics it builds.

In-process, no spinning and no traffic: fast.
"""

from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticStatus  # noqa: E402
from rcl_interfaces.msg import ParameterType  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from std_srvs.srv import Trigger  # noqa: E402

from flexmanip_estimator.params import PARAMETERS, REBUILDS_ESTIMATOR, SPECS, ParamError, ParamSpec  # noqa: E402
from flexmanip_estimator.ros.node import ContactForceEstimatorNode  # noqa: E402
from flexmanip_estimator.ros.parameters import declare_from_table, descriptor_for  # noqa: E402


@pytest.fixture
def ros():
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


def make(ros, **kw):
    return ContactForceEstimatorNode(context=ros, **kw)


def test_every_table_parameter_declared_with_its_descriptor(ros) -> None:
    node = make(ros)
    try:
        for spec in PARAMETERS:
            assert node.has_parameter(spec.name), spec.name
            d = node.describe_parameter(spec.name)
            assert d.read_only == spec.read_only, spec.name
            if spec.unit:
                assert f"[{spec.unit}]" in d.description, spec.name
        mass = node.describe_parameter("body.mass")
        assert mass.type == ParameterType.PARAMETER_DOUBLE
        assert mass.floating_point_range[0].from_value == 0.0
        assert "> 0" in mass.additional_constraints
        age = node.describe_parameter("max_input_age")
        assert not age.read_only
        assert (age.floating_point_range[0].from_value, age.floating_point_range[0].to_value) == (0.0, 10.0)
        samples = node.describe_parameter("contact_point.auto_samples")
        assert samples.integer_range[0].from_value == 1
        assert node.describe_parameter("body.size").type == ParameterType.PARAMETER_DOUBLE_ARRAY
        assert node.get_parameter("body.mass").value == SPECS["body.mass"].default
    finally:
        node.destroy_node()


def test_integer_override_of_a_float_is_accepted(ros) -> None:
    node = make(ros, parameter_overrides=[Parameter("body.mass", value=2),
                                          Parameter("body.first_moment", value=[0, 0, 0])])
    try:
        assert node.get_parameter("body.mass").value == 2.0
        assert node.rig.body_mass == 2.0
        assert list(node.get_parameter("body.first_moment").value) == [0.0, 0.0, 0.0]
    finally:
        node.destroy_node()


@pytest.mark.parametrize(("name", "value"), [
    ("body.mass", -1.0), ("body.mass", "heavy"), ("body.size", [0.1, 0.1]), ("link.mode_shape", "wobbly"),
    ("max_input_age", 0.0), ("qos.inputs", "fast"), ("body.inertia", [1.0, 2.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]),
])
def test_bad_override_raises_naming_the_parameter(ros, name, value) -> None:
    with pytest.raises(ParamError, match=name.replace(".", r"\.")):
        make(ros, parameter_overrides=[Parameter(name, value=value)])


def test_unknown_override_reported(ros) -> None:
    node = rclpy.create_node("contact_force_estimator", context=ros,
                             parameter_overrides=[Parameter("body.mas", value=1.0)],
                             automatically_declare_parameters_from_overrides=True)
    try:
        _, unknown = declare_from_table(node)
        assert unknown == ["body.mas"]
    finally:
        node.destroy_node()


def test_run_time_changes_checked_and_applied(ros) -> None:
    node = make(ros)
    try:
        node.estimator.wrench_map.bias = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
        res = node.set_parameters([Parameter("max_input_age", value=0.2)])[0]
        assert res.successful, res.reason
        assert node.estimator.config.max_input_age == pytest.approx(0.2)
        assert list(node.estimator.wrench_map.bias) == [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]  # tare kept
        res = node.set_parameters([Parameter("max_input_age", value=20.0)])[0]
        assert not res.successful
        res = node.set_parameters([Parameter("body.mass", value=2.0)])[0]
        assert not res.successful and "read-only" in res.reason
        res = node.set_parameters([Parameter("diagnostics.period", value=0.5)])[0]
        assert res.successful, res.reason
        assert node._diag_timer.timer_period_ns == 500_000_000
        res = node.set_parameters([Parameter("log.throttle", value=0.1)])[0]
        assert res.successful, res.reason
        res = node.set_parameters([Parameter("tare.window", value=-1.0)])[0]
        assert not res.successful
    finally:
        node.destroy_node()


def test_descriptor_open_bound_in_constraints() -> None:
    d = descriptor_for(SPECS["link.length"])
    assert "> 0" in d.additional_constraints and d.read_only


def test_diagnostics_without_inputs_are_errors(ros) -> None:
    node = make(ros)
    try:
        arr = node.diagnostics()
        names = {s.name: s for s in arr.status}
        for human in ("body pose", "body twist", "arm markers", "input wrench"):
            st = names[f"contact_force_estimator: {human}"]
            # the default state filter runs without a twist and without markers
            optional = human in ("body twist", "arm markers")
            assert st.level == (DiagnosticStatus.OK if optional else DiagnosticStatus.ERROR)
            assert "no message received" in st.message and (not optional or "optional" in st.message)
            assert st.hardware_id == "flexmanip"
        est = names["contact_force_estimator: estimator"]
        assert est.level == DiagnosticStatus.ERROR
        keys = {kv.key for kv in est.values}
        assert {"estimates_published", "input_wrenches_dropped", "tare.state"} <= keys
    finally:
        node.destroy_node()


def _changed(spec: ParamSpec):
    """A valid value other than the default."""
    if spec.choices:
        return next(c for c in spec.choices if c != spec.default)
    if spec.kind == "str":
        return spec.default + "_other"
    if spec.kind == "bool":
        return not spec.default
    v = spec.default * 0.5 if spec.default else 0.01
    if spec.low is not None and v < spec.low:  # e.g. estimator.ft_gate_k (>= 5, default 6)
        v = 0.5 * (spec.low + spec.default)
    return v


ESTIMATOR_LIVE = [p.name for p in PARAMETERS
                  if not p.read_only and (p.name == "max_input_age" or p.name.startswith("estimator."))]


@pytest.mark.parametrize("name", ESTIMATOR_LIVE)
def test_estimator_settings_apply_in_place_unless_filters_change(ros, name) -> None:
    """What docs/interfaces.md says (params.REBUILDS_ESTIMATOR): only the filter settings rebuild; the tare stays."""
    node = make(ros)
    try:
        old = node.estimator
        old.wrench_map.bias = [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
        res = node.set_parameters([Parameter(name, value=_changed(SPECS[name]))])[0]
        assert res.successful, res.reason
        assert (node.estimator is old) == (name not in REBUILDS_ESTIMATOR), name
        assert list(node.estimator.wrench_map.bias) == [1.0, 2.0, 3.0, 0.1, 0.2, 0.3]
        assert node.estimator.config == node.estimator.config.from_params(node.values)
    finally:
        node.destroy_node()


def test_tare_in_progress_is_kept_or_restarted_never_reported_done(ros) -> None:
    node = make(ros)
    try:
        node._on_tare(None, Trigger.Response())
        wm = node.estimator.wrench_map
        assert wm.tare_state == "armed"
        assert node.set_parameters([Parameter("estimator.force_max", value=500.0)])[0].successful
        assert node.estimator.wrench_map is wm and wm.tare_state == "armed"  # applied in place: tare goes on
        assert node.set_parameters([Parameter("estimator.twist_cutoff", value=5.0)])[0].successful
        assert node.estimator.wrench_map is not wm
        assert node.estimator.wrench_map.tare_state == "armed"  # restarted, not "done"
        est = {s.name: s for s in node.diagnostics().status}["contact_force_estimator: estimator"]
        assert "tare armed (restarted after a parameter change)" in est.message
        assert {kv.key: kv.value for kv in est.values}["tare_restarts"] == "1"
    finally:
        node.destroy_node()


def test_contact_and_visualization_parameters_live(ros) -> None:
    node = make(ros)
    try:
        assert not node.set_parameters([Parameter("contact.normal", value=[0.0, 0.0, 0.0])])[0].successful
        assert not node.set_parameters([Parameter("contact.friction_coefficient", value=-0.1)])[0].successful
        assert not node.set_parameters([Parameter("visualization.rate", value=60.0)])[0].successful
        old = node.estimator
        for name, value in (("contact.normal", [0.0, 0.0, -0.5]), ("contact.friction_coefficient", 0.4),
                            ("contact.margin_warn", 1.0), ("visualization.enabled", False),
                            ("visualization.rate", 10.0)):
            res = node.set_parameters([Parameter(name, value=value)])[0]
            assert res.successful, (name, res.reason)
        assert node.estimator is old
        assert node._contact.normal == (0.0, 0.0, -1.0) and node._contact.mu == 0.4
        assert not node._view.enabled and node._view.period_ns == 100_000_000
    finally:
        node.destroy_node()


def test_only_the_estimate_and_the_inputs_carry_qos_event_handlers(ros) -> None:
    """Every QoS event handler is a waitable the executor walks in Python at each wake-up (~7 µs each): the
    optional outputs have none, the estimate publisher and the four input subscriptions keep rclpy's defaults
    (an incompatible controller or driver is still warned about on this node's side)."""
    node = make(ros)
    try:
        assert node._pub.event_handlers, "the estimate publisher lost its incompatible-QoS warning"
        for sub in node._subs:
            assert sub.event_handlers, sub.topic_name
        for pub in (node._contact_pub, node._sigma_pub, node._view_pub, node._diag_pub):
            assert pub.event_handlers == [], pub.topic_name
        handlers = {id(h) for p in node.publishers for h in p.event_handlers}
        handlers |= {id(h) for s in node.subscriptions for h in s.event_handlers}
        assert {id(w) for w in node.waitables} >= handlers
        assert len(handlers) == len(node._pub.event_handlers) + sum(len(s.event_handlers) for s in node._subs) + sum(
            len(p.event_handlers) for p in node.publishers if p.topic_name in ("/parameter_events", "/rosout"))
    finally:
        node.destroy_node()
