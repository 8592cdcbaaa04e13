"""Regenerate every figure under docs/figures/ and the numbers the docs quote from them.

    .venv/bin/python docs/figures/make_all.py                 # 3.5 CPU-minutes (12 min on a busy 2-core box)
    .venv/bin/python docs/figures/make_all.py --speed-vs-error  # also the long bench plot

Runs, one after the other: make_component_sheets.py (docs/components.md, numbers in
components.json), make_gallery.py (docs/gallery.md, numbers in gallery.json) and
make_physical_figures.py (docs/physical.md). ``--speed-vs-error`` also re-measures
docs/figures/speed_vs_error.png with bench/bench_error.py (a long measurement; see
docs/speed_vs_error.md). After a run, update the numbers the pages quote from the JSON
files: tests/test_figures.py fails until they agree.
"""

from __future__ import annotations

import argparse
import pathlib
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
ROOT = HERE.parents[1]
SCRIPTS = ("make_component_sheets.py", "make_gallery.py", "make_physical_figures.py")


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument(
        "--speed-vs-error",
        action="store_true",
        help="also re-measure speed_vs_error.png (bench/bench_error.py, long)",
    )
    args = parser.parse_args(argv)
    commands = [[sys.executable, str(HERE / script)] for script in SCRIPTS]
    if args.speed_vs_error:
        commands.append(
            [
                sys.executable,
                str(ROOT / "bench" / "bench_error.py"),
                "--plot",
                str(HERE / "speed_vs_error.png"),
            ]
        )
    for command in commands:
        started = time.perf_counter()
        print(f"== {' '.join(pathlib.Path(c).name for c in command[1:])}", flush=True)
        if subprocess.run(command, cwd=ROOT).returncode != 0:
            print(f"make_all: {pathlib.Path(command[1]).name} failed", file=sys.stderr)
            return 1
        print(f"== done in {time.perf_counter() - started:.0f} s", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
