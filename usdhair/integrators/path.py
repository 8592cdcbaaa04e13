"""Path-traced reference integrator: the ground truth dual scattering is measured against.

Unidirectional path tracing from the camera with next-event estimation (NEE) at every
vertex, hair treated as opaque scattering geometry (the fiber's far-field scattering
function replaces any interior transport, as in pbrt and Cycles), ``max_bounces``
scattering events at most and Russian roulette on the path throughput.

One sample pass (``render_pass``) is a wavefront, like ``integrator.render_pass``:

1. camera rays (``camera.CameraModel``; always its progressive R2 pattern, which does not
   depend on the total sample count, so a render can be stopped and continued), traced
   once; coverage and depth as in the default integrator;
2. per bounce, for the vertices still alive: for every light one light sample and one
   visibility ray (``trace.shadow_paths`` with zero transmittance tables on the camera
   BVH: any hair or mesh before the light blocks it; the fiber the vertex sits on is
   ignored), the contribution ``throughput · f · Li/pdf · cos θi`` added to one film
   component; then a new direction sampled from the vertex's scattering function,
   throughput ``*= f cos θi / pdf``, Russian roulette, and the next batch of rays traced
   (``trace_leaving``: from the hit, starting where the ray leaves the fiber's own
   cylinder, so a ray through the fiber continues from its far side; with MIS this ray
   also collects the light it reaches, see below). Visibility and
   bounce rays share origin and geometry, so every direction is counted exactly once
   (the white furnace test checks it). Between bounces the wavefront is plain numpy;
   every per-vertex loop runs in a numba ``prange`` kernel, random numbers included.

Light reaches a vertex two ways, combined by multiple importance sampling (Veach &
Guibas 1995, power heuristic β = 2; ``PathOptions.mis``, on by default): the NEE sample of
each light is weighted by p_light² / (p_light² + p_bsdf²), p_bsdf the density with which
the vertex's own sampler (below) would have drawn that direction; and the vertex's
sampled continuation ray, traced before Russian roulette, picks up the emission
of every light it reaches before any hair or mesh (``lights.intersect_light``: analytic
sphere / rect / disk intersection, the dome or a distant light's cone on a miss; lights
are not geometry and hide nothing), weighted by p_bsdf² / (p_bsdf² + p_light²). Every light
is sampled once per vertex, so the light-selection probability is 1 and p_light is that
light's own solid-angle density (``lights.pdf_light``). At the last vertex
(``max_bounces``) that ray is still traced for its emission. Delta lights (distant lights
of angle 0, point-like spheres) and distant lights smaller than
``lights.MIS_MIN_DISTANT_SOLID_ANGLE`` (1e-3 sr, a disk about 2° across) stay NEE-only,
with weight 1; so do vertices with no sampler (artist without multiple scattering,
Kajiya–Kay: p_bsdf = 0). With ``mis=False`` light arrives through NEE only, as before
(unbiased too: each light sampler covers its whole support), and a large dome or sphere
light on a narrow lobe converges slowly. Camera rays that miss stay black, as in the
default integrator.

Scattering functions per vertex (the cosine and frame conventions are MODEL.md's):

- **artist, multiple scattering on**: the first vertex's NEE uses the artist
  single-scattering set f′s, not normalized (exactly dual scattering's ``fs_direct``);
  every other use (the first vertex's continuation, every later vertex) uses the
  **normalized multiple-scattering set** ``f′s_norm = f′s / max_rgb ρ(θi)``, the function
  dual scattering approximates. The set's row and ρ(θi) are the dual tables' own
  (``DualTables.rows``, ``rho_max``, linear in θ between table samples), so the two
  integrators normalize identically. Glints use the hit strand's own shift
  (``artist.glint_shift`` of the set's variation); ρ is the tables' average over strands,
  so energy is conserved on average over strands, exactly for a set without variation.
  The dual-scattering artist adjustments (densities, Volume Diffuse/Transmission colors,
  scales, offset, width) are approximations of what this integrator computes from the
  geometry: they are not applied here.
- **artist, multiple scattering off**, **Kajiya–Kay**: first vertex only (its single
  scattering, NEE); they end the path there, and absorb a path that reaches them later.
- **physical** (Chiang 2016): ``physical.eval_lobes`` / ``sample_into`` at every vertex
  (exact importance sampling). ``h``: trace measures it along ``D × T`` for the ray ``D``
  that arrives, ``physical`` along ``wo⊥ × T`` with ``wo = −D``; for every ray, camera or
  bounce, ``h_physical = −h_trace``.
- **meshes**: Lambert with the triangle's display color, cosine-sampled continuation.

Sampling the normalized artist function (``artist_sample``): one lobe X ∈ {R, TT, TRT, G}
is picked with probability ∝ max_rgb(CX·IX) · ∫M′X dθi · ∫N′X dφ · cos²θ̂/(cos²θ̂d ρ(θ̂))
(the last factor evaluated at the lobe's centre θ̂ = 2αX − θr, floored); θi from M′X,
which in θi is a Gaussian of mean 2αX − θr and width 2βX, truncated to [−π/2, π/2]; φ
from N′X: cos(φ/2) by inversion (R, TRT), a Gaussian around |φ| = π (TT) or around
±(Gangle + shift) (G), truncated to the circle. The pdf is the full mixture
``Σ_X P_X M′X N′X / (∫M′X ∫N′X)`` in (θi, φ), divided by cos θi per solid angle, so the
weight ``f cos θi / pdf`` is unbiased whatever the selection probabilities are (each
lobe's density covers the whole sphere).

Component split (film.COMPONENTS; the beauty stays their sum):

- one scattering event (light → vertex 1 → camera): the first vertex's own lobes:
  artist specular/transmission/subspecular/glints, physical also residual (p ≥ 3),
  Kajiya–Kay diffuse/specular, meshes diffuse;
- paths whose first vertex is a mesh: diffuse at every order;
- paths whose first vertex is hair with two or more events: **volumeDiffuse** when any
  event after the first scattered backward (hair: |φ| < π/2 between its two directions;
  a mesh reflection always counts as backward), else **volumeTransmission**. This is
  Zinke's split that the dual-scattering components stand for: forward-only scattering
  on the way to the shading point, then one scattering there, is the global term
  (``fs_scatter``, volumeTransmission); light that turned back among the neighbours is
  the local backscatter (``fback``, volumeDiffuse). (Classifying by the first event's
  side instead would send light that crossed hairs in front of a front-lit point and
  then reflected there to volumeDiffuse, where dual scattering has it in
  volumeTransmission.)

``max_bounces`` counts scattering events on a path: 1 is direct light only (single
scattering, the same estimate as the default integrator for hair that casts no shadow),
0 renders black (coverage and depth still filled: nothing here emits light).

Determinism: every random number is a hash (splitmix64) of (seed, pass, bounce, pixel,
dimension), so a pass is a pure function of its index, and the numbers a path uses at
bounce k do not depend on ``max_bounces`` or on how many other paths are alive: more
bounces only add (non-negative) contributions, pixel for pixel. ``save_checkpoint`` /
``load_checkpoint`` store the film's float64 sums, so N passes in one go and k passes,
a checkpoint, then N − k passes give bit-identical films.
"""

