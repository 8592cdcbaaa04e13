"""The physical model's multiple scattering on a groom, against Mitsuba 3 (docs/physical.md).

The same fibres (one B-spline groom, no head mesh) with the physical model's brown melanin
look, under nine distant lights, rendered three ways:

- usdhair's default integrator (``RenderOptions()`` defaults: ``--ms photons``, ribbons
  shadows), i.e. ``usdhair render STAGE`` with no options;
- usdhair's path tracer (``--integrator path``, 64 scattering events, as bench_error's
  reference);
- Mitsuba 3 (``scalar_rgb``): its ``bsplinecurve`` shape (the same control points, radius =
  width / 2 per control point), its ``hair`` BSDF with the parameter mapping of
  tests/test_physical_mitsuba.py, a ``directional`` emitter of the same irradiance, a
  ``perspective`` sensor with usdhair's field of view and a box pixel filter, and its ``path``
  integrator (max_depth 65: the same 64 scattering events).

Usage (from the repository root; Mitsuba is in the ``test`` extra; ≈ 18 min on 2 shared cores):

    .venv/bin/python bench/bench_physical_mitsuba.py --save /tmp/physical_mitsuba.npz
    .venv/bin/python bench/bench_physical_mitsuba.py --load /tmp/physical_mitsuba.npz   # the tables again
    .venv/bin/python bench/bench_physical_mitsuba.py --lights side-below --ms-photons 300000

Printed per light (a markdown table): Mitsuba's multiple-scattering share of the beauty; the
total hair radiance (the beauty summed over the image: the background is black and there is
no mesh, so every lit pixel is hair) of each usdhair integrator over Mitsuba's; the same for
the multiple scattering alone (beauty minus the four direct components for usdhair, Mitsuba's
path minus its ``max_depth`` 2 render), also as the median over the default's seeds (its
photon map is per seed, and a rare outlier photon can dominate a seed's total); the single
scattering (the four direct components against Mitsuba ``max_depth`` 2: the check that the
camera, the light and the fibres match); and the 8×8-block relative RMSE of the seed-mean
beauty against Mitsuba's, with in parentheses the part the renders' own noise explains.
Each value is a mean over seeds, ± one standard deviation: for the path tracers from the
per-pixel variance over the seeds (pixels are independent), for the default integrator from
the spread of its seeds' totals.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import tempfile
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import error_lib as E  # noqa: E402

import usdhair  # noqa: E402, F401  (registers the schema before pxr opens a stage)
from usdhair import groom  # noqa: E402
from usdhair.integrators import path as pathtrace  # noqa: E402
from usdhair.rendering.options import RenderOptions  # noqa: E402
from usdhair.rendering.session import RenderSession  # noqa: E402

from pxr import Gf, UsdGeom, Vt  # noqa: E402

# The look: docs/physical.md's brown set (tests/test_physical_mitsuba.py "brown_melanin").
IOR, BETA_M, BETA_N, ALPHA_DEG = 1.55, 0.3, 0.3, 2.0
EUMELANIN, PHEOMELANIN = 1.3, 0.2
LOOK = {
    "hair:model": ("Token", "physical"),
    "hair:physical:ior": ("Float", IOR),
    "hair:physical:colorMode": ("Token", "melanin"),
    "hair:physical:melanin": ("Float", EUMELANIN),
    "hair:physical:redMelanin": ("Float", PHEOMELANIN),
    "hair:physical:roughness": ("Float", BETA_M),
    "hair:physical:spread": ("Float", BETA_N),
    "hair:physical:angularOffset": ("Float", ALPHA_DEG),
}

# Nine key directions (from the groom toward the light; camera on +Z, +X screen right, +Y up):
# front / side / back, each from 45° above, level and 45° below.
AZIMUTHS = {"front": (0.0, 0.0, 1.0), "side": (1.0, 0.0, 0.0), "back": (0.0, 0.0, -1.0)}
ELEVATIONS = {"above": 45.0, "level": 0.0, "below": -45.0}
LIGHTS = {
    f"{a}-{e}": tuple(
        math.cos(math.radians(el)) * np.array(az) + math.sin(math.radians(el)) * np.array([0.0, 1.0, 0.0])
    )
    for a, az in AZIMUTHS.items()
    for e, el in ELEVATIONS.items()
}
IRRADIANCE = 3.0  # white, at normal incidence (the bundled key's illuminance)
TURN = 180.0  # degrees about Y: the back of the (absent) head to the camera, as the look-dev scene
PATH_BOUNCES = 64
BLOCK = 8
DIRECT_AOVS = ("specular", "transmission", "subspecular", "residual")


# --------------------------------------------------------------------------- the fibres


def make_strands(strands: int, seed: int = 0):
    """(N, V, 3) float32 control points (turned by TURN about Y) and (N, V) widths."""
    hair = groom.generate_strands("straight", strands, seed=seed)
    c, s = math.cos(math.radians(TURN)), math.sin(math.radians(TURN))
    rot = np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])  # about +Y, column vectors
    points = (hair.points.astype(np.float64) @ rot.T).astype(np.float32)
    return points, hair.widths.astype(np.float32)


def usd_stage(points, widths, light_dir, light_angle=0.0):
    """An in-memory stage: the groom (physical look), a camera on +Z framing it, one distant
    light (angle 0: a delta light whose irradiance is its intensity, as Mitsuba's)."""
    stage = groom._new_stage()
    subject = UsdGeom.Xform.Define(stage, "/World/Subject")
    curves = UsdGeom.BasisCurves.Define(stage, "/World/Subject/Hair")
    n, v = points.shape[:2]
    vt_points = Vt.Vec3fArray.FromNumpy(np.ascontiguousarray(points.reshape(-1, 3)))
    vt_widths = Vt.FloatArray.FromNumpy(np.ascontiguousarray(widths.reshape(-1)))
    curves.CreateTypeAttr(UsdGeom.Tokens.cubic)
    curves.CreateBasisAttr(UsdGeom.Tokens.bspline)
    curves.CreateWrapAttr(UsdGeom.Tokens.nonperiodic)
    curves.CreateCurveVertexCountsAttr(Vt.IntArray.FromNumpy(np.full(n, v, dtype=np.int32)))
    curves.CreatePointsAttr(vt_points)
    curves.CreateWidthsAttr(vt_widths)
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    curves.CreateExtentAttr(UsdGeom.Curves.ComputeExtent(vt_points, vt_widths))
    groom.apply_look(curves.GetPrim(), LOOK)
    groom.define_camera(stage, "/World/Camera", subject.GetPrim())
    light = groom.define_distant_light(stage, "/World/Key", light_dir, IRRADIANCE, angle=light_angle)
    light.CreateColorAttr(Gf.Vec3f(1.0, 1.0, 1.0))
    return stage


def camera_of(stage):
    """(eye (3,), forward (3,), up (3,), horizontal field of view in degrees, near, far)."""
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    m = np.asarray(cam.GetPrim().GetAttribute("xformOp:transform").Get(), dtype=np.float64)
    eye = m[3, :3]
    forward = -m[2, :3] / np.linalg.norm(m[2, :3])
    up = m[1, :3] / np.linalg.norm(m[1, :3])
    fov = 2.0 * math.degrees(
        math.atan(0.5 * cam.GetHorizontalApertureAttr().Get() / cam.GetFocalLengthAttr().Get())
    )
    near, far = cam.GetClippingRangeAttr().Get()
    return eye, forward, up, fov, float(near), float(far)


# --------------------------------------------------------------------------- Mitsuba


def write_curves(points, widths, path):
    """Mitsuba's curve file: one control point per line (x y z radius), a blank line between
    curves. 9 significant digits: the float32 values round-trip exactly."""
    with open(path, "w") as f:
        for p, w in zip(points, widths):
            for q, r in zip(p, 0.5 * w.astype(np.float64)):
                f.write(f"{q[0]:.9g} {q[1]:.9g} {q[2]:.9g} {r:.9g}\n")
            f.write("\n")


def mitsuba_scene(mi, curve_file, camera, light_dir, resolution, max_depth):
    eye, forward, up, fov, near, far = camera
    direction = -np.asarray(light_dir, dtype=np.float64)
    direction /= np.linalg.norm(direction)
    return mi.load_dict(
        {
            "type": "scene",
            "integrator": {"type": "path", "max_depth": int(max_depth), "hide_emitters": True},
            "sensor": {
                "type": "perspective",
                "fov": float(fov),
                "fov_axis": "x",
                "near_clip": near,
                "far_clip": far,
                "to_world": mi.ScalarTransform4f().look_at(
                    origin=[float(x) for x in eye],
                    target=[float(x) for x in eye + forward],
                    up=[float(x) for x in up],
                ),
                "film": {
                    "type": "hdrfilm",
                    "width": resolution,
                    "height": resolution,
                    "pixel_format": "rgb",
                    "rfilter": {"type": "box"},
                },
                "sampler": {"type": "independent", "sample_count": 1},
            },
            "hair": {
                "type": "bsplinecurve",
                "filename": str(curve_file),
                "bsdf": {
                    "type": "hair",
                    "int_ior": IOR,
                    "ext_ior": 1.0,
                    "longitudinal_roughness": BETA_M,
                    "azimuthal_roughness": BETA_N,
                    "scale_tilt": ALPHA_DEG,
                    "eumelanin": EUMELANIN,
                    "pheomelanin": PHEOMELANIN,
                },
            },
            "key": {
                "type": "directional",
                "direction": [float(x) for x in direction],
                "irradiance": {"type": "rgb", "value": [IRRADIANCE] * 3},
            },
        }
    )


def mitsuba_render(mi, scene, spp, seed):
    started = time.perf_counter()
    image = np.array(mi.render(scene, spp=int(spp), seed=int(seed)), dtype=np.float64)[..., :3]
    return image, time.perf_counter() - started


# --------------------------------------------------------------------------- usdhair


class Ours:
    """One session per light: the default integrator and the path tracer, each per seed."""

    def __init__(self, stage, resolution, ms_photons=0):
        self.resolution = resolution
        options = RenderOptions(
            spp=1, resolution=(resolution, resolution), camera="/World/Camera", ms_photons=ms_photons
        )
        self.session = RenderSession(stage, options)
        self.session.sync()
        self.mask = E.hair_mask(self.session, resolution, resolution).reshape(resolution, resolution)

    def default(self, spp, seed):
        o = self.session.options
        o.spp, o.seed = spp, seed
        started = time.perf_counter()
        result = self.session.render()
        return result, time.perf_counter() - started

    def path(self, spp, seed):
        self.session.options.seed = seed
        started = time.perf_counter()
        result = self.session.render(
            pathtrace.PathIntegrator(pathtrace.PathOptions(max_bounces=PATH_BOUNCES, rr_start=3)), spp=spp
        )
        return result, time.perf_counter() - started

    def close(self):
        self.session.close()


def beauty(result):
    return result["beauty"][..., :3].astype(np.float64)


def direct(result):
    return sum(result[name][..., :3].astype(np.float64) for name in DIRECT_AOVS if name in result)


# --------------------------------------------------------------------------- statistics


def total_and_noise(images, independent_pixels=False):
    """Mean total over the seeds and the standard deviation of that mean.

    For a path tracer (every pixel its own independent paths) from the per-pixel variance over
    the seeds, summed over the pixels (many degrees of freedom even with two seeds); for the
    default integrator, whose photon map is shared by every pixel of a frame, from the totals'
    spread over the seeds (sample standard deviation / √seeds)."""
    images = np.asarray(images, dtype=np.float64)
    totals = images.sum(axis=tuple(range(1, images.ndim)))
    if independent_pixels:
        per_pixel = images.sum(axis=-1).reshape(len(images), -1)
        sd = math.sqrt(float(per_pixel.var(axis=0, ddof=1).sum()) / len(images))
    else:
        sd = float(np.std(totals, ddof=1) / math.sqrt(len(totals)))
    return float(totals.mean()), sd


def ratio(a, b):
    """(a / b, its standard deviation) for (mean, sd) pairs a and b."""
    r = a[0] / b[0]
    return r, abs(r) * math.hypot(a[1] / a[0], b[1] / b[0])


def difference(a, b):
    return a[0] - b[0], math.hypot(a[1], b[1])


def block_rrmse(ours, theirs, mask):
    """8×8-block rRMSE of the seed-mean image against Mitsuba's seed mean, and the part of it
    the two means' own noise explains (per-block variance over the seeds / seeds)."""
    blocks = E.Pixels(mask, block=BLOCK)
    a = np.array([blocks.values({"beauty": img}, "beauty") for img in ours])
    b = np.array([blocks.values({"beauty": img}, "beauty") for img in theirs])
    mean = float(b.mean())
    err = math.sqrt(float(np.mean((a.mean(0) - b.mean(0)) ** 2))) / mean
    noise = float(np.mean(a.var(axis=0, ddof=1))) / len(a) + float(np.mean(b.var(axis=0, ddof=1))) / len(b)
    return err, math.sqrt(noise) / mean


# --------------------------------------------------------------------------- the measurement


def measure_light(mi, curve_file, points, widths, name, args, reused=None):
    """Every render of one light and the ratios of the table's row."""
    res = args.resolution
    stage = usd_stage(points, widths, LIGHTS[name])
    camera = camera_of(stage)
    ours = Ours(stage, res, args.ms_photons)
    out = {"times": {"default": [], "path": [], "mitsuba": [], "mitsuba_d2": []}}
    full = mitsuba_scene(mi, curve_file, camera, LIGHTS[name], res, max_depth=PATH_BOUNCES + 1)
    single = mitsuba_scene(mi, curve_file, camera, LIGHTS[name], res, max_depth=2)
    images = {
        "mitsuba": [],
        "mitsuba_d2": [],
        "default": [],
        "default_direct": [],
        "path": [],
        "path_direct": [],
    }
    if reused is not None:  # Mitsuba's and the path tracer's renders from a saved run
        for key in ("mitsuba", "mitsuba_d2", "path", "path_direct"):
            images[key] = list(reused[f"{name}|{key}"])
    for s in range(0 if reused is not None else args.seeds):
        for key, scene, spp in (
            ("mitsuba", full, args.mitsuba_spp),
            ("mitsuba_d2", single, args.mitsuba_d2_spp),
        ):
            img, t = mitsuba_render(mi, scene, spp, 100 + s)
            images[key].append(img)
            out["times"][key].append(t)
        r, t = ours.path(args.path_spp, s)
        images["path"].append(beauty(r))
        images["path_direct"].append(direct(r))
        out["times"]["path"].append(t)
    for s in range(args.default_seeds):
        r, t = ours.default(args.default_spp, s)
        images["default"].append(beauty(r))
        images["default_direct"].append(direct(r))
        out["times"]["default"].append(t)
    out["images"] = {k: np.array(v, dtype=np.float32) for k, v in images.items()}
    out["mask"] = ours.mask
    ours.close()
    out.update(summarize(out["images"], out["mask"]))
    return out


def summarize(images, mask):
    """The row's ratios from one light's images ({render: (seeds, H, W, 3)})."""
    images = dict(images)
    for key in ("default", "path"):  # the multiple scattering: beauty minus the direct components
        images[f"{key}_ms"] = images[key].astype(np.float64) - images[f"{key}_direct"]
    # The photon map is shared by a frame's pixels: the default's beauty and multiple scattering
    # get their noise from the spread of the seeds' totals, the rest pixel by pixel.
    tot = {
        k: total_and_noise(v, independent_pixels=k not in ("default", "default_ms"))
        for k, v in images.items()
    }
    ms = {
        "mitsuba": difference(tot["mitsuba"], tot["mitsuba_d2"]),  # independent renders
        "default": tot["default_ms"],
        "path": tot["path_ms"],
    }
    per_seed = images["default_ms"].sum(axis=(1, 2, 3)) / ms["mitsuba"][0]
    return dict(
        ms_default_median=float(np.median(per_seed)),
        beauty_default=ratio(tot["default"], tot["mitsuba"]),
        beauty_path=ratio(tot["path"], tot["mitsuba"]),
        direct_default=ratio(tot["default_direct"], tot["mitsuba_d2"]),
        direct_path=ratio(tot["path_direct"], tot["mitsuba_d2"]),
        ms_default=ratio(ms["default"], ms["mitsuba"]),
        ms_path=ratio(ms["path"], ms["mitsuba"]),
        ms_share=ms["mitsuba"][0] / tot["mitsuba"][0],
        blocks_default=block_rrmse(images["default"], images["mitsuba"], mask),
        blocks_path=block_rrmse(images["path"], images["mitsuba"], mask),
    )


def fmt(pair, digits=3):
    return f"{pair[0]:.{digits}f} ± {pair[1]:.{digits}f}"


def row_text(name, r):
    return (
        f"| {name} | {r['ms_share']:.0%} | {fmt(r['beauty_default'])} | {fmt(r['beauty_path'])} | "
        f"{fmt(r['ms_default'], 2)} | {r['ms_default_median']:.2f} | {fmt(r['ms_path'], 2)} | {fmt(r['direct_default'])} | "
        f"{fmt(r['direct_path'])} | {r['blocks_default'][0]:.3f} ({r['blocks_default'][1]:.3f}) | "
        f"{r['blocks_path'][0]:.3f} ({r['blocks_path'][1]:.3f}) |"
    )


HEADER = (
    "| light | MS share (Mitsuba) | beauty: default / Mitsuba | path / Mitsuba | MS: default / Mitsuba | "
    "default, median seed | path / Mitsuba | single: default / Mitsuba d2 | path / Mitsuba d2 | 8×8 rRMSE default (noise) | "
    "path (noise) |\n|---|---|---|---|---|---|---|---|---|---|---|"
)


def run(args):
    import mitsuba as mi

    mi.set_variant("scalar_rgb")
    points, widths = make_strands(args.strands)
    curve_file = pathlib.Path(tempfile.mkdtemp(prefix="bench_physical_mitsuba_")) / "hair.txt"
    write_curves(points, widths, curve_file)
    names = args.lights.split(",") if args.lights else list(LIGHTS)
    reused = np.load(args.reuse) if args.reuse else None
    results = {}
    print(HEADER, flush=True)
    for name in names:
        results[name] = measure_light(mi, curve_file, points, widths, name, args, reused)
        print(row_text(name, results[name]), flush=True)
    if args.save:
        np.savez_compressed(
            args.save,
            **{f"{n}|{k}": v for n, r in results.items() for k, v in r["images"].items()},
            **{f"{n}|mask": r["mask"] for n, r in results.items()},
            **{f"{n}|time|{k}": np.array(v) for n, r in results.items() for k, v in r["times"].items()},
        )
    return results


def load(path):
    """Results of a ``--save``d run, the ratios recomputed from its images."""
    data = np.load(path)
    results = {}
    for key in data.files:
        name, *rest = key.split("|")
        entry = results.setdefault(name, {"images": {}, "times": {}})
        if rest == ["mask"]:
            entry["mask"] = data[key]
        elif rest[0] == "time":
            entry["times"][rest[1]] = data[key].tolist()
        else:
            entry["images"][rest[0]] = data[key]
    for entry in results.values():
        entry.update(summarize(entry["images"], entry["mask"]))
    return {name: results[name] for name in LIGHTS if name in results}


def print_tables(args, results):
    print()
    print(
        f"Groom: straight, {args.strands} strands, no head mesh, {args.resolution}² px. "
        f"usdhair default {args.default_spp} spp × {args.default_seeds} seeds"
        f"{f' (--ms-photons {args.ms_photons})' if args.ms_photons else ''}"
        f"; path ({PATH_BOUNCES} events) "
        f"{args.path_spp} spp × {args.seeds}; Mitsuba path {args.mitsuba_spp} spp × {args.seeds}, "
        f"Mitsuba max_depth 2 {args.mitsuba_d2_spp} spp × {args.seeds}. ± one standard deviation (seeds)."
    )
    print()
    print(HEADER)
    for name, r in results.items():
        print(row_text(name, r))
    print()
    for key in ("default", "path", "mitsuba", "mitsuba_d2"):
        ts = [t for r in results.values() for t in r["times"].get(key, [])]
        if ts:
            print(f"- {key}: median {np.median(ts):.1f} s per render ({len(ts)} renders)")


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--strands", type=int, default=1000)
    parser.add_argument("--resolution", type=int, default=96)
    parser.add_argument("--default-spp", type=int, default=16)
    parser.add_argument("--path-spp", type=int, default=64)
    parser.add_argument("--mitsuba-spp", type=int, default=256)
    parser.add_argument(
        "--mitsuba-d2-spp", type=int, default=64, help="Mitsuba max_depth 2 (single scattering)"
    )
    parser.add_argument("--seeds", type=int, default=2, help="seeds of the path tracer and Mitsuba")
    parser.add_argument(
        "--default-seeds",
        type=int,
        default=8,
        help="seeds of the default integrator (its photon map is per seed)",
    )
    parser.add_argument(
        "--ms-photons",
        type=int,
        default=0,
        help="the default integrator's photons per light (0: its default)",
    )
    parser.add_argument("--lights", default="", help=f"comma-separated, of {', '.join(LIGHTS)}")
    parser.add_argument("--save", default="", help="write every image to this .npz")
    parser.add_argument(
        "--reuse", default="", help="take Mitsuba's and the path tracer's renders from this --save'd run"
    )
    parser.add_argument("--load", default="", help="print the tables of a --save'd run (same other options)")
    args = parser.parse_args(argv)
    print_tables(args, load(args.load) if args.load else run(args))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
