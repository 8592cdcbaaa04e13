"""A render session: Hydra's sync / commit / execute, kept open for look-dev and frames.

- **sync** does what the edits since the last render need, in the spirit of Hydra's dirty
  bits: a ``Usd.Notice.ObjectsChanged`` listener sorts every changed path into kinds of
  work (``usdhair.rendering.changes``), and a changed ``RenderOptions`` field adds its own.
  A camera, light or render-settings edit re-reads only that part of the stage; a
  ``hair:`` parameter (or its ``primvars:hair:`` override) only the parameters; a new
  time or moved curve points read the frame again and refit the Embree scene when the
  topology is the same; anything else is the full sync (docs/rendering.md, "The session").
- **commit** builds the Embree scene (``RenderDelegate``) and the prepared tables: each
  shading model's data (``usdhair.shading.models``: dual-scattering tables per distinct
  parameter set, cached), the light table and the shadow method (``Prepared``); a light
  edit rebuilds only the light table and what was built from it.
- **execute** (``render``) runs an integrator's sample passes (``usdhair.integrators``:
  the default ``DirectIntegrator`` or ``PathIntegrator``) into a fresh film.

    session = RenderSession(stage, RenderOptions(spp=4))
    images = session.render()
    prim.GetAttribute("hair:specular:roughness").Set(12.0)
    images = session.render()   # re-reads the parameters only; same Embree scene
    session.syncs               # {'geometry': 1, 'params': 1, 'prepare': 2, ...}
"""

from __future__ import annotations

import dataclasses
import os
import time
from dataclasses import dataclass

import numpy as np

from usdhair.errors import SceneError, ValidationFailed
from usdhair.integrators import checkpoint as checkpoint_mod
from usdhair.integrators.direct import DirectIntegrator
from usdhair.rendering import changes
from usdhair.rendering import film as film_mod
from usdhair.rendering import lights as lights_mod
from usdhair.rendering import reshade as reshade_mod
from usdhair.rendering.options import PHOTON_MAP_METHODS, RenderOptions, RenderResult, Stats
from usdhair.shading import models

# The kinds of work ``RenderSession.syncs`` counts: a full read with a new Embree scene
# ("geometry") or with the old one refitted ("refit"), a re-read of the camera, the
# lights, the settings or the parameters alone, and a rebuild of the prepared tables.
SYNC_KINDS = ("geometry", "refit", "camera", "lights", "settings", "params", "prepare")


@dataclass
class Prepared:
    """Everything a sample pass reads: plain arrays and the Embree scene."""

    scene: object
    embree: object
    lights: lights_mod.LightTable
    params: object
    triangle_color: np.ndarray
    shading: models.ShadingTable  # per curve its shading model, per model its prepared data
    curve_shadow_set: np.ndarray  # (n,) int32 row of af/beta2 tables a crossing of this curve reads
    af_table: np.ndarray  # (m + 1, n_theta, 3) float32
    beta2_table: np.ndarray
    shadows: object = None  # shadow method (usdhair.embree.shadows), made by _prepare
    ms_tables: object = None  # ms_tables.TransportTables of the dual sets (options.ms == 'transport')
    ms_lines: object = None  # integrators.ms_lines.LightLines (options.ms == 'transport')
    ms_sphere: object = None  # (centre, radius) of the scene, the photons' emitter (ms 'splat' / 'photons')
    ms_photon_map: object = None  # (key, photon_map.PhotonMap) of the frame (ms 'photons', 'gather')
    # A digest of what the photon walk reads besides the geometry (photon_inputs): a map
    # built from equal inputs holds (a parameter edit that leaves them alone keeps it).
    ms_inputs: bytes = b""
    ms_knot_radiance: object = None  # (key, knot_radiance.KnotRadiance) of the camera (ms 'photons')
    reshade: object = None  # reshade.ReshadeCache of the session (None: every pass traced)
    ms_preview: bool = False  # this render: the multiple scattering of a preview (no map built)
    # The preview's (name, ms_photon_map entry, ms_knot_radiance entry): the current look's
    # ("photon map") or ``ms_stale``'s ("previous look"); None: the map's lights shaded as
    # dual scattering.
    ms_preview_from: object = None
    # (lights digest, ms_photon_map, ms_knot_radiance) of an earlier look on this geometry,
    # kept for previews until the current look's map and knots are read (``photon_lights``).
    ms_stale: object = None
    walk_in_full: bool = False  # hair shadow rows walked in full even where photons serve them
    # The (size, look and camera) a preview was rendered for since the photon map was last
    # dropped (each gets one preview image while the map or its knots are to be built).
    previewed: set = dataclasses.field(default_factory=set)


