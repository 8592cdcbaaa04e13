"""Bad input from the command line: one clear line naming file / prim / attribute, a
non-zero exit, no traceback, and an existing output left exactly as it was.

Most cases call ``usdhair.cli.main`` in-process (an exception escaping it would be the
traceback a user sees); a few run the real command in a subprocess, including Ctrl-C.
Each stage is a small text stage (four bspline curves, a camera, a distant light), with
one thing broken.
"""

import os
import signal
import subprocess
import sys
import time
import zipfile

import numpy as np
import pytest

from usdhair import cli

GOOD_EXR = b"a good image from an earlier render"
GOOD_PNG = b"its preview"

_POINTS = ", ".join(f"({-0.3 + 0.2 * c}, {-1 + 2 * k / 3}, 0)" for c in range(4) for k in range(4))


def stage_text(
    *,
    counts="[4, 4, 4, 4]",
    points=f"[{_POINTS}]",
    widths="[0.03]",
    hair="",
    curves_type="cubic",
    extra_curve="",
    camera="",
    light="",
    lights="",
    settings="",
    resolution="(12, 12)",
    camera_rel="</World/Camera>",
    layer="",
    world="",
    mesh=None,
):
    mesh_text = ""
    if mesh is not None:
        mesh_points, mesh_indices = mesh
        mesh_text = f"""
    def Mesh "Back"
    {{
        point3f[] points = {mesh_points}
        int[] faceVertexCounts = [4]
        int[] faceVertexIndices = {mesh_indices}
    }}"""
    return f"""#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 0.01
    renderSettingsPrimPath = "/Render/Settings"
    upAxis = "Y"
{layer}
)

def Xform "World" {world}
{{
    def BasisCurves "Hair" (
        prepend apiSchemas = ["HairShadingAPI"]
    )
    {{
        uniform token basis = "bspline"
        uniform token type = "{curves_type}"
        int[] curveVertexCounts = {counts}
        point3f[] points = {points}
        float[] widths = {widths} (
            interpolation = "constant"
        )
        bool hair:multipleScattering:enable = 0
{extra_curve}
{hair}
    }}
{mesh_text}
    def Camera "Camera"
    {{
        float2 clippingRange = (0.1, 100)
        float horizontalAperture = 21.2
        token projection = "orthographic"
        float verticalAperture = 21.2
        double3 xformOp:translate = (0, 0, 10)
        uniform token[] xformOpOrder = ["xformOp:translate"]
{camera}
    }}

    def DistantLight "Key"
    {{
        float inputs:angle = 0
        float inputs:intensity = 2
        quatf xformOp:orient = (0.973249, -0.18380234, 0.13785174, 0)
        uniform token[] xformOpOrder = ["xformOp:orient"]
{light}
    }}
{lights}
}}

def "Render"
{{
    def RenderSettings "Settings"
    {{
        rel camera = {camera_rel}
        uniform int2 resolution = {resolution}
{settings}
    }}
}}
"""


def dome(path):
    return f"""
    def DomeLight "Dome"
    {{
        asset inputs:texture:file = @{path}@
    }}"""


MESH_POINTS = "[(-2, -2, -0.5), (2, -2, -0.5), (2, 2, -0.5), (-2, 2, -0.5)]"
NAN_POINT = _POINTS.replace("(-0.3, -0.33", "(nan, -0.33", 1)
assert NAN_POINT != _POINTS


