"""Multiple scattering traced from the lights (``--ms traced``, docs/multiple_scattering.md).

Photons leave each light, scatter through the real groom (and off the meshes) with the
same fiber functions and the same ray tracing as the path tracer, and every hair vertex
after a photon's first event is connected to the camera: its radiance toward the camera is
the photon's flux times the vertex's fiber function, splatted into the pixel it projects
to when nothing is in between (light tracing, the adjoint of the path tracer's estimate
of the same integral; Veach 1997, ch. 10). So the estimate converges to what the path
tracer converges to, geometry, head bounce and every order included, without a model of
the medium; the default integrator keeps its direct lobes.

Components are filed as the path tracer files them (usdhair/integrators/path.py): a
photon that scattered backward (|φ| < π/2) or off a mesh at any event before the camera
vertex is volumeDiffuse, else volumeTransmission. The Hair Volume Diffuse and
Transmission color and scale of the camera vertex's curve multiply their component; the
Hair Volume Diffuse angular offset sB and roughness wB remap the camera vertex's
longitudinal half angle θh to (θh − sB)/wB (divided by wB: same energy), which moves and
widens only the backscatter.

Emission (per light, ``photons`` per pass): distant lights from a disk across the
scene's bounding sphere, facing the light; dome and local lights outside that sphere from
points on the sphere, each drawing its direction with the light's own sampler
(``lights.sample_one``), flux = area · Li/pdf · cos / N. A local light inside the bounding
sphere cannot be reached that way: ``supported`` says so and the caller keeps dual
scattering for it. Random numbers are counter hashes of (seed, pass, event, photon): a
pass is a pure function of its index.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit, prange

from usdhair.embree import trace
from usdhair.integrators.path import trace_leaving, vertices_from_hits
from usdhair.integrators.sampling import cosine_hemisphere, pass_key, uniform, uniforms
from usdhair.rendering import lights as lights_mod
from usdhair.shading import layout as L
from usdhair.shading.artist import GLINT_SEED, artist_norm_eval, glint_shift
from usdhair.shading.frame import fiber_angles, longitudinal_cos
from usdhair.shading.models import MODELS

HALF_PI = 0.5 * math.pi
DEFAULT_MAX_EVENTS = 64
RR_START = 3
# Hash dimensions per event: emission (4), scattering (4), roulette (1), camera h (1).
DIM_EMIT = 0
DIM_SCATTER = 4
DIM_RR = 8
DIM_H = 9
EVENT_KEY_OFFSET = 1000  # events key as pass_key(seed, pass, EVENT_KEY_OFFSET + event)

DUAL_INDEX = next(i for i, m in enumerate(MODELS) if m.name == "dual")


def scene_sphere(scene):
    """(centre (3,), radius) of every curve point and mesh vertex, camera-relative."""
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for batch in scene.curves:
        if len(batch.points):
            r = float(batch.radii.max()) if len(batch.radii) else 0.0
            lo = np.minimum(lo, batch.points.min(axis=0) - r)
            hi = np.maximum(hi, batch.points.max(axis=0) + r)
    for mesh in scene.meshes:
        if len(mesh.vertices):
            lo = np.minimum(lo, mesh.vertices.min(axis=0))
            hi = np.maximum(hi, mesh.vertices.max(axis=0))
    if not np.all(np.isfinite(lo)):
        return np.zeros(3), 0.0
    centre = 0.5 * (lo + hi)
    return centre, float(np.linalg.norm(hi - lo)) * 0.5 * 1.0001


def supported(table, index, centre, radius):
    """Whether light ``index`` can be emitted toward the scene (local lights outside it)."""
    kind = int(table.kinds[index])
    if kind in (lights_mod.DISTANT, lights_mod.DOME):
        return True
    position = table.frames[index, 0].astype(np.float64)
    extent = float(np.abs(table.sizes[index]).max()) * float(np.abs(table.frames[index, 1:]).max())
    return float(np.linalg.norm(position - centre)) > radius + extent


@njit(cache=True, fastmath=False, parallel=True)
def _emit_kernel(light, key, first, centre, radius, origins, directions, flux):
    """Photon k: origin, direction and flux (zero flux: no photon). See the module doc."""
    n = origins.shape[0]
    inv_n = 1.0 / n
    kind = light.kind
    for k in prange(n):
        u0 = uniform(key, first + k, DIM_EMIT)
        u1 = uniform(key, first + k, DIM_EMIT + 1)
        u2 = uniform(key, first + k, DIM_EMIT + 2)
        u3 = uniform(key, first + k, DIM_EMIT + 3)
        wi = np.empty(3)
        weight = np.empty(3)
        for c in range(3):
            flux[k, c] = 0.0
        if kind == lights_mod.DISTANT:
            ax, ay, az = light.frame[3, 0], light.frame[3, 1], light.frame[3, 2]
            an = math.sqrt(ax * ax + ay * ay + az * az)
            if not an > 0.0:
                continue
            ax, ay, az = ax / an, ay / an, az / an
            # Orthonormal basis across the axis, a point on the disk of the sphere's radius.
            if abs(ax) < 0.9:
                bx, by, bz = 0.0, az, -ay
            else:
                bx, by, bz = -az, 0.0, ax
            bn = math.sqrt(bx * bx + by * by + bz * bz)
            bx, by, bz = bx / bn, by / bn, bz / bn
            cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
            r = radius * math.sqrt(u0)
            a = 2.0 * math.pi * u1
            dx, dy = r * math.cos(a), r * math.sin(a)
            px = centre[0] + dx * bx + dy * cx + 2.0 * radius * ax
            py = centre[1] + dx * by + dy * cy + 2.0 * radius * ay
            pz = centre[2] + dx * bz + dy * cz + 2.0 * radius * az
            lights_mod.sample_one(light, px, py, pz, u2, u3, wi, weight)
            cos = wi[0] * ax + wi[1] * ay + wi[2] * az
            area = math.pi * radius * radius
        else:
            # A point on the sphere, the light's own direction sample from there.
            z = 1.0 - 2.0 * u0
            s = math.sqrt(max(0.0, 1.0 - z * z))
            a = 2.0 * math.pi * u1
            nx, ny, nz = s * math.cos(a), s * math.sin(a), z
            px = centre[0] + radius * nx
            py = centre[1] + radius * ny
            pz = centre[2] + radius * nz
            lights_mod.sample_one(light, px, py, pz, u2, u3, wi, weight)
            cos = wi[0] * nx + wi[1] * ny + wi[2] * nz  # the photon enters where wi leaves
            area = 4.0 * math.pi * radius * radius
        if not cos > 0.0:
            continue
        origins[k, 0], origins[k, 1], origins[k, 2] = px, py, pz
        directions[k, 0], directions[k, 1], directions[k, 2] = -wi[0], -wi[1], -wi[2]
        for c in range(3):
            value = weight[c] * cos * area * inv_n
            flux[k, c] = value if (value >= 0.0 and value < math.inf) else 0.0


def emit(table, index, key, count, centre, radius):
    origins = np.zeros((count, 3))
    directions = np.zeros((count, 3))
    flux = np.zeros((count, 3))
    _emit_kernel(
        lights_mod.one_light(table, index),
        key,
        np.int64(0),
        np.asarray(centre, np.float64),
        float(radius),
        origins,
        directions,
        flux,
    )
    live = np.nonzero(np.any(flux > 0.0, axis=1))[0]
    return origins[live], directions[live], flux[live]


# --- the camera ---------------------------------------------------------------------------------
class CameraProjection:
    """World point -> pixel and the importance of a fiber element there (a pinhole or an
    orthographic camera, the conventions of ``rendering.camera.CameraModel``)."""

    def __init__(self, camera_model):
        cm = camera_model
        self.rot = np.ascontiguousarray(cm.to_world[:3, :3], np.float64)
        self.inv_rot = np.ascontiguousarray(np.linalg.inv(self.rot), np.float64)
        self.eye = np.ascontiguousarray(cm.to_world[:3, 3], np.float64)
        scale = abs(np.linalg.det(self.rot)) ** (1.0 / 3.0)
        self.params = np.array(
            [
                cm.half_width,
                cm.half_height,
                cm.offset_x,
                cm.offset_y,
                cm.width,
                cm.height,
                1.0 if cm.orthographic else 0.0,
                cm.near,
                cm.far,
                scale,
            ],
            np.float64,
        )
        if cm.window is None:
            self.window = np.array([0, 0, cm.width, cm.height], np.int64)
        else:
            self.window = np.array(cm.window, np.int64)
        self.forward = self.rot @ np.array([0.0, 0.0, -1.0])


@njit(cache=True, fastmath=False, parallel=True)
def _project_kernel(points, eye, inv_rot, forward, params, window, pixel, to_cam, dist, importance):
    """Per point: its pixel (−1: outside the window or clipped), the unit direction and
    distance toward the camera, and the pixel's importance per unit projected fiber area
    (|d|³ / (dist² · A_pix) for a pinhole, 1 / A_pix for an orthographic camera)."""
    hw, hh, ox, oy = params[0], params[1], params[2], params[3]
    width, height = int(params[4]), int(params[5])
    ortho = params[6] > 0.5
    near, far, scale = params[7], params[8], params[9]
    a_pix = (2.0 * hw / width) * (2.0 * hh / height)
    for k in prange(points.shape[0]):
        pixel[k] = -1
        vx, vy, vz = points[k, 0] - eye[0], points[k, 1] - eye[1], points[k, 2] - eye[2]
        lx = inv_rot[0, 0] * vx + inv_rot[0, 1] * vy + inv_rot[0, 2] * vz
        ly = inv_rot[1, 0] * vx + inv_rot[1, 1] * vy + inv_rot[1, 2] * vz
        lz = inv_rot[2, 0] * vx + inv_rot[2, 1] * vy + inv_rot[2, 2] * vz
        depth = -lz
        if not (depth > near and depth < far):
            continue
        if ortho:
            fx, fy = lx, ly
        else:
            fx, fy = lx / depth, ly / depth
        col_f = ((fx - ox) / hw + 1.0) * 0.5 * width
        row_f = (1.0 - (fy - oy) / hh) * 0.5 * height
        if not (col_f >= 0.0 and col_f < width and row_f >= 0.0 and row_f < height):
            continue
        col = min(int(col_f), width - 1)
        row = min(int(row_f), height - 1)
        if col < window[0] or col >= window[2] or row < window[1] or row >= window[3]:
            continue
        if ortho:
            n = math.sqrt(forward[0] ** 2 + forward[1] ** 2 + forward[2] ** 2)
            to_cam[k, 0], to_cam[k, 1], to_cam[k, 2] = -forward[0] / n, -forward[1] / n, -forward[2] / n
            dist[k] = depth * scale
            importance[k] = 1.0 / (a_pix * scale * scale)
        else:
            d = math.sqrt(vx * vx + vy * vy + vz * vz)
            if not d > 0.0:
                continue
            to_cam[k, 0], to_cam[k, 1], to_cam[k, 2] = -vx / d, -vy / d, -vz / d
            dist[k] = d
            m = math.sqrt(fx * fx + fy * fy + 1.0)
            importance[k] = m * m * m / (d * d * a_pix)
        pixel[k] = row * width + col


# --- the camera vertex of the dual model's curves -----------------------------------------------
@njit(cache=True, fastmath=False, parallel=True)
def _dual_connect_kernel(set_rows, rho, curve_set, ms, curve, wi, wr, tangent, backward, out):
    """f′s_norm(ωi → ωr) cos θr of each point's set, times its Hair Volume Diffuse or
    Transmission color and scale (with the offset and roughness remap for the diffuse)."""
    for k in prange(wi.shape[0]):
        for c in range(3):
            out[k, c] = 0.0
        s = curve_set[curve[k]]
        if s < 0:
            continue
        p = set_rows[s]
        q = ms[curve[k]]
        theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
        f = np.empty(3)
        jacobian = 1.0
        if backward[k]:
            offset = float(q[L.VD_OFFSET])
            width = float(q[L.VD_ROUGHNESS])
            if offset != 0.0 or width != 1.0:
                if not width > 0.0:
                    continue
                theta_h = (0.5 * (theta_i + theta_r) - offset) / width
                theta_r = 2.0 * theta_h - theta_i
                jacobian = 1.0 / width
                if abs(theta_r) >= HALF_PI:
                    continue
            scale = max(float(q[L.VD_SCALE]), 0.0) * jacobian
            color = L.VD_COLOR
        else:
            scale = max(float(q[L.VT_SCALE]), 0.0)
            color = L.VT_COLOR
        if not scale > 0.0:
            continue
        if not artist_norm_eval(
            theta_i, theta_r, phi, p, glint_shift(curve[k], GLINT_SEED, p[L.G_VARIATION]), rho, s, f
        ):
            continue
        cos_r = longitudinal_cos(wr[k], tangent[k])
        for c in range(3):
            out[k, c] = f[c] * cos_r * scale * max(float(q[color + c]), 0.0)


@njit(cache=True, fastmath=False, parallel=True)
def _mesh_scatter_kernel(normal, arrive, u, out_dir):
    """Cosine-sampled reflection on the side the photon came from (weight = albedo)."""
    for k in prange(normal.shape[0]):
        n = np.empty(3)
        side = normal[k, 0] * arrive[k, 0] + normal[k, 1] * arrive[k, 1] + normal[k, 2] * arrive[k, 2]
        sign = 1.0 if side >= 0.0 else -1.0
        for c in range(3):
            n[c] = sign * normal[k, c]
        cosine_hemisphere(n, u[k, 0], u[k, 1], out_dir[k])


@njit(cache=True, fastmath=False, parallel=True)
def _cos_kernel(w, tangent, out):
    for k in prange(w.shape[0]):
        out[k] = longitudinal_cos(w[k], tangent[k])


# --- one pass -----------------------------------------------------------------------------------
def _visible(prepared, points, radius, own, to_cam, dist):
    """Nothing (hair or mesh) between each vertex and the camera; its own fiber ignored."""
    scale = np.maximum(np.abs(points).max(axis=1), 1.0) * 1e-5
    origin = points + to_cam * (radius * 1e-2 + scale)[:, None]
    tfar = np.maximum(dist * (1.0 - 1e-4), 0.0).astype(np.float32)
    opaque = np.zeros((1, 2, 3))
    result = trace.shadow_paths(
        prepared.embree,
        origin.astype(np.float32),
        to_cam.astype(np.float32),
        tfar,
        own.astype(np.int32),
        np.zeros(1, np.int32),
        opaque,
        opaque,
        -20.0,
        ribbons=False,
    )
    return ~result.blocked & (result.n_cross == 0)


def render_pass(
    prepared,
    camera_model,
    film,
    sample_index,
    seed,
    photons,
    lights,
    stats=None,
    max_events=DEFAULT_MAX_EVENTS,
    flat=False,
):
    """Trace ``photons`` photons from each light in ``lights`` and splat their multiple
    scattering at the dual model's curves into ``film`` (volumeDiffuse / Transmission)."""
    data = prepared.shading.data[DUAL_INDEX]
    if data is None or not lights or photons <= 0:
        return
    projection = CameraProjection(camera_model)
    centre, radius = scene_sphere(prepared.scene)
    if not radius > 0.0:
        return
    shading = prepared.shading
    for li in lights:
        key0 = pass_key(seed, sample_index, EVENT_KEY_OFFSET * (li + 1))
        origins, directions, flux = emit(prepared.lights, li, key0, int(photons), centre, radius)
        ids = np.arange(len(origins), dtype=np.int64)
        emitted = flux.copy()  # per photon, what Russian roulette compares the flux with
        backward = np.zeros(len(origins), np.bool_)
        hits = trace.trace_primary(
            prepared.embree, origins.astype(np.float32), directions.astype(np.float32), 0.0, np.inf
        )
        events = 0
        while True:
            hit = np.nonzero(hits.kind != trace.KIND_MISS)[0]
            if len(hit) == 0:
                break
            v = vertices_from_hits(
                hits,
                hit,
                directions.astype(np.float32),
                ids[hit],
                flux[hit],
                backward[hit],
                backward[hit],
                flat,
            )
            flux_v = v.throughput
            arrive = v.wr  # toward where the photon came from
            model = np.full(len(hit), -1, np.int64)
            hair = v.kind == trace.KIND_HAIR
            model[hair] = shading.curve_model[v.item[hair]]
            key = pass_key(seed, sample_index, EVENT_KEY_OFFSET * (li + 1) + events + 1)
            # Camera connection of hair vertices after the photon's first event.
            if events >= 1:
                conn = np.nonzero(model == DUAL_INDEX)[0]
                if len(conn):
                    _connect(prepared, projection, film, v, conn, data, flux_v, arrive)
            events += 1
            if events >= max_events:
                break
            # Scatter: hair of models with a sampler, meshes (Lambert); the rest absorbs.
            u = uniforms(key, v.pixel, DIM_SCATTER, 5)
            new_dir = np.zeros((len(hit), 3))
            weight = np.zeros((len(hit), 3))
            back_event = np.zeros(len(hit), np.bool_)
            for index, m in enumerate(MODELS):
                if m.path.sample is None:
                    continue
                rows = np.nonzero(model == index)[0]
                if len(rows) == 0:
                    continue
                d, _, pdf, bwd = m.path.sample(
                    shading.data[index], v.item[rows], arrive[rows], v.tangent[rows], v.h[rows], u[rows, :4]
                )
                f = m.path.scatter(
                    shading.data[index], v.item[rows], arrive[rows], d, v.tangent[rows], v.h[rows]
                )
                cos = np.empty(len(rows))
                _cos_kernel(d, v.tangent[rows], cos)
                ok = (pdf > 0.0) & np.isfinite(pdf)
                w = np.where(ok[:, None], f * cos[:, None] / np.where(ok, pdf, 1.0)[:, None], 0.0)
                w = np.where(np.isfinite(w) & (w >= 0.0), w, 0.0)
                new_dir[rows] = d
                weight[rows] = w
                back_event[rows] = bwd
            mesh = np.nonzero(v.kind == trace.KIND_MESH)[0]
            if len(mesh):
                d = np.empty((len(mesh), 3))
                _mesh_scatter_kernel(v.normal[mesh], arrive[mesh], u[mesh, :2], d)
                new_dir[mesh] = d
                weight[mesh] = prepared.triangle_color[v.item[mesh]]
                back_event[mesh] = True
            flux_v = flux_v * weight
            backward_v = v.backward | back_event
            if events >= RR_START:
                q = np.minimum((flux_v / np.maximum(emitted[hit], 1e-300)).max(axis=1), 1.0)
                survive = u[:, 4] < q
                flux_v = np.where(survive[:, None], flux_v / np.where(q > 0, q, 1.0)[:, None], 0.0)
            alive = np.nonzero(np.any(flux_v > 0.0, axis=1))[0]
            if len(alive) == 0:
                break
            va = v.take(alive)
            own = np.where(va.kind == trace.KIND_HAIR, va.item, -1).astype(np.int32)
            directions = new_dir[alive]
            hits = trace_leaving(
                prepared.embree, va.origin, directions, own, va.radius, va.tangent, va.offset
            )
            ids = va.pixel
            emitted = emitted[hit][alive]
            flux = flux_v[alive]
            backward = backward_v[alive]


