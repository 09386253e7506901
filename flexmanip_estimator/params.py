"""One table of every ROS parameter of the estimator: name, default, unit, range, meaning.

The node declares its parameters from this table, the replay and the simulator
read params files through it, and a test checks that ``config/*.yaml`` matches
it, and ``docs/interfaces.md`` carries it as :func:`markdown_table` prints it (a
test checks that too). A params file is the usual ``/**: ros__parameters:`` (or
``<node>: ros__parameters:``) YAML whose nested keys are these dotted names.
No ROS import here.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import yaml

NODE_NAME = "contact_force_estimator"
# Top key of the shipped params files: ROS applies ``/**`` to the node under any namespace (a file keyed
# by the node name is silently ignored by a namespaced node).
PARAMS_KEY = "/**"


class ParamError(ValueError):
    """A parameter is missing, of the wrong type or out of its range; names it."""


@dataclass(frozen=True)
class ParamSpec:
    """One parameter: its dotted name, default, unit and admissible range.

    ``kind`` is one of ``float``, ``int``, ``bool``, ``str``, ``float[]``.
    ``length`` fixes the length of a ``float[]`` (``None``: any length >= 1).
    ``low``/``high`` bound a number or every element of an array (inclusive
    unless ``low_open``). ``choices`` restricts a ``str``. ``nonzero`` refuses a
    ``float[]`` of (near) zero length (a direction). ``read_only`` marks the rig's
    structure, which cannot change at run time.
    """

    name: str
    default: Any
    kind: str
    unit: str
    description: str
    low: float | None = None
    high: float | None = None
    low_open: bool = False
    length: int | None = None
    choices: tuple[str, ...] = ()
    read_only: bool = True
    nonzero: bool = False

    def check(self, value: Any) -> Any:
        """Return ``value`` coerced to this parameter's kind, or raise ParamError."""
        where = f"parameter '{self.name}'"
        if self.kind == "bool":
            if not isinstance(value, bool):
                raise ParamError(f"{where} must be true or false, got {value!r}")
            return value
        if self.kind == "str":
            if not isinstance(value, str):
                raise ParamError(f"{where} must be a string, got {value!r}")
            if self.choices and value not in self.choices:
                raise ParamError(f"{where} must be one of {list(self.choices)}, got {value!r}")
            return value
        if self.kind == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ParamError(f"{where} must be an integer, got {value!r}")
            self._check_range(float(value), where)
            return value
        if self.kind == "float":
            return self._number(value, where)
        if self.kind == "float[]":
            if isinstance(value, str | bytes) or not hasattr(value, "__len__"):
                raise ParamError(f"{where} must be a list of numbers, got {value!r}")
            values = [self._number(v, f"{where}[{i}]") for i, v in enumerate(value)]
            if self.length is not None and len(values) != self.length:
                raise ParamError(f"{where} must have {self.length} elements, got {len(values)}")
            if not values:
                raise ParamError(f"{where} must not be empty")
            if self.nonzero and not math.sqrt(sum(v * v for v in values)) > 1e-6:
                raise ParamError(f"{where} must not be a zero vector, got {values}")
            return values
        raise AssertionError(self.kind)

    def _number(self, value: Any, where: str) -> float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ParamError(f"{where} must be a number, got {value!r}")
        x = float(value)
        if not math.isfinite(x):
            raise ParamError(f"{where} must be finite, got {value!r}")
        self._check_range(x, where)
        return x

    def _check_range(self, x: float, where: str) -> None:
        if self.low is not None and (x <= self.low if self.low_open else x < self.low):
            op = ">" if self.low_open else ">="
            raise ParamError(f"{where} must be {op} {self.low:g} {self.unit}, got {x:g}".rstrip())
        if self.high is not None and x > self.high:
            raise ParamError(f"{where} must be <= {self.high:g} {self.unit}, got {x:g}".rstrip())


