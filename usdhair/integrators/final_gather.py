"""Multiple scattering by a final gather over the photon map (``--ms photons``, the default).

For each camera hit x on a curve with multiple scattering (the dual model's curves), one
direction ωi is drawn from the curve's normalized multiple-scattering set, exactly as the
path tracer's first continuation (``shading.artist.artist_sample``), and traced to the
next hit y (``path.trace_leaving``). The light y sends back toward x is

- its direct light: one sample per light, exact visibility, y's own fiber function (a
  mesh: Lambert), filed as volumeDiffuse when y scatters it backward (|φ| < π/2, always
  for a mesh), else volumeTransmission, as the path tracer files its second vertex;
- every higher order from the photon map (``_map_estimate``, evaluated with y's own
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
from usdhair.hashing import mix64_py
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
# Hair Volume Diffuse roughness floor of the remap: narrower would put the backscatter's
# energy into a sliver no sample finds (the estimate stays unbiased, its variance does not).
MIN_BACK_WIDTH = 0.1
DUAL_INDEX = next(i for i, m in enumerate(MODELS) if m.name == "dual")
# Models whose camera hits get their multiple scattering from the gather: the artist model
# with multiple scattering on and the physical model (their fibre functions, every order).
GATHERED = tuple(i for i, m in enumerate(MODELS) if m.name in ("dual", "physical"))
# Hash dimensions (the pass's gather key): x's sample (4), map jitter (4), then 2 per light.
DIM_SAMPLE = 0
DIM_LOOKUP = 4
DIM_LIGHT = 8
# Light that reaches x by forward scattering arrives from about the light's direction, where
# the normalized set's lobes at x rarely send their samples: a share GUIDE_FRACTION of the
# directions is drawn in a cone of GUIDE_HALF_ANGLE about a distant light's direction,
# combined with the set's own sampler by the one-sample balance heuristic (Veach 1997).
# Only when volumeTransmission goes through the gather (VT_AT_CAMERA False).
GUIDE_FRACTION = 0.5
GUIDE_HALF_ANGLE = math.radians(30.0)
MESH_KEY = 0x3E5A  # the key of a mesh vertex's continuation: a hash of the pass's key and this
DIM_CAMERA_LOOKUP = 4  # (shares the map jitter numbers: x and y are different points)
# volumeTransmission from the map at the camera vertex itself (True) or through the gather.
VT_AT_CAMERA = True
VD_AT_CAMERA = False
# y's direct light from the map's first-event photons (True) or one light sample per light.
DIRECT_FROM_MAP = False


@njit(cache=True, fastmath=False)
def backscatter_remap(theta_i, theta_r, q):
    """(moved, θr, Jacobian) of the Hair Volume Diffuse offset sB and roughness wB (floored
    at MIN_BACK_WIDTH) in a curve's ``ms`` row ``q``: the half angle θh becomes
    (θh − sB)/wB and the lobe is divided by wB (the same energy); Jacobian 0 when the
    remapped θr leaves the sphere. Not moved (θr as given, 1) at sB = 0, wB = 1."""
    offset = float(q[L.VD_OFFSET])
    width = max(float(q[L.VD_ROUGHNESS]), MIN_BACK_WIDTH)
    if offset == 0.0 and width == 1.0:
        return False, theta_r, 1.0
    theta_r = 2.0 * (0.5 * (theta_i + theta_r) - offset) / width - theta_i
    if abs(theta_r) >= HALF_PI:
        return True, theta_r, 0.0
    return True, theta_r, 1.0 / width


@njit(cache=True, fastmath=False, parallel=True)
def camera_weights(set_rows, rho, curve_set, ms, curve, wi, wr, tangent, pdf, out_d, out_t):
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
        moved, theta_r, jacobian = backscatter_remap(theta_i, theta_r, q)
        if jacobian == 0.0 or (moved and not artist_norm_eval(theta_i, theta_r, phi, p, shift, rho, s, f)):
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


@njit(cache=True, fastmath=False)
def _voxel_draw(grid, dims, start, inv_area, point, u, k_max):
    """The records a query reads: (first, count, k drawn, weight n_v / (k A_v)) of its
    voxel jittered by up to half a cell (u[0:3]); a jitter out of the hair falls back to the
    point's own voxel (an empty neighbour is no information, not darkness)."""
    px, py, pz = point[0], point[1], point[2]
    v = pmap.voxel_of(px, py, pz, grid, dims, u[0] - 0.5, u[1] - 0.5, u[2] - 0.5)
    if v < 0 or inv_area[v] == 0.0:
        v = pmap.voxel_of(px, py, pz, grid, dims, 0.0, 0.0, 0.0)
        if v < 0 or inv_area[v] == 0.0:
            return 0, 0, 0, 0.0
    first, count = start[v], start[v + 1] - start[v]
    if count == 0:
        return first, 0, 0, 0.0
    k = min(count, k_max)
    return first, count, k, inv_area[v] * count / k


