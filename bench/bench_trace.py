"""Throughput of the Embree tracing layer on a synthetic groom.

    .venv/bin/python bench/bench_trace.py                 # N = 10k and 50k curves
    .venv/bin/python bench/bench_trace.py --curves 2000 --rays 100000 --shadow-rays 20000

The groom: N curves x 16 uniform B-spline segments (19 control points each), roots on a
1 x 1 square at z = 0, growing 1 unit along +z with a gentle random wave, radius tapering
from 2e-3 to 1e-3. Primary rays: a pinhole camera looking at the groom from the side
(1024 x 1024 = 1M rays by default). Shadow rays: from random points inside the groom toward
a light up and to the side, through tens of fibers, with the dual-scattering tables of a
constant af = 0.6 (so the -20 cutoff stops a path after 40 crossings; "cut off" is
the fraction of shadow rays it stopped).

Prints a markdown table: BVH build (seconds, MB Embree allocated for it), primary
rays/s with full hit evaluation and trace-only, shadow-path rays/s, on 1 and 2 threads
(best of --repeat runs). "round+ribbons" is round curves in a scene built with
``shadow_ribbons=True`` (shadow rays traced against ray-facing ribbons, a second BVH).
"""

from __future__ import annotations

import argparse
import ctypes
import math
import os
import threading
import time

import numba
import numpy as np

from usdhair.embree import binding as embree
from usdhair.embree import trace

SEGMENTS = 16
POINTS_PER_CURVE = SEGMENTS + 3


def groom(n_curves: int, seed: int = 7):
    """Control points (N * 19, 3), radii, segment_index, segment_item of the synthetic groom."""
    rng = np.random.default_rng(seed)
    roots = np.column_stack([rng.uniform(-0.5, 0.5, (n_curves, 2)), np.zeros(n_curves)])
    s = np.linspace(-1 / SEGMENTS, 1 + 1 / SEGMENTS, POINTS_PER_CURVE)  # B-spline end points
    phase = rng.uniform(0, 2 * math.pi, (n_curves, 1))
    amplitude = rng.uniform(0.01, 0.04, (n_curves, 1))
    lean = rng.normal(0, 0.05, (n_curves, 2))
    x = roots[:, :1] + amplitude * np.sin(6 * s + phase) + lean[:, :1] * s
    y = roots[:, 1:2] + amplitude * np.cos(5 * s + phase) + lean[:, 1:] * s
    z = np.broadcast_to(s, x.shape)
    points = np.stack([x, y, z], axis=-1).reshape(-1, 3).astype(np.float32)
    radii = np.tile(np.interp(s, [0, 1], [2e-3, 1e-3]), n_curves).astype(np.float32)
    first = (np.arange(n_curves)[:, None] * POINTS_PER_CURVE + np.arange(SEGMENTS)).ravel()
    items = np.repeat(np.arange(n_curves), SEGMENTS)
    return points, radii, first.astype(np.uint32), items.astype(np.int32)


def camera_rays(n_rays: int):
    side = int(math.sqrt(n_rays))
    u, v = np.meshgrid((np.arange(side) + 0.5) / side, (np.arange(side) + 0.5) / side)
    eye = np.array([0.0, -3.0, 0.5])
    # 1.3 x 1.3 units of the groom at distance 3: tan(half fov) = 0.65 / 3
    half = 0.65 / 3.0
    directions = np.stack([(2 * u - 1) * half, np.ones_like(u), (1 - 2 * v) * half], -1)
    directions = directions.reshape(-1, 3)
    directions /= np.linalg.norm(directions, axis=1, keepdims=True)
    origins = np.broadcast_to(eye, directions.shape)
    return np.ascontiguousarray(origins, np.float32), directions.astype(np.float32)


def shadow_rays(n_rays: int, seed: int = 3):
    rng = np.random.default_rng(seed)
    origins = np.column_stack([rng.uniform(-0.45, 0.45, (n_rays, 2)), rng.uniform(0.3, 0.95, n_rays)]).astype(
        np.float32
    )
    light = np.array([0.6, 0.2, 1.0])
    light /= np.linalg.norm(light)
    directions = np.tile(light, (n_rays, 1)).astype(np.float32)
    return origins, directions


