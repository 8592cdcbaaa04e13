"""Procedural grooms: geometry, USD structure, shading API, render setup, examples."""

import os
import pathlib

import numpy as np
import pytest

import usdhair  # noqa: F401  (registers the schema before pxr is used)
from usdhair import groom

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender

EXAMPLES_DIR = pathlib.Path(__file__).resolve().parents[1] / "examples"
EXAMPLE_FILES = sorted(groom.EXAMPLES) + [groom.LOOKDEV_FILE]
TIME = Usd.TimeCode.Default()
SMALL = 150  # strands for the quick structural tests


def eval_bspline(points, samples_per_segment=4):
    """(N, V, 3) control points -> (N, M, 3) points on the curves."""
    t = np.linspace(0.0, 1.0, samples_per_segment, endpoint=False)
    basis = (
        np.stack([(1 - t) ** 3, 3 * t**3 - 6 * t**2 + 4, -3 * t**3 + 3 * t**2 + 3 * t + 1, t**3], axis=1)
        / 6.0
    )
    v = points.shape[1]
    windows = np.stack([points[:, i : i + 4] for i in range(v - 3)], axis=1)  # N, S, 4, 3
    return np.einsum("tk,nskc->nstc", basis, windows).reshape(len(points), -1, 3)


def curve_ends(points):
    """Exact start and end points of uniform cubic B-splines."""
    start = (points[:, 0] + 4 * points[:, 1] + points[:, 2]) / 6.0
    end = (points[:, -3] + 4 * points[:, -2] + points[:, -1]) / 6.0
    return start, end


def curves_prims(stage):
    return [p for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]


@pytest.fixture(scope="module", params=groom.KINDS)
def kind_stage(request):
    return request.param, groom.build_groom_stage(request.param, strands=SMALL, seed=3)


# --------------------------------------------------------------------------- strands


@pytest.mark.parametrize("kind", groom.KINDS)
def test_same_seed_reproduces_and_other_seed_differs(kind):
    a = groom.generate_strands(kind, SMALL, seed=11)
    b = groom.generate_strands(kind, SMALL, seed=11)
    c = groom.generate_strands(kind, SMALL, seed=12)
    np.testing.assert_array_equal(a.points, b.points)
    np.testing.assert_array_equal(a.widths, b.widths)
    assert a.points.shape == c.points.shape
    assert np.mean(np.abs(a.points - c.points)) > 0.1  # cm: a different groom


@pytest.mark.parametrize("kind", groom.KINDS)
def test_strands_start_on_the_sphere_and_stay_outside_it(kind):
    preset = groom.PRESETS[kind]
    strands = groom.generate_strands(kind, 400, seed=5)
    assert strands.points.dtype == np.float32
    pts = strands.points.astype(float)
    start, end = curve_ends(pts)
    # The reflected phantom points make the B-spline start exactly at the root.
    np.testing.assert_allclose(np.linalg.norm(start, axis=1), preset.radius, rtol=1e-4)
    on_curve = eval_bspline(pts)
    assert np.linalg.norm(on_curve, axis=-1).min() > 0.98 * preset.radius
    # Strand lengths (polyline through the curve) match the preset range.
    dense = np.concatenate([eval_bspline(pts, 8), end[:, None]], axis=1)
    length = np.linalg.norm(np.diff(dense, axis=1), axis=-1).sum(axis=1)
    lo, hi = preset.length
    assert np.all(length > 0.9 * lo)
    if not preset.curl[0] and not preset.wave[0]:
        assert np.all(length < 1.15 * hi)


def test_scalp_roots_follow_the_hairline_and_fur_covers_the_ball():
    wig = groom.generate_strands("straight", 2000, seed=1)
    roots = curve_ends(wig.points.astype(float))[0] / groom.PRESETS["straight"].radius
    front = roots[:, 2] > 0.8
    assert front.any() and roots[front, 1].min() > 0.3  # high forehead hairline
    assert roots[:, 1].min() < -0.2  # low at the nape
    fur = groom.generate_strands("furball", 2000, seed=1)
    fur_roots = curve_ends(fur.points.astype(float))[0] / groom.PRESETS["furball"].radius
    # Uniform over the sphere: each hemisphere about half, mean direction near zero.
    assert abs(np.mean(fur_roots[:, 1] < 0) - 0.5) < 0.05
    assert np.linalg.norm(fur_roots.mean(axis=0)) < 0.08


def test_long_hair_falls_under_gravity():
    strands = groom.generate_strands("straight", 500, seed=2)
    start, end = curve_ends(strands.points.astype(float))
    assert np.all(end[:, 1] < start[:, 1])
    assert np.median(end[:, 1]) < -groom.PRESETS["straight"].radius


