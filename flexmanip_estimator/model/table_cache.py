"""Disk cache of the link's tension tables (:class:`~flexmanip_estimator.model.link.LinkModel`).

The ``tensioned`` shape's integrals are tabulated on 1024 tensions by quadrature in numpy, about 0.4 s of
every start (node, replay, each ``--jobs`` worker, each node a test starts). They are a pure function of the
link's parameters and of ``link.py``'s code, so they are kept as ``.npy`` files beside the kernels' cache
(:data:`~flexmanip_estimator.estimation.kernel.jit.CACHE_DIR`), keyed by a hash of the parameters, of
``link.py``'s source and of numpy's version: an edit of the quadrature or of the shape computes them again.
Loading gives the same numbers bit for bit. Without a writable cache directory they are computed as before.
"""

from __future__ import annotations

import hashlib
import os
from collections.abc import Callable
from pathlib import Path

import numpy as np

from flexmanip_estimator.estimation.kernel import jit

_LINK_SOURCE = (Path(__file__).resolve().parent / "link.py").read_bytes()


def _path(name: str, key: tuple) -> Path | None:
    if jit.CACHE_DIR is None:
        return None
    h = hashlib.sha256(_LINK_SOURCE)
    h.update(f"{np.__version__} {name} {key!r}".encode())
    return jit.CACHE_DIR / "link_tables" / f"{name}-{h.hexdigest()[:24]}.npy"


def cached_table(name: str, key: tuple, build: Callable[[], np.ndarray]) -> np.ndarray:
    """``build()`` (a float64 array), or the copy saved by an earlier call with the same ``name`` and ``key``.

    ``key`` must determine the table together with ``link.py``'s code (its repr, floats exactly, is hashed).
    """
    path = _path(name, key)
    if path is not None and path.is_file():
        try:
            return np.load(path, allow_pickle=False)
        except (OSError, ValueError):
            pass  # truncated or corrupt: computed again and rewritten
    table = np.ascontiguousarray(build(), dtype=np.float64)
    if path is not None:
        try:
            path.parent.mkdir(exist_ok=True)
            tmp = path.with_suffix(f".{os.getpid()}.tmp")
            with open(tmp, "wb") as f:
                np.save(f, table, allow_pickle=False)
            os.replace(tmp, path)  # atomic: a concurrent reader sees the old file or the whole new one
        except OSError:
            pass
    return table