def _p(name: str, default: Any, kind: str, unit: str, description: str, **kw: Any) -> ParamSpec:
    return ParamSpec(name, default, kind, unit, description, **kw)


# The seed paper's rig (UTS Data Arena mock-up) is the default.
PARAMETERS: tuple[ParamSpec, ...] = (
    # --- body -------------------------------------------------------------
    _p("body.mass", 1.377, "float", "kg", "mass m_r of the rigid body", low=0.0, low_open=True),
    _p("body.size", [0.171, 0.121, 0.110], "float[]", "m", "body size Lx, Ly, Lz; the link root is at [0, 0, Lz/2]",
       length=3, low=0.0, low_open=True),
    _p("body.inertia", [0.0041, 0.0, 0.0, 0.0, 0.0061, 0.0, 0.0, 0.0, 0.0068], "float[]", "kg m^2",
       "inertia tensor I_r of the body about the body origin, 3x3 row-major (symmetric positive definite)",
       length=9),
    _p("body.first_moment", [0.0, 0.0, 0.0], "float[]", "kg m",
       "first moment S_r = m_r * (centre of mass offset from the body origin), body axes", length=3),
    # --- link -------------------------------------------------------------
    _p("link.length", 0.252, "float", "m", "length L_a of the flexible link", low=0.0, low_open=True),
    _p("link.diameter", 0.008, "float", "m", "diameter of the flexible link", low=0.0, low_open=True),
    _p("link.flexural_rigidity", 6.8e-4, "float", "N m^2", "flexural rigidity EI of the link", low=0.0, low_open=True),
    _p("link.mode_shape", "clamped_free", "str", "",
       "assumed first mode phi(s), phi(L_a) = 1: clamped_free (Euler-Bernoulli cantilever eigenmode, the paper), "
       "cubic (static tip-load shape), tensioned (static shape of the clamped link under the current axial "
       "tension, adapted each sample)", choices=("clamped_free", "cubic", "tensioned")),
    _p("link.axial_shortening", "second_order", "str", "",
       "axial shortening u(s) of the bent link: second_order (the paper's eq. 5, u = -q^2/2 * int phi'^2) or "
       "exact (inextensibility of the assumed shape, u = int (sqrt(1 - q^2 phi'^2) - 1), our extension; "
       "better at large bending q/L)", choices=("second_order", "exact")),
    _p("link.mass", 0.0152, "float", "kg",
       "distributed mass of the link (the end-effector's is link.tip_mass; before link.inertia this was link + "
       "end-effector, move an end-effector's share to link.tip_mass); its weight, and with link.inertia its "
       "inertia, enter the model (0 reproduces the paper)", low=0.0),
    _p("link.tip_mass", 0.0, "float", "kg",
       "point mass of the end-effector at the link's tip; its weight, and with link.inertia its inertia, "
       "enter the model", low=0.0),
    _p("link.inertia", True, "bool", "",
       "true: the kinetic energy of the link's distributed mass and of the tip mass enters the equations of "
       "motion (mass-matrix coupling of body and link, velocity-product terms; our extension, docs/model.md); "
       "false: their weight only, as in the paper's massless-link model"),
    # --- contact point ----------------------------------------------------
    _p("contact_point.auto", False, "bool", "", "true: P_C is the mean tip marker over the first auto_samples"),
    _p("contact_point.position", [0.0, 0.0, 0.307], "float[]", "m", "contact point P_C in world", length=3),
    _p("contact_point.auto_samples", 100, "int", "samples",
       "tip-marker samples averaged for contact_point.auto (the fit baseline); the filter starts from the "
       "first tip marker and refines P_C with every marker sample", low=1, high=100000),
    _p("contact_point.sigma", 5.0e-4, "float", "m",
       "prior standard deviation of a given contact_point.position; markers, when present, refine P_C "
       "from it online (without markers P_C is used as given)", low=0.0, low_open=True, high=0.1),
    # --- sensors ----------------------------------------------------------
    _p("input_ft.pose_in_body", [0.0, 0.0, -0.085, 0.0, 0.0, 0.0, 1.0], "float[]", "m, quaternion",
       "pose of the handle F/T sensor frame in body: x y z qx qy qz qw", length=7),
    _p("markers.arclengths", [0.252, 0.126], "float[]", "m",
       "arclength s along the link of poses[0], poses[1], ... of the marker PoseArray", low=0.0, low_open=True),
    _p("gravity", [0.0, 0.0, -9.81], "float[]", "m/s^2", "gravity g in world", length=3),
    # --- frames and topics ------------------------------------------------
    _p("frames.world", "world", "str", "", "frame_id of the world (inertial) frame"),
    _p("frames.body", "body", "str", "", "frame_id of the body-fixed frame"),
    _p("output_frame", "world", "str", "",
       "axes of the published estimate: world (frame_id frames.world) or body (frame_id frames.body, lambda "
       "rotated into body axes by the estimator's own body rotation at the wrench's stamp). ~/contact_state, "
       "~/visualization and the replay stay in world",
       choices=("world", "body")),
    _p("topics.body_pose", "/flexmanip/body/pose", "str", "", "geometry_msgs/PoseStamped of body in world"),
    _p("topics.body_twist", "/flexmanip/body/twist", "str", "", "geometry_msgs/TwistStamped, body or world axes"),
    _p("topics.markers", "/flexmanip/arm/markers", "str", "", "geometry_msgs/PoseArray of link markers in world"),
    _p("topics.input_wrench", "/flexmanip/input_wrench", "str", "", "geometry_msgs/WrenchStamped of the handle F/T"),
    _p("topics.estimate", "/flexmanip/contact_wrench/estimate", "str", "", "estimated contact WrenchStamped (out)"),
    _p("max_input_age", 0.05, "float", "s",
       "how stale pose/twist/markers may be at an F/T stamp before the node stops publishing", low=0.0,
       low_open=True, high=10.0, read_only=False),
    # --- node (ros/node.py only: QoS, ~/tare, /diagnostics, logging) -------------
    _p("qos.inputs", "sensor_data", "str", "",
       "QoS of the four input subscriptions: sensor_data (best effort, keep last; matches every publisher) "
       "or reliable (keep last; a best-effort publisher then does not connect)", choices=("sensor_data", "reliable")),
    _p("qos.depth", 100, "int", "messages",
       "keep-last depth of each input subscription (100: rides out scheduling stalls of ~0.1 s at 1 kHz)",
       low=1, high=100000),
    _p("qos.estimate_depth", 100, "int", "messages",
       "keep-last depth of the reliable estimate publisher", low=1, high=100000),
    _p("executor", "single", "str", "",
       "rclpy executor: single (SingleThreadedExecutor, draining every input per wake-up; the only choice: "
       "the EventsExecutor missed input wrenches at every rate, docs/benchmark.md)",
       choices=("single",)),
    _p("tare.window", 0.5, "float", "s", "averaging window of the input F/T tare started by the ~/tare service",
       low=0.0, low_open=True, high=60.0, read_only=False),
    _p("diagnostics.period", 1.0, "float", "s", "publishing period of /diagnostics", low=0.05, high=60.0,
       read_only=False),
    _p("diagnostics.hardware_id", "flexmanip", "str", "", "hardware_id of the node's DiagnosticStatus entries",
       read_only=False),
    _p("diagnostics.residual_warn", 0.01, "float", "m",
       "WARN when the RMS marker-fit residual exceeds this", low=0.0, low_open=True, read_only=False),
    _p("diagnostics.cond_warn", 1.0e8, "float", "",
       "WARN when the condition number of the constrained solve exceeds this", low=1.0, read_only=False),
    _p("diagnostics.reject_warn", 0.05, "float", "",
       "WARN when more than this fraction of an input's messages in a diagnostics period was rejected",
       low=0.0, high=1.0, read_only=False),
    _p("diagnostics.ft_fault_warn", 0.01, "float", "",
       "WARN when more than this fraction of the F/T samples in a diagnostics period was held by the F/T fault "
       "gate (estimator.ft_gate)", low=0.0, high=1.0, read_only=False),
    _p("log.throttle", 2.0, "float", "s", "minimum interval between repeated warnings of the same kind",
       low=0.0, high=3600.0, read_only=False),
    # --- estimator (estimation/: validation, filters, alignment; issue 4) ---------
    _p("estimator.input_ft_frame", "handle_ft", "str", "",
       "frame_id the input WrenchStamped must carry (else rejected: bad_frame)", read_only=False),
    _p("estimator.twist_cutoff", 10.0, "float", "Hz",
       "bandwidth of the causal tracking low-pass on the mocap twist (0 = off); 10 Hz halves 0.07 m/s "
       "finite-difference noise at 240 Hz while tracking motion up to ~3 Hz", low=0.0, high=1000.0,
       read_only=False),
    _p("estimator.ab_rate_cutoff", 15.0, "float", "Hz",
       "bandwidth of the Kalman tracking differentiator giving the modal rates (a_dot, b_dot) from the "
       "fitted (a, b)", low=0.0, low_open=True, high=1000.0, read_only=False),
    _p("estimator.ab_rate_model", "ca", "str", "",
       "model of that differentiator: ca (constant acceleration, third-order loop, 0.1 ms rate lag at "
       "15 Hz) or cv (constant velocity, second-order loop, rate lag sqrt(2)/(2 pi f) - dt/2)",
       choices=("ca", "cv"), read_only=False),
    _p("estimator.q_eps", 1.0e-3, "float", "m",
       "below this modal amplitude q, alpha is undefined and held at its last defined value", low=0.0,
       read_only=False),
    _p("estimator.marker_residual_max", 5.0e-3, "float", "m",
       "reject a marker fit (out_of_reach) when a marker is this far beyond the link's reach or off the fit",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.quat_norm_tol", 1.0e-2, "float", "",
       "pose quaternions with | |q| - 1 | above this are rejected (bad_quaternion), else normalised",
       low=0.0, low_open=True, high=0.5, read_only=False),
    _p("estimator.future_tolerance", 0.5, "float", "s",
       "reject a stamp more than this ahead of the newest stamp seen (future_stamp)", low=0.0, low_open=True,
       read_only=False),
    _p("estimator.time_reset_threshold", 1.0, "float", "s",
       "a stamp this far behind its own stream's last (bag loop, sim reset) resets buffers and filters (time_reset)",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.position_max", 100.0, "float", "m", "largest admissible |position| of pose and markers",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.linear_velocity_max", 20.0, "float", "m/s", "largest admissible |linear twist|",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.angular_velocity_max", 50.0, "float", "rad/s", "largest admissible |angular twist|",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.force_max", 2000.0, "float", "N", "largest admissible |input force|", low=0.0,
       low_open=True, read_only=False),
    _p("estimator.torque_max", 200.0, "float", "N m", "largest admissible |input torque|", low=0.0,
       low_open=True, read_only=False),
    _p("estimator.cond_max", 1.0e10, "float", "",
       "reject a solve whose condition number exceeds this (ill_conditioned)", low=1.0, read_only=False),
    _p("estimator.ab_noise_ref", 4.0e-4, "float", "m",
       "noise of the fitted (a, b) at which estimator.ab_rate_cutoff holds for 240 Hz markers (typical optical "
       "mocap: 0.2 mm, 0.05 deg give ~0.4 mm). The noise is estimated online and the Kalman filter keeps its "
       "process noise, so noisier or slower markers get a lower bandwidth ~ (sigma^2 dt)^(-1/6). 0: fixed "
       "bandwidth", low=0.0, high=0.1, read_only=False),
    _p("estimator.lag_pose", 0.0, "float", "s",
       "alignment lag of the pose: an estimate at F/T stamp t uses only poses captured at or before t - lag, "
       "extrapolated to t. 0: whatever has arrived. Above the mocap transport delay, estimates no longer depend "
       "on the order in which topics arrive (the live node then equals the bag replay)", low=0.0, high=1.0,
       read_only=False),
    _p("estimator.lag_twist", 0.0, "float", "s",
       "alignment lag of the twist (see estimator.lag_pose); a tracker's finite-difference twist is stamped "
       "mid-window and arrives later than its pose", low=0.0, high=1.0, read_only=False),
    _p("estimator.lag_markers", 0.0, "float", "s", "alignment lag of the link markers (see estimator.lag_pose)",
       low=0.0, high=1.0, read_only=False),
    _p("estimator.mocap_lag", -1.0, "float", "s",
       "filter: an estimate at F/T stamp t uses mocap samples stamped at or before t - lag and predicts the rest "
       "with the model; negative: measured online (largest mocap arrival delay seen + 2 ms, in 5 ms steps), so "
       "that live and replayed estimates agree. Supported up to 0.5 s: the error grows with the open-loop "
       "horizon (bundled bags, lateral RMSE against the true force 5-6 mN at 0.02 s, 15-17 mN at 0.25 s, "
       "17-18 mN at 0.4 s) and so does the cost (every mocap sample re-solves the model at each F/T stamp of "
       "the lag, about 0.75 s of CPU per s of bags/vigorous at 0.4 s)", low=-1.0, high=0.5, read_only=False),
    _p("estimator.mocap_lag_max", 0.03, "float", "s", "cap of the measured mocap lag", low=0.0, high=0.5,
       read_only=False),
    _p("estimator.warmup_rate_sigma", 0.1, "float", "m/s",
       "filter: no estimate until the standard deviation of the modal rates (a_dot, b_dot) is below this",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.warmup_angular_sigma", 0.15, "float", "rad/s",
       "filter: no estimate until the standard deviation of the body rate omega is below this",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.warmup_contact_sigma", 1.0e-3, "float", "m",
       "filter: no estimate until the standard deviation of an estimated P_C is below this",
       low=0.0, low_open=True, read_only=False),
    _p("estimator.input_smoothing", True, "bool", "",
       "filter: smooth the input F/T with self-tuning constant-velocity Kalman filters (noise measured "
       "online); the link cannot stretch, so F/T noise would otherwise land in lambda_z", read_only=False),
    # the F/T fault gate (issue 20; kernel/smoother.py): spikes, dropped (zero), frozen (repeated), non-finite
    # and out-of-range packets are predicted across instead of reaching lambda
    _p("estimator.ft_gate", True, "bool", "",
       "F/T fault gate: a sample the smoother's prediction and the measured noise cannot explain is not used "
       "(lambda is predicted across it and the sample counted in /diagnostics); needs input_smoothing",
       read_only=False),
    _p("estimator.ft_gate_k", 6.0, "float", "sigma",
       "F/T gate: a channel is held when its innovation exceeds k sigma of the smoother's innovation (measured "
       "noise + the filter's own uncertainty) plus the rate allowance; >= 5: a sample within 5 sigma of the "
       "noise is always used", low=5.0, high=100.0, read_only=False),
    _p("estimator.ft_gate_force_rate", 100.0, "float", "N/s",
       "F/T gate: the force change per second a sample may add beyond the prediction without being held "
       "(0.1 N at 1 kHz); faster changes are held and accepted once they persist for ft_gate_burst",
       low=0.0, high=1.0e6, read_only=False),
    _p("estimator.ft_gate_torque_rate", 10.0, "float", "N m/s",
       "F/T gate: the same for the torque channels", low=0.0, high=1.0e5, read_only=False),
    _p("estimator.ft_gate_burst", 0.003, "float", "s",
       "F/T gate: the longest run of held samples rejected as a fault; a change that lasts longer is a real "
       "step and is accepted (the confirmation delay at a true step)", low=0.0, high=0.05, read_only=False),
    _p("estimator.ft_force_range", 0.0, "float", "N",
       "F/T gate: the sensor's force range per channel; a channel at or beyond it is saturated and held "
       "(0: unknown, estimator.force_max is used)", low=0.0, read_only=False),
    _p("estimator.ft_torque_range", 0.0, "float", "N m",
       "F/T gate: the sensor's torque range per channel (0: unknown, estimator.torque_max is used)", low=0.0,
       read_only=False),
    _p("estimator.buffer_size", 512, "int", "samples", "ring-buffer length per mocap stream", low=4,
       high=1000000),
    # --- contact state and visualization (ros/outputs.py; nothing in the estimator) -----------
    _p("contact.normal", [0.0, 0.0, 1.0], "float[]", "",
       "outward normal n of the contact surface in world (normalised by the node): ~/contact_state has "
       "F_n = -lambda.n. [0, 0, 1]: a floor; the hanging rig's stand underside is [0, 0, -1]",
       length=3, low=-1.0, high=1.0, nonzero=True, read_only=False),
    _p("contact.friction_coefficient", 0.0, "float", "",
       "Coulomb friction coefficient mu of the contact; 0: no friction-cone margin (z of ~/contact_state is 0)",
       low=0.0, high=10.0, read_only=False),
    _p("contact.margin_warn", 0.5, "float", "N",
       "WARN in /diagnostics when mu > 0 and the friction-cone margin mu F_n - |F_t| falls below this",
       low=-1000.0, high=1000.0, read_only=False),
    _p("visualization.enabled", True, "bool", "",
       "publish ~/visualization (MarkerArray: link centreline, markers, contact point, lambda, input force)",
       read_only=False),
    _p("visualization.rate", 30.0, "float", "Hz",
       "highest ~/visualization rate, by estimate stamp (at most one MarkerArray per 1/rate s)",
       low=0.0, low_open=True, high=30.0, read_only=False),
)