@njit(cache=True, fastmath=False)
def _drawn_record(first, count, k, j, u):
    """Record j of a stratified draw of k out of count (all of them when count == k)."""
    if count == k:
        return first + j
    return first + min(int((j + u) * count / k), count - 1)


@njit(cache=True, fastmath=False, parallel=True)
def _map_kernel(
    grid,
    dims,
    start,
    inv_area,
    direction,
    flux,
    backward,
    direct,
    set_rows,
    rho,
    curve_set,
    curve,
    points,
    wo,
    tangent,
    u,
    k_max,
    turn_back,
    with_direct,
    want_d,
    want_t,
    out_d,
    out_t,
):
    """Σ over up to k_max records of each query's jittered voxel of Φ f′s_norm(ωp → ωo)
    cos θ(ωp) · n_v / (k A_v), with the query curve's set (photon_map's estimate), into
    volumeDiffuse (the photon's class, or with ``turn_back`` the query point turning the
    light back, |φ| < π/2) or volumeTransmission; ``want_d`` / ``want_t`` pick the classes."""
    for q in prange(points.shape[0]):
        for c in range(3):
            out_d[q, c] = 0.0
            out_t[q, c] = 0.0
        s = curve_set[curve[q]]
        # Without ``with_direct`` the draws that land on first-event records (light straight
        # from the light) count zero: still an unbiased sum over the voxel's other records.
        if s < 0:
            continue
        first, count, k, weight = _voxel_draw(grid, dims, start, inv_area, points[q], u[q], k_max)
        if k == 0:
            continue
        p = set_rows[s]
        shift = glint_shift(curve[q], GLINT_SEED, p[L.G_VARIATION])
        f = np.empty(3)
        for j in range(k):
            r = _drawn_record(first, count, k, j, u[q, 3])
            if direct[r] and not with_direct:
                continue
            theta_i, theta_r, phi = fiber_angles(direction[r], wo[q], tangent[q])
            diffuse = backward[r] or (turn_back and abs(phi) < HALF_PI)
            if (diffuse and not want_d) or (not diffuse and not want_t):
                continue
            if not artist_norm_eval(theta_i, theta_r, phi, p, shift, rho, s, f):
                continue
            cos = longitudinal_cos(direction[r], tangent[q]) * weight
            if diffuse:
                for c in range(3):
                    out_d[q, c] += f[c] * cos * flux[r, c]
            else:
                for c in range(3):
                    out_t[q, c] += f[c] * cos * flux[r, c]


