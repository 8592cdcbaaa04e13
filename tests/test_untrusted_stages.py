"""Stages are untrusted input (issue 13): output paths, asset paths, guards on opening and
texture reading, non-finite texels, transforms, light ranges, and what a render skips."""

import os
import pathlib
import struct
import subprocess
import sys
import time

import numpy as np
import pytest

import usdhair  # noqa: F401  (registers the schema before any stage work)
from usdhair.errors import SceneError, StageError
from usdhair.usd import guards, textures
from usdhair.usd.scene import extract_scene, open_stage
from usdhair.usd.validation import check_stage, main

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender

REPO = pathlib.Path(__file__).resolve().parent.parent


def basic_stage(path=None):
    stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, "/World/hair")
    curves.CreateTypeAttr("linear")
    curves.CreateCurveVertexCountsAttr([2])
    curves.CreatePointsAttr([(0, 0, 0), (0, 1, 0)])
    curves.CreateWidthsAttr([0.01])
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    camera = UsdGeom.Camera.Define(stage, "/World/cam")
    camera.AddTranslateOp().Set(Gf.Vec3d(0, 0.5, 5))
    UsdLux.DistantLight.Define(stage, "/World/sun")
    return stage


def codes(findings, severity=None):
    return {f.code for f in findings if severity is None or f.severity == severity}


def run_cli(*args, env=None, timeout=120):
    full_env = {**os.environ, **(env or {})}
    return subprocess.run(
        [sys.executable, "-m", "usdhair", *args],
        capture_output=True,
        text=True,
        env=full_env,
        timeout=timeout,
        cwd=REPO,
    )


# --- render products ---------------------------------------------------------------------


def product_stage(tmp_path, name):
    stage = basic_stage(tmp_path / "shot" / "shot.usda")
    settings = UsdRender.Settings.Define(stage, "/Render/settings")
    product = UsdRender.Product.Define(stage, "/Render/beauty")
    product.CreateProductNameAttr(name)
    settings.CreateProductsRel().AddTarget(product.GetPath())
    stage.GetRootLayer().Save()
    return stage


@pytest.mark.parametrize(
    "name, code, severity",
    [
        ("/elsewhere/photo.exr", "AbsoluteProductName", "warning"),
        ("../../x.exr", "ProductOutsideStageFolder", "warning"),
        ("renders/beauty.png", "UnwritableProduct", "error"),
    ],
)
def test_products_outside_the_stage_or_unwritable_are_reported(tmp_path, name, code, severity):
    findings = check_stage(product_stage(tmp_path, name), stock=False)
    found = [f for f in findings if f.code == code]
    assert found and found[0].severity == severity
    assert found[0].prim_path == "/Render/beauty" and found[0].attribute == "productName"
    assert name in found[0].message


def test_a_product_inside_the_stage_folder_is_fine(tmp_path):
    findings = check_stage(product_stage(tmp_path, "renders/beauty.exr"), stock=False)
    assert not codes(findings) & {"AbsoluteProductName", "ProductOutsideStageFolder", "UnwritableProduct"}


# --- asset paths ---------------------------------------------------------------------------


def test_sublayers_leaving_the_stage_folder_are_reported_at_the_chosen_severity(tmp_path):
    outside = tmp_path / "library.usda"
    Sdf.Layer.CreateNew(str(outside)).Save()
    inside = tmp_path / "shot" / "local.usda"
    inside.parent.mkdir()
    Sdf.Layer.CreateNew(str(inside)).Save()
    stage = basic_stage(tmp_path / "shot" / "shot.usda")
    stage.GetRootLayer().subLayerPaths.append("../library.usda")
    stage.GetRootLayer().subLayerPaths.append("./local.usda")
    stage.GetRootLayer().Save()
    found = [f for f in check_stage(stage, stock=False) if f.code == "AssetOutsideStageFolder"]
    assert len(found) == 1 and found[0].severity == "warning"
    assert "../library.usda" in found[0].message
    assert {
        f.severity
        for f in check_stage(stage, stock=False, asset_severity="info")
        if f.code == "AssetOutsideStageFolder"
    } == {"info"}
    # configurable from the command line too; as an error it fails validation
    assert main([str(tmp_path / "shot" / "shot.usda"), "--outside-assets", "error"]) == 1


# --- guards ---------------------------------------------------------------------------------


def token_bomb(path: pathlib.Path) -> pathlib.Path:
    """A valid little .usdc whose TOKENS section claims 2**30 tokens."""
    small = path.with_name("small.usdc")
    stage = Usd.Stage.CreateNew(str(small))
    UsdGeom.Xform.Define(stage, "/World")
    stage.GetRootLayer().Save()
    data = bytearray(small.read_bytes())
    toc = struct.unpack("<q", data[16:24])[0]
    for i in range(struct.unpack("<Q", data[toc : toc + 8])[0]):
        entry = toc + 8 + 32 * i
        if data[entry : entry + 16].rstrip(b"\0") == b"TOKENS":
            start = struct.unpack("<q", data[entry + 16 : entry + 24])[0]
            data[start : start + 8] = struct.pack("<Q", 2**30)
    path.write_bytes(bytes(data))
    return path


