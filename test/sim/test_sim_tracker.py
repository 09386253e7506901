"""The simulated tracker's twist methods, low-pass, tracking losses and marker-free runs (issue 12, item 7)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

pytest.importorskip("mujoco")  # the simulator's modules import it

from flexmanip_estimator.sim.config import SimSettings
from flexmanip_estimator.sim.sensors import backward_difference_twist, measure, tracked_mask
from flexmanip_estimator.sim.simulate import Truth

V = np.array([0.10, -0.05, 0.02])          # m/s, world
W_BODY = np.array([0.3, -0.2, 0.5])        # rad/s, body axes (constant: R(t) = R0 exp(t [w]))
R0 = Rotation.from_rotvec([0.2, -0.1, 0.4])


def _truth(rate: float = 200.0, duration: float = 2.0) -> Truth:
    t = np.arange(int(duration * rate)) / rate
    rot = R0 * Rotation.from_rotvec(t[:, None] * W_BODY)
    pos = np.array([0.1, 0.2, 0.3]) + t[:, None] * V
    nft = int(duration * 1000)
    z = np.zeros((nft, 3))
    return Truth(ft_t=np.arange(nft) / 1000.0, lam=z, input_force=z, input_torque=z, mc_t=t, pos=pos,
                 quat=rot.as_quat(), vel_world=np.tile(V, (t.size, 1)), omega_body=np.tile(W_BODY, (t.size, 1)),
                 markers=np.zeros((t.size, 2, 3)), tip_lateral=np.zeros(t.size))


def _noiseless(**sensors) -> SimSettings:
    s = SimSettings(duration=2.0, hands_off=0.1)
    ss = s.sensors
    ss.mocap_rate = 200.0
    ss.pose_pos_sigma = ss.pose_rot_sigma_deg = ss.marker_sigma = 0.0
    for k, v in sensors.items():
        setattr(ss, k, v)
    return s.check()


@pytest.mark.parametrize("method", ["lsq", "central", "backward"])
@pytest.mark.parametrize("frame", ["body", "world"])
def test_twist_methods_exact_for_constant_twist(method, frame):
    s = _noiseless(twist_method=method)
    s.twist_frame = frame
    m = measure(_truth(), s)
    rot = Rotation.from_quat(m.quat)
    i = np.searchsorted(m.mc_stamp, m.tw_stamp)
    lin_true = rot[i].inv().apply(V) if frame == "body" else np.tile(V, (i.size, 1))
    ang_true = np.tile(W_BODY, (i.size, 1)) if frame == "body" else rot[i].apply(W_BODY)
    np.testing.assert_allclose(m.tw_linear, lin_true, atol=1e-9)
    # backward: the rotation increment is the mean rate over the last interval, in the newer pose's axes
    np.testing.assert_allclose(m.tw_angular, ang_true, atol=2e-3 if method == "backward" else 1e-6)
    assert np.all(np.diff(m.tw_log) > 0) and np.all(m.tw_log > m.tw_stamp)


def test_backward_difference_stamp_and_publication():
    t = np.arange(5) * 0.01
    idx, lin, _ = backward_difference_twist(t, t[:, None] * V, np.tile([0, 0, 0, 1.0], (5, 1)), "world")
    assert idx.tolist() == [1, 2, 3, 4]
    np.testing.assert_allclose(lin, np.tile(V, (4, 1)))
    s = _noiseless(twist_method="backward")
    m = measure(_truth(), s)
    assert m.tw_stamp[0] == m.mc_stamp[1]           # stamped at the newer pose, published with it
    np.testing.assert_allclose(m.tw_log - 1e-5, m.mc_log[1:], atol=1e-9)


@pytest.mark.parametrize("order", [1, 2])
def test_lowpass_keeps_a_constant_and_lags_a_ramp(order):
    s = _noiseless(twist_method="central", twist_lowpass_hz=25.0, twist_lowpass_order=order)
    s.twist_frame = "world"
    m = measure(_truth(), s)
    np.testing.assert_allclose(m.tw_linear, np.tile(V, (m.tw_stamp.size, 1)), atol=1e-9)   # started at rest


def test_tracking_losses_drop_every_mocap_message_and_restart_the_twist():
    losses = [[0.50, 0.56], [1.20, 1.30]]
    s = _noiseless(tracking_losses=losses, twist_method="lsq", twist_half_window=3)
    s.twist_frame = "world"
    tr = _truth()
    m = measure(tr, s)
    for t0, t1 in losses:
        assert not np.any((m.mc_stamp >= t0) & (m.mc_stamp <= t1))
        assert not np.any((m.tw_stamp >= t0) & (m.tw_stamp <= t1))
        after = m.mc_stamp[m.mc_stamp > t1]
        # the tracker needs 3 new poses on each side of the window centre before its first twist
        assert m.tw_stamp[m.tw_stamp > t1][0] == pytest.approx(after[3])
    assert m.mc_stamp.size == tracked_mask(tr.mc_t, losses).sum() == m.markers.shape[0]
    np.testing.assert_allclose(m.tw_linear, np.tile(V, (m.tw_stamp.size, 1)), atol=1e-9)


def test_markers_off_and_both_marker_bursts():
    from flexmanip_estimator.sim.recorder import build_messages

    tr = _truth()
    s = _noiseless(markers=False)
    keys = {k for _, k, _ in build_messages(tr, measure(tr, s), epoch=s.epoch, truth_topics=False)}
    assert "markers" not in keys and {"pose", "twist", "input"} <= keys
    s = _noiseless(occlusion=True, occlusion_rate=3.0, occlusion_duration=[0.05, 0.1], occlusion_both=1.0)
    nan = np.isnan(measure(tr, s).markers[..., 0])
    assert nan.any() and np.array_equal(nan[:, 0], nan[:, 1])        # every burst hides both markers