from __future__ import annotations

import json
import math
import os
import time
import zipfile
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit, prange

from usdhair.rendering import film as film_mod
from usdhair.hashing import GOLDEN_GAMMA, mix64, mix64_py, unit_float
from usdhair.rendering.options import Timer
from usdhair.rendering import lights as lights_mod
from usdhair.shading import layout as L
from usdhair.shading import physical
from usdhair.shading.artist import (GLINT_SEED, N_COMPONENTS as N_ARTIST, eval_components, eval_total, glint_shift,
                                    lobe_offset_width, lobe_weight, m_prime, n_prime, G as LOBE_G,
                                    TT as LOBE_TT)
from usdhair.shading.frame import fiber_angles
from usdhair.shading.kajiya import eval_components as kajiya_components
from usdhair.shading.lobes import COS2_THETA_D_FLOOR, PI, SQRT_TWO_PI, TWO_PI, floored_width

HALF_PI = 0.5 * math.pi

DEFAULT_MAX_BOUNCES = 16
DEFAULT_RR_START = 3
# Any spp that is not a perfect square makes CameraModel use its R2 sequence, whose pass
# s does not depend on the total: a reference can be continued to any sample count.
PROGRESSIVE_PATTERN_SPP = 2
CHECKPOINT_VERSION = 1

# Film components, by index (film.COMPONENTS order).
C_SPECULAR = film_mod.COMPONENTS.index("specular")
C_TRANSMISSION = film_mod.COMPONENTS.index("transmission")
C_SUBSPECULAR = film_mod.COMPONENTS.index("subspecular")
C_GLINTS = film_mod.COMPONENTS.index("glints")
C_VOLUME_DIFFUSE = film_mod.COMPONENTS.index("volumeDiffuse")
C_VOLUME_TRANSMISSION = film_mod.COMPONENTS.index("volumeTransmission")
C_RESIDUAL = film_mod.COMPONENTS.index("residual")
C_DIFFUSE = film_mod.COMPONENTS.index("diffuse")
N_FILM = len(film_mod.COMPONENTS)

# What scatters at a vertex.
V_NONE = -1
V_MESH = 0
V_ARTIST = 1          # artist, multiple scattering on: f′s_norm of its set
V_ARTIST_SINGLE = 2   # artist, multiple scattering off: first vertex only
V_PHYSICAL = 3
V_KAJIYA = 4          # first vertex only

# Hits of the camera's own fiber within this many radii / sin(ray, fiber) of a bounce
# ray's origin are its own tube (entry/exit of the fiber it leaves); the sine is floored
# so a ray along its fiber still skips a bounded distance (40 radii).
SELF_CHORD_RADII = 2.0
SELF_MIN_SINE = 0.05
SELF_SKIP_ATTEMPTS = 3
# Lobe-selection heuristic: cos²θ / cos²θd at the lobe centre, floored so no lobe with
# energy is starved.
SELECTION_FACTOR_FLOOR = 0.02
RHO_TINY = 1e-250

# Hash-RNG dimensions per bounce: continuation (4), Russian roulette (1), then two per light.
DIM_BOUNCE = 0
DIM_RR = 4
DIM_LIGHT = 8


@dataclass
class PathOptions:
    max_bounces: int = DEFAULT_MAX_BOUNCES   # scattering events per path (0: black, 1: direct)
    rr_start: int = DEFAULT_RR_START         # events before Russian roulette may end a path
    mis: bool = True                         # light + BSDF sampling, power heuristic (False: NEE only)

    def __post_init__(self):
        if int(self.max_bounces) < 0:
            raise ValueError("max_bounces must be at least 0")
        if int(self.rr_start) < 1:
            raise ValueError("rr_start must be at least 1")
        self.max_bounces = int(self.max_bounces)
        self.rr_start = int(self.rr_start)
        self.mis = bool(self.mis)

    @classmethod
    def from_options(cls, options):
        """Path options read from a RenderOptions (``max_bounces``, ``rr_start``, ``mis`` if it has them)."""
        return cls(max_bounces=getattr(options, "max_bounces", DEFAULT_MAX_BOUNCES),
                   rr_start=getattr(options, "rr_start", DEFAULT_RR_START),
                   mis=getattr(options, "mis", True))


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


@njit(cache=True, fastmath=False, parallel=True)
def uniforms(key, pixels, first_dim, n_dims):
    """(K, n_dims) uniform numbers in [0, 1): dimension ``first_dim + j`` of each pixel."""
    out = np.empty((pixels.shape[0], n_dims))
    for k in prange(pixels.shape[0]):
        for j in range(n_dims):
            out[k, j] = uniform(key, pixels[k], first_dim + j)
    return out


@njit(cache=True, fastmath=False, parallel=True)
def _light_kernel(key, pixels, first_dim, kind, rad, frame, size, tex, tex_pixels, tex_offsets,
                  cdf_rows, cdf_cols, row_offsets, totals, points, wi, dist, weight):
    """``lights.sample_light`` with its two numbers drawn here (one kernel launch, not two)."""
    for k in prange(points.shape[0]):
        u0 = uniform(key, pixels[k], first_dim)
        u1 = uniform(key, pixels[k], first_dim + 1)
        dist[k] = lights_mod._sample_one(kind, rad, frame, size, tex, tex_pixels, tex_offsets, cdf_rows,
                                         cdf_cols, row_offsets, totals, points[k, 0], points[k, 1],
                                         points[k, 2], u0, u1, wi[k], weight[k])


def sample_light(table, index, points, key, pixels, first_dim):
    """Like ``lights.sample_light`` (wi, dist, weight float32) with hash-RNG numbers."""
    n = len(points)
    wi = np.zeros((n, 3), np.float32)
    dist = np.zeros(n, np.float32)
    weight = np.zeros((n, 3), np.float32)
    if n:
        _light_kernel(key, pixels, first_dim, int(table.kinds[index]), table.radiance[index],
                      table.frames[index], table.sizes[index], int(table.tex_index[index]), table.tex_pixels,
                      table.tex_offsets, table.tex_cdf_rows, table.tex_cdf_cols, table.tex_row_offsets,
                      table.tex_total, np.ascontiguousarray(points, np.float32), wi, dist, weight)
    return wi, dist, weight


# --- truncated normal distributions ------------------------------------------------------------
# Inverse standard normal CDF: P. J. Acklam's rational approximation (relative error
# 1.15e-9), refined by Halley steps on math.erfc to double precision.
_ACKLAM_A = (-3.969683028665376e+01, 2.209460984245205e+02, -2.759285104469687e+02,
             1.383577518672690e+02, -3.066479806614716e+01, 2.506628277459239e+00)
_ACKLAM_B = (-5.447609879822406e+01, 1.615858368580409e+02, -1.556989798598866e+02,
             6.680131188771972e+01, -1.328068155288572e+01)
