"""Path-traced reference integrator: the ground truth dual scattering is measured against.

Unidirectional path tracing from the camera with next-event estimation (NEE) at every
vertex, hair treated as opaque scattering geometry (the fiber's far-field scattering
function replaces any interior transport, as in pbrt and Cycles), ``max_bounces``
scattering events at most and Russian roulette on the path throughput.

One sample pass (``render_pass``) is a wavefront, like the default integrator's:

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

Scattering functions per vertex (the cosine and frame conventions are docs/model.md's):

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

Each hair vertex is shaded through its curve's model in the registry
(``usdhair.shading.models``, the ``PathKernels`` of ``usdhair.shading.interface``); the
normalized artist set is sampled by ``usdhair.shading.artist.artist_sample``.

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
bounces only add (non-negative) contributions, pixel for pixel; with checkpoints
(``RenderSession.render(PathIntegrator(), checkpoint=...)``, ``usdhair.integrators.checkpoint``)
N passes in one go and k passes, a checkpoint, then N − k passes give bit-identical films.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass

import numpy as np
from numba import njit, prange

from usdhair.embree import trace
from usdhair.integrators.sampling import cosine_hemisphere, pass_key, uniform, uniforms
from usdhair.rendering import film as film_mod
from usdhair.rendering import lights as lights_mod
from usdhair.rendering.options import Timer
from usdhair.shading import models
from usdhair.shading.frame import fiber_angles, longitudinal_cos
from usdhair.shading.lobes import PI
from usdhair.shading.models import MODELS, NO_MODEL

HALF_PI = 0.5 * math.pi

DEFAULT_MAX_BOUNCES = 16
DEFAULT_RR_START = 3
# Any spp that is not a perfect square makes CameraModel use its R2 sequence, whose pass
# s does not depend on the total: a reference can be continued to any sample count.
PROGRESSIVE_PATTERN_SPP = 2

# Film components of paths past the camera's vertex, by index (film.COMPONENTS order); the
# camera's vertex fills its model's own (shading.interface.PathKernels.components).
C_VOLUME_DIFFUSE = film_mod.COMPONENTS.index("volumeDiffuse")
C_VOLUME_TRANSMISSION = film_mod.COMPONENTS.index("volumeTransmission")
C_DIFFUSE = film_mod.COMPONENTS.index("diffuse")
N_FILM = len(film_mod.COMPONENTS)

# What scatters at a vertex: a hair's model (index into shading.models.MODELS), NO_MODEL, or:
MESH = -2

# Hits of the camera's own fiber within this many radii / sin(ray, fiber) of a bounce
# ray's origin are its own tube (entry/exit of the fiber it leaves); the sine is floored
# so a ray along its fiber still skips a bounded distance (40 radii).
SELF_CHORD_RADII = 2.0
SELF_MIN_SINE = 0.05
SELF_SKIP_ATTEMPTS = 3
# Hash-RNG dimensions per bounce: continuation (4), Russian roulette (1), then two per light.
DIM_BOUNCE = 0
DIM_RR = 4
DIM_LIGHT = 8


@dataclass
class PathOptions:
    max_bounces: int = DEFAULT_MAX_BOUNCES  # scattering events per path (0: black, 1: direct)
    rr_start: int = DEFAULT_RR_START  # events before Russian roulette may end a path
    mis: bool = True  # light + BSDF sampling, power heuristic (False: NEE only)

    def __post_init__(self):
        if int(self.max_bounces) < 0:
            raise ValueError("max_bounces must be at least 0")
        if int(self.rr_start) < 1:
            raise ValueError("rr_start must be at least 1")
        self.max_bounces = int(self.max_bounces)
        self.rr_start = int(self.rr_start)
        self.mis = bool(self.mis)


@njit(cache=True, fastmath=False, parallel=True)
def _light_kernel(key, pixels, first_dim, light, points, wi, dist, weight):
    """``lights.sample_light`` with its two numbers drawn here (one kernel launch, not two)."""
    for k in prange(points.shape[0]):
        u0 = uniform(key, pixels[k], first_dim)
        u1 = uniform(key, pixels[k], first_dim + 1)
        dist[k] = lights_mod.sample_one(
            light, points[k, 0], points[k, 1], points[k, 2], u0, u1, wi[k], weight[k]
        )


def sample_light(table, index, points, key, pixels, first_dim):
    """Like ``lights.sample_light`` (wi, dist, weight float32) with hash-RNG numbers."""
    n = len(points)
    wi = np.zeros((n, 3), np.float32)
    dist = np.zeros(n, np.float32)
    weight = np.zeros((n, 3), np.float32)
    if n:
        _light_kernel(
            key,
            pixels,
            first_dim,
            lights_mod.one_light(table, index),
            np.ascontiguousarray(points, np.float32),
            wi,
            dist,
            weight,
        )
    return wi, dist, weight


# --- per-vertex kernels: what every model shares; the models' own are in usdhair.shading --------
@njit(cache=True, fastmath=False)  # cheap per vertex: a parallel launch costs more
def _add_lobes(acc, rows, component, lobes, wi, tangent, throughput, li_weight):
    """The camera's vertices ``rows``: ``throughput · f · cos θi · Li/pdf`` of one light per
    lobe j into film component ``component[j]`` (``lobes`` (len(rows), n, 3))."""
    for j in range(rows.shape[0]):
        k = rows[j]
        cos = longitudinal_cos(wi[k], tangent[k])
        for x in range(lobes.shape[1]):
            for c in range(3):
                acc[k, component[x], c] += throughput[k, c] * lobes[j, x, c] * cos * li_weight[k, c]


@njit(cache=True, fastmath=False)  # cheap per vertex: a parallel launch costs more
def _add_scattered(acc, rows, f, wi, wr, tangent, throughput, li_weight, first_mesh, backward):
    """Later hair vertices ``rows``: ``throughput · f cos θi · Li/pdf`` into the path's
    component (diffuse after a mesh at the camera, else volumeDiffuse when an event after
    the first, this one included, scattered backward, else volumeTransmission)."""
    for j in range(rows.shape[0]):
        k = rows[j]
        cos = longitudinal_cos(wi[k], tangent[k])
        _, _, phi = fiber_angles(wi[k], wr[k], tangent[k])
        if first_mesh[k]:
            component = C_DIFFUSE
        elif backward[k] or abs(phi) < HALF_PI:
            component = C_VOLUME_DIFFUSE
        else:
            component = C_VOLUME_TRANSMISSION
        for c in range(3):
            acc[k, component, c] += throughput[k, c] * (f[j, c] * cos) * li_weight[k, c]


@njit(cache=True, fastmath=False)  # cheap per vertex: a parallel launch costs more
def _add_mesh(acc, rows, wi, normal, item, tri_color, throughput, li_weight, first, first_mesh):
    """Mesh vertices ``rows``: Lambert with the triangle's color. A mesh reflection turns
    the light back: volumeDiffuse, unless the camera saw a mesh (diffuse)."""
    for j in range(rows.shape[0]):
        k = rows[j]
        cos = max(wi[k, 0] * normal[k, 0] + wi[k, 1] * normal[k, 1] + wi[k, 2] * normal[k, 2], 0.0)
        color = tri_color[item[k]]
        component = C_DIFFUSE if (first or first_mesh[k]) else C_VOLUME_DIFFUSE
        for c in range(3):
            acc[k, component, c] += throughput[k, c] * (color[c] / PI * cos) * li_weight[k, c]


@njit(cache=True, fastmath=False)  # cheap per vertex: a parallel launch costs more
def _mesh_sample(rows, normal, item, tri_color, u, wi_out, weight_out, pdf_out, backward_out):
    """Cosine-sampled continuation of mesh vertices ``rows``."""
    for j in range(rows.shape[0]):
        k = rows[j]
        cosine_hemisphere(normal[k], u[k, 0], u[k, 1], wi_out[k])
        color = tri_color[item[k]]
        for c in range(3):
            weight_out[k, c] = color[c]  # (color/π) cos / (cos/π)
        backward_out[k] = True
        pdf_out[k] = (
            max(wi_out[k, 0] * normal[k, 0] + wi_out[k, 1] * normal[k, 1] + wi_out[k, 2] * normal[k, 2], 0.0)
            / PI
        )


@njit(cache=True, fastmath=False)  # cheap per vertex: a parallel launch costs more
def _mesh_pdf(rows, normal, wi, out):
    for j in range(rows.shape[0]):
        k = rows[j]
        out[k] = max(wi[k, 0] * normal[k, 0] + wi[k, 1] * normal[k, 1] + wi[k, 2] * normal[k, 2], 0.0) / PI


@njit(cache=True, fastmath=False)  # cheap per vertex: a parallel launch costs more
def _checked_samples(weight, pdf):
    """Samples with a weight that is not finite and ≥ 0, or a pdf not in (0, ∞), are no sample."""
    for k in range(weight.shape[0]):
        for c in range(3):
            if not (weight[k, c] >= 0.0 and weight[k, c] < math.inf):
                for cc in range(3):
                    weight[k, cc] = 0.0
                break
        if not (pdf[k] > 0.0 and pdf[k] < math.inf):
            pdf[k] = 0.0
            for c in range(3):
                weight[k, c] = 0.0


# --- multiple importance sampling --------------------------------------------------------------
@njit(cache=True, fastmath=False, parallel=True)
def _light_pdf_kernel(position, wi, weight, light):
    """p_light of each light sample's direction (0 where the sample carries nothing)."""
    out = np.zeros(position.shape[0])
    for k in prange(position.shape[0]):
        if weight[k, 0] == 0.0 and weight[k, 1] == 0.0 and weight[k, 2] == 0.0:
            continue
        le = np.empty(3)
        _, out[k] = lights_mod.hit_one(
            light, position[k, 0], position[k, 1], position[k, 2], wi[k, 0], wi[k, 1], wi[k, 2], le
        )
    return out


