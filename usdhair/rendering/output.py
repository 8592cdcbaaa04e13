"""Writing rendered images: multi-layer EXR (OpenImageIO) and display previews (OpenColorIO).

EXR layout (one scanline image, linear, float32 or half):

================  =====  ==================================
AOV layer         C      EXR channels
================  =====  ==================================
``beauty``        4      ``R G B A`` (premultiplied over black)
``depth``         1      ``Z``
any other ``X``   3      ``X.R X.G X.B`` (Nuke-style layers)
================  =====  ==================================

Metadata (render settings, timings) goes into the EXR header under the names given,
e.g. ``usdhair:spp``.

Preview color management: the input of :func:`write_preview` is taken to be in the
OCIO config's ``scene_linear`` role (ACEScg in OCIO's built-in default config, which is
used when ``$OCIO`` is unset) unless ``source_colorspace`` names another space; it goes
through the config's default display and view (for the built-in config: display
``sRGB - Display``, view ``ACES 2.0 - SDR 100 nits (Rec.709)``) and is quantized to
8 bits.

:func:`exr_file` and :func:`preview_file` describe a file for ``publish.publish_files``
(encoded once, read back before it replaces anything); :func:`write_exr` and
:func:`write_preview` publish one file that way, so a reader never sees a half-written
image and a failed write leaves any previous file untouched.
"""

from __future__ import annotations

import os
from collections.abc import Mapping

import numpy as np
import OpenImageIO as oiio
import PyOpenColorIO as ocio

from usdhair.rendering import publish
from usdhair.rendering.publish import OutputError

BEAUTY = "beauty"
DEPTH = "depth"
_BEAUTY_CHANNELS = ("R", "G", "B", "A")
_DEPTH_CHANNEL = "Z"
_LAYER_SUFFIXES = ("R", "G", "B")
_DEFAULT_CONFIG_URI = "ocio://default"


# --------------------------------------------------------------------------- EXR


def exr_channel_names(aovs: Mapping[str, np.ndarray]) -> list[str]:
    """The EXR channel names :func:`write_exr` produces for ``aovs``, in the order
    handed to OpenImageIO (OpenEXR itself stores the layers after R G B A Z sorted by
    name)."""
    names: list[str] = []
    for layer in _ordered_layers(aovs):
        names.extend(_channels_of(layer))
    return names


def write_exr(
    path: str | os.PathLike,
    aovs: Mapping[str, np.ndarray],
    metadata: Mapping[str, str | float | int] | None = None,
    *,
    half: bool = False,
    compression: str = "zip",
) -> None:
    """Write ``aovs`` (layer name -> (H, W, C) array) as one multi-channel scanline EXR.

    ``half=True`` stores 16-bit floats instead of float32. Raises :class:`OutputError`
    when the arrays are inconsistent, a metadata value has an unsupported type, or the
    file cannot be written; an existing file at ``path`` is then left as it was.
    """
    file = exr_file(path, aovs, metadata, half=half, compression=compression)
    publish.write_file(file.target, file.write, suffix=file.suffix, verify=file.verify)


def exr_file(
    path: str | os.PathLike,
    aovs: Mapping[str, np.ndarray],
    metadata: Mapping[str, str | float | int] | None = None,
    *,
    half: bool = False,
    compression: str = "zip",
) -> publish.FileWrite:
    """The EXR :func:`write_exr` writes, as a file to publish (with other files)."""
    path = os.fspath(path)
    pixels, names = _pack_layers(path, aovs)
    height, width, nchannels = pixels.shape

    spec = oiio.ImageSpec(width, height, nchannels, oiio.HALF if half else oiio.FLOAT)
    spec.channelnames = tuple(names)
    if "A" in names:
        spec.alpha_channel = names.index("A")
    if _DEPTH_CHANNEL in names:
        spec.z_channel = names.index(_DEPTH_CHANNEL)
    spec.attribute("compression", compression)
    for key, value in (metadata or {}).items():
        spec.attribute(key, _header_value(path, key, value))

    return publish.FileWrite(
        path, lambda tmp: _oiio_write(tmp, spec, pixels), ".exr", lambda tmp: _oiio_verify(tmp, spec)
    )


