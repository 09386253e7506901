"""The replay's bulk read of the measured / true wrench records: the same as reading them one by one."""

from __future__ import annotations

import struct

import numpy as np

from flexmanip_estimator.estimation.interface import Input
from flexmanip_estimator.io.convert import MessageError
from flexmanip_estimator.io.feed import convert_any
from flexmanip_estimator.replay.run import _wrench_series


def _wrench(sec: int, nsec: int, frame: bytes, v: tuple[float, ...], enc: bytes = b"\x00\x01") -> bytes:
    o = "<" if enc == b"\x00\x01" else ">"
    f = frame + b"\x00"
    head = enc + b"\x00\x00" + struct.pack(o + "iII", sec, nsec, len(f)) + f
    pad = -(len(head) - 4) % 8
    return head + b"\x00" * pad + struct.pack(o + "6d", *v)


def _one_by_one(records: list[bytes]) -> tuple[np.ndarray, np.ndarray]:
    st, vals = [], []
    for r in records:
        try:
            c = convert_any(Input.WRENCH, r)
        except MessageError:
            continue
        st.append(c[0])
        vals.append(np.asarray(c[2], dtype=float))
    return np.asarray(st, dtype=np.int64).reshape(-1), np.asarray(vals, dtype=float).reshape(-1, 3)


def _no_fallback(inp: Input, data: bytes) -> None:
    raise ValueError("not CDR")


def test_bulk_equals_one_by_one() -> None:
    rng = np.random.default_rng(3)
    recs = [_wrench(100 + k, int(rng.integers(0, 10**9)), b"ref_ft", tuple(rng.normal(size=6) * 10.0 ** k % 7))
            for k in range(40)]
    recs[3] = _wrench(5, 7, b"other", (1.0, 2.0, 3.0, 4.0, 5.0, 6.0))               # another frame, same length
    recs[5] = _wrench(5, 7, b"a_longer_frame", (1.0, np.nan, -0.0, 4.0, 5.0, 6.0))   # another length
    recs[7] = _wrench(5, 7, b"ref_ft", (1.0, 2.0, 3.0, 4.0, 5.0, 6.0), enc=b"\x00\x00")  # big-endian
    recs[9] = recs[9][:20] + struct.pack("<I", 2_000_000_000) + recs[9][24:]        # nanosec out of range
    recs[11] = recs[11][:-8]                                                        # truncated
    recs[13] = recs[13][:16] + b"\xff\xfe" + recs[13][18:]                          # frame_id not UTF-8
    recs[15] = recs[15][:22] + b"\x01" + recs[15][23:]                              # no NUL
    recs.append(b"\x00\x01\x00\x00")                                                # shorter than a header
    got = _wrench_series(recs, _no_fallback)
    st, vals = _one_by_one(recs)
    assert got.stamps.dtype == np.int64 and got.stamps.tolist() == st.tolist()
    assert got.values.shape == vals.shape and got.values.tobytes() == vals.tobytes()
    assert len(st) == len(recs) - 5
    empty = _wrench_series([], _no_fallback)
    assert empty.stamps.shape == (0,) and empty.values.shape == (0, 3)
