"""numba set-up of the estimation kernels: explicit signatures, one disk cache keyed by their sources.

Every kernel is compiled from its explicit signature when its module is imported (or loaded from the
disk cache), then compilation is switched off: a call with other argument types raises a TypeError
instead of compiling on the hot path.

The cache directory is ``<base>/<hash>``, ``hash`` covering the source of every kernel module of this
package (all but :data:`NOT_KERNELS`), numba's and Python's versions: numba itself keys a cached function
only by the file that defines it, so an edit of a kernel called from another file would not invalidate it.
The cached files sit in that directory itself, with the hash as their source stamp (:class:`KernelLocator`),
not in numba's per-source-folder subdirectory: a copy of the package at another path (a colcon or pip install,
a read-only prefix, another checkout) loads the same cache.

``<base>`` is the first of these that can be written (:func:`cache_bases`): ``$FLEXMANIP_NUMBA_CACHE``;
``$XDG_CACHE_HOME/flexmanip_estimator/numba`` (``~/.cache/...`` when XDG_CACHE_HOME is unset; a relative
value is ignored, as the XDG spec says); a per-user folder under the system's temporary directory, used
only if it is this user's and no one else can write it (its pickled cache is loaded as code). So an install
into a read-only prefix still starts (it never writes next to the installed sources), also with HOME unset
or unwritable. When none can be written the kernels are compiled at every start (``CACHE_DIR`` is then
None). :func:`load_info` says how the kernels were loaded (the node logs it; ``python -m
flexmanip_estimator.estimation.kernel --warm`` fills the cache once before tests and parallel replays).

Start-up loads only the entry points (:data:`ENTRY_POINTS`, the kernels Python calls): a cached kernel's
machine code already contains every kernel it calls, so once the cache is complete (the stamp file
:data:`COMPLETE`, written by :func:`load_info` after a start that compiled or loaded every kernel from its
signature) the other kernels are left uncompiled numba dispatchers, loaded from the cache only if Python
calls one (the tests do). Loading all ~90 took ~1.1 s at every start (node, replay, each ``--jobs`` worker,
each node a test starts); the ~15 entry points take a fraction of it. Without the stamp (a cold or a new
cache) every kernel is compiled from its explicit signature first, as callers must see them; a start that
finds an entry point missing from a stamped cache removes the stamp, so the next start compiles in full.

A cold (or incomplete) cache is compiled by several processes together (coop.py): this one, the helpers
it starts (``FLEXMANIP_KERNEL_JOBS``, default the usable CPUs up to 4) and any other process that starts
on the same cache; each kernel is compiled once, by the process that claims it first.

``NUMBA_DISABLE_JIT=1`` runs the kernels as plain Python (debugging, coverage): slow, same results.
"""

from __future__ import annotations

import hashlib
import importlib
import os
import shutil
import stat
import sys
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numba
from numba import types
from numba.core import caching

from flexmanip_estimator.estimation.kernel import coop

F = TypeVar("F", bound=Callable[..., Any])

KERNEL_DIR = Path(__file__).resolve().parent
DISABLED: bool = bool(int(os.environ.get("NUMBA_DISABLE_JIT", "0") or "0"))
#: files of this package that define no kernel (the Python side, the warm-up command): not in the hash
NOT_KERNELS = frozenset({"api.py", "__main__.py", "coop.py"})
#: every kernel module (imported by :func:`load_info`)
MODULES = ("so3", "model", "noise", "smoother", "filter", "fusion")


def source_hash() -> str:
    """Hash of every kernel module's source, numba's and Python's versions (16 hex digits)."""
    h = hashlib.sha256()
    h.update(f"{numba.__version__} {sys.version_info[:3]}".encode())
    for p in sorted(KERNEL_DIR.glob("*.py")):
        if p.name in NOT_KERNELS:
            continue
        h.update(p.name.encode())
        h.update(p.read_bytes())
    return h.hexdigest()[:16]


def _writable(d: Path) -> bool:
    try:
        d.mkdir(parents=True, exist_ok=True)
        probe = d / f".probe-{os.getpid()}"
        probe.write_bytes(b"")
        probe.unlink()
        return True
    except OSError:
        return False


def _private(d: Path) -> bool:
    """``d`` is a directory (not a symlink) of this user that no one else can write (made so if missing)."""
    if not hasattr(os, "getuid"):
        return True
    try:
        d.mkdir(mode=0o700, exist_ok=True)
        st = d.lstat()
    except OSError:
        return False
    return stat.S_ISDIR(st.st_mode) and st.st_uid == os.getuid() and not st.st_mode & 0o022


