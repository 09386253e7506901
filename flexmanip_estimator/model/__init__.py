"""The paper's model as a pure-numpy core (no ROS): rig -> M, N, F, A, B -> contact force λ (issue 3)."""

from flexmanip_estimator.model.dynamics import TENSION_ITERATIONS, ContactModel, Solution
from flexmanip_estimator.model.errors import ModelError
from flexmanip_estimator.model.link import MODE_SHAPES, LinkCoeffs, LinkModel

__all__ = ["MODE_SHAPES", "TENSION_ITERATIONS", "ContactModel", "LinkCoeffs", "LinkModel", "ModelError", "Solution"]
