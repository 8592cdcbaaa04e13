"""Ad hoc ("production") baseline: Kajiya–Kay diffuse + specular with artist controls.

Kajiya & Kay, "Rendering fur with three dimensional textures", SIGGRAPH 1989, sec. 3:
the reflected radiance of a thin cylinder lit by a light of radiance L is

- diffuse  ``Kd · sin(u, ωi) · L``  (Lambert integrated over the half cylinder the
  light sees; ``sin(u, ωi) = cos θi`` in the fiber frame of ``frame.py``),
- specular ``Ks · cos^p(ψ) · L``, ψ the angle between ``ωr`` and the cone of mirror
  directions of ``ωi`` about the tangent (the cone θ = −θi), so ψ = θi + θr = 2θh.

Convention shared with the other models: ``shade`` returns what the integrator
multiplies by ``L · cos θi``. Hence the diffuse term returned is the constant
``Kd = CD · ID`` (the integrator's cos θi *is* Kajiya–Kay's sin(u, ωi)), and the
specular term returned is ``Ks · cos^p(ψ)``, so the rendered specular carries the same
``cos θi`` light foreshortening as every other model here (the 1989 paper leaves it
out; most production variants keep it so highlights fade at grazing light).

Artist controls (``layout.KK_*``):

- the highlight offset α shifts the cone along the tangent: ψ = 2(θh − α), so the peak
  sits at θh = α, the same convention as the artist model's angular offset;
- the roughness β (radians) is the highlight's longitudinal width in θh, as in the
  artist model. The cosine exponent is ``p = 1/(4β²)``: since ``ln cos ψ ≈ −ψ²/2``,
  ``cos^p(2(θh − α)) ≈ exp(−(θh − α)²/(2β²))`` to second order. β is floored at
  ``ROUGHNESS_FLOOR`` (0.5° → p ≈ 3283). The lobe is cut at |ψ| ≥ π/2 (cos ≤ 0) so a
  large offset never wraps round to a second highlight.

No energy normalization: Kd and Ks are used as given. With the fiber measure of
docs/model.md (``ρ = ∫ f cos θr dωr``, ``dω = cos θ dθ dφ``) the diffuse term alone
reflects ρ = π²·Kd, so Kd = 1/π² ≈ 0.10 is the energy-conserving white. Not reciprocal
in general (the diffuse term is, the shifted specular is only for α = 0).
"""

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles
from usdhair.shading.interface import PathKernels, ShadingModel
from usdhair.shading.lobes import floored_width

COMPONENT_NAMES = ("diffuse", "specular")
DIFFUSE = 0
SPECULAR = 1
N_COMPONENTS = 2

QUARTER_PI = 0.25 * math.pi


@njit(cache=True, fastmath=False)
def specular_exponent(roughness):
    """Cosine exponent p = 1/(4β²) for a longitudinal width β (radians, floored)."""
    b = floored_width(roughness)
    return 1.0 / (4.0 * b * b)


@njit(cache=True, fastmath=False)
def specular_shape(theta_i, theta_r, p):
    """``cos^p(2(θh − α))``, cut to 0 where |θh − α| ≥ π/4; in [0, 1]."""
    x = 0.5 * (theta_i + theta_r) - float(p[L.KK_SPECULAR_OFFSET])
    if not (abs(x) < QUARTER_PI):
        return 0.0
    return math.pow(max(math.cos(2.0 * x), 0.0), specular_exponent(p[L.KK_SPECULAR_ROUGHNESS]))


@njit(cache=True, fastmath=False)
def eval_components(theta_i, theta_r, p, out):
    """out[0, c] = diffuse, out[1, c] = specular (``out`` float array (2, 3)).

    ``p``: one row of the ``kajiya`` array (length KK_SIZE). Negative colors/scales
    (forbidden by the schema limits) act as 0."""
    d_scale = max(float(p[L.KK_DIFFUSE_SCALE]), 0.0)
    s_scale = max(float(p[L.KK_SPECULAR_SCALE]), 0.0) * specular_shape(theta_i, theta_r, p)
    for c in range(3):
        out[DIFFUSE, c] = max(float(p[L.KK_DIFFUSE_COLOR + c]), 0.0) * d_scale
        out[SPECULAR, c] = max(float(p[L.KK_SPECULAR_COLOR + c]), 0.0) * s_scale


