"""Issue 8 against the live node (``python -m flexmanip_estimator.ros.node``, a subprocess, private DDS domain).

* a fuzzed mixture of good and bad messages over DDS: the node stays alive, publishes no non-finite
  estimate, and shows the rejections by reason in /diagnostics;
* wrong frame ids on every input: rejected, one warning per topic;
* a publisher process that is killed (SIGKILL) and comes back: estimates resume (recovery measured);
* bursts of 10x the sensor rate: the node stays alive, keeps publishing sound estimates, and accounts
  for every wrench it received (published or dropped by reason).

The rig is the consistent swinging rig of helpers/robust_stream.py (as in test_robust_estimator.py).
"""

from __future__ import annotations

import math
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
from helpers.ros import wait_for

rclpy = pytest.importorskip("rclpy")

from helpers.player import EST_TOPIC, REL, REL_HW, STATUS, TOPICS, LiveNode, Player  # noqa: E402
from helpers.robust_stream import (  # noqa: E402
    CORRUPTIONS,
    KINDS,
    NS,
    T0,
    corrupt,
    deliver,
    fresh,
    rig_stream,
)
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.qos import QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402

from flexmanip_estimator.estimation.estimator import REASONS, Rejection  # noqa: E402

ROOT = Path(__file__).resolve().parents[2]

# Every node of this file has its own topics and hardware_id (REL, REL_HW: helpers/player.py).
PARAMS_RELIABLE = f"""\
contact_force_estimator:
  ros__parameters:
    topics:
      body_pose: {REL}{TOPICS["pose"]}
      body_twist: {REL}{TOPICS["twist"]}
      markers: {REL}{TOPICS["markers"]}
      input_wrench: {REL}{TOPICS["wrench"]}
      estimate: {REL}{EST_TOPIC}
    qos:
      inputs: reliable
      depth: 5000
      estimate_depth: 5000
    diagnostics:
      period: 0.25
      hardware_id: {REL_HW}
    log:
      throttle: 0.5
"""
BURST = f"/b{os.getpid()}"  # the burst node's own topics: the two nodes of this file never hear each other
BURST_HW = f"burst{os.getpid()}"
PARAMS_SENSOR = f"""\
contact_force_estimator:
  ros__parameters:
    diagnostics:
      period: 0.25
      hardware_id: {BURST_HW}
    log:
      throttle: 0.5
    topics:
      body_pose: {BURST}{TOPICS["pose"]}
      body_twist: {BURST}{TOPICS["twist"]}
      markers: {BURST}{TOPICS["markers"]}
      input_wrench: {BURST}{TOPICS["wrench"]}
      estimate: {BURST}{EST_TOPIC}
"""


@pytest.fixture(scope="module")
def ros():
    rclpy.init()
    ex = SingleThreadedExecutor()
    th = threading.Thread(target=ex.spin, daemon=True)
    th.start()
    yield ex
    ex.shutdown()
    rclpy.try_shutdown()


def start(ros, tmp_path_factory, params_text: str, qos, name: str, prefix: str = REL, hw: str = REL_HW):
    params = tmp_path_factory.mktemp(name) / "params.yaml"
    params.write_text(params_text)
    node = LiveNode(params)
    player = Player(name, qos, prefix, hw)
    ros.add_node(player)
    assert wait_for(player.matched, 30.0), "node did not come up:\n" + node.text()
    return node, player


@pytest.fixture(scope="module")
def reliable(ros, tmp_path_factory):
    node, player = start(ros, tmp_path_factory, PARAMS_RELIABLE,
                         QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE), "robust_player")
    yield node, player
    rc = node.stop()
    ros.remove_node(player)
    player.destroy_node()
    assert rc == 0, node.text()
    assert "Traceback" not in node.text(), node.text()


