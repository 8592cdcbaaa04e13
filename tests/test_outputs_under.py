"""--outputs-under DIR and $USDHAIR_OUTPUTS_UNDER (issue 13, "Stages are untrusted input"):
an output that would land outside DIR, once ``..`` and symlinks are resolved, is one error
line, exit code 2, before anything is written; a relative productName writes under the
stage's folder, wherever the render runs from."""

import os

import pytest
from conftest import build_sheet_stage

from usdhair.cli import main
from usdhair.pipeline import confinement

from pxr import UsdRender

FAST = ["--spp", "1", "--resolution", "16x16", "-q", "--no-preview"]


def run(argv, capsys):
    try:
        code = main([str(a) for a in argv])
    except SystemExit as exit_:  # argparse errors
        code = exit_.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(autouse=True)
def no_root_from_the_environment(monkeypatch):
    monkeypatch.delenv(confinement.ENV, raising=False)


def shot(tmp_path, product_name):
    """``tmp_path/shot/shot.usda`` with one RenderProduct named ``product_name``."""
    path = tmp_path / "shot" / "shot.usda"
    path.parent.mkdir()
    stage = build_sheet_stage(path, resolution=(16, 16), n_curves=4, n_pts=4)
    product = UsdRender.Product.Define(stage, "/Render/beauty")
    product.CreateProductNameAttr(product_name)
    UsdRender.Settings(stage.GetPrimAtPath("/Render/Settings")).CreateProductsRel().AddTarget(
        product.GetPath()
    )
    stage.Save()
    return path


def files_under(folder):
    return sorted(os.path.relpath(os.path.join(d, f), folder) for d, _, fs in os.walk(folder) for f in fs)


def refused(code, err, *words):
    lines = [line for line in err.splitlines() if line.strip()]
    assert code == 2, err
    assert len(lines) == 1 and lines[0].startswith("usdhair: error: "), err
    for word in words:
        assert str(word) in lines[0], (word, lines[0])


def test_a_product_inside_dir_renders(tmp_path, capsys, monkeypatch):
    stage = shot(tmp_path, "renders/beauty.exr")
    monkeypatch.chdir(tmp_path)  # not the stage's folder: relative names still go there
    code, _, err = run(["render", stage, *FAST, "--outputs-under", tmp_path / "shot"], capsys)
    assert code == 0, err
    assert (tmp_path / "shot" / "renders" / "beauty.exr").is_file()
    assert not (tmp_path / "renders").exists()


def test_an_absolute_product_outside_dir_is_refused(tmp_path, capsys):
    stage = shot(tmp_path, str(tmp_path / "elsewhere" / "photo.exr"))
    code, _, err = run(["render", stage, *FAST, "--outputs-under", tmp_path / "shot"], capsys)
    refused(
        code, err, "/Render/beauty", "productName", tmp_path / "elsewhere" / "photo.exr", tmp_path / "shot"
    )
    assert not (tmp_path / "elsewhere").exists()  # its directory was not even created


def test_a_dotdot_product_escaping_dir_is_refused(tmp_path, capsys):
    stage = shot(tmp_path, "../../x.exr")
    code, _, err = run(["render", stage, *FAST, "--outputs-under", tmp_path / "shot"], capsys)
    refused(code, err, "/Render/beauty", "'../../x.exr'", "--outputs-under")
    assert not (tmp_path.parent / "x.exr").exists()


def test_a_product_through_a_symlink_out_of_dir_is_refused(tmp_path, capsys):
    stage = shot(tmp_path, "renders/beauty.exr")
    outside = tmp_path / "outside"
    outside.mkdir()
    (tmp_path / "shot" / "renders").symlink_to(outside, target_is_directory=True)
    code, _, err = run(["render", stage, *FAST, "--outputs-under", tmp_path / "shot"], capsys)
    refused(code, err, "/Render/beauty", "renders/beauty.exr", outside / "beauty.exr")
    assert files_under(outside) == []  # no probe file, no temporary


def test_a_symlinked_file_pointing_out_of_dir_is_refused(tmp_path, capsys):
    stage = shot(tmp_path, "beauty.exr")
    (tmp_path / "photo.exr").write_bytes(b"a good image")
    (tmp_path / "shot" / "beauty.exr").symlink_to(tmp_path / "photo.exr")
    code, _, err = run(["render", stage, *FAST, "--outputs-under", tmp_path / "shot"], capsys)
    refused(code, err, "/Render/beauty", tmp_path / "photo.exr")
    assert (tmp_path / "photo.exr").read_bytes() == b"a good image"


def test_the_environment_variable_refuses_o_outside(tmp_path, capsys, monkeypatch):
    stage = shot(tmp_path, "renders/beauty.exr")
    monkeypatch.setenv(confinement.ENV, str(tmp_path / "shot"))
    out = tmp_path / "out" / "x.exr"
    code, _, err = run(["render", stage, *FAST, "-o", out], capsys)
    refused(code, err, f"-o '{out}'", f"{confinement.ENV}={tmp_path / 'shot'}")
    assert not out.parent.exists()


