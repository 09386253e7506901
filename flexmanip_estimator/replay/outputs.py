"""Replay outputs: JSON, CSV of the estimates, a rosbag2 bag holding the estimate topic."""

from __future__ import annotations

import json
import math
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.replay.types import ReplayData, Track


def _jsonable(x: Any) -> Any:
    if isinstance(x, Mapping):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, list | tuple):
        return [_jsonable(v) for v in x]
    if isinstance(x, np.ndarray):
        return _jsonable(x.tolist())
    if isinstance(x, np.integer):
        return int(x)
    if isinstance(x, float | np.floating):
        f = float(x)
        return f if math.isfinite(f) else None
    return x


def write_json(path: str | Path, report: Mapping[str, Any]) -> None:
    """Write the report (NaN/inf become null)."""
    Path(path).write_text(json.dumps(_jsonable(report), indent=2) + "\n", encoding="utf-8")


def write_csv(path: str | Path, data: ReplayData, track: Track | None = None) -> int:
    """Estimates as CSV: stamp_ns, t_s, lam_x, lam_y, lam_z (N, world), q (m), alpha (rad); returns rows."""
    track = track or next(iter(data.tracks.values()))
    t0 = data.t0_ns
    with Path(path).open("w", encoding="utf-8") as f:
        f.write("stamp_ns,t_s,lam_x,lam_y,lam_z,q,alpha\n")
        for k in range(track.count):
            st = int(track.stamps[k])
            lx, ly, lz = track.lam[k]
            f.write(f"{st},{(st - t0) * 1e-9:.9f},{lx:.9g},{ly:.9g},{lz:.9g},"
                    f"{track.q[k]:.9g},{track.alpha[k]:.9g}\n")
    return track.count


def write_estimate_bag(path: str | Path, data: ReplayData, topic: str, frame_id: str = "world", *,
                       track: Track | None = None, storage: str = "mcap") -> int:
    """A new rosbag2 bag at ``path`` with the estimates as WrenchStamped on ``topic`` (log time = stamp)."""
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    track = track or next(iter(data.tracks.values()))
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    msgtype = "geometry_msgs/msg/WrenchStamped"
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(Path(path), version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, msgtype, typestore=ts)
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        for k in range(track.count):
            st = int(track.stamps[k])
            lx, ly, lz = (float(v) for v in track.lam[k])
            msg = T[msgtype](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=st // 1_000_000_000, nanosec=st % 1_000_000_000),
                    frame_id=frame_id),
                wrench=T["geometry_msgs/msg/Wrench"](force=T["geometry_msgs/msg/Vector3"](x=lx, y=ly, z=lz),
                                                     torque=zero))
            w.write(conn, st, ts.serialize_cdr(msg, msgtype))
    return track.count
