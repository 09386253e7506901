"""Scheduling of the constrained-state filter against the F/T stream (issue 12).

Mocap samples (pose, markers) are measurements of the filter at their capture stamps; F/T samples
drive it. At an F/T stamp t the estimate uses every mocap sample stamped at or before t − lag and
predicts the rest of the way with the model (eqs. 19-20) and the F/T samples in between, so it only
depends on samples that have surely arrived: the live node (arrival order) and the bag replay
(log order) then compute the same thing. ``lag`` is measured online (``mocap_lag < 0``): the
largest delay seen between a mocap stamp and the newest F/T stamp at its arrival, plus 2 ms,
rounded up to 5 ms steps.

The mean is kept at the last correction (the *anchor*) and at the newest F/T stamp (the *head*);
the model's accelerations μ̇ solved at every F/T stamp since the anchor are kept, so that a
correction at t_m moves the anchor there and re-integrates the head from it with those
accelerations (one solve per F/T sample, whatever the lag). A mocap sample older than the anchor
(it arrived later than the lag allowed) is dropped and counted (``late_samples``).
"""

from __future__ import annotations

import bisect
import math
from collections import deque
from dataclasses import dataclass
from typing import Any

import numpy as np

from flexmanip_estimator.baselines.fit.markers import MarkerFitter
from flexmanip_estimator.estimation.state_filter import (
    AB,
    ABD,
    PC,
    ConstrainedStateFilter,
    Floats,
    NoiseTracker,
    State,
    W,
    from_floats,
    step_floats,
    to_floats,
)
from flexmanip_estimator.model.rotations import unit_quat_to_matrix as quat_to_matrix

_SIG_P0 = 0.5e-3  # m: conservative priors of the measurement noise (left within a few samples)
_SIG_R0 = math.radians(0.3)
_SIG_M0 = 0.5e-3
_SIG_FLOOR = 1e-6  # noise-free (synthetic) input must not make the filter singular
_LAG_STEP_NS = 5_000_000
_LAG_WINDOW = 256  # mocap samples over which the arrival delay's maximum is taken
_FT_KEEP_NS = 400_000_000  # F/T history kept behind the newest stamp
_REINIT_RUN = 5
_REINIT_GAP_NS = 500_000_000  # a pose this long after the last one starts the filter afresh
_RANK = {"pose": 0, "markers": 1, "twist": 2}
_TWIST_SIG_V = 0.05  # m/s, rad/s: conservative noise of a tracker's twist (it only speeds up the warm-up)
_TWIST_SIG_W = 0.1  # consecutive poses refused by the gate: re-initialise from the pose


@dataclass
class Node:
    """The mean at one stamp, the model's solution there (λ, μ̇, tension) and the tip's body z (eq. 8)."""

    t: int
    state: State
    tau: np.ndarray
    sol: Any
    tip_z: float = math.nan


@dataclass
class FusionConfig:
    """Settings of :class:`StateFusion` (``estimator.*`` / ``contact_point.*`` parameters)."""

    max_input_age_ns: int = 50_000_000
    mocap_lag: float = -1.0  # s; < 0: measured online
    lag_max: float = 0.03  # s: the measured lag is capped here
    warmup_rate_sigma: float = 0.1  # m/s, σ of (ȧ, ḃ) below which estimates start
    warmup_angular_sigma: float = 0.15  # rad/s, σ of ω
    warmup_contact_sigma: float = 1e-3  # m, σ of P_C
    contact_point_sigma: float = 0.5e-3  # m, prior σ of a given P_C once markers refine it
    contact_point_auto: bool = False


@dataclass
class FusionCounters:
    """Counts for /diagnostics (the outlier counts are the state filter's own)."""

    late_samples: int = 0
    reinitialisations: int = 0
    infeasible_poses: int = 0
    gap_restarts: int = 0


