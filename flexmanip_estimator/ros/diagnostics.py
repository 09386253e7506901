"""``/diagnostics`` of the node: a pure function from its counters and the estimator's health to a DiagnosticArray.

One status per input (publishers seen, rate, age, rejections by reason, messages lost in transport)
and one for the estimator (estimates per second, drops by reason, conditioning, marker residual,
q, α, tare state). Rates and the WARN/ERROR thresholds are over the period since the previous
array: :func:`build` takes the counts of then (:class:`Mark`) and returns the counts of now.
No node needed (test_ros_diagnostics.py).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue

from flexmanip_estimator.estimation.interface import ForceEstimate, Health, Input
from flexmanip_estimator.params import NODE_NAME

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR



@dataclass(frozen=True)
class Endpoint:
    """One input of the node: its key (log names), topic parameter and human name."""

    key: str
    param: str
    human: str


# The four inputs, in the order of their statuses.
INPUTS: dict[Input, Endpoint] = {
    Input.POSE: Endpoint("body_pose", "topics.body_pose", "body pose"),
    Input.TWIST: Endpoint("body_twist", "topics.body_twist", "body twist"),
    Input.MARKERS: Endpoint("markers", "topics.markers", "arm markers"),
    Input.WRENCH: Endpoint("input_wrench", "topics.input_wrench", "input wrench"),
}


@dataclass
class InputCounters:
    """What the node counted of one input since it started."""

    received: int = 0
    last_rx: float = -math.inf  # time.monotonic() of the last message
    rejected: dict[str, int] = field(default_factory=dict)  # by reason: messages of this input refused
    stale_wrenches: int = 0  # input wrenches dropped because this input was stale / missing
    publishers: int = 0  # publishers the node's graph knows on the topic (the node fills it in)
    lost: int = 0  # lost in transport (gaps in the publisher's sequence numbers)


@dataclass
class NodeCounters:
    """What the node counted since it started (inputs keyed as :data:`INPUTS`)."""

    inputs: dict[Input, InputCounters] = field(default_factory=lambda: {k: InputCounters() for k in INPUTS})
    published: int = 0
    wrench_rejected: dict[str, int] = field(default_factory=dict)  # input wrenches without an estimate, by reason
    tare_requests: int = 0
    diagnostics_errors: int = 0  # periods whose array could not be built (the node's timer guard)
    tare_restarts: int = 0  # tares in progress restarted because a parameter change rebuilt the estimator
    tare_restarted: bool = False  # the tare in progress is such a restart (until the next ~/tare)
    last_estimate: ForceEstimate | None = None  # the last published one
    sigma_published: int = 0  # ~/estimate_sigma messages (only while subscribed)


@dataclass(frozen=True)
class Mark:
    """The counts at the previous array (per-period rates and thresholds are taken against them)."""

    t: float
    received: Mapping[Input, int] = field(default_factory=dict)
    rejected: Mapping[Input, int] = field(default_factory=dict)
    stale: Mapping[Input, int] = field(default_factory=dict)
    published: int = 0
    wrench_rejected: Mapping[str, int] = field(default_factory=dict)
    ft_faults: int = 0  # F/T samples the fault gate held (health().filter["ft_faults.*"], summed)


@dataclass(frozen=True)
class Settings:
    """The ``diagnostics.*`` parameters and the topic names shown."""

    hardware_id: str
    max_input_age: float
    reject_warn: float
    residual_warn: float
    cond_warn: float
    topics: Mapping[Input, str]  # input -> topic name
    estimate_topic: str
    optional: frozenset[Input] = frozenset()  # inputs the estimator runs without (state filter: twist, markers)
    ft_fault_warn: float = 0.01

    @classmethod
    def from_values(cls, v: Mapping[str, Any]) -> Settings:
        """From the node's flat parameter values."""
        return cls(
            hardware_id=str(v["diagnostics.hardware_id"]), max_input_age=float(v["max_input_age"]),
            reject_warn=float(v["diagnostics.reject_warn"]), residual_warn=float(v["diagnostics.residual_warn"]),
            cond_warn=float(v["diagnostics.cond_warn"]),
            topics={k: str(v[e.param]) for k, e in INPUTS.items()}, estimate_topic=str(v["topics.estimate"]),
            optional=frozenset({Input.TWIST, Input.MARKERS}), ft_fault_warn=float(v["diagnostics.ft_fault_warn"]))