# (id, stage file name, content, extra CLI args, exit code, substrings the one error line must hold)
# "{stage}" in a substring stands for the stage file's path. Comments mark what was broken
# before the bad-input pass (tb: a traceback; silent: rendered without a word; vague: no
# file / prim / attribute in the message).
STAGE_CASES = [
    ("malformed_usda", "bad.usda", stage_text()[:-30] + "\n{{{ def\n", [], 2, ["{stage}", "cannot open"]),
    ("garbage_usdc", "bad.usdc", b"PXR-USDC" + b"\0" * 30, [], 2, ["{stage}", "cannot open"]),
    ("garbage_usdz", "bad.usdz", b"PK\x03\x04garbage", [], 2, ["{stage}", "cannot open"]),
    ("empty_usdz", "empty.usdz", "ZIP", [], 2, ["{stage}", "cannot open"]),
    ("not_usd", "notes.txt", "hello", [], 2, ["{stage}", "not a USD file"]),
    ("binary_as_usda", "png.usda", b"\x89PNG\r\n\x1a\n" + b"\0" * 40, [], 2, ["{stage}", "not a valid usda"]),
    ("empty_stage", "empty_stage.usda", "#usda 1.0\n", [], 1, ["{stage}", "validation error"]),
    (
        "no_camera",
        "nocam.usda",
        stage_text().replace('def Camera "Camera"', 'def Xform "Camera"'),
        [],
        1,
        ["{stage}", "validation error"],
    ),
    (
        "camera_option_missing",
        "s.usda",
        stage_text(),
        ["--camera", "/World/Nope"],
        2,
        ["{stage}:/World/Nope", "no camera"],
    ),
    (
        "camera_option_not_camera",
        "s.usda",
        stage_text(),
        ["--camera", "/World/Key"],
        2,
        ["{stage}:/World/Key"],
    ),
    # vague: USD's "Ill-formed SdfPath" warning on stderr as well
    (
        "camera_option_bad_path",
        "s.usda",
        stage_text(),
        ["--camera", "not a path!"],
        2,
        ["not an absolute prim path"],
    ),
    (
        "settings_camera_missing",
        "s.usda",
        stage_text(camera_rel="</World/Gone>"),
        [],
        1,
        ["{stage}", "validation error"],
    ),
    # tb: ZeroDivisionError
    (
        "settings_resolution_0",
        "s.usda",
        stage_text(resolution="(0, 0)"),
        [],
        2,
        ["{stage}:/Render/Settings.resolution"],
    ),
    # vague: "negative dimensions are not allowed"
    (
        "settings_resolution_negative",
        "s.usda",
        stage_text(resolution="(-5, 12)"),
        [],
        2,
        ["{stage}:/Render/Settings.resolution"],
    ),
    # tb: MemoryError
    (
        "settings_resolution_huge",
        "s.usda",
        stage_text(resolution="(100000, 100000)"),
        [],
        2,
        ["{stage}:/Render/Settings.resolution"],
    ),
    # tb: ZeroDivisionError
    (
        "settings_pixel_aspect_0",
        "s.usda",
        stage_text(settings="uniform float pixelAspectRatio = 0"),
        [],
        2,
        ["{stage}:/Render/Settings.pixelAspectRatio"],
    ),
    (
        "curve_nan_point",
        "s.usda",
        stage_text(points=f"[{NAN_POINT}]"),
        [],
        1,
        ["{stage}", "validation error"],
    ),
    (
        "curve_counts_mismatch",
        "s.usda",
        stage_text(counts="[4, 4, 4, 5]"),
        [],
        1,
        ["{stage}", "validation error"],
    ),
    (
        "curve_widths_wrong_length",
        "s.usda",
        stage_text(widths="[0.03, 0.02, 0.01]"),
        [],
        1,
        ["validation error"],
    ),
    ("curve_single_point", "s.usda", stage_text(counts="[4, 4, 4, 3, 1]"), [], 1, ["validation error"]),
    # vague: "operands could not be broadcast together"
    ("curve_type_unknown", "s.usda", stage_text(curves_type="wiggly"), [], 2, ["{stage}:/World/Hair.type"]),
    (
        "curve_wrap_unknown",
        "s.usda",
        stage_text(extra_curve='uniform token wrap = "loopy"'),
        [],
        2,
        ["{stage}:/World/Hair.wrap"],
    ),
    (
        "points_time_sampled_only",
        "s.usda",
        stage_text(points="{1: [" + _POINTS + "]}").replace(
            "point3f[] points =", "point3f[] points.timeSamples ="
        ),
        [],
        2,
        ["{stage}:/World/Hair.points", "no points at the default time"],
    ),
    (
        "mesh_index_out_of_range",
        "s.usda",
        stage_text(mesh=(MESH_POINTS, "[0, 1, 2, 7]")),
        [],
        2,
        ["{stage}:/World/Back.faceVertexIndices"],
    ),
    # silent
    (
        "mesh_nan_point",
        "s.usda",
        stage_text(mesh=(MESH_POINTS.replace("(2, -2", "(nan, -2"), "[0, 1, 2, 3]")),
        [],
        2,
        ["{stage}:/World/Back.points", "NaN"],
    ),
    # silent (NaN / negative images); now usdhair:Lights and usdhair:Transforms errors, whose
    # findings name the attribute (tests/test_untrusted_stages.py)
    (
        "light_intensity_nan",
        "s.usda",
        stage_text().replace("float inputs:intensity = 2", "float inputs:intensity = nan"),
        [],
        1,
        ["validation error"],
    ),
    (
        "light_intensity_inf",
        "s.usda",
        stage_text().replace("float inputs:intensity = 2", "float inputs:intensity = inf"),
        [],
        1,
        ["validation error"],
    ),
    (
        "light_intensity_negative",
        "s.usda",
        stage_text().replace("float inputs:intensity = 2", "float inputs:intensity = -3"),
        [],
        1,
        ["validation error"],
    ),
    (
        "light_color_nan",
        "s.usda",
        stage_text(light="color3f inputs:color = (nan, 1, 1)"),
        [],
        1,
        ["validation error"],
    ),
    (
        "light_exposure_overflow",
        "s.usda",
        stage_text(light="float inputs:exposure = 1000"),
        [],
        1,
        ["validation error"],
    ),
    # vague: "could not convert string to float: 'bright'"
    (
        "light_intensity_string",
        "s.usda",
        stage_text().replace("float inputs:intensity = 2", 'string inputs:intensity = "bright"'),
        [],
        2,
        ["{stage}:/World/Key.inputs:intensity", "not a number"],
    ),
    (
        "light_radius_negative",
        "s.usda",
        stage_text(lights='def SphereLight "Bulb"\n{\n float inputs:radius = -1\n}'),
        [],
        1,
        ["validation error"],
    ),
    (
        "dome_texture_missing",
        "s.usda",
        stage_text(lights=dome("./missing.exr")),
        [],
        2,
        ["{stage}:/World/Dome.inputs:texture:file", "not found"],
    ),
    # vague: named only the texture
    (
        "dome_texture_not_an_image",
        "s.usda",
        stage_text(lights=dome("./notimage.exr")),
        [],
        2,
        ["{stage}:/World/Dome.inputs:texture:file", "notimage.exr"],
    ),
    (
        "dome_texture_is_a_directory",
        "s.usda",
        stage_text(lights=dome("./texdir.exr")),
        [],
        2,
        ["{stage}:/World/Dome.inputs:texture:file", "directory"],
    ),
    (
        "hair_string_in_float",
        "s.usda",
        stage_text(hair='string hair:specular:roughness = "rough"'),
        [],
        1,
        ["validation error"],
    ),
    # silent once: int read as a bool, string as a token (now validation's AuthoredType,
    # whose finding names the attribute: tests/test_validate.py)
    (
        "hair_int_in_bool",
        "s.usda",
        stage_text(hair="int hair:multipleScattering:linked = 3"),
        [],
        1,
        ["validation error"],
    ),
    (
        "hair_string_in_token",
        "s.usda",
        stage_text(hair='string hair:model = "physical"'),
        [],
        1,
        ["validation error"],
    ),
    (
        "hair_float_array_in_color",
        "s.usda",
        stage_text(hair="float[] hair:specular:color = [1, 2]"),
        [],
        1,
        ["validation error"],
    ),
    (
        "primvar_wrong_length",
        "s.usda",
        stage_text(hair='float[] primvars:hair:specular:roughness = [1, 2, 3] (interpolation = "uniform")'),
        [],
        1,
        ["validation error"],
    ),
    # tb: ZeroDivisionError (both)
    (
        "camera_focal_length_0",
        "s.usda",
        stage_text().replace(
            'token projection = "orthographic"', 'token projection = "perspective"\nfloat focalLength = 0'
        ),
        [],
        2,
        ["{stage}:/World/Camera.focalLength"],
    ),
    (
        "camera_aperture_0",
        "s.usda",
        stage_text().replace("float verticalAperture = 21.2", "float verticalAperture = 0"),
        [],
        2,
        ["{stage}:/World/Camera.verticalAperture"],
    ),
    # silent (an empty image)
    (
        "camera_clipping_reversed",
        "s.usda",
        stage_text().replace("float2 clippingRange = (0.1, 100)", "float2 clippingRange = (100, 0.1)"),
        [],
        2,
        ["{stage}:/World/Camera.clippingRange"],
    ),
    (
        "camera_transform_nan",
        "s.usda",
        stage_text().replace(
            "double3 xformOp:translate = (0, 0, 10)", "double3 xformOp:translate = (nan, 0, 10)"
        ),
        [],
        1,
        ["validation error"],
    ),
    # silent: the content of the layer is simply missing from the image
    (
        "sublayer_missing",
        "s.usda",
        stage_text(layer="subLayers = [@./missing_layer.usda@]"),
        [],
        2,
        ["{stage}", "missing_layer.usda"],
    ),
    (
        "reference_missing",
        "s.usda",
        stage_text(world="(references = @./missing_ref.usda@)"),
        [],
        2,
        ["{stage}", "missing_ref.usda"],
    ),
]

