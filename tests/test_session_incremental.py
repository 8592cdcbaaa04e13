"""The incremental session (issue 12): each kind of edit does only its work, and the image
equals a from-scratch render of the edited stage, bit for bit (same seed and spp)."""

import dataclasses

import numpy as np
import pytest
from conftest import build_sheet_stage

from usdhair.errors import SceneError, ValidationFailed
from usdhair.rendering import changes
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import SYNC_KINDS, RenderSession

from pxr import Gf, Sdf, UsdGeom, UsdLux

HAIR = "/World/Hair"
KEY = "/World/Key"
CAMERA = "/World/Camera"


def _fresh(stage, **options):
    """The from-scratch render of ``stage`` as it is now."""
    with RenderSession(stage, RenderOptions(**options)) as session:
        return session.render()


def _same(a, b):
    assert set(a) == set(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def _work(session, before):
    """The kinds of work done since the counts ``before``."""
    return {kind: n - before[kind] for kind, n in session.syncs.items() if n != before[kind]}


@pytest.fixture
def sheet():
    options = {"spp": 2, "seed": 5, "ms": "dual"}
    stage = build_sheet_stage(ms=True, head=True, n_curves=12, resolution=(32, 32))
    session = RenderSession(stage, RenderOptions(**options))
    first = session.render()
    assert first["beauty"].max() > 0
    yield stage, session, options
    session.close()


def _edit_and_compare(sheet, edit, expected_work):
    stage, session, options = sheet
    embree = session.prepared.embree
    before = dict(session.syncs)
    edit(stage)
    incremental = session.render()
    assert _work(session, before) == expected_work
    _same(incremental, _fresh(stage, **options))
    return session, embree


def test_a_light_edit_rebuilds_the_light_table_only(sheet):
    def edit(stage):
        UsdLux.DistantLight(stage.GetPrimAtPath(KEY)).GetIntensityAttr().Set(5.0)

    session, embree = _edit_and_compare(sheet, edit, {"lights": 1})
    assert session.prepared.embree is embree  # no BVH rebuild, Prepared kept


def test_a_light_added_then_deactivated(sheet):
    def add(stage):
        light = UsdLux.SphereLight.Define(stage, "/World/Fill")
        light.CreateIntensityAttr(30.0)
        light.CreateRadiusAttr(0.2)
        UsdGeom.Xformable(light).AddTranslateOp().Set(Gf.Vec3d(-3, 1, 4))

    session, embree = _edit_and_compare(sheet, add, {"lights": 1})
    assert len(session.prepared.lights) == 2

    session, _ = _edit_and_compare(
        sheet, lambda stage: stage.GetPrimAtPath(KEY).SetActive(False), {"lights": 1}
    )
    assert len(session.prepared.lights) == 1 and session.prepared.embree is embree


def test_a_camera_edit_keeps_the_embree_scene_and_the_tables(sheet):
    def edit(stage):
        camera = UsdGeom.Camera(stage.GetPrimAtPath(CAMERA))
        camera.GetHorizontalApertureAttr().Set(20.0)
        camera.AddRotateZOp().Set(15.0)  # turned about its own position: the same origin

    session, embree = _edit_and_compare(sheet, edit, {"camera": 1})
    assert session.prepared.embree is embree


def test_a_camera_move_keeps_the_frame_of_the_last_full_read(sheet):
    """A camera that moves keeps the origin of the camera-relative frame (the BVH is built
    in it): the image matches a fresh render to float32 rounding of the positions."""
    stage, session, options = sheet
    embree = session.prepared.embree
    origin = session.scene.origin.copy()
    first_beauty = session.render()["beauty"]
    before = dict(session.syncs)
    UsdGeom.Xformable(stage.GetPrimAtPath(CAMERA)).GetOrderedXformOps()[0].Set(Gf.Vec3d(0.3, 0, 12))
    moved = session.render()
    assert _work(session, before) == {"camera": 1}
    assert session.prepared.embree is embree
    np.testing.assert_array_equal(session.scene.origin, origin)
    np.testing.assert_allclose(session.scene.camera.to_world[:3, 3], [0.3, 0.0, 2.0])
    fresh = _fresh(stage, **options)
    assert not np.array_equal(moved["beauty"], first_beauty)
    np.testing.assert_allclose(moved["beauty"], fresh["beauty"], atol=2e-3 * fresh["beauty"].max())


def test_a_render_settings_edit_rereads_the_settings(sheet):
    def edit(stage):
        stage.GetPrimAtPath("/Render/Settings").GetAttribute("resolution").Set(Gf.Vec2i(24, 40))

    session, _ = _edit_and_compare(sheet, edit, {"settings": 1})
    assert session.render()["beauty"].shape[:2] == (40, 24)


def test_a_shading_edit_rereads_the_parameters(sheet):
    def edit(stage):
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:specular:roughness").Set(12.0)

    session, embree = _edit_and_compare(sheet, edit, {"params": 1, "prepare": 1})
    assert session.prepared.embree is embree


def _animate(stage, frames=(1.0, 2.0)):
    """Points at ``frames``, each frame's sheet moved and bent a little (same topology)."""
    attribute = stage.GetPrimAtPath(HAIR).GetAttribute("points")
    rest = np.array(attribute.Get(), np.float64)
    for index, frame in enumerate(frames):
        moved = rest.copy()
        moved[:, 0] += 0.05 * index * np.sin(rest[:, 1])
        moved[:, 2] += 0.1 * index
        attribute.Set([tuple(p) for p in moved], frame)


def test_animated_points_refit_the_embree_scene_bit_for_bit():
    options = {"spp": 2, "seed": 1, "ms": "dual"}
    stage = build_sheet_stage(ms=True, head=True, n_curves=12, resolution=(32, 32))
    _animate(stage)
    with RenderSession(stage, RenderOptions(time=1.0, **options)) as session:
        first = session.render()
        embree = session.prepared.embree
        before = dict(session.syncs)
        session.options.time = 2.0  # never the old frame
        second = session.render()
        assert _work(session, before) == {"refit": 1, "prepare": 1}
        assert session.prepared.embree is embree
        assert not np.array_equal(first["beauty"], second["beauty"])
        _same(second, _fresh(stage, time=2.0, **options))
        session.options = dataclasses.replace(session.options, time=1.0)  # a new options object too
        _same(session.render(), first)
        # Another topology at a frame: a new Embree scene.
        counts = stage.GetPrimAtPath(HAIR).GetAttribute("curveVertexCounts")
        points = stage.GetPrimAtPath(HAIR).GetAttribute("points")
        n = len(counts.Get())
        counts.Set([6] * (n - 1), 3.0)
        points.Set(points.Get(2.0)[: 6 * (n - 1)], 3.0)
        before = dict(session.syncs)
        session.options.time = 3.0
        third = session.render()
        assert _work(session, before) == {"geometry": 1, "prepare": 1}
        _same(third, _fresh(stage, time=3.0, **options))


def test_options_changes_are_tracked():
    assert set(changes.OPTION_KINDS) == {f.name for f in dataclasses.fields(RenderOptions)}
    assert set(SYNC_KINDS) == {"geometry", "refit", "camera", "lights", "settings", "params", "prepare"}
    stage = build_sheet_stage(ms=False, n_curves=8, resolution=(24, 24))
    with RenderSession(stage, RenderOptions(spp=1, validate=False)) as session:
        session.render()
        before = dict(session.syncs)
        session.options.shadows = "exact"
        exact = session.render()
        assert _work(session, before) == {"prepare": 1}
        _same(exact, _fresh(stage, spp=1, validate=False, shadows="exact"))
        before = dict(session.syncs)
        session.options.curve_shape = "flat"
        flat = session.render()
        assert _work(session, before) == {"geometry": 1, "prepare": 1}
        _same(flat, _fresh(stage, spp=1, validate=False, shadows="exact", curve_shape="flat"))
        before = dict(session.syncs)
        session.options.seed = 9  # read by every pass: no sync
        session.render()
        assert _work(session, before) == {}


def test_what_cannot_be_classified_is_a_full_sync(sheet):
    stage, session, _ = sheet
    before = dict(session.syncs)
    UsdGeom.Points.Define(stage, "/World/Dust")  # a prim type the renderer does not read
    session.render()
    assert _work(session, before) == {"geometry": 1, "prepare": 1}
    before = dict(session.syncs)
    UsdGeom.SetStageMetersPerUnit(stage, 0.02)  # stage metadata
    session.render()
    assert _work(session, before) == {"geometry": 1, "prepare": 1}


def test_classify_by_prim_kind():
    stage = build_sheet_stage(ms=False, head=True, n_curves=4)
    with RenderSession(stage, RenderOptions(spp=1)) as session:
        session.render()
        known = changes.Known.from_scene(session.scene)
    assert changes.classify(stage, Sdf.Path(f"{HAIR}.hair:specular:scale"), known) == {"params"}
    assert changes.classify(stage, Sdf.Path(f"{HAIR}.points"), known) == {"points"}
    assert changes.classify(stage, Sdf.Path(f"{KEY}.inputs:intensity"), known) == {"lights"}
    assert changes.classify(stage, Sdf.Path(f"{CAMERA}.focalLength"), known) == {"camera"}
    assert changes.classify(stage, Sdf.Path("/Render/Settings.resolution"), known) == {"settings"}
    # A transform above everything moves curves, meshes, the camera and the light.
    assert changes.classify(stage, Sdf.Path("/World.xformOpOrder"), known) == {
        "points",
        "camera",
        "lights",
    }
    assert changes.classify(stage, Sdf.Path("/Gone"), known) == {"geometry"}
    # An empty ``over`` (a session layer's first opinion below it) or a new ``kind``: no work.
    assert changes.classify(stage, Sdf.Path("/World"), known, fields=[]) == set()
    assert changes.classify(stage, Sdf.Path("/World"), known, fields=["kind"]) == set()
    stage.GetPrimAtPath(KEY).SetActive(False)
    assert changes.classify(stage, Sdf.Path(KEY), known) == {"lights"}


def test_a_bad_light_edit_fails_as_a_fresh_render_and_the_next_render_recovers(sheet):
    stage, session, options = sheet
    intensity = UsdLux.DistantLight(stage.GetPrimAtPath(KEY)).GetIntensityAttr()
    intensity.Set(-1.0)
    with pytest.raises((SceneError, ValidationFailed)) as fresh:
        _fresh(stage, **options)
    with pytest.raises(type(fresh.value)) as incremental:
        session.render()
    assert str(incremental.value) == str(fresh.value)
    intensity.Set(4.0)
    _same(session.render(), _fresh(stage, **options))


def test_the_photon_map_follows_a_light_edit():
    options = {"spp": 1, "seed": 2, "ms": "photons", "ms_photons": 2000}
    stage = build_sheet_stage(ms=True, head=True, n_curves=12, resolution=(24, 24))
    with RenderSession(stage, RenderOptions(**options)) as session:
        session.render()
        embree = session.prepared.embree
        before = dict(session.syncs)
        UsdLux.DistantLight(stage.GetPrimAtPath(KEY)).GetIntensityAttr().Set(6.0)
        edited = session.render()
        assert _work(session, before) == {"lights": 1}
        assert session.prepared.embree is embree
        _same(edited, _fresh(stage, **options))


def test_lookdev_rigs_and_orbits_are_light_and_camera_work():
    from usdhair.lookdev.staging import CAMERA as VIEW
    from usdhair.lookdev.staging import Staging

    stage = build_sheet_stage(ms=False, n_curves=8, resolution=(24, 24))
    staging = Staging(stage)
    options = {"spp": 1, "camera": VIEW, "ms": "dual"}
    with RenderSession(stage, RenderOptions(**options)) as session:
        session.render()
        embree = session.prepared.embree
        before = dict(session.syncs)
        staging.set_rig("three-point")
        rig = session.render()
        assert _work(session, before) == {"lights": 1}
        _same(rig, _fresh(stage, **options))
        before = dict(session.syncs)
        staging.orbit(0.0, 10.0)
        session.render()
        assert _work(session, before) == {"camera": 1}
        staging.set_rig("stage")
        session.render()
        assert session.prepared.embree is embree and session.syncs["geometry"] == 1


def test_a_camera_edit_keeps_the_photon_map_and_reads_the_knots_again():
    """The map does not depend on the camera; the knots' light toward it does."""
    options = {"spp": 1, "seed": 2, "ms": "photons", "ms_photons": 2000}
    stage = build_sheet_stage(ms=True, head=True, n_curves=12, resolution=(24, 24))
    with RenderSession(stage, RenderOptions(**options)) as session:
        session.render()
        photon_map = session.prepared.ms_photon_map[1]
        knots = session.prepared.ms_knot_radiance[1]
        before = dict(session.syncs)
        UsdGeom.Camera(stage.GetPrimAtPath(CAMERA)).AddRotateZOp().Set(10.0)
        edited = session.render()
        assert _work(session, before) == {"camera": 1}
        assert session.prepared.ms_photon_map[1] is photon_map
        assert session.prepared.ms_knot_radiance[1] is not knots
        _same(edited, _fresh(stage, **options))


def test_a_map_seed_keeps_one_photon_map_across_batch_seeds():
    """A progressive view renders each batch with its own seed; with ``ms_map_seed`` the
    photon map is built once and the passes still draw their own samples; without it each
    seed has its own map (same seed, same image)."""
    options = {"spp": 1, "seed": 2, "ms": "photons", "ms_photons": 2000}
    stage = build_sheet_stage(ms=True, head=True, n_curves=12, resolution=(24, 24))
    with RenderSession(stage, RenderOptions(**options, ms_map_seed=2)) as session:
        first = session.render()
        photon_map = session.prepared.ms_photon_map[1]
        session.options.seed = 7
        later = session.render()
        assert session.prepared.ms_photon_map[1] is photon_map
        assert not np.array_equal(first["beauty"], later["beauty"])  # new samples
        _same(first, _fresh(stage, **options))  # the map's seed is the render's: a plain render
    with RenderSession(stage, RenderOptions(**options)) as session:
        session.render()
        photon_map = session.prepared.ms_photon_map[1]
        session.options.seed = 7
        session.render()
        assert session.prepared.ms_photon_map[1] is not photon_map
