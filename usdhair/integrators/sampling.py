"""Sampling utilities of the integrators: counter-based random numbers, the normal
distribution's CDF and quantile, truncated normals, cosine-weighted hemispheres.

Every random number is a hash (splitmix64, ``usdhair.hashing``) of (key, pixel,
dimension), so a pass is a pure function of its index (docs/rendering.md)."""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from usdhair.hashing import GOLDEN_GAMMA, mix64, mix64_py, unit_float
from usdhair.shading.lobes import SQRT_TWO_PI, TWO_PI

# --- counter-based random numbers -------------------------------------------------------------
# splitmix64 (usdhair.hashing) as a hash of (key, pixel, dimension).


def pass_key(seed, sample_index, bounce):
    """The hash key of one (seed, pass, bounce): every random number of that bounce derives from it."""
    golden = int(GOLDEN_GAMMA)
    z = mix64_py(int(seed) * golden + 0x5A17)
    z = mix64_py(z + (int(sample_index) + 1) * golden)
    z = mix64_py(z + (int(bounce) + 1) * golden)
    return np.uint64(z)


@njit(cache=True, fastmath=False)
def uniform(key, pixel, dim):
    """Uniform number in [0, 1): dimension ``dim`` of ``pixel`` under ``key`` (``pass_key``)."""
    base = mix64(key + np.uint64(pixel) * GOLDEN_GAMMA)
    h = mix64(base + np.uint64(dim + 1) * GOLDEN_GAMMA)
    return unit_float(h)


SERIAL_UNIFORMS = 4096  # pixels drawn on one thread: a parallel launch would cost more


def uniforms(key, pixels, first_dim, n_dims):
    """(K, n_dims) uniform numbers in [0, 1): dimension ``first_dim + j`` of each pixel."""
    kernel = _uniforms_kernel if len(pixels) > SERIAL_UNIFORMS else _uniforms_serial
    return kernel(key, pixels, first_dim, n_dims)


@njit(cache=True, fastmath=False)
def _uniform_row(key, pixels, first_dim, out, k):
    for j in range(out.shape[1]):
        out[k, j] = uniform(key, pixels[k], first_dim + j)


@njit(cache=True, fastmath=False, parallel=True)
def _uniforms_kernel(key, pixels, first_dim, n_dims):
    out = np.empty((pixels.shape[0], n_dims))
    for k in prange(pixels.shape[0]):
        _uniform_row(key, pixels, first_dim, out, k)
    return out


@njit(cache=True, fastmath=False)
def _uniforms_serial(key, pixels, first_dim, n_dims):
    out = np.empty((pixels.shape[0], n_dims))
    for k in range(pixels.shape[0]):
        _uniform_row(key, pixels, first_dim, out, k)
    return out


# --- truncated normal distributions ------------------------------------------------------------
# Inverse standard normal CDF: P. J. Acklam's rational approximation (relative error
# 1.15e-9), refined by Halley steps on math.erfc to double precision.
_ACKLAM_A = (
    -3.969683028665376e01,
    2.209460984245205e02,
    -2.759285104469687e02,
    1.383577518672690e02,
    -3.066479806614716e01,
    2.506628277459239e00,
)
_ACKLAM_B = (
    -5.447609879822406e01,
    1.615858368580409e02,
    -1.556989798598866e02,
    6.680131188771972e01,
    -1.328068155288572e01,
)
_ACKLAM_C = (
    -7.784894002430293e-03,
    -3.223964580411365e-01,
    -2.400758277161838e00,
    -2.549732539343734e00,
    4.374664141464968e00,
    2.938163982698783e00,
)
_ACKLAM_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e00, 3.754408661907416e00)
_ACKLAM_LOW = 0.02425
_INV_SQRT2 = 1.0 / math.sqrt(2.0)


@njit(cache=True, fastmath=False)
def normal_cdf(x):
    """Φ(x), accurate in relative terms in the lower tail (via erfc)."""
    return 0.5 * math.erfc(-x * _INV_SQRT2)


@njit(cache=True, fastmath=False)
def normal_quantile(p):
    """Φ⁻¹(p) for p in (0, 1)."""
    if not p > 0.0:
        return -40.0
    if not p < 1.0:
        return 40.0
    a, b, c, d = _ACKLAM_A, _ACKLAM_B, _ACKLAM_C, _ACKLAM_D
    if p < _ACKLAM_LOW:
        q = math.sqrt(-2.0 * math.log(p))
        x = (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5]) / (
            (((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0
        )
    elif p <= 1.0 - _ACKLAM_LOW:
        q = p - 0.5
        r = q * q
        x = (
            (((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5])
            * q
            / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0)
        )
    else:
        q = math.sqrt(-2.0 * math.log1p(-p))
        x = -(
            (((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5])
            / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0)
        )
    for _ in range(2):
        if abs(x) > 37.0:
            break  # exp(x²/2) would overflow; the approximation is already close there
        e = normal_cdf(x) - p
        u = e * SQRT_TWO_PI * math.exp(0.5 * x * x)
        x = x - u / (1.0 + 0.5 * x * u)
    return x


@njit(cache=True, fastmath=False)
def truncated_mass(a, b):
    """Φ(b) − Φ(a) for standardized bounds a ≤ b, computed on the lower tail side."""
    if a >= 0.0:
        a, b = -b, -a
    return max(normal_cdf(b) - normal_cdf(a), 0.0)


@njit(cache=True, fastmath=False)
def sample_truncated_normal(u, mean, sigma, lo, hi):
    """x ~ N(mean, sigma²) restricted to [lo, hi], by inversion of the CDF (u in [0, 1))."""
    a = (lo - mean) / sigma
    b = (hi - mean) / sigma
    flip = a >= 0.0
    if flip:
        a, b = -b, -a
    fa = normal_cdf(a)
    fb = normal_cdf(b)
    v = 1.0 - u if flip else u  # so x still grows with u (keeps stratification)
    z = normal_quantile(fa + v * (fb - fa)) if fb > fa else 0.5 * (a + b)
    z = min(max(z, a), b)
    if flip:
        z = -z
    return mean + sigma * z


@njit(cache=True, fastmath=False)
def cosine_hemisphere(n, u0, u1, out):
    """Cosine-distributed direction about unit ``n`` (Malley: a disk sample lifted)."""
    r = math.sqrt(u0)
    a = TWO_PI * u1
    x = r * math.cos(a)
    y = r * math.sin(a)
    z = math.sqrt(max(0.0, 1.0 - u0))
    # Orthonormal basis (Duff et al. 2017, "Building an orthonormal basis, revisited").
    sign = 1.0 if n[2] >= 0.0 else -1.0
    a_ = -1.0 / (sign + n[2])
    b_ = n[0] * n[1] * a_
    t0, t1, t2 = 1.0 + sign * n[0] * n[0] * a_, sign * b_, -sign * n[0]
    s0, s1, s2 = b_, sign + n[1] * n[1] * a_, -n[1]
    out[0] = x * t0 + y * s0 + z * n[0]
    out[1] = x * t1 + y * s1 + z * n[1]
    out[2] = x * t2 + y * s2 + z * n[2]
