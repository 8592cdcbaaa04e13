"""The photon estimator on a dense groom against the path tracer, per photon-map grid:
how far the knots' records per knot (``photon_map.KNOT_RECORDS``) move its bias, block
error and cost. Written up in docs/multiple_scattering.md ("Dense grooms").

    .venv/bin/python bench/bench_dense.py [--groom straight] [--light front]
        [--resolution 256] [--strands 20000] [--path-spp 16] [--grids unrefined,default]

The path reference (two seeds) is kept in /tmp between runs of the same setup.
"""

from __future__ import annotations

import argparse
import os
import sys
import time

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

import bench_error as BE  # noqa: E402
import error_lib as E  # noqa: E402

# name: (REFINE_ABOVE, KNOT_RECORDS, ALONG_LIGHT_REFINE); None: the defaults
GRIDS = {
    "unrefined": (1e9, 128, 1),
    "256": (1.5, 256, 1),
    "default": None,
    "64": (1.5, 64, 1),
    # the default refinement with cells 2 / 4 times thinner along a distant light
    "along2": ("default", "default", 2),
    "along4": ("default", "default", 4),
}


def _ms(images):
    return E.aov_rgb(images, "volumeDiffuse") + E.aov_rgb(images, "volumeTransmission")


def _blocks(image, mask, res, block=8):
    x = image.reshape(res, res, 3).sum(-1)
    m = mask.reshape(res, res)
    h = (res // block) * block
    blocks = x[:h, :h].reshape(h // block, block, h // block, block).mean((1, 3))
    inside = m[:h, :h].reshape(h // block, block, h // block, block).mean((1, 3)) > 0.5
    return blocks, inside


def main(argv=None) -> int:
    from usdhair.integrators import photon_map as P

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--groom", default="straight")
    parser.add_argument("--light", default="front")
    parser.add_argument("--resolution", type=int, default=256)
    parser.add_argument("--strands", type=int, default=20000)
    parser.add_argument("--path-spp", type=int, default=16)
    parser.add_argument("--grids", default="unrefined,default")
    args = parser.parse_args(argv)
    res = args.resolution
    setup = BE.Setup(args.groom, args.light, res, strands=args.strands)
    mask = setup.mask
    cache = f"/tmp/bench_dense_{args.groom}_{args.light}_{res}_{args.strands}_{args.path_spp}.npz"
    if os.path.exists(cache):
        saved = np.load(cache)
        paths = [saved["a"], saved["b"]]
    else:
        start = time.perf_counter()
        paths = [_ms(setup.path(args.path_spp, seed)) for seed in (11, 12)]
        print(f"path reference: {time.perf_counter() - start:.1f} s", flush=True)
        np.savez(cache, a=paths[0], b=paths[1])
    reference = 0.5 * (paths[0] + paths[1])

    def energy(image):
        return float(image.reshape(-1, 3)[mask].sum())

    e_ref = energy(reference)
    noise_e = abs(energy(paths[0]) - energy(paths[1])) / 2 / e_ref
    ref_blocks, inside = _blocks(reference, mask, res)
    a, _ = _blocks(paths[0], mask, res)
    b, _ = _blocks(paths[1], mask, res)
    ref_noise2 = ((a - b)[inside] ** 2).mean() / 4  # the variance of the two seeds' mean
    defaults = (P.REFINE_ABOVE, P.KNOT_RECORDS, P.ALONG_LIGHT_REFINE)
    print("| grid | seed | vD+vT photons / path | block rRMSE | map (s) | knots (s) |")
    print("|---|---|---|---|---|---|")
    for name in args.grids.split(","):
        chosen = GRIDS[name] or defaults
        P.REFINE_ABOVE, P.KNOT_RECORDS, P.ALONG_LIGHT_REFINE = (
            d if c == "default" else c for c, d in zip(chosen, defaults)
        )
        for seed in (3, 4):
            result = setup.dual(16, seed, ms="photons")
            image = _ms(result)
            blocks, _ = _blocks(image, mask, res)
            rmse = (
                np.sqrt(max(((blocks - ref_blocks)[inside] ** 2).mean() - ref_noise2, 0.0))
                / ref_blocks[inside].mean()
            )
            phases = result.stats["phases"]
            print(
                f"| {name} | {seed} | {energy(image) / e_ref - 1:+.1%} (path ±{2 * noise_e:.1%}) | {rmse:.3f} "
                f"| {phases.get('ms_photon_map', 0):.2f} | {phases.get('ms_knot_cache', 0):.2f} |",
                flush=True,
            )
    P.REFINE_ABOVE, P.KNOT_RECORDS, P.ALONG_LIGHT_REFINE = defaults
    setup.close()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
