"""Shadow methods: time per light and error against the exact per-sample shadow paths.

    .venv/bin/python bench/bench_shadows.py                       # the table of docs/shadows.md
    .venv/bin/python bench/bench_shadows.py --scenes straight.usda --lights front \\
        --methods exact ribbons vertex voxel --resolution 160 120 --spp 2

Scenes: ``NAME.usda`` is a bundled example (examples/), ``KIND:N`` a groom of N strands from
``usdhair.groom.build_groom_stage`` (2k, 10k, 50k by default). Their own lights are
deactivated; one light at a time is switched on: ``front`` (from the camera side), ``side``,
``back`` (distant, 1 degree, as the bundled key light) and ``soft`` (a sphere light
subtending 30 degrees, in front and to the left), so each timing is for one light.

Methods: ``exact``, ``ribbons``, ``vertex``, ``voxel`` (usdhair.embree.shadows), optionally with
``:cutoff=C`` (log Tf at which a path stops; default -20 for exact, -10 for the others),
``:voxels=N`` (voxel count), ``:start=S`` (voxels skipped at the start of a march),
``:tf=mean`` (voxel transmittance model), comma-separated.

For every scene x light x method the script renders the same samples (same seed, same
light samples: only the shadow estimate differs) and reports

- render ms: the shadow phase of the first render for that light (all --spp passes,
  cache building included), i.e. the time one light costs a render from scratch;
- build: of that, seconds spent building the method's caches (vertex knots, voxel field);
- ms/pass: the shadow phase per sample pass of a second render that keeps the caches
  (best of --repeat): what every further sample costs;
- Tf, σ², direct: per-sample RMSE against the exact walk on the same shadow rays (hair
  samples that no mesh blocks; Tf and σ̄f² averaged over channels; σ̄f² relative to the
  exact mean), from one extra pass that runs both;
- vT, vD, beauty: the volumeTransmission, volumeDiffuse and beauty AOVs against the exact
  render, over hair pixels: RMSE relative to the exact mean, and the relative mean absolute
  error Σ|a − b| / Σ|b| (a per-pixel ratio is dominated by nearly black pixels).

Prints a markdown table (and writes it with --output).
"""

from __future__ import annotations

import argparse
import math
import os
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from usdhair import groom  # noqa: E402
from usdhair.embree import shadows, trace
from usdhair.rendering.camera import CameraModel  # noqa: E402
from usdhair.rendering.options import RenderOptions  # noqa: E402
from usdhair.rendering.session import RenderSession  # noqa: E402

from pxr import Gf, Usd, UsdGeom, UsdLux  # noqa: E402

LIGHTS = {
    "front": (0.0, 0.25, 1.0),
    "side": (1.0, 0.25, 0.0),
    "back": (0.0, 0.25, -1.0),
    "soft": (-0.7, 0.35, 0.7),
}
SOFT_HALF_ANGLE = math.radians(15.0)
SOFT_DISTANCE = 200.0
DEFAULT_SCENES = [
    "straight.usda",
    "curly.usda",
    "furball.usda",
    "straight:2000",
    "straight:10000",
    "straight:50000",
]
DEFAULT_METHODS = ["exact", "exact:cutoff=-10", "ribbons:cutoff=-20", "ribbons", "vertex", "voxel"]


def open_scene(spec: str) -> Usd.Stage:
    if spec.endswith(".usda"):
        return Usd.Stage.Open(str(ROOT / "examples" / spec))
    kind, strands = spec.split(":")
    return groom.build_groom_stage(kind, int(strands))


