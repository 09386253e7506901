"""The kernels as plain Python (``NUMBA_DISABLE_JIT=1``, the debugging and coverage path) give the same results.

Runs in subprocesses, since numba reads the variable at import: the kernel test files pass without
compilation, and a short excerpt of a bundled bag gives the same estimates as the compiled kernels.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[2]

_EXCERPT = r"""
import json, sys
import numpy as np
from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.replay.run import run_replay
bag = sys.argv[1]
params = load_params_file(bag + ".params.yaml")
res = run_replay(bag, params, until_s=0.35, baseline=False, tare_window_s=0.0)
tr = res.tracks["model"].finish()
print(json.dumps({"t": tr.stamps.tolist(), "lam": tr.lam.tolist(), "reasons": dict(tr.rejections)}))
"""


def _env(nojit: bool) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(REPO) + os.pathsep + env.get("PYTHONPATH", "")
    env.pop("NUMBA_DISABLE_JIT", None)
    if nojit:
        env["NUMBA_DISABLE_JIT"] = "1"
    return env


def test_kernel_tests_pass_without_jit():
    files = ["test/estimation/test_kernel_filter.py", "test/model/test_kernel_model.py"]
    r = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider", *files], cwd=REPO,
                       env=_env(True), capture_output=True, text=True, timeout=600, check=False)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-2000:]
    assert " passed" in r.stdout and "skipped" in r.stdout  # the NRT and compile-off tests skip without JIT


def test_an_excerpt_gives_the_same_estimates_without_jit():
    out = []
    for nojit in (False, True):
        r = subprocess.run([sys.executable, "-c", _EXCERPT, str(REPO / "bags" / "occluded_noisy")], cwd=REPO,
                           env=_env(nojit), capture_output=True, text=True, timeout=600, check=False)
        assert r.returncode == 0, r.stderr[-3000:]
        out.append(json.loads(r.stdout.strip().splitlines()[-1]))
    jit, py = out
    assert len(jit["t"]) > 200 and jit["t"] == py["t"] and jit["reasons"] == py["reasons"]
    assert np.abs(np.array(jit["lam"]) - np.array(py["lam"])).max() <= 1e-12
