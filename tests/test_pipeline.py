"""Pipeline rendering (issue 11): frames, tokens, default time, RenderProducts, settings
choice, cameras, variants, wedges, and the bad values of every new flag."""

import os

import numpy as np
import pytest
from conftest import build_sheet_stage

from usdhair.cli import main
from usdhair.pipeline import frames, sequence, tokens
from usdhair.rendering import output
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession

from pxr import Gf, Sdf, Usd, UsdGeom, UsdRender

FAST = ["--spp", "1", "--resolution", "20x20", "-q", "--no-preview"]


def run(argv, capsys):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


def error_lines(err):
    """The error lines of a failure (argparse prints its usage before its one line)."""
    if err.startswith("usage:"):
        err = err[err.index("\nusdhair") + 1 :]
    return [line for line in err.splitlines() if line.strip()]


def animated_camera_stage(path, start=1, end=3):
    """The sheet with its camera's translate authored only as time samples (z = 10 at
    every frame, x moving): at the default time the op has no value and the camera sits
    at the origin, inside the sheet's plane, seeing nothing."""
    stage = build_sheet_stage(path, resolution=(20, 20))
    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    op = cam.GetOrderedXformOps()[0]
    op.GetAttr().Clear()
    for frame in range(start, end + 1):
        op.Set(Gf.Vec3d(0.25 * (frame - start), 0, 10), frame)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    stage.Save()
    return stage


def animated_points_stage(path, start=1, end=3):
    """The sheet with its hair points only as time samples (the hairs slide sideways)."""
    stage = build_sheet_stage(path, resolution=(20, 20))
    attr = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/Hair")).GetPointsAttr()
    points = np.array(attr.Get(), np.float32)
    attr.Clear()
    for frame in range(start, end + 1):
        moved = points.copy()
        moved[:, 0] += 0.03 * (frame - start)
        attr.Set(moved.tolist(), frame)
    stage.SetStartTimeCode(start)
    stage.SetEndTimeCode(end)
    stage.Save()
    return stage


# -- frame specs and tokens ----------------------------------------------------------------
@pytest.mark.parametrize(
    "spec, expected",
    [
        ("12", [12.0]),
        ("1-4", [1.0, 2.0, 3.0, 4.0]),
        ("1:4", [1.0, 2.0, 3.0, 4.0]),
        ("1:9x4", [1.0, 5.0, 9.0]),
        ("1-10x3", [1.0, 4.0, 7.0, 10.0]),
        ("1,5,10", [1.0, 5.0, 10.0]),
        ("1,3-4,3", [1.0, 3.0, 4.0]),
        ("-2--1", [-2.0, -1.0]),
        ("1.5", [1.5]),
        ("0:1x0.25", [0.0, 0.25, 0.5, 0.75, 1.0]),
    ],
)
def test_frame_specs(spec, expected):
    assert frames.parse_frames(spec) == expected


@pytest.mark.parametrize("spec", ["", "a", "5-1", "1:5x0", "1:5x-1", "1--", "1,,2", "nan", "0-1e9"])
def test_bad_frame_specs(spec):
    with pytest.raises(frames.FrameSpecError):
        frames.parse_frames(spec)


def test_husk_frames():
    assert frames.husk_frames(10, 3, 2) == [10, 12, 14]
    with pytest.raises(frames.FrameSpecError):
        frames.husk_frames(1, 0)
    with pytest.raises(frames.FrameSpecError):
        frames.husk_frames(1, 3, 0)


@pytest.mark.parametrize(
    "name, frame, expected",
    [
        ("a.$F4.exr", 7, "a.0007.exr"),
        ("a.$F.exr", 7, "a.7.exr"),
        ("a.####.exr", 7, "a.0007.exr"),
        ("a.#.exr", 12, "a.12.exr"),
        ("$F3/$F2.exr", 5, "005/05.exr"),
        ("a.$F4.exr", 12.5, "a.0012.5.exr"),
        ("a.$F4.exr", -3, "a.-003.exr"),
        ("a.exr", 3, "a.exr"),
        ("a.$F4.exr", None, "a.$F4.exr"),
    ],
)
def test_token_expansion(name, frame, expected):
    assert tokens.expand(name, frame) == expected


def test_frame_token_detection():
    assert tokens.has_frame_token("x.$F4.exr") and tokens.has_frame_token("x.##.exr")
    assert not tokens.has_frame_token("x.exr") and not tokens.has_frame_token("x.$FOO.exr")