def _map_estimate(
    maps, data, curve, points, wo, tangent, u, turn_back, with_direct, want_d, want_t, radiance=None
):
    """The maps' light toward ``wo`` at points on the dual model's curves (every light's
    map summed, times its row of ``radiance``: ``photon_map.light_radiance``): (vD, vT) (K, 3)."""
    n = len(points)
    out_d = np.zeros((n, 3))
    out_t = np.zeros((n, 3))
    for photon_map in maps or ():
        if n == 0 or not photon_map.records:
            continue
        one_d = np.empty((n, 3))
        one_t = np.empty((n, 3))
        _map_kernel(
            photon_map.grid,
            photon_map.dims,
            photon_map.start,
            photon_map.inv_area,
            photon_map.direction,
            photon_map.flux,
            photon_map.backward,
            photon_map.direct,
            data.set_rows,
            data.rho,
            data.curve_set,
            curve,
            np.ascontiguousarray(points, np.float64),
            np.ascontiguousarray(wo, np.float64),
            np.ascontiguousarray(tangent, np.float64),
            np.ascontiguousarray(u, np.float64),
            pmap.LOOKUP_PHOTONS,
            turn_back,
            with_direct,
            want_d,
            want_t,
            one_d,
            one_t,
        )
        scale = pmap.light_radiance(radiance, photon_map.light)
        out_d += one_d * scale
        out_t += one_t * scale
    return out_d, out_t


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


def render_pass(
    prepared,
    photon_map,
    hits,
    hair_px,
    directions,
    film,
    key,
    image_pixels,
    lights,
    flat=False,
    models=GATHERED,
):
    """Add the multiple scattering of the camera hits ``hair_px`` (film pixels; ``hits``
    and ``directions`` indexed by them) on curves of ``models`` (indices in GATHERED) to
    ``film``'s volumeDiffuse / volumeTransmission."""
    shading = prepared.shading
    for index in models:
        if shading.data[index] is None or len(hair_px) == 0:
            continue
        sel = hair_px[shading.curve_model[hits.item[hair_px]] == index]
        if len(sel):
            _gather(prepared, index, photon_map, hits, sel, directions, film, key, image_pixels, lights, flat)


def _gather(prepared, index, photon_map, hits, sel, directions, film, key, image_pixels, lights, flat):
    """The final gather of the camera hits ``sel`` of model ``index`` (see the module doc)."""
    data = prepared.shading.data[index]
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
    dim_guide = DIM_LIGHT + 2 * len(prepared.lights)
    u = uniforms(key, pixels, 0, dim_guide + 3)
    if index != DUAL_INDEX:
        # Another model (physical): its own sampler and function, no artist adjustments.
        model = MODELS[index]
        wi, weight, _, _ = model.path.sample(data, v.item, v.wr, v.tangent, v.h, u[:, DIM_SAMPLE:DIM_LOOKUP])
        weight_d = np.where(np.isfinite(weight) & (weight >= 0.0), weight, 0.0)
        weight_t = weight_d.copy()
        if photon_map:
            _, map_t = map_estimate_model(
                prepared, index, photon_map, v, u[:, DIM_CAMERA_LOOKUP:DIM_LIGHT], False, False, False, True
            )
            rows = np.nonzero(np.any(map_t > 0.0, axis=1))[0]
            film.add_unique("volumeTransmission", v.pixel[rows], map_t[rows])
        weight_t[:] = 0.0
    else:
        wi, pdf = _sample_camera_vertex(
            prepared, data, v, u[:, DIM_SAMPLE:DIM_LOOKUP], u[:, dim_guide:], lights
        )
        weight_d = np.zeros((n, 3))
        weight_t = np.zeros((n, 3))
        ms = np.ascontiguousarray(data.ms, np.float64)
        camera_weights(
            data.set_rows, data.rho, data.curve_set, ms, v.item, wi, v.wr, v.tangent, pdf, weight_d, weight_t
        )
    if index == DUAL_INDEX and (VT_AT_CAMERA or VD_AT_CAMERA):
        if photon_map is not None:
            _at_camera(
                prepared,
                photon_map,
                v,
                u[:, DIM_CAMERA_LOOKUP:DIM_LIGHT],
                ms,
                film,
                VD_AT_CAMERA,
                VT_AT_CAMERA,
            )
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
        pixels[live[hit]],  # the image pixel: what the mesh continuation's numbers are keyed by
        np.ones((len(hit), 3)),
        np.zeros(len(hit), bool),
        np.zeros(len(hit), bool),
        flat,
    )
    uy = u[live[hit]]
    light_d, light_t = _light_toward(prepared, photon_map, vy, uy, lights)
    # A mesh at y continues one Lambert bounce: the light the hair sends onto the head.
    mesh_rows = np.nonzero(vy.kind == trace.KIND_MESH)[0]
    if len(mesh_rows):
        vm = vy.take(mesh_rows)
        um = uniforms(
            np.uint64(mix64_py(int(key) + MESH_KEY)), vm.pixel, 0, DIM_LIGHT + 2 * len(prepared.lights)
        )
        normal = vm.normal.copy()
        flip = np.einsum("ij,ij->i", normal, vm.wr) < 0.0
        normal[flip] *= -1.0
        wz = np.empty((len(mesh_rows), 3))
        photons.cosine_directions(normal, um[:, :2], wz)
        own = np.full(len(mesh_rows), -1, np.int32)
        nz = trace_leaving(prepared.embree, vm.origin, wz, own, vm.radius, vm.tangent, vm.offset)
        zhit = np.nonzero(nz.kind == trace.KIND_HAIR)[0]
        if len(zhit):
            vz = vertices_from_hits(
                nz,
                zhit,
                wz.astype(np.float32),
                vm.pixel[zhit],
                np.ones((len(zhit), 3)),
                np.zeros(len(zhit), bool),
                np.zeros(len(zhit), bool),
                flat,
            )
            z_d, z_t = _light_toward(prepared, photon_map, vz, um[zhit], lights, meshes=False)
            albedo = prepared.triangle_color[vm.item[zhit]].astype(np.float64)
            light_d[mesh_rows[zhit]] += albedo * (z_d + z_t)  # (color/π) cos / (cos/π)
    px = vl.pixel[hit]
    film.add_unique("volumeDiffuse", px, weight_d[live[hit]] * light_d)
    film.add_unique("volumeTransmission", px, weight_t[live[hit]] * light_t)


