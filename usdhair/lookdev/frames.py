"""Frames for the page: float images to display-referred 8-bit PNG bytes in memory.

The display transform is the one the CLI's preview PNG uses
(``usdhair.rendering.output.display_transform`` from the renderer's working space), so
the page shows what ``usdhair render`` writes. The beauty is premultiplied over black,
which is what the page shows behind the hair. PNG is encoded here with ``zlib`` (fast
level: a 512×512 frame takes a few milliseconds) because OpenImageIO writes only to files.
"""

from __future__ import annotations

import functools
import os
import struct
import zlib
from concurrent.futures import ThreadPoolExecutor

import numpy as np


@functools.cache
def _processor():
    """The preview's OCIO processor, built once: building it (the ACES 2.0 view's
    tables) costs far more than applying it to a 512×512 frame."""
    import PyOpenColorIO as ocio

    from usdhair.rendering import output
    from usdhair.rendering.output import working_space

    config = output.load_ocio_config()
    display = config.getDefaultDisplay()
    transform = ocio.DisplayViewTransform(
        src=working_space() or ocio.ROLE_SCENE_LINEAR, display=display, view=config.getDefaultView(display)
    )
    return config.getProcessor(transform).getDefaultCPUProcessor()


# Pixels below which the view runs on the calling thread; above, in PARALLEL_PARTS parts
# at once (OCIO releases the GIL: 512² lit pixels 73 -> 50 ms on two cores).
PARALLEL_PIXELS = 65536
PARALLEL_PARTS = max(1, min(4, os.cpu_count() or 1))


@functools.cache
def _pool():
    return ThreadPoolExecutor(max_workers=PARALLEL_PARTS, thread_name_prefix="usdhair-display")


def _apply(pixels: np.ndarray) -> None:
    """The view applied in place to contiguous (N, 3) float32 pixels (per pixel: any
    split gives the same values)."""
    if len(pixels) < PARALLEL_PIXELS or PARALLEL_PARTS == 1:
        _processor().applyRGB(pixels)
        return
    bounds = np.linspace(0, len(pixels), PARALLEL_PARTS + 1).astype(int)
    parts = [pixels[a:b] for a, b in zip(bounds[:-1], bounds[1:])]  # contiguous views
    for done in [_pool().submit(_processor().applyRGB, part) for part in parts]:
        done.result()


def to_display(rgb_linear: np.ndarray) -> np.ndarray:
    """(H, W, 3) scene-linear -> (H, W, 3) uint8 through the preview's OCIO view
    (``output.display_transform`` with the CLI's working space, then 8-bit rounding)."""
    values = np.array(rgb_linear[..., :3], dtype=np.float32, copy=True)
    values[~np.isfinite(values)] = 0.0  # as the preview does
    flat = values.reshape(-1, 3)
    # The view costs microseconds a pixel; the black background is transformed once.
    lit = np.any(flat != 0.0, axis=1)
    black = np.zeros((1, 3), np.float32)
    _processor().applyRGB(black)
    shaded = np.ascontiguousarray(flat[lit])
    _apply(shaded)
    flat[:] = black
    flat[lit] = shaded
    return np.floor(np.clip(values, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def _chunk(kind: bytes, data: bytes) -> bytes:
    return (
        struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
    )


def encode_png(rgb8: np.ndarray, level: int = 1) -> bytes:
    """(H, W, 3) uint8 -> PNG file bytes (8-bit RGB, no filtering)."""
    rgb8 = np.ascontiguousarray(rgb8, np.uint8)
    height, width, channels = rgb8.shape
    if channels != 3:
        raise ValueError(f"encode_png needs (H, W, 3), got {rgb8.shape}")
    rows = np.concatenate([np.zeros((height, 1), np.uint8), rgb8.reshape(height, width * 3)], axis=1)
    header = struct.pack(">IIBBBBB", width, height, 8, 2, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + _chunk(b"IHDR", header)
        + _chunk(b"IDAT", zlib.compress(rows.tobytes(), level))
        + _chunk(b"IEND", b"")
    )


def tile(images: list[np.ndarray], columns: int) -> np.ndarray:
    """Lay equal-sized (H, W, 3) images out in a grid, row by row (black where short)."""
    height, width, channels = images[0].shape
    rows = -(-len(images) // columns)
    sheet = np.zeros((rows * height, columns * width, channels), images[0].dtype)
    for index, image in enumerate(images):
        r, c = divmod(index, columns)
        sheet[r * height : (r + 1) * height, c * width : (c + 1) * width] = image
    return sheet
