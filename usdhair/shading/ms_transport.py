"""Multiple scattering read from tabulated transport (``--ms transport``).

The six components per shading point and light, in dual scattering's order
(``dual.COMPONENT_NAMES``), so the integrator files them the same way:

- specular, transmission, subspecular, glints: ``directFraction · f′X`` (as dual scattering);
- volumeDiffuse, volumeTransmission: the set's tabulated transport (``ms_tables``) at the
  light inclination θi, the slab thickness T = n_front + n_behind and relative depth
  s = n_front / T read from the expected crossings of the point's light line toward the
  light (n_front) and away from it (n_behind), the view inclination θr and |φ|, times the
  artist's color and scale of each.

Hair Volume Diffuse angular offset sB and roughness wB act on the volumeDiffuse flux
profile (radiance · cos²θr, the hair measure) in θr about its tabulated centroid c: it is
read at θb = c + (θr − c − 2sB)/wB and divided by wB, so the offset moves it by sB in θh
(as the dual-scattering lobe's centre) and the roughness widens it, at the same energy up
to what is pushed past a pole. Zinke's density factors
have no role: the canonical medium's geometry replaces them.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from usdhair.shading import layout as L
from usdhair.shading.artist import N_COMPONENTS as N_SINGLE
from usdhair.shading.artist import eval_components, glint_shift
from usdhair.shading.dual import N_COMPONENTS, VOLUME_DIFFUSE, VOLUME_TRANSMISSION
from usdhair.shading.dual_tables import axis
from usdhair.shading.frame import fiber_angles
from usdhair.shading.ms_tables import (
    N_DEPTH,
    N_PHI,
    N_THETA_I,
    N_THETA_R,
    N_THICKNESS,
    THICKNESS,
    depth_bin_x,
)

HALF_PI = 0.5 * math.pi
PI = math.pi
# cos²θr floor when the volumeDiffuse flux profile is moved (as the lobes' cos²θd floor)
COS2_FLOOR = 1e-2


@njit(cache=True, fastmath=False)
def slab_coordinates(n_front, n_behind):
    """(j, fj, d, fd): the thickness node and the relative-depth bin coordinates (linear
    between bin centres) of a point with these expected crossings, clamped to the table."""
    t = max(n_front, 0.0) + max(n_behind, 0.0)
    t = min(max(t, THICKNESS[0]), THICKNESS[N_THICKNESS - 1])
    j = N_THICKNESS - 2
    fj = 1.0
    for a in range(N_THICKNESS - 1):
        if t < THICKNESS[a + 1]:
            j = a
            fj = (t - THICKNESS[a]) / (THICKNESS[a + 1] - THICKNESS[a])
            break
    total = max(n_front, 0.0) + max(n_behind, 0.0)
    s = max(n_front, 0.0) / total if total > 0.0 else 0.5
    d, fd = axis(depth_bin_x(s) * N_DEPTH - 0.5, N_DEPTH)
    return j, fj, d, fd


@njit(cache=True, fastmath=False)
def lookup(table, set_index, cls, ti, fi, ta, fa, tb, fb, theta_r, phi_abs, channel):
    """Multilinear read of radiance[set, cls, θi, T, s, θr, |φ|, channel]."""
    r, fr = axis((theta_r + HALF_PI) / PI * (N_THETA_R - 1), N_THETA_R)
    k, fk = axis(phi_abs / PI * (N_PHI - 1), N_PHI)
    acc = 0.0
    for e1 in range(2):
        w1 = fi if e1 else 1.0 - fi
        for e2 in range(2):
            w2 = w1 * (fa if e2 else 1.0 - fa)
            for e3 in range(2):
                w3 = w2 * (fb if e3 else 1.0 - fb)
                if w3 == 0.0:
                    continue
                for e4 in range(2):
                    row = table[set_index, cls, ti + e1, ta + e2, tb + e3, r + e4]
                    acc += (
                        w3
                        * (fr if e4 else 1.0 - fr)
                        * ((1.0 - fk) * row[k, channel] + fk * row[k + 1, channel])
                    )
    return acc


@njit(cache=True, fastmath=False)
def shade_point(
    theta_i,
    theta_r,
    phi,
    p,
    shift,
    q,
    set_index,
    radiance,
    center,
    n_front,
    n_behind,
    direct_fraction,
    scratch,
    out,
):
    """The six components of one point (``out`` (6, 3), overwritten); see the module docstring."""
    eval_components(theta_i, theta_r, phi, p, shift, scratch)
    for x in range(N_SINGLE):
        for c in range(3):
            out[x, c] = direct_fraction * scratch[x, c]
    for c in range(3):
        out[VOLUME_DIFFUSE, c] = 0.0
        out[VOLUME_TRANSMISSION, c] = 0.0
    if set_index < 0:
        return
    ti, fi = axis((theta_i + HALF_PI) / PI * (N_THETA_I - 1), N_THETA_I)
    ta, fa, tb, fb = slab_coordinates(n_front, n_behind)
    phi_abs = abs(phi)
    back_scale = max(float(q[L.VD_SCALE]), 0.0)
    back_offset = float(q[L.VD_OFFSET])
    back_width = max(float(q[L.VD_ROUGHNESS]), 1e-3)
    forward_scale = max(float(q[L.VT_SCALE]), 0.0)
    for c in range(3):
        back_color = max(float(q[L.VD_COLOR + c]), 0.0) * back_scale
        forward_color = max(float(q[L.VT_COLOR + c]), 0.0) * forward_scale
        if back_color > 0.0:
            cen = 0.0
            for e1 in range(2):
                for e2 in range(2):
                    for e3 in range(2):
                        cen += (
                            (fi if e1 else 1.0 - fi)
                            * (fa if e2 else 1.0 - fa)
                            * (fb if e3 else 1.0 - fb)
                            * center[set_index, ti + e1, ta + e2, tb + e3, c]
                        )
            theta_b = cen + (theta_r - cen - 2.0 * back_offset) / back_width
            if abs(theta_b) <= HALF_PI:
                # the flux profile (radiance · cos²θr) is what moves and widens
                flux_ratio = 1.0
                if back_offset != 0.0 or back_width != 1.0:
                    flux_ratio = math.cos(theta_b) ** 2 / max(math.cos(theta_r) ** 2, COS2_FLOOR)
                out[VOLUME_DIFFUSE, c] = (
                    back_color
                    * flux_ratio
                    * lookup(radiance, set_index, 0, ti, fi, ta, fa, tb, fb, theta_b, phi_abs, c)
                    / back_width
                )
        if forward_color > 0.0:
            out[VOLUME_TRANSMISSION, c] = forward_color * lookup(
                radiance, set_index, 1, ti, fi, ta, fa, tb, fb, theta_r, phi_abs, c
            )


@njit(cache=True, fastmath=False, parallel=True)
def shade_kernel(
    wi, wr, tangent, curve, single, ms, curve_set, radiance, center, n_front, n_behind, direct_fraction, seed
):
    k_count = wi.shape[0]
    out = np.empty((k_count, N_COMPONENTS, 3), dtype=np.float32)
    for k in prange(k_count):
        scratch = np.empty((N_SINGLE, 3))
        point = np.empty((N_COMPONENTS, 3))
        row = curve[k]
        p = single[row]
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        shift = glint_shift(row, seed, p[L.G_VARIATION])
        shade_point(
            theta_i,
            theta_r,
            phi,
            p,
            shift,
            ms[row],
            curve_set[row],
            radiance,
            center,
            float(n_front[k]),
            float(n_behind[k]),
            float(direct_fraction[k]),
            scratch,
            point,
        )
        for x in range(N_COMPONENTS):
            for c in range(3):
                out[k, x, c] = point[x, c]
    return out


def shade(wi, wr, tangent, curve, single, ms, curve_set, tables, n_front, n_behind, direct_fraction, seed):
    """The six components for K points and one light each: float32 (K, 6, 3).

    As ``dual.shade``, with ``tables`` a ``ms_tables.TransportTables`` of the same sets and,
    per point, the crossings of its light line toward the light (``n_front``) and away from
    it (``n_behind``), (K,) each."""
    k_count = len(wi)
    arrays = [np.ascontiguousarray(x, np.float32) for x in (n_front, n_behind, direct_fraction)]
    if any(a.shape != (k_count,) for a in arrays):
        raise ValueError("n_front, n_behind and direct_fraction must have shape (K,)")
    return shade_kernel(
        np.ascontiguousarray(wi, np.float32),
        np.ascontiguousarray(wr, np.float32),
        np.ascontiguousarray(tangent, np.float32),
        np.ascontiguousarray(curve, np.int32),
        np.ascontiguousarray(single, np.float32),
        np.ascontiguousarray(ms, np.float32),
        np.ascontiguousarray(curve_set, np.int32),
        tables.radiance,
        tables.center,
        *arrays,
        int(seed),
    )
