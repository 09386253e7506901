"""The estimator on the model's own motion (issue 12, issue 23): accuracy at the targets, no lag, no noise-induced
bias, markers poisoned, occluded in motion or absent, mocap lost in motion, arrival jitter. Public API only
(Estimator, Estimate), whatever the state estimate is made of.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from helpers.synthetic_rig import T0, feed_events, record, rig_params

from flexmanip_estimator.estimation.estimator import Estimate, Estimator, Rejection
from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.model.rotations import so3_exp
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.validation import score

MS = 1_000_000
G = 9.81
# After a start the filter publishes from ~10 mocap periods on (the warm-up twist trusted only as far as the poses'
# noise allows, their noise tracker starting from its conservative prior: fusion.twist_sigmas); coverage ≥ 0.99 is
# counted after 12 (48 ms at 250 Hz), and the first estimate must come within them.
WARM_UP_NS = round(12e9 / 250)


@functools.cache
def _recording(noise: float, markers: bool, seed: int = 1):
    return record(rig_params(), seconds=2.5, pose_sigma=2e-4 * noise, rot_sigma=np.radians(0.1) * noise,
                  marker_sigma=2e-4 * noise, ft_sigma=0.02 * noise, markers=markers, seed=seed, mocap_hz=250.0,
                  dt=5e-4)


# Measured 2026-12-18 (seed 1, 2.5 s, 250 Hz mocap, 1 kHz F/T), per axis x, y, z, mN: RMSE, max |e|, mean e;
# (a, b) RMSE in mm (the truth's (a, b) moves by 9.7 / 5.7 mm std).
MEASURED = {
    (1.0, True): {"rmse": (9.2, 8.8, 13.6), "max": (44.2, 48.9, 62.0), "mean": (-0.90, -0.26, -0.92),
                  "ab": (0.31, 0.24)},
    (1.0, False): {"rmse": (6.6, 7.1, 9.4), "max": (25.3, 27.7, 34.4), "mean": (0.23, -0.46, -1.52),
                   "ab": (0.21, 0.22)},
    (3.0, True): {"rmse": (25.9, 24.6, 38.7), "max": (105.5, 148.4, 191.9), "mean": (-3.6, -1.45, -3.7),
                  "ab": (0.93, 0.68)},
}


def _bound(measured, target_mN: float) -> np.ndarray:
    """The issue-23 rule: the project's target or 2x today's measured value, whichever is tighter (N)."""
    return np.minimum(target_mN, 2.0 * np.abs(np.asarray(measured))) * 1e-3


def _covered(rec, out: dict) -> bool:
    """The first estimate within the warm-up and ≥ 99 % of the F/T samples after it estimated."""
    after = [k for k in rec.truth if k > T0 + WARM_UP_NS]
    return min(out) <= T0 + WARM_UP_NS and sum(k in out for k in after) >= 0.99 * len(after)


def _errors(rec, out: dict):
    """(stamps, λ error (n, 3) N, (a, b) error (n, 2) m) of the estimates ``out`` ({stamp: Estimate})."""
    ks = sorted(out)
    e = np.array([out[k].lam - rec.truth[k] for k in ks])
    eab = np.array([out[k].ab - rec.truth_ab[k] for k in ks])
    return np.array(ks), e, eab


@pytest.mark.parametrize("noise,markers", [(1.0, True), (1.0, False), (3.0, True)])
def test_converges_to_the_models_own_motion(noise, markers):
    """Model-generated motion, white noise at the paper rig's levels (×3): from the first estimate on, per-axis
    RMSE, max |e| and mean e within issue 12's targets (RMSE 20 / 50 mN, max 0.5 / 1 N, mean 8 / 20 mN at
    1× / 3×) or 2× the values measured on 2026-12-18 (MEASURED), whichever is tighter; (a, b) within 2× its
    measured RMSE; coverage ≥ 0.99 after the warm-up."""
    rec = _recording(noise, markers)
    p = rig_params()
    est = Estimator(RigParams.from_params(p), p)
    out = feed_events(est, rec.events)
    _, e, eab = _errors(rec, out)
    rmse, emax, mean = np.sqrt((e**2).mean(axis=0)), np.abs(e).max(axis=0), e.mean(axis=0)
    ab_rmse = np.sqrt((eab**2).mean(axis=0))
    print(f"noise x{noise} markers={markers}: rmse {rmse * 1e3} mN, max {emax * 1e3} mN, mean {mean * 1e3} mN, "
          f"(a, b) rmse {ab_rmse * 1e3} mm, {len(out)}/{len(rec.truth)} estimates")
    m = MEASURED[(noise, markers)]
    t = score.targets(noise)
    assert _covered(rec, out)
    assert np.all(rmse <= _bound(m["rmse"], t["rmse"] * 1e3)), rmse
    assert np.all(emax <= _bound(m["max"], t["max"] * 1e3)), emax
    assert np.all(np.abs(mean) <= _bound(m["mean"], t["mean"] * 1e3)), mean
    assert np.all(ab_rmse <= 2.0 * np.asarray(m["ab"]) * 1e-3), ab_rmse


def test_estimate_does_not_lag_on_any_axis():
    """Normalised cross-correlation of estimate and truth (score.lag_ms, sub-ms peak) on x, y and z: measured
    2026-12-18 |lag| < 0.2 ms on each; asserted ≤ 1 ms (the issue's target is 3 ms)."""
    rec = _recording(1.0, True)
    p = rig_params()
    out = feed_events(Estimator(RigParams.from_params(p), p), rec.events)
    ks = np.array(sorted(out))
    est = np.array([out[k].lam for k in ks])
    tru = np.array([rec.truth[k] for k in ks])
    lags = [score.lag_ms(ks, est[:, ax], ks, tru[:, ax], max_lag_ms=30, subsample=True) for ax in range(3)]
    print(f"lag x, y, z: {lags} ms")
    assert tru.std(axis=0).min() > 0.3                   # every axis moves: the correlation has a peak to find
    assert all(abs(lag) <= 1.0 for lag in lags), lags


def _rest_stream(seconds, *, noise=3.0, seed=0, mocap_hz=240.0):
    """The rig hanging at rest (truth λ = (0, 0, −(m + m_l) g)), white noise at ``noise`` × the paper rig's."""
    p = rig_params()
    rig = RigParams.from_params(p)
    cm = ContactModel(rig)
    co = cm.link.coeffs(cm.link.hanging_tension)
    rng = np.random.default_rng(seed)
    pc = np.asarray(rig.contact_point)
    Re = cm.link.tip_position(co, np.zeros(2))
    P0 = pc + cm.link.marker_positions(co, np.zeros(2)) - Re
    ev = []
    k = 0
    while k / mocap_hz < seconds:
        t = T0 + round(k * 1e9 / mocap_hz)
        R = so3_exp(rng.normal(0, np.radians(0.1) * noise, 3))
        from scipy.spatial.transform import Rotation

        pos = pc - Re + rng.normal(0, 2e-4 * noise, 3)
        ev.append((t + 5 * MS, "pose", (t, pos, Rotation.from_matrix(R).as_quat())))
        ev.append((t + 5 * MS + 1, "markers", (t, P0 + rng.normal(0, 2e-4 * noise, P0.shape))))
        k += 1
    for j in range(round(seconds * 1000)):
        t = T0 + j * MS
        ev.append((t, "wrench", (t, "handle_ft", rng.normal(0, 0.02 * noise, 3), rng.normal(0, 4e-4 * noise, 3))))
    ev.sort(key=lambda e: e[0])
    return rig, p, ev


def test_long_static_recording_has_no_noise_induced_bias():
    """Issue 12 item 4: at rest, 3× the paper rig's noise, |mean λ − truth| per axis within 2× the measured
    (2026-12-18: 0.61, 0.63, 0.20 mN over 20 s; the target is 2 mN)."""
    rig, p, ev = _rest_stream(20.0)
    est = Estimator(rig, p)
    call = {"pose": est.on_pose, "markers": est.on_markers, "wrench": est.on_wrench}
    lam = np.array([r.lam for _, k, a in ev if isinstance(r := call[k](*a), Estimate)])
    truth = np.array([0.0, 0.0, -(rig.body_mass + rig.link_mass) * G])
    bias = lam.mean(axis=0) - truth
    print(f"static bias {bias * 1e3} mN over {len(lam)} estimates, rmse {np.sqrt(((lam - truth) ** 2).mean(0)) * 1e3}")
    assert len(lam) > 0.99 * 20000
    assert np.all(np.abs(bias) <= np.minimum(score.STATIC_BIAS, 2 * np.array([0.61, 0.63, 0.20]) * 1e-3)), bias


def test_poisoned_markers_never_stop_it():
    """Issue 12 item 2/6: in-reach but impossible markers (tip sideways by ~L), two in order and three before
    their pose: counted rejections, no exception, estimates on within one mocap period; ≥ 0.99 coverage."""
    rig, p, ev = _rest_stream(5.0, noise=1.0)
    L = rig.link_length
    root = np.asarray(rig.link_root)
    R = np.eye(3)
    bad = np.array([root + R @ np.array([L, 0, 0]), root + R @ np.array([L / 4, 0, 0.45 * L])])
    poisoned = []
    stamps = sorted({a[0] for _, k, a in ev if k == "markers"})
    for i, ts in enumerate(stamps[100:300:40]):  # five samples
        d = ts + (5 * MS + 1 if i < 2 else 5 * MS - 1)  # three of them arrive before their pose
        poisoned.append((d, "markers", (ts, bad.copy())))
    good = [e for e in ev if not (e[1] == "markers" and e[2][0] in {x[2][0] for x in poisoned})]
    stream = sorted(good + poisoned, key=lambda e: e[0])
    est = Estimator(rig, p)
    call = {"pose": est.on_pose, "markers": est.on_markers, "wrench": est.on_wrench}
    results = [(k, a[0], call[k](*a)) for _, k, a in stream]
    wr = [(t, r) for k, t, r in results if k == "wrench"]
    n_est = sum(isinstance(r, Estimate) for _, r in wr)
    refused = [r for k, _, r in results if k == "markers" and isinstance(r, Rejection)]
    assert len(refused) == 5 and all(r.reason == "out_of_reach" for r in refused)
    assert n_est >= 0.99 * len(wr)
    for _, _, (t, _) in poisoned:  # the F/T samples right after each poisoned one still get estimates
        after = [r for tt, r in wr if t < tt <= t + round(1e9 / 240)]
        assert after and all(isinstance(r, Estimate) for r in after)


def _hold_last_rmse(rec, ks, hidden) -> np.ndarray:
    """RMSE (N) over the ``hidden`` stamps of an estimator that holds the truth from the start of each window."""
    err, last, prev = [], None, False
    for k, h in zip(ks, hidden, strict=True):
        if h and not prev:
            last = rec.truth[k]
        if h:
            err.append(last - rec.truth[k])
        prev = h
    return np.sqrt((np.array(err) ** 2).mean(axis=0))


def test_markers_occluded_for_long_bursts_in_motion():
    """Markers hidden (NaN) for 62 samples every other 0.25 s while the rig swings: every F/T sample still gets
    an estimate and, inside the hidden windows, per-axis RMSE within 2× the measured (2026-12-18: 9.1, 8.8,
    10.9 mN; target 20) and max |e| within 2× the measured (35, 25, 32 mN). Holding the estimate of the start of
    each window would be 0.36-1.2 N RMSE."""
    rec = _recording(1.0, True)
    period = round(0.25e9)
    events = [(d, k, (a[0], np.full_like(a[1], np.nan)) if k == "markers" and (a[0] - T0) // period % 2 else a)
              for d, k, a in rec.events]
    p = rig_params()
    out = feed_events(Estimator(RigParams.from_params(p), p), events)
    ks, e, _ = _errors(rec, out)
    hidden = (ks - T0) // period % 2 == 1
    rmse, emax = np.sqrt((e[hidden] ** 2).mean(axis=0)), np.abs(e[hidden]).max(axis=0)
    held = _hold_last_rmse(rec, ks, hidden)
    print(f"occluded: rmse {rmse * 1e3} mN, max {emax * 1e3} mN in {hidden.sum()} hidden samples; "
          f"holding the last estimate: {held * 1e3} mN")
    assert _covered(rec, out) and hidden.sum() > 1000
    assert np.all(rmse <= _bound((9.1, 8.8, 10.9), 20.0)), rmse
    assert np.all(emax <= _bound((35.4, 24.8, 32.5), 500.0)), emax
    assert np.all(held > 10 * rmse)                      # the windows are long enough to tell holding apart


def test_tracking_loss_in_motion_predicts_through_it():
    """Every mocap input (pose, twist, markers) lost for 40 ms (< max_input_age 50 ms) every 0.5 s after 0.5 s,
    while the rig swings: every F/T sample in the gaps gets an estimate, and in the gaps per-axis RMSE within
    2× the measured (2026-12-18: 11.8, 3.4, 16.5 mN; target 20) and max |e| within 2× (25.8, 17.0, 38.4 mN).
    Holding the estimate of the start of each gap would be larger than that max on x, y or z."""
    rec = _recording(1.0, True)
    half, gap = round(0.5e9), round(0.04e9)

    def lost(stamp: int) -> bool:
        return stamp - T0 > half and (stamp - T0) % half > half - gap

    events = [ev for ev in rec.events if ev[1] == "wrench" or not lost(ev[2][0])]
    p = rig_params()
    out = feed_events(Estimator(RigParams.from_params(p), p), events)
    in_gap = np.array([lost(k) for k in sorted(rec.truth)])
    ks, e, _ = _errors(rec, out)
    g = np.array([lost(k) for k in ks])
    rmse, emax = np.sqrt((e[g] ** 2).mean(axis=0)), np.abs(e[g]).max(axis=0)
    held = _hold_last_rmse(rec, ks, g)
    print(f"tracking loss: {g.sum()}/{in_gap.sum()} F/T samples in the gaps estimated, rmse {rmse * 1e3} mN, "
          f"max {emax * 1e3} mN; holding: {held * 1e3} mN rmse")
    assert in_gap.sum() >= 150 and g.sum() == in_gap.sum()
    assert np.all(rmse <= _bound((11.8, 3.4, 16.5), 20.0)), rmse
    assert np.all(emax <= _bound((25.8, 17.0, 38.4), 500.0)), emax
    assert np.any(held > _bound((25.8, 17.0, 38.4), 500.0)), held


def test_fixed_lag_estimate_is_independent_of_arrival_jitter():
    """With estimator.mocap_lag above the delays, mocap arriving 0-3 ms later changes no estimate at all."""
    rec = _recording(1.0, True)
    rng = np.random.default_rng(5)
    jittered = sorted(((d + (int(rng.uniform(0, 3e6)) if k != "wrench" else 0), k, a) for d, k, a in rec.events),
                      key=lambda e: e[0])
    p = rig_params(**{"estimator.mocap_lag": 0.015})
    outs = []
    for events in (rec.events, jittered):
        est = Estimator(RigParams.from_params(p), p)
        call = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers, "wrench": est.on_wrench}
        outs.append({r.stamp_ns: r.lam for _, k, a in events if isinstance(r := call[k](*a), Estimate)})
    assert set(outs[0]) == set(outs[1])
    assert max(np.abs(outs[0][k] - outs[1][k]).max() for k in outs[0]) == 0.0