OPTION_CASES = [
    ("frame_nan", ["--frame", "nan"], 2, ["--frame"]),  # silent
    ("resolution_0x0", ["--resolution", "0x0"], 2, ["--resolution"]),
    ("resolution_huge", ["--resolution", "100000x100000"], 2, ["--resolution"]),
    ("resolution_malformed", ["--resolution", "10x10x10"], 2, ["--resolution"]),
    ("spp_0", ["--spp", "0"], 2, ["--spp"]),
    ("spp_negative", ["--spp=-3"], 2, ["--spp"]),
    ("seed_negative", ["--seed=-1"], 2, ["--seed"]),  # vague
    ("seed_huge", ["--seed", str(10**30)], 2, ["--seed"]),  # tb: std::bad_cast
    ("rr_start_negative", ["--integrator", "path", "--rr-start=-5"], 2, ["--rr-start"]),  # vague
    (
        "checkpoint_every_negative",
        ["--integrator", "path", "--checkpoint", "{tmp}/c.npz", "--checkpoint-every=-1"],
        2,
        ["--checkpoint-every"],
    ),  # silent
    ("aov_unknown", ["--aov", "specular,bogus"], 2, ["--aov", "bogus"]),  # silent
    ("checkpoint_with_dual", ["--checkpoint", "{tmp}/c.npz", "--resume"], 2, ["--integrator path"]),  # silent
    ("resume_without_checkpoint", ["--integrator", "path", "--resume"], 2, ["--checkpoint"]),
    ("output_jpg", ["-o", "{tmp}/out/x.jpg"], 2, ["{tmp}/out/x.jpg", ".exr"]),  # silent: EXR bytes in a .jpg
    ("output_no_extension", ["-o", "{tmp}/out/x"], 2, ["{tmp}/out/x", ".exr"]),
    ("output_is_directory", ["-o", "{tmp}/out/dir.exr"], 2, ["{tmp}/out/dir.exr", "directory"]),  # tb
    ("output_under_a_file", ["-o", "{tmp}/out/afile/x.exr"], 2, ["{tmp}/out/afile", "is a file"]),  # tb
    (
        "output_preview_is_directory",
        ["-o", "{tmp}/out/pdir.exr"],
        2,
        ["{tmp}/out/pdir.png", "directory"],
    ),  # tb, EXR lost
    (
        "output_unwritable_place",
        ["-o", "/proc/usdhair-no-such-dir/out.exr"],
        2,
        ["/proc/usdhair-no-such-dir/out.exr"],
    ),  # tb
]