# -- time --------------------------------------------------------------------------------------
def test_session_rerenders_when_the_time_changes(tmp_path):
    stage = animated_camera_stage(tmp_path / "cam.usda")
    with RenderSession(stage, RenderOptions(spp=1, time=1.0)) as session:
        first = session.render()["beauty"]
        session.options.time = 3.0
        third = session.render()["beauty"]
    with RenderSession(Usd.Stage.Open(str(tmp_path / "cam.usda")), RenderOptions(spp=1, time=3.0)) as fresh:
        expected = fresh.render()["beauty"]
    assert not np.array_equal(first, third)
    assert np.array_equal(third, expected)


def test_time_sampled_camera_renders_its_first_frame_without_frame(tmp_path, capsys):
    animated_camera_stage(tmp_path / "cam.usda")
    out = tmp_path / "cam.exr"
    code, _, err = run(["render", tmp_path / "cam.usda", "-o", out, "--spp", 1, "--no-preview"], capsys)
    assert code == 0, err
    assert "startTimeCode 1" in err
    assert output.read_exr(out)["beauty"][..., 3].max() > 0.5  # the sheet is in view
    assert output.read_exr_metadata(out)["usdhair:frame"] == 1.0


def test_time_sampled_groom_renders_its_first_frame_without_frame(tmp_path, capsys):
    animated_points_stage(tmp_path / "pts.usda")
    out = tmp_path / "pts.exr"
    code, _, err = run(["render", tmp_path / "pts.usda", "-o", out, *FAST], capsys)
    assert code == 0, err
    assert output.read_exr(out)["beauty"][..., 3].max() > 0.5


def test_a_stage_without_a_time_range_renders_the_default_time(tmp_path, capsys):
    build_sheet_stage(tmp_path / "s.usda", resolution=(20, 20))
    out = tmp_path / "s.exr"
    code, _, err = run(["render", tmp_path / "s.usda", "-o", out, "--spp", 1, "--no-preview"], capsys)
    assert code == 0, err
    assert "startTimeCode" not in err
    assert output.read_exr_metadata(out)["usdhair:frame"] == "default"


# -- frame ranges --------------------------------------------------------------------------------
@pytest.mark.parametrize(
    "name, frame_args, files",
    [
        ("anim.$F4.exr", ["-f", "1-3"], ["anim.0001.exr", "anim.0002.exr", "anim.0003.exr"]),
        ("anim.##.exr", ["-f", "1:3x2"], ["anim.01.exr", "anim.03.exr"]),
        ("anim.$F.exr", ["-f", "2", "-n", "2"], ["anim.2.exr", "anim.3.exr"]),
    ],
)
def test_a_range_writes_one_file_per_frame(tmp_path, capsys, name, frame_args, files):
    animated_camera_stage(tmp_path / "cam.usda")
    code, _, err = run(
        ["render", tmp_path / "cam.usda", "-o", tmp_path / "out" / name, *frame_args, *FAST], capsys
    )
    assert code == 0, err
    assert sorted(os.listdir(tmp_path / "out")) == files
    for file in files:
        frame = float(file.split(".")[1])
        assert output.read_exr_metadata(tmp_path / "out" / file)["usdhair:frame"] == frame


def test_each_frame_of_a_range_equals_a_render_of_that_frame_alone(tmp_path, capsys):
    animated_points_stage(tmp_path / "pts.usda")
    code, _, err = run(
        ["render", tmp_path / "pts.usda", "-o", tmp_path / "r.$F4.exr", "-f", "1-3", *FAST], capsys
    )
    assert code == 0, err
    code, _, err = run(
        ["render", tmp_path / "pts.usda", "-o", tmp_path / "single.exr", "-f", "3", *FAST], capsys
    )
    assert code == 0, err
    ranged = output.read_exr(tmp_path / "r.0003.exr")
    alone = output.read_exr(tmp_path / "single.exr")
    assert np.array_equal(ranged["beauty"], alone["beauty"])
    assert not np.array_equal(ranged["beauty"], output.read_exr(tmp_path / "r.0001.exr")["beauty"])


def test_skip_existing_renders_only_missing_or_incomplete_frames(tmp_path, capsys):
    animated_camera_stage(tmp_path / "cam.usda")
    argv = ["render", tmp_path / "cam.usda", "-o", tmp_path / "a.$F4.exr", "-f", "1-3", *FAST]
    assert run(argv, capsys)[0] == 0
    done = tmp_path / "a.0001.exr"
    before = done.stat().st_mtime_ns
    (tmp_path / "a.0002.exr").unlink()
    (tmp_path / "a.0003.exr").write_bytes((tmp_path / "a.0001.exr").read_bytes()[:200])  # truncated
    assert not sequence.is_complete_exr(tmp_path / "a.0003.exr")
    code, out, err = run([*argv[:-1], "--json", "--skip-existing"], capsys)
    assert code == 0, err
    assert done.stat().st_mtime_ns == before
    assert sequence.is_complete_exr(tmp_path / "a.0002.exr") and sequence.is_complete_exr(
        tmp_path / "a.0003.exr"
    )
    assert '"skipped": [\n    1.0\n  ]' in out