def fuzz_events(seed: int, t0: int, seconds: float, p_bad: float):
    """The rig stream with random corruptions (bounded future jumps: int32 seconds on the wire)."""
    rng = np.random.default_rng(seed)
    out = []
    last = dict.fromkeys(KINDS, t0)
    for t, kind, payload in rig_stream(t0, t0 + round(seconds * NS)):
        if rng.random() < p_bad:
            how = str(rng.choice(CORRUPTIONS))
            c = corrupt(kind, t, payload, how, last[kind], rng)
            if c is not None:
                tt, pl = c
                if tt - t > 100 * NS:
                    tt = t + 100 * NS
                out.append((tt, kind, pl))
        else:
            out.append((t, kind, payload))
        last[kind] = t
    return out


def _finite_estimates(ests):
    bad = [e for e in ests if not all(math.isfinite(v) for v in e[2])]
    assert not bad, f"{len(bad)} non-finite estimates on {EST_TOPIC}: {bad[:3]}"
    assert all(e[3] == "world" for e in ests)


def test_live_fuzz_mixture(reliable):
    node, player = reliable
    t0 = T0 + 10 * NS
    good = rig_stream(t0 - round(0.3 * NS), t0)
    events = fuzz_events(8, t0, 2.5, p_bad=0.25)
    # the same sequence through the pure core, for the expected reasons
    tail = rig_stream(t0 + round(2.5 * NS), t0 + round(3.0 * NS))  # good input returns
    ref = fresh()
    ref_reasons: dict[str, int] = {}
    ref_stamps: set[int] = set()
    for i, ev in enumerate(good + events + tail):
        r = deliver(ref, *ev)
        if isinstance(r, Rejection) and i < len(good) + len(events):
            ref_reasons[r.reason] = ref_reasons.get(r.reason, 0) + 1
        elif r is not None and not isinstance(r, Rejection):
            ref_stamps.add(ev[0])
    wall0 = time.monotonic()
    n = player.play(good + events)
    wall_tail = time.monotonic()
    player.play(tail)
    ok = wait_for(lambda: player.estimates_after(wall_tail), 5.0)
    # every estimate the pure core makes, or the wait ends (reliable QoS: a loaded node is late, not lossy)
    wait_for(lambda: ref_stamps <= {e[0] for e in player.estimates_after(wall0)}, 10.0)
    if os.environ.get("ROBUST_DEBUG"):
        Path(os.environ["ROBUST_DEBUG"]).write_text(repr(player.diag_after(0.0)) + "\n" + node.text())
    assert ok, "no estimate after good input returned"  # two diagnostics periods
    assert node.alive(), node.text()
    ests = player.estimates_after(wall0)
    _finite_estimates(ests)
    n_wrench_good = sum(1 for ev in good + events + tail if ev[1] == "wrench")
    d = player.recent_diag()
    est_status = d["estimator"][2]
    counters = {k[len("counter."):]: int(v) for k, v in est_status.items() if k.startswith("counter.")}
    rejected = {}
    for kind in KINDS:
        for k, v in d[STATUS[kind]][2].items():
            if k.startswith("rejected."):
                rejected[(kind, k[len("rejected."):])] = int(v)
    dropped = {k[len("dropped."):]: int(v) for k, v in est_status.items() if k.startswith("dropped.")}
    live_stamps = {e[0] for e in ests}
    missing, extra = ref_stamps - live_stamps, live_stamps - ref_stamps
    print(f"\nlive fuzz: {n + len(tail)} messages published, {len(ests)} estimates received "
          f"(pure core on the same sequence: {len(ref_stamps)}; {len(missing)} of its stamps missing, "
          f"{len(extra)} extra); "
          f"pure-core reference rejections {dict(sorted(ref_reasons.items()))}")
    print(f"live fuzz /diagnostics counters: { {r: counters.get(r) for r in REASONS if counters.get(r)} }")
    print(f"live fuzz /diagnostics per-input rejected: {rejected}; wrench dropped: {dropped}")
    # rejections visible by reason: every reason the pure core found (>= 3 times) shows in /diagnostics
    for reason, cnt in ref_reasons.items():
        if cnt >= 3:
            assert counters.get(reason, 0) > 0, (reason, counters)
    assert sum(counters.get(r, 0) for r in REASONS) > 0.5 * sum(ref_reasons.values())
    # the node estimates where the pure core does (measured 2026-12-18: 2927 = 2927, none missing, none extra;
    # 1 % allowed: over DDS the topics interleave differently from the sequence, which can move a staleness edge)
    assert len(ref_stamps) > 2000 and len(missing) <= 0.01 * len(ref_stamps), (len(missing), n_wrench_good)
    assert len(extra) <= 0.01 * len(ref_stamps), len(extra)
    assert "estimator raised" not in node.text(), node.text()


