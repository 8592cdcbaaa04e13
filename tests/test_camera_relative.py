"""Float precision far from the world origin: the scene is extracted camera-relative (issue 13).

Translating a shot by 1e6 used to change the hair's coverage (float32 points lose their
fraction there); the extraction now moves everything by the camera position in float64
before anything becomes float32, so the image must not change.
"""

import numpy as np
import pytest

import usdhair
from usdhair.usd.scene import extract_scene

from pxr import Gf, Usd, UsdGeom, UsdLux


def shot(offset: float) -> Usd.Stage:
    """Thin kajiyaKay strands in front of a camera, everything under one translated group."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    group = UsdGeom.Xform.Define(stage, "/Shot")
    group.AddTranslateOp().Set(Gf.Vec3d(offset, offset, offset))
    curves = UsdGeom.BasisCurves.Define(stage, "/Shot/hair")
    curves.CreateTypeAttr("linear")
    n = 24
    curves.CreateCurveVertexCountsAttr([2] * n)
    points = []
    for i in range(n):
        x = -0.6 + 1.2 * i / (n - 1)
        points += [(x, -0.5, 0.0), (x + 0.05, 0.5, 0.0)]
    curves.CreatePointsAttr(points)
    curves.CreateWidthsAttr([0.004])  # a few pixels at most: coverage is what float32 loses first
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    curves.GetPrim().ApplyAPI(usdhair.SCHEMA_NAME)
    curves.GetPrim().GetAttribute("hair:model").Set("kajiyaKay")
    camera = UsdGeom.Camera.Define(stage, "/Shot/cam")
    camera.AddTranslateOp().Set(Gf.Vec3d(0.0, 0.0, 3.0))
    sun = UsdLux.DistantLight.Define(stage, "/Shot/sun")
    sun.AddRotateXYZOp().Set(Gf.Vec3f(-30, 20, 0))
    return stage


def test_the_scene_is_extracted_relative_to_the_camera():
    near, far = extract_scene(shot(0.0)), extract_scene(shot(1e6))
    np.testing.assert_allclose(far.origin, [1e6, 1e6, 1e6 + 3.0])
    np.testing.assert_array_equal(far.camera.to_world[:3, 3], 0.0)
    # float32 points near the camera keep their fraction: the same as the shot at the origin
    np.testing.assert_allclose(far.curves[0].points, near.curves[0].points, atol=1e-6)
    np.testing.assert_allclose(far.lights[0].to_world, near.lights[0].to_world, atol=1e-9)


@pytest.mark.parametrize("offset", [1e6])
def test_an_offset_shot_renders_the_same_image_as_at_the_origin(offset):
    options = dict(resolution=(64, 48), spp=2, seed=1)
    at_origin = usdhair.render(shot(0.0), **options)
    far_away = usdhair.render(shot(offset), **options)
    beauty = next(name for name in at_origin if name in ("color", "beauty", "rgba", "RGBA"))
    a, b = np.asarray(at_origin[beauty]), np.asarray(far_away[beauty])
    assert a[..., :3].max() > 0.01  # the hair is lit and in view
    np.testing.assert_allclose(b, a, atol=1e-4)
