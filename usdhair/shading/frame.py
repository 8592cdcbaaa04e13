"""The fiber frame, written once (docs/model.md, "Geometry and angles").

Conventions:

- ``u`` is the fiber tangent, root → tip; ``ωi`` points toward the light, ``ωr`` toward
  the viewer. None of the three needs to be unit length: only directions count.
- ``θ = asin(ω·u)`` in [−π/2, π/2], evaluated as ``atan2(ω·u, |ω×u|)`` so it stays
  accurate near ±π/2 and never sees an argument outside [−1, 1].
- ``φ = φr − φi`` in (−π, π]: the azimuths of ``ωi`` and ``ωr`` projected onto the
  plane normal to ``u``, measured counter-clockwise about ``u``. ``φ = 0`` is back
  toward the light, ``|φ| = π`` straight through the fiber. It is computed without an
  explicit normal/binormal basis:
  ``sin φ ∝ u·(ωi×ωr)``, ``cos φ ∝ ωi·ωr − (ωi·u)(ωr·u)``.

Degenerate cases, all finite:

- ``ωi`` or ``ωr`` (numerically) parallel to ``u``: that θ is ±π/2 and φ = 0 (the
  azimuth is undefined there; 0 is an arbitrary but deterministic choice).
- ``|u| = 0`` (or not finite): no frame exists; θi = θr = φ = 0.
- ``|ω| = 0``: that θ is 0 and φ = 0.
"""

import math

import numpy as np
from numba import njit

from usdhair.shading.lobes import wrap_angle

# |ω×u| / |ω| below this counts as parallel (float32 inputs carry ~6e-8 relative
# rounding, so a smaller threshold would turn rounding noise into a random azimuth).
PARALLEL_SINE = 1e-6


@njit(cache=True, fastmath=False)
def view_frame(wr, u):
    """The part of ``fiber_angles`` that depends only on ``wr`` and ``u``, for pairing one
    viewer with many incident directions (``incident_angles``): a tuple
    ``(ok, ux, uy, uz, rx, ry, rz, sr, cr, nr, theta_r)``; ok False when ``u`` has no frame.

    Computed in float64 whatever the input type: float32 products lose θ near the
    tangent, push θ past π/2 and under/overflow the squares of short or long vectors."""
    ux = np.float64(u[0])
    uy = np.float64(u[1])
    uz = np.float64(u[2])
    un = math.sqrt(ux * ux + uy * uy + uz * uz)
    if not (un > 0.0 and un < math.inf):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    ux /= un
    uy /= un
    uz /= un
    rx = np.float64(wr[0])
    ry = np.float64(wr[1])
    rz = np.float64(wr[2])
    # Longitudinal: sine along u, cosine as the length of the part across u.
    sr = rx * ux + ry * uy + rz * uz
    cr = math.sqrt((ry * uz - rz * uy) ** 2 + (rz * ux - rx * uz) ** 2 + (rx * uy - ry * ux) ** 2)
    nr = math.sqrt(rx * rx + ry * ry + rz * rz)
    return True, ux, uy, uz, rx, ry, rz, sr, cr, nr, math.atan2(sr, cr)


@njit(cache=True, fastmath=False)
def incident_angles(wi, frame):
    """``(theta_i, theta_r, phi)`` of ``wi`` against a ``view_frame``: what
    ``fiber_angles(wi, wr, u)`` returns, with the viewer's share computed once."""
    ok, ux, uy, uz, rx, ry, rz, sr, cr, nr, theta_r = frame
    if not ok:
        return 0.0, 0.0, 0.0
    ix = np.float64(wi[0])
    iy = np.float64(wi[1])
    iz = np.float64(wi[2])
    si = ix * ux + iy * uy + iz * uz
    ci = math.sqrt((iy * uz - iz * uy) ** 2 + (iz * ux - ix * uz) ** 2 + (ix * uy - iy * ux) ** 2)
    theta_i = math.atan2(si, ci)
    ni = math.sqrt(ix * ix + iy * iy + iz * iz)
    if ci <= PARALLEL_SINE * ni or cr <= PARALLEL_SINE * nr:
        return theta_i, theta_r, 0.0
    # Azimuth difference of the projections (see module docstring).
    sin_phi = ux * (iy * rz - iz * ry) + uy * (iz * rx - ix * rz) + uz * (ix * ry - iy * rx)
    cos_phi = (ix * rx + iy * ry + iz * rz) - si * sr
    phi = wrap_angle(math.atan2(sin_phi, cos_phi))
    return theta_i, theta_r, phi


@njit(cache=True, fastmath=False)
def fiber_angles(wi, wr, u):
    """``(theta_i, theta_r, phi)`` in radians for 3-vectors ``wi``, ``wr``, ``u`` (float64
    whatever the input type; ``view_frame``)."""
    return incident_angles(wi, view_frame(wr, u))


@njit(cache=True, fastmath=False)
def longitudinal_cos(w, t):
    """cos θ = |ω × u| in float64, for unit ω and u (√(1 − (ω·u)²) loses grazing light)."""
    wx, wy, wz = np.float64(w[0]), np.float64(w[1]), np.float64(w[2])
    tx, ty, tz = np.float64(t[0]), np.float64(t[1]), np.float64(t[2])
    cx, cy, cz = wy * tz - wz * ty, wz * tx - wx * tz, wx * ty - wy * tx
    return min(math.sqrt(cx * cx + cy * cy + cz * cz), 1.0)
