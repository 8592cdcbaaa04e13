"""The integrator: camera samples, lights, shadow paths, shading, AOV accumulation.

One sample pass (``render_pass``) is a wavefront over every pixel:

1. camera rays for the pass (``camera.CameraModel``), traced once (``trace.trace_primary``);
2. for each light, one light sample per hit (``lights.sample_light``), and one shadow path
   from every hit toward it (``usdhair.embree.shadows``, method ``RenderOptions.shadows``, see
   docs/shadows.md): opaque meshes block, every hair crossing contributes ``āf(θk)`` to
   ``log Tf`` and ``β̄f²(θk)`` to ``σ̄f²`` (the fiber being shaded is excluded along its
   own chord; a curl of the same strand counts);
3. each hit is shaded by the model its curve asks for (``shading`` table below), on plain
   arrays; the contribution ``f · Li/pdf · cos θi`` goes to the component's film buffer.

Which model shades what, and how the shadow path enters:

- artist, multiple scattering on: ``dual.shade`` (single scattering × directFraction, plus
  Hair Volume Diffuse and Hair Volume Transmission from Tf and σ̄f²);
- artist with multiple scattering off, physical, Kajiya–Kay: the model's single
  scattering × Tf (light attenuated by the hairs it crossed, no multiple scattering);
- meshes: Lambert with their display color, × Tf (hair shadows fall on the head).

The render session (``session.RenderSession``) owns the Embree scene and the prepared
shading arrays, so a parameter edit re-shades without re-reading geometry or rebuilding.
"""

from __future__ import annotations

import math

import numpy as np

from usdhair.rendering import lights as lights_mod
from usdhair.rendering.options import Timer
from usdhair.shading import layout as L
from usdhair.shading.artist import GLINT_SEED

# Transmittance of one fiber crossing for hairs that carry no dual-scattering table
# (multiple scattering off, physical or Kajiya–Kay models). 0.5 sits in the middle of the
# āf values of typical artist settings (docs/rendering.md); it only shapes hair shadows.
DEFAULT_CROSSING_TRANSMITTANCE = 0.5


def _cos_theta(wi, tangent):
    """cos θi = |ωi × u|, the longitudinal cosine of the hair measure (MODEL.md).

    The cross product keeps grazing light: √(1 − (ωi·u)²) in float32 rounds to 0 for a
    light within 1e-4 rad of the tangent."""
    cross = np.cross(wi.astype(np.float64), tangent.astype(np.float64))
    return np.minimum(np.linalg.norm(cross, axis=1), 1.0).astype(np.float32)


class DirectIntegrator:
    """The default integrator behind the integrator protocol (``usdhair.integrators.base``)."""

    name = "dual"
    resumable = False  # the camera pattern is stratified over the total sample count

    def settings(self):
        return {}

    def checkpoint_defaults(self):
        return {}

    def render_pass(self, prepared, camera_model, film, sample_index, options, stats):
        render_pass(prepared, camera_model, film, sample_index, options, stats)

    def summary(self, stats):
        return {}


