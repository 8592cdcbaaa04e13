"""Image tiles: render a window of the image, and merge windows back into the image.

A tile is bit for bit the same pixels as the whole image rendered at once: the camera
draws a pixel's sub-pixel offsets for the whole image and keeps the window's
(``CameraModel.window``), and the light samples are keyed by the pixel's index in the
image (``integrators/direct.py``). Only the dual-scattering integrator renders tiles: the
path tracer keys its numbers by the film row, which a tile would change.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np


def split(width: int, height: int, count: int) -> list[tuple]:
    """About ``count`` windows ``(x0, y0, x1, y1)`` covering the image, row-major: a grid of
    columns × rows as square as the count allows (fewer tiles if the image is smaller)."""
    count = max(1, min(int(count), width * height))
    cols = max(1, min(width, round(math.sqrt(count * width / height))))
    rows = max(1, min(height, math.ceil(count / cols)))
    xs = np.linspace(0, width, cols + 1).round().astype(int)
    ys = np.linspace(0, height, rows + 1).round().astype(int)
    return [
        (int(xs[i]), int(ys[j]), int(xs[i + 1]), int(ys[j + 1]))
        for j in range(rows)
        for i in range(cols)
        if xs[i + 1] > xs[i] and ys[j + 1] > ys[j]
    ]


def render_tile(session, window):
    """Render ``window`` of the session's frame with the dual-scattering integrator; the
    result is a ``RenderResult`` of the window's size."""
    from usdhair.integrators.direct import render_pass
    from usdhair.rendering import film as film_mod
    from usdhair.rendering.options import Stats

    stats = Stats()
    camera = session.begin_frame(stats)
    x0, y0, x1, y1 = window
    if not (0 <= x0 < x1 <= camera.width and 0 <= y0 < y1 <= camera.height):
        raise ValueError(f"tile {window} is outside the {camera.width}x{camera.height} image")
    tile_camera = dataclasses.replace(camera, window=tuple(int(v) for v in window))
    film = film_mod.Film(x1 - x0, y1 - y0)
    t0 = time.perf_counter()
    for s in range(session.options.spp):
        render_pass(session.prepared, tile_camera, film, s, session.options, stats)
        film.end_pass()
    stats.add("render", time.perf_counter() - t0)
    return session.finish_frame(film, stats)


def merge(width: int, height: int, pieces) -> dict:
    """``{layer: (H, W, C)}`` from ``[(window, {layer: (h, w, C)}), ...]`` covering the image.

    Every tile must carry the same layers, and together they must cover each pixel once."""
    pieces = list(pieces)
    layers = None
    covered = np.zeros((height, width), np.int32)
    out = {}
    for window, images in pieces:
        x0, y0, x1, y1 = window
        if layers is None:
            layers = list(images)
            out = {
                name: np.zeros((height, width, images[name].shape[2]), images[name].dtype) for name in layers
            }
        if list(images) != layers:
            raise ValueError(f"tile {window} has layers {list(images)}, not {layers}")
        for name in layers:
            out[name][y0:y1, x0:x1] = images[name]
        covered[y0:y1, x0:x1] += 1
    if layers is None or not np.all(covered == 1):
        raise ValueError("the tiles do not cover the image exactly once")
    return out
