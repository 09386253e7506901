"""The per-sample marker fit baseline: each marker sample fitted on its own, kinematic filters for the rates.

Formerly ``estimator.state: fit`` of the Estimator. Per F/T sample (``on_wrench``): τ from the
handle F/T (:mod:`flexmanip_estimator.estimation.wrench`), the mocap state aligned to its stamp
(:mod:`.timeline`): δ = (R_o, R, a, b) with (a, b) fitted to the markers (:mod:`.markers`),
μ = (V_o, ω, ȧ, ḃ) from tracking filters (:mod:`.filters`), then ``ContactModel.solve``
(eqs. 19-20) -> λ in world. Markers are required.

Inputs pass the same :class:`~flexmanip_estimator.estimation.gate.InputGate` as the Estimator's. Its own
reasons: ``no_*``/``stale_*`` (nothing buffered / nearest sample more than ``max_input_age`` from the
F/T stamp), ``too_old`` (F/T stamp before the buffer), ``out_of_reach`` (a marker beyond the link's
reach or a fit residual above estimator.marker_residual_max), ``ill_conditioned``,
``awaiting_contact_point`` (contact_point.auto averaging the first tip markers).
Markers and world-frame twists need the body pose at their own stamp; when it has not arrived yet
they wait (≤ 64) until it does, or until an F/T sample needs them (then the pose is extrapolated,
bounded by max_input_age); rejections found then are counted only.
Implements :class:`~flexmanip_estimator.estimation.interface.ContactEstimator`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from flexmanip_estimator.baselines.fit.filters import AccelTrackingFilter, NoiseEstimator, TrackingFilter
from flexmanip_estimator.baselines.fit.markers import MarkerFitter
from flexmanip_estimator.baselines.fit.timeline import Timeline
from flexmanip_estimator.estimation.config import EstimatorConfig, default_model
from flexmanip_estimator.estimation.gate import REASONS, InputGate
from flexmanip_estimator.estimation.interface import Estimate, FloatArray, Health, Rejection
from flexmanip_estimator.estimation.wrench import WrenchMap
from flexmanip_estimator.model.errors import MODEL_ERRORS
from flexmanip_estimator.model.rotations import unit_quat_to_matrix
from flexmanip_estimator.rig import RigParams

__all__ = ["FitEstimator"]

_AB_DT_REF = 1.0 / 240.0  # marker interval at which estimator.ab_rate_cutoff holds (with ab_noise_ref)
_WARM_START_NS = 20_000_000  # reuse the previous estimate's link tension if it is at most 20 ms old
_MAX_PENDING = 64


class FitEstimator:
    """Raw samples in, :class:`Estimate` or :class:`Rejection` out, the state from per-sample marker fits.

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
        self.fitter = MarkerFitter(link, rig.marker_arclengths, rig.link_root, q_eps=config.q_eps,
                                   residual_max=config.marker_residual_max, tension=tension)
        self.wrench_map = WrenchMap(rig.input_ft_position, rig.input_ft_quat)
        self.timeline = Timeline(config.buffer_size, config.max_input_age)
        self.timeline.set_lags(config.lag_pose, config.lag_twist, config.lag_markers)
        self._twist_filter = TrackingFilter(6, config.twist_cutoff) if config.twist_cutoff > 0.0 else None
        adaptive = config.ab_noise_ref > 0.0 and config.ab_rate_model == "ca"
        self._ab_filter: TrackingFilter | AccelTrackingFilter = (
            AccelTrackingFilter(2, config.ab_rate_cutoff, _AB_DT_REF if adaptive else None)
            if config.ab_rate_model == "ca" else TrackingFilter(2, config.ab_rate_cutoff))
        self._ab_noise = NoiseEstimator(2, config.ab_noise_ref**2) if adaptive else None
        self._model_errors = MODEL_ERRORS
        self.gate = InputGate(rig, config, self._on_time_reset)
        self.counters = self.gate.counters
        self._no_residual = np.zeros(rig.marker_arclengths.size)
        self._no_used = np.zeros(rig.marker_arclengths.size, bool)
        self._no_residual.setflags(write=False)
        self._no_used.setflags(write=False)
        self._tip_index = int(np.argmax(rig.marker_arclengths))
        self._tip_is_marker = abs(float(rig.marker_arclengths[self._tip_index]) - rig.link_length) < 1e-6
        self._kind = "wrench"  # input being handled (for the per-input rejection counters of deferred samples)
        self._clear_state()
        self._contact_point: np.ndarray | None = None if rig.contact_point_auto else np.array(rig.contact_point)
        self._cp_sum = np.zeros(3)
        self._cp_n = 0

    # ---------------------------------------------------------------- state
    def _clear_state(self) -> None:
        self.timeline.clear()
        if self._twist_filter is not None:
            self._twist_filter.reset()
        self._ab_filter.reset()
        if self._ab_noise is not None:
            self._ab_noise.reset()
        self.fitter.reset()
        self._pending: list[tuple[int, str, Any]] = []
        self._alpha_last = 0.0
        self._last_fit: Any = None
        self._last_solution: tuple[Any, ...] | None = None
        # Link tension of the previous estimate and its stamp: warm start of the "tensioned" shape's
        # fixed point (one solve instead of four; the tension moves little in one F/T period).
        self._tension: tuple[int, float] | None = None

    def _on_time_reset(self) -> None:
        """The gate saw a time reset: buffers and filters restart, a running tare is cancelled."""
        self._clear_state()
        self.wrench_map.cancel_tare()

    def _reject(self, stamp_ns: int, reason: str, detail: str = "") -> Rejection:
        return self.gate.reject(stamp_ns, reason, detail, self._kind)

    # ---------------------------------------------------------------- inputs
    def on_pose(self, stamp_ns: int, position: FloatArray, quat: FloatArray,
                frame_id: str | None = None) -> Rejection | None:
        """Body pose in world (R_o, quaternion x y z w body -> world) at its capture stamp."""
        g = self.gate.check_pose(stamp_ns, position, quat, frame_id)
        if isinstance(g, Rejection):
            return g
        self.timeline.push_pose(g.t, g.position, g.quat)
        self.counters["pose_accepted"] += 1
        self._kind = "pose"
        self._process_pending(g.t, extrapolate=False)
        return self.gate.reset_rejection(g.t, "pose") if g.reset else None

    def on_twist(self, stamp_ns: int, frame_id: str, linear: FloatArray, angular: FloatArray) -> Rejection | None:
        """Body twist; ``frame_id`` body -> (V_o, ω) body axes; world -> (Ṙ_o, ω) world axes (contract)."""
        g = self.gate.check_twist(stamp_ns, frame_id, linear, angular)
        if isinstance(g, Rejection):
            return g
        self._kind = "twist"
        if g.world:
            self._defer_or_run(g.t, "twist", np.concatenate((g.linear, g.angular)))
        else:
            self._ingest_twist(g.t, g.linear, g.angular)
        return self.gate.reset_rejection(g.t, "twist") if g.reset else None

    def on_markers(self, stamp_ns: int, points: FloatArray, frame_id: str | None = None) -> Rejection | None:
        """Link markers in world, ``points[i]`` at ``markers.arclengths[i]``; NaN rows = occluded."""
        g = self.gate.check_markers(stamp_ns, points, frame_id)
        if isinstance(g, Rejection):
            return g
        self._kind = "markers"
        r = self._defer_or_run(g.t, "markers", g.points)
        if g.reset:
            return self.gate.reset_rejection(g.t, "markers")
        return r

    def on_wrench(self, stamp_ns: int, frame_id: str, force: FloatArray, torque: FloatArray) -> Estimate | Rejection:
        """Handle F/T sample (sensor frame) -> λ at its stamp, or why not."""
        g = self.gate.check_wrench(stamp_ns, frame_id, force, torque)
        if isinstance(g, Rejection):
            return g
        self._kind = "wrench"
        t = g.t
        cfg = self.config
        self.counters["wrench_accepted"] += 1
        if g.reset:
            return self.gate.reset_rejection(t, "wrench")
        wm = self.wrench_map
        if wm.tare_state in ("armed", "running"):
            wm.accumulate(t, g.force, g.torque)
        fx, fy, fz, mx, my, mz = g.floats
        tau = wm.tau((fx, fy, fz), (mx, my, mz))
        if self._pending:
            self._process_pending(t, extrapolate=True)
        if self._contact_point is None:
            return self._reject(t, "awaiting_contact_point", f"{self._cp_n}/{self.rig.contact_point_auto_samples}")
        tl = self.timeline
        reason, pos, quat = tl.pose_at(t)
        if reason:
            return self._reject(t, reason, "pose")
        reason, tw = tl.twist_at(t)
        if reason:
            return self._reject(t, reason, "twist")
        reason, md = tl.modes_at(t)
        if reason:
            return self._reject(t, reason, "markers")
        assert pos is not None and quat is not None and tw is not None and md is not None
        R = unit_quat_to_matrix(quat)
        ab = md[:2]  # md is a fresh array: views, no copies needed
        ab_dot = md[2:]
        try:
            warm = self._tension
            tension = warm[1] if warm is not None and 0 < t - warm[0] <= _WARM_START_NS else None
            sol = self.model.solve(R, tw[:3], tw[3:], ab, ab_dot, tau, tension=tension)
        except self._model_errors as exc:
            return self._reject(t, "ill_conditioned", f"model: {exc}")
        lam = np.asarray(sol.lam, dtype=float)
        cond = float(sol.cond)
        if not np.isfinite(lam).all():
            return self._reject(t, "non_finite", "model returned a non-finite lambda")
        if not cond <= cfg.cond_max:
            return self._reject(t, "ill_conditioned", f"cond {cond:.3g}")
        q = math.hypot(ab[0], ab[1])
        defined = q >= cfg.q_eps
        if defined:
            self._alpha_last = math.atan2(ab[1], ab[0])
        fit = self._last_fit
        if fit is not None:
            res, used = fit.residual, fit.used  # read-only, one pair per marker sample
        else:
            res, used = self._no_residual, self._no_used
        self._last_solution = (cond, q, self._alpha_last, defined, t, R, pos, ab)
        self._tension = (t, float(sol.tension))
        self.counters["estimates"] += 1
        return Estimate(t, lam, q, self._alpha_last, defined, cond, res, ab, ab_dot, tau, used)

    def reset(self) -> None:
        """Drop every buffered sample and filter state (e.g. on a clock jump seen by the node); keeps the tare."""
        self.gate.reset(self.gate.newest or 0, "reset() called")

    def tare(self, window_s: float) -> None:
        """Average the raw input F/T (sensor frame) over the next ``window_s`` s; subtract it afterwards."""
        self.wrench_map.tare(window_s)

    # ---------------------------------------------------------------- internals
    def _defer_or_run(self, t: int, kind: str, payload: np.ndarray) -> Rejection | None:
        """Run now if the body pose at ``t`` is known (bracketed), else queue until it is."""
        newest_pose = self.timeline.pose.newest_ns
        if newest_pose is not None and t <= newest_pose:
            self._process_pending(newest_pose, extrapolate=False)
            return self._run_deferred(t, kind, payload)
        self._pending.append((t, kind, payload))
        if len(self._pending) > _MAX_PENDING:
            self._pending.pop(0)
            self.counters["pending_dropped"] += 1
        return None

    def _process_pending(self, t_limit: int, *, extrapolate: bool) -> None:
        if not self._pending:
            return
        newest_pose = self.timeline.pose.newest_ns
        if newest_pose is None:
            return
        limit = t_limit if extrapolate else newest_pose
        lags = self.timeline.lag_ns
        keep = []
        for item in self._pending:
            # At an F/T stamp, a deferred sample is only forced through (pose extrapolated) once it is
            # older than its stream's alignment lag, so the result does not depend on arrival order.
            lag = (lags[1] if item[1] == "twist" else lags[2]) if extrapolate else 0
            if item[0] <= limit - lag:
                if self._run_deferred(item[0], item[1], item[2]) is not None:
                    self.counters["deferred_rejections"] += 1
            else:
                keep.append(item)
        self._pending = keep

    def _run_deferred(self, t: int, kind: str, payload: np.ndarray) -> Rejection | None:
        outer, self._kind = self._kind, kind
        try:
            return self._run_deferred_inner(t, kind, payload)
        finally:
            self._kind = outer

    def _run_deferred_inner(self, t: int, kind: str, payload: np.ndarray) -> Rejection | None:
        reason, pos, quat = self.timeline.pose_at(t, lagged=False)
        if reason:
            return self._reject(t, reason, f"{kind}: no body pose at its stamp")
        assert pos is not None and quat is not None
        R = unit_quat_to_matrix(quat)
        if kind == "twist":
            self._ingest_twist(t, R.T @ payload[:3], R.T @ payload[3:])
            return None
        return self._ingest_markers(t, payload, pos, R)

    def _ingest_twist(self, t: int, v: np.ndarray, w: np.ndarray) -> None:
        z = np.concatenate((v, w))
        rate = None
        if self._twist_filter is not None:
            z, rate = self._twist_filter.update(t, z)
        if self.timeline.twist.n and t <= self.timeline.twist.t[self.timeline.twist.head]:
            return
        self.timeline.push_twist(t, z, rate)
        self.counters["twist_accepted"] += 1

    def _ingest_markers(self, t: int, P: np.ndarray, pos: np.ndarray, R: np.ndarray) -> Rejection | None:
        if not np.isfinite(P).any():
            self.counters["markers_occluded"] += 1
            return None  # all occluded: the last fit is held (stale after max_input_age)
        fit = self.fitter.fit_world(P, pos, R)
        if not fit.ok:
            if fit.reason == "no_markers":
                return None
            return self._reject(t, fit.reason if fit.reason in REASONS else "bad_markers", fit.detail)
        ring = self.timeline.modes
        if ring.n and t <= ring.t[ring.head]:
            return None
        if self._ab_noise is not None:
            var = self._ab_noise.update(t, fit.ab)
            self._ab_filter.set_noise_var(var / self.config.ab_noise_ref**2)  # type: ignore[union-attr]
        _, ab_dot = self._ab_filter.update(t, fit.ab)
        ring.push(t, (fit.ab[0], fit.ab[1], ab_dot[0], ab_dot[1]))
        fit.residual.setflags(write=False)
        fit.used.setflags(write=False)
        self._last_fit = fit
        self.counters["markers_accepted"] += 1
        if self._contact_point is None:
            tip = P[self._tip_index] if self._tip_is_marker and fit.used[self._tip_index] else fit.tip_world
            self._cp_sum += tip
            self._cp_n += 1
            if self._cp_n >= self.rig.contact_point_auto_samples:
                self._contact_point = self._cp_sum / self._cp_n
        return None

    # ---------------------------------------------------------------- health
    @property
    def contact_point(self) -> np.ndarray | None:
        """P_C in world (eq. 7), or None while ``contact_point.auto`` is still averaging."""
        return None if self._contact_point is None else self._contact_point.copy()

    @property
    def tare_bias(self) -> FloatArray:
        """The input F/T tare bias (6,) [force, torque], sensor frame."""
        return self.wrench_map.bias

    def health(self) -> Health:
        """Cheap snapshot for /diagnostics (the keys of the Estimator's :meth:`health`, ``filter`` empty)."""
        gate = self.gate
        fit = self._last_fit
        sol = self._last_solution
        constraint_error = None
        cond = q = alpha = defined = None
        if sol is not None:
            cond, q, alpha, defined, _, R, pos, ab = sol
            cp = self.contact_point
            if cp is not None:
                tip_b = self.model.link.tip_position(self.fitter.co, ab)
                constraint_error = float(np.linalg.norm(R @ tip_b + pos - cp))
        wm = self.wrench_map
        cp_now = self.contact_point
        return Health(
            newest_stamp_ns=gate.newest, inputs=gate.inputs_health(), last_cond=cond, last_q=q, last_alpha=alpha,
            alpha_defined=defined, marker_residual=None if fit is None else fit.residual.tolist(),
            markers_used=None if fit is None else fit.used.tolist(), constraint_error=constraint_error,
            contact_point=None if cp_now is None else cp_now.tolist(),
            contact_point_samples=self._cp_n, tare_state=wm.tare_state, tare_bias=wm.bias.tolist(),
            tare_samples=wm.tare_samples, time_resets=gate.time_resets, last_reset=gate.last_reset,
            pending=len(self._pending), counters=dict(self.counters), filter={})

    def reconfigure(self, config: EstimatorConfig | Mapping[str, Any]) -> bool:
        """Apply new settings in place if they leave buffers, filters and the tare valid; False if not.

        Limits, thresholds, ``input_ft_frame``, ``q_eps``, ``marker_residual_max``, the alignment lags and
        ``max_input_age`` take effect from the next sample, nothing reset. A change of the filters
        (``twist_cutoff``, ``ab_rate_cutoff``, ``ab_rate_model``, ``ab_noise_ref``, ``input_smoothing``),
        ``buffer_size`` or the frames needs a new estimator: nothing is applied and False is returned.
        """
        if not isinstance(config, EstimatorConfig):
            config = EstimatorConfig.from_params(config)
        rebuild = ("twist_cutoff", "ab_rate_cutoff", "ab_rate_model", "ab_noise_ref", "buffer_size",
                   "frame_world", "frame_body", "input_smoothing", "contact_point_sigma")
        if any(getattr(config, f) != getattr(self.config, f) for f in rebuild):
            return False
        self.config = config
        self.fitter.q_eps = float(config.q_eps)
        self.fitter.residual_max = float(config.marker_residual_max)
        self.timeline.max_age_ns = round(config.max_input_age * 1e9)
        self.timeline.set_lags(config.lag_pose, config.lag_twist, config.lag_markers)
        self.gate.configure(config)
        return True
