"""Content digests of arrays: what the session's caches key their entries by.

Two equal digests mean equal inputs (dtype, shape and bytes of every array, in order), so
a cache entry made from one holds for the other whatever object carries them: a photon
map survives a parameter edit that left its inputs alone, dual scattering's volume terms
an edit of the single-scattering set only.
"""

from __future__ import annotations

import hashlib

import numpy as np


def of_arrays(*arrays) -> bytes:
    """A 16-byte digest of ``arrays`` (None entries count as such)."""
    digest = hashlib.blake2b(digest_size=16)
    for array in arrays:
        if array is None:
            digest.update(b"none;")
            continue
        array = np.ascontiguousarray(array)
        digest.update(f"{array.dtype.str}{array.shape};".encode())
        digest.update(array.tobytes())
    return digest.digest()
