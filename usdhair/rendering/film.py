"""The film: one accumulation buffer per AOV, resolved into images at the end.

Every light contribution is added to exactly one component buffer; the beauty is *defined*
as the sum of the component buffers (never accumulated separately), so "beauty equals the
sum of the components" holds exactly. Alpha is the fraction of samples that hit hair or a
mesh; depth is the camera-space depth of the nearest hit seen (0 where nothing was hit).
Beauty is premultiplied over black: background pixels are (0, 0, 0, 0).
"""

from __future__ import annotations

import numpy as np

# Canonical order of every component a model can produce (EXR layer order).
COMPONENTS = (
    "specular",
    "transmission",
    "subspecular",
    "glints",
    "volumeDiffuse",
    "volumeTransmission",
    "residual",  # physical model: light after more than two internal reflections
    "diffuse",  # Kajiya-Kay diffuse and Lambert meshes
)
BEAUTY = "beauty"
DEPTH = "depth"
ALPHA = "alpha"
# RenderVar sourceName spellings that mean the beauty.
BEAUTY_ALIASES = ("color", "Ci", "beauty", "rgba", "RGBA", "C")


class Film:
    def __init__(self, width: int, height: int):
        self.width = int(width)
        self.height = int(height)
        n = self.width * self.height
        self.samples = 0
        self.components = {name: np.zeros((n, 3), np.float64) for name in COMPONENTS}
        self.coverage = np.zeros(n, np.float64)
        self.depth = np.full(n, np.inf, np.float64)

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    def add(self, name: str, pixels: np.ndarray, values: np.ndarray) -> None:
        """Add (K, 3) radiance to the pixels (K,). Pixels may repeat (np.add.at)."""
        if len(pixels):
            np.add.at(self.components[name], pixels, values)

    def add_unique(self, name: str, pixels: np.ndarray, values: np.ndarray) -> None:
        """Like ``add`` when every pixel occurs once (one camera sample per pixel per pass)."""
        if len(pixels):
            self.components[name][pixels] += values

    def add_coverage(self, pixels: np.ndarray, depth: np.ndarray) -> None:
        if len(pixels):
            self.coverage[pixels] += 1.0
            np.minimum.at(self.depth, pixels, depth)

    def end_pass(self) -> None:
        self.samples += 1

    def images(self, aovs=None) -> dict[str, np.ndarray]:
        """Resolve to ``{name: (H, W, C) float32}``: beauty (RGBA), depth (1), components (3).

        ``aovs`` limits the component layers returned (beauty and depth always come)."""
        h, w = self.height, self.width
        scale = 1.0 / max(self.samples, 1)
        comps = {name: buf * scale for name, buf in self.components.items()}
        rgb = np.zeros((self.n_pixels, 3), np.float64)
        for buf in comps.values():
            rgb += buf
        alpha = self.coverage * scale
        beauty = np.concatenate([rgb, alpha[:, None]], axis=1)
        depth = np.where(np.isfinite(self.depth), self.depth, 0.0)
        out = {
            BEAUTY: beauty.reshape(h, w, 4).astype(np.float32),
            DEPTH: depth.reshape(h, w, 1).astype(np.float32),
        }
        wanted = COMPONENTS if aovs is None else [a for a in COMPONENTS if a in set(aovs)]
        for name in wanted:
            out[name] = comps[name].reshape(h, w, 3).astype(np.float32)
        return out
