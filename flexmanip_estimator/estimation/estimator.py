"""The estimator: raw mocap + F/T samples -> the rig's filtered state -> λ at each F/T stamp (eqs. 1-11, 19-20).

One code path for the live node (arrival order) and the bag replay (log-time order). A thin
facade: every input passes the :class:`~.gate.InputGate` (frame ids, finiteness, magnitudes,
quaternion norm, marker count and reach from P_C, stamps), then the state path: one call of the
compiled kernel per message (:mod:`.kernel`: the F/T smoother, the scheduling of mocap corrections
at t − lag, the constrained-state filter and the model's solve), and an F/T sample becomes an
:class:`Estimate`. Each refusal is a
:class:`Rejection` with a reason from :data:`REASONS`, and is counted.

Reasons: ``no_pose`` (no pose yet), ``stale_pose`` (newest pose more than ``max_input_age`` before
the F/T stamp), ``too_old`` (F/T stamp before the filter's), ``warming_up`` (the filter's covariance
above the estimator.warmup_* thresholds), ``awaiting_contact_point`` (contact_point.auto: no tip
marker yet), ``bad_frame`` (pose/markers frame not frames.world, when the caller passes it; twist
frame not frames.body/frames.world; wrench frame not estimator.input_ft_frame), ``non_finite``,
``too_large`` (estimator.*_max limits), ``bad_quaternion`` (| |q| − 1 | > estimator.quat_norm_tol;
else normalised), ``bad_markers`` (wrong count), ``out_of_order``/``duplicate`` (stamp not after
the stream's last; dropped), ``future_stamp`` (> estimator.future_tolerance ahead of the newest stamp
seen, 20 in a row are taken as a forward time jump; or ahead of its own stream's last, 3 in a row are
a gap in it), ``time_reset`` (a stamp more than estimator.time_reset_threshold behind its stream's
last: buffers and filters reset, the sample kept), ``out_of_reach`` (a marker beyond the
inextensible link's reach from P_C), ``ill_conditioned`` (the model refused the state, or cond > estimator.cond_max),
``ft_fault`` (the F/T sensor delivered non-finite, zero, frozen or saturated packets for longer than
estimator.ft_gate_burst; shorter faults and spikes are predicted across by the kernel's F/T gate, the estimate
published with ``Estimate.ft_held`` set: docs/interfaces.md).
The per-sample marker fit is the baseline :class:`flexmanip_estimator.baselines.fit.FitEstimator`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.config import EstimatorConfig, default_model
from flexmanip_estimator.estimation.gate import REASONS, InputGate
from flexmanip_estimator.estimation.interface import Estimate, FloatArray, Health, Rejection
from flexmanip_estimator.estimation.kernel import layout as KL  # noqa: N812
from flexmanip_estimator.estimation.kernel.api import FilterKernel, reason_name
from flexmanip_estimator.estimation.wrench import WrenchMap
from flexmanip_estimator.rig import RigParams

__all__ = ["REASONS", "Estimate", "Estimator", "EstimatorConfig", "Rejection"]

# Settings the filters' state depends on: a change needs a new Estimator (the node then rebuilds it).
# twist_cutoff, ab_* are the fit baseline's filters; refused here too, as before it moved out.
# the kernel's outputs of one wrench, contiguous in F (layout.py): copied once per estimate
_OUT0, _OUT1 = KL.F_OUT_LAM, KL.F_OUT_LCOV + 9  # one copy: λ ... the mean, the F/T gate, the Jacobian, λ's covariance
_LCOV = KL.F_OUT_LCOV - _OUT0
_POS, _COND, _TAU = KL.F_OUT_POS - _OUT0, KL.F_OUT_COND - _OUT0, KL.F_OUT_TAU - _OUT0
assert KL.F_OUT_LAM < KL.F_OUT_LAMB < KL.F_OUT_MD < KL.F_OUT_COND < KL.F_OUT_TAU < KL.F_OUT_POS < KL.F_OUT_X
_REBUILD = ("twist_cutoff", "ab_rate_cutoff", "ab_rate_model", "ab_noise_ref", "buffer_size",
            "frame_world", "frame_body", "input_smoothing", "contact_point_sigma")


class Estimator:
    """Raw samples in, :class:`Estimate` or :class:`Rejection` out (docs/architecture.md).

    Args:
        rig: the rig.
        config: an :class:`EstimatorConfig` or a parameter mapping (dotted names).
        model: a ContactModel (default: ``ContactModel(rig)``; injectable for tests).
    """

    def __init__(self, rig: RigParams, config: EstimatorConfig | Mapping[str, Any] | None = None,
                 *, model: Any = None) -> None:
        config = EstimatorConfig.of(config)
        self.rig = rig
        self.config = config
        self.model = model = default_model(rig, model)
        link = model.link
        tension = getattr(link, "hanging_tension", None) if getattr(link, "tension_dependent", False) else None
        self._co = link.coeffs() if tension is None else link.coeffs(tension)  # the link at rest, for health
        self.wrench_map = WrenchMap(rig.input_ft_position, rig.input_ft_quat)
        self.gate = InputGate(rig, config, self._on_time_reset, predicts_ft_faults=True)
        self.counters = self.gate.counters
        self._kernel = FilterKernel(model, rig, config)
        self._tare_key: tuple[int, str] | None = None  # (bias version, tare state) the kernel was last given
        self._clear_state()

    # ---------------------------------------------------------------- state
    def _clear_state(self) -> None:
        self._kernel.reset()
        self._alpha_last = 0.0
        self._last_solution: tuple[Any, ...] | None = None

    def _on_time_reset(self) -> None:
        """The gate saw a time reset: buffers and filters restart, a running tare is cancelled."""
        self._clear_state()
        self.wrench_map.cancel_tare()

    def _reject(self, stamp_ns: int, reason: str, detail: str = "") -> Rejection:
        return self.gate.reject(stamp_ns, reason, detail, "wrench")

    # ---------------------------------------------------------------- inputs
    def on_pose(self, stamp_ns: int, position: FloatArray, quat: FloatArray,
                frame_id: str | None = None) -> Rejection | None:
        """Body pose in world (R_o, quaternion x y z w body -> world) at its capture stamp.

        ``frame_id`` (the message's header.frame_id; None: not checked) must be frames.world.
        """
        g = self.gate.check_pose(stamp_ns, position, quat, frame_id)
        if isinstance(g, Rejection):
            return g
        x, y, z, qx, qy, qz, qw = g.floats
        self._kernel.pose(g.t, x, y, z, qx, qy, qz, qw, 1.0)
        self.counters["pose_accepted"] += 1
        return self.gate.reset_rejection(g.t, "pose") if g.reset else None

    def on_twist(self, stamp_ns: int, frame_id: str, linear: FloatArray, angular: FloatArray) -> Rejection | None:
        """Body twist; ``frame_id`` body -> (V_o, ω) body axes; world -> (Ṙ_o, ω) world axes (contract)."""
        g = self.gate.check_twist(stamp_ns, frame_id, linear, angular)
        if isinstance(g, Rejection):
            return g
        self._kernel.twist(g.t, g.world, g.floats)
        self.counters["twist_accepted"] += 1
        return self.gate.reset_rejection(g.t, "twist") if g.reset else None

    def on_markers(self, stamp_ns: int, points: FloatArray, frame_id: str | None = None) -> Rejection | None:
        """Link markers in world, ``points[i]`` at ``markers.arclengths[i]``; NaN rows = occluded.

        ``frame_id`` (the message's header.frame_id; None: not checked) must be frames.world.
        """
        # P_C read after the stamp check: a time reset there moves it back to the prior
        g = self.gate.check_markers(stamp_ns, points, frame_id, lambda: self.contact_point)
        if isinstance(g, Rejection):
            return g
        self._kernel.markers(g.t, np.ascontiguousarray(g.points, dtype=np.float64), bool(g.visible))
        self.counters["markers_accepted" if g.visible else "markers_occluded"] += 1
        return self.gate.reset_rejection(g.t, "markers") if g.reset else None

    def on_wrench(self, stamp_ns: int, frame_id: str, force: FloatArray, torque: FloatArray) -> Estimate | Rejection:
        """Handle F/T sample (sensor frame) -> λ at its stamp, or why not."""
        g = self.gate.check_wrench(stamp_ns, frame_id, force, torque)
        if isinstance(g, Rejection):
            return g
        t = g.t
        self.counters["wrench_accepted"] += 1
        if g.reset:
            return self.gate.reset_rejection(t, "wrench")
        wm = self.wrench_map
        fed = False
        if wm.tare_state in ("armed", "running") and not g.fault:
            fed = not wm.accumulate(t, g.force, g.torque) and wm.tare_state == "running"
        out = self._estimate(t, g.floats)
        if fed and self._kernel.ft_held:
            wm.retract(g.force, g.torque)
        return out

    def _estimate(self, t: int, raw: list[float]) -> Estimate | Rejection:
        """The state filter at the F/T stamp: one kernel call (``kernel/fusion.py: k_wrench``).

        ``raw``: the sensor's (force, torque), 6 floats. A tare means the handle is released: the model is
        then driven by the sensor's deviation from the tare's running mean (the kernel's reference), not by
        the bias being measured.
        """
        wm = self.wrench_map
        kn = self._kernel
        state = wm.tare_state
        if state == "running" or self._tare_key != (wm.bias_version, state):  # the tare moved: tell the kernel
            mean = wm.running_mean()
            bias = wm.bias_list
            kn.set_tare(bias, bias if mean is None else mean)
            self._tare_key = (wm.bias_version, state)
        code = kn.wrench(t, raw[0], raw[1], raw[2], raw[3], raw[4], raw[5])
        if code != KL.R_OK:
            return self._reject(t, reason_name(code), "model" if code == KL.R_ILL else "state filter")
        # one copy of the outputs (λ, λ_b, μ̇, cond, tip z, τ, R_o, the mean, λ's covariance); the Estimate's arrays
        # are views of it
        o = kn.F[_OUT0:_OUT1].copy()
        x0 = KL.F_OUT_X - _OUT0
        ab = o[x0 + KL.M_AB:x0 + KL.M_AB + 2]
        q = math.hypot(ab[0], ab[1])
        defined = q >= self.config.q_eps
        if defined:
            self._alpha_last = math.atan2(ab[1], ab[0])
        res, used = kn.last_markers()
        R = o[x0 + KL.M_R:x0 + KL.M_R + 9].reshape(3, 3)
        pos = o[_POS:_POS + 3]  # R_o from the constraint (eq. 11)
        cond = float(o[_COND])
        self._last_solution = (cond, q, self._alpha_last, defined, t, R, pos, ab)
        self.counters["estimates"] += 1
        return Estimate(t, o[0:3], q, self._alpha_last, defined, cond, res, ab, o[x0 + KL.M_ABD:x0 + KL.M_ABD + 2],
                        o[_TAU:_TAU + 6], used, body_rotation=R, body_position=pos, ft_held=kn.ft_held,
                        lam_cov=o[_LCOV:_LCOV + 9].reshape(3, 3), lam_cov_fresh=kn.lam_cov_fresh)

    def reset(self) -> None:
        """Drop every buffered sample and filter state (e.g. on a clock jump seen by the node); keeps the tare."""
        self.gate.reset(self.gate.newest or 0, "reset() called")

    def tare(self, window_s: float) -> None:
        """Average the raw input F/T (sensor frame) over the next ``window_s`` s; subtract it afterwards."""
        self.wrench_map.tare(window_s)

    # ---------------------------------------------------------------- health
    @property
    def contact_point(self) -> np.ndarray | None:
        """P_C in world (eq. 7): the filter's, else the prior; None while ``contact_point.auto`` has none yet."""
        return self._kernel.contact_point

    @property
    def tare_bias(self) -> FloatArray:
        """The input F/T tare bias (6,) [force, torque], sensor frame."""
        return self.wrench_map.bias

    def health(self) -> Health:
        """Cheap snapshot for /diagnostics (:class:`Health`; also readable as the flat mapping of ``Health.flat``).

        Per input (pose, twist, markers, wrench): last stamp, age behind the newest stamp seen (any
        input), rate; of the last estimate: cond, q, α, alpha_defined; of the last marker correction:
        marker_residual, markers_used; ``constraint_error`` (|Ω| of eq. 11 at the last estimate, m);
        ``contact_point``; the tare; time resets, the last reset, counters; the filter's ``filter.*``.
        """
        gate = self.gate
        sol = self._last_solution
        constraint_error = None
        cond = q = alpha = defined = None
        if sol is not None:
            cond, q, alpha, defined, _, R, pos, ab = sol
            cp = self.contact_point
            if cp is not None:
                tip_b = self.model.link.tip_position(self._co, ab)
                constraint_error = float(np.linalg.norm(R @ tip_b + pos - cp))
        wm = self.wrench_map
        kn = self._kernel
        residual = used = None
        res_k, used_k = kn.last_markers()
        if used_k.any():
            residual, used = res_k.tolist(), used_k.tolist()
        cp_now = self.contact_point
        return Health(
            newest_stamp_ns=gate.newest, inputs=gate.inputs_health(), last_cond=cond, last_q=q, last_alpha=alpha,
            alpha_defined=defined, marker_residual=residual, markers_used=used, constraint_error=constraint_error,
            contact_point=None if cp_now is None else cp_now.tolist(), contact_point_samples=0,
            tare_state=wm.tare_state, tare_bias=wm.bias.tolist(), tare_samples=wm.tare_samples,
            time_resets=gate.time_resets, last_reset=gate.last_reset, pending=0, counters=dict(self.counters),
            filter=kn.health())

    def reconfigure(self, config: EstimatorConfig | Mapping[str, Any]) -> bool:
        """Apply new settings in place if they leave buffers, filters and the tare valid; False if not.

        Limits, thresholds, ``input_ft_frame``, ``q_eps``, ``max_input_age``, ``mocap_lag*`` and
        ``warmup_*`` take effect from the next sample, nothing reset. A change of :data:`_REBUILD`
        (the filters, ``buffer_size``, the frames) needs a new Estimator: nothing is applied, False.
        """
        if not isinstance(config, EstimatorConfig):
            config = EstimatorConfig.from_params(config)
        if any(getattr(config, f) != getattr(self.config, f) for f in _REBUILD):
            return False
        self.config = config
        self.gate.configure(config)
        self._kernel.configure(config)
        return True