# -- render settings and products -----------------------------------------------------------------
def two_product_stage(path, second_source="diffuse"):
    stage = build_sheet_stage(path, resolution=(20, 20), head=True)
    settings = UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings"))
    targets = []
    for name, sources in (
        ("hair", ["color", "specular", "transmission"]),
        ("head", ["color", second_source]),
    ):
        product = UsdRender.Product.Define(stage, f"/Render/{name}")
        product.CreateProductNameAttr(str(Sdf.AssetPath(f"{path.parent}/{name}.$F4.exr").path))
        var_paths = []
        for source in sources:
            var = UsdRender.Var.Define(stage, f"/Render/{name}/{source}")
            var.CreateSourceNameAttr(source)
            var_paths.append(var.GetPath())
        product.CreateOrderedVarsRel().SetTargets(var_paths)
        targets.append(product.GetPath())
    settings.CreateProductsRel().SetTargets(targets)
    stage.Save()
    return stage


def test_each_render_product_gets_exactly_its_render_vars(tmp_path, capsys):
    two_product_stage(tmp_path / "p.usda")
    code, _, err = run(["render", tmp_path / "p.usda", "-f", "1", "--spp", "1", "-q", "--no-preview"], capsys)
    assert code == 0, err
    hair = output.read_exr(tmp_path / "hair.0001.exr")
    head = output.read_exr(tmp_path / "head.0001.exr")
    assert sorted(hair) == ["beauty", "depth", "specular", "transmission"]
    assert sorted(head) == ["beauty", "depth", "diffuse"]
    assert np.array_equal(hair["beauty"], head["beauty"])
    assert output.read_exr_metadata(tmp_path / "head.0001.exr")["usdhair:renderProduct"] == "/Render/head"


def test_an_unknown_source_name_is_an_error_naming_the_render_var(tmp_path, capsys):
    two_product_stage(tmp_path / "p.usda", second_source="specularity")
    code, _, err = run(["render", tmp_path / "p.usda", "-f", "1", "--spp", "1", "-q"], capsys)
    assert code == 2
    assert err.count("\n") == 1
    assert "/Render/head/specularity.sourceName: unknown sourceName 'specularity'" in err
    assert "specular" in err.split("known:")[1]
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".exr")]


def test_settings_chooses_the_render_settings_prim(tmp_path, capsys):
    stage = build_sheet_stage(tmp_path / "s.usda", resolution=(20, 20))
    other = UsdRender.Settings.Define(stage, "/Render/Small")
    other.CreateResolutionAttr(Gf.Vec2i(8, 6))
    stage.Save()
    before = (tmp_path / "s.usda").read_bytes()
    out = tmp_path / "small.exr"
    code, _, err = run(
        ["render", tmp_path / "s.usda", "-o", out, "-s", "/Render/Small", "--spp", 1, "-q"], capsys
    )
    assert code == 0, err
    assert output.read_exr(out)["beauty"].shape == (6, 8, 4)
    assert (tmp_path / "s.usda").read_bytes() == before


def test_list_cameras(tmp_path, capsys):
    stage = build_sheet_stage(tmp_path / "s.usda")
    UsdGeom.Camera.Define(stage, "/World/Other")
    stage.Save()
    code, out, _ = run(["render", tmp_path / "s.usda", "--list-cameras"], capsys)
    assert code == 0
    assert out.split() == ["/World/Camera", "/World/Other"]
    assert not [f for f in os.listdir(tmp_path) if f.endswith(".exr")]


def variant_stage(path):
    stage = build_sheet_stage(path, resolution=(20, 20))
    prim = stage.GetPrimAtPath("/World/Hair")
    vset = prim.GetVariantSets().AddVariantSet("look")
    for name, roughness in (("sleek", 2.0), ("frizzy", 25.0)):
        vset.AddVariant(name)
        vset.SetVariantSelection(name)
        with vset.GetVariantEditContext():
            prim.GetAttribute("hair:specular:roughness").Set(roughness)
    vset.SetVariantSelection("sleek")
    stage.Save()
    return stage