@njit(cache=True, fastmath=False)  # cheap per vertex: a parallel launch costs more
def _mis_scale(weight, p_light, p_bsdf):
    """Scale each light sample's weight by its power-heuristic MIS weight
    p_light² / (p_light² + p_bsdf²) (Veach & Guibas 1995, β = 2), in place."""
    for k in range(weight.shape[0]):
        if not p_light[k] > 0.0:
            continue  # direction the BSDF strategy never counts for this light
        pb = p_bsdf[k]
        if not (pb > 0.0 and pb < math.inf):
            continue
        a = p_light[k] * p_light[k]
        w = a / (a + pb * pb)
        for c in range(3):
            weight[k, c] *= w


@njit(cache=True, fastmath=False, parallel=True)
def _emission_kernel(position, wi, pdf_bsdf, hit_t, light, li_weight, seen):
    """BSDF-sampled rays that reach one light before any hair or mesh (``hit_t``: the bounce
    ray's closest hit, inf on a miss): add Le · w / p_bsdf to ``li_weight``, w the power
    heuristic p_bsdf² / (p_bsdf² + p_light²), and mark them ``seen``."""
    for k in prange(position.shape[0]):
        pb = pdf_bsdf[k]
        if not pb > 0.0:
            continue
        le = np.empty(3)
        t, p_light = lights_mod.hit_one(
            light, position[k, 0], position[k, 1], position[k, 2], wi[k, 0], wi[k, 1], wi[k, 2], le
        )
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
    """The shading table (``usdhair.shading.models``) as the vertex kernels read it."""

    table: models.ShadingTable
    tri_color: np.ndarray  # (T, 3) float32, at least one row
    components: tuple  # per model: film indices of its path lobes

    @classmethod
    def from_prepared(cls, prepared):
        tri = prepared.triangle_color
        tri = np.zeros((1, 3), np.float32) if len(tri) == 0 else np.ascontiguousarray(tri, np.float32)
        components = tuple(
            np.array([film_mod.COMPONENTS.index(name) for name in model.path.components], np.int64)
            for model in MODELS
        )
        return cls(prepared.shading, tri, components)

    def vertex_model(self, kind, item):
        """What scatters at each hit: MESH, a model index (``MODELS``) or NO_MODEL."""
        out = np.full(len(kind), NO_MODEL, np.int8)
        out[kind == trace.KIND_MESH] = MESH
        hair = np.nonzero(kind == trace.KIND_HAIR)[0]
        if len(hair):
            out[hair] = self.table.curve_model[item[hair]]
        return out

    def continues(self, vertex_model):
        """Vertices whose paths go on past the camera's vertex: meshes and models with a sampler."""
        out = vertex_model == MESH
        for index, model in enumerate(MODELS):
            if model.path.sample is not None:
                out |= vertex_model == index
        return out

    def add_direct(self, v, vertex_model, wi, li_weight, visible, first, acc):
        """One light's ``throughput · f · cos θi · Li/pdf`` at every visible vertex into
        ``acc`` (K, N_FILM, 3): the model's own lobes at the camera's vertex (``first``),
        the function it continues with later."""
        active = visible & np.any(li_weight != 0.0, axis=1)
        rows = np.nonzero(active & (vertex_model == MESH))[0]
        if len(rows):
            _add_mesh(
                acc, rows, wi, v.normal, v.item, self.tri_color, v.throughput, li_weight, first, v.first_mesh
            )
        for index, model in enumerate(MODELS):
            if not (first or model.path.scatter is not None):
                continue
            rows = np.nonzero(active & (vertex_model == index))[0]
            if len(rows) == 0:
                continue
            args = (self.table.data[index], v.item[rows], wi[rows], v.wr[rows], v.tangent[rows], v.h[rows])
            if first:
                _add_lobes(
                    acc,
                    rows,
                    self.components[index],
                    model.path.lobes(*args),
                    wi,
                    v.tangent,
                    v.throughput,
                    li_weight,
                )
            else:
                _add_scattered(
                    acc,
                    rows,
                    model.path.scatter(*args),
                    wi,
                    v.wr,
                    v.tangent,
                    v.throughput,
                    li_weight,
                    v.first_mesh,
                    v.backward,
                )

    def sample(self, v, vertex_model, key):
        """Each vertex's continuation: (wi, weight f cos θi / pdf, backward event, the
        Russian-roulette number, the solid-angle pdf; 0: no sample)."""
        n = len(vertex_model)
        u = uniforms(key, v.pixel, DIM_BOUNCE, DIM_RR - DIM_BOUNCE + 1)  # continuation, then roulette
        u_rr = u[:, DIM_RR - DIM_BOUNCE]
        wi = -v.wr
        weight = np.zeros((n, 3))
        pdf = np.zeros(n)
        backward = np.zeros(n, np.bool_)
        rows = np.nonzero(vertex_model == MESH)[0]
        if len(rows):
            _mesh_sample(rows, v.normal, v.item, self.tri_color, u, wi, weight, pdf, backward)
        for index, model in enumerate(MODELS):
            if model.path.sample is None:
                continue
            rows = np.nonzero(vertex_model == index)[0]
            if len(rows):
                wi[rows], weight[rows], pdf[rows], backward[rows] = model.path.sample(
                    self.table.data[index], v.item[rows], v.wr[rows], v.tangent[rows], v.h[rows], u[rows]
                )
        _checked_samples(weight, pdf)
        return wi, weight, backward, u_rr, pdf

    def pdf(self, v, vertex_model, wi, where):
        """Solid-angle density with which ``sample`` draws ``wi``, at the vertices ``where``
        (0 elsewhere and for models whose paths end)."""
        out = np.zeros(len(vertex_model))
        rows = np.nonzero(where & (vertex_model == MESH))[0]
        if len(rows):
            _mesh_pdf(rows, v.normal, wi, out)
        for index, model in enumerate(MODELS):
            if model.path.pdf is None:
                continue
            rows = np.nonzero(where & (vertex_model == index))[0]
            if len(rows):
                out[rows] = model.path.pdf(
                    self.table.data[index], v.item[rows], wi[rows], v.wr[rows], v.tangent[rows], v.h[rows]
                )
        return out


