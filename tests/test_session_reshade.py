"""The re-shade cache (issue 12): after a shading edit the session shades the passes it
kept (primary hits, light samples, shadow rows) instead of tracing them, and the image
equals a from-scratch render of the edited stage bit for bit (same seed and spp).

What each edit walks again (docs/rendering.md, "The session"): nothing, unless the edit
changed the crossing tables (``item_set``, ``af``, ``beta2``) and a row was walked in
full (Kajiya-Kay, every row under ``--ms dual``, meshes unless ``--ms photons`` serves
the light), or a row changed its walk mode (a model change under ``--ms photons``)."""

import numpy as np
import pytest
from conftest import build_sheet_stage

from usdhair.rendering.options import RenderOptions
from usdhair.rendering.reshade import (
    CROSSING_BYTES,
    HIT_ROW_BYTES,
    LIGHT_ROW_BYTES,
    RECORD_BYTES,
    VOLUME_ROW_BYTES,
)
from usdhair.rendering.session import RenderSession

from pxr import Gf, UsdGeom, UsdLux

HAIR = "/World/Hair"
KEY = "/World/Key"
DUAL = {"spp": 2, "seed": 5, "ms": "dual"}
PHOTONS = {"spp": 2, "seed": 5, "ms": "photons", "ms_photons": 2000}


def _fresh(stage, **options):
    """The from-scratch render of ``stage`` as it is now (no cache)."""
    with RenderSession(stage, RenderOptions(**options), reshade_bytes=0) as session:
        return session.render()


def _same(a, b):
    assert set(a) == set(b)
    for name in a:
        np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def _tables(session):
    p = session.prepared
    return (p.curve_shadow_set.copy(), p.af_table.copy(), p.beta2_table.copy())


def _same_tables(a, b):
    return all(x.shape == y.shape and np.array_equal(x, y) for x, y in zip(a, b))


def _rows(session):
    """(hair rows, mesh rows) over the kept passes."""
    records = list(session.reshade.passes())
    hair = sum(r.n_hair for r in records)
    return hair, sum(len(r.pixels) for r in records) - hair


def _session(stage, options, **kwargs):
    session = RenderSession(stage, RenderOptions(**options), **kwargs)
    first = session.render()
    assert first["beauty"].max() > 0
    assert first.stats["camera_rays"] > 0 and first.stats["reshade"]["primary_traced"] == options["spp"]
    return session


def _stage(head=True, unlinked=False):
    look = {"hair:multipleScattering:linked": False} if unlinked else None
    return build_sheet_stage(ms=True, head=head, n_curves=12, resolution=(32, 32), look=look)


# (name, value, unlinked): one kind of shading edit each.
EDITS = {
    "single set, unlinked": ("hair:specular:roughness", 12.0, True),
    "single set, linked": ("hair:specular:roughness", 12.0, False),
    "linked colour": ("hair:transmission:color", Gf.Vec3f(0.3, 0.5, 0.9), False),
    "multiple-scattering only": ("hair:multipleScattering:forwardDensity", 0.5, False),
    "multiple-scattering set": ("hair:ms:specular:roughness", 9.0, True),
    "model: physical": ("hair:model", "physical", False),
    "model: kajiyaKay": ("hair:model", "kajiyaKay", False),
    "multiple scattering off": ("hair:multipleScattering:enable", False, False),
}