def test_curly_strands_wind_around_their_centre_line():
    """A helix turns its tangent all the way round; a straight drape does not."""

    def turning(kind):
        pts = eval_bspline(groom.generate_strands(kind, 100, seed=4).points.astype(float), 8)
        tangent = np.diff(pts, axis=1)
        tangent /= np.linalg.norm(tangent, axis=-1, keepdims=True)
        cos = np.clip(np.sum(tangent[:, 1:] * tangent[:, :-1], axis=-1), -1, 1)
        return np.median(np.arccos(cos).sum(axis=1))

    assert turning("curly") > 4 * turning("straight")
    assert turning("curly") > 6 * 2 * np.pi * 0.5  # several turns along the strand


def test_widths_taper_and_are_positive():
    strands = groom.generate_strands("wavy", 300, seed=0)
    assert np.all(strands.widths > 0)
    assert strands.widths.shape == strands.points.shape[:2]
    assert np.all(np.diff(strands.widths, axis=1) <= 0)
    preset = groom.PRESETS["wavy"]
    np.testing.assert_allclose(strands.widths[:, 0], preset.root_width, rtol=1e-6)
    np.testing.assert_allclose(strands.widths[:, -1], preset.tip_width, rtol=1e-6)


def test_sphere_mesh_is_closed_and_faces_outward():
    points, counts, indices = groom.sphere_mesh(2.0, rows=8, cols=12)
    np.testing.assert_allclose(np.linalg.norm(points, axis=1), 2.0, rtol=1e-6)
    faces = np.split(indices, np.cumsum(counts)[:-1])
    edges = set()
    for face in faces:
        p = points[face].astype(float)
        normal = np.cross(p[1] - p[0], p[2] - p[0])
        assert normal @ p.mean(axis=0) > 0  # counter-clockwise seen from outside
        for a, b in zip(face, np.roll(face, -1)):
            assert (a, b) not in edges
            edges.add((a, b))
    assert all((b, a) in edges for a, b in edges)  # every edge shared, oppositely


# --------------------------------------------------------------------------- USD


def test_stage_metadata(kind_stage):
    _, stage = kind_stage
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == pytest.approx(0.01)
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")


def test_strand_count_knob_and_vertex_counts(kind_stage):
    kind, stage = kind_stage
    (prim,) = curves_prims(stage)
    curves = UsdGeom.BasisCurves(prim)
    assert curves.GetTypeAttr().Get() == UsdGeom.Tokens.cubic
    assert curves.GetBasisAttr().Get() == UsdGeom.Tokens.bspline
    assert curves.GetWrapAttr().Get() == UsdGeom.Tokens.nonperiodic
    counts = np.asarray(curves.GetCurveVertexCountsAttr().Get())
    points = np.asarray(curves.GetPointsAttr().Get())
    widths = np.asarray(curves.GetWidthsAttr().Get())
    assert len(counts) == SMALL
    assert counts.sum() == len(points) == len(widths)
    assert curves.ComputeVertexDataSize(TIME) == len(points)
    assert curves.ComputeInterpolationForSize(len(widths), TIME) == UsdGeom.Tokens.vertex
    assert curves.GetWidthsInterpolation() == UsdGeom.Tokens.vertex
    segments = groom.PRESETS[kind].segments
    assert list(curves.ComputeSegmentCounts(TIME)) == [segments] * SMALL
    assert widths.min() > 0
    lo, hi = (np.asarray(v) for v in curves.GetExtentAttr().Get())
    assert np.all(points >= lo - 1e-4) and np.all(points <= hi + 1e-4)


def test_segments_and_strands_arguments_reach_the_stage():
    stage = groom.build_groom_stage("straight", strands=37, seed=0, segments=9)
    curves = UsdGeom.BasisCurves(curves_prims(stage)[0])
    assert list(curves.ComputeSegmentCounts(TIME)) == [9] * 37


def test_occluder_mesh(kind_stage):
    kind, stage = kind_stage
    meshes = [p for p in stage.Traverse() if p.IsA(UsdGeom.Mesh)]
    assert len(meshes) == 1
    mesh = UsdGeom.Mesh(meshes[0])
    assert len(mesh.GetDisplayColorAttr().Get()) == 1
    radius = np.linalg.norm(np.asarray(mesh.GetPointsAttr().Get()), axis=1)
    np.testing.assert_allclose(radius, groom.PRESETS[kind].radius, rtol=1e-5)


