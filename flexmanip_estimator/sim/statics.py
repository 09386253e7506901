"""Static equilibria of the discretised link, computed by the MuJoCo model itself.

The clamped link (root welded to the world, tangent +z, no gravity) under a dead tip load is
relaxed with heavy Kelvin-Voigt damping (an overdamped gradient flow, statics only) until
the joint velocities vanish.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.sim.config import SimSettings
from flexmanip_estimator.sim.rigmodel import RigSim


def clamped_chain_static(rig: RigParams, settings: SimSettings, force: np.ndarray, *,
                         relax_time: float = 2.0e-3, max_steps: int = 200000,
                         vel_tol: float = 1e-10) -> RigSim:
    """Equilibrium of the clamped chain under the dead tip force ``force`` (world = link axes).

    Returns the settled simulator (``points_at``/``chain_nodes`` give the deformed geometry).
    """
    s = dataclasses.replace(settings, link_density=1.0, armature=0.0, damping_time=relax_time,
                            timestep=0.1 * relax_time)
    sim = RigSim(rig, s, clamped=True, tip_constraint=False, gravity=np.zeros(3))
    f = np.asarray(force, dtype=float)
    # precondition the gradient flow: damp each hinge by its elastic + geometric (load) stiffness
    lever = rig.link_length - sim.arc_nodes[:-1]
    c = relax_time * (sim.layout.stiffness + float(np.linalg.norm(f)) * lever)
    sim.model.dof_damping[:] = np.repeat(c, 2)
    # ramp the load in over the first part of the relaxation (the nonlinear path)
    n_ramp = 200
    for k in range(max_steps):
        sim.apply_tip_force(f * min(1.0, (k + 1) / n_ramp))
        sim.step()
        if k > n_ramp and float(np.abs(sim.data.qvel).max()) < vel_tol:
            break
    else:
        raise RuntimeError("clamped chain did not settle")
    sim.forward()
    return sim
