"""A surface photon map of the light that reaches meshes after an event (hair-to-head light).

Under ``--ms photons`` a camera hit on a mesh takes its direct light with visibility
only (any hair on the shadow ray blocks it, as the path tracer's next-event estimation
does) and everything else from here: every photon arriving at a mesh after at least one
earlier event (scattered by hair, or off a mesh) is a record of its position, the mesh
normal turned toward the side it arrived from, its flux Φ and its light. The photons'
first events are the direct light, which the pass computes exactly, so nothing is
counted twice.

The irradiance at a mesh point x with normal n (turned toward the viewer) is a density
estimate over the records within a radius r whose normal faces n's side
(n_p · n ≥ ``MIN_NORMAL_COS``), with the 2D Epanechnikov weight w = 1 − d² / r², and
over the area the disk covers, estimated with the same weights from uniform points on
the meshes (``AREA_SAMPLES_PER_DISK`` per disk on average, each of area a_s, both sides):

    E(x) ≈ Σ_p w_p Φ_p / Σ_s w_s a_s.

The area samples make the estimate exact for a uniform irradiance at the edges of a mesh
and across thin or folded parts, where a disk holds less surface than π r².

The Lambert mesh reflects ρ E / π toward the camera (the "diffuse" AOV, where the path
tracer files every order of a path whose camera vertex is a mesh). Records and area
samples are binned in a spatial hash of cells r wide, so a query reads the 27 cells
about it.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

MIN_NORMAL_COS = 0.5  # a record counts for a query whose normal is within 60° of its own
PHOTONS_PER_DISK = 64  # records in a query's disk on average over the mesh area
AREA_SAMPLES_PER_DISK = 64  # area samples in a query's disk on average
MAX_AREA_SAMPLES = 400_000  # points on the meshes at most (each kept on both sides)
MIN_RADIUS = 0.25  # × the hair map's voxel size
MAX_RADIUS = 1.0
HASH_SLACK = 2  # buckets per entry (a power of two at least that many)


class SurfaceMap(NamedTuple):
    radius: float  # the query disk's radius, also the hash cell size
    mask: int  # buckets − 1 (a power of two minus one), both hashes
    start: np.ndarray  # (buckets + 1,) int64: records of bucket b are start[b] .. start[b + 1]
    position: np.ndarray  # (P, 3) float64
    normal: np.ndarray  # (P, 3) float64: unit, on the side the photon arrived from
    flux: np.ndarray  # (P, 3) float64
    area_start: np.ndarray  # (buckets + 1,) int64
    area_position: np.ndarray  # (S, 3) float64
    area_normal: np.ndarray  # (S, 3) float64
    area: np.ndarray  # (S,) float64: the area each sample stands for
    records: int


@njit(cache=True, fastmath=False)
def _bucket(i, j, k, mask):
    """Hash of integer cell (i, j, k) into [0, mask]."""
    h = (i * 73856093) ^ (j * 19349663) ^ (k * 83492791)
    return h & mask


@njit(cache=True, fastmath=False, parallel=True)
def _buckets_kernel(position, inv_cell, mask, out):
    for p in prange(position.shape[0]):
        i = int(math.floor(position[p, 0] * inv_cell))
        j = int(math.floor(position[p, 1] * inv_cell))
        k = int(math.floor(position[p, 2] * inv_cell))
        out[p] = _bucket(i, j, k, mask)


def _triangles(scene):
    """(T, 3, 3) float64 corners of every mesh triangle in ``scene``."""
    parts = [
        np.asarray(m.vertices, np.float64)[np.asarray(m.indices, np.int64)]
        for m in scene.meshes
        if len(m.vertices) and len(m.indices)
    ]
    return np.concatenate(parts) if parts else np.zeros((0, 3, 3))


def mesh_area(scene):
    """The one-sided area of every mesh triangle in ``scene``."""
    t = _triangles(scene)
    return 0.5 * float(np.linalg.norm(np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0]), axis=1).sum())


def choose_radius(records, area, voxel):
    """The disk radius holding ``PHOTONS_PER_DISK`` of ``records`` spread over ``area``,
    clamped to [MIN_RADIUS, MAX_RADIUS] × ``voxel``."""
    if records <= 0 or not area > 0.0:
        return MAX_RADIUS * voxel
    r = math.sqrt(PHOTONS_PER_DISK * area / (math.pi * records))
    return float(min(max(r, MIN_RADIUS * voxel), MAX_RADIUS * voxel))


def area_samples(scene, radius, seed):
    """Uniform points on the meshes, ``AREA_SAMPLES_PER_DISK`` per disk of ``radius`` on
    average (at most MAX_AREA_SAMPLES), each on both sides: (positions, unit normals,
    area each)."""
    t = _triangles(scene)
    cross = np.cross(t[:, 1] - t[:, 0], t[:, 2] - t[:, 0])
    double = np.linalg.norm(cross, axis=1)
    total = 0.5 * float(double.sum())
    if not total > 0.0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    n = int(min(max(AREA_SAMPLES_PER_DISK * total / (math.pi * radius * radius), 1), MAX_AREA_SAMPLES))
    rng = np.random.default_rng([int(seed) & 0xFFFFFFFF, 0x5EED])
    tri = rng.choice(len(t), size=n, p=double / double.sum())
    u, v = rng.random(n), rng.random(n)
    flip = u + v > 1.0
    u, v = np.where(flip, 1.0 - u, u), np.where(flip, 1.0 - v, v)
    c = t[tri]
    position = c[:, 0] + u[:, None] * (c[:, 1] - c[:, 0]) + v[:, None] * (c[:, 2] - c[:, 0])
    normal = cross[tri] / np.maximum(double[tri], 1e-300)[:, None]
    return (
        np.concatenate([position, position]),
        np.concatenate([normal, -normal]),
        np.full(2 * n, total / n),
    )


def _hash_order(position, radius, mask):
    bucket = np.empty(len(position), np.int64)
    if len(position):
        _buckets_kernel(position, 1.0 / radius, mask, bucket)
    order = np.argsort(bucket, kind="stable")
    start = np.zeros(mask + 2, np.int64)
    np.cumsum(np.bincount(bucket, minlength=mask + 1), out=start[1:])
    return order, start


def build(position, normal, flux, area_position, area_normal, area, radius):
    """A ``SurfaceMap`` of the records (positions, unit normals toward their arrival side,
    fluxes) and the area samples (positions, unit normals, area each), radius ``radius``."""
    f64 = lambda a, c=3: np.ascontiguousarray(np.asarray(a, np.float64).reshape(-1, c))  # noqa: E731
    position, area_position = f64(position), f64(area_position)
    entries = max(len(position), len(area_position), 1)
    mask = (1 << max(4, int(math.ceil(math.log2(HASH_SLACK * entries))))) - 1
    order, start = _hash_order(position, radius, mask)
    a_order, a_start = _hash_order(area_position, radius, mask)
    return SurfaceMap(
        float(radius),
        int(mask),
        start,
        position[order],
        f64(normal)[order],
        f64(flux)[order],
        a_start,
        area_position[a_order],
        f64(area_normal)[a_order],
        np.ascontiguousarray(np.asarray(area, np.float64)[a_order]),
        len(position),
    )


@njit(cache=True, fastmath=False)
def _cells(x, y, z, inv_cell, mask, out):
    """The distinct buckets of the 27 cells about (x, y, z) into ``out``; their count."""
    ci = int(math.floor(x * inv_cell))
    cj = int(math.floor(y * inv_cell))
    ck = int(math.floor(z * inv_cell))
    n = 0
    for di in range(-1, 2):
        for dj in range(-1, 2):
            for dk in range(-1, 2):
                b = _bucket(ci + di, cj + dj, ck + dk, mask)
                repeat = False
                for s in range(n):
                    if out[s] == b:
                        repeat = True  # two cells in one bucket: its entries are read once
                        break
                if not repeat:
                    out[n] = b
                    n += 1
    return n


@njit(cache=True, fastmath=False, parallel=True)
def _irradiance_kernel(points, normals, radius, mask, m, min_cos, out):
    (start, position, normal, flux, a_start, a_position, a_normal, a_area) = m
    inv_cell = 1.0 / radius
    r2 = radius * radius
    for q in prange(points.shape[0]):
        x, y, z = points[q, 0], points[q, 1], points[q, 2]
        nx, ny, nz = normals[q, 0], normals[q, 1], normals[q, 2]
        buckets = np.empty(27, np.int64)
        nb = _cells(x, y, z, inv_cell, mask, buckets)
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        den = 0.0
        for bi in range(nb):
            b = buckets[bi]
            for p in range(start[b], start[b + 1]):
                dx, dy, dz = position[p, 0] - x, position[p, 1] - y, position[p, 2] - z
                d2 = dx * dx + dy * dy + dz * dz
                if d2 >= r2 or normal[p, 0] * nx + normal[p, 1] * ny + normal[p, 2] * nz < min_cos:
                    continue
                w = 1.0 - d2 / r2
                e0 += w * flux[p, 0]
                e1 += w * flux[p, 1]
                e2 += w * flux[p, 2]
            for s in range(a_start[b], a_start[b + 1]):
                dx, dy, dz = a_position[s, 0] - x, a_position[s, 1] - y, a_position[s, 2] - z
                d2 = dx * dx + dy * dy + dz * dz
                if d2 >= r2 or a_normal[s, 0] * nx + a_normal[s, 1] * ny + a_normal[s, 2] * nz < min_cos:
                    continue
                den += (1.0 - d2 / r2) * a_area[s]
        if den > 0.0:
            out[q, 0] = e0 / den
            out[q, 1] = e1 / den
            out[q, 2] = e2 / den


def irradiance(surface, points, normals):
    """(Q, 3) irradiance at ``points`` whose unit ``normals`` face the side they are seen
    from: the estimate of the module doc."""
    points = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    out = np.zeros((len(points), 3))
    if surface is None or surface.records == 0 or len(points) == 0:
        return out
    m = (
        surface.start,
        surface.position,
        surface.normal,
        surface.flux,
        surface.area_start,
        surface.area_position,
        surface.area_normal,
        surface.area,
    )
    _irradiance_kernel(
        points,
        np.ascontiguousarray(normals, np.float64).reshape(-1, 3),
        surface.radius,
        np.int64(surface.mask),
        m,
        MIN_NORMAL_COS,
        out,
    )
    return out
