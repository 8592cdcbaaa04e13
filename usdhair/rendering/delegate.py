"""The render delegate: owns the Embree scene built from a ``Scene`` (Hydra's commit step).

Each curves batch becomes one Embree curve geometry (native round tubes or flat ribbons of
the matching basis), each mesh one triangle geometry. Hits report the global curve index
or the global triangle index as ``item``, so the shader reaches per-curve parameters and
per-triangle colors without knowing about geometries.
"""

from __future__ import annotations

import os

import numpy as np

# Curve segments above which the Embree BVHs are built compact (leaves index the control
# points instead of copying them: ~40 bytes a segment instead of ~115, no slower to trace;
# docs/scale.md). Below it the BVH layout is the one every image so far was rendered with:
# the compact one finds the same crossings in another order, so shadow sums differ in float
# rounding. USDHAIR_EMBREE_COMPACT=1 or 0 forces either layout.
COMPACT_SEGMENTS = 1 << 22
COMPACT_ENV = "USDHAIR_EMBREE_COMPACT"


def compact_bvh(n_segments: int) -> bool:
    """Whether a scene of ``n_segments`` curve segments gets compact BVHs."""
    forced = os.environ.get(COMPACT_ENV, "").strip()
    if forced in ("0", "1"):
        return forced == "1"
    return n_segments > COMPACT_SEGMENTS


class RenderDelegate:
    def __init__(self, curve_shape: str = "round"):
        self.curve_shape = curve_shape
        self.shadow_ribbons = False
        self.embree = None
        self._curve_geometry = {}  # prim path -> geom id
        self._built = None  # (curves, meshes) of the scene populate built from (refit compares)
        self.triangle_color = np.zeros((0, 3), np.float32)

    def populate(self, scene) -> None:
        """Build the Embree scene for ``scene`` from scratch and commit it."""
        from usdhair.embree.binding import EmbreeScene

        self.close()
        n_segments = sum(len(batch.segment_index) for batch in scene.curves)
        self.embree = EmbreeScene(shadow_ribbons=self.shadow_ribbons, compact=compact_bvh(n_segments))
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
        self._built = (list(scene.curves), list(scene.meshes))

    def refit(self, scene) -> bool:
        """Give the Embree scene ``scene``'s curve points and widths when everything else
        is what it was built from (the same curves prims, segments and basis, the same
        meshes and colors); then re-commit only if some points moved and return True.
        False (nothing touched) when anything else differs: call :meth:`populate`."""
        if self.embree is None or self._built is None:
            return False
        curves, meshes = self._built
        if len(curves) != len(scene.curves) or len(meshes) != len(scene.meshes):
            return False
        for old, new in zip(curves, scene.curves):
            if not _same_topology(old, new):
                return False
        for old, new in zip(meshes, scene.meshes):
            if not _same_mesh(old, new):
                return False
        moved = [
            new
            for old, new in zip(curves, scene.curves)
            if not (np.array_equal(old.points, new.points) and np.array_equal(old.radii, new.radii))
        ]
        for batch in moved:
            if batch.prim_path in self._curve_geometry:
                self.update_points(batch, commit=False)
        if moved:
            self.embree.commit()
        self._built = (list(scene.curves), list(meshes))
        return True

    def ensure_shadow_ribbons(self) -> None:
        """Give the Embree scene its ribbon BVH for shadow rays (shared control points),
        now and after every rebuild; the shadow methods that walk ribbons ask for it."""
        self.shadow_ribbons = True
        if self.embree is not None:
            self.embree.enable_shadow_ribbons()

    def update_points(self, batch, *, commit: bool = True) -> None:
        """New positions for a curves prim whose topology did not change (re-commit only;
        ``commit=False`` leaves the commit to the caller, once for several prims)."""
        gid = self._curve_geometry[batch.prim_path]
        self.embree.update_curves(gid, batch.points, batch.radii)
        if commit:
            self.embree.commit()

    def close(self) -> None:
        if self.embree is not None:
            self.embree.close()
            self.embree = None
        self._built = None


def _same_topology(old, new) -> bool:
    """Whether curves batch ``new`` can take ``old``'s Embree geometry (points may move)."""
    return (
        old.prim_path == new.prim_path
        and old.basis == new.basis
        and old.points.shape == new.points.shape
        and np.array_equal(old.segment_index, new.segment_index)
        and np.array_equal(old.segment_item, new.segment_item)
    )


def _same_mesh(old, new) -> bool:
    """Whether mesh batch ``new`` is ``old`` as built (meshes are not refitted)."""
    return (
        old.prim_path == new.prim_path
        and old.tri_offset == new.tri_offset
        and np.array_equal(old.vertices, new.vertices)
        and np.array_equal(old.indices, new.indices)
        and np.array_equal(old.color, new.color)
    )
