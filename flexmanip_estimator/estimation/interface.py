"""The estimator's contract: what the node, the replay and the baselines rely on, and nothing more.

:class:`ContactEstimator` is the Protocol that :class:`~flexmanip_estimator.estimation.estimator.Estimator`,
:class:`~flexmanip_estimator.baselines.naive.NaiveEstimator` and
:class:`~flexmanip_estimator.baselines.fit.FitEstimator` implement. Every refused input is
a :class:`Rejection` that names its :class:`Input` and carries a :class:`Reason`; the reasons are
``str`` enums, so that counters, logs and reports print the same strings as before they were typed.
:meth:`ContactEstimator.health` returns a :class:`Health` (typed fields, and readable as the flat
mapping ``{"pose.age_s": ..., "tare.state": ...}`` that /diagnostics shows).
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]


class Input(StrEnum):
    """The estimator's four inputs (the values name them in counters: ``pose_accepted`` ...)."""

    POSE = "pose"
    TWIST = "twist"
    MARKERS = "markers"
    WRENCH = "wrench"


class Reason(StrEnum):
    """Why an input was refused (estimator.py's module docstring says when each applies)."""

    NO_POSE = "no_pose"
    STALE_POSE = "stale_pose"
    NO_TWIST = "no_twist"
    STALE_TWIST = "stale_twist"
    NO_MARKERS = "no_markers"
    STALE_MARKERS = "stale_markers"
    TOO_OLD = "too_old"
    BAD_FRAME = "bad_frame"
    NON_FINITE = "non_finite"
    BAD_QUATERNION = "bad_quaternion"
    BAD_MARKERS = "bad_markers"
    OUT_OF_ORDER = "out_of_order"
    DUPLICATE = "duplicate"
    OUT_OF_REACH = "out_of_reach"
    ILL_CONDITIONED = "ill_conditioned"
    FUTURE_STAMP = "future_stamp"
    TOO_LARGE = "too_large"
    AWAITING_CONTACT_POINT = "awaiting_contact_point"
    TIME_RESET = "time_reset"
    WARMING_UP = "warming_up"  # the state filter's covariance is not yet below its thresholds
    INTERNAL_ERROR = "internal_error"
    FT_FAULT = "ft_fault"  # the F/T sensor kept failing (non-finite, zero, frozen, out of range) beyond a burst
    # the naive baseline's own
    TOO_FEW_SAMPLES = "too_few_samples"
    BAD_INPUT = "bad_input"
    # a message the converters could not read (flexmanip_estimator.io.feed), before any estimator saw it
    BAD_MESSAGE = "bad_message"

    @property
    def missing(self) -> Input | None:
        """The mocap input that was missing or stale when an input wrench got this reason, else None."""
        return _MISSING.get(self)


_MISSING = {
    Reason.NO_POSE: Input.POSE, Reason.STALE_POSE: Input.POSE, Reason.NO_TWIST: Input.TWIST,
    Reason.STALE_TWIST: Input.TWIST, Reason.NO_MARKERS: Input.MARKERS, Reason.STALE_MARKERS: Input.MARKERS,
}

#: The reasons of the :class:`~flexmanip_estimator.estimation.gate.InputGate` (the Estimator's and the fit
#: baseline's), in its counters' order.
ESTIMATOR_REASONS: tuple[Reason, ...] = tuple(
    r for r in Reason if r not in (Reason.TOO_FEW_SAMPLES, Reason.BAD_INPUT, Reason.BAD_MESSAGE))


@dataclass
class Rejection:
    """A refused ``input`` sample (of ``stamp_ns``); ``reason`` a :class:`Reason` (a ``str``)."""

    stamp_ns: int
    reason: Reason
    detail: str = ""
    input: Input = Input.WRENCH

    def __post_init__(self) -> None:
        self.reason = Reason(self.reason)  # a str is accepted and checked


@dataclass
class Estimate:
    """λ (world, eq. 19-20) at the stamp of the input wrench, with the state it used."""

    stamp_ns: int
    lam: FloatArray
    q: float
    alpha: float
    alpha_defined: bool
    cond: float
    marker_residual: FloatArray
    ab: FloatArray
    ab_dot: FloatArray
    tau: FloatArray
    markers_used: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, bool))
    body_rotation: FloatArray | None = None  # body -> world (3, 3) the estimate used (state filter)
    body_position: FloatArray | None = None  # and its position R_o (3,) world, m
    ft_held: int = 0  # F/T channels predicted across a sensor fault (bits 0-5: fx fy fz mx my mz); 0: measured
    # λ's covariance (3, 3), world axes, N² (issue 21): the state's propagated to the stamp, through the solve,
    # plus the smoothed wrench's and the model error's; never NaN. None: the estimator gives none (baselines)
    lam_cov: FloatArray | None = None
    lam_cov_fresh: bool = True  # False: this estimate's covariance was not finite, lam_cov is the previous one