def add_bench_lights(stage: Usd.Stage) -> dict:
    """Deactivate the stage's lights; add one prim per bench light (all inactive)."""
    for prim in stage.Traverse():
        if (
            prim.HasAPI(UsdLux.LightAPI)
            or prim.IsA(UsdLux.BoundableLightBase)
            or prim.IsA(UsdLux.NonboundableLightBase)
        ):
            prim.SetActive(False)
    UsdGeom.Xform.Define(stage, "/BenchLights")
    prims = {}
    for name, toward in LIGHTS.items():
        toward = np.asarray(toward, float) / np.linalg.norm(toward)
        if name == "soft":
            light = UsdLux.SphereLight.Define(stage, f"/BenchLights/{name}")
            light.CreateRadiusAttr(SOFT_DISTANCE * math.sin(SOFT_HALF_ANGLE))
            light.CreateNormalizeAttr(True)
            # Irradiance ~ intensity / 4 d^2 at the groom: about the distant lights' 3.
            light.CreateIntensityAttr(12.0 * SOFT_DISTANCE**2)
            xf = light.AddTranslateOp()
            xf.Set(Gf.Vec3d(*(toward * SOFT_DISTANCE)))
        else:
            light = UsdLux.DistantLight.Define(stage, f"/BenchLights/{name}")
            light.CreateAngleAttr(1.0)
            light.CreateIntensityAttr(3.0)
            light.CreateNormalizeAttr(True)
            z = Gf.Vec3d(*toward)
            x = Gf.Vec3d(0, 1, 0) ^ z if abs(toward[1]) < 0.99 else Gf.Vec3d(1, 0, 0)
            x = x.GetNormalized()
            y = z ^ x
            m = Gf.Matrix4d(x[0], x[1], x[2], 0, y[0], y[1], y[2], 0, z[0], z[1], z[2], 0, 0, 0, 0, 1)
            light.AddTransformOp().Set(m)
        light.GetPrim().SetActive(False)
        prims[name] = light.GetPrim()
    return prims


def parse_method(spec: str):
    name, _, rest = spec.partition(":")
    options = {}
    for item in filter(None, rest.split(",")):
        key, value = item.split("=")
        if key == "cutoff":
            options["log_tf_cutoff"] = float(value)
        elif key == "voxels":
            options["target_voxels"] = int(value)
        elif key == "start":
            options["start_offset"] = float(value)
        elif key == "tf":
            options["transmittance"] = value
        else:
            raise ValueError(f"unknown method option {key!r} in {spec!r}")
    return name, options


class _Recorder:
    """Runs a method and the exact walk on the same queries and keeps both."""

    def __init__(self, method, exact):
        self.method, self.exact = method, exact
        self.rows = []

    def trace(self, light_index, query):
        mine = self.method.trace(light_index, query)
        ref = self.exact.trace(light_index, query)
        keep = (query.segment >= 0) & (query.tfar > 0) & ~ref.blocked
        self.rows.append(
            (
                np.exp(mine.log_tf[keep]),
                np.exp(ref.log_tf[keep]),
                mine.sigma2[keep],
                ref.sigma2[keep],
                mine.direct[keep],
                ref.direct[keep],
            )
        )
        return mine

    def errors(self):
        cols = [np.concatenate(c) for c in zip(*self.rows)]
        tf, tf_ref, s2, s2_ref, d, d_ref = cols
        rmse = lambda a, b: float(np.sqrt(np.mean((a - b) ** 2))) if a.size else 0.0
        return {
            "tf": rmse(tf, tf_ref),
            "sigma2": rmse(s2, s2_ref) / max(float(s2_ref.mean()), 1e-30),
            "direct": rmse(d, d_ref),
            "samples": int(len(tf)),
        }


