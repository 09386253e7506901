"""The calibration scorer (validation/calibration.py): its windows, its verdicts, its exit codes (no replay here)."""

from __future__ import annotations

import numpy as np

from flexmanip_estimator.validation import calibration as cal

NS = 1_000_000_000
T0 = 1_700_000_000 * NS


def _track(rng: np.random.Generator, n: int = 8000):
    """Estimates at 1 kHz whose errors are N(0, s²) with s varying over time, the truth zero."""
    t = T0 + np.arange(n, dtype=np.int64) * 1_000_000
    s = 0.005 * (1.0 + (np.sin(np.arange(n) / 700.0) ** 2))[:, None] * np.ones((1, 3))
    s[:1000] *= 4.0  # the first second (the warm-up window) 4x as uncertain, as after a start
    lam = rng.normal(0.0, 1.0, (n, 3)) * s
    return t, lam, s


def _cov(s: np.ndarray) -> np.ndarray:
    return np.einsum("ni,ij->nij", s * s, np.eye(3))


def test_windows_from_the_streams():
    """Occlusion: the last marker message before had a NaN; loss: a pose gap > 3 intervals, to 1 s after; warm-up:
    the first second of estimates and the first second after a 0.5 s gap in them."""
    t = T0 + np.arange(0, 5000, dtype=np.int64) * 1_000_000
    t = np.concatenate((t[t < T0 + 2 * NS], t[t >= T0 + 3 * NS]))  # no estimate in [2, 3) s: a restart
    poses = [T0 + k * NS // 240 for k in range(1200) if not 240 <= k < 264]  # 0.1 s lost at 1 s
    markers = [(T0 + k * NS // 240, 888 <= k < 960) for k in range(1200)]  # occluded 3.7-4 s
    w = cal.windows(t, poses, markers)
    at = {s: int(np.searchsorted(t, T0 + int(s * NS))) for s in (0.5, 1.05, 1.9, 2.2, 3.1, 3.5, 3.8, 4.5)}
    assert w["warmup"][at[0.5]] and w["warmup"][at[3.5]] and not w["warmup"][at[1.9]] and not w["warmup"][at[4.5]]
    assert w["tracking_loss"][at[1.05]] and w["tracking_loss"][at[1.9]] and not w["tracking_loss"][at[3.1]]
    assert w["occlusion"][at[3.8]] and not w["occlusion"][at[3.5]] and not w["occlusion"][at[4.5]]


def test_a_calibrated_sigma_passes():
    rng = np.random.default_rng(1)
    t, lam, s = _track(rng)
    r = cal.score(t, lam, _cov(s), t, np.zeros_like(lam), pose_ns=list(t[::4]), markers=[])
    assert r["ok"], {k: a["misses"] for k, a in r["axes"].items()}
    for a in r["axes"].values():
        assert 0.93 < a["coverage"] < 0.975 and all(0.9 < q < 0.99 for q in a["quartiles"])


def test_a_constant_sigma_fails_in_the_quartiles():
    """σ = the overall RMS (with a ripple unrelated to the error, so that its quartiles are random): the warm-up
    window, where the errors are 4x larger, is under-covered: a σ that does not track the error misses."""
    rng = np.random.default_rng(2)
    t, lam, s = _track(rng)
    c = np.full_like(s, float(np.sqrt(np.mean(lam * lam))))
    c = c * (1.0 + 1e-3 * rng.random(c.shape))
    r = cal.score(t, lam, _cov(c), t, np.zeros_like(lam), pose_ns=list(t[::4]), markers=[])
    assert not r["ok"]
    assert all(any(m.startswith("warmup") for m in a["misses"]) for a in r["axes"].values())


def test_an_inflated_sigma_fails():
    """3 x σ: coverage ~1.0 > 0.99, and median σ > 1.5 x RMSE."""
    rng = np.random.default_rng(3)
    t, lam, s = _track(rng)
    r = cal.score(t, lam, _cov(3.0 * s), t, np.zeros_like(lam), pose_ns=list(t[::4]), markers=[])
    misses = r["axes"]["x"]["misses"]
    assert any(m.startswith("coverage") for m in misses) and any("RMSE" in m for m in misses)


def test_cli_usage_errors_exit_2(tmp_path, capsys):
    assert cal.main(["nonsense"]) == 2
    assert cal.main(["dev", "--cache", str(tmp_path)]) == 2
    assert "not in the cache" in capsys.readouterr().err
