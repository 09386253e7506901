"""Issue 8 on ``flexmanip-replay``: bad bags exit 2 with one line; bad messages inside a good bag are
validated exactly as in the node (counted by reason, no NaN out); hostile strings stay data.
"""

from __future__ import annotations

import json
import math
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("rosbags")

from helpers import replay_fixtures as fx
from helpers.robust_stream import CORRUPTIONS, KINDS, NS, T0, corrupt, rig_stream
from rosbags.rosbag2 import StoragePlugin, Writer
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

REPO = Path(__file__).resolve().parents[2]
T = fx.T
TS = fx.TS
ROLE = {"pose": "pose", "twist": "twist", "markers": "markers", "wrench": "input_wrench"}
# the rig of test_robust_estimator is the contract's default rig (link.mass 0.0152, P_C [0, 0, 0.307])
PARAMS = """\
contact_force_estimator:
  ros__parameters:
    max_input_age: 0.05
"""


run = fx.run_cli
one_line_exit_2 = fx.assert_one_line_error


def rb_msg(t: int, kind: str, payload):
    """(stamp, kind, payload) -> a rosbags message."""
    if kind == "pose":
        frame = payload[2] if len(payload) > 2 else "world"
        q = tuple(float(v) for v in payload[1])
        return T["geometry_msgs/msg/PoseStamped"](header=fx._header(t, frame), pose=fx._pose(payload[0], q))
    if kind == "twist":
        return T["geometry_msgs/msg/TwistStamped"](header=fx._header(t, payload[0]), twist=T["geometry_msgs/msg/Twist"](
            linear=fx._v3(payload[1]), angular=fx._v3(payload[2])))
    if kind == "markers":
        P, frame = payload if isinstance(payload, tuple) else (payload, "world")
        return T["geometry_msgs/msg/PoseArray"](header=fx._header(t, frame), poses=[fx._pose(p) for p in P])
    return fx._wrench(t, payload[0], payload[1], payload[2])


def write_events(path: Path, events, storage: str = "mcap") -> Path:
    """events: (log_ns, stamp_ns, kind, payload), written in log-time order."""
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(path, version=9, storage_plugin=plugin) as w:
        conns = {k: w.add_connection(fx.TOPICS[ROLE[k]], fx.TYPES[ROLE[k]], typestore=TS) for k in KINDS}
        for log_ns, st, kind, payload in sorted(events, key=lambda e: e[0]):
            w.write(conns[kind], log_ns, TS.serialize_cdr(rb_msg(st, kind, payload), fx.TYPES[ROLE[kind]]))
    return path


def fuzz_bag_events(seed: int, seconds: float, p_bad: float, loop: bool = True):
    rng = np.random.default_rng(seed)
    out = []
    last = dict.fromkeys(KINDS, T0)
    t1 = T0 + round(seconds * NS)
    for t, kind, payload in rig_stream(T0, t1):
        if T0 + round(0.3 * NS) < t and rng.random() < p_bad:
            c = corrupt(kind, t, payload, str(rng.choice(CORRUPTIONS)), last[kind], rng)
            if c is not None:
                st = min(c[0], t + 100 * NS)  # int32 seconds on the wire
                out.append((t, st, kind, c[1]))
        else:
            out.append((t, t, kind, payload))
        last[kind] = t
    if loop:  # the recording loops: the same stamps again, later in log time
        off = t1 - T0 + 10 * 1_000_000
        out += [(t + off, t, kind, payload) for t, kind, payload in rig_stream(T0, T0 + round(0.5 * NS))]
    return out


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    """The module's folder (params file, bags), removed after its last test (a teardown, not a test: any order)."""
    d = tmp_path_factory.mktemp("robust_replay")
    (d / "p.yaml").write_text(PARAMS)
    yield d
    shutil.rmtree(d, ignore_errors=True)


# ------------------------------------------------------------------------------------ bad bags
@pytest.mark.parametrize("claimed,real", [("sqlite3", "mcap"), ("mcap", "sqlite3")])
def test_wrong_storage_in_metadata_exit_2(work, capsys, claimed, real):
    bag = fx.write_bag(work / f"claims_{claimed}", seconds=0.2, storage=real)
    meta = bag / "metadata.yaml"
    meta.write_text(meta.read_text().replace(f"storage_identifier: {real}", f"storage_identifier: {claimed}"))
    rc, _, err = run([bag, "--params", work / "p.yaml"], capsys)
    one_line_exit_2(rc, err, str(bag))


def _custom_typestore():
    ts = get_typestore(Stores.ROS2_JAZZY)
    ts.register(get_types_from_msg("float64 x\nstring note\n", "acme_msgs/msg/Foo"))
    return ts


