"""Counter-based hashing for deterministic random numbers (splitmix64).

Steele, Lea & Flood, "Fast splittable pseudorandom number generators", OOPSLA 2014: the
splitmix64 finalizer is a bijective avalanche of a uint64. Glint shifts per strand and the
path tracer's random numbers are pure functions of (seed, indices) through it, so renders
are reproducible and independent of thread scheduling.
"""

import numpy as np
from numba import njit

GOLDEN_GAMMA = np.uint64(0x9E3779B97F4A7C15)
MIX1 = np.uint64(0xBF58476D1CE4E5B9)
MIX2 = np.uint64(0x94D049BB133111EB)
INV_2_53 = 1.0 / 9007199254740992.0
_MASK64 = (1 << 64) - 1


@njit(cache=True, fastmath=False)
def mix64(z):
    """splitmix64 finalizer of a uint64 (in nopython code)."""
    z = (z ^ (z >> np.uint64(30))) * MIX1
    z = (z ^ (z >> np.uint64(27))) * MIX2
    return z ^ (z >> np.uint64(31))


def mix64_py(z: int) -> int:
    """The same finalizer on Python ints (for keys computed once per pass)."""
    z &= _MASK64
    z = ((z ^ (z >> 30)) * int(MIX1)) & _MASK64
    z = ((z ^ (z >> 27)) * int(MIX2)) & _MASK64
    return z ^ (z >> 31)


@njit(cache=True, fastmath=False)
def unit_float(h):
    """Top 53 bits of a uint64 hash as a float in [0, 1)."""
    return float(h >> np.uint64(11)) * INV_2_53


def _mix64_array(z):
    """``mix64`` on a uint64 array (wrapping arithmetic, as in nopython code)."""
    z = (z ^ (z >> np.uint64(30))) * MIX1
    z = (z ^ (z >> np.uint64(27))) * MIX2
    return z ^ (z >> np.uint64(31))


def pixel_uniforms(key, pixels, first_dim, n_dims):
    """(K, n_dims) numbers in [0, 1): dimension ``first_dim + j`` of each pixel under
    ``key``, the numbers ``integrators.path.uniform`` gives, in numpy: no kernel launch,
    which costs more than the hashing for the few thousand pixels of a tile."""
    base = _mix64_array(np.uint64(key) + np.asarray(pixels).astype(np.uint64) * GOLDEN_GAMMA)
    dims = (np.arange(first_dim, first_dim + n_dims, dtype=np.uint64) + np.uint64(1)) * GOLDEN_GAMMA
    h = _mix64_array(base[:, None] + dims[None, :])
    return (h >> np.uint64(11)).astype(np.float64) * INV_2_53
