"""The cost of merging tiles into a frame: ``tiles.merge`` (an OpenImageIO ``ImageBuf`` per
layer, each tile written at its ROI with ``set_pixels``) against the numpy slice assignment
it replaced, and against a tile ``ImageBuf`` pasted (``ImageBufAlgo.paste``).

    .venv/bin/python bench/bench_merge.py                     # 640x480, 4 / 20 / 64 tiles asked
    .venv/bin/python bench/bench_merge.py --res 160 120 --repeat 50

Two layer sets: the beauty alone, and every layer a default render writes (beauty, depth
and 8 components: 10 float32 layers, 29 channels). Tiles hold random pixels; each merge is
checked equal to the image it was cut from. The figure is the median of ``--repeat`` merges.
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np

from usdhair.pipeline import tiles
from usdhair.rendering.film import COMPONENTS


def numpy_merge(width, height, pieces):
    """The merge before OpenImageIO (commit 3f75683): slices of numpy arrays."""
    layers, out = None, {}
    covered = np.zeros((height, width), np.int32)
    for (x0, y0, x1, y1), images in pieces:
        if layers is None:
            layers = list(images)
            out = {n: np.zeros((height, width, images[n].shape[2]), images[n].dtype) for n in layers}
        if list(images) != layers:
            raise ValueError("layers differ")
        for name in layers:
            out[name][y0:y1, x0:x1] = images[name]
        covered[y0:y1, x0:x1] += 1
    if layers is None or not np.all(covered == 1):
        raise ValueError("the tiles do not cover the image exactly once")
    return out


def paste_merge(width, height, pieces):
    """OpenImageIO the other way: each tile an ImageBuf of its own, pasted at its window."""
    import OpenImageIO as oiio

    first = pieces[0][1]
    out = {n: oiio.ImageBuf(oiio.ImageSpec(width, height, a.shape[2], oiio.FLOAT)) for n, a in first.items()}
    for (x0, y0, _x1, _y1), images in pieces:
        for name, pixels in images.items():
            oiio.ImageBufAlgo.paste(out[name], x0, y0, 0, 0, oiio.ImageBuf(pixels))
    return {name: buffer.get_pixels(oiio.FLOAT) for name, buffer in out.items()}


def median_ms(function, repeat):
    times = []
    for _ in range(repeat):
        t = time.perf_counter()
        function()
        times.append(time.perf_counter() - t)
    return statistics.median(times) * 1000


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--res", type=int, nargs=2, default=(640, 480), metavar=("W", "H"))
    parser.add_argument("--tiles", type=int, nargs="+", default=(4, 20, 64), help="tile counts asked")
    parser.add_argument("--repeat", type=int, default=20)
    args = parser.parse_args()
    width, height = args.res
    rng = np.random.default_rng(0)
    every = {"beauty": 4, "depth": 1, **{name: 3 for name in COMPONENTS}}
    print(f"{width}x{height}, median of {args.repeat} merges (ms)\n")
    print(
        "| tiles asked | tiles | layers | numpy | OIIO set_pixels (merge) | OIIO paste | merge / numpy |\n"
        "|---|---|---|---|---|---|---|"
    )
    for layers in ({"beauty": 4}, every):
        image = {name: rng.random((height, width, c), dtype=np.float32) for name, c in layers.items()}
        for count in args.tiles:
            windows = tiles.split(width, height, count)
            pieces = [(w, {n: a[w[1] : w[3], w[0] : w[2]].copy() for n, a in image.items()}) for w in windows]
            for merge in (tiles.merge, paste_merge):
                merged = merge(width, height, pieces)
                assert all(np.array_equal(merged[n], image[n]) for n in image)
            t_numpy = median_ms(lambda p=pieces: numpy_merge(width, height, p), args.repeat)
            t_oiio = median_ms(lambda p=pieces: tiles.merge(width, height, p), args.repeat)
            t_paste = median_ms(lambda p=pieces: paste_merge(width, height, p), args.repeat)
            what = "beauty" if len(layers) == 1 else f"{len(layers)} ({sum(layers.values())} channels)"
            print(
                f"| {count} | {len(windows)} | {what} | {t_numpy:.2f} | {t_oiio:.2f} | {t_paste:.2f} "
                f"| {t_oiio / t_numpy:.1f} |"
            )


if __name__ == "__main__":
    main()
