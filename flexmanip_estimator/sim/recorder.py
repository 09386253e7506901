"""Write a simulated run as a rosbag2 folder (rosbags Writer, Jazzy typestore, CDR)."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.rosbag2.enums import CompressionFormat, CompressionMode
from rosbags.typesys import Stores, get_typestore

from flexmanip_estimator.sim.sensors import Measured
from flexmanip_estimator.sim.simulate import Truth

TOPICS = {
    "pose": ("/flexmanip/body/pose", "geometry_msgs/msg/PoseStamped"),
    "twist": ("/flexmanip/body/twist", "geometry_msgs/msg/TwistStamped"),
    "markers": ("/flexmanip/arm/markers", "geometry_msgs/msg/PoseArray"),
    "input": ("/flexmanip/input_wrench", "geometry_msgs/msg/WrenchStamped"),
    "measured": ("/flexmanip/contact_wrench/measured", "geometry_msgs/msg/WrenchStamped"),
    "t_contact": ("/truth/contact_wrench", "geometry_msgs/msg/WrenchStamped"),
    "t_pose": ("/truth/body/pose", "geometry_msgs/msg/PoseStamped"),
    "t_twist": ("/truth/body/twist", "geometry_msgs/msg/TwistStamped"),
    "t_markers": ("/truth/arm/markers", "geometry_msgs/msg/PoseArray"),
    "t_input": ("/truth/input_wrench", "geometry_msgs/msg/WrenchStamped"),
}


class _Msgs:
    def __init__(self) -> None:
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        t = self.ts.types
        self.Time = t["builtin_interfaces/msg/Time"]
        self.Header = t["std_msgs/msg/Header"]
        self.Point = t["geometry_msgs/msg/Point"]
        self.Quaternion = t["geometry_msgs/msg/Quaternion"]
        self.Pose = t["geometry_msgs/msg/Pose"]
        self.Vector3 = t["geometry_msgs/msg/Vector3"]
        self.PoseStamped = t["geometry_msgs/msg/PoseStamped"]
        self.PoseArray = t["geometry_msgs/msg/PoseArray"]
        self.Twist = t["geometry_msgs/msg/Twist"]
        self.TwistStamped = t["geometry_msgs/msg/TwistStamped"]
        self.Wrench = t["geometry_msgs/msg/Wrench"]
        self.WrenchStamped = t["geometry_msgs/msg/WrenchStamped"]

    def header(self, ns: int, frame: str) -> Any:
        return self.Header(stamp=self.Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)),
                           frame_id=frame)

    def v3(self, v: np.ndarray) -> Any:
        return self.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def pose(self, p: np.ndarray, q: np.ndarray) -> Any:
        return self.Pose(position=self.Point(x=float(p[0]), y=float(p[1]), z=float(p[2])),
                         orientation=self.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])))

    def pose_stamped(self, ns: int, p: np.ndarray, q: np.ndarray) -> bytes:
        m = self.PoseStamped(header=self.header(ns, "world"), pose=self.pose(p, q))
        return bytes(self.ts.serialize_cdr(m, "geometry_msgs/msg/PoseStamped"))

    def pose_array(self, ns: int, pts: np.ndarray) -> bytes:
        ident = np.array([0.0, 0.0, 0.0, 1.0])
        m = self.PoseArray(header=self.header(ns, "world"), poses=[self.pose(p, ident) for p in pts])
        return bytes(self.ts.serialize_cdr(m, "geometry_msgs/msg/PoseArray"))

    def twist(self, ns: int, frame: str, lin: np.ndarray, ang: np.ndarray) -> bytes:
        m = self.TwistStamped(header=self.header(ns, frame),
                              twist=self.Twist(linear=self.v3(lin), angular=self.v3(ang)))
        return bytes(self.ts.serialize_cdr(m, "geometry_msgs/msg/TwistStamped"))

    def wrench(self, ns: int, frame: str, f: np.ndarray, t: np.ndarray) -> bytes:
        m = self.WrenchStamped(header=self.header(ns, frame), wrench=self.Wrench(force=self.v3(f), torque=self.v3(t)))
        return bytes(self.ts.serialize_cdr(m, "geometry_msgs/msg/WrenchStamped"))


def _ns(epoch_ns: int, t: np.ndarray) -> np.ndarray:
    return epoch_ns + np.rint(np.asarray(t) * 1e9).astype(np.int64)


def build_messages(truth: Truth, meas: Measured, *, epoch: float, truth_topics: bool = True,
                   input_stride: int = 1, mocap_stride: int = 1) -> list[tuple[int, str, bytes]]:
    """All messages as (log time ns, topic key, CDR bytes), sorted by log time (stable)."""
    M = _Msgs()
    e = round(epoch * 1e9)
    out: list[tuple[int, str, bytes]] = []
    st, lg = _ns(e, meas.mc_stamp), _ns(e, meas.mc_log)
    for i in range(st.size):
        out.append((int(lg[i]), "pose", M.pose_stamped(int(st[i]), meas.pos[i], meas.quat[i])))
        if meas.has_markers:
            out.append((int(lg[i]), "markers", M.pose_array(int(st[i]), meas.markers[i])))
    tws, twl = _ns(e, meas.tw_stamp), _ns(e, meas.tw_log)
    for i in range(tws.size):
        out.append((int(twl[i]), "twist", M.twist(int(tws[i]), meas.tw_frame, meas.tw_linear[i], meas.tw_angular[i])))
    fst, inl, ctl = _ns(e, meas.ft_stamp), _ns(e, meas.in_log), _ns(e, meas.ct_log)
    for i in range(fst.size):
        out.append((int(inl[i]), "input", M.wrench(int(fst[i]), "handle_ft", meas.in_force[i], meas.in_torque[i])))
        out.append((int(ctl[i]), "measured", M.wrench(int(fst[i]), "world", meas.ct_force[i], meas.ct_torque[i])))
    if truth_topics:
        zero = np.zeros(3)
        tst = _ns(e, truth.ft_t)
        for i in range(tst.size):
            out.append((int(tst[i]), "t_contact", M.wrench(int(tst[i]), "world", truth.lam[i], zero)))
        for i in range(0, tst.size, input_stride):
            out.append((int(tst[i]), "t_input", M.wrench(int(tst[i]), "handle_ft", truth.input_force[i],
                                                         truth.input_torque[i])))
        mst = _ns(e, truth.mc_t)
        for i in range(0, mst.size, mocap_stride):
            R = _quat_matrix(truth.quat[i])
            out.append((int(mst[i]), "t_pose", M.pose_stamped(int(mst[i]), truth.pos[i], truth.quat[i])))
            out.append((int(mst[i]), "t_twist", M.twist(int(mst[i]), "body", R.T @ truth.vel_world[i],
                                                       truth.omega_body[i])))
            out.append((int(mst[i]), "t_markers", M.pose_array(int(mst[i]), truth.markers[i])))
    out.sort(key=lambda x: x[0])
    return out


def _quat_matrix(q: np.ndarray) -> np.ndarray:
    from flexmanip_estimator.sim.rigmodel import quat_xyzw_to_matrix

    return quat_xyzw_to_matrix(q)


def write_bag(path: str | Path, messages: list[tuple[int, str, bytes]], *, storage: str = "mcap") -> dict[str, int]:
    """Write the messages into a new rosbag2 folder; returns the per-topic message counts."""
    path = Path(path)
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    ts = get_typestore(Stores.ROS2_JAZZY)
    counts: dict[str, int] = {}
    present = {key for _, key, _ in messages}
    writer = Writer(path, version=9, storage_plugin=plugin)
    if storage == "mcap":
        writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)   # zstd MCAP chunks
    with writer:
        conns = {}
        for key, (topic, msgtype) in TOPICS.items():
            if key not in present:
                continue
            conns[key] = writer.add_connection(topic, msgtype, typestore=ts)
            counts[topic] = 0
        for t_ns, key, data in messages:
            writer.write(conns[key], t_ns, data)
            counts[TOPICS[key][0]] += 1
    return counts