SPECS: dict[str, ParamSpec] = {p.name: p for p in PARAMETERS}

# Parameters that were removed, with what replaces them: setting one is an error that says so (not ignored).
REMOVED: dict[str, str] = {
    "estimator.state": "the per-sample marker fit is now the baseline flexmanip_estimator.baselines.fit.FitEstimator "
                       "(flexmanip-replay --fit / python -m flexmanip_estimator.validation --variants fit); "
                       "the Estimator always runs the state filter",
}


def defaults() -> dict[str, Any]:
    """Every parameter at its default, as a flat dict of dotted names."""
    return {p.name: p.default for p in PARAMETERS}


def flatten(tree: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """Nested YAML mapping -> flat dict of dotted names."""
    flat: dict[str, Any] = {}
    for key, value in tree.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            flat.update(flatten(value, name + "."))
        else:
            flat[name] = value
    return flat


def check_not_removed(names: Iterable[str]) -> None:
    """Raise ParamError (one line: what replaces it) for the first removed parameter among ``names``."""
    for name in names:
        if name in REMOVED:
            raise ParamError(f"parameter '{name}' was removed: {REMOVED[name]}")


def validate(values: Mapping[str, Any], *, allow_unknown: bool = False) -> dict[str, Any]:
    """Defaults overlaid with ``values``, each checked; raise ParamError naming the first bad one."""
    out = defaults()
    check_not_removed(values)
    for name, value in values.items():
        spec = SPECS.get(name)
        if spec is None:
            if allow_unknown:
                out[name] = value
                continue
            raise ParamError(f"unknown parameter '{name}'")
        out[name] = spec.check(value)
    return out


def load_params_file(path: str | Path, node_name: str = NODE_NAME) -> dict[str, Any]:
    """Read a ROS 2 params file (safe YAML loader) -> flat, validated dict of dotted names.

    Accepts the ``/**: ros__parameters:`` section, or ``<node_name>:`` / ``/<node_name>:`` as ROS does.
    """
    path = Path(path)
    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except (OSError, yaml.YAMLError) as exc:
        raise ParamError(f"cannot read params file {path}: {exc}") from None
    section = params_section(doc, node_name)
    if section is None:
        raise ParamError(f"params file {path} has no '{PARAMS_KEY}: ros__parameters:' (or '{node_name}:') section")
    return validate(flatten(section))


def params_section(doc: Any, node_name: str = NODE_NAME) -> dict[str, Any] | None:
    """The ``ros__parameters`` mapping of a params-file document (under ``/**``, ``<node>`` or ``/<node>``)."""
    if not isinstance(doc, Mapping):
        return None
    for key in (PARAMS_KEY, node_name, "/" + node_name):
        if isinstance(doc.get(key), Mapping) and isinstance(doc[key].get("ros__parameters"), Mapping):
            return doc[key]["ros__parameters"]
    return None


def params_document(tree: Mapping[str, Any]) -> dict[str, Any]:
    """A params-file document (``/**: ros__parameters:``) holding the nested mapping ``tree``."""
    return {PARAMS_KEY: {"ros__parameters": dict(tree)}}


def _fmt_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, list):
        return "[" + ", ".join(_fmt_value(v) for v in value) + "]"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _fmt_range(spec: ParamSpec) -> str:
    parts: list[str] = []
    if spec.length is not None:
        parts.append(f"{spec.length} elements")
    if spec.low is not None:
        parts.append(f"{'>' if spec.low_open else '>='} {spec.low:g}")
    if spec.high is not None:
        parts.append(f"<= {spec.high:g}")
    if spec.choices:
        parts.append(" \\| ".join(spec.choices))
    return ", ".join(parts)