def test_variant_selects_without_editing_the_file(tmp_path, capsys):
    variant_stage(tmp_path / "v.usda")
    before = (tmp_path / "v.usda").read_bytes()
    images = {}
    for name in ("sleek", "frizzy"):
        out = tmp_path / f"{name}.exr"
        code, _, err = run(
            ["render", tmp_path / "v.usda", "-o", out, "--variant", f"look={name}", *FAST], capsys
        )
        assert code == 0, err
        images[name] = output.read_exr(out)["specular"]
    assert not np.array_equal(images["sleek"], images["frizzy"])
    assert (tmp_path / "v.usda").read_bytes() == before


# -- wedges ----------------------------------------------------------------------------------------
def test_wedge_writes_one_exr_per_combination_and_a_contact_sheet(tmp_path, capsys):
    build_sheet_stage(tmp_path / "s.usda", resolution=(20, 20))
    before = (tmp_path / "s.usda").read_bytes()
    code, out, err = run(
        [
            "wedge",
            tmp_path / "s.usda",
            "--set",
            "hair:specular:roughness=3,20",
            "--set",
            "hair:specular:scale=0.5,1",
            "-o",
            tmp_path / "w",
            "--spp",
            1,
            "-q",
        ],
        capsys,
    )
    assert code == 0, err
    names = sorted(os.listdir(tmp_path / "w"))
    assert names == ["contact.png", "wedge_000.exr", "wedge_001.exr", "wedge_002.exr", "wedge_003.exr"]
    labels = [output.read_exr_metadata(tmp_path / "w" / n)["usdhair:wedge"] for n in names[1:]]
    assert labels[0] == "hair:specular:roughness=3, hair:specular:scale=0.5"
    assert labels[3] == "hair:specular:roughness=20, hair:specular:scale=1"
    spec = [output.read_exr(tmp_path / "w" / n)["specular"] for n in names[1:]]
    assert not np.array_equal(spec[0], spec[2])
    assert (tmp_path / "s.usda").read_bytes() == before
    import OpenImageIO as oiio

    sheet = oiio.ImageBuf(str(tmp_path / "w" / "contact.png"))
    assert (sheet.spec().width, sheet.spec().height) == (40, 2 * (20 + 18))
    label_band = sheet.get_pixels(oiio.FLOAT)[20:38, :20]
    assert label_band.max() > 0.5  # the label is drawn under the first tile


def test_wedge_zip_pairs_values(tmp_path, capsys):
    build_sheet_stage(tmp_path / "s.usda", resolution=(20, 20))
    code, _, err = run(
        [
            "wedge",
            tmp_path / "s.usda",
            "--set",
            "/World/Hair.hair:specular:roughness=3,20",
            "--set",
            "hair:specular:scale=0.5,1",
            "--zip",
            "-o",
            tmp_path / "w",
            "--spp",
            1,
            "-q",
        ],
        capsys,
    )
    assert code == 0, err
    assert len([n for n in os.listdir(tmp_path / "w") if n.endswith(".exr")]) == 2


def test_wedge_takes_threads_like_render(tmp_path, capsys):
    """-j N on a wedge sets numba's threads as render's does, and the wedges are the same
    images as without it."""
    import numba

    build_sheet_stage(tmp_path / "s.usda", resolution=(20, 20))
    argv = ["wedge", tmp_path / "s.usda", "--set", "hair:specular:roughness=3,20", "--spp", 1, "-q"]
    before = numba.get_num_threads()
    try:
        code, _, err = run([*argv, "-o", tmp_path / "j1", "-j", 1], capsys)
        assert code == 0, err
        assert numba.get_num_threads() == 1
    finally:
        numba.set_num_threads(before)
    code, _, err = run([*argv, "-o", tmp_path / "all"], capsys)
    assert code == 0, err
    for name in ("wedge_000.exr", "wedge_001.exr"):
        a, b = output.read_exr(tmp_path / "j1" / name), output.read_exr(tmp_path / "all" / name)
        assert list(a) == list(b) and all(np.array_equal(a[k], b[k]) for k in a), name


