"""The rig as a MuJoCo model: rigid body on a free joint + graded chain link + universal joint at P_C.

* ``rig``: free body whose frame is the rig's body frame (origin = centre of volume, the CoM
  offset comes from ``body.first_moment``), mass and full inertia from the params file.
* The link: ``n_segments`` capsule bodies rooted at ``[0, 0, Lz/2]`` along +z, lengths growing
  geometrically from the clamp (the tension boundary layer ``sqrt(EI/T)`` lives there), each
  attached to its parent by two hinges (x, y), stiffness ``EI / Δs`` with ``Δs`` the distance between
  adjacent segment midpoints (``l_0 / 2`` at the clamp), Kelvin-Voigt damping, no torsion DOF.
* The tip is held at P_C by an equality ``connect`` (point constraint, rotation free = the
  universal joint).

Truth λ (the force the end-effector applies to the stand, world axes) is minus the connect
constraint's force on the tip segment.
"""

from __future__ import annotations

from dataclasses import dataclass

import mujoco
import numpy as np

from flexmanip_estimator.rig import RigParams
from flexmanip_estimator.sim.config import SimSettings


def segment_lengths(length: float, n: int, growth: float) -> np.ndarray:
    """Geometric grading: ``l_i = l_0 * growth**i``, summing to ``length``."""
    w = growth ** np.arange(n, dtype=float)
    return length * w / w.sum()


def joint_spacings(lengths: np.ndarray) -> np.ndarray:
    """Δs of each bending joint: clamp -> first midpoint, then midpoint -> midpoint."""
    ds = np.empty_like(lengths)
    ds[0] = 0.5 * lengths[0]
    ds[1:] = 0.5 * (lengths[:-1] + lengths[1:])
    return ds


def auto_timestep(s: SimSettings) -> float:
    """The simulation step: a divisor of both sensor periods when possible, <= max_timestep."""
    if s.timestep > 0:
        return float(s.timestep)
    ft, mc = s.sensors.ft_rate, s.sensors.mocap_rate
    if float(ft).is_integer() and float(mc).is_integer():
        base = float(np.lcm(int(ft), int(mc)))
        if base <= 1.0e5:
            dt = 1.0 / base
            while dt > s.max_timestep * (1 + 1e-12):
                dt /= 2.0
            return dt
    return float(s.max_timestep)


def _fmt(v: np.ndarray | list[float] | tuple[float, ...]) -> str:
    return " ".join(f"{float(x):.17g}" for x in v)


@dataclass(frozen=True)
class ChainLayout:
    """Geometry of the discretised link (body axes of the undeformed link)."""

    lengths: np.ndarray       # (N,) segment lengths
    spacings: np.ndarray      # (N,) Δs of the N bending joints
    stiffness: np.ndarray     # (N,) EI / Δs per hinge
    seg_mass: np.ndarray      # (N,)

    @property
    def arc_nodes(self) -> np.ndarray:
        """Arclength of the N+1 chain nodes (root, joints, tip)."""
        return np.concatenate([[0.0], np.cumsum(self.lengths)])


