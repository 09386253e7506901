"""flexmanip-replay on tiny synthetic bags (test/replay_fixtures.py): metrics, outputs, exit codes."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")  # no rosdep key: pip install rosbags (README)

from helpers import replay_fixtures as fx

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    fx.write_params(d / "params.yaml")
    fx.write_bag(d / "rest_mcap", storage="mcap")
    fx.write_bag(d / "rest_sqlite", storage="sqlite3")
    return d


run = fx.run_cli
assert_one_line_error = fx.assert_one_line_error


@pytest.mark.parametrize("bag", ["rest_mcap", "rest_sqlite"])
def test_hanging_at_rest_error_is_zero(work, bag, capsys):
    out_json = work / f"{bag}.json"
    rc, out, err = run([work / bag, "--params", work / "params.yaml", "--json", out_json], capsys)
    assert rc == 0, err
    rep = json.loads(out_json.read_text())
    assert rep["bag"] == str(work / bag)
    assert rep["inputs"] == 1500
    assert rep["estimates"] >= 1400
    assert rep["seconds"] == pytest.approx(1.5, abs=0.01)
    # at rest and noise-free the state filter is exact but for the tare's end (the model was driven by the
    # running mean's deviation during the window): a few µN
    for ax in ("x", "y", "z", "norm"):
        for k in ("rmse", "max_abs", "p99_abs"):
            assert rep["error"][ax][k] < 1e-5, (ax, k, rep["error"][ax])
            assert rep["error_truth"][ax][k] < 1e-5
    # scored only after the tare window, against the fixture's measured force
    assert rep["scored_from_s"] == pytest.approx(0.5)
    assert rep["matched"] >= 900
    assert rep["measured_force"]["z"]["rms"] == pytest.approx(fx.MASS * fx.G, rel=1e-9)
    # the bias the tare found is reported
    np.testing.assert_allclose(rep["tare"]["bias"], fx.BIAS, atol=1e-9)
    assert "bias" in out and "model" in out and "naive" in out
    # the naive baseline is in the same report; at rest it is exact too
    assert rep["baselines"]["naive"]["error"]["z"]["rmse"] < 1e-6
    assert err == ""  # no progress bar when stderr is not a TTY


def test_tare_window_zero_keeps_the_bias(work, capsys):
    out_json = work / "notare.json"
    rc, _, err = run([work / "rest_mcap", "--params", work / "params.yaml", "--tare-window", "0",
                      "--json", out_json, "--no-baseline"], capsys)
    assert rc == 0, err
    rep = json.loads(out_json.read_text())
    assert rep["tare"]["bias"] == [0.0] * 6
    # the F/T z bias goes (almost) straight into lambda_z; the state filter's model also moves the body a
    # little with the biased wrench, which the mocap pulls back: within 1 %
    assert rep["error"]["z"]["rmse"] == pytest.approx(0.5, abs=5e-3)
    assert "baselines" not in rep


def test_plot_csv_and_out_bag(work, capsys):
    png, csv, ob = work / "rest.png", work / "rest.csv", work / "est_bag"
    rc, _, err = run([work / "rest_mcap", "--params", work / "params.yaml", "--plot", png, "--csv", csv,
                      "--out-bag", ob], capsys)
    assert rc == 0, err
    assert png.stat().st_size > 10_000
    rows = csv.read_text().splitlines()
    head = rows[0].split(",")
    assert head[:7] == ["stamp_ns", "t_s", "lam_x", "lam_y", "lam_z", "q", "alpha"]
    assert head[7:] == ["sigma_x", "sigma_y", "sigma_z"] + [f"cov_{a}{b}" for a in "xyz" for b in "xyz"]
    assert len(rows) - 1 >= 1400
    last = [float(v) for v in rows[-1].split(",")]
    assert last[4] == pytest.approx(-fx.MASS * fx.G, abs=1e-6)
    # λ's uncertainty: σ = √ of the covariance's diagonal, a symmetric positive 3 x 3, every row
    cov = np.array(last[10:19]).reshape(3, 3)
    np.testing.assert_allclose(cov, cov.T, atol=1e-15)
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    np.testing.assert_allclose(last[7:10], np.sqrt(np.diag(cov)), rtol=1e-8)
    assert all("" not in r.split(",") for r in rows[1:])
    from rosbags.highlevel import AnyReader

    with AnyReader([ob]) as r:
        topics = [c.topic for c in r.connections]
        assert topics == ["/flexmanip/contact_wrench/estimate", "/contact_force_estimator/estimate_sigma"]
        est = [m for m in r.messages() if m[0].topic == topics[0]]
        sig = [m for m in r.messages() if m[0].topic == topics[1]]
        assert len(est) == len(sig) == len(rows) - 1
        m = r.deserialize(est[-1][2], "geometry_msgs/msg/WrenchStamped")
        assert m.header.frame_id == "world"
        assert m.wrench.force.z == pytest.approx(-fx.MASS * fx.G, abs=1e-6)
        s = r.deserialize(sig[-1][2], "geometry_msgs/msg/Vector3Stamped")
        assert (s.header.stamp.sec, s.header.stamp.nanosec, s.header.frame_id) == (
            m.header.stamp.sec, m.header.stamp.nanosec, "world")
        assert [s.vector.x, s.vector.y, s.vector.z] == pytest.approx(last[7:10], rel=1e-8)


def test_json_uncertainty_and_the_naive_baseline_has_none(work, capsys):
    """The report's uncertainty: 3 x 3 covariances and σ for the model; null (with a note) for the naive baseline."""
    js = work / "unc.json"
    rc, _, err = run([work / "rest_mcap", "--params", work / "params.yaml", "--json", js], capsys)
    assert rc == 0, err
    rep = json.loads(js.read_text())
    u = rep["uncertainty"]
    for key in ("lam_cov_median", "lam_cov_last"):
        c = np.array(u[key])
        assert c.shape == (3, 3) and np.all(np.linalg.eigvalsh(c) > 0)
    assert all(u["sigma_median"][a] > 0 for a in "xyz")
    assert set(u["coverage_2sigma_truth"]) == {"x", "y", "z"}
    nv = rep["baselines"]["naive"]
    assert nv["uncertainty"] is None and "no covariance" in nv["uncertainty_note"]


