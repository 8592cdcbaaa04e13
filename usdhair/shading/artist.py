"""Artist single-scattering pseudo function f′s (Sadeghi et al. 2010; docs/model.md).

Four components X, in this order (``COMPONENT_NAMES``):

====  ============  =========================================  ===========================
 X    artist name    M′X(θh)                                    N′X(φ)
====  ============  =========================================  ===========================
 R    specular      g′(βR, θh − αR)                            cos(φ/2)
 TT   transmission  g′(βTT, θh − αTT)                          g′(γTT, π − |φ|)
 TRT  subspecular   g′(βTRT, θh − αTRT)                        cos(φ/2)
 G    glints        M′TRT (the subspecular's)                  g′(γg, Gangle + s − |φ|)
====  ============  =========================================  ===========================

``f′X = wX · M′X(θh) · N′X(φ) / cos²θd`` with the weight ``wX = CX · IX`` (color times
scale). Glints have their own color and scale, ``wG = CG · IG``, and share the
subspecular's longitudinal term M′TRT (they sit inside the subspecular highlight, as in the
paper). The paper states Ig relative to the subspecular; we keep the two scales independent
so that every scale zeroes exactly its own component (the decoupling the AOVs promise);
docs/model.md records the choice. The subspecular *roughness* still shapes the glints.
``s`` is the per-strand glint shift, ``glint_shift(curve, seed, v)`` ∈ [−v, v].

Angles come from ``usdhair.shading.frame.fiber_angles``; parameters are one row of the
``single`` array (``usdhair.shading.layout``, radians). No light and no ``cos θi``
here: the integrator multiplies by ``L · cos θi``.

Numerics: widths are floored (``lobes.floored_width``), ``cos²θd`` is clamped
(``lobes.inv_cos2_theta_d``), φ is wrapped, and negative colors/scales (forbidden by
the schema limits) act as 0, so every value is finite and ≥ 0.

Pieces for dual scattering (all ``@njit``, scalar, ``lobe`` ∈ {R, TT, TRT, G}):

- ``lobe_offset_width(p, lobe) -> (alpha, beta)``: longitudinal shift and floored
  width of M′ (G returns the subspecular's).
- ``m_prime(p, lobe, theta_h)``: M′X(θh), peak 1 at θh = αX.
- ``n_prime(p, lobe, phi, glint_shift)``: N′X(φ) (unit height for every lobe).
- ``lobe_weight(p, lobe, channel)``: wX for one RGB channel.
- ``eval_components(theta_i, theta_r, phi, p, glint_shift, out)``: out[X, c] = f′X.
- ``eval_total(theta_i, theta_r, phi, p, glint_shift, out)``: out[c] = Σ_X f′X
  (``set_terms`` + ``eval_total_terms``: the same, the row's share computed once).
"""

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.hashing import GOLDEN_GAMMA, mix64, unit_float
from usdhair.integrators.sampling import sample_truncated_normal, truncated_mass
from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles
from usdhair.shading.interface import PathKernels, ShadingModel
from usdhair.shading.lobes import (
    COS2_THETA_D_FLOOR,
    PI,
    SQRT_TWO_PI,
    floored_width,
    g_unit_height,
    inv_cos2_theta_d,
    wrap_angle,
)

COMPONENT_NAMES = ("specular", "transmission", "subspecular", "glints")
# The glint pattern is part of the look, not of the sampling: renderers hash strands with
# this fixed seed so `--seed` changes only the noise, never where the glints sit.
GLINT_SEED = 0
R = 0
TT = 1
TRT = 2
G = 3
N_COMPONENTS = 4

# Per lobe: first color column and scale column.
_COLOR_COLUMN = np.array([L.R_COLOR, L.TT_COLOR, L.TRT_COLOR, L.G_COLOR], dtype=np.int64)
_SCALE_COLUMN = np.array([L.R_SCALE, L.TT_SCALE, L.TRT_SCALE, L.G_SCALE], dtype=np.int64)


@njit(cache=True, fastmath=False)
def glint_shift(curve_index, seed, variation):
    """Per-strand shift of Gangle, uniform in [−|v|, |v|), a pure function of its inputs.

    The curve index and the seed are hashed (splitmix64) so neighbouring curves and
    neighbouring seeds are uncorrelated and renders are reproducible."""
    h = mix64(mix64(np.uint64(seed) + GOLDEN_GAMMA) + np.uint64(curve_index) * GOLDEN_GAMMA)
    unit = unit_float(h)
    return abs(float(variation)) * (2.0 * unit - 1.0)


@njit(cache=True, fastmath=False)
def lobe_offset_width(p, lobe):
    """``(alpha, beta)`` of M′ for ``lobe``: shift and floored width, radians."""
    if lobe == R:
        return float(p[L.R_OFFSET]), floored_width(p[L.R_ROUGHNESS])
    if lobe == TT:
        return float(p[L.TT_OFFSET]), floored_width(p[L.TT_ROUGHNESS])
    return float(p[L.TRT_OFFSET]), floored_width(p[L.TRT_ROUGHNESS])  # TRT and G


