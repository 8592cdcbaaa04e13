"""Where a distant light's photons can hit the scene: the cells of its emission square.

A distant light's photons leave a plane across the scene's bounding sphere, facing the
light (``photons.emit``). Most of that disk sees nothing: on the bundled grooms at 128²,
three photons in four missed every curve and mesh, and their rays were a fifth of the
map's walk. The footprint is a FOOTPRINT_CELLS² grid over the square about the disk, each
cell marked when the light's rays through it may reach a curve segment (the box of its
control points, which holds the curve for every basis but Catmull-Rom, whose box is
widened for it) or a triangle, widened by the curve's radius and by how far the light's
cone lets a ray drift across the sphere. Photons drawn uniformly over the marked cells at
the disk's density (their count scaled by the marked area over the disk's) are the disk's
photons less those that would have hit nothing: the same estimate, fewer rays.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

from usdhair.embree.binding import BASIS_CATMULL_ROM, BASIS_CODES, BASIS_LINEAR

FOOTPRINT_CELLS = 64  # cells along each side of the emission square
# Used only when it saves this share of the disk's photons at least (else the disk).
MIN_SAVING = 0.05
# Catmull-Rom's weights dip to -0.074: its segment may leave its control points' box by up
# to 0.15 of the box's extent; widened by a quarter of it.
CATMULL_ROM_WIDEN = 0.25
EDGE_MARGIN = 1e-4  # of the sphere's radius: float32 rounding of the traced geometry


@njit(cache=True, fastmath=False)
def disk_basis(ax, ay, az):
    """Unit axis a and two unit vectors b, c across it (c = a × b): the frame of a
    distant light's emission plane. Returns (ok, a, b, c) as 3-tuples."""
    an = math.sqrt(ax * ax + ay * ay + az * az)
    if not an > 0.0:
        return False, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)
    ax, ay, az = ax / an, ay / an, az / an
    if abs(ax) < 0.9:
        bx, by, bz = 0.0, az, -ay
    else:
        bx, by, bz = -az, 0.0, ax
    bn = math.sqrt(bx * bx + by * by + bz * bz)
    bx, by, bz = bx / bn, by / bn, bz / bn
    cx, cy, cz = ay * bz - az * by, az * bx - ax * bz, ax * by - ay * bx
    return True, (ax, ay, az), (bx, by, bz), (cx, cy, cz)


@njit(cache=True, fastmath=False)
def _mark_box(lo_x, hi_x, lo_y, hi_y, radius, cell, n, mask):
    """Mark the cells of the square [-radius, radius]² that the box overlaps."""
    i0 = max(int(math.floor((lo_x + radius) / cell)), 0)
    i1 = min(int(math.floor((hi_x + radius) / cell)), n - 1)
    j0 = max(int(math.floor((lo_y + radius) / cell)), 0)
    j1 = min(int(math.floor((hi_y + radius) / cell)), n - 1)
    for j in range(j0, j1 + 1):
        for i in range(i0, i1 + 1):
            mask[j * n + i] = True


@njit(cache=True, fastmath=False)
def _boxed(points, k, b, c, centre, lo_x, hi_x, lo_y, hi_y):
    """The box (lo_x, hi_x, lo_y, hi_y) grown by point k projected on (b, c) about ``centre``."""
    px = points[k, 0] - centre[0]
    py = points[k, 1] - centre[1]
    pz = points[k, 2] - centre[2]
    x = px * b[0] + py * b[1] + pz * b[2]
    y = px * c[0] + py * c[1] + pz * c[2]
    return min(lo_x, x), max(hi_x, x), min(lo_y, y), max(hi_y, y)