def build(now: float, stamp: Time, c: NodeCounters, since: Mark, *, health: Health | None,
          counters: Mapping[str, int], s: Settings,
          contact: tuple[Sequence[str], Sequence[tuple[str, str]]] = ((), ())) -> tuple[DiagnosticArray, Mark]:
    """The DiagnosticArray at monotonic time ``now`` (header ``stamp``), and the :class:`Mark` for the next one.

    ``health``: the estimator's health (None: it failed); ``counters``: its counters; ``contact``: the
    contact state's (warnings, key/values) (:meth:`.outputs.ContactStateOutput.diagnostics`).
    """
    dt = max(now - since.t, 1e-6)
    arr = DiagnosticArray()
    arr.header.stamp = stamp
    wrench_stats = c.inputs[Input.WRENCH]
    wrenches_period = wrench_stats.received - since.received.get(Input.WRENCH, 0)
    received: dict[Input, int] = {}
    rejected: dict[Input, int] = {}
    stale: dict[Input, int] = {}
    for key, endpoint in INPUTS.items():
        st = c.inputs[key]
        n = st.received - since.received.get(key, 0)
        n_rej = sum(st.rejected.values())
        rej_period = n_rej - since.rejected.get(key, 0)
        stale_period = st.stale_wrenches - since.stale.get(key, 0)
        received[key], rejected[key], stale[key] = st.received, n_rej, st.stale_wrenches
        age = now - st.last_rx
        topic = s.topics[key]
        optional = key in s.optional
        if st.received == 0:
            level, msg = (OK if optional else ERROR), f"no message received on {topic}" + (
                "" if st.publishers else " (no publisher)") + (" (optional: the state filter runs without it)"
                                                              if optional else "")
        elif age > s.max_input_age:
            level, msg = (WARN if optional else ERROR), (f"stale: last message {age:.2f} s ago on {topic} "
                                                         f"(max_input_age {s.max_input_age:g} s)")
        elif key is not Input.WRENCH and stale_period > 0 and wrenches_period > 0 and (
            stale_period > s.reject_warn * wrenches_period
        ):
            level, msg = ERROR, (
                f"too old at the F/T stamps ({topic}): {stale_period} of {wrenches_period} input wrenches dropped"
            )
        elif n > 0 and rej_period > s.reject_warn * n:
            level, msg = WARN, f"{rej_period} of {n} messages rejected"
        else:
            level, msg = OK, f"{n / dt:.0f} Hz"
        values = [
            ("topic", topic),
            ("publishers", str(st.publishers)),
            ("rate_hz", f"{n / dt:.1f}"),
            ("age_s", "never" if st.received == 0 else f"{age:.3f}"),
            ("received", str(st.received)),
            ("rejected", str(n_rej)),
        ]
        values += [(f"rejected.{r}", str(k)) for r, k in sorted(st.rejected.items())]
        values.append(("lost_in_transport", str(st.lost)))
        if key is not Input.WRENCH:
            values.append(("input_wrenches_dropped_for_it", str(st.stale_wrenches)))
        if health is not None:
            values += _input_health(health, key)
        arr.status.append(_status(f"{NODE_NAME}: {endpoint.human}", s.hardware_id, level, msg, values))
    arr.status.append(_estimator_status(c, since, dt, wrenches_period, health=health, counters=counters, s=s,
                                        contact=contact))
    mark = Mark(now, received, rejected, stale, c.published, dict(c.wrench_rejected), ft_fault_count(health))
    return arr, mark


