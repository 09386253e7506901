"""A cold compile shared by processes: each kernel is compiled once, by one process; the others load it.

A cold cache used to cost one process 75-100 s: numba compiles one kernel at a time, and each compiled
kernel links and optimises again the machine code of everything it calls. The kernels form a call graph,
not a chain, so a second process can compile one branch while the first compiles another.

How (all in the cache directory, so any processes that start on one cold cache cooperate: the node and
its helper, pytest-xdist workers, ``--jobs`` workers):

* every kernel has a key (module, name, line). A process that reaches a kernel in decoration order
  **claims** it by creating ``.claims/<key>`` exclusively (``O_EXCL``: one winner), compiles it (numba
  saves it to the cache) and then creates ``.claims/<key>.done``;
* a kernel claimed by another process is left pending. Before a process compiles a kernel it waits for
  the pending kernels it calls (through the kernels inlined into it, see ``jit.kernel(inline=True)``) and
  loads them from the cache: a cached kernel keeps the code its callers link;
* a claim whose process is gone (``kill(pid, 0)``), or older than :data:`STALE_S`, is taken over. So a
  helper that crashes or is killed costs time, never a start;
* :func:`spawn_helpers` starts ``jobs - 1`` helper processes (``python -m ...kernel --helper``) that
  walk the same kernels, compile what they claim and exit. ``FLEXMANIP_KERNEL_JOBS`` sets ``jobs``
  (default: the CPUs this process may use, at most :data:`MAX_JOBS`); ``1`` compiles alone.

The order is the kernels' decoration order, in which every kernel's callees come first, so a wait is
always for a kernel whose own callees are ready: no two processes wait for each other.
"""

from __future__ import annotations

import atexit
import os
import subprocess
import sys
import time
import types as pytypes
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

CLAIMS = ".claims"
STALE_S = 600.0  # a claim this old without its ``.done`` is taken over (a pid may be reused)
POLL_S = 0.02
MAX_JOBS = 4
HELPER_ENV = "FLEXMANIP_KERNEL_HELPER"  # set in the helpers: they spawn none
JOBS_ENV = "FLEXMANIP_KERNEL_JOBS"


def jobs() -> int:
    """Processes for a cold compile: ``$FLEXMANIP_KERNEL_JOBS`` or the usable CPUs (at most MAX_JOBS)."""
    env = os.environ.get(JOBS_ENV, "").strip()
    if env:
        try:
            return max(1, int(env))
        except ValueError:
            pass
    try:
        n = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        n = os.cpu_count() or 1
    return max(1, min(MAX_JOBS, n))


def key(fn: Callable[..., Any]) -> str:
    """A kernel's key: module, name, first line (two kernels of one name in a module differ by line)."""
    return f"{fn.__module__.rpartition('.')[2]}.{fn.__name__}.{fn.__code__.co_firstlineno}"


class Coop:
    """The claims of one process on one cache directory (``jit`` owns the only instance)."""

    def __init__(self, cache_dir: Path) -> None:
        self.dir = cache_dir / CLAIMS
        self.dir.mkdir(exist_ok=True)
        self.pending: dict[int, tuple[Any, Any, str]] = {}  # id(dispatcher) -> (dispatcher, signature, key)
        self.inlined: dict[int, Any] = {}  # id(py_func) -> dispatcher of the kernels inlined into callers
        self.loaded = 0  # kernels compiled by another process, loaded here
        self.waited_s = 0.0
        self.helpers: list[subprocess.Popen[bytes]] = []

    def done(self, k: str) -> bool:
        """The kernel is in the cache."""
        return (self.dir / f"{k}.done").exists()

    def claim(self, k: str) -> bool:
        """Claim the kernel for this process (True) unless another process has."""
        try:
            fd = os.open(self.dir / k, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
        except FileExistsError:
            return False
        with os.fdopen(fd, "w") as f:
            f.write(str(os.getpid()))
        return True

    def mark_done(self, k: str) -> None:
        """The claimed kernel is compiled and in the cache."""
        (self.dir / f"{k}.done").touch()

    def _stale(self, k: str) -> bool:
        p = self.dir / k
        try:
            text = p.read_text()
            age = time.time() - p.stat().st_mtime
        except OSError:  # removed by a process that took it over: claim again
            return True
        if age > STALE_S:
            return True
        if not text:  # being written
            return False
        try:
            os.kill(int(text), 0)
        except ProcessLookupError:
            return True
        except (PermissionError, ValueError):
            return False
        return False

    def callees(self, fn: Callable[..., Any]) -> Iterator[Any]:
        """The pending kernels ``fn`` calls, directly or through kernels inlined into it."""
        seen: set[int] = set()
        stack = [fn]
        while stack:
            f = stack.pop()
            g = f.__globals__
            for name in f.__code__.co_names:
                obj = g.get(name)
                if obj is None or isinstance(obj, pytypes.ModuleType) or id(obj) in seen:
                    continue
                seen.add(id(obj))
                if id(obj) in self.pending:
                    yield obj
                py = getattr(obj, "py_func", None)
                if py is not None and id(py) in self.inlined:
                    stack.append(py)

    def wait(self, d: Any, compile_own: Callable[[Any, Any], None]) -> None:
        """Make the pending kernel ``d`` ready here.

        Load it once its claimer is done, or compile it with ``compile_own(d, signature)`` (claim taken over).
        """
        entry = self.pending.pop(id(d), None)
        if entry is None:
            return
        _, sig, k = entry
        t0 = time.perf_counter()
        while not self.done(k):
            if self._stale(k):
                (self.dir / k).unlink(missing_ok=True)
                if self.claim(k):
                    self.waited_s += time.perf_counter() - t0
                    self.ready(d.py_func, compile_own)
                    compile_own(d, sig)
                    self.mark_done(k)
                    return
            time.sleep(POLL_S)
        self.waited_s += time.perf_counter() - t0
        self.loaded += 1
        compile_own(d, sig)  # a cache hit

    def ready(self, fn: Callable[..., Any], compile_own: Callable[[Any, Any], None]) -> None:
        """Before ``fn`` is compiled: every pending kernel it calls, loaded (or compiled) here."""
        for d in list(self.callees(fn)):
            self.wait(d, compile_own)

    def finish(self, compile_own: Callable[[Any, Any], None], helper: bool) -> None:
        """Every pending kernel ready here (a helper only compiles what it claimed: it loads none)."""
        if not helper:
            for d, _, _ in list(self.pending.values()):
                self.wait(d, compile_own)
        for p in self.helpers:
            try:
                p.wait(timeout=10.0)
            except subprocess.TimeoutExpired:
                pass

    def spawn_helpers(self, n: int, cache_base: Path, package_root: Path) -> None:
        """Start ``n`` helper processes on this cache (stopped at this process's exit if still running)."""
        env = dict(os.environ)
        env[HELPER_ENV] = "1"
        env["FLEXMANIP_NUMBA_CACHE"] = str(cache_base)
        env["PYTHONPATH"] = os.pathsep.join(p for p in (str(package_root), env.get("PYTHONPATH", "")) if p)
        for _ in range(n):
            try:
                self.helpers.append(subprocess.Popen(
                    [sys.executable, "-m", "flexmanip_estimator.estimation.kernel", "--helper"], env=env,
                    stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
            except OSError:
                break
        if self.helpers:
            atexit.register(self._stop_helpers)

    def _stop_helpers(self) -> None:
        for p in self.helpers:
            if p.poll() is None:
                p.terminate()
