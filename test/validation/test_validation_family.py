"""The validation family (issue 12, item 7): deterministic in-range draws, the split, one short generated
recording replayed and scored, and the scorer's metrics on synthetic arrays."""

import dataclasses
import json
import math

import numpy as np
import pytest

from flexmanip_estimator.validation import family, score

R = family.RANGES


def _within(x, key, tol=1e-12):
    lo, hi = R[key]
    return lo - tol <= x <= hi + tol


def test_draw_is_deterministic_and_within_the_ranges():
    ds = [family.draw(i) for i in range(family.N_FAMILY)]
    assert [d.key() for d in ds] == [family.draw(i).key() for i in range(family.N_FAMILY)]
    assert len({d.key() for d in ds}) == len(ds)
    assert family.draw(3, seed=99).key() != ds[3].key()
    for d in ds:
        r, ss = d.rig, d.sim.sensors
        for k in ("link.flexural_rigidity", "link.length", "link.mass", "body.mass"):
            assert _within(r[k], k), (d.name, k, r[k])
        for k in ("mocap_rate", "ft_rate", "pose_pos_sigma", "pose_rot_sigma_deg", "marker_sigma",
                  "input_force_sigma"):
            assert _within(getattr(ss, k), k), (d.name, k)
        assert _within(d.sim.duration, "duration")
        # full inertia: symmetric, positive definite, principal moments of a real body (triangle inequality)
        m = r["body.mass"]
        c = np.asarray(r["body.first_moment"]) / m
        I_c = np.asarray(r["body.inertia"]).reshape(3, 3) - m * (c @ c * np.eye(3) - np.outer(c, c))
        ev = np.linalg.eigvalsh(I_c)
        assert ev.min() > 0 and ev[2] <= ev[0] + ev[1] + 1e-12
        assert np.abs(I_c - np.diag(np.diag(I_c))).max() > 1e-6          # not diagonal: tilted axes
        q = np.asarray(r["input_ft.pose_in_body"][3:])
        assert abs(np.linalg.norm(q) - 1) < 1e-9
        pc_err = np.linalg.norm(np.subtract(d.params["contact_point.position"], r["contact_point.position"]))
        assert _within(pc_err, "pc_error")
        for t0, t1 in ss.tracking_losses:
            assert _within(t1 - t0, "loss_duration") and d.sim.hands_off < t0 < t1 < d.sim.duration
        if ss.occlusion:
            assert ss.occlusion_duration == pytest.approx([3 / ss.mocap_rate, 60 / ss.mocap_rate])
        assert ss.input_force_bias == [0.0, 0.0, 0.0] and ss.input_torque_bias == [0.0, 0.0, 0.0]
        assert 1.0 <= d.noise_factor() <= 3.0
        assert family.check_draw(d) is None
        # the estimator's params: the shipped file with the rig's numbers put in
        assert d.params["link.mode_shape"] == "tensioned" and d.params["body.mass"] == r["body.mass"]
    for which in ("dev", "heldout"):
        sub = [ds[i] for i in family.indices(which)]
        assert {d.meta["archetype"] for d in sub} >= set(family.ARCHETYPES)
        assert sum(not d.sim.sensors.markers for d in sub) == 2               # ~15 % marker-free
        assert sum(d.params["contact_point.auto"] for d in sub) == 2
    st = family.draw_static()
    assert st.sim.scenario == "static" and 30 <= st.sim.duration <= 40 and st.noise_factor() == 3.0
    assert st.params["contact_point.position"] == st.rig["contact_point.position"]