def _light_paths(prepared) -> bytes:
    """Every light's fingerprint but its radiance: where the photons start and go."""
    from usdhair.rendering import reshade

    return b"".join(
        reshade.light_fingerprint(prepared.lights, i, radiance=False) for i in range(len(prepared.lights))
    )


def photon_lights(prepared) -> bytes:
    """A digest of the lights but their radiance and of the mesh colours: a photon map of
    an earlier look on the same geometry, with an equal digest, saw the same light paths
    but for the hair's scattering (the previews of ``ms_stale``)."""
    from usdhair import digest

    return digest.of_arrays(np.frombuffer(_light_paths(prepared), np.uint8), prepared.triangle_color)


def photon_inputs(prepared) -> bytes:
    """A digest of what a photon map reads besides the geometry and its own settings: the
    walk through the shading table (``ShadingTable.walk_key``), every light but its radiance
    (the maps hold flux per unit radiance, scaled when read) and the mesh colours."""
    from usdhair import digest

    walk = prepared.shading.walk_key()
    return digest.of_arrays(np.frombuffer(walk + _light_paths(prepared), np.uint8), prepared.triangle_color)


KEPT_WORK = ("crossing tables", "volume terms", "photon map", "knot reads", "light directions")


def _kept_lights(before, after) -> frozenset:
    """A light sync: ``light directions`` when every light is sampled as before (only
    intensities or colours changed), so its shadow rows and volume terms hold."""
    from usdhair.rendering import reshade

    def directions(table):
        return [reshade.light_fingerprint(table, i, radiance=False) for i in range(len(table))]

    return frozenset({"light directions"}) if directions(before) == directions(after) else frozenset()


def _kept_work(previous, prepared) -> frozenset:
    """What a re-prepare left valid of the previous tables (``KEPT_WORK``): the shadow
    paths' crossing tables (kept shadow rows are not summed again), dual scattering's
    volume terms (only the direct lobes are shaded), the photon map and its knot reads."""
    if previous is None or previous is prepared:
        return frozenset()
    kept = set()
    from usdhair.rendering import reshade

    before = (previous.curve_shadow_set, previous.af_table, previous.beta2_table)
    if reshade.same_tables(before, (prepared.curve_shadow_set, prepared.af_table, prepared.beta2_table)):
        kept.add("crossing tables")
    old, new = previous.shading.get("dual"), prepared.shading.get("dual")
    if old is not None and new is not None and old.volume_key == new.volume_key:
        kept.add("volume terms")
    if prepared.ms_photon_map is not None and prepared.ms_photon_map is previous.ms_photon_map:
        kept.add("photon map")
        knots = prepared.ms_knot_radiance
        if knots is not None and new is not None:
            from usdhair.integrators import direct

            if knots[0][1] == direct.knot_look(new):
                kept.add("knot reads")
    return frozenset(kept)


def _keep_photons(previous: Prepared, prepared: Prepared) -> None:
    """A re-prepare on the same geometry (a parameter edit): the photon map, its mesh map
    and the camera's knot radiance carry over while what they read is unchanged, so an
    edit of the single-scattering set of an unlinked look re-shades without a new map."""
    if previous.embree is not prepared.embree or previous.scene is not prepared.scene:
        return
    prepared.ms_sphere = previous.ms_sphere  # the geometry's bounds (50 ms a pass on 20k strands)
    # The last look's map and knot reads stay for the previews while this look's are to be
    # built or read (a slider moved several times in a row keeps the last one read).
    prepared.ms_stale = previous.ms_stale
    knots, built = previous.ms_knot_radiance, previous.ms_photon_map
    if built is not None and knots is not None and knots[0][0] is built[1]:  # read from that map
        prepared.ms_stale = (photon_lights(previous), built, knots)
    if previous.ms_photon_map is None or previous.ms_inputs != prepared.ms_inputs:
        return
    prepared.ms_photon_map = previous.ms_photon_map
    prepared.ms_knot_radiance = previous.ms_knot_radiance  # checked against the data when read


def _preview_name(prepared) -> str | None:
    """What a preview's multiple scattering came from (``RenderResult.stats``)."""
    if not prepared.ms_preview:
        return None
    source = prepared.ms_preview_from
    return "dual" if source is None else source[0]