@dataclass
class Vertices:
    """Alive paths (compact): their pixel, throughput, classification, and current hit."""

    pixel: np.ndarray  # (K,) int64
    throughput: np.ndarray  # (K, 3) float64
    first_mesh: np.ndarray  # (K,) bool: the camera saw a mesh
    backward: np.ndarray  # (K,) bool: an event after the first scattered backward
    kind: np.ndarray
    item: np.ndarray
    h: np.ndarray
    position: np.ndarray  # (K, 3) float64: the hit, where lights are sampled from
    origin: np.ndarray  # (K, 3) float64: where NEE and bounce rays leave
    offset: np.ndarray  # (K, 3) float64: hair: the hit's offset from the fiber axis
    tangent: np.ndarray  # float64
    normal: np.ndarray  # float64
    radius: np.ndarray  # float64
    wr: np.ndarray  # (K, 3) float64, toward the previous vertex

    def take(self, sel):
        return Vertices(**{name: value[sel] for name, value in self.__dict__.items()})


def _offset_scale(position):
    return np.maximum(np.abs(position).max(axis=1), 1.0) * 1e-5


# Batches up to this many rows run on one thread: a parallel launch costs more than the
# whole batch (on a busy machine one waits milliseconds for the second thread).
SERIAL_ROWS = 4096


