"""The model floor against the MuJoCo rig (issue 21): the contact model fed the simulator's true states.

A short version of ``make validate-floor`` (:mod:`flexmanip_estimator.validation.floor`: 40 segments, half
step, 2.5 s, and the reference's own discretisation error): 28 segments at the automatic step over 1 s.
Measured 2026-12-18 by the full run on a 76 g link: 1.1 / 0.9 mN lateral with the link's inertia, 26 / 18 mN
without; the reference's own error 0.34 / 0.27 mN.
"""

import numpy as np
import pytest

pytest.importorskip("mujoco")  # the reference rig (test-only dependency): skipped on a ROS machine without it

from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.validation import floor


def test_heavy_link_floor_with_true_states():
    values = load_params_file(floor.PAPER_RIG)
    values["link.mass"] = 0.076
    rig = RigParams.from_params(values)
    st = floor.true_states(rig, floor.settings(28, 1.0, 1.0))
    assert st["t"].size > 500
    on = floor.rms(floor.model_lam(rig, st, inertia=True) - st["lam"])
    off = floor.rms(floor.model_lam(rig, st, inertia=False) - st["lam"])
    assert max(on[:2]) <= 0.004  # N, the lateral floor for a 76 g link
    assert np.all(np.array(off[:2]) > 4.0 * np.array(on[:2]))  # the link's inertia is what was missing