def render_pass(prepared, camera_model, film, sample_index, options, stats):
    """Trace and shade one sample for every pixel, adding into ``film``."""
    from usdhair.embree import trace
    from usdhair.embree.shadows import ShadowQuery

    rays = camera_model.generate(sample_index, options.spp, options.seed)
    with Timer(stats, "trace"):
        hits = trace.trace_primary(prepared.embree, rays.origins, rays.directions,
                                   rays.tnear, rays.tfar)
    stats.camera_rays += len(rays.origins)
    hit_pixels = np.nonzero(hits.kind != 0)[0]
    film.add_coverage(hit_pixels, hits.t[hit_pixels] * rays.depth_scale[hit_pixels])
    if len(hit_pixels) == 0 or len(prepared.lights) == 0:
        return
    hair = hits.kind[hit_pixels] == 1
    hair_px = hit_pixels[hair]
    mesh_px = hit_pixels[~hair]
    pixels = np.concatenate([hair_px, mesh_px])
    n_hair = len(hair_px)
    pos = hits.position[pixels]
    wr = -rays.directions[pixels]
    # Shading normal of meshes faces the viewer; hair uses its tangent.
    normal = hits.normal[pixels].copy()
    flip = np.einsum("ij,ij->i", normal, wr) < 0
    normal[flip] *= -1
    exclude = np.full(len(pixels), -1, np.int32)
    exclude[:n_hair] = hits.item[hair_px]
    # Shadow rays leave the surface a little: hair along the ray to the light (its own
    # fiber is excluded anyway), meshes along their normal.
    scale = np.maximum(np.abs(pos).max(axis=1), 1.0) * 1e-5
    # Where each hair hit sits on its curve (the vertex-cached shadow method interpolates).
    segment = np.full(len(pixels), -1, np.int32)
    segment[:n_hair] = hits.segment[hair_px]
    along = np.zeros(len(pixels), np.float32)
    along[:n_hair] = hits.u[hair_px]
    # Light samples are keyed by the pixel's index in the full image, so a tile of the
    # image (usdhair.pipeline.tiles) draws exactly the numbers the whole image does.
    from usdhair.hashing import pixel_uniforms
    from usdhair.integrators.sampling import pass_key

    key = pass_key(options.seed, sample_index, 0)
    image_pixels = rays.pixels[pixels] if rays.pixels is not None else pixels.astype(np.int64)
    for li in range(len(prepared.lights)):
        u = pixel_uniforms(key, image_pixels, 2 * li, 2)
        with Timer(stats, "lights"):
            wi, dist, weight = lights_mod.sample_light(prepared.lights, li, pos, u)
        origin = pos.copy()
        origin[:n_hair] += wi[:n_hair] * (hits.radius[hair_px] * 1e-2 + scale[:n_hair])[:, None]
        origin[n_hair:] += normal[n_hair:] * (scale[n_hair:] * 10.0)[:, None]
        live = np.any(weight > 0, axis=1)
        tfar = np.where(live, np.maximum(dist * (1.0 - 1e-4), 0.0), 0.0).astype(np.float32)
        with Timer(stats, "shadow"):
            shadow = prepared.shadows.trace(li, ShadowQuery(
                origin.astype(np.float32), wi, tfar, exclude, segment, along))
            blocked, log_tf, sigma2, direct = (shadow.blocked, shadow.log_tf, shadow.sigma2,
                                               shadow.direct)
        stats.shadow_rays += int(live.sum())
        visible = (~blocked) & live
        weight = weight * visible[:, None]
        with Timer(stats, "shade"):
            _shade_hair(prepared, film, hits, hair_px, wi[:n_hair], wr[:n_hair],
                        weight[:n_hair], log_tf[:n_hair], sigma2[:n_hair], direct[:n_hair],
                        options)
            if len(mesh_px):
                _shade_mesh(prepared, film, hits, mesh_px, wi[n_hair:], normal[n_hair:],
                            weight[n_hair:], log_tf[n_hair:])


def _shade_mesh(prepared, film, hits, pixels, wi, normal, weight, log_tf):
    color = prepared.triangle_color[hits.item[pixels]]
    cos = np.maximum(np.einsum("ij,ij->i", wi, normal), 0.0)[:, None]
    tf = np.exp(log_tf)
    film.add_unique("diffuse", pixels, color * (1.0 / math.pi) * weight * cos * tf)


def _shade_hair(prepared, film, hits, pixels, wi, wr, weight, log_tf, sigma2, direct_fraction,
                options):
    if len(pixels) == 0:
        return
    curve = hits.item[pixels]
    tangent = hits.tangent[pixels]
    cos_i = _cos_theta(wi, tangent)
    scaled = weight * cos_i[:, None]
    params = prepared.params
    model = params.model[curve]
    ms_on = prepared.curve_dual_set[curve] >= 0
    tf = np.exp(log_tf)
    groups = []
    sel = np.nonzero((model == L.MODEL_ARTIST) & ms_on)[0]
    if len(sel):
        from usdhair.shading import dual

        direct = direct_fraction[sel]
        comps = dual.shade(wi[sel], wr[sel], tangent[sel], curve[sel], params.single,
                           params.ms_single, params.ms, prepared.curve_dual_set,
                           prepared.dual_tables, log_tf[sel], sigma2[sel], direct, GLINT_SEED)
        groups.append((sel, comps, dual.COMPONENT_NAMES, None))
    sel = np.nonzero((model == L.MODEL_ARTIST) & ~ms_on)[0]
    if len(sel):
        from usdhair.shading import artist

        comps = artist.shade(wi[sel], wr[sel], tangent[sel], curve[sel], params.single, GLINT_SEED)
        groups.append((sel, comps, artist.COMPONENT_NAMES, tf[sel]))
    sel = np.nonzero(model == L.MODEL_PHYSICAL)[0]
    if len(sel):
        from usdhair.shading import physical

        # trace measures h along D × T (D the camera ray), physical.py along wo⊥ × T with
        # wo = −D: the same axis with the opposite sign (tests/test_render.py checks it).
        h = -hits.h[pixels][sel]
        comps = physical.shade(wi[sel], wr[sel], tangent[sel], h, curve[sel],
                               prepared.physical_derived)
        groups.append((sel, comps, physical.COMPONENT_NAMES, tf[sel]))
    sel = np.nonzero(model == L.MODEL_KAJIYA_KAY)[0]
    if len(sel):
        from usdhair.shading import kajiya

        comps = kajiya.shade(wi[sel], wr[sel], tangent[sel], curve[sel], params.kajiya, options.seed)
        groups.append((sel, comps, kajiya.COMPONENT_NAMES, tf[sel]))
    for sel, comps, names, attenuation in groups:
        w = scaled[sel]
        if attenuation is not None:
            w = w * attenuation
        px = pixels[sel]
        for c, name in enumerate(names):
            film.add_unique(name, px, comps[:, c, :] * w)