@njit(cache=True, fastmath=False)
def _vertex_row(
    j,
    sel,
    directions,
    hits,
    round_offsets,
    kind,
    item,
    h,
    position,
    origin,
    offset,
    tangent,
    normal,
    radius,
    wr,
):
    """Row j of a ``Vertices`` from hit ``sel[j]``, every field at once (no per-field
    gather and float64 copy): where the rays start (hair at the hit itself, the rays skip
    the fiber's own tube, ``trace_leaving``; meshes a little above the face) and, for round
    tubes, the hit's offset from the axis r·normal (flat ribbons: ``_flat_offsets``)."""
    r = sel[j]
    kind[j] = hits.kind[r]
    item[j] = hits.item[r]
    h[j] = hits.h[r]
    radius[j] = hits.radius[r]
    p0, p1, p2 = float(hits.position[r, 0]), float(hits.position[r, 1]), float(hits.position[r, 2])
    # _offset_scale(position) * 10, in numpy's order of operations (the same bits)
    scale = max(max(abs(p0), abs(p1), abs(p2)), 1.0) * 1e-5 * 10.0
    hair = hits.kind[r] == trace.KIND_HAIR
    for c in range(3):
        p = float(hits.position[r, c])
        n = float(hits.normal[r, c])
        position[j, c] = p
        origin[j, c] = p if hair else p + n * scale
        tangent[j, c] = hits.tangent[r, c]
        normal[j, c] = n
        wr[j, c] = -float(directions[r, c])
        if round_offsets:
            offset[j, c] = radius[j] * n


