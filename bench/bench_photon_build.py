"""Time of the photon map build (``photon_map.build``) on bench_error's setups, and its records.

Usage (from the repository root):

    .venv/bin/python bench/bench_photon_build.py                       # furball,straight x front,side,back
    .venv/bin/python bench/bench_photon_build.py --save /tmp/maps.npz  # also keep every record array
    .venv/bin/python bench/bench_photon_build.py --compare /tmp/maps.npz  # bit-identical to a saved run?

The build is timed as the ``--ms photons`` render calls it (the frame's photon count at
the resolution, the render's seed, surface records on), the least of ``--repeats`` builds.
``--compare`` checks every record array (hair maps and surface records) with np.array_equal.
"""

import argparse
import cProfile
import os
import pstats
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
if "--source" in sys.argv:  # usdhair from another checkout (A/B runs): not the editable install's
    sys.path.insert(0, sys.argv[sys.argv.index("--source") + 1])
    sys.meta_path = [f for f in sys.meta_path if "__editable__" not in getattr(f, "__module__", "")]
    import usdhair  # noqa: F401, E402  (pinned before the bench modules put this checkout first)
sys.path.insert(0, os.path.join(ROOT, "bench"))
sys.path.insert(0, os.path.join(ROOT, "tests"))

import bench_error as BE  # noqa: E402
from bench_ms import GROOM_LOOKS, scale_transmission  # noqa: E402

from usdhair.integrators import direct  # noqa: E402
from usdhair.integrators import photon_map as pmap  # noqa: E402


def map_arrays(maps, surface):
    """Every record array of one build, by name."""
    out = {}
    for m in maps:
        for field in ("start", "direction", "flux", "backward", "direct", "inv_area"):
            out[f"light{m.light}.{field}"] = getattr(m, field)
    for i in range(3):
        parts = [r[i] for r in surface]
        out[f"surface.{i}"] = np.concatenate(parts) if parts else np.zeros(0)
    return out


def build_once(prepared, lights, count, seed):
    surface = []
    t0 = time.perf_counter()
    maps = pmap.build(prepared, lights, count, seed, surface=surface)
    return time.perf_counter() - t0, maps, surface


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--grooms", default="furball,straight")
    parser.add_argument("--lights", default="front,side,back")
    parser.add_argument("--resolution", type=int, default=128)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=3)
    parser.add_argument("--source", help="a directory holding the usdhair package to time instead")
    parser.add_argument("--profile", action="store_true", help="cProfile the timed builds of each setup")
    parser.add_argument("--save")
    parser.add_argument("--compare")
    args = parser.parse_args()
    print(f"usdhair from {os.path.dirname(os.path.dirname(pmap.__file__))}")
    saved = dict(np.load(args.compare)) if args.compare else None
    keep, total = {}, 0.0
    for groom in args.grooms.split(","):
        for light in args.lights.split(","):
            setup = BE.Setup(groom, light, args.resolution)
            scale_transmission(setup.stage, GROOM_LOOKS["own"])
            setup.dual(1, args.seed, ms="photons")  # kernels, tables, the prepared scene
            prepared = setup.session._prepared
            lights = sorted(direct._traced_lights(prepared, setup.session.options))
            count = pmap.default_photons(args.resolution, args.resolution)
            build_once(prepared, lights, count, args.seed)  # this count's kernels, untimed
            profiler = cProfile.Profile() if args.profile else None
            if profiler:
                profiler.enable()
            best = min(build_once(prepared, lights, count, args.seed)[0] for _ in range(args.repeats))
            if profiler:
                profiler.disable()
                pstats.Stats(profiler).sort_stats("tottime").print_stats(25)
            _, maps, surface = build_once(prepared, lights, count, args.seed)
            arrays = {f"{groom}/{light}/{k}": v for k, v in map_arrays(maps, surface).items()}
            same = ""
            if saved is not None:
                bad = [k for k, v in arrays.items() if k not in saved or not np.array_equal(saved[k], v)]
                same = "identical" if not bad else f"DIFFERENT: {bad[:4]}"
            records = sum(m.records for m in maps)
            print(f"{groom}/{light}: build {best:.3f} s ({records} records) {same}", flush=True)
            total += best
            keep.update(arrays)
            setup.close()
            setup.stage.GetRootLayer().Reload()
    print(f"total {total:.3f} s")
    if args.save:
        np.savez(args.save, **keep)


if __name__ == "__main__":
    main()
