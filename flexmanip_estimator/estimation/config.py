"""The estimator's settings: :class:`EstimatorConfig`, its defaults read from :data:`params.PARAMETERS`.

Every default is written once, in params.py; a field maps to the parameter ``estimator.<field>``
unless :data:`_PARAM_NAME` names another one.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, fields
from typing import Any

from flexmanip_estimator.params import SPECS, flatten, validate

# fields whose parameter is not ``estimator.<field>`` (contract and contact-point ones)
_PARAM_NAME = {"max_input_age": "max_input_age", "frame_world": "frames.world", "frame_body": "frames.body",
               "contact_point_sigma": "contact_point.sigma"}


def _default(field_name: str) -> Any:
    return SPECS[_PARAM_NAME.get(field_name, "estimator." + field_name)].default


@dataclass(frozen=True)
class EstimatorConfig:
    """The estimator's run-time settings (the ``estimator.*`` group of params.py plus a few contract ones)."""

    max_input_age: float = _default("max_input_age")
    frame_world: str = _default("frame_world")
    frame_body: str = _default("frame_body")
    input_ft_frame: str = _default("input_ft_frame")
    twist_cutoff: float = _default("twist_cutoff")
    ab_rate_cutoff: float = _default("ab_rate_cutoff")
    ab_rate_model: str = _default("ab_rate_model")
    q_eps: float = _default("q_eps")
    marker_residual_max: float = _default("marker_residual_max")
    quat_norm_tol: float = _default("quat_norm_tol")
    future_tolerance: float = _default("future_tolerance")
    time_reset_threshold: float = _default("time_reset_threshold")
    position_max: float = _default("position_max")
    linear_velocity_max: float = _default("linear_velocity_max")
    angular_velocity_max: float = _default("angular_velocity_max")
    force_max: float = _default("force_max")
    torque_max: float = _default("torque_max")
    cond_max: float = _default("cond_max")
    buffer_size: int = _default("buffer_size")
    ab_noise_ref: float = _default("ab_noise_ref")
    lag_pose: float = _default("lag_pose")
    lag_twist: float = _default("lag_twist")
    lag_markers: float = _default("lag_markers")
    mocap_lag: float = _default("mocap_lag")
    mocap_lag_max: float = _default("mocap_lag_max")
    warmup_rate_sigma: float = _default("warmup_rate_sigma")
    warmup_angular_sigma: float = _default("warmup_angular_sigma")
    warmup_contact_sigma: float = _default("warmup_contact_sigma")
    input_smoothing: bool = _default("input_smoothing")
    contact_point_sigma: float = _default("contact_point_sigma")
    ft_gate: bool = _default("ft_gate")
    ft_gate_k: float = _default("ft_gate_k")
    ft_gate_force_rate: float = _default("ft_gate_force_rate")
    ft_gate_torque_rate: float = _default("ft_gate_torque_rate")
    ft_gate_burst: float = _default("ft_gate_burst")
    ft_force_range: float = _default("ft_force_range")
    ft_torque_range: float = _default("ft_torque_range")

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> EstimatorConfig:
        """From a flat (dotted) or nested parameter mapping; unknown names ignored, known ones validated."""
        flat = flatten(values) if any(isinstance(v, Mapping) for v in values.values()) else dict(values)
        p = validate(flat, allow_unknown=True)
        return cls(**{f.name: p[_PARAM_NAME.get(f.name, "estimator." + f.name)] for f in fields(cls)})

    @classmethod
    def of(cls, config: EstimatorConfig | Mapping[str, Any] | None) -> EstimatorConfig:
        """``config`` itself, the defaults for None, or :meth:`from_params` of a parameter mapping."""
        if config is None:
            return cls()
        return config if isinstance(config, EstimatorConfig) else cls.from_params(config)


def default_model(rig: Any, model: Any = None) -> Any:
    """``model``, or the rig's :class:`~flexmanip_estimator.model.dynamics.ContactModel` when None."""
    if model is not None:
        return model
    from flexmanip_estimator.model.dynamics import ContactModel  # the model imports the kernels: late

    return ContactModel(rig)
