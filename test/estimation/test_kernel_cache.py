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