_ACKLAM_C = (-7.784894002430293e-03, -3.223964580411365e-01, -2.400758277161838e+00,
             -2.549732539343734e+00, 4.374664141464968e+00, 2.938163982698783e+00)
_ACKLAM_D = (7.784695709041462e-03, 3.224671290700398e-01, 2.445134137142996e+00,
             3.754408661907416e+00)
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
        x = ((((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5])
             / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0))
    elif p <= 1.0 - _ACKLAM_LOW:
        q = p - 0.5
        r = q * q
        x = ((((((a[0] * r + a[1]) * r + a[2]) * r + a[3]) * r + a[4]) * r + a[5]) * q
             / (((((b[0] * r + b[1]) * r + b[2]) * r + b[3]) * r + b[4]) * r + 1.0))
    else:
        q = math.sqrt(-2.0 * math.log1p(-p))
        x = -((((((c[0] * q + c[1]) * q + c[2]) * q + c[3]) * q + c[4]) * q + c[5])
              / ((((d[0] * q + d[1]) * q + d[2]) * q + d[3]) * q + 1.0))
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


# --- the normalized artist function: evaluation, sampling, pdf ---------------------------------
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
    if lobe == LOBE_TT:
        g = floored_width(p[L.TT_SPREAD])
        return g * SQRT_TWO_PI * truncated_mass(-PI / g, PI / g)
    if lobe == LOBE_G:
        g = floored_width(p[L.G_SPREAD])
        center = float(p[L.G_ANGLE]) + shift
        return 2.0 * g * SQRT_TWO_PI * truncated_mass(-center / g, (PI - center) / g)
    return 4.0  # ∫ cos(φ/2) over (−π, π]


@njit(cache=True, fastmath=False)
def _selection_factor(center, width, theta_r, rho_table, set_index):
    """≈ E[cos²θi / (cos²θd ρ(θi))] under the lobe's truncated Gaussian in θi.

    Averaged over its mean and mean ± one standard deviation (of the truncated
    distribution, clamped to the sphere): the rest of f′s_norm cos θi that M′X N′X leave
    out, so lobes are picked roughly by the energy they carry. Only efficiency depends on
    it; floored so that no lobe with energy is starved."""
    a = (-HALF_PI - center) / width
    b = (HALF_PI - center) / width
    z = max(truncated_mass(a, b), 1e-300)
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

    Returns False when no lobe carries energy (a black set)."""
    total = 0.0
    for x in range(N_ARTIST):
        alpha, beta = lobe_offset_width(p, x)
        center = 2.0 * alpha - theta_r
        width = 2.0 * beta
        m_theta = width * SQRT_TWO_PI * truncated_mass((-HALF_PI - center) / width,
                                                      (HALF_PI - center) / width)
        mass[x] = m_theta * _azimuthal_mass(p, x, shift)
        w = max(lobe_weight(p, x, 0), lobe_weight(p, x, 1), lobe_weight(p, x, 2))
        prob[x] = 0.0
        if mass[x] > 0.0 and w > 0.0:
            prob[x] = w * mass[x] * _selection_factor(center, width, theta_r, rho_table, set_index)
        total += prob[x]
    if not (total > 0.0 and total < math.inf):
        for x in range(N_ARTIST):
            prob[x] = 0.0
        return False
    for x in range(N_ARTIST):
        prob[x] /= total
    return True


@njit(cache=True, fastmath=False)
def artist_pdf_angles(theta_i, theta_r, phi, p, shift, prob, mass):
    """Density of ``artist_sample`` in the (θi, φ) measure, given the lobe table."""
    theta_h = 0.5 * (theta_i + theta_r)
    density = 0.0
    for x in range(N_ARTIST):
        if prob[x] > 0.0:
            density += prob[x] * m_prime(p, x, theta_h) * n_prime(p, x, phi, shift) / mass[x]
    return density


@njit(cache=True, fastmath=False)
def artist_norm_eval(theta_i, theta_r, phi, p, shift, rho_table, set_index, out):
    """out[c] = f′s_norm = f′s / max_rgb ρ(θi); returns False (out = 0) for a black θi."""
    rho = rho_at(rho_table, set_index, theta_i)
    if not rho > RHO_TINY:
        for c in range(3):
            out[c] = 0.0
        return False
    eval_total(theta_i, theta_r, phi, p, shift, out)
    for c in range(3):
        out[c] /= rho
    return True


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
    for c in range(3):
        weight_out[c] = 0.0
        wi_out[c] = -float(wr[c])
    ok, uu, aa, bb = _frame_across(wr, tangent)
    if not ok:
        return 0.0, 0.0, 0.0, 0.0
    _, theta_r, _ = fiber_angles(wr, wr, tangent)
    prob = np.empty(N_ARTIST)
    mass = np.empty(N_ARTIST)
    if not artist_lobe_table(p, shift, theta_r, rho_table, set_index, prob, mass):
        return 0.0, 0.0, theta_r, 0.0
    # 1. the lobe
    lobe = N_ARTIST - 1
    acc = 0.0
    for x in range(N_ARTIST):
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
    if lobe == LOBE_TT:
        g = floored_width(p[L.TT_SPREAD])
        x = sample_truncated_normal(u2, 0.0, g, -PI, PI)  # offset from straight through
        phi = x - PI if x > 0.0 else x + PI
    elif lobe == LOBE_G:
        g = floored_width(p[L.G_SPREAD])
        y = sample_truncated_normal(u2, float(p[L.G_ANGLE]) + shift, g, 0.0, PI)
        phi = y if u3 < 0.5 else -y
    else:
        phi = 2.0 * math.asin(min(max(2.0 * u2 - 1.0, -1.0), 1.0))
    density = artist_pdf_angles(theta_i, theta_r, phi, p, shift, prob, mass)
    st = math.sin(theta_i)
    ct = math.cos(theta_i)
    cp = math.cos(phi)
    sp = math.sin(phi)
    for c in range(3):
        wi_out[c] = st * uu[c] + ct * (cp * aa[c] - sp * bb[c])
    if not density > 0.0:
        return 0.0, theta_i, theta_r, phi
    f = np.empty(3)
    artist_norm_eval(theta_i, theta_r, phi, p, shift, rho_table, set_index, f)
    for c in range(3):
        weight_out[c] = f[c] * ct * ct / density  # f cos θi / (density / cos θi)
    return density / max(ct, 1e-300), theta_i, theta_r, phi


@njit(cache=True, fastmath=False)
def artist_pdf(wi, wr, tangent, p, shift, rho_table, set_index):
    """Per-solid-angle density with which ``artist_sample`` draws ``wi``."""
    theta_i, theta_r, phi = fiber_angles(wi, wr, tangent)
    prob = np.empty(N_ARTIST)
    mass = np.empty(N_ARTIST)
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
        d, ti, tr, ph = artist_sample(wr[k], tangent[k], rows[k], shifts[k], rho_table, sets[k],
                                      u[k, 0], u[k, 1], u[k, 2], u[k, 3], wi[k], weight[k])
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


# --- per-vertex kernels -----------------------------------------------------------------------
@njit(cache=True, fastmath=False)
def _longitudinal_cos(w, t):
    """cos θ = |ω × u| in float64 (√(1 − (ω·u)²) loses grazing light)."""
    wx, wy, wz = np.float64(w[0]), np.float64(w[1]), np.float64(w[2])
    tx, ty, tz = np.float64(t[0]), np.float64(t[1]), np.float64(t[2])
    cx, cy, cz = wy * tz - wz * ty, wz * tx - wx * tz, wx * ty - wy * tx
    return min(math.sqrt(cx * cx + cy * cy + cz * cz), 1.0)


@njit(cache=True, fastmath=False, parallel=True)
def _nee_kernel(model, item, wr, tangent, normal, h, wi, li_weight, visible, throughput, first,
                first_mesh, backward, single, kajiya, curve_set, set_rows, rho, derived,
                tri_color, seed, acc):
    """Add ``throughput · f · cos · Li/pdf`` of one light to acc[k, component] for every vertex.

    ``first``: the vertices are the camera's (direct lobes); else the component is the
    path's volume or diffuse component (module docstring)."""
    for k in prange(model.shape[0]):
        if not visible[k]:
            continue
        m = model[k]
        lw0 = float(li_weight[k, 0])
        lw1 = float(li_weight[k, 1])
        lw2 = float(li_weight[k, 2])
        if lw0 == 0.0 and lw1 == 0.0 and lw2 == 0.0:
            continue
        total = np.zeros(3)
        if m == V_MESH:
            cos = max(wi[k, 0] * normal[k, 0] + wi[k, 1] * normal[k, 1] + wi[k, 2] * normal[k, 2], 0.0)
            color = tri_color[item[k]]
            for c in range(3):
                total[c] = color[c] / PI * cos
            # A mesh reflection turns the light back: backscatter, unless the camera saw a mesh.
            component = C_DIFFUSE if (first or first_mesh[k]) else C_VOLUME_DIFFUSE
        else:
            curve = item[k]
            cos = _longitudinal_cos(wi[k], tangent[k])
            theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
            if first:
                # The camera's vertex: its own lobes, one component each.
                if m == V_ARTIST or m == V_ARTIST_SINGLE:
                    p = single[curve]
                    lobes = np.empty((N_ARTIST, 3))
                    eval_components(theta_i, theta_r, phi, p, glint_shift(curve, seed, p[L.G_VARIATION]), lobes)
                    for c in range(3):
                        acc[k, C_SPECULAR, c] += throughput[k, 0 + c] * lobes[0, c] * cos * li_weight[k, c]
                        acc[k, C_TRANSMISSION, c] += throughput[k, c] * lobes[1, c] * cos * li_weight[k, c]
                        acc[k, C_SUBSPECULAR, c] += throughput[k, c] * lobes[2, c] * cos * li_weight[k, c]
                        acc[k, C_GLINTS, c] += throughput[k, c] * lobes[3, c] * cos * li_weight[k, c]
                elif m == V_PHYSICAL:
                    lobes = np.empty((physical.N_COMPONENTS, 3))
                    physical.eval_lobes(wi[k], wr[k], tangent[k], -h[k], derived[curve], lobes)
                    for c in range(3):
                        acc[k, C_SPECULAR, c] += throughput[k, c] * lobes[0, c] * cos * li_weight[k, c]
                        acc[k, C_TRANSMISSION, c] += throughput[k, c] * lobes[1, c] * cos * li_weight[k, c]
                        acc[k, C_SUBSPECULAR, c] += throughput[k, c] * lobes[2, c] * cos * li_weight[k, c]
                        acc[k, C_RESIDUAL, c] += throughput[k, c] * lobes[3, c] * cos * li_weight[k, c]
                elif m == V_KAJIYA:
                    lobes = np.empty((2, 3))
                    kajiya_components(theta_i, theta_r, kajiya[curve], lobes)
                    for c in range(3):
                        acc[k, C_DIFFUSE, c] += throughput[k, c] * lobes[0, c] * cos * li_weight[k, c]
                        acc[k, C_SPECULAR, c] += throughput[k, c] * lobes[1, c] * cos * li_weight[k, c]
                continue
            if m == V_ARTIST:
                s = curve_set[curve]
                p = set_rows[s]
                artist_norm_eval(theta_i, theta_r, phi, p, glint_shift(curve, seed, p[L.G_VARIATION]),
                                 rho, s, total)
            elif m == V_PHYSICAL:
                lobes = np.empty((physical.N_COMPONENTS, 3))
                physical.eval_lobes(wi[k], wr[k], tangent[k], -h[k], derived[curve], lobes)
                for c in range(3):
                    total[c] = lobes[0, c] + lobes[1, c] + lobes[2, c] + lobes[3, c]
            else:
                continue
            for c in range(3):
                total[c] *= cos
            if first_mesh[k]:
                component = C_DIFFUSE
            elif backward[k] or abs(phi) < HALF_PI:
                component = C_VOLUME_DIFFUSE
            else:
                component = C_VOLUME_TRANSMISSION
        for c in range(3):
            acc[k, component, c] += throughput[k, c] * total[c] * li_weight[k, c]


