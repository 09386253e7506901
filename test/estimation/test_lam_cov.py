"""λ's covariance (issue 21 part 2; kernel/fusion.py: jac_column, lam_cov, cm_scale): the numerics and the behaviour.

* ∂λ/∂(δθ, δ(a, b), δω, δ(ȧ, ḃ)) and ∂λ/∂τ of the kernel's forward differences against central differences of
  the readable model (``ContactModel.solve``, an independent implementation), in world axes;
* the state part against the filter's own propagation (``filter.propagate_cov``) exactly, and against a
  Monte-Carlo of the nonlinear solve over states drawn from that covariance;
* the wrench part against the F/T map (``WrenchMap.tau``) and the smoother's variances;
* the covariance-matching factor on the state part (``cm_scale``): its formula, that it only ever shrinks σ, that it
  does in the warm-up where the pose innovations show the filter too cautious, and the warm-up coverage of a bundled
  bag that it brought into the target;
* through the Estimator on a noisy recording of the model's own motion: σ grows in the warm-up, in a marker
  occlusion, across a tracking loss and across an F/T fault (paired with the same recording undamaged);
* never NaN: a NaN in the filter's covariance keeps the previous covariance, flagged and counted.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.kernel_state import moving_mean
from helpers.synthetic_rig import T0, record, rig_params
from scipy.spatial.transform import Rotation

from flexmanip_estimator.estimation.config import EstimatorConfig
from flexmanip_estimator.estimation.estimator import Estimate, Estimator
from flexmanip_estimator.estimation.kernel import layout as L
from flexmanip_estimator.estimation.kernel.api import FilterKernel, KernelSettings
from flexmanip_estimator.estimation.kernel.filter import ADAPT_ALPHA, propagate_cov
from flexmanip_estimator.estimation.kernel.fusion import CM_Z, FD_H, cm_scale, jac_column, lam_cov, lam_state_jac
from flexmanip_estimator.estimation.kernel.model import solve, velocity
from flexmanip_estimator.estimation.wrench import WrenchMap
from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.rig import RigParams

TAU = np.array([0.6, -0.4, 9.0, 0.02, -0.03, 0.01])  # N, N m at the body origin, body axes
DT = 0.012  # s from the last correction to the F/T stamp


def _setup(params: dict):
    rig = RigParams.from_params(params)
    model = ContactModel(rig)
    k = FilterKernel(model, rig, KernelSettings.of(EstimatorConfig()))
    X = moving_mean(rig.contact_point)
    T = float(model.link.hanging_tension)
    # the estimate's own solve: λ_b to F_OUT_LAMB (jac_column differences against it)
    V = np.zeros(3)
    assert velocity(k.M, T, X[9], X[10], X[11], X[12], X[13], X[14], X[15], V)[0]
    F = k.F
    st, _, _ = solve(k.M, X[0:9].copy(), V, X[11:14].copy(), X[9:11].copy(), X[14:16].copy(), TAU.copy(), T, True,
                     F[L.F_OUT_LAM:L.F_OUT_LAM + 3], F[L.F_OUT_LAMB:L.F_OUT_LAMB + 3], F[L.F_OUT_MD:L.F_OUT_MD + 8])
    assert st == 0
    return rig, model, k, X, T


def _lam_world(model: ContactModel, T: float, R, ab, w, abd, tau) -> np.ndarray:
    """λ (world) of the readable model at a state (V from the constraint, eq. 11 differentiated)."""
    link = model.link
    co = link.coeffs(T)
    V = np.cross(link.tip_position(co, ab), w) - link.tip_jacobian(co, ab) @ abd
    return np.asarray(model.solve(R, V, w, ab, abd, tau, tension=T).lam, dtype=float)


def _perturbed(X: np.ndarray, dx: np.ndarray):
    """(R, ab, ω, abd) of the mean moved by the error state dx (10): R Exp(δθ), the rest added."""
    R = X[0:9].reshape(3, 3) @ Rotation.from_rotvec(dx[0:3]).as_matrix()
    return R, X[9:11] + dx[3:5], X[11:14] + dx[5:8], X[14:16] + dx[8:10]


@pytest.mark.parametrize("shape,axial", [("tensioned", "exact"), ("clamped_free", "second_order")])
def test_jacobian_matches_central_differences(shape, axial):
    """World ∂λ/∂x (R A, A = lam_state_jac) and ∂λ/∂τ (R F_JAC[:, 10:]) vs central differences of ContactModel."""
    _, model, k, X, T = _setup(rig_params(**{"link.mode_shape": shape, "link.axial_shortening": axial}))
    for c in range(L.JAC_N):
        assert jac_column(k.M, k.S, X, TAU.copy(), T, c)
    A = np.zeros((3, 10))
    lam_state_jac(k.S, A)
    R = X[0:9].reshape(3, 3)
    J = k.F[L.F_JAC:L.F_JAC + 3 * L.JAC_N].reshape(3, L.JAC_N)
    for c in range(L.JAC_N):
        h = 1e-6 if c >= 10 else 10 * FD_H[c]
        if c < 10:
            dx = np.zeros(10)
            dx[c] = h
            fd = (_lam_world(model, T, *_perturbed(X, dx), TAU) - _lam_world(model, T, *_perturbed(X, -dx), TAU))
            got = R @ A[:, c]
        else:
            dt = np.zeros(6)
            dt[c - 10] = h
            st = _perturbed(X, np.zeros(10))
            fd = _lam_world(model, T, *st, TAU + dt) - _lam_world(model, T, *st, TAU - dt)
            got = R @ J[:, c]
        fd /= 2 * h
        scale = max(np.abs(fd).max(), 1e-3)
        np.testing.assert_allclose(got, fd, atol=2e-4 * scale + 1e-7, err_msg=f"column {c}")
    # the δθ columns are not the plain ∂λ_b: the rotation of λ = R λ_b itself is in them (−[λ_b]×)
    assert np.abs(A[:, 0:3] - J[:, 0:3]).max() > 0.1


def _random_spd(rng: np.random.Generator) -> np.ndarray:
    s = np.array([2e-3] * 3 + [3e-4] * 2 + [2e-2] * 3 + [3e-3] * 2 + [1e-4] * 3)
    Q, _ = np.linalg.qr(rng.normal(size=(13, 13)))
    C = Q @ np.diag(rng.uniform(0.3, 1.0, 13)) @ Q.T
    return C * np.outer(s, s)


def test_state_part_is_the_filters_propagation_and_matches_monte_carlo():
    """Σ_λ (wrench part off) = R A (Φ P Φᵀ + Q) Aᵀ Rᵀ with Φ, Q of filter.propagate_cov; and a Monte-Carlo of the
    nonlinear solve over 3000 states drawn from Φ P Φᵀ + Q agrees within its sampling error."""
    _, model, k, X, T = _setup(rig_params())
    rng = np.random.default_rng(7)
    P0 = _random_spd(rng)
    k.P[...] = P0
    k.F[L.F_QSCALE] = 0.3
    k.F[L.F_SM_P00:L.F_SM_P00 + 6] = 0.0  # the smoother's variance: no wrench part
    assert k.F[L.F_CM_R] < 0.0 and cm_scale(k.S) == 1.0  # no pose yet: no covariance matching
    t = T0 + 10**9
    k.I[L.I_T_ANCHOR] = t - round(DT * 1e9)
    k.I[L.I_JAC_N] = 0
    assert lam_cov(k.M, k.S, t, X, TAU.copy(), T)
    got = k.F[L.F_OUT_LCOV:L.F_OUT_LCOV + 9].reshape(3, 3).copy()
    A = np.zeros((3, 10))
    lam_state_jac(k.S, A)
    propagate_cov(k.S, DT, X[11], X[12], X[13])  # the filter's own transition and process noise, in place
    Pt = k.P[:10, :10].copy()
    R = X[0:9].reshape(3, 3)
    np.testing.assert_allclose(got, R @ A @ Pt @ A.T @ R.T, rtol=1e-9, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(got) > 0)
    n = 3000
    dxs = rng.multivariate_normal(np.zeros(10), Pt, size=n)
    lam0 = _lam_world(model, T, *_perturbed(X, np.zeros(10)), TAU)
    lams = np.array([_lam_world(model, T, *_perturbed(X, dx), TAU) for dx in dxs]) - lam0
    mc = np.cov(lams.T)
    sd = np.sqrt(np.diag(got))
    # sampling error of a variance: √(2/n) ≈ 2.6 %; of a correlation ~1/√n
    np.testing.assert_allclose(np.sqrt(np.diag(mc)), sd, rtol=0.08)
    np.testing.assert_allclose(mc / np.outer(sd, sd), got / np.outer(sd, sd), atol=0.08)


def test_wrench_part_is_the_sensor_map_of_the_smoothers_variance():
    """Σ_λ (state part off) = R B diag(p00) Bᵀ Rᵀ, B = ∂λ_b/∂(sensor channels) through WrenchMap.tau (lever arm and
    sensor rotation of the default rig)."""
    params = rig_params(**{"input_ft.pose_in_body": [0.01, -0.02, 0.05, 0.1, 0.2, 0.3, 0.9273618495495704]})
    rig, model, k, X, T = _setup(params)
    k.P[...] = 0.0
    var = np.array([4e-4, 9e-4, 1e-4, 4e-7, 1e-6, 2.5e-7])
    k.F[L.F_SM_P00:L.F_SM_P00 + 6] = var
    t = T0 + 10**9
    k.I[L.I_T_ANCHOR] = t
    k.I[L.I_JAC_N] = 0
    assert lam_cov(k.M, k.S, t, X, TAU.copy(), T)
    got = k.F[L.F_OUT_LCOV:L.F_OUT_LCOV + 9].reshape(3, 3)
    wm = WrenchMap(rig.input_ft_position, rig.input_ft_quat)
    z0 = np.zeros(6)
    st = _perturbed(X, np.zeros(10))
    B = np.zeros((3, 6))
    for c in range(6):
        dz = np.zeros(6)
        dz[c] = 1e-3
        tp, tm = wm.tau((z0 + dz)[:3], (z0 + dz)[3:]), wm.tau((z0 - dz)[:3], (z0 - dz)[3:])
        B[:, c] = (_lam_world(model, T, *st, TAU + tp) - _lam_world(model, T, *st, TAU + tm)) / 2e-3
    np.testing.assert_allclose(got, B @ np.diag(var) @ B.T, rtol=1e-5, atol=1e-12)


def test_cm_scale_is_the_covariance_matching_factor_and_never_inflates():
    """cm_scale = 1 + d c_r / (6 (6 − c_r)), d = C0 − 6 + CM_Z sd_C0 < 0 (else 1), at least 1 − c_r / 6; and it
    scales the state part of λ's covariance, not the wrench part."""
    _, _, k, X, T = _setup(rig_params())
    F = k.F

    def put(c0: float, cr: float, v: float) -> None:
        F[L.F_C0:L.F_C0 + 6] = c0 / 6.0  # the whiteness test's per-component averages; C0 is their sum
        F[L.F_CM_R], F[L.F_CM_V] = cr, v

    def at(c0: float, cr: float, v: float) -> float:
        put(c0, cr, v)
        return cm_scale(k.S)

    sd = np.sqrt(12.0 * ADAPT_ALPHA / (2.0 - ADAPT_ALPHA))
    assert at(4.0, 3.0, 12.0) == pytest.approx(1.0 + (4.0 - 6.0 + CM_Z * sd) * 3.0 / 18.0, rel=1e-12)
    assert at(6.0, 3.0, 12.0) == 1.0  # consistent
    assert at(6.0 - 0.5 * CM_Z * sd, 5.0, 12.0) == 1.0  # below 6 by less than its noise
    assert at(9.0, 3.0, 12.0) == 1.0  # too confident: never inflated here (the process noise adapts)
    assert at(1.0, 0.0, 12.0) == 1.0  # noise-free: the state carries the innovations, nothing to learn
    assert at(0.0, 5.0, 0.0) == pytest.approx(1.0 / 6.0)  # κ ≥ 0: the floor
    assert at(6.0, -1.0, 12.0) == 1.0  # no pose yet
    # the state part only: the wrench part is as without
    t = T0 + 10**9
    k.I[L.I_T_ANCHOR] = t - round(DT * 1e9)
    k.I[L.I_JAC_N] = 0
    k.P[...] = _random_spd(np.random.default_rng(3))
    parts = []
    for c0 in (6.0, 4.0):
        put(c0, 3.0, 12.0)
        assert lam_cov(k.M, k.S, t, X, TAU.copy(), T)
        parts.append((F[L.F_LCOV_X:L.F_LCOV_X + 9].copy(), F[L.F_LCOV_Z:L.F_LCOV_Z + 9].copy()))
    s = at(4.0, 3.0, 12.0)
    assert s < 0.8
    np.testing.assert_allclose(parts[1][0], s * parts[0][0], rtol=1e-12)
    np.testing.assert_array_equal(parts[1][1], parts[0][1])