@njit(cache=True, fastmath=False, parallel=True)
def _cone_kernel(axes, cos_max, u, out):
    """Uniform directions in the cone about ``axes[j]``, j drawn from u[:, 0]."""
    g = axes.shape[0]
    for k in prange(u.shape[0]):
        j = min(int(u[k, 0] * g), g - 1)
        cos_t = 1.0 - u[k, 1] * (1.0 - cos_max)
        sin_t = math.sqrt(max(0.0, 1.0 - cos_t * cos_t))
        phi = 2.0 * math.pi * u[k, 2]
        ax, ay, az = axes[j, 0], axes[j, 1], axes[j, 2]
        sign = 1.0 if az >= 0.0 else -1.0
        a = -1.0 / (sign + az)
        b = ax * ay * a
        c, s = math.cos(phi) * sin_t, math.sin(phi) * sin_t
        out[k, 0] = (1.0 + sign * ax * ax * a) * c + b * s + ax * cos_t
        out[k, 1] = sign * b * c + (sign + ay * ay * a) * s + ay * cos_t
        out[k, 2] = -sign * ax * c - ay * s + az * cos_t


def _guide_axes(prepared, lights):
    """Unit directions toward the distant lights among ``lights`` (G, 3)."""
    table = prepared.lights
    axes = [
        table.frames[li, 3].astype(np.float64) for li in lights if int(table.kinds[li]) == lights_mod.DISTANT
    ]
    axes = [a / np.linalg.norm(a) for a in axes if np.linalg.norm(a) > 0.0]
    return np.array(axes, np.float64).reshape(-1, 3)


