"""Render the pictures of docs/gallery.md: every bundled example and the 9-light sheet.

    .venv/bin/python docs/figures/make_gallery.py

Each example is rendered with its own render settings (resolution, camera) and the
renderer's default 4 samples per pixel, exactly as ``usdhair render examples/X.usda``
would. ``examples/lookdev_9lights.usda`` is opened once and rendered nine times, one per
variant of the ``lighting`` variant set on /World/Lights, into a labelled 3x3 contact
sheet. Every image is composited over a dark grey background and written through the
OCIO display view (docs/rendering.md, "Outputs") as docs/figures/gallery_*.png.

The script prints a markdown table of render times for docs/gallery.md and writes the
same numbers to ``gallery.json`` beside it (tests/test_figures.py checks the page
against that file). The helpers
here (``over_background``, ``to_display``, ``label``, ``save_png``) are shared with
make_component_sheets.py.
"""

from __future__ import annotations

import json
import os
import pathlib
import platform
import sys
import time

import numpy as np
import OpenImageIO as oiio

ROOT = pathlib.Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))

import usdhair  # noqa: E402  (registers the schema before pxr opens a stage)
from usdhair.rendering import output  # noqa: E402
from usdhair.rendering.options import RenderOptions  # noqa: E402
from usdhair.rendering.session import RenderSession  # noqa: E402
from usdhair.usd.scene import open_stage  # noqa: E402

OUT = pathlib.Path(__file__).resolve().parent
EXAMPLES = ROOT / "examples"
LOOKDEV = EXAMPLES / "lookdev_9lights.usda"
LIGHTS_PRIM = "/World/Lights"
LIGHTING_VARIANTS = (
    "front",
    "frontLeft",
    "frontRight",
    "left",
    "top",
    "right",
    "back",
    "rim",
    "bottom",
)  # read as a 3x3 sheet, row by row
# The renderer's working space (linear Rec.709), as the CLI's preview uses it.
WORKING_SPACE = "Linear Rec.709 (sRGB)"
# Dark grey behind the hair, in the linear working space: about 13 % grey on screen
# through the default view, dark enough for highlights to read, light enough to see the
# silhouette of dark hair against it.
BACKGROUND = 0.05
LOOKDEV_SPP = 16
LOOKDEV_TILE = 216
LABEL_SIZE = 14
LABEL_COLOR = (0.92, 0.92, 0.92)


# --------------------------------------------------------------------------- helpers


def over_background(beauty: np.ndarray, grey: float = BACKGROUND) -> np.ndarray:
    """Premultiplied RGBA beauty over a constant grey: (H, W, 3) linear."""
    rgb, alpha = beauty[..., :3], beauty[..., 3:4]
    return rgb + (1.0 - np.clip(alpha, 0.0, 1.0)) * grey


def to_display(rgb_linear: np.ndarray) -> np.ndarray:
    """Linear working-space RGB -> display code values in [0, 1] (the preview's view)."""
    return np.clip(output.display_transform(rgb_linear, source_colorspace=WORKING_SPACE), 0.0, 1.0)


def label(
    display: np.ndarray,
    text: str,
    x: int = 4,
    y: int | None = None,
    size: int = LABEL_SIZE,
    color=LABEL_COLOR,
    align: str = "left",
) -> np.ndarray:
    """Draw ``text`` onto a display-referred (H, W, 3) image with OIIO's built-in font;
    ``y`` is the text baseline (default: just below the top edge)."""
    buf = oiio.ImageBuf(np.ascontiguousarray(display, dtype=np.float32))
    oiio.ImageBufAlgo.render_text(
        buf, int(x), int(size + 2 if y is None else y), text, size, "", tuple(color), align
    )
    return np.asarray(buf.get_pixels(oiio.FLOAT)).reshape(display.shape)


