"""The naive rigid-body baseline: sign convention, differentiation, tare, F/T mapping, rejections."""

import math

import numpy as np
import pytest

from flexmanip_estimator.baselines.naive import NaiveError, NaiveEstimate, NaiveEstimator, NaiveRejection
from flexmanip_estimator.rig import RigParams

G = np.array([0.0, 0.0, -9.81])
NS = 1_000_000_000


def rig(**over):
    return RigParams.from_params(over)


def feed(est, *, seconds=0.3, mocap_hz=240.0, ft_hz=1000.0, pos=lambda t: np.zeros(3), vel_body=None,
         quat=(0.0, 0.0, 0.0, 1.0), force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0), t0=5 * NS):
    """Interleave mocap and F/T samples in time order; return the F/T results."""
    events = []
    for k in range(int(seconds * mocap_hz)):
        st = t0 + round(k * NS / mocap_hz)
        events.append((st, 0))
    for k in range(int(seconds * ft_hz)):
        st = t0 + round(k * NS / ft_hz)
        events.append((st, 1))
    events.sort()
    out = []
    for st, kind in events:
        t = (st - t0) * 1e-9
        if kind == 0:
            est.on_pose(st, pos(t), np.array(quat))
            v = np.zeros(3) if vel_body is None else vel_body(t)
            est.on_twist(st, "body", v, np.zeros(3))
            est.on_markers(st, np.zeros((2, 3)))
        else:
            out.append(est.on_wrench(st, "handle_ft", np.array(force, float), np.array(torque, float)))
    return out


def estimates(results):
    return [r for r in results if isinstance(r, NaiveEstimate)]


@pytest.mark.parametrize("mass", ["total", "body"])
def test_hanging_at_rest_pulls_the_stand_down(mass):
    r = rig()
    est = NaiveEstimator(r, {}, mass=mass)
    ests = estimates(feed(est))
    assert len(ests) > 200
    m = r.total_mass if mass == "total" else r.body_mass
    for e in ests:
        np.testing.assert_allclose(e.lam, [0.0, 0.0, -m * 9.81], atol=1e-9)
    assert ests[-1].lam[2] < 0  # contract sign: hanging at rest, lambda_z = -m g


def test_constant_acceleration_from_pose_is_exact():
    a = np.array([0.4, -0.3, 1.2])
    r = rig()
    est = NaiveEstimator(r, {}, source="pose", window_s=0.05)
    ests = estimates(feed(est, pos=lambda t: 0.5 * a * t * t + np.array([0.01, 0.0, 0.0])))
    m = r.total_mass
    for e in ests[-100:]:
        np.testing.assert_allclose(e.accel, a, atol=1e-6)
        np.testing.assert_allclose(e.lam, m * G - m * a, atol=1e-5)


@pytest.mark.parametrize("mocap_hz", [240.0, 2000.0])
def test_cubic_trajectory_acceleration_has_the_window_lag_of_a_causal_quadratic_fit(mocap_hz):
    """x = j t³/6: a quadratic least-squares fit over the last W s, evaluated at the newest sample, is
    off by exactly j·W/2 for uniform samples in the limit of many (the fit's lag). At 2 kHz the window
    holds ~200 samples and 2 s of them pass through it (the sample buffers grow and are compacted)."""
    j = np.array([3.0, -2.0, 1.0])
    W = 0.1
    est = NaiveEstimator(rig(), {}, source="pose", window_s=W)
    ests = estimates(feed(est, seconds=2.0, mocap_hz=mocap_hz, pos=lambda t: j * t**3 / 6.0))
    e = ests[-1]
    t = (e.stamp_ns - 5 * NS) * 1e-9
    t_pose = math.floor(t * mocap_hz + 1e-9) / mocap_hz  # the newest pose's stamp
    n = round(W * mocap_hz) + 1  # samples in the window, stamps t_pose - k / mocap_hz
    taus = -np.arange(n) / mocap_hz
    V = np.vander(taus, 3, increasing=True)
    c = np.linalg.lstsq(V, (j[:, None] * (t_pose + taus) ** 3 / 6.0).T, rcond=None)[0]
    np.testing.assert_allclose(e.accel, 2.0 * c[2], rtol=1e-9, atol=1e-9)  # the same fit, done independently
    np.testing.assert_allclose(e.accel, j * (t_pose - W / 2), rtol=0.05)  # lag ≈ W / 2


