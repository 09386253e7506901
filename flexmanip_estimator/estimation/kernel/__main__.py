"""``python -m flexmanip_estimator.estimation.kernel [--warm]``: compile the kernels into the disk cache.

Prints one line: how many kernels, how long, whether the cache was warm, and where it is. ``make demo`` and
``make test`` run it before the replay and the tests, so that pytest, the node subprocesses the tests start
and ``flexmanip-replay --jobs N``'s workers load the kernels instead of each compiling them (about a minute
of CPU each). Exit 1 if the kernels cannot be cached (no writable cache directory: see jit.py's doc).
"""

from __future__ import annotations

import argparse
import sys


def main(argv: list[str] | None = None) -> int:
    """Entry point; returns the exit code."""
    p = argparse.ArgumentParser(prog="python -m flexmanip_estimator.estimation.kernel",
                                description="Compile the estimation kernels into the disk cache (or load them "
                                            "from it) and say how long it took and where the cache is.")
    p.add_argument("--warm", action="store_true", help="fill the cache (the default action; for Makefiles)")
    p.add_argument("--helper", action="store_true",
                   help="a helper of a shared cold compile (coop.py): compile what it claims, print nothing")
    args = p.parse_args(argv)
    from flexmanip_estimator.estimation.kernel import jit

    info = jit.load_info()
    if args.helper:
        return 0
    print(info.describe(), flush=True)
    if not jit.DISABLED and info.cache_dir is None:
        print("kernels: not cached; set FLEXMANIP_NUMBA_CACHE to a writable directory", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