def test_wrong_frame_rejected_and_warned_once_per_topic(reliable):
    node, player = reliable
    t0 = T0 + 20 * NS
    ev = rig_stream(t0, t0 + round(0.5 * NS))
    bad = []
    for t, kind, payload in ev:
        if kind == "pose":
            payload = (payload[0], payload[1], "map")  # noqa: PLW2901
        elif kind == "markers":
            payload = (payload[0], "camera")  # noqa: PLW2901
        elif kind == "twist":
            payload = ("imu", payload[1], payload[2])  # noqa: PLW2901
        else:
            payload = ("world", payload[1], payload[2])  # noqa: PLW2901
        bad.append((t, kind, payload))
    n_out = len(node.output)
    wall0 = time.monotonic()
    player.play(bad)
    time.sleep(0.8)
    assert node.alive(), node.text()
    assert not player.estimates_after(wall0 + 0.2), "estimates from wrong-frame inputs"
    d = player.recent_diag()
    for kind in KINDS:
        vals = d[STATUS[kind]][2]
        assert int(vals.get("rejected.bad_frame", 0)) > 0, (kind, vals)
    # once per topic over the node's life (the fuzz before this test had wrong frames too)
    lines = [ln for ln in node.output if "frame" in ln and "WARN" in ln]
    print(f"\nwrong-frame warnings ({len(node.output) - n_out} log lines during this test):\n" + "".join(lines))
    for kind in KINDS:
        topic_lines = [ln for ln in lines if TOPICS[kind] in ln]
        assert len(topic_lines) == 1, (kind, topic_lines)
    # and back to good input: estimates resume
    t1 = t0 + round(0.5 * NS)
    wall1 = time.monotonic()
    player.play(rig_stream(t1, t1 + round(0.3 * NS)))
    assert wait_for(lambda: player.estimates_after(wall1), 5.0)


def test_time_jump_back_resets_and_says_so(reliable):
    """A bag loop / sim-time reset: the node resets the filters, logs it, counts it, and estimates resume."""
    node, player = reliable
    t0 = T0 + 40 * NS
    player.play(rig_stream(t0, t0 + round(0.5 * NS)))
    time.sleep(0.6)
    d = player.recent_diag()
    resets0 = int(d["estimator"][2]["time_resets"])
    n_out = len(node.output)
    wall = time.monotonic()
    t_loop = t0 - 3 * NS
    player.play(rig_stream(t_loop, t_loop + round(0.5 * NS)))
    got = wait_for(lambda: [e for e in player.estimates_after(wall) if e[0] < t0], 5.0)
    assert got, "no estimate after the time jump back"
    time.sleep(0.6)
    d = player.recent_diag()
    assert int(d["estimator"][2]["time_resets"]) == resets0 + 1
    assert "jumped back" in d["estimator"][2]["last_reset"]
    said = [ln for ln in node.output[n_out:] if "reset" in ln and ("WARN" in ln or "INFO" in ln)]
    assert said, "the node did not say that it reset"
    print(f"\ntime jump back 3.5 s: first estimate {(got[0][0] - t_loop) / NS * 1e3:.1f} ms (stamp time) after the "
          f"jump; the node said: {said[0].strip()[:200]}")
    _finite_estimates(player.estimates_after(wall))


