"""Sensor faults against the estimate (issue 20): the fault-injection suite on an excerpt of bags/vigorous.

Every fault kind of the issue is injected, 0.15 s apart (seed 0), into one 14 s excerpt
(:mod:`flexmanip_estimator.validation.faults`), run once for the module. A fault's max |Δλ| is taken over its
window (until the next fault) against the same estimator copied just before the fault and fed the window
without it: the fault's own effect, whatever the faults before it left (the clean run's λ differs from the
faulted run's by up to 0.05 N long after a large spike, which would otherwise be charged to the next fault).

Bounds are issue 20's: mocap faults (today's behaviour, kept) < 0.05 N; a single-sample F/T fault ≤ 0.1 N, a
burst of up to 3 ms ≤ 0.2 N, an estimate at every faulted stamp and none lost after it. Before the F/T fault
gate (estimator.ft_gate) these missed by up to 58.6 N (a 100 N spike on fz); the before/after table is in
docs/faults.md (`python -m flexmanip_estimator.validation.faults bags/vigorous`).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from helpers import fault_suite as FS

from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.replay.core import run_replay
from flexmanip_estimator.validation import faults as F

MOCAP_N = F.TARGET_MOCAP_N
SINGLE_N = F.TARGET_SINGLE_N
BURST_N = F.TARGET_BURST_N
DELAY_S = 0.005   # the confirmation delay the issue allows a true step


@pytest.fixture(scope="module")
def suite() -> F.SuiteResult:
    return FS.suite()


def _fails(rs: list[F.FaultResult], bound: float) -> list[str]:
    """What breaks issue 20's rule for each result: |Δλ| over ``bound``, an unpublished or a lost estimate."""
    out = []
    for r in rs:
        if not r.max_dlam_norm <= bound:
            out.append(f"{r.name} {r.size:g}: max |Δλ| {r.max_dlam_norm:.4f} N > {bound} N")
        if not r.published:
            out.append(f"{r.name} {r.size:g}: no estimate at a faulted stamp ({r.rejections})")
        if r.missing:
            out.append(f"{r.name} {r.size:g}: {r.missing} estimates lost in its window ({r.rejections})")
    return out


# ------------------------------------------------------------------------------------------------ the harness
def test_harness_feeds_like_the_replay(suite: F.SuiteResult) -> None:
    """The clean run is the offline replay's model track (same conversion, dispatch, tare), stamp for stamp."""
    ex = FS.excerpt()
    data = run_replay(ex.bag, load_params_file(ex.params_path), params_path=ex.params_path, until_s=3.0,
                      baseline=False)
    tr = data.tracks["model"]
    assert tr.count > 2000
    at = suite.clean.lam_at()
    got = np.array([at[int(s)] for s in tr.stamps])
    np.testing.assert_array_equal(got, tr.lam)


def test_fork_continues_exactly() -> None:
    """A fork of the estimator fed the same messages gives the same λ as the original (the per-fault reference)."""
    ex = FS.excerpt()
    msgs = [m for m in ex.msgs if m.stamp_ns < ex.first_wrench_ns + 2_500 * F.MS]
    cut = len(msgs) * 3 // 4
    est = F.build_estimator(ex)
    F.feed(est, msgs[:cut], tare_window_s=ex.tare_window_s)
    twin = F.fork(est)
    a = F.feed(est, msgs[cut:], tare=False)
    b = F.feed(twin, msgs[cut:], tare=False)
    assert a.stamps.size > 300
    np.testing.assert_array_equal(a.stamps, b.stamps)
    np.testing.assert_array_equal(a.lam, b.lam)