def test_heavy_sub_family_is_its_own_draw():
    """The heavy sub-family (issue 21): links of 60-120 g, its own seed, h00.., even dev / odd held-out, markers."""
    dev, held = family.draws("heavy_dev"), family.draws("heavy_heldout")
    assert [d.name for d in dev] == [f"h{i:02d}" for i in range(0, family.N_HEAVY, 2)]
    assert [d.name for d in held] == [f"h{i:02d}" for i in range(1, family.N_HEAVY, 2)]
    for d in dev + held:
        assert family.HEAVY_LINK_MASS[0] <= d.rig["link.mass"] <= family.HEAVY_LINK_MASS[1]
        assert d.set == f"heavy_{family.split(d.index)}" and d.sim.sensors.markers
        assert family.check_draw(d) is None
        assert d.rig == family.draw_heavy(d.index).rig  # deterministic
    assert {d.key() for d in dev + held}.isdisjoint({d.key() for d in family.draws("all")})


def test_long_sub_family_is_its_own_draw():
    """The long/soft sub-family: L and EI in its corner of the family's ranges, vigorous, short, its own seed."""
    ds = family.draws("long")
    assert [d.name for d in ds] == [f"l{i:02d}" for i in range(family.N_LONG)]
    lo_l, hi_l = family.RANGES["link.length"]
    lo_ei, hi_ei = family.RANGES["link.flexural_rigidity"]
    assert lo_l <= family.LONG_LENGTH[0] < family.LONG_LENGTH[1] <= hi_l
    assert lo_ei <= family.LONG_EI[0] < family.LONG_EI[1] <= hi_ei
    for d in ds:
        assert family.LONG_LENGTH[0] <= d.rig["link.length"] <= family.LONG_LENGTH[1]
        assert family.LONG_EI[0] <= d.rig["link.flexural_rigidity"] <= family.LONG_EI[1]
        assert family.RANGES["link.mass"][0] <= d.rig["link.mass"] <= family.RANGES["link.mass"][1]
        assert family.RANGES["body.mass"][0] <= d.rig["body.mass"] <= family.RANGES["body.mass"][1]
        assert d.sim.scenario == "vigorous" and d.sim.duration == family.LONG_DURATION and d.set == "long"
        assert all(t1 < family.LONG_DURATION for _, t1 in d.sim.sensors.tracking_losses)
        assert d.sim.sensors.markers and family.check_draw(d) is None
        again = family.draw_long(d.index)  # deterministic
        assert again.rig == d.rig and again.params == d.params and again.key() == d.key()
    assert len({d.key() for d in ds}) == len(ds)
    assert {d.key() for d in ds}.isdisjoint({d.key() for d in family.draws("all")})
    with pytest.raises(ValueError):
        family.draw_long(family.N_LONG)


def test_split_is_fixed_and_disjoint():
    dev, held = family.indices("dev"), family.indices("heldout")
    assert set(dev).isdisjoint(held) and sorted(dev + held) == family.indices("all")
    assert len(dev) == len(held) == family.N_FAMILY // 2 >= 12
    assert all(family.split(i) == "dev" for i in dev) and all(i % 2 == 0 for i in dev)
    with pytest.raises(ValueError):
        family.indices("train")


def _short(d: family.Draw, duration: float = 2.4, **kw) -> family.Draw:
    s = dataclasses.replace(d.sim, duration=duration, hands_off=0.3, ramp=0.3, settle_time=0.3,
                            sensors=dataclasses.replace(d.sim.sensors, mocap_rate=200.0, ft_rate=500.0,
                                                        tracking_losses=[[1.0, 1.08]], **kw))
    return dataclasses.replace(d, sim=s.check(), meta=dict(d.meta))


# The family recording `make test` runs: dev draw 4 (f04: gentle motion, massless link, markers occluded ~10 % of
# the time, noise 1x) shortened to 3 s at 200 Hz mocap / 500 Hz F/T with one 80 ms tracking loss, generated into
# out/family/ (cached by the draw's key: ~30 s of MuJoCo on a fresh clone, nothing after).
MOTION_INDEX, MOTION_SECONDS = 4, 3.0
# Measured 2026-12-18, model variant, per axis x, y, z (N): RMSE, mean, max |e|; coverage 0.9959 (0.9865 with the
# warm-up of fusion.twist_sigmas), lag 0 / 0 ms.
MOTION_MEASURED = {"rmse": (0.0065, 0.0059, 0.0119), "mean": (-0.00014, -0.00022, -0.0016),
                   "max": (0.031, 0.021, 0.075)}