# ---------------------------------------------------------------- through the Estimator
SECONDS = 2.6
WIN = (1.6, 1.8)  # s: the damaged window (after the warm-up, the smoother and the lag settled)


@pytest.fixture(scope="module")
def rec():
    """2.6 s of the model's own noisy motion (the helper's rig: F/T at the body origin), once for the module."""
    return record(rig_params(), seconds=SECONDS, seed=5, force=0.8)


@pytest.fixture(scope="module")
def rec_markers():
    """As ``rec``, the pose 1 mm / 0.3° noisy and the markers 0.1 mm (a rigid body's pose fit noisier than one
    marker): the markers then carry most of what is known of the link's shape, as on the bundled bags."""
    return record(rig_params(), seconds=SECONDS, seed=5, force=0.8, pose_sigma=1e-3, rot_sigma=np.radians(0.3),
                  marker_sigma=1e-4)


def _run(events, *, matching: bool = True) -> dict[int, Estimate]:
    """Estimates by stamp; ``matching=False``: cm_scale held at 1 (C0's measured variance set to 1e30 before every
    F/T sample: C0's confidence limit then never below 6)."""
    est = Estimator(RigParams.from_params(rig_params()), rig_params())
    call = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers, "wrench": est.on_wrench}
    out = {}
    for _, kind, args in events:
        if not matching and kind == "wrench":
            est._kernel.F[L.F_CM_V] = 1e30
        r = call[kind](*args)
        if isinstance(r, Estimate):
            assert np.isfinite(r.lam_cov).all() and r.lam_cov_fresh
            out[r.stamp_ns] = r
    return out


