"""Estimator (estimation/estimator.py): validation, alignment, rejections, end to end with the model."""

import functools
import math
import time

import numpy as np
import pytest
from helpers.rest import FRAME, feed_rest, hanging_markers
from scipy.spatial.transform import Rotation

from flexmanip_estimator.baselines.fit import FitEstimator
from flexmanip_estimator.estimation.estimator import REASONS, Estimate, Estimator, EstimatorConfig, Rejection
from flexmanip_estimator.rig import RigParams

MS = 1_000_000
G = 9.81
ESTIMATORS = {"filter": Estimator, "fit": FitEstimator}  # the state filter; the per-sample marker fit baseline


def _rig(**kw):
    return RigParams.from_params(kw)


def test_config_from_params_and_reasons():
    cfg = EstimatorConfig.from_params({"max_input_age": 0.1, "estimator.twist_cutoff": 0.0,
                                       "frames": {"body": "base"}, "topics.estimate": "/x"})
    assert cfg.max_input_age == 0.1 and cfg.twist_cutoff == 0.0 and cfg.frame_body == "base"
    assert {"no_pose", "stale_pose", "stale_twist", "stale_markers", "bad_frame", "non_finite", "bad_quaternion",
            "out_of_order", "out_of_reach", "ill_conditioned", "future_stamp", "too_large",
            "awaiting_contact_point", "time_reset"} <= set(REASONS)


@pytest.mark.parametrize("state", ["filter", "fit"])
def test_end_to_end_hanging_at_rest_then_stale_then_resume(state):
    rig = _rig()
    est = ESTIMATORS[state](rig, {})
    res = feed_rest(est, rig, 0, 500)
    # fit: the first F/T sample precedes any twist/marker, after that every one is an estimate;
    # filter: a warm-up of up to 10 mocap periods (velocity covariance above its threshold; the twist trusted only
    # as far as the poses' noise allows, their noise tracker starting from its prior: ~35 ms), then every one
    ests = [r for r in res if isinstance(r, Estimate)]
    assert len(ests) >= len(res) - (2 if state == "fit" else round(10 / 240 * 1000))
    assert all(isinstance(r, Estimate) for r in res[len(res) - len(ests):])
    expected = np.array([0.0, 0.0, -(rig.body_mass + rig.link_mass) * G])
    for e in ests:
        np.testing.assert_allclose(e.lam, expected, atol=1e-9)
        assert np.isfinite(e.lam).all() and not e.alpha_defined and e.alpha == 0.0
    # pose stops: estimates until max_input_age, then stale_pose
    res = feed_rest(est, rig, 500, 700, pose=False)
    t_last_pose = round(119 * 1e9 / 240)  # the last pose fed, at 495.8 ms
    for k, r in enumerate(res):
        t = (500 + k) * MS
        if t - t_last_pose <= 0.05e9:
            assert isinstance(r, Estimate)
        else:
            assert isinstance(r, Rejection) and r.reason == "stale_pose", r
    assert est.counters["stale_pose"] > 100
    res = feed_rest(est, rig, 700, 900)
    assert all(isinstance(r, Estimate) for r in res[5:])
    h = est.health()
    assert h["wrench.rate_hz"] == pytest.approx(1000, rel=1e-6)
    assert h["pose.rate_hz"] == pytest.approx(240, rel=0.03)
    assert h["constraint_error"] < 1e-12 and h["last_cond"] > 0


def test_noisy_markers_and_cost():
    rig = _rig()
    est = Estimator(rig, {})
    feed_rest(est, rig, 0, 200, noise=0.2e-3, rng=np.random.default_rng(0))
    n = 400
    t0 = time.perf_counter()
    res = feed_rest(est, rig, 200, 200 + n, noise=0.2e-3, rng=np.random.default_rng(1))
    dt = (time.perf_counter() - t0) / n
    lam = np.array([r.lam for r in res if isinstance(r, Estimate)])
    assert len(lam) == n
    print(f"per F/T sample incl. 0.24 mocap triples: {dt * 1e6:.0f} us; lam std {lam.std(axis=0)}")
    # per-wrench cost alone
    t0 = time.perf_counter()
    tn = est.gate.last["wrench"]
    for k in range(1, 2001):
        est.on_wrench(tn + k * 1000, FRAME, np.zeros(3), np.zeros(3))
    print(f"on_wrench alone: {(time.perf_counter() - t0) / 2000 * 1e6:.0f} us")
    np.testing.assert_allclose(lam.mean(axis=0), [0, 0, -(rig.body_mass + rig.link_mass) * G], atol=0.05)


