"""The ROS 2 node ``contact_force_estimator``: thin plumbing around the pure Estimator.

Inputs (topics from ``topics.*``; QoS ``qos.inputs``, sensor-data by default):
body pose (PoseStamped), body twist (TwistStamped), arm markers (PoseArray), input
wrench (WrenchStamped). Each input wrench is handed to
:meth:`Estimator.on_wrench`; an :class:`Estimate` is published at once on
``topics.estimate`` (reliable, so that a controller gets every sample) with
``header.stamp`` = the input wrench's stamp, ``frame_id`` = ``frames.world``,
``force`` = λ and ``torque`` = 0. A :class:`Rejection` (e.g. a stale pose) publishes
nothing; it is counted per reason and logged, throttled, naming the input.

``~/tare`` (std_srvs/Trigger) starts :meth:`Estimator.tare` over ``tare.window`` seconds
and answers at once that the tare *started* (it never blocks the executor: the
averaging happens in the following wrench callbacks). ``/diagnostics`` reports the
tare state, one status per input and one for the estimator every ``diagnostics.period``.

Executor: :func:`make_executor` (SingleThreadedExecutor; see there for the measurement
behind the choice). Every subscription callback drains what all four subscriptions already
hold and handles it in stamp order (:meth:`ContactForceEstimatorNode._pump`).
"""

from __future__ import annotations

import heapq
import math
import signal
import sys
import time
from collections.abc import Callable, Mapping
from typing import Any

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped, WrenchStamped
from rcl_interfaces.msg import SetParametersResult
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.parameter import Parameter
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.signals import SignalHandlerOptions
from std_srvs.srv import Trigger

from flexmanip_estimator import convert
from flexmanip_estimator.params import NODE_NAME, ParamError
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.ros.parameters import check_set, declare_from_table

OK = DiagnosticStatus.OK
WARN = DiagnosticStatus.WARN
ERROR = DiagnosticStatus.ERROR

# The four inputs: key -> (topic parameter, human name).
INPUTS: dict[str, tuple[str, str]] = {
    "body_pose": ("topics.body_pose", "body pose"),
    "body_twist": ("topics.body_twist", "body twist"),
    "markers": ("topics.markers", "arm markers"),
    "input_wrench": ("topics.input_wrench", "input wrench"),
}

# Messages taken per subscription per executor wake-up at most (see ContactForceEstimatorNode._pump).
_DRAIN_MAX = 64


def _received(info: Mapping[str, Any] | None) -> int:
    """Receive time (rmw message info) of a message, ns; 0 if the rmw does not provide it."""
    if not info:
        return 0
    return info.get("received_timestamp") or 0


def _order(item: tuple[int, int, Any]) -> int:
    return item[0]


class _SeqGap:
    """Messages lost in transport, from gaps in the publisher's sequence numbers.

    Assumes one publisher per topic (the rmw info carries no publisher id here): a sequence
    number that goes back is taken as a new publisher and starts a new count.
    """

    __slots__ = ("last", "lost")

    def __init__(self) -> None:
        self.last = 0
        self.lost = 0

    def see(self, info: Mapping[str, Any] | None) -> None:
        n = info.get("publication_sequence_number") if info else None
        if not n:
            return
        if self.last and n > self.last + 1:
            self.lost += n - self.last - 1
        self.last = n


def _topic_checked(param: str, values: Mapping[str, Any], create: Callable[..., Any], msg_type: Any,
                   *args: Any) -> Any:
    """``create(msg_type, values[param], *args)``; an invalid topic name -> ParamError naming ``param``."""
    topic = str(values[param])
    try:
        return create(msg_type, topic, *args)
    except Exception as exc:  # InvalidTopicNameException, rclpy validation errors
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ParamError(f"parameter '{param}' = {topic!r} is not a valid topic name: {first}") from None


EstimatorFactory = Callable[[RigParams, Mapping[str, Any]], Any]


