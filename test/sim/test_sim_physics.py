"""Physics of the MuJoCo reference rig: statics, elastica, convergence (issue 9)."""

import numpy as np
import pytest

pytest.importorskip("mujoco")

from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.sim.config import SimSettings
from flexmanip_estimator.sim.convergence import dynamic_lambda, graded_growth, static_errors
from flexmanip_estimator.sim.elastica import cantilever_tip_deflection, solve_elastica
from flexmanip_estimator.sim.rigmodel import RigSim, joint_spacings, segment_lengths

RIG = RigParams.default()
W = RIG.total_mass * 9.81


def test_layout_graded_and_stiffness():
    s = SimSettings()
    assert s.n_segments >= 12
    sim = RigSim(RIG, s)
    lay = sim.layout
    assert lay.lengths.sum() == pytest.approx(RIG.link_length, rel=1e-12)
    assert np.all(np.diff(lay.lengths) > 0)                      # short at the clamp
    assert lay.lengths[0] < np.sqrt(RIG.link_ei / W) / 3          # resolves the tension boundary layer
    assert lay.spacings[0] == pytest.approx(0.5 * lay.lengths[0])
    np.testing.assert_allclose(lay.stiffness, RIG.link_ei / joint_spacings(lay.lengths))
    assert lay.seg_mass.sum() == pytest.approx(RIG.link_mass, rel=1e-12)   # 15.2 g polyurethane rod
    assert sim.model.nv == 6 + 2 * s.n_segments                  # free joint + 2 bending hinges each, no torsion
    assert sim.dt <= 5e-4
    assert segment_lengths(1.0, 4, 1.0) == pytest.approx([0.25] * 4)


def test_hanging_static_force_and_sign():
    sim = RigSim(RIG, SimSettings())
    sim.step()
    first = sim.lam()
    assert first[2] < 0                                           # λ_z < 0: the body pulls the stand down
    for _ in range(int(1.0 / sim.dt)):
        sim.step()
    lam = sim.lam()
    assert lam[2] == pytest.approx(-W, rel=1e-6)
    assert np.abs(lam[:2]).max() < 1e-9 * W
    # the tip stays at P_C
    np.testing.assert_allclose(sim.points_at(np.array([RIG.link_length]))[0], RIG.contact_point, atol=1e-6)


def test_hanging_with_com_offset_and_full_inertia():
    rig = RigParams.from_params({"body.first_moment": [0.0, 0.0, -0.01377],
                                 "body.inertia": [0.0041, 0.0002, 0.0, 0.0002, 0.0061, 0.0, 0.0, 0.0, 0.0068]})
    sim = RigSim(rig, SimSettings())
    com = sim.data.xipos[sim.body_id] - sim.data.xpos[sim.body_id]
    np.testing.assert_allclose(com, [0.0, 0.0, -0.01], atol=1e-12)
    for _ in range(int(0.5 / sim.dt)):
        sim.step()
    assert sim.lam()[2] == pytest.approx(-rig.total_mass * 9.81, rel=1e-6)


def test_cantilever_small_deflection_default_n():
    e = static_errors(RIG, SimSettings().n_segments, SimSettings().growth)
    assert abs(e["cantilever_rel"]) < 0.02


def test_elastica_solver_limits():
    L, EI = RIG.link_length, RIG.link_ei
    tip = solve_elastica(L, EI, 1e-5, 0.0).position(np.array([L]))[0, 0]
    assert tip == pytest.approx(cantilever_tip_deflection(L, EI, 1e-5), rel=1e-4)
    # tension-dominated: the far rod aligns with the force, offset by ~ the boundary layer sqrt(EI/T)
    el = solve_elastica(L, EI, 1.0, W)
    x = el.position(np.array([L / 2, L]))[:, 0]
    slope = (x[1] - x[0]) / (L / 2)
    assert slope == pytest.approx(np.sin(np.arctan2(1.0, W)), rel=1e-2)


def test_graded_chain_vs_exact_elastica_under_tension():
    """Tip and mid within 0.05 mm at the default N (lateral 3 N, tension = the rig's weight)."""
    s = SimSettings()
    e = static_errors(RIG, s.n_segments, s.growth, lateral=3.0, tension=W)
    assert e["elastica_tip_deflection"] > 0.05                  # a large deflection (5 cm)
    assert e["elastica_tip"] < 5e-5
    assert e["elastica_mid"] < 5e-5
    u = static_errors(RIG, s.n_segments, 1.0, lateral=3.0, tension=W)
    assert u["elastica_tip"] > 5 * e["elastica_tip"]             # a uniform chain misses the boundary layer


def test_static_convergence_in_n():
    errs = [static_errors(RIG, n, graded_growth(n), lateral=1.0) for n in (8, 16, 32)]
    tip = [e["elastica_tip"] for e in errs]
    cant = [abs(e["cantilever_rel"]) for e in errs]
    print("N 8/16/32 elastica tip err (m):", tip, "cantilever rel err:", cant)
    assert tip[0] > tip[1] > tip[2] and tip[2] < 1e-5
    assert cant[0] > cant[1] > cant[2] and cant[2] < 0.005


def test_dynamic_lambda_converges_in_n_and_dt():
    ref = dynamic_lambda(RIG, 32, 1 / 12000, duration=0.8)
    rms = {}
    for n, dt in ((10, 1 / 6000), (20, 1 / 6000), (32, 1 / 6000)):
        lam = dynamic_lambda(RIG, n, dt, duration=0.8)
        rms[(n, dt)] = float(np.sqrt(np.mean(np.sum((lam - ref) ** 2, axis=1))))
    print("dynamic λ rms vs N=32, dt=1/12000:", rms)
    vals = list(rms.values())
    assert vals[0] > vals[1] > vals[2]
    assert vals[1] < 0.01                                         # default N: < 10 mN rms
