"""Maps of the light that reaches the hair, one per light, built once per frame.

Every photon of ``photons.trace_photons`` arriving at a hair vertex is a record of its
arriving direction, flux, class (volumeDiffuse when an earlier event scattered backward
or off a mesh) and whether it is the photon's first event (light straight from the
light), binned in a voxel grid over the hair (``GRID_CELLS`` along its longest extent; a
distant light's grid follows its direction). With A_v the hair area (width × length) in
voxel v and θp the photon's longitudinal angle on the fiber it hit, the incident
radiance there is L_i(ω) dω ≈ Σ_p Φ_p δ(ω − ωp) / (A_v cos θp), fibers being hit in
proportion to their projected width, so a fiber at y in voxel v scatters toward ωo

    L_o(y, ωo) ≈ (1 / A_v) Σ_p Φ_p f(ωp → ωo) cos θ_y(ωp) / cos θp,

evaluated with the fiber function and tangent of y: a strand knot toward the camera
(``knot_radiance``, the default) or the final gather's next hit (``final_gather``). The
estimate is biased by the voxel's blur: docs/multiple_scattering.md measures it.

The photons are emitted with unit radiance (``photons.emit``): every record holds the flux
per unit radiance of its light, and a reader multiplies by the light's current radiance
(``light_radiance``), so an intensity or colour edit keeps the maps (and what was read
from them) and re-shades without a new walk. Russian roulette then weighs every channel,
also one the light leaves dark: still unbiased, only such a light's noise differs.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.embree.binding import BASIS_CODES, BASIS_LINEAR, flat_control_points
from usdhair.embree.trace import KIND_MESH, eval_segment
from usdhair.integrators import photons
from usdhair.integrators.path import SERIAL_ROWS
from usdhair.rendering import lights as lights_mod
from usdhair.shading.frame import longitudinal_cos
from usdhair.shading.models import MODELS

# Photons per light and frame: PHOTONS_PER_PIXEL of the image, within [MIN, MAX]. On the 27
# bundled setups at 128² (docs/multiple_scattering.md, "Photons per pixel"), 6 instead of 12
# keep every energy and block-error goal, raise the 16-spp error 1.43x (median) and bring
# the one-time work from 1.11x to 0.68x a 4-spp path render; from 224² up MAX_PHOTONS
# gives fewer per pixel anyway. 64 cells instead of 48 measured worse.
PHOTONS_PER_PIXEL = 6
MIN_PHOTONS = 20_000
MAX_PHOTONS = 300_000
GRID_CELLS = 48  # voxels along the hair's longest extent
# A map whose strand knots would read more than REFINE_ABOVE x KNOT_RECORDS records (their
# 2 x 2 x 2 voxels') is binned on a finer grid that gives them about KNOT_RECORDS: a dense
# groom or a large image (~950 on 20 000 strands at 512², 30-145 on the bundled grooms at
# 128², which stay at GRID_CELLS). A knot costs its records, and the finer voxels blur
# less: on 20 000 straight strands at 256², front light, vD+vT against the path tracer
# -16 ... -18 % at 48 cells, -8 ... -12 % refined, the knots 13 s -> 3 s; front-lit curly
# hair at 256² (~350 a knot) refined from 2x: knots 1.75 s -> 0.8 s, the same energy
# (docs/multiple_scattering.md, "Dense grooms", "Photons per pixel").
KNOT_RECORDS = 128
REFINE_ABOVE = 2.0
MAX_REFINE = 4.0  # at most this many times GRID_CELLS
ALONG_LIGHT_REFINE = (
    1  # a distant light's cells this many times thinner along it (4 measured: more noise, no less bias)
)
LOOKUP_PHOTONS = 16  # records drawn per query
MIN_COS = 0.05  # floor of cos θp: a photon grazing its fiber would weigh without bound
AREA_SAMPLES = 4  # points per voxel length of a curve segment when the hair area is binned
BOUNDS_CHUNK = 1 << 16  # points projected at a time when the grid's bounds are found
MAP_SEED_PASS = -1  # the map's photons are keyed as pass -1 of the render's seed


def default_photons(width, height):
    """The photon count per light of a ``width`` × ``height`` image."""
    return int(min(max(PHOTONS_PER_PIXEL * int(width) * int(height), MIN_PHOTONS), MAX_PHOTONS))


class PhotonMap(NamedTuple):
    grid: np.ndarray  # (4, 3) float64: rows 0-2 the grid axes over their cell size, row 3 the corner
    dims: np.ndarray  # (3,) int64
    start: np.ndarray  # (V + 1,) int64: records of voxel v are start[v] .. start[v + 1]
    direction: np.ndarray  # (P, 3) float64: toward where each photon came from
    flux: np.ndarray  # (P, 3) float64: Φ / max(cos θp, MIN_COS), per unit radiance of its light
    backward: np.ndarray  # (P,) bool
    direct: np.ndarray  # (P,) bool: the photon's first event (light straight from the light)
    inv_area: np.ndarray  # (V,) float64: 1 / A_v, 0 without hair
    photons: int  # photons emitted by its light
    records: int
    light: int  # the light it holds the photons of
    # The cell size of the GRID_CELLS grid (the surface map's radius follows it, not a
    # refined grid's); 0: the grid's own.
    base_cell: float = 0.0


def light_radiance(radiance, light) -> np.ndarray:
    """(3,) float64: the radiance a record of light ``light`` is scaled by when read (the
    maps hold flux per unit radiance): its row of ``radiance`` (the light table's (L, 3)),
    (1, 1, 1) when None."""
    if radiance is None:
        return np.ones(3)
    return np.asarray(radiance[int(light)], np.float64)


@njit(cache=True, fastmath=False)
def voxel_of(x, y, z, grid, dims, ju, jv, jw):
    """Voxel index of a point (−1 outside), jittered by (ju, jv, jw) cells."""
    i = int(np.floor(grid[0, 0] * x + grid[0, 1] * y + grid[0, 2] * z - grid[3, 0] + ju))
    j = int(np.floor(grid[1, 0] * x + grid[1, 1] * y + grid[1, 2] * z - grid[3, 1] + jv))
    k = int(np.floor(grid[2, 0] * x + grid[2, 1] * y + grid[2, 2] * z - grid[3, 2] + jw))
    if i < 0 or j < 0 or k < 0 or i >= dims[0] or j >= dims[1] or k >= dims[2]:
        return -1
    return (k * dims[1] + j) * dims[0] + i


@njit(cache=True, fastmath=False)
def _area_kernel(vertices, segment_index, basis, grid, dims, area):
    """Add 2 r |dP/du| du of each segment to the voxels it passes, sampled at
    AREA_SAMPLES points per voxel length (at least AREA_SAMPLES per segment), so a segment
    longer than a voxel leaves no voxel it crosses without its area."""
    for s in range(segment_index.shape[0]):
        first = int(segment_index[s])
        length = 0.0
        qx, qy, qz, _, _, _, _ = eval_segment(vertices, first, basis, 0.0)
        for j in range(1, 5):
            px, py, pz, _, _, _, _ = eval_segment(vertices, first, basis, j / 4.0)
            length += np.sqrt((px - qx) ** 2 + (py - qy) ** 2 + (pz - qz) ** 2)
            qx, qy, qz = px, py, pz
        finest = max(
            np.sqrt(grid[0, 0] ** 2 + grid[0, 1] ** 2 + grid[0, 2] ** 2),
            np.sqrt(grid[1, 0] ** 2 + grid[1, 1] ** 2 + grid[1, 2] ** 2),
            np.sqrt(grid[2, 0] ** 2 + grid[2, 1] ** 2 + grid[2, 2] ** 2),
        )
        m = max(AREA_SAMPLES, int(np.ceil(AREA_SAMPLES * length * finest)))
        for j in range(m):
            u = (j + 0.5) / m
            px, py, pz, dx, dy, dz, r = eval_segment(vertices, first, basis, u)
            v = voxel_of(px, py, pz, grid, dims, 0.0, 0.0, 0.0)
            if v >= 0:
                area[v] += 2.0 * max(r, 0.0) * np.sqrt(dx * dx + dy * dy + dz * dz) / m


@njit(cache=True, fastmath=False)
def _record_row(j, rows, wr, tangent, position, flux, grid, dims, voxel, out_wr, out_flux):
    """Record j of an event, from vertex ``rows[j]``: its voxel, arriving direction and
    flux / max(cos θp, MIN_COS)."""
    k = rows[j]
    voxel[j] = voxel_of(position[k, 0], position[k, 1], position[k, 2], grid, dims, 0.0, 0.0, 0.0)
    cos = max(longitudinal_cos(wr[k], tangent[k]), MIN_COS)
    for c in range(3):
        out_wr[j, c] = wr[k, c]
        out_flux[j, c] = flux[k, c] / cos


@njit(cache=True, fastmath=False, parallel=True)
def _records_kernel(rows, wr, tangent, position, flux, grid, dims, voxel, out_wr, out_flux):
    for j in prange(rows.shape[0]):
        _record_row(j, rows, wr, tangent, position, flux, grid, dims, voxel, out_wr, out_flux)


@njit(cache=True, fastmath=False)
def _records_kernel_serial(rows, wr, tangent, position, flux, grid, dims, voxel, out_wr, out_flux):
    for j in range(rows.shape[0]):
        _record_row(j, rows, wr, tangent, position, flux, grid, dims, voxel, out_wr, out_flux)


def _axes(toward):
    """Rows: two unit axes across ``toward`` and ``toward`` itself (identity for None)."""
    if toward is None:
        return np.eye(3)
    w = np.asarray(toward, np.float64) / np.linalg.norm(toward)
    a = np.array([1.0, 0.0, 0.0]) if abs(w[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    e1 = np.cross(w, a)
    e1 /= np.linalg.norm(e1)
    return np.stack([e1, np.cross(w, e1), w])


def _grid(scene, cells, toward=None):
    """(grid (4, 3), dims): ``cells`` voxels along the hair's longest extent; for a
    distant light (``toward``) the axes follow the light and the cells along it are
    ALONG_LIGHT_REFINE times thinner (the light's depth profile is the steep one)."""
    axes = _axes(toward)
    lo = np.full(3, np.inf)
    hi = np.full(3, -np.inf)
    for batch in scene.curves:
        if len(batch.points):
            r = float(batch.radii.max()) if len(batch.radii) else 0.0
            for first in range(0, len(batch.points), BOUNDS_CHUNK):  # no copy of every point
                q = batch.points[first : first + BOUNDS_CHUNK].astype(np.float64) @ axes.T
                lo = np.minimum(lo, q.min(axis=0) - r)
                hi = np.maximum(hi, q.max(axis=0) + r)
    extent = float(np.max(hi - lo)) if np.all(np.isfinite(lo)) else 0.0
    if not extent > 0.0:
        return None
    h = np.full(3, extent / cells)
    if toward is not None:
        h[2] /= ALONG_LIGHT_REFINE
    lo = lo - 0.5 * h
    dims = np.maximum(np.ceil((hi - lo) / h).astype(np.int64) + 1, 1)
    scaled = axes / h[:, None]
    return np.concatenate([scaled, (lo / h)[None, :]]), dims


def hair_area(scene, grid, dims):
    area = np.zeros(int(np.prod(dims)), np.float64)
    for batch in scene.curves:
        if len(batch.segment_index) == 0:
            continue
        vertices = flat_control_points(batch.points, batch.radii)  # in place when it can be
        basis = BASIS_CODES.get(batch.basis, BASIS_LINEAR)
        # segment_index as it is (uint32): an int64 copy was 8 B a segment, per light
        _area_kernel(vertices, batch.segment_index, basis, grid, dims, area)
    return area


def build(prepared, lights, count, seed, cells=None, flat=False, surface=None, refine=False) -> list:
    """Trace ``count`` photons from each light in ``lights`` and bin what reaches the hair:
    one ``PhotonMap`` per light (distant lights on a grid that follows them). With a list
    ``surface``, the same photons' mesh arrivals after an earlier event are appended to it
    as (position, unit normal toward the arrival side, flux, light) (``surface_photons``).
    Fluxes are per unit radiance of their light (module doc). ``refine``: a map whose knots
    would read more than REFINE_ABOVE × KNOT_RECORDS records is binned on a finer grid
    (``refined_cells``; the map read per knot, ``knot_radiance``)."""
    cells = GRID_CELLS if cells is None else int(cells)
    table = prepared.lights
    grids = {}
    for li in lights:
        toward = table.frames[li, 3] if int(table.kinds[li]) == lights_mod.DISTANT else None
        grid = _grid(prepared.scene, cells, toward)
        if grid is not None:
            grids[li] = (grid[0], grid[1], hair_area(prepared.scene, grid[0], grid[1]))
    scatters = np.array([m.path.sample is not None for m in MODELS] + [False])
    chunks = []  # the records of the light being walked, one tuple per event
    positions = []  # their points, for a finer grid (``refine``)

    def deposit(pv):
        if surface is not None and pv.events > 0:
            _collect_mesh_arrivals(pv, surface)
        if pv.light not in grids:
            return
        rows = np.nonzero(scatters[pv.model])[0]  # model -1 reads the trailing False
        if len(rows) == 0:
            return
        grid, dims, _ = grids[pv.light]
        v = pv.vertices
        n = len(rows)
        voxel = np.empty(n, np.int32)
        wr = np.empty((n, 3))
        weighted = np.empty((n, 3))
        kernel = _records_kernel if n > SERIAL_ROWS else _records_kernel_serial
        kernel(rows, v.wr, v.tangent, v.position, pv.flux, grid, dims, voxel, wr, weighted)
        chunks.append((voxel, wr, weighted, pv.backward[rows], np.full(n, pv.events == 0)))
        if refine:
            positions.append(np.ascontiguousarray(v.position[rows], np.float64))

    # One light at a time (its walk does not depend on the others'), each assembled before
    # the next is walked: only one light's unsorted records are held at once.
    maps = []
    for li in sorted(grids):
        photons.trace_photons(prepared, [li], count, seed, MAP_SEED_PASS, deposit, flat=flat, unit=True)
        grid, dims, area = grids[li]
        base_cell = 1.0 / float(np.linalg.norm(grid[0]))
        finer = refined_cells(cells, chunks, area) if refine else cells
        if finer != cells:
            toward = table.frames[li, 3] if int(table.kinds[li]) == lights_mod.DISTANT else None
            grid, dims = _grid(prepared.scene, finer, toward)
            area = hair_area(prepared.scene, grid, dims)
            for chunk, points in zip(chunks, positions):
                _voxels_kernel(points, grid, dims, chunk[0])
        positions.clear()
        maps.append(_assemble(li, grid, dims, area, chunks, count)._replace(base_cell=base_cell))
    return maps


def refined_cells(cells, chunks, area) -> int:
    """The cells along the hair's longest extent that give a knot about KNOT_RECORDS
    records (``cells`` unless it would read more than REFINE_ABOVE times that). A knot's
    count is estimated as 8 voxels' records, the voxels weighted by their hair area (the
    knots lie along the hair): 947 against the 1140 measured on 20 000 strands at 512²,
    288 / 231 against 261 / 234 on straight / curly hair at 128². Records per voxel scale
    as the cube of the cell size; at most MAX_REFINE × ``cells``."""
    total = float(area.sum())
    if not total > 0.0:
        return cells
    counts = np.zeros(len(area), np.float64)
    for chunk in chunks:
        voxel = chunk[0]
        counts += np.bincount(voxel[voxel >= 0], minlength=len(area))
    per_knot = 8.0 * float(counts @ area) / total
    if not per_knot > REFINE_ABOVE * KNOT_RECORDS:
        return cells
    return int(round(cells * min((per_knot / KNOT_RECORDS) ** (1.0 / 3.0), MAX_REFINE)))


@njit(cache=True, fastmath=False, parallel=True)
def _voxels_kernel(points, grid, dims, voxel):
    """Each point's voxel on another grid (``voxel_of``), in place."""
    for k in prange(points.shape[0]):
        voxel[k] = voxel_of(points[k, 0], points[k, 1], points[k, 2], grid, dims, 0.0, 0.0, 0.0)


@njit(cache=True, fastmath=False)
def _file_records(
    voxel, direction, flux, backward, direct, cursor, out_direction, out_flux, out_backward, out_direct
):
    """Copy one event's records to their voxel's next free rows (``cursor``, advanced),
    in order: filing the events in order is a stable sort of all records by voxel."""
    for k in range(voxel.shape[0]):
        v = voxel[k]
        if v < 0:
            continue
        row = cursor[v]
        cursor[v] = row + 1
        for c in range(3):
            out_direction[row, c] = direction[k, c]
            out_flux[row, c] = flux[k, c]
        out_backward[row] = backward[k]
        out_direct[row] = direct[k]


def _collect_mesh_arrivals(pv, surface):
    """Append the mesh hits of ``pv`` as surface records (see ``build``)."""
    rows = np.nonzero(pv.vertices.kind == KIND_MESH)[0]
    if len(rows) == 0:
        return
    v = pv.vertices
    normal = v.normal[rows]
    normal = normal / np.maximum(np.linalg.norm(normal, axis=1), 1e-30)[:, None]
    normal *= np.where(np.einsum("ij,ij->i", normal, v.wr[rows]) < 0.0, -1.0, 1.0)[:, None]
    surface.append((v.position[rows], normal, pv.flux[rows], np.full(len(rows), pv.light, np.int32)))


def _assemble(light, grid, dims, area, chunks, count):
    """The records of ``chunks`` (emptied as they are filed, so the unsorted and the
    sorted records are not both held whole) sorted by voxel (CSR) into a PhotonMap: a
    counting sort, stable in the order the events were deposited."""
    n_vox = int(np.prod(dims))
    counts = np.zeros(n_vox, np.int64)
    chunk = voxel = None
    for chunk in chunks:
        voxel = chunk[0]
        counts += np.bincount(voxel[voxel >= 0], minlength=n_vox)
    del chunk, voxel
    start = np.zeros(n_vox + 1, np.int64)
    np.cumsum(counts, out=start[1:])
    records = int(start[-1])
    direction = np.empty((records, 3), np.float64)
    flux = np.empty((records, 3), np.float64)
    backward = np.empty(records, np.bool_)
    direct = np.empty(records, np.bool_)
    cursor = start[:-1].copy()
    chunks.reverse()  # filed from the end of the list: each chunk freed once filed
    while chunks:
        voxel, wr, weighted, bwd, first = chunks.pop()
        _file_records(
            voxel,
            np.ascontiguousarray(wr, np.float64),
            np.ascontiguousarray(weighted, np.float64),
            bwd,
            first,
            cursor,
            direction,
            flux,
            backward,
            direct,
        )
    inv_area = np.where(area > 0.0, 1.0 / np.where(area > 0.0, area, 1.0), 0.0)
    return PhotonMap(
        np.ascontiguousarray(grid, np.float64),
        dims.astype(np.int64),
        start,
        direction,
        flux,
        backward,
        direct,
        inv_area,
        int(count),
        records,
        int(light),
    )
