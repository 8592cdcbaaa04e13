"""Physically based baseline: Chiang et al. 2016 as in pbrt-v3's ``HairBSDF``.

Chiang, Bitterli, Tappan & Burley, "A Practical and Controllable Hair and Fur Model for
Production Path Tracing", Computer Graphics Forum 35(4) (EGSR 2016); implemented as in
pbrt-v3 (``src/materials/hair.cpp``, M. Pharr, "The Implementation of a Hair Scattering
Model", 2016), which is also what Mitsuba 3's ``hair`` BSDF and Blender Cycles'
Principled Hair "Chiang" implement. The fiber is a rough dielectric cylinder with an
absorbing interior; each term p counts the internal segments of a path:

====  ==================  ==========================================================
 p    ``COMPONENT_NAMES``  path
====  ==================  ==========================================================
 0    specular            R: reflection at the surface
 1    transmission        TT: in, through, out
 2    subspecular         TRT: in, one internal reflection, out
 3    residual            p ≥ 3 summed in closed form (longitudinal M only, flat in φ)
====  ==================  ==========================================================

``S_p(ωi, ωo) = M_p(θi, θo) A_p(θo, h) N_p(Δφ)`` with

- ``M_p``: d'Eon et al. 2011 longitudinal function with variance ``v_p`` (v0 from β_m,
  v1 = v0/4, v2 = v3 = 4 v0) evaluated at θo shifted by the cuticle tilt
  (−2α, +α, +4α for p = 0, 1, 2; none for p = 3). ``∫ M_p cos θi dθi = 1``.
- ``A_p``: Fresnel F at ``cos θo cos γo`` and the transmittance
  ``T = exp(−σa · 2 cos γt / cos θt)`` of one chord (radius 1): A0 = F,
  A1 = (1−F)² T, A2 = A1 T F, A3 = A2 T F / (1 − T F). With σa = 0, ΣA_p = 1.
- ``N_p``: a logistic of scale s trimmed to [−π, π] around the perfect-specular
  azimuth ``Φ_p = 2p γt − 2γo + pπ``; N3 = 1/(2π). ``∫ N_p dφ = 1``.

Conventions (world-space vectors; none needs to be unit length)
----------------------------------------------------------------
- ``wo`` toward the viewer, ``wi`` toward the light (pbrt's names; docs/model.md's ωr, ωi).
- Fiber frame: ``x`` = tangent, ``z`` = ``wo`` projected perpendicular to the tangent
  (the ray-facing ribbon normal), ``y = z × x``. So ``wo = (sin θo, 0, cos θo)`` and
  ``φo = π/2`` with azimuths measured from y toward z about x (pbrt's
  ``atan2(w.z, w.y)``); ``Δφ = φi − φo``. (This is not docs/model.md's φ = φr − φi.)
- ``h`` ∈ [−1, 1]: offset across the fiber as seen from ``wo``, γo = asin h. The ray hits
  the unit-radius cylinder at ``h·y + √(1−h²)·z`` (that is the surface normal there), so
  h > 0 is the +y side. The integrator computes it as ``(hit − axis)·y / radius``.
- Cosine convention of docs/model.md: ``L_o = ∫ f L_i cos θi dωi`` with θi the
  *longitudinal* angle of ωi. The physical kernel is ``S = Σ_p S_p`` per unit solid
  angle (``L_o = ∫ S L_i dωi``; this is what Mitsuba's ``eval`` returns and what
  pbrt's ``f · |cos|`` gives: pbrt divides S by |cos| of wi against its shading normal
  and its integrator multiplies that cosine back). Hence here ``f = S / cos θi``.
  White furnace: ``∫ f cos θi dωi = Σ A_p = 1`` for σa = 0 (tests/test_physical.py).
  ``cos θi`` is floored at ``COS_THETA_FLOOR`` in that division, so f stays finite at
  θi = ±90° (where S itself is finite).
- ``pdf`` is per unit solid angle; ``sample`` draws ωi exactly from it (lobe p with
  probability ∝ luminance of A_p, θi by sampling M_p exactly, Δφ by inverting the
  trimmed logistic), so ``f cos θi / pdf`` = 1 for σa = 0.
- ``α`` (radians) follows pbrt/Mitsuba: the R peak is at θi = −θo + 2α, i.e.
  θh = (θi + θo)/2 = +α with θ measured toward the tangent (tip, for root → tip curves).

Parameters: one row of the scene's ``physical`` array (``layout.PHYS_*``; η, β_m, β_n
in [0, 1], α in radians, σa per unit radius). ``derive`` turns rows into the derived
rows (``DERIVED_*``) that every kernel reads; nothing is converted in the hot loop.
σa comes from ``sigma_a_from_melanin`` or ``sigma_a_from_color`` (plain numpy).

Numerical floors: β_m and β_n are floored so that the narrowest lobe (TT longitudinally,
the logistic azimuthally) is never narrower than ``layout.ROUGHNESS_FLOOR`` (0.5°, as
docs/model.md asks of every width); η below 1 acts as 1; σa below 0 acts as 0.
I0 and log I0 are evaluated to ~1e-15 relative (pbrt-v3/Mitsuba truncate the series
and keep half of the first asymptotic term: up to ~0.6% low; docs/physical.md).
"""

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles, longitudinal_cos
from usdhair.shading.interface import PathKernels, ShadingModel

