"""The node's outputs beside the estimate: ``~/contact_state`` and ``~/visualization`` (docs/interfaces.md).

:class:`ContactStateOutput` turns each estimate's λ into a ``geometry_msgs/Vector3Stamped``
(x = F_n, y = ‖F_t‖, z = friction-cone margin; :mod:`flexmanip_estimator.contact`) and keeps what
/diagnostics reports about it. :class:`LinkView` builds the ``visualization_msgs/MarkerArray``
(world frame): the link's centreline from the estimated (a, b) and mode shape
(:class:`~flexmanip_estimator.centreline.Centreline`), the body, the measured markers, the
contact point P_C, λ at P_C and the input force at the handle F/T, as arrows of
:data:`FORCE_SCALE` m per N. Both are built from plain numbers, so the README's picture
(``scripts/render_visualization.py``) draws exactly what the node publishes.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np
from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import Point, Vector3Stamped
from numpy.typing import ArrayLike
from rclpy.event_handler import PublisherEventCallbacks
from rclpy.node import Node
from rclpy.publisher import Publisher
from rclpy.qos import QoSProfile
from std_msgs.msg import ColorRGBA
from visualization_msgs.msg import Marker, MarkerArray

from flexmanip_estimator.centreline import Centreline
from flexmanip_estimator.contact import contact_state, unit_normal
from flexmanip_estimator.model.rotations import matrix_to_quat, quat_to_matrix
from flexmanip_estimator.rig import RigParams

FORCE_SCALE = 0.01  # m of arrow per N of force (the hanging rig's 13.7 N: 0.14 m, about half the link)
LIFETIME_S = 1.0  # markers vanish from RViz this long after the last update (estimates stopped)
NAMESPACE = "flexmanip"
# Marker ids within NAMESPACE, in the order of LinkView.markers.
IDS = {"body": 0, "centreline": 1, "markers": 2, "contact_point": 3, "lambda": 4, "input_force": 5}

# rclpy gives every publisher two QoS event handlers (incompatible QoS, incompatible type) by default.
_NO_EVENTS = PublisherEventCallbacks(use_default_callbacks=False)


def quiet_publisher(node: Node, msg_type: Any, topic: str, qos: QoSProfile | int) -> Publisher:
    """A publisher for an optional output, without rclpy's default QoS event handlers.

    Each handler is a waitable that the executor walks in Python at every wake-up, ~9 µs apiece here, and
    the node wakes about once per wrench: the eight of the four optional outputs cost ~70 µs of CPU per
    wrench (docs/benchmark.md). A mismatched subscriber still warns on its own side; the estimate's
    publisher and the four input subscriptions keep rclpy's handlers.
    """
    return node.create_publisher(msg_type, topic, qos, event_callbacks=_NO_EVENTS)


class ContactStateOutput:
    """λ -> (F_n, ‖F_t‖, margin) per estimate, the message to publish, and the period's worst margin."""

    def __init__(self, values: Mapping[str, Any]) -> None:
        self.msg = Vector3Stamped()
        self.msg.header.frame_id = str(values["frames.world"])
        self._v = self.msg.vector
        self.last: tuple[float, float, float] | None = None
        self.margin_min = math.inf  # lowest margin since the last diagnostics
        self.configure(values)

    def configure(self, values: Mapping[str, Any]) -> None:
        """Apply contact.* (live parameters: nothing else to reset)."""
        self.normal = unit_normal(values["contact.normal"])
        self.mu = float(values["contact.friction_coefficient"])
        self.margin_warn = float(values["contact.margin_warn"])

    def update(self, lam: Sequence[float], stamp: Time | None, fill: bool = True) -> Vector3Stamped:
        """Fill the message for one estimate (λ world, stamp = the input wrench's; None: leave it); a few flops.

        ``fill`` False: only the state /diagnostics reports (the message's checked setters cost ~1.5 µs, paid
        per estimate only while someone subscribes).
        """
        fn, ft, margin = self.last = contact_state(lam, self.normal, self.mu)
        self.margin_min = min(self.margin_min, margin)
        if not fill:
            return self.msg
        v = self._v
        v.x, v.y, v.z = fn, ft, margin
        if stamp is not None:
            self.msg.header.stamp = stamp
        return self.msg

    def diagnostics(self) -> tuple[list[str], list[tuple[str, str]]]:
        """(warnings, key/values) for the estimator's DiagnosticStatus; starts a new period."""
        warnings: list[str] = []
        values: list[tuple[str, str]] = [("contact.normal", _vec(self.normal)),
                                         ("contact.friction_coefficient", f"{self.mu:g}")]
        if self.last is not None:
            fn, ft, margin = self.last
            values += [("contact.normal_force_N", f"{fn:.4g}"), ("contact.tangential_force_N", f"{ft:.4g}")]
            if self.mu > 0.0:
                low = self.margin_min
                values += [("contact.margin_N", f"{margin:.4g}"), ("contact.margin_min_N", f"{low:.4g}")]
                if low < self.margin_warn:
                    what = (f"friction margin {low:.3g} N < contact.margin_warn {self.margin_warn:g} N")
                    if fn < 0.0:
                        what += " (pulling contact, F_n < 0: an attachment, not a friction contact)"
                    warnings.append(what)
        self.margin_min = math.inf
        return warnings, values


def _vec(v: Sequence[float]) -> str:
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def _color(r: float, g: float, b: float, a: float = 1.0) -> ColorRGBA:
    return ColorRGBA(r=r, g=g, b=b, a=a)


