"""The cold compile shared by processes (estimation/kernel/coop.py): claims, waits, take-overs.

No kernel compiles here: the dispatchers are stand-ins and ``compile_own`` records its calls. The real
thing runs at every cold ``make test`` / ``make demo`` (their ``--warm`` step): measured 2026-12-18 on the
2-core VM, 90 kernels in 44-46 s with one helper (39-48 compiled by it), 68-81 s alone.
"""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from pathlib import Path
from typing import Any

import pytest

from flexmanip_estimator.estimation.kernel import coop

K = "fusion.e_wrench.1300"


class _D:
    """A dispatcher stand-in: coop reads only ``py_func``."""

    def __init__(self, fn: Any) -> None:
        self.py_func = fn


def _leaf_body() -> None:
    pass


def _inlined_body() -> Any:
    return _B()


def _caller_body() -> Any:
    return _A() + _INL()


_A, _B, _INL, _LEAF = _D(_leaf_body), _D(_leaf_body), _D(_inlined_body), _D(_leaf_body)


def _recorder() -> tuple[list[tuple[Any, Any]], Any]:
    calls: list[tuple[Any, Any]] = []
    return calls, lambda d, sig: calls.append((d, sig))


def _dead_pid() -> int:
    p = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True,
                       check=True)
    return int(p.stdout)


def test_one_claim_wins(tmp_path: Path) -> None:
    a, b = coop.Coop(tmp_path), coop.Coop(tmp_path)
    assert a.claim(K)
    assert not b.claim(K)
    assert (tmp_path / coop.CLAIMS / K).read_text() == str(os.getpid())
    assert not b.done(K)
    a.mark_done(K)
    assert b.done(K)


def test_wait_loads_what_a_live_claimer_compiled(tmp_path: Path) -> None:
    """The claimer is alive (this process): wait until its ``.done``, then load (compile_own: a cache hit)."""
    other, me = coop.Coop(tmp_path), coop.Coop(tmp_path)
    assert other.claim(K)
    d = _D(_leaf_body)
    me.pending[id(d)] = (d, "sig", K)
    calls, own = _recorder()
    timer = threading.Timer(0.3, other.mark_done, (K,))
    timer.start()
    t0 = time.perf_counter()
    me.wait(d, own)
    timer.join()
    assert time.perf_counter() - t0 >= 0.25  # it waited, it did not take the live claim over
    assert calls == [(d, "sig")] and me.loaded == 1 and id(d) not in me.pending
    assert me.waited_s >= 0.25


@pytest.mark.parametrize("how", ["dead_pid", "too_old"])
def test_an_abandoned_claim_is_taken_over(tmp_path: Path, how: str) -> None:
    """A claimer that died (or a claim older than STALE_S: a reused pid) is not waited for: compile it here."""
    me = coop.Coop(tmp_path)
    claim = tmp_path / coop.CLAIMS / K
    claim.write_text(str(_dead_pid() if how == "dead_pid" else os.getpid()))
    if how == "too_old":
        old = time.time() - coop.STALE_S - 1
        os.utime(claim, (old, old))
    d = _D(_leaf_body)
    me.pending[id(d)] = (d, "sig", K)
    calls, own = _recorder()
    me.wait(d, own)
    assert calls == [(d, "sig")] and me.loaded == 0  # compiled here, not loaded
    assert me.done(K) and claim.read_text() == str(os.getpid())


def test_callees_seen_through_inlined_kernels(tmp_path: Path) -> None:
    """_caller calls _A directly and _B through the inlined _INL: both pending callees; not _LEAF."""
    me = coop.Coop(tmp_path)
    for n, d in enumerate((_A, _B, _LEAF)):
        me.pending[id(d)] = (d, "sig", f"m.f.{n}")
    assert {id(d) for d in me.callees(_caller_body)} == {id(_A)}  # _INL not registered as inlined yet
    me.inlined[id(_inlined_body)] = _INL
    assert {id(d) for d in me.callees(_caller_body)} == {id(_A), id(_B)}


def test_ready_waits_for_the_callees_in_order(tmp_path: Path) -> None:
    me, other = coop.Coop(tmp_path), coop.Coop(tmp_path)
    me.inlined[id(_inlined_body)] = _INL
    for n, d in enumerate((_A, _B)):
        me.pending[id(d)] = (d, n, f"m.f.{n}")
        assert other.claim(f"m.f.{n}")
        other.mark_done(f"m.f.{n}")
    calls, own = _recorder()
    me.ready(_caller_body, own)
    assert sorted(sig for _, sig in calls) == [0, 1] and not me.pending and me.loaded == 2


@pytest.mark.parametrize("helper", [False, True])
def test_finish(tmp_path: Path, helper: bool) -> None:
    """The starting process ends with every kernel loaded; a helper loads none it did not compile."""
    me, other = coop.Coop(tmp_path), coop.Coop(tmp_path)
    d = _D(_leaf_body)
    me.pending[id(d)] = (d, "sig", K)
    assert other.claim(K)
    other.mark_done(K)
    calls, own = _recorder()
    me.finish(own, helper=helper)
    assert calls == ([] if helper else [(d, "sig")])


def test_jobs(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv(coop.JOBS_ENV, "3")
    assert coop.jobs() == 3
    monkeypatch.setenv(coop.JOBS_ENV, "0")
    assert coop.jobs() == 1
    monkeypatch.setenv(coop.JOBS_ENV, "many")
    assert 1 <= coop.jobs() <= coop.MAX_JOBS
    monkeypatch.delenv(coop.JOBS_ENV)
    assert coop.jobs() == min(coop.MAX_JOBS, len(os.sched_getaffinity(0)))


def test_key_names_module_function_and_line() -> None:
    assert coop.key(_leaf_body) == f"test_kernel_coop._leaf_body.{_leaf_body.__code__.co_firstlineno}"