def _in(t_ns: int, lo: float, hi: float) -> bool:
    return T0 + lo * 1e9 <= t_ns < T0 + hi * 1e9


def _sigma(e: Estimate) -> np.ndarray:
    return np.sqrt(np.diag(e.lam_cov))


@pytest.fixture(scope="module")
def clean(rec):
    return _run(rec.events)


def _paired_ratio(clean: dict, damaged: dict, lo: float, hi: float) -> np.ndarray:
    """Median over the estimates stamped in [lo, hi) s of σ(damaged) / σ(clean), per axis (same stamps)."""
    common = [t for t in damaged if t in clean and _in(t, lo, hi)]
    assert len(common) >= 5, len(common)
    return np.median([_sigma(damaged[t]) / _sigma(clean[t]) for t in common], axis=0)


def test_sigma_is_calibrated_and_shrinks_after_the_warm_up(rec, clean):
    """On the model's own motion (no model error) ±2σ covers at least 90 % of the errors per axis after the warm-up,
    σ is not inflated, and
    the first 0.1 s of estimates (the warm-up just passed) have a lateral σ at least twice the settled one (the
    axial one, which the F/T noise dominates, larger too)."""
    stamps = sorted(clean)
    first = [clean[t] for t in stamps[:100]]
    late = [(t, clean[t]) for t in stamps if _in(t, 1.2, SECONDS)]
    s_first = np.median([_sigma(e) for e in first], axis=0)
    s_late = np.median([_sigma(e) for _, e in late], axis=0)
    print("\nσ first 100 / settled (mN):", np.round(1e3 * s_first, 2), np.round(1e3 * s_late, 2))
    assert np.all(s_first[:2] > 2.0 * s_late[:2]) and s_first[2] > s_late[2]
    e = np.array([e.lam - rec.truth[t] for t, e in late])
    s = np.array([_sigma(e) for _, e in late])
    cover = np.mean(np.abs(e) <= 2 * s, axis=0)
    rmse = np.sqrt(np.mean(e * e, axis=0))
    print("coverage of ±2σ after 1.2 s:", np.round(cover, 3), "median σ / RMSE:", np.round(s_late / rmse, 2))
    # measured 2026-12-18: coverage 0.986 / 0.993 / 0.991, median σ / RMSE 1.15 / 1.26 / 1.47 (0.983 / 0.991 / 0.990,
    # 1.13 / 1.25 / 1.47 with the covariance matching, cm_scale) (the filter's
    # white-acceleration process noise is a little conservative on the model's own motion); bounds: the target's
    # floor, and σ / RMSE under 2.5 (about 2x the measured)
    assert np.all((cover >= 0.90) & (cover < 1.0)), cover
    assert np.all(s_late < 2.5 * rmse), s_late / rmse


