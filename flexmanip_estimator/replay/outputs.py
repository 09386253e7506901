"""Replay outputs: JSON, CSV of the estimates and their covariance, a rosbag2 bag of the estimate and σ topics."""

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


COV_COLUMNS = tuple(f"cov_{a}{b}" for a in "xyz" for b in "xyz")
SIGMA_COLUMNS = ("sigma_x", "sigma_y", "sigma_z")
SIGMA_TOPIC = "/contact_force_estimator/estimate_sigma"  # the node's ~/estimate_sigma (params.NODE_NAME)


def write_csv(path: str | Path, data: ReplayData, track: Track | None = None) -> int:
    """Estimates as CSV; returns rows.

    Columns: stamp_ns, t_s, lam_x, lam_y, lam_z (N, world), q (m), alpha (rad), sigma_x..z (1σ of λ, N, world)
    and cov_xx, cov_xy, ..., cov_zz (λ's covariance, row-major, N², world). Empty σ and covariance cells: the
    estimator gives none (the naive baseline).
    """
    track = (track or next(iter(data.tracks.values()))).finish()
    t0 = data.t0_ns
    cov = np.asarray(track.lam_cov, dtype=float).reshape(-1, 3, 3)
    sig = track.sigma

    def cell(v: float) -> str:
        return f"{v:.9g}" if math.isfinite(v) else ""

    with Path(path).open("w", encoding="utf-8") as f:
        f.write(",".join(("stamp_ns", "t_s", "lam_x", "lam_y", "lam_z", "q", "alpha", *SIGMA_COLUMNS, *COV_COLUMNS))
                + "\n")
        for k in range(track.count):
            st = int(track.stamps[k])
            lx, ly, lz = track.lam[k]
            unc = ",".join(cell(float(v)) for v in (*sig[k], *cov[k].ravel()))
            f.write(f"{st},{(st - t0) * 1e-9:.9f},{lx:.9g},{ly:.9g},{lz:.9g},"
                    f"{track.q[k]:.9g},{track.alpha[k]:.9g},{unc}\n")
    return track.count


def write_estimate_bag(path: str | Path, data: ReplayData, topic: str, frame_id: str = "world", *,
                       track: Track | None = None, storage: str = "mcap", sigma_topic: str = SIGMA_TOPIC) -> int:
    """A new rosbag2 bag at ``path``: the estimates as WrenchStamped on ``topic`` (log time = stamp).

    And their 1σ (Vector3Stamped, N, the same frame and stamps) on ``sigma_topic`` when the estimator gives a
    covariance (the naive baseline does not: no σ topic then).
    """
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    track = track or next(iter(data.tracks.values()))
    ts = get_typestore(Stores.ROS2_JAZZY)
    T = ts.types
    msgtype = "geometry_msgs/msg/WrenchStamped"
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    track.finish()
    sigma = track.sigma if track.has_sigma else None
    vtype = "geometry_msgs/msg/Vector3Stamped"
    with Writer(Path(path), version=9, storage_plugin=plugin) as w:
        conn = w.add_connection(topic, msgtype, typestore=ts)
        # the node's ~/estimate_sigma (1σ of λ per axis, same frame and stamp); none for an estimator without σ
        conn_s = w.add_connection(sigma_topic, vtype, typestore=ts) if sigma is not None else None
        zero = T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0)
        for k in range(track.count):
            st = int(track.stamps[k])
            lx, ly, lz = (float(v) for v in track.lam[k])
            header = T["std_msgs/msg/Header"](
                stamp=T["builtin_interfaces/msg/Time"](sec=st // 1_000_000_000, nanosec=st % 1_000_000_000),
                frame_id=frame_id)
            msg = T[msgtype](
                header=header,
                wrench=T["geometry_msgs/msg/Wrench"](force=T["geometry_msgs/msg/Vector3"](x=lx, y=ly, z=lz),
                                                     torque=zero))
            w.write(conn, st, ts.serialize_cdr(msg, msgtype))
            if conn_s is not None and sigma is not None and np.isfinite(sigma[k]).all():
                sx, sy, sz = (float(v) for v in sigma[k])
                ms = T[vtype](header=header, vector=T["geometry_msgs/msg/Vector3"](x=sx, y=sy, z=sz))
                w.write(conn_s, st, ts.serialize_cdr(ms, vtype))
    return track.count
