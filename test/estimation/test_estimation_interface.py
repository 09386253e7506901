"""The estimator's contract (estimation/interface.py): typed reasons that print as before, Health as a mapping."""

from __future__ import annotations

import json

import numpy as np
import pytest

from flexmanip_estimator.baselines.naive import NaiveEstimator
from flexmanip_estimator.estimation.estimator import REASONS, Estimator
from flexmanip_estimator.estimation.interface import (
    ContactEstimator,
    Health,
    Input,
    InputHealth,
    Reason,
    Rejection,
)
from flexmanip_estimator.rig import RigParams


def test_reasons_are_the_strings_they_were() -> None:
    assert [str(r) for r in REASONS] == [
        "no_pose", "stale_pose", "no_twist", "stale_twist", "no_markers", "stale_markers", "too_old",
        "bad_frame", "non_finite", "bad_quaternion", "bad_markers", "out_of_order", "duplicate", "out_of_reach",
        "ill_conditioned", "future_stamp", "too_large", "awaiting_contact_point", "time_reset", "warming_up",
        "internal_error", "ft_fault"]
    assert f"{Reason.STALE_POSE}" == "stale_pose" and json.dumps({Reason.NO_POSE: 1}) == '{"no_pose": 1}'
    assert Rejection(1, "duplicate").reason is Reason.DUPLICATE
    with pytest.raises(ValueError):
        Rejection(1, "no_such_reason")
    assert Reason.STALE_TWIST.missing is Input.TWIST and Reason.TOO_OLD.missing is None


def test_both_estimators_implement_the_protocol_and_name_the_input() -> None:
    rig = RigParams.default()
    ests: list[ContactEstimator] = [Estimator(rig, {}), NaiveEstimator(rig, {})]
    for est in ests:
        r = est.on_pose(1, np.zeros(3), np.array([0.0, 0.0, 0.0, 1.0]), "not_world")
        assert isinstance(r, Rejection) and r.reason is Reason.BAD_FRAME and r.input is Input.POSE
        w = est.on_wrench(2, "handle_ft", np.zeros(3), np.zeros(3))
        assert isinstance(w, Rejection) and w.reason is Reason.NO_POSE and w.input is Input.WRENCH
        assert est.tare_bias.shape == (6,)
        assert isinstance(est.health(), Health)


def test_health_reads_as_the_flat_mapping() -> None:
    h = Health(inputs={Input.POSE: InputHealth(7, 0.0, 240.0)}, tare_state="done")
    assert h["pose.last_stamp_ns"] == 7 and h["tare.state"] == "done" and "pose.rate_hz" in set(h)
    assert dict(h) == h.flat()
