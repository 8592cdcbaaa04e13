"""numba kernels that push ray batches through Embree: camera hits and shadow paths.

Every per-ray loop runs in nopython code (``prange`` over chunks of rays), calling
``rtcIntersect1`` / ``rtcOccluded1`` through their addresses (``usdhair.embree.binding``); no Python
runs per ray. Embree structs live in a small 16-byte aligned scratch block per chunk.

Conventions of the returned hits (the fiber frame itself is docs/model.md's):

- ``t`` is in units of the ray direction's length; ``position = origin + t * direction``
  (the point on the hair surface / ribbon, not on the curve's axis).
- ``tangent``: unit curve derivative at the hit, root -> tip, evaluated from the control
  points with the segment's basis (not Embree's ``Ng``).
- ``h`` in [-1, 1]: the hit's offset from the fiber axis, in radii, measured along
  ``b = normalize(D x T)`` (D ray direction, T tangent). This is pbrt's convention
  (its curve ``v`` grows along D x T and ``h = -1 + 2v``). Round curves: ``h = n . b``
  with ``n`` Embree's surface normal; flat curves: ``(position - axis(u)) . b / r(u)``,
  measured from the true curve rather than from Embree's ribbon (its ``v``, which grows
  along D x T too, follows the ribbon's chords and is 0 for linear curves).
- ``normal``: unit. Meshes: the geometric normal turned to face the ray. Round curves: the
  outward surface normal. Flat curves: the normal the round fiber would have at the same
  ``h`` (``h b + sqrt(1-h^2) w``, ``w`` the unit part of ``-D`` across the fiber), so that
  round and flat shade alike.
- ``segment``: the global curve segment (``EmbreeScene`` numbering: segments of the curve
  geometries in the order they were added), with ``u`` its parameter: enough to interpolate
  anything stored per segment end (``usdhair.embree.shadows`` vertex cache). -1 off hair.
- Rays whose origin or direction is not finite, whose direction is zero, or whose interval
  is empty or NaN are misses (Embree is not called for them).
"""

from __future__ import annotations

import math
import time
from functools import partial
from typing import NamedTuple

import numpy as np
from numba import carray, cfunc, njit, prange, types

from usdhair.embree import binding as embree
from usdhair.embree.binding import (
    BASIS_BEZIER,
    BASIS_BSPLINE,
    BASIS_LINEAR,
    GEOM_KIND_CURVES,
    GEOM_KIND_TRIANGLES,
    GT_BASIS,
    GT_INDEX_PTR,
    GT_ITEM_PTR,
    GT_KIND,
    GT_MAX_RADIUS,
    GT_PRIM_COUNT,
    GT_SEGMENT_OFFSET,
    GT_SHAPE,
    GT_VERTEX_COUNT,
    GT_VERTEX_PTR,
    HITN_GEOM_ID,
    HITN_NG_X,
    HITN_NG_Y,
    HITN_NG_Z,
    HITN_PRIM_ID,
    HITN_U,
    RAYN_DIR_X,
    RAYN_DIR_Y,
    RAYN_DIR_Z,
    RAYN_TFAR,
    RTC_FEATURE_FLAG_ALL,
    RTC_INVALID_GEOMETRY_ID,
    RTC_RAY_QUERY_FLAG_INCOHERENT,
    SHAPE_ROUND,
    W_DIR,
    W_FLAGS,
    W_GEOM_ID,
    W_ID,
    W_INST_ID,
    W_MASK,
    W_NG,
    W_ORG,
    W_PRIM_ID,
    W_TFAR,
    W_TIME,
    W_TNEAR,
    W_U,
    W_V,
    address_as_pointer,
    call_void3,
)

KIND_MISS = 0
KIND_HAIR = 1
KIND_MESH = 2

CHUNK_RAYS = 256  # rays per prange work item
DEFAULT_MAX_CROSSINGS = 256

# Shadow-path dedupe: two reported hits of the same fiber closer along the ray than
# DEDUPE_RADII fiber radii / sin(angle between ray and fiber) are one crossing (a tube's
# entry and exit are at most 2 r / sin apart). The sine is floored so a ray running along
# a fiber still dedupes within a bounded distance.
DEDUPE_RADII = 2.0
DEDUPE_MIN_SINE = 0.1
DEDUPE_RELATIVE_T = 1e-5  # plus float32 noise in t on big scenes
LOG_FLOOR = 1e-30  # log(max(af, 1e-30)) as in the contract

INVALID_ID = np.uint32(RTC_INVALID_GEOMETRY_ID)


class Hits(NamedTuple):
    """Closest hits of a ray batch (R rays); see the module docstring for conventions."""

    kind: np.ndarray  # (R,) int8: KIND_MISS, KIND_HAIR, KIND_MESH
    t: np.ndarray  # (R,) float32, inf on a miss
    item: np.ndarray  # (R,) int32 global curve / triangle id, -1 on a miss
    u: np.ndarray  # (R,) float32 parameter along the segment (mesh: barycentric u)
    h: np.ndarray  # (R,) float32 offset across the fiber in [-1, 1] (mesh: 0)
    position: np.ndarray  # (R, 3) float32
    tangent: np.ndarray  # (R, 3) float32 unit, root -> tip (mesh: 0)
    normal: np.ndarray  # (R, 3) float32 unit
    radius: np.ndarray  # (R,) float32 hair radius at the hit (mesh: 0)
    segment: np.ndarray  # (R,) int32 global curve segment (EmbreeScene numbering), -1 if none


class ShadowPaths(NamedTuple):
    """What each shadow ray met on its way to the light (R rays)."""

    blocked: np.ndarray  # (R,) bool: opaque geometry in the way
    log_tf: np.ndarray  # (R, 3) float32: sum over crossings of log af(theta_k)
    sigma2: np.ndarray  # (R, 3) float32: sum over crossings of beta_f^2(theta_k)
    n_cross: np.ndarray  # (R,) int32: hair crossings counted


# What a walk's record of its crossings says about the ray (CrossingRecord.state).
RECORD_MISSING = 0  # not recorded (more crossings than the record holds): walk it again
RECORD_COMPLETE = 1  # every crossing to the end of the walk (tfar or the blocker)
RECORD_STOPPED = 2  # the crossings up to the early stop (Tf under the cutoff)
RECORD_WIDTH = 32  # crossings a record keeps per ray (the 20k-strand groom: p99 30, mean 2-7)