def _moving_state(t):
    R = Rotation.from_rotvec([0.3 * math.sin(3 * t), 0.2 * t, 0.1]).as_matrix()
    V = np.array([0.1 * math.cos(t), 0.05, -0.02])
    w = np.array([0.5 * math.sin(2 * t), 0.2, -0.3])
    return R, V, w


def test_world_and_body_twist_give_same_mu():
    rig = _rig()
    for cutoff in (0.0, 20.0):
        cfg = {"estimator.twist_cutoff": cutoff}
        eb, ew = FitEstimator(rig, cfg), FitEstimator(rig, cfg)
        for k in range(50):
            t = round(k * 1e9 / 240)
            R, V, w = _moving_state(k / 240)
            q = Rotation.from_matrix(R).as_quat()
            for e in (eb, ew):
                e.on_pose(t, np.array([0.0, 0.0, 0.01 * k]), q)
            assert eb.on_twist(t, "body", V, w) is None
            assert ew.on_twist(t, "world", R @ V, R @ w) is None
        for tq in (round(20.5e9 / 240), round(49e9 / 240)):
            rb, tb = eb.timeline.twist_at(tq)
            rw, tw = ew.timeline.twist_at(tq)
            assert rb == rw == ""
            np.testing.assert_allclose(tw, tb, atol=1e-12)
    assert eb.on_twist(10**10, "camera", V, w).reason == "bad_frame"


def test_world_twist_before_its_pose_is_deferred():
    rig = _rig()
    e = FitEstimator(rig, {"estimator.twist_cutoff": 0.0})
    R, V, w = _moving_state(0.1)
    q = Rotation.from_matrix(R).as_quat()
    e.on_pose(0, np.zeros(3), q)
    assert e.on_twist(5 * MS, "world", R @ V, R @ w) is None  # pose at 5 ms not yet known
    assert e.timeline.twist.n == 0
    e.on_pose(5 * MS, np.zeros(3), q)
    assert e.timeline.twist.n == 1
    np.testing.assert_allclose(e.timeline.twist.newest()[:6], np.concatenate((V, w)), atol=1e-12)


def test_out_of_order_duplicate_future_and_reset():
    rig = _rig()
    e = FitEstimator(rig, {})
    q = np.array([0.0, 0, 0, 1])
    assert e.on_pose(100 * MS, np.zeros(3), q) is None
    assert e.on_pose(100 * MS, np.zeros(3), q).reason == "duplicate"
    assert e.on_pose(90 * MS, np.zeros(3), q).reason == "out_of_order"
    assert e.on_pose(10_000 * MS, np.zeros(3), q).reason == "future_stamp"
    assert e.counters["duplicate"] == 1 and e.counters["out_of_order"] == 1 and e.counters["future_stamp"] == 1
    assert e.counters["pose_rejected"] == 3 and e.counters["pose_accepted"] == 1
    assert e.on_pose(104 * MS, np.zeros(3), q) is None
    assert e.timeline.pose.n == 2
    # backwards jump > time_reset_threshold (bag loop)
    feed_rest(e, rig, 105, 1300)
    r = e.on_pose(50 * MS, np.zeros(3), q)
    assert r.reason == "time_reset"
    assert e.counters["time_reset"] == 1 and e.health()["time_resets"] == 1
    assert e.timeline.pose.n == 1 and e.timeline.modes.n == 0
    res = feed_rest(e, rig, 60, 300)
    assert isinstance(res[-1], Estimate)
    # persistent forward jump is accepted as a time jump after a few samples
    e2 = FitEstimator(rig, {})
    e2.on_pose(0, np.zeros(3), q)
    reasons = [getattr(e2.on_pose(round((100 + k / 240) * 1e9), np.zeros(3), q), "reason", None) for k in range(30)]
    assert reasons[0] == "future_stamp" and "time_reset" in reasons and reasons[-1] is None