def test_a_stage_claiming_a_billion_tokens_trips_the_memory_guard(tmp_path):
    bomb = token_bomb(tmp_path / "bomb.usdc")
    with pytest.raises(StageError, match="USDHAIR_READ_MEMORY") as caught:
        open_stage(bomb)
    assert caught.value.file == str(bomb)
    out = run_cli("validate", str(bomb))
    assert out.returncode == 2 and out.stdout == ""
    assert out.stderr.count("\n") == 1 and "bomb.usdc" in out.stderr and "memory" in out.stderr
    out = run_cli("render", str(bomb), "-o", str(tmp_path / "out.exr"))
    assert out.returncode != 0 and out.stderr.count("\n") == 1 and "bomb.usdc" in out.stderr
    assert not (tmp_path / "out.exr").exists()


def test_a_fan_out_of_references_trips_the_time_guard_with_one_line(tmp_path):
    levels = 26  # 2**26 prim indexes: minutes of composition without the guard
    for i in range(levels):
        refs = (
            f'def "x" (references = @./l{i + 1}.usda@</A>) {{}}\n'
            f'    def "y" (references = @./l{i + 1}.usda@</A>) {{}}'
            if i < levels - 1
            else ""
        )
        (tmp_path / f"l{i}.usda").write_text(
            f'#usda 1.0\n(defaultPrim = "A")\ndef Xform "A" {{\n    {refs}\n}}\n'
        )
    start = time.monotonic()
    out = run_cli("validate", str(tmp_path / "l0.usda"), env={guards.SECONDS_VARIABLE: "1"})
    assert time.monotonic() - start < 30
    assert out.returncode == 2
    assert out.stderr.count("\n") == 1 and "l0.usda" in out.stderr
    assert guards.SECONDS_VARIABLE in out.stderr


def test_guard_settings_come_from_the_environment():
    assert guards.Limits.from_environment({}) == guards.Limits()
    limits = guards.Limits.from_environment({guards.MEMORY_VARIABLE: "512M", guards.SECONDS_VARIABLE: "0"})
    assert limits == guards.Limits(memory=512 * 2**20, seconds=None)
    assert guards.Limits.from_environment({guards.MEMORY_VARIABLE: "0"}).memory is None


# --- dome textures ---------------------------------------------------------------------------


def write_exr(path, width, height, value=(0.5, 0.25, 1.0), nan_at=None):
    import OpenImageIO as oiio

    spec = oiio.ImageSpec(width, height, 3, oiio.FLOAT)
    spec.attribute("compression", "zip")
    out = oiio.ImageOutput.create(str(path))
    assert out.open(str(path), spec)
    rows = 64  # a strip at a time: the test itself must not hold the whole image
    strip = np.empty((rows, width, 3), np.float32)
    strip[:] = value
    for y in range(0, height, rows):
        block = strip[: min(rows, height - y)].copy()
        if nan_at is not None and y <= nan_at[1] < y + rows:
            block[nan_at[1] - y, nan_at[0]] = np.nan
        assert out.write_scanlines(y, y + block.shape[0], 0, block)
    out.close()
    return path


def test_a_wide_texture_is_read_at_the_resolution_a_render_needs(tmp_path):
    path = write_exr(tmp_path / "env.exr", 2048, 1024)
    texture = textures.read_latlong(str(path), width_limit=256)
    assert texture.size == (2048, 1024) and texture.pixels.shape == (128, 256, 3)
    np.testing.assert_allclose(texture.pixels.mean(axis=(0, 1)), (0.5, 0.25, 1.0), rtol=1e-6)
    small = textures.read_latlong(str(write_exr(tmp_path / "small.exr", 64, 32)))
    assert small.pixels.shape == (32, 64, 3)  # below the limit: read as it is


def test_reading_a_huge_constant_texture_stays_small(tmp_path):
    # 8192 x 4096 decodes to 400 MB; read at 1024 wide, the process must stay far below that.
    path = write_exr(tmp_path / "huge.exr", 8192, 4096)
    code = (
        "import resource, usdhair; from usdhair.usd import textures; "
        "before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss; "
        f"t = textures.read_latlong({str(path)!r}); "
        "print(t.pixels.shape, (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - before) // 1024)"
    )
    out = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        check=True,
        env={**os.environ, textures.MAX_WIDTH_VARIABLE: "1024"},
    )
    shape, grown_mb = out.stdout.rsplit(")", 1)
    assert shape + ")" == "(512, 1024, 3)"
    assert int(grown_mb) < 120, out.stdout