PUBLISHER_CODE = r"""
import sys, time
sys.path.insert(0, sys.argv[1])
import rclpy
from rclpy.qos import QoSProfile, ReliabilityPolicy
from helpers.player import Player, TOPICS, to_msg
from helpers.robust_stream import rig_state, FT, KINDS, NS, T0
from helpers.ros import wait_for
import numpy as np
rclpy.init()
p = Player("robust_publisher_" + sys.argv[2], QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE),
           sys.argv[3], sys.argv[4])
assert wait_for(lambda: all(x.get_subscription_count() > 0 for x in p.pubs.values()), 30.0)
log = open(sys.argv[5], "w", buffering=1, encoding="ascii")  # line-buffered: each stamp written as it is sent
print("FIRST", time.time_ns(), flush=True)
k_ft = k_mc = 0
w0 = time.monotonic()
while True:
    due_ft, due_mc = w0 + k_ft / 1000.0, w0 + k_mc / 240.0
    due = min(due_ft, due_mc)
    now = time.monotonic()
    if due > now:
        time.sleep(min(due - now, 0.002))
        continue
    t = time.time_ns()
    s = rig_state((t - T0) / NS)
    if due_mc <= due_ft:
        k_mc += 1
        p.pubs["pose"].publish(to_msg(t, "pose", (s.Ro, s.quat, "world")))
        p.pubs["twist"].publish(to_msg(t, "twist", ("body", s.V, s.w)))
        p.pubs["markers"].publish(to_msg(t, "markers", (s.markers, "world")))
    else:
        k_ft += 1
        p.pubs["wrench"].publish(to_msg(t, "wrench", (FT, np.zeros(3), np.zeros(3))))
        log.write(f"{t}\n")
"""