class CrossingRecord(NamedTuple):
    """The crossings of R shadow walks, in the order the walks met them (CSR): what a walk
    summed, so other crossing tables can be summed again without walking (``replay_crossings``)."""

    offsets: np.ndarray  # (R + 1,) int64: ray r's crossings are offsets[r] .. offsets[r + 1]
    items: np.ndarray  # (N,) int32 fiber of each crossing
    theta: np.ndarray  # (N,) float32 its theta_k
    state: np.ndarray  # (R,) int8 RECORD_*
    blocked: np.ndarray  # (R,) bool: the walk ended on an opaque blocker

    @property
    def nbytes(self) -> int:
        return int(sum(a.nbytes for a in self))


def missing_record(n) -> CrossingRecord:
    """A record of ``n`` rows that holds nothing (every row ``RECORD_MISSING``)."""
    return CrossingRecord(
        np.zeros(n + 1, np.int64),
        np.zeros(0, np.int32),
        np.zeros(0, np.float32),
        np.full(n, RECORD_MISSING, np.int8),
        np.zeros(n, np.bool_),
    )


def _runs(starts, lengths):
    """(offsets, take): the CSR offsets of runs of ``lengths`` and the flat indices that
    gather them from ``starts``."""
    offsets = np.zeros(len(lengths) + 1, np.int64)
    np.cumsum(lengths, out=offsets[1:])
    return offsets, np.repeat(starts - offsets[:-1], lengths) + np.arange(offsets[-1])


def record_rows(record: CrossingRecord, rows) -> CrossingRecord:
    """The record of ``rows`` of ``record``, in that order."""
    if len(rows) == len(record.state) and np.array_equal(rows, np.arange(len(rows))):
        return record  # every row in order: the record itself (records are not modified)
    offsets, take = _runs(record.offsets[rows], record.offsets[rows + 1] - record.offsets[rows])
    return CrossingRecord(
        offsets, record.items[take], record.theta[take], record.state[rows], record.blocked[rows]
    )


def merge_records(base, n, rows, part) -> CrossingRecord:
    """A record of ``n`` rows: ``part``'s (a record of ``rows``, in that order; None:
    missing) on ``rows``, ``base``'s (None: missing) elsewhere."""
    base = base if base is not None else missing_record(n)
    if len(rows) == 0:
        return base
    part = part if part is not None else missing_record(len(rows))
    is_part = np.zeros(n, np.bool_)
    is_part[rows] = True
    position = np.zeros(n, np.int64)
    position[rows] = np.arange(len(rows))
    offsets, take = _runs(
        np.where(is_part, part.offsets[:-1][position] + len(base.items), base.offsets[:-1]),
        np.where(is_part, np.diff(part.offsets)[position], np.diff(base.offsets)),
    )
    return CrossingRecord(
        offsets,
        np.concatenate([base.items, part.items])[take],
        np.concatenate([base.theta, part.theta])[take],
        np.where(is_part, part.state[position], base.state),
        np.where(is_part, part.blocked[position], base.blocked),
    )


# --- curve evaluation -------------------------------------------------------------------------
@njit(cache=True, fastmath=False)
def basis_weights(basis, u):
    """Weights of the 4 control points and of their derivative at ``u`` (cubic bases).

    Linear uses the first two. B-spline: uniform cubic B-spline; Catmull-Rom: uniform,
    tension 1/2 (passes through p1 at u=0 and p2 at u=1) -- Embree's conventions
    (RTC_GEOMETRY_TYPE_CURVE docs), checked against hit positions in the tests.
    """
    s = 1.0 - u
    if basis == BASIS_LINEAR:
        return (s, u, 0.0, 0.0), (-1.0, 1.0, 0.0, 0.0)
    if basis == BASIS_BEZIER:
        return (
            (s * s * s, 3.0 * u * s * s, 3.0 * u * u * s, u * u * u),
            (-3.0 * s * s, 3.0 * s * s - 6.0 * u * s, 6.0 * u * s - 3.0 * u * u, 3.0 * u * u),
        )
    if basis == BASIS_BSPLINE:
        return (
            (
                s * s * s / 6.0,
                (3.0 * u * u * u - 6.0 * u * u + 4.0) / 6.0,
                (-3.0 * u * u * u + 3.0 * u * u + 3.0 * u + 1.0) / 6.0,
                u * u * u / 6.0,
            ),
            (-0.5 * s * s, 1.5 * u * u - 2.0 * u, -1.5 * u * u + u + 0.5, 0.5 * u * u),
        )
    # BASIS_CATMULL_ROM
    return (
        (
            0.5 * (-u + 2.0 * u * u - u * u * u),
            0.5 * (2.0 - 5.0 * u * u + 3.0 * u * u * u),
            0.5 * (u + 4.0 * u * u - 3.0 * u * u * u),
            0.5 * (u * u * u - u * u),
        ),
        (
            0.5 * (-1.0 + 4.0 * u - 3.0 * u * u),
            0.5 * (-10.0 * u + 9.0 * u * u),
            0.5 * (1.0 + 8.0 * u - 9.0 * u * u),
            0.5 * (3.0 * u * u - 2.0 * u),
        ),
    )


@njit(cache=True, fastmath=False)
def eval_segment(vertices, first, basis, u):
    """Axis point, derivative and radius of a segment at ``u``.

    ``vertices`` is the flat float32 (x, y, z, r) control point buffer, ``first`` the
    segment's first control point. Returns ``(px, py, pz, dx, dy, dz, r)``.
    """
    w, d = basis_weights(basis, u)
    count = 2 if basis == BASIS_LINEAR else 4
    px = py = pz = dx = dy = dz = r = 0.0
    for k in range(count):
        base = 4 * (first + k)
        x = float(vertices[base])
        y = float(vertices[base + 1])
        z = float(vertices[base + 2])
        px += w[k] * x
        py += w[k] * y
        pz += w[k] * z
        dx += d[k] * x
        dy += d[k] * y
        dz += d[k] * z
        r += w[k] * float(vertices[base + 3])
    return px, py, pz, dx, dy, dz, r


@njit(cache=True, fastmath=False)
def _normalize(x, y, z):
    n = math.sqrt(x * x + y * y + z * z)
    if n > 0.0 and n < math.inf:
        return x / n, y / n, z / n
    return 0.0, 0.0, 0.0