@njit(cache=True, fastmath=False, parallel=True)
def _vertex_kernel(
    sel, directions, hits, round_offsets, kind, item, h, position, origin, offset, tangent, normal, radius, wr
):
    for j in prange(sel.shape[0]):
        _vertex_row(
            j,
            sel,
            directions,
            hits,
            round_offsets,
            kind,
            item,
            h,
            position,
            origin,
            offset,
            tangent,
            normal,
            radius,
            wr,
        )


@njit(cache=True, fastmath=False)
def _vertex_kernel_serial(
    sel, directions, hits, round_offsets, kind, item, h, position, origin, offset, tangent, normal, radius, wr
):
    for j in range(sel.shape[0]):
        _vertex_row(
            j,
            sel,
            directions,
            hits,
            round_offsets,
            kind,
            item,
            h,
            position,
            origin,
            offset,
            tangent,
            normal,
            radius,
            wr,
        )


def _flat_offsets(hits, sel, wr):
    """hit − fiber axis of flat ribbons: h·r·b with b = D × T, the direction along which
    trace measures h (round tubes: r·normal, ``_vertex_kernel``)."""
    radius = hits.radius[sel].astype(np.float64)[:, None]
    b = np.cross(-wr, hits.tangent[sel].astype(np.float64))
    b /= np.maximum(np.linalg.norm(b, axis=1), 1e-30)[:, None]
    return hits.h[sel].astype(np.float64)[:, None] * radius * b