@njit(cache=True, fastmath=False)
def m_prime(p, lobe, theta_h):
    """Longitudinal term M′X(θh) = g′(βX, θh − αX)."""
    alpha, beta = lobe_offset_width(p, lobe)
    return g_unit_height(beta, theta_h - alpha)


@njit(cache=True, fastmath=False)
def n_prime(p, lobe, phi, glint_shift):
    """Azimuthal term N′X(φ); φ is wrapped here, so any angle is accepted."""
    a = abs(wrap_angle(phi))
    if lobe == TT:
        return g_unit_height(p[L.TT_SPREAD], PI - a)
    if lobe == G:
        return g_unit_height(p[L.G_SPREAD], p[L.G_ANGLE] + glint_shift - a)
    return max(math.cos(0.5 * a), 0.0)  # R and TRT (cos(π/2) rounds to 6e-17, never < 0)


@njit(cache=True, fastmath=False)
def lobe_weight(p, lobe, channel):
    """wX = CX · IX for one channel; negatives act as 0."""
    c = float(p[_COLOR_COLUMN[lobe] + channel])
    s = float(p[_SCALE_COLUMN[lobe]])
    return max(c, 0.0) * max(s, 0.0)


@njit(cache=True, fastmath=False)
def eval_components(theta_i, theta_r, phi, p, glint_shift, out):
    """out[X, c] = f′X(θi, θr, φ) for X in (R, TT, TRT, G), c in RGB.

    ``p``: one row of ``single`` (float32 or float64, length SINGLE_SIZE).
    ``out``: float array (4, 3), overwritten."""
    theta_h = 0.5 * (theta_i + theta_r)
    inv_c2 = inv_cos2_theta_d(0.5 * (theta_r - theta_i))
    for lobe in range(N_COMPONENTS):
        shape = m_prime(p, lobe, theta_h) * n_prime(p, lobe, phi, glint_shift) * inv_c2
        for c in range(3):
            out[lobe, c] = lobe_weight(p, lobe, c) * shape


@njit(cache=True, fastmath=False)
def set_terms(p, glint_shift):
    """What f′s of the row ``p`` and a strand's glint shift needs besides the angles, for
    evaluating one set at many angles (``eval_total_terms``): ``(αR, βR, αTT, βTT, αTRT,
    βTRT, γTT, γg, Gangle + s, wR, wTT, wTRT, wG)``, widths floored, w RGB 3-tuples."""
    a_r, b_r = lobe_offset_width(p, R)
    a_tt, b_tt = lobe_offset_width(p, TT)
    a_trt, b_trt = lobe_offset_width(p, TRT)
    return (
        a_r,
        b_r,
        a_tt,
        b_tt,
        a_trt,
        b_trt,
        floored_width(p[L.TT_SPREAD]),
        floored_width(p[L.G_SPREAD]),
        p[L.G_ANGLE] + glint_shift,
        (lobe_weight(p, R, 0), lobe_weight(p, R, 1), lobe_weight(p, R, 2)),
        (lobe_weight(p, TT, 0), lobe_weight(p, TT, 1), lobe_weight(p, TT, 2)),
        (lobe_weight(p, TRT, 0), lobe_weight(p, TRT, 1), lobe_weight(p, TRT, 2)),
        (lobe_weight(p, G, 0), lobe_weight(p, G, 1), lobe_weight(p, G, 2)),
    )


@njit(cache=True, fastmath=False)
def lobe_factors_terms(theta_i, theta_r, phi, terms):
    """The per-lobe factors of f′s from a ``set_terms`` tuple: ``(M′R, M′TT, M′TRT, N′R, N′TT,
    N′G, 1/cos²θd)``, each evaluated once (M′G = M′TRT, N′TRT = N′R). ``eval_total_terms`` and
    ``norm_eval_pdf_terms`` build f and the sampling density from these same values."""
    a_r, b_r, a_tt, b_tt, a_trt, b_trt, g_tt, g_g, g_center, _, _, _, _ = terms
    theta_h = 0.5 * (theta_i + theta_r)
    inv_c2 = inv_cos2_theta_d(0.5 * (theta_r - theta_i))
    a = abs(wrap_angle(phi))
    return (
        g_unit_height(b_r, theta_h - a_r),
        g_unit_height(b_tt, theta_h - a_tt),
        g_unit_height(b_trt, theta_h - a_trt),
        max(math.cos(0.5 * a), 0.0),  # n_prime of R and TRT
        g_unit_height(g_tt, PI - a),
        g_unit_height(g_g, g_center - a),
        inv_c2,
    )