def _publisher(tag: str, stamps: Path):
    """The publishing process; it writes each input wrench's stamp to ``stamps`` as it sends it."""
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    p = subprocess.Popen([sys.executable, "-c", PUBLISHER_CODE, str(ROOT / "test"), tag, REL, REL_HW, str(stamps)],
                         cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    line = p.stdout.readline()
    assert line.startswith("FIRST"), line + p.stdout.read() if p.poll() is not None else line
    return p, int(line.split()[1])


def test_publisher_killed_and_back(reliable, tmp_path):
    """SIGKILL the publishing process mid-stream; a new one starts 1 s later: estimates resume."""
    node, player = reliable
    a, first_a = _publisher("a", tmp_path / "a.stamps")
    try:
        assert wait_for(lambda: player.estimates_after(time.monotonic() - 0.2), 10.0), node.text()
        time.sleep(0.5)
    finally:
        a.send_signal(signal.SIGKILL)
        a.wait(5.0)
    time.sleep(1.0)
    # Without input, no estimate: none for a wrench the killed publisher did not send. (Not "none arrives 0.3 s
    # after the kill": beside a busy process the node still drained a queued wrench 0.97 s after it.) The log is
    # written just after each publish, so the one wrench sent as the kill came may be missing from it.
    sent = {int(x) for x in (tmp_path / "a.stamps").read_text().split()}
    est_a = [e[0] for e in player.estimates_after(0.0) if e[0] >= first_a]  # the estimates of publisher a's wrenches
    unsent = [st for st in est_a if st not in sent]
    assert len(est_a) == len(set(est_a)), "an estimate published twice"
    assert len(unsent) <= 1 and all(st > max(sent) for st in unsent), (
        f"estimates without input: {unsent[:3]} (last sent stamp {max(sent)})")
    b, first_ns = _publisher("b", tmp_path / "b.stamps")
    t_back = time.monotonic()
    try:
        got = wait_for(lambda: [e for e in player.estimates_after(t_back - 1.0) if e[0] >= first_ns], 10.0)
        assert got, "no estimate after the publisher came back:\n" + node.text()[-2000:]
        rec_stamp = (got[0][0] - first_ns) / NS
        time.sleep(0.5)
        later = [e for e in player.estimates_after(t_back) if e[0] >= first_ns]
        _finite_estimates(later)
        d = player.recent_diag()
        resets = d["estimator"][2].get("time_resets")
        future = d["estimator"][2].get("counter.future_stamp")
        dropped = {k: v for k, v in d["estimator"][2].items() if k.startswith("dropped.")}
        span = (later[-1][0] - later[0][0]) / NS
        print(f"\npublisher killed and back after 1 s: first estimate {rec_stamp * 1e3:.1f} ms (stamp time) "
              f"after the new publisher's first message; time_resets {resets}, future_stamp {future}; "
              f"{len(later)} estimates over {span:.2f} s of stamps; wrenches dropped so far {dropped}")
        assert rec_stamp < 0.1
        # one estimate per input wrench the new publisher sent, from 0.1 s after its first (the recovery bound
        # above) to 0.1 s before the newest estimate: against the stamps it wrote, not against 1 kHz x span
        # (a loaded publisher falls behind its 1 kHz: seen 400/s, a median stamp step of 1.9 ms, beside two busy
        # processes). On a loaded machine a mocap sample can reach the node more than max_input_age after the
        # wrenches that follow it (rightly refused as stale_pose): 2 % allowed for that, as in test_node_live.py;
        # a node that drops every other wrench misses 50 %.
        lo, hi = first_ns + round(0.1 * NS), later[-1][0] - round(0.1 * NS)
        with open(tmp_path / "b.stamps", encoding="ascii") as f:  # the new publisher's wrenches, as it sent them
            sent = [int(line) for line in f.read().split("\n")[:-1]]  # complete lines only: it is still writing
        window = {t for t in sent if lo <= t <= hi}
        have = {e[0] for e in later}
        missed = window - have
        print(f"{len(missed)} of the {len(window)} wrenches sent in [0.1 s, {(hi - first_ns) / NS:.2f} s] after "
              f"the new publisher's first without an estimate")
        assert len(later) > 100 and len(window) > 100, (len(later), len(window), span)
        assert len(missed) <= 0.02 * len(window), (len(missed), len(window))
    finally:
        b.send_signal(signal.SIGKILL)
        b.wait(5.0)
    assert node.alive(), node.text()


@pytest.fixture(scope="module")
def sensor(ros, tmp_path_factory):
    node, player = start(ros, tmp_path_factory, PARAMS_SENSOR, qos_profile_sensor_data, "robust_burst", BURST, BURST_HW)
    yield node, player
    rc = node.stop()
    ros.remove_node(player)
    player.destroy_node()
    assert rc == 0, node.text()


def test_burst_10x_sensor_rate(sensor):
    """Default (sensor-data) QoS; 1 s at 10x the rates (10 kHz F/T, 2.4 kHz mocap): alive, sound, accounted."""
    node, player = sensor
    t0 = T0 + 50 * NS
    # Warm up in 0.3 s segments until the node has received wrenches, then one segment more. The
    # publishers' subscription count says the writers matched; a best-effort sample reaches the node
    # only once its reader has matched the writer too, which took ~2 s once under CI load (the node
    # then saw nothing before this burst).
    warm: list = []
    t1 = t0
    seen = False
    deadline = time.monotonic() + 30.0
    while True:
        seg = rig_stream(t1, t1 + round(0.3 * NS))
        player.play(seg, rate_msgs=1720.0, chunk=4)
        warm += seg
        t1 += round(0.3 * NS)
        if seen:
            break
        time.sleep(0.3)  # > one diagnostics period
        d = player.diag_after(time.monotonic() - 0.3)
        seen = d is not None and int(d["input wrench"][2]["received"]) > 0
        assert seen or time.monotonic() < deadline, "the node received no input wrench in 30 s:\n" + node.text()
    time.sleep(0.6)  # the baseline: what the node had received (and counted lost) before the burst
    d0 = player.recent_diag()
    received0, lost0 = int(d0["input wrench"][2]["received"]), int(d0["input wrench"][2]["lost_in_transport"])
    burst = rig_stream(t1, t1 + NS, mocap_hz=2400.0, ft_hz=10000.0)
    wall_b = time.monotonic()
    player.play(burst, rate_msgs=len(burst))  # in one second of wall time if the publisher can
    wall_e = time.monotonic()
    t2 = t1 + NS
    after = rig_stream(t2, t2 + round(0.5 * NS))
    wall_a = time.monotonic()
    player.play(after, rate_msgs=1720.0, chunk=4)
    n_after = sum(1 for e in after if e[1] == "wrench")
    # a node still working through the burst's backlog is late, not wrong: wait for its estimates (up to 10 s)
    wait_for(lambda: len([e for e in player.estimates_after(wall_a) if e[0] >= t2]) > 0.5 * n_after, 10.0)
    time.sleep(0.8)
    assert node.alive(), node.text()
    ests_b = [e for e in player.estimates_after(wall_b) if t1 <= e[0] < t2]
    ests_a = [e for e in player.estimates_after(wall_a) if e[0] >= t2]
    _finite_estimates(ests_b + ests_a)
    # sound: the estimates match the pure core's for the same stamps
    ref = fresh()
    ref_lam = {}
    for ev in warm + burst + after:
        r = deliver(ref, *ev)
        if ev[1] == "wrench" and hasattr(r, "lam"):
            ref_lam[ev[0]] = r.lam
    matched = [e for e in ests_b + ests_a if e[0] in ref_lam]
    err = max((abs(np.array(e[2]) - ref_lam[e[0]]).max() for e in matched), default=math.inf)
    d = player.recent_diag()
    w = d["input wrench"][2]
    est = d["estimator"][2]
    received = int(w["received"])
    published = int(est["estimates_published"])
    dropped = int(est["input_wrenches_dropped"])
    sent = sum(1 for ev in warm + burst + after if ev[1] == "wrench")
    print(f"\nburst: published {len(burst)} msgs in {wall_e - wall_b:.2f} s ({sent} wrenches in all); node received "
          f"{received} wrenches, published {published} estimates, dropped {dropped} "
          f"({ {k: v for k, v in est.items() if k.startswith('dropped.')} }); lost in transport {sent - received}; "
          f"estimates in the burst {len(ests_b)}, after {len(ests_a)} of {sum(1 for e in after if e[1] == 'wrench')}; "
          f"max |lam - pure core| {err:.2e} N")
    assert ests_b, "no estimate during the burst"
    assert len(ests_a) > 0.5 * n_after
    # every estimate is at a stamp the pure core estimates, and close to its λ: not equal, since best effort lost
    # most of the burst before the node saw it (measured 2026-12-18, loaded machine: 25 mN; 4x for the load,
    # which changes what is lost)
    assert len(matched) == len(ests_b + ests_a) and err < 0.1, (len(matched), len(ests_b + ests_a), err)
    # nothing silent inside the node: every received wrench is published or counted as dropped by reason
    assert received == published + dropped, (received, published, dropped)
    # and what DDS dropped before the node saw it (keep-last overflow) is counted from the publisher's
    # sequence numbers (rmw message info), not silently lost. Compared from the baseline after the
    # warm-up: samples a best-effort writer sends before the reader has matched it are lost uncountably.
    lost = int(w["lost_in_transport"]) - lost0
    n_sent = sum(1 for ev in burst + after if ev[1] == "wrench")
    n_missing = n_sent - (received - received0)
    warm_missing = sum(1 for e in warm if e[1] == "wrench") - received0
    print(f"burst: node counted {lost} wrenches lost in transport during burst + after (sent - received "
          f"= {n_missing}); before the burst {lost0} counted, {warm_missing} missing (sent before the reader "
          f"had matched the writer)")
    assert abs(lost - n_missing) <= 5, (lost, n_missing)


@pytest.mark.parametrize("bad", ["/bad topic", "/flexmanip/{oops}", "9starts_with_digit", ""])
def test_invalid_topic_name_one_line(tmp_path, bad):
    """A params file with an invalid topic name: exit != 0 with one line naming it, no traceback."""
    params = tmp_path / "bad.yaml"
    params.write_text(f"contact_force_estimator:\n  ros__parameters:\n    topics:\n      markers: '{bad}'\n")
    env = dict(os.environ)
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run([sys.executable, "-m", "flexmanip_estimator.ros.node", "--ros-args", "--params-file",
                          str(params)], check=False, cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    text = res.stdout + res.stderr
    assert res.returncode != 0, text
    assert "Traceback" not in text, text
    lines = [ln for ln in text.splitlines() if "topics.markers" in ln]
    assert len(lines) == 1, text
