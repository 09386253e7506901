"""``output_frame``: the estimate in world axes (default) or in body axes, λ_body = Rᵀ λ (issue 22, item 4)."""

from __future__ import annotations

import sys
import time
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import yaml

from flexmanip_estimator.params import SPECS, ParamError, defaults, load_params_file, params_section
from flexmanip_estimator.ros.frames import OutputFrame

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / "bags" / "gentle"
PLAY_S = 3.0


def _rotation(deg: float, axis: int) -> np.ndarray:
    c, s = np.cos(np.radians(deg)), np.sin(np.radians(deg))
    i, j = [k for k in range(3) if k != axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_parameter_is_read_only_with_two_choices() -> None:
    spec = SPECS["output_frame"]
    assert spec.default == "world" and spec.read_only and spec.choices == ("world", "body")
    with pytest.raises(ParamError, match="output_frame"):
        spec.check("sensor")


def test_world_publishes_lambda_as_it_is() -> None:
    out = OutputFrame(defaults())
    lam = [0.1, -0.2, -13.5]
    assert out.frame_id == "world" and out.force(SimpleNamespace(body_rotation=None), lam) is lam


def test_body_rotates_by_the_estimates_own_rotation() -> None:
    values = {**defaults(), "output_frame": "body", "frames.body": "drone1/base_link"}
    out = OutputFrame(values)
    R = _rotation(30.0, 0) @ _rotation(-50.0, 2)
    lam = np.array([0.3, -1.2, -13.4])
    got = out.force(SimpleNamespace(body_rotation=R), lam.tolist())
    assert out.frame_id == "drone1/base_link"
    assert np.allclose(got, R.T @ lam, atol=1e-12)
    with pytest.raises(ValueError, match="no body rotation"):
        out.force(SimpleNamespace(body_rotation=None), lam.tolist())


class _Spy:
    """The replay's Estimator, keeping each estimate's body rotation by stamp."""

    def __init__(self, est: object) -> None:
        self._est = est
        self.R: dict[int, np.ndarray] = {}

    def __getattr__(self, name: str) -> object:
        return getattr(self._est, name)

    def on_wrench(self, *args: object) -> object:
        res = self._est.on_wrench(*args)
        if getattr(res, "body_rotation", None) is not None:
            self.R[int(res.stamp_ns)] = np.array(res.body_rotation)
        return res


@pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="bundled bag gentle missing")
def test_live_body_axes_are_R_transpose_of_the_offline_world_estimate(tmp_path: Path) -> None:
    """The first seconds of bags/gentle through the node with ``output_frame: body``; the same inputs offline.

    A fixed mocap lag above the transport delays makes node and replay use the same samples (as the
    acceptance test does), so the body-axes force must be Rᵀ λ of the offline estimate to float precision.
    """
    pytest.importorskip("rclpy")
    pytest.importorskip("rosbags")
    from rosbags.typesys import Stores, get_typestore

    from flexmanip_estimator.replay import core
    from flexmanip_estimator.replay.bag import INPUT_ROLES, REQUIRED_ROLES, BagReader, role_topics
    from flexmanip_estimator.replay.run import make_estimator
    from flexmanip_estimator.replay.through_node import NodeProcess, Player
    from flexmanip_estimator.rig import RigParams

    doc = yaml.safe_load((ROOT / "bags" / "gentle.params.yaml").read_text(encoding="utf-8"))
    section = params_section(doc)
    section["output_frame"] = "body"
    section.setdefault("estimator", {})["mocap_lag"] = 0.04
    # reliable and deep: on a loaded machine a lost input would make the node's filter differ from the replay's
    section["qos"] = {"inputs": "reliable", "depth": 5000, "estimate_depth": 5000}
    pfile = tmp_path / "body.yaml"
    pfile.write_text(yaml.safe_dump(doc), encoding="utf-8")
    params = load_params_file(pfile)

    spy = _Spy(make_estimator(RigParams.from_params(params), params))
    data = core.run_replay(BAG, params, tare_window_s=0.0, until_s=PLAY_S, estimators={"model": spy})
    model = data.tracks["model"]
    offline = {int(s): model.lam[i] for i, s in enumerate(model.stamps)}
    assert len(spy.R) == len(offline) > 1000

    topics = role_topics(params, None, None)
    with BagReader(BAG, topics) as reader:
        info = reader.info(REQUIRED_ROLES)
        roles = tuple(r for r in INPUT_ROLES if r in info.topics)
        msgs = list(reader.raw_messages(roles, stop_ns=info.start_ns + round(PLAY_S * 1e9)))
    cmd = [sys.executable, "-m", "flexmanip_estimator.ros.node", "--ros-args", "--params-file", str(pfile)]
    player = Player(topics, str(params["topics.estimate"]))
    try:
        with NodeProcess(cmd, 40.0) as proc:
            rec = player.connect(proc)
            player.play(msgs, 0.5, proc, False)  # half speed: the same estimates, less load
            rec.settle(len(offline), 2.0)
            time.sleep(0.1)
    finally:
        player.close()
    ts = get_typestore(Stores.ROS2_JAZZY)
    live = [ts.deserialize_cdr(b, "geometry_msgs/msg/WrenchStamped") for _, b in rec.rx]
    assert live, "no estimate from the node"
    assert {m.header.frame_id for m in live} == {"body"}
    common = 0
    worst = 0.0
    for m in live:
        st = m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec
        if st not in offline:
            continue
        common += 1
        f = np.array([m.wrench.force.x, m.wrench.force.y, m.wrench.force.z])
        worst = max(worst, float(np.abs(f - spy.R[st].T @ offline[st]).max()))
    print(f"\n{common} of {len(offline)} offline estimates live; max |f - Rᵀλ| {worst:.3g} N")
    assert common >= 0.99 * len(offline), f"{common} of {len(offline)} estimates in common"
    assert worst < 1e-6, f"body-axes force differs from Rᵀ λ by up to {worst:.3g} N"
    # the bag's body is tilted: body and world axes differ, or the test would prove nothing
    tilt = max(float(np.degrees(np.arccos(np.clip(R[2, 2], -1, 1)))) for R in spy.R.values())
    assert tilt > 2.0, tilt


