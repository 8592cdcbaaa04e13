"""End-to-end render benchmark: trace-only ceiling vs samples/s, phases, memory, re-render.

    .venv/bin/python bench/bench_render.py                 # default sweep
    .venv/bin/python bench/bench_render.py --strands 2000 8000 --res 160 320 --spp 4
    .venv/bin/python bench/bench_render.py --examples          # MS on vs off, bundled grooms

For each strand count and resolution it builds a groom (usdhair.groom), renders it once
cold (includes numba compilation in the first row only; later rows reuse the cache), then:
- trace-only: camera rays through Embree alone (trace.trace_throughput), the ceiling;
- end to end: camera samples per second for the whole integrator (all lights, shadow
  paths, shading, film), and the time of each phase;
- look-dev: a parameter edit in an open session re-rendered (no geometry read, no BVH);
- the same render with multiple scattering switched off on every curve.
Prints a markdown table. All ratios in a row come from the same process and run.

``--examples`` instead renders every bundled example (examples/*.usda, its own camera,
lights and settings unless --res/--spp are given) with multiple scattering on, then off on
every curve in the same session (best of --repeat each, BVH and tables built beforehand),
and reports both times and the share of the beauty that multiple scattering carries.
"""

from __future__ import annotations

import argparse
import resource
import time

import usdhair  # noqa: F401
from usdhair import groom
from usdhair.embree import trace
from usdhair.rendering.camera import CameraModel
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession


