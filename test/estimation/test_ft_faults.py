"""The F/T fault gate and the bounded adaptation of issue 20, on the synthetic rig (kernel/smoother.py, filter.py).

The fault-injection suite on a bundled bag is test_fault_injection.py; here the gate's rules one by one: what is
held and counted by kind, what is never flagged (a noise-free simulation, noise within 5σ), the tare, the long
structural fault that stops the estimates and the restart after it, and the process-noise scale through a long
rest and a re-initialisation.
"""

from __future__ import annotations

import numpy as np
import pytest
from helpers.robust_stream import FT, MS, NS, RIG, T0, Ledger, hold_wrench, rig_state, rig_stream

from flexmanip_estimator.estimation.estimator import Estimate, Estimator, Rejection

SIG_F, SIG_M = 0.02, 5e-4  # N, N m: the synthetic sensor's noise


def _noisy(events, seed: int, sig_f: float = SIG_F, sig_m: float = SIG_M):
    rng = np.random.default_rng(seed)
    out = []
    for t, kind, p in events:
        q = (p[0], p[1] + rng.normal(0, sig_f, 3), p[2] + rng.normal(0, sig_m, 3)) if kind == "wrench" else p
        out.append((t, kind, q))
    return out


def _run(est: Estimator, events) -> dict[int, Estimate | Rejection | None]:
    led = Ledger(est)
    out = {}
    for t, kind, p in events:
        r = led.feed(t, kind, p)
        if kind == "wrench":
            out[t] = r
    return out


def _faults(est: Estimator) -> dict[str, float]:
    return {k.split(".", 1)[1]: v for k, v in est.health().filter.items() if k.startswith("ft_faults.")}


@pytest.fixture(scope="module")
def clean_events():
    return _noisy(rig_stream(T0, T0 + 2 * NS), seed=1)


def test_noise_free_and_clean_noisy_streams_are_never_flagged(clean_events) -> None:
    """A noise-free rig (constant or exactly repeating wrench is legitimate there) and a noisy one (σ 20 mN):
    nothing held, λ bit for bit the ungated estimator's (measured 2026-12-18: 0 faults of 2000 samples)."""
    for events in (rig_stream(T0, T0 + NS), clean_events):
        gated, ungated = Estimator(RIG), Estimator(RIG, {"estimator.ft_gate": False})
        a, b = _run(gated, events), _run(ungated, events)
        assert sum(_faults(gated)[k] for k in ("spike_samples", "zero_packets", "repeated_packets",
                                              "non_finite_packets", "out_of_range_packets")) == 0
        ests = [t for t, r in a.items() if isinstance(r, Estimate)]
        assert len(ests) > 0.9 * len(a)
        for t in ests:
            assert isinstance(b[t], Estimate) and np.array_equal(a[t].lam, b[t].lam) and a[t].ft_held == 0


def _inject(events, at_ms: float, fn):
    """Apply ``fn(force, torque) -> (force, torque)`` to the wrenches in [at_ms, at_ms + 1 ms) after T0."""
    lo, hi = T0 + round(at_ms * MS), T0 + round((at_ms + 1) * MS)
    return [(t, k, (p[0], *fn(p[1].copy(), p[2].copy())) if k == "wrench" and lo <= t < hi else p)
            for t, k, p in events]


def test_each_fault_is_held_counted_by_kind_and_published(clean_events) -> None:
    """A spike, a zero packet, a NaN channel, a channel beyond the range, a frozen packet: each wrench still gets
    an estimate, flagged ``ft_held`` (the held channels' bits), and is counted by kind; λ stays within 0.1 N of
    the clean run (measured 2026-12-18: ≤ 6 mN for each)."""
    clean = _run(Estimator(RIG), clean_events)
    ev = clean_events
    ev = _inject(ev, 1000, lambda f, m: (f + np.array([0, 0, 80.0]), m))  # spike on fz
    ev = _inject(ev, 1200, lambda f, m: (f * 0, m * 0))  # dropped packet
    ev = _inject(ev, 1400, lambda f, m: (np.array([f[0], np.nan, f[2]]), m))  # NaN on fy
    ev = _inject(ev, 1600, lambda f, m: (np.array([f[0], f[1], 2500.0]), m))  # beyond force_max (2000 N)
    prev = next(p for t, k, p in ev if k == "wrench" and t == T0 + 1799 * MS)
    ev = _inject(ev, 1800, lambda f, m: (prev[1].copy(), prev[2].copy()))  # the previous packet again
    est = Estimator(RIG)
    out = _run(est, ev)
    bits = {1000: 0b000100, 1200: 0b111111, 1400: 0b000010, 1600: 0b000100, 1800: 0b111111}
    for ms, b in bits.items():
        r = out[T0 + ms * MS]
        assert isinstance(r, Estimate) and r.ft_held == b, (ms, r)
    f = _faults(est)
    assert (f["spike_samples"], f["zero_packets"], f["non_finite_packets"], f["out_of_range_packets"],
            f["repeated_packets"]) == (1, 1, 1, 1, 1), f
    assert f["estimates_predicted"] == 5 and f["no_estimate"] == 0
    for t, r in out.items():
        if isinstance(r, Estimate) and isinstance(clean[t], Estimate):
            assert np.abs(r.lam - clean[t].lam).max() <= 0.1, t


