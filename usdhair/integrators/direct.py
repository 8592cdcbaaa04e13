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
- meshes: Lambert with their display color, × Tf (hair shadows fall on the head); under
  ``--ms photons`` with visibility only, the light that crossed hair coming from the
  surface photon map (``surface_photons``, ``_surface_light``).

The render session (``session.RenderSession``) owns the Embree scene and the prepared
shading arrays, so a parameter edit re-shades without re-reading geometry or rebuilding.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit

from usdhair import digest
from usdhair.rendering import lights as lights_mod
from usdhair.rendering.film import COMPONENTS
from usdhair.rendering.options import PHOTON_MAP_METHODS, Timer
from usdhair.shading import artist
from usdhair.shading.artist import GLINT_SEED
from usdhair.shading.dual import VOLUME_DIFFUSE, dual_direct_only
from usdhair.shading.interface import ShadingPoints
from usdhair.shading.models import MODELS


def _cos_theta(wi, tangent):
    """cos θi = |ωi × u|, the longitudinal cosine of the hair measure (docs/model.md).

    The cross product keeps grazing light: √(1 − (ωi·u)²) in float32 rounds to 0 for a
    light within 1e-4 rad of the tangent."""
    out = np.empty(len(wi), np.float32)
    _cos_theta_kernel(wi, tangent, out)
    return out


