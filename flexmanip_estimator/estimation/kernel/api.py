"""The Python side of the kernel: it owns the preallocated state arrays and makes one call per message.

:class:`FilterKernel` is the only owner of the filter's state and covariance. Python converts messages,
validates them (``Estimator``), calls one entry point per message and reads the outputs; everything
numeric happens in the compiled kernels (fusion.py, filter.py, smoother.py, model.py).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from flexmanip_estimator.estimation.kernel import layout as L  # noqa: N812
from flexmanip_estimator.estimation.kernel.filter import sigma as _sigma
from flexmanip_estimator.estimation.kernel.filter import wk_size
from flexmanip_estimator.estimation.kernel.fusion import e_markers, e_pose, e_reset, e_twist, e_wrench, sigmas
from flexmanip_estimator.estimation.kernel.model_data import model_arrays
from flexmanip_estimator.model.rotations import unit_quat_to_matrix

REASONS = L.REASON_NAMES


@dataclass(frozen=True)
class KernelSettings:
    """What the kernel reads of the estimator's settings (an :class:`~..config.EstimatorConfig`'s fields)."""

    max_input_age: float
    mocap_lag: float
    mocap_lag_max: float
    warmup_rate_sigma: float
    warmup_angular_sigma: float
    warmup_contact_sigma: float
    contact_point_sigma: float
    cond_max: float
    input_smoothing: bool
    force_max: float
    torque_max: float
    ft_gate: bool
    ft_gate_k: float
    ft_gate_force_rate: float
    ft_gate_torque_rate: float
    ft_gate_burst: float
    ft_force_range: float
    ft_torque_range: float

    @classmethod
    def of(cls, config: Any) -> KernelSettings:
        """From an EstimatorConfig (any object with these attribute names)."""
        return cls(**{k: getattr(config, k) for k in cls.__dataclass_fields__})


class FilterKernel:
    """The state filter, its scheduling and the F/T smoother on preallocated arrays (one call per message).

    Args:
        model: the :class:`~flexmanip_estimator.model.dynamics.ContactModel`.
        rig: the rig (marker arclengths, contact point, F/T sensor pose, link length).
        settings: :class:`KernelSettings` (or anything :meth:`KernelSettings.of` reads).
    """

    def __init__(self, model: Any, rig: Any, settings: Any) -> None:
        n = int(np.asarray(rig.marker_arclengths).size)
        self.n = n
        width = max(16, 3 * n, 7)
        f, i = True, False
        shapes: list[tuple[bool, tuple[int, ...]]] = [
            (f, (L.F_SIZE,)), (i, (L.I_SIZE,)), (f, (L.NX, L.NX)),
            (f, (L.NT_MARKER0 + n, L.NTF_WIDTH)), (i, (L.NT_MARKER0 + n, L.NTI_WIDTH)),
            (i, (L.PQ_CAP, 4)), (f, (L.PQ_CAP, width)),
            (i, (L.ACC_CAP,)), (f, (L.ACC_CAP, L.ACC_W)),
            (i, (L.RP_CAP,)), (f, (L.RP_CAP, 12)),
            (f, (n,)), (i, (n,)),
            (f, (L.CF_SIZE,)), (i, (L.CI_SIZE,)),
            (f, (max(wk_size(n), 64 + 12 * n + 16),)), (i, (L.DL_CAP,)),
        ]
        assert tuple(fl for fl, _ in shapes) == L.S_IS_FLOAT
        self.SF, self.SI, self.S = _pack(shapes, L.S_HEADER)
        M = model_arrays(model)
        self.MF, self.MI, self.M = _pack([(True, a.shape) for a in M], 3 * L.M_MEMBERS)
        for dst, src in zip(self.M, M, strict=True):
            dst[...] = src
        link = model.link
        self.F: NDArray[np.float64] = self.S[L.S_F]
        self.I: NDArray[np.int64] = self.S[L.S_I]
        self.P: NDArray[np.float64] = self.S[L.S_P]
        self.RES: NDArray[np.float64] = self.S[L.S_RES]
        self.USED: NDArray[np.int64] = self.S[L.S_USED]
        CF, CI = self.S[L.S_CF], self.S[L.S_CI]
        CF[L.CF_LINK_LENGTH] = float(rig.link_length)
        CF[L.CF_RS:L.CF_RS + 9] = unit_quat_to_matrix(np.asarray(rig.input_ft_quat, dtype=float)).ravel()
        CF[L.CF_RPOS:L.CF_RPOS + 3] = np.asarray(rig.input_ft_position, dtype=float)
        CF[L.CF_PC_GIVEN:L.CF_PC_GIVEN + 3] = np.asarray(rig.contact_point, dtype=float)
        CF[L.CF_L_INIT] = link.length + link.root_z
        CF[L.CF_ROOT_Z] = link.root_z
        CF[L.CF_HANG_T] = float(getattr(link, "hanging_tension", 0.0))
        CI[L.CI_CP_AUTO] = 1 if rig.contact_point_auto else 0
        CI[L.CI_N_MARKERS] = n
        CI[L.CI_TIP_INDEX] = int(np.argmax(rig.marker_arclengths))
        self.configure(settings)
        self.reset()

    # ---------------------------------------------------------------- settings and state
    def configure(self, settings: Any) -> None:
        """Apply settings; a fixed ``mocap_lag`` (>= 0) takes effect at once (as a run-time change)."""
        s = settings if isinstance(settings, KernelSettings) else KernelSettings.of(settings)
        CF, CI = self.S[L.S_CF], self.S[L.S_CI]
        CF[L.CF_WARM_RATE] = s.warmup_rate_sigma
        CF[L.CF_WARM_ANG] = s.warmup_angular_sigma
        CF[L.CF_WARM_CP] = s.warmup_contact_sigma
        CF[L.CF_CP_SIGMA] = s.contact_point_sigma
        CF[L.CF_MOCAP_LAG] = s.mocap_lag
        CF[L.CF_COND_MAX] = s.cond_max
        CI[L.CI_MAX_AGE] = round(s.max_input_age * 1e9)
        CI[L.CI_LAG_CAP] = round(s.mocap_lag_max * 1e9)
        CI[L.CI_SMOOTHING] = 1 if s.input_smoothing else 0
        CI[L.CI_LAG_FIXED] = 1 if s.mocap_lag >= 0 else 0
        CI[L.CI_LAG0] = round(s.mocap_lag * 1e9) if s.mocap_lag >= 0 else 0
        if s.mocap_lag >= 0:
            self.I[L.I_LAG] = CI[L.CI_LAG0]
        CI[L.CI_FG_ON] = 1 if s.ft_gate else 0
        CI[L.CI_FG_BURST] = round(s.ft_gate_burst * 1e9)
        CF[L.CF_FG_K] = s.ft_gate_k
        frange = s.ft_force_range if s.ft_force_range > 0 else s.force_max
        trange = s.ft_torque_range if s.ft_torque_range > 0 else s.torque_max
        for i in range(3):
            CF[L.CF_FG_RATE + i] = s.ft_gate_force_rate
            CF[L.CF_FG_RATE + 3 + i] = s.ft_gate_torque_rate
            CF[L.CF_FG_RANGE + i] = frange
            CF[L.CF_FG_RANGE + 3 + i] = trange
        self.settings = s

    def reset(self) -> None:
        """Forget everything but the settings and the /diagnostics counters (start, time reset)."""
        e_reset(self.MF, self.MI, self.SF, self.SI)

    def set_tare(self, bias: Any, ref: Any) -> None:
        """The tare bias (6, sensor frame) and the model's reference (the bias, or a running tare's mean)."""
        CF = self.S[L.S_CF]
        CF[L.CF_BIAS:L.CF_BIAS + 6] = bias
        CF[L.CF_REF:L.CF_REF + 6] = ref

    # ---------------------------------------------------------------- one call per message
    def pose(self, t: int, x: float, y: float, z: float, qx: float, qy: float, qz: float, qw: float,
             nq: float) -> None:
        """A validated pose; the quaternion is divided by its norm ``nq`` in the kernel."""
        e_pose(self.MF, self.MI, self.SF, self.SI, t, x, y, z, qx, qy, qz, qw, nq)

    def markers(self, t: int, points: np.ndarray, visible: bool) -> None:
        """Validated markers (n, 3) float64 C-contiguous, NaN rows occluded."""
        e_markers(self.MF, self.MI, self.SF, self.SI, t, points, visible)

    def twist(self, t: int, world: bool, vw: Sequence[float]) -> None:
        """A validated twist (body or world axes): ``vw`` = (v, ω), 6 floats."""
        e_twist(self.MF, self.MI, self.SF, self.SI, t, world, float(vw[0]), float(vw[1]), float(vw[2]),
                float(vw[3]), float(vw[4]), float(vw[5]))

    def wrench(self, t: int, fx: float, fy: float, fz: float, mx: float, my: float, mz: float) -> int:
        """One raw F/T sample -> reason code (0: an estimate; :data:`REASONS` names them)."""
        return int(e_wrench(self.MF, self.MI, self.SF, self.SI, t, fx, fy, fz, mx, my, mz))

    # ---------------------------------------------------------------- outputs
    @property
    def ft_held(self) -> int:
        """Bit mask of the F/T channels (fx fy fz mx my mz = bits 0-5) predicted across at the last sample."""
        return int(self.I[L.I_FG_HELD])

    @property
    def lam_cov(self) -> np.ndarray:
        """λ's covariance (3, 3) of the last estimate, world axes, N² (a copy; fusion.py: ``lam_cov``)."""
        return self.F[L.F_OUT_LCOV:L.F_OUT_LCOV + 9].reshape(3, 3).copy()

    @property
    def lam_cov_fresh(self) -> bool:
        """False when the last estimate's covariance was not finite (:attr:`lam_cov` is then the previous one)."""
        return bool(self.I[L.I_LCOV_FRESH])

    def out(self, off: int, size: int) -> np.ndarray:
        """A copy of ``F[off:off + size]`` (the F_OUT_* outputs of the last wrench)."""
        return self.F[off:off + size].copy()

    @property
    def has_state(self) -> bool:
        """The filter has a mean."""
        return bool(self.I[L.I_HAS_X])

    @property
    def contact_point(self) -> np.ndarray | None:
        """P_C (world): the filter's when it has a state, else the given or auto one (None while unknown)."""
        if self.I[L.I_HAS_X]:
            return self.F[L.F_X + L.M_PC:L.F_X + L.M_PC + 3].copy()
        if self.I[L.I_HAS_CP]:
            return self.F[L.F_CP:L.F_CP + 3].copy()
        return None

    def sigma(self, lo: int, hi: int) -> float:
        """Largest σ of the error-state block ``lo:hi``."""
        return float(_sigma(self.S, lo, hi))

    def covariance(self) -> np.ndarray:
        """The error-state covariance (13, 13), a copy."""
        return self.P.copy()

    def health(self) -> dict[str, Any]:
        """Flat diagnostics of the filter (the keys of /diagnostics' ``filter.*``)."""
        I, F = self.I, self.F
        sp, sr, sm = sigmas(self.S)
        has_x = bool(I[L.I_HAS_X])
        out: dict[str, Any] = {
            "warming_up": not bool(I[L.I_WARM]),
            "mocap_lag_s": int(I[L.I_LAG]) * 1e-9,
            "noise.pose_position_m": sp,
            "noise.pose_rotation_rad": sr,
            "noise.markers_m": sm,
            "process_noise_scale": float(F[L.F_QSCALE]),
            "pose_outliers": int(I[L.I_POSE_OUTLIERS]),
            "marker_outliers": int(I[L.I_MARKER_OUTLIERS]),
            "late_samples": int(I[L.I_LATE]),
            "reinitialisations": int(I[L.I_REINIT]),
            "gap_restarts": int(I[L.I_GAP_RESTARTS]),
            "infeasible_poses": int(I[L.I_INFEASIBLE]),
            "ft_faults.spike_samples": int(I[L.I_FC_SPIKE]),
            "ft_faults.zero_packets": int(I[L.I_FC_ZERO]),
            "ft_faults.repeated_packets": int(I[L.I_FC_REPEAT]),
            "ft_faults.non_finite_packets": int(I[L.I_FC_NAN]),
            "ft_faults.out_of_range_packets": int(I[L.I_FC_SAT]),
            "ft_faults.steps_confirmed": int(I[L.I_FC_STEPS]),
            "ft_faults.estimates_predicted": int(I[L.I_FC_PREDICTED]),
            "ft_faults.no_estimate": int(I[L.I_FC_LOST]),
            "ft_faults.longest_held_s": int(I[L.I_FC_LONGEST]) * 1e-9,
            "lam_cov_not_finite": int(I[L.I_LCOV_BAD]),
            "contact_point_sigma_m": self.sigma(L.PC, L.PC + 3) if (has_x and I[L.I_PC_FREE]) else 0.0,
        }
        if has_x:
            out["sigma.ab_m"] = self.sigma(L.AB, L.AB + 2)
            out["sigma.ab_rate_mps"] = self.sigma(L.ABD, L.ABD + 2)
            out["sigma.omega_radps"] = self.sigma(L.W, L.W + 3)
        return out

    def last_markers(self) -> tuple[np.ndarray, np.ndarray]:
        """(residual (n,) m, used (n,) bool) of the last marker correction."""
        return self.RES.copy(), self.USED.astype(bool)


def _pack(shapes: list[tuple[bool, tuple[int, ...]]], header: int) -> tuple[Any, Any, tuple[Any, ...]]:
    """Two buffers (float64, int64 with a header of (offset, d0, d1) per member) and the members as views."""
    nf = sum(int(np.prod(s)) for fl, s in shapes if fl)
    ni = sum(int(np.prod(s)) for fl, s in shapes if not fl)
    BF, BI = np.zeros(nf, np.float64), np.zeros(header + ni, np.int64)
    of, oi = 0, header
    views = []
    for k, (fl, s) in enumerate(shapes):
        size = int(np.prod(s))
        o = of if fl else oi
        BI[3 * k:3 * k + 3] = (o, s[0], s[1] if len(s) > 1 else 1)
        views.append((BF if fl else BI)[o:o + size].reshape(s))
        if fl:
            of += size
        else:
            oi += size
    return BF, BI, tuple(views)


def reason_name(code: int) -> str:
    """The Reason string of a kernel code ('' for an estimate)."""
    return REASONS[code] if 0 <= code < len(REASONS) else "internal_error"


