"""Multiple importance sampling in the path tracer: NEE-only and MIS estimate the same
image, MIS with less noise under large lights; small distant lights stay NEE-only."""

import numpy as np
import pytest
from test_pathtrace import block_stage

from usdhair.integrators import checkpoint as C
from usdhair.integrators import path as P
from usdhair.rendering.film import COMPONENTS
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession


def render(stage, spp, seed, mis, max_bounces=3, checkpoint=None, resume=False):
    with RenderSession(stage, RenderOptions(spp=spp, seed=seed, validate=False)) as session:
        return session.render(
            P.PathIntegrator(P.PathOptions(max_bounces=max_bounces, mis=mis)),
            checkpoint=checkpoint,
            resume=resume,
        )


def write_sky(path):
    """A 16 × 32 lat-long sky: dim noise and a bright patch."""
    import OpenImageIO as oiio

    px = (0.2 + 0.3 * np.random.default_rng(0).random((16, 32, 3))).astype(np.float32)
    px[3:5, 10:13] = 40.0
    out = oiio.ImageOutput.create(str(path))
    out.open(str(path), oiio.ImageSpec(32, 16, 3, oiio.FLOAT))
    out.write_image(px)
    out.close()


def lit(sphere=False, dome=False, rect=False, sky=None, distant_angle=None):
    """The artist block with a Lambert backdrop, its key light replaced by the ones asked for."""
    from pxr import Gf, UsdLux

    stage = block_stage(head=True)
    key = stage.GetPrimAtPath("/World/Key")
    if distant_angle is None:
        stage.RemovePrim("/World/Key")
    else:
        UsdLux.DistantLight(key).GetAngleAttr().Set(float(distant_angle))
    if sphere:
        light = UsdLux.SphereLight.Define(stage, "/World/Big")
        light.AddTranslateOp().Set(Gf.Vec3d(1.5, 1.0, 2.0))
        light.CreateRadiusAttr(1.2)
    if dome:
        light = UsdLux.DomeLight.Define(stage, "/World/Dome")
        light.CreateIntensityAttr(0.5)
        if sky is not None:
            light.CreateTextureFileAttr(str(sky))
    if rect:
        light = UsdLux.RectLight.Define(stage, "/World/Soft")
        light.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.5, 1.5))
        light.CreateWidthAttr(3.0)
        light.CreateHeightAttr(2.0)
    return stage


def sums(image):
    return {name: float(image[name][..., :3].sum()) for name in ("beauty",) + COMPONENTS}


def test_mis_and_nee_only_agree_in_expectation(tmp_path):
    # A large sphere light and a textured dome (hair, Lambert backdrop, up to 3 events).
    # Spread of one render's image sums over 10 seeds at 32 spp, NEE / MIS: beauty
    # 0.8 / 0.7 %, specular 1.2 / 0.9 %, volumeDiffuse 1.7 / 1.5 %, diffuse 1.5 / 1.4 %,
    # volumeTransmission 5.9 / 3.7 % (means within 0.2 % of each other). At 48 spp the
    # bounds below are about 4 standard deviations of the difference; losing either half
    # of the MIS pair, or counting a light twice, moves the beauty by far more.
    write_sky(tmp_path / "sky.exr")
    stage = lit(sphere=True, dome=True, sky=tmp_path / "sky.exr")
    nee = sums(render(stage, 48, 1, mis=False))
    mis = sums(render(stage, 48, 2, mis=True))
    assert nee["beauty"] > 0
    assert mis["beauty"] == pytest.approx(nee["beauty"], rel=0.035)
    for name in ("specular", "volumeDiffuse", "diffuse"):
        assert mis[name] == pytest.approx(nee[name], rel=0.07), name
    assert mis["volumeTransmission"] == pytest.approx(nee["volumeTransmission"], rel=0.25)


def pixel_variance(stage, spp, mis):
    """Per-pixel variance of the beauty between two seeds, averaged over covered pixels."""
    a = render(stage, spp, 1, mis)["beauty"]
    b = render(stage, spp, 2, mis)["beauty"]
    covered = a[..., 3] > 0
    return float(((a[..., :3] - b[..., :3]) ** 2)[covered].mean() / 2)


@pytest.mark.parametrize("lights,min_ratio", [({"dome": True}, 5.0), ({"rect": True}, 1.5)])
def test_mis_lowers_the_noise_under_large_lights(lights, min_ratio):
    # Variance ratio NEE / MIS at 8 spp, seeds (1, 2): constant dome 10.7, the 3 × 2 rect
    # light 2.36; other seed pairs gave 8.6–12.8 and 1.9–2.5.
    stage = lit(**lights)
    ratio = pixel_variance(stage, 8, mis=False) / pixel_variance(stage, 8, mis=True)
    assert ratio > min_ratio, ratio


def test_both_modes_are_deterministic_and_small_distant_lights_stay_nee_only():
    big = lit(sphere=True)
    for mis in (False, True):
        a, b = render(big, 2, 3, mis), render(big, 2, 3, mis)
        for name in ("beauty",) + COMPONENTS:
            np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(render(big, 2, 3, True)["beauty"], render(big, 2, 3, False)["beauty"])
    # A 1° distant light (2.4e-4 sr) is below lights.MIS_MIN_DISTANT_SOLID_ANGLE: bit-identical.
    small = lit(distant_angle=1.0)
    np.testing.assert_array_equal(render(small, 2, 0, True)["beauty"], render(small, 2, 0, False)["beauty"])
    # A 120° one takes part: another estimate of the same image (at 20° the BSDF half
    # carried 0.3 % of the beauty, too little for this check to see it missing; review).
    wide = lit(distant_angle=120.0)
    on, off = render(wide, 16, 0, True), render(wide, 16, 1, False)
    assert not np.array_equal(on["beauty"], off["beauty"])
    assert sums(on)["beauty"] == pytest.approx(sums(off)["beauty"], rel=0.03)


def test_resume_keeps_the_mis_setting_and_is_bit_identical(tmp_path):
    stage = lit(dome=True)
    whole = render(stage, 3, 0, True)
    part = tmp_path / "part.npz"
    render(stage, 1, 0, True, checkpoint=part)
    resumed = render(stage, 3, 0, True, checkpoint=part, resume=True)
    np.testing.assert_array_equal(resumed["beauty"], whole["beauty"])
    assert C.load_checkpoint(part)[1]["mis"] is True
    with pytest.raises(ValueError, match="mis"):
        render(stage, 4, 0, False, checkpoint=part, resume=True)