def _point(x: ArrayLike) -> Point:
    x = np.asarray(x, dtype=float)
    return Point(x=float(x[0]), y=float(x[1]), z=float(x[2]))


class LinkView:
    """What the estimator believes, as one MarkerArray in world (rate-limited by stamp)."""

    def __init__(self, rig: RigParams, values: Mapping[str, Any], link: Any = None) -> None:
        self.rig = rig
        self.centreline = Centreline(rig, link=link)
        self.frame_id = str(values["frames.world"])
        self.next_ns = 0  # stamp from which the next MarkerArray is due
        self.configure(values)
        life = Duration(sec=int(LIFETIME_S), nanosec=int((LIFETIME_S % 1.0) * 1e9))
        diameter = float(rig.link_diameter)
        spec = {  # id -> (type, scale, colour)
            "body": (Marker.CUBE, rig.body_size.tolist(), _color(0.55, 0.57, 0.62, 0.55)),
            "centreline": (Marker.LINE_STRIP, [max(diameter, 0.004), 0.0, 0.0], _color(0.12, 0.47, 0.71)),
            "markers": (Marker.SPHERE_LIST, [0.012] * 3, _color(1.0, 0.5, 0.05)),
            "contact_point": (Marker.SPHERE, [0.02] * 3, _color(0.84, 0.15, 0.16)),
            "lambda": (Marker.ARROW, [0.006, 0.012, 0.02], _color(0.84, 0.15, 0.16)),
            "input_force": (Marker.ARROW, [0.006, 0.012, 0.02], _color(0.17, 0.63, 0.17)),
        }
        self.markers: dict[str, Marker] = {}
        for name, (kind, scale, color) in spec.items():
            m = Marker(ns=NAMESPACE, id=IDS[name], type=kind, action=Marker.ADD, color=color, lifetime=life)
            m.header.frame_id = self.frame_id
            m.scale.x, m.scale.y, m.scale.z = (float(s) for s in scale)
            m.pose.orientation.w = 1.0
            self.markers[name] = m
        self.msg = MarkerArray(markers=list(self.markers.values()))

    def configure(self, values: Mapping[str, Any]) -> None:
        """Apply visualization.* (live)."""
        self.enabled = bool(values["visualization.enabled"])
        self.period_ns = round(1e9 / float(values["visualization.rate"]))

    def due(self, stamp_ns: int) -> bool:
        """True at most once per period of estimate stamps (a stamp that jumped back restarts the period)."""
        if not self.enabled or (stamp_ns < self.next_ns and self.next_ns - stamp_ns <= self.period_ns):
            return False
        self.next_ns = stamp_ns + self.period_ns
        return True

    def of_estimate(self, stamp: Time, est: Any, pose_last: tuple[Any, Any] | None, markers_world: Any,
                    contact_point: Any) -> MarkerArray | None:
        """:meth:`update` for one estimate; None before any pose.

        The body is drawn where the estimator believes it is (the state filter's R, R_o), else at the last
        pose (``pose_last``: position, quaternion).
        """
        if pose_last is None:
            return None
        R_est, p_est = getattr(est, "body_rotation", None), getattr(est, "body_position", None)
        if R_est is not None and p_est is not None:
            p, q = p_est, matrix_to_quat(R_est)
        else:
            p, q = pose_last
        tau = getattr(est, "tau", None)
        return self.update(stamp, ab=getattr(est, "ab", (0.0, 0.0)), position=p, quat=q, markers_world=markers_world,
                           contact_point=contact_point, lam=est.lam,
                           force_body=(0.0, 0.0, 0.0) if tau is None else tau[:3])

    def update(self, stamp: Time, *, ab: ArrayLike, position: ArrayLike, quat: ArrayLike,
               markers_world: np.ndarray | None, contact_point: ArrayLike | None,
               lam: ArrayLike, force_body: ArrayLike) -> MarkerArray:
        """The MarkerArray for one estimate.

        Args: stamp (the estimate's); ab (2,) m; position (3,) m and unit quaternion (x, y, z, w),
        body -> world, of the body at (about) that stamp; markers_world (n, 3) the last measured markers (NaN rows
        skipped) or None; contact_point P_C (3,) or None; lam λ (3,) N world; force_body the input
        force at the body origin, body axes (the tared τ[:3]), N.
        """
        p = np.asarray(position, dtype=float)
        R = quat_to_matrix(np.asarray(quat, dtype=float))
        mk = self.markers
        for m in self.msg.markers:
            m.header.stamp = stamp
        body = mk["body"].pose
        body.position = _point(p)
        o = body.orientation
        o.x, o.y, o.z, o.w = (float(v) for v in np.asarray(quat, dtype=float))
        line = self.centreline.world(ab, R, p)
        mk["centreline"].points = [_point(x) for x in line]
        pts = [] if markers_world is None else [x for x in np.asarray(markers_world, float) if np.isfinite(x).all()]
        mk["markers"].points = [_point(x) for x in pts]
        pc = line[-1] if contact_point is None else np.asarray(contact_point, float)
        mk["contact_point"].pose.position = _point(pc)
        lam_w = np.asarray(lam, dtype=float)
        mk["lambda"].points = [_point(pc), _point(pc + FORCE_SCALE * lam_w)]
        ft = R @ np.asarray(self.rig.input_ft_position, float) + p
        mk["input_force"].points = [_point(ft), _point(ft + FORCE_SCALE * (R @ np.asarray(force_body, float)))]
        return self.msg

