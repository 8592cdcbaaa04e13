"""Multiple scattering by a final gather over the photon map (``--ms photons``, the default).

For each camera hit x on a curve with multiple scattering (the dual model's curves), one
direction ωi is drawn from the curve's normalized multiple-scattering set, exactly as the
path tracer's first continuation (``shading.artist.artist_sample``), and traced to the
next hit y (``path.trace_leaving``). The light y sends back toward x is

- its direct light: one sample per light, exact visibility, y's own fiber function (a
  mesh: Lambert), filed as volumeDiffuse when y scatters it backward (|φ| < π/2, always
  for a mesh), else volumeTransmission, as the path tracer files its second vertex;
- every higher order from the photon map (``photon_map.lookup``, evaluated with y's own
  fiber function and tangent): volumeDiffuse when the photon had scattered backward or
  off a mesh, or y turns it back.

That is the path tracer's estimate with every vertex past y replaced by the map, so the
estimate keeps the real geometry, the head and every order, and the map's voxel blur is
seen only through one bounce. The camera vertex's weight is f′s_norm cos θi / pdf, times
its curve's Hair Volume Diffuse / Transmission color and scale; for volumeDiffuse the
angular offset sB and roughness wB remap x's longitudinal half angle to (θh − sB)/wB
(divided by wB, the same energy), which moves and widens only the backscatter.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from usdhair.embree import trace
from usdhair.integrators import photon_map as pmap
from usdhair.integrators import photons
from usdhair.integrators.path import trace_leaving, vertices_from_hits
from usdhair.integrators.sampling import uniforms
from usdhair.rendering import lights as lights_mod
from usdhair.shading import layout as L
from usdhair.shading.artist import GLINT_SEED, artist_norm_eval, glint_shift
from usdhair.shading.frame import fiber_angles, longitudinal_cos
from usdhair.shading.lobes import PI
from usdhair.shading.models import MODELS

HALF_PI = 0.5 * math.pi
DUAL_INDEX = next(i for i, m in enumerate(MODELS) if m.name == "dual")
# Hash dimensions (the pass's gather key): x's sample (4), map jitter (4), then 2 per light.
DIM_SAMPLE = 0
DIM_LOOKUP = 4
DIM_LIGHT = 8
DIM_CAMERA_LOOKUP = 4  # (shares the map jitter numbers: x and y are different points)
# volumeTransmission from the map at the camera vertex itself (True) or through the gather.
VT_AT_CAMERA = True
VD_AT_CAMERA = False


@njit(cache=True, fastmath=False, parallel=True)
def _camera_weights(set_rows, rho, curve_set, ms, curve, wi, wr, tangent, pdf, out_d, out_t):
    """Camera vertex: f cos θi / pdf for volumeDiffuse (with the sB / wB remap) and for
    volumeTransmission, each times its color and scale."""
    for k in prange(wi.shape[0]):
        for c in range(3):
            out_d[k, c] = 0.0
            out_t[k, c] = 0.0
        s = curve_set[curve[k]]
        if s < 0 or not (pdf[k] > 0.0 and pdf[k] < math.inf):
            continue
        p = set_rows[s]
        q = ms[curve[k]]
        shift = glint_shift(curve[k], GLINT_SEED, p[L.G_VARIATION])
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        cos_i = longitudinal_cos(wi[k], tangent[k])
        f = np.empty(3)
        if not artist_norm_eval(theta_i, theta_r, phi, p, shift, rho, s, f):
            continue
        scale = max(float(q[L.VT_SCALE]), 0.0) * cos_i / pdf[k]
        for c in range(3):
            out_t[k, c] = f[c] * scale * max(float(q[L.VT_COLOR + c]), 0.0)
        offset = float(q[L.VD_OFFSET])
        width = float(q[L.VD_ROUGHNESS])
        jacobian = 1.0
        if offset != 0.0 or width != 1.0:
            if not width > 0.0:
                continue
            theta_r = 2.0 * (0.5 * (theta_i + theta_r) - offset) / width - theta_i
            jacobian = 1.0 / width
            if abs(theta_r) >= HALF_PI or not artist_norm_eval(theta_i, theta_r, phi, p, shift, rho, s, f):
                continue
        scale = max(float(q[L.VD_SCALE]), 0.0) * jacobian * cos_i / pdf[k]
        for c in range(3):
            out_d[k, c] = f[c] * scale * max(float(q[L.VD_COLOR + c]), 0.0)


@njit(cache=True, fastmath=False, parallel=True)
def _split_kernel(value, wi, wr, tangent, backward, out_d, out_t, rows):
    """Add ``value`` (K, 3) at ``rows`` to the diffuse part when ``backward`` or y turns the
    light back (|φ(wi, wr)| < π/2), else to the transmitted part."""
    for j in prange(rows.shape[0]):
        k = rows[j]
        _, _, phi = fiber_angles(wi[j], wr[k], tangent[k])
        if backward[j] or abs(phi) < HALF_PI:
            for c in range(3):
                out_d[k, c] += value[j, c]
        else:
            for c in range(3):
                out_t[k, c] += value[j, c]


def _scatter_at(prepared, vy, model, rows, wi):
    """f(wi → vy.wr) cos θi of y's model at ``rows`` (hair with a scatter function)."""
    out = np.zeros((len(rows), 3))
    for index, m in enumerate(MODELS):
        if m.path.scatter is None:
            continue
        sel = np.nonzero(model[rows] == index)[0]
        if len(sel) == 0:
            continue
        r = rows[sel]
        f = m.path.scatter(
            prepared.shading.data[index], vy.item[r], wi[sel], vy.wr[r], vy.tangent[r], vy.h[r]
        )
        cos = np.linalg.norm(np.cross(wi[sel], vy.tangent[r]), axis=1)
        out[sel] = f * np.minimum(cos, 1.0)[:, None]
    return out