COMPONENT_NAMES = ("specular", "transmission", "subspecular", "residual")
N_COMPONENTS = 4
P_MAX = 3  # terms p < P_MAX are explicit, p >= P_MAX are the residual

PI = math.pi
TWO_PI = 2.0 * math.pi
HALF_PI = 0.5 * math.pi
INV_TWO_PI = 1.0 / TWO_PI

# f = S / max(cos θi, COS_THETA_FLOOR): keeps f finite at θi = ±90° (S is finite there).
COS_THETA_FLOOR = 1e-6

# Luminance weights for the lobe-selection probabilities, as pbrt-v3 (RGBSpectrum::y,
# ComputeApPdf) and Mitsuba 3 (``luminance``, attenuation_pdf): Rec. 709 / sRGB Y.
LUMINANCE = (0.212671, 0.715160, 0.072169)

# Absorption per unit melanin concentration, per unit radius (d'Eon et al. 2011;
# pbrt-v3 HairMaterial::SigmaAFromConcentration; Mitsuba 3 hair.cpp).
EUMELANIN_SIGMA_A = np.array([0.419, 0.697, 1.37])
PHEOMELANIN_SIGMA_A = np.array([0.187, 0.4, 1.05])

# Cuticle tilt per explicit term, in multiples of α: R −2α, TT +α, TRT +4α (Chiang 2016
# sec. 4.1 / pbrt-v3 HairBSDF::f, sin2kAlpha/cos2kAlpha with their signs).
TILT_MULTIPLES = (-2.0, 1.0, 4.0)

# --- derived row: what the kernels read (``derive``) ---------------------------------
DERIVED_ETA = 0
DERIVED_V = 1  # 1..4   v_p, p = 0..3
DERIVED_INV_V = 5  # 5..8   1/v_p
DERIVED_MP_LOG_NORM = 9  # 9..12  log(2 v_p sinh(1/v_p)), the log of M_p's normaliser
DERIVED_EXP_M2_INV_V = 13  # 13..16 exp(−2/v_p), for sampling M_p
DERIVED_S = 17  # logistic scale s
DERIVED_LOGISTIC_NORM = 18  # 1 / (F(π) − F(−π)), F the logistic CDF of scale s
DERIVED_LOGISTIC_CDF_LO = 19  # F(−π)
DERIVED_SIN_TILT = 20  # 20..22 sin of the tilt of p = 0, 1, 2 (TILT_MULTIPLES · α)
DERIVED_COS_TILT = 23  # 23..25 cos of the same
DERIVED_SIGMA_A = 26  # 26..28 σa, rgb
DERIVED_SIZE = 29


# --- parameter conversion (plain numpy, once per parameter set) ----------------------
def longitudinal_variance(beta_m):
    """v0 = (0.726 β_m + 0.812 β_m² + 3.7 β_m²⁰)² (Chiang 2016 sec. 4.1; pbrt-v3)."""
    b = np.asarray(beta_m, dtype=np.float64)
    return (0.726 * b + 0.812 * b**2 + 3.7 * b**20) ** 2


def azimuthal_logistic_scale(beta_n):
    """s = √(π/8) (0.265 β_n + 1.194 β_n² + 5.372 β_n²²) (Chiang 2016 sec. 4.1; pbrt-v3)."""
    b = np.asarray(beta_n, dtype=np.float64)
    return math.sqrt(PI / 8.0) * (0.265 * b + 1.194 * b**2 + 5.372 * b**22)


def _smallest_beta(width_of_beta, width):
    """Smallest β in [0, 1] whose lobe width reaches ``width`` (bisection; widths grow with β)."""
    lo, hi = 0.0, 1.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if width_of_beta(mid) < width:
            lo = mid
        else:
            hi = mid
    return hi


# β floors: the TT longitudinal standard deviation √(v0/4) and the logistic's standard
# deviation π s/√3 never drop below ROUGHNESS_FLOOR (≈ 0.024 and 0.026).
BETA_M_FLOOR = _smallest_beta(lambda b: math.sqrt(0.25 * float(longitudinal_variance(b))), L.ROUGHNESS_FLOOR)
BETA_N_FLOOR = _smallest_beta(
    lambda b: PI * float(azimuthal_logistic_scale(b)) / math.sqrt(3.0), L.ROUGHNESS_FLOOR
)


def sigma_a_from_melanin(eumelanin, pheomelanin):
    """σa (..., 3) from eumelanin and pheomelanin concentrations (≥ 0, any shape).

    σa = c_eu · (0.419, 0.697, 1.37) + c_pheo · (0.187, 0.4, 1.05) (d'Eon et al. 2011;
    pbrt-v3 SigmaAFromConcentration). Typical: black ≈ 8, brown ≈ 1.3, blonde ≈ 0.3
    eumelanin; red hair adds pheomelanin."""
    ce = np.maximum(np.asarray(eumelanin, dtype=np.float64), 0.0)[..., None]
    cp = np.maximum(np.asarray(pheomelanin, dtype=np.float64), 0.0)[..., None]
    return ce * EUMELANIN_SIGMA_A + cp * PHEOMELANIN_SIGMA_A


