"""The model floor against the MuJoCo rig (issue 21): the contact model fed the simulator's true states.

A short version of ``make validate-floor`` (:mod:`flexmanip_estimator.validation.floor`: 40 segments, half
step, 2.5 s, and the reference's own discretisation error): 28 segments at the automatic step over 1 s.
Measured 2026-12-18 by the full run on a 76 g link: 1.1 / 0.9 mN lateral with the link's inertia, 26 / 18 mN
without; the reference's own error 0.34 / 0.27 mN. In z (this short run): 1.9 mN with the inertia, 20 mN without.

The long/soft sub-family (``family.draw_long``, ``floor --long``): l00 (L 0.305 m, EI 8.0e-4 N m², tip deflection up
to 0.36 L in this 2.5 s) 1.6 / 0.7 / 5.1 mN at 28 segments and the automatic step (the full run, 40 segments at
half the step over the whole 5 s recording: docs/model.md, "Known limits").
"""

import numpy as np
import pytest

pytest.importorskip("mujoco")  # the reference rig (test-only dependency): skipped on a ROS machine without it

from flexmanip_estimator.model import ContactModel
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
    assert on[2] <= 0.004  # N, z: 1.9 mN measured
    assert np.all(np.array(off[:2]) > 4.0 * np.array(on[:2]))  # the link's inertia is what was missing


def test_long_soft_link_floor_with_true_states_all_axes():
    """A long, soft link in vigorous motion at large tip deflection: the model with the true states, x / y / z."""
    from flexmanip_estimator.validation import family

    d = family.draw_long(0)
    rig = RigParams.from_params({**d.params, **d.rig})  # the shipped model options, the true rig
    st = floor.true_states(rig, floor.draw_settings(d, 28, 1.0, 2.5))
    assert np.hypot(st["ab"][:, 0], st["ab"][:, 1]).max() / d.rig["link.length"] > 0.3  # large deflection
    yaw = np.arctan2(st["R"][:, 1, 0], st["R"][:, 0, 0])
    assert np.abs(np.diff(yaw)).max() < np.pi  # the burst the bounds below were measured on: no yaw wrap
    out = ContactModel(rig, inertia=True).solve_batch(st["R"], st["V"], st["w"], st["ab"], st["abd"], st["tau"])
    on = floor.rms(out["lam"] - st["lam"])
    assert max(on[:2]) <= 0.004 and on[2] <= 0.010  # N; 1.6 / 0.7 / 5.1 mN measured
    gap = floor.axial_gap(rig, st, out["tension"])
    assert np.sqrt(np.mean(gap**2)) < 2e-5  # m: the exact shortening puts the model's tip where the chain's is