def render_pass(prepared, photon_map, hits, hair_px, directions, film, key, image_pixels, lights, flat=False):
    """Add the multiple scattering of the camera hits ``hair_px`` (film pixels; ``hits``
    and ``directions`` indexed by them) to ``film``'s volumeDiffuse / volumeTransmission."""
    data = prepared.shading.data[DUAL_INDEX]
    if data is None or len(hair_px) == 0:
        return
    shading = prepared.shading
    sel = hair_px[shading.curve_model[hits.item[hair_px]] == DUAL_INDEX]
    if len(sel) == 0:
        return
    n = len(sel)
    v = vertices_from_hits(
        hits,
        sel,
        directions,
        sel.astype(np.int64),
        np.ones((n, 3)),
        np.zeros(n, bool),
        np.zeros(n, bool),
        flat,
    )
    pixels = image_pixels[sel] if image_pixels is not None else sel.astype(np.int64)
    u = uniforms(key, pixels, 0, DIM_LIGHT + 2 * len(prepared.lights))
    dual_model = MODELS[DUAL_INDEX]
    wi, _, pdf, _ = dual_model.path.sample(data, v.item, v.wr, v.tangent, v.h, u[:, DIM_SAMPLE:DIM_LOOKUP])
    weight_d = np.zeros((n, 3))
    weight_t = np.zeros((n, 3))
    ms = np.ascontiguousarray(data.ms, np.float64)
    _camera_weights(
        data.set_rows, data.rho, data.curve_set, ms, v.item, wi, v.wr, v.tangent, pdf, weight_d, weight_t
    )
    if VT_AT_CAMERA or VD_AT_CAMERA:
        if photon_map is not None:
            _at_camera(prepared, photon_map, v, u[:, DIM_CAMERA_LOOKUP:DIM_LIGHT], ms, film, VD_AT_CAMERA, VT_AT_CAMERA)
        if VT_AT_CAMERA:
            weight_t[:] = 0.0
        if VD_AT_CAMERA:
            weight_d[:] = 0.0
    live = np.nonzero(np.any((weight_d + weight_t) > 0.0, axis=1))[0]
    if len(live) == 0:
        return
    vl = v.take(live)
    own = vl.item.astype(np.int32)
    nxt = trace_leaving(prepared.embree, vl.origin, wi[live], own, vl.radius, vl.tangent, vl.offset)
    hit = np.nonzero(nxt.kind != trace.KIND_MISS)[0]
    if len(hit) == 0:
        return
    vy = vertices_from_hits(
        nxt,
        hit,
        wi[live].astype(np.float32),
        live[hit],
        np.ones((len(hit), 3)),
        np.zeros(len(hit), bool),
        np.zeros(len(hit), bool),
        flat,
    )
    uy = u[live[hit]]
    m = len(hit)
    model = np.full(m, -1, np.int64)
    is_hair = vy.kind == trace.KIND_HAIR
    model[is_hair] = shading.curve_model[vy.item[is_hair]]
    has_scatter = np.array([mm.path.scatter is not None for mm in MODELS] + [False])
    hair_rows = np.nonzero(is_hair & has_scatter[model])[0]
    mesh_rows = np.nonzero(vy.kind == trace.KIND_MESH)[0]
    light_d = np.zeros((m, 3))
    light_t = np.zeros((m, 3))
    # 1. y's direct light.
    table = prepared.lights
    for li in lights:
        wl, dist, lw = lights_mod.sample_light(
            table, li, vy.position, uy[:, DIM_LIGHT + 2 * li : DIM_LIGHT + 2 * li + 2]
        )
        wl = wl.astype(np.float64)
        lw = lw.astype(np.float64)
        cand = np.nonzero(np.any(lw > 0.0, axis=1))[0]
        if len(cand) == 0:
            continue
        own_y = np.where(vy.kind[cand] == trace.KIND_HAIR, vy.item[cand], -1)
        seen = photons.unoccluded(
            prepared, vy.origin[cand], vy.radius[cand], own_y, wl[cand], dist[cand].astype(np.float64)
        )
        ok = np.zeros(m, bool)
        ok[cand[seen]] = True
        rows = hair_rows[ok[hair_rows]]
        if len(rows):
            value = _scatter_at(prepared, vy, model, rows, wl[rows]) * lw[rows]
            _split_kernel(
                value, wl[rows], vy.wr, vy.tangent, np.zeros(len(rows), np.bool_), light_d, light_t, rows
            )
        rows = mesh_rows[ok[mesh_rows]]
        if len(rows):
            normal = vy.normal[rows]
            flip = np.einsum("ij,ij->i", normal, vy.wr[rows]) < 0.0
            normal[flip] *= -1.0
            cos = np.maximum(np.einsum("ij,ij->i", normal, wl[rows]), 0.0)
            light_d[rows] += prepared.triangle_color[vy.item[rows]] / PI * cos[:, None] * lw[rows]
    # 2. every higher order from the photon map.
    if photon_map is not None and len(hair_rows):
        record, scale = pmap.lookup(photon_map, vy.position[hair_rows], uy[hair_rows, DIM_LOOKUP:DIM_LIGHT])
        q_idx, slot = np.nonzero(record >= 0)
        if len(q_idx):
            rec = record[q_idx, slot]
            rows = hair_rows[q_idx]
            wp = photon_map.direction[rec]
            # Evaluate y's fiber function for each (query, record) pair, then sum per query.
            expanded = vy.take(rows)
            f = _scatter_at(prepared, expanded, model[rows], np.arange(len(rows)), wp)
            value = f * photon_map.flux[rec] * scale[q_idx][:, None]
            acc_d = np.zeros((len(rows), 3))
            acc_t = np.zeros((len(rows), 3))
            _split_kernel(
                value,
                wp,
                expanded.wr,
                expanded.tangent,
                photon_map.backward[rec],
                acc_d,
                acc_t,
                np.arange(len(rows)),
            )
            np.add.at(light_d, rows, acc_d)
            np.add.at(light_t, rows, acc_t)
    px = vl.pixel[hit]
    film.add_unique("volumeDiffuse", px, weight_d[live[hit]] * light_d)
    film.add_unique("volumeTransmission", px, weight_t[live[hit]] * light_t)