def sigma_a_from_color(color, beta_n):
    """σa (..., 3) that gives a hair volume the multiple-scattered ``color`` (Chiang 2016).

    Chiang et al. fit σa = (ln c / (5.969 − 0.215 β_n + 2.532 β_n² − 10.73 β_n³
    + 5.574 β_n⁴ + 0.245 β_n⁵))² (their sec. 4.2; pbrt-v3 SigmaAFromReflectance).
    ``color`` is clipped to [1e-4, 1] (1 → σa = 0; 0 would need σa = ∞)."""
    c = np.clip(np.asarray(color, dtype=np.float64), 1e-4, 1.0)
    b = np.asarray(beta_n, dtype=np.float64)[..., None]
    denom = 5.969 - 0.215 * b + 2.532 * b**2 - 10.73 * b**3 + 5.574 * b**4 + 0.245 * b**5
    return (np.log(c) / denom) ** 2


def physical_rows(ior=1.55, beta_m=0.3, beta_n=0.3, alpha=math.radians(2.0), sigma_a=(0.0, 0.0, 0.0)):
    """Pack parameters into ``physical`` rows (n, PHYS_SIZE) float32; arguments broadcast.

    The scene reader builds these rows from USD; this helper serves tests and scripts."""
    sigma_a = np.asarray(sigma_a, dtype=np.float64)
    ior, beta_m, beta_n, alpha, _ = np.broadcast_arrays(
        *(np.asarray(a, dtype=np.float64) for a in (ior, beta_m, beta_n, alpha)), sigma_a[..., 0]
    )
    n = ior.size
    rows = np.zeros((n, L.PHYS_SIZE), dtype=np.float32)
    rows[:, L.PHYS_IOR] = ior.ravel()
    rows[:, L.PHYS_BETA_M] = beta_m.ravel()
    rows[:, L.PHYS_BETA_N] = beta_n.ravel()
    rows[:, L.PHYS_ALPHA] = alpha.ravel()
    rows[:, L.PHYS_SIGMA_A : L.PHYS_SIGMA_A + 3] = np.broadcast_to(sigma_a, ior.shape + (3,)).reshape(n, 3)
    return rows


def derive(physical):
    """Derived rows (n, DERIVED_SIZE) float64 from ``physical`` rows (n, PHYS_SIZE).

    Done once per parameter set (pbrt-v4 / Mitsuba ``update()`` habit); the kernels only
    read the result. NaN parameters act as their floors."""
    p = np.atleast_2d(np.asarray(physical, dtype=np.float64))
    if p.ndim != 2 or p.shape[1] != L.PHYS_SIZE:
        raise ValueError(f"physical must have shape (n, {L.PHYS_SIZE})")
    n = p.shape[0]
    d = np.zeros((n, DERIVED_SIZE), dtype=np.float64)

    d[:, DERIVED_ETA] = np.fmax(p[:, L.PHYS_IOR], 1.0)

    # Longitudinal variances (pbrt-v3 HairBSDF ctor: v1 = v0/4, v2 = v3 = 4 v0).
    beta_m = np.fmax(np.fmin(p[:, L.PHYS_BETA_M], 1.0), BETA_M_FLOOR)
    v0 = longitudinal_variance(beta_m)
    v = np.stack([v0, 0.25 * v0, 4.0 * v0, 4.0 * v0], axis=1)
    inv_v = 1.0 / v
    d[:, DERIVED_V : DERIVED_V + 4] = v
    d[:, DERIVED_INV_V : DERIVED_INV_V + 4] = inv_v
    # M_p = exp(−b) I0(a) / (2 v sinh(1/v)) (d'Eon et al. 2011); log of the denominator
    # written as log v + 1/v + log(1 − e^{−2/v}) so it never overflows for small v.
    d[:, DERIVED_MP_LOG_NORM : DERIVED_MP_LOG_NORM + 4] = np.log(v) + inv_v + np.log1p(-np.exp(-2.0 * inv_v))
    d[:, DERIVED_EXP_M2_INV_V : DERIVED_EXP_M2_INV_V + 4] = np.exp(-2.0 * inv_v)

    # Azimuthal logistic, trimmed to [−π, π]: F(−π) = 1/(1 + e^{π/s}) in overflow-free form.
    beta_n = np.fmax(np.fmin(p[:, L.PHYS_BETA_N], 1.0), BETA_N_FLOOR)
    s = azimuthal_logistic_scale(beta_n)
    e = np.exp(-PI / s)
    cdf_lo = e / (1.0 + e)
    d[:, DERIVED_S] = s
    d[:, DERIVED_LOGISTIC_CDF_LO] = cdf_lo
    d[:, DERIVED_LOGISTIC_NORM] = 1.0 / (1.0 - 2.0 * cdf_lo)

    alpha = np.nan_to_num(p[:, L.PHYS_ALPHA])
    for k, m in enumerate(TILT_MULTIPLES):
        d[:, DERIVED_SIN_TILT + k] = np.sin(m * alpha)
        d[:, DERIVED_COS_TILT + k] = np.cos(m * alpha)

    d[:, DERIVED_SIGMA_A : DERIVED_SIGMA_A + 3] = np.fmax(p[:, L.PHYS_SIGMA_A : L.PHYS_SIGMA_A + 3], 0.0)
    return d


