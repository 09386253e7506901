"""The node's four input messages read straight from their serialized CDR bytes, and the estimate written as CDR.

rclpy's deserialization builds a Python message object field by field (~35 µs for a WrenchStamped
on a 2-core vehicle computer, docs/benchmark.md); the node needs eight numbers of it. With ``raw=True``
subscriptions rclpy hands over the bytes, and ``struct`` reads them in a few µs. No ROS import:
the replay reads the same bytes from a bag (rosbag2 stores the CDR as received).

Layout (OMG CDR, XCDR1 as ROS 2 serializes it): a 4-byte encapsulation header (``00 01``:
little-endian, ``00 00``: big-endian), then the fields, each aligned to its size counted from
the byte after the header. ``std_msgs/Header``: int32 sec, uint32 nanosec, string frame_id
(uint32 length including the NUL, the bytes, the NUL). Any other encapsulation, a truncated
buffer or a missing NUL raises :class:`CdrError`; the caller then falls back to rclpy's own
deserializer, which is the reference (``test/ros/test_cdr.py`` checks both agree on every field).
"""

from __future__ import annotations

import struct
from typing import Any

_NS = 1_000_000_000


class CdrError(ValueError):
    """Bytes that are not a plain-CDR message of the expected type."""


# per byte order: (header: sec, nanosec, frame_id length), 6 doubles, a sequence length, 7 doubles (a Pose)
_HDR = {enc: (struct.Struct(o + "iII"), struct.Struct(o + "6d"), struct.Struct(o + "I"), struct.Struct(o + "7d"))
        for enc, o in ((b"\x00\x01", "<"), (b"\x00\x00", ">"))}


def _header(data: bytes) -> tuple[tuple, int, int, str]:
    """(structs, stamp_ns, offset of the first field after the header (absolute), frame_id)."""
    st = _HDR.get(bytes(data[0:2]))
    if st is None:
        raise CdrError(f"unsupported CDR encapsulation {bytes(data[0:2]).hex()}")
    if len(data) < 16:
        raise CdrError("message shorter than a header")
    sec, nsec, n = st[0].unpack_from(data, 4)
    end = 16 + n
    if n < 1 or end > len(data) or data[end - 1] != 0:
        raise CdrError("bad frame_id string")
    if not 0 <= nsec < _NS:
        raise CdrError(f"nanosec {nsec} out of range")
    try:
        frame = bytes(data[16:end - 1]).decode()
    except UnicodeDecodeError as exc:
        raise CdrError(f"frame_id not UTF-8: {exc}") from None
    return st, sec * _NS + nsec, end, frame


def _align(off: int, k: int) -> int:
    """Absolute offset ``off`` aligned to ``k`` bytes counted from the payload start (byte 4)."""
    return off + (-(off - 4) % k)


def _doubles(data: bytes, s: struct.Struct, off: int) -> tuple[float, ...]:
    if off + s.size > len(data):
        raise CdrError("message truncated")
    return s.unpack_from(data, off)


def wrench(data: bytes) -> tuple[int, str, tuple[float, ...], int, int]:
    """geometry_msgs/WrenchStamped -> (stamp_ns, frame_id, (fx, fy, fz, mx, my, mz), sec, nanosec)."""
    st, t, off, frame = _header(data)
    v = _doubles(data, st[1], _align(off, 8))
    sec, nsec = divmod(t, _NS)
    return t, frame, v, sec, nsec


def pose(data: bytes) -> tuple[int, str, tuple[float, ...], tuple[float, ...]]:
    """geometry_msgs/PoseStamped -> (stamp_ns, frame_id, position (3), quaternion (x, y, z, w))."""
    st, t, off, frame = _header(data)
    off = _align(off, 8)
    v = _doubles(data, st[3], off)
    return t, frame, v[:3], v[3:]


def twist(data: bytes) -> tuple[int, str, tuple[float, ...], tuple[float, ...]]:
    """geometry_msgs/TwistStamped -> (stamp_ns, frame_id, linear (3), angular (3))."""
    st, t, off, frame = _header(data)
    v = _doubles(data, st[1], _align(off, 8))
    return t, frame, v[:3], v[3:]


def pose_array(data: bytes) -> tuple[int, str, list[tuple[float, float, float]]]:
    """geometry_msgs/PoseArray -> (stamp_ns, frame_id, the poses' positions)."""
    st, t, off, frame = _header(data)
    off = _align(off, 4)
    if off + 4 > len(data):
        raise CdrError("message truncated")
    (n,) = st[2].unpack_from(data, off)
    if n == 0:
        return t, frame, []
    off = _align(off + 4, 8)
    if off + 56 * n > len(data):
        raise CdrError(f"message truncated ({n} poses)")
    s = st[3]
    pts = []
    for i in range(n):
        v = s.unpack_from(data, off + 56 * i)
        pts.append(v[:3])
    return t, frame, pts


class WrenchWriter:
    """Serialized geometry_msgs/WrenchStamped with a fixed frame_id: only stamp and force change.

    Publishing these bytes (``Publisher.publish(bytes)``, rclpy's raw publish) skips rclpy's
    serialization of the message object; the torque is written as zero (the contract's estimate).
    """

    def __init__(self, frame_id: str) -> None:
        f = frame_id.encode() + b"\x00"
        self._head = struct.Struct("<iI")
        prefix = b"\x00\x01\x00\x00" + b"\x00" * 8 + struct.pack("<I", len(f)) + f
        pad = -(len(prefix) - 4) % 8
        self._off = len(prefix) + pad
        self._buf = bytearray(prefix + b"\x00" * pad + b"\x00" * 48)
        self._vec = struct.Struct("<3d")

    def pack(self, sec: int, nanosec: int, force: Any) -> bytes:
        """The message bytes for this stamp and force (3,) N."""
        buf = self._buf
        self._head.pack_into(buf, 4, sec, nanosec)
        self._vec.pack_into(buf, self._off, force[0], force[1], force[2])
        return bytes(buf)
