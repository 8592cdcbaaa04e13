"""A surface photon map of the light that reaches meshes after an event (hair-to-head light).

Under ``--ms photons`` a camera hit on a mesh takes its direct light with visibility
only (any hair on the shadow ray blocks it, as the path tracer's next-event estimation
does) and everything else from here: every photon arriving at a mesh after at least one
earlier event (scattered by hair, or off a mesh) is a record of its position, the mesh
normal turned toward the side it arrived from, its flux Φ per unit radiance of its light
(``photon_map``) and that light, whose radiance scales it when read. The photons' first events
are the direct light, which the pass computes exactly, so nothing is counted twice.

The irradiance at a mesh point x with normal n (turned toward the viewer) is a density
estimate over the records within a radius r whose normal faces n's side
(n_p · n ≥ ``MIN_NORMAL_COS``), weighted by the 2D Epanechnikov kernel

    E(x) ≈ (2 / (π r²)) Σ_p Φ_p (1 − d_p² / r²),

which integrates to one over the disk (also over a cap of a sphere, whose area within a
chord r is π r²), and the Lambert mesh reflects ρ E / π toward the
camera (the "diffuse" AOV, where the path tracer files every order of a path whose camera
vertex is a mesh). Records are binned in a spatial hash of cells r wide, so a query reads
the 27 cells about it.

r follows the records: the radius of a disk holding ``PHOTONS_PER_DISK`` records on average
over the meshes' area, within [``MIN_RADIUS``, ``MAX_RADIUS``] × the hair map's voxel size.
Within r of an open mesh's edge the disk holds less surface than π r² and the estimate
reads low (half at the edge itself); the disk's area estimated from uniform points on the
meshes instead removed that but did not change the furball's face and cost a quarter of
its pass (docs/multiple_scattering.md), so it is not kept.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

MIN_NORMAL_COS = 0.5  # a record counts for a query whose normal is within 60° of its own
PHOTONS_PER_DISK = 64  # records in a query's disk on average over the mesh area
MIN_RADIUS = 0.25  # × the hair map's voxel size
MAX_RADIUS = 1.0  # +4.3 % on the front-lit furball's face at 2, +2.2 % at 1 (blur)
HASH_SLACK = 2  # buckets per record (a power of two at least that many)


class SurfaceMap(NamedTuple):
    radius: float  # the query disk's radius, also the hash cell size
    mask: int  # buckets − 1 (a power of two minus one)
    start: np.ndarray  # (buckets + 1,) int64: records of bucket b are start[b] .. start[b + 1]
    position: np.ndarray  # (P, 3) float64
    normal: np.ndarray  # (P, 3) float64: unit, on the side the photon arrived from
    flux: np.ndarray  # (P, 3) float64: per unit radiance of its light
    records: int
    light: np.ndarray  # (P,) int64: the light of each record (a row of ``irradiance``'s scale)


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


def mesh_area(scene):
    """The one-sided area of every mesh triangle in ``scene``."""
    total = 0.0
    for mesh in scene.meshes:
        if len(mesh.vertices) == 0 or len(mesh.indices) == 0:
            continue
        v = np.asarray(mesh.vertices, np.float64)
        t = np.asarray(mesh.indices, np.int64)
        total += 0.5 * float(
            np.linalg.norm(np.cross(v[t[:, 1]] - v[t[:, 0]], v[t[:, 2]] - v[t[:, 0]]), axis=1).sum()
        )
    return total


def choose_radius(records, area, voxel):
    """The disk radius holding ``PHOTONS_PER_DISK`` of ``records`` spread over ``area``,
    clamped to [MIN_RADIUS, MAX_RADIUS] × ``voxel``."""
    if records <= 0 or not area > 0.0:
        return MAX_RADIUS * voxel
    r = math.sqrt(PHOTONS_PER_DISK * area / (math.pi * records))
    return float(min(max(r, MIN_RADIUS * voxel), MAX_RADIUS * voxel))


def build(position, normal, flux, radius, light=None):
    """A ``SurfaceMap`` of the records (positions, unit normals toward their arrival side,
    fluxes, their lights: 0 when None) with query radius ``radius``."""
    position = np.ascontiguousarray(position, np.float64).reshape(-1, 3)
    n = len(position)
    buckets = 1 << max(4, int(math.ceil(math.log2(max(HASH_SLACK * n, 1)))))
    mask = buckets - 1
    bucket = np.empty(n, np.int64)
    if n:
        _buckets_kernel(position, 1.0 / radius, mask, bucket)
    order = np.argsort(bucket, kind="stable")
    start = np.zeros(buckets + 1, np.int64)
    np.cumsum(np.bincount(bucket, minlength=buckets), out=start[1:])
    return SurfaceMap(
        float(radius),
        int(mask),
        start,
        np.ascontiguousarray(position[order]),
        np.ascontiguousarray(np.asarray(normal, np.float64).reshape(-1, 3)[order]),
        np.ascontiguousarray(np.asarray(flux, np.float64).reshape(-1, 3)[order]),
        n,
        np.zeros(n, np.int64) if light is None else np.ascontiguousarray(np.asarray(light, np.int64)[order]),
    )


@njit(cache=True, fastmath=False, parallel=True)
def _irradiance_kernel(
    points, normals, radius, mask, start, position, normal, flux, light, light_scale, min_cos, out
):
    inv_cell = 1.0 / radius
    r2 = radius * radius
    scale = 2.0 / (math.pi * r2)
    for q in prange(points.shape[0]):
        x, y, z = points[q, 0], points[q, 1], points[q, 2]
        nx, ny, nz = normals[q, 0], normals[q, 1], normals[q, 2]
        ci = int(math.floor(x * inv_cell))
        cj = int(math.floor(y * inv_cell))
        ck = int(math.floor(z * inv_cell))
        seen = np.empty(27, np.int64)
        n_seen = 0
        e0 = 0.0
        e1 = 0.0
        e2 = 0.0
        for di in range(-1, 2):
            for dj in range(-1, 2):
                for dk in range(-1, 2):
                    b = _bucket(ci + di, cj + dj, ck + dk, mask)
                    repeat = False
                    for s in range(n_seen):
                        if seen[s] == b:
                            repeat = True
                            break
                    if repeat:
                        continue  # two cells in one bucket: its records are read once
                    seen[n_seen] = b
                    n_seen += 1
                    for p in range(start[b], start[b + 1]):
                        dx = position[p, 0] - x
                        dy = position[p, 1] - y
                        dz = position[p, 2] - z
                        d2 = dx * dx + dy * dy + dz * dz
                        if d2 >= r2:
                            continue
                        if normal[p, 0] * nx + normal[p, 1] * ny + normal[p, 2] * nz < min_cos:
                            continue
                        w = 1.0 - d2 / r2
                        li = light[p]
                        e0 += w * flux[p, 0] * light_scale[li, 0]
                        e1 += w * flux[p, 1] * light_scale[li, 1]
                        e2 += w * flux[p, 2] * light_scale[li, 2]
        out[q, 0] = e0 * scale
        out[q, 1] = e1 * scale
        out[q, 2] = e2 * scale


def _scale(surface, radiance):
    """(L, 3) float64 rows of the records' lights (ones without ``radiance``)."""
    if radiance is None:
        lights = int(surface.light.max()) + 1 if len(surface.light) else 1
        return np.ones((lights, 3))
    return np.ascontiguousarray(radiance, np.float64).reshape(-1, 3)


def irradiance(surface, points, normals, radiance=None):
    """(Q, 3) irradiance at ``points`` whose unit ``normals`` face the side they are seen
    from: the density estimate of the module doc, each record times ``radiance`` (L, 3)
    of its light (None: unit radiance)."""
    points = np.ascontiguousarray(points, np.float64).reshape(-1, 3)
    out = np.zeros((len(points), 3))
    if surface is None or surface.records == 0 or len(points) == 0:
        return out
    _irradiance_kernel(
        points,
        np.ascontiguousarray(normals, np.float64).reshape(-1, 3),
        surface.radius,
        np.int64(surface.mask),
        surface.start,
        surface.position,
        surface.normal,
        surface.flux,
        surface.light,
        _scale(surface, radiance),
        MIN_NORMAL_COS,
        out,
    )
    return out
