"""The default integrator: camera samples, lights, shadow paths, shading, AOV accumulation.

One sample pass (``render_pass``) is a wavefront over every pixel:

1. camera rays for the pass (``camera.CameraModel``), traced once (``trace.trace_primary``);
2. for each light, one light sample per hit (``lights.sample_light``), and one shadow path
   from every hit toward it (``usdhair.embree.shadows``, method ``RenderOptions.shadows``, see
   docs/shadows.md): opaque meshes block, every hair crossing contributes ``āf(θk)`` to
   ``log Tf`` and ``β̄f²(θk)`` to ``σ̄f²`` (the fiber being shaded is excluded along its
   own chord; a curl of the same strand counts);
3. each hit is shaded by its curve's model (``usdhair.shading.models``: ``shade`` of the
   registry entry), on plain arrays; the contribution ``f · Li/pdf · cos θi`` goes to the
   component's film buffer.

How the shadow path enters (``ShadingModel.reads_shadow_terms``):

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
import time

import numpy as np

from usdhair.rendering import lights as lights_mod
from usdhair.rendering.options import PHOTON_MAP_METHODS, Timer
from usdhair.shading.artist import GLINT_SEED
from usdhair.shading.dual import dual_direct_only
from usdhair.shading.interface import ShadingPoints
from usdhair.shading.models import MODELS


def _cos_theta(wi, tangent):
    """cos θi = |ωi × u|, the longitudinal cosine of the hair measure (docs/model.md).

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
        hits = trace.trace_primary(prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
    stats.camera_rays += len(rays.origins)
    hit_pixels = np.nonzero(hits.kind != 0)[0]
    film.add_coverage(hit_pixels, hits.t[hit_pixels] * rays.depth_scale[hit_pixels])
    if len(hit_pixels) == 0 or len(prepared.lights) == 0:
        return
    hair = hits.kind[hit_pixels] == trace.KIND_HAIR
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
    traced = _traced_lights(prepared, options)
    # Hair points whose multiple scattering the photons bring for a traced light need only
    # whether their shadow ray crosses hair (the direct lobes' directFraction), not Tf.
    served = np.zeros(len(pixels), np.bool_)
    if traced:
        from usdhair.integrators.final_gather import GATHERED

        served[:n_hair] = np.isin(prepared.shading.curve_model[hits.item[hair_px]], GATHERED)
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
            shadow = prepared.shadows.trace(
                li,
                ShadowQuery(origin.astype(np.float32), wi, tfar, exclude, segment, along),
                visibility_only=served if li in traced else None,
            )
            blocked, log_tf, sigma2, direct = (shadow.blocked, shadow.log_tf, shadow.sigma2, shadow.direct)
        stats.shadow_rays += int(live.sum())
        lines = None
        if prepared.ms_lines is not None and n_hair:
            with Timer(stats, "ms_lines"):  # --ms transport: expected crossings both ways
                lines = prepared.ms_lines.crossings(li, origin[:n_hair], wi[:n_hair], tfar[:n_hair])
        visible = (~blocked) & live
        weight = weight * visible[:, None]
        with Timer(stats, "shade"):
            _shade_hair(
                prepared,
                film,
                hits,
                hair_px,
                wi[:n_hair],
                wr[:n_hair],
                weight[:n_hair],
                log_tf[:n_hair],
                sigma2[:n_hair],
                direct[:n_hair],
                lines,
                drop_ms=li in traced,
                photon_ms=options.ms in PHOTON_MAP_METHODS,
            )
            if len(mesh_px):
                _shade_mesh(
                    prepared,
                    film,
                    hits,
                    mesh_px,
                    wi[n_hair:],
                    normal[n_hair:],
                    weight[n_hair:],
                    log_tf[n_hair:],
                )
    if traced:
        _multiple_scattering(
            prepared, camera_model, film, sample_index, options, stats, hits, hair_px, rays, traced
        )


def _multiple_scattering(
    prepared, camera_model, film, sample_index, options, stats, hits, hair_px, rays, traced
):
    """The multiple scattering of the lights in ``traced`` by ``--ms splat`` / ``photons``
    (the camera hits ``hair_px`` of this pass; dual scattering's share was dropped)."""
    flat = options.curve_shape == "flat"
    if options.ms == "splat":
        from usdhair.integrators import light_tracing

        with Timer(stats, "ms_splat"):
            count = options.ms_photons or camera_model.width * camera_model.height
            light_tracing.render_pass(
                prepared, camera_model, film, sample_index, options.seed, count, sorted(traced), flat=flat
            )
        return
    from usdhair.integrators import final_gather
    from usdhair.integrators.sampling import pass_key

    photon_map = _photon_map(prepared, options, sorted(traced), stats, camera_model)
    models = final_gather.GATHERED
    if options.ms == "photons":
        _knot_radiance(prepared, camera_model, photon_map, hits, hair_px, film, stats)
        models = tuple(i for i in models if i != final_gather.DUAL_INDEX)
    with Timer(stats, "ms_gather"):
        final_gather.render_pass(
            prepared,
            photon_map,
            hits,
            hair_px,
            rays.directions,
            film,
            pass_key(options.seed, sample_index, 1),
            rays.pixels,
            sorted(traced),
            flat=flat,
            models=models,
        )


def _knot_radiance(prepared, camera_model, photon_map, hits, hair_px, film, stats):
    """volumeDiffuse / volumeTransmission of the dual model's camera hits from the map's
    light toward the camera per strand knot (``knot_radiance``; its knots computed under
    the one-time phase ``ms_knot_cache``), kept on ``prepared`` while the map, the shading
    table and the camera are the ones it was made for."""
    from usdhair.integrators.final_gather import DUAL_INDEX
    from usdhair.integrators.knot_radiance import KnotRadiance

    data = prepared.shading.get("dual")
    if data is None or len(hair_px) == 0:
        return
    sel = hair_px[prepared.shading.curve_model[hits.item[hair_px]] == DUAL_INDEX]
    if len(sel) == 0:
        return
    key = (photon_map, data, (camera_model.to_world.tobytes(), camera_model.orthographic))
    cached = prepared.ms_knot_radiance
    fresh = cached is None or not (
        cached[0][0] is key[0] and cached[0][1] is key[1] and cached[0][2] == key[2]
    )
    if fresh:
        start = time.perf_counter()
        knots = cached[1].knots if cached is not None else None  # the scene's knots stay with the Prepared
        prepared.ms_knot_radiance = (key, KnotRadiance(prepared.scene, photon_map, data, camera_model, knots))
        stats.add("ms_knot_cache", time.perf_counter() - start)
    radiance = prepared.ms_knot_radiance[1]
    stats.add("ms_knot_cache", radiance.require(hits.segment[sel]))
    with Timer(stats, "ms_knots"):
        vd, vt = radiance.lookup(hits.segment[sel], hits.u[sel])
        film.add_unique("volumeDiffuse", sel, vd)
        film.add_unique("volumeTransmission", sel, vt)


def _photon_map(prepared, options, lights, stats, camera_model):
    """The frame's photon map, built on first use and kept while the lights, the shading
    table and the photon count are the ones it was built for."""
    from usdhair.integrators import photon_map as pmap

    count = options.ms_photons or pmap.default_photons(camera_model.width, camera_model.height)
    # The tables themselves (compared by identity), not their id(): a freed table's id can
    # come back.
    tables = (prepared.lights, prepared.shading)
    settings = (tuple(lights), count, options.seed, pmap.GRID_CELLS)
    cached = prepared.ms_photon_map
    if cached is not None:
        (old_tables, old_settings), built = cached
        if all(a is b for a, b in zip(old_tables, tables)) and old_settings == settings:
            return built
    with Timer(stats, "ms_photon_map"):
        built = pmap.build(prepared, lights, count, options.seed, flat=options.curve_shape == "flat")
    prepared.ms_photon_map = ((tables, settings), built)
    return built


def _traced_lights(prepared, options):
    """Lights whose multiple scattering ``--ms splat`` / ``photons`` take from the photons
    (the others, local lights inside the scene's bounds, keep dual scattering)."""
    served = {"splat": ("dual",), "photons": ("dual", "physical"), "gather": ("dual", "physical")}.get(
        options.ms, ()
    )
    if all(prepared.shading.get(name) is None for name in served):
        return set()
    from usdhair.integrators import photons

    centre, radius = photons.emitter_sphere(prepared)
    return {
        li for li in range(len(prepared.lights)) if photons.supported(prepared.lights, li, centre, radius)
    }


def _shade_mesh(prepared, film, hits, pixels, wi, normal, weight, log_tf):
    color = prepared.triangle_color[hits.item[pixels]]
    cos = np.maximum(np.einsum("ij,ij->i", wi, normal), 0.0)[:, None]
    tf = np.exp(log_tf)
    film.add_unique("diffuse", pixels, color * (1.0 / math.pi) * weight * cos * tf)


def _shade_hair(
    prepared,
    film,
    hits,
    pixels,
    wi,
    wr,
    weight,
    log_tf,
    sigma2,
    direct_fraction,
    lines=None,
    drop_ms=False,
    photon_ms=False,
):
    """Each hair point shaded by its curve's model (``usdhair.shading.models``); with
    ``--ms transport`` the dual model's curves take their multiple scattering from the
    transport tables (``lines``: the expected crossings of each point's light line)."""
    if len(pixels) == 0:
        return
    curve = hits.item[pixels]
    tangent = hits.tangent[pixels]
    h = hits.h[pixels]
    cos_i = _cos_theta(wi, tangent)
    scaled = weight * cos_i[:, None]
    shading = prepared.shading
    which = shading.curve_model[curve]
    tf = np.exp(log_tf)
    for index, model in enumerate(MODELS):
        sel = np.nonzero(which == index)[0]
        if len(sel) == 0:
            continue
        points = ShadingPoints(
            wi[sel], wr[sel], tangent[sel], h[sel], curve[sel], log_tf[sel], sigma2[sel], direct_fraction[sel]
        )
        if lines is not None and model.name == "dual":
            from usdhair.shading import ms_transport

            data = shading.data[index]
            comps = ms_transport.shade(
                points.wi,
                points.wr,
                points.tangent,
                points.curve,
                data.single,
                data.ms,
                data.curve_set,
                prepared.ms_tables,
                lines[0][sel],
                lines[1][sel],
                points.direct_fraction,
                GLINT_SEED,
            )
        elif drop_ms and model.name == "dual":
            # The photons bring this light's multiple scattering: shade the direct lobes only.
            comps = model.shade(dual_direct_only(shading.data[index]), points)
        else:
            comps = model.shade(shading.data[index], points)
        w = scaled[sel]
        if drop_ms and photon_ms and model.name == "physical":
            w = w * direct_fraction[sel][:, None]  # the photons bring what crossed other hair
        elif not model.reads_shadow_terms:
            w = w * tf[sel]
        px = pixels[sel]
        for c, name in enumerate(model.components):
            if drop_ms and model.name == "dual" and name in ("volumeDiffuse", "volumeTransmission"):
                continue  # --ms traced: light tracing brings this light's multiple scattering
            film.add_unique(name, px, comps[:, c, :] * w)
