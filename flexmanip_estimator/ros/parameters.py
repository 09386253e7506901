"""ROS parameters of the node, declared from the one table in :mod:`flexmanip_estimator.params`.

Every :class:`~flexmanip_estimator.params.ParamSpec` becomes a ROS parameter with a
``ParameterDescriptor``: the description carries the unit, scalar ranges become a
``FloatingPointRange``/``IntegerRange`` (inclusive in ROS; an open bound such as
``body.mass > 0`` is stated in ``additional_constraints`` and enforced by
:meth:`ParamSpec.check`), and ``read_only`` marks the rig's structure.

Values from ``--ros-args --params-file F`` (and ``-p``) arrive as rclpy parameter overrides; the
node is created with ``automatically_declare_parameters_from_overrides=True`` so that they are
readable through the public API (``get_parameters_by_prefix``). Each is checked with
:meth:`ParamSpec.check` *before* the table's declaration replaces it, so that a params file that
writes ``mass: 1`` (a YAML integer) for a float parameter is accepted as 1.0 instead of being
refused by rclpy's static typing, and a bad value raises one
:class:`~flexmanip_estimator.params.ParamError` that names the parameter. Overrides not in the
table are reported and undeclared again.
"""

from __future__ import annotations

import sys
from collections.abc import Iterable
from typing import Any

from rcl_interfaces.msg import (
    FloatingPointRange,
    IntegerRange,
    ParameterDescriptor,
    ParameterType,
    SetParametersResult,
)
from rclpy.node import Node
from rclpy.parameter import Parameter

from flexmanip_estimator.params import PARAMETERS, SPECS, ParamError, ParamSpec, check_not_removed, validate

_TYPES = {
    "float": ParameterType.PARAMETER_DOUBLE,
    "int": ParameterType.PARAMETER_INTEGER,
    "bool": ParameterType.PARAMETER_BOOL,
    "str": ParameterType.PARAMETER_STRING,
    "float[]": ParameterType.PARAMETER_DOUBLE_ARRAY,
}

# Overrides that rclpy or ROS tooling set on any node; not ours, not unknown.
_ROS_OWNED_PREFIXES = ("use_sim_time", "qos_overrides.", "start_type_description_service")


def _constraints(spec: ParamSpec) -> str:
    parts: list[str] = []
    if spec.length is not None:
        parts.append(f"exactly {spec.length} elements")
    each = "each element " if spec.kind == "float[]" else ""
    if spec.low is not None:
        parts.append(f"{each}{'>' if spec.low_open else '>='} {spec.low:g}")
    if spec.high is not None:
        parts.append(f"{each}<= {spec.high:g}")
    if spec.choices:
        parts.append("one of: " + ", ".join(spec.choices))
    if not spec.read_only:
        parts.append("can be changed at run time")
    return "; ".join(parts)


def descriptor_for(spec: ParamSpec) -> ParameterDescriptor:
    """The ROS ParameterDescriptor of one table entry (type, description with unit, range, read_only)."""
    unit = f" [{spec.unit}]" if spec.unit else ""
    d = ParameterDescriptor(
        name=spec.name,
        type=_TYPES[spec.kind],
        description=f"{spec.description}{unit}",
        additional_constraints=_constraints(spec),
        read_only=spec.read_only,
    )
    if spec.kind == "float" and (spec.low is not None or spec.high is not None):
        d.floating_point_range = [
            FloatingPointRange(
                from_value=float(spec.low) if spec.low is not None else -sys.float_info.max,
                to_value=float(spec.high) if spec.high is not None else sys.float_info.max,
                step=0.0,
            )
        ]
    elif spec.kind == "int" and (spec.low is not None or spec.high is not None):
        d.integer_range = [
            IntegerRange(
                from_value=int(spec.low) if spec.low is not None else -(2**63),
                to_value=int(spec.high) if spec.high is not None else 2**63 - 1,
                step=1,
            )
        ]
    return d


def _to_ros(spec: ParamSpec, value: Any) -> Any:
    if spec.kind == "float[]":
        return [float(v) for v in value]
    if spec.kind == "float":
        return float(value)
    return value


def declare_from_table(node: Node, specs: Iterable[ParamSpec] = PARAMETERS) -> tuple[dict[str, Any], list[str]]:
    """Declare every parameter of the table on ``node``; return (validated flat values, unknown overrides).

    ``node`` must have been created with ``automatically_declare_parameters_from_overrides=True``
    (overrides are otherwise invisible to the public API and the defaults apply).
    Raises ParamError (naming the parameter) for an override of the wrong type or out of range, or removed.
    """
    overrides = {name: node.get_parameter(name).value for name in node.get_parameters_by_prefix("")
                 if not name.startswith(_ROS_OWNED_PREFIXES)}
    check_not_removed(overrides)  # a removed parameter fails the start, it is not ignored as unknown
    values: dict[str, Any] = {}
    for spec in specs:
        value = spec.default
        if spec.name in overrides:
            value = spec.check(overrides[spec.name])
            node.undeclare_parameter(spec.name)  # auto-declared with the type of the YAML value
        value = _to_ros(spec, value)
        node.declare_parameter(spec.name, value, descriptor_for(spec), ignore_override=True)
        values[spec.name] = value
    unknown = sorted(name for name in overrides if name not in SPECS)
    for name in unknown:
        node.undeclare_parameter(name)  # as without auto-declaration: ignored, not listed
    return validate(values), unknown


def check_set(parameters: list[Parameter]) -> SetParametersResult:
    """on-set-parameters callback body: refuse read-only and out-of-range values with the table's message."""
    for p in parameters:
        spec = SPECS.get(p.name)
        if spec is None:
            continue
        if spec.read_only:
            return SetParametersResult(
                successful=False, reason=f"parameter '{p.name}' is read-only (the rig's structure); restart the node"
            )
        try:
            spec.check(p.value)
        except ParamError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
    return SetParametersResult(successful=True)