@pytest.mark.parametrize("options", [DUAL, PHOTONS], ids=["dual", "photons"])
@pytest.mark.parametrize("edit", list(EDITS))
def test_a_shading_edit_reshades_the_kept_passes(edit, options):
    name, value, unlinked = EDITS[edit]
    stage = _stage(unlinked=unlinked)
    with _session(stage, options) as session:
        before = _tables(session)
        hair_rows, mesh_rows = _rows(session)
        assert mesh_rows > 0 and hair_rows > 0  # the backdrop is seen: meshes take the full walk
        stage.GetPrimAtPath(HAIR).GetAttribute(name).Set(value)
        edited = session.render()
        stats = edited.stats
        tables_kept = _same_tables(before, _tables(session))
        assert stats["camera_rays"] == 0 and stats["reshade"]["primary_traced"] == 0
        assert stats["reshade"]["primary_reused"] == options["spp"]
        assert stats["reshade"]["lights_sampled"] == 0
        walked = stats["reshade"]["shadow_rows_traced"]
        replayed = stats["reshade"]["shadow_rows_replayed"]
        # Curves leaving the models the photons serve (dual, physical) take the full walk.
        leaves_photons = edit in ("model: kajiyaKay", "multiple scattering off")
        if options["ms"] == "dual":
            # Every row is a full walk: summed again exactly when the tables changed, from
            # its recorded crossings (a walk only where the record cannot tell).
            assert walked + replayed == (0 if tables_kept else hair_rows + mesh_rows)
            assert replayed > walked or tables_kept
        else:
            # Hair rows the photons serve and mesh rows (the surface photon map brings
            # their light through hair) are visibility-only: they hold across any
            # parameter edit (physical stays served); when the scene leaves the photons
            # (no curve they serve) every row changes mode and is walked again.
            assert walked == (hair_rows + mesh_rows if leaves_photons else 0)
            assert replayed == 0  # no row walked in full both before and after
        if walked == 0:
            assert stats["shadow_rays"] == 0
        # Dual scattering's volume terms are kept where their inputs are (an unlinked
        # single-set edit): only the direct lobes are shaded again. The photons bring them
        # otherwise, and none are kept.
        reused, shaded = stats["reshade"]["volume_reused"], stats["reshade"]["volume_shaded"]
        if options["ms"] == "photons":
            assert reused == 0
        elif edit == "single set, unlinked":
            assert reused > 0 and shaded == 0
        else:
            assert reused == 0
        _same(edited, _fresh(stage, **options))
        assert ("crossing tables" in session.kept) == tables_kept
        assert ("volume terms" in session.kept) == (edit == "single set, unlinked")
        # Which edits keep the tables (what docs/rendering.md states).
        assert tables_kept == (edit in ("single set, unlinked", "multiple-scattering only"))


def test_a_second_edit_after_a_walk_reuses_the_new_rows():
    stage = _stage()
    with _session(stage, DUAL) as session:
        prim = stage.GetPrimAtPath(HAIR)
        prim.GetAttribute("hair:specular:roughness").Set(12.0)
        session.render()
        prim.GetAttribute("hair:multipleScattering:forwardDensity").Set(0.4)
        edited = session.render()
        assert edited.stats["reshade"]["shadow_rows_traced"] == 0 and edited.stats["camera_rays"] == 0
        _same(edited, _fresh(stage, **DUAL))


def test_a_scene_without_meshes_and_exact_shadows():
    options = {**DUAL, "shadows": "exact"}
    stage = _stage(head=False)
    with _session(stage, options) as session:
        assert _rows(session)[1] == 0
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:multipleScattering:forwardDensity").Set(0.5)
        edited = session.render()
        assert edited.stats["camera_rays"] == 0 and edited.stats["shadow_rays"] == 0
        _same(edited, _fresh(stage, **options))


@pytest.mark.parametrize("shadows", ["vertex", "voxel"])
def test_cached_shadow_methods_reshade_too(shadows):
    options = {**DUAL, "shadows": shadows}
    stage = _stage()
    with _session(stage, options) as session:
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:specular:roughness").Set(12.0)
        edited = session.render()
        assert edited.stats["camera_rays"] == 0
        _same(edited, _fresh(stage, **options))


def test_a_light_intensity_edit_keeps_hits_and_shadows():
    stage = _stage()
    with _session(stage, PHOTONS) as session:
        UsdLux.DistantLight(stage.GetPrimAtPath(KEY)).GetIntensityAttr().Set(5.0)
        edited = session.render()
        counts = edited.stats["reshade"]
        assert edited.stats["camera_rays"] == 0 and counts["lights_sampled"] == PHOTONS["spp"]
        assert counts["shadow_rows_traced"] == 0  # the samples aim at the same points
        assert session.kept == {"light directions"}
        _same(edited, _fresh(stage, **PHOTONS))
        # A light that turns: the hits are kept, every shadow row is walked again.
        light = UsdGeom.Xformable(stage.GetPrimAtPath(KEY))
        light.GetOrderedXformOps()[0].Set(Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 1, 0), 20).GetQuat()))
        turned = session.render()
        assert turned.stats["camera_rays"] == 0 and session.kept == frozenset()
        assert turned.stats["reshade"]["shadow_rows_traced"] == sum(_rows(session))
        _same(turned, _fresh(stage, **PHOTONS))