def default_estimator_factory(rig: RigParams, values: Mapping[str, Any]) -> Any:
    """The real :class:`flexmanip_estimator.estimation.estimator.Estimator` (imported lazily)."""
    from flexmanip_estimator.estimation.estimator import Estimator

    return Estimator(rig, dict(values))


def input_of_reason(reason: str, detail: str = "") -> str | None:
    """Which input a Rejection is about (for /diagnostics and the warning), from its reason/detail text."""
    text = f"{reason} {detail}".lower()
    for key, words in (
        ("body_pose", ("pose",)),
        ("body_twist", ("twist", "velocity")),
        ("markers", ("marker",)),
    ):
        if any(w in reason.lower() for w in words):
            return key
    for key, words in (("body_pose", ("pose",)), ("body_twist", ("twist",)), ("markers", ("marker",))):
        if any(w in text for w in words):
            return key
    return None


class _Gate:
    """Cheap per-key log throttle.

    rclpy's ``throttle_duration_sec`` inspects the caller's stack on *every* call, logged or
    not (measured: ~0.7 ms per suppressed call on this machine), far too slow for a
    1-7 kHz callback. This gate costs one dict lookup; the logger is called only when due
    (still with ``throttle_duration_sec`` as a backstop, on a per-key child logger).
    """

    def __init__(self, node: Node, period_s: float) -> None:
        self._node = node
        self._last: dict[str, float] = {}
        self._loggers: dict[str, Any] = {}
        self.period_s = period_s

    def set_period(self, period_s: float) -> None:
        # rclpy refuses to change throttle parameters of an existing logging call site: new child loggers.
        self.period_s = period_s
        self._loggers.clear()

    def due(self, key: str) -> bool:
        now = time.monotonic()
        if now - self._last.get(key, -math.inf) < self.period_s:
            return False
        self._last[key] = now
        return True

    def warn(self, key: str, message: str) -> None:
        if not self.due(key):
            return
        logger = self._loggers.get(key)
        if logger is None:
            logger = self._loggers[key] = self._node.get_logger().get_child(key)
        if self.period_s > 0.0:
            logger.warning(message, throttle_duration_sec=0.9 * self.period_s)
        else:
            logger.warning(message)


class _InputStats:
    __slots__ = ("last_rx", "received", "received_at_diag", "rejected", "rejected_at_diag", "stale_at_diag",
                 "stale_wrenches")

    def __init__(self) -> None:
        self.received = 0
        self.last_rx = -math.inf  # time.monotonic() of the last message
        self.rejected: dict[str, int] = {}  # by reason: messages of this input refused by the estimator
        self.stale_wrenches = 0  # wrench samples dropped because this input was stale / missing
        self.received_at_diag = 0
        self.rejected_at_diag = 0
        self.stale_at_diag = 0


