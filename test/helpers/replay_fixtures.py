"""Tiny synthetic bags for the replay tests (written with rosbags into a tmp dir).

The scene: the body hangs at rest under the stand, undeformed link (q = 0), identity
orientation, body origin at the world origin, so the tip is at [0, 0, Lz/2 + L_a] =
the contact point. Hands off: the handle F/T reads only its constant bias. With
``link.mass: 0`` the stand carries the body's weight: λ = [0, 0, -m_r g].
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_typestore

from flexmanip_estimator.replay.bag import ROLE_TYPES

TS = get_typestore(Stores.ROS2_JAZZY)
T = TS.types
MASS = 1.377
G = 9.81
LZ = 0.110
LA = 0.252
TOPICS = {
    "pose": "/flexmanip/body/pose",
    "twist": "/flexmanip/body/twist",
    "markers": "/flexmanip/arm/markers",
    "input_wrench": "/flexmanip/input_wrench",
    "measured": "/flexmanip/contact_wrench/measured",
    "truth": "/truth/contact_wrench",
}
TYPES = ROLE_TYPES  # the replay's own role -> message type table
BIAS = (0.3, -0.2, 0.5, 0.01, -0.02, 0.005)
PARAMS_YAML = """\
contact_force_estimator:
  ros__parameters:
    link:
      mass: 0.0
    contact_point:
      auto: false
      position: [0.0, 0.0, 0.307]
"""


def write_params(path: Path, text: str = PARAMS_YAML) -> Path:
    path.write_text(text, encoding="utf-8")
    return path


def _header(st: int, frame: str):
    return T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](sec=st // 10**9, nanosec=st % 10**9),
                                    frame_id=frame)


def _v3(v):
    return T["geometry_msgs/msg/Vector3"](x=float(v[0]), y=float(v[1]), z=float(v[2]))


def _pose(p, q=(0.0, 0.0, 0.0, 1.0)):
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=float(p[2])),
        orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]))


def _wrench(st: int, frame: str, f, t):
    return T["geometry_msgs/msg/WrenchStamped"](header=_header(st, frame),
                                                wrench=T["geometry_msgs/msg/Wrench"](force=_v3(f), torque=_v3(t)))


def resting_lambda(mass: float = MASS) -> np.ndarray:
    return np.array([0.0, 0.0, -mass * G])


def write_bag(path: Path, *, seconds: float = 1.5, ft_rate: float = 1000.0, mocap_rate: float = 120.0,
              storage: str = "mcap", bias: Iterable[float] = BIAS, omit: Iterable[str] = (),
              t0_ns: int = 1_000 * 10**9) -> Path:
    """Write the resting-body bag at ``path``; ``omit`` leaves out roles (e.g. ``"measured"``)."""
    omit = set(omit)
    bias = np.asarray(tuple(bias), dtype=float)
    lam = resting_lambda()
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    events: list[tuple[int, int, str, object]] = []  # (log_ns, order, role, msg)
    n_ft = round(seconds * ft_rate)
    n_mc = round(seconds * mocap_rate)
    mid = LZ / 2 + LA / 2
    tip = LZ / 2 + LA
    for k in range(n_mc):
        st = t0_ns + round(k * 1e9 / mocap_rate)
        events.append((st, 0, "pose", T["geometry_msgs/msg/PoseStamped"](header=_header(st, "world"),
                                                                          pose=_pose((0, 0, 0)))))
        events.append((st, 1, "twist", T["geometry_msgs/msg/TwistStamped"](
            header=_header(st, "body"), twist=T["geometry_msgs/msg/Twist"](linear=_v3((0, 0, 0)),
                                                                           angular=_v3((0, 0, 0))))))
        events.append((st, 2, "markers", T["geometry_msgs/msg/PoseArray"](
            header=_header(st, "world"), poses=[_pose((0, 0, tip)), _pose((0, 0, mid))])))
    for k in range(n_ft):
        st = t0_ns + round(k * 1e9 / ft_rate)
        events.append((st, 3, "input_wrench", _wrench(st, "handle_ft", bias[:3], bias[3:])))
        events.append((st, 4, "measured", _wrench(st, "world", lam, (0, 0, 0))))
        events.append((st, 5, "truth", _wrench(st, "world", lam, (0, 0, 0))))
    events.sort(key=lambda e: (e[0], e[1]))
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {r: w.add_connection(TOPICS[r], TYPES[r], typestore=TS) for r in TOPICS if r not in omit}
        for log_ns, _, role, msg in events:
            if role in conns:
                w.write(conns[role], log_ns, TS.serialize_cdr(msg, TYPES[role]))
    return path


def write_empty_bag(path: Path, storage: str = "mcap") -> Path:
    """A bag with the input topics declared but no message at all."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        for r in ("pose", "twist", "markers", "input_wrench"):
            w.add_connection(TOPICS[r], TYPES[r], typestore=TS)
    return path


def data_file(bag: Path) -> Path:
    files = [p for p in bag.iterdir() if p.suffix in (".mcap", ".db3")]
    assert len(files) == 1, files
    return files[0]


def truncate_bag(bag: Path, keep_fraction: float = 0.5) -> Path:
    f = data_file(bag)
    data = f.read_bytes()
    f.write_bytes(data[: int(len(data) * keep_fraction)])
    return bag


def corrupt_bag(bag: Path, seed: int = 0) -> Path:
    """Overwrite the middle of the data file with random bytes."""
    f = data_file(bag)
    data = bytearray(f.read_bytes())
    rng = np.random.default_rng(seed)
    a, b = len(data) // 4, 3 * len(data) // 4
    data[a:b] = rng.integers(0, 256, size=b - a, dtype=np.uint8).tobytes()
    f.write_bytes(bytes(data))
    return bag


def run_cli(args, capsys):
    """Run ``flexmanip-replay`` in-process: (exit code, stdout, stderr)."""
    from flexmanip_estimator.replay.cli import main

    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def assert_one_line_error(rc, err, *words):
    """Exit 2 with exactly one line on stderr that names every word, and no traceback."""
    assert rc == 2, err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1, err
    assert "Traceback" not in err
    for w in words:
        assert w in lines[0], lines[0]
