"""Expected hair crossings along a shading point's light line, for ``--ms transport``.

The tabulated transport (usdhair/shading/ms_tables.py) is indexed by the slab a point sits
in: how many fibers its light line is expected to cross toward the light (n_front) and
away from it (n_behind). One line's random count is a poor estimate of that mean (tabulating
by it over-predicts 1.3-3x on the slab, docs/multiple_scattering.md), so both come from a
density field of the hair: the voxel grid of expected crossings per unit length that the
``voxel`` shadow method builds per light (usdhair/embree/shadows.py), marched both ways.
The line away from the light stops at the first mesh (a head ends the hair behind a point).
Dome lights have no direction to voxelize toward: their lines use the exact walk's counts.
"""

from __future__ import annotations

import numpy as np

from usdhair.embree import shadows as shadows_mod
from usdhair.embree import trace

# The march must not stop early: the count, not Tf, is wanted.
NO_CUTOFF = -1e30
# Bisection steps for the distance to the first mesh behind a point (relative 2^-8 of the ray).
MESH_BISECTION_STEPS = 8
FAR = 1e30


class LightLines:
    """Per scene: ``crossings(light, origins, directions, tfar)`` → (n_front, n_behind)."""

    def __init__(self, embree, scene, lights, tables: shadows_mod.ShadowTables):
        self.embree = embree
        self.lights = lights
        self.field = shadows_mod.VoxelShadows(embree, scene, lights, tables, log_tf_cutoff=NO_CUTOFF)
        self.exact = shadows_mod.ExactShadows(embree, tables, log_tf_cutoff=NO_CUTOFF)

    def _mesh_distance(self, origins, directions, extent):
        """Distance to the first mesh along each ray (``extent`` where none is closer)."""
        hi = np.full(len(origins), extent, np.float32)
        blocked = trace.mesh_occlusion(self.embree, origins, directions, hi)
        if not blocked.any():
            return hi
        rows = np.nonzero(blocked)[0]
        lo = np.zeros(len(rows), np.float32)
        top = hi[rows].copy()
        o, d = origins[rows], directions[rows]
        for _ in range(MESH_BISECTION_STEPS):
            mid = 0.5 * (lo + top)
            hit = trace.mesh_occlusion(self.embree, o, d, mid)
            top = np.where(hit, mid, top)
            lo = np.where(hit, lo, mid)
        hi[rows] = top
        return hi

    def crossings(self, light_index, origins, directions, tfar):
        origins = np.ascontiguousarray(origins, np.float32)
        directions = np.ascontiguousarray(directions, np.float32)
        back = np.ascontiguousarray(-directions)
        extent = float(np.linalg.norm(self.field.grid.size * self.field.grid.dims)) * 2.0
        behind = self._mesh_distance(origins, back, extent)
        if shadows_mod.light_anchor(self.lights, light_index) is None:
            none = np.full(len(origins), -1, np.int32)
            zeros = np.zeros(len(origins), np.float32)

            def count(d, far):
                q = shadows_mod.ShadowQuery(origins, d, far, none, none, zeros)
                return self.exact.trace(light_index, q).crossings

            return count(directions, tfar), count(back, behind)
        front = self.field.march(light_index, origins, directions, tfar).crossings
        return front, self.field.march(light_index, origins, back, behind).crossings
