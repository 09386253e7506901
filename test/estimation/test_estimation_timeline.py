"""Time alignment (baselines/fit/timeline.py) on analytic motion; closed-form slerp cost.

Bounds (h = mocap interval): interpolation |Δp| ≤ h²/8 max|p̈|, angle ≤ h²/8 max|θ̈| (fixed axis);
extrapolation by Δ ≤ max_input_age: |Δp| ≤ ½ Δ² max|p̈| (+ the held-twist error).
"""

import math
import time

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from flexmanip_estimator.baselines.fit.timeline import Ring, Timeline
from flexmanip_estimator.model import rotations as so3

H = 1.0 / 240.0
AXIS = np.array([1.0, 2.0, -0.5]) / np.linalg.norm([1.0, 2.0, -0.5])
W = 2 * math.pi  # 1 Hz


def motion(t):
    """Position, quaternion, body twist [V, ω], max |p̈|, max |θ̈| of the analytic motion."""
    p = np.array([0.1 * math.sin(W * t), 0.05 * math.cos(0.5 * W * t), 0.3 + 0.02 * t])
    pd = np.array([0.1 * W * math.cos(W * t), -0.025 * W * math.sin(0.5 * W * t), 0.02])
    th, thd = 0.5 * math.sin(W * t), 0.5 * W * math.cos(W * t)
    rot = Rotation.from_rotvec(th * AXIS)
    R = rot.as_matrix()
    return p, rot.as_quat(), np.concatenate((R.T @ pd, thd * AXIS))


ACC_MAX = 0.1 * W**2 * 1.0001 + 0.0125 * W**2  # bound on |p̈|
THDD_MAX = 0.5 * W**2


def _filled(t_end=1.0, max_age=0.05):
    tl = Timeline(512, max_age)
    for k in range(round(t_end / H) + 1):
        t = k * H
        p, q, tw = motion(t)
        ns = round(t * 1e9)
        tl.push_pose(ns, p, q)
        tl.push_twist(ns, tw)
    return tl


def test_interpolation_within_bound():
    tl = _filled()
    perr = aerr = 0.0
    for t in np.arange(0.3, 0.99, 1e-3):
        reason, p, q = tl.pose_at(round(t * 1e9))
        assert reason == ""
        p0, q0, _ = motion(t)
        perr = max(perr, np.linalg.norm(p - p0))
        aerr = max(aerr, so3.quat_angle(q, q0))
    print(f"interp: max |dp| {perr * 1e6:.2f} um (bound {H**2 / 8 * ACC_MAX * 1e6:.2f}), "
          f"max angle {aerr * 1e6:.2f} urad (bound {H**2 / 8 * THDD_MAX * 1e6:.2f})")
    assert perr <= H**2 / 8 * ACC_MAX
    assert aerr <= H**2 / 8 * THDD_MAX * 1.001


def test_extrapolation_bounded_and_refused_beyond_max_age():
    tl = _filled(t_end=0.5)
    t_last = round(0.5 / H) * H
    for d in (0.002, 0.01, 0.03, 0.05):
        reason, p, q = tl.pose_at(round((t_last + d) * 1e9))
        assert reason == ""
        p0, q0, _ = motion(t_last + d)
        assert np.linalg.norm(p - p0) <= 0.5 * d**2 * ACC_MAX * 1.001
        assert so3.quat_angle(q, q0) <= 0.5 * d**2 * THDD_MAX * 1.001
    reason, _, _ = tl.pose_at(round((t_last + 0.0501) * 1e9))
    assert reason == "stale_pose"
    assert tl.twist_at(round((t_last + 0.06) * 1e9))[0] == "stale_twist"
    assert tl.pose_at(-1)[0] == "too_old"
    assert Timeline(4, 0.05).pose_at(0)[0] == "no_pose"


def test_gap_larger_than_max_age_is_stale():
    tl = Timeline(16, 0.05)
    tl.modes.push(0, (0.0, 0.0, 0.0, 0.0))
    tl.modes.push(200_000_000, (0.1, 0.0, 0.0, 0.0))
    assert tl.modes_at(100_000_000)[0] == "stale_markers"
    reason, m = tl.modes_at(40_000_000)
    assert reason == "" and m[0] == pytest.approx(0.02)
    reason, m = Timeline(4, 0.05).modes_at(0)
    assert reason == "no_markers"


def test_modes_extrapolate_with_rate():
    tl = Timeline(16, 0.05)
    tl.modes.push(0, (0.01, 0.02, 0.1, -0.2))
    _reason, m = tl.modes_at(10_000_000)
    np.testing.assert_allclose(m, [0.011, 0.018, 0.1, -0.2])