@njit(cache=True, fastmath=False)
def _cosine_hemisphere(n, u0, u1, out):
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


@njit(cache=True, fastmath=False, parallel=True)
def _bounce_kernel(model, item, wr, tangent, normal, h, key, pixel, curve_set, set_rows, rho, derived,
                   tri_color, seed, wi_out, weight_out, backward_out, u_rr, pdf_out):
    """Sample each vertex's continuation: direction, weight f cos / pdf, backward event,
    the Russian-roulette number, and the sample's solid-angle pdf (0: no sample)."""
    for k in prange(model.shape[0]):
        m = model[k]
        u = np.empty(4)
        for j in range(4):
            u[j] = uniform(key, pixel[k], DIM_BOUNCE + j)
        u_rr[k] = uniform(key, pixel[k], DIM_RR)
        backward_out[k] = False
        pdf_out[k] = 0.0
        for c in range(3):
            weight_out[k, c] = 0.0
            wi_out[k, c] = -wr[k, c]
        if m == V_MESH:
            _cosine_hemisphere(normal[k], u[0], u[1], wi_out[k])
            color = tri_color[item[k]]
            for c in range(3):
                weight_out[k, c] = color[c]  # (color/π) cos / (cos/π)
            backward_out[k] = True
            pdf_out[k] = max(wi_out[k, 0] * normal[k, 0] + wi_out[k, 1] * normal[k, 1]
                             + wi_out[k, 2] * normal[k, 2], 0.0) / PI
            continue
        curve = item[k]
        if m == V_ARTIST:
            s = curve_set[curve]
            p = set_rows[s]
            density, _, _, phi = artist_sample(wr[k], tangent[k], p, glint_shift(curve, seed, p[L.G_VARIATION]),
                                               rho, s, u[0], u[1], u[2], u[3], wi_out[k],
                                               weight_out[k])
            backward_out[k] = abs(phi) < HALF_PI
            pdf_out[k] = density
        elif m == V_PHYSICAL:
            f = np.empty(3)
            density = physical.sample_into(wr[k], tangent[k], -h[k], derived[curve], u[0], u[1], u[2], u[3],
                                           wi_out[k], f)
            if density > 0.0:
                cos = _longitudinal_cos(wi_out[k], tangent[k])
                for c in range(3):
                    weight_out[k, c] = f[c] * cos / density
            _, _, phi = fiber_angles(wi_out[k], wr[k], tangent[k])
            backward_out[k] = abs(phi) < HALF_PI
            pdf_out[k] = density
        for c in range(3):
            if not (weight_out[k, c] >= 0.0 and weight_out[k, c] < math.inf):
                for cc in range(3):
                    weight_out[k, cc] = 0.0
                break
        if not (pdf_out[k] > 0.0 and pdf_out[k] < math.inf):
            pdf_out[k] = 0.0
            for c in range(3):
                weight_out[k, c] = 0.0