def test_covariance_matching_shrinks_sigma_in_the_warm_up_only_and_never_grows_it(rec, clean):
    """Paired with cm_scale held at 1: σ is never larger; in the warm-up (0.25-1 s: the pose innovations' NIS
    average ~5.2 against 6, the noise's share c_r 3.7-4.5 of 6) the lateral σ is smaller, by 3 % or more in the
    median; settled (after 1.5 s, c_r ~5.3) it is within 1 % in the median.

    Measured 2026-12-18 (median σ ratio x / y / z): 0-0.25 s 0.958 / 0.958 / 0.998, 0.25-0.5 s 0.925 / 0.925 / 0.980,
    0.5-1 s 0.928 / 0.928 / 0.974, 0.25-1 s 0.927 / 0.927 / 0.977, after 1.5 s 1.000 (this recording is the model's
    own motion: its filter is nearly consistent, so the factor is small; on the family's development half the
    factor, on the variance, has a median of 0.65-1.00 per recording in the warm-up window, 1.00 elsewhere)."""
    off = _run(rec.events, matching=False)
    common = sorted(t for t in clean if t in off)
    ratio = np.array([_sigma(clean[t]) / _sigma(off[t]) for t in common])
    assert np.all(ratio <= 1.0 + 1e-12), ratio.max()
    warm = np.array([_in(t, 0.25, 1.0) for t in common])
    late = np.array([_in(t, 1.5, SECONDS) for t in common])
    print("\nσ / σ without matching, warm-up 0.25-1 s:", np.round(np.median(ratio[warm], axis=0), 3),
          "after 1.5 s:", np.round(np.median(ratio[late], axis=0), 3))
    assert np.all(np.median(ratio[warm], axis=0)[:2] < 0.97)
    assert np.all(np.median(ratio[late], axis=0) > 0.99)