def test_hair_shading_api_and_look_attributes(kind_stage):
    _, stage = kind_stage
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(groom.SCHEMA_API)
    for prim in curves_prims(stage):
        listop = prim.GetMetadata("apiSchemas")
        assert groom.SCHEMA_API in listop.GetAddedOrExplicitItems()
        assert prim.HasAPI(groom.SCHEMA_API)
        names = [n for n in prim.GetAuthoredPropertyNames() if n.startswith("hair:")]
        assert len(names) == 29
        for name in names:
            attr = prim.GetAttribute(name)
            assert not attr.IsCustom()
            # Same name and type as the lead's schema declares.
            spec = definition.GetAttributeDefinition(name)
            assert spec, f"{name} is not in the HairShadingAPI schema"
            assert attr.GetTypeName() == spec.GetTypeName(), name
        assert prim.GetAttribute("hair:model").Get() == "artist"
        # docs/model.md's typical relations between the lobes' shifts and widths.
        a_r = prim.GetAttribute("hair:specular:angularOffset").Get()
        b_r = prim.GetAttribute("hair:specular:roughness").Get()
        assert -7 <= a_r <= -3 and 5 <= b_r <= 10
        assert prim.GetAttribute("hair:transmission:angularOffset").Get() == pytest.approx(-a_r / 2)
        assert prim.GetAttribute("hair:subspecular:angularOffset").Get() == pytest.approx(-1.5 * a_r)
        assert prim.GetAttribute("hair:transmission:roughness").Get() == pytest.approx(b_r / 2)
        assert prim.GetAttribute("hair:subspecular:roughness").Get() == pytest.approx(2 * b_r)
        assert 10 <= prim.GetAttribute("hair:transmission:spread").Get() <= 30
        assert 30 <= prim.GetAttribute("hair:glints:angle").Get() <= 40


def world_to_ndc(camera_prim, points):
    frustum = UsdGeom.Camera(camera_prim).GetCamera(TIME).frustum
    m = np.asarray(frustum.ComputeViewMatrix()) @ np.asarray(frustum.ComputeProjectionMatrix())
    h = np.c_[points, np.ones(len(points))] @ m
    depth = -(np.c_[points, np.ones(len(points))] @ np.asarray(frustum.ComputeViewMatrix()))[:, 2]
    return h[:, :2] / h[:, 3:], depth


def test_render_settings_camera_and_lights(kind_stage):
    _, stage = kind_stage
    settings = UsdRender.Settings.GetStageRenderSettings(stage)
    assert settings and settings.GetPath() == Sdf.Path("/Render/Settings")
    assert tuple(settings.GetResolutionAttr().Get()) == (320, 320)
    (camera_path,) = settings.GetCameraRel().GetForwardedTargets()
    camera_prim = stage.GetPrimAtPath(camera_path)
    assert camera_prim.IsA(UsdGeom.Camera)
    (product_path,) = settings.GetProductsRel().GetForwardedTargets()
    product = UsdRender.Product(stage.GetPrimAtPath(product_path))
    sources = [
        UsdRender.Var(stage.GetPrimAtPath(p)).GetSourceNameAttr().Get()
        for p in product.GetOrderedVarsRel().GetForwardedTargets()
    ]
    assert sources == [
        "color",
        "specular",
        "transmission",
        "subspecular",
        "glints",
        "volumeDiffuse",
        "volumeTransmission",
    ]

    # The camera frames the whole groom, tightly, within its clipping range.
    points = groom._world_points(stage.GetPrimAtPath("/World/Subject"))
    ndc, depth = world_to_ndc(camera_prim, points)
    assert np.abs(ndc).max() <= 1.0
    assert np.abs(ndc).max(axis=0).max() > 0.85
    near, far = UsdGeom.Camera(camera_prim).GetClippingRangeAttr().Get()
    assert near < depth.min() and depth.max() < far

    lights = [p for p in stage.Traverse() if p.HasAPI(UsdLux.LightAPI)]
    kinds = {p.GetTypeName() for p in lights}
    assert {"DistantLight", "DomeLight"} <= kinds
    assert kinds & {"SphereLight", "RectLight"}
    for prim in lights:
        if prim.IsA(UsdLux.DistantLight):
            assert UsdLux.DistantLight(prim).GetAngleAttr().Get() > 0
        if prim.IsA(UsdLux.DomeLight):
            dome = UsdLux.DomeLight(prim)
            radiance = dome.GetIntensityAttr().Get() * np.asarray(dome.GetColorAttr().Get())
            assert 0 < radiance.max() < 0.2  # a low constant fill


# --------------------------------------------------------------------------- look-dev


def key_direction(stage):
    """World direction the key light shines from (its local +Z, UsdLux emits along -Z)."""
    prim = stage.GetPrimAtPath("/World/Lights/Key")
    m = UsdGeom.Xformable(prim).ComputeLocalToWorldTransform(TIME)
    d = np.asarray(m.TransformDir(Gf.Vec3d(0, 0, 1)))
    return d / np.linalg.norm(d)


