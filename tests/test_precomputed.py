"""Precomputed tables on disk (usdhair/precomputed.py): read back exactly, recomputed when
the file is damaged, never an error when the cache cannot be written."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from usdhair import precomputed


@pytest.fixture
def cache(tmp_path, monkeypatch):
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(tmp_path))
    return tmp_path


def _counting(table):
    calls = []

    def compute():
        calls.append(1)
        return table.copy()

    return compute, calls


def test_a_table_is_computed_once_and_read_back_exactly(cache):
    table = np.random.default_rng(0).normal(size=(3, 4, 5))
    compute, calls = _counting(table)
    first = precomputed.load_or_compute("t", (3, 4, 5), compute)
    second = precomputed.load_or_compute("t", (3, 4, 5), compute)
    assert len(calls) == 1
    assert np.array_equal(first, table) and np.array_equal(second, table)
    assert [p.name for p in cache.iterdir()] == ["t-3x4x5.npy"]  # no temporary left


@pytest.mark.parametrize("damage", ["truncated", "garbage", "nan", "empty"])
def test_a_damaged_file_is_computed_again(cache, damage):
    table = np.arange(24.0).reshape(2, 3, 4)
    compute, calls = _counting(table)
    precomputed.load_or_compute("t", (2, 3, 4), compute)
    path = cache / "t-2x3x4.npy"
    data = path.read_bytes()
    if damage == "truncated":
        path.write_bytes(data[: len(data) - 20])
    elif damage == "garbage":
        path.write_bytes(b"not an array at all" * 10)
    elif damage == "empty":
        path.write_bytes(b"")
    else:
        bad = table.copy()
        bad[1, 1, 1] = np.nan
        np.save(path, bad)
    again = precomputed.load_or_compute("t", (2, 3, 4), compute)
    assert len(calls) == 2 and np.array_equal(again, table)
    assert np.array_equal(np.load(path), table)  # and the file is whole again


def test_another_shape_is_another_file(cache):
    compute, calls = _counting(np.zeros((2, 2)))
    precomputed.load_or_compute("t", (2, 2), compute)
    compute3, calls3 = _counting(np.ones((3, 2)))
    assert np.array_equal(precomputed.load_or_compute("t", (3, 2), compute3), np.ones((3, 2)))
    assert len(calls) == 1 and len(calls3) == 1


def test_an_unwritable_cache_costs_the_computation_not_an_error(tmp_path, monkeypatch):
    blocker = tmp_path / "file"
    blocker.write_text("x")
    monkeypatch.setenv("NUMBA_CACHE_DIR", str(blocker / "below"))  # cannot be created
    compute, calls = _counting(np.ones((2, 2)))
    assert np.array_equal(precomputed.load_or_compute("t", (2, 2), compute), np.ones((2, 2)))
    assert np.array_equal(precomputed.load_or_compute("t", (2, 2), compute), np.ones((2, 2)))
    assert len(calls) == 2


def test_a_wrong_computation_is_an_error(cache):
    with pytest.raises(ValueError, match="expected"):
        precomputed.load_or_compute("t", (2, 2), lambda: np.zeros(3))


def test_the_lobe_norm_grid_comes_from_disk_in_a_new_process(tmp_path):
    """The dual-scattering lobe-norm grid is computed by the first process only; the next
    reads the file (and gets the same numbers)."""
    env = dict(os.environ, USDHAIR_NUMBA_CACHE=str(tmp_path))
    env.pop("NUMBA_CACHE_DIR", None)
    code = (
        "import time, numpy as np, usdhair.shading.dual_tables as t;"
        "s = time.perf_counter(); z = t.lobe_norm_table(); print(time.perf_counter() - s);"
        "np.save(__import__('sys').argv[1], z)"
    )
    runs = []
    for k in range(2):
        out = subprocess.run(
            [sys.executable, "-c", code, str(tmp_path / f"z{k}.npy")],
            env=env,
            capture_output=True,
            text=True,
            check=True,
        )
        runs.append(float(out.stdout.split()[-1]))
    assert np.array_equal(np.load(tmp_path / "z0.npy"), np.load(tmp_path / "z1.npy"))
    assert list(tmp_path.rglob("lobe_norm-*.npy"))
    assert runs[1] < 0.2, runs  # read, not computed (computing takes seconds)