@njit(cache=True, fastmath=False)
def _total_from_factors(factors, terms):
    """Σ_X wX · M′X · N′X / cos²θd as an RGB tuple, summed from 0 in lobe order as
    eval_components' lobes are."""
    m_r, m_tt, m_trt, n_r, n_tt, n_g, inv_c2 = factors
    _, _, _, _, _, _, _, _, _, w_r, w_tt, w_trt, w_g = terms
    shape_r = m_r * n_r * inv_c2
    shape_tt = m_tt * n_tt * inv_c2
    shape_trt = m_trt * n_r * inv_c2
    shape_g = m_trt * n_g * inv_c2
    return (
        0.0 + w_r[0] * shape_r + w_tt[0] * shape_tt + w_trt[0] * shape_trt + w_g[0] * shape_g,
        0.0 + w_r[1] * shape_r + w_tt[1] * shape_tt + w_trt[1] * shape_trt + w_g[1] * shape_g,
        0.0 + w_r[2] * shape_r + w_tt[2] * shape_tt + w_trt[2] * shape_trt + w_g[2] * shape_g,
    )


@njit(cache=True, fastmath=False)
def eval_total_terms(theta_i, theta_r, phi, terms):
    """``eval_total`` from a ``set_terms`` tuple, as an RGB tuple: the same operations,
    with the glints reusing the subspecular's M′ and the subspecular the specular's N′
    (equal terms)."""
    return _total_from_factors(lobe_factors_terms(theta_i, theta_r, phi, terms), terms)


@njit(cache=True, fastmath=False)
def eval_total(theta_i, theta_r, phi, p, glint_shift, out):
    """out[c] = f′s(θi, θr, φ) = Σ_X f′X (``out`` float array (3,), overwritten)."""
    out[0], out[1], out[2] = eval_total_terms(theta_i, theta_r, phi, set_terms(p, glint_shift))


@njit(cache=True, fastmath=False, parallel=True)
def shade_kernel(wi, wr, tangent, curve, single, seed):
    """Unchecked batch kernel behind ``shade`` (callable from other numba code)."""
    k_count = wi.shape[0]
    out = np.empty((k_count, N_COMPONENTS, 3), dtype=np.float32)
    for k in prange(k_count):
        row = curve[k]
        p = single[row]
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        shift = glint_shift(row, seed, p[L.G_VARIATION])
        eval_components(theta_i, theta_r, phi, p, shift, out[k])
    return out


def contiguous_points(wi, wr, tangent, curve, single):
    """The shading kernels' inputs as their one compiled specialization takes them:
    contiguous float32 directions and parameter rows, int32 curve rows."""
    return (
        np.ascontiguousarray(wi, dtype=np.float32),
        np.ascontiguousarray(wr, dtype=np.float32),
        np.ascontiguousarray(tangent, dtype=np.float32),
        np.ascontiguousarray(curve, dtype=np.int32),
        np.ascontiguousarray(single, dtype=np.float32),
    )


def shade(wi, wr, tangent, curve, single, seed):
    """f′X for K shading points: float32 array (K, 4, 3), axis 1 = ``COMPONENT_NAMES``.

    wi, wr, tangent: (K, 3) directions toward the light, toward the viewer, and the
    fiber tangent (zero-length tangents are allowed and give finite values).
    curve: (K,) row of each point into ``single`` (n, SINGLE_SIZE); it is also the
    curve index hashed for the glint shift. seed: int, the render's seed.
    Inputs are converted to contiguous float32/int32 (one compiled specialization)."""
    wi, wr, tangent, curve, single = contiguous_points(wi, wr, tangent, curve, single)
    k_count = wi.shape[0]
    if wi.shape != (k_count, 3) or wr.shape != (k_count, 3) or tangent.shape != (k_count, 3):
        raise ValueError("wi, wr and tangent must all have shape (K, 3)")
    if curve.shape != (k_count,):
        raise ValueError("curve must have shape (K,)")
    if single.ndim != 2 or single.shape[1] != L.SINGLE_SIZE:
        raise ValueError(f"single must have shape (n, {L.SINGLE_SIZE})")
    if k_count and (curve.min() < 0 or curve.max() >= single.shape[0]):
        raise IndexError("curve index out of range of the single-scattering array")
    return shade_kernel(wi, wr, tangent, curve, single, np.int64(seed))


# Rows per parallel task of ``shade_add``; one task runs on the calling thread.
SHADE_ADD_CHUNK = 2048


@njit(cache=True, fastmath=False)
def _shade_add_rows(first, last, buffer, pixels, columns, wi, wr, tangent, curve, single, seed, weight):
    lobes = np.empty((N_COMPONENTS, 3), np.float32)  # the float32 values ``shade`` returns
    for k in range(first, last):
        if weight[k, 0] == 0 and weight[k, 1] == 0 and weight[k, 2] == 0:
            continue  # finite lobes times 0 add nothing
        row = curve[k]
        p = single[row]
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        eval_components(theta_i, theta_r, phi, p, glint_shift(row, seed, p[L.G_VARIATION]), lobes)
        px = pixels[k]
        for j in range(N_COMPONENTS):
            for c in range(3):
                buffer[px, columns[j], c] += lobes[j, c] * weight[k, c]