# --- special functions ---------------------------------------------------------------
@njit(cache=True, fastmath=False)
def log_i0(x):
    """log I0(x) for x ≥ 0 (I0: modified Bessel function of the first kind, order 0).

    Power series Σ (x²/4)^k / (k!)² up to x = 30 (all terms positive: no cancellation),
    then the asymptotic series e^x/√(2πx) Σ ((2k−1)!!)² / (k! (8x)^k) to 10 terms
    (Abramowitz & Stegun 9.7.1); both ~1e-15 relative."""
    if x <= 30.0:
        q = 0.25 * x * x
        term = 1.0
        total = 1.0
        k = 1.0
        while term > 1e-17 * total:
            term *= q / (k * k)
            total += term
            k += 1.0
        return math.log(total)
    r = 1.0 / (8.0 * x)
    term = 1.0
    total = 1.0
    for k in range(1, 11):
        term *= (2.0 * k - 1.0) ** 2 * r / k
        total += term
    return x - 0.5 * math.log(TWO_PI * x) + math.log(total)


@njit(cache=True, fastmath=False)
def longitudinal_m(sin_i, cos_i, sin_o, cos_o, inv_v, log_norm):
    """d'Eon et al. 2011 M_p = exp(−sin θi sin θo / v) I0(cos θi cos θo / v) / (2v sinh(1/v))."""
    a = cos_i * cos_o * inv_v
    b = sin_i * sin_o * inv_v
    return math.exp(log_i0(a) - b - log_norm)


@njit(cache=True, fastmath=False)
def wrap_pi(x):
    """x wrapped to [−π, π)."""
    return x - TWO_PI * math.floor((x + PI) * INV_TWO_PI)


@njit(cache=True, fastmath=False)
def trimmed_logistic(x, s, norm):
    """Logistic density of scale s at x, renormalised to [−π, π] (``norm`` = 1/(F(π)−F(−π)))."""
    e = math.exp(-abs(x) / s)
    return norm * e / (s * (1.0 + e) * (1.0 + e))


@njit(cache=True, fastmath=False)
def sample_trimmed_logistic(u, s, cdf_lo):
    """Invert the trimmed logistic CDF: x in [−π, π] for u in [0, 1] (pbrt-v3)."""
    y = cdf_lo + u * (1.0 - 2.0 * cdf_lo)
    if y <= 0.0:
        return -PI
    if y >= 1.0:
        return PI
    x = s * (math.log(y) - math.log1p(-y))
    return min(max(x, -PI), PI)


@njit(cache=True, fastmath=False)
def fresnel_dielectric(cos_i, eta):
    """Unpolarised Fresnel reflectance entering a dielectric of relative IOR eta ≥ 1."""
    cos_i = min(max(cos_i, 0.0), 1.0)
    sin2_t = (1.0 - cos_i * cos_i) / (eta * eta)
    if sin2_t >= 1.0:
        return 1.0
    cos_t = math.sqrt(1.0 - sin2_t)
    r_par = (eta * cos_i - cos_t) / (eta * cos_i + cos_t)
    r_perp = (cos_i - eta * cos_t) / (cos_i + eta * cos_t)
    return 0.5 * (r_par * r_par + r_perp * r_perp)


# --- the model in the fiber frame ----------------------------------------------------
@njit(cache=True, fastmath=False)
def refraction(sin_o, cos_o, h, eta):
    """(γt, chord) of the refracted path: azimuthal refraction angle and 2 cos γt / cos θt.

    Bravais: in the cross-section the ray refracts with η' = √(η² − sin²θo)/cos θo, so
    sin γt = h / η' = h cos θo / √(η² − sin²θo) (written without dividing by cos θo)."""
    sin_t = sin_o / eta
    cos_t = math.sqrt(max(1.0 - sin_t * sin_t, 0.0))
    root = math.sqrt(max(eta * eta - sin_o * sin_o, 0.0))
    sin_gamma_t = h * cos_o / root if root > 1e-300 else 0.0
    sin_gamma_t = min(max(sin_gamma_t, -1.0), 1.0)
    cos_gamma_t = math.sqrt(1.0 - sin_gamma_t * sin_gamma_t)
    chord = 2.0 * cos_gamma_t / cos_t if cos_t > 1e-300 else 0.0
    return math.asin(sin_gamma_t), chord


@njit(cache=True, fastmath=False)
def attenuation_channel(fresnel, transmittance):
    """(A0, A1, A2, A3) for one channel (Chiang 2016 eq. for A_p; pbrt-v3 Ap)."""
    a0 = fresnel
    a1 = (1.0 - fresnel) * (1.0 - fresnel) * transmittance
    a2 = a1 * transmittance * fresnel
    # Geometric series of the rest; a2 = 0 whenever T F = 1 (F = 1 or T = 0).
    a3 = a2 * fresnel * transmittance / (1.0 - transmittance * fresnel) if a2 > 0.0 else 0.0
    return a0, a1, a2, a3


@njit(cache=True, fastmath=False)
def _fresnel_at(cos_o, h, d):
    cos_gamma_o = math.sqrt(max(1.0 - h * h, 0.0))
    return fresnel_dielectric(cos_o * cos_gamma_o, d[DERIVED_ETA])


@njit(cache=True, fastmath=False)
def attenuation(cos_o, h, chord, d, out):
    """out[p, c] = A_p for channel c (``out`` (4, 3))."""
    fresnel = _fresnel_at(cos_o, h, d)
    for c in range(3):
        t = math.exp(-d[DERIVED_SIGMA_A + c] * chord)
        a0, a1, a2, a3 = attenuation_channel(fresnel, t)
        out[0, c] = a0
        out[1, c] = a1
        out[2, c] = a2
        out[3, c] = a3