class EmbreeMemory:
    """Bytes Embree holds, from its memory monitor callback (BVHs and buffers)."""

    _TYPE = ctypes.CFUNCTYPE(ctypes.c_bool, ctypes.c_void_p, ctypes.c_ssize_t, ctypes.c_bool)

    def __init__(self):
        self.bytes = 0
        self._lock = threading.Lock()
        self._callback = self._TYPE(self._on_change)  # kept alive: Embree holds the pointer
        embree.library().rtcSetDeviceMemoryMonitorFunction(
            embree.device(), ctypes.cast(self._callback, ctypes.c_void_p), None
        )

    def _on_change(self, user_ptr, delta, post):
        with self._lock:
            self.bytes += delta
        return True

    @property
    def mb(self) -> float:
        return self.bytes / 2**20


def timed(function, *args, repeat=1):
    best = math.inf
    result = None
    for _ in range(repeat):
        start = time.perf_counter()
        result = function(*args)
        best = min(best, time.perf_counter() - start)
    return best, result


def bench(n_curves: int, n_rays: int, n_shadow: int, threads: list[int], repeat: int, memory: EmbreeMemory):
    points, radii, first, items = groom(n_curves)
    origins, directions = camera_rays(n_rays)
    s_origins, s_directions = shadow_rays(n_shadow)
    n_theta = 64
    af = np.full((1, n_theta, 3), 0.6)
    beta2 = np.full((1, n_theta, 3), 0.01)
    item_set = np.zeros(n_curves, np.int32)
    exclude = np.full(n_shadow, -1, np.int32)
    rows = []
    for label in ("round", "round+ribbons", "flat"):
        shape = label.split("+")[0]
        before = memory.mb
        scene = embree.EmbreeScene(shadow_ribbons=label.endswith("ribbons"))
        start = time.perf_counter()
        scene.add_curves(points, radii, first, "bspline", shape, items)
        scene.commit()
        build = time.perf_counter() - start
        megabytes = memory.mb - before
        # compile / warm up
        trace.trace_primary(scene, origins[:1000], directions[:1000])
        trace.trace_throughput(scene, origins[:1000], directions[:1000])
        trace.shadow_paths(
            scene, s_origins[:100], s_directions[:100], np.inf, exclude[:100], item_set, af, beta2
        )
        for n_threads in threads:
            numba.set_num_threads(n_threads)
            seconds, hits = timed(trace.trace_primary, scene, origins, directions, repeat=repeat)
            trace_only = min(trace.trace_throughput(scene, origins, directions)[1] for _ in range(repeat))
            shadow_seconds, paths = timed(
                trace.shadow_paths,
                scene,
                s_origins,
                s_directions,
                np.inf,
                exclude,
                item_set,
                af,
                beta2,
                repeat=repeat,
            )
            rows.append(
                (
                    n_curves,
                    label,
                    n_threads,
                    build,
                    megabytes,
                    n_rays / seconds / 1e6,
                    n_rays / trace_only / 1e6,
                    float(np.mean(hits.kind != 0)),
                    n_shadow / shadow_seconds / 1e3,
                    float(paths.n_cross.mean()),
                    float(np.mean(paths.log_tf[:, 0] < -20.0)),
                )
            )
        scene.close()
    return rows


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--curves", type=int, nargs="+", default=[10_000, 50_000])
    parser.add_argument("--rays", type=int, default=1 << 20)
    parser.add_argument("--shadow-rays", type=int, default=100_000)
    parser.add_argument("--threads", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--repeat", type=int, default=3, help="best of this many runs")
    args = parser.parse_args()
    threads = [t for t in args.threads if t <= numba.config.NUMBA_NUM_THREADS]
    memory = EmbreeMemory()
    print(
        f"Embree {embree.version()}, numba {numba.__version__} "
        f"({numba.config.NUMBA_NUM_THREADS} threads available), "
        f"{SEGMENTS} B-spline segments per curve, load average before: "
        f"{os.getloadavg()[0]:.2f}\n"
    )
    print(
        "| curves | shape | threads | BVH build s | BVH MB | primary Mrays/s | "
        "trace-only Mrays/s | hit fraction | shadow krays/s | mean crossings | "
        "cut off |"
    )
    print("|---|---|---|---|---|---|---|---|---|---|---|")
    for n_curves in args.curves:
        for row in bench(n_curves, args.rays, args.shadow_rays, threads, args.repeat, memory):
            (curves, shape, n_threads, build, megabytes, primary, only, hit, shadow, crossings, cut) = row
            print(
                f"| {curves} | {shape} | {n_threads} | {build:.2f} | {megabytes:.0f} | "
                f"{primary:.2f} | {only:.2f} | {hit:.2f} | {shadow:.1f} | {crossings:.1f} | "
                f"{cut:.2f} |",
                flush=True,
            )
    print(f"\nload average after: {os.getloadavg()[0]:.2f}")


if __name__ == "__main__":
    main()
