"""Generator determinism, CLI, sqlite3 / world-twist paths on a short run (issue 9)."""

import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("mujoco")
pytest.importorskip("rosbags")
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_typestore

from flexmanip_estimator.sim import cli
from flexmanip_estimator.sim.config import SimSettings, preset
from flexmanip_estimator.sim.sensors import finite_difference_twist

PARAMS = Path(__file__).resolve().parents[2] / "config" / "paper_rig.yaml"


def _params(tmp_path: Path) -> Path:
    if PARAMS.exists():
        return PARAMS
    p = tmp_path / "p.yaml"
    p.write_text("contact_force_estimator:\n  ros__parameters:\n    body:\n      mass: 1.377\n")
    return p


def _raw(path: Path) -> list[tuple[str, int, bytes]]:
    with AnyReader([path], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


def _short(scenario: str, **kw) -> SimSettings:
    s = preset(scenario, duration=1.2, hands_off=0.4, ramp=0.3, settle_time=0.2, **kw)
    return s


def test_same_seed_identical_messages(tmp_path):
    p = _params(tmp_path)
    a = cli.generate(p, _short("occluded_noisy", seed=7), tmp_path / "a")
    b = cli.generate(p, _short("occluded_noisy", seed=7), tmp_path / "b")
    assert a["counts"] == b["counts"]
    ma, mb = _raw(tmp_path / "a"), _raw(tmp_path / "b")
    assert ma == mb and len(ma) > 1000
    assert (tmp_path / "a" / "a.db3").exists()               # sqlite3 for occluded_noisy
    c = cli.generate(p, _short("occluded_noisy", seed=8), tmp_path / "c")
    assert c["counts"] == a["counts"] and _raw(tmp_path / "c") != ma
    assert SimSettings.load(tmp_path / "a.sim.yaml").seed == 7
    assert (tmp_path / "a.params.yaml").exists()


def test_cli_mcap_world_twist(tmp_path):
    p = _params(tmp_path)
    out = tmp_path / "bag"
    rc = cli.main(["--params", str(p), "--scenario", "gentle", "--duration", "2.0", "--out", str(out),
                   "--storage", "mcap", "--seed", "3", "--twist-frame", "world", "--quiet"])
    assert rc == 0 and len(list(out.glob("*.mcap"))) == 1
    frames = {t for t, _, raw in _raw(out) if t == "/flexmanip/body/twist"}
    assert frames
    with AnyReader([out], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conn = [c for c in r.connections if c.topic == "/flexmanip/body/twist"]
        msg = next(r.deserialize(raw, c.msgtype) for c, _, raw in r.messages(connections=conn))
        assert msg.header.frame_id == "world"
    assert cli.main(["--params", str(p), "--scenario", "gentle", "--out", str(out), "--quiet"]) == 1  # exists


def test_cli_without_mujoco(monkeypatch, capsys, tmp_path):
    monkeypatch.setitem(sys.modules, "mujoco", None)
    rc = cli.main(["--params", "x.yaml", "--scenario", "gentle", "--out", str(tmp_path / "x")])
    err = capsys.readouterr().err
    assert rc == 2 and "MuJoCo is not installed" in err and len(err.strip().splitlines()) == 1


def test_finite_difference_twist_exact_for_constant_velocity():
    from scipy.spatial.transform import Rotation

    t = np.arange(40) / 240.0
    v = np.array([0.1, -0.2, 0.05])
    w_body = np.array([0.3, -0.1, 0.7])
    pos = t[:, None] * v
    quat = (Rotation.from_rotvec([0.2, 0.1, -0.3]) * Rotation.from_rotvec(t[:, None] * w_body)).as_quat()
    c, lin, ang = finite_difference_twist(t, pos, quat, 3, "world")
    np.testing.assert_allclose(lin, np.tile(v, (c.size, 1)), atol=1e-12)
    Rc = Rotation.from_quat(quat[c])
    np.testing.assert_allclose(ang, Rc.apply(np.tile(w_body, (c.size, 1))), atol=1e-9)
    c, lin_b, ang_b = finite_difference_twist(t, pos, quat, 3, "body")
    np.testing.assert_allclose(ang_b, np.tile(w_body, (c.size, 1)), atol=1e-9)
    np.testing.assert_allclose(Rc.apply(lin_b), lin, atol=1e-12)
