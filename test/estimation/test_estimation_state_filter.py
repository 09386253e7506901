"""The constrained-state filter (estimation/state_filter.py, fusion.py; issue 12).

Physics and numerics: measurement Jacobians and the velocity constraint against finite differences;
on the model's own motion with white sensor noise the estimate converges to the truth, with and
without markers; a long static recording at 3x noise has no noise-induced bias; poisoned, occluded
and missing markers never stop it.
"""

from __future__ import annotations

import functools

import numpy as np
import pytest
from helpers.synthetic_rig import T0, feed, record, rig_params

from flexmanip_estimator.estimation.estimator import Estimate, Estimator, Rejection
from flexmanip_estimator.estimation.state_filter import NX, ConstrainedStateFilter, State, so3_exp, so3_log
from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.rig import RigParams

MS = 1_000_000
G = 9.81


def _filter(shape="tensioned", axial="exact"):
    rig = RigParams.from_params(rig_params(**{"link.mode_shape": shape, "link.axial_shortening": axial}))
    f = ConstrainedStateFilter(ContactModel(rig))
    f.pc_free = True
    return rig, f


def _state(rig):
    R = so3_exp(np.array([0.2, -0.15, 0.4]))
    return State(R, np.array([0.03, -0.02]), np.array([0.4, -0.3, 0.2]), np.array([0.05, 0.02]),
                 np.array(rig.contact_point, dtype=float))


@pytest.mark.parametrize("shape,axial", [("tensioned", "exact"), ("clamped_free", "second_order")])
def test_measurement_jacobians_match_finite_differences(shape, axial):
    rig, f = _filter(shape, axial)
    s = _state(rig)
    T = 13.0
    _, Hp = f.pose_model(s, T)
    hm, Hm = f.marker_model(s, T)
    eps = 1e-7
    for k in range(NX):
        dx = np.zeros(NX)
        dx[k] = eps
        sp, sm = f.retract(s, dx, T), f.retract(s, -dx, T)
        pp, pm = f.pose_model(sp, T)[0], f.pose_model(sm, T)[0]
        np.testing.assert_allclose((pp - pm) / (2 * eps), Hp[:3, k], atol=1e-6)
        rot = (so3_log(s.R.T @ sp.R) - so3_log(s.R.T @ sm.R)) / (2 * eps)
        np.testing.assert_allclose(rot, Hp[3:, k], atol=1e-6)
        mp, mm = f.marker_model(sp, T)[0], f.marker_model(sm, T)[0]
        np.testing.assert_allclose((mp - mm) / (2 * eps), Hm[:, :, k], atol=1e-6)
    # the tip marker (s = L) sits at P_C whatever the pose and shape: the pinned tip
    np.testing.assert_allclose(hm[0], s.pc, atol=1e-12)


def test_velocity_constraint_is_the_derivative_of_the_pinned_pose():
    """V_o = R_e × ω − H (ȧ, ḃ) is Rᵀ d/dt R_o along the motion, R_o = P_C − R R_e (eq. 11 held at zero)."""
    rig, f = _filter()
    s = _state(rig)
    T = 13.0
    h = 1e-6
    mu = np.zeros(8)
    sp, sm = f.step_mean(s, mu, h), f.step_mean(s, mu, -h)
    Ro = [f.pose_model(x, T)[0] for x in (sp, sm)]
    np.testing.assert_allclose(s.R.T @ (Ro[0] - Ro[1]) / (2 * h), f.velocity(s, T), atol=1e-7)


def test_so3_exp_log_roundtrip():
    rng = np.random.default_rng(3)
    vs = [v / np.linalg.norm(v) * u for v, u in zip(rng.normal(0, 1.0, (20, 3)), rng.uniform(0, 3.1, 20), strict=True)]
    for v in [*vs, np.zeros(3), np.array([1e-9, 0, 0]), np.array([0, 3.1, 0])]:
        R = so3_exp(v)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
        np.testing.assert_allclose(so3_log(R), v, atol=1e-8)


@functools.cache
def _recording(noise: float, markers: bool, seed: int = 1):
    return record(rig_params(), seconds=2.5, pose_sigma=2e-4 * noise, rot_sigma=np.radians(0.1) * noise,
                  marker_sigma=2e-4 * noise, ft_sigma=0.02 * noise, markers=markers, seed=seed, mocap_hz=250.0,
                  dt=5e-4)