def _sample_camera_vertex(prepared, data, v, u_set, u_guide, lights):
    """x's gather directions and their mixture pdf (the set's sampler; with distant lights,
    a GUIDE_FRACTION share from cones about them)."""
    dual_model = MODELS[DUAL_INDEX]
    wi, _, pdf, _ = dual_model.path.sample(data, v.item, v.wr, v.tangent, v.h, u_set)
    axes = _guide_axes(prepared, lights) if not VT_AT_CAMERA else np.zeros((0, 3))
    if len(axes) == 0 or GUIDE_FRACTION <= 0.0:
        return wi, pdf
    guided = np.nonzero(u_guide[:, 0] < GUIDE_FRACTION)[0]
    if len(guided):
        rescaled = u_guide[guided].copy()
        rescaled[:, 0] = np.minimum(rescaled[:, 0] / GUIDE_FRACTION, np.nextafter(1.0, 0.0))
        out = np.empty((len(guided), 3))
        _cone_kernel(axes, math.cos(GUIDE_HALF_ANGLE), rescaled[:, :3], out)
        wi[guided] = out
    pdf_set = dual_model.path.pdf(data, v.item, wi, v.wr, v.tangent, v.h)
    cone = 1.0 / (2.0 * math.pi * (1.0 - math.cos(GUIDE_HALF_ANGLE)))
    inside = (wi @ axes.T) >= math.cos(GUIDE_HALF_ANGLE)
    pdf_guide = cone * inside.mean(axis=1)
    return wi, (1.0 - GUIDE_FRACTION) * pdf_set + GUIDE_FRACTION * pdf_guide


@njit(cache=True, fastmath=False, parallel=True)
def _draw_kernel(grid, dims, start, inv_area, points, u, k_max, record, scale):
    """Per query: up to k_max records of its jittered voxel (−1: none) and the weight
    n_v / k / A_v each carries (the draw of ``_map_kernel``, for models evaluated outside)."""
    for q in prange(points.shape[0]):
        for j in range(k_max):
            record[q, j] = -1
        first, count, k, weight = _voxel_draw(grid, dims, start, inv_area, points[q], u[q], k_max)
        scale[q] = weight
        for j in range(k):
            record[q, j] = _drawn_record(first, count, k, j, u[q, 3])


def map_estimate_model(prepared, index, maps, v, u, turn_back, with_direct, want_d, want_t):
    """``_map_estimate`` for vertices ``v`` of any model with a fibre function (its batch
    ``scatter``): (vD, vT) (K, 3)."""
    n = len(v.kind)
    out_d = np.zeros((n, 3))
    out_t = np.zeros((n, 3))
    model = MODELS[index]
    data = prepared.shading.data[index]
    for photon_map in maps or ():
        if n == 0 or not photon_map.records:
            continue
        record = np.empty((n, pmap.LOOKUP_PHOTONS), np.int64)
        scale = np.empty(n)
        _draw_kernel(
            photon_map.grid,
            photon_map.dims,
            photon_map.start,
            photon_map.inv_area,
            np.ascontiguousarray(v.position, np.float64),
            np.ascontiguousarray(u, np.float64),
            pmap.LOOKUP_PHOTONS,
            record,
            scale,
        )
        q, slot = np.nonzero(record >= 0)
        rec = record[q, slot]
        keep = with_direct | ~photon_map.direct[rec]
        q, rec = q[keep], rec[keep]
        if len(q) == 0:
            continue
        wp = photon_map.direction[rec]
        f = model.path.scatter(data, v.item[q], wp, v.wr[q], v.tangent[q], v.h[q])
        cos = np.minimum(np.linalg.norm(np.cross(wp, v.tangent[q]), axis=1), 1.0)
        value = f * (cos * scale[q])[:, None] * photon_map.flux[rec]
        value = value * pmap.light_radiance(prepared.lights.radiance, photon_map.light)
        value = np.where(np.isfinite(value) & (value >= 0.0), value, 0.0)
        if turn_back:
            acc_d = np.zeros((len(q), 3))
            acc_t = np.zeros((len(q), 3))
            _split_kernel(
                value, wp, v.wr[q], v.tangent[q], photon_map.backward[rec], acc_d, acc_t, np.arange(len(q))
            )
        else:  # the class is the photon's own
            bwd = photon_map.backward[rec][:, None]
            acc_d = np.where(bwd, value, 0.0)
            acc_t = np.where(bwd, 0.0, value)
        if want_d:
            np.add.at(out_d, q, acc_d)
        if want_t:
            np.add.at(out_t, q, acc_t)
    return out_d, out_t


