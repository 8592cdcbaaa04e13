"""The render delegate: owns the Embree scene built from a ``Scene`` (Hydra's commit step).

Each curves batch becomes one Embree curve geometry (native round tubes or flat ribbons of
the matching basis), each mesh one triangle geometry. Hits report the global curve index
or the global triangle index as ``item``, so the shader reaches per-curve parameters and
per-triangle colors without knowing about geometries.
"""

from __future__ import annotations

import numpy as np


class RenderDelegate:
    def __init__(self, curve_shape: str = "round"):
        self.curve_shape = curve_shape
        self.shadow_ribbons = False
        self.embree = None
        self._curve_geometry = {}  # prim path -> geom id
        self.triangle_color = np.zeros((0, 3), np.float32)

    def populate(self, scene) -> None:
        """Build the Embree scene for ``scene`` from scratch and commit it."""
        from usdhair.embree.binding import EmbreeScene

        self.close()
        self.embree = EmbreeScene(shadow_ribbons=self.shadow_ribbons)
        self._curve_geometry = {}
        for batch in scene.curves:
            if len(batch.segment_index) == 0:
                continue
            gid = self.embree.add_curves(
                batch.points,
                batch.radii,
                batch.segment_index,
                batch.basis,
                self.curve_shape,
                batch.segment_item,
            )
            self._curve_geometry[batch.prim_path] = gid
        colors = []
        for mesh in scene.meshes:
            if len(mesh.indices) == 0:
                continue
            items = np.arange(mesh.tri_offset, mesh.tri_offset + len(mesh.indices), dtype=np.int32)
            self.embree.add_triangles(mesh.vertices, mesh.indices, items)
            colors.append(mesh.color)
        self.triangle_color = (
            np.concatenate(colors).astype(np.float32) if colors else np.zeros((0, 3), np.float32)
        )
        self.embree.commit()

    def ensure_shadow_ribbons(self) -> None:
        """Give the Embree scene its ribbon BVH for shadow rays (shared control points),
        now and after every rebuild; the shadow methods that walk ribbons ask for it."""
        self.shadow_ribbons = True
        if self.embree is not None:
            self.embree.enable_shadow_ribbons()

    def update_points(self, batch) -> None:
        """New positions for a curves prim whose topology did not change (re-commit only)."""
        gid = self._curve_geometry[batch.prim_path]
        self.embree.update_curves(gid, batch.points, batch.radii)
        self.embree.commit()

    def close(self) -> None:
        if self.embree is not None:
            self.embree.close()
            self.embree = None