def test_the_environment_variable_refuses_a_checkpoint_outside(tmp_path, capsys, monkeypatch):
    stage = shot(tmp_path, "renders/beauty.exr")
    monkeypatch.setenv(confinement.ENV, str(tmp_path / "shot"))
    checkpoint = tmp_path / "ck" / "film.npz"
    code, _, err = run(["render", stage, *FAST, "--integrator", "path", "--checkpoint", checkpoint], capsys)
    refused(code, err, "--checkpoint", confinement.ENV)
    assert not checkpoint.parent.exists()


def test_the_flag_wins_over_the_environment_variable(tmp_path, capsys, monkeypatch):
    stage = shot(tmp_path, "renders/beauty.exr")
    (tmp_path / "farm").mkdir()
    monkeypatch.setenv(confinement.ENV, str(tmp_path / "farm"))  # would refuse the product
    code, _, err = run(["render", stage, *FAST, "--outputs-under", tmp_path / "shot"], capsys)
    assert code == 0, err
    assert (tmp_path / "shot" / "renders" / "beauty.exr").is_file()
    # ... and the other way round: the variable would allow it, the flag refuses it
    monkeypatch.setenv(confinement.ENV, str(tmp_path))
    code, _, err = run(["render", stage, *FAST, "--outputs-under", tmp_path / "farm"], capsys)
    refused(code, err, "--outputs-under", tmp_path / "farm")


def test_wedge_outputs_outside_dir_are_refused(tmp_path, capsys):
    stage = shot(tmp_path, "renders/beauty.exr")
    out = tmp_path / "wedges"
    argv = ["wedge", stage, "--set", "hair:specular:roughness=3,20", "-o", out, "--spp", 1, "-q"]
    code, _, err = run([*argv, "--outputs-under", tmp_path / "shot"], capsys)
    refused(code, err, f"-o '{out}'", tmp_path / "shot")
    assert not out.exists()


@pytest.mark.parametrize("flag", [True, False])
def test_a_root_that_is_not_a_directory_is_a_usage_error(tmp_path, capsys, monkeypatch, flag):
    stage = shot(tmp_path, "renders/beauty.exr")
    missing = tmp_path / "no" / "such"
    if flag:
        argv = ["render", stage, *FAST, "--outputs-under", missing]
    else:
        monkeypatch.setenv(confinement.ENV, str(missing))
        argv = ["render", stage, *FAST]
    code, _, err = run(argv, capsys)
    refused(code, err, missing, "not an existing directory")
    assert not (tmp_path / "shot" / "renders").exists()


def test_lands_inside_resolves_dotdot_and_symlinks(tmp_path):
    (tmp_path / "root").mkdir()
    (tmp_path / "root" / "link").symlink_to(tmp_path, target_is_directory=True)
    root = confinement.root_from(str(tmp_path / "root"), environ={})
    assert confinement.lands_inside(root, str(tmp_path / "root" / "a" / "b.exr"))
    assert confinement.lands_inside(root, str(tmp_path / "root" / "a" / ".." / "b.exr"))
    assert not confinement.lands_inside(root, str(tmp_path / "root" / ".." / "b.exr"))
    assert not confinement.lands_inside(root, str(tmp_path / "root" / "link" / "b.exr"))
    assert not confinement.lands_inside(
        root, str(tmp_path / "rootless" / "b.exr")
    )  # a prefix is not a parent
    assert confinement.root_from(None, environ={}) is None
    assert confinement.root_from(None, environ={confinement.ENV: ""}) is None


def test_a_farm_render_is_refused_before_the_cluster_starts(tmp_path, capsys):
    pytest.importorskip("distributed")
    stage = shot(tmp_path, str(tmp_path / "elsewhere" / "photo.exr"))
    argv = ["render", stage, *FAST, "--workers", 1, "--tiles", 2, "--outputs-under", tmp_path / "shot"]
    code, _, err = run(argv, capsys)
    refused(code, err, "/Render/beauty", "productName", tmp_path / "shot")
    assert not (tmp_path / "elsewhere").exists()


def test_turntable_frames_outside_the_variable_are_refused(tmp_path, capsys, monkeypatch):
    stage = shot(tmp_path, "renders/beauty.exr")
    monkeypatch.setenv(confinement.ENV, str(tmp_path / "shot"))
    frames = tmp_path / "tt.####.png"
    code, _, err = run(
        ["turntable", stage, "--frames", 2, "--spp", 1, "--width", 16, "-o", frames, "-q"], capsys
    )
    refused(code, err, "-o", confinement.ENV)
    assert list(tmp_path.glob("tt.*")) == []
