"""Frames per minute for an animated groom: one process reusing its session, a process per
frame, and Dask LocalClusters; Embree refit against rebuild; tile count against merge cost.

    .venv/bin/python bench/bench_farm.py                       # 24 frames, 1000 strands
    .venv/bin/python bench/bench_farm.py --frames 8 --strands 300 --res 80 60 --spp 1   # quick

The groom is the straight example with its points authored only as time samples (each
strand sways by a fraction of its length per frame). Every figure of a run comes from
that run, on the same machine, so the ratios are the result; the absolute numbers move
with the load (docs/farm.md has a run and how to read it).

- loop: ``usdhair render -f 1-N`` in-process: one RenderSession, a geometry re-sync per
  frame (extract + BVH + tables) and the render;
- process per frame: ``usdhair render -f k`` as a new process for --per-process frames
  (imports, numba cache load and stage open each time), scaled to N frames;
- Dask: the loop's frames as tasks on a LocalCluster of 1 and 2 worker processes (cluster
  start excluded, reported apart); overhead per task = (T_dask1 - T_loop) / tasks;
- refit vs rebuild: the BVH step of a new frame, as the session does it (a new Embree
  scene) and as a refit (``RenderDelegate.update_points``: the vertex buffer replaced,
  the same geometries re-committed), with the image of the refit scene compared to the
  rebuilt one;
- tiles: one frame split into 1, 4, 16, 64 tiles on the 1-worker cluster, and the merge
  of the tiles alone.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

import usdhair  # noqa: F401  (schema registration)


def build_animated(path, strands, frames):
    from usdhair import groom

    from pxr import Usd, UsdGeom

    groom.main(["--kind", "straight", "--strands", str(strands), "-o", str(path)])
    stage = Usd.Stage.Open(str(path))
    for prim in stage.Traverse():
        if not prim.IsA(UsdGeom.BasisCurves):
            continue
        attr = UsdGeom.BasisCurves(prim).GetPointsAttr()
        rest = np.array(attr.Get(), np.float64)
        height = (rest[:, 1] - rest[:, 1].min()) / max(np.ptp(rest[:, 1]), 1e-9)
        attr.Clear()
        for f in range(1, frames + 1):
            moved = rest.copy()
            moved[:, 0] += 0.4 * np.sin(2 * np.pi * f / frames) * height
            attr.Set(moved.astype(np.float32).tolist(), f)
    stage.SetStartTimeCode(1)
    stage.SetEndTimeCode(frames)
    stage.Save()


def loop(stage_path, frames, options):
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession
    from usdhair.usd.scene import open_stage

    phases = {}
    t0 = time.perf_counter()
    with RenderSession(open_stage(stage_path), RenderOptions(**options)) as session:
        for f in frames:
            session.options.time = float(f)
            result = session.render()
            for k, v in result.stats["phases"].items():
                phases[k] = phases.get(k, 0.0) + v
    return time.perf_counter() - t0, phases


def per_process(stage_path, frames, args, out_dir):
    t0 = time.perf_counter()
    for f in frames:
        subprocess.run(
            [
                sys.executable,
                "-m",
                "usdhair",
                "render",
                str(stage_path),
                "-f",
                str(f),
                "-o",
                os.path.join(out_dir, f"p.{f:04d}.exr"),
                "--spp",
                str(args.spp),
                "--resolution",
                f"{args.res[0]}x{args.res[1]}",
                "-q",
                "--no-preview",
            ],
            check=True,
        )
    return time.perf_counter() - t0


def dask_run(client, stage_path, frames, options, size, tiles):
    from usdhair.pipeline import farm

    spec = farm.JobSpec(str(stage_path), options)
    got = {}
    t0 = time.perf_counter()
    farm.render_jobs(
        client,
        spec,
        [float(f) for f in frames],
        size,
        tiles,
        lambda frame, images, stats: got.update({frame: images}),
    )
    return time.perf_counter() - t0, got


def refit_vs_rebuild(stage_path, frames, options):
    from usdhair.rendering.delegate import RenderDelegate
    from usdhair.usd import scene as scene_mod
    from usdhair.usd.scene import open_stage

    stage = open_stage(stage_path)
    rebuild, refit, extract = [], [], []
    delegate = RenderDelegate(options["curve_shape"])
    delegate.populate(scene_mod.extract_scene(stage, float(frames[0])))
    fresh = RenderDelegate(options["curve_shape"])
    for f in frames[1:]:
        t = time.perf_counter()
        scene = scene_mod.extract_scene(stage, float(f))
        extract.append(time.perf_counter() - t)
        t = time.perf_counter()
        fresh.populate(scene)
        rebuild.append(time.perf_counter() - t)
        t = time.perf_counter()
        for batch in scene.curves:
            delegate.update_points(batch)
        refit.append(time.perf_counter() - t)
    # The refit scene answers rays as the rebuilt one does (same hits, bit for bit).
    from usdhair.embree import trace
    from usdhair.rendering.camera import CameraModel

    camera = CameraModel.from_scene_camera(scene.camera, 96, 72)
    rays = camera.generate(0, 1, 0)
    a = trace.trace_primary(delegate.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
    b = trace.trace_primary(fresh.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
    same = all(np.array_equal(x, y) for x, y in zip(a, b))
    delegate.close()
    fresh.close()
    return np.median(extract), np.median(rebuild), np.median(refit), same


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--frames", type=int, default=24)
    parser.add_argument("--strands", type=int, default=1000)
    parser.add_argument("--res", type=int, nargs=2, default=(160, 120))
    parser.add_argument("--spp", type=int, default=2)
    parser.add_argument("--per-process", type=int, default=4, help="frames run as separate processes")
    args = parser.parse_args(argv)

    from usdhair.pipeline import farm
    from usdhair.pipeline import tiles as tiles_mod

    tmp = tempfile.mkdtemp(prefix="bench_farm.")
    stage_path = os.path.join(tmp, "anim.usdc")
    build_animated(stage_path, args.strands, args.frames)
    frames = list(range(1, args.frames + 1))
    options = {
        "spp": args.spp,
        "seed": 0,
        "resolution": tuple(args.res),
        "curve_shape": "round",
        "shadows": "ribbons",
    }
    size = tuple(args.res)
    print(
        f"# {args.frames} frames, {args.strands} strands, {size[0]}x{size[1]}, {args.spp} spp, "
        f"{os.cpu_count()} cores\n"
    )

    loop(stage_path, frames[:1], options)  # warm: numba cache, tables
    t_loop, phases = loop(stage_path, frames, options)
    t_loop2, _ = loop(stage_path, frames, options)
    n = len(frames)
    print("| run | seconds | frames/min | vs loop |\n|---|---|---|---|")
    print(f"| loop (one session) | {t_loop:.2f} | {60 * n / t_loop:.1f} | 1.00 |")
    print(f"| loop again (noise) | {t_loop2:.2f} | {60 * n / t_loop2:.1f} | {t_loop2 / t_loop:.2f} |")
    sub = frames[: args.per_process]
    t_proc = per_process(stage_path, sub, args, tmp) * n / len(sub)
    print(
        f"| process per frame (x{n}/{len(sub)}) | {t_proc:.2f} | {60 * n / t_proc:.1f} | {t_proc / t_loop:.2f} |"
    )
    results = {}
    for workers in (1, 2):
        t = time.perf_counter()
        client = farm.connect(workers=workers)
        t_start = time.perf_counter() - t
        dask_run(client, stage_path, frames[:workers], options, size, 1)  # warm every worker
        t_dask, got = dask_run(client, stage_path, frames, options, size, 1)
        results[workers] = (t_dask, t_start)
        print(
            f"| Dask {workers} worker(s) (start {t_start:.1f}s apart) | {t_dask:.2f} | "
            f"{60 * n / t_dask:.1f} | {t_dask / t_loop:.2f} |"
        )
        if workers == 1:
            rows = []
            for count in (1, 4, 16, 64):
                t_tiles, _ = dask_run(client, stage_path, frames[:2], options, size, count)
                rows.append((count, len(tiles_mod.split(*size, count)), t_tiles / 2))
        farm.close(client)
    overhead = (results[1][0] - t_loop) / n
    print(
        f"\nDask overhead per task (1 worker vs loop): {overhead * 1000:.0f} ms "
        f"({overhead / (t_loop / n):.2f} of a frame's {t_loop / n:.2f} s)"
    )
    print(
        "\nphases of the loop (s, summed over frames): "
        + ", ".join(f"{k} {v:.2f}" for k, v in phases.items())
    )

    print("\n| tiles asked | tiles | s per frame (1 worker) | vs 1 tile |\n|---|---|---|---|")
    for count, real, t in rows:
        print(f"| {count} | {real} | {t:.2f} | {t / rows[0][2]:.2f} |")
    windows = tiles_mod.split(*size, 64)
    layer = {"beauty": np.zeros((1, 1, 4), np.float32)}
    pieces = [
        (w, {name: np.zeros((w[3] - w[1], w[2] - w[0], a.shape[2]), np.float32) for name, a in layer.items()})
        for w in windows
    ]
    t = time.perf_counter()
    for _ in range(20):
        tiles_mod.merge(*size, pieces)
    print(f"\nmerge of {len(windows)} tiles (beauty only): {(time.perf_counter() - t) / 20 * 1000:.2f} ms")

    extract, rebuild, refit, same = refit_vs_rebuild(stage_path, frames[:6], options)
    print(
        f"\nBVH per frame: rebuild {rebuild * 1000:.1f} ms, refit {refit * 1000:.1f} ms "
        f"(refit/rebuild {refit / rebuild:.2f}); extract {extract * 1000:.1f} ms; "
        f"refit hits == rebuild hits: {same}"
    )


if __name__ == "__main__":
    main()
