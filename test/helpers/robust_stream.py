"""A kinematically consistent swinging rig (the link tip at P_C) and its input streams, for the tests of
issue 8 (pure core, bag replay and live node): exact states and F/T by inverse dynamics, an interleaved
(stamp, kind, payload) stream, a checked feeder (:class:`Ledger`) and the corruptions of the fuzz.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from flexmanip_estimator.baselines.fit import FitEstimator
from flexmanip_estimator.estimation.estimator import REASONS, Estimate, Estimator, Rejection
from flexmanip_estimator.model.dynamics import ContactModel
from flexmanip_estimator.rig import RigParams

NS = 1_000_000_000
MS = 1_000_000
T0 = 1_700_000_000 * NS  # epoch-like stamps, as in the bundled bags
FT = "handle_ft"
G = 9.81
RIG = RigParams.default()
MODEL = ContactModel(RIG)
CO = MODEL.link.coeffs(MODEL.link.hanging_tension) if MODEL.link.tension_dependent else MODEL.link.coeffs()
IDQ = np.array([0.0, 0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------------------- the rig
@dataclass
class State:
    """A kinematically consistent rig state: the link tip at the contact point P_C."""

    Ro: np.ndarray
    quat: np.ndarray
    R: np.ndarray
    V: np.ndarray  # body axes
    w: np.ndarray  # body axes
    markers: np.ndarray  # (n, 3) world
    ab: np.ndarray | None = None
    abd: np.ndarray | None = None


def _motion(t: float, swing: float, bend: float) -> tuple[float, float, np.ndarray, np.ndarray]:
    """The swing angle and rate and the link's (a, b) and (ȧ, ḃ) at ``t`` (the analytic motion of rig_state)."""
    f1, f2 = 0.7, 1.3
    th = swing * math.sin(2 * math.pi * f1 * t)
    thd = swing * 2 * math.pi * f1 * math.cos(2 * math.pi * f1 * t)
    ab = np.array([bend * math.sin(2 * math.pi * f2 * t), 0.5 * bend * math.cos(2 * math.pi * f2 * t)])
    abd = np.array([bend * 2 * math.pi * f2 * math.cos(2 * math.pi * f2 * t),
                    -0.5 * bend * 2 * math.pi * f2 * math.sin(2 * math.pi * f2 * t)])
    return th, thd, ab, abd


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a x b of two 3-vectors: np.cross's products and differences (the same floats), without its axis handling
    (which was most of the time of a stream's states)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _body_velocity(thd: float, ab: np.ndarray, abd: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(V, w, tip) in body axes: w = thd e_x, V = Rᵀ Ṙ_o with the tip pinned at P_C (independent of R)."""
    w = np.array([thd, 0.0, 0.0])  # body axes: R = R_base Rx(th) -> Rᵀ Ṙ = skew(thd e_x)
    tip = MODEL.link.tip_position(CO, ab)
    tipd = MODEL.link.tip_jacobian(CO, ab) @ abd
    return -(_cross(w, tip) + tipd), w, tip


def rig_state(t: float, *, swing: float = 0.3, bend: float = 0.01, R_base: np.ndarray | None = None,
              rig: RigParams = RIG) -> State:
    """Body swinging about P_C (angle ``swing`` rad at 0.7 Hz) with the link bent by ``bend`` m (1.3 Hz)."""
    th, thd, ab, abd = _motion(t, swing, bend)
    Rx = Rotation.from_rotvec([th, 0.0, 0.0]).as_matrix()
    R = Rx if R_base is None else R_base @ Rx
    V, w, tip = _body_velocity(thd, ab, abd)
    Ro = np.asarray(rig.contact_point) - R @ tip
    markers = MODEL.link.marker_positions(CO, ab) @ R.T + Ro
    return State(Ro, Rotation.from_matrix(R).as_quat(), R, V, w, markers, ab, abd)


_RS = Rotation.from_quat(RIG.input_ft_quat).as_matrix()  # F/T sensor frame -> body
_RFT = np.asarray(RIG.input_ft_position, dtype=float)


def _inverse_dynamics(s: State, mu_dot: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    M, N, F, _, _ = MODEL.matrices(s.R, s.V, s.w, s.ab, s.abd)
    A = np.vstack((F[6:8], s.R[:, 2]))
    lam = np.linalg.solve(A, np.concatenate((-(M[6:8] @ mu_dot + N[6:8]), [-(RIG.body_mass + RIG.link_mass) * G])))
    tau = M[:6] @ mu_dot + N[:6] + F[:6] @ lam
    return _RS.T @ tau[:3], _RS.T @ (tau[3:] - _cross(_RFT, tau[:3]))


def hold_wrench(R: np.ndarray, ab: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The handle F/T (sensor frame) that holds the body at rest at attitude ``R`` with the link at ``ab``."""
    z = np.zeros(3)
    return _inverse_dynamics(State(z, z, R, z, z, z, ab, np.zeros(2)), np.zeros(8))


def consistent_wrench(t: float, **kw) -> tuple[np.ndarray, np.ndarray]:
    """The handle F/T (sensor frame) that makes :func:`rig_state` an exact motion of the model (eq. 19-20).

    Inverse dynamics: μ̇ by central differences of the analytic motion; the modal rows (massless link)
    fix λ's lateral part for a chosen axial part (the hanging weight); the body rows then give τ.
    """
    h = 1e-5
    swing, bend, R_base = kw.get("swing", 0.3), kw.get("bend", 0.01), kw.get("R_base")
    unknown = set(kw) - {"swing", "bend", "R_base", "rig"}  # rig: only R_o, which this does not use
    assert not unknown, unknown
    # what the inverse dynamics takes of rig_state at t (R, V, w, (a, b), (ȧ, ḃ)) and of its V, w, (ȧ, ḃ) at
    # t ± h: the same floats, without the pose's quaternion, the markers and R at t ± h (not used)
    th, thd, ab, abd = _motion(t, swing, bend)
    Rx = Rotation.from_rotvec([th, 0.0, 0.0]).as_matrix()
    R = Rx if R_base is None else R_base @ Rx
    V, w, _ = _body_velocity(thd, ab, abd)
    _, thd_p, ab_p, abd_p = _motion(t + h, swing, bend)
    _, thd_m, ab_m, abd_m = _motion(t - h, swing, bend)
    Vp, wp, _ = _body_velocity(thd_p, ab_p, abd_p)
    Vm, wm, _ = _body_velocity(thd_m, ab_m, abd_m)
    mu_dot = np.concatenate(((Vp - Vm) / (2 * h), (wp - wm) / (2 * h), (abd_p - abd_m) / (2 * h)))
    z = np.zeros(3)
    return _inverse_dynamics(State(z, z, R, V, w, z, ab, abd), mu_dot)


def rig_stream(t0_ns: int, t1_ns: int, *, mocap_hz: float = 240.0, ft_hz: float = 1000.0, **kw):
    """Interleaved (stamp_ns, kind, payload) of pose/twist/markers at mocap_hz and wrench at ft_hz."""
    ev = []
    k0 = math.ceil((t0_ns - T0) * mocap_hz / NS)
    k = k0
    while True:
        t = T0 + round(k * NS / mocap_hz)
        if t >= t1_ns:
            break
        s = rig_state((t - T0) / NS, **kw)
        ev.append((t, 0, "pose", (s.Ro, s.quat, "world")))
        ev.append((t, 1, "twist", ("body", s.V, s.w)))
        ev.append((t, 2, "markers", (s.markers, "world")))
        k += 1
    k = math.ceil((t0_ns - T0) * ft_hz / NS)
    while True:
        t = T0 + round(k * NS / ft_hz)
        if t >= t1_ns:
            break
        f, m = consistent_wrench((t - T0) / NS, **kw)
        ev.append((t, 3, "wrench", (FT, f, m)))
        k += 1
    ev.sort(key=lambda e: (e[0], e[1]))
    return [(t, kind, payload) for t, _, kind, payload in ev]


def deliver(est: Estimator, t: int, kind: str, payload) -> Estimate | Rejection | None:
    if kind == "pose":
        return est.on_pose(t, *payload)
    if kind == "twist":
        return est.on_twist(t, *payload)
    if kind == "markers":
        return est.on_markers(t, *payload) if isinstance(payload, tuple) else est.on_markers(t, payload)
    return est.on_wrench(t, *payload)


def reason_sum(est: Estimator) -> int:
    return sum(est.counters[r] for r in REASONS)


class Ledger:
    """Feeds an estimator and checks the accounting invariants on every call."""

    def __init__(self, est: Estimator) -> None:
        self.est = est
        self.returned = 0
        self.by_reason: dict[str, int] = {}
        self.estimates: list[Estimate] = []

    def feed(self, t: int, kind: str, payload) -> Estimate | Rejection | None:
        before = reason_sum(self.est)
        deferred_before = self.est.counters["deferred_rejections"]
        r = deliver(self.est, t, kind, payload)
        if isinstance(r, Rejection):
            assert r.reason in REASONS, r
            self.returned += 1
            self.by_reason[r.reason] = self.by_reason.get(r.reason, 0) + 1
        elif isinstance(r, Estimate):
            assert np.isfinite(r.lam).all() and np.isfinite(r.tau).all(), r
            assert math.isfinite(r.q) and math.isfinite(r.alpha) and math.isfinite(r.cond), r
            assert np.isfinite(r.ab).all() and np.isfinite(r.ab_dot).all(), r
            # λ's covariance (issue 21; the fit baseline gives none): never NaN, whatever the input
            assert isinstance(self.est, FitEstimator) or (r.lam_cov is not None and np.isfinite(r.lam_cov).all()), r
            self.estimates.append(r)
        else:
            assert r is None and kind != "wrench"
        # nothing silent: every rejection is counted by reason, returned or (deferred samples) counted only
        new = reason_sum(self.est) - before
        deferred = self.est.counters["deferred_rejections"] - deferred_before
        assert new == (1 if isinstance(r, Rejection) else 0) + deferred, (kind, r, new, deferred)
        return r

    def feed_all(self, events) -> int | None:
        """Feed every (stamp, kind, payload); the stamp of the first one that gave an estimate, or None."""
        first = None
        for ev in events:
            if isinstance(self.feed(*ev), Estimate) and first is None:
                first = ev[0]
        return first




def mocap_lag(est: Estimator) -> float:
    """The filter's mocap lag (s) now; 0 for the fit."""
    return est.health().get("filter.mocap_lag_s", 0.0)


def fresh(**cfg) -> Estimator:
    return Estimator(RIG, cfg)


def fresh_fit(**cfg) -> FitEstimator:
    """The per-sample marker fit baseline (once ``estimator.state: fit``) on the rig."""
    return FitEstimator(RIG, cfg)


def warm(est: Estimator, t0: int = T0, seconds: float = 0.3, **kw) -> Ledger:
    led = Ledger(est)
    for ev in rig_stream(t0, t0 + round(seconds * NS), **kw):
        led.feed(*ev)
    assert led.estimates, led.by_reason
    return led


KINDS = ("pose", "twist", "markers", "wrench")
CORRUPTIONS = ("nan", "inf", "big", "quat_zero", "quat_scale", "quat_small", "frame", "count", "jitter",
               "reverse", "duplicate", "future", "drop", "occlude")


def corrupt(kind: str, t: int, payload, how: str, last_t: int, rng: np.random.Generator):
    """One corrupted copy of (t, payload); may return None (dropped)."""
    if how == "drop":
        return None
    if how == "jitter":
        return t + int(rng.integers(-2 * MS, 2 * MS)), payload
    if how == "reverse":
        return t - int(rng.integers(1, 40)) * MS, payload
    if how == "duplicate":
        return last_t, payload
    if how == "future":
        return t + int(rng.choice([round(0.6 * NS), 3 * NS, 1000 * NS, 10**9 * NS])), payload
    val = {"nan": np.nan, "inf": np.inf * rng.choice([-1, 1]), "big": 1e38 * rng.choice([-1, 1])}.get(how)
    if kind == "pose":
        p, q, frame = payload[0].copy(), payload[1].copy(), payload[2]
        if how == "frame":
            frame = str(rng.choice(["map", "", "body", "World"]))
        if val is not None:
            (p if rng.random() < 0.5 else q)[int(rng.integers(0, 3))] = val
        elif how == "quat_zero":
            q[:] = 0.0
        elif how == "quat_scale":
            q *= rng.choice([0.5, 1.05, 1.008, 2.0, -1.0])
        elif how == "quat_small":
            q *= 1e-12
        return t, (p, q, frame)
    if kind == "twist":
        frame, v, w = payload[0], payload[1].copy(), payload[2].copy()
        if val is not None:
            (v if rng.random() < 0.5 else w)[int(rng.integers(0, 3))] = val
        elif how == "frame":
            frame = str(rng.choice(["camera", "", "World", "handle_ft", "body "]))
        return t, (frame, v, w)
    if kind == "markers":
        P, frame = payload[0].copy(), payload[1]
        if how == "frame":
            frame = str(rng.choice(["map", "", "body"]))
        if val is not None:
            P[int(rng.integers(0, P.shape[0])), int(rng.integers(0, 3))] = val
        elif how == "count":
            P = np.zeros((int(rng.choice([0, 1, 3, 5])), 3))
        elif how == "occlude":
            P[int(rng.integers(0, P.shape[0]))] = np.nan
        elif how == "quat_scale":
            P = P + 0.05  # off the link: out_of_reach
        return t, (P, frame)
    frame, f, m = payload[0], payload[1].copy(), payload[2].copy()
    if val is not None:
        (f if rng.random() < 0.5 else m)[int(rng.integers(0, 3))] = val
    elif how == "frame":
        frame = str(rng.choice(["world", "", "HANDLE_FT", "body"]))
    elif how == "quat_scale":
        f = f * 1e6  # beyond force_max
    return t, (frame, f, m)