# --- multiple importance sampling --------------------------------------------------------------
@njit(cache=True, fastmath=False)
def _bsdf_pdf(m, curve, wr, tangent, normal, h, curve_set, set_rows, rho, derived, seed, wi):
    """Solid-angle density with which ``_bounce_kernel`` draws ``wi`` at a vertex (0 for
    the models that do not continue: artist without multiple scattering, Kajiya–Kay)."""
    if m == V_MESH:
        return max(wi[0] * normal[0] + wi[1] * normal[1] + wi[2] * normal[2], 0.0) / PI
    if m == V_ARTIST:
        s = curve_set[curve]
        p = set_rows[s]
        return artist_pdf(wi, wr, tangent, p, glint_shift(curve, seed, p[L.G_VARIATION]), rho, s)
    if m == V_PHYSICAL:
        return physical.pdf(wi, wr, tangent, -h, derived[curve])
    return 0.0


@njit(cache=True, fastmath=False, parallel=True)
def _nee_mis_kernel(model, item, wr, tangent, normal, h, position, wi, weight, kind, rad, frame, size, tex,
                    tex_pixels, tex_offsets, cdf_rows, cdf_cols, row_offsets, curve_set, set_rows, rho,
                    derived, seed):
    """Scale each light sample's weight by its power-heuristic MIS weight
    p_light² / (p_light² + p_bsdf²) (Veach & Guibas 1995, β = 2), in place."""
    for k in prange(model.shape[0]):
        if weight[k, 0] == 0.0 and weight[k, 1] == 0.0 and weight[k, 2] == 0.0:
            continue
        le = np.empty(3)
        _, p_light = lights_mod._hit_one(kind, rad, frame, size, tex, tex_pixels, tex_offsets, cdf_rows,
                                         cdf_cols, row_offsets, position[k, 0], position[k, 1], position[k, 2],
                                         wi[k, 0], wi[k, 1], wi[k, 2], le)
        if not p_light > 0.0:
            continue  # direction the BSDF strategy never counts for this light
        p_bsdf = _bsdf_pdf(model[k], item[k], wr[k], tangent[k], normal[k], h[k], curve_set, set_rows, rho,
                           derived, seed, wi[k])
        if not (p_bsdf > 0.0 and p_bsdf < math.inf):
            continue
        a = p_light * p_light
        w = a / (a + p_bsdf * p_bsdf)
        for c in range(3):
            weight[k, c] *= w


@njit(cache=True, fastmath=False, parallel=True)
def _emission_kernel(position, wi, pdf_bsdf, hit_t, kind, rad, frame, size, tex, tex_pixels, tex_offsets,
                     cdf_rows, cdf_cols, row_offsets, li_weight, seen):
    """BSDF-sampled rays that reach one light before any hair or mesh (``hit_t``: the bounce
    ray's closest hit, inf on a miss): add Le · w / p_bsdf to ``li_weight``, w the power
    heuristic p_bsdf² / (p_bsdf² + p_light²), and mark them ``seen``."""
    for k in prange(position.shape[0]):
        pb = pdf_bsdf[k]
        if not pb > 0.0:
            continue
        le = np.empty(3)
        t, p_light = lights_mod._hit_one(kind, rad, frame, size, tex, tex_pixels, tex_offsets, cdf_rows, cdf_cols,
                                         row_offsets, position[k, 0], position[k, 1], position[k, 2],
                                         wi[k, 0], wi[k, 1], wi[k, 2], le)
        if not p_light > 0.0:
            continue
        if hit_t[k] < t * (1.0 - 1e-4):
            continue  # hair or a mesh in front of the light (as NEE's shadow rays, tfar = 0.9999 d)
        w = pb * pb / (pb * pb + p_light * p_light) / pb
        for c in range(3):
            li_weight[k, c] += le[c] * w
        seen[k] = True


# --- the wavefront -----------------------------------------------------------------------------
@dataclass
class _Shading:
    """The arrays the vertex kernels read, in the dtypes they are compiled for."""
    single: np.ndarray
    kajiya: np.ndarray
    model: np.ndarray
    curve_set: np.ndarray
    set_rows: np.ndarray
    rho: np.ndarray
    derived: np.ndarray
    tri_color: np.ndarray

    @classmethod
    def from_prepared(cls, prepared):
        params = prepared.params
        tables = prepared.dual_tables
        if tables is not None and len(tables.rows):
            set_rows = np.ascontiguousarray(tables.rows, np.float64)
            rho = np.ascontiguousarray(tables.rho_max, np.float64)
        else:
            set_rows = np.zeros((1, L.SINGLE_SIZE))
            rho = np.zeros((1, 2))
        derived = prepared.physical_derived
        derived = (np.zeros((1, physical.DERIVED_SIZE)) if derived is None
                   else np.ascontiguousarray(derived, np.float64))
        tri = prepared.triangle_color
        tri = np.zeros((1, 3), np.float32) if len(tri) == 0 else np.ascontiguousarray(tri, np.float32)
        n = len(params.model)
        return cls(
            single=np.ascontiguousarray(params.single, np.float32) if n else np.zeros((1, L.SINGLE_SIZE), np.float32),
            kajiya=np.ascontiguousarray(params.kajiya, np.float32) if n else np.zeros((1, L.KK_SIZE), np.float32),
            model=np.asarray(params.model, np.int32),
            curve_set=np.ascontiguousarray(prepared.curve_dual_set, np.int32) if n else np.full(1, -1, np.int32),
            set_rows=set_rows, rho=rho, derived=derived, tri_color=tri)

    def vertex_model(self, kind, item):
        """What scatters at each hit (V_*)."""
        out = np.full(len(kind), V_NONE, np.int8)
        out[kind == 2] = V_MESH
        hair = np.nonzero(kind == 1)[0]
        if len(hair):
            curve = item[hair]
            pm = self.model[curve]
            ms = self.curve_set[curve] >= 0
            v = np.full(len(hair), V_NONE, np.int8)
            v[(pm == L.MODEL_ARTIST) & ms] = V_ARTIST
            v[(pm == L.MODEL_ARTIST) & ~ms] = V_ARTIST_SINGLE
            v[pm == L.MODEL_PHYSICAL] = V_PHYSICAL
            v[pm == L.MODEL_KAJIYA_KAY] = V_KAJIYA
            out[hair] = v
        return out