FT_FAULT_KINDS = ("spike_samples", "zero_packets", "repeated_packets", "non_finite_packets", "out_of_range_packets")


def ft_fault_count(health: Health | None) -> int:
    """F/T samples held by the fault gate so far (0 without health)."""
    if health is None:
        return 0
    return sum(int(health.filter.get(f"ft_faults.{k}", 0)) for k in FT_FAULT_KINDS)


def _input_health(h: Health, inp: Input) -> list[tuple[str, str]]:
    """The health entries shown on an input's status (sorted by key)."""
    values = []
    ih = h.inputs.get(inp)
    if ih is not None:
        values = [(f"{inp}.age_s", _fmt(ih.age_s)), (f"{inp}.last_stamp_ns", _fmt(ih.last_stamp_ns)),
                  (f"{inp}.rate_hz", _fmt(ih.rate_hz))]
    if inp is Input.MARKERS:
        values = [("marker_residual", _fmt(h.marker_residual)), *values, ("markers_used", _fmt(h.markers_used))]
    return values


def _sigma(est: Any) -> str:
    """1σ of λ per world axis (N) of an estimate, or ``n/a`` (the naive baseline gives no covariance)."""
    C = getattr(est, "lam_cov", None)
    if C is None:
        return "n/a"
    d = np.diagonal(np.asarray(C, dtype=float))
    return _fmt([math.sqrt(v) if v >= 0.0 else math.nan for v in d.tolist()])


def _estimator_health(h: Health) -> list[tuple[str, str]]:
    """The health entries shown on the estimator's status (sorted by key; the last estimate's are shown apart)."""
    return [("constraint_error", _fmt(h.constraint_error)), ("contact_point", _fmt(h.contact_point)),
            ("contact_point_samples", _fmt(h.contact_point_samples)), ("last_reset", _fmt(h.last_reset)),
            ("newest_stamp_ns", _fmt(h.newest_stamp_ns)), ("pending", _fmt(h.pending)),
            ("tare.bias", _fmt(h.tare_bias)), ("tare.samples", _fmt(h.tare_samples)),
            ("tare.state", _fmt(h.tare_state)), ("time_resets", _fmt(h.time_resets)),
            *((f"filter.{k}", _fmt(v)) for k, v in sorted(h.filter.items()))]


