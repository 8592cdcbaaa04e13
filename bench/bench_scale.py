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
``--rss-phases`` also prints, per render, the peak resident memory within each phase
(sampled every 10 ms by a thread; the phase is the innermost instrumented call running),
to find where the peak happens.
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


class PhaseRss:
    """Peak resident memory per phase: a daemon thread reads ``/proc/self/statm`` every
    ``interval`` seconds and files the reading under the innermost phase entered through
    ``wrap`` (``other`` outside them), so a peak is attributed to the call that made it."""

    def __init__(self, interval: float = 0.01):
        import threading

        self.peaks: dict = {}
        self.entered: dict = {}  # RSS when each phase was first entered
        self.records = 0  # photon map records built
        self.stack = ["other"]
        self.page = os.sysconf("SC_PAGE_SIZE")
        self.done = threading.Event()
        self.thread = threading.Thread(target=self._sample, args=(interval,), daemon=True)
        self.thread.start()

    def rss(self) -> int:
        with open("/proc/self/statm") as statm:
            return int(statm.read().split()[1]) * self.page

    def _record(self) -> None:
        name = self.stack[-1]
        self.peaks[name] = max(self.peaks.get(name, 0), self.rss())

    def _sample(self, interval: float) -> None:
        while not self.done.wait(interval):
            self._record()

    def wrap(self, owner, attribute: str, name: str) -> None:
        """Replace ``owner.attribute`` by a call that runs under phase ``name``."""
        method = getattr(owner, attribute)

        def run(*args, **kwargs):
            self._record()
            self.entered.setdefault(name, self.rss())
            self.stack.append(name)
            try:
                return method(*args, **kwargs)
            finally:
                self._record()
                self.stack.pop()

        setattr(owner, attribute, run)

    def stop(self) -> dict:
        self.done.set()
        self.thread.join()
        return {name: (self.entered.get(name, 0) / GIB, peak / GIB) for name, peak in self.peaks.items()}


def instrument_phases() -> PhaseRss:
    """A ``PhaseRss`` over the calls that make a render's memory: extraction, the BVHs,
    the tables, the photon walk, the map's assembly and the knots."""
    from usdhair.embree import binding
    from usdhair.integrators import knot_radiance, photon_map, photons
    from usdhair.rendering.delegate import RenderDelegate
    from usdhair.rendering.session import RenderSession
    from usdhair.usd import scene

    phases = PhaseRss()
    phases.wrap(scene, "extract_scene", "sync")
    phases.wrap(RenderDelegate, "populate", "bvh")
    phases.wrap(RenderSession, "_prepare", "tables")
    phases.wrap(binding.EmbreeScene, "enable_shadow_ribbons", "ribbon bvh")
    phases.wrap(RenderSession, "render", "render")
    phases.wrap(photon_map, "build", "photon map: set-up")
    assemble = photon_map._assemble

    def counted(*args):
        built = assemble(*args)
        phases.records += built.records
        return built

    photon_map._assemble = counted
    phases.wrap(photons, "trace_photons", "photon map: walk")
    phases.wrap(photon_map, "_assemble", "photon map: assembly")
    phases.wrap(knot_radiance.KnotRadiance, "require", "knots: require")
    phases.wrap(knot_radiance.KnotRadiance, "lookup", "knots: lookup")
    phases.wrap(knot_radiance, "KnotRadiance", "knots: set-up")  # the class last: its methods first
    return phases


def render_child(
    stage_path: str, ms: str, spp: int, width: int, height: int, shadows: str, rss_phases: bool = False
) -> dict:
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
    phases_rss = instrument_phases() if rss_phases else None
    options = RenderOptions(spp=spp, resolution=(width, height), ms=ms, shadows=shadows)
    started = time.perf_counter()
    with RenderSession(open_stage(stage_path), options) as session:
        result = session.render()
        embree = session.prepared.embree
        segments = embree.n_segments
        compact = embree.compact
    points = sum(batch.points.shape[0] for batch in session.scene.curves)
    peaks = phases_rss.stop() if phases_rss is not None else None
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
        "phase_rss_gib": peaks,
        "photon_records": phases_rss.records if phases_rss is not None else None,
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
        *(["--rss-phases"] if args.rss_phases else []),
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
    parser.add_argument("--rss-phases", action="store_true", help="print the peak RSS within each phase")
    parser.add_argument("--child", metavar="STAGE", help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    width, height = (int(v) for v in args.resolution.lower().split("x"))
    if args.child:
        measured = render_child(
            args.child, args.ms[0], args.spp, width, height, args.shadows, args.rss_phases
        )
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
            measured = measure(stage, ms, args)
            print(row(ms, measured, load), flush=True)
            for name, (entered, peak) in (measured.get("phase_rss_gib") or {}).items():
                print(f"    RSS in {name}: {entered:.2f} GiB at entry, {peak:.2f} GiB peak", flush=True)
            if measured.get("photon_records") is not None:
                print(f"    photon map records: {measured['photon_records']:,}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
