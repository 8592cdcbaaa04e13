"""Photons from the scene's lights, scattered through the hair and off the meshes.

The random walk the light-side estimators share (``light_tracing``: camera connections;
``photon_map``: a map of the light arriving at the hair): photons leave each light, are
traced with the path tracer's geometry (``path.trace_leaving``) and scattered with each
model's own sampler and fiber function, meshes Lambertian, until Russian roulette or
``max_events`` ends them. The caller sees every vertex (``on_vertex``) before it scatters.

Emission (``count`` photons per light): distant lights from a disk across the scene's
bounding sphere, facing the light, less the parts of it from which no ray reaches the
scene (``photon_footprint``: the same density, fewer photons); dome and local lights
outside that sphere from points on the sphere, each drawing its direction with the
light's own sampler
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
from usdhair.integrators.path import SERIAL_ROWS, trace_leaving, vertices_from_hits
from usdhair.integrators.photon_footprint import FOOTPRINT_CELLS, disk_basis, footprint, photon_count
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
def _emit_kernel(light, key, first, centre, radius, cells, cell, origins, directions, flux):
    """Photon k: origin, direction and flux (zero flux: no photon). See the module doc."""
    n = origins.shape[0]
    n_chunks = (n + EMIT_CHUNK - 1) // EMIT_CHUNK
    for chunk in prange(n_chunks):
        wi = np.empty(3)  # work space once per chunk of photons, not once a photon
        weight = np.empty(3)
        for k in range(chunk * EMIT_CHUNK, min(n, (chunk + 1) * EMIT_CHUNK)):
            _emit_one(
                light, key, first, centre, radius, cells, cell, origins, directions, flux, k, wi, weight
            )


@njit(cache=True, fastmath=False)
def _emit_one(light, key, first, centre, radius, cells, cell, origins, directions, flux, k, wi, weight):
    """Photon k of ``_emit_kernel`` (``wi``, ``weight``: (3,) work space). A distant
    light's photons leave the disk, or the ``cells`` of its footprint when there are any
    (``photon_footprint``: cells of side ``cell`` on the square about the disk)."""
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
        ok, axis, across, up = disk_basis(light.frame[3, 0], light.frame[3, 1], light.frame[3, 2])
        if not ok:
            return
        ax, ay, az = axis
        bx, by, bz = across
        cx, cy, cz = up
        if cells.shape[0]:
            # A footprint cell picked by u0, the point in it by u0's remainder and u1.
            pick = u0 * cells.shape[0]
            j = min(int(pick), cells.shape[0] - 1)
            side = FOOTPRINT_CELLS
            dx = -radius + (cells[j] % side + min(pick - j, 1.0)) * cell
            dy = -radius + (cells[j] // side + u1) * cell
            area = cells.shape[0] * cell * cell
        else:
            # A point on the disk of the sphere's radius.
            r = radius * math.sqrt(u0)
            a = 2.0 * math.pi * u1
            dx, dy = r * math.cos(a), r * math.sin(a)
            area = math.pi * radius * radius
        px = centre[0] + dx * bx + dy * cx + 2.0 * radius * ax
        py = centre[1] + dx * by + dy * cy + 2.0 * radius * ay
        pz = centre[2] + dx * bz + dy * cz + 2.0 * radius * az
        lights_mod.sample_one(light, px, py, pz, u2, u3, wi, weight)
        cos = wi[0] * ax + wi[1] * ay + wi[2] * az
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


@njit(cache=True, fastmath=False)
def _compact_emitted(origins, directions, flux, origins32, directions32):
    """Move the photons with flux to the front (in order), their rays as the float32 Embree
    traces; returns how many there are."""
    n = 0
    for k in range(flux.shape[0]):
        if flux[k, 0] > 0.0 or flux[k, 1] > 0.0 or flux[k, 2] > 0.0:
            for c in range(3):
                origins32[n, c] = origins[k, c]
                directions32[n, c] = directions[k, c]
                flux[n, c] = flux[k, c]
            n += 1
    return n


UNIT_RADIANCE = np.ones(3, np.float32)


NO_CELLS = np.zeros(0, np.int64)


def emit(table, index, key, count, centre, radius, unit=False, scene=None):
    """The photons of light ``index`` that carry flux: origins and directions (float32,
    what the walk traces) and flux (float64). With ``unit`` the light's radiance is taken
    as (1, 1, 1): the flux per unit radiance, which a reader scales by the light's own.
    With ``scene``, a distant light emits only over its footprint on it
    (``photon_footprint``), at the density of ``count`` photons over the disk."""
    cells, cell = NO_CELLS, 0.0
    if scene is not None and int(table.kinds[index]) == lights_mod.DISTANT:
        found = footprint(scene, table.frames[index, 3], table.sizes[index, 0], centre, radius)
        if found is not None:
            cells, cell = found
            count = photon_count(count, cells, cell, radius)
    origins = np.zeros((count, 3))
    directions = np.zeros((count, 3))
    flux = np.zeros((count, 3))
    light = lights_mod.one_light(table, index)
    if unit:
        light = light._replace(radiance=UNIT_RADIANCE)
    _emit_kernel(
        light,
        key,
        np.int64(0),
        np.asarray(centre, np.float64),
        float(radius),
        cells,
        float(cell),
        origins,
        directions,
        flux,
    )
    origins32 = np.empty((count, 3), np.float32)
    directions32 = np.empty((count, 3), np.float32)
    n = _compact_emitted(origins, directions, flux, origins32, directions32)
    return origins32[:n], directions32[:n], flux[:n]


@njit(cache=True, fastmath=False)
def _mesh_scatter_rows(first, last, normal, arrive, u, out_dir):
    """Cosine-sampled reflection of rows first .. last - 1 on the side the photon came from
    (weight = albedo)."""
    n = np.empty(3)  # work space once per batch of rows, not once a row
    for k in range(first, last):
        side = normal[k, 0] * arrive[k, 0] + normal[k, 1] * arrive[k, 1] + normal[k, 2] * arrive[k, 2]
        sign = 1.0 if side >= 0.0 else -1.0
        for c in range(3):
            n[c] = sign * normal[k, c]
        cosine_hemisphere(n, u[k, 0], u[k, 1], out_dir[k])


@njit(cache=True, fastmath=False, parallel=True)
def _mesh_scatter_kernel(normal, arrive, u, out_dir):
    n = normal.shape[0]
    for chunk in prange((n + EMIT_CHUNK - 1) // EMIT_CHUNK):
        _mesh_scatter_rows(chunk * EMIT_CHUNK, min(n, (chunk + 1) * EMIT_CHUNK), normal, arrive, u, out_dir)


def _mesh_scatter(normal, arrive, u, out_dir):
    if len(normal) > SERIAL_ROWS:
        _mesh_scatter_kernel(normal, arrive, u, out_dir)
    else:
        _mesh_scatter_rows(0, len(normal), normal, arrive, u, out_dir)


def cosine_directions(normal, u, out):
    """Cosine-distributed directions about unit ``normal`` (K, 3) from ``u`` (K, 2)."""
    if len(normal):
        _cosine_kernel(np.ascontiguousarray(normal, np.float64), np.ascontiguousarray(u, np.float64), out)


@njit(cache=True, fastmath=False, parallel=True)
def _cosine_kernel(normal, u, out):
    for k in prange(normal.shape[0]):
        cosine_hemisphere(normal[k], u[k, 0], u[k, 1], out[k])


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
    prepared,
    lights,
    count,
    seed,
    sample_index,
    on_vertex,
    max_events=DEFAULT_MAX_EVENTS,
    flat=False,
    unit=False,
):
    """Emit ``count`` photons from each light in ``lights`` and walk them; ``on_vertex``
    (a ``PhotonVertex``) sees every hit before it scatters. ``unit``: the flux per unit
    radiance of each light (``emit``), so the paths do not depend on its radiance."""
    centre, radius = emitter_sphere(prepared)
    if not radius > 0.0 or count <= 0:
        return
    shading = prepared.shading
    for li in lights:
        base = KEY_STRIDE * (li + 1)
        origins, directions, flux = emit(
            prepared.lights,
            li,
            pass_key(seed, sample_index, base),
            int(count),
            centre,
            radius,
            unit,
            prepared.scene,
        )
        ids = np.arange(len(origins), dtype=np.int64)
        emitted = flux  # what Russian roulette compares each photon's flux with (never written)
        backward = np.zeros(len(origins), np.bool_)
        hits = trace.trace_primary(prepared.embree, origins, directions, 0.0, np.inf)
        events = 0
        while True:
            hit = np.nonzero(hits.kind != trace.KIND_MISS)[0]
            if len(hit) == 0:
                break
            back = backward[hit]
            v = vertices_from_hits(hits, hit, directions, ids[hit], flux[hit], back, back, flat)
            model = np.full(len(hit), -1, np.int64)
            hair = v.kind == trace.KIND_HAIR
            model[hair] = shading.curve_model[v.item[hair]]
            on_vertex(PhotonVertex(events, v, v.throughput, v.backward, model, li))
            events += 1
            if events >= max_events:
                break
            u = uniforms(pass_key(seed, sample_index, base + events), v.pixel, DIM_SCATTER, 5)
            new_dir, weight, back_event = _scatter(prepared, v, model, u)
            # Russian roulette and the survivors' next rays, in one pass over the vertices.
            n = len(hit)
            nxt = _Next(
                np.empty((n, 3)),
                np.empty(n, np.bool_),
                np.empty((n, 3)),
                np.empty(n, np.int64),
                np.empty((n, 3), np.float32),
                np.empty((n, 3)),
                np.empty(n),
                np.empty((n, 3)),
                np.empty((n, 3)),
                np.empty(n, np.int32),
            )
            alive = _survivors(
                v.throughput,
                weight,
                v.backward,
                back_event,
                emitted[hit],
                u[:, DIM_RR - DIM_SCATTER],
                events >= RR_START,
                v.pixel,
                new_dir,
                v.origin,
                v.radius,
                v.tangent,
                v.offset,
                v.kind,
                v.item,
                *nxt,
            )
            if alive == 0:
                break
            nxt = _Next(*(a[:alive] for a in nxt))
            directions = nxt.directions
            hits = trace_leaving(
                prepared.embree, nxt.origin, directions, nxt.own, nxt.radius, nxt.tangent, nxt.offset
            )
            ids, emitted, flux, backward = nxt.ids, nxt.emitted, nxt.flux, nxt.backward


class _Next(NamedTuple):
    """The photons that go on after an event, their state and next rays (``_survivors``)."""

    flux: np.ndarray  # (K, 3) float64
    backward: np.ndarray  # (K,) bool
    emitted: np.ndarray  # (K, 3) float64
    ids: np.ndarray  # (K,) int64
    directions: np.ndarray  # (K, 3) float32
    origin: np.ndarray  # (K, 3) float64
    radius: np.ndarray  # (K,) float64
    tangent: np.ndarray  # (K, 3) float64
    offset: np.ndarray  # (K, 3) float64
    own: np.ndarray  # (K,) int32: the fiber the ray leaves, -1 for a mesh


@njit(cache=True, fastmath=False)
def _survivors(
    throughput,
    weight,
    backward,
    back_event,
    emitted,
    u_rr,
    roulette,
    ids,
    new_dir,
    origin,
    radius,
    tangent,
    offset,
    kind,
    item,
    out_flux,
    out_backward,
    out_emitted,
    out_ids,
    out_directions,
    out_origin,
    out_radius,
    out_tangent,
    out_offset,
    out_own,
):
    """Flux after the event (``roulette``: Russian roulette, survival q = max_rgb of the
    flux over the emitted flux, ≤ 1, the survivors divided by q); the photons left with
    flux are written, in order, to the front of the ``out_`` arrays (their count returned)."""
    n = 0
    f = np.empty(3)  # one work vector for the whole batch
    for k in range(throughput.shape[0]):
        for c in range(3):
            f[c] = throughput[k, c] * weight[k, c]
        if roulette:
            q = max(
                f[0] / max(emitted[k, 0], 1e-300),
                f[1] / max(emitted[k, 1], 1e-300),
                f[2] / max(emitted[k, 2], 1e-300),
            )
            q = min(q, 1.0)
            survive = u_rr[k] < q
            for c in range(3):
                f[c] = f[c] / (q if q > 0 else 1.0) if survive else 0.0
        if not (f[0] > 0.0 or f[1] > 0.0 or f[2] > 0.0):
            continue
        for c in range(3):
            out_flux[n, c] = f[c]
            out_emitted[n, c] = emitted[k, c]
            out_directions[n, c] = new_dir[k, c]
            out_origin[n, c] = origin[k, c]
            out_tangent[n, c] = tangent[k, c]
            out_offset[n, c] = offset[k, c]
        out_backward[n] = backward[k] or back_event[k]
        out_ids[n] = ids[k]
        out_radius[n] = radius[k]
        out_own[n] = item[k] if kind[k] == trace.KIND_HAIR else -1
        n += 1
    return n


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
        # Every vertex of one model (the usual case): its arrays as they are, no gathers.
        every = len(rows) == n
        item, wr, tangent, h = (x if every else x[rows] for x in (v.item, arrive, v.tangent, v.h))
        d, sampled, pdf, bwd = m.path.sample(data, item, wr, tangent, h, u[rows, :4])
        if m.path.light_side_normalized:
            # Normalized on the light side: the arriving direction, not the drawn one.
            f = m.path.scatter(data, item, wr, d, tangent, h)
            _light_side_weight(f, d, tangent, pdf, rows, weight)
        else:
            # The sampler's f(drawn, arriving) cos / pdf, h on the arriving ray as measured
            # (f with the two swapped is another function for an asymmetric fiber: Chiang's).
            _sampled_weight(sampled, pdf, rows, weight)
        new_dir[rows] = d
        back_event[rows] = bwd
    mesh = np.nonzero(v.kind == trace.KIND_MESH)[0]
    if len(mesh):
        d = np.empty((len(mesh), 3))
        _mesh_scatter(v.normal[mesh], arrive[mesh], u[mesh, :2], d)
        new_dir[mesh] = d
        weight[mesh] = prepared.triangle_color[v.item[mesh]]
        back_event[mesh] = True
    return new_dir, weight, back_event


@njit(cache=True, fastmath=False)
def _light_side_weight(f, d, tangent, pdf, rows, weight):
    """weight[rows[j]] = f cos θ_d / pdf of sample j (0 without a density or where not
    finite and ≥ 0)."""
    for j in range(rows.shape[0]):
        ok = pdf[j] > 0.0 and pdf[j] < math.inf
        cos = longitudinal_cos(d[j], tangent[j])
        for c in range(3):
            w = f[j, c] * cos / pdf[j] if ok else 0.0
            weight[rows[j], c] = w if (w >= 0.0 and w < math.inf) else 0.0


@njit(cache=True, fastmath=False)
def _sampled_weight(sampled, pdf, rows, weight):
    """weight[rows[j]] = the sampler's own weight of sample j (0 as in ``_light_side_weight``)."""
    for j in range(rows.shape[0]):
        ok = pdf[j] > 0.0 and pdf[j] < math.inf
        for c in range(3):
            w = sampled[j, c] if ok else 0.0
            weight[rows[j], c] = w if (w >= 0.0 and w < math.inf) else 0.0