def test_warm_up_sigma_of_a_bundled_bag_is_not_over_inflated():
    """bags/vigorous through the calibration scorer (``validation.calibration``): ±2σ coverage in the warm-up window
    (the first second of estimates) ≤ 0.99 on every axis, and overall within the target [0.90, 0.99].

    Measured 2026-12-18: warm-up coverage x / y / z 0.998 / 1.000 / 0.979 without the covariance matching (c9cbcb5:
    σ about twice the error laterally while the filter's process noise is still at its prior), 0.940 / 0.985 / 0.979
    with it; overall 0.944 / 0.960 / 0.965."""
    from flexmanip_estimator.validation.calibration import COVER_HI, COVER_LO, recordings, score_recording

    rec = score_recording(recordings(["bundled"], "", ["vigorous"])[0])
    for ax, a in rec["axes"].items():
        print(f"\n{ax}: coverage {a['coverage']:.3f}, warm-up {a['windows']['warmup']:.3f} "
              f"({a['window_n']['warmup']} estimates)")
        assert a["window_n"]["warmup"] >= 100
        assert a["windows"]["warmup"] <= COVER_HI, ax
        assert COVER_LO <= a["coverage"] <= COVER_HI, ax


def test_sigma_grows_in_a_marker_occlusion(rec_markers):
    """Every marker occluded for 0.2 s: σ at the occlusion's end is larger than the undamaged run's (paired): by
    1.3 x or more laterally, where the markers see the link's shape."""
    clean = _run(rec_markers.events)
    ev = []
    for d, kind, args in rec_markers.events:
        occluded = kind == "markers" and _in(args[0], *WIN)
        ev.append((d, kind, (args[0], np.full_like(args[1], np.nan)) if occluded else args))
    ratio = _paired_ratio(clean, _run(ev), WIN[1] - 0.05, WIN[1])
    print("\nσ occluded / clean:", np.round(ratio, 2))
    assert np.all(ratio[:2] > 1.3) and ratio[2] > 0.99


def test_sigma_grows_across_a_tracking_loss(rec, clean):
    """No pose, twist nor markers for 40 ms (shorter than max_input_age, 50 ms: estimates go on, predicted): σ at its
    end is at least twice the undamaged run's on some axis, and larger on every one."""
    lo, hi = WIN[0], WIN[0] + 0.04
    ev = [(d, kind, args) for d, kind, args in rec.events if kind == "wrench" or not _in(args[0], lo, hi)]
    ratio = _paired_ratio(clean, _run(ev), hi - 0.01, hi)
    print("\nσ tracking loss / clean:", np.round(ratio, 2))
    assert ratio.max() > 2.0 and np.all(ratio > 1.05)