def _at_camera(prepared, photon_map, v, u, ms, film, diffuse, transmission):
    """volumeDiffuse and/or volumeTransmission of the camera vertices ``v`` straight from
    the map, through x's own fiber function."""
    record, scale = pmap.lookup(photon_map, v.position, u)
    q_idx, slot = np.nonzero(record >= 0)
    if len(q_idx) == 0:
        return
    rec = record[q_idx, slot]
    bwd = photon_map.backward[rec]
    keep = (bwd & diffuse) | (~bwd & transmission)
    q_idx, rec, bwd = q_idx[keep], rec[keep], bwd[keep]
    if len(q_idx) == 0:
        return
    expanded = v.take(q_idx)
    model = np.full(len(q_idx), DUAL_INDEX, np.int64)
    wp = photon_map.direction[rec]
    f = _scatter_at(prepared, expanded, model, np.arange(len(q_idx)), wp)
    value = f * photon_map.flux[rec] * scale[q_idx][:, None]
    q = ms[v.item[q_idx]]
    color_t = np.maximum(q[:, L.VT_COLOR : L.VT_COLOR + 3], 0.0) * np.maximum(q[:, L.VT_SCALE], 0.0)[:, None]
    color_d = np.maximum(q[:, L.VD_COLOR : L.VD_COLOR + 3], 0.0) * np.maximum(q[:, L.VD_SCALE], 0.0)[:, None]
    for name, rows_sel, color in (("volumeDiffuse", bwd, color_d), ("volumeTransmission", ~bwd, color_t)):
        idx = np.nonzero(rows_sel)[0]
        if len(idx) == 0:
            continue
        acc = np.zeros((len(v.pixel), 3))
        np.add.at(acc, q_idx[idx], value[idx] * color[idx])
        rows = np.nonzero(np.any(acc > 0.0, axis=1))[0]
        film.add_unique(name, v.pixel[rows], acc[rows])