@pytest.fixture(scope="module")
def motion():
    """(sidecar, paths, scored record with the model and naive variants) of the short in-motion recording."""
    pytest.importorskip("mujoco")
    pytest.importorskip("rosbags")
    d = _short(family.draw(MOTION_INDEX), MOTION_SECONDS)
    side = family.generate(d)
    p = family.paths(d)
    return d, side, p, score.score_recording(p["bag"], p["params"], side, variants=("model", "naive"))


def test_short_recording_in_motion_meets_the_family_targets(motion):
    """Per-axis RMSE, mean and max |e|, coverage and lag of the model variant against score.targets at the
    recording's noise factor, or 2x MOTION_MEASURED where that is tighter (issue 23); the naive baseline fails
    them (so they can fail)."""
    d, side, _, rec = motion
    assert side["noise_factor"] == 1.0 and side["marker_nan_fraction"] > 0.05 and len(side["tracking_losses"]) == 1
    assert min(side["checks"]["lateral_std"]) > 0.3                   # in motion: the lateral force moves
    m = rec["variants"]["model"]
    t = score.targets(side["noise_factor"])
    print(f"{d.name} short: coverage {m['coverage']:.4f}, rmse {m['rmse']}, mean {m['mean']}, max {m['max']}, "
          f"lag {m['lag_ms']} ms")
    # the coverage target counts the warm-up after the start: up to 12 mocap periods (the warm-up twist trusted only
    # as far as the poses' noise allows, their noise tracker starting from its prior: fusion.twist_sigmas), 2 % of
    # this 3 s recording (measured 20 of 1477 F/T samples); past it the target holds
    ss = d.sim.sensors
    n_all = m["inputs"] - m["excepted_inputs"]
    n = n_all - round(12 / ss.mocap_rate * ss.ft_rate)
    assert all(v for k, v in m["pass"].items() if k != "coverage"), m["pass"]
    assert m["matched"] >= 0.99 * n and m["coverage"] * n_all >= t["coverage"] * n, (m["coverage"], m["matched"])
    for k, limit in (("rmse", t["rmse"]), ("mean", t["mean"]), ("max", t["max"])):
        bound = np.minimum(limit, 2 * np.abs(MOTION_MEASURED[k]))
        assert np.all(np.abs(m[k]) <= bound), (k, m[k], bound)
    assert len(m["lag_ms"]) == 2 and all(lag is not None and abs(lag) <= 1 for lag in m["lag_ms"]), m["lag_ms"]
    assert not rec["variants"]["naive"]["ok"]


def test_short_recording_generates_replays_and_scores(motion, tmp_path):
    d, side, p, rec = motion
    assert json.loads(p["sidecar"].read_text()) == side and p["bag"].is_dir() and p["params"].exists()
    c = side["counts"]
    # truth at every F/T stamp, not thinned
    assert c["/truth/contact_wrench"] == c["/flexmanip/input_wrench"] == side["n_ft"] == 1500
    assert side["problems"] == [] and len(side["tracking_losses"]) == 1
    stamps = _header_stamps(p["bag"], ("/truth/contact_wrench", "/flexmanip/input_wrench"))
    assert stamps["/truth/contact_wrench"] == stamps["/flexmanip/input_wrench"]
    assert family.generate(d)["generate_seconds"] == side["generate_seconds"]     # cached
    assert "error" not in rec and rec["truth_at_every_ft_stamp"]
    for v in ("model", "naive"):
        m = rec["variants"][v]
        assert m["inputs"] == 1500 and m["estimates"] >= 0.98 * (1500 - m["excepted_inputs"]) and set(m["pass"]) == {
            "coverage", "rmse", "mean", "max", "lag"}
        assert m["excepted_inputs"] > 0                       # the 80 ms loss exceeds max_input_age
    assert rec["variants"]["naive"]["estimates"] > 0 and math.isfinite(rec["variants"]["naive"]["rmse"][2])
    # a recording without a marker topic is scored too (whatever the estimator makes of it), never a crash
    d2 = _short(family.draw(0), markers=False, occlusion=False)
    d2 = dataclasses.replace(d2, sim=dataclasses.replace(d2.sim, duration=1.2))
    side2 = family.generate(d2, tmp_path)
    assert "/flexmanip/arm/markers" not in side2["counts"]
    assert family.generate(d2, tmp_path)["generate_seconds"] == side2["generate_seconds"]   # cached
    rec2 = score.score_recording(family.paths(d2, tmp_path)["bag"], family.paths(d2, tmp_path)["params"], side2)
    assert "error" not in rec2 and rec2["variants"]["model"]["inputs"] == 600
    # regeneration from the seeds is identical, message for message
    family.generate(d2, tmp_path / "again")
    assert _raw(family.paths(d2, tmp_path)["bag"]) == _raw(family.paths(d2, tmp_path / "again")["bag"])