def test_validation():
    rig = _rig()
    e = FitEstimator(rig, {"estimator.force_max": 100.0})
    assert e.on_pose(0, np.array([np.nan, 0, 0]), np.array([0.0, 0, 0, 1])).reason == "non_finite"
    assert e.on_pose(0, np.zeros(3), np.array([0.0, 0, 0, 1.1])).reason == "bad_quaternion"
    assert e.on_pose(0, np.zeros(3), np.array([0.0, 0, 0, 0])).reason == "bad_quaternion"
    assert e.on_pose(0, np.array([1e3, 0, 0]), np.array([0.0, 0, 0, 1])).reason == "too_large"
    assert e.on_pose(0, np.zeros(3), np.array([0.0, 0, 0, 1.005])) is None
    np.testing.assert_allclose(e.timeline.pose.newest()[3:], [0, 0, 0, 1])
    assert e.on_twist(1, "body", np.array([np.inf, 0, 0]), np.zeros(3)).reason == "non_finite"
    assert e.on_twist(1, "body", np.zeros(3), np.array([100.0, 0, 0])).reason == "too_large"
    assert e.on_markers(1, np.zeros((3, 3))).reason == "bad_markers"
    assert e.on_wrench(1, "body", np.zeros(3), np.zeros(3)).reason == "bad_frame"
    assert e.on_wrench(1, FRAME, np.array([0, 0, 101.0]), np.zeros(3)).reason == "too_large"
    assert e.on_wrench(1, FRAME, np.array([0, 0, np.nan]), np.zeros(3)).reason == "non_finite"
    r = e.on_wrench(2, FRAME, np.zeros(3), np.zeros(3))
    assert r.reason in ("no_twist", "no_markers")
    # markers beyond reach
    P = hanging_markers(rig) + np.array([0, 0, 0.05])
    e.on_twist(3, "body", np.zeros(3), np.zeros(3))
    assert e.on_pose(3, np.zeros(3), np.array([0.0, 0, 0, 1])) is None
    assert e.on_markers(3, P).reason == "out_of_reach"
    assert e.counters["out_of_reach"] == 1


def test_all_markers_occluded_goes_stale():
    rig = _rig()
    e = FitEstimator(rig, {})
    feed_rest(e, rig, 0, 100)
    nan = np.full((2, 3), np.nan)
    t_last = e.timeline.modes.newest_ns
    reasons = []
    for k in range(100, 200):
        t = k * MS
        if k % 4 == 0:
            e.on_pose(t, np.zeros(3), np.array([0.0, 0, 0, 1]))
            e.on_twist(t, "body", np.zeros(3), np.zeros(3))
            assert e.on_markers(t, nan) is None
        r = e.on_wrench(t, FRAME, np.zeros(3), np.zeros(3))
        reasons.append((t - t_last > 0.05e9, getattr(r, "reason", "estimate")))
    assert all(reason == ("stale_markers" if late else "estimate") for late, reason in reasons)


@pytest.mark.parametrize("state", ["filter", "fit"])
def test_auto_contact_point(state):
    rig = _rig(**{"contact_point.auto": True, "contact_point.auto_samples": 10})
    e = ESTIMATORS[state](rig, {})
    res = feed_rest(e, rig, 0, 100)
    reasons = [getattr(r, "reason", "estimate") for r in res]
    # fit: averages auto_samples tip markers first; filter: starts from the first, refines online
    assert reasons[0] in ("awaiting_contact_point", "warming_up") and reasons[-1] == "estimate"
    assert state == "filter" or "awaiting_contact_point" in reasons
    np.testing.assert_allclose(e.contact_point, hanging_markers(rig)[0], atol=1e-12)


@pytest.mark.parametrize("state", ["filter", "fit"])
def test_tare_through_estimator(state):
    rig = _rig()
    e = ESTIMATORS[state](rig, {})
    bias = np.array([0.5, -0.3, 2.0, 0.01, 0.02, -0.01])
    e.tare(0.2)
    res = feed_rest(e, rig, 0, 600, bias=bias)
    assert e.health()["tare.state"] == "done"
    expected = np.array([0.0, 0.0, -(rig.body_mass + rig.link_mass) * G])
    # fit: exact once the bias is known; filter: during the tare the model believed the biased wrench and
    # the state moved (mocap pulls it back), so λ converges to the rest value after the tare
    for r in res[250:] if state == "fit" else res[500:]:
        np.testing.assert_allclose(r.lam, expected, atol=1e-9 if state == "fit" else 2e-4)