@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_input_topic_with_unknown_type_exit_2(work, capsys, storage):
    ts = _custom_typestore()
    bag = work / f"unknown_{storage}"
    plugin = StoragePlugin.MCAP if storage == "mcap" else StoragePlugin.SQLITE3
    with Writer(bag, version=9, storage_plugin=plugin) as w:
        conns = {}
        for k in KINDS:
            if k == "pose":
                conns[k] = w.add_connection(fx.TOPICS["pose"], "acme_msgs/msg/Foo", typestore=ts)
            else:
                conns[k] = w.add_connection(fx.TOPICS[ROLE[k]], fx.TYPES[ROLE[k]], typestore=TS)
        for t, kind, payload in rig_stream(T0, T0 + round(0.1 * NS)):
            if kind == "pose":
                w.write(conns[kind], t, ts.serialize_cdr(ts.types["acme_msgs/msg/Foo"](x=1.0, note="n"),
                                                         "acme_msgs/msg/Foo"))
            else:
                w.write(conns[kind], t, TS.serialize_cdr(rb_msg(t, kind, payload), fx.TYPES[ROLE[kind]]))
    if storage == "sqlite3":  # and no definition of it in the bag at all
        db = next(bag.glob("*.db3"))
        with sqlite3.connect(db) as con:
            con.execute("delete from message_definitions where topic_type like 'acme%'")
    rc, _, err = run([bag, "--params", work / "p.yaml"], capsys)
    one_line_exit_2(rc, err, fx.TOPICS["pose"], "acme_msgs/msg/Foo")


def test_extra_topic_of_unknown_type_is_ignored(work, capsys):
    ts = _custom_typestore()
    bag = work / "extra_unknown"
    with Writer(bag, version=9, storage_plugin=StoragePlugin.SQLITE3) as w:
        conns = {k: w.add_connection(fx.TOPICS[ROLE[k]], fx.TYPES[ROLE[k]], typestore=TS) for k in KINDS}
        extra = w.add_connection("/acme/foo", "acme_msgs/msg/Foo", typestore=ts)
        for t, kind, payload in rig_stream(T0, T0 + round(0.3 * NS)):
            w.write(conns[kind], t, TS.serialize_cdr(rb_msg(t, kind, payload), fx.TYPES[ROLE[kind]]))
            if kind == "wrench":
                w.write(extra, t, ts.serialize_cdr(ts.types["acme_msgs/msg/Foo"](x=1.0, note="n"),
                                                   "acme_msgs/msg/Foo"))
    with sqlite3.connect(next(bag.glob("*.db3"))) as con:
        con.execute("delete from message_definitions where topic_type like 'acme%'")
    js = work / "extra.json"
    rc, _, err = run([bag, "--params", work / "p.yaml", "--json", js, "--quiet", "--no-baseline",
                      "--tare-window", "0"], capsys)
    assert rc == 0, err
    assert json.loads(js.read_text())["estimates"] > 250


