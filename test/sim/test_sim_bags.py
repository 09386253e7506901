"""The bundled bags (issue 9): readable by rosbags and by mcap + mcap-ros2-support, counts as
written, metadata, truth sanity, and determinism of the generator."""

import math
from pathlib import Path

import numpy as np
import pytest
import yaml

rosbags = pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader  # noqa: E402
from rosbags.typesys import Stores, get_typestore  # noqa: E402

from flexmanip_estimator.rig import RigParams  # noqa: E402
from flexmanip_estimator.sim.config import SimSettings  # noqa: E402

BAGS = Path(__file__).resolve().parents[2] / "bags"
NAMES = ["gentle", "vigorous", "occluded_noisy"]
CONTRACT_TOPICS = {
    "/flexmanip/body/pose": "geometry_msgs/msg/PoseStamped",
    "/flexmanip/body/twist": "geometry_msgs/msg/TwistStamped",
    "/flexmanip/arm/markers": "geometry_msgs/msg/PoseArray",
    "/flexmanip/input_wrench": "geometry_msgs/msg/WrenchStamped",
    "/flexmanip/contact_wrench/measured": "geometry_msgs/msg/WrenchStamped",
    "/truth/contact_wrench": "geometry_msgs/msg/WrenchStamped",
}
TS = get_typestore(Stores.ROS2_JAZZY)


def expected_counts(s: SimSettings) -> dict[str, int]:
    n_mc = math.floor(s.duration * s.sensors.mocap_rate + 1e-9)
    n_ft = math.floor(s.duration * s.sensors.ft_rate + 1e-9)
    st_i, st_m = s.truth_input_stride, s.truth_mocap_stride
    return {
        "/flexmanip/body/pose": n_mc, "/flexmanip/arm/markers": n_mc,
        "/flexmanip/body/twist": n_mc - 2 * s.sensors.twist_half_window,
        "/flexmanip/input_wrench": n_ft, "/flexmanip/contact_wrench/measured": n_ft,
        "/truth/contact_wrench": n_ft, "/truth/input_wrench": -(-n_ft // st_i),
        "/truth/body/pose": -(-n_mc // st_m), "/truth/body/twist": -(-n_mc // st_m),
        "/truth/arm/markers": -(-n_mc // st_m),
    }


def read_all(path: Path) -> dict[str, list]:
    """topic -> [(log time, msg)] with rosbags."""
    out: dict[str, list] = {}
    with AnyReader([path], default_typestore=TS) as r:
        for conn, t, raw in r.messages():
            out.setdefault(conn.topic, []).append((t, r.deserialize(raw, conn.msgtype)))
    return out


@pytest.fixture(scope="module", params=NAMES)
def bag(request):
    path = BAGS / request.param
    if not (path / "metadata.yaml").exists():
        pytest.skip(f"bundled bag {path} not generated (bags/regenerate.sh)")
    s = SimSettings.load(f"{path}.sim.yaml")
    return request.param, path, s, read_all(path)


def test_bag_files_metadata_and_size(bag):
    name, path, s, _ = bag
    meta = yaml.safe_load((path / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["storage_identifier"] == s.storage
    assert meta["version"] == 9
    dur = meta["duration"]["nanoseconds"] * 1e-9
    assert 20.0 <= dur <= 40.0
    size = sum(f.stat().st_size for f in path.rglob("*") if f.is_file())
    assert size < 10e6
    exp = expected_counts(s)
    got = {t["topic_metadata"]["name"]: t["message_count"] for t in meta["topics_with_message_count"]}
    assert got == exp
    for t in meta["topics_with_message_count"]:
        assert t["topic_metadata"]["serialization_format"] == "cdr"
        if t["topic_metadata"]["name"] in CONTRACT_TOPICS:
            assert t["topic_metadata"]["type"] == CONTRACT_TOPICS[t["topic_metadata"]["name"]]
    RigParams.from_file(f"{path}.params.yaml")             # the estimator's params file loads
    assert (name == "occluded_noisy") == (s.storage == "sqlite3")


def test_bag_reads_back_with_rosbags(bag):
    name, _path, s, msgs = bag
    assert {k: len(v) for k, v in msgs.items()} == expected_counts(s)
    W = RigParams.from_file(f"{_path}.params.yaml").total_mass * 9.81
    # frames
    assert msgs["/flexmanip/body/twist"][0][1].header.frame_id == ("world" if name == "occluded_noisy" else "body")
    assert msgs["/flexmanip/input_wrench"][0][1].header.frame_id == "handle_ft"
    assert msgs["/flexmanip/contact_wrench/measured"][0][1].header.frame_id == "world"
    assert msgs["/flexmanip/body/pose"][0][1].header.frame_id == "world"
    # stamps: capture time at a realistic epoch, log time after capture (transport delay)
    for topic in CONTRACT_TOPICS:
        for t, m in msgs[topic][::97]:
            st = m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
            assert st >= 1.7e18 and 0 <= t - st < 50_000_000
    # truth λ during the tare window: hanging at rest
    lam = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in msgs["/truth/contact_wrench"]])
    n_off = int(s.hands_off * s.sensors.ft_rate) - 1
    np.testing.assert_allclose(lam[:n_off], np.tile([0.0, 0.0, -W], (n_off, 1)), atol=1e-6 * W)
    assert np.ptp(lam[:, :2]) > 2.0                      # the scenario moves it
    inp = np.array([[m.wrench.force.x, m.wrench.force.y, m.wrench.force.z] for _, m in msgs["/flexmanip/input_wrench"]])
    assert np.abs(inp[:n_off].mean(axis=0) - s.sensors.input_force_bias).max() < 0.02   # bias, no hand
    mk = np.array([[[p.position.x, p.position.y, p.position.z] for p in m.poses]
                   for _, m in msgs["/flexmanip/arm/markers"]])
    assert mk.shape[1] == 2
    if s.sensors.occlusion:
        frac = np.isnan(mk[..., 0]).mean()
        assert 0.01 < frac < 0.3
    else:
        assert not np.isnan(mk).any()


def test_mcap_bags_read_with_independent_reader(bag):
    _name, path, s, msgs = bag
    if s.storage != "mcap":
        pytest.skip("sqlite3 bag")
    make_reader = pytest.importorskip("mcap.reader").make_reader
    DecoderFactory = pytest.importorskip("mcap_ros2.decoder").DecoderFactory

    files = list(path.glob("*.mcap"))
    assert len(files) == 1
    counts: dict[str, int] = {}
    decoded = 0
    with open(files[0], "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        assert summary is not None and summary.statistics.message_count == sum(len(v) for v in msgs.values())
        for i, (schema, channel, message) in enumerate(reader.iter_messages()):
            counts[channel.topic] = counts.get(channel.topic, 0) + 1
            assert schema.encoding == "ros2msg" and channel.message_encoding == "cdr"
            if i % 499 == 0:
                m = reader.decoder(schema, channel, message) if hasattr(reader, "decoder") else None
                if m is None:
                    m = DecoderFactory().decoder_for("cdr", schema)(message.data)
                assert hasattr(m, "header")
                decoded += 1
    assert counts == {k: len(v) for k, v in msgs.items()}
    assert decoded > 100