@njit(cache=True, fastmath=False)
def lobe_probabilities(cos_o, h, chord, d):
    """(q0, q1, q2, q3): probability of sampling term p, ∝ luminance of A_p (pbrt-v3)."""
    fresnel = _fresnel_at(cos_o, h, d)
    q0 = 0.0
    q1 = 0.0
    q2 = 0.0
    q3 = 0.0
    for c in range(3):
        t = math.exp(-d[DERIVED_SIGMA_A + c] * chord)
        a0, a1, a2, a3 = attenuation_channel(fresnel, t)
        w = LUMINANCE[c]
        q0 += w * a0
        q1 += w * a1
        q2 += w * a2
        q3 += w * a3
    total = q0 + q1 + q2 + q3
    if not total > 0.0:
        return 1.0, 0.0, 0.0, 0.0
    return q0 / total, q1 / total, q2 / total, q3 / total


@njit(cache=True, fastmath=False)
def tilted(sin_o, cos_o, p, d):
    """(sin θo', |cos θo'|) with θo' = θo + tilt of term p (p ≥ 3: no tilt)."""
    if p >= P_MAX:
        return sin_o, cos_o
    st = d[DERIVED_SIN_TILT + p]
    ct = d[DERIVED_COS_TILT + p]
    # |cos|: a tilt past the pole folds back (pbrt-v3 "out-of-range cos θo").
    return sin_o * ct + cos_o * st, abs(cos_o * ct - sin_o * st)


@njit(cache=True, fastmath=False)
def lobe_shapes(sin_o, cos_o, sin_i, cos_i, dphi, gamma_o, gamma_t, d):
    """(M0 N0, M1 N1, M2 N2, M3 / 2π): every term's direction dependence, per solid angle."""
    s = d[DERIVED_S]
    norm = d[DERIVED_LOGISTIC_NORM]
    m0 = 0.0
    m1 = 0.0
    m2 = 0.0
    for p in range(P_MAX):
        so, co = tilted(sin_o, cos_o, p, d)
        mp = longitudinal_m(sin_i, cos_i, so, co, d[DERIVED_INV_V + p], d[DERIVED_MP_LOG_NORM + p])
        # Perfect-specular azimuth Φ_p = 2p γt − 2γo + pπ (Chiang 2016; pbrt-v3 Phi).
        phi_p = 2.0 * p * gamma_t - 2.0 * gamma_o + p * PI
        np_ = trimmed_logistic(wrap_pi(dphi - phi_p), s, norm)
        if p == 0:
            m0 = mp * np_
        elif p == 1:
            m1 = mp * np_
        else:
            m2 = mp * np_
    m3 = (
        longitudinal_m(sin_i, cos_i, sin_o, cos_o, d[DERIVED_INV_V + 3], d[DERIVED_MP_LOG_NORM + 3])
        * INV_TWO_PI
    )
    return m0, m1, m2, m3


# --- the fiber frame from world vectors ----------------------------------------------
@njit(cache=True, fastmath=False)
def fiber_frame(wo, tangent):
    """(ok, x, y, z) as 9 floats after ok: the frame of the module docstring.

    ``ok`` is False when the tangent is zero or not finite. When ``wo`` is parallel to
    the tangent, z is any deterministic perpendicular (the azimuth is undefined there)."""
    tx = float(tangent[0])
    ty = float(tangent[1])
    tz = float(tangent[2])
    tn = math.sqrt(tx * tx + ty * ty + tz * tz)
    if not (tn > 0.0 and tn < math.inf):
        return False, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
    tx /= tn
    ty /= tn
    tz /= tn
    ox = float(wo[0])
    oy = float(wo[1])
    oz = float(wo[2])
    along = ox * tx + oy * ty + oz * tz
    zx = ox - along * tx
    zy = oy - along * ty
    zz = oz - along * tz
    zn = math.sqrt(zx * zx + zy * zy + zz * zz)
    on = math.sqrt(ox * ox + oy * oy + oz * oz)
    if not zn > 1e-12 * on:
        # The world axis least aligned with the tangent, made perpendicular to it.
        ax, ay, az = 0.0, 0.0, 0.0
        if abs(tx) <= abs(ty) and abs(tx) <= abs(tz):
            ax = 1.0
        elif abs(ty) <= abs(tz):
            ay = 1.0
        else:
            az = 1.0
        along = ax * tx + ay * ty + az * tz
        zx = ax - along * tx
        zy = ay - along * ty
        zz = az - along * tz
        zn = math.sqrt(zx * zx + zy * zy + zz * zz)
    zx /= zn
    zy /= zn
    zz /= zn
    # y = z × x
    yx = zy * tz - zz * ty
    yy = zz * tx - zx * tz
    yz = zx * ty - zy * tx
    return True, tx, ty, tz, yx, yy, yz, zx, zy, zz


@njit(cache=True, fastmath=False)
def _local(w, x0, x1, x2, y0, y1, y2, z0, z1, z2):
    """(sin θ, cos θ, Δφ relative to φo = π/2) of a world direction in the fiber frame."""
    w0 = float(w[0])
    w1 = float(w[1])
    w2 = float(w[2])
    n = math.sqrt(w0 * w0 + w1 * w1 + w2 * w2)
    if not n > 0.0:
        return 0.0, 1.0, 0.0
    a = (w0 * x0 + w1 * x1 + w2 * x2) / n
    b = (w0 * y0 + w1 * y1 + w2 * y2) / n
    c = (w0 * z0 + w1 * z1 + w2 * z2) / n
    a = min(max(a, -1.0), 1.0)
    # φ − π/2 with φ = atan2(c, b): cos = c/|.|, sin = −b/|.|.
    return a, math.sqrt(max(1.0 - a * a, 0.0)), math.atan2(-b, c)