# Live parameters whose change rebuilds the node's Estimator (``Estimator.reconfigure`` refuses them: the
# filters' state depends on them); test_node_params.py checks the node does exactly this.
REBUILDS_ESTIMATOR = frozenset({"estimator.twist_cutoff", "estimator.ab_rate_cutoff", "estimator.ab_rate_model",
                                "estimator.ab_noise_ref", "estimator.input_smoothing"})


def run_time_effect(spec: ParamSpec) -> str:
    """What setting ``spec`` on a running node does (the node applies it so; docs/interfaces.md lists it)."""
    if spec.read_only:
        return "read-only"
    if spec.name in REBUILDS_ESTIMATOR:
        return "live: restarts buffers and filters"
    if spec.name == "tare.window":
        return "live: the next ~/tare"
    return "live"


def markdown_table(specs: tuple[ParamSpec, ...] = PARAMETERS) -> str:
    """The parameter table as the Markdown of docs/interfaces.md (one row per parameter)."""
    rows = ["| parameter | type | default | unit | range | at run time | meaning |",
            "|---|---|---|---|---|---|---|"]
    for p in specs:
        meaning = p.description.replace("|", "\\|")
        rows.append(f"| `{p.name}` | {p.kind} | `{_fmt_value(p.default)}` | {p.unit} | {_fmt_range(p)} | "
                    f"{run_time_effect(p)} | {meaning} |")
    return "\n".join(rows) + "\n"


DOC_BEGIN, DOC_END = "<!-- parameters:begin -->\n", "<!-- parameters:end -->"


def with_table(doc: str) -> str:
    """``doc`` (docs/interfaces.md) with the text between its parameter markers replaced by the table."""
    head, sep, rest = doc.partition(DOC_BEGIN)
    _, sep2, tail = rest.partition(DOC_END)
    if not (sep and sep2):
        raise ValueError("no parameter markers in the document")
    return head + DOC_BEGIN + markdown_table() + DOC_END + tail


if __name__ == "__main__":  # python -m flexmanip_estimator.params [docs/interfaces.md]: print or update
    import sys

    if len(sys.argv) > 1:
        doc_path = Path(sys.argv[1])
        doc_path.write_text(with_table(doc_path.read_text(encoding="utf-8")), encoding="utf-8")
    else:
        print(markdown_table(), end="")