# -- bad values of every new flag: one line, exit 2, nothing written ---------------------------
BAD = [
    ("frame text", ["-f", "abc"], "--frame"),
    ("frame backwards", ["-f", "5-1"], "ends before it starts"),
    ("frame zero step", ["-f", "1:5x0"], "step must be positive"),
    ("count zero", ["-f", "1", "-n", "0"], "at least 1"),
    ("count without start", ["-n", "3"], "need -f START"),
    ("count with a range", ["-f", "1-3", "-n", "3"], "one start frame"),
    ("increment zero", ["-f", "1", "-n", "2", "-i", "0"], "increment must be positive"),
    ("range without token", ["-f", "1-3"], "has no frame token"),
    ("settings missing", ["-s", "/Render/Nope"], "no RenderSettings prim"),
    ("settings relative", ["-s", "Render"], "absolute prim path"),
    ("variant syntax", ["--variant", "look"], "expected SET=NAME"),
    ("variant set missing", ["--variant", "look=sleek"], "no prim has a variant set 'look'"),
    ("workers zero", ["--workers", "0"], "at least 1"),
    ("workers and scheduler", ["--workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "pass one"),
    ("scheduler address", ["--scheduler", "localhost"], "expected tcp://HOST:PORT"),
    ("tiles with path", ["--tiles", "4", "--integrator", "path"], "whole frames only"),
    ("tiles zero", ["--tiles", "0"], "at least 1"),
]


@pytest.mark.parametrize("name, extra, expected", BAD, ids=[case[0] for case in BAD])
def test_bad_pipeline_flag(tmp_path, capsys, name, extra, expected):
    build_sheet_stage(tmp_path / "s.usda", resolution=(20, 20))
    (tmp_path / "out").mkdir()
    code, _, err = run(
        ["render", tmp_path / "s.usda", "-o", tmp_path / "out" / "x.exr", "--spp", 1, "-q", *extra], capsys
    )
    assert code == 2, err
    assert len(error_lines(err)) == 1, err
    assert expected in err, err
    assert "Traceback" not in err
    assert os.listdir(tmp_path / "out") == []


WEDGE_BAD = [
    ("no equals", ["--set", "hair:specular:roughness"], "expected ATTR=v1,v2"),
    ("empty value", ["--set", "hair:specular:roughness=1,"], "an empty value"),
    ("unknown attribute", ["--set", "hair:nope=1,2"], "no prim has attribute 'hair:nope'"),
    ("not a number", ["--set", "hair:specular:roughness=1,abc"], "cannot take 'abc'"),
    ("missing prim", ["--set", "/World/Nope.hair:specular:roughness=1"], "no such prim"),
    (
        "zip lengths",
        ["--set", "hair:specular:roughness=1,2", "--set", "hair:specular:scale=1", "--zip"],
        "same number of values",
    ),
    ("threads zero", ["--set", "hair:specular:roughness=1", "-j", "0"], "at least 1"),
    ("threads too many", ["--set", "hair:specular:roughness=1", "--threads", "100000"], "at most"),
    ("threads text", ["--set", "hair:specular:roughness=1", "-j", "two"], "-j/--threads"),
]


@pytest.mark.parametrize("name, extra, expected", WEDGE_BAD, ids=[case[0] for case in WEDGE_BAD])
def test_bad_wedge_flag(tmp_path, capsys, name, extra, expected):
    build_sheet_stage(tmp_path / "s.usda", resolution=(20, 20))
    code, _, err = run(["wedge", tmp_path / "s.usda", "-o", tmp_path / "w", "--spp", 1, "-q", *extra], capsys)
    assert code == 2, err
    assert len(error_lines(err)) == 1, err
    assert expected in err, err
    assert not (tmp_path / "w").exists() or os.listdir(tmp_path / "w") == []


def test_time_sampled_only_attributes_are_found_when_the_stage_has_no_time_range(tmp_path):
    from usdhair.usd.animation import time_sampled_only

    stage = animated_camera_stage(tmp_path / "cam.usda")
    assert time_sampled_only(stage) == []  # a time range: the first frame is rendered
    stage.GetRootLayer().ClearStartTimeCode()
    stage.GetRootLayer().ClearEndTimeCode()
    found = time_sampled_only(stage)
    assert [(f.prim, f.attribute) for f in found] == [("/World/Camera", "xformOp:translate")]
    assert "no default value" in found[0].message()
    assert time_sampled_only(build_sheet_stage()) == []


def test_validate_warns_about_a_camera_only_time_samples_place(tmp_path):
    from usdhair.usd import validation

    stage = animated_camera_stage(tmp_path / "cam.usda")
    assert not [f for f in validation.check_stage(stage, stock=False) if f.code == "TimeSampledOnly"]
    stage.GetRootLayer().ClearStartTimeCode()
    stage.GetRootLayer().ClearEndTimeCode()
    found = [f for f in validation.check_stage(stage, stock=False) if f.code == "TimeSampledOnly"]
    assert [(f.severity, f.validator, f.prim_path, f.attribute) for f in found] == [
        ("warning", "usdhair:TimeSampledOnly", "/World/Camera", "xformOp:translate")
    ]
