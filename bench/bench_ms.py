"""Multiple-scattering estimators measured against each other (docs/multiple_scattering.md).

Usage (from the repository root):

    .venv/bin/python bench/bench_ms.py --section slab      # slab Monte Carlo, 4 looks x 5 depths
    .venv/bin/python bench/bench_ms.py --section slab --azimuth 90   # lit as the canonical slabs are
    .venv/bin/python bench/bench_ms.py --section build     # one-time cost of the transport tables
    .venv/bin/python bench/bench_ms.py --section grooms    # groom x light x look vs the path reference
    .venv/bin/python bench/bench_ms.py --section once      # photons' one-time work vs a 4-spp path render

Sections:
- slab:   dual scattering (``--ms dual``) and the tabulated transport (``--ms transport``)
          against the slab Monte Carlo of tests/test_dual.py (the same normalized fiber
          function, every order), for the forward-dominated fibers with Transmission scaled so
          that af(0) of the brightest channel is ≈ 0.30, 0.49, 0.74, 0.84, slabs 0.5-12 free
          paths deep: ratio estimator/MC of the multiple scattering leaving the top and the bottom;
- build:  the transport tables' cost per set against photons, and their noise (two seeds);
- grooms: bench_error's groom x light setups (error_lib metrics over hair pixels) with looks of
          three forward fractions: volumeDiffuse + volumeTransmission energy, beauty energy,
          8x8-block rRMSE of the beauty, against a path-traced reference, and the time of each;
- once:   the photon estimator's one-time work per frame (maps + knots) against the time of a
          4-spp path render of the same setup, at several resolutions (no reference needed).
"""

import argparse
import math
import os
import pathlib
import sys
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))
sys.path.insert(0, os.path.join(ROOT, "bench"))

import test_dual as td  # noqa: E402  (parameter sets, slab Monte Carlo, dual-scattering slab model)
from test_ms import TransportScene, transport_slab_energy  # noqa: E402  (the transport side of the slab)

from usdhair.shading import layout as L  # noqa: E402
from usdhair.shading import ms_tables  # noqa: E402

D = math.radians
# Transmission scale of td.forward_row() -> af(0) of its brightest channel (bench_dual --section fidelity)
LOOKS = {"af0.30": 0.25, "af0.49": 1.0, "af0.74": 4.0, "af0.84": 8.0}
SLAB_DEPTHS = (0.5, 1.0, 2.0, 4.0, 12.0)
SLAB_LIGHT = (20, 60)  # inclination, azimuth (degrees) of the light, as bench_dual


def look_row(tt_scale):
    row = td.forward_row()
    row[L.TT_SCALE] = tt_scale
    return row


def section_slab(photons, table_photons, azimuth=SLAB_LIGHT[1]):
    print(
        f"== slab: estimator / Monte Carlo of the multiple scattering ({photons} MC photons per case, "
        f"transport tables {table_photons} photons per light inclination and slab); light {SLAB_LIGHT[0]:+d} deg / "
        f"az {azimuth} deg; top / bottom, R G B"
    )
    wi = td.direction(D(SLAB_LIGHT[0]), D(azimuth))
    summary = {"dual": [], "transport": []}
    for name, tt in LOOKS.items():
        scene = td.slab_scene(look_row(tt))
        trans = TransportScene(scene, photons=table_photons)
        mid = scene.tables.af.shape[1] // 2
        print(
            f"  look {name}: af(0) = {np.round(scene.tables.af[0, mid], 3)}; tables built in "
            f"{trans.build_seconds:.1f} s",
            flush=True,
        )
        for depth in SLAB_DEPTHS:
            mc = td.monte_carlo_energy(scene, wi, depth, photons, seed=2)
            ds = td.dual_scattering_energy(scene, wi, depth, n_theta=48, n_az=72, n_depth=24)
            tr = transport_slab_energy(trans, wi, depth)
            r_ds = ds[:, 1] / mc[:, 1]
            r_tr = tr[:, 1] / mc[:, 1]
            single = tr[:, 0] / mc[:, 0]
            summary["dual"].append(r_ds)
            summary["transport"].append(r_tr)
            print(
                f"    depth {depth:4.1f}: MC {np.round(mc[0, 1], 4)} / {np.round(mc[1, 1], 4)}; "
                f"dual {np.round(r_ds[0], 2)} / {np.round(r_ds[1], 2)}; "
                f"transport {np.round(r_tr[0], 2)} / {np.round(r_tr[1], 2)} (single {single.min():.3f}-"
                f"{single.max():.3f})",
                flush=True,
            )
    for label, ratios in summary.items():
        r = np.array(ratios)
        r = r[np.isfinite(r) & (r > 0)]
        print(
            f"  {label}: |log ratio| median {np.median(np.abs(np.log(r))):.3f}, max {np.max(np.abs(np.log(r))):.3f}; "
            f"within 5 %: {np.mean(np.abs(r - 1) < 0.05):.0%}"
        )