def _connect(prepared, projection, film, v, rows, data, flux, arrive):
    points = v.position[rows]
    n = len(rows)
    pixel = np.empty(n, np.int64)
    to_cam = np.zeros((n, 3))
    dist = np.zeros(n)
    importance = np.zeros(n)
    _project_kernel(
        points,
        projection.eye,
        projection.inv_rot,
        projection.forward,
        projection.params,
        projection.window,
        pixel,
        to_cam,
        dist,
        importance,
    )
    inside = np.nonzero(pixel >= 0)[0]
    if len(inside) == 0:
        return
    rows = rows[inside]
    f = np.zeros((len(rows), 3))
    _dual_connect_kernel(
        data.set_rows,
        data.rho,
        data.curve_set,
        np.ascontiguousarray(data.ms, np.float64),
        v.item[rows],
        arrive[rows],
        to_cam[inside],
        v.tangent[rows],
        v.backward[rows],
        f,
    )
    value = flux[rows] * f * importance[inside][:, None]
    live = np.nonzero(np.any(value > 0.0, axis=1))[0]
    if len(live) == 0:
        return
    rows, value = rows[live], value[live]
    sel = inside[live]
    seen = _visible(prepared, points[sel], v.radius[rows], v.item[rows], to_cam[sel], dist[sel])
    if not seen.any():
        return
    px = pixel[sel][seen]
    value = value[seen]
    bwd = v.backward[rows][seen]
    film.add("volumeDiffuse", px[bwd], value[bwd])
    film.add("volumeTransmission", px[~bwd], value[~bwd])