def peak_mb():
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def bench(kind, strands, res, spp, curve_shape):
    stage = groom.build_groom_stage(kind, strands, seed=1)
    opts = RenderOptions(spp=spp, resolution=(res, res), curve_shape=curve_shape, validate=False)
    with RenderSession(stage, opts) as session:
        t0 = time.perf_counter()
        first = session.render()
        t_first = time.perf_counter() - t0
        # Trace-only ceiling on the same camera rays.
        cam = CameraModel.from_scene_camera(session.scene.camera, res, res)
        rays = cam.generate(0, 1, 0)
        trace.trace_primary(session.prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
        t1 = time.perf_counter()
        for _ in range(3):
            trace.trace_primary(session.prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
        trace_rate = 3 * len(rays.origins) / (time.perf_counter() - t1)
        prim = next(p for p in stage.Traverse() if p.GetTypeName() == "BasisCurves")
        prim.GetAttribute("hair:specular:roughness").Set(11.0)
        t2 = time.perf_counter()
        edit = session.render()
        t_edit = time.perf_counter() - t2
        # Multiple scattering off: no tables, shadow paths only for hair transmittance.
        for p in stage.Traverse():
            if p.GetTypeName() == "BasisCurves":
                p.GetAttribute("hair:multipleScattering:enable").Set(False)
        t3 = time.perf_counter()
        session.render()
        t_ms_off = time.perf_counter() - t3
    phases = edit.stats["phases"]
    samples = res * res * spp
    return {
        "kind": kind,
        "strands": strands,
        "res": res,
        "spp": spp,
        "segments": int(sum(len(b.segment_index) for b in session.scene.curves)),
        "first_s": t_first,
        "edit_s": t_edit,
        "ms_off_s": t_ms_off,
        "trace_mrays": trace_rate / 1e6,
        "e2e_msamples": samples / phases["render"] / 1e6,
        "phases": {
            k: phases.get(k, 0.0) for k in ("sync", "bvh", "tables", "trace", "shadow", "shade", "render")
        },
        "first_phases": first.stats["phases"],
        "peak_mb": peak_mb(),
        "alpha": float(edit["beauty"][..., 3].mean()),
    }


def set_multiple_scattering(stage, enabled):
    for p in stage.Traverse():
        if p.GetTypeName() == "BasisCurves":
            p.GetAttribute("hair:multipleScattering:enable").Set(enabled)


def best_render(session, repeat):
    times, result = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        result = session.render()
        times.append(time.perf_counter() - t0)
    return min(times), result


def bench_example(path, res, spp, repeat):
    from usdhair.usd.scene import open_stage

    stage = open_stage(str(path))
    opts = RenderOptions(validate=False)
    if res:
        opts.resolution = (res, res)
    if spp:
        opts.spp = spp
    with RenderSession(stage, opts, reshade_bytes=0) as session:  # timed: every pass traced
        session.render()  # extraction, BVH, tables, compile
        t_on, on = best_render(session, repeat)
        set_multiple_scattering(stage, False)
        t_off, off = best_render(session, repeat)
        phases_on = on.stats["phases"]
        beauty = float(on["beauty"][..., :3].sum())
        volume = float(on["volumeDiffuse"][..., :3].sum() + on["volumeTransmission"][..., :3].sum())
        return {
            "example": path.stem,
            "res": f"{on['beauty'].shape[1]}x{on['beauty'].shape[0]}",
            "spp": on.stats["spp"],
            "on_s": t_on,
            "off_s": t_off,
            "shadow_on": phases_on.get("shadow", 0.0),
            "shade_on": phases_on.get("shade", 0.0),
            "shadow_off": off.stats["phases"].get("shadow", 0.0),
            "ms_share": volume / max(beauty, 1e-30),
        }


def main_examples(args):
    import pathlib

    root = pathlib.Path(__file__).resolve().parent.parent / "examples"
    rows = [
        bench_example(p, args.res[0] if args.res else None, args.spp_examples, args.repeat)
        for p in sorted(root.glob("*.usda"))
    ]
    print(
        "\nbundled examples, multiple scattering on vs off (same session, best of "
        f"{args.repeat}); times in seconds\n"
    )
    print(
        "| example | res | spp | MS on | MS off | on/off | shadow on | shadow off | shade on | MS share of beauty |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['example']} | {r['res']} | {r['spp']} | {r['on_s']:.2f} | {r['off_s']:.2f} | "
            f"{r['on_s'] / r['off_s']:.2f} | {r['shadow_on']:.2f} | {r['shadow_off']:.2f} | "
            f"{r['shade_on']:.2f} | {100 * r['ms_share']:.0f} % |"
        )


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--examples", action="store_true", help="MS on vs off on the bundled examples")
    ap.add_argument("--repeat", type=int, default=2, help="--examples: renders per case (best kept)")
    ap.add_argument("--spp-examples", type=int, default=None, help="--examples: override the example spp")
    ap.add_argument("--kind", default="straight")
    ap.add_argument("--strands", type=int, nargs="+", default=[2000, 8000, 32000])
    ap.add_argument(
        "--res",
        type=int,
        nargs="+",
        default=None,
        help="default 160 320 (--examples: the example's own resolution)",
    )
    ap.add_argument("--spp", type=int, default=4)
    ap.add_argument("--curve-shape", default="round")
    args = ap.parse_args()
    if args.examples:
        main_examples(args)
        return
    rows = [
        bench(args.kind, n, r, args.spp, args.curve_shape)
        for n in args.strands
        for r in (args.res or [160, 320])
    ]
    print(f"\n{args.kind}, {args.curve_shape} curves, spp {args.spp}; times in seconds\n")
    print(
        "| strands | segments | res | first render | edit re-render | MS off re-render | trace-only Mrays/s | "
        "end-to-end Msamples/s | sync | bvh | tables | trace | shadow | shade | peak MB |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        p, fp = r["phases"], r["first_phases"]
        print(
            f"| {r['strands']} | {r['segments']} | {r['res']} | {r['first_s']:.2f} | {r['edit_s']:.2f} | "
            f"{r['ms_off_s']:.2f} | "
            f"{r['trace_mrays']:.2f} | {r['e2e_msamples']:.3f} | {fp.get('sync', 0):.2f} | "
            f"{fp.get('bvh', 0):.2f} | {p['tables']:.2f} | {p['trace']:.2f} | {p['shadow']:.2f} | "
            f"{p['shade']:.2f} | {r['peak_mb']:.0f} |"
        )
    print(
        "\nfirst render includes extraction, BVH build, tables (and numba compilation in the"
        " first row of a cold cache); sync/bvh columns are from the first render, the others"
        " from the edit re-render."
    )


if __name__ == "__main__":
    main()
