"""The link's tension tables on disk (model/table_cache.py): the same numbers, recomputed when they cannot be read."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from flexmanip_estimator.estimation.kernel import jit
from flexmanip_estimator.model import link, table_cache
from flexmanip_estimator.params import load_params_file
from flexmanip_estimator.rig import RigParams

REPO = Path(__file__).resolve().parents[2]


@pytest.fixture
def rig() -> RigParams:
    return RigParams.from_params(load_params_file(REPO / "config" / "paper_rig.yaml"))


@pytest.fixture
def cache(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> Path:
    """An empty cache directory, and no tables in memory."""
    monkeypatch.setattr(jit, "CACHE_DIR", tmp_path)
    monkeypatch.setattr(link, "_TABLE_CACHE", {})
    return tmp_path


def _tables(rig: RigParams) -> list[np.ndarray]:
    link._TABLE_CACHE.clear()
    m = link.LinkModel(rig, "tensioned", axial_shortening="exact")
    return [m._table, m._ax_table]


def test_saved_tables_load_bit_for_bit(rig: RigParams, cache: Path) -> None:
    first = _tables(rig)
    files = sorted((cache / "link_tables").glob("*.npy"))
    assert [f.name.split("-")[0] for f in files] == ["axial", "coeffs"]
    second = _tables(rig)  # from the files now
    for a, b in zip(first, second, strict=True):
        assert a.shape == b.shape and a.tobytes() == b.tobytes()


def test_another_link_gets_its_own_table(rig: RigParams, cache: Path) -> None:
    a = _tables(rig)[0]
    other = RigParams.from_params({**load_params_file(REPO / "config" / "paper_rig.yaml"),
                                   "link.flexural_rigidity": 2.0 * rig.link_ei})
    b = _tables(other)[0]
    assert len(list((cache / "link_tables").glob("coeffs-*.npy"))) == 2
    assert not np.array_equal(a, b)


def test_a_corrupt_file_is_computed_again(rig: RigParams, cache: Path) -> None:
    good = _tables(rig)
    for f in (cache / "link_tables").glob("*.npy"):
        f.write_bytes(f.read_bytes()[:100])  # truncated
    again = _tables(rig)
    for a, b in zip(good, again, strict=True):
        assert a.tobytes() == b.tobytes()
    assert all(f.stat().st_size > 1000 for f in (cache / "link_tables").glob("*.npy"))  # rewritten


def test_no_cache_directory_computes(rig: RigParams, cache: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(jit, "CACHE_DIR", None)
    calls = []
    t = table_cache.cached_table("x", (1.0,), lambda: calls.append(1) or np.ones(3))
    t = table_cache.cached_table("x", (1.0,), lambda: calls.append(1) or np.ones(3))
    assert calls == [1, 1] and t.tolist() == [1.0, 1.0, 1.0]
    assert not (cache / "link_tables").exists()