def _estimator_status(c: NodeCounters, since: Mark, dt: float, wrenches_period: int, *, health: Health | None,
                      counters: Mapping[str, int], s: Settings,
                      contact: tuple[Sequence[str], Sequence[tuple[str, str]]]) -> DiagnosticStatus:
    pub_period = c.published - since.published
    n_drop = sum(c.wrench_rejected.values())
    by_reason = {r: k - since.wrench_rejected.get(r, 0) for r, k in c.wrench_rejected.items()}
    by_reason = {r: k for r, k in by_reason.items() if k > 0}
    drop_period = sum(by_reason.values())
    est = c.last_estimate
    cond = float(est.cond) if est is not None else math.nan
    rms = _rms(est.marker_residual if est is not None else None)
    levels: list[tuple[bytes, str]] = []
    if wrenches_period == 0:
        levels.append((ERROR, "no input wrench: no estimates"))
    elif pub_period == 0:
        levels.append((ERROR, f"no estimates: all {wrenches_period} input wrenches rejected ({_why(by_reason)})"))
    elif drop_period > s.reject_warn * wrenches_period:
        levels.append((WARN, f"{drop_period} of {wrenches_period} input wrenches rejected ({_why(by_reason)})"))
    ft_period = ft_fault_count(health) - since.ft_faults
    if wrenches_period and ft_period > s.ft_fault_warn * wrenches_period:
        levels.append((WARN, f"{ft_period} of {wrenches_period} F/T samples held as sensor faults "
                             "(spikes, dropped, frozen or out-of-range packets: see filter.ft_faults.*)"))
    if math.isfinite(rms) and rms > s.residual_warn:
        levels.append((WARN, f"high marker-fit residual {rms * 1e3:.1f} mm"))
    if math.isfinite(cond) and cond > s.cond_warn:
        levels.append((WARN, f"ill-conditioned solve (cond {cond:.3g})"))
    if est is not None and getattr(est, "lam_cov", None) is not None and not getattr(est, "lam_cov_fresh", True):
        levels.append((WARN, "the last estimate's covariance was not finite (the previous one kept; "
                             "~/estimate_sigma skipped it)"))
    levels += [(WARN, w) for w in contact[0]]
    if levels:
        level = max(lv for lv, _ in levels)
        msg = "; ".join(m for lv, m in levels if lv == level)
    else:
        level, msg = OK, f"{pub_period / dt:.0f} estimates/s"
    if health is not None and health.filter.get("warming_up") and wrenches_period:
        msg += "; state filter warming up (no estimate until its covariance is below the thresholds)"
    tare_state = health.tare_state if health is not None else None
    if tare_state in ("armed", "running"):
        msg += f"; tare {tare_state}" + (" (restarted after a parameter change)" if c.tare_restarted else "")
    values = [
        ("estimate_topic", s.estimate_topic),
        ("estimates_per_s", f"{pub_period / dt:.1f}"),
        ("estimates_published", str(c.published)),
        ("input_wrenches_dropped", str(n_drop)),
    ]
    values += [(f"dropped.{r}", str(k)) for r, k in sorted(c.wrench_rejected.items())]
    if est is not None:
        values += [
            ("lambda_N", _fmt(est.lam)),
            ("cond", _fmt(cond)),
            ("marker_residual_rms_m", _fmt(rms)),
            ("q", _fmt(est.q)),
            ("alpha_rad", _fmt(est.alpha)),
            ("alpha_defined", _fmt(est.alpha_defined)),
            ("lambda_sigma_N", _sigma(est)),
        ]
    values.append(("estimate_sigma_published", str(c.sigma_published)))
    values.append(("tare_requests", str(c.tare_requests)))
    values.append(("tare_restarts", str(c.tare_restarts)))
    if c.diagnostics_errors:
        values.append(("diagnostics_errors", str(c.diagnostics_errors)))
    values += list(contact[1])
    if health is not None:
        values += _estimator_health(health)
    values += [(f"counter.{k}", str(n)) for k, n in sorted(counters.items()) if n]
    return _status(f"{NODE_NAME}: estimator", s.hardware_id, level, msg, values)


def _why(by_reason: Mapping[str, int]) -> str:
    return ", ".join(f"{r} {c}" for r, c in sorted(by_reason.items(), key=lambda kv: -kv[1])) or "?"


def _rms(x: Any) -> float:
    if x is None:
        return math.nan
    try:
        vals = [float(a) for a in x]
    except TypeError:
        return float(x)
    vals = [a for a in vals if math.isfinite(a)]
    return math.sqrt(sum(a * a for a in vals) / len(vals)) if vals else math.nan


def _fmt(x: Any) -> str:
    if x is None:
        return ""
    if isinstance(x, float):
        return f"{x:.6g}"
    if isinstance(x, Mapping):
        return ", ".join(f"{k}={_fmt(val)}" for k, val in x.items())
    if hasattr(x, "tolist"):
        x = x.tolist()
    if isinstance(x, list | tuple):
        return "[" + ", ".join(_fmt(a) for a in x) + "]"
    return str(x)


def _status(name: str, hw: str, level: bytes, message: str, values: list[tuple[str, str]]) -> DiagnosticStatus:
    st = DiagnosticStatus(name=name, hardware_id=hw, message=message, level=level)
    # a value not known yet (None) is left out: every value present parses as what its key names
    st.values = [KeyValue(key=k, value=val) for k, val in values if val != ""]
    return st
