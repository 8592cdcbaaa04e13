"""Photons from the scene's lights, scattered through the hair and off the meshes.

The random walk the light-side estimators share (``light_tracing``: camera connections;
``photon_map``: a map of the light arriving at the hair): photons leave each light, are
traced with the path tracer's geometry (``path.trace_leaving``) and scattered with each
model's own sampler and fiber function, meshes Lambertian, until Russian roulette or
``max_events`` ends them. The caller sees every vertex (``on_vertex``) before it scatters.

Emission (``count`` photons per light): distant lights from a disk across the scene's
bounding sphere, facing the light; dome and local lights outside that sphere from points
on the sphere, each drawing its direction with the light's own sampler
(``lights.sample_one``), flux = area · Li/pdf · cos / N. A local light inside the bounding
sphere cannot be reached that way: ``supported`` says so and the caller keeps dual
scattering for it.

Scattering: the sampler draws the outgoing direction given the arriving one (the artist
and physical samplers draw ωi given ωr; their lobes are symmetric in the two), and the
weight is f(arriving → outgoing) cos θ_out / pdf, with f the model's own (for the artist
set f′s_norm = f′s / max_rgb ρ(θ of the arriving light), the normalization the path
tracer uses with its light side). A photon that scattered backward (|φ| < π/2) or off a
mesh is marked ``backward`` (volumeDiffuse, as the path tracer files paths). Random
numbers are counter hashes of (seed, pass, light, event, photon).
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.embree import trace
from usdhair.integrators.path import trace_leaving, vertices_from_hits
from usdhair.integrators.sampling import cosine_hemisphere, pass_key, uniform, uniforms
from usdhair.rendering import lights as lights_mod
from usdhair.shading.frame import longitudinal_cos
from usdhair.shading.models import MODELS

DEFAULT_MAX_EVENTS = 64
RR_START = 3  # events before Russian roulette may end a photon
# Hash dimensions: emission (4) at event 0; per event scattering (4) and roulette (1).
DIM_EMIT = 0
DIM_SCATTER = 4
DIM_RR = 8
KEY_STRIDE = 1000  # light li, event e: pass_key(seed, pass, KEY_STRIDE * (li + 1) + e)


class PhotonVertex(NamedTuple):
    """The photons at one event, before they scatter there."""

    events: int  # events each of them had before this one
    vertices: object  # path.Vertices of the hits (``wr``: toward where the photon came from)
    flux: np.ndarray  # (K, 3) float64
    backward: np.ndarray  # (K,) bool: an earlier event scattered backward or off a mesh
    model: np.ndarray  # (K,) int64: the hit curve's model (MODELS index), -1: mesh or none
    light: int  # the light the photons came from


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


def emitter_sphere(prepared):
    """``scene_sphere`` of the prepared scene, computed once per Prepared (every pass and
    every map of the frame emits from it)."""
    if prepared.ms_sphere is None:
        prepared.ms_sphere = scene_sphere(prepared.scene)
    return prepared.ms_sphere


def supported(table, index, centre, radius):
    """Whether light ``index`` can be emitted toward the scene (local lights outside it)."""
    kind = int(table.kinds[index])
    if kind in (lights_mod.DISTANT, lights_mod.DOME):
        return True
    position = table.frames[index, 0].astype(np.float64)
    extent = float(np.abs(table.sizes[index]).max()) * float(np.abs(table.frames[index, 1:]).max())
    return float(np.linalg.norm(position - centre)) > radius + extent


EMIT_CHUNK = 256  # photons per parallel task of the emission


@njit(cache=True, fastmath=False, parallel=True)
def _emit_kernel(light, key, first, centre, radius, origins, directions, flux):
    """Photon k: origin, direction and flux (zero flux: no photon). See the module doc."""
    n = origins.shape[0]
    n_chunks = (n + EMIT_CHUNK - 1) // EMIT_CHUNK
    for chunk in prange(n_chunks):
        wi = np.empty(3)  # work space once per chunk of photons, not once a photon
        weight = np.empty(3)
        for k in range(chunk * EMIT_CHUNK, min(n, (chunk + 1) * EMIT_CHUNK)):
            _emit_one(light, key, first, centre, radius, origins, directions, flux, k, wi, weight)


@njit(cache=True, fastmath=False)
def _emit_one(light, key, first, centre, radius, origins, directions, flux, k, wi, weight):
    """Photon k of ``_emit_kernel`` (``wi``, ``weight``: (3,) work space)."""
    n = origins.shape[0]
    inv_n = 1.0 / n
    kind = light.kind
    u0 = uniform(key, first + k, DIM_EMIT)
    u1 = uniform(key, first + k, DIM_EMIT + 1)
    u2 = uniform(key, first + k, DIM_EMIT + 2)
    u3 = uniform(key, first + k, DIM_EMIT + 3)
    for c in range(3):
        flux[k, c] = 0.0
    if kind == lights_mod.DISTANT:
        ax, ay, az = light.frame[3, 0], light.frame[3, 1], light.frame[3, 2]
        an = math.sqrt(ax * ax + ay * ay + az * az)
        if not an > 0.0:
            return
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
        return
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


def cosine_directions(normal, u, out):
    """Cosine-distributed directions about unit ``normal`` (K, 3) from ``u`` (K, 2)."""
    if len(normal):
        _cosine_kernel(np.ascontiguousarray(normal, np.float64), np.ascontiguousarray(u, np.float64), out)


@njit(cache=True, fastmath=False, parallel=True)
def _cosine_kernel(normal, u, out):
    for k in prange(normal.shape[0]):
        cosine_hemisphere(normal[k], u[k, 0], u[k, 1], out[k])


@njit(cache=True, fastmath=False, parallel=True)
def _cos_kernel(w, tangent, out):
    for k in prange(w.shape[0]):
        out[k] = longitudinal_cos(w[k], tangent[k])


def unoccluded(prepared, points, radius, own, directions, dist):
    """Nothing (hair or mesh) between each point and ``dist`` along ``directions``; the
    point's own fiber (``own``, -1: none) ignored, as the path tracer's NEE does."""
    scale = np.maximum(np.abs(points).max(axis=1), 1.0) * 1e-5
    origin = points + directions * (radius * 1e-2 + scale)[:, None]
    tfar = np.where(np.isfinite(dist), np.maximum(dist * (1.0 - 1e-4), 0.0), np.inf).astype(np.float32)
    opaque = np.zeros((1, 2, 3))
    result = trace.shadow_paths(
        prepared.embree,
        origin.astype(np.float32),
        directions.astype(np.float32),
        tfar,
        own.astype(np.int32),
        np.zeros(1, np.int32),
        opaque,
        opaque,
        -20.0,
        ribbons=False,
    )
    return ~result.blocked & (result.n_cross == 0)


def trace_photons(
    prepared, lights, count, seed, sample_index, on_vertex, max_events=DEFAULT_MAX_EVENTS, flat=False
):
    """Emit ``count`` photons from each light in ``lights`` and walk them; ``on_vertex``
    (a ``PhotonVertex``) sees every hit before it scatters."""
    centre, radius = emitter_sphere(prepared)
    if not radius > 0.0 or count <= 0:
        return
    shading = prepared.shading
    for li in lights:
        base = KEY_STRIDE * (li + 1)
        origins, directions, flux = emit(
            prepared.lights, li, pass_key(seed, sample_index, base), int(count), centre, radius
        )
        ids = np.arange(len(origins), dtype=np.int64)
        emitted = flux.copy()  # what Russian roulette compares each photon's flux with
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
            model = np.full(len(hit), -1, np.int64)
            hair = v.kind == trace.KIND_HAIR
            model[hair] = shading.curve_model[v.item[hair]]
            on_vertex(PhotonVertex(events, v, v.throughput, v.backward, model, li))
            events += 1
            if events >= max_events:
                break
            u = uniforms(pass_key(seed, sample_index, base + events), v.pixel, DIM_SCATTER, 5)
            new_dir, weight, back_event = _scatter(prepared, v, model, u)
            flux_v = v.throughput * weight
            backward_v = v.backward | back_event
            if events >= RR_START:
                q = np.minimum((flux_v / np.maximum(emitted[hit], 1e-300)).max(axis=1), 1.0)
                survive = u[:, DIM_RR - DIM_SCATTER] < q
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


def _scatter(prepared, v, model, u):
    """Outgoing direction, weight and backward flag of each vertex (zero weight: absorbed)."""
    shading = prepared.shading
    n = len(model)
    new_dir = np.zeros((n, 3))
    weight = np.zeros((n, 3))
    back_event = np.zeros(n, np.bool_)
    arrive = v.wr
    for index, m in enumerate(MODELS):
        if m.path.sample is None:
            continue
        rows = np.nonzero(model == index)[0]
        if len(rows) == 0:
            continue
        data = shading.data[index]
        d, sampled, pdf, bwd = m.path.sample(
            data, v.item[rows], arrive[rows], v.tangent[rows], v.h[rows], u[rows, :4]
        )
        ok = (pdf > 0.0) & np.isfinite(pdf)
        if m.path.light_side_normalized:
            # Normalized on the light side: the arriving direction, not the drawn one.
            f = m.path.scatter(data, v.item[rows], arrive[rows], d, v.tangent[rows], v.h[rows])
            cos = np.empty(len(rows))
            _cos_kernel(d, v.tangent[rows], cos)
            w = np.where(ok[:, None], f * cos[:, None] / np.where(ok, pdf, 1.0)[:, None], 0.0)
        else:
            # The sampler's f(drawn, arriving) cos / pdf, h on the arriving ray as measured
            # (f with the two swapped is another function for an asymmetric fiber: Chiang's).
            w = np.where(ok[:, None], sampled, 0.0)
        weight[rows] = np.where(np.isfinite(w) & (w >= 0.0), w, 0.0)
        new_dir[rows] = d
        back_event[rows] = bwd
    mesh = np.nonzero(v.kind == trace.KIND_MESH)[0]
    if len(mesh):
        d = np.empty((len(mesh), 3))
        _mesh_scatter_kernel(v.normal[mesh], arrive[mesh], u[mesh, :2], d)
        new_dir[mesh] = d
        weight[mesh] = prepared.triangle_color[v.item[mesh]]
        back_event[mesh] = True
    return new_dir, weight, back_event
