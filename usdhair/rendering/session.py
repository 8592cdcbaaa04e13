"""A render session: Hydra's sync / commit / execute, kept open for look-dev.

- **sync** reads the stage: geometry, camera, lights and settings when geometry changed;
  only the shading parameters when only ``hair:`` attributes (or their ``primvars:hair:``
  overrides) changed. A ``Usd.Notice.ObjectsChanged`` listener tells the two apart.
- **commit** rebuilds the Embree scene (only after a geometry change) and each shading
  model's data (``usdhair.shading.models``): dual-scattering tables per distinct parameter
  set (cached, so an edit rebuilds only the sets it changed), physical-model constants.
- **execute** (``render``) runs an integrator's sample passes (``usdhair.integrators``:
  the default ``DirectIntegrator`` or ``PathIntegrator``) into a fresh film.

    session = RenderSession(stage, RenderOptions(spp=4))
    images = session.render()
    prim.GetAttribute("hair:specular:roughness").Set(12.0)
    images = session.render()   # re-shades; no geometry read, no BVH rebuild
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass

import numpy as np

from usdhair.errors import SceneError, ValidationFailed
from usdhair.integrators import checkpoint as checkpoint_mod
from usdhair.integrators.direct import DirectIntegrator
from usdhair.rendering import film as film_mod
from usdhair.rendering import lights as lights_mod
from usdhair.rendering.options import RenderOptions, RenderResult, Stats
from usdhair.shading import models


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
    ms_knot_radiance: object = None  # (key, knot_radiance.KnotRadiance) of the camera (ms 'photons')


def _is_shading_property(path) -> bool:
    if not path.IsPropertyPath():
        return False
    name = path.name
    return name.startswith("hair:") or name.startswith("primvars:hair:")


class RenderSession:
    def __init__(self, stage, options: RenderOptions | None = None):
        from pxr import Tf, Usd

        self.stage = stage
        self.options = options or RenderOptions()
        self.scene = None
        self.findings = []
        self.warnings = []
        self._delegate = None
        self._prepared = None
        self._model_cache = {}  # shading models' caches across commits (dual: its TableCache)
        self._geometry_dirty = True
        self._params_dirty = True
        self._synced_time = None  # options.time of the last geometry sync
        self._listener = Tf.Notice.Register(Usd.Notice.ObjectsChanged, self._on_objects_changed, stage)
        self.syncs = {"geometry": 0, "params": 0}

    # -- change tracking ---------------------------------------------------------------
    def _on_objects_changed(self, notice, sender):
        changed = list(notice.GetResyncedPaths()) + list(notice.GetChangedInfoOnlyPaths())
        for path in changed:
            if _is_shading_property(path):
                self._params_dirty = True
            else:
                self._geometry_dirty = True

    def invalidate(self, geometry: bool = True) -> None:
        if geometry:
            self._geometry_dirty = True
        self._params_dirty = True

    # -- sync + commit -----------------------------------------------------------------
    def _time(self):
        from pxr import Usd

        return Usd.TimeCode.Default() if self.options.time is None else Usd.TimeCode(self.options.time)

    def _validate(self):
        """Run the usdhair checks on the frame about to be rendered; return prims to skip.

        The stock USD validators are left to ``usdhair validate``: their stage-hygiene
        errors (no defaultPrim, no metersPerUnit) do not stop a render."""
        if not self.options.validate:
            return set()
        from usdhair.usd import validation as validate

        findings = validate.check_stage(
            self.stage, time=self.options.time, stock=False, for_render=True, ms_estimator=self.options.ms
        )
        self.findings = findings
        errors = [f for f in findings if f.severity == "error"]
        if errors and not self.options.skip_invalid:
            raise ValidationFailed(
                f"{len(errors)} validation error(s); fix them or pass --skip-invalid",
                errors,
                file=self.stage.GetRootLayer().identifier,
            )
        skipped = validate.prims_to_skip(findings)
        for finding in findings:
            if finding.severity == "warning":  # shown, never blocking (usdhair validate: all)
                self.warnings.append("validation: " + finding.format().removeprefix("warning: "))
        for finding in errors:
            action = "skipped" if finding.prim_path in skipped else "clamped"
            self.warnings.append(f"skip-invalid ({action}): {finding.format()}")
        return skipped

    def sync(self, stats: Stats | None = None) -> None:
        from usdhair.usd import scene as scene_mod

        stats = stats if stats is not None else Stats()

        t0 = time.perf_counter()
        if self.options.time != self._synced_time:
            self._geometry_dirty = True  # another frame: anything may be animated
        if self._geometry_dirty:
            self._synced_time = self.options.time
            self.warnings = []
            skipped = self._validate()
            self.scene = scene_mod.extract_scene(
                self.stage,
                self._time(),
                camera_path=self.options.camera,
                skip=skipped,
                warnings=self.warnings,
            )
            stats.add("sync", time.perf_counter() - t0)
            t1 = time.perf_counter()
            if self._delegate is None:
                from usdhair.rendering.delegate import RenderDelegate

                self._delegate = RenderDelegate(self.options.curve_shape)
            self._delegate.populate(self.scene)
            stats.add("bvh", time.perf_counter() - t1)
            self.syncs["geometry"] += 1
            self._prepared = None
        elif self._params_dirty:
            # Validation ran at the geometry sync; edited values are clamped to the
            # schema's hard limits by params.py, with a warning each.
            self.warnings = [w for w in self.warnings if w.startswith(("skip-invalid", "validation"))]
            self.scene.params = scene_mod.extract_params(
                self.stage, self.scene, self._time(), warnings=self.warnings
            )
            stats.add("sync", time.perf_counter() - t0)
            self.syncs["params"] += 1
            self._prepared = None
        self._geometry_dirty = False
        self._params_dirty = False
        if self._prepared is None:
            t2 = time.perf_counter()
            self._prepared = self._prepare()
            stats.add("tables", time.perf_counter() - t2)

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

    def begin_frame(self, stats: Stats):
        """Sync, check there is a camera, and return the frame's ``CameraModel``."""
        from usdhair.rendering.camera import CameraModel

        self.sync(stats)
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
        return CameraModel.from_scene_camera(scene.camera, width, height, scene.settings.pixel_aspect_ratio)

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
        }
        return RenderResult(film.images(aovs), {**stats_summary, **summary})

    def render(
        self, integrator=None, *, spp=None, checkpoint=None, resume=False, checkpoint_every=0
    ) -> RenderResult:
        """Render the frame with ``integrator`` (``usdhair.integrators.base.Integrator``;
        default: the dual-scattering ``DirectIntegrator``).

        ``spp``: passes wanted (default ``options.spp``). ``checkpoint``: .npz path the film
        is written to every ``checkpoint_every`` passes (0: only at the end); with
        ``resume`` and an existing checkpoint its film is continued (its seed, resolution
        and integrator settings must match, else ValueError). Checkpoints need an
        integrator whose passes do not depend on the total (``resumable``)."""
        integrator = integrator if integrator is not None else DirectIntegrator()
        if checkpoint is not None and not integrator.resumable:
            raise ValueError(f"the {integrator.name} integrator cannot continue a checkpointed film")
        spp = int(self.options.spp if spp is None else spp)
        stats = Stats()
        camera_model = self.begin_frame(stats)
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
    with RenderSession(stage, RenderOptions(**options)) as session:
        return session.render()