def read_exr(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read an EXR written by :func:`write_exr` back into layer name -> (H, W, C) float32.

    ``R G B A`` become ``beauty`` (``R G B`` alone: a 3-channel beauty), ``Z`` becomes
    ``depth``, ``X.R X.G X.B`` become ``X``; any other channel ``X.c`` is grouped under
    ``X`` in file order and a bare unknown channel becomes a one-channel layer.
    """
    spec, pixels = _oiio_read(path)
    names = list(spec.channelnames)
    groups: dict[str, list[int]] = {}
    for index, name in enumerate(names):
        if name in _BEAUTY_CHANNELS:
            layer = BEAUTY
        elif name == _DEPTH_CHANNEL:
            layer = DEPTH
        else:
            layer = name.rsplit(".", 1)[0] if "." in name else name
        groups.setdefault(layer, []).append(index)

    def order(layer: str, indices: list[int]) -> list[int]:
        # Put RGB(A) suffixes in canonical order whatever order the file used.
        rank = {c: i for i, c in enumerate(_BEAUTY_CHANNELS)}
        suffix = [names[i].rsplit(".", 1)[-1] for i in indices]
        if all(s in rank for s in suffix):
            return [i for _, i in sorted(zip((rank[s] for s in suffix), indices))]
        return indices

    return {layer: np.ascontiguousarray(pixels[..., order(layer, idx)]) for layer, idx in groups.items()}


def read_exr_metadata(path: str | os.PathLike) -> dict[str, object]:
    """All header attributes of an EXR (name -> value), including those OIIO adds."""
    spec, _ = _oiio_read(path, pixels=False)
    return {attr.name: attr.value for attr in spec.extra_attribs}


def _ordered_layers(aovs: Mapping[str, np.ndarray]) -> list[str]:
    # Beauty and depth first (compositors expect RGBA, Z up front), then the
    # component layers in the caller's order.
    head = [name for name in (BEAUTY, DEPTH) if name in aovs]
    return head + [name for name in aovs if name not in (BEAUTY, DEPTH)]


def _channels_of(layer: str) -> tuple[str, ...]:
    if layer == BEAUTY:
        return _BEAUTY_CHANNELS
    if layer == DEPTH:
        return (_DEPTH_CHANNEL,)
    return tuple(f"{layer}.{c}" for c in _LAYER_SUFFIXES)


def _pack_layers(path: str, aovs: Mapping[str, np.ndarray]) -> tuple[np.ndarray, list[str]]:
    """Check every layer's shape and stack them into one (H, W, total C) float32 array."""
    if not aovs:
        raise OutputError(path, "no AOV layers given")
    arrays, names, size = [], [], None
    for layer in _ordered_layers(aovs):
        if not layer or "." in layer or layer in _BEAUTY_CHANNELS + (_DEPTH_CHANNEL,):
            raise OutputError(path, f"invalid layer name {layer!r}")
        data = np.asarray(aovs[layer])
        channels = _channels_of(layer)
        if data.ndim == 2 and len(channels) == 1:
            data = data[..., None]
        if data.ndim != 3 or data.shape[2] != len(channels):
            raise OutputError(
                path, f"layer {layer!r} has shape {data.shape}, expected (H, W, {len(channels)})"
            )
        if size is None:
            size = data.shape[:2]
        elif data.shape[:2] != size:
            raise OutputError(path, f"layer {layer!r} is {data.shape[:2]}, other layers are {size}")
        if 0 in data.shape:
            raise OutputError(path, f"layer {layer!r} is empty")
        arrays.append(data.astype(np.float32, copy=False))
        names.extend(channels)
    return np.ascontiguousarray(np.concatenate(arrays, axis=2)), names


def _header_value(path: str, key: str, value) -> str | float | int:
    if isinstance(value, (bool, np.bool_)):
        return int(value)
    if isinstance(value, (int, np.integer)):
        return int(value)
    if isinstance(value, (float, np.floating)):
        return float(value)
    if isinstance(value, str):
        return value
    raise OutputError(path, f"metadata {key!r} has unsupported type {type(value).__name__}")


# --------------------------------------------------------------------------- preview


def load_ocio_config(config: ocio.Config | str | os.PathLike | None = None) -> ocio.Config:
    """The OCIO config to use: ``config`` (object, file path or ``ocio://`` URI),
    else ``$OCIO``, else OCIO's built-in default config."""
    if isinstance(config, ocio.Config):
        return config
    if config is not None:
        return ocio.Config.CreateFromFile(os.fspath(config))
    if os.environ.get("OCIO"):
        return ocio.Config.CreateFromEnv()
    return ocio.Config.CreateFromFile(_DEFAULT_CONFIG_URI)


# The renderer's working space: USD colors are linear Rec.709 by convention. Names in
# OCIO's built-in configs first; a user $OCIO config without any falls back to its
# scene_linear role (None here).
WORKING_SPACES = ("Linear Rec.709 (sRGB)", "lin_rec709_scene", "lin_rec709", "Utility - Linear - sRGB")


def working_space(config=None) -> str | None:
    """The OCIO color space the renderer's linear values are in, or None for scene_linear."""
    config = load_ocio_config(config)
    for name in WORKING_SPACES:
        if config.getColorSpace(name) is not None:
            return name
    return None


def display_transform(
    rgb_linear: np.ndarray,
    config=None,
    display: str | None = None,
    view: str | None = None,
    source_colorspace: str | None = None,
) -> np.ndarray:
    """Apply an OCIO display view to (..., 3) scene-linear values; returns float32
    display code values (not clipped)."""
    cfg = load_ocio_config(config)
    source = source_colorspace or ocio.ROLE_SCENE_LINEAR
    if cfg.getColorSpace(source) is None:
        raise ValueError(f"OCIO config {cfg.getName()!r} has no color space or role {source!r}")
    display = display or cfg.getDefaultDisplay()
    view = view or cfg.getDefaultView(display)
    transform = ocio.DisplayViewTransform(src=source, display=display, view=view)
    processor = cfg.getProcessor(transform).getDefaultCPUProcessor()
    values = np.array(rgb_linear, dtype=np.float32, copy=True).reshape(-1, 3)
    # OCIO would propagate NaN/inf into the 8-bit image as garbage; treat them as black.
    values[~np.isfinite(values)] = 0.0
    processor.applyRGB(values)
    return values.reshape(np.shape(rgb_linear))


def write_preview(
    path: str | os.PathLike,
    rgb_linear: np.ndarray,
    alpha: np.ndarray | None = None,
    config=None,
    display: str | None = None,
    view: str | None = None,
    source_colorspace: str | None = None,
) -> None:
    """Write an 8-bit PNG of ``rgb_linear`` (H, W, 3) through an OCIO display view.

    ``rgb_linear`` is premultiplied (like the beauty AOV). With ``alpha`` (H, W) or
    (H, W, 1) an RGBA PNG is written; PNG stores straight alpha, so the color is
    un-premultiplied before the view transform. See the module docstring for which
    color spaces are used.
    """
    file = preview_file(path, rgb_linear, alpha, config, display, view, source_colorspace)
    publish.write_file(file.target, file.write, suffix=file.suffix, verify=file.verify)


def preview_file(
    path: str | os.PathLike,
    rgb_linear: np.ndarray,
    alpha: np.ndarray | None = None,
    config=None,
    display: str | None = None,
    view: str | None = None,
    source_colorspace: str | None = None,
) -> publish.FileWrite:
    """The PNG :func:`write_preview` writes, as a file to publish (with other files)."""
    path = os.fspath(path)
    rgb = np.asarray(rgb_linear, dtype=np.float32)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or 0 in rgb.shape:
        raise OutputError(path, f"preview needs an (H, W, 3) array, got shape {rgb.shape}")
    if alpha is not None:
        alpha = np.asarray(alpha, dtype=np.float32)
        if alpha.ndim == 3 and alpha.shape[2] == 1:
            alpha = alpha[..., 0]
        if alpha.shape != rgb.shape[:2]:
            raise OutputError(path, f"alpha has shape {alpha.shape}, expected {rgb.shape[:2]}")
        alpha = np.clip(np.nan_to_num(alpha), 0.0, 1.0)
        safe = np.where(alpha > 0.0, alpha, 1.0)[..., None]
        rgb = rgb / safe
    try:
        encoded = display_transform(rgb, config, display, view, source_colorspace)
    except (ocio.Exception, ValueError) as error:
        raise OutputError(path, f"color management failed: {error}") from error
    channels = [encoded] if alpha is None else [encoded, alpha[..., None]]
    return display_file(path, np.concatenate(channels, axis=2), has_alpha=alpha is not None)


def display_file(
    path: str | os.PathLike, values: np.ndarray, *, has_alpha: bool = False
) -> publish.FileWrite:
    """An 8-bit PNG of display values (H, W, C) in [0, 1] (a preview, a contact sheet), as
    a file to publish; ``has_alpha``: the last channel is alpha."""
    path = os.fspath(path)
    pixels = _quantize_8bit(values)
    height, width, nchannels = pixels.shape
    spec = oiio.ImageSpec(width, height, nchannels, oiio.UINT8)
    if has_alpha:
        spec.alpha_channel = nchannels - 1
    return publish.FileWrite(
        path, lambda tmp: _oiio_write(tmp, spec, pixels), ".png", lambda tmp: _oiio_verify(tmp, spec)
    )


def _quantize_8bit(values: np.ndarray) -> np.ndarray:
    return np.floor(np.clip(values, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


# --------------------------------------------------------------------------- files


def _oiio_write(filename: str, spec: oiio.ImageSpec, pixels: np.ndarray) -> None:
    out = oiio.ImageOutput.create(filename)
    if out is None:
        raise RuntimeError(oiio.geterror() or "no OpenImageIO writer for this file type")
    try:
        if not out.open(filename, spec):
            raise RuntimeError(out.geterror())
        if not out.write_image(pixels):
            raise RuntimeError(out.geterror())
    finally:
        closed = out.close()
    if not closed:
        raise RuntimeError(out.geterror() or "closing the image failed")


def _oiio_verify(filename: str, spec: oiio.ImageSpec) -> None:
    """Read the whole file back: a truncated or short-written image fails here, before it
    can replace anything."""
    inp = oiio.ImageInput.open(filename)
    if inp is None:
        raise RuntimeError(f"the written file does not read back ({' '.join(oiio.geterror().split())})")
    try:
        got = inp.spec()
        if (got.width, got.height, got.nchannels) != (spec.width, spec.height, spec.nchannels):
            raise RuntimeError(
                f"the written file reads back as {got.width}x{got.height}x{got.nchannels}, "
                f"not {spec.width}x{spec.height}x{spec.nchannels}"
            )
        pixels = inp.read_image(spec.format)
        if pixels is None or inp.has_error:
            raise RuntimeError(f"the written pixels do not read back ({' '.join(inp.geterror().split())})")
    finally:
        inp.close()


def _oiio_read(path, pixels: bool = True):
    path = os.fspath(path)
    inp = oiio.ImageInput.open(path)
    if inp is None:
        raise OSError(f"cannot read {path!r}: {oiio.geterror()}")
    try:
        spec = inp.spec()
        data = inp.read_image(oiio.FLOAT) if pixels else None
        if pixels and data is None:
            raise OSError(f"cannot read pixels of {path!r}: {inp.geterror()}")
    finally:
        inp.close()
    if data is not None:
        data = np.asarray(data, dtype=np.float32).reshape(spec.height, spec.width, spec.nchannels)
    return spec, data
