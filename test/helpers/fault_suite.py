"""The fault-injection suite of issue 20 on an excerpt of ``bags/vigorous``, run once per test session.

:func:`suite` reads the excerpt and runs :func:`flexmanip_estimator.validation.faults.run_suite` on it (every
fault kind of the issue, 0.15 s apart, seed 0), with the clean run; :func:`scenario` the issue's recording on
the same excerpt. Both are cached (a module fixture calls them once; a second test module would share them).
"""

from __future__ import annotations

import functools
from pathlib import Path
from typing import Any

import numpy as np

from flexmanip_estimator.validation import faults as F

ROOT = Path(__file__).resolve().parents[2]
BAG = ROOT / "bags" / "vigorous"
SPACING_S = 0.15
SEED = 0
#: The params that switch the F/T fault gate off (dotted names): the reference of the noise-spike test is the
#: same estimator with these applied (a sample within 5σ must be used exactly as without the gate).
UNGATED: dict[str, Any] = {"estimator.ft_gate": False}
#: The reference of the true-step test: the estimator with no input smoothing (so no gate either), which answers
#: a step of the input wrench at its first sample: what the model makes of the raw wrench, with no lag.
UNSMOOTHED: dict[str, Any] = {"estimator.input_smoothing": False}


@functools.cache
def excerpt() -> F.Excerpt:
    faults = F.suite_faults(noise_sigma=[0.0] * 6)
    return F.read_excerpt(BAG, seconds=F.suite_seconds(faults, spacing_s=SPACING_S))


@functools.cache
def suite() -> F.SuiteResult:
    return F.run_suite(excerpt(), spacing_s=SPACING_S, seed=SEED, clean=True)


@functools.cache
def scenario() -> dict[str, Any]:
    res = suite()
    return F.run_scenario(excerpt(), seed=SEED, clean=res.clean)


def results(kind: str, *, channel: int | str | None = None, n: int | None = None,
            label: bool | None = None) -> list[F.FaultResult]:
    """The suite's results of one kind (optionally one channel, burst length; ``label``: the noise spikes)."""
    res = suite()
    out = [r for r in res.results if r.kind == kind and (channel is None or r.channel == channel)
           and (n is None or r.n == n)]
    if label is not None:
        out = [r for r in out if ("(noise)" in r.name) == label]
    assert out, (kind, channel, n)
    return out


def quiet_sample(ex: F.Excerpt, t_ns: int, channel: int, sigma: float, *, half: int = 10) -> int:
    """The stamp of the first input wrench at or after ``t_ns`` whose own noise is below ``sigma`` on ``channel``.

    (Its deviation from a quadratic through its ``half`` neighbours on each side: a spike of 3σ on it stays below
    5σ of the signal, whatever a gate compares it with.)
    """
    st, v = ex.wrench_array()
    k = int(np.searchsorted(st, t_ns))
    while k + half < st.size:
        idx = np.r_[k - half:k, k + 1:k + half + 1]
        c = np.polyfit(idx - k, v[idx, channel], 2)
        if abs(v[k, channel] - c[-1]) < sigma:
            return int(st[k])
        k += 1
    raise AssertionError("no quiet sample")