def hair_mask(session, width, height):
    prepared = session.prepared
    camera = CameraModel.from_scene_camera(
        session.scene.camera, width, height, session.scene.settings.pixel_aspect_ratio
    )
    rays = camera.generate(0, 1, 0)
    hits = trace.trace_primary(prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
    return (hits.kind == trace.KIND_HAIR).reshape(height, width)


def aov_errors(image, reference, mask):
    a, b = image[mask], reference[mask]
    mean = max(float(np.abs(b).mean()), 1e-30)
    return (
        float(np.sqrt(np.mean((a - b) ** 2))) / mean,
        float(np.abs(a - b).sum()) / max(float(np.abs(b).sum()), 1e-30),
    )


def bench_scene(spec, light_names, method_specs, resolution, spp, seed, repeat=1):
    stage = open_scene(spec)
    bench_lights = add_bench_lights(stage)
    options = RenderOptions(
        spp=spp,
        seed=seed,
        resolution=tuple(resolution),
        validate=False,
        shadows="exact",
        aovs=["beauty", "volumeTransmission", "volumeDiffuse"],
    )
    rows = []
    with RenderSession(stage, options, reshade_bytes=0) as session:  # timed: every pass traced
        for light_name in light_names:
            for name, prim in bench_lights.items():
                prim.SetActive(name == light_name)
            session.sync()
            prepared = session.prepared
            tables = shadows.ShadowTables(prepared.curve_shadow_set, prepared.af_table, prepared.beta2_table)
            mask = hair_mask(session, *resolution)
            reference = None
            for spec_m in method_specs:
                name, method_options = parse_method(spec_m)

                def make(name=name, method_options=method_options):
                    return session.set_shadow_method(name, **method_options)

                # First render: caches built on the way (numba compiled by warm_up()).
                make()
                images = session.render()
                cold = images.stats["phases"].get("shadow", 0.0)
                build = sum(prepared.shadows.build_seconds.values())
                # Then with the caches kept: the cost per pass once they exist.
                warm = min(session.render().stats["phases"].get("shadow", 0.0) for _ in range(repeat))
                if reference is None:
                    if spec_m != "exact":
                        raise SystemExit("the first method must be 'exact' (the reference)")
                    reference = images
                # Per-sample errors: one pass that runs both on the same queries.
                recorder = _Recorder(
                    make(),
                    shadows.make_shadows("exact", prepared.embree, prepared.scene, prepared.lights, tables),
                )
                prepared.shadows = recorder
                session.options.spp = 1
                session.render()
                session.options.spp = spp
                errors = recorder.errors()
                row = {
                    "scene": spec,
                    "light": light_name,
                    "method": spec_m,
                    "curves": session.scene.n_curves,
                    "spp": spp,
                    "ms": 1e3 * cold,
                    "pass_ms": 1e3 * warm / spp,
                    "build": build,
                    **errors,
                    "shadow_rays": images.stats["shadow_rays"],
                }
                for aov in ("volumeTransmission", "volumeDiffuse", "beauty"):
                    row[aov] = aov_errors(images[aov], reference[aov], mask)
                rows.append(row)
                print(format_row(row), flush=True)
    return rows


HEADER = (
    "| scene | curves | light | method | render ms | build s | ms/pass | Tf RMSE "
    "| σ² rel RMSE | direct RMSE | vT rRMSE / rMAE | vD rRMSE / rMAE "
    "| beauty rRMSE / rMAE |\n"
    "|---|---|---|---|---|---|---|---|---|---|---|---|---|"
)


def format_row(row):
    pair = lambda v: f"{v[0]:.3f} / {v[1]:.3f}"
    return (
        f"| {row['scene']} | {row['curves']} | {row['light']} | {row['method']} | "
        f"{row['ms']:.0f} | {row['build']:.2f} | {row['pass_ms']:.1f} | {row['tf']:.4f} | "
        f"{row['sigma2']:.3f} | "
        f"{row['direct']:.3f} | {pair(row['volumeTransmission'])} | "
        f"{pair(row['volumeDiffuse'])} | {pair(row['beauty'])} |"
    )


def warm_up():
    """Compile every kernel once on a tiny groom so no timing includes numba's compile."""
    stage = groom.build_groom_stage("straight", 50)
    add_bench_lights(stage)["soft"].SetActive(True)
    for method in shadows.METHODS:
        with RenderSession(
            stage, RenderOptions(spp=1, resolution=(16, 12), validate=False, shadows=method)
        ) as session:
            session.render()


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenes", nargs="+", default=DEFAULT_SCENES)
    parser.add_argument("--lights", nargs="+", default=list(LIGHTS), choices=list(LIGHTS))
    parser.add_argument("--methods", nargs="+", default=DEFAULT_METHODS)
    parser.add_argument("--resolution", nargs=2, type=int, default=[320, 240])
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--repeat", type=int, default=1, help="best of N warm renders")
    parser.add_argument("--output", type=pathlib.Path)
    args = parser.parse_args()
    if args.methods[0] != "exact":
        args.methods = ["exact"] + [m for m in args.methods if m != "exact"]
    warm_up()
    print(
        f"# {args.resolution[0]}x{args.resolution[1]}, {args.spp} spp, seed {args.seed}, "
        f"load average {os.getloadavg()[0]:.2f}, {os.cpu_count()} cores",
        flush=True,
    )
    print(HEADER, flush=True)
    lines = [HEADER]
    for spec in args.scenes:
        start = time.perf_counter()
        for row in bench_scene(
            spec, args.lights, args.methods, args.resolution, args.spp, args.seed, args.repeat
        ):
            lines.append(format_row(row))
        print(f"<!-- {spec}: {time.perf_counter() - start:.0f} s -->", flush=True)
    if args.output:
        args.output.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