@dataclass
class _Vertices:
    """Alive paths (compact): their pixel, throughput, classification, and current hit."""
    pixel: np.ndarray       # (K,) int64
    throughput: np.ndarray  # (K, 3) float64
    first_mesh: np.ndarray  # (K,) bool: the camera saw a mesh
    backward: np.ndarray    # (K,) bool: an event after the first scattered backward
    kind: np.ndarray
    item: np.ndarray
    h: np.ndarray
    position: np.ndarray    # (K, 3) float64: the hit, where lights are sampled from
    origin: np.ndarray      # (K, 3) float64: where NEE and bounce rays leave
    offset: np.ndarray      # (K, 3) float64: hair: the hit's offset from the fiber axis
    tangent: np.ndarray     # float64
    normal: np.ndarray      # float64
    radius: np.ndarray      # float64
    wr: np.ndarray          # (K, 3) float64, toward the previous vertex

    def take(self, sel):
        return _Vertices(**{name: value[sel] for name, value in self.__dict__.items()})


def _offset_scale(position):
    return np.maximum(np.abs(position).max(axis=1), 1.0) * 1e-5


def _ray_origins(hits, sel):
    """Where a vertex's NEE and bounce rays start: hair at the hit itself (the rays skip the
    fiber's own tube, ``trace_leaving``), meshes a little above the face."""
    pos = hits.position[sel].astype(np.float64)
    out = pos + hits.normal[sel].astype(np.float64) * (_offset_scale(pos) * 10.0)[:, None]
    hair = hits.kind[sel] == 1
    out[hair] = pos[hair]
    return out


def _axis_offsets(hits, sel, wr, flat):
    """hit − fiber axis, across the fiber (round tubes: r·normal; flat ribbons: h·r·b with
    b = D × T, the direction along which trace measures h)."""
    radius = hits.radius[sel].astype(np.float64)[:, None]
    if flat:
        b = np.cross(-wr, hits.tangent[sel].astype(np.float64))
        b /= np.maximum(np.linalg.norm(b, axis=1), 1e-30)[:, None]
        return hits.h[sel].astype(np.float64)[:, None] * radius * b
    return radius * hits.normal[sel].astype(np.float64)


def _vertices_from_hits(hits, sel, directions, pixel, throughput, first_mesh, backward, flat):
    wr = -np.asarray(directions[sel], np.float64)
    return _Vertices(pixel=pixel, throughput=throughput, first_mesh=first_mesh, backward=backward,
                     kind=hits.kind[sel], item=hits.item[sel], h=hits.h[sel].astype(np.float64),
                     position=hits.position[sel].astype(np.float64),
                     origin=_ray_origins(hits, sel), offset=_axis_offsets(hits, sel, wr, flat), tangent=hits.tangent[sel].astype(np.float64),
                     normal=hits.normal[sel].astype(np.float64), radius=hits.radius[sel].astype(np.float64),
                     wr=wr)


def _count(stats, name, n):
    # Stats has no field for bounce rays; counted as a plain attribute.
    setattr(stats, name, getattr(stats, name, 0) + int(n))


def _record_max(stats, name, value):
    setattr(stats, name, max(getattr(stats, name, 0.0), float(value)))


def _exit_distance(directions, tangent, offset, radius):
    """Distance along each ray from the hit to where it leaves its own fiber's cylinder.

    ``offset`` = hit − axis (across the fiber, length ≤ r): the larger root of
    |offset + t d⊥|² = r², d⊥ the part of the direction across the fiber; capped at
    ``SELF_CHORD_RADII / SELF_MIN_SINE`` radii so a ray along its fiber skips no neighbour
    further away than that."""
    along = np.einsum("ij,ij->i", directions, tangent)
    across = directions - along[:, None] * tangent
    a = np.einsum("ij,ij->i", across, across)
    b = np.einsum("ij,ij->i", offset, across)
    c = np.einsum("ij,ij->i", offset, offset) - radius * radius
    cap = SELF_CHORD_RADII / SELF_MIN_SINE * radius
    root = (-b + np.sqrt(np.maximum(b * b - a * c, 0.0))) / np.maximum(a, 1e-30)
    return np.clip(root, 0.0, cap), np.sqrt(np.clip(a, 0.0, 1.0))


def trace_leaving(embree, origins, directions, own_item, own_radius, own_tangent, own_offset):
    """Closest hits of rays leaving a fiber's surface (``own_item`` ≥ 0) or a mesh (−1).

    Rays from a fiber start where they leave its cylinder (``_exit_distance``: 0 for rays
    going outward, the chord for rays going through it); a hit of the own fiber still
    within its tube's reach (a thicker or curved stretch) is skipped by tracing on from
    just past it, at most ``SELF_SKIP_ATTEMPTS`` times; a ray still on its own fiber then
    counts as a miss."""
    from usdhair.embree import trace

    origins = np.ascontiguousarray(origins, np.float32)
    directions = np.ascontiguousarray(directions, np.float32)
    exit_t, sine = _exit_distance(directions.astype(np.float64), own_tangent, own_offset, own_radius)
    hair = own_item >= 0
    tnear = np.where(hair, exit_t * 1.001 + 1e-3 * own_radius, 0.0).astype(np.float32)
    hits = trace.trace_primary(embree, origins, directions, tnear, np.inf)
    limit = (SELF_CHORD_RADII / np.maximum(sine, SELF_MIN_SINE) + 1.0) * own_radius
    for attempt in range(SELF_SKIP_ATTEMPTS + 1):
        own = np.nonzero(hair & (hits.kind == 1) & (hits.item == own_item) & (hits.t <= limit))[0]
        if len(own) == 0:
            break
        if attempt == SELF_SKIP_ATTEMPTS:
            hits.kind[own] = 0
            break
        again_near = (hits.t[own] * (1.0 + 1e-5) + 1e-2 * own_radius[own]).astype(np.float32)
        again = trace.trace_primary(embree, origins[own], directions[own], again_near, np.inf)
        for field, value in zip(hits._fields, again):
            getattr(hits, field)[own] = value
    return hits