def _home_cache() -> Path | None:
    """``~/.cache``, or None without a usable absolute home ('/' or none: a daemon's or nobody's)."""
    try:
        home = Path.home()
    except (RuntimeError, KeyError):  # HOME unset and no passwd entry
        return None
    return home / ".cache" if home.is_absolute() and home != Path("/") else None


def cache_bases() -> list[Path]:
    """The candidate cache bases, in the order they are tried (see the module doc), all absolute."""
    out = []
    env = os.environ.get("FLEXMANIP_NUMBA_CACHE")
    if env:
        out.append(Path(env).absolute())
    xdg = os.environ.get("XDG_CACHE_HOME", "")
    root = Path(xdg) if xdg and Path(xdg).is_absolute() else _home_cache()
    if root is not None:
        out.append(root / "flexmanip_estimator" / "numba")
    uid = os.getuid() if hasattr(os, "getuid") else 0
    out.append(Path(tempfile.gettempdir()) / f"flexmanip_estimator-numba-{uid}")
    return out


def _choose_cache_dir(key: str) -> Path | None:
    bases = cache_bases()
    for n, base in enumerate(bases):
        if n == len(bases) - 1 and not _private(base):  # the shared temporary directory
            continue
        d = base / key
        if _writable(d):
            return d
    return None


SOURCE_HASH = source_hash()
CACHE_DIR: Path | None = None if DISABLED else _choose_cache_dir(SOURCE_HASH)
#: the kernels Python calls (module -> names); every other kernel is only called from compiled kernels
ENTRY_POINTS: dict[str, frozenset[str]] = {
    "fusion": frozenset({"e_reset", "e_pose", "e_markers", "e_twist", "e_wrench", "sigmas"}),
    "filter": frozenset({"sigma"}),
    "model": frozenset({"interp_index", "dyn_coeffs", "dphi2_max", "dyn_axial", "kinematics", "solve_flat",
                        "solve_many"}),
}
COMPLETE = ".complete"  # stamp in CACHE_DIR: every kernel of this hash is in the cache
LAZY: bool = CACHE_DIR is not None and (CACHE_DIR / COMPLETE).is_file()
PRUNE_DAYS = 14.0  # another hash's folder not started from for this long is deleted when a new one completes
if LAZY:
    try:  # the stamp's mtime says when this folder was last used (prune_old_caches)
        os.utime(CACHE_DIR / COMPLETE)  # type: ignore[operator]
    except OSError:
        pass


def prune_old_caches(keep: Path, days: float = PRUNE_DAYS) -> list[Path]:
    """Delete the other kernel-hash folders beside ``keep`` not used for ``days`` (returns them).

    Every edit of a kernel source or numba upgrade compiles into a new folder (~30 MB); a start from a
    folder touches its ``.complete`` stamp, so a folder another checkout or install still starts from is
    kept. Only folders named like a hash (16 hex digits) are considered.
    """
    cutoff = time.time() - days * 86400.0
    gone: list[Path] = []
    try:
        siblings = list(keep.parent.iterdir())
    except OSError:
        return gone
    for d in siblings:
        if d == keep or len(d.name) != 16 or any(c not in "0123456789abcdef" for c in d.name) or d.is_symlink():
            continue
        try:
            stamp = d / COMPLETE
            used = stamp.stat().st_mtime if stamp.exists() else d.stat().st_mtime
        except OSError:
            continue
        if used < cutoff and d.is_dir():
            shutil.rmtree(d, ignore_errors=True)
            gone.append(d)
    return gone


def is_entry_point(fn: Callable[..., Any]) -> bool:
    """``fn`` (a kernel's Python function) is called from Python: listed in :data:`ENTRY_POINTS`."""
    return fn.__name__ in ENTRY_POINTS.get(fn.__module__.rpartition(".")[2], ())