@njit(cache=True, fastmath=False, parallel=True)
def _shade_add_parallel(buffer, pixels, columns, wi, wr, tangent, curve, single, seed, weight):
    n = wi.shape[0]
    for chunk in prange((n + SHADE_ADD_CHUNK - 1) // SHADE_ADD_CHUNK):
        first, last = chunk * SHADE_ADD_CHUNK, min(n, (chunk + 1) * SHADE_ADD_CHUNK)
        _shade_add_rows(first, last, buffer, pixels, columns, wi, wr, tangent, curve, single, seed, weight)


def shade_add(buffer, pixels, columns, wi, wr, tangent, curve, single, seed, weight):
    """``buffer[pixels[k], columns[X]] += f′X(row k) · weight[k]`` for the four lobes: what
    ``shade`` and an accumulation of its values times ``weight`` add (float32 values, the
    product in the weight's precision), in one pass that skips the rows of zero weight (in
    shadow) and keeps no per-row array. ``buffer``: (P, C, 3) float64, every pixel once in
    ``pixels``; ``columns``: (4,) component columns of R, TT, TRT, G."""
    wi, wr, tangent, curve, single = contiguous_points(wi, wr, tangent, curve, single)
    pixels = np.ascontiguousarray(pixels, dtype=np.int64)
    columns = np.ascontiguousarray(columns, dtype=np.int64)
    weight = np.ascontiguousarray(weight)
    n = len(wi)
    if n and (curve.min() < 0 or curve.max() >= single.shape[0]):
        raise IndexError("curve index out of range of the single-scattering array")
    args = (buffer, pixels, columns, wi, wr, tangent, curve, single, np.int64(seed), weight)
    if n > SHADE_ADD_CHUNK:
        _shade_add_parallel(*args)
    elif n:
        _shade_add_rows(0, n, *args)


# --- sampling the normalized set f′s_norm = f′s / max_rgb ρ(θi) ------------------------------
# What the path tracer continues artist paths with (usdhair.shading.dual's model; ρ from the
# dual tables). One lobe X is picked with probability ∝ max_rgb(CX·IX) · ∫M′X dθi · ∫N′X dφ
# times a cos²θ/(cos²θd ρ) factor at the lobe, θi drawn from M′X (a truncated Gaussian) and
# φ from N′X; the pdf is the whole mixture, so the weight f cos θi / pdf is unbiased
# whatever the selection probabilities (docs/rendering.md).
HALF_PI = 0.5 * math.pi
# Lobe-selection heuristic: cos²θ / cos²θd at the lobe centre, floored so no lobe with
# energy is starved.
SELECTION_FACTOR_FLOOR = 0.02
RHO_TINY = 1e-250


@njit(cache=True, fastmath=False)
def rho_at(rho_table, set_index, theta):
    """max_rgb ρ(θ) of a set, linear between the dual tables' uniform θ samples."""
    n = rho_table.shape[1]
    x = (theta + HALF_PI) / PI * (n - 1)
    if not x > 0.0:
        return rho_table[set_index, 0]
    if x >= n - 1:
        return rho_table[set_index, n - 1]
    i = int(x)
    f = x - i
    return (1.0 - f) * rho_table[set_index, i] + f * rho_table[set_index, i + 1]


@njit(cache=True, fastmath=False)
def _azimuthal_mass(p, lobe, shift):
    """∫ N′X(φ) dφ over the circle (analytic)."""
    if lobe == TT:
        g = floored_width(p[L.TT_SPREAD])
        return g * SQRT_TWO_PI * truncated_mass(-PI / g, PI / g)
    if lobe == G:
        g = floored_width(p[L.G_SPREAD])
        center = float(p[L.G_ANGLE]) + shift
        return 2.0 * g * SQRT_TWO_PI * truncated_mass(-center / g, (PI - center) / g)
    return 4.0  # ∫ cos(φ/2) over (−π, π]


@njit(cache=True, fastmath=False)
def _selection_factor(center, width, z, theta_r, rho_table, set_index):
    """≈ E[cos²θi / (cos²θd ρ(θi))] under the lobe's truncated Gaussian in θi.

    Averaged over its mean and mean ± one standard deviation (of the truncated
    distribution, clamped to the sphere): the rest of f′s_norm cos θi that M′X N′X leave
    out, so lobes are picked roughly by the energy they carry. Only efficiency depends on
    it; floored so that no lobe with energy is starved. ``z``: the Gaussian's mass on the
    sphere, ``truncated_mass`` of the bounds below (the caller has it already)."""
    a = (-HALF_PI - center) / width
    b = (HALF_PI - center) / width
    z = max(z, 1e-300)
    pa = math.exp(-0.5 * a * a)
    pb = math.exp(-0.5 * b * b)
    inv = 1.0 / (z * SQRT_TWO_PI)
    mean_z = (pa - pb) * inv
    var_z = max(1.0 + (a * pa - b * pb) * inv - mean_z * mean_z, 0.0)
    mean = min(max(center + width * mean_z, -HALF_PI), HALF_PI)
    sd = width * math.sqrt(var_z)
    total = 0.0
    for k in range(3):
        t = min(max(mean + (k - 1) * sd, -HALF_PI), HALF_PI)
        cd = math.cos(0.5 * (theta_r - t))
        rho = max(rho_at(rho_table, set_index, t), RHO_TINY)
        total += math.cos(t) ** 2 / (max(cd * cd, COS2_THETA_D_FLOOR) * rho)
    rho_mean = max(rho_at(rho_table, set_index, mean), RHO_TINY)
    return max(total / 3.0, SELECTION_FACTOR_FLOOR / rho_mean)


@njit(cache=True, fastmath=False)
def artist_lobe_table(p, shift, theta_r, rho_table, set_index, prob, mass):
    """Selection probability ``prob[X]`` and ``mass[X]`` = ∫M′X dθi · ∫N′X dφ for outgoing θr.

    Returns False when no lobe carries energy (a black set). Each lobe's Gaussian mass on
    the sphere is computed once for ∫M′X and the selection factor, and the glints, whose M′
    is the subspecular's (same α, β), reuse TRT's mass and factor: the table is most of a
    sample's cost, and the values are the ones a separate computation gives."""
    total = 0.0
    z = 0.0
    factor_trt = -1.0  # TRT's selection factor once computed (a factor is > 0)
    for x in range(N_COMPONENTS):
        alpha, beta = lobe_offset_width(p, x)
        center = 2.0 * alpha - theta_r
        width = 2.0 * beta
        if x != G:  # G follows TRT in the loop and keeps its z
            z = truncated_mass((-HALF_PI - center) / width, (HALF_PI - center) / width)
        m_theta = width * SQRT_TWO_PI * z
        mass[x] = m_theta * _azimuthal_mass(p, x, shift)
        w = max(lobe_weight(p, x, 0), lobe_weight(p, x, 1), lobe_weight(p, x, 2))
        prob[x] = 0.0
        if mass[x] > 0.0 and w > 0.0:
            if x == G and factor_trt >= 0.0:
                factor = factor_trt
            else:
                factor = _selection_factor(center, width, z, theta_r, rho_table, set_index)
            if x == TRT:
                factor_trt = factor
            prob[x] = w * mass[x] * factor
        total += prob[x]
    if not (total > 0.0 and total < math.inf):
        for x in range(N_COMPONENTS):
            prob[x] = 0.0
        return False
    for x in range(N_COMPONENTS):
        prob[x] /= total
    return True


@njit(cache=True, fastmath=False)
def artist_pdf_angles(theta_i, theta_r, phi, p, shift, prob, mass):
    """Density of ``artist_sample`` in the (θi, φ) measure, given the lobe table."""
    theta_h = 0.5 * (theta_i + theta_r)
    density = 0.0
    for x in range(N_COMPONENTS):
        if prob[x] > 0.0:
            density += prob[x] * m_prime(p, x, theta_h) * n_prime(p, x, phi, shift) / mass[x]
    return density


@njit(cache=True, fastmath=False)
def norm_eval_terms(theta_i, theta_r, phi, terms, rho_table, set_index):
    """``artist_norm_eval`` from a ``set_terms`` tuple (one set at many angles):
    ``(ok, r, g, b)``."""
    rho = rho_at(rho_table, set_index, theta_i)
    if not rho > RHO_TINY:
        return False, 0.0, 0.0, 0.0
    r, g, b = eval_total_terms(theta_i, theta_r, phi, terms)
    return True, r / rho, g / rho, b / rho


@njit(cache=True, fastmath=False)
def norm_eval_pdf_terms(theta_i, theta_r, phi, terms, rho_table, set_index, prob, mass):
    """``artist_pdf_angles`` and ``norm_eval_terms`` at one (θi, φ) in one pass:
    ``(density, ok, r, g, b)``. The sampler needs both at the angles it drew; each lobe's
    M′ and N′ is evaluated once for the two, and every product and sum is the one of those
    functions, so both results are bit for bit theirs."""
    factors = lobe_factors_terms(theta_i, theta_r, phi, terms)
    m_r, m_tt, m_trt, n_r, n_tt, n_g, _ = factors
    density = 0.0
    if prob[R] > 0.0:
        density += prob[R] * m_r * n_r / mass[R]
    if prob[TT] > 0.0:
        density += prob[TT] * m_tt * n_tt / mass[TT]
    if prob[TRT] > 0.0:
        density += prob[TRT] * m_trt * n_r / mass[TRT]
    if prob[G] > 0.0:
        density += prob[G] * m_trt * n_g / mass[G]
    rho = rho_at(rho_table, set_index, theta_i)
    if not rho > RHO_TINY:
        return density, False, 0.0, 0.0, 0.0
    r, g, b = _total_from_factors(factors, terms)
    return density, True, r / rho, g / rho, b / rho


@njit(cache=True, fastmath=False)
def artist_norm_eval(theta_i, theta_r, phi, p, shift, rho_table, set_index, out):
    """out[c] = f′s_norm = f′s / max_rgb ρ(θi); returns False (out = 0) for a black θi."""
    ok, out[0], out[1], out[2] = norm_eval_terms(
        theta_i, theta_r, phi, set_terms(p, shift), rho_table, set_index
    )
    return ok


@njit(cache=True, fastmath=False)
def _frame_across(wr, tangent):
    """(ok, u, a, b): unit tangent u, unit a = ωr across the fiber, b = u × a (φ grows from a to b)."""
    ux, uy, uz = float(tangent[0]), float(tangent[1]), float(tangent[2])
    n = math.sqrt(ux * ux + uy * uy + uz * uz)
    if not (n > 0.0 and n < math.inf):
        return False, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    ux, uy, uz = ux / n, uy / n, uz / n
    rx, ry, rz = float(wr[0]), float(wr[1]), float(wr[2])
    along = rx * ux + ry * uy + rz * uz
    ax, ay, az = rx - along * ux, ry - along * uy, rz - along * uz
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if not an > 1e-9:
        # ωr along the fiber: φ is undefined; any perpendicular is as good.
        ax, ay, az = (1.0, 0.0, 0.0) if abs(ux) < 0.9 else (0.0, 1.0, 0.0)
        along = ax * ux + ay * uy + az * uz
        ax, ay, az = ax - along * ux, ay - along * uy, az - along * uz
        an = math.sqrt(ax * ax + ay * ay + az * az)
    ax, ay, az = ax / an, ay / an, az / an
    bx, by, bz = uy * az - uz * ay, uz * ax - ux * az, ux * ay - uy * ax
    return True, (ux, uy, uz), (ax, ay, az), (bx, by, bz)


@njit(cache=True, fastmath=False)
def artist_sample(wr, tangent, p, shift, rho_table, set_index, u0, u1, u2, u3, wi_out, weight_out):
    """Draw ωi for the normalized set; writes ωi and the weight f′s_norm cos θi / pdf.

    Returns (pdf per solid angle, θi, θr, φ); pdf 0 (weight 0) when nothing scatters."""
    prob = np.empty(N_COMPONENTS)
    mass = np.empty(N_COMPONENTS)
    return artist_sample_into(
        wr, tangent, p, shift, rho_table, set_index, u0, u1, u2, u3, wi_out, weight_out, prob, mass
    )


@njit(cache=True, fastmath=False)
def artist_sample_into(
    wr, tangent, p, shift, rho_table, set_index, u0, u1, u2, u3, wi_out, weight_out, prob, mass
):
    """``artist_sample`` with its work space passed in (``prob``, ``mass``: (N_COMPONENTS,)),
    so a batch allocates it once per chunk of points, not once a point. The density and f at
    the drawn angles come from one ``norm_eval_pdf_terms`` (each lobe evaluated once)."""
    for c in range(3):
        weight_out[c] = 0.0
        wi_out[c] = -float(wr[c])
    ok, uu, aa, bb = _frame_across(wr, tangent)
    if not ok:
        return 0.0, 0.0, 0.0, 0.0
    _, theta_r, _ = fiber_angles(wr, wr, tangent)
    if not artist_lobe_table(p, shift, theta_r, rho_table, set_index, prob, mass):
        return 0.0, 0.0, theta_r, 0.0
    # 1. the lobe
    lobe = N_COMPONENTS - 1
    acc = 0.0
    for x in range(N_COMPONENTS):
        acc += prob[x]
        if u0 < acc and prob[x] > 0.0:
            lobe = x
            break
    while prob[lobe] == 0.0:
        lobe -= 1  # u0 rounded past the last lobe with energy
    # 2. θi from M′X: Gaussian in θi of mean 2α − θr, width 2β, truncated to the sphere
    alpha, beta = lobe_offset_width(p, lobe)
    theta_i = sample_truncated_normal(u1, 2.0 * alpha - theta_r, 2.0 * beta, -HALF_PI, HALF_PI)
    # 3. φ from N′X
    if lobe == TT:
        g = floored_width(p[L.TT_SPREAD])
        x = sample_truncated_normal(u2, 0.0, g, -PI, PI)  # offset from straight through
        phi = x - PI if x > 0.0 else x + PI
    elif lobe == G:
        g = floored_width(p[L.G_SPREAD])
        y = sample_truncated_normal(u2, float(p[L.G_ANGLE]) + shift, g, 0.0, PI)
        phi = y if u3 < 0.5 else -y
    else:
        phi = 2.0 * math.asin(min(max(2.0 * u2 - 1.0, -1.0), 1.0))
    density, _, f0, f1, f2 = norm_eval_pdf_terms(
        theta_i, theta_r, phi, set_terms(p, shift), rho_table, set_index, prob, mass
    )
    st = math.sin(theta_i)
    ct = math.cos(theta_i)
    cp = math.cos(phi)
    sp = math.sin(phi)
    for c in range(3):
        wi_out[c] = st * uu[c] + ct * (cp * aa[c] - sp * bb[c])
    if not density > 0.0:
        return 0.0, theta_i, theta_r, phi
    weight_out[0] = f0 * ct * ct / density  # f cos θi / (density / cos θi)
    weight_out[1] = f1 * ct * ct / density
    weight_out[2] = f2 * ct * ct / density
    return density / max(ct, 1e-300), theta_i, theta_r, phi


@njit(cache=True, fastmath=False)
def artist_pdf(wi, wr, tangent, p, shift, rho_table, set_index):
    """Per-solid-angle density with which ``artist_sample`` draws ``wi``."""
    theta_i, theta_r, phi = fiber_angles(wi, wr, tangent)
    prob = np.empty(N_COMPONENTS)
    mass = np.empty(N_COMPONENTS)
    if not artist_lobe_table(p, shift, theta_r, rho_table, set_index, prob, mass):
        return 0.0
    return artist_pdf_angles(theta_i, theta_r, phi, p, shift, prob, mass) / max(math.cos(theta_i), 1e-300)


@njit(cache=True, fastmath=False, parallel=True)
def artist_sample_kernel(wr, tangent, rows, shifts, rho_table, sets, u):
    """Batch ``artist_sample`` (K directions): (wi (K, 3), pdf (K,), weight (K, 3), angles (K, 3))."""
    k_count = wr.shape[0]
    wi = np.empty((k_count, 3))
    density = np.empty(k_count)
    weight = np.empty((k_count, 3))
    angles = np.empty((k_count, 3))
    for k in prange(k_count):
        d, ti, tr, ph = artist_sample(
            wr[k],
            tangent[k],
            rows[k],
            shifts[k],
            rho_table,
            sets[k],
            u[k, 0],
            u[k, 1],
            u[k, 2],
            u[k, 3],
            wi[k],
            weight[k],
        )
        density[k] = d
        angles[k, 0] = ti
        angles[k, 1] = tr
        angles[k, 2] = ph
    return wi, density, weight, angles


@njit(cache=True, fastmath=False, parallel=True)
def artist_eval_pdf_kernel(wi, wr, tangent, rows, shifts, rho_table, sets):
    """Batch f′s_norm (K, 3) and ``artist_pdf`` (K,) at given directions."""
    k_count = wi.shape[0]
    f = np.empty((k_count, 3))
    density = np.empty(k_count)
    for k in prange(k_count):
        ti, tr, ph = fiber_angles(wi[k], wr[k], tangent[k])
        artist_norm_eval(ti, tr, ph, rows[k], shifts[k], rho_table, sets[k], f[k])
        density[k] = artist_pdf(wi[k], wr[k], tangent[k], rows[k], shifts[k], rho_table, sets[k])
    return f, density


# --- batch kernels of the path tracer (float64) ------------------------------------------------
@njit(cache=True, fastmath=False, parallel=True)
def lobes_kernel(single, curve, wi, wr, tangent, seed):
    """f′X (K, 4, 3) of each point's own curve row of ``single`` (not normalized)."""
    out = np.empty((wi.shape[0], N_COMPONENTS, 3))
    for k in prange(wi.shape[0]):
        row = curve[k]
        p = single[row]
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        eval_components(theta_i, theta_r, phi, p, glint_shift(row, seed, p[L.G_VARIATION]), out[k])
    return out


# Points per parallel task of the batch sampler and evaluator; a batch of one task runs on
# the calling thread (a parallel launch would cost more than it).
SAMPLE_CHUNK = 256


@njit(cache=True, fastmath=False)
def _norm_eval_rows(first, last, set_rows, rho_table, curve_set, curve, wi, wr, tangent, seed, out):
    for k in range(first, last):
        s = curve_set[curve[k]]
        p = set_rows[s]
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        artist_norm_eval(
            theta_i, theta_r, phi, p, glint_shift(curve[k], seed, p[L.G_VARIATION]), rho_table, s, out[k]
        )


@njit(cache=True, fastmath=False, parallel=True)
def _norm_eval_parallel(set_rows, rho_table, curve_set, curve, wi, wr, tangent, seed, out):
    n = wi.shape[0]
    for chunk in prange((n + SAMPLE_CHUNK - 1) // SAMPLE_CHUNK):
        first, last = chunk * SAMPLE_CHUNK, min(n, (chunk + 1) * SAMPLE_CHUNK)
        _norm_eval_rows(first, last, set_rows, rho_table, curve_set, curve, wi, wr, tangent, seed, out)


def norm_eval_kernel(set_rows, rho_table, curve_set, curve, wi, wr, tangent, seed):
    """f′s_norm (K, 3) of each point's set (``curve_set[curve]``, a row of ``set_rows``)."""
    out = np.empty((wi.shape[0], 3))
    args = (set_rows, rho_table, curve_set, curve, wi, wr, tangent, seed, out)
    if wi.shape[0] > SAMPLE_CHUNK:
        _norm_eval_parallel(*args)
    else:
        _norm_eval_rows(0, wi.shape[0], *args)
    return out


@njit(cache=True, fastmath=False)
def _norm_sample_rows(
    first, last, set_rows, rho_table, curve_set, curve, wr, tangent, u, seed, wi, weight, density, backward
):
    prob = np.empty(N_COMPONENTS)  # work space once per batch of points, not once a point
    mass = np.empty(N_COMPONENTS)
    for k in range(first, last):
        s = curve_set[curve[k]]
        p = set_rows[s]
        d, _, _, phi = artist_sample_into(
            wr[k],
            tangent[k],
            p,
            glint_shift(curve[k], seed, p[L.G_VARIATION]),
            rho_table,
            s,
            u[k, 0],
            u[k, 1],
            u[k, 2],
            u[k, 3],
            wi[k],
            weight[k],
            prob,
            mass,
        )
        backward[k] = abs(phi) < HALF_PI
        density[k] = d


@njit(cache=True, fastmath=False, parallel=True)
def _norm_sample_parallel(
    set_rows, rho_table, curve_set, curve, wr, tangent, u, seed, wi, weight, density, backward
):
    n = wr.shape[0]
    for chunk in prange((n + SAMPLE_CHUNK - 1) // SAMPLE_CHUNK):
        first, last = chunk * SAMPLE_CHUNK, min(n, (chunk + 1) * SAMPLE_CHUNK)
        _norm_sample_rows(
            first,
            last,
            set_rows,
            rho_table,
            curve_set,
            curve,
            wr,
            tangent,
            u,
            seed,
            wi,
            weight,
            density,
            backward,
        )


def norm_sample_kernel(set_rows, rho_table, curve_set, curve, wr, tangent, u, seed):
    """``artist_sample`` per point: (wi, weight, pdf, backward)."""
    k_count = wr.shape[0]
    wi = np.empty((k_count, 3))
    weight = np.empty((k_count, 3))
    density = np.empty(k_count)
    backward = np.empty(k_count, np.bool_)
    args = (set_rows, rho_table, curve_set, curve, wr, tangent, u, seed, wi, weight, density, backward)
    if k_count > SAMPLE_CHUNK:
        _norm_sample_parallel(*args)
    else:
        _norm_sample_rows(0, k_count, *args)
    return wi, weight, density, backward


@njit(cache=True, fastmath=False, parallel=True)
def norm_pdf_kernel(set_rows, rho_table, curve_set, curve, wi, wr, tangent, seed):
    """``artist_pdf`` per point (K,)."""
    out = np.empty(wi.shape[0])
    for k in prange(wi.shape[0]):
        s = curve_set[curve[k]]
        p = set_rows[s]
        out[k] = artist_pdf(
            wi[k], wr[k], tangent[k], p, glint_shift(curve[k], seed, p[L.G_VARIATION]), rho_table, s
        )
    return out


# --- the model (usdhair.shading.interface): artist with multiple scattering off ----------------
class ArtistData(NamedTuple):
    single: np.ndarray  # (n, SINGLE_SIZE) float32, per curve


def _claims(params):
    return (params.model == L.MODEL_ARTIST) & ~(params.ms[:, L.MS_ENABLE] > 0.5)


def _prepare(params, curves, context):
    return ArtistData(np.ascontiguousarray(params.single, np.float32))


def _shade(data, points):
    return shade(points.wi, points.wr, points.tangent, points.curve, data.single, GLINT_SEED)


def path_lobes(data, curve, wi, wr, tangent, h):
    """The artist lobes at the camera's vertex (the ``PathKernels.lobes`` of both artist models)."""
    return lobes_kernel(data.single, curve, wi, wr, tangent, np.int64(GLINT_SEED))


MODEL = ShadingModel(
    name="artist",
    claims=_claims,
    prepare=_prepare,
    components=COMPONENT_NAMES,
    shade=_shade,
    path=PathKernels(COMPONENT_NAMES, path_lobes),
)
