"""The estimator: raw mocap + F/T samples -> the rig's filtered state -> λ at each F/T stamp (eqs. 1-11, 19-20).

One code path for the live node (arrival order) and the bag replay (log-time order). A thin
facade: every input passes the :class:`~.gate.InputGate` (frame ids, finiteness, magnitudes,
quaternion norm, marker count and reach from P_C, stamps), then the state path (the
constrained-state filter of :mod:`.fusion`, the F/T through :mod:`.wrench_filter` and
:mod:`.wrench`), and an F/T sample becomes an :class:`Estimate`. Each refusal is a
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
inextensible link's reach from P_C), ``ill_conditioned`` (ModelError or cond > estimator.cond_max).
The per-sample marker fit is the baseline :class:`flexmanip_estimator.baselines.fit.FitEstimator`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from flexmanip_estimator.estimation.config import EstimatorConfig, fusion_config
from flexmanip_estimator.estimation.fusion import StateFusion
from flexmanip_estimator.estimation.gate import REASONS, InputGate
from flexmanip_estimator.estimation.interface import Estimate, FloatArray, Health, Rejection
from flexmanip_estimator.estimation.wrench import WrenchMap
from flexmanip_estimator.estimation.wrench_filter import WrenchSmoother
from flexmanip_estimator.model.errors import MODEL_ERRORS
from flexmanip_estimator.rig import RigParams

__all__ = ["REASONS", "Estimate", "Estimator", "EstimatorConfig", "Rejection"]

# Settings the filters' state depends on: a change needs a new Estimator (the node then rebuilds it).
# twist_cutoff, ab_* are the fit baseline's filters; refused here too, as before it moved out.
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
        if config is None:
            config = EstimatorConfig()
        elif not isinstance(config, EstimatorConfig):
            config = EstimatorConfig.from_params(config)
        self.rig = rig
        self.config = config
        if model is None:
            from flexmanip_estimator.model.dynamics import ContactModel

            model = ContactModel(rig)
        self.model = model
        link = model.link
        tension = getattr(link, "hanging_tension", None) if getattr(link, "tension_dependent", False) else None
        self._co = link.coeffs() if tension is None else link.coeffs(tension)  # the link at rest, for health
        self.wrench_map = WrenchMap(rig.input_ft_position, rig.input_ft_quat)
        self._model_errors = MODEL_ERRORS
        self.gate = InputGate(rig, config, self._on_time_reset)
        self.counters = self.gate.counters
        self._fusion = StateFusion(model, rig, fusion_config(config, rig.contact_point_auto), self._model_errors)
        self._smoother = WrenchSmoother() if config.input_smoothing else None
        self._clear_state()

    # ---------------------------------------------------------------- state
    def _clear_state(self) -> None:
        self._fusion.reset()
        if self._smoother is not None:
            self._smoother.reset()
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
        self._fusion.add_pose(g.t, g.position, g.quat)
        self.counters["pose_accepted"] += 1
        return self.gate.reset_rejection(g.t, "pose") if g.reset else None

    def on_twist(self, stamp_ns: int, frame_id: str, linear: FloatArray, angular: FloatArray) -> Rejection | None:
        """Body twist; ``frame_id`` body -> (V_o, ω) body axes; world -> (Ṙ_o, ω) world axes (contract)."""
        g = self.gate.check_twist(stamp_ns, frame_id, linear, angular)
        if isinstance(g, Rejection):
            return g
        self._fusion.add_twist(g.t, g.world, g.linear, g.angular)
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
        self._fusion.add_markers(g.t, g.points, visible=g.visible)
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
        if wm.tare_state in ("armed", "running"):
            wm.accumulate(t, g.force, g.torque)
        return self._estimate(t, g.floats)

    def _estimate(self, t: int, raw: list[float]) -> Estimate | Rejection:
        """The constrained-state filter at the F/T stamp (estimation/fusion.py); ``raw``: the sensor's 6 floats."""
        wm = self.wrench_map
        # A tare means the handle is released: the true input wrench is zero while it runs. The model is then
        # driven by the sensor's deviation from the mean so far, not by the bias being measured (else it
        # accelerates the body with the bias and the mocap has to pull it back); the smoother sees the
        # bias-corrected signal throughout, so the end of the tare is no step for it.
        mean = wm.running_mean()
        bias = wm.bias_list
        ref = bias if mean is None else mean.tolist()
        z = [raw[i] - ref[i] for i in range(6)]
        if self._smoother is not None:
            z = self._smoother.update_floats(t, z)
        z = [z[i] + bias[i] for i in range(6)]  # WrenchMap.tau subtracts the bias again
        tau = wm.tau(z[:3], z[3:])
        try:
            reason, node = self._fusion.at_wrench(t, tau)
        except self._model_errors as exc:
            return self._reject(t, "ill_conditioned", f"model: {exc}")
        if node is None:
            return self._reject(t, reason or "internal_error", "state filter")
        sol = node.sol
        lam = np.asarray(sol.lam, dtype=float)
        cond = float(sol.cond)
        lx, ly, lz = lam.tolist()  # floats: a numpy reduction on 3 numbers costs more than the check
        if not (math.isfinite(lx) and math.isfinite(ly) and math.isfinite(lz)):
            return self._reject(t, "non_finite", "model returned a non-finite lambda")
        if not cond <= self.config.cond_max:
            return self._reject(t, "ill_conditioned", f"cond {cond:.3g}")
        if reason is not None:
            return self._reject(t, reason, "state filter")
        st = node.state
        ab = st.ab.copy()
        q = math.hypot(ab[0], ab[1])
        defined = q >= self.config.q_eps
        if defined:
            self._alpha_last = math.atan2(ab[1], ab[0])
        fu = self._fusion
        res, used = fu.last_residual.copy(), fu.last_used.copy()
        # the tip in body axes (eq. 8) at the tension the solve used; the constraint gives R_o
        pos = st.pc - st.R @ np.array((ab[0], ab[1], node.tip_z))
        self._last_solution = (cond, q, self._alpha_last, defined, t, st.R, pos, ab)
        self.counters["estimates"] += 1
        return Estimate(t, lam, q, self._alpha_last, defined, cond, res, ab, st.abd.copy(), tau, used,
                        body_rotation=st.R, body_position=pos)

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
        st = self._fusion.filter.state
        if st is not None:
            return st.pc.copy()
        cp = self._fusion.contact_point
        return None if cp is None else cp.copy()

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
        fu = self._fusion
        residual = used = None
        if fu.last_used.any():
            residual, used = fu.last_residual.tolist(), fu.last_used.tolist()
        cp_now = self.contact_point
        return Health(
            newest_stamp_ns=gate.newest, inputs=gate.inputs_health(), last_cond=cond, last_q=q, last_alpha=alpha,
            alpha_defined=defined, marker_residual=residual, markers_used=used, constraint_error=constraint_error,
            contact_point=None if cp_now is None else cp_now.tolist(), contact_point_samples=0,
            tare_state=wm.tare_state, tare_bias=wm.bias.tolist(), tare_samples=wm.tare_samples,
            time_resets=gate.time_resets, last_reset=gate.last_reset, pending=0, counters=dict(self.counters),
            filter=fu.health())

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
        self._fusion.cfg = fusion_config(config, self.rig.contact_point_auto)
        if config.mocap_lag >= 0:
            self._fusion.lag_ns = round(config.mocap_lag * 1e9)
        return True