@pytest.mark.parametrize("damage", ["half", "header_only", "empty_file", "metadata_cut", "metadata_garbage"])
def test_truncated_bags_exit_2_subprocess(work, damage):
    """The console entry point (a real process): exit 2, one line, no traceback."""
    bag = fx.write_bag(work / f"trunc_{damage}", seconds=0.3)
    data = fx.data_file(bag)
    meta = bag / "metadata.yaml"
    if damage == "half":
        fx.truncate_bag(bag, 0.5)
    elif damage == "header_only":
        data.write_bytes(data.read_bytes()[:64])
    elif damage == "empty_file":
        data.write_bytes(b"")
    elif damage == "metadata_cut":
        meta.write_text(meta.read_text()[: len(meta.read_text()) // 2])
    else:
        meta.write_text("rosbag2_bagfile_information: !!python/object/apply:os.system ['touch /tmp/flexmanip_pwn']\n")
    p = subprocess.run([sys.executable, "-m", "flexmanip_estimator.replay.cli", str(bag), "--params",
                        str(work / "p.yaml"), "--no-baseline"], check=False, capture_output=True, text=True,
                       cwd=REPO, timeout=60)
    assert p.returncode == 2, p.stderr
    assert len(p.stderr.strip().splitlines()) == 1 and "Traceback" not in p.stderr, p.stderr
    assert not Path("/tmp/flexmanip_pwn").exists()


# ------------------------------------------------------------------ bad messages in a good bag
@pytest.mark.parametrize("storage", ["mcap", "sqlite3"])
def test_fuzzed_bag_replays_with_every_rejection_counted(work, capsys, storage):
    ev = fuzz_bag_events(5, 2.0, 0.2)
    bag = write_events(work / f"fuzz_{storage}", ev, storage)
    js, csv = work / f"fuzz_{storage}.json", work / f"fuzz_{storage}.csv"
    rc, _, err = run([bag, "--params", work / "p.yaml", "--json", js, "--csv", csv, "--quiet",
                        "--tare-window", "0"], capsys)
    assert rc == 0, err
    rep = json.loads(js.read_text())
    lam = np.array([[float(x) for x in row.split(",")[2:5]] for row in csv.read_text().splitlines()[1:]])
    assert len(lam) == rep["estimates"] > 1000
    assert np.isfinite(lam).all()
    counters = rep["counters"]  # the estimator's counters: every input's rejections by reason
    print(f"\nreplay of a fuzzed {storage} bag: {rep['inputs']} wrenches, {rep['estimates']} estimates; "
          f"wrench rejections {rep['rejections']}; all rejections by reason "
          f"{ {k: v for k, v in counters.items() if v and not k.endswith(('_accepted', 'estimates'))} }")
    for reason in ("bad_frame", "non_finite", "too_large", "bad_quaternion", "bad_markers", "out_of_order",
                   "duplicate", "future_stamp", "time_reset"):
        assert counters.get(reason, 0) > 0, (reason, counters)
    assert counters["pose_rejected"] > 0 and counters["markers_rejected"] > 0
    # every message in a wrong frame (pose and markers too, as in the node) is refused and counted
    assert counters["bad_frame"] == n_bad_frames(ev)


def n_bad_frames(events) -> int:
    ok = {"pose": ("world",), "markers": ("world",), "twist": ("body", "world"), "wrench": ("handle_ft",)}
    n = 0
    for _, _, kind, payload in events:
        frame = {"pose": lambda p: p[2], "markers": lambda p: p[1]}.get(kind, lambda p: p[0])(payload)
        n += frame not in ok[kind]
    return n


def test_replay_and_pure_core_agree_on_frames(work, capsys):
    """Only the frames are wrong: pose in 'map', markers in 'camera': no estimate at all, all counted."""
    ev = []
    for t, kind, payload in rig_stream(T0, T0 + round(0.5 * NS)):
        if kind == "pose":
            payload = (payload[0], payload[1], "map")  # noqa: PLW2901
        elif kind == "markers":
            payload = (payload[0], "camera")  # noqa: PLW2901
        ev.append((t, t, kind, payload))
    bag = write_events(work / "frames", ev)
    js = work / "frames.json"
    rc, _, err = run([bag, "--params", work / "p.yaml", "--json", js, "--quiet", "--tare-window", "0",
                      "--no-baseline"], capsys)
    assert rc == 0, err
    rep = json.loads(js.read_text())
    assert rep["estimates"] == 0
    n_pose = sum(1 for e in ev if e[2] == "pose")
    assert rep["counters"]["bad_frame"] == 2 * n_pose
    assert set(rep["rejections"]) <= {"no_pose", "no_markers"}


def test_hostile_strings_stay_data(work, capsys, tmp_path):
    """Frame ids that look like shell, paths or format strings: rejected as bad_frame, nothing executed."""
    marker = tmp_path / "pwned"
    hostile = [f"$(touch {marker})", f"`touch {marker}`", f"; touch {marker}", "../../../../etc/passwd",
               "%s%s%n{0}{__class__}", "\x1b[2J", "x" * 100_000, f"{marker}"]
    ev = []
    for i, (t, kind, payload) in enumerate(rig_stream(T0, T0 + round(0.3 * NS))):
        h = hostile[i % len(hostile)]
        if kind == "twist":
            payload = (h, payload[1], payload[2])  # noqa: PLW2901
        elif kind == "wrench" and i % 3 == 0:
            payload = (h, payload[1], payload[2])  # noqa: PLW2901
        elif kind == "pose" and i % 2 == 0:
            payload = (payload[0], payload[1], h)  # noqa: PLW2901
        ev.append((t, t, kind, payload))
    bag = write_events(work / "hostile", ev)
    js = work / "hostile.json"
    rc, out, err = run([bag, "--params", work / "p.yaml", "--json", js, "--tare-window", "0"], capsys)
    assert rc == 0, err
    assert not marker.exists()
    rep = json.loads(js.read_text())
    assert rep["counters"]["bad_frame"] > 0
    assert len(out) < 20_000  # the 100 kB frame id is not echoed


def test_bag_loop_resets_and_resumes(work, capsys):
    ev = [(t, t, k, p) for t, k, p in rig_stream(T0, T0 + round(1.5 * NS))]
    off = round(1.5 * NS) + 5 * 1_000_000
    ev += [(t + off, t, k, p) for t, k, p in rig_stream(T0, T0 + round(1.0 * NS))]
    bag = write_events(work / "loop", ev)
    js, csv = work / "loop.json", work / "loop.csv"
    rc, _, err = run([bag, "--params", work / "p.yaml", "--json", js, "--csv", csv, "--quiet", "--tare-window",
                      "0", "--no-baseline"], capsys)
    assert rc == 0, err
    rep = json.loads(js.read_text())
    assert rep["counters"]["time_reset"] == 1
    rows = [r.split(",") for r in csv.read_text().splitlines()[1:]]
    stamps = [int(r[0]) for r in rows]
    assert len([s for s in stamps if s < T0 + NS]) > 1900  # both passes produced estimates
    assert all(math.isfinite(float(x)) for r in rows for x in r[2:5])