def test_lookdev_variant_set_has_nine_distinct_lights():
    stage = groom.build_lookdev_stage(strands=SMALL)
    lights = stage.GetPrimAtPath("/World/Lights")
    vset = lights.GetVariantSets().GetVariantSet("lighting")
    names = vset.GetVariantNames()
    assert sorted(names) == sorted(
        ["front", "back", "left", "right", "top", "bottom", "frontLeft", "frontRight", "rim"]
    )
    assert vset.GetVariantSelection() == "front"
    camera = np.asarray(
        UsdGeom.Xformable(stage.GetPrimAtPath("/World/Camera"))
        .ComputeLocalToWorldTransform(TIME)
        .ExtractTranslation()
    )
    to_camera = camera / np.linalg.norm(camera)
    assert key_direction(stage) @ to_camera > 0.9  # "front" lights from the camera side

    directions = {}
    for name in names:
        vset.SetVariantSelection(name)
        assert stage.GetPrimAtPath("/World/Lights/Key").IsA(UsdLux.DistantLight)
        directions[name] = key_direction(stage)
    assert directions["back"] @ to_camera < -0.9
    assert directions["top"][1] > 0.99 and directions["bottom"][1] < -0.99
    assert directions["left"][0] < -0.9 and directions["right"][0] > 0.9
    for a in names:
        for b in names:
            if a < b:
                assert directions[a] @ directions[b] < np.cos(np.radians(20)), (a, b)
    # The dim dome and the groom are in every variant.
    assert stage.GetPrimAtPath("/World/Lights/Dome").IsA(UsdLux.DomeLight)
    assert len(curves_prims(stage)) == 1


# --------------------------------------------------------------------------- examples


@pytest.mark.parametrize("filename", EXAMPLE_FILES)
def test_bundled_examples_are_small_valid_and_up_to_date(filename, tmp_path):
    path = EXAMPLES_DIR / filename
    assert path.exists(), "run: python -m usdhair.groom --all examples/"
    assert path.stat().st_size < 5e6
    stage = Usd.Stage.Open(str(path))
    prims = curves_prims(stage)
    assert prims
    total = sum(len(UsdGeom.BasisCurves(p).GetCurveVertexCountsAttr().Get()) for p in prims)
    assert 200 <= total <= 2000
    for prim in prims:
        assert groom.SCHEMA_API in prim.GetMetadata("apiSchemas").GetAddedOrExplicitItems()
    assert UsdRender.Settings.GetStageRenderSettings(stage)
    # The committed file is what the generator makes today.
    if filename == groom.LOOKDEV_FILE:
        fresh = groom.build_lookdev_stage()
    else:
        fresh = groom.build_groom_stage(groom.EXAMPLES[filename])
    committed = np.asarray(UsdGeom.BasisCurves(prims[0]).GetPointsAttr().Get())
    regenerated = np.asarray(UsdGeom.BasisCurves(curves_prims(fresh)[0]).GetPointsAttr().Get())
    np.testing.assert_array_equal(committed, regenerated)


def test_cli_writes_binary_and_text(tmp_path):
    out = tmp_path / "fur.usdc"
    assert (
        groom.main(["--kind", "furball", "--strands", "64", "--seed", "2", "--segments", "4", "-o", str(out)])
        == 0
    )
    assert out.read_bytes()[:8] == b"PXR-USDC"
    stage = Usd.Stage.Open(str(out))
    curves = UsdGeom.BasisCurves(curves_prims(stage)[0])
    assert len(curves.GetCurveVertexCountsAttr().Get()) == 64
    assert list(curves.ComputeSegmentCounts(TIME))[0] == 4
    product = stage.GetPrimAtPath("/Render/Product")
    assert UsdRender.Product(product).GetProductNameAttr().Get() == "fur.exr"

    assert groom.main(["--all", str(tmp_path / "all")]) == 0
    assert sorted(os.listdir(tmp_path / "all")) == sorted(EXAMPLE_FILES)
    text = (tmp_path / "all" / "straight.usda").read_text()
    assert text.startswith("#usda 1.0")
    with pytest.raises(SystemExit):
        groom.main(["--kind", "straight", "--strands", "0", "-o", str(tmp_path / "x.usda")])


def test_twenty_thousand_strands_are_built():
    # How long it takes is measured by bench/bench_groom.py, not asserted here.
    stage = groom.build_groom_stage("straight", strands=20000, seed=0)
    assert len(UsdGeom.BasisCurves(curves_prims(stage)[0]).GetCurveVertexCountsAttr().Get()) == 20000
