"""Benchmark: stage extraction of a large groom.

Writes a stage of ``--curves`` curves split over ``--prims`` BasisCurves prims (cubic
bspline, pinned, 8-16 control points each, vertex widths, a few per-strand primvar
overrides, HairShadingAPI applied) into a temporary directory, then times
``open_stage``, ``extract_scene`` (with its phases) and ``extract_params`` (the look-dev
re-read of parameters alone).

    .venv/bin/python bench/bench_extract.py              # 200,000 curves over 100 prims
    .venv/bin/python bench/bench_extract.py --prims 1    # one big prim
"""

from __future__ import annotations

import argparse
import pathlib
import tempfile
import time

import numpy as np

import usdhair  # noqa: F401  (registers the schema first)
from usdhair.usd import params as P
from usdhair.usd import scene as S

from pxr import Sdf, Usd, UsdGeom, Vt


def write_groom(path: pathlib.Path, n_curves: int, n_prims: int, seed: int = 1) -> int:
    """Author the groom; returns the number of control points."""
    rng = np.random.default_rng(seed)
    stage = Usd.Stage.CreateNew(str(path))
    UsdGeom.Xform.Define(stage, "/Groom")
    per_prim = np.full(n_prims, n_curves // n_prims)
    per_prim[: n_curves % n_prims] += 1
    total_points = 0
    for index, n in enumerate(per_prim):
        counts = rng.integers(8, 17, size=n)
        n_points = int(counts.sum())
        roots = rng.uniform(-1, 1, size=(n, 3)) * [1, 0, 1]
        t = np.concatenate([np.linspace(0, 1, c) for c in counts])
        root = np.repeat(roots, counts, axis=0)
        points = root + np.stack([0.1 * np.sin(6 * t), t, 0.1 * np.cos(6 * t)], axis=1)
        curves = UsdGeom.BasisCurves.Define(stage, f"/Groom/hair{index:03d}")
        curves.CreateTypeAttr("cubic")
        curves.CreateBasisAttr("bspline")
        curves.CreateWrapAttr("pinned")
        curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(counts.astype(np.int32)))
        curves.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points.astype(np.float32)))
        curves.CreateWidthsAttr(Vt.FloatArray.FromNumpy((0.004 * (1 - 0.8 * t)).astype(np.float32)))
        curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
        prim = curves.GetPrim()
        prim.ApplyAPI("HairShadingAPI")
        prim.CreateAttribute("hair:specular:roughness", Sdf.ValueTypeNames.Float).Set(6.0)
        primvars = UsdGeom.PrimvarsAPI(prim)
        color = primvars.CreatePrimvar(
            "hair:subspecular:color", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform
        )
        color.Set(Vt.Vec3fArray.FromNumpy(rng.uniform(0.2, 0.8, size=(n, 3)).astype(np.float32)))
        variation = primvars.CreatePrimvar(
            "hair:glints:angle", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform
        )
        variation.Set(Vt.FloatArray.FromNumpy(rng.uniform(25, 45, size=n).astype(np.float32)))
        primvars.CreatePrimvar("hair:specular:scale", Sdf.ValueTypeNames.Float, UsdGeom.Tokens.constant).Set(
            0.7
        )
        total_points += n_points
    stage.GetRootLayer().Save()
    return total_points


def timed(function, *args, **kwargs):
    start = time.perf_counter()
    result = function(*args, **kwargs)
    return result, time.perf_counter() - start


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--curves", type=int, default=200_000)
    parser.add_argument("--prims", type=int, default=100)
    parser.add_argument("--format", choices=["usdc", "usda"], default="usdc")
    parser.add_argument("--repeat", type=int, default=3, help="extractions timed (best is reported)")
    args = parser.parse_args()

    with tempfile.TemporaryDirectory() as directory:
        path = pathlib.Path(directory) / f"groom.{args.format}"
        n_points, seconds = timed(write_groom, path, args.curves, args.prims)
        print(
            f"wrote {args.curves:,} curves, {n_points:,} control points, {args.prims} prims "
            f"({path.stat().st_size / 1e6:.1f} MB {args.format}) in {seconds:.2f} s"
        )

        stage, t_open = timed(S.open_stage, path)
        best = {}
        for _ in range(args.repeat):
            phases = {}
            # The phases, in extract_scene's order (same private helpers it calls).
            found, phases["traverse"] = timed(S._traverse, stage, Usd.TimeCode.Default(), None, ())
            xforms = UsdGeom.XformCache(Usd.TimeCode.Default())
            file = S._stage_file(stage)
            start, offset, pairs = time.perf_counter(), 0, []
            for prim in found.curves:
                batch = S._read_curves(prim, Usd.TimeCode.Default(), xforms, offset, file)
                pairs.append((prim, batch.curve_count))
                offset += batch.curve_count
            phases["curves"] = time.perf_counter() - start
            _, phases["params"] = timed(P.read_params_bulk, pairs, Usd.TimeCode.Default())
            scene, phases["extract_scene total"] = timed(S.extract_scene, stage)
            _, phases["extract_params (re-read)"] = timed(S.extract_params, stage, scene)
            for key, value in phases.items():
                best[key] = min(best.get(key, float("inf")), value)

        n_segments = sum(b.segment_index.shape[0] for b in scene.curves)
        n_expanded = sum(b.points.shape[0] for b in scene.curves)
        print(f"open_stage: {t_open:.3f} s")
        print(f"scene: {scene.n_curves:,} curves, {n_segments:,} segments, {n_expanded:,} expanded points")
        for key, value in best.items():
            print(f"{key:>26}: {value:.3f} s (best of {args.repeat})")


if __name__ == "__main__":
    main()
