"""flexmanip_estimator.io.cdr against rclpy's own serializer: every field, every alignment, both byte orders."""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

pytest.importorskip("rclpy")
from geometry_msgs.msg import Pose, PoseArray, PoseStamped, TwistStamped, WrenchStamped
from rclpy.serialization import deserialize_message, serialize_message

from flexmanip_estimator.estimation.interface import Input
from flexmanip_estimator.io import cdr
from flexmanip_estimator.io.convert import MessageError
from flexmanip_estimator.io.feed import convert_any, convert_msg

FRAMES = ["", "w", "ab", "abc", "body", "world", "handle_ft", "frame_of_eight_", "x" * 31, "é"]


def _stamp(msg, sec: int, nsec: int) -> None:
    msg.header.stamp.sec, msg.header.stamp.nanosec = sec, nsec


@pytest.mark.parametrize("frame", FRAMES)
def test_wrench_twist_pose_fields_equal_rclpy(frame: str) -> None:
    rng = np.random.default_rng(len(frame))
    v = rng.normal(size=7).tolist()
    w = WrenchStamped()
    w.header.frame_id = frame
    _stamp(w, -3, 999_999_999)
    w.wrench.force.x, w.wrench.force.y, w.wrench.force.z = v[:3]
    w.wrench.torque.x, w.wrench.torque.y, w.wrench.torque.z = v[3:6]
    t, f, vals, sec, nsec = cdr.wrench(serialize_message(w))
    assert (t, f, vals, sec, nsec) == (-3 * 10**9 + 999_999_999, frame, tuple(v[:6]), -3, 999_999_999)

    tw = TwistStamped()
    tw.header.frame_id = frame
    _stamp(tw, 12, 5)
    tw.twist.linear.x, tw.twist.linear.y, tw.twist.linear.z = v[:3]
    tw.twist.angular.x, tw.twist.angular.y, tw.twist.angular.z = v[3:6]
    assert cdr.twist(serialize_message(tw)) == (12 * 10**9 + 5, frame, tuple(v[:3]), tuple(v[3:6]))

    p = PoseStamped()
    p.header.frame_id = frame
    _stamp(p, 2**31 - 1, 0)
    p.pose.position.x, p.pose.position.y, p.pose.position.z = v[:3]
    o = p.pose.orientation
    o.x, o.y, o.z, o.w = v[3:7]
    assert cdr.pose(serialize_message(p)) == ((2**31 - 1) * 10**9, frame, tuple(v[:3]), tuple(v[3:7]))


@pytest.mark.parametrize("n", [0, 1, 2, 5])
@pytest.mark.parametrize("frame", ["", "w", "world", "abcdefg"])
def test_pose_array_equals_the_converter_of_the_deserialized_message(n: int, frame: str) -> None:
    rng = np.random.default_rng(n)
    pa = PoseArray()
    pa.header.frame_id = frame
    _stamp(pa, 7, 123)
    for row in rng.normal(size=(n, 3)):
        ps = Pose()
        ps.position.x, ps.position.y, ps.position.z = row.tolist()
        ps.orientation.w = 1.0
        pa.poses.append(ps)
    if n:
        pa.poses[0].position.y = math.nan  # occluded
    data = serialize_message(pa)
    got = convert_any(Input.MARKERS, data)
    want = convert_msg(Input.MARKERS, deserialize_message(data, PoseArray))
    assert got[0] == want[0] and got[1] == want[1]
    assert got[2].shape == want[2].shape == (n, 3)
    np.testing.assert_array_equal(got[2], want[2])


def _big_endian(data: bytes, frame: str, doubles: int) -> bytes:
    """The same WrenchStamped/TwistStamped as big-endian CDR (what a big-endian publisher sends)."""
    sec, nsec = struct.unpack_from("<iI", data, 4)
    f = frame.encode() + b"\x00"
    head = b"\x00\x00\x00\x00" + struct.pack(">iII", sec, nsec, len(f)) + f
    head += b"\x00" * (-(len(head) - 4) % 8)
    off = len(data) - 8 * doubles
    vals = struct.unpack_from(f"<{doubles}d", data, off)
    return head + struct.pack(f">{doubles}d", *vals)


def test_big_endian_reads_the_same() -> None:
    w = WrenchStamped()
    w.header.frame_id = "handle_ft"
    _stamp(w, 5, 6)
    w.wrench.force.z = -13.5
    w.wrench.torque.x = 0.25
    le = serialize_message(w)
    assert cdr.wrench(_big_endian(le, "handle_ft", 6)) == cdr.wrench(le)


@pytest.mark.parametrize("bad", [b"", b"\x00\x01\x00\x00", b"\x00\x07\x00\x00" + b"\x00" * 80,
                                 b"\x00\x01\x00\x00" + struct.pack("<iII", 1, 2, 500) + b"x" * 20])
def test_garbage_raises_cdr_error_never_anything_else(bad: bytes) -> None:
    for fn in (cdr.wrench, cdr.pose, cdr.twist, cdr.pose_array):
        with pytest.raises(cdr.CdrError):
            fn(bad)


def test_truncated_and_unterminated_messages_are_refused() -> None:
    w = WrenchStamped()
    w.header.frame_id = "handle_ft"
    data = serialize_message(w)
    for cut in range(4, len(data)):
        with pytest.raises(cdr.CdrError):
            cdr.wrench(data[:cut])
    bad = bytearray(data)
    bad[16 + 9] = ord("x")  # the frame_id's NUL
    with pytest.raises(cdr.CdrError):
        cdr.wrench(bytes(bad))
    nsec = bytearray(data)
    struct.pack_into("<I", nsec, 8, 10**9)  # nanosec out of range
    with pytest.raises(cdr.CdrError):
        cdr.wrench(bytes(nsec))


def test_fallback_reads_what_cdr_does_not_and_garbage_is_a_message_error() -> None:
    w = WrenchStamped()
    w.header.frame_id = "handle_ft"
    w.wrench.force.x = 2.0
    data = serialize_message(w)
    calls = []

    def fallback(role, raw):
        calls.append(role)
        return deserialize_message(data, WrenchStamped)

    weird = b"\x00\x07" + data[2:]  # an encapsulation cdr.py does not read
    got = convert_any(Input.WRENCH, weird, fallback)
    assert calls == [Input.WRENCH] and tuple(got[2]) == (2.0, 0.0, 0.0)

    def broken(role, raw):
        raise RuntimeError("Failed to deserialize")

    with pytest.raises(MessageError):
        convert_any(Input.WRENCH, weird, broken)
    with pytest.raises(MessageError):
        convert_any(Input.WRENCH, b"\x01\x02")


def test_writer_bytes_deserialize_to_the_estimate() -> None:
    for frame in ("world", "w", "", "map_frame"):
        wr = cdr.WrenchWriter(frame)
        for sec, nsec, lam in ((1, 2, (0.5, -1.25, -13.6)), (2**31 - 1, 999_999_999, (1e300, -0.0, math.pi))):
            msg = deserialize_message(wr.pack(sec, nsec, lam), WrenchStamped)
            assert (msg.header.stamp.sec, msg.header.stamp.nanosec, msg.header.frame_id) == (sec, nsec, frame)
            f, t = msg.wrench.force, msg.wrench.torque
            assert (f.x, f.y, f.z) == lam and (t.x, t.y, t.z) == (0.0, 0.0, 0.0)