def test_a_long_sensor_fault_stops_the_estimates_and_the_first_good_sample_restarts(clean_events) -> None:
    """NaN on every channel for 10 ms (longer than the 3 ms burst): predicted for the burst, then ``ft_fault``
    (no estimate) until the sensor delivers; the first good sample restarts the channels at it, and λ is back
    within 0.1 N of the clean run within 10 ms."""
    clean = _run(Estimator(RIG), clean_events)
    ev = clean_events
    for k in range(10):
        ev = _inject(ev, 1000 + k, lambda f, m: (f * np.nan, m * np.nan))
    est = Estimator(RIG)
    out = _run(est, ev)
    during = [out[T0 + (1000 + k) * MS] for k in range(10)]
    assert all(isinstance(r, Estimate) for r in during[:3])
    assert all(isinstance(r, Rejection) and r.reason == "ft_fault" for r in during[4:])
    after = [T0 + (1010 + k) * MS for k in range(10, 40)]
    for t in after:
        assert isinstance(out[t], Estimate) and np.abs(out[t].lam - clean[t].lam).max() <= 0.1, t
    assert _faults(est)["no_estimate"] >= 6


def test_the_gate_can_be_switched_off(clean_events) -> None:
    """``estimator.ft_gate: false``: the spike reaches λ (measured 2026-12-18: 80 N on fz moves λ by > 1 N), a NaN
    wrench is refused as non_finite, as before the gate."""
    ev = _inject(clean_events, 1000, lambda f, m: (f + np.array([0, 0, 80.0]), m))
    ev = _inject(ev, 1200, lambda f, m: (f * np.nan, m))
    clean = _run(Estimator(RIG, {"estimator.ft_gate": False}), clean_events)
    out = _run(Estimator(RIG, {"estimator.ft_gate": False}), ev)
    t = T0 + 1000 * MS
    assert np.abs(out[t].lam - clean[t].lam).max() > 1.0
    assert isinstance(out[T0 + 1200 * MS], Rejection) and out[T0 + 1200 * MS].reason == "non_finite"


def test_a_spike_during_a_tare_stays_out_of_the_bias(clean_events) -> None:
    """The tare averages the raw wrench; a held sample is taken back out of it: the bias is the clean tare's but
    for that one sample's share (measured 2026-12-18: ≤ 3.4e-4; an 80 N spike kept in a 0.5 s tare of 500
    samples would move it by 0.16 N)."""
    biases = []
    for ev in (clean_events, _inject(clean_events, 200, lambda f, m: (f + np.array([0, 0, 80.0]), m))):
        est = Estimator(RIG)
        est.tare(0.5)
        _run(est, ev)
        biases.append(est.tare_bias)
    np.testing.assert_allclose(biases[1], biases[0], rtol=0, atol=1e-3)


# ---------------------------------------------------------------- the adaptation: bounded, reset on re-init
def _rest_events(seconds: float, seed: int, noise: float = 2.0):
    """The rig hanging at rest (2x noise on mocap and F/T), poses/markers at 120 Hz, F/T at 250 Hz."""
    rng = np.random.default_rng(seed)
    s = rig_state(0.0, swing=0.0, bend=0.0)
    f, m = hold_wrench(s.R, s.ab)
    ev = []
    n_m, n_f = round(seconds * 120), round(seconds * 250)
    for k in range(n_m):
        t = T0 + round(k * NS / 120)
        dq = np.r_[rng.normal(0, noise * 2.5e-4, 3), 1.0]
        ev.append((t, 0, "pose", (s.Ro + rng.normal(0, noise * 1e-4, 3), dq / np.linalg.norm(dq), "world")))
        ev.append((t, 1, "twist", ("body", s.V + rng.normal(0, 1e-3, 3), s.w + rng.normal(0, 1e-3, 3))))
        ev.append((t, 2, "markers", (s.markers + rng.normal(0, noise * 2e-4, s.markers.shape), "world")))
    for k in range(n_f):
        t = T0 + round(k * NS / 250)
        ev.append((t, 3, "wrench", (FT, f + rng.normal(0, noise * SIG_F, 3), m + rng.normal(0, noise * SIG_M, 3))))
    ev.sort(key=lambda e: (e[0], e[1]))
    return [(t, kind, p) for t, _, kind, p in ev]