def section_build(photon_counts=(1000, 3000, 6000)):
    print("== transport tables: cost per set and noise (two seeds), forward-dominated look af0.74")
    scene = td.slab_scene(look_row(LOOKS["af0.74"]))
    ms_tables.build_tables(scene.tables, n_photons=50)  # compile
    for n in photon_counts:
        t0 = time.perf_counter()
        a = ms_tables.build_tables(scene.tables, n_photons=n, seed=0)
        dt = time.perf_counter() - t0
        b = ms_tables.build_tables(scene.tables, n_photons=n, seed=1)
        for cls, label in ((0, "vD"), (1, "vT")):
            x, y = a.radiance[0, cls].astype(np.float64), b.radiance[0, cls].astype(np.float64)
            # relative noise of one table, over the entries that carry the energy (top half by value)
            keep = (x + y) > np.quantile(x + y, 0.5)
            rel = math.sqrt(np.mean((x - y)[keep] ** 2) / 2.0) / np.mean(0.5 * (x + y)[keep])
            print(
                f"  {n:6d} photons per inclination: {dt:6.1f} s per set; {label} per-entry noise {rel:.3f}",
                flush=True,
            )


# Groom looks: the bundled grooms' Transmission scale multiplied (their own looks have af(0) ≈ 0.7).
GROOM_LOOKS = {"backward": 0.12, "middle": 0.4, "own": 1.0}
GROOMS = ("straight", "curly", "furball")
LIGHTS = ("front", "side", "back")


def scale_transmission(stage, factor):
    from pxr import UsdGeom

    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves):
            attr = prim.GetAttribute("hair:transmission:scale")
            attr.Set(float(attr.Get()) * factor)