def test_no_measured_topic_still_replays_to_csv(tmp_path, capsys):
    fx.write_params(tmp_path / "p.yaml")
    bag = fx.write_bag(tmp_path / "nomeas", omit=("measured", "truth"))
    csv, js = tmp_path / "est.csv", tmp_path / "est.json"
    rc, out, err = run([bag, "--params", tmp_path / "p.yaml", "--csv", csv, "--json", js], capsys)
    assert rc == 0, err
    assert len(csv.read_text().splitlines()) > 1400
    rep = json.loads(js.read_text())
    assert rep["error"] is None and rep["estimates"] > 1400
    assert "no measured" in out


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
@pytest.mark.parametrize("damage", ["truncate", "corrupt"])
def test_damaged_bag_exit_2_one_line(tmp_path, capsys, storage, damage):
    fx.write_params(tmp_path / "p.yaml")
    bag = fx.write_bag(tmp_path / "bag", storage=storage)
    (fx.truncate_bag if damage == "truncate" else fx.corrupt_bag)(bag)
    rc, _, err = run([bag, "--params", tmp_path / "p.yaml", "--no-baseline"], capsys)
    assert_one_line_error(rc, err, str(bag))


def test_empty_and_non_bags_exit_2(tmp_path, capsys):
    fx.write_params(tmp_path / "p.yaml")
    p = tmp_path / "p.yaml"
    empty = fx.write_empty_bag(tmp_path / "empty")
    rc, _, err = run([empty, "--params", p], capsys)
    assert_one_line_error(rc, err, "empty")
    rc, _, err = run([tmp_path / "nope", "--params", p], capsys)
    assert_one_line_error(rc, err, "does not exist")
    (tmp_path / "dir").mkdir()
    rc, _, err = run([tmp_path / "dir", "--params", p], capsys)
    assert_one_line_error(rc, err, "metadata.yaml")
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(os.urandom(4096))
    rc, _, err = run([junk, "--params", p], capsys)
    assert_one_line_error(rc, err)
    zero = tmp_path / "zero"
    zero.mkdir()
    (zero / "metadata.yaml").write_text("")
    rc, _, err = run([zero, "--params", p], capsys)
    assert_one_line_error(rc, err)