def dome_stage(tmp_path, texture):
    stage = basic_stage(tmp_path / "dome.usda")
    dome = UsdLux.DomeLight.Define(stage, "/World/dome")
    dome.CreateTextureFileAttr(Sdf.AssetPath(texture.name))
    stage.GetRootLayer().Save()
    return stage


def test_a_non_finite_texel_is_an_error_naming_the_texture(tmp_path):
    texture = write_exr(tmp_path / "env_nan.exr", 64, 32, nan_at=(5, 7))
    findings = check_stage(dome_stage(tmp_path, texture), stock=False)
    found = [f for f in findings if f.code == "NonFiniteTexels"]
    assert found and found[0].severity == "error" and "env_nan.exr" in found[0].message
    assert found[0].prim_path == "/World/dome"
    assert textures.read_latlong(str(texture)).pixels.sum() > 0  # read as 0, not NaN
    from usdhair.usd.validation import prims_to_skip

    assert "/World/dome" not in prims_to_skip(findings)  # --skip-invalid keeps the dome lit


# --- transforms --------------------------------------------------------------------------------


def test_a_nan_translate_is_an_error_naming_the_prim_and_op():
    stage = basic_stage()
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/hair")).AddTranslateOp().Set(Gf.Vec3d(float("nan"), 0, 0))
    found = [f for f in check_stage(stage, stock=False) if f.code == "NonFiniteTransform"]
    assert found and found[0].prim_path == "/World/hair"
    assert found[0].attribute == "xformOp:translate"
    with pytest.raises(SceneError) as caught:
        extract_scene(stage)
    assert (caught.value.prim, caught.value.attribute) == ("/World/hair", "xformOp:translate")


def test_a_camera_of_scale_zero_is_an_error():
    stage = basic_stage()
    UsdGeom.Xformable(stage.GetPrimAtPath("/World/cam")).AddScaleOp().Set(Gf.Vec3f(0, 0, 0))
    found = [f for f in check_stage(stage, stock=False) if f.code == "SingularTransform"]
    assert found and found[0].prim_path == "/World/cam" and found[0].attribute == "xformOp:scale"
    with pytest.raises(SceneError, match="singular"):
        extract_scene(stage)


def test_a_singular_group_above_the_hair_is_an_error():
    stage = basic_stage()
    UsdGeom.Xformable(stage.GetPrimAtPath("/World")).AddScaleOp().Set(Gf.Vec3f(1, 0, 1))
    found = [f for f in check_stage(stage, stock=False) if f.code == "SingularTransform"]
    assert {f.prim_path for f in found} == {"/World"}


# --- lights ------------------------------------------------------------------------------------


@pytest.mark.parametrize("angle", [360.0, 1e30, -1.0])
def test_a_distant_light_angle_outside_0_to_180_is_an_error(angle):
    stage = basic_stage()
    UsdLux.DistantLight(stage.GetPrimAtPath("/World/sun")).CreateAngleAttr(angle)
    found = [f for f in check_stage(stage, stock=False) if f.code == "LightValueOutOfRange"]
    assert found and found[0].severity == "error" and found[0].attribute == "inputs:angle"
    with pytest.raises(SceneError):
        extract_scene(stage)


def test_180_degrees_is_a_valid_distant_light():
    stage = basic_stage()
    UsdLux.DistantLight(stage.GetPrimAtPath("/World/sun")).CreateAngleAttr(180.0)
    assert not codes(check_stage(stage, stock=False), "error")
    assert extract_scene(stage).lights[0].angle == 180.0


@pytest.mark.parametrize(
    "attribute, value",
    [("inputs:intensity", -1.0), ("inputs:radius", -0.5), ("inputs:exposure", float("inf"))],
)
def test_out_of_range_light_values_are_errors(attribute, value):
    stage = basic_stage()
    UsdLux.SphereLight.Define(stage, "/World/bulb").GetPrim().GetAttribute(attribute).Set(value)
    found = [
        f
        for f in check_stage(stage, stock=False)
        if f.code in ("LightValueOutOfRange", "NonFiniteLightValue")
    ]
    assert found and found[0].prim_path == "/World/bulb" and found[0].attribute == attribute


# --- what a render skips ------------------------------------------------------------------------


def test_validate_says_which_errors_a_render_does_not_stop_for(tmp_path, capsys):
    # No defaultPrim: a stock USD validator's error; usdhair's own checks are clean.
    stage = basic_stage(tmp_path / "nodefault.usda")
    stage.ClearDefaultPrim()
    stage.GetRootLayer().Save()
    findings = check_stage(stage)
    stock = [f for f in findings if f.severity == "error" and not f.validator.startswith("usdhair:")]
    assert stock and not [f for f in findings if f.validator.startswith("usdhair:") and f.severity == "error"]
    assert main([str(tmp_path / "nodefault.usda")]) == 1
    assert "usdhair render does not run" in capsys.readouterr().out
    # ... and the render proceeds: it runs usdhair's checks only.
    assert not check_stage(stage, stock=False, for_render=True)