def _visible(prepared, vertices, wi, dist, weight):
    """NEE visibility: nothing (hair or mesh) between the vertex and the light sample.

    Rays start where the vertex's bounce rays start (the hit; meshes a little above it),
    so a direction is either seen by NEE or continued by a bounce ray, never both or
    neither (the white furnace test fails by several percent otherwise); as in the default
    integrator, hair rays leave a little toward the light and ignore their own fiber (its
    far-field scattering function already accounts for light that crosses it)."""
    from usdhair.embree import trace

    live = np.any(weight > 0, axis=1)
    if not live.any():
        return live
    hair = vertices.kind == 1
    origin = vertices.origin.copy()
    scale = _offset_scale(origin[hair])
    origin[hair] += wi[hair] * (vertices.radius[hair] * 1e-2 + scale)[:, None]
    tfar = np.where(live, np.maximum(dist * (1.0 - 1e-4), 0.0), 0.0).astype(np.float32)
    exclude = np.where(hair, vertices.item, -1).astype(np.int32)
    opaque = np.zeros((1, 2, 3))  # log(af) = log(1e-30) per crossing: the first one stops the ray
    # ribbons=False: the camera BVH, the very geometry bounce rays hit (shadow ribbons face
    # the ray origin, so near a fiber their silhouette differs from the tube's).
    result = trace.shadow_paths(prepared.embree, origin.astype(np.float32), wi, tfar, exclude,
                                np.zeros(1, np.int32), opaque, opaque, -20.0, ribbons=False)
    return live & ~result.blocked & (result.n_cross == 0)


def _light_args(table, index):
    """The per-light arguments of ``lights._hit_one`` kernels, in its order."""
    return (int(table.kinds[index]), table.radiance[index], table.frames[index], table.sizes[index],
            int(table.tex_index[index]), table.tex_pixels, table.tex_offsets, table.tex_cdf_rows,
            table.tex_cdf_cols, table.tex_row_offsets)


def _add_to_film(film, pixel, acc):
    for c, name in enumerate(film_mod.COMPONENTS):
        rows = np.nonzero(np.any(acc[:, c] != 0.0, axis=1))[0]
        if len(rows):
            film.add_unique(name, pixel[rows], acc[rows, c])


