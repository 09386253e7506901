"""The ROS 2 node ``contact_force_estimator``: thin plumbing around the pure Estimator.

Inputs (topics from ``topics.*``; QoS ``qos.inputs``, sensor-data by default):
body pose (PoseStamped), body twist (TwistStamped), arm markers (PoseArray), input
wrench (WrenchStamped). Each input wrench is handed to
:meth:`Estimator.on_wrench`; an :class:`Estimate` is published at once on
``topics.estimate`` (reliable, so that a controller gets every sample) with
``header.stamp`` = the input wrench's stamp, ``frame_id`` = ``frames.world``,
``force`` = λ and ``torque`` = 0 (with ``output_frame: body``: ``frames.body``, λ in body axes,
:mod:`.frames`). A :class:`Rejection` (e.g. a stale pose) publishes
nothing; it is counted per reason and logged, throttled, naming the input.

``~/tare`` (std_srvs/Trigger) starts :meth:`Estimator.tare` over ``tare.window`` seconds
and answers at once that the tare *started* (it never blocks the executor: the
averaging happens in the following wrench callbacks). ``/diagnostics``
(:mod:`.diagnostics`) reports the tare state, one status per input and one for the
estimator every ``diagnostics.period``.

Beside each estimate ``~/contact_state`` (Vector3Stamped: F_n, ‖F_t‖, friction-cone margin) and
``~/estimate_sigma`` (Vector3Stamped: 1σ of λ per axis in the estimate's axes, from ``Estimate.lam_cov``) are
published, and at most ``visualization.rate`` times per second of estimate stamps
``~/visualization`` (MarkerArray in world): :mod:`.outputs`; each only while it has a subscriber.

Run-time parameter changes keep what they can: ``contact.*``, ``visualization.*``, ``log.throttle``,
``diagnostics.*`` and ``tare.window`` apply at once; ``max_input_age`` and the ``estimator.*``
limits and thresholds go to :meth:`Estimator.reconfigure` (buffers, filters and tare kept); the
filter settings rebuild the Estimator, keeping the tare bias and restarting a tare in progress.

Every subscription callback drains what all four subscriptions already hold and handles it
in receive order (:mod:`.drain`); :mod:`.spin` spins the node. Only the input wrench wakes the
executor: the three mocap subscriptions are in a :class:`~.drain.DrainedGroup`, taken at the next
wrench or by a 20 Hz poll timer (which also bounds how long a stop request waits). Every input is
taken as its serialized bytes (``raw=True``) and read with :mod:`flexmanip_estimator.io.cdr`
(rclpy's deserializer is the fallback for anything that is not plain CDR); the estimate is
published as pre-serialized bytes. docs/benchmark.md has the measurements behind these choices.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping
from typing import Any

from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseArray, PoseStamped, TwistStamped, Vector3Stamped, WrenchStamped
from rclpy.exceptions import NameValidationException
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from std_srvs.srv import Trigger
from visualization_msgs.msg import MarkerArray

from flexmanip_estimator.estimation.interface import ContactEstimator, Input, Reason, Rejection
from flexmanip_estimator.io import cdr, convert
from flexmanip_estimator.io.feed import convert_any, dispatch
from flexmanip_estimator.params import NODE_NAME, ParamError
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.ros import diagnostics
from flexmanip_estimator.ros.diagnostics import INPUTS, Mark, NodeCounters
from flexmanip_estimator.ros.drain import Drain, DrainedGroup
from flexmanip_estimator.ros.frames import OutputFrame
from flexmanip_estimator.ros.outputs import ContactStateOutput, LinkView, quiet_publisher
from flexmanip_estimator.ros.parameters import declare_from_table
from flexmanip_estimator.ros.runtime_parameters import RuntimeParameters
from flexmanip_estimator.ros.spin import run
from flexmanip_estimator.ros.throttle import Gate


def _topic_checked(param: str, values: Mapping[str, Any], create: Callable[..., Any], msg_type: Any,
                   *args: Any, **kwargs: Any) -> Any:
    """``create(msg_type, values[param], *args, **kwargs)``; an invalid topic name -> ParamError naming ``param``."""
    topic = str(values[param])
    try:
        return create(msg_type, topic, *args, **kwargs)
    except (NameValidationException, ValueError) as exc:  # invalid name; ValueError: a bad {substitution}
        first = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
        raise ParamError(f"parameter '{param}' = {topic!r} is not a valid topic name: {first}") from None


EstimatorFactory = Callable[[RigParams, Mapping[str, Any]], ContactEstimator]
_EXCEPTION = "exception"  # the reason under which a sample the estimator raised on is counted
_MSG_TYPES = {Input.POSE: PoseStamped, Input.TWIST: TwistStamped, Input.MARKERS: PoseArray,
              Input.WRENCH: WrenchStamped}
POLL_PERIOD_S = 0.05  # the mocap inputs are taken at least this often (they do not wake the executor)


def _deserialize(role: Input, data: bytes) -> Any:
    """Deserialize with rclpy: the reference for bytes that :mod:`flexmanip_estimator.io.cdr` does not read."""
    return deserialize_message(data, _MSG_TYPES[role])


def default_estimator_factory(rig: RigParams, values: Mapping[str, Any]) -> ContactEstimator:
    """The real :class:`flexmanip_estimator.estimation.estimator.Estimator` (imported lazily)."""
    from flexmanip_estimator.estimation.estimator import Estimator

    return Estimator(rig, dict(values))


class ContactForceEstimatorNode(RuntimeParameters):
    """rclpy node ``contact_force_estimator`` (see the module docstring)."""

    def __init__(self, *, estimator_factory: EstimatorFactory | None = None, **node_kwargs: Any) -> None:
        # overrides auto-declared: the public way to read them (ros/parameters.py replaces them)
        super().__init__(NODE_NAME, automatically_declare_parameters_from_overrides=True, **node_kwargs)
        values, unknown = declare_from_table(self)  # ParamError -> main() prints one line, exits 1
        self.rig = RigParams.from_params(values)  # RigError (a ParamError) likewise
        self.values: dict[str, Any] = values
        if unknown:
            self.get_logger().warning(f"ignoring unknown parameters (not in params.py): {', '.join(unknown)}")
        self._factory = estimator_factory or default_estimator_factory
        self.estimator = self._factory(self.rig, values)
        self._frame_warned: set[Input] = set()

        self._gate = Gate(self, float(values["log.throttle"]))
        self.counters = NodeCounters()
        self._stats = self.counters.inputs
        self._mark = Mark(time.monotonic())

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

        # --- the estimate, pre-serialized: only stamp and force change per sample ----------
        self._frame = OutputFrame(values)  # ParamError for body axes without a body rotation
        self._out = cdr.WrenchWriter(self._frame.frame_id)
        self._pub = _topic_checked("topics.estimate", values, self.create_publisher, WrenchStamped, out_qos)
        self._publish = self._pub.publish  # bytes: rclpy publishes them as they are (no serialization)
        # beside the estimate: its contact state (same rate and QoS) and, rate-limited, what to draw
        self._contact = ContactStateOutput(values)
        self._contact_pub = quiet_publisher(self, Vector3Stamped, "~/contact_state", out_qos)
        # λ's 1σ per axis in the estimate's axes (issue 21): the estimate's rate and QoS, only while subscribed
        self._sigma_msg = Vector3Stamped()
        self._sigma_msg.header.frame_id = self._frame.frame_id
        self._sigma_pub = quiet_publisher(self, Vector3Stamped, "~/estimate_sigma", out_qos)
        self._view = LinkView(self.rig, values)
        self._view_pub = quiet_publisher(self, MarkerArray, "~/visualization", 5)
        self._pose_last: tuple[Any, Any] | None = None  # last body pose (position, quaternion), for the view
        self._markers_last: Any = None  # last marker positions (n, 3), for the view
        self._tare_window = float(values["tare.window"])  # window of the last ~/tare (restarted on a rebuild)

        # handlers in merge order on equal receive stamps: mocap before the wrench that needs it
        self._drain = Drain((self._on_pose, self._on_twist, self._on_markers, self._one_wrench))
        drained = DrainedGroup()
        self._subs = [
            _topic_checked(INPUTS[inp].param, values, self.create_subscription, _MSG_TYPES[inp],
                           self._drain.callback(kind), in_qos,
                           callback_group=None if inp is Input.WRENCH else drained, raw=True)
            for kind, inp in enumerate((Input.POSE, Input.TWIST, Input.MARKERS, Input.WRENCH))
        ]
        self._drain.attach(self._subs)
        self._contact_subscribed = self._view_subscribed = self._sigma_subscribed = False
        self._poll_timer = self.create_timer(POLL_PERIOD_S, self._poll)
        self._tare_srv = self.create_service(Trigger, "~/tare", self._on_tare)
        self._diag_pub = quiet_publisher(self, DiagnosticArray, "/diagnostics", 10)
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
    # Each handler takes the serialized bytes of the raw=True subscriptions (or a message object: tests, tools).
    def _poll(self) -> None:
        """The poll timer: take the mocap that arrived while no wrench woke the executor.

        It also counts the optional outputs' subscribers (asked here, not per estimate).
        """
        self._contact_subscribed = self._contact_pub.get_subscription_count() > 0
        self._view_subscribed = self._view_pub.get_subscription_count() > 0
        self._sigma_subscribed = self._sigma_pub.get_subscription_count() > 0
        self._drain.poll()

    @staticmethod
    def _convert(inp: Input, data: Any) -> tuple[Any, ...] | Rejection:
        """The input's tuple (feed.convert_any), or a ``bad_message`` Rejection (as feed.feed returns one)."""
        try:
            return convert_any(inp, data, _deserialize)
        except convert.MessageError as exc:
            return Rejection(0, Reason.BAD_MESSAGE, str(exc), inp)

    def _on_pose(self, data: Any) -> None:
        c = self._mocap(Input.POSE, data)
        if c is not None:
            self._pose_last = (c[2], c[3])  # for ~/visualization (≤ 30 Hz)

    def _on_twist(self, data: Any) -> None:
        self._mocap(Input.TWIST, data)

    def _on_markers(self, data: Any) -> None:
        c = self._mocap(Input.MARKERS, data)
        if c is not None:
            self._markers_last = c[2]

    def _mocap(self, inp: Input, data: Any) -> tuple[Any, ...] | None:
        st = self._stats[inp]
        st.received += 1
        st.last_rx = time.monotonic()
        c = self._convert(inp, data)
        if isinstance(c, Rejection):
            self._count_input_rejection(c)
            return None
        try:
            rej = dispatch(self.estimator, inp, c)
        except Exception as exc:  # the outermost guard: one bad sample must not take the node down
            self._count_exception(inp, exc)
            return None
        if isinstance(rej, Rejection):
            self._count_input_rejection(rej)
        return c

    def _one_wrench(self, data: Any) -> None:
        """One input wrench -> at most one estimate (hot path, 1-7 kHz): read, estimate, write, publish."""
        st = self._stats[Input.WRENCH]
        st.received += 1
        st.last_rx = time.monotonic()
        c = self._convert(Input.WRENCH, data)
        if isinstance(c, Rejection):
            self._count_wrench_rejection(c)
            return
        try:
            out = dispatch(self.estimator, Input.WRENCH, c)
        except Exception as exc:  # the outermost guard: never let one sample kill the node
            self._count_exception(Input.WRENCH, exc)
            return
        if isinstance(out, Rejection):
            self._count_wrench_rejection(out)
            return
        if out is None:  # not for a wrench (the protocol): nothing to publish
            return
        lam3 = out.lam.tolist()
        try:
            force = self._frame.force(out, lam3)  # lam3 itself in world axes
        except ValueError as exc:  # an estimator without a body rotation: counted, never a crash
            self._count_exception(Input.WRENCH, exc)
            return
        sec, nsec = divmod(c[0], 1_000_000_000)  # header.stamp = the input wrench's
        self._publish(self._out.pack(sec, nsec, force))
        self.counters.published += 1
        self.counters.last_estimate = out
        # Published only to subscribers (counted by the poll timer: a publish to none costs ~8 µs, a MarkerArray
        # ~0.3 ms); the contact state is always computed: /diagnostics reports its margin.
        contact = self._contact.update(lam3, None, fill=self._contact_subscribed)
        if self._contact_subscribed:
            contact.header.stamp = Time(sec=sec, nanosec=nsec)
            self._contact_pub.publish(contact)
        if self._sigma_subscribed:
            self._publish_sigma(out, sec, nsec)
        if self._view_subscribed and self._view.due(out.stamp_ns):
            self._publish_view(out, Time(sec=sec, nanosec=nsec))

    def _publish_sigma(self, est: Any, sec: int, nsec: int) -> None:
        """~/estimate_sigma for one estimate; an estimate without a usable covariance publishes none (warned)."""
        sig = self._frame.sigma(est)
        if sig is None:
            if getattr(est, "lam_cov", None) is not None:  # the naive baseline has none: nothing to warn about
                self._gate.warn("estimate_sigma", "~/estimate_sigma not published: the estimate's covariance is "
                                "not finite (filter.lam_cov_not_finite in /diagnostics)")
            return
        m = self._sigma_msg
        m.header.stamp = Time(sec=sec, nanosec=nsec)
        m.vector.x, m.vector.y, m.vector.z = sig
        self._sigma_pub.publish(m)
        self.counters.sigma_published += 1

    def _publish_view(self, est: Any, stamp: Any) -> None:
        """~/visualization for one estimate (≤ visualization.rate per second of stamps, off the hot path's budget)."""
        try:
            arr = self._view.of_estimate(stamp, est, self._pose_last, self._markers_last,
                                         getattr(self.estimator, "contact_point", None))
        except Exception as exc:  # a drawing problem must never cost an estimate
            self._gate.warn("visualization", f"~/visualization not published: {exc!r}")
            return
        if arr is not None:
            self._view_pub.publish(arr)

    # --- rejections -------------------------------------------------------------------------
    def _count_exception(self, inp: Input, exc: Exception) -> None:
        """The estimator raised on a sample: counted as reason ``exception`` of that input, warned (throttled)."""
        self._stats[inp].rejected[_EXCEPTION] = self._stats[inp].rejected.get(_EXCEPTION, 0) + 1
        if inp is Input.WRENCH:
            dropped = self.counters.wrench_rejected
            dropped[_EXCEPTION] = dropped.get(_EXCEPTION, 0) + 1
        self._gate.warn(f"{INPUTS[inp].key}_exception", f"estimator raised on {INPUTS[inp].human}: {exc!r}")

    def _count_input_rejection(self, rej: Rejection) -> None:
        reason = rej.reason.value
        endpoint = INPUTS[rej.input]
        st = self._stats[rej.input]
        st.rejected[reason] = st.rejected.get(reason, 0) + 1
        if rej.reason is Reason.BAD_FRAME:
            self._warn_frame_once(rej.input, rej.detail)
            return
        self._gate.warn(f"{endpoint.key}.{reason}", f"{endpoint.human} ({self.values[endpoint.param]}) rejected: "
                        f"{reason}: {rej.detail}")

    def _warn_frame_once(self, inp: Input, detail: str) -> None:
        """A wrong frame_id is a configuration error: one warning per topic, then only the counters."""
        if inp in self._frame_warned:
            return
        self._frame_warned.add(inp)
        endpoint = INPUTS[inp]
        self.get_logger().warning(
            f"{endpoint.human} on {self.values[endpoint.param]}: wrong frame ({detail}); every such message "
            "is rejected (bad_frame, counted in /diagnostics); this warning is not repeated")

    def _count_wrench_rejection(self, rej: Rejection) -> None:
        """An input wrench without an estimate: counted by reason, and for the mocap input it waited for."""
        reason = rej.reason.value
        dropped = self.counters.wrench_rejected
        dropped[reason] = dropped.get(reason, 0) + 1
        wrench = self._stats[Input.WRENCH]
        if rej.reason is Reason.BAD_FRAME:
            wrench.rejected[reason] = wrench.rejected.get(reason, 0) + 1
            self._warn_frame_once(Input.WRENCH, rej.detail)
            return
        missing = rej.reason.missing
        if missing is not None:
            self._stats[missing].stale_wrenches += 1
            what = f"{INPUTS[missing].human} ({self.values[INPUTS[missing].param]})"
            self._gate.warn(f"no_estimate.{reason}", f"no estimate: {reason}: {what}: {rej.detail}")
        else:
            wrench.rejected[reason] = wrench.rejected.get(reason, 0) + 1
            self._gate.warn(f"no_estimate.{reason}",
                            f"no estimate: input wrench ({self.values['topics.input_wrench']}): {reason}: {rej.detail}")

    # --- tare ---------------------------------------------------------------------------------
    def _on_tare(self, request: Trigger.Request, response: Trigger.Response) -> Trigger.Response:
        """Start a tare and answer at once (the averaging runs in the next wrench callbacks)."""
        window = float(self.values["tare.window"])
        try:
            self.estimator.tare(window)
        except ValueError as exc:  # e.g. a window the estimator refuses
            response.success = False
            response.message = f"tare not started: {exc}"
            self.get_logger().error(response.message)
            return response
        self.counters.tare_requests += 1
        self.counters.tare_restarted = False
        self._tare_window = window
        response.success = True
        response.message = (
            f"tare started: averaging the input F/T over {window:g} s (keep the handle unloaded); "
            "the bias is applied afterwards, /diagnostics shows the tare state"
        )
        self.get_logger().info(response.message)
        return response

    # --- diagnostics --------------------------------------------------------------------------
    def _publish_diagnostics(self) -> None:
        # the timer's outermost guard: a failing diagnostics period is counted and warned, never fatal
        try:
            self._diag_pub.publish(self.diagnostics())
        except Exception as exc:
            self.counters.diagnostics_errors += 1
            self._gate.warn("diagnostics_exception", f"/diagnostics not published: {exc!r}")

    def diagnostics(self) -> DiagnosticArray:
        """Build the DiagnosticArray (:func:`.diagnostics.build`): one status per input and one for the estimator."""
        health = self.estimator.health()
        counters = dict(self.estimator.counters)
        for sub, key, gap in zip(self._subs, INPUTS, self._drain.seq, strict=True):
            st = self._stats[key]
            # publishers this node's graph knows on the topic: from the same discovery data that
            # matches its reader, so a player can wait for it before sending best-effort samples
            st.publishers = sub.get_publisher_count()
            st.lost = gap.lost
        arr, self._mark = diagnostics.build(time.monotonic(), self.get_clock().now().to_msg(), self.counters,
                                            self._mark, health=health, counters=counters,
                                            s=diagnostics.Settings.from_values(self.values),
                                            contact=self._contact.diagnostics())
        return arr


def main(args: list[str] | None = None) -> int:
    """``python -m flexmanip_estimator.ros.node``: as the console script (:func:`.spin.run` of this node)."""
    return run(ContactForceEstimatorNode, args)


if __name__ == "__main__":
    sys.exit(main())
