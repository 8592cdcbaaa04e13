"""Look-dev previews against the image they stand for: after a linked edit under
``--ms photons``, the error of the dual-scattering preview and of the preview from the
last look's knot reads (the new look's direct lobes, the old look's multiple scattering)
against the edited look's photon-map image, same seed and samples.

    .venv/bin/python bench/bench_preview.py [examples/straight.usda] [--resolution 192] [--spp 8]

Per edit: the multiple scattering's energy ratio (edited / before), then per-pixel mean
relative error of the beauty over the hair's pixels and 8x8-block relative RMSE, for
each preview. Written up in docs/rendering.md ("The multiple-scattering preview").
"""

from __future__ import annotations

import argparse
import os

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
EDITS = (  # (attribute, new value or a factor of the bundled value)
    ("hair:specular:roughness", ("factor", 2.0)),
    ("hair:transmission:scale", ("factor", 0.5)),
    ("hair:subspecular:color", ("value", (0.9, 0.5, 0.3))),
    ("hair:glints:scale", ("factor", 0.5)),
    ("hair:transmission:color", ("value", (0.9, 0.6, 0.3))),
    ("hair:subspecular:roughness", ("factor", 0.5)),
)
MULTIPLE = ("volumeDiffuse", "volumeTransmission")


def _render(stage, ms, resolution, spp):
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=spp, ms=ms, resolution=(resolution, resolution), seed=3)
    with RenderSession(stage, options, reshade_bytes=0) as session:
        result = session.render()
        return {name: np.asarray(result[name], np.float64)[..., :3] for name in result if name != "depth"}


def _errors(preview, exact, mask, block=8):
    a, b = preview.sum(-1), exact.sum(-1)
    pixel = np.abs(a - b)[mask].mean() / b[mask].mean()
    h = (min(a.shape) // block) * block
    blocks = [x[:h, :h].reshape(h // block, block, h // block, block).mean((1, 3)) for x in (a, b)]
    inside = mask[:h, :h].reshape(h // block, block, h // block, block).mean((1, 3)) > 0.5
    rmse = np.sqrt(((blocks[0] - blocks[1])[inside] ** 2).mean()) / blocks[1][inside].mean()
    return pixel, rmse


def main(argv=None) -> int:
    from usdhair.usd.scene import open_stage

    from pxr import Gf, UsdGeom

    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("stage", nargs="?", default=os.path.join(ROOT, "examples", "straight.usda"))
    parser.add_argument("--resolution", type=int, default=192)
    parser.add_argument("--spp", type=int, default=8)
    args = parser.parse_args(argv)
    stage = open_stage(args.stage)
    prim = next(p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves))
    before = _render(stage, "photons", args.resolution, args.spp)
    mask = sum(before[name] for name in MULTIPLE).sum(-1) > 0  # the hair's pixels
    print(
        "| edit | multiple scattering edited / before | dual preview: pixel / block | previous look: pixel / block |"
    )
    print("|---|---|---|---|")
    for name, (how, value) in EDITS:
        attr = prim.GetAttribute(name)
        old = attr.Get()
        new = old * value if how == "factor" else Gf.Vec3f(*value)
        attr.Set(new)
        exact = _render(stage, "photons", args.resolution, args.spp)
        dual = _render(stage, "dual", args.resolution, args.spp)
        stale = exact["beauty"] - sum(exact[m] for m in MULTIPLE) + sum(before[m] for m in MULTIPLE)
        ratio = sum(exact[m] for m in MULTIPLE)[mask].sum() / sum(before[m] for m in MULTIPLE)[mask].sum()
        d, s = _errors(dual["beauty"], exact["beauty"], mask), _errors(stale, exact["beauty"], mask)
        print(
            f"| {name} {old} → {new} | {ratio:.3f} | {d[0]:.3f} / {d[1]:.3f} | {s[0]:.3f} / {s[1]:.3f} |",
            flush=True,
        )
        attr.Set(old)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
