"""Camera rays from a ``scene.Camera`` record (UsdGeom.Camera conventions).

UsdGeom cameras look down their local −Z with +Y up. Focal length and apertures share one
unit (tenths of a scene unit, "millimetres" by convention), so a perspective ray direction
is ``(x_film / focal, y_film / focal, −1)``; an orthographic camera's aperture is the film
size in tenths of a scene unit. When the image aspect differs from the aperture aspect, the
aperture is expanded to fit (UsdRenderSettings' fallback ``aspectRatioConformPolicy``,
"expandAperture").

Pixel samples are stratified: a jittered ``n × n`` grid when ``spp`` is a square, otherwise
the R2 low-discrepancy sequence (Roberts 2018) rotated per pixel; both are a pure function
of the seed, so renders are deterministic.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

# R2 sequence generator: the plastic number's inverses (Roberts, "The unreasonable
# effectiveness of quasirandom sequences", 2018).
_PLASTIC = 1.32471795724474602596
_R2 = np.array([1.0 / _PLASTIC, 1.0 / (_PLASTIC * _PLASTIC)])


@dataclass
class RayBatch:
    origins: np.ndarray  # (P, 3) float32, world
    directions: np.ndarray  # (P, 3) float32, unit, world
    tnear: np.ndarray  # (P,) float32, clipping range along the ray
    tfar: np.ndarray  # (P,) float32
    depth_scale: np.ndarray  # (P,) float32: camera-space depth = t * depth_scale
    pixels: np.ndarray = None  # (P,) int64 row-major index of each ray's pixel in the full image


@dataclass
class CameraModel:
    """Everything needed to turn pixel coordinates into world rays."""

    to_world: np.ndarray  # (4, 4) float64, column-vector convention
    orthographic: bool
    half_width: float  # film half extents after conforming, in focal-length units
    half_height: float  # (perspective) or in scene units (orthographic)
    offset_x: float
    offset_y: float
    near: float
    far: float
    width: int
    height: int
    # (x0, y0, x1, y1): rays for this tile of the image only; None: every pixel. A pixel's
    # samples are the same whatever the window (usdhair.pipeline.tiles relies on it).
    window: tuple | None = None

    @classmethod
    def from_scene_camera(cls, camera, width: int, height: int, pixel_aspect: float = 1.0):
        h_ap = float(camera.horizontal_aperture)
        v_ap = float(camera.vertical_aperture)
        image_aspect = (width * pixel_aspect) / max(height, 1)
        # expandAperture: grow the aperture that is too small for the image aspect.
        if h_ap / v_ap < image_aspect:
            h_ap = v_ap * image_aspect
        else:
            v_ap = h_ap / image_aspect
        ortho = camera.projection == "orthographic"
        if ortho:
            scale = 0.1  # apertures are tenths of a scene unit
        else:
            scale = 1.0 / float(camera.focal_length)
        near, far = camera.clipping_range
        return cls(
            to_world=np.asarray(camera.to_world, dtype=np.float64),
            orthographic=ortho,
            half_width=0.5 * h_ap * scale,
            half_height=0.5 * v_ap * scale,
            offset_x=float(camera.horizontal_aperture_offset) * scale,
            offset_y=float(camera.vertical_aperture_offset) * scale,
            near=float(near),
            far=float(far),
            width=int(width),
            height=int(height),
        )

    @property
    def position(self) -> np.ndarray:
        return self.to_world[:3, 3].copy()

    def pixel_ids(self) -> np.ndarray:
        """Row-major full-image indices of the pixels ``generate`` returns, in its order."""
        if self.window is None:
            return np.arange(self.width * self.height, dtype=np.int64)
        x0, y0, x1, y1 = self.window
        return (
            np.arange(y0, y1, dtype=np.int64)[:, None] * self.width
            + np.arange(x0, x1, dtype=np.int64)[None, :]
        ).ravel()

    def pixel_offsets(self, sample_index: int, spp: int, seed: int) -> np.ndarray:
        """(P, 2) sub-pixel positions in [0, 1)² for one sample pass, stratified (drawn for
        the whole image, then the window's pixels taken: a tile sees the same samples)."""
        full = self._full_offsets(sample_index, spp, seed)
        return full if self.window is None else full[self.pixel_ids()]

    def _full_offsets(self, sample_index, spp, seed):
        n_pixels = self.width * self.height
        rng = np.random.default_rng([seed, 0x5EED, sample_index])
        n = int(round(math.sqrt(spp)))
        if n * n == spp:
            sx, sy = sample_index % n, sample_index // n
            jitter = rng.random((n_pixels, 2))
            return (np.array([sx, sy]) + jitter) / n
        # Per-pixel rotation (fixed for a seed) of the shared R2 point of this pass.
        rotation = np.random.default_rng([seed, 0xC0FFEE]).random((n_pixels, 2))
        return (rotation + (sample_index + 0.5) * _R2) % 1.0

    def generate(self, sample_index: int, spp: int, seed: int) -> RayBatch:
        """Rays through every pixel (row-major, row 0 at the top) for one sample pass."""
        w, h = self.width, self.height
        offsets = self.pixel_offsets(sample_index, spp, seed)
        ids = self.pixel_ids()
        cols = (ids % w).astype(np.float64)
        rows = (ids // w).astype(np.float64)
        ndc_x = 2.0 * (cols + offsets[:, 0]) / w - 1.0
        ndc_y = 1.0 - 2.0 * (rows + offsets[:, 1]) / h
        film_x = ndc_x * self.half_width + self.offset_x
        film_y = ndc_y * self.half_height + self.offset_y
        rot = self.to_world[:3, :3]
        eye = self.to_world[:3, 3]
        if self.orthographic:
            local_origins = np.stack([film_x, film_y, np.zeros_like(film_x)], axis=1)
            origins = local_origins @ rot.T + eye
            forward = rot @ np.array([0.0, 0.0, -1.0])
            norm = np.linalg.norm(forward)
            directions = np.broadcast_to(forward / norm, origins.shape)
            depth_scale = np.full(len(origins), 1.0 / norm)
            tnear = np.full(len(origins), self.near * norm)
            tfar = np.full(len(origins), self.far * norm)
        else:
            local = np.stack([film_x, film_y, -np.ones_like(film_x)], axis=1)
            world = local @ rot.T
            length = np.linalg.norm(world, axis=1)
            directions = world / length[:, None]
            origins = np.broadcast_to(eye, directions.shape)
            # |world| = s·|local| for a transform with uniform scale s; camera depth of the
            # point at world distance t is t / |world|, and the clipping planes sit at
            # depth near/far.
            depth_scale = 1.0 / length
            tnear = self.near * length
            tfar = self.far * length
        return RayBatch(
            origins=np.ascontiguousarray(origins, dtype=np.float32),
            directions=np.ascontiguousarray(directions, dtype=np.float32),
            tnear=np.ascontiguousarray(tnear, dtype=np.float32),
            tfar=np.ascontiguousarray(tfar, dtype=np.float32),
            depth_scale=np.ascontiguousarray(depth_scale, dtype=np.float32),
            pixels=ids,
        )