@njit(cache=True, fastmath=False)
def _ray_is_valid(ox, oy, oz, dx, dy, dz, tnear, tfar):
    for value in (ox, oy, oz, dx, dy, dz):
        if not math.isfinite(value):
            return False
    if dx == 0.0 and dy == 0.0 and dz == 0.0:
        return False
    return tnear >= 0.0 and tnear <= tfar  # False for NaN too


@njit(cache=True, fastmath=False)
def _load_ray(f32, u32, origins, directions, tnear, tfar, r):
    """Ray ``r`` into the scratch RTCRay; ``ok`` is False for a ray Embree must not see
    (not finite, zero direction, empty interval). Returns (ok, origin, direction)."""
    ox, oy, oz = float(origins[r, 0]), float(origins[r, 1]), float(origins[r, 2])
    dx, dy, dz = float(directions[r, 0]), float(directions[r, 1]), float(directions[r, 2])
    if not _ray_is_valid(ox, oy, oz, dx, dy, dz, float(tnear[r]), float(tfar[r])):
        return False, ox, oy, oz, dx, dy, dz
    _fill_ray(f32, u32, ox, oy, oz, dx, dy, dz, tnear[r], tfar[r])
    return True, ox, oy, oz, dx, dy, dz


@njit(cache=True, fastmath=False)
def _scratch(nbytes):
    """A zeroed uint8 block of ``nbytes`` starting on a 16-byte boundary."""
    raw = np.zeros(nbytes + 16, np.uint8)
    offset = (16 - raw.ctypes.data % 16) % 16
    return raw[offset : offset + nbytes]


@njit(cache=True, fastmath=False)
def _curve_arrays(row):
    vertices = carray(address_as_pointer(row[GT_VERTEX_PTR], np.float32), (4 * row[GT_VERTEX_COUNT],))
    indices = carray(address_as_pointer(row[GT_INDEX_PTR], np.uint32), (row[GT_PRIM_COUNT],))
    items = carray(address_as_pointer(row[GT_ITEM_PTR], np.int32), (row[GT_PRIM_COUNT],))
    return vertices, indices, items


@njit(cache=True, fastmath=False)
def _fill_ray(f32, u32, ox, oy, oz, dx, dy, dz, tnear, tfar):
    f32[W_ORG] = ox
    f32[W_ORG + 1] = oy
    f32[W_ORG + 2] = oz
    f32[W_TNEAR] = tnear
    f32[W_DIR] = dx
    f32[W_DIR + 1] = dy
    f32[W_DIR + 2] = dz
    f32[W_TIME] = 0.0
    f32[W_TFAR] = tfar
    u32[W_MASK] = np.uint32(0xFFFFFFFF)
    u32[W_ID] = 0
    u32[W_FLAGS] = 0