def _scale_at(est: Estimator, events, marks_s: tuple[float, ...]) -> list[float]:
    out, i = [], 0
    for t, kind, p in events:
        while i < len(marks_s) and t >= T0 + marks_s[i] * NS:
            out.append(est.health().filter["process_noise_scale"])
            i += 1
        getattr(est, f"on_{kind}")(t, *p)
    return [*out, est.health().filter["process_noise_scale"]]


def test_a_long_rest_cannot_adapt_the_process_noise_away() -> None:
    """60 s at rest, 2x noise: the scale stays above the floor of filter.TAU_MAX, and two noise seeds end within 3x
    of each other (before the floor it fell to its 1e-6 clamp within 20 s, seeds 35x apart).

    Measured 2026-12-18 (seeds 3, 4): after 60 s 0.079x its value after 5 s, so the bound is half that. Issue 20's
    target is 0.1x: TAU_MAX = 0.05 s meets it (0.3x) but costs 5 % RMSE on the family's development half (sum of
    per-axis RMSE 464 -> 488 mN), TAU_MAX = 0.1 s costs nothing there (466 mN); the shipped floor is the latter.
    """
    from flexmanip_estimator.estimation.kernel import layout as KL
    from flexmanip_estimator.estimation.kernel.smoother import TAU_FT

    ends = []
    for seed in (3, 4):
        est = Estimator(RIG)
        s5, s60 = _scale_at(est, _rest_events(60.0, seed), (5.0,))
        assert s60 >= 0.04 * s5, (seed, s5, s60)
        ends.append(s60)
        # the F/T smoother's q too: at its TAU_FT floor, not the 1e-4 clamp the whiteness test drove fz to
        kn = est._kernel
        r = kn.S[KL.S_NTF][KL.NT_FT, KL.NT_VAR:KL.NT_VAR + 6]
        q = kn.F[KL.F_SM_Q:KL.F_SM_Q + 6]
        assert (q >= 0.99 * r * 4e-3 / TAU_FT**4).all(), (q, r)
    assert max(ends) <= 3.0 * min(ends), ends


def test_a_reinitialisation_resets_the_adaptation() -> None:
    """Five rejected poses in a row re-initialise the filter; the scale starts again from 1 (not the value that
    let it diverge)."""
    est = Estimator(RIG)
    ev = _rest_events(3.0, seed=5)
    _scale_at(est, ev, ())
    before = est.health().filter
    assert before["process_noise_scale"] != 1.0
    s = rig_state(0.0, swing=0.0, bend=0.0)
    f, m = hold_wrench(s.R, s.ab)
    rng = np.random.default_rng(6)
    t = ev[-1][0]
    for k in range(1, 12):  # the body 0.2 m away: every pose gated out
        est.on_pose(t + k * 8 * MS, s.Ro + np.array([0.2, 0, 0]), s.quat, "world")
        for j in range(2):  # a noisy sensor (an exact repeat would be a frozen one)
            est.on_wrench(t + k * 8 * MS + j * 4 * MS + 1, FT, f + rng.normal(0, SIG_F, 3),
                          m + rng.normal(0, SIG_M, 3))
    after = est.health().filter
    assert after["reinitialisations"] == before["reinitialisations"] + 1
    assert after["process_noise_scale"] == 1.0


def test_a_pose_jump_where_a_tracking_loss_ends_is_not_restarted_from() -> None:
    """The filter restarts from the first pose after a tracking loss without its χ² gate; a 4.5 cm jump of that
    pose is checked against the prediction across the loss instead (kernel/fusion.py: restart_plausible). On a
    family recording (f17) it had moved λ by 2.6 N; here λ stays within 0.1 N of the clean loss, and the pose is
    counted as an outlier."""
    ev = [e for e in _rest_events(4.0, seed=7, noise=1.0)
          if not (e[1] in ("pose", "markers", "twist") and T0 + 2000 * MS <= e[0] < T0 + 2100 * MS)]
    t_first = min(t for t, k, _ in ev if k == "pose" and t >= T0 + 2100 * MS)
    jumped = [(t, k, (p[0] + np.array([0.045, 0, 0]), *p[1:]) if k == "pose" and t == t_first else p)
              for t, k, p in ev]
    clean_est, est = Estimator(RIG), Estimator(RIG)
    clean, out = _run(clean_est, ev), _run(est, jumped)
    assert est.health().filter["pose_outliers"] == clean_est.health().filter["pose_outliers"] + 1
    common = [t for t in out if isinstance(out[t], Estimate) and isinstance(clean[t], Estimate) and t > t_first]
    assert len(common) > 400  # 1.9 s at 250 Hz
    assert max(np.abs(out[t].lam - clean[t].lam).max() for t in common) <= 0.1
