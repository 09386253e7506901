"""Estimator.reconfigure: limits and thresholds apply in place (filters, buffers, tare kept); filters need a rebuild."""

from __future__ import annotations

import numpy as np
import pytest
from helpers.rest import FRAME, MS, feed_rest

from flexmanip_estimator.baselines.fit import FitEstimator
from flexmanip_estimator.estimation.estimator import Estimate, Estimator, Rejection
from flexmanip_estimator.params import defaults
from flexmanip_estimator.rig import RigParams


def _running(cls: type = Estimator) -> tuple[Estimator, RigParams, dict]:
    rig = RigParams.default()
    values = defaults()
    est = cls(rig, values)
    assert isinstance(feed_rest(est, rig, 0, 300)[-1], Estimate)
    est.tare(0.5)
    feed_rest(est, rig, 300, 400)
    assert est.wrench_map.tare_state == "running"
    return est, rig, values


@pytest.mark.parametrize("cls", [Estimator, FitEstimator])
def test_limits_apply_in_place_keeping_filters_buffers_and_tare(cls: type) -> None:
    est, rig, values = _running(cls)
    fit = isinstance(est, FitEstimator)
    if fit:
        ab_filter, n_pose = est._ab_filter, est.timeline.pose.n
    else:
        from flexmanip_estimator.estimation.kernel import layout as KL

        kernel, P = est._kernel, est._kernel.covariance()
    ok = est.reconfigure({**values, "estimator.force_max": 50.0, "max_input_age": 0.2, "estimator.q_eps": 2e-3,
                          "estimator.lag_pose": 0.01, "estimator.cond_max": 1e9})
    assert ok
    assert est.wrench_map.tare_state == "running"
    if fit:
        assert est._ab_filter is ab_filter and est.timeline.pose.n == n_pose  # nothing restarted
        assert est.timeline.max_age_ns == 200 * MS and est.timeline.lag_ns[0] == 10 * MS
        assert est.fitter.q_eps == 2e-3
    else:
        assert est._kernel is kernel and est._kernel.has_state  # nothing restarted
        assert np.array_equal(est._kernel.covariance(), P)
        assert kernel.S[KL.S_CI][KL.CI_MAX_AGE] == 200 * MS and est.config.q_eps == 2e-3
    assert est.config.cond_max == 1e9
    # the next sample is estimated at once, and the new limit is in force
    assert isinstance(feed_rest(est, rig, 400, 401)[-1], Estimate)
    r = est.on_wrench(402 * MS, FRAME, np.array([60.0, 0, 0]), np.zeros(3))
    if fit:
        assert isinstance(r, Rejection) and r.reason == "too_large"
    else:  # the F/T fault gate predicts across a channel beyond the (new) range: fx held
        assert isinstance(r, Estimate) and r.ft_held == 0b1
        assert est.health().filter["ft_faults.out_of_range_packets"] == 1
    feed_rest(est, rig, 403, 1000)
    assert est.wrench_map.tare_state == "done"


@pytest.mark.parametrize(("name", "value"), [
    ("estimator.twist_cutoff", 5.0), ("estimator.ab_rate_cutoff", 8.0), ("estimator.ab_rate_model", "cv"),
    ("estimator.ab_noise_ref", 0.0),
])
def test_filter_settings_are_refused_unchanged(name: str, value: object) -> None:
    est, _, values = _running()
    before = est.config
    assert not est.reconfigure({**values, name: value})
    assert est.config is before