def render_pass(prepared, camera_model, film, sample_index, options, stats, path_options=None):
    """Trace one path per pixel (pass ``sample_index``) and add its light into ``film``.

    ``options``: a RenderOptions (``seed`` is read; ``max_bounces`` / ``rr_start`` too when
    present); ``path_options`` overrides those two."""
    from usdhair.embree import trace

    po = path_options or PathOptions.from_options(options)
    seed = int(options.seed)
    rays = camera_model.generate(sample_index, PROGRESSIVE_PATTERN_SPP, seed)
    with Timer(stats, "trace"):
        hits = trace.trace_primary(prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
    stats.camera_rays += len(rays.origins)
    hit_pixels = np.nonzero(hits.kind != 0)[0]
    film.add_coverage(hit_pixels, hits.t[hit_pixels] * rays.depth_scale[hit_pixels])
    n_lights = len(prepared.lights)
    if len(hit_pixels) == 0 or n_lights == 0 or po.max_bounces == 0:
        return
    shading = _Shading.from_prepared(prepared)
    k = len(hit_pixels)
    flat = getattr(options, "curve_shape", "round") == "flat"
    v = _vertices_from_hits(hits, hit_pixels, rays.directions, hit_pixels.astype(np.int64),
                            np.ones((k, 3)), hits.kind[hit_pixels] == 2, np.zeros(k, bool), flat)
    table = prepared.lights
    mis_lights = [li for li in range(n_lights) if po.mis and lights_mod.mis_eligible(table, li)]
    mis_set = set(mis_lights)
    for bounce in range(po.max_bounces):
        first = bounce == 0
        model = shading.vertex_model(v.kind, v.item)
        scatters = (model != V_NONE) if first else np.isin(model, (V_MESH, V_ARTIST, V_PHYSICAL))
        if not scatters.all():
            v = v.take(scatters)
            model = model[scatters]
        if len(model) == 0:
            break
        key = pass_key(seed, sample_index, bounce)
        acc = np.zeros((len(model), N_FILM, 3))
        for li in range(n_lights):
            with Timer(stats, "lights"):
                wi, dist, weight = sample_light(prepared.lights, li, v.position, key, v.pixel, DIM_LIGHT + 2 * li)
            with Timer(stats, "shadow"):
                visible = _visible(prepared, v, wi, dist, weight)
            stats.shadow_rays += int(np.count_nonzero(np.any(weight > 0, axis=1)))
            wi64 = wi.astype(np.float64)
            weight64 = weight.astype(np.float64)
            if li in mis_set:
                with Timer(stats, "lights"):
                    _nee_mis_kernel(model, v.item, v.wr, v.tangent, v.normal, v.h, v.position, wi64, weight64,
                                    *_light_args(table, li), shading.curve_set, shading.set_rows, shading.rho,
                                    shading.derived, np.int64(GLINT_SEED))
            with Timer(stats, "shade"):
                _nee_kernel(model, v.item, v.wr, v.tangent, v.normal, v.h, wi64,
                            weight64, visible, v.throughput, first, v.first_mesh,
                            v.backward, shading.single, shading.kajiya, shading.curve_set, shading.set_rows,
                            shading.rho, shading.derived, shading.tri_color, np.int64(GLINT_SEED), acc)
        _add_to_film(film, v.pixel, acc)
        last = bounce + 1 == po.max_bounces
        if last and not mis_lights:
            break

        # Continue: sample, weight, Russian roulette, trace the next vertices.
        wi = np.empty((len(model), 3))
        weight = np.empty((len(model), 3))
        backward_event = np.empty(len(model), np.bool_)
        u_rr = np.empty(len(model))
        pdf_bsdf = np.empty(len(model))
        with Timer(stats, "sample"):
            _bounce_kernel(model, v.item, v.wr, v.tangent, v.normal, v.h, key, v.pixel, shading.curve_set,
                           shading.set_rows, shading.rho, shading.derived, shading.tri_color,
                           np.int64(GLINT_SEED), wi, weight, backward_event, u_rr, pdf_bsdf)
        traced = None
        if mis_lights:
            # The bounce ray of every sample (before Russian roulette: the light it reaches
            # belongs to this vertex's direct light) picks up the MIS lights it reaches.
            live = np.nonzero(np.any(weight > 0.0, axis=1))[0]
            if len(live) == 0:
                break
            vl = v.take(live)
            own = np.where(vl.kind == 1, vl.item, -1).astype(np.int32)
            with Timer(stats, "bounce"):
                traced = trace_leaving(prepared.embree, vl.origin, wi[live], own, vl.radius, vl.tangent, vl.offset)
            _count(stats, "bounce_rays", len(live))
            hit_t = np.where(traced.kind != 0, traced.t.astype(np.float64), np.inf)
            li_weight = np.zeros((len(live), 3))
            seen = np.zeros(len(live), np.bool_)
            with Timer(stats, "lights"):
                for li in mis_lights:
                    _emission_kernel(vl.position, wi[live], pdf_bsdf[live], hit_t, *_light_args(table, li),
                                     li_weight, seen)
            if seen.any():
                acc = np.zeros((len(live), N_FILM, 3))
                with Timer(stats, "shade"):
                    _nee_kernel(model[live], vl.item, vl.wr, vl.tangent, vl.normal, vl.h, wi[live], li_weight,
                                seen, vl.throughput, first, vl.first_mesh, vl.backward, shading.single,
                                shading.kajiya, shading.curve_set, shading.set_rows, shading.rho,
                                shading.derived, shading.tri_color, np.int64(GLINT_SEED), acc)
                _add_to_film(film, vl.pixel, acc)
            if last:
                break
            slot = np.full(len(model), -1, np.int64)
            slot[live] = np.arange(len(live))
        v.throughput = v.throughput * weight
        if not first:
            v.backward = v.backward | backward_event
        if bounce + 1 >= po.rr_start:
            # Survive with q = max_rgb throughput (≤ 1); divide by q (unbiased).
            q = np.minimum(v.throughput.max(axis=1), 1.0)
            survive = u_rr < q
            v.throughput = np.where(survive[:, None], v.throughput / np.where(q > 0, q, 1.0)[:, None], 0.0)
        alive = np.nonzero(np.any(v.throughput > 0.0, axis=1))[0]
        if len(alive) == 0:
            break
        _record_max(stats, "max_throughput", v.throughput[alive].max())
        v = v.take(alive)
        if traced is not None:
            nxt = type(traced)(*(field[slot[alive]] for field in traced))
            wi = wi[alive]
        else:
            wi = wi[alive]
            own = np.where(v.kind == 1, v.item, -1).astype(np.int32)
            with Timer(stats, "bounce"):
                nxt = trace_leaving(prepared.embree, v.origin, wi, own, v.radius, v.tangent, v.offset)
            _count(stats, "bounce_rays", len(wi))
        hit = np.nonzero(nxt.kind != 0)[0]
        if len(hit) == 0:
            break
        v = _vertices_from_hits(nxt, hit, wi.astype(np.float32), v.pixel[hit], v.throughput[hit],
                                v.first_mesh[hit], v.backward[hit], flat)


# --- checkpoints -------------------------------------------------------------------------------
def save_checkpoint(path, film, **meta):
    """Write the film's sums and sample count, with ``meta`` (JSON-able: seed, options...), to .npz.

    Published like the images (rendering/publish.py): a verified temporary renamed over
    ``path``, so a failed or interrupted save never leaves a broken checkpoint behind."""
    from usdhair.rendering import publish

    arrays = {f"component_{name}": buf for name, buf in film.components.items()}
    info = {"version": CHECKPOINT_VERSION, "width": film.width, "height": film.height,
            "samples": film.samples, "meta": meta}
    publish.write_file(os.fspath(path), lambda tmp: np.savez(tmp, coverage=film.coverage, depth=film.depth,
                                                             info=np.array(json.dumps(info)), **arrays),
                       suffix=".npz", verify=publish.verify_npz)


def _save_checkpoint_or_warn(session, path, film, meta):
    """A checkpoint that cannot be written (full disk) must not cost the render: warn once
    per reason and go on; the previous checkpoint stays as it was."""
    from usdhair.rendering import publish

    try:
        save_checkpoint(path, film, **meta)
    except publish.OutputError as error:
        warning = f"{error} (the render went on; the previous checkpoint, if any, is untouched)"
        if warning not in session.warnings:
            session.warnings.append(warning)


class CheckpointError(ValueError):
    """A file ``load_checkpoint`` cannot continue from; ``reason`` says why."""

    def __init__(self, path, reason):
        self.path, self.reason = os.fspath(path), reason
        super().__init__(f"{self.path}: {reason}")


def load_checkpoint(path):
    """(film, meta) from a ``save_checkpoint`` file; the film continues where it stopped.

    A file that is not one (empty, truncated, foreign, another version) raises
    CheckpointError naming it."""
    try:
        return _read_checkpoint(path)
    except CheckpointError:
        raise
    except (OSError, EOFError, ValueError, KeyError, TypeError, zipfile.BadZipFile) as error:
        raise CheckpointError(path, f"not a usdhair checkpoint ({type(error).__name__}: "
                                    f"{' '.join(str(error).split())})") from None


def _read_checkpoint(path):
    with np.load(os.fspath(path), allow_pickle=False) as data:
        info = json.loads(str(data["info"]))
        if info.get("version") != CHECKPOINT_VERSION:
            raise CheckpointError(path, f"checkpoint version {info.get('version')} is not {CHECKPOINT_VERSION}")
        film = film_mod.Film(info["width"], info["height"])
        film.samples = int(info["samples"])
        film.coverage[:] = data["coverage"]
        film.depth[:] = data["depth"]
        for name in film.components:
            key = f"component_{name}"
            if key in data:
                film.components[name][:] = data[key]
    return film, info["meta"]


def _checkpoint_meta(options, po, width, height):
    return {"integrator": "path", "seed": int(options.seed), "resolution": [int(width), int(height)],
            "camera": options.camera, "time": options.time, "curve_shape": options.curve_shape,
            **asdict(po)}


def render(session, spp=None, path_options=None, checkpoint=None, resume=False, checkpoint_every=0):
    """Render a session's stage with the path tracer, optionally through a checkpoint.

    ``spp``: total passes wanted (default ``session.options.spp``). ``checkpoint``: .npz
    path, written every ``checkpoint_every`` passes (0: only at the end); with ``resume``
    and an existing checkpoint, its film is continued (its seed, bounces and resolution
    must match these options, else ValueError). Returns a RenderResult like
    ``RenderSession.render``."""
    from usdhair.rendering.options import Stats

    options = session.options
    po = path_options or PathOptions.from_options(options)
    spp = int(options.spp if spp is None else spp)
    stats = Stats()
    camera_model = session.begin_frame(stats)
    width, height = camera_model.width, camera_model.height
    meta = _checkpoint_meta(options, po, width, height)
    film = None
    if resume and checkpoint is not None and os.path.exists(checkpoint):
        film, saved = load_checkpoint(checkpoint)
        for name in ("integrator", "seed", "resolution", "max_bounces", "rr_start", "curve_shape", "mis"):
            # Checkpoints from before MIS existed were rendered with NEE only.
            if saved.get(name, False if name == "mis" else None) != meta[name]:
                raise ValueError(f"{checkpoint}: checkpoint {name} {saved.get(name)!r} differs from {meta[name]!r}")
    if film is None:
        film = film_mod.Film(width, height)
    prepared = session.prepared
    t0 = time.perf_counter()
    for s in range(film.samples, spp):
        render_pass(prepared, camera_model, film, s, options, stats, po)
        film.end_pass()
        if checkpoint is not None and checkpoint_every and film.samples % checkpoint_every == 0:
            _save_checkpoint_or_warn(session, checkpoint, film, meta)
        if options.progress:
            options.progress(s + 1, spp)
    stats.add("render", time.perf_counter() - t0)
    if checkpoint is not None:
        _save_checkpoint_or_warn(session, checkpoint, film, meta)
    return session.finish_frame(
        film, stats, integrator="path", bounce_rays=getattr(stats, "bounce_rays", 0),
        max_throughput=getattr(stats, "max_throughput", 0.0), max_bounces=po.max_bounces,
        rr_start=po.rr_start, mis=po.mis)