# --- public scalar API ---------------------------------------------------------------
@njit(cache=True, fastmath=False)
def eval_lobes_pdf(wi, wo, tangent, h, d, out):
    """Writes out[p, c] = f_p (``out`` (4, 3)) and returns the pdf of ``wi`` (solid angle).

    ``wi``, ``wo``, ``tangent``: world 3-vectors; ``h`` ∈ [−1, 1]; ``d``: one derived row.
    f follows docs/model.md (L_o = ∫ f L_i cos θi dωi), i.e. f_p = S_p / cos θi."""
    ok, x0, x1, x2, y0, y1, y2, z0, z1, z2 = fiber_frame(wo, tangent)
    if not ok:
        for p in range(N_COMPONENTS):
            for c in range(3):
                out[p, c] = 0.0
        return 0.0
    h = min(max(float(h), -1.0), 1.0)
    sin_o, cos_o, _ = _local(wo, x0, x1, x2, y0, y1, y2, z0, z1, z2)
    sin_i, cos_i, dphi = _local(wi, x0, x1, x2, y0, y1, y2, z0, z1, z2)
    gamma_o = math.asin(h)
    gamma_t, chord = refraction(sin_o, cos_o, h, d[DERIVED_ETA])
    m0, m1, m2, m3 = lobe_shapes(sin_o, cos_o, sin_i, cos_i, dphi, gamma_o, gamma_t, d)
    attenuation(cos_o, h, chord, d, out)
    inv_cos_i = 1.0 / max(cos_i, COS_THETA_FLOOR)
    for c in range(3):
        out[0, c] *= m0 * inv_cos_i
        out[1, c] *= m1 * inv_cos_i
        out[2, c] *= m2 * inv_cos_i
        out[3, c] *= m3 * inv_cos_i
    q0, q1, q2, q3 = lobe_probabilities(cos_o, h, chord, d)
    return q0 * m0 + q1 * m1 + q2 * m2 + q3 * m3


@njit(cache=True, fastmath=False)
def eval_lobes(wi, wo, tangent, h, d, out):
    """out[p, c] = f_p, p = 0 (R), 1 (TT), 2 (TRT), 3 (p ≥ 3); see ``eval_lobes_pdf``."""
    eval_lobes_pdf(wi, wo, tangent, h, d, out)


@njit(cache=True, fastmath=False)
def pdf(wi, wo, tangent, h, d):
    """Density (per unit solid angle) with which ``sample`` picks ``wi``."""
    ok, x0, x1, x2, y0, y1, y2, z0, z1, z2 = fiber_frame(wo, tangent)
    if not ok:
        return 0.0
    h = min(max(float(h), -1.0), 1.0)
    sin_o, cos_o, _ = _local(wo, x0, x1, x2, y0, y1, y2, z0, z1, z2)
    sin_i, cos_i, dphi = _local(wi, x0, x1, x2, y0, y1, y2, z0, z1, z2)
    gamma_t, chord = refraction(sin_o, cos_o, h, d[DERIVED_ETA])
    m0, m1, m2, m3 = lobe_shapes(sin_o, cos_o, sin_i, cos_i, dphi, math.asin(h), gamma_t, d)
    q0, q1, q2, q3 = lobe_probabilities(cos_o, h, chord, d)
    return q0 * m0 + q1 * m1 + q2 * m2 + q3 * m3