def test_a_light_radiance_edit_keeps_the_photon_maps_and_knots():
    """The maps hold flux per unit radiance: an intensity or colour edit keeps the maps,
    the mesh map and the knot reads (scaled when read), equal to a fresh render; a light
    that moves builds them again."""
    stage = _stage()
    light = UsdLux.DistantLight(stage.GetPrimAtPath(KEY))
    with _session(stage, PHOTONS) as session:
        held = session.prepared.ms_photon_map
        knots = session.prepared.ms_knot_radiance[1]
        assert held[2] is not None and held[2].records > 0  # the backdrop's mesh map
        for attr, value in (
            (light.GetIntensityAttr(), 5.0),
            (light.GetColorAttr(), Gf.Vec3f(1.0, 0.6, 0.3)),
            (light.GetColorAttr(), Gf.Vec3f(0.0, 0.5, 1.0)),  # a zero channel
        ):
            attr.Set(value)
            edited = session.render()
            assert session.prepared.ms_photon_map is held
            assert session.prepared.ms_knot_radiance[1] is knots
            assert not {"ms_photon_map", "ms_knot_cache"} & set(edited.stats["phases"])
            assert not edited.stats["ms_preview"]
            _same(edited, _fresh(stage, **PHOTONS))
        ms = edited["volumeDiffuse"] + edited["volumeTransmission"]
        assert ms[..., 0].max() == 0 < ms[..., 2].max()  # no red light, none read
        # A black light sends no photons (no walk to be multiplied by zero); lit again, its
        # kept map (per unit radiance) serves it at once.
        light.GetIntensityAttr().Set(0.0)
        black = session.render()
        assert not {"ms_photon_map", "ms_knot_cache"} & set(black.stats["phases"])
        assert black["volumeDiffuse"].max() == 0.0
        _same(black, _fresh(stage, **PHOTONS))
        light.GetIntensityAttr().Set(5.0)
        relit = session.render()
        assert session.prepared.ms_photon_map is held and "ms_photon_map" not in relit.stats["phases"]
        _same(relit, _fresh(stage, **PHOTONS))
        UsdGeom.Xformable(stage.GetPrimAtPath(KEY)).GetOrderedXformOps()[0].Set(
            Gf.Quatf(Gf.Rotation(Gf.Vec3d(0, 1, 0), 20).GetQuat())
        )
        turned = session.render()
        assert session.prepared.ms_photon_map is not held
        assert session.prepared.ms_knot_radiance[1] is not knots
        assert "ms_photon_map" in turned.stats["phases"]
        _same(turned, _fresh(stage, **PHOTONS))


def test_a_light_radiance_edit_needs_no_preview():
    """The maps and knots kept by an intensity edit are ready: look-dev's preview is skipped."""
    stage = _stage()
    with RenderSession(stage, RenderOptions(**PHOTONS), ms_preview=True) as session:
        assert session.render().stats["ms_preview"]
        assert not session.render().stats["ms_preview"]
        UsdLux.DistantLight(stage.GetPrimAtPath(KEY)).GetIntensityAttr().Set(5.0)
        edited = session.render()
        assert not edited.stats["ms_preview"] and "ms_photon_map" not in edited.stats["phases"]
        _same(edited, _fresh(stage, **PHOTONS))


