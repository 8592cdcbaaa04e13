"""The film: one accumulation buffer per AOV, resolved into images at the end.

Every light contribution is added to exactly one component buffer; the beauty is *defined*
as the sum of the component buffers (never accumulated separately), so "beauty equals the
sum of the components" holds exactly. Alpha is the fraction of samples that hit hair or a
mesh; depth is the camera-space depth of the nearest hit seen (0 where nothing was hit).
Beauty is premultiplied over black: background pixels are (0, 0, 0, 0).
"""

from __future__ import annotations

import numpy as np
from numba import njit, prange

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
# Rows below which a scatter runs on the calling thread (a parallel launch costs more),
# and rows per parallel task above it.
PARALLEL_ROWS = 16384
ROW_CHUNK = 4096


class Film:
    def __init__(self, width: int, height: int):
        self.width = int(width)
        self.height = int(height)
        n = self.width * self.height
        self.samples = 0
        # One buffer for every component, so a shading point adds all of its components in
        # one scatter (``add_components``); ``components`` names its (n, 3) views.
        self._buffer = np.zeros((n, len(COMPONENTS), 3), np.float64)
        self.components = {name: self._buffer[:, i] for i, name in enumerate(COMPONENTS)}
        self.coverage = np.zeros(n, np.float64)
        self.depth = np.full(n, np.inf, np.float64)

    @property
    def buffer(self) -> np.ndarray:
        """The (n, len(COMPONENTS), 3) float64 sums, for kernels that shade straight into
        the film (``artist.shade_add``)."""
        return self._buffer

    @property
    def n_pixels(self) -> int:
        return self.width * self.height

    def add(self, name: str, pixels: np.ndarray, values: np.ndarray) -> None:
        """Add (K, 3) radiance to the pixels (K,). Pixels may repeat (np.add.at)."""
        if len(pixels):
            np.add.at(self.components[name], pixels, values)

    def add_unique(self, name: str, pixels: np.ndarray, values: np.ndarray) -> None:
        """Like ``add`` when every pixel occurs once (one camera sample per pixel per pass)."""
        if not len(pixels):
            return
        values = np.asarray(values)
        if values.shape != (len(pixels), 3) or values.dtype not in (np.float32, np.float64):
            self.components[name][pixels] += values
            return
        pixels = np.asarray(pixels, np.int64)
        column = COMPONENTS.index(name)
        if len(pixels) >= PARALLEL_ROWS:
            _add_values_parallel(self._buffer, pixels, column, values)
        else:
            _add_value_rows(0, len(pixels), self._buffer, pixels, column, values)

    def add_components(self, pixels, columns, values, weight) -> None:
        """``values[:, j] * weight`` added to component ``COMPONENTS[columns[j]]`` of each
        pixel (K,), every pixel once; a column of −1 is skipped. (K, J, 3) shaded components
        and their (K, 3) weight in one pass over the rows, as ``add_unique`` of each
        product would add them."""
        if len(pixels) and len(columns):
            columns = np.asarray(columns, np.int64)
            if len(pixels) >= PARALLEL_ROWS:
                _add_weighted_parallel(self._buffer, pixels, columns, values, weight)
            else:
                _add_weighted_rows(0, len(pixels), self._buffer, pixels, columns, values, weight)

    def add_coverage(self, pixels: np.ndarray, depth: np.ndarray) -> None:
        """One hit more in each pixel (K,), and its depth kept where it is the nearest."""
        if len(pixels):
            _add_coverage(self.coverage, self.depth, pixels, depth)

    def end_pass(self) -> None:
        self.samples += 1

    def images(self, aovs=None) -> dict[str, np.ndarray]:
        """Resolve to ``{name: (H, W, C) float32}``: beauty (RGBA), depth (1), components (3).

        ``aovs`` limits the component layers returned (beauty and depth always come)."""
        h, w = self.height, self.width
        scale = 1.0 / max(self.samples, 1)
        beauty, layers = _resolve(self._buffer, self.coverage, scale)
        depth = np.where(np.isfinite(self.depth), self.depth, 0.0)
        out = {
            BEAUTY: beauty.reshape(h, w, 4),
            DEPTH: depth.reshape(h, w, 1).astype(np.float32),
        }
        wanted = COMPONENTS if aovs is None else [a for a in COMPONENTS if a in set(aovs)]
        for name in wanted:
            out[name] = layers[COMPONENTS.index(name)].reshape(h, w, 3)
        return out


@njit(cache=True, fastmath=False)
def _add_weighted_rows(first, last, buffer, pixels, columns, values, weight):
    # The product in the inputs' own precision, then added in float64: what numpy's
    # ``buffer[pixels] += values * weight`` does, so either path gives the same sums.
    for k in range(first, last):
        p = pixels[k]
        for j in range(columns.shape[0]):
            col = columns[j]
            if col < 0:
                continue
            for c in range(3):
                buffer[p, col, c] += values[k, j, c] * weight[k, c]


@njit(cache=True, fastmath=False, parallel=True)
def _add_weighted_parallel(buffer, pixels, columns, values, weight):
    # Each pixel once: rows on different threads never add to the same pixel.
    n = pixels.shape[0]
    for chunk in prange((n + ROW_CHUNK - 1) // ROW_CHUNK):
        first, last = chunk * ROW_CHUNK, min(n, (chunk + 1) * ROW_CHUNK)
        _add_weighted_rows(first, last, buffer, pixels, columns, values, weight)


@njit(cache=True, fastmath=False)
def _add_value_rows(first, last, buffer, pixels, column, values):
    for k in range(first, last):
        p = pixels[k]
        for c in range(3):
            buffer[p, column, c] += values[k, c]


@njit(cache=True, fastmath=False, parallel=True)
def _add_values_parallel(buffer, pixels, column, values):
    n = pixels.shape[0]
    for chunk in prange((n + ROW_CHUNK - 1) // ROW_CHUNK):
        first, last = chunk * ROW_CHUNK, min(n, (chunk + 1) * ROW_CHUNK)
        _add_value_rows(first, last, buffer, pixels, column, values)


@njit(cache=True, fastmath=False)
def _add_coverage(coverage, nearest, pixels, depth):
    # np.minimum's rule (a NaN depth wins, a NaN kept stays), without np.minimum.at's cost.
    for k in range(pixels.shape[0]):
        p = pixels[k]
        coverage[p] += 1.0
        d = float(depth[k])
        if d < nearest[p] or d != d:
            nearest[p] = d


@njit(cache=True, fastmath=False, parallel=True)
def _resolve(buffer, coverage, scale):
    """(beauty (n, 4), layers (C, n, 3)) in float32: each component scaled in float64, the
    beauty their sum in component order (so it is the sum of the layers) and the alpha."""
    n, n_comp = buffer.shape[0], buffer.shape[1]
    beauty = np.empty((n, 4), np.float32)
    layers = np.empty((n_comp, n, 3), np.float32)
    for p in prange(n):
        for c in range(3):
            total = 0.0
            for i in range(n_comp):
                value = buffer[p, i, c] * scale
                layers[i, p, c] = value
                total += value
            beauty[p, c] = total
        beauty[p, 3] = coverage[p] * scale
    return beauty, layers