class KernelLocator(caching._CacheLocator):
    """numba's cache locator for this package's kernels: :data:`CACHE_DIR` itself, stamped with the hash.

    numba's own locators put a function's cache in a folder named after the absolute path of its source
    folder and stamp it with the file's mtime (before numba 0.68) or content: a copy of the package elsewhere
    would compile again. The hash in ``CACHE_DIR``'s name already covers every kernel source. Functions of
    other files (numba users besides this package) are left to numba's locators.
    """

    def __init__(self, py_func: Any, py_file: str) -> None:
        self._lineno = py_func.__code__.co_firstlineno

    def get_cache_path(self) -> str:
        """The directory of the cached files."""
        return str(CACHE_DIR)

    def get_source_stamp(self) -> str:
        """What a cached index must have been written with."""
        return SOURCE_HASH

    def get_disambiguator(self) -> str:
        """Two functions of one name in one module: the line."""
        return str(self._lineno)

    @classmethod
    def from_function(cls, py_func: Any, py_file: str) -> KernelLocator | None:
        """A locator for a function of this package's kernel modules (None for any other)."""
        if CACHE_DIR is None or Path(py_file).resolve().parent != KERNEL_DIR:
            return None
        self = cls(py_func, py_file)
        try:
            self.ensure_cache_path()
        except OSError:
            return None
        return self


if CACHE_DIR is not None:
    # first for the compiled functions' caches (dispatchers): a per-class list, not numba's shared one
    _impl = caching.CompileResultCacheImpl
    if KernelLocator not in _impl._locator_classes:
        _impl._locator_classes = [KernelLocator, *_impl._locator_classes]

KERNELS: list[Any] = []  # every dispatcher compiled or loaded at import, in decoration order
DEFERRED: list[Any] = []  # the kernels left uncompiled at import (LAZY: not entry points)
INLINED: list[Any] = []  # compiled only inside their callers (``kernel(inline=True)``)
_seconds = [0.0]  # summed time of the decorations (compile or cache load)
#: a helper process of a shared cold compile (coop.py): it compiles what it claims and loads nothing else
HELPER: bool = os.environ.get(coop.HELPER_ENV, "") == "1"
#: a cache that is not complete is compiled together with any other process that starts on it (coop.py)
COOP: coop.Coop | None = None
if CACHE_DIR is not None and not LAZY and not DISABLED:
    try:
        COOP = coop.Coop(CACHE_DIR)
    except OSError:
        COOP = None
_spawned = [HELPER]  # the helpers are started by the first kernel this process decorates, at most once


def _spawn_helpers() -> None:
    if not _spawned[0] and COOP is not None and CACHE_DIR is not None and coop.jobs() > 1:
        COOP.spawn_helpers(coop.jobs() - 1, CACHE_DIR.parent, KERNEL_DIR.parents[2])
    _spawned[0] = True


def _compile_own(d: Any, signature: Any) -> None:
    """Compile (or load from the cache) a kernel by its signature, then close it (no compilation after it)."""
    t0 = time.perf_counter()
    d.compile(signature)
    d.disable_compile()
    _seconds[0] += time.perf_counter() - t0
    KERNELS.append(d)


def _by_signature(d: Any, signature: Any) -> Callable[..., Any]:
    """A deferred kernel's first direct call: its explicit signature (from the cache), then no compilation.

    numba's dispatcher calls ``_compile_for_args`` when no compiled version matches and compilation is on,
    and calls what it returns with the arguments: here the dispatcher again, now closed, so other
    argument types raise TypeError exactly as for a kernel compiled at import.
    """

    def first_call(*args: Any, **kws: Any) -> Any:
        if COOP is not None and id(d) in COOP.pending:  # another process compiles it: wait, load
            COOP.wait(d, _compile_own)
        else:
            d.compile(signature)
            d.disable_compile()
        return d.__call__

    return first_call