def test_ring_wraps():
    r = Ring(8, 1)
    for k in range(20):
        r.push(k * 10, (float(k),))
    assert r.n == 8 and r.newest_ns == 190
    kind, i0, i1, w = r.locate(125)
    assert kind == 1 and r.x[i0][0] == 12 and r.x[i1][0] == 13 and w == pytest.approx(0.5)
    assert r.locate(110)[0] == 3  # before the oldest kept (120)


def test_quaternion_sign_flip_is_short_arc():
    tl = Timeline(8, 0.05)
    q = Rotation.from_rotvec([0, 0, 0.1]).as_quat()
    tl.push_pose(0, np.zeros(3), q)
    tl.push_pose(10, np.zeros(3), -Rotation.from_rotvec([0, 0, 0.2]).as_quat())
    _, _, qi = tl.pose_at(5)
    assert so3.quat_angle(qi, Rotation.from_rotvec([0, 0, 0.15]).as_quat()) < 1e-12


def test_so3_closed_forms_and_cost():
    rng = np.random.default_rng(0)
    for _ in range(50):
        r0, r1 = Rotation.random(random_state=rng), Rotation.random(random_state=rng)
        w = rng.uniform()
        ref = Slerp([0, 1], Rotation.concatenate([r0, r1]))([w])[0]
        assert so3.quat_angle(so3.slerp(r0.as_quat(), r1.as_quat(), w), ref.as_quat()) < 1e-9
        np.testing.assert_allclose(so3.unit_quat_to_matrix(r0.as_quat()), r0.as_matrix(), atol=1e-14)
        om = rng.normal(size=3)
        ref = (r0 * Rotation.from_rotvec(om * 0.01)).as_quat()
        assert so3.quat_angle(so3.quat_integrate_body(r0.as_quat(), om, 0.01), ref) < 1e-12
    q0, q1 = tuple(Rotation.random(random_state=rng).as_quat()), tuple(Rotation.random(random_state=rng).as_quat())
    n = 2000
    t0 = time.perf_counter()
    for _ in range(n):
        so3.slerp(q0, q1, 0.3)
    closed = (time.perf_counter() - t0) / n
    key = Rotation.from_quat([q0, q1])
    t0 = time.perf_counter()
    for _ in range(n // 10):
        Slerp([0, 1], key)([0.3])
    sp = (time.perf_counter() - t0) / (n // 10)
    tl = _filled(0.2)
    t0 = time.perf_counter()
    for k in range(n):
        tl.pose_at(round((0.1 + k * 1e-5) * 1e9))
    lookup = (time.perf_counter() - t0) / n
    print(f"slerp closed form {closed * 1e6:.2f} us, scipy Slerp {sp * 1e6:.1f} us, pose_at {lookup * 1e6:.1f} us")
    assert closed < sp
    assert lookup < 200e-6


def test_twist_extrapolated_with_its_rate():
    """A late twist (tracker windows are stamped mid-window) is carried forward by its rate: a ramp is exact."""
    tl = Timeline(64, 0.05)
    rate = np.array([0.1, -0.2, 0.3, 1.0, -2.0, 3.0])
    tw0 = np.array([0.01, 0.02, 0.03, 0.1, 0.2, 0.3])
    for k in range(5):
        tl.push_twist(round(k * H * 1e9), tw0 + rate * k * H, rate)
    t_last = 4 * H
    reason, tw = tl.twist_at(round((t_last + 0.02) * 1e9))
    assert reason == ""
    np.testing.assert_allclose(tw, tw0 + rate * (t_last + 0.02), atol=1e-9)
    # without a rate it is held
    tl2 = Timeline(64, 0.05)
    tl2.push_twist(0, tw0)
    np.testing.assert_allclose(tl2.twist_at(round(0.02e9))[1], tw0)


def test_lagged_lookup_ignores_samples_newer_than_the_horizon():
    tl = Timeline(64, 0.1)
    tl.set_lags(0.01, 0.0, 0.0)
    for k in range(10):
        p, q, tw = motion(k * H)
        tl.push_pose(round(k * H * 1e9), p, q)
        tl.push_twist(round(k * H * 1e9), tw)
    t = 8.5 * H
    # with the lag, the pose at t comes from the newest sample stamped <= t - 10 ms, extrapolated
    reason, pos, _ = tl.pose_at(round(t * 1e9))
    assert reason == ""
    k_used = int((t - 0.01) / H)
    p_k, q_k, tw_k = motion(k_used * H)
    R_k = Rotation.from_quat(q_k).as_matrix()
    np.testing.assert_allclose(pos, p_k + R_k @ tw_k[:3] * (t - k_used * H), atol=1e-12)
    # pushing newer samples does not change the answer
    for k in range(10, 12):
        p, q, tw = motion(k * H)
        tl.push_pose(round(k * H * 1e9), p, q)
    np.testing.assert_allclose(tl.pose_at(round(t * 1e9))[1], pos, atol=0)
