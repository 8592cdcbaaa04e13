"""A map of the light that reaches the hair after at least one scattering event.

Built once per frame from the photons of ``photons.trace_photons`` (``build``): every
photon arriving at a hair vertex after its first event is a record of its arriving
direction, flux and class (volumeDiffuse when an earlier event scattered backward or off a
mesh), binned in a voxel grid over the hair. With A_v the hair area (width × length) in
voxel v and θp the photon's longitudinal angle on the fiber it hit, the incident
radiance there is L_i(ω) dω ≈ Σ_p Φ_p δ(ω − ωp) / (A_v cos θp) (fibers are hit in
proportion to their projected width, w · cos θ per unit length), so the light a fiber at y
in voxel v scatters toward ωo is

    L_o(y, ωo) ≈ (1 / A_v) Σ_p Φ_p f(ωp → ωo) cos θ_y(ωp) / cos θp,

evaluated with y's own fiber function and tangent (``lookup`` draws ``LOOKUP_PHOTONS``
records of the voxel and returns them for the caller to evaluate). The voxel of a query is
jittered by up to half a voxel, which blends neighbouring voxels (a tent filter on
average) instead of showing the grid. Density estimation is biased by the voxel size; the
final gather (``final_gather``) reads the map one bounce away from the camera, where that
blur is averaged again by the camera vertex's lobes. docs/multiple_scattering.md measures
the grid and photon counts.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.embree.binding import BASIS_CODES, BASIS_LINEAR
from usdhair.embree.trace import eval_segment
from usdhair.integrators import photons
from usdhair.shading.frame import longitudinal_cos
from usdhair.shading.models import MODELS

DEFAULT_PHOTONS = 100_000  # per light and frame
GRID_CELLS = 48  # voxels along the hair's longest extent
LOOKUP_PHOTONS = 16  # records drawn per query
MIN_COS = 0.05  # floor of cos θp: a photon grazing its fiber would weigh without bound
AREA_SAMPLES = 4  # points per curve segment when the hair area is binned
MAP_SEED_PASS = -1  # the map's photons are keyed as pass -1 of the render's seed


class PhotonMap(NamedTuple):
    lo: np.ndarray  # (3,) float64 grid corner
    inv_h: float  # 1 / voxel size
    dims: np.ndarray  # (3,) int64
    start: np.ndarray  # (V + 1,) int64: records of voxel v are start[v] .. start[v + 1]
    direction: np.ndarray  # (P, 3) float64: toward where each photon came from
    flux: np.ndarray  # (P, 3) float64: Φ / max(cos θp, MIN_COS)
    backward: np.ndarray  # (P,) bool
    inv_area: np.ndarray  # (V,) float64: 1 / A_v, 0 without hair
    photons: int  # photons emitted per light
    records: int


def hair_bounds(scene):
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for batch in scene.curves:
        if len(batch.points):
            r = float(batch.radii.max()) if len(batch.radii) else 0.0
            lo = np.minimum(lo, batch.points.min(axis=0).astype(np.float64) - r)
            hi = np.maximum(hi, batch.points.max(axis=0).astype(np.float64) + r)
    return lo, hi


@njit(cache=True, fastmath=False)
def _voxel_of(x, y, z, lo, inv_h, dims):
    i = int(np.floor((x - lo[0]) * inv_h))
    j = int(np.floor((y - lo[1]) * inv_h))
    k = int(np.floor((z - lo[2]) * inv_h))
    if i < 0 or j < 0 or k < 0 or i >= dims[0] or j >= dims[1] or k >= dims[2]:
        return -1
    return (k * dims[1] + j) * dims[0] + i


@njit(cache=True, fastmath=False)
def _area_kernel(vertices, segment_index, basis, lo, inv_h, dims, area):
    """Add 2 r |dP/du| du of each segment, sampled at AREA_SAMPLES points, to its voxels."""
    m = AREA_SAMPLES
    for s in range(segment_index.shape[0]):
        first = int(segment_index[s])
        for j in range(m):
            u = (j + 0.5) / m
            px, py, pz, dx, dy, dz, r = eval_segment(vertices, first, basis, u)
            v = _voxel_of(px, py, pz, lo, inv_h, dims)
            if v >= 0:
                area[v] += 2.0 * max(r, 0.0) * np.sqrt(dx * dx + dy * dy + dz * dz) / m


@njit(cache=True, fastmath=False, parallel=True)
def _voxels_kernel(points, lo, inv_h, dims, out):
    for k in prange(points.shape[0]):
        out[k] = _voxel_of(points[k, 0], points[k, 1], points[k, 2], lo, inv_h, dims)


@njit(cache=True, fastmath=False, parallel=True)
def _cos_floor_kernel(w, tangent, floor, out):
    for k in prange(w.shape[0]):
        out[k] = max(longitudinal_cos(w[k], tangent[k]), floor)


def _grid(scene, cells):
    lo, hi = hair_bounds(scene)
    extent = float(np.max(hi - lo)) if np.all(np.isfinite(lo)) else 0.0
    if not extent > 0.0:
        return None
    h = extent / cells
    lo = lo - 0.5 * h
    dims = np.maximum(np.ceil((hi - lo) / h).astype(np.int64) + 1, 1)
    return lo, 1.0 / h, dims


def hair_area(scene, lo, inv_h, dims):
    area = np.zeros(int(np.prod(dims)), np.float64)
    for batch in scene.curves:
        if len(batch.segment_index) == 0:
            continue
        vertices = np.ascontiguousarray(
            np.concatenate([batch.points, batch.radii[:, None]], axis=1).astype(np.float32).ravel()
        )
        basis = BASIS_CODES.get(batch.basis, BASIS_LINEAR)
        _area_kernel(vertices, batch.segment_index.astype(np.int64), basis, lo, inv_h, dims, area)
    return area


def build(prepared, lights, count, seed, cells=GRID_CELLS, flat=False) -> PhotonMap | None:
    """Trace ``count`` photons from each light in ``lights`` and bin what reaches the hair."""
    grid = _grid(prepared.scene, cells)
    if grid is None or not lights:
        return None
    lo, inv_h, dims = grid
    area = hair_area(prepared.scene, lo, inv_h, dims)
    scatters = np.array([m.path.sample is not None for m in MODELS] + [False])
    chunks = []

    def deposit(pv):
        if pv.events < 1:
            return
        rows = np.nonzero(scatters[pv.model])[0]  # model -1 reads the trailing False
        if len(rows) == 0:
            return
        v = pv.vertices
        cos = np.empty(len(rows))
        _cos_floor_kernel(v.wr[rows], v.tangent[rows], MIN_COS, cos)
        voxel = np.empty(len(rows), np.int64)
        _voxels_kernel(v.position[rows], lo, inv_h, dims, voxel)
        chunks.append((voxel, v.wr[rows], pv.flux[rows] / cos[:, None], pv.backward[rows]))

    photons.trace_photons(prepared, lights, count, seed, MAP_SEED_PASS, deposit, flat=flat)
    n_vox = int(np.prod(dims))
    if chunks:
        voxel = np.concatenate([c[0] for c in chunks])
        keep = voxel >= 0
        order = np.argsort(voxel[keep], kind="stable")
        voxel = voxel[keep][order]
        direction = np.concatenate([c[1] for c in chunks])[keep][order]
        flux = np.concatenate([c[2] for c in chunks])[keep][order]
        backward = np.concatenate([c[3] for c in chunks])[keep][order]
    else:
        voxel = np.zeros(0, np.int64)
        direction = np.zeros((0, 3))
        flux = np.zeros((0, 3))
        backward = np.zeros(0, np.bool_)
    start = np.zeros(n_vox + 1, np.int64)
    np.cumsum(np.bincount(voxel, minlength=n_vox), out=start[1:])
    inv_area = np.where(area > 0.0, 1.0 / np.where(area > 0.0, area, 1.0), 0.0)
    return PhotonMap(
        lo.astype(np.float64),
        float(inv_h),
        dims.astype(np.int64),
        start,
        np.ascontiguousarray(direction, np.float64),
        np.ascontiguousarray(flux, np.float64),
        backward,
        inv_area,
        int(count),
        len(voxel),
    )


@njit(cache=True, fastmath=False, parallel=True)
def _lookup_kernel(lo, inv_h, dims, start, inv_area, points, u, k_max, record, scale):
    """Per query: up to k_max records of its jittered voxel (record −1: none) and the
    weight n_v / k / A_v each one carries."""
    for q in prange(points.shape[0]):
        for j in range(k_max):
            record[q, j] = -1
        scale[q] = 0.0
        x = points[q, 0] + (u[q, 0] - 0.5) / inv_h
        y = points[q, 1] + (u[q, 1] - 0.5) / inv_h
        z = points[q, 2] + (u[q, 2] - 0.5) / inv_h
        v = _voxel_of(x, y, z, lo, inv_h, dims)
        if v < 0 or inv_area[v] == 0.0:
            continue
        first, count = start[v], start[v + 1] - start[v]
        if count == 0:
            continue
        k = min(count, k_max)
        # Stratified draw of k records out of count (all of them when count <= k_max).
        for j in range(k):
            if count <= k_max:
                record[q, j] = first + j
            else:
                offset = int((j + u[q, 3]) * count / k)
                record[q, j] = first + min(offset, count - 1)
        scale[q] = inv_area[v] * count / k


def lookup(photon_map, points, u, k_max=None):
    """Records for each query point (K, 3) with jitter numbers ``u`` (K, 4): (record (K,
    k_max) int64, −1 where none; scale (K,): the weight n_v / k / A_v of each)."""
    k_max = LOOKUP_PHOTONS if k_max is None else int(k_max)
    n = len(points)
    record = np.empty((n, k_max), np.int64)
    scale = np.empty(n)
    if n:
        _lookup_kernel(
            photon_map.lo,
            photon_map.inv_h,
            photon_map.dims,
            photon_map.start,
            photon_map.inv_area,
            np.ascontiguousarray(points, np.float64),
            np.ascontiguousarray(u, np.float64),
            k_max,
            record,
            scale,
        )
    return record, scale
