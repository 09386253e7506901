"""convert.py: duck-typed message -> numpy (rclpy and rosbags messages share field names)."""

import math
from types import SimpleNamespace as NS

import numpy as np

from flexmanip_estimator.io.convert import (
    frame_id,
    markers_from_msg,
    pose_from_msg,
    stamp_ns,
    twist_from_msg,
    wrench_from_msg,
)


def _hdr(sec, nsec, frame="world"):
    return NS(stamp=NS(sec=sec, nanosec=nsec), frame_id=frame)


def _v(x, y, z):
    return NS(x=x, y=y, z=z)


def test_stamp_ns_exact_for_large_times():
    assert stamp_ns(_hdr(1_700_000_000, 999_999_999)) == 1_700_000_000_999_999_999
    assert stamp_ns(_hdr(0, 1)) == 1


def test_pose_twist_wrench_markers():
    pose = NS(header=_hdr(3, 5), pose=NS(position=_v(1.0, 2.0, 3.0), orientation=NS(x=0.0, y=0.0, z=0.6, w=0.8)))
    t, p, q = pose_from_msg(pose)
    assert t == 3_000_000_005
    np.testing.assert_array_equal(p, [1, 2, 3])
    np.testing.assert_array_equal(q, [0, 0, 0.6, 0.8])
    assert frame_id(pose) == "world"

    tw = NS(header=_hdr(1, 0, "body"), twist=NS(linear=_v(0.1, 0.2, 0.3), angular=_v(-1.0, 0.0, 2.0)))
    t, fid, lin, ang = twist_from_msg(tw)
    assert (t, fid) == (1_000_000_000, "body")
    np.testing.assert_array_equal(lin, [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(ang, [-1, 0, 2])

    wr = NS(header=_hdr(2, 7, "handle_ft"), wrench=NS(force=_v(1, 2, 3), torque=_v(4, 5, 6)))
    t, fid, f, m = wrench_from_msg(wr)
    assert (t, fid) == (2_000_000_007, "handle_ft")
    assert f.dtype == float
    np.testing.assert_array_equal(np.concatenate((f, m)), [1, 2, 3, 4, 5, 6])

    nan = math.nan
    pa = NS(header=_hdr(4, 0), poses=[NS(position=_v(0.1, 0.2, 0.3), orientation=None),
                                       NS(position=_v(nan, nan, nan), orientation=None)])
    t, pts = markers_from_msg(pa)
    assert pts.shape == (2, 3)
    np.testing.assert_array_equal(pts[0], [0.1, 0.2, 0.3])
    assert np.isnan(pts[1]).all()
    _, empty = markers_from_msg(NS(header=_hdr(4, 0), poses=[]))
    assert empty.shape == (0, 3)


def test_rosbags_messages():
    typesys = __import__("pytest").importorskip("rosbags.typesys")
    ts = typesys.get_typestore(typesys.Stores.ROS2_JAZZY)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, P, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]
    Pose = T["geometry_msgs/msg/Pose"]
    hdr = Header(stamp=Time(sec=12, nanosec=345), frame_id="handle_ft")
    w = T["geometry_msgs/msg/WrenchStamped"](header=hdr, wrench=T["geometry_msgs/msg/Wrench"](
        force=V3(x=1.0, y=2.0, z=3.0), torque=V3(x=4.0, y=5.0, z=6.0)))
    t, fid, f, m = wrench_from_msg(w)
    assert (t, fid) == (12_000_000_345, "handle_ft")
    np.testing.assert_array_equal(np.concatenate((f, m)), [1, 2, 3, 4, 5, 6])
    pa = T["geometry_msgs/msg/PoseArray"](header=hdr, poses=[
        Pose(position=P(x=0.0, y=0.0, z=0.3), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)),
        Pose(position=P(x=math.nan, y=math.nan, z=math.nan), orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0))])
    _, pts = markers_from_msg(pa)
    assert pts[0, 2] == 0.3 and np.isnan(pts[1]).all()
    ps = T["geometry_msgs/msg/PoseStamped"](header=hdr, pose=Pose(position=P(x=1.0, y=0.0, z=0.0),
                                                                    orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0)))
    assert pose_from_msg(ps)[2][3] == 1.0
    tw = T["geometry_msgs/msg/TwistStamped"](header=hdr, twist=T["geometry_msgs/msg/Twist"](
        linear=V3(x=1.0, y=0.0, z=0.0), angular=V3(x=0.0, y=0.0, z=2.0)))
    assert twist_from_msg(tw)[3][2] == 2.0


def test_converter_cost():
    import time

    wr = NS(header=_hdr(2, 7, "handle_ft"), wrench=NS(force=_v(1.0, 2.0, 3.0), torque=_v(4.0, 5.0, 6.0)))
    n = 5000
    t0 = time.perf_counter()
    for _ in range(n):
        wrench_from_msg(wr)
    dt = (time.perf_counter() - t0) / n
    print(f"wrench_from_msg {dt * 1e6:.1f} us")
    assert dt < 50e-6