@njit(cache=True, fastmath=False)
def _cos_theta_kernel(wi, tangent, out):
    # In float64, as np.cross and np.linalg.norm of float64 copies computed it (numba's
    # float() of a float32 stays float32: np.float64 widens).
    for k in range(wi.shape[0]):
        ax, ay, az = np.float64(wi[k, 0]), np.float64(wi[k, 1]), np.float64(wi[k, 2])
        bx, by, bz = np.float64(tangent[k, 0]), np.float64(tangent[k, 1]), np.float64(tangent[k, 2])
        cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
        norm = math.sqrt(cx * cx + cy * cy + cz * cz)
        out[k] = norm if not norm > 1.0 else 1.0  # a NaN stays NaN, as np.minimum keeps it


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
    """Trace and shade one sample for every pixel, adding into ``film``.

    With a re-shade cache on ``prepared`` (``Prepared.reshade``,
    ``usdhair.rendering.reshade``) the pass's primary hits, light samples and shadow rows
    kept from an earlier render are read instead of traced when they still hold; the
    shading always runs. Fresh and kept data go through the same arrays, so a re-shaded
    pass equals a traced one bit for bit."""
    from usdhair.embree.shadows import ShadowQuery
    from usdhair.hashing import pixel_uniforms
    from usdhair.integrators.sampling import pass_key
    from usdhair.rendering import reshade

    cache = prepared.reshade
    pass_id = (int(sample_index), int(options.spp), int(options.seed), reshade.pixel_key(camera_model))
    record = None
    if cache is not None:
        cache.bind(prepared.embree, reshade.view_key(camera_model))
        record = cache.lookup(pass_id)
    if record is None:
        record = _trace_primary(prepared, camera_model, sample_index, options, stats)
        if cache is not None:
            cache.count("primary_traced")
            cache.store(pass_id, record)
    else:
        cache.count("primary_reused")
    film.add_coverage(record.pixels, record.depth)
    hits, n_hair, pixels = record.hits, record.n_hair, record.pixels
    if len(pixels) == 0 or len(prepared.lights) == 0:
        return
    pos = hits.position
    wr = -record.directions
    # Shading normal of meshes faces the viewer; hair uses its tangent.
    normal = hits.normal.copy()
    flip = np.einsum("ij,ij->i", normal, wr) < 0
    normal[flip] *= -1
    exclude = np.full(len(pixels), -1, np.int32)
    exclude[:n_hair] = hits.item[:n_hair]
    # Where each hair hit sits on its curve (the vertex-cached shadow method interpolates).
    segment = np.full(len(pixels), -1, np.int32)
    segment[:n_hair] = hits.segment[:n_hair]
    along = np.zeros(len(pixels), np.float32)
    along[:n_hair] = hits.u[:n_hair]
    # Light samples are keyed by the pixel's index in the full image, so a tile of the
    # image (usdhair.pipeline.tiles) draws exactly the numbers the whole image does.
    key = pass_key(options.seed, sample_index, 0)
    # A multiple-scattering preview (RenderSession ms_preview) shades every light as dual
    # scattering does, from full shadow walks, while the photon map is not built.
    # A preview from a built map (``ms_preview_from``) shades as the map's passes do.
    previews_dual = prepared.ms_preview and prepared.ms_preview_from is None
    traced = set() if previews_dual else _traced_lights(prepared, options)
    # Hair points whose multiple scattering the photons bring for a traced light need only
    # whether their shadow ray crosses hair (the direct lobes' directFraction), not Tf;
    # unless the session keeps full walks for a preview (Prepared.walk_in_full).
    served = np.zeros(len(pixels), np.bool_)
    if traced:
        from usdhair.integrators.final_gather import GATHERED

        served[:n_hair] = np.isin(prepared.shading.curve_model[hits.item[:n_hair]], GATHERED)
        # Under --ms photons the surface map brings a mesh point's light that crossed hair.
        served[n_hair:] = options.ms == "photons"
    # Under --ms photons a served row reads only whether its shadow ray crossed hair, not
    # its Tf: kept full walks serve it whatever crossing tables they were summed with.
    tf_unread = served if options.ms == "photons" else None
    if prepared.walk_in_full:
        served = np.zeros(len(pixels), np.bool_)
    # Mesh rows of a traced light under --ms photons: direct light with visibility only
    # (a walk in full tells it too), the rest from the surface map (_surface_light).
    mesh_from_map = bool(traced) and options.ms == "photons"
    for li in range(len(prepared.lights)):
        kept = record.lights.get(li)
        fingerprint = reshade.light_fingerprint(prepared.lights, li) if cache is not None else None
        if kept is not None and kept.fingerprint == fingerprint:
            wi, dist, weight = kept.wi, kept.dist, kept.weight
            cache.count("lights_reused")
        else:
            u = pixel_uniforms(key, record.image_pixels, 2 * li, 2)
            with Timer(stats, "lights"):
                wi, dist, weight = lights_mod.sample_light(prepared.lights, li, pos, u)
            if cache is not None:
                cache.count("lights_sampled")
            if kept is not None and not (np.array_equal(wi, kept.wi) and np.array_equal(dist, kept.dist)):
                kept = None  # the light aims elsewhere: its shadows are walked again
        live = (weight[:, 0] > 0) | (weight[:, 1] > 0) | (weight[:, 2] > 0)  # np.any(axis=1), cheaper

        def query(wi=wi, dist=dist, live=live):  # the rays, built only if a row is walked
            origin, tfar = _shadow_rays(pos, wi, dist, live, normal, hits.radius, n_hair)
            return ShadowQuery(origin, wi, tfar, exclude, segment, along)

        visibility_only = served if li in traced else None
        full = np.ones(len(pixels), np.bool_) if visibility_only is None else ~visibility_only
        with Timer(stats, "shadow"):
            shadow, lines, walked, crossings, replayed, tables = _shadow_paths(
                prepared,
                li,
                query,
                visibility_only,
                full,
                kept,
                n_hair,
                stats,
                cache is not None,
                tf_unread if li in traced else None,
            )
        stats.shadow_rays += int(live[walked].sum())
        # The kept volume terms hold only over the kept shadow rows (the same Tf and σ̄f²).
        kept_volume = kept.volume if kept is not None and shadow is kept.shadow else None
        visible = (~shadow.blocked) & live
        shaded_weight = weight * visible[:, None]
        with Timer(stats, "shade"):
            volume = _shade_hair(
                prepared,
                film,
                pixels[:n_hair],
                hits.item[:n_hair],
                hits.tangent[:n_hair],
                hits.h[:n_hair],
                wi[:n_hair],
                wr[:n_hair],
                shaded_weight[:n_hair],
                shadow.log_tf[:n_hair],
                shadow.sigma2[:n_hair],
                shadow.direct[:n_hair],
                lines,
                drop_ms=li in traced,
                photon_ms=options.ms in PHOTON_MAP_METHODS,
                kept_volume=kept_volume,
            )
            if len(pixels) > n_hair:
                _shade_mesh(
                    prepared,
                    film,
                    pixels[n_hair:],
                    hits.item[n_hair:],
                    wi[n_hair:],
                    normal[n_hair:],
                    shaded_weight[n_hair:],
                    shadow.log_tf[n_hair:],
                    shadow.direct[n_hair:],
                    mesh_from_map and li in traced,
                )
        if cache is not None:
            cache.count("shadow_rows_traced", len(walked))
            cache.count("shadow_rows_replayed", len(replayed))
            cache.count("shadow_rows_reused", len(pixels) - len(walked) - len(replayed))
            if volume is not None:
                cache.count("volume_reused" if volume is kept_volume else "volume_shaded")
            changed = kept is None or len(walked) or len(replayed) or kept.fingerprint != fingerprint
            if changed or (volume is not None and volume is not kept.volume):
                cache.store_light(
                    pass_id,
                    li,
                    reshade.LightRecord(
                        fingerprint,
                        wi,
                        dist,
                        weight,
                        shadow,
                        full,
                        reshade.shadow_method_key(prepared.shadows),
                        tables,
                        lines,
                        crossings,
                        volume if volume is not None else kept_volume,
                    ),
                )
    if traced:
        keep = (lambda rows: cache.store_knot_rows(pass_id, rows)) if cache is not None else None
        _multiple_scattering(prepared, camera_model, film, sample_index, options, stats, record, traced, keep)