def test_every_fault_is_injected_as_scheduled(suite: F.SuiteResult) -> None:
    """Each fault changed exactly what it says (so that a small Δλ is the estimator's doing, not a no-op)."""
    assert len(suite.faults) == len(suite.results) >= 70
    ts = sorted(f.t_ns for f in suite.faults)
    assert min(np.diff(ts)) >= round(FS.SPACING_S * F.NS)
    for k, f in enumerate(suite.faults):
        mine = [m for m in suite.msgs if m.fault == k]
        changed = [m for m in mine if m.orig is not None]
        added = [m for m in mine if m.orig is None]
        assert all(m.role == f.role for m in mine), f
        if f.kind in ("stamp_backwards", "duplicate"):
            assert not changed and len(added) == 1, f
            m = added[0]
            orig = next(o for o in suite.msgs if o.role == m.role and o.fault < 0 and o.stamp_ns >= f.t_ns)
            back = round(f.size * F.NS) if f.kind == "stamp_backwards" else 0
            assert m.stamp_ns == orig.stamp_ns - back > 0, f
            continue
        assert not added and len(changed) == f.n, f
        for m in changed:
            assert m.stamp_ns == m.orig.stamp_ns and m.stamp_ns >= f.t_ns
            if f.is_ft:
                v, v0 = F._ft_values(m.c), F._ft_values(m.orig.c)
                d = v - v0
                if f.kind == "ft_spike":
                    assert d[f.channel] == pytest.approx(f.size) and np.count_nonzero(d) == 1, f
                elif f.kind == "ft_zero":
                    assert not v.any(), f
                elif f.kind == "ft_nan":
                    assert np.isnan(v[f.channel]) and np.isfinite(np.delete(v, f.channel)).all(), f
                elif f.kind == "ft_saturation":
                    assert v[f.channel] == f.size and np.count_nonzero(d) == 1, f
                else:  # ft_repeat: the previous packet's values
                    prev = [o for o in suite.msgs if o.role == "input_wrench" and o.stamp_ns < m.stamp_ns][-1]
                    np.testing.assert_array_equal(v, F._ft_values(prev.c))
            elif f.kind == "pose_jump":
                d = np.asarray(m.c[2]) - np.asarray(m.orig.c[2])
                assert d[f.channel] == pytest.approx(f.size) and np.count_nonzero(d) == 1, f
            elif f.kind == "quat_flip":
                np.testing.assert_array_equal(m.c[3], -np.asarray(m.orig.c[3]))
            elif f.kind == "marker_swap":
                np.testing.assert_array_equal(m.c[2][[1, 0]], m.orig.c[2][:2])
            else:  # ghost_marker
                d = m.c[2] - m.orig.c[2]
                assert d[f.channel, 0] == pytest.approx(f.size) and np.count_nonzero(d) == 1, f


def test_measured_noise_is_the_sensors() -> None:
    """σ of the F/T noise from the raw samples: the simulated sensor's (0.02 N, 0.0005 N m; bags/*.sim.yaml)."""
    sigma = F.measured_noise(FS.excerpt(), from_s=0.5)
    np.testing.assert_allclose(sigma, [0.02] * 3 + [0.0005] * 3, rtol=0.1)


# ------------------------------------------------------------------------------------------------ mocap faults
@pytest.mark.parametrize(("kind", "n"), [
    ("pose_jump", 1),         # 1, 2, 3, 5 cm (measured 2026-12-18: max 0.018 N)
    ("quat_flip", 1),         # 0 N (the gate normalises the sign)
    ("marker_swap", 1),       # 0.005 N (rejected: out_of_reach)
    ("marker_swap", 240),     # a second of swapped markers: 0.010 N
    ("ghost_marker", 1),      # 3 cm on the tip or the mid marker: 0.013 N
    ("stamp_backwards", 1),   # each input re-sent 20 ms older: 0 N (out_of_order)
    ("duplicate", 1),         # each input twice: 0 N (duplicate)
])
def test_mocap_and_stamp_faults_stay_out_of_the_estimate(suite: F.SuiteResult, kind: str, n: int) -> None:
    rs = FS.results(kind, n=n)
    assert not _fails(rs, MOCAP_N)


def test_stamp_faults_are_refused(suite: F.SuiteResult) -> None:
    """A re-sent older stamp is out_of_order, a second copy a duplicate, on each input."""
    for r in FS.results("stamp_backwards") + FS.results("duplicate"):
        inp = "wrench" if r.channel == "input_wrench" else r.channel
        why = "out_of_order" if r.kind == "stamp_backwards" else "duplicate"
        assert r.rejections == {f"{inp}:{why}": 1}, r


# ------------------------------------------------------------------------------------------------ F/T faults


@pytest.mark.parametrize("channel", range(6), ids=F.CHANNELS)
def test_single_sample_spikes(suite: F.SuiteResult, channel: int) -> None:
    """A spike of 1-100 N (0.01-1 N m) on one sample: ≤ 0.1 N, published, no estimate lost (tz meets it today)."""
    rs = FS.results("ft_spike", channel=channel, n=1, label=False)
    assert len(rs) == 5
    assert not _fails(rs, SINGLE_N)


def test_three_ms_bursts(suite: F.SuiteResult) -> None:
    """A 3-sample burst (10 N, 0.1 N m) on each channel: ≤ 0.2 N, published, no estimate lost."""
    rs = FS.results("ft_spike", n=3)
    assert len(rs) == 6
    assert not _fails(rs, BURST_N)


