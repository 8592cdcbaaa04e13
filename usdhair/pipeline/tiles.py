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


# numpy dtype -> OpenImageIO TypeDesc name: the pixel types a layer may have.
OIIO_TYPES = {
    "float16": "half",
    "float32": "float",
    "float64": "double",
    "uint8": "uint8",
    "int8": "int8",
    "uint16": "uint16",
    "int16": "int16",
    "uint32": "uint",
    "int32": "int",
}


def merge(width: int, height: int, pieces) -> dict:
    """``{layer: (H, W, C)}`` from ``[(window, {layer: (h, w, C)}), ...]`` covering the image.

    Each layer is assembled in an OpenImageIO ``ImageBuf`` of its own channel count and
    pixel type, every tile's pixels written at its window (``set_pixels`` on the tile's
    ROI: an exact copy, once; a tile ImageBuf pasted would copy each pixel twice).
    Every tile must carry the same layers with the same channels and types, be the size of
    its window inside the image, and together the tiles must cover each pixel once: else a
    ValueError naming the tile."""
    import OpenImageIO as oiio

    pieces = list(pieces)
    if not pieces:
        raise ValueError("no tiles to merge")
    first = pieces[0][1]
    layers = list(first)
    for name in layers:
        if first[name].ndim != 3 or first[name].dtype.name not in OIIO_TYPES:
            raise ValueError(
                f"layer {name!r}: expected (h, w, C) pixels, got {first[name].shape} {first[name].dtype}"
            )
    kinds = {name: (first[name].shape[2], first[name].dtype) for name in layers}
    types = {name: oiio.TypeDesc(OIIO_TYPES[dtype.name]) for name, (_, dtype) in kinds.items()}
    buffers = {
        name: oiio.ImageBuf(oiio.ImageSpec(width, height, kinds[name][0], types[name])) for name in layers
    }
    covered = np.zeros((height, width), np.int32)
    for window, images in pieces:
        x0, y0, x1, y1 = (int(v) for v in window)
        if not (0 <= x0 < x1 <= width and 0 <= y0 < y1 <= height):
            raise ValueError(f"tile {window} is outside the {width}x{height} image")
        if list(images) != layers:
            raise ValueError(f"tile {window} has layers {list(images)}, not {layers}")
        for name in layers:
            pixels, (channels, dtype) = images[name], kinds[name]
            if pixels.shape != (y1 - y0, x1 - x0, channels) or pixels.dtype != dtype:
                raise ValueError(
                    f"tile {window}: layer {name!r} is {pixels.shape} {pixels.dtype}, "
                    f"expected {(y1 - y0, x1 - x0, channels)} {dtype}"
                )
            # The shape is checked first: OpenImageIO reads the array as the ROI says.
            roi = oiio.ROI(x0, x1, y0, y1, 0, 1, 0, channels)
            if not buffers[name].set_pixels(roi, np.ascontiguousarray(pixels)):
                raise ValueError(f"tile {window}: layer {name!r}: {buffers[name].geterror()}")
        covered[y0:y1, x0:x1] += 1
    if not np.all(covered == 1):
        raise ValueError("the tiles do not cover the image exactly once")
    return {name: buffers[name].get_pixels(types[name]) for name in layers}