def _score(rec, params=None):
    p = rig_params(**(params or {}))
    est = Estimator(RigParams.from_params(p), p)
    out = feed(est, rec)
    ks = sorted(out)
    e = np.array([out[k] - rec.truth[k] for k in ks])
    return est, out, e


@pytest.mark.parametrize("noise,markers,bound", [(1.0, True, 0.02), (1.0, False, 0.02), (3.0, True, 0.05)])
def test_converges_to_the_models_own_motion(noise, markers, bound):
    """Model-generated motion, white noise at the paper rig's levels (×3): per-axis RMSE within the issue's
    targets from the first estimate on, coverage ≥ 0.99, no start-up transient above 0.5 N."""
    rec = _recording(noise, markers)
    est, out, e = _score(rec)
    rmse = np.sqrt((e**2).mean(axis=0))
    print(f"noise x{noise} markers={markers}: rmse {rmse * 1e3} mN, max {np.abs(e).max(axis=0) * 1e3} mN, "
          f"first {e[0] * 1e3} mN, {len(out)}/{len(rec.truth)} estimates, {est.health()['filter.mocap_lag_s']} s lag")
    assert len(out) >= 0.99 * len(rec.truth)
    assert np.all(rmse <= bound)
    assert np.abs(e).max() <= (0.5 if noise <= 1 else 1.0)
    assert np.abs(e.mean(axis=0)).max() <= (0.008 if noise <= 1 else 0.02)


def test_lateral_estimate_does_not_lag():
    """Cross-correlation of estimate and truth (lateral, 1 ms steps) peaks at 0 lag (issue: ≤ 3 ms)."""
    rec = _recording(1.0, True)
    _, out, _ = _score(rec)
    ks = sorted(out)
    est = np.array([out[k] for k in ks])
    tru = np.array([rec.truth[k] for k in ks])
    for ax in (0, 1):
        a, b = est[:, ax] - est[:, ax].mean(), tru[:, ax] - tru[:, ax].mean()
        lags = range(-10, 11)
        c = [float(np.dot(a[max(0, L):len(a) + min(0, L)], b[max(0, -L):len(b) - max(0, L)])) for L in lags]
        assert abs(list(lags)[int(np.argmax(c))]) <= 1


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
    """Issue 12 item 4: at rest, 3× the paper rig's noise, |mean λ − truth| ≤ 2 mN per axis."""
    rig, p, ev = _rest_stream(20.0)
    est = Estimator(rig, p)
    call = {"pose": est.on_pose, "markers": est.on_markers, "wrench": est.on_wrench}
    lam = np.array([r.lam for _, k, a in ev if isinstance(r := call[k](*a), Estimate)])
    truth = np.array([0.0, 0.0, -(rig.body_mass + rig.link_mass) * G])
    bias = lam.mean(axis=0) - truth
    print(f"static bias {bias * 1e3} mN over {len(lam)} estimates, rmse {np.sqrt(((lam - truth) ** 2).mean(0)) * 1e3}")
    assert len(lam) > 0.99 * 20000
    assert np.all(np.abs(bias) <= 0.002)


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


def test_markers_occluded_for_long_bursts_and_absent():
    """Markers are extra evidence: occluded for 60 samples at a time, or never sent, the estimate goes on."""
    rig, p, ev = _rest_stream(2.0, noise=1.0)
    occl = []
    for d, k, a in ev:
        hidden = k == "markers" and (a[0] - T0) // round(0.25e9) % 2 == 1
        occl.append((d, k, (a[0], np.full_like(a[1], np.nan)) if hidden else a))
    for stream in (occl, [e for e in ev if e[1] != "markers"]):
        est = Estimator(rig, p)
        call = {"pose": est.on_pose, "markers": est.on_markers, "wrench": est.on_wrench}
        res = [call[k](*a) for _, k, a in stream]
        # past the start-up (no twist here: ~10 mocap periods of warm-up), every F/T sample gets an estimate
        wr = [r for (_, k, a), r in zip(stream, res, strict=True) if k == "wrench" and a[0] > T0 + 100 * MS]
        lam = np.array([r.lam for r in wr if isinstance(r, Estimate)])
        assert len(lam) == len(wr)
        assert np.abs(lam.mean(axis=0) - [0, 0, -(rig.body_mass + rig.link_mass) * G]).max() < 0.01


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