def build_xml(rig: RigParams, s: SimSettings, *, clamped: bool = False, tip_constraint: bool = True,
              gravity: np.ndarray | None = None) -> tuple[str, ChainLayout]:
    """The MJCF of the rig and the chain layout.

    ``clamped``: the link root is welded to the world (no body; for the beam tests), the link
    starts at the world origin along +z.
    """
    dt = auto_timestep(s)
    L, r = rig.link_length, 0.5 * rig.link_diameter
    lengths = segment_lengths(L, s.n_segments, s.growth)
    ds = joint_spacings(lengths)
    k = rig.link_ei / ds
    area = np.pi * r * r
    if s.link_density is not None:
        rho = float(s.link_density)
    elif rig.link_mass > 0:
        rho = rig.link_mass / (area * L)
    else:
        rho = 1.0e-3 * 1200.0          # near-massless link when the params file says link.mass = 0
    seg_mass = rho * area * lengths
    layout = ChainLayout(lengths=lengths, spacings=ds, stiffness=k, seg_mass=seg_mass)
    g = rig.gravity if gravity is None else gravity
    tc = s.eq_timeconst if s.eq_timeconst > 0 else 2.0 * dt

    parts: list[str] = []
    parts.append('<mujoco model="flexmanip_rig">')
    parts.append('<compiler angle="radian" autolimits="true"/>')
    parts.append(f'<option timestep="{dt:.17g}" integrator="implicitfast" gravity="{_fmt(g)}" '
                 'iterations="200" tolerance="1e-14" ls_iterations="50">'
                 '<flag contact="disable"/></option>')
    parts.append('<default><geom contype="0" conaffinity="0" rgba="0.8 0.6 0.2 1"/></default>')
    parts.append("<worldbody>")
    lz = float(rig.body_size[2])
    if clamped:
        root_open = '<body name="link_base" pos="0 0 0">'
        root_close = "</body>"
    else:
        # straight hanging: link root at P_C - [0, 0, L] and the body axes aligned with world
        p0 = np.asarray(rig.contact_point) - np.array([0.0, 0.0, L + 0.5 * lz])
        m = rig.body_mass
        c = np.asarray(rig.body_first_moment) / m
        I_o = np.asarray(rig.body_inertia)
        I_c = I_o - m * (float(c @ c) * np.eye(3) - np.outer(c, c))   # parallel axis: about the CoM
        full = [I_c[0, 0], I_c[1, 1], I_c[2, 2], I_c[0, 1], I_c[0, 2], I_c[1, 2]]
        q = rig.input_ft_quat
        root_open = (f'<body name="rig" pos="{_fmt(p0)}"><freejoint name="rig_free"/>'
                     f'<inertial pos="{_fmt(c)}" mass="{m:.17g}" fullinertia="{_fmt(full)}"/>'
                     f'<geom type="box" size="{_fmt(0.5 * np.asarray(rig.body_size))}" rgba="0.7 0.7 0.75 1"/>'
                     f'<site name="handle_ft" pos="{_fmt(rig.input_ft_position)}" '
                     f'quat="{q[3]:.17g} {q[0]:.17g} {q[1]:.17g} {q[2]:.17g}"/>'
                     f'<body name="link_base" pos="0 0 {0.5 * lz:.17g}">')
        root_close = "</body></body>"
    parts.append(root_open)
    for i, li in enumerate(lengths):
        pos = "0 0 0" if i == 0 else f"0 0 {lengths[i - 1]:.17g}"
        mi = seg_mass[i]
        ixx = mi * (3 * r * r + li * li) / 12.0
        izz = 0.5 * mi * r * r
        parts.append(f'<body name="seg{i}" pos="{pos}">')
        for ax, name in (("1 0 0", "bx"), ("0 1 0", "by")):
            parts.append(f'<joint name="{name}{i}" type="hinge" axis="{ax}" stiffness="{k[i]:.17g}" '
                         f'damping="{s.damping_time * k[i]:.17g}" armature="{s.armature:.17g}"/>')
        parts.append(f'<inertial pos="0 0 {0.5 * li:.17g}" mass="{mi:.17g}" '
                     f'diaginertia="{ixx:.17g} {ixx:.17g} {izz:.17g}"/>')
        parts.append(f'<geom type="capsule" fromto="0 0 0 0 0 {li:.17g}" size="{r:.17g}"/>')
    parts.append(f'<site name="tip" pos="0 0 {lengths[-1]:.17g}"/>')
    parts.append("</body>" * len(lengths))
    parts.append(root_close)
    parts.append("</worldbody>")
    if tip_constraint:
        parts.append("<equality>")
        parts.append(f'<connect name="tip_joint" body1="seg{len(lengths) - 1}" body2="world" '
                     f'anchor="0 0 {lengths[-1]:.17g}" solref="{tc:.17g} 1" solimp="0.9999 0.99999 0.0001 0.5 2"/>')
        parts.append("</equality>")
    parts.append("</mujoco>")
    return "\n".join(parts), layout