class ForceEstimate(Protocol):
    """What callers read of an estimate (:class:`Estimate`; the naive baseline's has NaN for the link)."""

    @property
    def stamp_ns(self) -> int: ...  # noqa: D102
    @property
    def lam(self) -> FloatArray: ...  # noqa: D102
    @property
    def tau(self) -> FloatArray: ...  # noqa: D102
    @property
    def q(self) -> float: ...  # noqa: D102
    @property
    def alpha(self) -> float: ...  # noqa: D102
    @property
    def alpha_defined(self) -> bool: ...  # noqa: D102
    @property
    def cond(self) -> float: ...  # noqa: D102
    @property
    def marker_residual(self) -> FloatArray: ...  # noqa: D102


@dataclass(frozen=True)
class InputHealth:
    """One input's stream: last stamp, its age behind the newest stamp seen (any input), its rate."""

    last_stamp_ns: int | None = None
    age_s: float | None = None
    rate_hz: float = 0.0


@dataclass(frozen=True)
class Health(Mapping[str, Any]):
    """A cheap snapshot for /diagnostics; also the flat mapping of :meth:`flat` (``h["pose.rate_hz"]``)."""

    newest_stamp_ns: int | None = None
    inputs: Mapping[Input, InputHealth] = field(default_factory=dict)
    last_cond: float | None = None  # of the last estimate, like last_q, last_alpha, alpha_defined
    last_q: float | None = None
    last_alpha: float | None = None
    alpha_defined: bool | None = None
    marker_residual: list[float] | None = None  # of the last accepted marker fit, like markers_used
    markers_used: list[bool] | None = None
    constraint_error: float | None = None  # |Ω| of eq. 11 at the last estimate, m
    contact_point: list[float] | None = None
    contact_point_samples: int = 0
    tare_state: str = "none"  # none | armed | running | done
    tare_bias: list[float] = field(default_factory=lambda: [0.0] * 6)
    tare_samples: int = 0
    time_resets: int = 0
    last_reset: Mapping[str, Any] | None = None
    pending: int = 0
    counters: Mapping[str, int] = field(default_factory=dict)
    filter: Mapping[str, Any] = field(default_factory=dict)  # the state filter's (flat keys "filter.<k>")

    @cached_property
    def _flat(self) -> dict[str, Any]:
        out: dict[str, Any] = {"newest_stamp_ns": self.newest_stamp_ns}
        for k, h in self.inputs.items():
            out[k + ".last_stamp_ns"] = h.last_stamp_ns
            out[k + ".age_s"] = h.age_s
            out[k + ".rate_hz"] = h.rate_hz
        out.update({
            "last_cond": self.last_cond, "last_q": self.last_q, "last_alpha": self.last_alpha,
            "alpha_defined": self.alpha_defined, "marker_residual": self.marker_residual,
            "markers_used": self.markers_used, "constraint_error": self.constraint_error,
            "contact_point": self.contact_point, "contact_point_samples": self.contact_point_samples,
            "tare.state": self.tare_state, "tare.bias": self.tare_bias, "tare.samples": self.tare_samples,
            "time_resets": self.time_resets, "last_reset": self.last_reset, "pending": self.pending,
            "counters": dict(self.counters),
        })
        out.update({"filter." + k: v for k, v in self.filter.items()})
        return out

    def flat(self) -> dict[str, Any]:
        """``{"newest_stamp_ns", "<input>.last_stamp_ns" / ".age_s" / ".rate_hz", "last_cond", ..., "tare.state"}``."""
        return dict(self._flat)

    def __getitem__(self, key: str) -> Any:
        return self._flat[key]

    def __iter__(self) -> Iterator[str]:
        return iter(self._flat)

    def __len__(self) -> int:
        return len(self._flat)


class ContactEstimator(Protocol):
    """Raw samples in, :class:`ForceEstimate` or :class:`Rejection` out; what the node and the replay call.

    Stamps are integer ns of capture time; vectors in SI units; frames per the contract
    (README). ``frame_id`` None: not checked.
    """

    @property
    def counters(self) -> Mapping[str, int]:
        """Accepted / rejected counts (by reason and per input), for /diagnostics and the replay report."""
        ...

    @property
    def tare_bias(self) -> FloatArray:
        """The input F/T tare bias (6,) fx fy fz tx ty tz, sensor frame (zeros before a tare)."""
        ...

    def on_pose(self, stamp_ns: int, position: FloatArray, quat: FloatArray,
                frame_id: str | None = None) -> Rejection | None:
        """Body pose in world (quaternion x y z w, body -> world)."""
        ...

    def on_twist(self, stamp_ns: int, frame_id: str, linear: FloatArray, angular: FloatArray) -> Rejection | None:
        """Body twist; ``frame_id`` body: body axes, world: world axes."""
        ...

    def on_markers(self, stamp_ns: int, points: FloatArray, frame_id: str | None = None) -> Rejection | None:
        """Link markers in world (n, 3); NaN rows occluded."""
        ...

    def on_wrench(self, stamp_ns: int, frame_id: str, force: FloatArray,
                  torque: FloatArray) -> ForceEstimate | Rejection:
        """Handle F/T sample (sensor frame) -> λ at its stamp, or why not."""
        ...

    def tare(self, window_s: float) -> None:
        """Average the raw input F/T over the next ``window_s`` s; subtract it afterwards."""
        ...

    def health(self) -> Health:
        """A cheap snapshot for /diagnostics."""
        ...