class ContactForceEstimatorNode(Node):
    """rclpy node ``contact_force_estimator`` (see the module docstring)."""

    def __init__(self, *, estimator_factory: EstimatorFactory | None = None, **node_kwargs: Any) -> None:
        super().__init__(NODE_NAME, **node_kwargs)
        values, unknown = declare_from_table(self)  # ParamError -> main() prints one line, exits 1
        self.rig = RigParams.from_params(values)  # RigError (a ParamError) likewise
        self.values: dict[str, Any] = values
        if unknown:
            self.get_logger().warning(f"ignoring unknown parameters (not in params.py): {', '.join(unknown)}")
        self._factory = estimator_factory or default_estimator_factory
        self.estimator = self._factory(self.rig, values)
        self._est_on_wrench = self.estimator.on_wrench
        self._frame_warned: set[str] = set()

        self._gate = _Gate(self, float(values["log.throttle"]))
        self._stats = {key: _InputStats() for key in INPUTS}
        self._published = 0
        self._published_at_diag = 0
        self._wrench_rejected: dict[str, int] = {}  # by reason
        self._wrench_rejected_at_diag: dict[str, int] = {}
        self._last_estimate: Any = None
        self._last_diag = time.monotonic()
        self._tare_requests = 0

        # --- QoS ---------------------------------------------------------------------
        depth = int(values["qos.depth"])
        if values["qos.inputs"] == "reliable":
            in_qos = QoSProfile(depth=depth, history=HistoryPolicy.KEEP_LAST, reliability=ReliabilityPolicy.RELIABLE)
        else:
            in_qos = QoSProfile(
                depth=depth,
                history=HistoryPolicy.KEEP_LAST,
                reliability=qos_profile_sensor_data.reliability,
                durability=qos_profile_sensor_data.durability,
            )
        out_qos = QoSProfile(
            depth=int(values["qos.estimate_depth"]),
            history=HistoryPolicy.KEEP_LAST,
            reliability=ReliabilityPolicy.RELIABLE,
        )

        # --- the estimate, pre-built: only stamp and force change per sample ---------------
        self._out = WrenchStamped()
        self._out.header.frame_id = str(values["frames.world"])
        self._out_force = self._out.wrench.force
        self._pub = _topic_checked("topics.estimate", values, self.create_publisher, WrenchStamped, out_qos)
        self._publish = self._pub.publish

        # Subscriptions in stamp-merge order on equal stamps: mocap before the wrench that needs it.
        self._handlers = (self._on_pose, self._on_twist, self._on_markers, self._one_wrench)
        self._subs = []
        for kind, (msg_type, key) in enumerate((
            (PoseStamped, "body_pose"), (TwistStamped, "body_twist"), (PoseArray, "markers"),
            (WrenchStamped, "input_wrench"),
        )):
            cb = self._callback(kind) if values["executor"] == "single" else self._handlers[kind]
            self._subs.append(_topic_checked(INPUTS[key][0], values, self.create_subscription, msg_type,
                                             cb, in_qos))
        self._takers = [(sub.handle, sub.msg_type) for sub in self._subs]
        self._seq = [_SeqGap() for _ in self._subs]
        self._tare_srv = self.create_service(Trigger, "~/tare", self._on_tare)
        self._diag_pub = self.create_publisher(DiagnosticArray, "/diagnostics", 10)
        self._diag_timer = self.create_timer(float(values["diagnostics.period"]), self._publish_diagnostics)

        self.add_on_set_parameters_callback(self._on_set_parameters)
        self.add_post_set_parameters_callback(self._after_set_parameters)
        self.get_logger().info(
            f"estimating {values['topics.estimate']} from {values['topics.input_wrench']}, "
            f"{values['topics.body_pose']}, {values['topics.body_twist']}, {values['topics.markers']} "
            f"(inputs QoS {values['qos.inputs']}, depth {depth}; max_input_age {values['max_input_age']} s; "
            f"body {self.rig.body_mass} kg, link {self.rig.link_length} m)"
        )

    # --- inputs -----------------------------------------------------------------------------
    def _mocap(self, key: str, result: Any) -> None:
        st = self._stats[key]
        st.received += 1
        st.last_rx = time.monotonic()
        if result is not None:
            self._count_input_rejection(key, result)

    def _on_pose(self, msg: PoseStamped) -> None:
        stamp, p, q = convert.pose_from_msg(msg)
        self._mocap("body_pose", self._guard("body_pose", self.estimator.on_pose, stamp, p, q, msg.header.frame_id))

    def _on_twist(self, msg: TwistStamped) -> None:
        stamp, frame, lin, ang = convert.twist_from_msg(msg)
        self._mocap("body_twist", self._guard("body_twist", self.estimator.on_twist, stamp, frame, lin, ang))

    def _on_markers(self, msg: PoseArray) -> None:
        stamp, pts = convert.markers_from_msg(msg)
        self._mocap("markers", self._guard("markers", self.estimator.on_markers, stamp, pts, msg.header.frame_id))

    def _guard(self, key: str, fn: Callable[..., Any], *args: Any) -> Any:
        try:
            return fn(*args)
        except Exception as exc:  # one bad sample must not take the node down
            self._gate.warn(f"{key}_exception", f"estimator raised on {INPUTS[key][1]}: {exc!r}")
            return _Fake("exception", repr(exc))

    def _callback(self, kind: int) -> Callable[[Any, Any], None]:
        def callback(msg: Any, info: Any) -> None:  # two arguments: rclpy passes the rmw message info
            self._pump(kind, msg, info)

        return callback

    def _pump(self, kind: int, msg: Any, info: Mapping[str, Any] | None = None) -> None:
        """Executor callback of every input: this message plus all already received, in arrival order.

        Measured (issue 5): rclpy's executor costs several times an estimate per callback
        (wait set, task, coroutine; an estimate is ~90 µs), so on a loaded 2-core machine one
        callback per message keeps up with only ~0.9 kHz even with a no-op estimator. Taking
        what the four subscriptions already hold here (at most ``_DRAIN_MAX`` each per
        wake-up) amortises that cost. The batch is handled in the order the messages reached
        this process (rmw ``received_timestamp``), i.e. the log-time order in which a bag
        recorded here would replay them, instead of one topic's backlog after another (which
        runs the wrench stream ahead of the pose when the node is behind and makes every
        sample ``stale_pose``). Gaps in ``publication_sequence_number`` are counted as lost
        in transport.
        """
        seq = self._seq
        seq[kind].see(info)
        runs: list[list[tuple[int, int, Any]]] = [[] for _ in self._takers]
        runs[kind].append((_received(info), kind, msg))
        n = 1
        try:
            for k, (handle, msg_type) in enumerate(self._takers):
                gap = seq[k]
                run = runs[k]
                for _ in range(_DRAIN_MAX):
                    with handle:
                        taken = handle.take_message(msg_type, False)
                    if taken is None:
                        break
                    gap.see(taken[1])
                    run.append((_received(taken[1]), k, taken[0]))
                    n += 1
        except Exception:  # a subscription destroyed during shutdown: handle what we have
            pass
        handlers = self._handlers
        if n == 1:
            handlers[kind](msg)
            return
        # k-way merge by receive time: never reorders messages of one topic (a sort did: the rmw's
        # receive stamps are not monotonic in take order, and every swap cost a sample as out_of_order)
        for _, k, m in heapq.merge(*runs, key=_order):
            handlers[k](m)

    def _one_wrench(self, msg: WrenchStamped) -> None:
        """One input wrench -> at most one estimate (hot path, 1-7 kHz): convert, estimate, fill, publish."""
        st = self._stats["input_wrench"]
        st.received += 1
        st.last_rx = time.monotonic()
        stamp, frame, force, torque = convert.wrench_from_msg(msg)
        try:
            out = self._est_on_wrench(stamp, frame, force, torque)
        except Exception as exc:  # never let one sample kill the node
            out = _Fake("exception", repr(exc))
        lam = getattr(out, "lam", None)
        if lam is None:
            self._count_wrench_rejection(out)
            return
        f = self._out_force  # the pre-built message: only stamp and force change
        f.x, f.y, f.z = lam.tolist()
        self._out.header.stamp = msg.header.stamp
        self._publish(self._out)
        self._published += 1
        self._last_estimate = out

    # --- rejections -------------------------------------------------------------------------
    def _count_input_rejection(self, key: str, rej: Any) -> None:
        reason = str(getattr(rej, "reason", "rejected"))
        st = self._stats[key]
        st.rejected[reason] = st.rejected.get(reason, 0) + 1
        if reason == "bad_frame":
            self._warn_frame_once(key, str(getattr(rej, "detail", "")))
            return
        self._gate.warn(f"{key}.{reason}", f"{INPUTS[key][1]} ({self.values[INPUTS[key][0]]}) rejected: "
                        f"{reason}: {getattr(rej, 'detail', '')}")

    def _warn_frame_once(self, key: str, detail: str) -> None:
        """A wrong frame_id is a configuration error: one warning per topic, then only the counters."""
        if key in self._frame_warned:
            return
        self._frame_warned.add(key)
        self.get_logger().warning(
            f"{INPUTS[key][1]} on {self.values[INPUTS[key][0]]}: wrong frame ({detail}); every such message "
            "is rejected (bad_frame, counted in /diagnostics); this warning is not repeated")

    def _count_wrench_rejection(self, rej: Any) -> None:
        reason = str(getattr(rej, "reason", "rejected"))
        detail = str(getattr(rej, "detail", ""))
        self._wrench_rejected[reason] = self._wrench_rejected.get(reason, 0) + 1
        if reason == "bad_frame":
            self._stats["input_wrench"].rejected[reason] = self._stats["input_wrench"].rejected.get(reason, 0) + 1
            self._warn_frame_once("input_wrench", detail)
            return
        key = input_of_reason(reason, detail)
        if key is not None:
            self._stats[key].stale_wrenches += 1
            what = f"{INPUTS[key][1]} ({self.values[INPUTS[key][0]]})"
            self._gate.warn(f"no_estimate.{reason}", f"no estimate: {reason}: {what}: {detail}")
        else:
            self._stats["input_wrench"].rejected[reason] = self._stats["input_wrench"].rejected.get(reason, 0) + 1
            self._gate.warn(f"no_estimate.{reason}",
                            f"no estimate: input wrench ({self.values['topics.input_wrench']}): {reason}: {detail}")

    # --- tare ---------------------------------------------------------------------------------
    def _on_tare(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Start a tare and answer at once (the averaging runs in the next wrench callbacks)."""
        window = float(self.values["tare.window"])
        try:
            self.estimator.tare(window)
        except Exception as exc:
            response.success = False
            response.message = f"tare not started: {exc}"
            self.get_logger().error(response.message)
            return response
        self._tare_requests += 1
        response.success = True
        response.message = (
            f"tare started: averaging the input F/T over {window:g} s (keep the handle unloaded); "
            "the bias is applied afterwards, /diagnostics shows the tare state"
        )
        self.get_logger().info(response.message)
        return response

    # --- parameters ---------------------------------------------------------------------------
    def _on_set_parameters(self, parameters: list[Parameter]) -> SetParametersResult:
        return check_set(parameters)

    def _after_set_parameters(self, parameters: list[Parameter]) -> None:
        rebuild = False
        for p in parameters:
            if p.name not in self.values:
                continue
            value = p.value
            self.values[p.name] = value
            if p.name == "max_input_age" or p.name.startswith("estimator."):
                rebuild = True
            elif p.name == "log.throttle":
                self._gate.set_period(float(value))
            elif p.name == "diagnostics.period":
                self._diag_timer.timer_period_ns = int(float(value) * 1e9)
                self._diag_timer.reset()
            self.get_logger().info(f"parameter '{p.name}' set to {value!r}")
        if rebuild:
            self._rebuild_estimator()

    def _rebuild_estimator(self) -> None:
        """Apply changed estimator settings: a new Estimator (its config is immutable), keeping the tare bias.

        The mocap buffers and filters restart, so estimates pause for a few mocap samples.
        """
        old = self.estimator
        new = self._factory(self.rig, self.values)
        wm_old, wm_new = getattr(old, "wrench_map", None), getattr(new, "wrench_map", None)
        if wm_old is not None and wm_new is not None:
            wm_new.bias = wm_old.bias
            wm_new.tare_samples = wm_old.tare_samples
            wm_new.tare_state = "done" if wm_old.tare_samples else "none"
        self.estimator = new
        self._est_on_wrench = new.on_wrench
        self.get_logger().info("estimator re-configured (mocap buffers restart; tare bias kept)")

    # --- diagnostics --------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        self._diag_pub.publish(self.diagnostics())

    def diagnostics(self) -> DiagnosticArray:
        """Build the DiagnosticArray: one status per input and one for the estimator."""
        now = time.monotonic()
        dt = max(now - self._last_diag, 1e-6)
        self._last_diag = now
        v = self.values
        max_age = float(v["max_input_age"])
        hw = str(v["diagnostics.hardware_id"])
        reject_warn = float(v["diagnostics.reject_warn"])
        try:
            health = dict(self.estimator.health())
        except Exception as exc:
            health = {"health_error": repr(exc)}
        arr = DiagnosticArray()
        arr.header.stamp = self.get_clock().now().to_msg()

        wrench_stats = self._stats["input_wrench"]
        wrenches_period = wrench_stats.received - wrench_stats.received_at_diag
        for sub, (key, (topic_param, human)) in zip(self._subs, INPUTS.items(), strict=True):
            st = self._stats[key]
            # Publishers this node's graph knows on the topic: from the same discovery data that
            # matches its reader, so a player can wait for it before sending best-effort samples.
            n_pubs = sub.get_publisher_count()
            n = st.received - st.received_at_diag
            n_rej = sum(st.rejected.values())
            rej_period = n_rej - st.rejected_at_diag
            stale_period = st.stale_wrenches - st.stale_at_diag
            st.received_at_diag, st.rejected_at_diag, st.stale_at_diag = st.received, n_rej, st.stale_wrenches
            age = now - st.last_rx
            topic = str(v[topic_param])
            if st.received == 0:
                level, msg = ERROR, f"no message received on {topic}" + ("" if n_pubs else " (no publisher)")
            elif age > max_age:
                level, msg = ERROR, f"stale: last message {age:.2f} s ago on {topic} (max_input_age {max_age:g} s)"
            elif key != "input_wrench" and stale_period > 0 and wrenches_period > 0 and (
                stale_period > reject_warn * wrenches_period
            ):
                level, msg = ERROR, (
                    f"too old at the F/T stamps ({topic}): {stale_period} of {wrenches_period} input wrenches dropped"
                )
            elif n > 0 and rej_period > reject_warn * n:
                level, msg = WARN, f"{rej_period} of {n} messages rejected"
            else:
                level, msg = OK, f"{n / dt:.0f} Hz"
            values = [
                ("topic", topic),
                ("publishers", str(n_pubs)),
                ("rate_hz", f"{n / dt:.1f}"),
                ("age_s", "never" if st.received == 0 else f"{age:.3f}"),
                ("received", str(st.received)),
                ("rejected", str(n_rej)),
            ]
            values += [(f"rejected.{r}", str(c)) for r, c in sorted(st.rejected.items())]
            values.append(("lost_in_transport", str(self._seq[list(INPUTS).index(key)].lost)))
            if key != "input_wrench":
                values.append(("input_wrenches_dropped_for_it", str(st.stale_wrenches)))
            values += [(k, _fmt(x)) for k, x in sorted(health.items()) if _belongs(k, key)]
            arr.status.append(_status(f"{NODE_NAME}: {human}", hw, level, msg, values))

        # estimator
        pub_period = self._published - self._published_at_diag
        self._published_at_diag = self._published
        n_drop = sum(self._wrench_rejected.values())
        by_reason = {r: c - self._wrench_rejected_at_diag.get(r, 0) for r, c in self._wrench_rejected.items()}
        by_reason = {r: c for r, c in by_reason.items() if c > 0}
        drop_period = sum(by_reason.values())
        self._wrench_rejected_at_diag = dict(self._wrench_rejected)
        est = self._last_estimate
        cond = float(getattr(est, "cond", math.nan)) if est is not None else math.nan
        resid = getattr(est, "marker_residual", None) if est is not None else None
        rms = _rms(resid)
        levels: list[tuple[bytes, str]] = []
        if wrenches_period == 0:
            levels.append((ERROR, "no input wrench: no estimates"))
        elif pub_period == 0:
            levels.append((ERROR, f"no estimates: all {wrenches_period} input wrenches rejected ({_why(by_reason)})"))
        elif drop_period > reject_warn * wrenches_period:
            levels.append((WARN, f"{drop_period} of {wrenches_period} input wrenches rejected ({_why(by_reason)})"))
        if math.isfinite(rms) and rms > float(v["diagnostics.residual_warn"]):
            levels.append((WARN, f"high marker-fit residual {rms * 1e3:.1f} mm"))
        if math.isfinite(cond) and cond > float(v["diagnostics.cond_warn"]):
            levels.append((WARN, f"ill-conditioned solve (cond {cond:.3g})"))
        if levels:
            level = max(lv for lv, _ in levels)
            msg = "; ".join(m for lv, m in levels if lv == level)
        else:
            level, msg = OK, f"{pub_period / dt:.0f} estimates/s"
        tare_state = health.get("tare.state")
        if tare_state in ("armed", "running"):
            msg += f"; tare {tare_state}"
        values = [
            ("estimate_topic", str(v["topics.estimate"])),
            ("estimates_per_s", f"{pub_period / dt:.1f}"),
            ("estimates_published", str(self._published)),
            ("input_wrenches_dropped", str(n_drop)),
        ]
        values += [(f"dropped.{r}", str(c)) for r, c in sorted(self._wrench_rejected.items())]
        if est is not None:
            values += [
                ("lambda_N", _fmt(getattr(est, "lam", None))),
                ("cond", _fmt(cond)),
                ("marker_residual_rms_m", _fmt(rms)),
                ("q", _fmt(getattr(est, "q", None))),
                ("alpha_rad", _fmt(getattr(est, "alpha", None))),
                ("alpha_defined", _fmt(getattr(est, "alpha_defined", None))),
            ]
        values.append(("tare_requests", str(self._tare_requests)))
        values += [(k, _fmt(x)) for k, x in sorted(health.items())
                   if k not in _SHOWN and not any(_belongs(k, i) for i in INPUTS)]
        try:
            counters = dict(self.estimator.counters)
        except Exception:
            counters = {}
        values += [(f"counter.{k}", str(c)) for k, c in sorted(counters.items()) if c]
        arr.status.append(_status(f"{NODE_NAME}: estimator", hw, level, msg, values))
        return arr


class _Fake:
    """Stands in for a Rejection when the estimator raised."""

    __slots__ = ("detail", "reason")

    def __init__(self, reason: str, detail: str) -> None:
        self.reason = reason
        self.detail = detail


# health() entries already shown from the last Estimate (or as counter.*).
_SHOWN = frozenset({"counters", "last_cond", "last_q", "last_alpha", "alpha_defined"})


def _why(by_reason: Mapping[str, int]) -> str:
    return ", ".join(f"{r} {c}" for r, c in sorted(by_reason.items(), key=lambda kv: -kv[1])) or "?"


def _belongs(health_key: str, input_key: str) -> bool:
    stem = {"body_pose": "pose", "body_twist": "twist", "markers": "marker", "input_wrench": "wrench"}[input_key]
    return stem in health_key.lower()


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
    s = DiagnosticStatus(name=name, hardware_id=hw, message=message, level=level)
    s.values = [KeyValue(key=k, value=val) for k, val in values]
    return s


def make_executor(kind: str = "single") -> rclpy.executors.Executor:
    """The executor the node spins in (parameter ``executor``); SingleThreadedExecutor by default.

    ``events``: rclpy.experimental.EventsExecutor with one plain ``callback(msg)`` per message
    and no drain. In the rclpy 7.1 PyPI wheels its ``spin()`` never dispatches (so :func:`main`
    spins it with ``spin_once``) and a ``callback(msg, info)`` raises SystemError; bench/
    measures it against the default.

    Measured on the 2-core development machine (rclpy 7.1.x PyPI wheels, Fast DDS, shared
    with other work, load ~3), node subprocess fed over loopback DDS:

    * ``rclpy.experimental.EventsExecutor``: delivered 0 of 3000 input wrenches at 1 kHz,
      spun at 56-70 % CPU and ignored SIGINT and SIGTERM (SIGKILL needed); a minimal
      two-node script hung the same way. Not usable here.
    * ``SingleThreadedExecutor``, one callback per message: ~0.9k callbacks/s at most
      (the executor's wait set / task / coroutine per message costs more than an estimate).
    * ``SingleThreadedExecutor`` + the stamp-ordered drain of :meth:`ContactForceEstimatorNode._pump`:
      1000/1000 estimates/s at a 1 kHz F/T (median latency 0.5-2 ms), ~1.9k/s at 2 kHz,
      ~1.3-2k/s flooded (reliable); the per-wrench cost in the node is then ~180 µs on
      this loaded machine: Estimator.on_wrench ~90 µs, rclpy publish 15-60 µs, the rest
      conversion, the empty take attempts and bookkeeping.

    No MultiThreadedExecutor: the Estimator is sequential by nature (every input updates one
    state) and the GIL would serialise it anyway; one thread also needs no locks.
    """
    if kind == "events":
        from rclpy.experimental import EventsExecutor

        return EventsExecutor()
    return rclpy.executors.SingleThreadedExecutor()


class _StopOnSignal:
    """SIGINT/SIGTERM set a flag that the spin loop checks; a second signal raises KeyboardInterrupt.

    rclpy's own handler lets Python raise KeyboardInterrupt wherever the main thread is. When
    that is inside a pybind11 call (the EventsExecutor converting a message for a callback),
    the pending exception turns into ``RuntimeError: Unable to convert call argument``, a
    traceback and exit 1 (seen in CI). A flag only ever stops the node between two wake-ups.
    """

    def __init__(self) -> None:
        self.stop = False
        self.executor: rclpy.executors.Executor | None = None
        self._previous = {sig: signal.signal(sig, self) for sig in (signal.SIGINT, signal.SIGTERM)}

    def __call__(self, signum: int, frame: Any) -> None:
        if self.stop:  # a second Ctrl-C: the user wants out now
            raise KeyboardInterrupt
        self.stop = True
        wake = getattr(self.executor, "wake", None)
        if wake is not None:
            try:
                wake()  # return from the executor's wait now, not at the next timeout
            except Exception:
                pass

    def restore(self) -> None:
        for sig, handler in self._previous.items():
            signal.signal(sig, handler)


def main(args: list[str] | None = None) -> int:
    """Console script ``contact_force_estimator``: exit 0 on SIGINT/SIGTERM, 1 with one line on a bad parameter."""
    try:
        rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    except Exception as exc:  # e.g. an unreadable --params-file: rcl says which
        print(f"{NODE_NAME}: cannot start: {str(exc).strip().splitlines()[0]}", file=sys.stderr)
        return 2
    stopper = _StopOnSignal()
    node = None
    try:
        try:
            node = ContactForceEstimatorNode()
        except ParamError as exc:
            rclpy.logging.get_logger(NODE_NAME).fatal(f"invalid parameter: {exc}")
            return 1
        executor = make_executor(str(node.values["executor"]))
        executor.add_node(node)
        stopper.executor = executor
        # spin_once in a loop, not spin(): the EventsExecutor's spin() never dispatches in the
        # rclpy 7.1 wheels, and the loop is where the stop flag is seen.
        while not stopper.stop and rclpy.ok():
            executor.spin_once(timeout_sec=0.1)
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        if node is not None:
            node.destroy_node()
        try:
            rclpy.try_shutdown()
        except Exception:  # the context was shut down from elsewhere in the same instant
            pass
        stopper.restore()
    return 0


if __name__ == "__main__":
    sys.exit(main())
