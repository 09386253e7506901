"""The kernels' disk cache (estimation/kernel/jit.py): where it goes, and a read-only install that still starts.

The unit tests call :func:`jit.cache_bases` / ``_choose_cache_dir`` with a patched environment (nothing
compiles). The read-only test copies the package into a folder, bind-mounts it read-only over itself (root
ignores ``chmod a-w``; a read-only mount it does not), points HOME and XDG_CACHE_HOME into it and leaves
FLEXMANIP_NUMBA_CACHE unset, so that only the last fallback (a private folder under TMPDIR) can be
written. That fallback is pre-filled with a copy of this tree's warm cache: a cold compile takes about a
minute of CPU (2-3 min wall on a loaded 2-core machine), and the copy also checks that a cache is
relocatable (the copied package sits at another path, with new mtimes, and loads it warm).
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from flexmanip_estimator.estimation.kernel import jit

REPO = Path(__file__).resolve().parents[2]
BAG = REPO / "bags" / "gentle"
UNWRITABLE = "/proc/flexmanip-no-such-dir"  # not even root can make a folder in /proc


@pytest.fixture
def env(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """No FLEXMANIP_NUMBA_CACHE, XDG_CACHE_HOME and HOME unwritable, TMPDIR a fresh folder (returned)."""
    monkeypatch.delenv("FLEXMANIP_NUMBA_CACHE", raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", UNWRITABLE)
    monkeypatch.setenv("HOME", UNWRITABLE)
    tmp = tmp_path / "tmp"
    tmp.mkdir()
    monkeypatch.setattr(jit.tempfile, "gettempdir", lambda: str(tmp))
    return tmp


def _fallback(tmp: Path) -> Path:
    return tmp / f"flexmanip_estimator-numba-{os.getuid()}"


def test_cache_bases_order(monkeypatch: pytest.MonkeyPatch, env: Path) -> None:
    monkeypatch.setenv("FLEXMANIP_NUMBA_CACHE", "rel/cache")
    monkeypatch.setenv("XDG_CACHE_HOME", "/x/cache")
    assert jit.cache_bases() == [Path.cwd() / "rel" / "cache", Path("/x/cache/flexmanip_estimator/numba"),
                                 _fallback(env)]


def test_home_cache_without_xdg(monkeypatch: pytest.MonkeyPatch, env: Path) -> None:
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.setenv("HOME", "/users/someone")
    assert jit.cache_bases()[0] == Path("/users/someone/.cache/flexmanip_estimator/numba")


@pytest.mark.parametrize("xdg", ["", "relative/cache"])
@pytest.mark.parametrize("home", ["", "/", "relative-home"])
def test_no_relative_or_root_cache(monkeypatch: pytest.MonkeyPatch, env: Path, xdg: str, home: str) -> None:
    """A relative XDG_CACHE_HOME is ignored (XDG spec); HOME empty, '/' or relative: no ~/.cache (never the cwd)."""
    monkeypatch.setenv("XDG_CACHE_HOME", xdg)
    monkeypatch.setenv("HOME", home)
    assert jit.cache_bases() == [_fallback(env)]


def test_home_unset_uses_the_passwd_entry(monkeypatch: pytest.MonkeyPatch, env: Path) -> None:
    monkeypatch.delenv("XDG_CACHE_HOME")
    monkeypatch.delenv("HOME")
    bases = jit.cache_bases()
    assert bases[-1] == _fallback(env) and all(b.is_absolute() for b in bases)


def test_falls_back_to_a_private_temporary_folder(env: Path) -> None:
    d = jit._choose_cache_dir("k")
    assert d == _fallback(env) / "k" and d.is_dir()
    assert not _fallback(env).stat().st_mode & 0o077  # made 0700


def test_shared_temporary_folder_is_not_used(env: Path) -> None:
    """Another user could write the pickles there (they are loaded as code): no cache rather than that one."""
    fb = _fallback(env)
    fb.mkdir(mode=0o777)
    fb.chmod(0o777)
    assert jit._choose_cache_dir("k") is None
    fb.rmdir()
    fb.symlink_to(env, target_is_directory=True)
    assert jit._choose_cache_dir("k") is None


def test_first_writable_base_wins(monkeypatch: pytest.MonkeyPatch, env: Path, tmp_path: Path) -> None:
    monkeypatch.setenv("FLEXMANIP_NUMBA_CACHE", UNWRITABLE)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert jit._choose_cache_dir("k") == tmp_path / "xdg" / "flexmanip_estimator" / "numba" / "k"


# ---------------------------------------------------------------- a read-only install, for real
def _copy_package(dst: Path) -> None:
    shutil.copytree(REPO / "flexmanip_estimator", dst / "flexmanip_estimator",
                    ignore=shutil.ignore_patterns("__pycache__", "*.pyc"))


def _run(cmd: list[str], **kw: object) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, check=False, **kw)  # type: ignore[call-overload]


@pytest.fixture
def readonly_prefix(tmp_path: Path):
    """A copy of the package in a folder bind-mounted read-only over itself (unmounted afterwards)."""
    if not hasattr(os, "geteuid") or os.geteuid() != 0:
        pytest.skip("needs root for a read-only bind mount (root ignores chmod a-w, so chmod is no test)")
    if shutil.which("mount") is None or shutil.which("umount") is None:
        pytest.skip("no mount/umount on this machine")
    prefix = tmp_path / "prefix"
    _copy_package(prefix)
    (prefix / "home").mkdir()
    (prefix / "xdg-cache").mkdir()
    bind = _run(["mount", "--bind", str(prefix), str(prefix)])
    if bind.returncode != 0:
        pytest.skip(f"mount --bind is not permitted here: {bind.stderr.strip()}")
    try:
        ro = _run(["mount", "-o", "remount,ro,bind", str(prefix)])
        if ro.returncode != 0:
            pytest.skip(f"cannot remount read-only: {ro.stderr.strip()}")
        probe = prefix / "home" / "probe"
        try:
            probe.write_text("")
        except OSError:
            pass
        else:
            pytest.fail("the read-only bind mount is writable")
        yield prefix
    finally:
        if _run(["umount", str(prefix)]).returncode != 0:
            _run(["umount", "-l", str(prefix)])


@pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="no bundled bag bags/gentle")
def test_readonly_install_starts_on_the_fallback_cache(readonly_prefix: Path, tmp_path: Path) -> None:
    prefix = readonly_prefix
    info = jit.load_info()  # this tree's kernels: loaded warm after `make test`'s warm step (else compiled once here)
    assert info.cache_dir is not None, "no writable cache for this tree: nothing to pre-fill the fallback with"
    tmp = tmp_path / "tmp"
    fallback = tmp / f"flexmanip_estimator-numba-{os.getuid()}" / info.cache_dir.name
    shutil.copytree(info.cache_dir, fallback)  # same sources -> same hash; the locator is path-independent
    env = {k: v for k, v in os.environ.items() if k not in ("FLEXMANIP_NUMBA_CACHE", "NUMBA_CACHE_DIR")}
    env.update(PYTHONPATH=str(prefix), HOME=str(prefix / "home"), XDG_CACHE_HOME=str(prefix / "xdg-cache"),
               TMPDIR=str(tmp))

    warm = _run([sys.executable, "-m", "flexmanip_estimator.estimation.kernel", "--warm"], env=env, cwd="/",
                timeout=600)
    assert warm.returncode == 0, warm.stdout + warm.stderr
    line = warm.stdout.strip()
    assert f"cache {fallback})" in line and "(warm cache;" in line, line

    out = tmp_path / "replay.json"
    code = ("import sys, flexmanip_estimator as p; from flexmanip_estimator.replay.cli import main; "
            "print(p.__file__); sys.exit(main(sys.argv[1:]))")
    rep = _run([sys.executable, "-c", code, str(BAG), "--params", str(REPO / "bags" / "gentle.params.yaml"),
                "--until", "2", "--no-baseline", "--no-progress", "--quiet", "--json", str(out)],
               env=env, cwd="/", timeout=600)
    assert rep.returncode == 0, rep.stdout + rep.stderr
    assert rep.stdout.splitlines()[0] == str(prefix / "flexmanip_estimator" / "__init__.py")
    report = json.loads(out.read_text(encoding="utf-8"))
    assert report["estimates"] > 1000, report  # 2 s of the bag's 1 kHz F/T, minus the warm-up
    # nothing was written into the prefix (it cannot be) nor beside the fallback's hash folder
    assert sorted(p.name for p in fallback.parent.iterdir()) == [fallback.name]


# ---------------------------------------------------------------- a complete cache loads only the entry points
_PROBE = r"""
import json, sys
from flexmanip_estimator.estimation.kernel import jit
info = jit.load_info()
if len(sys.argv) > 1:  # a short replay: every kernel Python calls on the way must be an entry point
    from flexmanip_estimator.params import load_params_file
    from flexmanip_estimator.replay.run import run_replay
    res = run_replay(sys.argv[1], load_params_file(sys.argv[1] + ".params.yaml"), until_s=0.5, baseline=True,
                     tare_window_s=0.0)
    n = len(res.tracks["model"].finish().stamps)