def save_png(path: pathlib.Path, display: np.ndarray) -> int:
    """Write display code values as an 8-bit RGB PNG; returns the file size in bytes."""
    pixels = np.floor(np.clip(display, 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
    buf = oiio.ImageBuf(np.ascontiguousarray(pixels))
    buf.specmod().attribute("png:compressionLevel", 9)
    if not buf.write(str(path)):
        raise OSError(f"cannot write {path}: {buf.geterror()}")
    return path.stat().st_size


def grid(tiles: list[np.ndarray], columns: int, gap: int = 2, fill: float = 0.0) -> np.ndarray:
    """Lay equal-sized display tiles out in rows of ``columns``, ``gap`` pixels apart."""
    h, w, c = tiles[0].shape
    rows = -(-len(tiles) // columns)
    sheet = np.full((rows * h + (rows - 1) * gap, columns * w + (columns - 1) * gap, c), fill, np.float32)
    for i, tile in enumerate(tiles):
        r, k = divmod(i, columns)
        sheet[r * (h + gap) : r * (h + gap) + h, k * (w + gap) : k * (w + gap) + w] = tile
    return sheet


def check_finite(name: str, images) -> list[str]:
    """One line per AOV that holds NaN or infinite values (they would render black)."""
    problems = []
    for aov, image in images.items():
        bad = int(np.count_nonzero(~np.isfinite(image)))
        if bad:
            problems.append(f"{name}: {aov} has {bad} non-finite values")
    return problems


# --------------------------------------------------------------------------- renders


def timed_render(session: RenderSession):
    start = time.perf_counter()
    images = session.render()
    return images, time.perf_counter() - start


def render_examples(spp: int) -> list[tuple[str, float, dict]]:
    """Each groom example with its own render settings; returns (name, seconds, stats)."""
    rows = []
    for path in sorted(EXAMPLES.glob("*.usda")):
        if path == LOOKDEV:
            continue  # its default variant is the "front" tile of the 9-light sheet
        stage = open_stage(str(path))
        with RenderSession(stage, RenderOptions(spp=spp)) as session:
            images, seconds = timed_render(session)
        problems = check_finite(path.name, images)
        rgb = over_background(images["beauty"])
        size = save_png(OUT / f"gallery_{path.stem}.png", to_display(rgb))
        print(
            f"{path.name}: {seconds:.2f} s, {images.stats['resolution']}, "
            f"{images.stats['curves']} curves, {size / 1e3:.0f} KB",
            *problems,
            sep="\n  ",
        )
        rows.append((path.name, seconds, images.stats))
    return rows


def render_lookdev(spp: int, tile_size: int) -> list[tuple[str, float, dict]]:
    """The nine lighting variants of one stage, as a labelled 3x3 sheet."""
    stage = open_stage(str(LOOKDEV))
    variant_set = stage.GetPrimAtPath(LIGHTS_PRIM).GetVariantSets().GetVariantSet("lighting")
    available = set(variant_set.GetVariantNames())
    missing = [v for v in LIGHTING_VARIANTS if v not in available]
    if missing:
        raise SystemExit(f"{LOOKDEV.name} has no lighting variant(s) {missing}")
    tiles, rows = [], []
    options = RenderOptions(spp=spp, resolution=(tile_size, tile_size))
    with RenderSession(stage, options) as session:
        for variant in LIGHTING_VARIANTS:
            # Switching the variant recomposes /World/Lights; the session notices the
            # change and re-reads the scene (the groom itself is the same every time).
            variant_set.SetVariantSelection(variant)
            images, seconds = timed_render(session)
            problems = check_finite(f"lighting={variant}", images)
            tile = to_display(over_background(images["beauty"]))
            tiles.append(label(tile, variant))
            print(f"lookdev {variant}: {seconds:.2f} s", *problems, sep="\n  ")
            rows.append((f"lookdev_9lights.usda, lighting = {variant}", seconds, images.stats))
    size = save_png(OUT / "gallery_lookdev_9lights.png", grid(tiles, 3))
    print(f"gallery_lookdev_9lights.png: {size / 1e3:.0f} KB")
    return rows


def markdown_table(rows) -> str:
    lines = [
        "| Render | Resolution | Curves | spp | Wall time (s) | Sample passes (s) |",
        "|---|---|---|---|---|---|",
    ]
    for name, seconds, stats in rows:
        w, h = stats["resolution"]
        lines.append(
            f"| {name} | {w}x{h} | {stats['curves']} | {stats['spp']} | "
            f"{seconds:.2f} | {stats['phases'].get('render', 0.0):.2f} |"
        )
    return "\n".join(lines)


def warm_up() -> float:
    """Load (or compile) every numba kernel on a tiny frame so the timings below measure
    rendering, not JIT compilation."""
    start = time.perf_counter()
    usdhair.render(str(EXAMPLES / "furball.usda"), spp=1, resolution=(16, 16))
    return time.perf_counter() - start


NUMBERS = OUT / "gallery.json"


def main() -> int:
    started = time.perf_counter()
    cpu_started = time.process_time()
    load_at_start = os.getloadavg()[0]
    warm = warm_up()
    print(f"warm-up (numba kernels load/compile): {warm:.1f} s")
    rows = render_examples(spp=RenderOptions().spp)
    # Look-dev tiles: 216 px at 16 spp. Less noise compresses better, which keeps the
    # 3x3 sheet under 400 KB (320 px tiles at 4 spp made 0.9 MB).
    rows += render_lookdev(spp=LOOKDEV_SPP, tile_size=LOOKDEV_TILE)
    load_at_end = os.getloadavg()[0]
    print()
    print(
        f"Machine: {platform.processor() or platform.machine()}, "
        f"{len(os.sched_getaffinity(0))} cores, Python {platform.python_version()}, "
        f"load average {load_at_start:.1f} at start, {load_at_end:.1f} at end "
        f"(other work on the machine slows every figure down)"
    )
    print(markdown_table(rows))
    total, cpu = time.perf_counter() - started, time.process_time() - cpu_started
    print(f"\ntotal {total:.1f} s wall, {cpu:.0f} s CPU (warm-up {warm:.1f} s)")
    NUMBERS.write_text(
        json.dumps(
            {
                "renders": [
                    {
                        "name": name,
                        "resolution": list(stats["resolution"]),
                        "curves": stats["curves"],
                        "spp": stats["spp"],
                        "seconds": round(seconds, 2),
                        "sample_passes": round(stats["phases"].get("render", 0.0), 2),
                    }
                    for name, seconds, stats in rows
                ],
                "total_seconds": round(total, 1),
                "cpu_seconds": round(cpu),
                "warm_up_seconds": round(warm, 1),
                "load_average": [round(load_at_start, 1), round(load_at_end, 1)],
                "cores": len(os.sched_getaffinity(0)),
                "python": platform.python_version(),
            },
            indent=1,
        )
        + "\n"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