@pytest.mark.parametrize("role", ["pose", "input_wrench"])
def test_missing_input_topic_exit_2_names_it(tmp_path, capsys, role):
    fx.write_params(tmp_path / "p.yaml")
    bag = fx.write_bag(tmp_path / "bag", omit=(role,), seconds=0.3)
    rc, _, err = run([bag, "--params", tmp_path / "p.yaml"], capsys)
    assert_one_line_error(rc, err, fx.TOPICS[role])


@pytest.mark.parametrize("role", ["twist", "markers"])
def test_twist_and_markers_are_optional(tmp_path, capsys, role):
    """The state filter needs the pose and the input wrench; a twist or markers are extra evidence."""
    fx.write_params(tmp_path / "p.yaml")
    bag = fx.write_bag(tmp_path / "bag", omit=(role,), seconds=1.0)
    out_json = tmp_path / "o.json"
    rc, _, err = run([bag, "--params", tmp_path / "p.yaml", "--json", out_json, "--no-baseline"], capsys)
    assert rc == 0, err
    rep = json.loads(out_json.read_text())
    assert rep["estimates"] >= 0.9 * rep["inputs"]


def test_topic_names_come_from_the_params(tmp_path, capsys):
    fx.write_params(tmp_path / "p.yaml", fx.PARAMS_YAML + "    topics:\n      body_pose: /other/pose\n")
    bag = fx.write_bag(tmp_path / "bag", seconds=0.3)
    rc, _, err = run([bag, "--params", tmp_path / "p.yaml"], capsys)
    assert_one_line_error(rc, err, "/other/pose", "topics.body_pose")


def test_bad_params_file_exit_2(work, tmp_path, capsys):
    bad = tmp_path / "bad.yaml"
    bad.write_text("contact_force_estimator:\n  ros__parameters:\n    body:\n      mass: -1.0\n")
    rc, _, err = run([work / "rest_mcap", "--params", bad], capsys)
    assert_one_line_error(rc, err, "body.mass")
    rc, _, err = run([work / "rest_mcap", "--params", tmp_path / "missing.yaml"], capsys)
    assert_one_line_error(rc, err)
    bad.write_text("{{{ not yaml")
    rc, _, err = run([work / "rest_mcap", "--params", bad], capsys)
    assert_one_line_error(rc, err)


def test_console_script_entry_point_subprocess(work):
    """The real process: exit 2 and one line on stderr, no traceback, for a truncated bag."""
    bag = fx.write_bag(work / "trunc_sub", seconds=0.3)
    fx.truncate_bag(bag, 0.3)
    p = subprocess.run([sys.executable, "-m", "flexmanip_estimator.replay.cli", str(bag), "--params",
                        str(work / "params.yaml")], check=False, capture_output=True, text=True, cwd=REPO,
                       timeout=60)
    assert p.returncode == 2
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr


def test_offline_replay_does_not_import_rclpy(work):
    code = ("import sys; from flexmanip_estimator.replay.cli import main; "
            f"rc = main([{str(work / 'rest_mcap')!r}, '--params', {str(work / 'params.yaml')!r}, '--quiet']); "
            "assert rc == 0; assert 'rclpy' not in sys.modules, 'rclpy imported'; print('ok')")
    p = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, cwd=REPO,
                       timeout=60)
    assert p.returncode == 0 and "ok" in p.stdout, p.stderr


def test_through_node_on_the_resting_bag(work, capsys):
    """The live path end to end: node subprocess, discovery, ~/tare, play, record, compare."""
    out_json = work / "through_node.json"
    rc, out, err = run([work / "rest_mcap", "--params", work / "params.yaml", "--through-node", "--rate", "2",
                        "--no-baseline", "--json", out_json], capsys)
    assert rc == 0, err
    tn = json.loads(out_json.read_text())["through_node"]
    assert tn["published"]["input_wrench"] == 1500
    assert tn["estimates"] > 0 and tn["common"] == tn["estimates"] - tn["extra"]
    # a body at rest: whatever the scheduling, the node's estimates equal the offline ones
    assert tn["n_diff_over_1e-6"] == 0
    assert tn["error"]["z"]["max_abs"] < 1e-5  # see test_hanging_at_rest_error_is_zero
    assert tn["tare_answer"].startswith("tare started")
    assert tn["latency_s"]["n"] == tn["estimates"] and tn["latency_s"]["p50"] > 0
    assert tn["node_exit_code"] == 0
    assert "through the node" in out