def test_public_reset_and_health_snapshot():
    rig = _rig()
    e = FitEstimator(rig, {})
    feed_rest(e, rig, 0, 100)
    h = e.health()
    assert {f"{k}.age_s" for k in ("pose", "twist", "markers", "wrench")} <= set(h)
    assert h["wrench.age_s"] == 0.0 and h["last_q"] == 0.0 and h["alpha_defined"] is False
    e.reset()
    assert e.timeline.pose.n == 0 and e.health()["time_resets"] == 1
    assert e.on_wrench(101 * MS, FRAME, np.zeros(3), np.zeros(3)).reason == "no_pose"


@functools.cache
def _simulate_free_swing(t_end, fs=6000):
    """The model's own constrained motion (τ = 0, RK4 with projection), sampled at ``fs``."""
    from flexmanip_estimator.model import ContactModel
    from flexmanip_estimator.model.rotations import so3_exp

    rig = _rig()
    cm = ContactModel(rig)
    co = cm.link.coeffs(cm.link.hanging_tension)

    def project(R, ab, w, abd):
        U, _, Vt = np.linalg.svd(R)
        R = U @ Vt
        Ro = rig.contact_point - R @ cm.link.tip_position(co, ab)
        V = -np.cross(w, cm.link.tip_position(co, ab)) - cm.link.tip_jacobian(co, ab) @ abd
        return Ro, R, V

    def f(x):
        R, ab, V, w, abd = x[3:12].reshape(3, 3), x[12:14], x[14:17], x[17:20], x[20:22]
        s = cm.solve(R, V, w, ab, abd, np.zeros(6))
        Rd = R @ np.array([[0, -w[2], w[1]], [w[2], 0, -w[0]], [-w[1], w[0], 0]])
        return np.concatenate((R @ V, Rd.ravel(), abd, s.mu_dot)), s.lam

    R = so3_exp([0.25, -0.15, 0.3])
    ab, w, abd = np.array([0.02, -0.015]), np.array([0.8, -0.6, 0.5]), np.array([0.05, 0.03])
    Ro, R, V = project(R, ab, w, abd)
    x = np.concatenate((Ro, R.ravel(), ab, V, w, abd))
    dt = 1.0 / fs
    states = []
    for _ in range(round(t_end * fs) + 1):
        k1, lam = f(x)
        states.append((x.copy(), lam))
        k2, _ = f(x + 0.5 * dt * k1)
        k3, _ = f(x + 0.5 * dt * k2)
        k4, _ = f(x + dt * k3)
        x = x + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
        Ro, R, V = project(x[3:12].reshape(3, 3), x[12:14], x[17:20], x[20:22])
        x[0:3], x[3:12], x[14:17] = Ro, R.ravel(), V
    return rig, cm, co, states


@pytest.mark.parametrize("twist_frame", ["body", "world"])
def test_end_to_end_moving_body_tracks_model_lambda(twist_frame):
    """Model-generated free swing: mocap 240 Hz, F/T 1 kHz, log-time order; λ vs the model's own truth."""
    fs = 6000
    rig, cm, co, states = _simulate_free_swing(0.8, fs)
    est = Estimator(rig, {})
    errs, truths = [], []
    for k, (x, lam) in enumerate(states):
        t = round(k * 1e9 / fs)
        Ro, R, ab, V, w = x[0:3], x[3:12].reshape(3, 3), x[12:14], x[14:17], x[17:20]
        if k % (fs // 240) == 0:  # 240 Hz mocap, logged at capture time
            est.on_pose(t, Ro, Rotation.from_matrix(R).as_quat())
            if twist_frame == "body":
                est.on_twist(t, "body", V, w)
            else:
                est.on_twist(t, "world", R @ V, R @ w)
            est.on_markers(t, cm.link.marker_positions(co, ab) @ R.T + Ro)
        if k % (fs // 1000) == 0:
            r = est.on_wrench(t, FRAME, np.zeros(3), np.zeros(3))
            if t > 0.3e9:  # past the filters' start-up
                assert isinstance(r, Estimate), r
                errs.append(r.lam - lam)
                truths.append(lam)
    errs, truths = np.array(errs), np.array(truths)
    rms = np.sqrt(np.mean(errs**2, axis=0))
    span = truths.max(axis=0) - truths.min(axis=0)
    print(f"{twist_frame}: lam rms error {rms} N, max {np.abs(errs).max(axis=0)} N; truth span {span} N")
    # measured (defaults: ca 15 Hz, twist 10 Hz): rms ≈ [0.002, 0.013, 0.057] N on spans ≈ [0.9, 6.1, 3.3] N
    assert np.all(rms < [0.01, 0.03, 0.1])