def test_a_light_colour_edit_under_dual_keeps_the_volume_terms():
    """The volume terms are shaded before the light's weight: a colour or intensity edit
    keeps them with the shadows, and a look edit after it finds them still."""
    stage = _stage(unlinked=True)
    with _session(stage, DUAL) as session:
        UsdLux.DistantLight(stage.GetPrimAtPath(KEY)).GetColorAttr().Set(Gf.Vec3f(1.0, 0.6, 0.3))
        edited = session.render()
        counts = edited.stats["reshade"]
        assert counts["lights_sampled"] > 0 and counts["shadow_rows_traced"] == 0
        assert counts["volume_reused"] > 0 and counts["volume_shaded"] == 0
        _same(edited, _fresh(stage, **DUAL))
        # A linked-set edit changes what multiple scattering reads: shaded in full again.
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:ms:transmission:roughness").Set(11.0)
        again = session.render()
        assert again.stats["reshade"]["volume_reused"] == 0 and again.stats["reshade"]["volume_shaded"] > 0
        _same(again, _fresh(stage, **DUAL))
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:glints:color").Set(Gf.Vec3f(0.9, 0.2, 0.2))
        third = session.render()
        assert third.stats["reshade"]["volume_reused"] > 0 and third.stats["reshade"]["volume_shaded"] == 0
        _same(third, _fresh(stage, **DUAL))


@pytest.mark.parametrize(
    "name, value, kept",
    [
        ("hair:specular:roughness", 12.0, True),  # the single set of an unlinked look
        ("hair:glints:color", Gf.Vec3f(0.9, 0.2, 0.2), True),
        ("hair:ms:transmission:roughness", 11.0, False),  # the set the photons walk
        # Multiplied when the knots are looked up, or not read by the photons at all:
        ("hair:volumeDiffuse:scale", 0.5, True),
        ("hair:volumeDiffuse:color", Gf.Vec3f(0.4, 0.7, 0.9), True),
        ("hair:multipleScattering:forwardDensity", 0.5, True),
        ("hair:volumeDiffuse:angularOffset", 4.0, None),  # the knots read it, not the walk
    ],
)
def test_the_photon_map_outlives_an_edit_that_leaves_its_inputs(name, value, kept):
    stage = _stage(unlinked=True)
    with _session(stage, PHOTONS) as session:
        photon_map, knots = session.prepared.ms_photon_map[1], session.prepared.ms_knot_radiance[1]
        before = session.render()
        found = [record.knot_rows for record in session.reshade.passes()]
        stage.GetPrimAtPath(HAIR).GetAttribute(name).Set(value)
        edited = session.render()
        assert session.syncs["prepare"] == 2
        # A re-shaded pass reads the knot rows it found before while the knots are kept.
        records = list(session.reshade.passes())
        assert all(r.knot_rows[0] is session.prepared.ms_knot_radiance[1] for r in records)
        assert [r.knot_rows is f for r, f in zip(records, found)] == [bool(kept)] * len(found)
        assert session.reshade.nbytes == sum(r.total_nbytes for r in records)
        assert (session.prepared.ms_photon_map[1] is photon_map) == (kept is not False)
        assert (session.prepared.ms_knot_radiance[1] is knots) == bool(kept)
        assert ("photon map" in session.kept) == (kept is not False)
        assert ("knot reads" in session.kept) == bool(kept)
        assert ("ms_photon_map" in edited.stats["phases"]) == (kept is False)
        assert ("ms_knot_cache" in edited.stats["phases"]) == (not kept)
        _same(edited, _fresh(stage, **PHOTONS))
        if name.endswith("Density"):  # a dual-scattering control: the photons' image is the same
            _same(edited, before)
        elif kept:
            assert not np.array_equal(edited["beauty"], before["beauty"])


def test_a_camera_edit_traces_again():
    stage = _stage()
    with _session(stage, DUAL) as session:
        UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).AddRotateZOp().Set(10.0)
        edited = session.render()
        assert edited.stats["reshade"]["primary_traced"] == DUAL["spp"]
        assert len(session.reshade) == DUAL["spp"]  # the old view's passes are gone
        _same(edited, _fresh(stage, **DUAL))


def test_other_samples_are_traced_and_kept():
    """A pass is keyed by its index, count and seed: a new seed is traced (look-dev's
    refinement batches), then kept beside the first."""
    stage = _stage()
    with _session(stage, DUAL) as session:
        session.options.seed = 6
        other = session.render()
        assert other.stats["reshade"]["primary_traced"] == DUAL["spp"]
        assert len(session.reshade) == 2 * DUAL["spp"]
        _same(other, _fresh(stage, **{**DUAL, "seed": 6}))