def test_zero_repeated_and_nan_packets(suite: F.SuiteResult) -> None:
    """Zero and repeated packets (1 and 3 samples), a NaN on each channel: within the targets, all published."""
    rs = FS.results("ft_zero") + FS.results("ft_repeat") + FS.results("ft_nan")
    assert len(rs) == 10
    assert not _fails([r for r in rs if r.n == 1], SINGLE_N) + _fails([r for r in rs if r.n > 1], BURST_N)


def test_saturation(suite: F.SuiteResult) -> None:
    """A channel at its rail for 3 ms: ≤ 0.2 N, published, no estimate lost."""
    rs = FS.results("ft_saturation")
    assert len(rs) == 2
    assert not _fails(rs, BURST_N)


def test_a_spike_below_five_sigma_is_noise(suite: F.SuiteResult) -> None:
    """3σ spikes in the suite (fx, tx): used as normal samples, published, nothing refused in their window."""
    rs = FS.results("ft_spike", label=True)
    assert len(rs) == 2
    for r in rs:
        assert r.size < F.NOISE_FAULT_SIGMAS * suite.sigma[int(r.channel)]
        assert r.published and not r.missing and not r.rejections, r


@pytest.mark.parametrize("channel", [2, 3], ids=["fz", "tx"])
def test_noise_spike_is_used_as_ungated(suite: F.SuiteResult, channel: int) -> None:
    """A 3σ spike on a quiet sample moves λ exactly as the ungated estimator's (not held, not replaced)."""
    ex = FS.excerpt()
    sigma = suite.sigma[channel]
    t = FS.quiet_sample(ex, F.suite_start_ns(ex) - 300 * F.MS, channel, sigma)
    r = F.run_step(ex, t, channel, 3.0 * sigma, samples=1, hold_s=0.03, reference=FS.UNGATED)
    assert np.isfinite(r.lam).all()
    assert np.abs(r.lam[0] - r.lam_clean[0]).max() > 1e-7  # it moved λ: used
    np.testing.assert_allclose(r.lam, r.lam_ref, rtol=0, atol=1e-9)


def test_true_step_is_followed_within_the_delay(suite: F.SuiteResult) -> None:
    """+5 N on fz, persisting: from 5 ms after it on, λ within 0.5 N of the unsmoothed estimator's λ for the same input.

    The reference is the estimator without input smoothing (``helpers.fault_suite.UNSMOOTHED``) fed the same
    stepped stream: the model's answer to the raw wrench, at once. It is checked to follow the step at its first
    sample and the step to move λ by several N, so that the bound means something. The gate holds the step's
    first samples (3 ms, ``estimator.ft_gate_burst``), then restarts the channel at the new level. (Checked
    2026-12-18: a gate holding 3 samples without restarting the channel is 1.6 N off after 5 ms; the smoother
    without the gate lags the step by 2.2 N at 5 ms, rising to a 5.9 N overshoot at 20 ms.)
    """
    ex = FS.excerpt()
    t = F.suite_start_ns(ex) - 300 * F.MS
    r = F.run_step(ex, t, 2, 5.0, hold_s=0.1, reference=FS.UNSMOOTHED)
    resp = np.linalg.norm(r.lam_ref - r.lam_clean, axis=1)
    assert np.isfinite(r.lam_ref).all() and np.isfinite(r.lam_clean).all()
    assert resp[0] >= 0.25, "the reference does not follow the step at its first sample: is its gate off?"
    assert resp[r.after(0.02)].mean() >= 2.5
    after = r.after(DELAY_S)
    assert np.isfinite(r.lam[after]).all(), "no estimate after the confirmation delay"
    off = np.linalg.norm(r.lam[after] - r.lam_ref[after], axis=1)
    assert off.max() <= 0.5, f"{off.max():.3f} N off the unsmoothed response after {DELAY_S * 1e3:.0f} ms"


# ------------------------------------------------------------------------------------------------ the recording
def test_recording_with_a_fault_every_half_second(suite: F.SuiteResult) -> None:
    """One F/T fault every 0.5 s (log-uniform 1-100 N) plus the mocap faults: issue 20's recording targets."""
    sc = FS.scenario()
    assert sc["ft_faults"] >= 20
    assert math.isfinite(sc["clean"]["rmse"]) and sc["clean"]["estimates_over_inputs"] >= 0.99
    assert sc["rmse_ratio"] <= 1.1
    assert sc["faulted"]["max_abs"] <= 0.5
    assert sc["faulted"]["estimates_over_inputs"] >= 0.99