def _raw(bag):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        return [(c.topic, t, bytes(raw)) for c, t, raw in r.messages()]


def _header_stamps(bag, topics):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    out = {t: [] for t in topics}
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_JAZZY)) as r:
        conns = [c for c in r.connections if c.topic in out]
        for c, _, raw in r.messages(connections=conns):
            h = r.deserialize(raw, c.msgtype).header.stamp
            out[c.topic].append(h.sec * 10**9 + h.nanosec)
    return {t: sorted(v) for t, v in out.items()}


# three axes as the contact force moves: a slow sine (x: an unnormalised overlap sum read 0 ms for 2-5 ms and
# 1 ms for 8 ms on such an axis, issue 23), two tones (y), a slow tone on a large offset (z: the weight)
AXIS_SIGNALS = {
    "x": lambda x: np.sin(2 * np.pi * 0.7 * x),
    "y": lambda x: np.sin(2 * np.pi * 0.7 * x) + 0.5 * np.sin(2 * np.pi * 2.3 * x + 1.0),
    "z": lambda x: -9.5 + 0.3 * np.sin(2 * np.pi * 0.45 * x + 0.4),
}


@pytest.mark.parametrize("axis", AXIS_SIGNALS)
def test_lag_recovers_known_delays_on_every_axis(axis):
    """Known lags of 1-10 ms (and fractional ones, sub-ms peak) with white noise of 2 % of the signal's std (the
    state filter's error is 1.2 % of the lateral force's, test_estimation_accuracy.py), estimates at 1 kHz
    and at 500 Hz against a 1 kHz truth: each recovered within 1 ms (fractional ones within 0.5 ms)."""
    f = AXIS_SIGNALS[axis]
    t_ns = 1_700_000_000_000_000_000 + np.arange(0, 4_000_000_000, 1_000_000)   # 1 kHz, 4 s
    t = (t_ns - t_ns[0]) * 1e-9
    rng = np.random.default_rng(1)
    noise = 0.02 * np.std(f(t))
    for delay_ms in range(1, 11):
        est = f(t - delay_ms * 1e-3) + rng.normal(0, noise, t.size)
        got = score.lag_ms(t_ns, est, t_ns, f(t))
        assert abs(got - delay_ms) <= 1.0, (axis, delay_ms, got)
        got = score.lag_ms(t_ns[::2], est[::2], t_ns, f(t), subsample=True)          # estimates at 500 Hz
        assert abs(got - delay_ms) <= 1.0, (axis, delay_ms, got)
    for delay_ms in (1.5, 2.5, 4.3, 7.7, 9.2):
        est = f(t - delay_ms * 1e-3) + rng.normal(0, noise, t.size)
        got = score.lag_ms(t_ns, est, t_ns, f(t), subsample=True)
        assert abs(got - delay_ms) <= 0.5, (axis, delay_ms, got)
    assert score.lag_ms(t_ns, f(t + 0.004), t_ns, f(t)) == -4                           # early: negative