class RigSim:
    """A MuJoCo rig with the accessors the recorder needs (all world axes unless stated)."""

    def __init__(self, rig: RigParams, settings: SimSettings, *, clamped: bool = False,
                 tip_constraint: bool = True, gravity: np.ndarray | None = None) -> None:
        self.rig = rig
        self.settings = settings
        self.clamped = clamped
        xml, self.layout = build_xml(rig, settings, clamped=clamped, tip_constraint=tip_constraint,
                                     gravity=gravity)
        self.xml = xml
        self.model = mujoco.MjModel.from_xml_string(xml)
        self.data = mujoco.MjData(self.model)
        self.dt = float(self.model.opt.timestep)
        m = self.model
        self.seg_ids = np.array([mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, f"seg{i}")
                                 for i in range(settings.n_segments)])
        self.tip_site = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, "tip")
        self.body_id = -1 if clamped else mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, "rig")
        self.eq_id = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_EQUALITY, "tip_joint") if tip_constraint else -1
        self.arc_nodes = self.layout.arc_nodes
        mujoco.mj_forward(m, self.data)

    # ------------------------------------------------------------------ state
    def step(self) -> None:
        """One time step (kinematics, xfrc and efc_force afterwards refer to the state before it)."""
        mujoco.mj_step(self.model, self.data)

    def forward(self) -> None:
        """Recompute everything at the current state."""
        mujoco.mj_forward(self.model, self.data)

    def body_pose(self) -> tuple[np.ndarray, np.ndarray]:
        """(position of the body origin, R body->world) from the last kinematics pass."""
        d = self.data
        return d.xpos[self.body_id].copy(), d.xmat[self.body_id].reshape(3, 3).copy()

    def body_velocity(self, qvel: np.ndarray, R: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(velocity of the body origin in world, ω in body axes) from a free-joint qvel."""
        return qvel[0:3].copy(), qvel[3:6].copy()

    def chain_nodes(self) -> np.ndarray:
        """(N+1, 3) world positions of root, joints and tip from the last kinematics pass."""
        d = self.data
        return np.vstack([d.xpos[self.seg_ids], d.site_xpos[self.tip_site][None, :]])

    def points_at(self, arclengths: np.ndarray) -> np.ndarray:
        """World points of the chain at the given arclengths (linear along each straight segment)."""
        nodes = self.chain_nodes()
        s = np.clip(np.asarray(arclengths, dtype=float), 0.0, self.arc_nodes[-1])
        return np.column_stack([np.interp(s, self.arc_nodes, nodes[:, j]) for j in range(3)])

    def constraint_force(self) -> np.ndarray:
        """Force of the connect constraint on the tip segment (world axes), from the last step."""
        d = self.data
        rows = np.flatnonzero((d.efc_type[: d.nefc] == mujoco.mjtConstraint.mjCNSTR_EQUALITY)
                              & (d.efc_id[: d.nefc] == self.eq_id))
        return d.efc_force[rows].copy()

    def lam(self) -> np.ndarray:
        """Truth λ: force the end-effector applies to the stand, world axes."""
        return -self.constraint_force()

    # ------------------------------------------------------------------ loads
    def apply_handle_wrench(self, f_sensor: np.ndarray, t_sensor: np.ndarray, p: np.ndarray, R: np.ndarray) -> None:
        """Apply the wrench the handle exerts on the body, given in the sensor frame at its origin.

        ``p``, ``R``: current body pose (the wrench is shifted to the CoM, world axes, for xfrc_applied).
        """
        Rs = R @ _quat_xyzw_to_matrix(self.rig.input_ft_quat)
        F = Rs @ f_sensor
        T = Rs @ t_sensor
        p_h = p + R @ np.asarray(self.rig.input_ft_position)
        com = p + R @ (np.asarray(self.rig.body_first_moment) / self.rig.body_mass)
        self.data.xfrc_applied[self.body_id, :3] = F
        self.data.xfrc_applied[self.body_id, 3:] = T + np.cross(p_h - com, F)

    def apply_tip_force(self, force: np.ndarray) -> None:
        """Dead load at the tip point of the last segment (world axes)."""
        d = self.data
        b = self.seg_ids[-1]
        d.xfrc_applied[b, :3] = force
        d.xfrc_applied[b, 3:] = np.cross(d.site_xpos[self.tip_site] - d.xipos[b], force)


def _quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    x, y, z, w = (float(v) for v in q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
        [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
        [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
    ])


def quat_xyzw_to_matrix(q: np.ndarray) -> np.ndarray:
    """Unit quaternion (x, y, z, w) -> rotation matrix."""
    return _quat_xyzw_to_matrix(q)
