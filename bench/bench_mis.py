"""Path tracer: NEE only vs multiple importance sampling, error against a reference.

    .venv/bin/python bench/bench_mis.py                       # the three configurations below
    .venv/bin/python bench/bench_mis.py --config dome --res 128 --spp 4 16 --ref-spp 512

On ``examples/lookdev_9lights.usda`` (its ``lighting`` variant, default ``front``):

- ``example``: the example as it is: a constant dome of intensity 1 (a large light) and
  the 1° distant key, which is below ``lights.MIS_MIN_DISTANT_SOLID_ANGLE`` and so stays
  NEE-only in both modes;
- ``dome``: the key deactivated (in the session layer; the file is not touched): the
  dome alone;
- ``sphere``: the key replaced by a sphere light of radius 12 at 40 units from the groom,
  about 35° across, beside the dome.

For each, a reference is rendered with MIS at ``--ref-spp`` as two independent halves
(seeds 100 and 101), whose difference gives the reference's own variance; then each mode
renders at every ``--spp`` (seed 1). Reported per row: the time per sample pass, and the
RMSE of the beauty (RGB over pixels any render covers) against the reference with the
reference's variance taken out, relative to the reference's mean. "equal time" renders
NEE only with as many passes as MIS took time (their per-pass time ratio from the
equal-spp runs of the same process). The beauty means of both modes against the
reference show that they converge to the same image.
"""

from __future__ import annotations

import argparse

import numpy as np

import usdhair  # noqa: F401
from usdhair.integrators import path as P
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession

EXAMPLE = "examples/lookdev_9lights.usda"


def open_stage(config, variant):
    from pxr import Gf, Usd, UsdLux

    stage = Usd.Stage.Open(EXAMPLE)
    stage.GetPrimAtPath("/World/Lights").GetVariantSets().GetVariantSet("lighting").SetVariantSelection(
        variant
    )
    if config in ("dome", "sphere"):
        stage.SetEditTarget(stage.GetSessionLayer())
        stage.GetPrimAtPath("/World/Lights/Key").SetActive(False)
    if config == "sphere":
        light = UsdLux.SphereLight.Define(stage, "/World/Lights/BigSphere")
        light.AddTranslateOp().Set(Gf.Vec3d(20.0, 10.0, 32.0))  # the groom's centre is near (0, −8.5, 1)
        light.CreateRadiusAttr(12.0)
        light.CreateIntensityAttr(2.0)
    return stage


def render(stage, res, spp, seed, mis, repeat=1):
    """(beauty float64, seconds of the sample loop: best of ``repeat`` identical renders, so
    that other work on the machine inflates it least; scene sync and BVH excluded)."""
    options = RenderOptions(spp=spp, seed=seed, resolution=(res, res), validate=False)
    best = np.inf
    with RenderSession(stage, options) as session:
        for _ in range(repeat):
            result = session.render(P.PathIntegrator(P.PathOptions(mis=mis)))
            best = min(best, float(result.stats["phases"]["render"]))
    return result["beauty"].astype(np.float64), best


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--config", choices=("example", "dome", "sphere", "all"), default="all")
    parser.add_argument("--repeat", type=int, default=2, help="timed renders per mode and spp (best kept)")
    parser.add_argument("--variant", default="front")
    parser.add_argument("--res", type=int, default=160)
    parser.add_argument("--spp", type=int, nargs="+", default=[4, 16, 64])
    parser.add_argument("--ref-spp", type=int, default=1024)
    args = parser.parse_args()
    configs = ("example", "dome", "sphere") if args.config == "all" else (args.config,)
    render(open_stage(configs[0], args.variant), 16, 1, 0, True)  # compile / load the kernel caches
    render(open_stage(configs[0], args.variant), 16, 1, 0, False)
    for config in configs:
        stage = open_stage(config, args.variant)
        half = max(args.ref_spp // 2, 1)
        ref_a, t_ref = render(stage, args.res, half, 100, True)
        ref_b, _ = render(stage, args.res, half, 101, True)
        ref = 0.5 * (ref_a + ref_b)
        covered = ref[..., 3] > 0
        ref_var = float(((ref_a[..., :3] - ref_b[..., :3]) ** 2)[covered].mean() / 4.0)
        mean_ref = float(ref[..., :3][covered].mean())

        def rel_rmse(image, ref=ref, covered=covered, ref_var=ref_var, mean_ref=mean_ref):
            mse = float(((image[..., :3] - ref[..., :3]) ** 2)[covered].mean())
            return np.sqrt(max(mse - ref_var, 0.0)) / mean_ref

        def rel_mean(image, covered=covered, mean_ref=mean_ref):
            return float(image[..., :3][covered].mean()) / mean_ref - 1.0

        print(
            f"\n## {EXAMPLE} lighting={args.variant}, config {config}: {args.res}×{args.res}, "
            f"reference MIS {2 * half} spp ({t_ref * 2:.0f} s), reference rel. noise "
            f"{np.sqrt(ref_var) / mean_ref:.4f}"
        )
        print(
            "| spp | NEE s/pass | MIS s/pass | NEE rel. RMSE | MIS rel. RMSE | RMSE ratio | "
            "variance ratio | NEE at equal time (spp) | its rel. RMSE | equal-time variance ratio | "
            "NEE mean − ref | MIS mean − ref |"
        )
        print("|---|---|---|---|---|---|---|---|---|---|---|---|")
        for spp in args.spp:
            nee, t_nee = render(stage, args.res, spp, 1, False, args.repeat)
            mis, t_mis = render(stage, args.res, spp, 1, True, args.repeat)
            e_nee, e_mis = rel_rmse(nee), rel_rmse(mis)
            eq_spp = max(int(round(spp * t_mis / t_nee)), 1)
            nee_eq, _ = render(stage, args.res, eq_spp, 1, False)
            e_eq = rel_rmse(nee_eq)
            print(
                f"| {spp} | {t_nee / spp:.4f} | {t_mis / spp:.4f} | {e_nee:.4f} | {e_mis:.4f} | "
                f"{e_nee / e_mis:.2f} | {(e_nee / e_mis) ** 2:.2f} | {eq_spp} | {e_eq:.4f} | "
                f"{(e_eq / e_mis) ** 2:.2f} | {rel_mean(nee):+.4f} | {rel_mean(mis):+.4f} |"
            )


if __name__ == "__main__":
    main()