def _light_toward(prepared, photon_map, vy, uy, lights, meshes=True):
    """The light vertices ``vy`` send back along their ``wr`` (a Vertices batch of bounce
    hits): one light sample per light with exact visibility (hair: the fiber's own
    function, split by whether it turns the light back; meshes: Lambert, diffuse) plus, on
    the dual model's curves, every higher order from the photon map. (vD, vT) (K, 3)."""
    shading = prepared.shading
    data = shading.data[DUAL_INDEX]
    m = len(vy.kind)
    model = np.full(m, -1, np.int64)
    is_hair = vy.kind == trace.KIND_HAIR
    model[is_hair] = shading.curve_model[vy.item[is_hair]]
    has_scatter = np.array([mm.path.scatter is not None for mm in MODELS] + [False])
    hair_rows = np.nonzero(is_hair & has_scatter[model])[0]
    mesh_rows = np.nonzero(vy.kind == trace.KIND_MESH)[0] if meshes else np.zeros(0, np.int64)
    light_d = np.zeros((m, 3))
    light_t = np.zeros((m, 3))
    table = prepared.lights
    for li in lights:
        wl, dist, lw = lights_mod.sample_light(
            table, li, vy.position, uy[:, DIM_LIGHT + 2 * li : DIM_LIGHT + 2 * li + 2]
        )
        wl = wl.astype(np.float64)
        lw = lw.astype(np.float64)
        lit = np.any(lw > 0.0, axis=1) & (is_hair | (vy.kind == trace.KIND_MESH) if meshes else is_hair)
        if DIRECT_FROM_MAP:
            lit &= model != DUAL_INDEX  # the map brings the dual curves' direct light
        cand = np.nonzero(lit)[0]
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
    for index in GATHERED:
        if index == DUAL_INDEX or shading.data[index] is None:
            continue
        rows = np.nonzero(model == index)[0]
        if len(rows):
            map_d, map_t = map_estimate_model(
                prepared,
                index,
                photon_map,
                vy.take(rows),
                uy[rows, DIM_LOOKUP:DIM_LIGHT],
                True,
                DIRECT_FROM_MAP,
                True,
                True,
            )
            light_d[rows] += map_d
            light_t[rows] += map_t
    rows = np.nonzero(model == DUAL_INDEX)[0]
    if len(rows):
        map_d, map_t = _map_estimate(
            photon_map,
            data,
            vy.item[rows],
            vy.position[rows],
            vy.wr[rows],
            vy.tangent[rows],
            uy[rows, DIM_LOOKUP:DIM_LIGHT],
            True,
            DIRECT_FROM_MAP,
            True,
            True,
            table.radiance,
        )
        light_d[rows] += map_d
        light_t[rows] += map_t
    return light_d, light_t


def _at_camera(prepared, photon_map, v, u, ms, film, diffuse, transmission):
    """volumeDiffuse and/or volumeTransmission of the camera vertices ``v`` straight from
    the map, through x's own fiber function, times their color and scale."""
    data = prepared.shading.data[DUAL_INDEX]
    map_d, map_t = _map_estimate(
        photon_map,
        data,
        v.item,
        v.position,
        v.wr,
        v.tangent,
        u,
        False,
        False,
        diffuse,
        transmission,
        prepared.lights.radiance,
    )
    q = ms[v.item]
    for name, value, color, scale in (
        ("volumeDiffuse", map_d, L.VD_COLOR, L.VD_SCALE),
        ("volumeTransmission", map_t, L.VT_COLOR, L.VT_SCALE),
    ):
        value = value * np.maximum(q[:, color : color + 3], 0.0) * np.maximum(q[:, scale], 0.0)[:, None]
        rows = np.nonzero(np.any(value > 0.0, axis=1))[0]
        if len(rows):
            film.add_unique(name, v.pixel[rows], value[rows])
