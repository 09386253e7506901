"""numba set-up of the estimation kernels: explicit signatures, one disk cache keyed by their sources.

Every kernel is compiled from its explicit signature when its module is imported (or loaded from the
disk cache), then compilation is switched off: a call with other argument types raises a TypeError
instead of compiling on the hot path.

The cache directory is ``<base>/<hash>``, ``hash`` covering the source of every module of this package,
numba's and Python's versions: numba itself keys a cached function only by the file that defines it, so
an edit of a kernel called from another file would not invalidate it. ``<base>`` is, in this order:
``$FLEXMANIP_NUMBA_CACHE``; ``$XDG_CACHE_HOME/flexmanip_estimator/numba`` (``~/.cache/...``); a
per-user folder under the system's temporary directory. The first one that can be written is used,
so an install into a read-only prefix still starts (it never writes next to the installed sources).
When none can be written the kernels are compiled at every start (``CACHE_DIR`` is then None).

``NUMBA_DISABLE_JIT=1`` runs the kernels as plain Python (debugging, coverage): slow, same results.
"""

from __future__ import annotations

import hashlib
import os
import sys
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import numba
from numba import types

F = TypeVar("F", bound=Callable[..., Any])

KERNEL_DIR = Path(__file__).resolve().parent
DISABLED: bool = bool(int(os.environ.get("NUMBA_DISABLE_JIT", "0") or "0"))


def source_hash() -> str:
    """Hash of every kernel module's source, numba's and Python's versions (16 hex digits)."""
    h = hashlib.sha256()
    h.update(f"{numba.__version__} {sys.version_info[:3]}".encode())
    for p in sorted(KERNEL_DIR.glob("*.py")):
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


def cache_bases() -> list[Path]:
    """The candidate cache bases, in the order they are tried (see the module doc)."""
    out = []
    env = os.environ.get("FLEXMANIP_NUMBA_CACHE")
    if env:
        out.append(Path(env))
    xdg = os.environ.get("XDG_CACHE_HOME") or (str(Path.home() / ".cache") if Path.home() != Path("/") else "")
    if xdg:
        out.append(Path(xdg) / "flexmanip_estimator" / "numba")
    uid = os.getuid() if hasattr(os, "getuid") else 0
    out.append(Path(tempfile.gettempdir()) / f"flexmanip_estimator-numba-{uid}")
    return out


def _choose_cache_dir() -> Path | None:
    key = source_hash()
    for base in cache_bases():
        d = base / key
        if _writable(d):
            return d
    return None


CACHE_DIR: Path | None = None if DISABLED else _choose_cache_dir()
if CACHE_DIR is not None:
    # read by numba when a cache=True function is decorated: set before any kernel module is imported
    numba.config.CACHE_DIR = str(CACHE_DIR)  # type: ignore[attr-defined]


def kernel(signature: Any) -> Callable[[F], F]:
    """``@kernel(sig)``: numba.njit with an explicit signature, cached, no compilation after it.

    ``error_model="numpy"``: a division by zero gives inf/NaN instead of raising, the callers check
    finiteness where the Python reference raised (same outcome).
    """

    def deco(fn: F) -> F:
        if DISABLED:
            return fn
        d = numba.njit(signature, cache=CACHE_DIR is not None, error_model="numpy", nogil=True)(fn)
        d.disable_compile()
        return d

    return deco


# common types of the signatures
f8 = types.float64
i8 = types.int64
b1 = types.boolean
f8_1 = types.Array(types.float64, 1, "C")
f8_2 = types.Array(types.float64, 2, "C")
f8_3 = types.Array(types.float64, 3, "C")
i8_1 = types.Array(types.int64, 1, "C")
i8_2 = types.Array(types.int64, 2, "C")