def vertices_from_hits(hits, sel, directions, pixel, throughput, first_mesh, backward, flat):
    """The ``Vertices`` of hits ``sel`` (indices) of rays ``directions``, carrying the
    paths' ``pixel``, ``throughput``, ``first_mesh`` and ``backward`` as given."""
    sel = np.ascontiguousarray(sel, np.int64)
    k = len(sel)
    v = Vertices(
        pixel=pixel,
        throughput=throughput,
        first_mesh=first_mesh,
        backward=backward,
        kind=np.empty(k, hits.kind.dtype),
        item=np.empty(k, hits.item.dtype),
        h=np.empty(k),
        position=np.empty((k, 3)),
        origin=np.empty((k, 3)),
        offset=np.empty((k, 3)),
        tangent=np.empty((k, 3)),
        normal=np.empty((k, 3)),
        radius=np.empty(k),
        wr=np.empty((k, 3)),
    )
    if k:
        (_vertex_kernel if k > SERIAL_ROWS else _vertex_kernel_serial)(
            sel,
            directions,
            hits,
            not flat,
            v.kind,
            v.item,
            v.h,
            v.position,
            v.origin,
            v.offset,
            v.tangent,
            v.normal,
            v.radius,
            v.wr,
        )
    if flat:
        v.offset = _flat_offsets(hits, sel, v.wr)
    return v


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
    origins = np.ascontiguousarray(origins, np.float32)
    directions = np.ascontiguousarray(directions, np.float32)
    exit_t, sine = _exit_distance(directions.astype(np.float64), own_tangent, own_offset, own_radius)
    hair = own_item >= 0
    tnear = np.where(hair, exit_t * 1.001 + 1e-3 * own_radius, 0.0).astype(np.float32)
    hits = trace.trace_primary(embree, origins, directions, tnear, np.inf)
    limit = (SELF_CHORD_RADII / np.maximum(sine, SELF_MIN_SINE) + 1.0) * own_radius
    for attempt in range(SELF_SKIP_ATTEMPTS + 1):
        own = np.nonzero(hair & (hits.kind == trace.KIND_HAIR) & (hits.item == own_item) & (hits.t <= limit))[
            0
        ]
        if len(own) == 0:
            break
        if attempt == SELF_SKIP_ATTEMPTS:
            hits.kind[own] = trace.KIND_MISS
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
    live = np.any(weight > 0, axis=1)
    if not live.any():
        return live
    hair = vertices.kind == trace.KIND_HAIR
    origin = vertices.origin.copy()
    scale = _offset_scale(origin[hair])
    origin[hair] += wi[hair] * (vertices.radius[hair] * 1e-2 + scale)[:, None]
    tfar = np.where(live, np.maximum(dist * (1.0 - 1e-4), 0.0), 0.0).astype(np.float32)
    exclude = np.where(hair, vertices.item, -1).astype(np.int32)
    opaque = np.zeros((1, 2, 3))  # log(af) = log(1e-30) per crossing: the first one stops the ray
    # ribbons=False: the camera BVH, the very geometry bounce rays hit (shadow ribbons face
    # the ray origin, so near a fiber their silhouette differs from the tube's).
    result = trace.shadow_paths(
        prepared.embree,
        origin.astype(np.float32),
        wi,
        tfar,
        exclude,
        np.zeros(1, np.int32),
        opaque,
        opaque,
        -20.0,
        ribbons=False,
    )
    return live & ~result.blocked & (result.n_cross == 0)


def _add_to_film(film, pixel, acc):
    for c, name in enumerate(film_mod.COMPONENTS):
        rows = np.nonzero(np.any(acc[:, c] != 0.0, axis=1))[0]
        if len(rows):
            film.add_unique(name, pixel[rows], acc[rows, c])


class PathIntegrator:
    """The path tracer behind the integrator protocol (``usdhair.integrators.base``)."""

    name = "path"
    resumable = True  # the camera's progressive pattern: pass s does not depend on the total

    def __init__(self, options: PathOptions | None = None):
        self.options = options or PathOptions()

    def settings(self):
        return asdict(self.options)

    def checkpoint_defaults(self):
        return {"mis": False}  # checkpoints from before MIS existed were rendered with NEE only

    def render_pass(self, prepared, camera_model, film, sample_index, options, stats):
        render_pass(prepared, camera_model, film, sample_index, options, stats, self.options)

    def summary(self, stats):
        return {
            "integrator": self.name,
            "bounce_rays": stats.bounce_rays,
            "max_throughput": stats.max_throughput,
            **asdict(self.options),
        }


