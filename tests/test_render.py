"""End-to-end renders of small stages: AOV algebra, decoupling, sessions, the CLI."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
from conftest import build_sheet_stage

from usdhair.rendering import output
from usdhair.rendering.film import COMPONENTS
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession

SINGLE = ("specular", "transmission", "subspecular", "glints")


def render(stage, **kw):
    kw.setdefault("spp", 4)
    kw.setdefault("validate", False)
    with RenderSession(stage, RenderOptions(**kw)) as session:
        return session.render()


def bent_sheet(**kw):
    kw.setdefault("bend", 1.0)
    kw.setdefault("n_pts", 12)
    kw.setdefault("resolution", (48, 160))
    kw.setdefault("n_curves", 8)
    kw.setdefault("spacing", 0.25)
    kw.setdefault("width", 0.2)
    kw.setdefault("light_dir", (0.0, 0.15, 1.0))
    return build_sheet_stage(**kw)


def test_beauty_is_the_sum_of_the_components_and_alpha_is_coverage():
    for ms in (False, True):
        images = render(build_sheet_stage(ms=ms, head=True))
        total = sum(images[name][..., :3].astype(np.float64) for name in COMPONENTS)
        np.testing.assert_allclose(images["beauty"][..., :3], total, rtol=1e-5, atol=1e-7)
        assert images["beauty"][..., :3].max() > 0
        alpha = images["beauty"][..., 3]
        assert alpha.min() >= 0 and alpha.max() <= 1 and 0.2 < alpha.mean() <= 1.0
        assert np.all(np.isfinite(images["beauty"]))
        assert images["depth"].max() > 0


def peak(images, aov):
    """Brightest radiance over fully covered pixels (partial coverage would dim it)."""
    covered = images["beauty"][..., 3] > 0.999
    return float(images[aov][covered].max())


@pytest.mark.parametrize(
    "column,other",
    [
        ("hair:specular:roughness", 20.0),
        ("hair:subspecular:roughness", 28.0),
        ("hair:transmission:roughness", 12.0),
    ],
)
def test_roughness_moves_width_not_peak_and_leaves_other_aovs_identical(column, other):
    base = render(bent_sheet(ms=False))
    wide = render(bent_sheet(ms=False, look={column: other}))
    aov = {
        "hair:specular:roughness": "specular",
        "hair:subspecular:roughness": "subspecular",
        "hair:transmission:roughness": "transmission",
    }[column]
    peak_base, peak_wide = peak(base, aov), peak(wide, aov)
    assert peak_base > 0
    assert peak_wide == pytest.approx(peak_base, rel=0.05)  # same peak brightness
    assert wide[aov].sum() > base[aov].sum() * 1.2  # but a wider lobe
    untouched = set(SINGLE) - {aov} - ({"glints"} if aov == "subspecular" else set())
    for name in untouched:
        np.testing.assert_array_equal(wide[name], base[name])


@pytest.mark.parametrize("aov", SINGLE)
def test_scale_zero_zeroes_exactly_that_aov(aov):
    base = render(bent_sheet(ms=False))
    off = render(bent_sheet(ms=False, look={f"hair:{aov}:scale": 0.0}))
    assert base[aov].max() > 0
    assert np.all(off[aov] == 0)
    for name in set(SINGLE) - {aov}:
        np.testing.assert_array_equal(off[name], base[name])


def test_same_seed_same_image_other_seed_other_noise():
    stage = build_sheet_stage(ms=False)
    a = render(stage, seed=3)["beauty"]
    b = render(stage, seed=3)["beauty"]
    c = render(stage, seed=4)["beauty"]
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_session_rerenders_a_parameter_edit_without_rebuilding_geometry():
    stage = build_sheet_stage(ms=False)
    with RenderSession(stage, RenderOptions(spp=1, validate=False)) as session:
        first = session.render()
        embree = session.prepared.embree
        stage.GetPrimAtPath("/World/Hair").GetAttribute("hair:specular:scale").Set(0.0)
        second = session.render()
        assert session.syncs["geometry"] == 1 and session.syncs["params"] == 1
        assert session.prepared.embree is embree  # same BVH
        assert first["specular"].max() > 0 and second["specular"].max() == 0
        np.testing.assert_array_equal(first["transmission"], second["transmission"])
        stage.GetPrimAtPath("/World/Hair").GetAttribute("points").Set(
            [
                (p[0], p[1], p[2] + 0.5)
                for p in stage.GetPrimAtPath("/World/Hair").GetAttribute("points").Get()
            ]
        )
        session.render()  # moved points, the same curves: the Embree scene refitted
        assert session.syncs["geometry"] == 1 and session.syncs["refit"] == 1
        assert session.prepared.embree is embree


def run_cli(*args, **kw):
    return subprocess.run(
        [sys.executable, "-m", "usdhair", *map(str, args)], capture_output=True, text=True, **kw
    )


def test_cli_renders_exr_with_layers_preview_and_json(tmp_path, sheet_file):
    out = tmp_path / "out" / "sheet.exr"
    proc = run_cli("render", sheet_file, "-o", out, "--spp", 1, "--json")
    assert proc.returncode == 0, proc.stderr
    summary = json.loads(proc.stdout)
    assert summary["outputs"][0] == str(out)
    assert os.path.exists(out.with_suffix(".png"))
    layers = output.read_exr(out)
    assert {"beauty", "depth", "specular", "transmission", "subspecular", "glints"} <= set(layers)
    meta = output.read_exr_metadata(out)
    assert int(meta["usdhair:spp"]) == 1
    assert {"trace", "shadow", "shade"} <= set(summary["phases"])
    assert summary["camera_rays"] == 48 * 48


def test_cli_aov_option_selects_layers(tmp_path, sheet_file):
    out = tmp_path / "sel.exr"
    proc = run_cli("render", sheet_file, "-o", out, "--spp", 1, "--aov", "specular", "--no-preview")
    assert proc.returncode == 0, proc.stderr
    assert set(output.read_exr(out)) == {"beauty", "depth", "specular"}
    assert not out.with_suffix(".png").exists()


def test_failed_render_leaves_the_previous_output_untouched(tmp_path):
    bad = tmp_path / "bad.usda"
    stage = build_sheet_stage(bad)
    stage.GetPrimAtPath("/World/Hair").GetAttribute("hair:specular:roughness").Set(0.0)
    stage.Save()
    out = tmp_path / "keep.exr"
    out.write_bytes(b"previous good image")
    proc = run_cli("render", bad, "-o", out)
    assert proc.returncode == 1
    assert out.read_bytes() == b"previous good image"
    assert "Traceback" not in proc.stderr and "roughness" in proc.stderr


def test_missing_or_non_usd_stage_is_one_line_exit_2(tmp_path):
    proc = run_cli("render", tmp_path / "nope.usda")
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    junk = tmp_path / "junk.usda"
    junk.write_text("this is not usd")
    proc = run_cli("render", junk)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr
    assert "junk.usda" in proc.stderr


def test_python_api_renders_a_path_or_a_stage(sheet_file):
    import usdhair

    by_path = usdhair.render(str(sheet_file), spp=1, validate=False)
    by_stage = usdhair.render(build_sheet_stage(), spp=1, validate=False)
    np.testing.assert_array_equal(by_path["beauty"], by_stage["beauty"])
    assert by_path.stats["camera_rays"] == 48 * 48


@pytest.mark.parametrize("side", [1.0, -1.0])
def test_physical_highlight_sits_on_the_side_of_the_fiber_facing_the_light(side):
    # One thick vertical fiber seen from +Z, light from +Z rotated toward ±X: the mirror
    # reflection (Chiang's R lobe) is where the surface normal bisects view and light, on
    # the half of the fiber facing the light. A wrong sign of h puts it on the other half.
    stage = build_sheet_stage(
        n_curves=1,
        width=1.0,
        light_dir=(side, 0.0, 1.0),
        ms=False,
        resolution=(64, 64),
        look={
            "hair:model": "physical",
            "hair:physical:roughness": 0.15,
            "hair:physical:spread": 0.15,
            "hair:physical:angularOffset": 0.0,
        },
    )
    spec = render(stage, spp=4)["specular"][..., 0]
    right, left = spec[:, 32:].sum(), spec[:, :32].sum()
    bright, dim = (right, left) if side > 0 else (left, right)
    assert bright > 3 * dim > 0 or (bright > 0 and dim == 0)


def test_cli_path_integrator_checkpoints_and_resumes(tmp_path, sheet_file):
    out, ckpt = tmp_path / "ref.exr", tmp_path / "ref.npz"
    first = run_cli(
        "render",
        sheet_file,
        "-o",
        out,
        "--integrator",
        "path",
        "--spp",
        1,
        "--max-bounces",
        3,
        "--checkpoint",
        ckpt,
        "--no-preview",
        "--json",
    )
    assert first.returncode == 0, first.stderr
    assert ckpt.exists() and json.loads(first.stdout)["camera_rays"] == 48 * 48
    more = run_cli(
        "render",
        sheet_file,
        "-o",
        out,
        "--integrator",
        "path",
        "--spp",
        3,
        "--max-bounces",
        3,
        "--checkpoint",
        ckpt,
        "--resume",
        "--no-preview",
        "--json",
    )
    assert more.returncode == 0, more.stderr
    assert json.loads(more.stdout)["camera_rays"] == 2 * 48 * 48  # only the missing passes
    assert output.read_exr_metadata(out)["usdhair:integrator"] == "path"
    clash = run_cli(
        "render",
        sheet_file,
        "-o",
        out,
        "--integrator",
        "path",
        "--spp",
        4,
        "--max-bounces",
        5,
        "--checkpoint",
        ckpt,
        "--resume",
        "--no-preview",
    )
    assert clash.returncode == 2 and "max_bounces" in clash.stderr and "Traceback" not in clash.stderr
    assert output.read_exr_metadata(out)["usdhair:mis"] == "on"
    no_mis = run_cli(
        "render",
        sheet_file,
        "-o",
        out,
        "--integrator",
        "path",
        "--spp",
        4,
        "--max-bounces",
        3,
        "--checkpoint",
        ckpt,
        "--resume",
        "--no-mis",
        "--no-preview",
    )
    assert no_mis.returncode == 2 and "mis" in no_mis.stderr  # a checkpoint keeps its mode
    dual = run_cli("render", sheet_file, "-o", out, "--no-mis", "--no-preview")
    assert dual.returncode == 2 and "--integrator path" in dual.stderr


def test_frame_selects_time_sampled_parameters_and_points(tmp_path):
    path = tmp_path / "anim.usda"
    stage = build_sheet_stage(path, ms=False)
    hair = stage.GetPrimAtPath("/World/Hair")
    scale = hair.GetAttribute("hair:specular:scale")
    scale.Set(0.0, 1.0)
    scale.Set(0.5, 2.0)
    points = hair.GetAttribute("points")
    rest = points.Get()
    points.Set(rest, 1.0)
    points.Set([(p[0] + 0.6, p[1], p[2]) for p in rest], 2.0)
    stage.Save()
    at1 = usdhair_render(path, time=1.0)
    at2 = usdhair_render(path, time=2.0)
    assert at1["specular"].max() == 0 and at2["specular"].max() > 0
    assert not np.array_equal(at1["beauty"][..., 3], at2["beauty"][..., 3])  # hair moved
    out = tmp_path / "f2.exr"
    proc = run_cli("render", path, "-o", out, "--frame", 2, "--spp", 1, "--no-preview")
    assert proc.returncode == 0, proc.stderr
    assert output.read_exr(out)["specular"].max() > 0


def usdhair_render(path, **kw):
    import usdhair

    kw.setdefault("spp", 1)
    return usdhair.render(str(path), **kw)


def test_skip_invalid_renders_anyway_with_a_warning_per_finding(tmp_path):
    bad = tmp_path / "bad.usda"
    stage = build_sheet_stage(bad, ms=False)
    stage.GetPrimAtPath("/World/Hair").GetAttribute("hair:specular:scale").Set(-2.0)
    stage.Save()
    out = tmp_path / "anyway.exr"
    refused = run_cli("render", bad, "-o", out, "--spp", 1, "--no-preview")
    assert refused.returncode == 1 and not out.exists()
    assert "hair:specular:scale" in refused.stderr
    proc = run_cli("render", bad, "-o", out, "--spp", 1, "--no-preview", "--skip-invalid")
    assert proc.returncode == 0, proc.stderr
    assert "warning" in proc.stderr and "hair:specular:scale" in proc.stderr
    assert output.read_exr(out)["specular"].max() == 0  # clamped to the hard minimum 0


def test_glint_pattern_is_part_of_the_look_not_of_the_seed():
    # Per-strand glint shifts hash the curve with a fixed look seed: another --seed moves
    # the pixel samples, not the glints, so per-strand glint energy stays put.
    look = {"hair:glints:variation": 60.0, "hair:glints:scale": 2.0, "hair:glints:spread": 4.0}
    stage = bent_sheet(ms=False, n_curves=16, spacing=0.12, width=0.1, look=look, light_dir=(0.6, 0.15, 1.0))
    per_strand = []
    for seed in (1, 2):
        glints = render(stage, seed=seed, spp=16)["glints"][..., 0]
        per_strand.append(glints.sum(axis=0))  # columns follow the vertical strands
    a, b = per_strand
    assert a.sum() > 0
    assert np.corrcoef(a, b)[0, 1] > 0.95


def test_render_prints_validation_warnings_and_renders_anyway(tmp_path):
    path = tmp_path / "backward.usda"
    build_sheet_stage(path, look={"hair:glints:scale": 2.0}).Save()  # backward-dominated set
    out = tmp_path / "backward.exr"
    proc = run_cli("render", path, "-o", out, "--spp", 1, "--no-preview", "--ms", "dual")
    assert proc.returncode == 0, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if "DualScatteringFidelity" in line]
    assert len(lines) == 1 and lines[0].startswith("usdhair: warning: validation: ")
    assert "/World/Hair" in lines[0] and out.exists()


def test_ctrl_c_while_the_command_starts_exits_quietly(tmp_path):
    import pathlib
    import signal
    import time

    exe = pathlib.Path(sys.executable).with_name("usdhair")
    example = pathlib.Path(__file__).resolve().parents[1] / "examples" / "straight.usda"
    out = tmp_path / "never.exr"
    proc = subprocess.Popen(
        [str(exe), "render", str(example), "-o", str(out)], stderr=subprocess.PIPE, text=True
    )
    time.sleep(0.2)  # inside `import usdhair` (pxr, numpy, validators)
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert "interrupted" in err and not out.exists()


# --- the integrator protocol and the shading-model registry ------------------------------------
def test_every_curve_is_shaded_by_exactly_one_registered_model():
    from types import SimpleNamespace

    from usdhair.shading import layout as L
    from usdhair.shading import models

    model = np.array([L.MODEL_ARTIST, L.MODEL_ARTIST, L.MODEL_PHYSICAL, L.MODEL_KAJIYA_KAY, 99], np.int32)
    ms = np.zeros((5, L.MS_SIZE), np.float32)
    ms[0, L.MS_ENABLE] = 1.0
    params = SimpleNamespace(model=model, ms=ms)
    claims = np.array([m.claims(params) for m in models.MODELS])
    assert claims.sum(axis=0).tolist() == [1, 1, 1, 1, 0]  # an unknown model id: unshaded
    names = [models.MODELS[i].name for i in claims[:, :4].argmax(axis=0)]
    assert names == ["dual", "artist", "physical", "kajiya"]
    for m in models.MODELS:
        assert set(m.components) <= set(COMPONENTS) and set(m.path.components) <= set(COMPONENTS)
        continues = (m.path.scatter, m.path.sample, m.path.pdf)
        assert all(f is None for f in continues) or all(f is not None for f in continues), m.name


def test_session_render_runs_any_integrator_pass_by_pass(tmp_path):
    from usdhair.integrators.direct import DirectIntegrator

    class Counting(DirectIntegrator):
        name = "counting"

        def __init__(self):
            self.passes = []

        def render_pass(self, prepared, camera_model, film, sample_index, options, stats):
            self.passes.append(sample_index)
            super().render_pass(prepared, camera_model, film, sample_index, options, stats)

        def summary(self, stats):
            return {"integrator": self.name, "passes": len(self.passes)}

    stage = build_sheet_stage(ms=True)
    with RenderSession(stage, RenderOptions(spp=3, validate=False)) as session:
        default = session.render()
        counting = Counting()
        result = session.render(counting)
        with pytest.raises(ValueError, match="cannot continue a checkpointed film"):
            session.render(Counting(), checkpoint=tmp_path / "c.npz")
    assert counting.passes == [0, 1, 2] and result.stats["passes"] == 3
    assert result.stats["integrator"] == "counting" and "integrator" not in default.stats
    for aov in default:
        np.testing.assert_array_equal(result[aov], default[aov])
    assert not (tmp_path / "c.npz").exists()