def test_the_bound_falls_back_to_tracing():
    stage = _stage()
    with _session(stage, DUAL) as probe:
        one_pass = max(
            r.nbytes + sum(light.nbytes for light in r.lights.values()) for r in probe.reshade.passes()
        )
        hair, mesh = _rows(probe)
        # The stated sizes are what a record holds.
        lights = [light for r in probe.reshade.passes() for light in r.lights.values()]
        crossings = sum(len(light.crossings.items) for light in lights)
        assert crossings > 0
        # Every hair row is the dual model's: its volume terms are kept too.
        assert sum(len(light.volume[1]) for light in lights) == hair
        assert probe.reshade.nbytes == (hair + mesh) * (HIT_ROW_BYTES + LIGHT_ROW_BYTES) + (
            crossings * CROSSING_BYTES + len(lights) * RECORD_BYTES + hair * VOLUME_ROW_BYTES
        )
    limit = one_pass  # room for one pass of the two
    with _session(stage, DUAL, reshade_bytes=limit) as session:
        assert len(session.reshade) == 1 and session.reshade.nbytes <= limit
        assert session.reshade.counts["over_bound"] >= 1
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:multipleScattering:forwardDensity").Set(0.5)
        edited = session.render()
        counts = edited.stats["reshade"]
        assert counts["primary_reused"] == 1 and counts["primary_traced"] == 1
        assert edited.stats["camera_rays"] > 0 and counts["over_bound"] >= 1
        _same(edited, _fresh(stage, **DUAL))
    with _session(stage, DUAL, reshade_bytes=1) as nothing:  # no pass fits: all traced
        nothing.render()
        assert len(nothing.reshade) == 0
    with RenderSession(stage, RenderOptions(**DUAL), reshade_bytes=0) as off:
        assert off.reshade is None
        _same(off.render(), _fresh(stage, **DUAL))


def test_the_multiple_scattering_preview_then_the_photon_map():
    """ms_preview: the first render after the photon map was dropped is the --ms dual
    image (from kept full walks), the next the photon-map image; both bit for bit."""
    stage = _stage()
    with RenderSession(stage, RenderOptions(**PHOTONS), ms_preview=True) as session:
        preview = session.render()
        assert preview.stats["ms_preview"] and "ms_photon_map" not in preview.stats["phases"]
        _same(preview, _fresh(stage, **{**PHOTONS, "ms": "dual"}))
        full = session.render()
        assert not full.stats["ms_preview"] and "ms_photon_map" in full.stats["phases"]
        assert full.stats["camera_rays"] == 0 and full.stats["reshade"]["shadow_rows_traced"] == 0
        _same(full, _fresh(stage, **PHOTONS))
        # A Hair Volume Diffuse offset edit leaves what the photons walk alone: the map is
        # kept, but the knots read it: a preview from the last look's reads while they are
        # read again (the same image here: the direct lobes did not change), then the image.
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:volumeDiffuse:angularOffset").Set(4.0)
        preview = session.render()
        assert preview.stats["ms_preview"] and preview.stats["shadow_rays"] == 0
        assert preview.stats["ms_preview_source"] == "previous look"
        assert not {"ms_photon_map", "ms_knot_cache"} & set(preview.stats["phases"])
        _same(preview, full)
        kept = session.render()
        assert not kept.stats["ms_preview"] and "ms_photon_map" not in kept.stats["phases"]
        assert "ms_knot_cache" in kept.stats["phases"]
        assert kept.stats["camera_rays"] == 0 and kept.stats["shadow_rays"] == 0
        _same(kept, _fresh(stage, **PHOTONS))
        # A density edit: the photons do not read it, the knots neither: no preview, the image at once.
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:multipleScattering:forwardDensity").Set(0.5)
        at_once = session.render()
        assert not at_once.stats["ms_preview"]
        assert not {"ms_photon_map", "ms_knot_cache"} & set(at_once.stats["phases"])
        _same(at_once, _fresh(stage, **PHOTONS))
        # A linked edit changes what the photons walk: the preview has the new look's direct
        # lobes and the last look's multiple scattering, nothing built; then the new map's.
        before_tables = _tables(session)
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:specular:roughness").Set(12.0)
        preview = session.render()
        assert preview.stats["ms_preview_source"] == "previous look"
        assert not {"ms_photon_map", "ms_knot_cache"} & set(preview.stats["phases"])
        exact = _fresh(stage, **PHOTONS)
        for name in ("specular", "transmission", "subspecular", "glints"):
            np.testing.assert_array_equal(preview[name], exact[name], err_msg=name)
        for name in ("volumeDiffuse", "volumeTransmission", "diffuse"):
            np.testing.assert_array_equal(preview[name], at_once[name], err_msg=name)
        assert not np.array_equal(preview["specular"], at_once["specular"])
        # The photons' passes read only whether a shadow ray crossed hair: the kept full
        # walks serve them as they are, neither walked nor summed again with the new tables.
        assert preview.stats["reshade"]["shadow_rows_replayed"] == 0
        assert preview.stats["reshade"]["shadow_rows_traced"] == 0
        after = session.render()
        assert after.stats["reshade"]["shadow_rows_replayed"] == after.stats["shadow_rays"] == 0
        _same(after, exact)
        # They stay with the tables they were summed with (a render that reads Tf sums again).
        lights = [light for r in session.reshade.passes() for light in r.lights.values()]
        assert lights and all(_same_tables(light.tables, before_tables) for light in lights)
        assert not _same_tables(_tables(session), before_tables)
        # A new view has no reads of an earlier look: the dual-scattering preview.
        UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).AddRotateZOp().Set(10.0)
        stage.GetPrimAtPath(HAIR).GetAttribute("hair:specular:roughness").Set(9.0)
        preview = session.render()
        assert preview.stats["ms_preview_source"] == "dual"
        _same(preview, _fresh(stage, **{**PHOTONS, "ms": "dual"}))
        _same(session.render(), _fresh(stage, **PHOTONS))