@njit(cache=True, fastmath=False)
def sample_into(wo, tangent, h, d, u0, u1, u2, u3, wi_out, f_out):
    """Draws ωi into ``wi_out`` (unit, world), writes Σ_p f_p into ``f_out``, returns the pdf.

    u0 picks the term p, u1 the azimuth offset, u2 and u3 the longitudinal angle
    (pbrt-v3 HairBSDF::Sample_f with four independent numbers instead of two demuxed).
    pdf 0 means no direction (degenerate tangent); then f_out = 0, wi_out = −wo."""
    ok, x0, x1, x2, y0, y1, y2, z0, z1, z2 = fiber_frame(wo, tangent)
    if not ok:
        for c in range(3):
            wi_out[c] = -float(wo[c])
            f_out[c] = 0.0
        return 0.0
    h = min(max(float(h), -1.0), 1.0)
    sin_o, cos_o, _ = _local(wo, x0, x1, x2, y0, y1, y2, z0, z1, z2)
    gamma_o = math.asin(h)
    gamma_t, chord = refraction(sin_o, cos_o, h, d[DERIVED_ETA])
    q0, q1, q2, q3 = lobe_probabilities(cos_o, h, chord, d)

    # 1. The term p, with probability q_p (never one of probability 0).
    p = 3
    if u0 < q0 or (q1 == 0.0 and q2 == 0.0 and q3 == 0.0):
        p = 0
    elif u0 < q0 + q1 or (q2 == 0.0 and q3 == 0.0):
        p = 1
    elif u0 < q0 + q1 + q2 or q3 == 0.0:
        p = 2

    # 2. θi from M_p exactly: a von Mises-Fisher direction about the mirror direction of
    #    the tilted θo' (d'Eon et al. 2011; the stable inversion of Jakob 2012, pbrt-v3).
    so, co = tilted(sin_o, cos_o, p, d)
    v = d[DERIVED_V + p]
    arg = u2 + (1.0 - u2) * d[DERIVED_EXP_M2_INV_V + p]
    cos_cone = max(1.0 + v * math.log(max(arg, 1e-300)), -1.0)
    sin_cone = math.sqrt(max(1.0 - cos_cone * cos_cone, 0.0))
    sin_i = -cos_cone * so + sin_cone * math.cos(TWO_PI * u3) * co
    sin_i = min(max(sin_i, -1.0), 1.0)
    cos_i = math.sqrt(max(1.0 - sin_i * sin_i, 0.0))

    # 3. Δφ from N_p: the trimmed logistic about Φ_p; uniform for the residual.
    if p < P_MAX:
        phi_p = 2.0 * p * gamma_t - 2.0 * gamma_o + p * PI
        dphi = phi_p + sample_trimmed_logistic(u1, d[DERIVED_S], d[DERIVED_LOGISTIC_CDF_LO])
    else:
        dphi = TWO_PI * u1
    dphi = wrap_pi(dphi)

    # Local (sin θi, cos θi cos φi, cos θi sin φi) with φi = π/2 + Δφ, then world.
    ly = -cos_i * math.sin(dphi)
    lz = cos_i * math.cos(dphi)
    wi_out[0] = sin_i * x0 + ly * y0 + lz * z0
    wi_out[1] = sin_i * x1 + ly * y1 + lz * z1
    wi_out[2] = sin_i * x2 + ly * y2 + lz * z2

    m0, m1, m2, m3 = lobe_shapes(sin_o, cos_o, sin_i, cos_i, dphi, gamma_o, gamma_t, d)
    fresnel = _fresnel_at(cos_o, h, d)
    inv_cos_i = 1.0 / max(cos_i, COS_THETA_FLOOR)
    for c in range(3):
        a0, a1, a2, a3 = attenuation_channel(fresnel, math.exp(-d[DERIVED_SIGMA_A + c] * chord))
        f_out[c] = (a0 * m0 + a1 * m1 + a2 * m2 + a3 * m3) * inv_cos_i
    return q0 * m0 + q1 * m1 + q2 * m2 + q3 * m3


@njit(cache=True, fastmath=False)
def sample(wo, tangent, h, d, u0, u1, u2, u3):
    """(wi, pdf, f): ωi drawn exactly from ``pdf``, f = Σ_p f_p rgb at it (see ``sample_into``).

    The Monte Carlo weight of the sample is ``f · cos θi / pdf``."""
    wi = np.empty(3)
    f = np.empty(3)
    density = sample_into(wo, tangent, h, d, u0, u1, u2, u3, wi, f)
    return wi, density, f


# --- batch kernels -------------------------------------------------------------------
@njit(cache=True, fastmath=False, parallel=True)
def shade_kernel(wi, wo, tangent, h, curve, derived):
    """Unchecked batch kernel behind ``shade``."""
    k_count = wi.shape[0]
    out = np.empty((k_count, N_COMPONENTS, 3), dtype=np.float32)
    for k in prange(k_count):
        lobes = np.empty((N_COMPONENTS, 3))
        eval_lobes_pdf(wi[k], wo[k], tangent[k], h[k], derived[curve[k]], lobes)
        for p in range(N_COMPONENTS):
            for c in range(3):
                out[k, p, c] = lobes[p, c]
    return out


@njit(cache=True, fastmath=False, parallel=True)
def sample_kernel(wo, tangent, h, curve, derived, u):
    """Unchecked batch kernel behind ``sample_batch``."""
    k_count = wo.shape[0]
    wi = np.empty((k_count, 3))
    density = np.empty(k_count)
    f = np.empty((k_count, 3))
    for k in prange(k_count):
        density[k] = sample_into(
            wo[k], tangent[k], h[k], derived[curve[k]], u[k, 0], u[k, 1], u[k, 2], u[k, 3], wi[k], f[k]
        )
    return wi, density, f


@njit(cache=True, fastmath=False, parallel=True)
def pdf_kernel(wi, wo, tangent, h, curve, derived):
    """Unchecked batch kernel behind ``pdf_batch``."""
    k_count = wi.shape[0]
    out = np.empty(k_count)
    for k in prange(k_count):
        out[k] = pdf(wi[k], wo[k], tangent[k], h[k], derived[curve[k]])
    return out


def _checked(k_count, derived, curve, **arrays):
    """Contiguous float64 copies of the per-point arrays, int32 curve indices, checked shapes."""
    shapes = {"h": (k_count,), "u": (k_count, 4)}
    out = {}
    for name, value in arrays.items():
        a = np.ascontiguousarray(value, dtype=np.float64)
        expected = shapes.get(name, (k_count, 3))
        if a.shape != expected:
            raise ValueError(f"{name} must have shape {expected}, got {a.shape}")
        out[name] = a
    curve = np.ascontiguousarray(curve, dtype=np.int32)
    if curve.shape != (k_count,):
        raise ValueError("curve must have shape (K,)")
    derived = np.ascontiguousarray(derived, dtype=np.float64)
    if derived.ndim != 2 or derived.shape[1] != DERIVED_SIZE:
        raise ValueError(f"derived must have shape (n, {DERIVED_SIZE}); build it with derive()")
    if k_count and (curve.min() < 0 or curve.max() >= derived.shape[0]):
        raise IndexError("curve index out of range of the derived array")
    return out, curve, derived


