"""Reading lat-long dome textures: at the resolution a render needs, under the read guards.

A dome texture is a direction map; a render never needs more than ``USDHAIR_DOME_MAX_WIDTH``
texels around (default 4096, 2048 high for a 2:1 map). A wider image is box-filtered down
while it is read, a strip of scanlines at a time, so a small compressed EXR of 16384×8192 never
decodes whole (the filter keeps the mean radiance, so the dome's total light is unchanged).
Non-finite texels are counted and read as 0: ``usdhair:LightTextures`` reports them as an
error naming the file (a NaN texel made the whole dome contribute nothing).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import os

import numpy as np

from usdhair.errors import SceneError, UsdHairError
from usdhair.usd import guards

DEFAULT_MAX_WIDTH = 4096
MAX_WIDTH_VARIABLE = "USDHAIR_DOME_MAX_WIDTH"


@dataclasses.dataclass(frozen=True)
class Texture:
    """A dome texture as read: ``pixels`` (H, W, 3) float32 linear (read-only), the file's own
    ``size`` (width, height), and how many texels were NaN or infinite (read as 0)."""

    pixels: np.ndarray
    size: tuple[int, int]
    non_finite: int


def max_width(environ=None) -> int:
    """The widest dome texture a render reads: USDHAIR_DOME_MAX_WIDTH, else the default."""
    text = (os.environ if environ is None else environ).get(MAX_WIDTH_VARIABLE, "").strip()
    if not text:
        return DEFAULT_MAX_WIDTH
    try:
        value = int(text)
    except ValueError:
        value = 0
    if value < 1:
        raise UsdHairError(f"{MAX_WIDTH_VARIABLE}={text!r} must be a positive whole number")
    return value


def read_latlong(path: str, *, width_limit: int | None = None) -> Texture:
    """Read the lat-long environment at ``path`` (``SceneError`` naming it if it cannot be read).

    Cached per file (path, size and modification time), so validation and the render read
    a texture once.
    """
    limit = max_width() if width_limit is None else int(width_limit)
    try:
        stat = os.stat(path)
    except OSError as error:
        raise SceneError(f"cannot read dome texture: {error.strerror}", file=path) from None
    return _read_cached(os.path.abspath(path), stat.st_size, stat.st_mtime_ns, limit)


@functools.lru_cache(maxsize=2)  # validation and the render share a read; big maps are ~100 MB
def _read_cached(path: str, _size: int, _mtime_ns: int, limit: int) -> Texture:
    with guards.guarded(path, "reading the dome texture"):
        try:
            return _read(path, limit)
        except guards.GuardTripped:
            raise
        except Exception as error:
            if guards.is_out_of_memory(error):
                raise
            if isinstance(error, SceneError):
                raise
            raise SceneError(f"cannot read dome texture: {error}", file=path) from None


def _read(path: str, limit: int) -> Texture:
    import OpenImageIO as oiio

    image = oiio.ImageInput.open(path)
    if image is None:
        raise SceneError(f"cannot read dome texture: {oiio.geterror()}", file=path)
    try:
        spec = image.spec()
        width, height, channels = spec.width, spec.height, spec.nchannels
        if width < 1 or height < 1 or channels < 1 or spec.depth > 1:
            raise SceneError("dome texture is not a 2D image", file=path)
        factor = max(1, math.ceil(width / limit))
        if factor == 1:
            pixels = image.read_image(0, 0, 0, channels, oiio.FLOAT)
            if pixels is None or image.has_error:  # e.g. a truncated EXR (black rows otherwise)
                raise SceneError(f"cannot read dome texture: {image.geterror()}", file=path)
            pixels = np.asarray(pixels, np.float32).reshape(height, width, channels)
            pixels, bad = _rgb(pixels)
        else:
            pixels, bad = _box_filtered(image, path, width, height, channels, factor)
    finally:
        image.close()
    pixels.flags.writeable = False
    return Texture(pixels=pixels, size=(width, height), non_finite=bad)


def _rgb(pixels: np.ndarray) -> tuple[np.ndarray, int]:
    """(H, W, 3) float32 with non-finite texels set to 0, and how many there were."""
    if pixels.shape[2] == 1:
        pixels = np.repeat(pixels, 3, axis=2)
    rgb = np.ascontiguousarray(pixels[:, :, :3], dtype=np.float32)
    bad = ~np.isfinite(rgb).all(axis=2)
    count = int(bad.sum())
    if count:
        rgb[bad] = 0.0
    return rgb, count


def _box_filtered(image, path, width, height, channels, factor) -> tuple[np.ndarray, int]:
    """Average ``factor`` × ``factor`` blocks, reading about 64 scanlines at a time (a whole
    number of blocks; EXR compresses 16 or 32 scanlines together, so each is decoded once)."""
    import OpenImageIO as oiio

    columns = np.arange(0, width, factor)
    column_counts = np.diff(np.append(columns, width))
    out = np.zeros((math.ceil(height / factor), columns.size, 3), np.float32)
    chunk = factor * max(1, 64 // factor)
    bad_total = 0
    for y0 in range(0, height, chunk):
        y1 = min(y0 + chunk, height)
        strip = image.read_scanlines(0, 0, y0, y1, 0, 0, channels, oiio.FLOAT)
        if strip is None or image.has_error:
            raise SceneError(f"cannot read dome texture: {image.geterror()}", file=path)
        strip, bad = _rgb(np.asarray(strip, np.float32).reshape(y1 - y0, width, channels))
        bad_total += bad
        starts = np.arange(0, y1 - y0, factor)
        row_counts = np.diff(np.append(starts, y1 - y0))
        sums = np.add.reduceat(np.add.reduceat(strip, starts, axis=0, dtype=np.float64), columns, axis=1)
        first = y0 // factor
        out[first : first + starts.size] = sums / (row_counts[:, None, None] * column_counts[None, :, None])
    return out, bad_total