def test_an_orbit_previews_while_the_knots_of_the_new_view_are_read():
    stage = _stage()
    with RenderSession(stage, RenderOptions(**PHOTONS), ms_preview=True) as session:
        assert session.render().stats["ms_preview"]
        assert not session.render().stats["ms_preview"]
        UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).AddRotateZOp().Set(10.0)
        preview = session.render()
        assert preview.stats["ms_preview"] and "ms_photon_map" not in preview.stats["phases"]
        _same(preview, _fresh(stage, **{**PHOTONS, "ms": "dual"}))
        full = session.render()
        assert not full.stats["ms_preview"] and "ms_photon_map" not in full.stats["phases"]
        assert "ms_knot_cache" in full.stats["phases"]
        _same(full, _fresh(stage, **PHOTONS))
        assert not session.render().stats["ms_preview"]  # one preview per view


def test_a_preview_on_request_and_one_per_resolution():
    """``render(preview=True)`` builds nothing (look-dev's coarse first image): --ms dual
    before the photon map is built, the map's knots once they are read; the automatic
    preview is once per resolution, and the passes of both sizes of one view stay in the
    cache side by side."""
    stage = _stage()
    with RenderSession(stage, RenderOptions(**PHOTONS), ms_preview=True) as session:
        session.options.resolution = (24, 24)
        coarse = session.render(preview=True)
        assert coarse.stats["ms_preview"] and coarse["beauty"].shape[:2] == (24, 24)
        _same(coarse, _fresh(stage, **{**PHOTONS, "ms": "dual", "resolution": (24, 24)}))
        session.options.resolution = None
        full_preview = session.render()  # the full size's own preview: not used up by the coarse one
        assert full_preview.stats["ms_preview"]
        _same(full_preview, _fresh(stage, **{**PHOTONS, "ms": "dual"}))
        full = session.render()
        assert not full.stats["ms_preview"] and "ms_photon_map" in full.stats["phases"]
        assert len(session.reshade) == 2 * PHOTONS["spp"]  # both sizes kept
        session.options.resolution = (24, 24)
        again = session.render(preview=True)  # the map is built: its knots, nothing built
        assert again.stats["ms_preview_source"] == "photon map" and again.stats["camera_rays"] == 0
        assert not {"ms_photon_map", "ms_knot_cache"} & set(again.stats["phases"])
        _same(again, _fresh(stage, **{**PHOTONS, "resolution": (24, 24)}))