def shade(wi, wo, tangent, h, curve, derived, seed=0):
    """f_p for K points: float32 (K, 4, 3), axis 1 = ``COMPONENT_NAMES``.

    ``wi``, ``wo``, ``tangent`` (K, 3) world vectors (``wo`` toward the viewer), ``h`` (K,),
    ``curve`` (K,) rows of ``derived`` (n, DERIVED_SIZE) from ``derive``. The integrator
    multiplies by ``L · cos θi`` (docs/model.md). ``seed`` is accepted for the signature shared
    with the other models and ignored (nothing is random)."""
    k_count = np.shape(wi)[0]
    v, curve, derived = _checked(k_count, derived, curve, wi=wi, wo=wo, tangent=tangent, h=h)
    return shade_kernel(v["wi"], v["wo"], v["tangent"], v["h"], curve, derived)


def sample_batch(wo, tangent, h, curve, derived, u):
    """Importance-sample ωi for K points: (wi (K, 3), pdf (K,), f (K, 3)), float64.

    ``u`` (K, 4) uniform numbers in [0, 1) (see ``sample_into``); other arguments as ``shade``."""
    k_count = np.shape(wo)[0]
    v, curve, derived = _checked(k_count, derived, curve, wo=wo, tangent=tangent, h=h, u=u)
    return sample_kernel(v["wo"], v["tangent"], v["h"], curve, derived, v["u"])


def pdf_batch(wi, wo, tangent, h, curve, derived):
    """``pdf`` for K points: float64 (K,)."""
    k_count = np.shape(wi)[0]
    v, curve, derived = _checked(k_count, derived, curve, wi=wi, wo=wo, tangent=tangent, h=h)
    return pdf_kernel(v["wi"], v["wo"], v["tangent"], v["h"], curve, derived)


# --- batch kernels of the path tracer (``h``: the trace's, so h_physical = −h) ----------------
@njit(cache=True, fastmath=False, parallel=True)
def path_lobes_kernel(derived, curve, wi, wr, tangent, h):
    out = np.empty((wi.shape[0], N_COMPONENTS, 3))
    for k in prange(wi.shape[0]):
        eval_lobes(wi[k], wr[k], tangent[k], -h[k], derived[curve[k]], out[k])
    return out


@njit(cache=True, fastmath=False, parallel=True)
def path_scatter_kernel(derived, curve, wi, wr, tangent, h):
    out = np.empty((wi.shape[0], 3))
    for k in prange(wi.shape[0]):
        lobes = np.empty((N_COMPONENTS, 3))
        eval_lobes(wi[k], wr[k], tangent[k], -h[k], derived[curve[k]], lobes)
        for c in range(3):
            out[k, c] = lobes[0, c] + lobes[1, c] + lobes[2, c] + lobes[3, c]
    return out


@njit(cache=True, fastmath=False, parallel=True)
def path_sample_kernel(derived, curve, wr, tangent, h, u):
    k_count = wr.shape[0]
    wi = np.empty((k_count, 3))
    weight = np.zeros((k_count, 3))
    density = np.empty(k_count)
    backward = np.empty(k_count, np.bool_)
    for k in prange(k_count):
        f = np.empty(3)
        d = sample_into(
            wr[k], tangent[k], -h[k], derived[curve[k]], u[k, 0], u[k, 1], u[k, 2], u[k, 3], wi[k], f
        )
        if d > 0.0:
            cos = longitudinal_cos(wi[k], tangent[k])
            for c in range(3):
                weight[k, c] = f[c] * cos / d
        _, _, phi = fiber_angles(wi[k], wr[k], tangent[k])
        backward[k] = abs(phi) < HALF_PI
        density[k] = d
    return wi, weight, density, backward


@njit(cache=True, fastmath=False, parallel=True)
def path_pdf_kernel(derived, curve, wi, wr, tangent, h):
    out = np.empty(wi.shape[0])
    for k in prange(wi.shape[0]):
        out[k] = pdf(wi[k], wr[k], tangent[k], -h[k], derived[curve[k]])
    return out


# --- the model (usdhair.shading.interface) -----------------------------------------------------
class PhysicalData(NamedTuple):
    derived: np.ndarray  # (n, DERIVED_SIZE) float64 per curve (``derive``)


def _claims(params):
    return params.model == L.MODEL_PHYSICAL


def _prepare(params, curves, context):
    return PhysicalData(np.ascontiguousarray(derive(params.physical), np.float64))


def _shade(data, points):
    # trace measures h along D × T, this module along wo⊥ × T with wo = −D: the opposite sign.
    return shade(points.wi, points.wr, points.tangent, -points.h, points.curve, data.derived)


def _path_lobes(data, curve, wi, wr, tangent, h):
    return path_lobes_kernel(data.derived, curve, wi, wr, tangent, h)


def _path_scatter(data, curve, wi, wr, tangent, h):
    return path_scatter_kernel(data.derived, curve, wi, wr, tangent, h)


def _path_sample(data, curve, wr, tangent, h, u):
    return path_sample_kernel(data.derived, curve, wr, tangent, h, u)


def _path_pdf(data, curve, wi, wr, tangent, h):
    return path_pdf_kernel(data.derived, curve, wi, wr, tangent, h)


MODEL = ShadingModel(
    name="physical",
    claims=_claims,
    prepare=_prepare,
    components=COMPONENT_NAMES,
    shade=_shade,
    path=PathKernels(COMPONENT_NAMES, _path_lobes, _path_scatter, _path_sample, _path_pdf),
)
