"""Benchmark: building a procedural groom stage (``usdhair.groom.build_groom_stage``).

The generator is vectorized over strands (numpy), so a large groom takes seconds; a
per-vertex Python loop would take minutes. This used to be a wall-clock assertion in
tests/test_groom.py, which a busy machine could fail; here it is measured instead.

    .venv/bin/python bench/bench_groom.py                          # straight 20k, curly 50k
    .venv/bin/python bench/bench_groom.py --kinds wavy --strands 100000 --repeat 5

Prints, per kind and strand count, the median of ``--repeat`` builds, the fastest and the
slowest (the spread is the noise of a shared machine), and strands per second.
"""

from __future__ import annotations

import argparse
import statistics
import time

import usdhair  # noqa: F401  (registers the schema before pxr opens a stage)
from usdhair import groom

from pxr import UsdGeom


def build_seconds(kind: str, strands: int, seed: int = 0) -> float:
    started = time.perf_counter()
    stage = groom.build_groom_stage(kind, strands=strands, seed=seed)
    seconds = time.perf_counter() - started
    built = sum(
        len(UsdGeom.BasisCurves(prim).GetCurveVertexCountsAttr().Get() or [])
        for prim in stage.Traverse()
        if prim.IsA(UsdGeom.BasisCurves)
    )
    if built != strands:
        raise SystemExit(f"{kind}: asked for {strands} strands, the stage has {built}")
    return seconds


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--kinds", default="straight,curly", help=f"comma-separated, of {', '.join(groom.KINDS)}"
    )
    parser.add_argument(
        "--strands",
        type=int,
        nargs="+",
        default=None,
        help="strand counts (default: 20000 for straight, 50000 for the others)",
    )
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args(argv)
    print("| Kind | Strands | Median (s) | Fastest (s) | Slowest (s) | Strands per second |")
    print("|---|---|---|---|---|---|")
    for kind in args.kinds.split(","):
        for strands in args.strands or [20000 if kind == "straight" else 50000]:
            times = [build_seconds(kind, strands, seed) for seed in range(args.repeat)]
            median = statistics.median(times)
            print(
                f"| {kind} | {strands} | {median:.2f} | {min(times):.2f} | {max(times):.2f} | "
                f"{strands / median:,.0f} |",
                flush=True,
            )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