else:
    n = 0
print(json.dumps({"lazy": jit.LAZY, "loaded": info.kernels, "warm": info.warm, "deferred": len(jit.DEFERRED),
                  "called": [d.py_func.__name__ for d in jit.DEFERRED if d.signatures], "estimates": n,
                  "complete": (info.cache_dir / jit.COMPLETE).is_file()}))
"""


def _probe(cache_base: Path, *args: str) -> dict:
    env = {**os.environ, "FLEXMANIP_NUMBA_CACHE": str(cache_base), "PYTHONPATH": str(REPO)}
    p = _run([sys.executable, "-c", _PROBE, *args], env=env, cwd=str(REPO), timeout=600)
    assert p.returncode == 0, p.stdout + p.stderr
    return json.loads(p.stdout.strip().splitlines()[-1])


@pytest.fixture
def cache_copy(tmp_path: Path) -> Path:
    """A copy of this tree's warm, complete cache under a fresh base (returned: the copy's hash folder)."""
    info = jit.load_info()
    assert info.cache_dir is not None and info.warm
    dst = tmp_path / "base" / info.cache_dir.name
    shutil.copytree(info.cache_dir, dst)
    (dst / jit.COMPLETE).write_text("test\n")
    return dst


@pytest.mark.skipif(jit.DISABLED, reason="NUMBA_DISABLE_JIT: no kernels")
@pytest.mark.skipif(not (BAG / "metadata.yaml").is_file(), reason="no bundled bag bags/gentle")
def test_a_complete_cache_loads_only_the_entry_points(cache_copy: Path) -> None:
    """A replay loads the ~15 entry points and never calls another kernel from Python (they are in them)."""
    out = _probe(cache_copy.parent, str(BAG))
    assert out["lazy"] and out["warm"] and out["complete"], out
    assert out["loaded"] == sum(map(len, jit.ENTRY_POINTS.values())), out
    assert out["deferred"] > 2 * out["loaded"], out
    assert out["called"] == [], f"kernels called from Python that are no entry points: {out['called']}"
    assert out["estimates"] > 300, out  # 0.5 s of 1 kHz F/T, minus the warm-up


@pytest.mark.skipif(jit.DISABLED, reason="NUMBA_DISABLE_JIT: no kernels")
def test_an_entry_point_missing_from_a_complete_cache_clears_the_stamp(cache_copy: Path) -> None:
    """The next start then compiles every kernel from its signature (and stamps the cache again)."""
    index = list(cache_copy.glob("filter.sigma-*.nbi"))
    assert len(index) == 1, sorted(p.name for p in cache_copy.iterdir())[:20]
    index[0].unlink()
    out = _probe(cache_copy.parent)
    assert out["lazy"] and not out["warm"] and not out["complete"], out


def test_deferred_kernels_keep_their_signature() -> None:
    """A kernel loaded on its first direct call takes its signature's types and refuses others (like the rest)."""
    from flexmanip_estimator.estimation.kernel import so3

    assert len(so3.so3_exp(0.1, 0.2, 0.3)) == 9
    assert len(so3.so3_exp(1, 0, 0)) == 9  # ints convert to the declared float64, as for any kernel
    if not jit.DISABLED:
        assert len(so3.so3_exp.signatures) == 1, so3.so3_exp.signatures  # no int specialisation compiled
        with pytest.raises(TypeError):
            so3.so3_exp("a", 0.2, 0.3)


