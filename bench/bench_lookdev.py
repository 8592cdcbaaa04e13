"""Look-dev latency: edit -> first updated image (1 spp) and -> the 16-spp image, through
the same ``LiveView`` the web app uses (so through ``RenderSession``'s public API).

    .venv/bin/python bench/bench_lookdev.py [--width 512] [--spp 16] [--repeat 2]
        [--strands 20000] [--skip-groom] [--stage examples/straight.usda ...]

For each stage: the first render, then per kind of edit (single-scattering parameter,
multiple-scattering parameters (a density, a Hair Volume Diffuse scale), light intensity, light rig, camera orbit, and a
single-scattering parameter of the look unlinked) the wall time
from the change to the first image (``first_image``: the coarse one, one sample per 2x2
pixels, marked c), to the first full-size 1-spp image (``first``), to the first image
whose multiple scattering is the photon map's (``first_exact``: the first may be the
session's preview), to the first image with every sample, a preview's or not
(``full_any``), and to the full image, how many geometry / parameter syncs the session ran (a geometry
sync re-reads the stage and rebuilds the BVH), and what the first full batch traced (camera
rays, shadow rows walked again: the re-shade cache, usdhair/rendering/reshade.py). After
the last edit, the re-shade cache's memory in total, per spp and per megapixel. Each edit is made
after the previous one has converged, so no batch is in flight. ``--repeat`` repeats
every edit with alternating values to show the noise of this shared machine. Targets
(issue 12, 20k strands at 512x512): single-scattering edit <= 0.25 s to 1 spp and <= 2 s
to 16 spp, multiple-scattering edit <= 0.5 s, light edit or orbit <= 0.5 s with no BVH
rebuild. Results are written up in docs/lookdev.md.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EDITS = (
    ("single-scattering", "hair:specular:roughness", (12.0, 7.0)),
    ("multiple-scattering", "hair:multipleScattering:forwardDensity", (0.5, 0.7)),
    ("Hair Volume Diffuse scale", "hair:volumeDiffuse:scale", (0.8, 1.0)),
)
LINKED = "hair:multipleScattering:linked"
UNLINKED_EDIT = (("hair:specular:roughness", 9.0), ("hair:specular:roughness", 12.0))


def measure(view, apply, *args, full_sync=False):
    syncs = dict(view.session.syncs)
    shown = []  # (generation, seconds, coarse) of every frame published

    def record():
        shown.append((view.frame.generation, time.perf_counter(), view.frame.coarse))

    view.subscribe(record)
    cpu = time.process_time()
    start = time.perf_counter()
    view.change(_full_sync if full_sync else apply, *((view, apply, *args) if full_sync else args))
    generation = view.generation
    frame = view.wait_for(1, generation=generation, timeout=1800)
    view.unsubscribe(record)
    image = min(t for g, t, _ in shown if g >= generation) - start  # the coarse one, if any
    coarse = any(c > 1 for g, _, c in shown if g >= generation)
    first = time.perf_counter() - start
    preview = frame.preview
    first_exact = first
    # The first image with the target's samples, a preview's or not (a preview from the
    # last look's knot reads is refined to it before the photon map is built).
    full_any = first if frame.spp >= view.target_spp else None
    deadline = time.monotonic() + 1800
    while frame.preview and time.monotonic() < deadline:  # the photon map's first batch
        time.sleep(0.005)
        frame = view.frame
        if full_any is None and frame.generation >= generation and frame.spp >= view.target_spp:
            full_any = time.perf_counter() - start
        if frame.generation >= generation and not frame.preview:
            first_exact = time.perf_counter() - start
    view.wait_for(generation=generation, timeout=1800)
    full = time.perf_counter() - start
    cpu = time.process_time() - cpu
    after = view.session.syncs
    work = view.full_work
    return {
        "first_image": round(image, 3),
        "coarse": coarse,
        "first_image_phases": {k: round(v, 3) for k, v in view.first_phases.items()},
        "first": round(first, 3),
        "first_preview": preview,
        "first_exact": round(first_exact, 3),
        "full": round(full, 3),
        "full_any": round(full if full_any is None else full_any, 3),
        "full_cpu": round(cpu, 3),
        "first_batch_phases": {k: round(v, 3) for k, v in view.full_phases.items()},
        "first_batch_traced": {
            "camera_rays": work.get("camera_rays"),
            "shadow_rays": work.get("shadow_rays"),
            "shadow_rows_walked": (work.get("reshade") or {}).get("shadow_rows_traced"),
        },
        "work": {kind: n - syncs[kind] for kind, n in after.items() if n != syncs[kind]},
    }


def _settled(view, apply, *args):
    """An edit that is set-up, not measured: made, then waited for until converged."""
    view.change(apply, *args)
    view.wait_for(generation=view.generation, timeout=1800)


def _scale_a_light(view, factor):
    """Multiply the intensity of the first active light by ``factor`` (a light edit that
    keeps the samples' directions: the shadow rows stay)."""
    from pxr import UsdLux

    for prim in view.stage.Traverse():
        if prim.HasAPI(UsdLux.LightAPI):
            attr = UsdLux.LightAPI(prim).GetIntensityAttr()
            attr.Set(float(attr.Get() or 1.0) * factor)
            return


def cache_memory(view):
    """The re-shade cache's bytes, in total, per spp and per megapixel of one spp."""
    cache = view.session.reshade
    if cache is None:
        return None
    width, height = view.resolution
    spp = sum(1 for _ in cache.passes())
    rows = sum(len(r.pixels) for r in cache.passes())
    per_spp = cache.nbytes / max(spp, 1)
    return {
        "bytes": cache.nbytes,
        "passes": spp,
        "hit_rows_per_pass": round(rows / max(spp, 1)),
        "lights": len(view.session.prepared.lights),
        "mb_per_spp": round(per_spp / 1e6, 2),
        "mb_per_spp_per_megapixel": round(per_spp / 1e6 / (width * height / 1e6), 1),
        "limit_bytes": cache.limit_bytes,
    }


def _full_sync(view, apply, *args):
    """The edit, then a forced full sync: what every light or camera edit cost before the
    session tracked them (validation, the stage read again, a new Embree scene)."""
    apply(*args)
    view.session.invalidate()


def bench_stage(path, width, spp, repeat, ms=None, full_sync=False):
    from usdhair.lookdev.live import LiveView
    from usdhair.usd.scene import open_stage

    stage = open_stage(path)
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        view = LiveView(stage, look_path=os.path.join(tmp, "look.usda"), spp=spp, width=width, ms=ms)
        try:
            view.wait_for(1, timeout=1800)
            first = time.perf_counter() - start
            first_phases = dict(view.first_phases)
            view.wait_for(timeout=1800)
            result = {
                "stage": os.path.relpath(path, ROOT) if path.startswith(ROOT) else os.path.basename(path),
                "curves": int(view.session.scene.n_curves),
                "resolution": list(view.resolution),
                "spp": spp,
                "first_render": {
                    "first": round(first, 3),
                    "full": round(time.perf_counter() - start, 3),
                    "first_batch_phases": first_phases,
                },
                "edits": {},
            }
            prim = view.prims[0]
            rows = []
            for r in range(repeat):
                for kind, name, values in EDITS:
                    rows.append((kind, measure(view, view.look.set, prim, name, values[r % 2])))
                rows.append(
                    ("light intensity", measure(view, _scale_a_light, view, 1.5 if r % 2 == 0 else 1 / 1.5))
                )
                rows.append(
                    (
                        "light rig",
                        measure(
                            view,
                            view.staging.set_rig,
                            "lookdev:left" if r % 2 == 0 else "stage",
                            full_sync=full_sync,
                        ),
                    )
                )
                rows.append(
                    ("camera orbit", measure(view, view.staging.orbit, 20.0, 0.0, full_sync=full_sync))
                )
                # The look unlinked (not timed): a single-scattering edit then leaves the
                # multiple-scattering set, its tables and the shadows as they were.
                _settled(view, view.look.set, prim, LINKED, False)
                rows.append(
                    ("single-scattering, unlinked", measure(view, view.look.set, prim, *UNLINKED_EDIT[r % 2]))
                )
                _settled(view, view.look.set, prim, LINKED, True)
                for kind, row in rows[-(len(EDITS) + 4) :]:  # progress, for long runs
                    print(
                        f"# {os.path.basename(path)} {kind}: {json.dumps(row)}", file=sys.stderr, flush=True
                    )
            for kind, row in rows:
                result["edits"].setdefault(kind, []).append(row)
            result["reshade_memory"] = cache_memory(view)
        finally:
            view.close()
    return result


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--width", type=int, default=512)
    parser.add_argument("--spp", type=int, default=16)
    parser.add_argument("--repeat", type=int, default=2)
    parser.add_argument("--strands", type=int, default=20000)
    parser.add_argument("--skip-groom", action="store_true", help="only the bundled example(s)")
    parser.add_argument(
        "--ms", choices=("dual", "transport", "splat", "photons"), help="as usdhair lookdev --ms"
    )
    parser.add_argument(
        "--full-sync",
        action="store_true",
        help="force a full sync after each light and camera edit (the cost before change tracking)",
    )
    parser.add_argument(
        "--stage", action="append", help="stage to measure (repeatable; default examples/straight.usda)"
    )
    args = parser.parse_args(argv)
    stages = args.stage or [os.path.join(ROOT, "examples", "straight.usda")]
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        if not args.skip_groom:
            groom = os.path.join(tmp, f"wavy_{args.strands}.usda")
            subprocess.run(
                [
                    sys.executable,
                    "-m",
                    "usdhair",
                    "groom",
                    "--kind",
                    "wavy",
                    "--strands",
                    str(args.strands),
                    "-o",
                    groom,
                ],
                check=True,
                stdout=subprocess.DEVNULL,
            )
            stages = stages + [groom]
        for path in stages:
            result = bench_stage(path, args.width, args.spp, args.repeat, args.ms, args.full_sync)
            results.append(result)
            print(json.dumps(result), flush=True)
    print(
        "\nstage                       edit                         image (s)        first (s)        exact (s)        "
        "full (s)         full CPU (s)     work"
    )
    for result in results:
        name = f"{result['stage']} ({result['curves']} curves)"
        fr = result["first_render"]
        print(f"{name:27s} first render                 {fr['first']:<16} {fr['full']:<16}")
        for kind, rows in result["edits"].items():
            image = " / ".join(f"{r['first_image']:.2f}{'c' if r['coarse'] else ''}" for r in rows)
            first = " / ".join(f"{r['first']:.2f}{'p' if r['first_preview'] else ''}" for r in rows)
            exact = " / ".join(f"{r['first_exact']:.2f}" for r in rows)
            full = " / ".join(f"{r['full']:.2f}" for r in rows)
            cpu = " / ".join(f"{r['full_cpu']:.2f}" for r in rows)
            syncs = " / ".join(",".join(sorted(r["work"])) for r in rows)
            print(f"{'':27s} {kind:28s} {image:16s} {first:16s} {exact:16s} {full:16s} {cpu:16s} {syncs}")
        print(f"{'':27s} re-shade cache: {json.dumps(result.get('reshade_memory'))}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