def test_lag_search_edges():
    t_ns = 1_700_000_000_000_000_000 + np.arange(0, 6_000_000_000, 1_000_000)   # 1 kHz, 6 s
    t = (t_ns - t_ns[0]) * 1e-9
    f = AXIS_SIGNALS["y"]
    # estimates only on a subset of stamps (a 2 kHz truth, estimates at 500 Hz)
    tr_ns = t_ns[0] + np.arange(0, 6_000_000_000, 500_000)
    tr = (tr_ns - t_ns[0]) * 1e-9
    assert score.lag_ms(t_ns[::2], f(t[::2] - 0.005), tr_ns, f(tr)) == 5
    # a lag beyond the search is reported as such, not as the edge of the search
    slow = np.sin(2 * np.pi * 0.3 * t)
    assert score.lag_ms(t_ns, np.sin(2 * np.pi * 0.3 * (t - 0.2)), t_ns, slow, max_lag_ms=20) == math.inf
    assert math.isnan(score.lag_ms(t_ns[:5], f(t[:5]), t_ns, f(t)))                      # too few samples


def test_metrics_match_hand_computation():
    truth_ns = np.arange(10, dtype=np.int64) * 1_000_000
    truth = np.zeros((10, 3))
    err = np.array([[0.01, -0.02, 0.0], [0.03, 0.02, -0.1], [-0.01, 0.0, 0.05]])
    est_ns = truth_ns[[2, 5, 7]]
    m = score.score_track(est_ns, truth[[2, 5, 7]] + err, truth_ns, truth, inputs=10,
                          excepted=[(truth_ns[3], truth_ns[6])])               # stamps 4, 5, 6 excepted
    assert m["rmse"] == pytest.approx(np.sqrt(np.mean(err**2, axis=0)).tolist())
    assert m["rmse"][0] == pytest.approx(math.sqrt((1e-4 + 9e-4 + 1e-4) / 3))
    assert m["mean"] == pytest.approx([0.01, 0.0, -0.05 / 3])
    assert m["max"] == pytest.approx([0.03, 0.02, 0.1])
    assert m["excepted_inputs"] == 3 and m["coverage"] == pytest.approx(2 / 7)     # 2 counted of 10 - 3
    assert m["lag_ms"] == [None, None]                                             # truth does not move


def test_targets_and_judgement():
    assert score.targets(1.0)["rmse"] == pytest.approx(0.02) and score.targets(0.5)["rmse"] == pytest.approx(0.02)
    assert score.targets(3.0)["rmse"] == pytest.approx(0.05) and score.targets(9.0)["max"] == pytest.approx(1.0)
    assert score.targets(2.0)["mean"] == pytest.approx(0.014)
    good = {"coverage": 0.995, "rmse": [0.015, 0.015, 0.019], "mean": [0.001, -0.007, 0.0],
            "max": [0.2, 0.2, 0.4], "lag_ms": [1.0, None]}
    assert score.judge(good, 1.0)["ok"]
    assert not score.judge({**good, "rmse": [0.015, 0.021, 0.0]}, 1.0)["ok"]
    assert score.judge({**good, "rmse": [0.015, 0.021, 0.0]}, 1.2)["ok"]      # 0.023 N at 1.2x
    assert score.judge({**good, "lag_ms": [None, None]}, 1.0)["pass"]["lag"] is None
    assert not score.judge({**good, "lag_ms": [4.0, 0.0]}, 1.0)["ok"]
    assert not score.judge({**good, "mean": [0.003, 0, 0]}, 3.0, static=True)["ok"]     # 2 mN bias test
    losses = [{"last_before_ns": 0, "first_after_ns": 80_000_000, "first_twist_after_ns": 95_000_000},
              {"last_before_ns": 10**9, "first_after_ns": 10**9 + 40_000_000}]
    assert score.excepted_intervals(losses, 0.05) == [(50_000_000, 95_000_000)]        # the 40 ms gap is not