CHECKPOINT_CASES = [  # --resume from a file that is not a checkpoint: tb (BadZipFile, KeyError) or vague
    ("truncated", lambda good: good[: len(good) // 2]),
    ("foreign_npz", None),
    ("text", lambda good: b"garbage"),
    ("empty", lambda good: b""),  # np.load raises EOFError
]


def run(argv, capsys):
    """Run the command in-process: (exit code, stdout, stderr)."""
    try:
        code = cli.main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def error_line(err):
    """The one line a failure prints (argparse prints its usage first)."""
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith("usdhair: warning")]
    assert lines, "nothing on stderr"
    assert "Traceback" not in err
    return lines[-1]


@pytest.fixture
def outputs(tmp_path):
    """An output directory holding a 'good' render (out/good.exr + .png), and the things
    the option cases point at."""
    out = tmp_path / "out"
    out.mkdir()
    (out / "good.exr").write_bytes(GOOD_EXR)
    (out / "good.png").write_bytes(GOOD_PNG)
    (out / "dir.exr").mkdir()
    (out / "pdir.exr").write_bytes(GOOD_EXR)
    (out / "pdir.png").mkdir()
    (out / "afile").write_text("x")
    (tmp_path / "notimage.exr").write_text("not an image\n")
    (tmp_path / "texdir.exr").mkdir()
    return out


def assert_untouched(out):
    assert (out / "good.exr").read_bytes() == GOOD_EXR
    assert (out / "good.png").read_bytes() == GOOD_PNG
    assert (out / "pdir.exr").read_bytes() == GOOD_EXR
    leftovers = [name for name in os.listdir(out) if name.startswith(".")]
    assert not leftovers, leftovers


def write_stage(tmp_path, name, content):
    path = tmp_path / name
    if content == "ZIP":
        zipfile.ZipFile(path, "w").close()
    elif isinstance(content, bytes):
        path.write_bytes(content)
    else:
        path.write_text(content)
    return path


@pytest.mark.parametrize(
    "name, file_name, content, extra, code, expected", STAGE_CASES, ids=[case[0] for case in STAGE_CASES]
)
def test_bad_stage(tmp_path, outputs, capsys, name, file_name, content, extra, code, expected):
    stage = write_stage(tmp_path, file_name, content)
    got, _, err = run(["render", stage, "-o", outputs / "good.exr", "--spp", 1, "-q", *extra], capsys)
    line = error_line(err)
    assert got == code, err
    assert line.startswith("usdhair:"), line
    for text in expected:
        assert text.format(stage=stage) in line, line
    if code == 2:  # one line, nothing else (validation failures list their findings first)
        assert len([x for x in err.splitlines() if not x.startswith("usdhair: warning")]) == 1, err
    assert_untouched(outputs)
    # usdhair validate never crashes on it either (it reports, or says it cannot open).
    got, _, err = run(["validate", stage], capsys)
    assert got in (0, 1, 2) and "Traceback" not in err


@pytest.mark.parametrize("name, extra, code, expected", OPTION_CASES, ids=[case[0] for case in OPTION_CASES])
def test_bad_option(tmp_path, outputs, capsys, name, extra, code, expected):
    stage = write_stage(tmp_path, "s.usda", stage_text())
    extra = [str(a).format(tmp=tmp_path) for a in extra]
    argv = ["render", stage, "--spp", 1, "-q", *extra]
    if "-o" not in extra:
        argv += ["-o", outputs / "good.exr"]
    got, _, err = run(argv, capsys)
    line = error_line(err)
    assert got == code, err
    for text in expected:
        assert text.format(tmp=tmp_path) in line, line
    assert_untouched(outputs)


@pytest.fixture(scope="module")
def good_checkpoint(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ckpt")
    stage = write_stage(tmp, "s.usda", stage_text())
    assert (
        cli.main(
            [
                "render",
                str(stage),
                "-o",
                str(tmp / "x.exr"),
                "--spp",
                "1",
                "-q",
                "--no-preview",
                "--integrator",
                "path",
                "--checkpoint",
                str(tmp / "good.npz"),
            ]
        )
        == 0
    )
    return (tmp / "good.npz").read_bytes()


@pytest.mark.parametrize("kind, make", CHECKPOINT_CASES, ids=[case[0] for case in CHECKPOINT_CASES])
def test_resume_from_garbage_checkpoint(tmp_path, outputs, capsys, good_checkpoint, kind, make):
    stage = write_stage(tmp_path, "s.usda", stage_text())
    checkpoint = tmp_path / "ck.npz"
    if make is None:
        np.savez(checkpoint, a=np.arange(3))
    else:
        checkpoint.write_bytes(make(good_checkpoint))
    before = checkpoint.read_bytes()
    got, _, err = run(
        [
            "render",
            stage,
            "-o",
            outputs / "good.exr",
            "--spp",
            2,
            "-q",
            "--integrator",
            "path",
            "--checkpoint",
            checkpoint,
            "--resume",
        ],
        capsys,
    )
    line = error_line(err)
    assert got == 2 and f"{checkpoint}: not a usdhair checkpoint" in line, err
    assert checkpoint.read_bytes() == before  # kept for the user to look at
    assert_untouched(outputs)


def test_checkpoint_into_a_new_directory(tmp_path, capsys):
    """Like -o, --checkpoint creates its directory (was: a FileNotFoundError traceback
    after the whole render)."""
    stage = write_stage(tmp_path, "s.usda", stage_text())
    checkpoint = tmp_path / "new" / "dir" / "ck.npz"
    got, _, err = run(
        [
            "render",
            stage,
            "-o",
            tmp_path / "x.exr",
            "--spp",
            1,
            "-q",
            "--no-preview",
            "--integrator",
            "path",
            "--checkpoint",
            checkpoint,
        ],
        capsys,
    )
    assert got == 0, err
    assert checkpoint.exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only directories")
def test_output_into_read_only_directory(tmp_path, outputs, capsys):
    stage = write_stage(tmp_path, "s.usda", stage_text())
    outputs.chmod(0o555)
    try:
        got, _, err = run(["render", stage, "-o", outputs / "good.exr", "--spp", 1, "-q"], capsys)
    finally:
        outputs.chmod(0o755)
    assert got == 2 and "not writable" in error_line(err)
    assert_untouched(outputs)


def _command(*args):
    return [sys.executable, "-m", "usdhair", *map(str, args)]


def test_subprocess_bad_input_is_one_line(tmp_path):
    """The real command: a stage that used to end in a ZeroDivisionError traceback."""
    stage = write_stage(tmp_path, "s.usda", stage_text(resolution="(0, 0)"))
    proc = subprocess.run(_command("render", stage, "-o", tmp_path / "x.exr"), capture_output=True, text=True)
    assert proc.returncode == 2
    assert proc.stderr.strip().count("\n") == 0 and "Traceback" not in proc.stderr, proc.stderr
    assert f"{stage}:/Render/Settings.resolution" in proc.stderr
    assert not os.path.exists(tmp_path / "x.exr")


def test_ctrl_c_during_render_keeps_the_old_output(tmp_path):
    stage = write_stage(tmp_path, "s.usda", stage_text())
    out = tmp_path / "out.exr"
    out.write_bytes(GOOD_EXR)
    (tmp_path / "out.png").write_bytes(GOOD_PNG)
    proc = subprocess.Popen(
        _command("render", stage, "-o", out, "--spp", 100000, "--resolution", "64x64", "-q"),
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    # After the imports (a Ctrl-C during `import usdhair` is outside the command's reach).
    time.sleep(3.0)
    assert proc.poll() is None, proc.communicate()
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err and "interrupted" in err, err
    assert out.read_bytes() == GOOD_EXR and (tmp_path / "out.png").read_bytes() == GOOD_PNG
    assert sorted(os.listdir(tmp_path)) == ["out.exr", "out.png", "s.usda"]


def _a_compiler_that_turns_ctrl_c_into_an_error(*_args, **_kwargs):
    """What numba's compiler did in CI: a Ctrl-C in the middle of a compile is swallowed there,
    and the compile then fails with another error ("no compiled object yet")."""
    try:
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(1.0)  # the handler runs here
    except KeyboardInterrupt:
        pass
    raise RuntimeError("no compiled object yet for <Library '_primary_kernel'>")


@pytest.mark.parametrize("frames", [None, "1-2"])
def test_ctrl_c_that_a_library_turns_into_another_error_is_still_an_interrupt(
    tmp_path, outputs, monkeypatch, capsys, frames
):
    from usdhair.rendering.session import RenderSession

    stage = write_stage(tmp_path, "s.usda", stage_text())
    monkeypatch.setattr(RenderSession, "render", _a_compiler_that_turns_ctrl_c_into_an_error)
    target = outputs / ("frame.####.exr" if frames else "good.exr")
    extra = ["-f", frames] if frames else []
    got, _, err = run(["render", stage, "-o", target, "--spp", 1, "-q", *extra], capsys)
    assert got == 130 and "interrupted" in error_line(err), err
    assert_untouched(outputs)
    # The Ctrl-C belonged to that command: the next one's errors are its own again.
    monkeypatch.setattr(RenderSession, "render", lambda *a, **k: 1 / 0)
    with pytest.raises(ZeroDivisionError):
        cli.main(["render", str(stage), "-o", str(outputs / "good.exr"), "--spp", "1", "-q"])


def test_a_failed_png_publish_rolls_the_exr_back(tmp_path, monkeypatch, capsys):
    # Review: the EXR used to stay replaced when the PNG rename failed after it.
    import usdhair.cli as cli

    stage = write_stage(tmp_path, "s.usda", stage_text())
    out, png = tmp_path / "shot.exr", tmp_path / "shot.png"
    out.write_bytes(b"old exr")
    png.write_bytes(b"old png")
    real_replace = os.replace

    def replace(src, dst):
        if os.fspath(dst) == str(png):
            raise PermissionError(13, "Permission denied")
        return real_replace(src, dst)

    monkeypatch.setattr(os, "replace", replace)  # the module publish.py renames with
    code = cli.main(["render", str(stage), "-o", str(out), "--spp", "1", "-q"])
    err = capsys.readouterr().err
    assert code == 2 and "nothing was published" in err, err
    assert out.read_bytes() == b"old exr" and png.read_bytes() == b"old png"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s.usda", "shot.exr", "shot.png"]


PERSPECTIVE = 'token projection = "perspective"\n        float focalLength = 50'

# Valid stages a production user authors, that a too-eager check once refused (review).
GOOD_CASES = [
    (
        "huge_final_with_a_preview_resolution",
        stage_text(resolution="(8192, 8192)"),
        ["--resolution", "16x16"],
    ),
    (
        "perspective_near_0",
        stage_text()
        .replace('token projection = "orthographic"', PERSPECTIVE)
        .replace("(0.1, 100)", "(0, 100)"),
        [],
    ),
    ("far_at_infinity", stage_text().replace("(0.1, 100)", "(0.1, inf)"), []),
    (
        "missing_asset_on_an_inactive_prim",
        stage_text(
            lights="""
    def Xform "Switched" (
        active = false
        prepend references = @./not_here.usda@
    )
    {
    }"""
        ),
        [],
    ),
]


@pytest.mark.parametrize("name, content, extra", GOOD_CASES, ids=[case[0] for case in GOOD_CASES])
def test_valid_stages_still_render_and_validate(tmp_path, capsys, name, content, extra):
    stage = write_stage(tmp_path, "s.usda", content)
    out = tmp_path / "out.exr"
    code, _, err = run(["render", stage, "-o", out, "--spp", 1, "-q", "--no-preview", *extra], capsys)
    assert code == 0 and out.exists(), err
    from usdhair.usd.validation import check_stage

    from pxr import Usd

    findings = [f for f in check_stage(Usd.Stage.Open(str(stage)), stock=False) if f.severity == "error"]
    assert findings == [], findings


def test_validate_refuses_the_corrupt_dome_texture_render_refuses(tmp_path, capsys):
    (tmp_path / "env.exr").write_text("garbage")
    stage = write_stage(tmp_path, "s.usda", stage_text(lights=dome("./env.exr")))
    code, _, err = run(["render", stage, "-o", tmp_path / "o.exr", "--spp", 1, "-q"], capsys)
    assert code == 2 and "dome texture" in err
    code, out, err = run(["validate", stage], capsys)
    assert code == 1 and "usdhair:SceneReadable" in out and "dome texture" in out, out + err


def test_a_render_product_path_that_cannot_be_written_is_refused_before_rendering(tmp_path, capsys):
    (tmp_path / "afile").write_text("not a directory")
    text = stage_text(settings="        rel products = </Render/Product>").replace(
        """def "Render"
{""",
        f'''def "Render"
{{
    def RenderProduct "Product"
    {{
        token productName = "{tmp_path}/afile/shot.exr"
    }}''',
    )
    stage = write_stage(tmp_path, "s.usda", text)
    start = time.perf_counter()
    code, _, err = run(["render", stage, "--spp", 100000, "-q"], capsys)  # would take minutes
    assert code == 2 and "afile" in err, err
    assert time.perf_counter() - start < 30