def test_constant_acceleration_from_body_twist_is_exact():
    a = np.array([0.0, 0.5, -0.7])
    # yaw 90 deg: body x = world y; the twist is in body axes and must be rotated to world
    q = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    r = rig()
    est = NaiveEstimator(r, {}, source="twist", window_s=0.04)
    ests = estimates(feed(est, quat=q, vel_body=lambda t: R.T @ (a * t)))
    for e in ests[-100:]:
        np.testing.assert_allclose(e.accel, a, atol=1e-6)


def test_handle_force_is_mapped_through_the_sensor_pose_and_body_orientation():
    # sensor rotated 180 deg about x in the body; body yawed 90 deg in the world
    r = rig(**{"input_ft.pose_in_body": [0.0, 0.0, -0.085, 1.0, 0.0, 0.0, 0.0]})
    q = (0.0, 0.0, math.sin(math.pi / 4), math.cos(math.pi / 4))
    est = NaiveEstimator(r, {})
    f = np.array([1.0, 2.0, 3.0])
    ests = estimates(feed(est, quat=q, force=f))
    Rs = np.diag([1.0, -1.0, -1.0])
    R = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    expect = R @ Rs @ f + r.total_mass * G
    np.testing.assert_allclose(ests[-1].lam, expect, atol=1e-9)
    np.testing.assert_allclose(ests[-1].tau[:3], Rs @ f, atol=1e-12)
    np.testing.assert_allclose(ests[-1].tau[3:], np.cross([0.0, 0.0, -0.085], Rs @ f), atol=1e-12)


def test_tare_removes_a_constant_bias_after_the_window():
    r = rig()
    est = NaiveEstimator(r, {})
    est.tare(0.1)
    bias = (0.3, -0.2, 0.5)
    res = feed(est, force=bias, torque=(0.01, 0.0, 0.0))
    ests = estimates(res)
    np.testing.assert_allclose(est.bias, [0.3, -0.2, 0.5, 0.01, 0.0, 0.0], atol=1e-12)
    after = [e for e in ests if e.stamp_ns >= 5 * NS + 0.1 * NS]
    assert after
    for e in after:
        np.testing.assert_allclose(e.lam, r.total_mass * G, atol=1e-9)


def test_rejections():
    r = rig()
    est = NaiveEstimator(r, {"max_input_age": 0.05})
    res = est.on_wrench(NS, "handle_ft", np.zeros(3), np.zeros(3))
    assert isinstance(res, NaiveRejection) and res.reason == "no_pose"
    est.on_pose(NS, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]))
    res = est.on_wrench(NS + 10**6, "handle_ft", np.zeros(3), np.zeros(3))
    assert isinstance(res, NaiveRejection) and res.reason == "too_few_samples"
    res = est.on_wrench(NS + 10**8, "handle_ft", np.zeros(3), np.zeros(3))
    assert isinstance(res, NaiveRejection) and res.reason == "stale_pose"
    assert est.counters["stale_pose"] == 1
    res = est.on_wrench(NS + 10**8, "handle_ft", np.array([np.nan, 0, 0]), np.zeros(3))
    assert res.reason == "bad_input"


def test_bad_configuration():
    with pytest.raises(NaiveError):
        NaiveEstimator(rig(), {}, source="imu")
    with pytest.raises(NaiveError):
        NaiveEstimator(rig(), {}, window_s=0.0)
    with pytest.raises(NaiveError):
        NaiveEstimator(rig(), {}, source="pose", order=1)
