"""RigParams: the physical rig as one typed, validated object (no ROS import).

Built from the contract's parameter names (see :mod:`flexmanip_estimator.params`).
Every array is a read-only numpy array in SI units; frames as in
``docs/interfaces.md`` (world Z up; body origin at the body's centre of
volume; the undeformed link leaves the top face centre ``[0, 0, Lz/2]`` along +z).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.params import ParamError, load_params_file, validate


class RigError(ParamError):
    """Physically inadmissible rig parameters; the message names the parameter."""


def _ro(x: Any, shape: tuple[int, ...]) -> np.ndarray:
    a = np.array(x, dtype=float).reshape(shape)
    a.setflags(write=False)
    return a


@dataclass(frozen=True)
class RigParams:
    """The rig of eqs. (15)-(18) of the paper plus the sensors' placement.

    Attributes (shapes):
        body_mass: m_r, kg.
        body_size: (3,) Lx, Ly, Lz, m.
        body_inertia: (3, 3) I_r about the body origin, body axes, kg m^2 (SPD).
        body_first_moment: (3,) S_r = m_r * r_com, kg m (S~_r of eq. 15 is its skew matrix).
        link_length: L_a, m.  link_diameter: m.  link_ei: EI, N m^2.
        link_mode_shape: name of the assumed first mode phi(s).
        link_mass: the link's distributed mass, kg (0 reproduces the paper).
        link_tip_mass: end-effector point mass at the tip, kg.
        link_inertia: the link's and tip mass's kinetic energy in the model (our extension).
        gravity: (3,) g in world, m/s^2.
        contact_point: (3,) P_C in world, m (eq. 7); ignored while contact_point_auto.
        contact_point_auto, contact_point_auto_samples: see the contract.
        input_ft_position: (3,) handle F/T origin in body, m.
        input_ft_quat: (4,) x y z w orientation of the F/T frame in body.
        marker_arclengths: (n,) arclength of each marker along the link, m.
        link_axial_shortening: ``second_order`` (the paper's eq. 5) or ``exact`` (our extension).
    """

    body_mass: float
    body_size: np.ndarray
    body_inertia: np.ndarray
    body_first_moment: np.ndarray
    link_length: float
    link_diameter: float
    link_ei: float
    link_mode_shape: str
    link_mass: float
    gravity: np.ndarray
    contact_point: np.ndarray
    contact_point_auto: bool
    contact_point_auto_samples: int
    input_ft_position: np.ndarray
    input_ft_quat: np.ndarray
    marker_arclengths: np.ndarray
    link_axial_shortening: str = "second_order"
    link_tip_mass: float = 0.0
    link_inertia: bool = True

    @property
    def link_root(self) -> np.ndarray:
        """Root of the link in body axes, ``[0, 0, Lz/2]`` (m)."""
        return np.array([0.0, 0.0, 0.5 * self.body_size[2]])

    @property
    def total_mass(self) -> float:
        """Body + link + tip mass, kg."""
        return self.body_mass + self.link_mass + self.link_tip_mass

    @classmethod
    def from_params(cls, values: Mapping[str, Any]) -> RigParams:
        """Build from a flat dict of dotted parameter names (missing ones take defaults)."""
        p = validate(values, allow_unknown=True)
        inertia = np.array(p["body.inertia"], dtype=float).reshape(3, 3)
        if not np.allclose(inertia, inertia.T, rtol=0.0, atol=1e-12 * max(1.0, np.abs(inertia).max())):
            raise RigError("parameter 'body.inertia' must be symmetric")
        if np.linalg.eigvalsh(inertia).min() <= 0.0:
            raise RigError("parameter 'body.inertia' must be positive definite")
        arcs = np.array(p["markers.arclengths"], dtype=float)
        if np.any(arcs > p["link.length"] * (1 + 1e-9)):
            raise RigError("parameter 'markers.arclengths' must lie in (0, link.length]")
        quat = np.array(p["input_ft.pose_in_body"][3:], dtype=float)
        norm = float(np.linalg.norm(quat))
        if abs(norm - 1.0) > 1e-3:
            raise RigError(f"parameter 'input_ft.pose_in_body' quaternion must be unit, |q| = {norm:.6g}")
        if not np.linalg.norm(p["gravity"]) > 0.0:
            raise RigError("parameter 'gravity' must not be zero")
        return cls(
            body_mass=float(p["body.mass"]),
            body_size=_ro(p["body.size"], (3,)),
            body_inertia=_ro(inertia, (3, 3)),
            body_first_moment=_ro(p["body.first_moment"], (3,)),
            link_length=float(p["link.length"]),
            link_diameter=float(p["link.diameter"]),
            link_ei=float(p["link.flexural_rigidity"]),
            link_mode_shape=str(p["link.mode_shape"]),
            link_mass=float(p["link.mass"]),
            gravity=_ro(p["gravity"], (3,)),
            contact_point=_ro(p["contact_point.position"], (3,)),
            contact_point_auto=bool(p["contact_point.auto"]),
            contact_point_auto_samples=int(p["contact_point.auto_samples"]),
            input_ft_position=_ro(p["input_ft.pose_in_body"][:3], (3,)),
            input_ft_quat=_ro(quat / norm, (4,)),
            marker_arclengths=_ro(arcs, (arcs.size,)),
            link_axial_shortening=str(p["link.axial_shortening"]),
            link_tip_mass=float(p["link.tip_mass"]),
            link_inertia=bool(p["link.inertia"]),
        )

    @classmethod
    def from_file(cls, path: str | Path) -> RigParams:
        """Build from a ROS 2 params file."""
        return cls.from_params(load_params_file(path))

    @classmethod
    def default(cls) -> RigParams:
        """The seed paper's rig."""
        return cls.from_params({})