def path_reference_cached(setup, look, spp_total, cache_dir):
    """Two path renders (seeds 0, 1) of spp_total/2 passes, checkpointed under cache_dir."""
    import bench_error as BE

    images, seconds = [], 0.0
    for seed in BE.PATH_REF_SEEDS:
        ck = cache_dir / f"{setup.groom}-{setup.light}-{look}-{setup.resolution}px-seed{seed}.npz"
        result = setup.path(spp_total // 2, seed, checkpoint=ck)
        images.append(result)
        seconds += BE.render_seconds(result)
    return BE.Reference(
        images[0], images[1], setup.pixels, setup.blocks, f"path {spp_total} spp", spp_total // 2, seconds
    ), images


def _half_spread(a, b, pixels):
    """Relative standard error of the vD+vT energy of the mean of two independent renders
    (|Sa − Sb| / (Sa + Sb), a one-pair estimate: indicative)."""
    sums = []
    for img in (a, b):
        sums.append(
            sum(float(pixels.values(img, aov).sum()) for aov in ("volumeDiffuse", "volumeTransmission"))
        )
    return abs(sums[0] - sums[1]) / max(sums[0] + sums[1], 1e-30)


def _default_cells():
    from usdhair.integrators import photon_map as pmap

    return pmap.GRID_CELLS


DEFAULT_CELLS = _default_cells()  # the map's voxels when a variant names none


def _apply_variant(label):
    """'photons' (knot radiance; 'photons:mean' without pooling the voxels' areas), 'gather' (final gather, volumeTransmission at the camera
    vertex), 'gather:full' (both components gathered), 'gather:camera' (both read at the
    camera vertex), each optionally '@CELLS' (map voxels) and '#PHOTONS' (per light):
    exploration of where the map is read; returns (RenderOptions.ms, photon count)."""
    from usdhair.integrators import final_gather, knot_radiance
    from usdhair.integrators import photon_map as pmap

    label, _, count = label.partition("#")
    label, _, cells = label.partition("@")
    method, _, variant = label.partition(":")
    knot_radiance.POOLED_AREA = variant != "mean"  # photons:mean, each voxel's density averaged
    final_gather.VT_AT_CAMERA = variant in ("", "camera")
    final_gather.VD_AT_CAMERA = variant == "camera"
    pmap.GRID_CELLS = int(cells) if cells else DEFAULT_CELLS
    return method, int(count) if count else 0


ONE_TIME_PHASES = ("ms_photon_map", "ms_knot_cache")  # per frame, reported apart from the passes


def _pass_seconds(render, seed, passes=2, repeats=3, **options):
    """Wall seconds per pass of ``render(n, seed, **options)`` (n passes): the least of
    ``repeats`` runs of ``passes`` passes, after one run that loads the kernels and builds
    the seed's one-time work; one-time phases excluded."""
    import bench_error as BE

    render(1, seed, **options)
    best = math.inf
    for _ in range(repeats):
        result = render(passes, seed, **options)
        once = sum(result.stats["phases"].get(p, 0.0) for p in ONE_TIME_PHASES)
        best = min(best, (BE.render_seconds(result) - once) / passes)
    return best


def mesh_pixels(setup, passes=16):
    """error_lib.Pixels of the pixels where every camera sample hits a mesh (the head), and
    those of their 4 neighbours."""
    import error_lib as E

    n = setup.resolution
    _, mesh = E.hit_counts(setup.session, n, n, passes)
    only = (mesh == passes).reshape(n, n)
    # One pixel in from the head's outline: a render's own samples there may find hair.
    inner = only.copy()
    inner[1:] &= only[:-1]
    inner[:-1] &= only[1:]
    inner[:, 1:] &= only[:, :-1]
    inner[:, :-1] &= only[:, 1:]
    inner[[0, -1], :] = False
    inner[:, [0, -1]] = False
    return E.Pixels(inner)


def section_grooms(resolution, ref_spp, spp, grooms, lights, looks, cache_dir, methods=("dual", "transport")):
    import bench_error as BE
    import error_lib as E

    cache_dir.mkdir(parents=True, exist_ok=True)
    print(
        f"== grooms x lights x looks, {resolution}^2, against the path tracer ({ref_spp} spp, 2 seeds, 64 bounces); "
        f"{', '.join(methods)} at {spp} spp x 2 seeds, exact shadows; energies over hair pixels (sum of RGB), "
        f"block rRMSE of 8x8 means of the beauty (both noises removed); time = seconds per pass (the least of 3 runs)"
    )
    head = ["setup", "look af(0)"]
    for key in ("vD+vT", "beauty", "head beauty", "block rRMSE"):
        head += [f"{key} {m}" for m in methods]
    head += ["s/pass path / " + " / ".join(methods), "speed-up at equal noise " + " / ".join(methods)]
    head += [f"speed-up at equal error ({spp} spp) " + " / ".join(methods)]
    head += ["one-time s " + " / ".join(methods)]
    head += [f"relative MSE ({spp} spp) " + " / ".join(methods)]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    rows = []
    for groom in grooms:
        for light in lights:
            for look in looks:
                setup = BE.Setup(groom, light, resolution)
                scale_transmission(setup.stage, GROOM_LOOKS[look])
                setup.dual(1, 0, ms="dual")
                t = setup.session._prepared.shading.get("dual").tables
                mid = t.af.shape[1] // 2
                af0 = float(t.af[0, mid].max())
                ref, ref_images = path_reference_cached(setup, look, ref_spp, cache_dir)
                ref_spread = _half_spread(ref_images[0], ref_images[1], setup.pixels)
                head = mesh_pixels(setup)
                ref_head = sum(float(head.values(img, "beauty").sum()) for img in ref_images)
                # Path seconds per pass measured here (a cached reference has none).
                path_pass = _pass_seconds(setup.path, 7)
                res = {}
                for ms_label in methods:
                    ms, photon_count = _apply_variant(ms_label)
                    t0 = time.perf_counter()
                    setup.dual(
                        1, 9, ms=ms, ms_photons=photon_count
                    )  # prepare (tables) outside the pass timing
                    tables_s = time.perf_counter() - t0
                    # One render of each seed pays its one-time work (maps, knots); the time
                    # per pass is then the best of a few short renders reusing it (the
                    # machine is shared: the minimum is what a pass costs undisturbed).
                    images, once_s = [], []
                    for seed in (3, 4):
                        first = setup.dual(1, seed, ms=ms, ms_photons=photon_count)
                        once_s.append(sum(first.stats["phases"].get(p, 0.0) for p in ONE_TIME_PHASES))
                        images.append(setup.dual(spp, seed, ms=ms, ms_photons=photon_count))
                    a, b = images
                    once = min(once_s)
                    secs = _pass_seconds(setup.dual, 4, ms=ms, ms_photons=photon_count)
                    mine = BE.Reference(a, b, setup.pixels, setup.blocks, ms, spp, 0.0)
                    ms_e = (
                        mine.values["volumeDiffuse"].sum() + mine.values["volumeTransmission"].sum()
                    ) / max(
                        ref.values["volumeDiffuse"].sum() + ref.values["volumeTransmission"].sum(), 1e-30
                    ) - 1
                    beauty_e = mine.values["beauty"].sum() / max(ref.values["beauty"].sum(), 1e-30) - 1
                    ms_se = math.hypot(_half_spread(a, b, setup.pixels), ref_spread)
                    block = E.compare(
                        mine.block_values["beauty"],
                        ref.block_values["beauty"],
                        mine.block_variance["beauty"] + ref.block_variance["beauty"],
                    )["rrmse_c"]
                    # At equal noise (both unbiased to within the error columns): the path
                    # tracer's variance x time per pass over this estimator's.
                    speed = (ref.sigma2_rel["beauty"] * path_pass) / max(
                        mine.sigma2_rel["beauty"] * secs, 1e-30
                    )
                    # At equal error: the per-pixel mean squared error of one render of spp
                    # passes against the reference (the reference's own variance removed),
                    # bias and the map's per-frame noise included, against the path tracer's
                    # sigma^2 / M, which has no bias.
                    ref_beauty = ref.values["beauty"]
                    mse = np.mean(
                        [
                            float(np.mean((setup.pixels.values(img, "beauty") - ref_beauty) ** 2))
                            for img in (a, b)
                        ]
                    )
                    mse_rel = (
                        max(mse - ref.variance["beauty"], 1e-12) / max(float(ref_beauty.mean()), 1e-30) ** 2
                    )
                    path_passes = ref.sigma2_rel["beauty"] / mse_rel
                    speed_error = path_passes * path_pass / (spp * secs)
                    # The head's pixels: its direct light, the hair's shadow on it and the
                    # light the hair scatters onto it (hair-to-mesh transport).
                    head_e = (
                        sum(float(head.values(img, "beauty").sum()) for img in (a, b)) / ref_head - 1
                        if ref_head > 0
                        else math.nan  # the head is not seen (hidden by the hair, or none)
                    )
                    res[ms_label] = dict(
                        mse=mse_rel,
                        head=head_e,
                        ms=ms_e,
                        se=ms_se,
                        beauty=beauty_e,
                        block=block,
                        secs=secs,
                        tables=tables_s,
                        once=once,
                        speed=speed,
                        speed_error=speed_error,
                    )
                cells = [f"{groom}/{light}", f"{look} {af0:.2f}"]
                cells += [f"{res[m]['ms']:+.1%} ±{2 * res[m]['se']:.1%}" for m in methods]
                cells += [f"{res[m]['beauty']:+.1%}" for m in methods]
                cells += ["–" if math.isnan(res[m]["head"]) else f"{res[m]['head']:+.1%}" for m in methods]
                cells += [f"{res[m]['block']:.3f}" for m in methods]
                cells += [" / ".join([f"{path_pass:.3f}"] + [f"{res[m]['secs']:.3f}" for m in methods])]
                cells += [" / ".join(f"{res[m]['speed']:.1f}x" for m in methods)]
                cells += [" / ".join(f"{res[m]['speed_error']:.1f}x" for m in methods)]
                cells += [" / ".join(f"{res[m]['once']:.2f}" for m in methods)]
                cells += [" / ".join(f"{res[m]['mse']:.2e}" for m in methods)]
                print("| " + " | ".join(cells) + " |", flush=True)
                rows.append((groom, light, look, af0, res, path_pass))
                setup.close()
                setup.stage.GetRootLayer().Reload()  # the layer is shared by the next Stage.Open
    for ms in methods:
        e_ms = np.array([r[4][ms]["ms"] for r in rows])
        e_b = np.array([r[4][ms]["beauty"] for r in rows])
        blk = np.array([r[4][ms]["block"] for r in rows])
        e_h = np.array([r[4][ms]["head"] for r in rows if not math.isnan(r[4][ms]["head"])] or [math.nan])
        print(
            f"  {ms}: vD+vT energy {e_ms.min():+.1%} … {e_ms.max():+.1%} (within ±10 %: {np.mean(np.abs(e_ms) <= 0.1):.0%}); "
            f"beauty {e_b.min():+.1%} … {e_b.max():+.1%} (within ±5 %: {np.mean(np.abs(e_b) <= 0.05):.0%}); "
            f"block rRMSE median {np.median(blk):.3f}; head pixels' beauty {e_h.min():+.1%} … {e_h.max():+.1%}"
        )
    for ms in methods:
        sp = np.array([r[4][ms]["speed"] for r in rows])
        se = np.array([r[4][ms]["speed_error"] for r in rows])
        once = np.array([r[4][ms]["once"] for r in rows])
        path4 = np.array([4 * r[5] for r in rows])
        print(
            f"  {ms}: speed-up over the path tracer at equal beauty noise median {np.median(sp):.1f}x "
            f"({sp.min():.1f}-{sp.max():.1f}x); at equal error ({spp} spp) median {np.median(se):.1f}x "
            f"({se.min():.1f}-{se.max():.1f}x); one-time {once.min():.2f}-{once.max():.2f} s, "
            f"{np.median(once / path4):.2f}x a 4-spp path render (median, max {np.max(once / path4):.2f}x)"
        )
    for ms in methods:
        if ms == "dual":
            continue
        ratio = (
            np.array([r[4][ms]["block"] / max(r[4]["dual"]["block"], 1e-9) for r in rows])
            if "dual" in methods
            else None
        )
        if ratio is not None:
            print(
                f"  block rRMSE {ms}/dual: median {np.median(ratio):.2f}, max {ratio.max():.2f}; "
                f"at most half of dual's in {np.mean(ratio <= 0.5):.0%} of setups"
            )
    return rows


def section_once(resolutions, grooms, lights, look="own"):
    """The photon estimator's one-time work (maps + knots of a frame) against the time of a
    4-spp path render of the same setup, per resolution (no reference needed): the least of
    two seeds for the one-time work, the least of three 2-pass path renders per pass."""
    import bench_error as BE

    print(
        f"== one-time work of --ms photons (maps + knots) against a 4-spp path render, look '{look}', "
        "exact shadows; least of 2 seeds / of 3 path runs"
    )
    print(
        "| setup | "
        + " | ".join(f"{r}² one-time s (map + knots) / 4-spp path s / ratio" for r in resolutions)
        + " |"
    )
    print("|" + "---|" * (1 + len(resolutions)))
    ratios = {r: [] for r in resolutions}
    for groom in grooms:
        for light in lights:
            cells = [f"{groom}/{light}"]
            for resolution in resolutions:
                setup = BE.Setup(groom, light, resolution)
                scale_transmission(setup.stage, GROOM_LOOKS[look])
                setup.dual(1, 0, ms="photons")  # kernels and tables loaded
                # (map, knots) of the seed with the least one-time work
                phases = [setup.dual(1, seed, ms="photons").stats["phases"] for seed in (3, 4)]
                parts = min((tuple(ph.get(p, 0.0) for p in ONE_TIME_PHASES) for ph in phases), key=sum)
                once = sum(parts)
                path4 = 4 * _pass_seconds(setup.path, 7)
                ratios[resolution].append(once / path4)
                cells.append(
                    f"{once:.2f} ({parts[0]:.2f} + {parts[1]:.2f}) / {path4:.2f} / {once / path4:.2f}x"
                )
                setup.close()
                setup.stage.GetRootLayer().Reload()
            print("| " + " | ".join(cells) + " |", flush=True)
    for resolution in resolutions:
        r = np.array(ratios[resolution])
        print(
            f"  {resolution}^2: one-time / 4-spp path render median {np.median(r):.2f}x "
            f"({r.min():.2f}-{r.max():.2f}x), at most 1x in {np.mean(r <= 1.0):.0%} of setups"
        )


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--section", default="slab")
    parser.add_argument("--photons", type=int, default=200_000, help="slab Monte Carlo photons per case")
    parser.add_argument("--table-photons", type=int, default=ms_tables.DEFAULT_PHOTONS)
    parser.add_argument(
        "--azimuth",
        type=float,
        default=SLAB_LIGHT[1],
        help="slab: light azimuth from the slab plane, degrees (90: the canonical slabs' own)",
    )
    parser.add_argument("--resolution", type=int, default=64)
    parser.add_argument(
        "--ref-spp", type=int, default=256, help="path reference passes (two seeds, half each)"
    )
    parser.add_argument("--spp", type=int, default=16, help="dual / transport passes per seed (two seeds)")
    parser.add_argument(
        "--once-resolutions", default="128,256,512", help="once: image sizes (square) compared"
    )
    parser.add_argument("--grooms", default=",".join(GROOMS))
    parser.add_argument("--lights", default=",".join(LIGHTS))
    parser.add_argument("--looks", default=",".join(GROOM_LOOKS))
    parser.add_argument("--methods", default="dual,transport,traced", help="grooms: estimators compared")
    parser.add_argument(
        "--cache",
        type=pathlib.Path,
        default=pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache"))
        / "usdhair"
        / "bench_ms",
    )
    args = parser.parse_args()
    for name in args.section.split(","):
        if name == "slab":
            section_slab(args.photons, args.table_photons, args.azimuth)
        elif name == "once":
            section_once(
                [int(r) for r in args.once_resolutions.split(",")],
                args.grooms.split(","),
                args.lights.split(","),
            )
        elif name == "build":
            section_build()
        elif name == "grooms":
            section_grooms(
                args.resolution,
                args.ref_spp,
                args.spp,
                args.grooms.split(","),
                args.lights.split(","),
                args.looks.split(","),
                args.cache,
                tuple(args.methods.split(",")),
            )
        else:
            raise SystemExit(f"unknown section {name!r}")


if __name__ == "__main__":
    main()
