"""Alignment lags make the estimate independent of the order in which topics arrive.

Live, mocap (3-8 ms late) and F/T (< 1 ms late) interleave differently from run to run; with lags
above the transport delays, every estimate uses exactly the same samples, so the live node and
the bag replay agree to the last bit.
"""

from pathlib import Path

import numpy as np
import pytest

from flexmanip_estimator.baselines.fit import FitEstimator
from flexmanip_estimator.estimation.estimator import Estimate, Estimator
from flexmanip_estimator.io import convert
from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.rig import RigParams

BAG = Path(__file__).resolve().parents[2] / "bags" / "gentle"
TOPICS = {"/flexmanip/body/pose": "pose", "/flexmanip/body/twist": "twist",
          "/flexmanip/arm/markers": "markers", "/flexmanip/input_wrench": "wrench"}


def _stream(seconds: float):
    rosbags = pytest.importorskip("rosbags.highlevel")
    from rosbags.typesys import Stores, get_typestore

    out = []
    with rosbags.AnyReader([BAG], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        cons = [c for c in r.connections if c.topic in TOPICS]
        t0 = None
        for con, t, raw in r.messages(connections=cons):
            t0 = t if t0 is None else t0
            if t - t0 > seconds * 1e9:
                break
            out.append((t, TOPICS[con.topic], r.deserialize(raw, con.msgtype)))
    return out


def _run(stream, params, tare=0.0, cls=Estimator):
    rig = RigParams.from_params(params)
    est = cls(rig, params)
    if tare:
        est.tare(tare)  # the bag's F/T has a bias: the replay's default, a model fed the bias drifts between fixes
    conv = {"pose": convert.pose_from_msg, "twist": convert.twist_from_msg,
            "markers": convert.markers_from_msg, "wrench": convert.wrench_from_msg}
    call = {"pose": est.on_pose, "twist": est.on_twist, "markers": est.on_markers, "wrench": est.on_wrench}
    out = {}
    for _, kind, msg in stream:
        res = call[kind](*conv[kind](msg))
        if isinstance(res, Estimate):
            out[res.stamp_ns] = res.lam.copy()
    return out


def _jittered(stream):
    rng = np.random.default_rng(0)
    # A different arrival order: every mocap message up to 3 ms later than logged (each topic stays FIFO).
    last: dict[str, int] = {}
    moved = []
    for t, kind, m in stream:
        t2 = t + (int(rng.uniform(0, 3e6)) if kind != "wrench" else 0)
        t2 = max(t2, last.get(kind, 0) + 1)
        last[kind] = t2
        moved.append((t2, kind, m))
    return sorted(moved, key=lambda x: x[0])


LAGS = {
    "fit": ({}, {"estimator.lag_pose": 0.015, "estimator.lag_twist": 0.035, "estimator.lag_markers": 0.015}),
    "filter": ({"estimator.mocap_lag": 0.0}, {"estimator.mocap_lag": 0.025}),  # above the twist's delay
}


@pytest.mark.skipif(not BAG.exists(), reason="bundled bag missing")
@pytest.mark.parametrize("state", ["filter", "fit"])
def test_lags_make_estimates_independent_of_arrival_order(state):
    stream = _stream(2.5)
    jittered = _jittered(stream)
    params = load_params_file(BAG.parent / "gentle.params.yaml")
    no_lag, lag = LAGS[state]
    cls = FitEstimator if state == "fit" else Estimator
    base = _run(stream, dict(params, **no_lag), cls=cls)
    other = _run(jittered, dict(params, **no_lag), cls=cls)
    common = sorted(set(base) & set(other))
    diff0 = max(np.abs(base[k] - other[k]).max() for k in common)
    assert diff0 > 1e-6, "without lags the arrival order must matter (else this test proves nothing)"

    lagged = dict(params, **lag)
    a, b = _run(stream, lagged, cls=cls), _run(jittered, lagged, cls=cls)
    assert set(a) == set(b) and len(a) > 1500
    assert max(np.abs(a[k] - b[k]).max() for k in a) == 0.0


@pytest.mark.skipif(not BAG.exists(), reason="bundled bag missing")
def test_measured_lag_keeps_estimates_close_whatever_the_arrival_order():
    """The default (estimator.mocap_lag < 0): the lag follows the measured delays, so two arrival orders
    give (almost) the same estimates although their delays differ by up to 3 ms."""
    stream = _stream(2.5)
    params = load_params_file(BAG.parent / "gentle.params.yaml")
    a, b = _run(stream, params, 0.5), _run(_jittered(stream), params, 0.5)
    common = sorted(set(a) & set(b))
    assert len(common) > 0.98 * max(len(a), len(b))
    diff = max(np.abs(a[k] - b[k]).max() for k in common)
    print(f"max |difference| {diff * 1e3:.2f} mN over {len(common)} estimates")
    assert diff < 0.05