class StateFusion:
    """Mocap + F/T -> filtered state and λ at each F/T stamp (see the module doc)."""

    def __init__(self, model: Any, rig: Any, cfg: FusionConfig, model_errors: tuple[type[BaseException], ...]) -> None:
        self.model = model
        self.rig = rig
        self.cfg = cfg
        self.errors = model_errors
        self.filter = ConstrainedStateFilter(model)
        # the model's float hot path, or its plain solve (an injected test model may only have that)
        self._solve_floats = getattr(model, "solve_floats", None) or self._solve_via_arrays
        self.n_markers = int(np.asarray(rig.marker_arclengths).size)
        self.pc_given = None if cfg.contact_point_auto else np.array(rig.contact_point, dtype=float)
        self.fitter = MarkerFitter(model.link, rig.marker_arclengths, rig.link_root)
        self.counters = FusionCounters()
        self.reset()

    # ---------------------------------------------------------------- state
    def reset(self) -> None:
        """Forget everything but the configuration (time reset)."""
        self.filter = ConstrainedStateFilter(self.model)
        self.noise_p = NoiseTracker(3, _SIG_P0**2)
        self.noise_q = NoiseTracker(4, 3.0 / 16.0 * _SIG_R0**2)
        self.noise_m = [NoiseTracker(3, _SIG_M0**2) for _ in range(self.n_markers)]
        self.pending: list[tuple[int, int, int, str, Any]] = []  # (stamp, rank, seq, kind, payload), sorted
        self._seq = 0
        self.acc: list[tuple[int, Any]] = []  # (F/T stamp, μ̇ (8 floats) solved there), since the anchor
        self._acc_t: list[int] = []
        self._acc0 = (0.0,) * 8
        self.t_anchor: int | None = None
        self.anchor: State | None = None
        self.head: tuple[int, Floats] | None = None  # the mean at the newest F/T stamp, float form
        self.last_node: Node | None = None
        self.newest_ft: int | None = None
        self.newest_pose: int | None = None
        self.delays: deque[int] = deque(maxlen=_LAG_WINDOW)
        self.lag_ns = 0 if self.cfg.mocap_lag < 0 else round(self.cfg.mocap_lag * 1e9)
        self.contact_point: np.ndarray | None = None if self.pc_given is None else self.pc_given.copy()
        self.markers_seen = False
        self.tension = float(getattr(self.model.link, "hanging_tension", 0.0))
        self.pose_updates = 0
        self.t_last_pose: int | None = None
        self.last_residual = np.zeros(self.n_markers)
        self.last_used = np.zeros(self.n_markers, bool)
        self._last_quat: np.ndarray | None = None
        self.recent_poses: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=16)
        self.warm = False
        self._warm_dirty = True

    # ---------------------------------------------------------------- inputs
    def _arrival(self, t: int) -> None:
        if self.newest_ft is not None and self.cfg.mocap_lag < 0:
            self.delays.append(max(0, self.newest_ft - t))
            # coarse steps: the live node and a replay of its recording then settle on the same lag
            d = max(self.delays) + 2_000_000
            cap = round(self.cfg.lag_max * 1e9)
            self.lag_ns = min(cap, -(-d // _LAG_STEP_NS) * _LAG_STEP_NS)

    def _queue(self, t: int, kind: str, payload: Any) -> None:
        self._seq += 1
        # same stamp: pose, then markers, then twist, whatever order they arrived in
        bisect.insort(self.pending, (t, _RANK[kind], self._seq, kind, payload))
        if len(self.pending) > 4096:  # nothing drives the filter (no F/T for seconds): keep the newest
            del self.pending[0]

    def add_pose(self, t: int, pos: np.ndarray, quat: np.ndarray) -> None:
        """A validated body pose (quaternion normalised)."""
        self._arrival(t)
        self.newest_pose = t if self.newest_pose is None else max(self.newest_pose, t)
        payload = (np.array(pos, dtype=float), quat_to_matrix(quat), np.array(quat, dtype=float))
        self.recent_poses.append((t, payload[0], payload[1]))
        self._queue(t, "pose", payload)

    def _measure_noise(self, t: int, kind: str, payload: Any) -> None:
        """Feed the noise trackers when a sample is applied, in stamp order.

        Like the corrections, they then do not depend on the order in which the topics arrived.
        """
        if kind == "pose":
            pos, _, q = payload
            if self._last_quat is not None and float(q @ self._last_quat) < 0.0:
                q = -q  # same hemisphere, so that differences measure noise
            self._last_quat = q
            self.noise_p.update(t, pos)
            self.noise_q.update(t, q)
        elif kind == "markers":
            for i, tr in enumerate(self.noise_m):
                if np.isfinite(payload[i]).all():
                    tr.update(t, payload[i])
                else:
                    tr.restart_window()

    def add_markers(self, t: int, points: np.ndarray, *, visible: bool | None = None) -> None:
        """Validated marker positions (n, 3), NaN rows occluded; ``visible``: whether any row is (None: look)."""
        self._arrival(t)
        P = np.asarray(points, dtype=float)
        if visible is None:
            visible = bool(np.isfinite(P).all(axis=1).any())
        if visible:
            self._queue(t, "markers", P.copy())

    def add_twist(self, t: int, world: bool, v: np.ndarray, w: np.ndarray) -> None:
        """A validated twist; it corrects the velocities during the warm-up only (see the state filter's doc)."""
        self._queue(t, "twist", (world, np.array(v, dtype=float), np.array(w, dtype=float)))

    # ---------------------------------------------------------------- noise
    def sigmas(self) -> tuple[float, float, float]:
        """Measured σ of pose position (m), pose rotation (rad), markers (m)."""
        sp = math.sqrt(max(self.noise_p.var, _SIG_FLOOR**2))
        sr = math.sqrt(max(16.0 / 3.0 * self.noise_q.var, _SIG_FLOOR**2))
        vm = [tr.var for tr in self.noise_m if tr.n > 0] or [self.noise_m[0].var if self.noise_m else _SIG_M0**2]
        sm = math.sqrt(max(float(np.mean(vm)), _SIG_FLOOR**2))
        return sp, sr, sm

    # ---------------------------------------------------------------- the model along the chain
    def _solve_via_arrays(self, R: list[float], V: list[float], w: list[float], ab: list[float],  # noqa: PLR0917
                          abd: list[float], tau: list[float], tension: float) -> tuple[Any, list[float]]:
        sol = self.model.solve(np.reshape(R, (3, 3)), V, w, ab, abd, tau, tension=tension)
        md = np.asarray(sol.mu_dot, dtype=float)
        if not np.isfinite(md).all():  # a non-finite λ alone is the caller's to refuse
            raise ArithmeticError("non-finite accelerations")
        return sol, md.tolist()

    def _solve(self, m: Floats, tau: list[float]) -> tuple[Floats, Any, Any, float]:
        """The model (eqs. 19-20) at the mean ``m``: (m, solution, μ̇ floats, R_e,z).

        A mean outside the link's reach (the model refuses it) is pulled 2 % inward and solved again;
        the returned ``m`` is then that one.
        """
        f = self.filter
        R, ab, w, abd = m
        try:
            V, ez = f.velocity_floats(ab, w, abd, self.tension)
            sol, md = self._solve_floats(R, V, w, ab, abd, tau, self.tension)
        except self.errors:
            ab = f.clamp_ab(np.array(ab) * 0.98, self.tension).tolist()
            m = (R, ab, w, abd)
            V, ez = f.velocity_floats(ab, w, abd, self.tension)
            sol, md = self._solve_floats(R, V, w, ab, abd, tau, self.tension)
        self.tension = float(sol.tension)
        return m, sol, md, ez

    def _integrate_floats(self, t0: int, m: Floats, T: int) -> Floats:
        """Mean at ``T`` from ``m`` at ``t0`` with the accelerations solved at the F/T stamps between.

        The accelerations of the previous chain are reused after a correction: they depend on the state
        smoothly, and a correction moves it by the mocap noise, so re-solving them would change the
        mean by ~(∂μ̇/∂x) δx lag²/2, orders below that noise.
        """
        acc = self.acc
        j = bisect.bisect_right(self._acc_t, t0) - 1
        t = t0
        n = len(acc)
        while t < T:
            mu = acc[j][1] if j >= 0 else self._acc0
            t_next = acc[j + 1][0] if j + 1 < n else T
            t_next = min(t_next, T)
            if t_next > t:
                m = step_floats(m, mu, (t_next - t) * 1e-9)
                t = t_next
            j += 1
        return m

    def _integrate(self, t0: int, s: State, T: int) -> State:
        """:meth:`_integrate_floats` on a :class:`State` (a copy when ``T <= t0``)."""
        if T <= t0:
            return s.copy()
        return from_floats(self._integrate_floats(t0, to_floats(s), T), s.pc)

    def _move_anchor(self, t: int) -> None:
        """Predict the filter (mean and covariance) from the anchor to ``t``."""
        assert self.anchor is not None and self.t_anchor is not None
        s = self._integrate(self.t_anchor, self.anchor, t)
        self.filter.state = s
        self.filter.propagate_cov((t - self.t_anchor) * 1e-9, s.w)
        self.t_anchor = t

    def _set_anchor(self, t: int, s: State) -> None:
        self._warm_dirty = True  # the covariance changed
        self.t_anchor = t
        self.anchor = s
        self.head = None

    def _trim(self) -> None:
        """Drop accelerations no integration can need any more (before the anchor's interval)."""
        if self.t_anchor is None:
            return
        j = bisect.bisect_right(self._acc_t, self.t_anchor) - 1
        if j > 0:
            del self.acc[:j]
            del self._acc_t[:j]

    # ---------------------------------------------------------------- initialisation
    def _auto_contact_point(self, t: int, P: np.ndarray) -> None:
        pose = self._pose_near(t)
        if pose is None:
            return
        fit = self.fitter.fit_world(P, pose[0], pose[1])
        if fit.ok:
            self.contact_point = np.asarray(fit.tip_world, dtype=float)

    def _pose_near(self, t: int) -> tuple[np.ndarray, np.ndarray] | None:
        best = None
        for tt, pos, R in self.recent_poses:
            if abs(tt - t) <= 2_000_000 and (best is None or abs(tt - t) < abs(best[0] - t)):
                best = (tt, (pos, R))
        return None if best is None else best[1]

    def _initialise(self, t: int, pos: np.ndarray, R: np.ndarray) -> bool:
        if self.contact_point is None:
            return False
        sp, sr, _ = self.sigmas()
        f = self.filter
        pc_free = self.markers_seen
        mismatch = f.initialise(R, pos, self.contact_point, self.tension, sig_p=sp, sig_r=sr,
                                pc_sigma=self._pc_sigma(), pc_free=pc_free)
        reach = max(5e-3, 10.0 * (sp + sr * self.rig.link_length))
        if mismatch > reach:
            self.counters.infeasible_poses += 1
            f.state = None
            return False
        self.pose_updates = 1
        self.warm = False
        assert f.state is not None
        self._set_anchor(t, f.state)
        return True

    def _restart_after_gap(self, t: int, pos: np.ndarray, R: np.ndarray) -> bool:
        """After a tracking loss: the pose and P_C fix the shape again, the predicted velocities are kept.

        Over a loss of well under a second the model's prediction keeps the velocities to ~(model error)
        × gap, so they start at half the warm-up thresholds instead of unknown: no second warm-up.
        """
        f = self.filter
        assert f.state is not None
        w, abd, pc, pc_free, P_pc = f.state.w, f.state.abd, f.state.pc, f.pc_free, f.P[PC, PC].copy()
        sp, sr, _ = self.sigmas()
        mismatch = f.initialise(R, pos, pc, self.tension, sig_p=sp, sig_r=sr, pc_sigma=self._pc_sigma(),
                                pc_free=pc_free)
        if mismatch > max(5e-3, 10.0 * (sp + sr * self.rig.link_length)):
            return False
        f.state.w, f.state.abd = w, abd
        f.P[W, W] = np.eye(3) * (0.5 * self.cfg.warmup_angular_sigma) ** 2
        f.P[ABD, ABD] = np.eye(2) * (0.5 * self.cfg.warmup_rate_sigma) ** 2
        if pc_free:
            f.P[PC, PC] = P_pc
        self.counters.gap_restarts += 1
        return True

    def _pc_sigma(self) -> float:
        if self.cfg.contact_point_auto:
            return max(self.cfg.contact_point_sigma, 2.0 * self.sigmas()[2])
        return self.cfg.contact_point_sigma

    # ---------------------------------------------------------------- corrections
    def _apply(self, t: int, kind: str, payload: Any) -> None:
        self._measure_noise(t, kind, payload)
        f = self.filter
        if kind == "markers" and not self.markers_seen:
            self.markers_seen = True
            if self.contact_point is None:
                self._auto_contact_point(t, payload)
        if f.state is None:
            if kind == "pose":
                self._initialise(t, payload[0], payload[1])
            return
        assert self.t_anchor is not None
        if kind == "twist":
            # warm-up only; a twist is stamped mid-window and arrives late: taken at the anchor (velocities
            # change little in a few ms) rather than lost
            if not self.warm:
                world, v, w = payload
                assert self.anchor is not None
                R = f.state.R if t <= self.t_anchor else self._integrate(self.t_anchor, self.anchor, t).R
                if world:
                    v, w = R.T @ v, R.T @ w
                if t > self.t_anchor:
                    self._move_anchor(t)
                f.update_twist(v, w, self.tension, _TWIST_SIG_V, _TWIST_SIG_W)
                self._set_anchor(self.t_anchor, f.state)
            return
        if t < self.t_anchor:
            self.counters.late_samples += 1
            return
        self._move_anchor(t)
        sp, sr, sm = self.sigmas()
        if kind == "pose":
            pos, R, _ = payload
            gap = t - (self.t_last_pose if self.t_last_pose is not None else t)
            self.t_last_pose = t
            if gap > _REINIT_GAP_NS or (gap > self.cfg.max_input_age_ns and not self._restart_after_gap(t, pos, R)):
                f.state = None
                self._initialise(t, pos, R)
                return
            ok, _ = f.update_pose(pos, R, self.tension, sp, sr)
            if ok:
                self.pose_updates += 1
            elif f.pose_reject_run >= _REINIT_RUN:
                self.counters.reinitialisations += 1
                f.state = None
                self._initialise(t, pos, R)
                return
        else:
            if not f.pc_free:
                f.free_contact_point(self._pc_sigma())
            res, used = f.update_markers(payload, self.tension, sm)
            self.last_residual, self.last_used = res, used
        self._set_anchor(t, f.state)

    # ---------------------------------------------------------------- the F/T step
    def at_wrench(self, t: int, tau: np.ndarray) -> tuple[str | None, Node | None]:
        """Drive the filter to the F/T stamp ``t`` with ``tau`` (6,); returns (reason, node)."""
        tau = np.asarray(tau, dtype=float)
        self.newest_ft = t if self.newest_ft is None else max(self.newest_ft, t)
        limit = t - self.lag_ns
        while self.pending and self.pending[0][0] <= limit:
            tm, _, _, kind, payload = self.pending.pop(0)
            self._apply(tm, kind, payload)
        if self.contact_point is None:
            return "awaiting_contact_point", None
        if self.newest_pose is None:
            return "no_pose", None
        f = self.filter
        if f.state is None or self.anchor is None or self.t_anchor is None:
            return "warming_up", None
        if t < self.t_anchor or (self._acc_t and t <= self._acc_t[-1]):
            return "too_old", None
        head = self.head
        if head is None:
            m = self._integrate_floats(self.t_anchor, to_floats(self.anchor), t)
        else:
            m = self._integrate_floats(head[0], head[1], t)
        m, sol, md, ez = self._solve(m, tau.tolist())
        self.acc.append((t, md))
        self._acc_t.append(t)
        self.head = (t, m)
        s = from_floats(m, self.anchor.pc)
        self._trim()
        if len(self.acc) > 8192:  # no correction for seconds (then stale anyway): bound the memory
            self._set_anchor(t, s)
            self._trim()
        node = Node(t, s, tau, sol, ez)
        self.last_node = node
        if t - self.newest_pose > self.cfg.max_input_age_ns:
            return "stale_pose", node
        if self._warm_dirty and not self.warm:  # latched until the filter starts afresh
            self.warm = self._warm()
            self._warm_dirty = False
        if not self.warm:
            return "warming_up", node
        return None, node

    def _warm(self) -> bool:
        f = self.filter
        c = self.cfg
        if self.pose_updates < 1:
            return False
        return (f.sigma(ABD) <= c.warmup_rate_sigma and f.sigma(W) <= c.warmup_angular_sigma
                and (not f.pc_free or f.sigma(PC) <= c.warmup_contact_sigma) and f.sigma(AB) <= 5e-3)

    def health(self) -> dict[str, Any]:
        """Flat diagnostics of the filter."""
        f = self.filter
        sp, sr, sm = self.sigmas()
        out: dict[str, Any] = {
            "warming_up": not self.warm,
            "mocap_lag_s": self.lag_ns * 1e-9,
            "noise.pose_position_m": sp,
            "noise.pose_rotation_rad": sr,
            "noise.markers_m": sm,
            "process_noise_scale": f.q_scale,
            "pose_outliers": f.pose_outliers,
            "marker_outliers": f.marker_outliers,
            "late_samples": self.counters.late_samples,
            "reinitialisations": self.counters.reinitialisations,
            "gap_restarts": self.counters.gap_restarts,
            "infeasible_poses": self.counters.infeasible_poses,
            "contact_point_sigma_m": f.sigma(PC) if (f.state is not None and f.pc_free) else 0.0,
        }
        if f.state is not None:
            out["sigma.ab_m"] = f.sigma(AB)
            out["sigma.ab_rate_mps"] = f.sigma(ABD)
            out["sigma.omega_radps"] = f.sigma(W)
        return out