class RenderSession:
    """One stage kept open across renders; each ``render()`` first does only the work the
    edits since the last one need (``usdhair.rendering.changes``: the dirty kinds, and
    ``syncs``: how many times each kind of work was done)."""

    def __init__(
        self,
        stage,
        options: RenderOptions | None = None,
        *,
        reshade_bytes: int = reshade_mod.DEFAULT_BYTES,
        ms_preview: bool = False,
    ):
        """``reshade_bytes``: the bound of the re-shade cache (0: none, every pass
        traced; ``session.reshade.limit_bytes`` changes it later). ``ms_preview``: with
        ``--ms photons`` / ``gather``, the first render after the photon map was dropped
        shades its lights as ``--ms dual`` does (from kept full shadow walks) instead of
        building the map; the next render builds it (look-dev's first image)."""
        from pxr import Tf, Usd

        self.stage = stage
        self.options = options or RenderOptions()
        self.scene = None
        self.findings = []
        self.warnings = []
        self._notes = {"validation": [], "scene": [], "lights": []}  # warnings by source
        self._delegate = None
        self._prepared = None
        self._model_cache = {}  # shading models' caches across commits (dual: its TableCache)
        self._dirty = {changes.GEOMETRY}
        self._changed_prims = set()  # prims of camera / light / settings edits (to validate)
        self._known = changes.Known()
        self._skipped = set()  # prims validation left out at the last full sync
        self._synced_options = None  # a copy of the options of the last sync
        self._listener = Tf.Notice.Register(Usd.Notice.ObjectsChanged, self._on_objects_changed, stage)
        self.syncs = {kind: 0 for kind in SYNC_KINDS}
        self.reshade = reshade_mod.ReshadeCache(reshade_bytes) if reshade_bytes > 0 else None
        self.ms_preview = bool(ms_preview)
        self._reshade_counts = None  # the cache's counts when the current frame began
        # What the last sync left valid (KEPT_WORK); a look-dev view tells edits apart by it.
        self.kept = frozenset()

    # -- change tracking ---------------------------------------------------------------
    def _on_objects_changed(self, notice, sender):
        edits = [(path, None) for path in notice.GetResyncedPaths()]
        edits += [(path, notice.GetChangedFields(path)) for path in notice.GetChangedInfoOnlyPaths()]
        for path, fields in edits:
            kinds = changes.classify(self.stage, path, self._known, fields)
            if kinds & {changes.CAMERA, changes.LIGHTS, changes.SETTINGS}:
                self._changed_prims.add(path.GetPrimPath())
            self._dirty |= kinds

    def invalidate(self, geometry: bool = True) -> None:
        """Redo the next sync in full (``geometry``) or rebuild the prepared tables. Not
        needed after a stage edit or an options change: both are tracked."""
        self._dirty.add(changes.GEOMETRY if geometry else changes.PREPARE)

    # -- sync + commit -----------------------------------------------------------------
    def _time(self):
        from pxr import Usd

        return Usd.TimeCode.Default() if self.options.time is None else Usd.TimeCode(self.options.time)

    def _validate(self, prims=None):
        """Run the usdhair checks on the frame about to be rendered; return prims to skip.
        ``prims``: check only those (and the stage-wide camera and light checks).

        The stock USD validators are left to ``usdhair validate``: their stage-hygiene
        errors (no defaultPrim, no metersPerUnit) do not stop a render."""
        if not self.options.validate:
            return set()
        from usdhair.usd import validation as validate

        findings = self.findings = self._render_checks(prims)
        errors = [f for f in findings if f.severity == "error"]
        if errors and not self.options.skip_invalid:
            raise ValidationFailed(
                f"{len(errors)} validation error(s); fix them or pass --skip-invalid",
                errors,
                file=self.stage.GetRootLayer().identifier,
            )
        skipped = validate.prims_to_skip(findings)
        notes = self._notes["validation"] = []
        for finding in findings:
            if finding.severity == "warning":  # shown, never blocking (usdhair validate: all)
                notes.append("validation: " + finding.format().removeprefix("warning: "))
        for finding in errors:
            action = "skipped" if finding.prim_path in skipped else "clamped"
            notes.append(f"skip-invalid ({action}): {finding.format()}")
        return skipped

    def _narrow_edits_valid(self) -> bool:
        """Whether the camera / light / settings prims edited pass validation (the
        stage-wide camera and light checks included); any error sends the sync down the
        full path, which reports it as a first render would."""
        if not self.options.validate:
            return True
        prims = [self.stage.GetPrimAtPath(p) for p in self._changed_prims]
        prims = [p for p in prims if p and p.IsActive()]
        return not any(f.severity == "error" for f in self._render_checks(prims))

    def _render_checks(self, prims=None):
        """The usdhair checks a render runs (``prims``: only those, with the stage-wide
        camera and light checks)."""
        from usdhair.usd import validation as validate

        return validate.check_stage(
            self.stage,
            time=self.options.time,
            prims=prims,
            stock=False,
            for_render=True,
            ms_estimator=self.options.ms,
        )

    def pending(self) -> frozenset:
        """The kinds of work (``usdhair.rendering.changes``) the next render will do first:
        the edits seen and options changed since the last sync."""
        return frozenset(self._pending())

    def _pending(self) -> set:
        """The kinds of work due: the stage edits seen and the options changed."""
        dirty = set(self._dirty)
        if self._synced_options is not None:
            dirty |= changes.option_kinds(self._synced_options, self.options)
        if self.scene is None or self._delegate is None:
            dirty.add(changes.GEOMETRY)
        narrow = {changes.CAMERA, changes.LIGHTS, changes.SETTINGS}
        if dirty & narrow and not dirty & {changes.GEOMETRY, changes.POINTS, changes.TIME}:
            if not self._narrow_edits_valid():
                dirty.add(changes.GEOMETRY)
        return dirty

    def sync(self, stats: Stats | None = None) -> None:
        """Bring the scene, the Embree scene and the prepared tables up to the stage and
        the options, doing only the work the pending kinds need (docs/rendering.md)."""
        stats = stats if stats is not None else Stats()
        dirty = self._pending()
        t0 = time.perf_counter()
        previous = self._prepared  # what a re-prepare may keep (_keep_photons)
        if dirty:
            self.kept = frozenset()
        if dirty & {changes.GEOMETRY, changes.POINTS, changes.TIME}:
            self._sync_scene(stats, refit=changes.GEOMETRY not in dirty)
        else:
            self._sync_parts(dirty, stats, t0)
        if self._prepared is None or changes.PREPARE in dirty:
            t2 = time.perf_counter()
            self._prepared = self._prepare()
            if previous is not None:
                _keep_photons(previous, self._prepared)
            self.kept = _kept_work(previous, self._prepared)
            stats.add("tables", time.perf_counter() - t2)
            self.syncs["prepare"] += 1
        self._dirty = set()
        self._changed_prims = set()
        self._synced_options = dataclasses.replace(self.options)
        self.warnings = [*self._notes["validation"], *self._notes["scene"], *self._notes["lights"]]

    def _sync_scene(self, stats, *, refit):
        """Read the whole frame again; keep the Embree scene when only points moved and
        ``refit`` allows it (``RenderDelegate.refit``), else build a new one."""
        from usdhair.usd import scene as scene_mod

        t0 = time.perf_counter()
        self._notes = {"validation": [], "scene": [], "lights": []}
        self._skipped = self._validate()
        scene = scene_mod.extract_scene(
            self.stage,
            self._time(),
            camera_path=self.options.camera,
            skip=self._skipped,
            warnings=self._notes["scene"],
            light_warnings=self._notes["lights"],
        )
        stats.add("sync", time.perf_counter() - t0)
        t1 = time.perf_counter()
        delegate = self._delegate
        if delegate is not None and delegate.curve_shape != self.options.curve_shape:
            delegate.close()
            delegate = self._delegate = None
        if delegate is None:
            from usdhair.rendering.delegate import RenderDelegate

            delegate = self._delegate = RenderDelegate(self.options.curve_shape)
        if refit and delegate.refit(scene):
            self.syncs["refit"] += 1
        else:
            delegate.populate(scene)
            self.syncs["geometry"] += 1
        stats.add("bvh", time.perf_counter() - t1)
        self.scene = scene
        self._known = changes.Known.from_scene(scene)
        self._prepared = None
        if self.reshade is not None:
            self.reshade.clear()  # hits of the old geometry

    def _sync_parts(self, dirty, stats, t0):
        """Re-read only the settings, the camera, the lights or the parameters, in the
        frame (``Scene.origin``) of the last full read: no geometry, no new BVH."""
        from usdhair.usd import scene as scene_mod

        scene = self.scene
        time_code = self._time()
        if changes.SETTINGS in dirty:
            settings = scene_mod.extract_settings(self.stage, time_code)
            if settings.camera_path != scene.settings.camera_path:
                dirty = dirty | {changes.CAMERA}
            scene.settings = settings
            self.syncs["settings"] += 1
        if changes.CAMERA in dirty:
            scene.camera = scene_mod.extract_camera(
                self.stage,
                time_code,
                origin=scene.origin,
                camera_path=self.options.camera,
                settings=scene.settings,
                skip=self._skipped,
            )
            self.syncs["camera"] += 1
        if changes.LIGHTS in dirty:
            notes = self._notes["lights"] = []
            scene.lights = scene_mod.extract_lights(
                self.stage, time_code, origin=scene.origin, skip=self._skipped, warnings=notes
            )
            self.syncs["lights"] += 1
            if self._prepared is not None and not dirty & {changes.PARAMS, changes.PREPARE}:
                before = self._prepared.lights
                self._prepare_lights(self._prepared)
                self.kept = _kept_lights(before, self._prepared.lights)
        if changes.PARAMS in dirty:
            # Validation ran at the full sync; edited values are clamped to the schema's
            # hard limits by params.py, with a warning each.
            notes = self._notes["scene"] = []
            scene.params = scene_mod.extract_params(self.stage, scene, time_code, warnings=notes)
            self.syncs["params"] += 1
            self._prepared = None
        self._known = changes.Known.from_scene(scene)
        stats.add("sync", time.perf_counter() - t0)

    def _prepare(self) -> Prepared:
        scene = self.scene
        params = scene.params
        shading = models.prepare(params, self.options, self._model_cache)
        curve_shadow_set, af_table, beta2_table = shading.crossing_tables()
        light_table = lights_mod.build_light_table(scene.lights)
        prepared = Prepared(
            scene=scene,
            embree=self._delegate.embree,
            lights=light_table,
            params=params,
            triangle_color=self._delegate.triangle_color,
            shading=shading,
            curve_shadow_set=curve_shadow_set,
            af_table=af_table,
            beta2_table=beta2_table,
        )
        prepared.shadows = self._make_shadows(prepared, self.options.shadows)
        prepared.reshade = self.reshade
        prepared.walk_in_full = self.ms_preview and self.options.ms in PHOTON_MAP_METHODS
        prepared.ms_inputs = photon_inputs(prepared) if self.options.ms in PHOTON_MAP_METHODS else b""
        dual_data = shading.get("dual")
        if self.options.ms == "transport" and dual_data is not None:
            from usdhair.embree import shadows as shadows_mod
            from usdhair.integrators.ms_lines import LightLines
            from usdhair.shading import ms_tables

            prepared.ms_tables = ms_tables.build_tables(dual_data.tables, cache=ms_tables.SHARED_CACHE)
            prepared.ms_lines = LightLines(
                self._delegate.embree,
                scene,
                light_table,
                shadows_mod.ShadowTables(curve_shadow_set, af_table, beta2_table),
            )
        return prepared

    def _prepare_lights(self, prepared) -> None:
        """A light edit: the light table and what was built from it (the shadow method's
        per-light caches, the transport lines, the photon map); the shading tables and
        the Embree scene stay."""
        prepared.lights = lights_mod.build_light_table(self.scene.lights)
        prepared.shadows = self._make_shadows(prepared, self.options.shadows)
        inputs = photon_inputs(prepared) if self.options.ms in PHOTON_MAP_METHODS else b""
        if inputs != prepared.ms_inputs or not inputs:
            # The photons go elsewhere: a new map (a radiance edit keeps it and its knots,
            # whose reads are scaled by the lights' radiance).
            prepared.ms_photon_map = None
            prepared.ms_knot_radiance = None  # read from that map
            prepared.previewed = set()
        prepared.ms_inputs = inputs
        if prepared.ms_lines is not None:
            from usdhair.embree import shadows as shadows_mod
            from usdhair.integrators.ms_lines import LightLines

            prepared.ms_lines = LightLines(
                self._delegate.embree,
                self.scene,
                prepared.lights,
                shadows_mod.ShadowTables(prepared.curve_shadow_set, prepared.af_table, prepared.beta2_table),
            )

    def _make_shadows(self, prepared, method, **method_options):
        from usdhair.embree import shadows as shadows_mod

        if shadows_mod.uses_ribbons(method) and self.options.curve_shape == "round":
            self._delegate.ensure_shadow_ribbons()  # flat curves are ribbons already
        return shadows_mod.make_shadows(
            method,
            prepared.embree,
            prepared.scene,
            prepared.lights,
            shadows_mod.ShadowTables(prepared.curve_shadow_set, prepared.af_table, prepared.beta2_table),
            **method_options,
        )

    def set_shadow_method(self, method: str, **method_options):
        """Trace the prepared frame's shadows with ``method`` and its options (e.g.
        ``log_tf_cutoff``), to compare methods on one commit; the next prepare goes back
        to ``options.shadows``. Returns the shadow method (its ``build_seconds``...)."""
        self.sync()
        self._prepared.shadows = self._make_shadows(self._prepared, method, **method_options)
        return self._prepared.shadows

    # -- execute -----------------------------------------------------------------------
    @property
    def prepared(self) -> Prepared:
        """The arrays and Embree scene of the last sync (what an integrator reads)."""
        return self._prepared

    def begin_frame(self, stats: Stats, *, preview: bool = False):
        """Sync, check there is a camera, and return the frame's ``CameraModel``.

        ``preview``: with ``--ms photons`` / ``gather``, shade this frame's multiple
        scattering as ``--ms dual`` does whatever the photon map's state (a quick look:
        look-dev's coarse first image); without it a session made with ``ms_preview``
        previews only the first frame of each resolution after the map was dropped."""
        from usdhair.rendering.camera import CameraModel

        self.sync(stats)
        prepared = self._prepared
        self._reshade_counts = dict(self.reshade.counts) if self.reshade is not None else None
        scene = self.scene
        if scene.camera is None:
            raise SceneError(
                "no camera to render from (add a UsdGeom.Camera or pass --camera)",
                file=self.stage.GetRootLayer().identifier,
            )
        width, height = self.options.resolution or scene.settings.resolution
        from usdhair.usd.scene import MAX_PIXELS

        if self.options.resolution is None and width * height > MAX_PIXELS:
            raise SceneError(
                f"({width}, {height}) is more than {MAX_PIXELS} pixels; pass a smaller --resolution",
                file=self.stage.GetRootLayer().identifier,
                prim=scene.settings.settings_path,
                attribute="resolution",
            )
        size = (int(width), int(height))
        camera_model = CameraModel.from_scene_camera(
            scene.camera, width, height, scene.settings.pixel_aspect_ratio
        )
        ms = self.options.ms
        prepared.ms_preview, prepared.ms_preview_from = False, None
        if ms in PHOTON_MAP_METHODS:
            from usdhair.integrators import direct

            ready = direct.photons_ready(prepared, camera_model, ms)
            if ready and not preview:
                prepared.ms_stale = None  # the look's own map and knots from now on
            if not preview and self.ms_preview and not ready:
                # One preview per size and view while the map or the knots are still to build.
                dual = prepared.shading.get("dual")
                token = (size, direct.knot_key(dual, camera_model) if dual is not None else None)
                preview = token not in prepared.previewed
                prepared.previewed.add(token)
            if preview:
                prepared.ms_preview = True
                prepared.ms_preview_from = self._preview_source(prepared, camera_model, ready)
        return camera_model

    def _preview_source(self, prepared, camera_model, ready):
        """The map and knot reads a preview shades its multiple scattering from, built
        already: this look's (``ready``), else an earlier look's on the same geometry,
        lights and view (``ms_stale``: measured against dual scattering in
        docs/lookdev.md), else None (dual scattering)."""
        from usdhair.integrators import direct

        if self.options.ms != "photons" or prepared.shading.get("dual") is None:
            return None
        if ready:
            return "photon map", prepared.ms_photon_map, prepared.ms_knot_radiance
        stale = prepared.ms_stale
        if stale is None or stale[0] != photon_lights(prepared):
            return None
        if stale[2][0][2] != direct.knot_view(camera_model):
            return None
        return "previous look", stale[1], stale[2]

    def finish_frame(self, film, stats: Stats, **summary) -> RenderResult:
        """The film's images (the component layers the options or RenderVars ask for)
        with the render summary; ``summary`` adds integrator-specific entries."""
        scene = self.scene
        aovs = self.options.aovs
        if aovs is None and scene.settings.aovs:
            aovs = [a for a in scene.settings.aovs if a not in film_mod.BEAUTY_ALIASES]
        stats_summary = {
            "phases": stats.phases,
            "camera_rays": stats.camera_rays,
            "shadow_rays": stats.shadow_rays,
            "spp": film.samples,
            "resolution": [film.width, film.height],
            "curves": scene.n_curves,
            "triangles": scene.n_triangles,
            "lights": len(scene.lights),
            "syncs": dict(self.syncs),
            "warnings": list(self.warnings),
            "ms_preview": bool(self._prepared.ms_preview),
            "ms_preview_source": _preview_name(self._prepared),
        }
        if self.reshade is not None:
            start = self._reshade_counts or dict.fromkeys(self.reshade.counts, 0)
            stats_summary["reshade"] = {
                **{name: n - start[name] for name, n in self.reshade.counts.items()},
                "bytes": self.reshade.nbytes,
                "passes": len(self.reshade),
            }
        return RenderResult(film.images(aovs), {**stats_summary, **summary})

    def render(
        self, integrator=None, *, spp=None, checkpoint=None, resume=False, checkpoint_every=0, preview=False
    ) -> RenderResult:
        """Render the frame with ``integrator`` (``usdhair.integrators.base.Integrator``;
        default: the dual-scattering ``DirectIntegrator``).

        ``spp``: passes wanted (default ``options.spp``). ``checkpoint``: .npz path the film
        is written to every ``checkpoint_every`` passes (0: only at the end); with
        ``resume`` and an existing checkpoint its film is continued (its seed, resolution
        and integrator settings must match, else ValueError). Checkpoints need an
        integrator whose passes do not depend on the total (``resumable``). ``preview``:
        see ``begin_frame``."""
        integrator = integrator if integrator is not None else DirectIntegrator()
        if checkpoint is not None and not integrator.resumable:
            raise ValueError(f"the {integrator.name} integrator cannot continue a checkpointed film")
        spp = int(self.options.spp if spp is None else spp)
        stats = Stats()
        camera_model = self.begin_frame(stats, preview=preview)
        width, height = camera_model.width, camera_model.height
        film = None
        if checkpoint is not None:
            options = self.options
            expected = {
                "integrator": integrator.name,
                "seed": int(options.seed),
                "resolution": [int(width), int(height)],
                "curve_shape": options.curve_shape,
                **integrator.settings(),
            }
            meta = {**expected, "camera": options.camera, "time": options.time}
            if resume and os.path.exists(checkpoint):
                film, saved = checkpoint_mod.load_checkpoint(checkpoint)
                checkpoint_mod.check_compatible(checkpoint, saved, expected, integrator.checkpoint_defaults())
        if film is None:
            film = film_mod.Film(width, height)
        t0 = time.perf_counter()
        for s in range(film.samples, spp):
            integrator.render_pass(self._prepared, camera_model, film, s, self.options, stats)
            film.end_pass()
            if checkpoint is not None and checkpoint_every and film.samples % checkpoint_every == 0:
                checkpoint_mod.save_checkpoint_or_warn(self.warnings, checkpoint, film, meta)
            if self.options.progress:
                self.options.progress(s + 1, spp)
        stats.add("render", time.perf_counter() - t0)
        if checkpoint is not None:
            checkpoint_mod.save_checkpoint_or_warn(self.warnings, checkpoint, film, meta)
        return self.finish_frame(film, stats, **integrator.summary(stats))

    def close(self) -> None:
        if self._listener is not None:
            self._listener.Revoke()
            self._listener = None
        if self._delegate is not None:
            self._delegate.close()
            self._delegate = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def render(stage_or_path, **options) -> RenderResult:
    """Render a stage (``Usd.Stage`` or a file path) and return ``{aov: (H, W, C)}``.

    Keyword options are the fields of :class:`RenderOptions` (``spp``, ``seed``,
    ``resolution``, ``camera``, ``aovs``, ``time``, ``curve_shape``, ``skip_invalid``...).
    The result's ``stats`` holds timings per phase and ray counts."""
    from usdhair.usd.scene import open_stage

    stage = (
        open_stage(stage_or_path)
        if isinstance(stage_or_path, (str, bytes)) or hasattr(stage_or_path, "__fspath__")
        else stage_or_path
    )
    with RenderSession(stage, RenderOptions(**options), reshade_bytes=0) as session:
        return session.render()  # one render: nothing to keep
