"""Issue 8 on the pure core: nothing NaN, nothing dead, nothing silent (Estimator + ContactModel).

* every input field validated (NaN/inf, absurd magnitudes, quaternions, frames, marker count, stamps);
* edge configurations (straight link at rest for minutes, pitch ±90°, upside down, out of reach,
  ill-conditioned) give no NaN;
* a bounded hypothesis fuzz over a consistent swinging rig with random corruptions: no exception, no
  non-finite estimate, every rejection counted by reason, and estimates resume within one mocap period
  after good input returns (recovery time measured and printed).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import pytest

pytest.importorskip("hypothesis")

from helpers.robust_stream import (
    CO,
    CORRUPTIONS,
    FT,
    IDQ,
    KINDS,
    MODEL,
    MS,
    NS,
    RIG,
    T0,
    G,
    Ledger,
    corrupt,
    fresh,
    fresh_fit,
    hold_wrench,
    mocap_lag,
    reason_sum,
    rig_state,
    rig_stream,
    warm,
)
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation

from flexmanip_estimator.estimation.estimator import REASONS, Estimate, Estimator, Rejection
from flexmanip_estimator.model.errors import ModelError

# one profile for every hypothesis test here: bounded, derandomized, no example database (CI reproducible)
settings.register_profile(
    "robust", max_examples=20, deadline=None, derandomize=True, database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])


# ------------------------------------------------------------------------------ field validation
NONFINITE = [np.nan, np.inf, -np.inf]


@pytest.mark.parametrize("bad", NONFINITE)
@pytest.mark.parametrize("where", ["pos", "quat"])
@pytest.mark.parametrize("i", [0, 2])
def test_pose_non_finite(bad, where, i):
    e = fresh()
    p, q = np.zeros(3), IDQ.copy()
    (p if where == "pos" else q)[i] = bad
    r = e.on_pose(T0, p, q)
    assert r.reason in ("non_finite",), r
    assert e.counters["pose_rejected"] == 1 and e.gate.last["pose"] is None


@pytest.mark.parametrize("scale,reason", [(0.0, "bad_quaternion"), (1e-30, "bad_quaternion"),
                                          (0.5, "bad_quaternion"), (1.02, "bad_quaternion"),
                                          (1e38, "bad_quaternion"), (1e300, "bad_quaternion"),
                                          (1.009, None), (0.991, None), (-1.0, None)])
def test_pose_quaternion_norm(scale, reason):
    e = fresh_fit()  # the validation is shared; the fit's timeline shows the stored quaternion
    q = Rotation.from_rotvec([0.3, -0.2, 0.1]).as_quat()
    with np.errstate(over="raise", invalid="raise"):  # no silent overflow in the check itself
        r = e.on_pose(T0, np.zeros(3), q * scale)
    if reason is None:
        assert r is None
        stored = e.timeline.pose.newest()[3:]
        assert np.linalg.norm(stored) == pytest.approx(1.0, abs=1e-12)  # normalised
    else:
        assert r.reason == reason


@pytest.mark.parametrize("value", [1e3, 1e38, 1e300, -1e200])
def test_pose_absurd_position(value):
    e = fresh()
    with np.errstate(over="raise", invalid="raise"):
        r = e.on_pose(T0, np.array([0.0, value, 0.0]), IDQ)
    assert r.reason == "too_large"


def test_twist_validation():
    e = fresh()
    z = np.zeros(3)
    assert e.on_twist(T0, "camera", z, z).reason == "bad_frame"
    assert e.on_twist(T0, "", z, z).reason == "bad_frame"
    for bad in NONFINITE:
        assert e.on_twist(T0, "body", np.array([0, bad, 0]), z).reason == "non_finite"
        assert e.on_twist(T0, "world", z, np.array([bad, 0, 0])).reason == "non_finite"
    for big in (21.0, 1e38, 1e300):
        with np.errstate(over="raise", invalid="raise"):
            assert e.on_twist(T0, "body", np.array([big, 0, 0]), z).reason == "too_large"
            assert e.on_twist(T0, "body", z, np.array([0, 0, -big * 3])).reason == "too_large"
    assert e.counters["twist_rejected"] == 2 + 6 + 6 and e.gate.last["twist"] is None


def test_wrench_validation():
    """Without the F/T fault gate a non-finite or too large wrench is refused; with it (the default) see
    test_wrench_faults_are_predicted_across."""
    e = Estimator(RIG, {"estimator.ft_gate": False})
    z = np.zeros(3)
    assert e.on_wrench(T0, "world", z, z).reason == "bad_frame"
    for bad in NONFINITE:
        assert e.on_wrench(T0, FT, np.array([bad, 0, 0]), z).reason == "non_finite"
        assert e.on_wrench(T0, FT, z, np.array([0, 0, bad])).reason == "non_finite"
    for big in (2001.0, 1e38, 1e155, 1e300, 1.7e308):
        assert e.on_wrench(T0, FT, np.array([0, big, 0]), z).reason == "too_large"
        assert e.on_wrench(T0, FT, z, np.array([big, big, big])).reason == "too_large"
    assert e.counters["wrench_rejected"] == 1 + 6 + 10 and e.counters["wrench_accepted"] == 0


@pytest.mark.parametrize("n", [0, 1, 3, 7])
def test_markers_wrong_count(n):
    e = fresh()
    r = e.on_markers(T0, np.zeros((n, 3)))
    assert r.reason == "bad_markers"
    r = e.on_markers(T0, np.zeros((2, 2)))  # not points at all
    assert r.reason == "bad_markers"
    assert e.counters["markers_rejected"] == 2


def test_markers_values():
    e = fresh()
    led = warm(e)
    t = e.gate.newest + 1
    s = rig_state((t - T0) / NS)
    P = s.markers.copy()
    P[0, 1] = np.inf
    assert led.feed(t, "markers", P).reason == "non_finite"
    P = s.markers.copy()
    P[1, 2] = 1e38
    assert led.feed(t + 1, "markers", P).reason == "too_large"
    # NaN = occluded marker: accepted (fit from the others), never rejected as non-finite
    P = s.markers.copy()
    P[1] = np.nan
    led.feed(t + 2, "pose", (s.Ro, s.quat))
    n_acc = e.counters["markers_accepted"]
    assert led.feed(t + 2, "markers", P) is None
    assert e.counters["markers_accepted"] == n_acc + 1
    # all occluded: not an error, but not silent either (counted; the last fit is held)
    led.feed(t + 5, "pose", (s.Ro, s.quat))
    assert led.feed(t + 5, "markers", np.full((2, 3), np.nan)) is None
    assert e.counters["markers_occluded"] == 1 and e.counters["markers_accepted"] == n_acc + 1
    # tip far from the model's reach (filter: from P_C, where the tip is pinned): flagged out_of_reach, not used
    n_acc = e.counters["markers_accepted"]
    P = s.markers.copy()
    P[0] += s.R @ np.array([0.0, 0.0, 0.05])
    led.feed(t + 6, "pose", (s.Ro, s.quat))
    assert led.feed(t + 6, "markers", P).reason == "out_of_reach"
    P = s.markers + np.array([0.0, 0.0, 5.0])  # 5 m off
    led.feed(t + 7, "pose", (s.Ro, s.quat))
    assert led.feed(t + 7, "markers", P).reason == "out_of_reach"
    assert e.counters["markers_accepted"] == n_acc


def test_pose_and_markers_frame_checked_when_given():
    e = fresh()
    led = warm(e)
    t = e.gate.newest + MS
    s = rig_state((t - T0) / NS)
    for frame in ("map", "", "body", "World", "world "):
        assert led.feed(t, "pose", (s.Ro, s.quat, frame)).reason == "bad_frame"
        assert led.feed(t, "markers", (s.markers, frame)).reason == "bad_frame"
    assert e.counters["pose_rejected"] == e.counters["markers_rejected"] == 5
    assert led.feed(t, "pose", (s.Ro, s.quat, "world")) is None
    assert led.feed(t, "markers", (s.markers, "world")) is None
    e2 = fresh(**{"frames.world": "map"})
    assert e2.on_pose(T0, s.Ro, s.quat, "world").reason == "bad_frame"
    assert e2.on_pose(T0, s.Ro, s.quat, "map") is None


@pytest.mark.parametrize("state", ["filter", "fit"])
def test_persistent_out_of_reach_markers(state):
    """The tip marker stays 3 cm beyond the link's reach: flagged every time. fit: the last good fit is used
    for at most max_input_age, then no estimate (stale_markers) instead of nonsense; filter: the markers are
    extra evidence, the estimate goes on from the pose and P_C. Both: back to normal when the markers are."""
    e = fresh_fit() if state == "fit" else fresh()
    led = warm(e)
    t0 = e.gate.newest + 1
    t_last_good = max(t for t, k, _ in rig_stream(T0, t0) if k == "markers")
    out = []
    for t, kind, payload in rig_stream(t0, t0 + round(0.2 * NS)):
        if kind == "markers":
            s = rig_state((t - T0) / NS)
            P = payload[0].copy()
            P[0] = P[0] + s.R @ np.array([0.0, 0.0, 0.03])
            assert led.feed(t, kind, (P, "world")).reason == "out_of_reach"
        elif kind == "wrench":
            out.append((t, led.feed(t, kind, payload)))
        else:
            led.feed(t, kind, payload)
    assert out
    for t, r in out:
        if state == "filter":
            assert isinstance(r, Estimate), r
        elif t - t_last_good > 0.05 * NS:
            assert isinstance(r, Rejection) and r.reason == "stale_markers", (t - t_last_good, r)
    t1 = t0 + round(0.2 * NS)
    res = [led.feed(*ev) for ev in rig_stream(t1, t1 + round(0.05 * NS))]
    assert isinstance(res[-1], Estimate)


@pytest.mark.parametrize("kind", ["pose", "twist", "markers", "wrench"])
def test_stamps_out_of_order_duplicate_future(kind):
    e = fresh()
    led = warm(e)
    newest = e.gate.newest
    last = e.gate.last[kind]
    n0 = e.counters[kind + "_rejected"]  # the warm-up's warming_up F/T samples count as wrench_rejected
    evs = {k: p for _, k, p in rig_stream(newest - 20 * MS, newest + 1)}
    payload = evs[kind]
    assert led.feed(last, kind, payload).reason == "duplicate"
    assert led.feed(last - 3 * MS, kind, payload).reason == "out_of_order"
    assert led.feed(newest + round(0.51 * NS), kind, payload).reason == "future_stamp"
    assert led.feed(newest + 10**6 * NS, kind, payload).reason == "future_stamp"
    assert e.counters[kind + "_rejected"] == n0 + 4
    # within the future tolerance: accepted (stamp jitter is not an error)
    r = led.feed(newest + round(0.002 * NS), kind, payload)
    assert not (isinstance(r, Rejection) and r.reason in ("future_stamp", "out_of_order", "duplicate"))


def test_time_jump_backwards_resets_and_says_so():
    """Bag loop / sim time reset: the filters restart, the Rejection says time_reset, estimates resume."""
    e = fresh()
    led = warm(e, seconds=1.5)
    t_loop = T0 + round(0.1 * NS)  # back to 0.1 s (1.4 s back)
    stream = rig_stream(t_loop, t_loop + round(0.3 * NS))
    first = led.feed(*stream[0])
    assert isinstance(first, Rejection) and first.reason == "time_reset" and "reset" in first.detail
    assert e.health()["time_resets"] == 1 and e.health()["last_reset"]["from_ns"] > t_loop
    n0 = len(led.estimates)
    t_first = led.feed_all(stream[1:])
    assert len(led.estimates) > n0
    rec = (t_first - t_loop) / NS
    print(f"recovery after a bag loop: {rec * 1e3:.2f} ms")
    # a full reset: the warm-up twist is trusted only as far as the poses' noise allows, and the noise trackers
    # restart from their conservative prior (fusion.twist_sigmas): ~7 mocap periods, then the filter's mocap lag
    assert rec <= 8 / 240 + 1e-3 + mocap_lag(e)
    assert e.counters["time_reset"] == 1


@pytest.mark.parametrize("lagging", ["wrench", "pose", "markers"])
def test_lagging_stream_is_not_a_time_jump(lagging):
    """One stream delivered 1.5 s late (a busy executor, a bag with a slow topic): no reset, no lock-out."""
    e = fresh()
    led = warm(e, seconds=0.5)
    warm_up = dict(led.by_reason)  # the warm-up's warming_up samples
    t0 = e.gate.newest + 1
    ev = rig_stream(t0, t0 + 3 * NS)
    lag = round(1.5 * NS)
    # arrival order: the lagging stream's messages arrive 1.5 s after their stamps' peers
    arrival = sorted(ev, key=lambda x: (x[0] + (lag if x[1] == lagging else 0), x[1] == lagging))
    for item in arrival:
        led.feed(*item)
    assert e.counters["time_reset"] == 0 and e.counters["future_stamp"] == 0, led.by_reason
    n_wrench = sum(1 for x in ev if x[1] == "wrench")
    if lagging == "wrench":
        assert len(led.estimates) > 0.9 * n_wrench, led.by_reason  # the buffers (512 samples) span the lag
    else:  # the F/T samples cannot wait for late mocap: refused as stale, counted; nothing else
        after = {r for r, n in led.by_reason.items() if n > warm_up.get(r, 0)}
        assert after <= {"stale_pose", "stale_twist", "stale_markers", "no_markers"}, led.by_reason


@pytest.mark.parametrize("gap_s", [0.3, 2.0, 600.0])
def test_all_publishers_silent_then_back(gap_s):
    """Every input stops (publisher died) and comes back gap_s later with live stamps: estimates resume."""
    e = fresh()
    led = warm(e, seconds=0.5)
    t = e.gate.newest + round(gap_s * NS)
    t_first = led.feed_all(rig_stream(t, t + round(0.2 * NS)))
    rec = (t_first - t) / NS
    print(f"recovery after all inputs were silent for {gap_s:g} s: {rec * 1e3:.2f} ms "
          f"(future_stamp {e.counters['future_stamp']}, time_reset {e.counters['time_reset']})")
    # within future_tolerance: one mocap period; beyond it 20 future stamps in a row confirm the jump first
    # (~12 ms of messages here, 3 mocap periods), then the warm-up after the full reset, ~7 mocap periods (the
    # warm-up twist trusted only as far as the poses' noise allows, the noise trackers back at their
    # conservative prior: fusion.twist_sigmas): ~11 mocap periods (open: see the report);
    # the filter uses mocap stamped at or before t - lag only, which adds that lag
    assert rec <= (1 / 240 + 1e-3 if gap_s < 0.5 else 11 / 240 + 1e-3) + mocap_lag(e)


def test_outlier_ahead_of_its_stream_does_not_block_it():
    """Mocap handled 0.3 s ahead of the F/T (a busy node), then one wrench stamped +0.6 s: within the
    tolerance of the newest stamp, but not of its own stream: refused, the next wrenches are not."""
    e = fresh()
    led = warm(e, seconds=0.5)
    t0 = e.gate.newest + 1
    ev = rig_stream(t0, t0 + round(0.6 * NS))
    lag = round(0.3 * NS)
    arrival = sorted(ev, key=lambda x: (x[0] + (lag if x[1] == "wrench" else 0), x[1] == "wrench"))
    k = next(i for i, x in enumerate(arrival) if x[1] == "wrench" and x[0] > t0 + round(0.1 * NS))
    t_out, _, payload = arrival[k]
    arrival.insert(k + 1, (t_out + round(0.6 * NS), "wrench", payload))
    results = [(x, led.feed(*x)) for x in arrival]
    r_out = next(r for x, r in results if x[0] == t_out + round(0.6 * NS) and x[1] == "wrench")
    assert r_out.reason == "future_stamp"
    assert led.by_reason.get("out_of_order", 0) == 0, led.by_reason


def test_one_stream_gap_resumes():
    """The markers publisher alone stops for 1 s: after 3 agreeing samples the stream is taken back."""
    e = fresh()
    led = warm(e, seconds=0.5)
    t0 = e.gate.newest + 1
    ev = [x for x in rig_stream(t0, t0 + round(1.5 * NS)) if not (x[1] == "markers" and x[0] < t0 + NS)]
    out = []
    for x in ev:
        r = led.feed(*x)
        if x[1] == "markers" and isinstance(r, Rejection):
            out.append(r.reason)
    assert out == ["future_stamp", "future_stamp"], out
    assert isinstance(led.estimates[-1], Estimate) and led.estimates[-1].stamp_ns > t0 + round(1.4 * NS)


def test_single_backward_glitch_recovers():
    """One message stamped seconds in the past (a corrupt stamp, not a loop): reset, back within 11 mocap periods."""
    e = fresh()
    led = warm(e, seconds=0.5)
    t = e.gate.newest
    s = rig_state((t - T0) / NS)
    assert led.feed(t - 5 * NS, "pose", (s.Ro, s.quat)).reason == "time_reset"
    t_first = led.feed_all(rig_stream(t + 1, t + round(0.2 * NS)))
    rec = (t_first - t) / NS
    print(f"recovery after a single message 5 s in the past: {rec * 1e3:.2f} ms "
          f"(resets {e.health()['time_resets']}, future_stamp {e.counters['future_stamp']})")
    # as after a silence (test_all_publishers_silent_then_back): 3 periods confirm the jump, ~7 of warm-up
    assert rec <= 11 / 240 + 1e-3 + mocap_lag(e)


# ------------------------------------------------------------------------- edge configurations
def test_straight_link_at_rest_for_minutes():
    """q = 0 exactly, at rest, 2 minutes of 60 Hz mocap + F/T (rate-independent here): no NaN, alpha held at 0."""
    e = fresh()
    root = RIG.link_root
    P = np.array([root + np.array([0.0, 0.0, s]) for s in RIG.marker_arclengths])
    z = np.zeros(3)
    lam_z = -(RIG.body_mass + RIG.link_mass) * G
    n_est = 0
    lam_err = 0.0
    minutes, hz = 2, 60
    N_WARM, n_warm = 4, 0  # the warm-up at 60 Hz: 3 pose intervals (fusion.twist_sigmas), k = 0 has none yet
    for k in range(minutes * 60 * hz):
        t = T0 + round(k * NS / hz)
        assert e.on_pose(t, z, IDQ) is None
        assert e.on_twist(t, "body", z, z) is None
        assert e.on_markers(t, P) is None
        r = e.on_wrench(t + 2 * MS, FT, z, z)
        if k < N_WARM and isinstance(r, Rejection) and r.reason == "warming_up":
            n_warm += 1  # the warm-up: the twist trusted only as far as the poses' (prior) noise allows
            continue
        assert isinstance(r, Estimate), r
        assert not r.alpha_defined and r.alpha == 0.0 and r.q == 0.0
        lam_err = max(lam_err, float(np.abs(r.lam - [0, 0, lam_z]).max()))
        n_est += 1
    h = e.health()
    assert n_est == minutes * 60 * hz - n_warm
    assert lam_err < 1e-9, lam_err
    assert h["pose.rate_hz"] == pytest.approx(hz, rel=1e-3) and h["constraint_error"] < 1e-12
    assert all(e.counters[r] == (n_warm if r == "warming_up" else 0) for r in REASONS)


def _pose_about_contact(R: np.ndarray, ab=(0.0, 0.0)):
    tip = MODEL.link.tip_position(CO, np.asarray(ab, float))
    Ro = np.asarray(RIG.contact_point) - R @ tip
    return Ro, Rotation.from_matrix(R).as_quat(), MODEL.link.marker_positions(CO, np.asarray(ab, float)) @ R.T + Ro


@pytest.mark.parametrize("name,rotvec", [
    ("pitch+90", [0.0, math.pi / 2, 0.0]),
    ("pitch-90", [0.0, -math.pi / 2, 0.0]),
    ("pitch+90 yawed", None),
    ("upside down", [math.pi, 0.0, 0.0]),
    ("upside down about y", [0.0, math.pi, 0.0]),
])
@pytest.mark.parametrize("ab", [(0.0, 0.0), (0.02, -0.01)])
def test_singular_attitudes_no_nan(name, rotvec, ab):
    if rotvec is None:
        R = Rotation.from_euler("ZYX", [0.7, math.pi / 2, -0.4]).as_matrix()  # gimbal lock of Z-Y-X Euler
    else:
        R = Rotation.from_rotvec(rotvec).as_matrix()
    e = fresh()
    Ro, q, P = _pose_about_contact(R, ab)
    f, m = hold_wrench(R, np.asarray(ab, float))  # the hand holds the body there, at rest
    out = []
    # 12 mocap periods of warm-up (the twist trusted only as far as the poses' prior noise allows:
    # fusion.twist_sigmas), then 60 samples that must all be estimates
    for k in range(12 + 60):
        t = T0 + round(k * NS / 240)
        assert e.on_pose(t, Ro, q) is None
        assert e.on_twist(t, "body", np.zeros(3), np.zeros(3)) is None
        assert e.on_markers(t, P) is None, name
        out.append(e.on_wrench(t + MS, FT, f, m))
    ests = [r for r in out if isinstance(r, Estimate)]
    assert all(isinstance(r, Estimate) for r in out[12:]), [getattr(r, "reason", None) for r in out][12:17]
    for r in ests:
        assert np.isfinite(r.lam).all() and np.isfinite(r.cond) and r.cond < 1e6
    np.testing.assert_allclose(ests[-1].ab, ab, atol=1e-8)


def test_ill_conditioned_is_skipped_and_counted():
    e = fresh(**{"estimator.cond_max": 1.0})  # every real solve exceeds it
    led = Ledger(e)
    for ev in rig_stream(T0, T0 + round(0.2 * NS)):
        led.feed(*ev)
    assert not led.estimates
    assert e.counters["ill_conditioned"] == led.by_reason["ill_conditioned"] > 150


def _broken_model(mode: str) -> object:
    """A model whose compiled solve fails: NaN in the body's mass matrix and its inverse, or both so large
    that the solve overflows (every solve non-finite either way; the closed form reads M6⁻¹, the solve with
    the link's inertia M6)."""
    from flexmanip_estimator.estimation.kernel.model import K_M6, K_MI
    from flexmanip_estimator.estimation.kernel.model_data import model_arrays
    from flexmanip_estimator.model.dynamics import ContactModel

    cm = ContactModel(RIG)
    M = model_arrays(cm)
    if mode == "non_finite":
        M[-1][K_MI] = math.nan
        M[-1][K_M6] = math.nan
    else:
        M[-1][K_MI:K_MI + 36] *= 1e300  # overflows in the Schur complement
        M[-1][K_M6:K_M6 + 36] *= 1e308  # overflows in T_rᵀ M T_r
    return cm


@pytest.mark.parametrize("mode", ["non_finite", "overflow"])
def test_model_failures_become_counted_rejections(mode):
    """A solve the model refuses (non-finite or overflowing arithmetic) is an ill_conditioned rejection, counted."""
    e = Estimator(RIG, {}, model=_broken_model(mode))
    led = Ledger(e)
    for ev in rig_stream(T0, T0 + round(0.05 * NS)):
        led.feed(*ev)
    assert not led.estimates
    assert led.by_reason.get("ill_conditioned", 0) > 40, led.by_reason


@settings(max_examples=300, deadline=None, derandomize=True, database=None)
@given(st.lists(st.floats(allow_nan=True, allow_infinity=True, width=64), min_size=25, max_size=25),
       st.sampled_from([1.0, 1e-3, 1e3, 1e20, 1e150, 1e300]))
def test_model_solve_total(xs, scale):
    """ContactModel.solve on arbitrary floats: a finite Solution or ModelError, nothing else."""
    with np.errstate(all="ignore"):
        x = np.array(xs) * scale if all(math.isfinite(v) for v in xs) else np.array(xs)
    R = Rotation.from_rotvec(np.nan_to_num(x[:3], posinf=1.0, neginf=-1.0) % 7).as_matrix()
    if not math.isfinite(x[3]):
        R = R * x[3]
    with np.errstate(all="ignore"):
        try:
            sol = MODEL.solve(R, x[9:12], x[12:15], x[15:17], x[17:19], x[19:25])
        except ModelError:
            return
    assert np.isfinite(sol.lam).all() and math.isfinite(sol.cond)


# --------------------------------------------------------------------------------------- the fuzz
@dataclass
class FuzzTotals:
    """What one or more fuzz runs fed and got (each test its own: no state shared between tests)."""

    messages: int = 0
    corrupted: int = 0
    rejections: int = 0
    deferred: int = 0
    estimates: int = 0
    recoveries: list = field(default_factory=list)
    by_reason: dict = field(default_factory=dict)


def world_payload(t: int, kind: str, payload, world_twist: bool, kw: dict):
    """The twist in world axes (frame ``world``) instead of body axes, when asked."""
    if not (world_twist and kind == "twist"):
        return payload
    s = rig_state((t - T0) / NS, swing=kw["swing"], bend=kw["bend"])
    return ("world", s.R @ s.V, s.R @ s.w)


def run_fuzz(seed: int, n_segments: int, p_bad: float, kinds_bad: tuple[str, ...], world_twist: bool,
             mocap_hz: float, totals: FuzzTotals | None = None) -> FuzzTotals:
    totals = FuzzTotals() if totals is None else totals
    rng = np.random.default_rng(seed)
    e = fresh()
    led = Ledger(e)
    mocap_period = 1.0 / mocap_hz
    t = T0
    last_t = dict.fromkeys(KINDS, T0)
    stream_kw = {"mocap_hz": mocap_hz, "swing": float(rng.uniform(0, 0.6)), "bend": float(rng.uniform(0, 0.03))}
    # warm up (good) so that recovery is measured from a running state
    for tt, kind, payload in rig_stream(t, t + round(0.2 * NS), **stream_kw):
        led.feed(tt, kind, payload)
        last_t[kind] = tt
    t += round(0.2 * NS)
    for _ in range(n_segments):
        bad_len = round(float(rng.uniform(0.005, 0.15)) * NS)
        good_len = round(0.1 * NS)
        for tt, kind, payload0 in rig_stream(t, t + bad_len, **stream_kw):
            payload = world_payload(tt, kind, payload0, world_twist, stream_kw)
            totals.messages += 1
            if kind in kinds_bad and rng.random() < p_bad:
                how = str(rng.choice(CORRUPTIONS))
                c = corrupt(kind, tt, payload, how, last_t[kind], rng)
                totals.corrupted += 1
                if c is not None:
                    led.feed(c[0], kind, c[1])
            else:
                led.feed(tt, kind, payload)
            last_t[kind] = tt
        t += bad_len
        t_good = t
        t_first = None
        for tt, kind, payload0 in rig_stream(t, t + good_len, **stream_kw):
            totals.messages += 1
            r = led.feed(tt, kind, world_payload(tt, kind, payload0, world_twist, stream_kw))
            last_t[kind] = tt
            if t_first is None and isinstance(r, Estimate):
                t_first = tt
        t += good_len
        assert t_first is not None, ("no estimate after good input returned", led.by_reason)
        rec = (t_first - t_good) / NS
        totals.recoveries.append(rec)
        # one mocap period for the fresh triple, plus the F/T sample that follows it
        assert rec <= mocap_period + 1e-3 + 1e-9, (rec, led.by_reason)
    # nothing silent: the reason counters are exactly what was returned plus the deferred-only ones
    assert reason_sum(e) == led.returned + e.counters["deferred_rejections"]
    for r, n in led.by_reason.items():
        assert e.counters[r] >= n
    totals.rejections += led.returned
    totals.deferred += e.counters["deferred_rejections"]
    totals.estimates += len(led.estimates)
    for r in REASONS:
        if e.counters[r]:
            totals.by_reason[r] = totals.by_reason.get(r, 0) + e.counters[r]
    return totals


@settings(settings.get_profile("robust"), max_examples=25)
@given(seed=st.integers(0, 2**31 - 1), p_bad=st.sampled_from([0.05, 0.3, 0.8, 1.0]),
       kinds_bad=st.sampled_from([KINDS, ("pose",), ("markers",), ("twist",), ("wrench",), ("pose", "markers")]),
       world_twist=st.booleans(), mocap_hz=st.sampled_from([120.0, 240.0, 360.0]))
def test_fuzz_pure_core(seed, p_bad, kinds_bad, world_twist, mocap_hz):
    run_fuzz(seed, n_segments=4, p_bad=p_bad, kinds_bad=kinds_bad, world_twist=world_twist, mocap_hz=mocap_hz)


SEVERE = [
    (1, 1.0, KINDS, False, 240.0),        # everything corrupted for up to 150 ms: stale, then back
    (2, 1.0, ("pose",), True, 120.0),     # no usable pose: world twists and markers wait, then resume
    (3, 1.0, ("markers",), False, 360.0),
    (4, 0.5, KINDS, True, 240.0),
]


def test_fuzz_pure_core_severe_with_report():
    """The severe cases (each asserts inside run_fuzz), their totals printed for the issue's report: its own
    runs, so it passes alone and in any order."""
    totals = FuzzTotals()
    for seed, p_bad, kinds_bad, world_twist, mocap_hz in SEVERE:
        run_fuzz(seed, n_segments=6, p_bad=p_bad, kinds_bad=kinds_bad, world_twist=world_twist, mocap_hz=mocap_hz,
                 totals=totals)
    rec = np.array(totals.recoveries) * 1e3
    print(f"\nfuzz: {totals.messages} messages ({totals.corrupted} corrupted), {totals.estimates} estimates, "
          f"{totals.rejections} rejections returned + {totals.deferred} deferred-only")
    print("fuzz rejections by reason: " + ", ".join(f"{k} {v}" for k, v in sorted(totals.by_reason.items())))
    print(f"fuzz recovery after good input returns: n={rec.size}, median {np.median(rec):.2f} ms, "
          f"p95 {np.percentile(rec, 95):.2f} ms, max {rec.max():.2f} ms")
    assert rec.size == 4 * 6 and totals.corrupted > 1000 and totals.estimates > 0
    assert totals.messages > 7000 and totals.rejections > 450    # measured 2026-12-18: 7753 and 919
