"""The rig hanging at rest under the stand, fed to an Estimator (mocap at 240 Hz, F/T at 1 kHz)."""

from __future__ import annotations

import numpy as np

MS = 1_000_000
FRAME = "handle_ft"


def hanging_markers(rig):
    root = rig.link_root
    return np.array([root + np.array([0, 0, s]) for s in rig.marker_arclengths])


def feed_rest(est, rig, t0_ms=0, t1_ms=1000, *, pose=True, noise=0.0, rng=None, bias=None):
    """Hanging at rest: mocap at 240 Hz (stamps k/240 s), F/T at 1 kHz; returns the wrench results."""
    out = []
    mocap_ns = [round(k * 1e9 / 240) for k in range(int(t0_ms * 0.24), int(t1_ms * 0.24) + 2)]
    mocap_ns = [t for t in mocap_ns if t0_ms * MS <= t < t1_ms * MS]
    j = 0
    P = hanging_markers(rig)
    f0 = np.zeros(3) if bias is None else bias[:3]
    m0 = np.zeros(3) if bias is None else bias[3:]
    for t in range(t0_ms * MS, t1_ms * MS, MS):
        while j < len(mocap_ns) and mocap_ns[j] <= t:
            tm = mocap_ns[j]
            if pose:
                assert est.on_pose(tm, np.zeros(3), np.array([0.0, 0, 0, 1])) is None
            est.on_twist(tm, "body", np.zeros(3), np.zeros(3))
            pts = P if noise == 0.0 else P + rng.normal(0, noise, P.shape)
            est.on_markers(tm, pts)
            j += 1
        out.append(est.on_wrench(t, FRAME, f0.copy(), m0.copy()))
    return out