# --- primary rays -----------------------------------------------------------------------------
@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def _primary_kernel(
    intersect,
    scene,
    table,
    origins,
    directions,
    tnear,
    tfar,
    kind,
    t_out,
    item,
    u_out,
    h_out,
    position,
    tangent,
    normal,
    radius,
    segment,
):
    n_rays = origins.shape[0]
    for chunk in prange((n_rays + CHUNK_RAYS - 1) // CHUNK_RAYS):
        _primary_rays(
            chunk * CHUNK_RAYS,
            min(n_rays, (chunk + 1) * CHUNK_RAYS),
            intersect,
            scene,
            table,
            origins,
            directions,
            tnear,
            tfar,
            kind,
            t_out,
            item,
            u_out,
            h_out,
            position,
            tangent,
            normal,
            radius,
            segment,
        )


@njit(cache=True, fastmath=False, nogil=True)
def _primary_rays(
    first,
    last,
    intersect,
    scene,
    table,
    origins,
    directions,
    tnear,
    tfar,
    kind,
    t_out,
    item,
    u_out,
    h_out,
    position,
    tangent,
    normal,
    radius,
    segment,
):
    """Closest hits of rays first .. last - 1 (one parallel task of ``_primary_kernel``, or
    a whole batch of at most CHUNK_RAYS rays on the calling thread)."""
    n_geom = table.shape[0]
    block = _scratch(96)
    f32 = block.view(np.float32)
    u32 = block.view(np.uint32)
    address = block.ctypes.data
    for r in range(first, last):
        kind[r] = KIND_MISS
        t_out[r] = np.inf
        item[r] = -1
        u_out[r] = 0.0
        h_out[r] = 0.0
        radius[r] = 0.0
        segment[r] = -1
        for k in range(3):
            position[r, k] = 0.0
            tangent[r, k] = 0.0
            normal[r, k] = 0.0
        ok, ox, oy, oz, dx, dy, dz = _load_ray(f32, u32, origins, directions, tnear, tfar, r)
        if not ok:
            continue
        u32[W_GEOM_ID] = INVALID_ID
        u32[W_INST_ID] = INVALID_ID
        call_void3(intersect, scene, address, 0)
        geom = u32[W_GEOM_ID]
        if geom == INVALID_ID or geom >= n_geom:
            continue
        prim = u32[W_PRIM_ID]
        row = table[geom]
        if prim >= row[GT_PRIM_COUNT]:
            continue
        t = float(f32[W_TFAR])
        hx, hy, hz = ox + t * dx, oy + t * dy, oz + t * dz
        ngx, ngy, ngz = float(f32[W_NG]), float(f32[W_NG + 1]), float(f32[W_NG + 2])
        uu = float(f32[W_U])
        t_out[r] = t
        u_out[r] = uu
        position[r, 0] = hx
        position[r, 1] = hy
        position[r, 2] = hz
        if row[GT_KIND] == GEOM_KIND_TRIANGLES:
            items = carray(address_as_pointer(row[GT_ITEM_PTR], np.int32), (row[GT_PRIM_COUNT],))
            kind[r] = KIND_MESH
            item[r] = items[prim]
            nx, ny, nz = _normalize(ngx, ngy, ngz)
            if nx * dx + ny * dy + nz * dz > 0.0:
                nx, ny, nz = -nx, -ny, -nz
            normal[r, 0] = nx
            normal[r, 1] = ny
            normal[r, 2] = nz
            continue
        vertices, indices, items = _curve_arrays(row)
        basis = row[GT_BASIS]
        px, py, pz, tx, ty, tz, rad = eval_segment(vertices, indices[prim], basis, uu)
        tx, ty, tz = _normalize(tx, ty, tz)
        ux, uy, uz = _normalize(dx, dy, dz)
        # b = normalize(D x T): the direction along which h grows.
        bx, by, bz = _normalize(uy * tz - uz * ty, uz * tx - ux * tz, ux * ty - uy * tx)
        if row[GT_SHAPE] == SHAPE_ROUND:
            nx, ny, nz = _normalize(ngx, ngy, ngz)
            h = nx * bx + ny * by + nz * bz
        else:
            # Measured from the true axis, not from Embree's ribbon: the ribbon is made
            # of chords (4 per segment), so its own v is off by sagitta / r on curved
            # fibers, and it is 0 for linear ones.
            if rad > 0.0:
                h = ((hx - px) * bx + (hy - py) * by + (hz - pz) * bz) / rad
            else:
                h = float(f32[W_V])
            h = min(1.0, max(-1.0, h))
            # w: unit part of -D across the fiber; the round fiber's normal at offset h.
            along = ux * tx + uy * ty + uz * tz
            wx, wy, wz = _normalize(-(ux - along * tx), -(uy - along * ty), -(uz - along * tz))
            c = math.sqrt(max(0.0, 1.0 - h * h))
            nx, ny, nz = _normalize(h * bx + c * wx, h * by + c * wy, h * bz + c * wz)
        kind[r] = KIND_HAIR
        item[r] = items[prim]
        h_out[r] = min(1.0, max(-1.0, h))
        radius[r] = max(0.0, rad)
        segment[r] = row[GT_SEGMENT_OFFSET] + prim
        tangent[r, 0] = tx
        tangent[r, 1] = ty
        tangent[r, 2] = tz
        normal[r, 0] = nx
        normal[r, 1] = ny
        normal[r, 2] = nz


@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def _count_kernel(intersect, scene, origins, directions, tnear, tfar, hit):
    # Trace only (no hit evaluation): the cost of Embree alone, for benchmarks.
    n_rays = origins.shape[0]
    n_chunks = (n_rays + CHUNK_RAYS - 1) // CHUNK_RAYS
    for chunk in prange(n_chunks):
        block = _scratch(96)
        f32 = block.view(np.float32)
        u32 = block.view(np.uint32)
        address = block.ctypes.data
        for r in range(chunk * CHUNK_RAYS, min(n_rays, (chunk + 1) * CHUNK_RAYS)):
            hit[r] = False
            ok, ox, oy, oz, dx, dy, dz = _load_ray(f32, u32, origins, directions, tnear, tfar, r)
            if not ok:
                continue
            u32[W_GEOM_ID] = INVALID_ID
            u32[W_INST_ID] = INVALID_ID
            call_void3(intersect, scene, address, 0)
            hit[r] = u32[W_GEOM_ID] != INVALID_ID


# --- argument preparation ---------------------------------------------------------------------
def _rays(scene, origins, directions):
    if not isinstance(scene, embree.EmbreeScene):
        raise TypeError("scene must be an EmbreeScene")
    if not scene.committed:
        raise embree.EmbreeError("the Embree scene changed since its last commit(); commit first")
    origins = np.ascontiguousarray(origins, np.float32).reshape(-1, 3)
    directions = np.ascontiguousarray(directions, np.float32).reshape(-1, 3)
    if origins.shape != directions.shape:
        raise ValueError(f"origins {origins.shape} and directions {directions.shape} differ")
    return origins, directions


def _per_ray(value, n_rays, name):
    array = np.asarray(value, np.float32)
    if array.ndim == 0:
        return np.full(n_rays, array, np.float32)
    array = np.ascontiguousarray(array.reshape(-1))
    if array.shape[0] != n_rays:
        raise ValueError(f"{name} must be a float or have {n_rays} values, got {array.shape}")
    return array


def trace_primary(scene, origins, directions, tnear=0.0, tfar=np.inf) -> Hits:
    """Closest hit of every ray (see the module docstring for the conventions)."""
    origins, directions = _rays(scene, origins, directions)
    n_rays = origins.shape[0]
    tnear = _per_ray(tnear, n_rays, "tnear")
    tfar = _per_ray(tfar, n_rays, "tfar")
    hits = Hits(
        kind=np.empty(n_rays, np.int8),
        t=np.empty(n_rays, np.float32),
        item=np.empty(n_rays, np.int32),
        u=np.empty(n_rays, np.float32),
        h=np.empty(n_rays, np.float32),
        position=np.empty((n_rays, 3), np.float32),
        tangent=np.empty((n_rays, 3), np.float32),
        normal=np.empty((n_rays, 3), np.float32),
        radius=np.empty(n_rays, np.float32),
        segment=np.empty(n_rays, np.int32),
    )
    # A batch of one task runs on the calling thread: a parallel launch costs more than it.
    kernel = _primary_kernel if n_rays > CHUNK_RAYS else partial(_primary_rays, 0, n_rays)
    kernel(
        embree.function_address("rtcIntersect1"),
        scene.handle,
        scene.geometry_table,
        origins,
        directions,
        tnear,
        tfar,
        *hits,
    )
    embree.check_errors("rtcIntersect1")
    return hits


def trace_throughput(scene, origins, directions, tnear=0.0, tfar=np.inf):
    """Trace only, for benchmarks: ``(number of rays that hit, seconds in the kernel)``."""
    origins, directions = _rays(scene, origins, directions)
    n_rays = origins.shape[0]
    tnear = _per_ray(tnear, n_rays, "tnear")
    tfar = _per_ray(tfar, n_rays, "tfar")
    hit = np.empty(n_rays, np.bool_)
    start = time.perf_counter()
    _count_kernel(
        embree.function_address("rtcIntersect1"), scene.handle, origins, directions, tnear, tfar, hit
    )
    seconds = time.perf_counter() - start
    embree.check_errors("rtcIntersect1")
    return int(hit.sum()), seconds


# --- shadow paths -----------------------------------------------------------------------------
# The per-ray context handed to Embree (and so to the filter) as int64 words. Embree's own
# RTCRayQueryContext (8 bytes in this build) comes first; 32 bytes are reserved for it so a
# build with more instance levels would still not overwrite our words.
C_GEOM_TABLE = 4  # address of the geometry table (n_geom, GT_COLUMNS) int64
C_N_GEOM = 5
C_ITEM_SET = 6  # address of item_set (int32)
C_N_ITEMS = 7
C_AF = 8  # address of af_table (n_sets, n_theta, 3) float64
C_BETA2 = 9  # address of beta2_table, same shape
C_N_SETS = 10
C_N_THETA = 11
C_EXCLUDE = 12  # item to ignore (the fiber the ray starts on)
C_REC_ITEM = 13  # address of the crossings' items (int32, capacity)
C_REC_T = 14  # address of the crossings' t (float32, capacity)
C_CAPACITY = 15
C_COUNT = 16  # crossings recorded so far (the ring holds the last `capacity`)
C_N_CROSS = 17  # crossings counted
C_ACC = 18  # address of float64[ACC_WORDS]: log_tf[3], sigma2[3], cutoff, tnear
C_TERMINATED = 19  # 1 once Tf fell below the cutoff (the filter accepted a hit to stop)
C_MESHES_OPAQUE = 20  # 0: walk through triangles (hair-only transmittance)
C_REC_THETA = 21  # address of the crossings' theta (float32, capacity): what a replay reads
C_WORDS = 22
ACC_CUTOFF = 6
ACC_TNEAR = 7  # the ray's tnear: the excluded fiber's chord is measured from it
ACC_WORDS = 8

_RAY_BYTES = 48
_ARGS_OFFSET = 48  # RTCOccludedArguments, 32 bytes
_CTX_OFFSET = 80  # 16-byte aligned context
_BLOCK_BYTES = _CTX_OFFSET + 8 * C_WORDS


@njit(cache=True, fastmath=False)
def table_lookup(table, s, n_theta, theta, channel):
    """Table value at ``theta``, linear on the uniform grid [-pi/2, pi/2] of n_theta points."""
    if n_theta == 1:
        return table[s, 0, channel]
    x = (theta + 0.5 * math.pi) / math.pi * (n_theta - 1)
    x = min(float(n_theta - 1), max(0.0, x))
    i = min(int(x), n_theta - 2)
    f = x - i
    return table[s, i, channel] * (1.0 - f) + table[s, i + 1, channel] * f


@njit(cache=True, fastmath=False)
def _shadow_hit(ctx, geom, prim, t, dx, dy, dz, ngx, ngy, ngz, u):
    """Handle one hit reported to the filter; True to accept it (which ends the query)."""
    if geom >= ctx[C_N_GEOM]:
        return True
    table = carray(address_as_pointer(ctx[C_GEOM_TABLE], np.int64), (ctx[C_N_GEOM], embree.GT_COLUMNS))
    row = table[geom]
    if row[GT_KIND] == GEOM_KIND_TRIANGLES and ctx[C_MESHES_OPAQUE] == 0:
        return False  # asked for the hair alone
    if row[GT_KIND] != GEOM_KIND_CURVES or prim >= row[GT_PRIM_COUNT]:
        return True  # opaque: let Embree stop here
    vertices, indices, items = _curve_arrays(row)
    item = items[prim]
    if row[GT_SHAPE] == SHAPE_ROUND:
        # A round tube reports where the ray enters and where it leaves; count entries.
        if ngx * dx + ngy * dy + ngz * dz >= 0.0:
            return False
        _, _, _, tx, ty, tz, _ = eval_segment(vertices, indices[prim], row[GT_BASIS], u)
    else:
        # A flat curve's Ng is the curve's derivative at u (Embree's docs; within 1 degree
        # of the analytic tangent in the tests): no trip to the control points, which cost
        # as much as Embree's whole traversal when they are not in cache.
        tx, ty, tz = ngx, ngy, ngz
        if tx == 0.0 and ty == 0.0 and tz == 0.0:
            _, _, _, tx, ty, tz, _ = eval_segment(vertices, indices[prim], row[GT_BASIS], u)
    tx, ty, tz = _normalize(tx, ty, tz)
    length = math.sqrt(dx * dx + dy * dy + dz * dz)
    ux, uy, uz = dx / length, dy / length, dz / length
    sine_along = ux * tx + uy * ty + uz * tz
    sine_along = min(1.0, max(-1.0, sine_along))
    sine_across = math.sqrt(max(0.0, 1.0 - sine_along * sine_along))
    # Same fiber within a tube's chord along the ray: the same crossing reported again
    # (Embree's curve intersectors can report one hit many times, and neighbouring
    # segments both report a hit near their joint). The geometry's largest radius bounds
    # the chord without reading the control points.
    radius = carray(address_as_pointer(ctx[C_GEOM_TABLE], np.float64), (ctx[C_N_GEOM], embree.GT_COLUMNS))[
        geom, GT_MAX_RADIUS
    ]
    tolerance = max(DEDUPE_RADII * radius / max(sine_across, DEDUPE_MIN_SINE) / length, DEDUPE_RELATIVE_T * t)
    acc = carray(address_as_pointer(ctx[C_ACC], np.float64), (ACC_WORDS,))
    # The fiber being shaded: only its own chord at the ray's start is skipped; where the
    # same strand comes back across the ray (curls) it shadows like any other hair.
    if item == ctx[C_EXCLUDE] and t - acc[ACC_TNEAR] <= tolerance:
        return False
    capacity = ctx[C_CAPACITY]
    rec_item = carray(address_as_pointer(ctx[C_REC_ITEM], np.int32), (capacity,))
    rec_t = carray(address_as_pointer(ctx[C_REC_T], np.float32), (capacity,))
    count = ctx[C_COUNT]
    for k in range(min(count, capacity)):
        if rec_item[k] == item and abs(rec_t[k] - t) <= tolerance:
            return False
    # A ring of the last `capacity` crossings: repeated reports of one crossing come from
    # the same or neighbouring primitives, close together in traversal order, so the ring
    # still catches them on walks longer than it.
    slot = count % capacity
    rec_item[slot] = item
    rec_t[slot] = t
    ctx[C_COUNT] = count + 1
    ctx[C_N_CROSS] += 1
    # theta_k = asin(D . T); tables on [-pi/2, pi/2] (docs/model.md, dual scattering). Kept
    # to float32, so a replay of the recorded crossings (replay_crossings) sums exactly this.
    theta = float(np.float32(math.asin(sine_along)))
    carray(address_as_pointer(ctx[C_REC_THETA], np.float32), (capacity,))[slot] = theta
    s = 0
    if 0 <= item < ctx[C_N_ITEMS]:
        s = carray(address_as_pointer(ctx[C_ITEM_SET], np.int32), (ctx[C_N_ITEMS],))[item]
    n_sets = ctx[C_N_SETS]
    s = min(max(s, 0), n_sets - 1)
    n_theta = ctx[C_N_THETA]
    af = carray(address_as_pointer(ctx[C_AF], np.float64), (n_sets, n_theta, 3))
    beta2 = carray(address_as_pointer(ctx[C_BETA2], np.float64), (n_sets, n_theta, 3))
    below = True
    for c in range(3):
        acc[c] += math.log(max(table_lookup(af, s, n_theta, theta, c), LOG_FLOOR))
        acc[3 + c] += table_lookup(beta2, s, n_theta, theta, c)
        below = below and acc[c] < acc[ACC_CUTOFF]
    if below:
        ctx[C_TERMINATED] = 1
        return True
    return False


@cfunc(types.void(types.CPointer(types.int64)), cache=True)
def _shadow_filter(args):
    # args: RTCFilterFunctionNArguments viewed as int64 words:
    # valid, geometryUserPtr, context, ray (RTCRayN*), hit (RTCHitN*), N (low 32 bits).
    n = args[5] & 0xFFFFFFFF
    valid = carray(address_as_pointer(args[0], np.int32), (n,))
    ctx = carray(address_as_pointer(args[2], np.int64), (C_WORDS,))
    ray = carray(address_as_pointer(args[3], np.float32), (12 * n,))
    hit_f = carray(address_as_pointer(args[4], np.float32), (7 * n,))
    hit_u = carray(address_as_pointer(args[4], np.uint32), (7 * n,))
    for i in range(n):
        if valid[i] == 0:
            continue
        accept = _shadow_hit(
            ctx,
            hit_u[HITN_GEOM_ID * n + i],
            hit_u[HITN_PRIM_ID * n + i],
            float(ray[RAYN_TFAR * n + i]),
            float(ray[RAYN_DIR_X * n + i]),
            float(ray[RAYN_DIR_Y * n + i]),
            float(ray[RAYN_DIR_Z * n + i]),
            float(hit_f[HITN_NG_X * n + i]),
            float(hit_f[HITN_NG_Y * n + i]),
            float(hit_f[HITN_NG_Z * n + i]),
            float(hit_f[HITN_U * n + i]),
        )
        if not accept:
            valid[i] = 0


@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def _shadow_kernel(
    occluded,
    filter_address,
    scene,
    table,
    origins,
    directions,
    tnear,
    tfar,
    exclude,
    item_set,
    af,
    beta2,
    cutoff,
    capacity,
    meshes_opaque,
    blocked,
    log_tf,
    sigma2,
    n_cross,
    record_items,
    record_theta,
    record_state,
):
    n_rays = origins.shape[0]
    n_chunks = (n_rays + CHUNK_RAYS - 1) // CHUNK_RAYS
    width = record_items.shape[1]  # 0: no record kept
    for chunk in prange(n_chunks):
        block = _scratch(_BLOCK_BYTES)
        f32 = block[:_RAY_BYTES].view(np.float32)
        u32 = block[:_RAY_BYTES].view(np.uint32)
        args32 = block[_ARGS_OFFSET:_CTX_OFFSET].view(np.int32)
        args64 = block[_ARGS_OFFSET:_CTX_OFFSET].view(np.int64)
        ctx = block[_CTX_OFFSET:].view(np.int64)
        ctx32 = block[_CTX_OFFSET:].view(np.uint32)
        rec_item = np.empty(capacity, np.int32)
        rec_t = np.empty(capacity, np.float32)
        rec_theta = np.empty(capacity, np.float32)
        acc = np.zeros(ACC_WORDS, np.float64)
        ray_address = block.ctypes.data
        args32[0] = RTC_RAY_QUERY_FLAG_INCOHERENT
        args32[1] = RTC_FEATURE_FLAG_ALL
        args64[1] = ray_address + _CTX_OFFSET
        args64[2] = filter_address
        args64[3] = 0
        ctx[C_GEOM_TABLE] = table.ctypes.data
        ctx[C_N_GEOM] = table.shape[0]
        ctx[C_ITEM_SET] = item_set.ctypes.data
        ctx[C_N_ITEMS] = item_set.shape[0]
        ctx[C_AF] = af.ctypes.data
        ctx[C_BETA2] = beta2.ctypes.data
        ctx[C_N_SETS] = af.shape[0]
        ctx[C_N_THETA] = af.shape[1]
        ctx[C_REC_ITEM] = rec_item.ctypes.data
        ctx[C_REC_T] = rec_t.ctypes.data
        ctx[C_REC_THETA] = rec_theta.ctypes.data
        ctx[C_CAPACITY] = capacity
        ctx[C_ACC] = acc.ctypes.data
        ctx[C_MESHES_OPAQUE] = meshes_opaque
        for r in range(chunk * CHUNK_RAYS, min(n_rays, (chunk + 1) * CHUNK_RAYS)):
            blocked[r] = False
            n_cross[r] = 0
            for c in range(3):
                log_tf[r, c] = 0.0
                sigma2[r, c] = 0.0
            if width:
                record_state[r] = RECORD_COMPLETE  # an empty ray: no crossing, as walked
            ok, ox, oy, oz, dx, dy, dz = _load_ray(f32, u32, origins, directions, tnear, tfar, r)
            if not ok:
                continue
            ctx32[0] = INVALID_ID  # RTCRayQueryContext: instID[0], instPrimID[0]
            ctx32[1] = INVALID_ID
            ctx[C_EXCLUDE] = exclude[r]
            ctx[C_COUNT] = 0
            ctx[C_N_CROSS] = 0
            ctx[C_TERMINATED] = 0
            for c in range(6):
                acc[c] = 0.0
            acc[ACC_CUTOFF] = cutoff
            acc[ACC_TNEAR] = tnear[r]
            call_void3(occluded, scene, ray_address, ray_address + _ARGS_OFFSET)
            # Embree sets tfar to -inf when it accepted a hit: a mesh, or our early stop.
            blocked[r] = f32[W_TFAR] == -np.inf and ctx[C_TERMINATED] == 0
            n_cross[r] = ctx[C_N_CROSS]
            for c in range(3):
                log_tf[r, c] = acc[c]
                sigma2[r, c] = acc[3 + c]
            if width:
                count = ctx[C_COUNT]
                if count > width or count > capacity:
                    record_state[r] = RECORD_MISSING  # the ring no longer holds them all
                else:
                    for k in range(count):
                        record_items[r, k] = rec_item[k]
                        record_theta[r, k] = rec_theta[k]
                    record_state[r] = RECORD_STOPPED if ctx[C_TERMINATED] else RECORD_COMPLETE


# Embree's flat-curve intersector ignores hits closer to the ray origin than about two
# radii of the curve (measured on the bundled 4.4: a ribbon 2.0 r ahead is missed, 2.1 r
# ahead is hit; tests/test_shadows.py), presumably against self-intersection. Ribbon walks
# therefore start this many (largest) radii behind their origin, with tnear moved as far.
RIBBON_BACK_OFF = 2.5


def _back_off_for_ribbons(table, origins, directions, tnear, tfar):
    curves = table[:, GT_KIND] == GEOM_KIND_CURVES
    if not curves.any():
        return origins, tnear, tfar
    r_max = float(table[curves, GT_MAX_RADIUS].view(np.float64).max())
    length = np.linalg.norm(directions.astype(np.float64), axis=1)
    back = np.where(length > 0, RIBBON_BACK_OFF * r_max / np.maximum(length, 1e-30), 0.0)
    origins = (origins - directions * back[:, None]).astype(np.float32)
    # An empty interval stays empty (tnear > tfar: not traced), inf stays inf.
    live = tnear <= tfar
    tnear = np.where(live, tnear + back, tnear + back + 1.0).astype(np.float32)
    tfar = np.where(live, tfar + back, tfar).astype(np.float32)
    return origins, tnear, tfar


def shadow_paths(
    scene,
    origins,
    directions,
    tfar,
    exclude_item,
    item_set,
    af_table,
    beta2_table,
    log_tf_cutoff=-20.0,
    *,
    tnear=0.0,
    max_crossings=DEFAULT_MAX_CROSSINGS,
    ribbons=None,
    meshes_opaque=True,
    record=False,
):
    """Walk every shadow ray to ``tfar`` and sum what its hair crossings do to the light:
    a ``ShadowPaths``; with ``record``, ``(ShadowPaths, CrossingRecord)``, the crossings
    met (up to ``RECORD_WIDTH`` a ray) so that other tables can be summed again by
    ``replay_crossings`` without walking.

    For each ray: any mesh hit sets ``blocked``. Each hair crossing k contributes, at
    ``theta_k = asin(clamp(D.T_k, -1, 1))`` (D the unit ray direction, T_k the fiber's
    root -> tip tangent) and table set ``s = item_set[item]``,
    ``log(max(af_table[s, theta_k], 1e-30))`` to ``log_tf`` and ``beta2_table[s, theta_k]``
    to ``sigma2``, per channel, linear in theta on the uniform grid [-pi/2, pi/2] of
    ``af_table.shape[1]`` points (tables are (n_sets, n_theta, 3)). ``exclude_item[r]`` is
    the fiber the ray starts on (-1 for none; see below).

    One crossing per fiber crossed: a round tube counts where the ray enters (front
    face), never where it leaves, and hits of the same fiber closer along the ray than
    ``2 r_max / max(sin, 0.1)`` are one crossing (repeated reports of one hit, neighbouring
    segments at a joint); ``r_max`` is the largest radius of that geometry, ``sin`` that of
    the angle between ray and fiber. ``exclude_item[r]`` is skipped only within that
    distance of the ray's start (its own chord); a curl of the same strand further along
    the ray counts. ``t`` and ``tfar`` are in units of |direction|.

    Early stop: the query ends as soon as every channel of ``log_tf`` is below
    ``log_tf_cutoff``. Every term is log af <= 0 (af is an energy fraction, <= 1), so the
    true log Tf is at most the reported one and Tf < exp(log_tf_cutoff) (2e-9 for -20):
    the multiple scattering, Tf · df · (2āf + π·db·A_b) of the irradiance, is then wrong by
    at most about 3·exp(log_tf_cutoff) of it (docs/shadows.md). ``sigma2`` and ``n_cross``
    cover only the crossings met so far (in BVH order, not by distance), and an opaque
    blocker further on may be missed (``blocked`` False while Tf is already negligible). On a
    blocked ray the other outputs cover only the crossings found before the blocker.
    Deduplication looks at the last ``max_crossings`` crossings of the ray (a ring), so long
    walks stay exact as long as a repeated report follows its first within that many
    crossings.

    Scenes built with ``shadow_ribbons=True`` trace these rays against ray-facing ribbons
    (same silhouette as the tubes, one hit per crossing, faster) unless ``ribbons=False``
    (ribbon walks start RIBBON_BACK_OFF r_max behind the origin, with tnear moved as far:
    Embree ignores a ribbon closer than 2 radii to the ray origin, which would drop
    touching neighbours)
    (the camera BVH: the curves as the camera sees them); ``ribbons=True`` requires them.
    ``meshes_opaque=False`` walks through meshes as if they were not there (``blocked``
    stays False): the hair's own transmittance, for caches that find blockers separately.
    """
    origins, directions = _rays(scene, origins, directions)
    n_rays = origins.shape[0]
    tnear = _per_ray(tnear, n_rays, "tnear")
    tfar = _per_ray(tfar, n_rays, "tfar")
    exclude = np.asarray(exclude_item, np.int64)
    exclude = (
        np.full(n_rays, exclude, np.int64) if exclude.ndim == 0 else np.ascontiguousarray(exclude.reshape(-1))
    )
    if exclude.shape[0] != n_rays:
        raise ValueError(f"exclude_item must have {n_rays} values")
    item_set = np.ascontiguousarray(item_set, np.int32).reshape(-1)
    af = np.ascontiguousarray(af_table, np.float64)
    beta2 = np.ascontiguousarray(beta2_table, np.float64)
    if af.ndim != 3 or af.shape[2] != 3 or af.shape[0] < 1 or af.shape[1] < 1:
        raise ValueError(f"af_table must be (n_sets, n_theta, 3), got {af.shape}")
    if beta2.shape != af.shape:
        raise ValueError(f"beta2_table {beta2.shape} must match af_table {af.shape}")
    if max_crossings < 1:
        raise ValueError("max_crossings must be at least 1")
    result = ShadowPaths(
        blocked=np.empty(n_rays, np.bool_),
        log_tf=np.empty((n_rays, 3), np.float32),
        sigma2=np.empty((n_rays, 3), np.float32),
        n_cross=np.empty(n_rays, np.int32),
    )
    if item_set.size == 0:
        item_set = np.zeros(1, np.int32)
    if ribbons is None:
        ribbons = scene.has_ribbons
    if ribbons:
        if not scene.has_ribbons:
            raise ValueError("ribbons=True but the scene was built without shadow_ribbons")
        handle, table = scene.shadow_handle, scene.shadow_geometry_table
        origins, tnear, tfar = _back_off_for_ribbons(table, origins, directions, tnear, tfar)
    else:
        handle, table = scene.handle, scene.main_geometry_table
    width = RECORD_WIDTH if record else 0
    record_items = np.empty((n_rays, width), np.int32)
    record_theta = np.empty((n_rays, width), np.float32)
    record_state = np.empty(n_rays if record else 0, np.int8)
    _shadow_kernel(
        embree.function_address("rtcOccluded1"),
        _shadow_filter.address,
        handle,
        table,
        origins,
        directions,
        tnear,
        tfar,
        exclude,
        item_set,
        af,
        beta2,
        float(log_tf_cutoff),
        int(max_crossings),
        int(bool(meshes_opaque)),
        *result,
        record_items,
        record_theta,
        record_state,
    )
    embree.check_errors("rtcOccluded1")
    if not record:
        return result
    lengths = np.where(record_state == RECORD_MISSING, 0, np.minimum(result.n_cross, width))
    offsets = np.zeros(n_rays + 1, np.int64)
    np.cumsum(lengths, out=offsets[1:])
    keep = np.arange(width)[None, :] < lengths[:, None]
    crossings = CrossingRecord(
        offsets, record_items[keep], record_theta[keep], record_state, result.blocked.copy()
    )
    return result, crossings


@njit(cache=True, fastmath=False, parallel=True)
def _replay_kernel(offsets, items, theta, state, blocked_walked, item_set, af, beta2, cutoff, out):
    """Sum the recorded crossings with these tables in the walk's order and stop where the
    walk would (``_shadow_hit``); ok[r] False where the record cannot tell (see caller)."""
    blocked, log_tf, sigma2, n_cross, ok = out
    n_sets, n_theta = af.shape[0], af.shape[1]
    n_items = item_set.shape[0]
    for r in prange(state.shape[0]):
        # The sums in scalars (float64, the walk's order): no work space to allocate per row.
        l0 = l1 = l2 = 0.0
        b0 = b1 = b2 = 0.0
        stopped = False
        count = 0
        for k in range(offsets[r], offsets[r + 1]):
            item = items[k]
            s = item_set[item] if 0 <= item < n_items else 0
            s = min(max(s, 0), n_sets - 1)
            t = float(theta[k])
            l0 += math.log(max(table_lookup(af, s, n_theta, t, 0), LOG_FLOOR))
            l1 += math.log(max(table_lookup(af, s, n_theta, t, 1), LOG_FLOOR))
            l2 += math.log(max(table_lookup(af, s, n_theta, t, 2), LOG_FLOOR))
            b0 += table_lookup(beta2, s, n_theta, t, 0)
            b1 += table_lookup(beta2, s, n_theta, t, 1)
            b2 += table_lookup(beta2, s, n_theta, t, 2)
            count += 1
            if l0 < cutoff and l1 < cutoff and l2 < cutoff:
                stopped = True
                break
        # A record that the walk stopped early holds nothing past that stop: if these
        # tables would walk on, only a walk can say what comes next.
        ok[r] = state[r] == RECORD_COMPLETE or (state[r] == RECORD_STOPPED and stopped)
        blocked[r] = blocked_walked[r] and not stopped
        n_cross[r] = count
        log_tf[r, 0], log_tf[r, 1], log_tf[r, 2] = l0, l1, l2
        sigma2[r, 0], sigma2[r, 1], sigma2[r, 2] = b0, b1, b2


def replay_crossings(record: CrossingRecord, item_set, af_table, beta2_table, log_tf_cutoff):
    """``(ShadowPaths, ok)``: the walks of ``record`` summed again with these tables, equal
    bit for bit to walking them (same crossings, same order, same early stop) where ``ok``
    (R,) is True; elsewhere (not recorded, or stopped early by the old tables but not by
    these) the rows must be walked."""
    n = len(record.state)
    out = (
        np.empty(n, np.bool_),
        np.empty((n, 3), np.float32),
        np.empty((n, 3), np.float32),
        np.empty(n, np.int32),
        np.empty(n, np.bool_),
    )
    item_set = np.ascontiguousarray(item_set, np.int32).reshape(-1)
    if item_set.size == 0:
        item_set = np.zeros(1, np.int32)
    _replay_kernel(
        record.offsets,
        record.items,
        record.theta,
        record.state,
        record.blocked,
        item_set,
        np.ascontiguousarray(af_table, np.float64),
        np.ascontiguousarray(beta2_table, np.float64),
        float(log_tf_cutoff),
        out,
    )
    return ShadowPaths(*out[:4]), out[4]


# --- opaque blockers only ---------------------------------------------------------------------
@njit(cache=True, fastmath=False, parallel=True, nogil=True)
def _occluded_kernel(occluded, scene, origins, directions, tnear, tfar, blocked):
    n_rays = origins.shape[0]
    n_chunks = (n_rays + CHUNK_RAYS - 1) // CHUNK_RAYS
    for chunk in prange(n_chunks):
        block = _scratch(_RAY_BYTES)
        f32 = block.view(np.float32)
        u32 = block.view(np.uint32)
        address = block.ctypes.data
        for r in range(chunk * CHUNK_RAYS, min(n_rays, (chunk + 1) * CHUNK_RAYS)):
            blocked[r] = False
            ok, ox, oy, oz, dx, dy, dz = _load_ray(f32, u32, origins, directions, tnear, tfar, r)
            if not ok:
                continue
            call_void3(occluded, scene, address, 0)
            blocked[r] = f32[W_TFAR] == -np.inf


def mesh_occlusion(scene, origins, directions, tfar, *, tnear=0.0) -> np.ndarray:
    """``(R,) bool``: True where a triangle mesh lies on the ray within ``[tnear, tfar]``.

    Traced against the scene's mesh-only BVH (``EmbreeScene.occluder_handle``), so hair
    costs nothing; the same blockers ``shadow_paths`` reports as ``blocked``, found without
    walking the hair. Invalid rays are not blocked."""
    origins, directions = _rays(scene, origins, directions)
    n_rays = origins.shape[0]
    tnear = _per_ray(tnear, n_rays, "tnear")
    tfar = _per_ray(tfar, n_rays, "tfar")
    blocked = np.zeros(n_rays, np.bool_)
    if n_rays and scene.has_meshes:
        _occluded_kernel(
            embree.function_address("rtcOccluded1"),
            scene.occluder_handle,
            origins,
            directions,
            tnear,
            tfar,
            blocked,
        )
        embree.check_errors("rtcOccluded1")
    return blocked
