"""Per-process precomputed tables kept on disk beside numba's kernels.

A table that depends only on the code (the lobe-normalization grid of dual scattering,
2 s of quadrature) is written once into the numba cache directory, whose name is a hash
of the sources (``usdhair/numba_cache.py``): an edit of the code that computes it starts
a new directory, so a stale table cannot be read. Writes go to a temporary file renamed
into place (concurrent processes each write a whole file or none); a file that cannot be
read, or holds the wrong shape or non-finite values, is recomputed; a cache that cannot
be written costs the computation, never an error.
"""

from __future__ import annotations

import os
import pathlib
import tempfile

import numpy as np


def _directory() -> pathlib.Path | None:
    base = os.environ.get("NUMBA_CACHE_DIR")
    return pathlib.Path(base) if base else None


def load_or_compute(name: str, shape: tuple, compute) -> np.ndarray:
    """The float64 table ``name`` of ``shape``: read from the cache, else ``compute()``
    (which must return that shape) and written there."""
    directory = _directory()
    path = directory / f"{name}-{'x'.join(str(int(n)) for n in shape)}.npy" if directory else None
    if path is not None and path.is_file():
        try:
            table = np.load(path, allow_pickle=False)
            if table.shape == tuple(shape) and table.dtype == np.float64 and np.all(np.isfinite(table)):
                return table
        except (OSError, ValueError, EOFError):
            pass  # unreadable or truncated: computed again below
    table = np.asarray(compute(), np.float64)
    if table.shape != tuple(shape):
        raise ValueError(f"{name}: computed shape {table.shape}, expected {tuple(shape)}")
    if path is not None:
        _write(path, table)
    return table


def _write(path: pathlib.Path, table: np.ndarray) -> None:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        handle, temporary = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp", dir=path.parent)
    except OSError:
        return
    try:
        with os.fdopen(handle, "wb") as stream:
            np.save(stream, table, allow_pickle=False)
        os.replace(temporary, path)
    except OSError:
        try:
            os.unlink(temporary)
        except OSError:
            pass
