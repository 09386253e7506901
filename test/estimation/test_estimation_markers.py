"""Marker inference (baselines/fit/markers.py): Gauss-Newton fit of (a, b) to the markers, eqs. 3-5, 8."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from flexmanip_estimator.baselines.fit.markers import MarkerFitter
from flexmanip_estimator.model.link import LinkModel
from flexmanip_estimator.rig import RigParams


def _fitter(mode="clamped_free", **kw):
    rig = RigParams.from_params({"link.mode_shape": mode})
    link = LinkModel(rig)
    return rig, link, MarkerFitter(link, rig.marker_arclengths, rig.link_root, **kw)


def _world_markers(link, co, ab, R, p):
    return link.marker_positions(co, ab) @ R.T + p


@pytest.mark.parametrize("mode", ["clamped_free", "cubic"])
def test_forward_kinematics_inverted_exactly(mode):
    _rig, link, fitter = _fitter(mode)
    rng = np.random.default_rng(1)
    for _ in range(200):
        q = rng.uniform(0.0, 0.12)
        alpha = rng.uniform(-math.pi, math.pi)
        ab = np.array([q * math.cos(alpha), q * math.sin(alpha)])
        R = Rotation.random(random_state=rng).as_matrix()
        p = rng.uniform(-2, 2, 3)
        fit = fitter.fit_world(_world_markers(link, fitter.co, ab, R, p), p, R)
        assert fit.ok
        np.testing.assert_allclose(fit.ab, ab, atol=1e-9, rtol=0)
        assert abs(fit.q - q) < 1e-9
        if q > 1e-3:
            assert abs(math.remainder(fit.alpha - alpha, 2 * math.pi)) < 1e-9 / q
        assert fit.residual.max() < 1e-9
        assert fit.used.all()


def test_noise_matches_propagated_covariance():
    """σ = 0.2 mm isotropic marker noise: sample covariance of (a, b), q, α vs σ² (JᵀJ)⁻¹."""
    _rig, link, fitter = _fitter()
    sigma = 0.2e-3
    q0, a0 = 0.05, 0.7
    ab = np.array([q0 * math.cos(a0), q0 * math.sin(a0)])
    R = Rotation.from_euler("xyz", [0.2, -0.3, 1.0]).as_matrix()
    p = np.array([0.1, -0.2, 0.5])
    clean = _world_markers(link, fitter.co, ab, R, p)
    rng = np.random.default_rng(2)
    n = 3000
    est = np.empty((n, 2))
    for i in range(n):
        est[i] = fitter.fit_world(clean + rng.normal(0, sigma, clean.shape), p, R).ab
    cov_expected = fitter.covariance(ab, sigma)
    cov = np.cov(est.T)
    # covariance estimate from n samples: relative standard error ~ sqrt(2/n) ~ 2.6 %
    np.testing.assert_allclose(np.sqrt(np.diag(cov)), np.sqrt(np.diag(cov_expected)), rtol=0.08)
    assert abs(np.mean(est[:, 0]) - ab[0]) < 4 * math.sqrt(cov_expected[0, 0] / n)
    # q, α through the gradients of hypot / atan2
    gq = np.array([math.cos(a0), math.sin(a0)])
    ga = np.array([-math.sin(a0), math.cos(a0)]) / q0
    q = np.hypot(est[:, 0], est[:, 1])
    al = np.arctan2(est[:, 1], est[:, 0])
    sq, sa = math.sqrt(gq @ cov_expected @ gq), math.sqrt(ga @ cov_expected @ ga)
    assert abs(np.std(q) / sq - 1) < 0.08
    assert abs(np.std(al) / sa - 1) < 0.08
    # the numbers reported: σ_q ≈ 0.185 mm, σ_α ≈ 3.8 mrad (≈ σ_lateral / q) at q = 50 mm
    print(f"sigma_q {sq * 1e3:.4f} mm (measured {np.std(q) * 1e3:.4f}), "
          f"sigma_alpha {sa * 1e3:.3f} mrad (measured {np.std(al) * 1e3:.3f})")
    assert 0.1e-3 < sq < 0.2e-3
    assert 3e-3 < sa < 4.5e-3


def test_mid_marker_missing_tip_alone():
    _rig, link, fitter = _fitter()
    ab = np.array([0.03, -0.02])
    R, p = np.eye(3), np.zeros(3)
    P = _world_markers(link, fitter.co, ab, R, p)
    P[1] = np.nan
    fit = fitter.fit_world(P, p, R)
    assert fit.ok
    np.testing.assert_allclose(fit.ab, ab, atol=1e-9)
    assert fit.used.tolist() == [True, False]
    assert fit.residual[1] == 0.0


def test_q_zero_alpha_held_not_nan():
    _rig, link, fitter = _fitter(q_eps=1e-3)
    R, p = np.eye(3), np.zeros(3)
    f1 = fitter.fit_world(_world_markers(link, fitter.co, np.array([0.0, 0.02]), R, p), p, R)
    assert f1.alpha_defined and f1.alpha == pytest.approx(math.pi / 2)
    f0 = fitter.fit_world(_world_markers(link, fitter.co, np.zeros(2), R, p), p, R)
    assert np.isfinite(f0.ab).all() and f0.q < 1e-12
    assert not f0.alpha_defined
    assert f0.alpha == pytest.approx(math.pi / 2)


def test_out_of_reach_and_bad_fit_rejected():
    rig, _link, fitter = _fitter(residual_max=5e-3)
    root = rig.link_root
    P = np.array([root + np.array([0, 0, rig.link_length + 0.02]), root + np.array([0, 0, rig.link_length / 2])])
    fit = fitter.fit_body(P)
    assert not fit.ok and fit.reason == "out_of_reach"
    # reachable but far off the first mode (a kink): residual above the threshold
    P = np.array([root + np.array([0.0, 0.0, rig.link_length - 0.01]), root + np.array([0.12, 0.0, 0.0])])
    fit = fitter.fit_body(P)
    assert not fit.ok and fit.reason == "out_of_reach" and "residual" in fit.detail
    nan = np.full((2, 3), np.nan)
    assert fitter.fit_body(nan).reason == "no_markers"


def test_tensioned_shape_fit():
    _rig, link, fitter = _fitter("tensioned")
    ab = np.array([0.04, 0.01])
    fit = fitter.fit_body(link.marker_positions(fitter.co, ab))
    np.testing.assert_allclose(fit.ab, ab, atol=1e-9)