def test_sigma_grows_across_an_ft_fault(rec, clean):
    """Dropped (all-zero) F/T packets are predicted across (Estimate.ft_held) for ft_gate_burst (3 ms; longer, no
    estimate): the held channels' variance grows by what the gate lets through, (rate · held time)² / 3, so σ grows
    on every axis, most on the axial one (the wrench dominates it)."""
    lo, hi = WIN[0], WIN[0] + 0.015
    ev = []
    for d, kind, args in rec.events:
        dropped = kind == "wrench" and _in(args[0], lo, hi)
        ev.append((d, kind, (args[0], args[1], np.zeros(3), np.zeros(3)) if dropped else args))
    dam = _run(ev)
    held = [t for t, e in dam.items() if e.ft_held]
    assert len(held) >= 3, len(held)
    ratio = _sigma(dam[held[-1]]) / _sigma(clean[held[-1]])
    print("\nσ across the F/T fault / clean:", np.round(ratio, 2))
    assert ratio[2] > 2.0 and np.all(ratio > 1.05)


@pytest.mark.xfail(strict=True, reason="known, not fixed (2026-12-18): the process-noise scale stays at its cap after "
                   "a biased phase on a noise-free rig (the whiteness test has no innovations to learn from)")
def test_sigma_at_rest_comes_back_after_a_biased_phase_and_a_tare():
    """The live test rig (noise-free, hanging at rest, helpers/rest.py): 0.5 s with an F/T bias (0.8, −0.5, 2.0 N,
    0.01, 0.02, −0.03 N m, as test_node_live's tare test), a tare, then 10 s at rest: lateral σ back under 0.1 N.

    Measured 2026-12-18 (in process): this sequence, σ x / y 335 / 335 mN 10 s after the tare; with 3 s of rest and
    1 s of bias, 3.6 / 3.6 mN at rest before, 304 mN in the biased phase, then 356 mN for as long as the rest lasted
    (20 s tried); the live node showed ~1.3 N for > 15 s after its
    tracking-loss and tare tests (test_node_live.test_estimate_sigma_only_while_subscribed). The cause is in the
    filter, not in λ's covariance: the bias drives the process-noise scale F_QSCALE to its cap 1e4 (the model's
    accelerations are wrong while it lasts), and at noise-free rest the innovations are exactly zero (their NIS
    average 1e-19), so the whiteness statistic that would bring the scale down has nothing to measure; the velocities'
    covariance stays at the cap's (σ_ω 1.6 rad/s, σ_(ȧ, ḃ) 0.35 m/s), and σ with it: 205 mN of the 356 is the
    posterior, the rest the prediction to the F/T stamp. The covariance matching of λ's state part (cm_scale) sees the
    filter 1e19x too cautious but can take only the noise's share of the posterior off (the update's gain is near 1
    here: s_cm = 0.84). A fix belongs to the process-noise adaptation (the mean's path)."""
    from helpers.rest import feed_rest

    rig = RigParams.from_params({})
    est = Estimator(rig, {"max_input_age": 0.05, "tare.window": 0.3})
    bias = np.array([0.8, -0.5, 2.0, 0.01, 0.02, -0.03])
    feed_rest(est, rig, 0, 1000)
    feed_rest(est, rig, 1000, 1500, bias=bias)
    est.tare(0.3)
    res = feed_rest(est, rig, 1500, 11500, bias=bias)
    last = [r for r in res[-100:] if isinstance(r, Estimate)]
    assert last
    s = np.median([_sigma(e) for e in last], axis=0)
    print("\nσ at rest 10 s after the tare (mN):", np.round(1e3 * s, 1))
    assert np.all(s[:2] < 0.1), s


def test_a_bad_covariance_never_reaches_the_estimate(rec):
    """A NaN in λ's Jacobian (what a solve gone non-finite would leave): the estimate keeps the previous (finite)
    covariance, flagged (lam_cov_fresh) and counted (filter.lam_cov_not_finite); λ itself is untouched."""
    est = Estimator(RigParams.from_params(rig_params()), rig_params())
    call = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers, "wrench": est.on_wrench}
    last = None
    for _, kind, args in rec.events:
        if kind == "wrench" and last is not None and _in(args[0], 1.0, SECONDS):
            est._kernel.F[L.F_JAC:L.F_JAC + 3 * L.JAC_N] = np.nan
            r = call[kind](*args)
            assert isinstance(r, Estimate)
            assert not r.lam_cov_fresh and np.isfinite(r.lam_cov).all()
            np.testing.assert_array_equal(r.lam_cov, last.lam_cov)
            assert est.health().filter["lam_cov_not_finite"] >= 1
            return
        r = call[kind](*args)
        if isinstance(r, Estimate):
            last = r
    pytest.fail("no estimate after 1 s")