def kernel(signature: Any, inline: bool = False) -> Callable[[F], F]:
    """``@kernel(sig)``: numba.njit with an explicit signature, cached, no compilation after it.

    With a complete cache (:data:`LAZY`) a kernel that is no entry point is not loaded (module doc).
    ``error_model="numpy"``: a division by zero gives inf/NaN instead of raising, the callers check
    finiteness where the Python reference raised (same outcome). On a cache that is not complete the
    kernel is compiled by whichever process claims it first (:data:`COOP`, coop.py).

    ``inline=True``, for a thin kernel with one caller (``k_wrench`` between ``e_wrench`` and
    ``at_wrench``): numba inlines its IR into the caller and never compiles it on its own. Every compiled
    kernel links everything it calls and optimises that closure again, so each link of a chain of
    one-caller kernels cost a compile of the whole chain below it (k_wrench 5-8 s of a cold compile).
    Not for large kernels with large closures: numba's IR inlining grows faster than the code it saves
    (all 44 one-caller kernels inlined took e_wrench from 5 to 160 s). A direct call from Python (a test)
    compiles it by its signature, as a deferred kernel.
    """

    def deco(fn: F) -> F:
        if DISABLED:
            return fn
        opts: dict[str, Any] = {"cache": CACHE_DIR is not None, "error_model": "numpy", "nogil": True}
        d: Any
        if inline:
            d = numba.njit(inline="always", **opts)(fn)
            d._compile_for_args = _by_signature(d, signature)
            INLINED.append(d)
            if COOP is not None:
                COOP.inlined[id(fn)] = d
            return d
        d = numba.njit(**opts)(fn)  # compiled below by its signature, or left for a later first call
        claimed = False
        if COOP is not None:
            _spawn_helpers()
            k = coop.key(fn)
            if COOP.done(k):  # compiled by another process before this one got here: load it below
                COOP.loaded += 1
            else:
                if not COOP.claim(k):  # another process compiles it
                    d._compile_for_args = _by_signature(d, signature)
                    COOP.pending[id(d)] = (d, signature, k)
                    if is_entry_point(fn) and not HELPER:  # Python calls it: ready when the import returns
                        COOP.wait(d, _compile_own)
                    return d
                claimed = True
                COOP.ready(fn, _compile_own)
        if LAZY and not is_entry_point(fn):
            d._compile_for_args = _by_signature(d, signature)  # a direct call from Python
            DEFERRED.append(d)
            return d
        _compile_own(d, signature)
        if claimed:
            COOP.mark_done(k)  # type: ignore[union-attr]
        if LAZY and sum(d.stats.cache_misses.values()):  # an entry point missing: compile all next time
            (CACHE_DIR / COMPLETE).unlink(missing_ok=True)  # type: ignore[operator]
        return d

    return deco


@dataclass(frozen=True)
class LoadInfo:
    """How the kernels were loaded: :func:`load_info`."""

    kernels: int  #: dispatchers (0 under NUMBA_DISABLE_JIT)
    seconds: float  #: time spent compiling or loading them (their decorations, whoever imported them)
    hits: int  #: signatures loaded from the disk cache
    misses: int  #: signatures compiled (not in the cache, or no cache)
    cache_dir: Path | None
    shared: int = 0  #: kernels another process compiled for this cold cache, loaded here (coop.py)
    processes: int = 0  #: this process and the helpers it started, for a cold cache (coop.py)

    @property
    def warm(self) -> bool:
        """Every kernel came from the disk cache (none compiled, here or by another process for this start)."""
        return self.kernels > 0 and self.misses == 0 and self.shared == 0

    def describe(self) -> str:
        """One line for a log."""
        if DISABLED:
            return "kernels: NUMBA_DISABLE_JIT is set, the kernels run as plain Python (slow)"
        where = f"cache {self.cache_dir}" if self.cache_dir else "no writable cache directory: every start compiles"
        if self.warm:
            state = "warm cache"
        elif self.hits == 0:
            state = "cold cache, compiled" if self.cache_dir else "compiled"
            if self.shared:
                state += f" together with other processes ({self.shared} compiled by them"
                state += f", {self.processes - 1} started here)" if self.processes > 1 else ")"
        else:
            state = f"cache partly warm ({self.hits} loaded, {self.misses} compiled)"
        return f"kernels: {self.kernels} ready in {self.seconds:.2f} s ({state}; {where})"


def load_info() -> LoadInfo:
    """Import every kernel module (compiling or loading them now if not yet done) and say how it went."""
    for m in MODULES:
        importlib.import_module(f"{__package__}.{m}")
    shared = processes = 0
    if COOP is not None:
        COOP.finish(_compile_own, helper=HELPER)
        shared, processes = COOP.loaded, 1 + len(COOP.helpers)
    hits = sum(sum(d.stats.cache_hits.values()) for d in KERNELS) - shared
    misses = sum(sum(d.stats.cache_misses.values()) for d in KERNELS)
    if CACHE_DIR is not None and not LAZY and not HELPER:  # every kernel compiled or loaded: complete
        try:
            (CACHE_DIR / COMPLETE).write_text(f"{len(KERNELS)} kernels\n")
        except OSError:
            pass
        prune_old_caches(CACHE_DIR)
    waited = COOP.waited_s if COOP is not None else 0.0
    return LoadInfo(len(KERNELS), _seconds[0] + waited, hits, misses, CACHE_DIR, shared, processes)


# common types of the signatures
f8 = types.float64
i8 = types.int64
b1 = types.boolean
f8_1 = types.Array(types.float64, 1, "C")
f8_2 = types.Array(types.float64, 2, "C")
f8_3 = types.Array(types.float64, 3, "C")
i8_1 = types.Array(types.int64, 1, "C")
i8_2 = types.Array(types.int64, 2, "C")
