"""Benchmark: how a render scales with the groom: memory per strand and BVH seconds per segment.

For each strand count, writes a curly groom (``usdhair groom --kind curly --strands N``,
kept in ``--dir`` and reused) and renders it at 640x480 in a fresh process (so the peak
resident memory is that render's alone), timing the phases: sync (validation and
extraction), bvh (the camera BVH and the ribbon BVH for shadow rays), tables (shading
tables, lights, shadow method; the ribbon BVH's build is moved from here to bvh) and
render (the sample passes, the photon map of ``--ms photons`` included; its share is
printed apart).

    .venv/bin/python bench/bench_scale.py                               # 50k and 200k strands
    .venv/bin/python bench/bench_scale.py --strands 1000000 --ms dual
    .venv/bin/python bench/bench_scale.py --strands 200000 --ms photons dual

Prints a Markdown table (docs/scale.md): strands, control points, segments, peak RSS,
seconds per phase, BVH seconds per million segments (both BVHs together; in brackets the
CPU seconds of all threads, which a loaded machine inflates less) and strands per GiB of
peak memory. ``USDHAIR_EMBREE_COMPACT`` (0/1) is passed through to the render.
The machine is shared: the load average at the start of each render is printed with it.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import resource
import subprocess
import sys
import time

HERE = pathlib.Path(__file__).resolve().parent
USDHAIR = pathlib.Path(sys.executable).with_name("usdhair")
GIB = float(1 << 30)


def groom_path(directory: pathlib.Path, strands: int) -> pathlib.Path:
    """The curly groom of ``strands`` strands, written once (seed 0)."""
    path = directory / f"curly_{strands}.usdc"
    if not path.exists():
        directory.mkdir(parents=True, exist_ok=True)
        part = path.with_suffix(".part.usdc")
        subprocess.run(
            [str(USDHAIR), "groom", "--kind", "curly", "--strands", str(strands), "-o", str(part)],
            check=True,
            stdout=subprocess.DEVNULL,
        )
        part.rename(path)
    return path


def render_child(stage_path: str, ms: str, spp: int, width: int, height: int, shadows: str) -> dict:
    """Render once in this process and return the measurements (run by ``--child``)."""
    import usdhair  # noqa: F401  (registers the schema first)
    from usdhair.embree import binding
    from usdhair.rendering.delegate import RenderDelegate
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession
    from usdhair.usd.scene import open_stage

    ribbons = {"seconds": 0.0}
    bvh_cpu = {"seconds": 0.0}  # CPU seconds of every thread: less at the mercy of the load

    def timed(method, wall=None):
        def run(self, *args):
            started, cpu = time.perf_counter(), time.process_time()
            method(self, *args)
            bvh_cpu["seconds"] += time.process_time() - cpu
            if wall is not None:
                wall["seconds"] += time.perf_counter() - started

        return run

    binding.EmbreeScene.enable_shadow_ribbons = timed(binding.EmbreeScene.enable_shadow_ribbons, ribbons)
    RenderDelegate.populate = timed(RenderDelegate.populate)
    options = RenderOptions(spp=spp, resolution=(width, height), ms=ms, shadows=shadows)
    started = time.perf_counter()
    with RenderSession(open_stage(stage_path), options) as session:
        result = session.render()
        embree = session.prepared.embree
        segments = embree.n_segments
        compact = embree.compact
    points = sum(batch.points.shape[0] for batch in session.scene.curves)
    phases = dict(result.stats["phases"])
    phases["tables"] = phases.get("tables", 0.0) - ribbons["seconds"]
    phases["bvh"] = phases.get("bvh", 0.0) + ribbons["seconds"]
    return {
        "strands": int(result.stats["curves"]),
        "points": int(points),
        "segments": int(segments),
        "compact": compact,
        "phases": phases,
        "ribbon_seconds": ribbons["seconds"],
        "bvh_cpu_seconds": bvh_cpu["seconds"],
        "seconds": time.perf_counter() - started,
        "peak_rss": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024.0,
    }


def measure(stage: pathlib.Path, ms: str, args) -> dict:
    command = [
        sys.executable,
        __file__,
        "--child",
        str(stage),
        "--ms",
        ms,
        "--spp",
        str(args.spp),
        "--resolution",
        args.resolution,
        "--shadows",
        args.shadows,
    ]
    done = subprocess.run(command, capture_output=True, text=True)
    if done.returncode != 0:  # say why: the child's own last words
        tail = "\n".join(done.stderr.strip().splitlines()[-15:])
        raise SystemExit(f"render of {stage} with --ms {ms} failed (exit {done.returncode}):\n{tail}")
    return json.loads(done.stdout.strip().splitlines()[-1])


def row(ms: str, m: dict, load: float) -> str:
    p, peak = m["phases"], m["peak_rss"] / GIB
    bvh_per_m = p["bvh"] / (m["segments"] / 1e6)
    cpu_per_m = m.get("bvh_cpu_seconds", float("nan")) / (m["segments"] / 1e6)
    return (
        f"| {m['strands']:,} | {m['points'] / 1e6:.1f} M | {m['segments'] / 1e6:.1f} M | {ms} | "
        f"{'yes' if m['compact'] else 'no'} | {peak:.2f} | {p.get('sync', 0):.1f} | {p['bvh']:.1f} | "
        f"{p.get('tables', 0):.1f} | {p.get('render', 0):.1f} | {p.get('ms_photon_map', 0):.1f} | "
        f"{bvh_per_m:.2f} ({cpu_per_m:.2f} CPU) | "
        f"{m['strands'] / peak:,.0f} | {load:.1f} |"
    )


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strands", type=int, nargs="+", default=[50_000, 200_000])
    parser.add_argument("--ms", nargs="+", default=["photons"], help="estimators to measure")
    parser.add_argument("--spp", type=int, default=1)
    parser.add_argument("--resolution", default="640x480")
    parser.add_argument("--shadows", default="ribbons")
    parser.add_argument("--dir", type=pathlib.Path, default=pathlib.Path("/tmp/usdhair_bench_scale"))
    parser.add_argument("--child", metavar="STAGE", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    if args.child:
        measured = render_child(args.child, args.ms[0], args.spp, width, height, args.shadows)
        print(json.dumps(measured))
        return 0
    print(
        "| Strands | CVs | Segments | --ms | Compact BVH | Peak RSS (GiB) | Sync (s) | BVH (s) | "
        "Tables (s) | Render (s) | of which photon map (s) | BVH s / M segments (CPU s) | Strands per GiB | Load |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for strands in args.strands:
        stage = groom_path(args.dir, strands)
        for ms in args.ms:
            load = os.getloadavg()[0]
            print(row(ms, measure(stage, ms, args), load), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