def _trace_primary(prepared, camera_model, sample_index, options, stats):
    """The pass's camera rays traced: a ``reshade.PassRecord`` of the hit rows, hair first."""
    from usdhair.embree import trace
    from usdhair.rendering import reshade

    rays = camera_model.generate(sample_index, options.spp, options.seed)
    with Timer(stats, "trace"):
        hits = trace.trace_primary(prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
    stats.camera_rays += len(rays.origins)
    hit_pixels = np.nonzero(hits.kind != 0)[0]
    hair = hits.kind[hit_pixels] == trace.KIND_HAIR
    pixels = np.concatenate([hit_pixels[hair], hit_pixels[~hair]])
    return reshade.PassRecord(
        pixels=pixels,
        n_hair=int(hair.sum()),
        hits=trace.Hits(*(np.ascontiguousarray(field[pixels]) for field in hits)),
        directions=np.ascontiguousarray(rays.directions[pixels]),
        image_pixels=rays.pixels[pixels] if rays.pixels is not None else pixels.astype(np.int64),
        depth=hits.t[pixels] * rays.depth_scale[pixels],
    )


def _shadow_rays(pos, wi, dist, live, normal, radius, n_hair):
    """Origins and ``tfar`` of the shadow rays toward one light's samples (``live``: the
    samples with weight; the others get ``tfar`` 0).

    Shadow rays leave the surface a little: hair along the ray to the light (its own
    fiber is excluded anyway), meshes along their normal."""
    scale = np.maximum(np.abs(pos).max(axis=1), 1.0) * 1e-5
    origin = pos.copy()
    origin[:n_hair] += wi[:n_hair] * (radius[:n_hair] * 1e-2 + scale[:n_hair])[:, None]
    origin[n_hair:] += normal[n_hair:] * (scale[n_hair:] * 10.0)[:, None]
    tfar = np.where(live, np.maximum(dist * (1.0 - 1e-4), 0.0), 0.0).astype(np.float32)
    return origin.astype(np.float32), tfar


def _crossing_tables(prepared):
    return (prepared.curve_shadow_set, prepared.af_table, prepared.beta2_table)


def _shadow_paths(prepared, li, rays, visibility_only, full, kept, n_hair, stats, record, tf_unread=None):
    """``(ShadowResult, lines, rows walked, crossings, rows replayed, tables)`` for light
    ``li``: the rows of ``kept`` (a ``reshade.LightRecord`` or None) that still hold, the
    others walked now or, when only the crossing tables changed, summed again from the
    crossings the kept walk recorded (``ExactShadows.replay``: the same result bit for bit,
    no walk); ``tables``: the crossing tables the rows were summed with. ``tf_unread``:
    rows whose Tf and σ̄f² this pass does not read; when they are the only rows a table
    change would sum again, the kept rows serve as they are (their own tables kept).

    A kept row holds when it was asked in the same mode (``full``: not ``visibility_only``)
    by the same shadow method, and, walked in full, read the same crossing tables.
    ``record``: keep the crossings of the full walks (``crossings``, a
    ``trace.CrossingRecord`` over the rows, or None) for a later replay. ``rays()``
    builds the rows' ``ShadowQuery``, called only when some row must be walked."""
    from usdhair.embree import trace as trace_mod
    from usdhair.embree.shadows import ShadowResult, empty_result, put_rows
    from usdhair.rendering import reshade

    n = len(full)
    query = None
    tables = _crossing_tables(prepared)
    method = reshade.shadow_method_key(prepared.shadows)
    same = kept is not None and kept.method == method
    same_tables = same and reshade.same_tables(kept.tables, tables)
    recording = record and hasattr(prepared.shadows, "replay")
    crossings = kept.crossings if same and recording else None
    if not same:
        redo = np.arange(n)
        shadow = empty_result(n)
    else:
        redo = np.nonzero((kept.full != full) | (full & (not same_tables)))[0]
        if len(redo) and tf_unread is not None and np.array_equal(kept.full, full) and tf_unread[redo].all():
            # A table edit (a linked look) under --ms photons: no row reads the new Tf.
            return (
                kept.shadow,
                kept.lines,
                redo[:0],
                kept.crossings if recording else None,
                redo[:0],
                kept.tables,
            )
        if len(redo) == 0:
            shadow = kept.shadow
        elif len(redo) == n:
            shadow = empty_result(n)  # every row is summed or walked again: nothing to copy
        else:
            shadow = ShadowResult(*(np.array(a) for a in kept.shadow))
    replayed = np.zeros(0, np.int64)
    if len(redo) and crossings is not None:
        # Rows walked in full before and now, whose tables changed: sum their crossings again.
        candidates = redo[full[redo] & kept.full[redo] & (crossings.state[redo] != trace_mod.RECORD_MISSING)]
        if len(candidates):
            part, ok = prepared.shadows.replay(trace_mod.record_rows(crossings, candidates))
            if ok.all():
                replayed = candidates
                if len(candidates) == n:
                    shadow = part  # every row replayed (rows in order): the result itself
                else:
                    put_rows(part, replayed, shadow)
                redo = np.zeros(0, np.int64) if len(candidates) == len(redo) else np.setdiff1d(redo, replayed)
            else:
                replayed = candidates[ok]
                put_rows(ShadowResult(*(a[ok] for a in part)), replayed, shadow)
                redo = np.setdiff1d(redo, replayed, assume_unique=True)
    walked = redo
    if len(walked):
        query = rays()
        fresh, fresh_crossings = _walk_rows(prepared, li, query, visibility_only, walked, recording)
        put_rows(fresh, walked, shadow)
        if recording:
            crossings = trace_mod.merge_records(crossings, n, walked, fresh_crossings)
    lines = None
    if prepared.ms_lines is not None and n_hair:
        if same_tables and kept.lines is not None:
            lines = kept.lines
        else:
            with Timer(stats, "ms_lines"):  # --ms transport: expected crossings both ways
                query = query if query is not None else rays()
                lines = prepared.ms_lines.crossings(
                    li, query.origins[:n_hair], query.directions[:n_hair], query.tfar[:n_hair]
                )
    return shadow, lines, walked, crossings, replayed, tables


def _walk_rows(prepared, li, query, visibility_only, rows, recording):
    """(ShadowResult, CrossingRecord or None) of the shadow walks of ``rows`` of ``query``
    (visibility-only where asked; with ``recording``, the full walks' crossings kept)."""
    from usdhair.embree.shadows import ShadowQuery

    sub = ShadowQuery(*(np.ascontiguousarray(a[rows]) for a in query))
    only = None if visibility_only is None else visibility_only[rows]
    if recording:
        return prepared.shadows.trace_recorded(li, sub, visibility_only=only)
    return prepared.shadows.trace(li, sub, visibility_only=only), None


class _RowFilm:
    """The film seen through a pass's rows: row ``r`` adds to film pixel ``pixels[r]``."""

    def __init__(self, film, pixels):
        self.film = film
        self.pixels = pixels

    def add_unique(self, name, rows, values):
        self.film.add_unique(name, self.pixels[rows], values)

    def add(self, name, rows, values):
        self.film.add(name, self.pixels[rows], values)


def _multiple_scattering(
    prepared, camera_model, film, sample_index, options, stats, record, traced, keep=None
):
    """The multiple scattering of the lights in ``traced`` by ``--ms splat`` / ``photons``
    (the hair rows of the pass ``record``; dual scattering's share was dropped), and under
    ``photons`` the surface map's light on its mesh rows (``keep``: see ``_knot_radiance``)."""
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

    source = prepared.ms_preview_from if prepared.ms_preview else None
    if source is not None:  # a preview: a map and knot reads built already, nothing built
        (_, photon_map, surface), knots = source[1], source[2][1]
    else:
        photon_map = _photon_map(prepared, options, sorted(traced), stats, camera_model)
        surface, knots = prepared.ms_photon_map[2], None
    models = final_gather.GATHERED
    hits, hair_px = record.hits, np.arange(record.n_hair)
    film = _RowFilm(film, record.pixels)  # the gathers index the pass's rows
    if options.ms == "photons":
        _knot_radiance(prepared, camera_model, photon_map, record, film, stats, knots, keep)
        with Timer(stats, "ms_surface"):
            _surface_light(prepared, record, film, surface)
        models = tuple(i for i in models if i != final_gather.DUAL_INDEX)
    with Timer(stats, "ms_gather"):
        final_gather.render_pass(
            prepared,
            photon_map,
            hits,
            hair_px,
            record.directions,
            film,
            pass_key(options.seed, sample_index, 1),
            record.image_pixels,
            sorted(traced),
            flat=flat,
            models=models,
        )


def knot_look(data) -> bytes:
    """A digest of what a knot read takes of the look besides the map: the sets' rows,
    their ρ, each curve's set and ``knot_radiance.read_inputs`` (not the single set, the
    densities or the Hair Volume colours and scales, which it does not read). The last
    one is kept: a pass asks for it several times (its arrays are not changed in place)."""
    from usdhair.integrators.knot_radiance import read_inputs

    arrays = (data.set_rows, data.rho, data.curve_set, data.ms)
    last = _KNOT_LOOK[0]
    if last is not None and all(a is b for a, b in zip(last[0], arrays)):
        return last[1]
    look = digest.of_arrays(data.set_rows, data.rho, data.curve_set, *read_inputs(data.ms))
    _KNOT_LOOK[0] = (arrays, look)  # holds the arrays: their ids cannot be reused meanwhile
    return look


_KNOT_LOOK = [None]  # ((the arrays knot_look read), its digest) of the last call


def knot_key(data, camera_model) -> tuple:
    """What the knot radiance of the dual model's curves reads besides the map: the look
    (``knot_look``) and the camera."""
    return knot_look(data), knot_view(camera_model)


def knot_view(camera_model) -> tuple:
    """The camera part of ``knot_key``: the knots are read toward its eye (or view)."""
    return camera_model.to_world.tobytes(), bool(camera_model.orthographic)


def photons_ready(prepared, camera_model, ms: str) -> bool:
    """Whether a pass under ``--ms photons`` / ``gather`` would find its one-time work
    done: the photon map and, for ``photons``, the knot radiance of this look and camera."""
    if prepared.ms_photon_map is None:
        return False
    data = prepared.shading.get("dual")
    if ms != "photons" or data is None:
        return True
    cached = prepared.ms_knot_radiance
    return (
        cached is not None
        and cached[0][0] is prepared.ms_photon_map[1]
        and cached[0][1:] == knot_key(data, camera_model)
    )


def _knot_radiance(prepared, camera_model, photon_map, record, film, stats, radiance=None, keep=None):
    """volumeDiffuse / volumeTransmission of the dual model's camera hits of the pass
    ``record`` from the map's light toward the camera per strand knot (``knot_radiance``;
    its knots computed under the one-time phase ``ms_knot_cache``), kept on ``prepared``
    while the map, the shading table and the camera are the ones it was made for;
    ``radiance``: a preview's reads. The rows' knots found are handed to ``keep`` (the
    re-shade cache), and a re-shaded pass reads them from ``record.knot_rows``."""
    from usdhair.integrators.final_gather import DUAL_INDEX
    from usdhair.integrators.knot_radiance import KnotRadiance, volume_tints

    data = prepared.shading.get("dual")
    hits = record.hits
    if data is None or record.n_hair == 0:
        return
    if radiance is None:
        key = (photon_map, *knot_key(data, camera_model))
        cached = prepared.ms_knot_radiance
        if cached is None or not (cached[0][0] is key[0] and cached[0][1:] == key[1:]):
            start = time.perf_counter()
            # The scene's knots stay with the Prepared.
            knots = cached[1].knots if cached is not None else None
            radiance = KnotRadiance(prepared.scene, photon_map, data, camera_model, knots)
            prepared.ms_knot_radiance = (key, radiance)
            stats.add("ms_knot_cache", time.perf_counter() - start)
        radiance = prepared.ms_knot_radiance[1]
    models = prepared.shading.curve_model
    kept = record.knot_rows
    if kept is not None and kept[0] is radiance and np.array_equal(kept[1], models):
        sel, rows = kept[2], kept[3:]
    else:
        sel = np.nonzero(models[hits.item[: record.n_hair]] == DUAL_INDEX)[0]
        if len(sel) == 0:
            return
        segment = hits.segment[sel]
        spent = radiance.require(segment)
        if spent:  # no phase when every knot was read before
            stats.add("ms_knot_cache", spent)
        rows = radiance.found_rows(segment)
        if keep is not None:
            keep((radiance, models, sel, *rows))
    with Timer(stats, "ms_knots"):
        tints = volume_tints(data.ms, hits.item[sel])  # the current look's, not the read's
        vd, vt = radiance.lookup(None, hits.u[sel], prepared.lights.radiance, tints, rows=rows)
        film.add_unique("volumeDiffuse", sel, vd)
        film.add_unique("volumeTransmission", sel, vt)


def _surface_light(prepared, record, film, surface):
    """The light the surface photon map brings to the pass's mesh hits (what crossed hair
    or bounced off a mesh before; their direct light is visibility-only): Lambert ρ E / π
    into ``diffuse`` (``surface_photons``)."""
    from usdhair.integrators import surface_photons

    n_hair = record.n_hair
    rows = np.arange(n_hair, len(record.pixels))
    if surface is None or surface.records == 0 or len(rows) == 0:
        return
    hits = record.hits
    normal = hits.normal[n_hair:].astype(np.float64)
    normal /= np.maximum(np.linalg.norm(normal, axis=1), 1e-30)[:, None]
    wr = -record.directions[n_hair:].astype(np.float64)
    normal *= np.where(np.einsum("ij,ij->i", normal, wr) < 0.0, -1.0, 1.0)[:, None]
    e = surface_photons.irradiance(surface, hits.position[n_hair:], normal, prepared.lights.radiance)
    color = prepared.triangle_color[hits.item[n_hair:]]
    film.add_unique("diffuse", rows, (color * e * (1.0 / math.pi)).astype(np.float32))


def _surface_map(prepared, records, maps):
    """The ``surface_photons.SurfaceMap`` of the mesh records ``records`` of one build,
    its radius from their count, the meshes' area and the hair maps' voxel size."""
    from usdhair.integrators import surface_photons

    if not records:
        return None
    position, normal, flux, light = (np.concatenate([r[i] for r in records]) for i in range(4))
    voxel = min((m.base_cell or 1.0 / float(np.linalg.norm(m.grid[0])) for m in maps), default=0.0)
    if not voxel > 0.0:
        from usdhair.integrators import photons

        voxel = photons.emitter_sphere(prepared)[1] / 24.0
    radius = surface_photons.choose_radius(len(position), surface_photons.mesh_area(prepared.scene), voxel)
    return surface_photons.build(position, normal, flux, radius, light)


def _photon_map(prepared, options, lights, stats, camera_model):
    """The frame's photon map, built on first use and kept while the lights, the shading
    table and the photon count are the ones it was built for."""
    from usdhair.integrators import photon_map as pmap

    count = options.ms_photons or pmap.default_photons(camera_model.width, camera_model.height)
    # What the walk read (a digest: the map may have come over from an earlier Prepared).
    inputs = prepared.ms_inputs
    seed = options.seed if options.ms_map_seed is None else int(options.ms_map_seed)
    settings = (tuple(lights), count, seed, pmap.GRID_CELLS)
    cached = prepared.ms_photon_map
    if cached is not None:
        (old_inputs, old_settings), built = cached[0], cached[1]
        if old_inputs == inputs and old_settings == settings:
            return built
    records = []
    with Timer(stats, "ms_photon_map"):
        built = pmap.build(
            prepared,
            lights,
            count,
            seed,
            flat=options.curve_shape == "flat",
            surface=records,
            refine=options.ms == "photons",  # the knots read the map: records per knot bounded
        )
        surface = _surface_map(prepared, records, built)
    # The third entry: the surface map of the same photons' mesh arrivals (_surface_light).
    prepared.ms_photon_map = ((inputs, settings), built, surface)
    return built


def _traced_lights(prepared, options):
    """Lights whose multiple scattering ``--ms splat`` / ``photons`` take from the photons
    (the others, local lights inside the scene's bounds, keep dual scattering)."""
    served = {"splat": ("dual",), "photons": ("dual", "physical"), "gather": ("dual", "physical")}.get(
        options.ms, ()
    )
    needs = [
        name
        for name in served
        if prepared.shading.get(name) is not None
        and (name != "dual" or prepared.shading.get(name).volume_light)
    ]
    if not needs:
        return set()  # no curve whose multiple scattering shows: no photons
    from usdhair.integrators import photons

    centre, radius = photons.emitter_sphere(prepared)
    # A black light sends no photons: the maps hold flux per unit radiance, and its walk
    # would be multiplied by zero (lighting it again changes this set: a new map).
    return {
        li
        for li in range(len(prepared.lights))
        if photons.supported(prepared.lights, li, centre, radius)
        and float(np.max(prepared.lights.radiance[li])) > 0.0
    }


def _shade_mesh(
    prepared, film, pixels, triangle, wi, normal, weight, log_tf, direct_fraction, from_map=False
):
    """Lambert under the hair's Tf; with ``from_map`` (the surface photon map brings the
    light that crossed hair) under ``direct_fraction`` instead (1: no hair on the shadow
    ray, 0: some), as the path tracer's next-event estimation sees it."""
    color = prepared.triangle_color[triangle]
    cos = np.maximum(np.einsum("ij,ij->i", wi, normal), 0.0)[:, None]
    tf = direct_fraction[:, None] if from_map else np.exp(log_tf)
    film.add_unique("diffuse", pixels, color * (1.0 / math.pi) * weight * cos * tf)


def _shade_hair(
    prepared,
    film,
    pixels,
    curve,
    tangent,
    h,
    wi,
    wr,
    weight,
    log_tf,
    sigma2,
    direct_fraction,
    lines=None,
    drop_ms=False,
    photon_ms=False,
    kept_volume=None,
):
    """Each hair point shaded by its curve's model (``usdhair.shading.models``); with
    ``--ms transport`` the dual model's curves take their multiple scattering from the
    transport tables (``lines``: the expected crossings of each point's light line).

    Returns the dual model's volume terms as ``LightRecord.volume`` keeps them, or None.
    ``kept_volume``: such a pair of an earlier pass over the same rows and shadow path;
    when its key is the model's, only the direct lobes are shaded (the same values)."""
    volume = None
    if len(pixels) == 0:
        return volume
    cos_i = _cos_theta(wi, tangent)
    scaled = weight * cos_i[:, None]
    shading = prepared.shading
    which = shading.curve_model[curve]
    tf = None  # exp(log_tf), for models that do not read the shadow terms themselves
    for index, model in enumerate(MODELS):
        sel = np.nonzero(which == index)[0]
        if len(sel) == 0:
            continue
        if len(sel) == len(which):
            sel = slice(None)  # every point: views, not copies (the same values)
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
            # The photons bring this light's multiple scattering: the four direct lobes of
            # the artist model, times directFraction (0 or 1 here: visibility) in the weight.
            # Rows in shadow add exactly nothing (finite lobes times 0) and are skipped:
            # most of a dense groom's rows.
            data = shading.data[index]
            columns = [COMPONENTS.index(name) for name in artist.COMPONENT_NAMES]
            w = scaled[sel] * direct_fraction[sel][:, None]
            artist.shade_add(
                film.buffer,
                pixels[sel],
                columns,
                points.wi,
                points.wr,
                points.tangent,
                points.curve,
                data.single,
                GLINT_SEED,
                w,
            )
            continue
        elif model.name == "dual":
            data = shading.data[index]
            rows = len(points.curve)
            if kept_volume is not None and kept_volume[0] == data.volume_key and len(kept_volume[1]) == rows:
                comps = model.shade(dual_direct_only(data), points)
                comps[:, VOLUME_DIFFUSE:] = kept_volume[1]
                volume = kept_volume
            else:
                comps = model.shade(data, points)
                volume = (data.volume_key, np.ascontiguousarray(comps[:, VOLUME_DIFFUSE:]))
        else:
            comps = model.shade(shading.data[index], points)
        w = scaled[sel]
        if drop_ms and photon_ms and model.name == "physical":
            w = w * direct_fraction[sel][:, None]  # the photons bring what crossed other hair
        elif not model.reads_shadow_terms:
            tf = np.exp(log_tf) if tf is None else tf
            w = w * tf[sel]
        columns = [COMPONENTS.index(name) for name in model.components]
        film.add_components(pixels[sel], columns, comps, w)
    return volume