@njit(cache=True, fastmath=False, parallel=True)
def shade_kernel(wi, wr, tangent, curve, kajiya, seed):
    """Unchecked batch kernel behind ``shade`` (``seed`` unused: nothing is random)."""
    k_count = wi.shape[0]
    out = np.empty((k_count, N_COMPONENTS, 3), dtype=np.float32)
    for k in prange(k_count):
        theta_i, theta_r, _phi = fiber_angles(wi[k], wr[k], tangent[k])
        eval_components(theta_i, theta_r, kajiya[curve[k]], out[k])
    return out


def shade(wi, wr, tangent, curve, kajiya, seed):
    """Kajiya–Kay terms for K points: float32 (K, 2, 3), axis 1 = ``COMPONENT_NAMES``.

    Same arguments as ``artist.shade`` with ``kajiya`` (n, KK_SIZE) in place of
    ``single``; ``seed`` is accepted for a uniform signature and ignored."""
    wi = np.ascontiguousarray(wi, dtype=np.float32)
    wr = np.ascontiguousarray(wr, dtype=np.float32)
    tangent = np.ascontiguousarray(tangent, dtype=np.float32)
    curve = np.ascontiguousarray(curve, dtype=np.int32)
    kajiya = np.ascontiguousarray(kajiya, dtype=np.float32)
    k_count = wi.shape[0]
    if wi.shape != (k_count, 3) or wr.shape != (k_count, 3) or tangent.shape != (k_count, 3):
        raise ValueError("wi, wr and tangent must all have shape (K, 3)")
    if curve.shape != (k_count,):
        raise ValueError("curve must have shape (K,)")
    if kajiya.ndim != 2 or kajiya.shape[1] != L.KK_SIZE:
        raise ValueError(f"kajiya must have shape (n, {L.KK_SIZE})")
    if k_count and (curve.min() < 0 or curve.max() >= kajiya.shape[0]):
        raise IndexError("curve index out of range of the Kajiya-Kay array")
    return shade_kernel(wi, wr, tangent, curve, kajiya, np.int64(seed))


@njit(cache=True, fastmath=False, parallel=True)
def path_lobes_kernel(kajiya, curve, wi, wr, tangent):
    """Float64 terms (K, 2, 3) for the path tracer's camera vertex."""
    out = np.empty((wi.shape[0], N_COMPONENTS, 3))
    for k in prange(wi.shape[0]):
        theta_i, theta_r, _phi = fiber_angles(wi[k], wr[k], tangent[k])
        eval_components(theta_i, theta_r, kajiya[curve[k]], out[k])
    return out


# --- the model (usdhair.shading.interface): paths end at a Kajiya–Kay hair ---------------------
class KajiyaData(NamedTuple):
    kajiya: np.ndarray  # (n, KK_SIZE) float32 per curve


def _claims(params):
    return params.model == L.MODEL_KAJIYA_KAY


def _prepare(params, curves, context):
    return KajiyaData(np.ascontiguousarray(params.kajiya, np.float32))


def _shade(data, points):
    return shade(points.wi, points.wr, points.tangent, points.curve, data.kajiya, 0)


def _path_lobes(data, curve, wi, wr, tangent, h):
    return path_lobes_kernel(data.kajiya, curve, wi, wr, tangent)


MODEL = ShadingModel(
    name="kajiya",
    claims=_claims,
    prepare=_prepare,
    components=COMPONENT_NAMES,
    shade=_shade,
    path=PathKernels(COMPONENT_NAMES, _path_lobes),
)
