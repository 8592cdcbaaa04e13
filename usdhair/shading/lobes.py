"""Scalar building blocks shared by every lobe (docs/model.md, "Single scattering").

- ``g_unit_height(beta, x)``: ``g'(β, x) = exp(−x²/(2β²))``, peak 1 for any width, so
  a roughness change never changes brightness (Sadeghi et al. 2010, sec. 4).
- ``g_unit_area(beta, x)``: ``g(β, x) = g'(β, x) / (β√(2π))``, integrates to 1 over x
  (used by dual scattering).
- ``wrap_angle(x)``: any angle to (−π, π].
- ``inv_cos2_theta_d(theta_d)``: ``1 / max(cos²θd, COS2_THETA_D_FLOOR)``.

Numerical rules (docs/model.md): every width below ``ROUGHNESS_FLOOR`` (0.5°, also NaN or
negative) acts as the floor, so no lobe becomes a delta or a NaN; ``cos²θd`` is clamped
from below before dividing.
"""

import math

import numpy as np
from numba import njit

from usdhair.shading.layout import ROUGHNESS_FLOOR

PI = math.pi
TWO_PI = 2.0 * math.pi
SQRT_TWO_PI = math.sqrt(2.0 * math.pi)

# docs/model.md: clamp cos²θd from below before dividing (θd → ±90° only at grazing pairs).
COS2_THETA_D_FLOOR = 1e-4


@njit(cache=True, fastmath=False)
def floored_width(beta):
    """A Gaussian width (radians) no smaller than ``ROUGHNESS_FLOOR``.

    NaN and negative widths also become the floor (the comparison fails for NaN)."""
    if beta >= ROUGHNESS_FLOOR:
        return float(beta)
    return ROUGHNESS_FLOOR


@njit(cache=True, fastmath=False)
def g_unit_height(beta, x):
    """Unit-height Gaussian ``exp(−x²/(2β²))`` with β floored; 1 at x = 0."""
    t = x / floored_width(beta)
    return math.exp(-0.5 * t * t)


@njit(cache=True, fastmath=False)
def g_unit_area(beta, x):
    """Unit-area Gaussian ``exp(−x²/(2β²)) / (β√(2π))`` with β floored."""
    b = floored_width(beta)
    t = x / b
    return math.exp(-0.5 * t * t) / (b * SQRT_TWO_PI)


@njit(cache=True, fastmath=False)
def wrap_angle(x):
    """``x`` wrapped to (−π, π] (NaN and ±inf give NaN)."""
    if -PI < x <= PI:
        return float(x)
    r = np.fmod(x + PI, TWO_PI)  # (−2π, 2π); numba has no math.fmod
    if r <= 0.0:
        r += TWO_PI  # (0, 2π]
    w = r - PI
    if w <= -PI:  # r rounded to a hair above 0
        w = PI
    return w


@njit(cache=True, fastmath=False)
def inv_cos2_theta_d(theta_d):
    """``1 / cos²θd`` with ``cos²θd`` clamped to ``COS2_THETA_D_FLOOR``."""
    c = math.cos(theta_d)
    return 1.0 / max(c * c, COS2_THETA_D_FLOOR)