@njit(cache=True, fastmath=False)
def _mark_segments(points, radii, segment_index, count, widen, b, c, centre, radius, pad, cell, n, mask):
    """Each segment's control points (``count`` from its first) projected on (b, c) about
    ``centre``, boxed, widened by ``widen`` of the box and by its largest radius + ``pad``."""
    for s in range(segment_index.shape[0]):
        first = int(segment_index[s])
        lo_x = lo_y = math.inf
        hi_x = hi_y = -math.inf
        r_max = 0.0
        for k in range(first, first + count):
            lo_x, hi_x, lo_y, hi_y = _boxed(points, k, b, c, centre, lo_x, hi_x, lo_y, hi_y)
            r_max = max(r_max, abs(radii[k]))
        grow_x = widen * (hi_x - lo_x) + r_max + pad
        grow_y = widen * (hi_y - lo_y) + r_max + pad
        _mark_box(lo_x - grow_x, hi_x + grow_x, lo_y - grow_y, hi_y + grow_y, radius, cell, n, mask)


@njit(cache=True, fastmath=False)
def _mark_triangles(vertices, indices, b, c, centre, radius, pad, cell, n, mask):
    """Each triangle's box on (b, c) about ``centre``, widened by ``pad``."""
    for t in range(indices.shape[0]):
        lo_x = lo_y = math.inf
        hi_x = hi_y = -math.inf
        for k in range(3):
            lo_x, hi_x, lo_y, hi_y = _boxed(vertices, indices[t, k], b, c, centre, lo_x, hi_x, lo_y, hi_y)
        _mark_box(lo_x - pad, hi_x + pad, lo_y - pad, hi_y + pad, radius, cell, n, mask)


def footprint(scene, axis, cos_half, centre, radius):
    """The marked cells (sorted int64 indices j · FOOTPRINT_CELLS + i) and the cell size of a
    distant light along ``axis`` (toward the light) with a cone of half-angle acos(cos_half),
    or None when the disk is as good (nothing saved, a wide cone, no frame)."""
    ok, _, b, c = disk_basis(float(axis[0]), float(axis[1]), float(axis[2]))
    if not ok or not radius > 0.0:
        return None
    cos_half = min(max(float(cos_half), -1.0), 1.0)
    if cos_half < 0.5:  # a cone wider than 60°: its rays drift across the whole disk
        return None
    tan_half = math.sqrt(max(1.0 - cos_half * cos_half, 0.0)) / cos_half
    # A ray leaves the plane 2 R from the centre and crosses the sphere within 3 R of it.
    pad = 3.0 * radius * tan_half + EDGE_MARGIN * radius
    n = FOOTPRINT_CELLS
    cell = 2.0 * radius / n
    mask = np.zeros(n * n, np.bool_)
    centre = np.asarray(centre, np.float64)
    b = np.array(b)
    c = np.array(c)
    for batch in scene.curves:
        if len(batch.segment_index) == 0:
            continue
        basis = BASIS_CODES.get(batch.basis, BASIS_LINEAR)
        count = 2 if basis == BASIS_LINEAR else 4
        widen = CATMULL_ROM_WIDEN if basis == BASIS_CATMULL_ROM else 0.0
        _mark_segments(
            np.asarray(batch.points),
            np.asarray(batch.radii),
            batch.segment_index,
            count,
            widen,
            b,
            c,
            centre,
            radius,
            pad,
            cell,
            n,
            mask,
        )
    for mesh in scene.meshes:
        if len(mesh.vertices) and len(mesh.indices):
            _mark_triangles(
                np.asarray(mesh.vertices),
                np.asarray(mesh.indices).reshape(-1, 3),
                b,
                c,
                centre,
                radius,
                pad,
                cell,
                n,
                mask,
            )
    cells = np.nonzero(mask)[0].astype(np.int64)
    if len(cells) * cell * cell > (1.0 - MIN_SAVING) * math.pi * radius * radius:
        return None
    return cells, cell


def photon_count(count, cells, cell, radius) -> int:
    """Photons over ``cells`` at the density of ``count`` over the disk of ``radius``."""
    share = len(cells) * cell * cell / (math.pi * radius * radius)
    return max(int(round(count * share)), 1) if len(cells) else 0