def render_pass(prepared, camera_model, film, sample_index, options, stats, path_options):
    """Trace one path per pixel (pass ``sample_index``) and add its light into ``film``.

    ``options``: the session's RenderOptions (``seed``, ``curve_shape``)."""
    po = path_options
    seed = int(options.seed)
    rays = camera_model.generate(sample_index, PROGRESSIVE_PATTERN_SPP, seed)
    with Timer(stats, "trace"):
        hits = trace.trace_primary(prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
    stats.camera_rays += len(rays.origins)
    hit_pixels = np.nonzero(hits.kind != trace.KIND_MISS)[0]
    film.add_coverage(hit_pixels, hits.t[hit_pixels] * rays.depth_scale[hit_pixels])
    n_lights = len(prepared.lights)
    if len(hit_pixels) == 0 or n_lights == 0 or po.max_bounces == 0:
        return
    shading = _Shading.from_prepared(prepared)
    k = len(hit_pixels)
    flat = options.curve_shape == "flat"
    v = vertices_from_hits(
        hits,
        hit_pixels,
        rays.directions,
        hit_pixels.astype(np.int64),
        np.ones((k, 3)),
        hits.kind[hit_pixels] == trace.KIND_MESH,
        np.zeros(k, bool),
        flat,
    )
    table = prepared.lights
    mis_lights = [li for li in range(n_lights) if po.mis and lights_mod.mis_eligible(table, li)]
    mis_set = set(mis_lights)
    for bounce in range(po.max_bounces):
        first = bounce == 0
        model = shading.vertex_model(v.kind, v.item)
        scatters = (model != NO_MODEL) if first else shading.continues(model)
        if not scatters.all():
            v = v.take(scatters)
            model = model[scatters]
        if len(model) == 0:
            break
        key = pass_key(seed, sample_index, bounce)
        acc = np.zeros((len(model), N_FILM, 3))
        for li in range(n_lights):
            with Timer(stats, "lights"):
                wi, dist, weight = sample_light(
                    prepared.lights, li, v.position, key, v.pixel, DIM_LIGHT + 2 * li
                )
            with Timer(stats, "shadow"):
                visible = _visible(prepared, v, wi, dist, weight)
            stats.shadow_rays += int(np.count_nonzero(np.any(weight > 0, axis=1)))
            wi64 = wi.astype(np.float64)
            weight64 = weight.astype(np.float64)
            if li in mis_set:
                with Timer(stats, "lights"):
                    p_light = _light_pdf_kernel(v.position, wi64, weight64, lights_mod.one_light(table, li))
                    _mis_scale(weight64, p_light, shading.pdf(v, model, wi64, p_light > 0.0))
            with Timer(stats, "shade"):
                shading.add_direct(v, model, wi64, weight64, visible, first, acc)
        _add_to_film(film, v.pixel, acc)
        last = bounce + 1 == po.max_bounces
        if last and not mis_lights:
            break

        # Continue: sample, weight, Russian roulette, trace the next vertices.
        with Timer(stats, "sample"):
            wi, weight, backward_event, u_rr, pdf_bsdf = shading.sample(v, model, key)
        traced = None
        if mis_lights:
            # The bounce ray of every sample (before Russian roulette: the light it reaches
            # belongs to this vertex's direct light) picks up the MIS lights it reaches.
            live = np.nonzero(np.any(weight > 0.0, axis=1))[0]
            if len(live) == 0:
                break
            vl = v.take(live)
            own = np.where(vl.kind == trace.KIND_HAIR, vl.item, -1).astype(np.int32)
            with Timer(stats, "bounce"):
                traced = trace_leaving(
                    prepared.embree, vl.origin, wi[live], own, vl.radius, vl.tangent, vl.offset
                )
            stats.bounce_rays += len(live)
            hit_t = np.where(traced.kind != trace.KIND_MISS, traced.t.astype(np.float64), np.inf)
            li_weight = np.zeros((len(live), 3))
            seen = np.zeros(len(live), np.bool_)
            with Timer(stats, "lights"):
                for li in mis_lights:
                    _emission_kernel(
                        vl.position,
                        wi[live],
                        pdf_bsdf[live],
                        hit_t,
                        lights_mod.one_light(table, li),
                        li_weight,
                        seen,
                    )
            if seen.any():
                acc = np.zeros((len(live), N_FILM, 3))
                with Timer(stats, "shade"):
                    shading.add_direct(vl, model[live], wi[live], li_weight, seen, first, acc)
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
        stats.max_throughput = max(stats.max_throughput, float(v.throughput[alive].max()))
        v = v.take(alive)
        if traced is not None:
            nxt = type(traced)(*(field[slot[alive]] for field in traced))
            wi = wi[alive]
        else:
            wi = wi[alive]
            own = np.where(v.kind == trace.KIND_HAIR, v.item, -1).astype(np.int32)
            with Timer(stats, "bounce"):
                nxt = trace_leaving(prepared.embree, v.origin, wi, own, v.radius, v.tangent, v.offset)
            stats.bounce_rays += len(wi)
        hit = np.nonzero(nxt.kind != trace.KIND_MISS)[0]
        if len(hit) == 0:
            break
        v = vertices_from_hits(
            nxt,
            hit,
            wi.astype(np.float32),
            v.pixel[hit],
            v.throughput[hit],
            v.first_mesh[hit],
            v.backward[hit],
            flat,
        )