def test_old_kernel_folders_are_pruned(tmp_path: Path) -> None:
    """A new complete cache deletes the other hash folders not started from for PRUNE_DAYS, nothing else."""
    import time

    old = time.time() - (jit.PRUNE_DAYS + 1) * 86400
    keep = tmp_path / "0123456789abcdef"
    used = tmp_path / "fedcba9876543210"  # another checkout's, started from yesterday
    stale = tmp_path / "00000000000000aa"  # last started from 15 days ago (its stamp)
    stale_no_stamp = tmp_path / "00000000000000bb"  # a cold compile that never completed, 15 days ago
    other = tmp_path / "not-a-hash-folder"
    for d in (keep, used, stale, stale_no_stamp, other):
        d.mkdir()
        (d / "kernel.nbi").write_bytes(b"x")
    for d in (keep, used, stale):
        (d / jit.COMPLETE).write_text("90 kernels\n")
    os.utime(used / jit.COMPLETE, (time.time() - 86400,) * 2)
    os.utime(stale / jit.COMPLETE, (old, old))
    os.utime(stale_no_stamp, (old, old))
    os.utime(other, (old, old))
    gone = jit.prune_old_caches(keep)
    assert sorted(gone) == sorted([stale, stale_no_stamp])
    assert keep.is_dir() and used.is_dir() and other.is_dir()
    assert not stale.exists() and not stale_no_stamp.exists()