def test_through_node_runs_the_node_in_world_axes(tmp_path: Path) -> None:
    """--through-node compares with the offline λ in world: a body-axes params file is run as world."""
    pytest.importorskip("rclpy")
    from flexmanip_estimator.replay.through_node import _world_axes_copy

    src = tmp_path / "p.yaml"
    src.write_text(yaml.safe_dump({"/**": {"ros__parameters": {"output_frame": "body", "body": {"mass": 2.0}}}}))
    copy = _world_axes_copy(src)
    try:
        values = load_params_file(copy)
        assert values["output_frame"] == "world" and values["body.mass"] == 2.0
    finally:
        copy.unlink()


def test_sigma_in_the_published_axes() -> None:
    """~/estimate_sigma's σ: √diag of lam_cov in world, of Rᵀ Σ R in body axes; None without a usable covariance."""
    C = np.array([[4e-4, 1e-4, 0.0], [1e-4, 9e-4, -2e-4], [0.0, -2e-4, 2.5e-3]])
    R = _rotation(90.0, 2)  # body x = world y
    est = SimpleNamespace(lam_cov=C, body_rotation=R, lam_cov_fresh=True)
    world = OutputFrame(defaults())
    np.testing.assert_allclose(world.sigma(est), np.sqrt(np.diag(C)))
    body = OutputFrame({**defaults(), "output_frame": "body"})
    np.testing.assert_allclose(body.sigma(est), [0.03, 0.02, 0.05])  # σ_y, σ_x, σ_z of world
    assert world.sigma(SimpleNamespace(lam_cov=None)) is None  # the naive baseline: no σ
    assert world.sigma(SimpleNamespace(lam_cov=C, lam_cov_fresh=False)) is None
    assert world.sigma(SimpleNamespace(lam_cov=np.full((3, 3), np.nan), lam_cov_fresh=True)) is None
    assert body.sigma(SimpleNamespace(lam_cov=C, body_rotation=None, lam_cov_fresh=True)) is None
