"""Constrained forward simulation with the model itself: energy conserved, tip stays at P_C."""

import pytest
from helpers.constrained_sim import simulate

from flexmanip_estimator.model import ContactModel
from flexmanip_estimator.rig import RigParams

RIG = RigParams.default()


def run(shape, t_end=10.0, *, axial="second_order", **kw):
    """The rig's light link (its own inertia included) in free constrained motion: helpers.constrained_sim."""
    r = simulate(ContactModel(RIG, mode_shape=shape, axial_shortening=axial), t_end=t_end, dt=2.5e-3, **kw)
    return r["rel"], r["drift"], r["Tmax"], r["qmax"]


@pytest.mark.parametrize("shape", ["clamped_free", "cubic"])
def test_energy_conserved_and_tip_fixed(shape):
    rel, drift, Tmax, qmax = run(shape)
    assert Tmax > 1e-3 and qmax > 0.01  # the motion is not trivial
    assert rel < 1e-6  # max |E(t) - E(0)| / max kinetic energy over 10 s
    assert drift < 1e-9  # m, per RK4 step before projection


@pytest.mark.parametrize("shape", ["clamped_free", "cubic"])
def test_energy_conserved_and_tip_fixed_exact_shortening(shape):
    """Exact axial shortening (our extension of eq. 5) at large bending: still a conservative constrained system."""
    rel, drift, Tmax, qmax = run(shape, t_end=5.0, axial="exact", ab0=(0.06, -0.04), abd0=(0.05, 0.03))
    assert Tmax > 1e-3 and qmax > 0.06  # q/L > 0.24
    assert rel < 1e-6
    assert drift < 1e-9
