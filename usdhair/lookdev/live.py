"""The live view: one stage, its look layer, and a progressive render that restarts on
every change.

One worker thread owns the rendering; every change (an edit, undo, the camera, the
rig, the AOV shown) goes through :meth:`LiveView.change`, which waits for the batch in
flight, applies the change under the same lock and restarts the refinement. Renders
go through ``RenderSession`` only: the session's change tracking decides what is
re-read (see docs/lookdev.md for what each edit costs today).

Refinement: first coarse images, each one sample per f × f pixels shown enlarged, f
halving from the largest that keeps ``COARSE_PIXELS`` across (``coarse_factors``: 4 then 2
for a 512-pixel view), their multiple scattering a dual-scattering preview: what a
viewport's start resolution is in Cycles or the negative AA levels of Arnold's
progressive render. Then batches of 1, 1, 2, then 4 samples at full size, each a
``session.render()`` with its own seed, averaged with weights equal to their sample
counts, up to ``spp`` samples; the first full batch replaces the coarse image. Batches
stay small because a change waits for the batch in flight. The session keeps each
batch's traced passes (its re-shade cache), so after a shading edit the same batches
only shade again; with ``--ms photons`` the first full batch after the photon map was
dropped is the session's preview (``ms_preview``), replaced, not averaged, by the map's
batches: a dual-scattering one is replaced by the first; one from the last look's knot
reads (a parameter edit in the same view) costs a re-shade, so it is refined to ``spp``
first and replaced once the map's batches have as many samples.
"""

from __future__ import annotations

import logging
import math
import threading
import time
from dataclasses import dataclass, field

import numpy as np
from numba import njit, prange

from usdhair.errors import UsdHairError
from usdhair.lookdev import frames
from usdhair.lookdev.look_layer import LookLayer
from usdhair.lookdev.staging import CAMERA, Staging
from usdhair.rendering import changes

BATCHES = (1, 1, 2, 4)  # the last size repeats
COARSE_PIXELS = 128  # the first coarse image is at least this many pixels across
# A change whose kind of work has always given its first full-size sample within this
# time skips the coarse images: they would only delay that sample (issue 12's first-image
# target for a shading edit).
FAST_FULL_SECONDS = 0.25
# The phases of a batch that a re-shade runs again (no tracing, walking or map building).
SHADING_PHASES = ("shade", "ms_knots", "ms_surface", "ms_gather")
SEED_STRIDE = 1_000_003  # batch k renders with seed + k * stride: distinct samples
log = logging.getLogger("usdhair.lookdev")


@dataclass
class Frame:
    version: int  # bumps on every published image
    generation: int  # bumps on every change (a new accumulation)
    png: bytes
    spp: int
    target_spp: int
    seconds: float  # since the change that started this generation
    aov: str
    warnings: list = field(default_factory=list)
    preview: bool = False  # the multiple scattering is dual scattering's until the photon map is built
    coarse: int = 1  # > 1: a coarse image, one sample per coarse x coarse pixels (spp 0)


def curve_prims(stage) -> list[str]:
    from pxr import UsdGeom

    return [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdGeom.BasisCurves)]


class LiveView:
    def __init__(
        self,
        stage,
        *,
        look_path: str | None = None,
        spp: int = 16,
        width: int = 512,
        seed: int = 0,
        shadows: str = "ribbons",
        ms: str | None = None,
        coarse: tuple | None = None,
    ):
        from usdhair.rendering.options import RenderOptions
        from usdhair.rendering.session import RenderSession

        self.stage = stage
        self.look = LookLayer(stage, look_path)
        self.staging = Staging(stage)
        self.prims = curve_prims(stage)
        self.target_spp = int(spp)
        self.seed = int(seed)
        self.aov = "beauty"
        self.resolution = view_resolution(stage, width)
        # The coarse images' factors (): none); default from the view's width.
        self.coarse = coarse_factors(self.resolution[0]) if coarse is None else tuple(int(f) for f in coarse)
        self.options = RenderOptions(
            spp=1,
            seed=seed,
            resolution=self.resolution,
            camera=CAMERA,
            skip_invalid=True,
            shadows=shadows,
            ms_map_seed=seed,  # one photon map for every batch (each batch has its own seed)
        )
        if ms is not None:
            self.options.ms = ms  # --ms dual: the instant preview (no photon map per edit)
        self.session = RenderSession(stage, self.options, ms_preview=True)
        self._cond = threading.Condition(threading.RLock())
        self._count_lock = threading.Lock()
        self._waiting = 0  # changes queued behind the batch in flight
        self._stopped = False
        self._listeners = []
        self._generation = 0
        self._restart()
        self.frame: Frame | None = None
        self.first_phases: dict = {}  # session phases of the first batch after the last change
        self.first_work: dict = {}  # its rays traced and re-shade counts
        self.full_phases: dict = {}  # the same of the first full-size batch
        self.full_work: dict = {}
        self.error: str | None = None
        self._version = 0
        self._full_seconds: dict = {}  # kinds of work -> seconds of its last first full batch
        self._shade_seconds = math.inf  # the last full batch's shading phases, per sample
        self._kinds = frozenset()  # the work the current change asked for
        self._thread = threading.Thread(target=self._run, name="usdhair-lookdev", daemon=True)
        self._thread.start()

    # -- changes --------------------------------------------------------------------------
    def change(self, apply, *args, **kwargs):
        """Run ``apply(*args)`` with the render paused, then restart the refinement.
        Exceptions from ``apply`` propagate (the view keeps its previous state)."""
        return self._paused(True, apply, *args, **kwargs)

    def read(self, fn, *args):
        """Run ``fn(*args)`` against the stage with the render paused; nothing restarts."""
        return self._paused(False, fn, *args)

    def _paused(self, restart, fn, *args, **kwargs):
        # Announce the wait first: the worker yields the lock to a waiting change
        # instead of starting its next batch.
        with self._count_lock:
            self._waiting += 1
        with self._cond:
            try:
                result = fn(*args, **kwargs)
                if restart:
                    self._restart()
            finally:
                with self._count_lock:
                    self._waiting -= 1
                self._cond.notify_all()
        return result

    def _restart(self):
        self._generation += 1
        self._sum = None
        self._spp_done = 0
        self._batch = 0
        self._previewed = False  # the sum holds preview batches
        self._coarse_images = None  # the change's latest coarse image, shown until a full batch
        self._coarse_done = 0  # coarse images rendered since the change
        self._coarse_factor = 1
        self._coarse_preview = False  # its multiple scattering is dual scattering's
        # A preview from the last look's knot reads is refined like the image itself; then
        # the exact batches (the same seeds: re-shaded) are summed apart, shown once they
        # have as many samples.
        self._refine_preview = False
        self._exact = None  # (sum, spp) of the exact batches while a refined preview is shown
        self._started = time.perf_counter()

    def set_aov(self, aov: str) -> None:
        from usdhair.rendering.film import BEAUTY, COMPONENTS

        if aov not in (BEAUTY, *COMPONENTS):
            raise UsdHairError(f"unknown AOV {aov!r}; choose from beauty, {', '.join(COMPONENTS)}")
        with self._cond:
            self.aov = aov
            if self._sum is not None or self._coarse_images is not None:  # same samples: no re-render
                self._publish()

    def subscribe(self, callback) -> None:
        """``callback()`` is called (from the worker thread) after each new frame."""
        self._listeners.append(callback)

    def unsubscribe(self, callback) -> None:
        if callback in self._listeners:
            self._listeners.remove(callback)

    # -- rendering ------------------------------------------------------------------------
    def _run(self):
        while True:
            with self._cond:
                while not self._stopped and (self._waiting or self._converged()):
                    self._cond.wait()
                if self._stopped:
                    return
                try:
                    if self._sum is None and self._batch == 0 and self._coarse_done == 0:
                        self._plan_coarse()
                    if self._sum is None and self._coarse_done < len(self.coarse):
                        self._render_coarse(self.coarse[self._coarse_done])
                    else:
                        self._render_batch()
                    self.error = None
                except Exception as error:  # shown in the page; the next change retries
                    if not isinstance(error, UsdHairError):
                        log.exception("look-dev render failed")
                    self.error = (
                        str(error)
                        if isinstance(error, UsdHairError)
                        else (f"internal error: {type(error).__name__}: {error}")
                    )
                    self._spp_done = self.target_spp
                    self._previewed, self._exact = False, None
                    self._notify()
            time.sleep(0)  # let a waiting change take the lock

    def _plan_coarse(self):
        """Before a change's first image: skip the coarse images for a parameter or light
        edit when every one of its kind (the work pending and what the sync kept) so far
        gave its first full-size sample within ``FAST_FULL_SECONDS``; the first of a kind
        that only shades again (``_shading_only``) is judged by the shading phases of the
        last full batch, per sample."""
        pending = self.session.pending()
        # A parameter or light edit may re-shade every kept pass, or walk every shadow (a
        # linked set, a moved light): the sync first (the render would do it), and what it
        # kept tells them apart. A camera edit always traces.
        reshadable = bool(pending) and pending <= {changes.PARAMS, changes.LIGHTS}
        if reshadable:
            self.session.sync()
            pending = (pending, self.session.kept)
        self._kinds = pending
        seconds = self._full_seconds.get(self._kinds)
        if seconds is None and reshadable and _shading_only(*pending, self.options.ms == "photons"):
            seconds = self._shade_seconds  # no such edit yet: a sample's shading, measured
        if reshadable and (math.inf if seconds is None else seconds) <= FAST_FULL_SECONDS:
            self._coarse_done = len(self.coarse)

    def _render_coarse(self, c: int):
        """A coarse image of the change: 1 sample per c x c block, each block's value
        repeated over its pixels (not averaged into the refinement)."""
        width, height = self.resolution
        self._coarse_done += 1
        self.options.spp = 1
        self.options.seed = self.seed
        self.options.resolution = (-(-width // c), -(-height // c))
        try:
            images = self.session.render(preview=True)
        finally:
            self.options.resolution = self.resolution
        self._coarse_images = {name: image for name, image in images.items() if name != "depth"}
        self._coarse_preview = bool(images.stats.get("ms_preview"))
        self._coarse_factor = c
        self._warnings = list(images.stats.get("warnings", []))
        if self._coarse_done == 1:  # the change's first image: what it cost
            self.first_phases = dict(images.stats.get("phases", {}))
            self.first_work = {k: images.stats.get(k) for k in ("camera_rays", "shadow_rays", "reshade")}
        self._publish()

    def _converged(self) -> bool:
        """Whether the view has its samples: a preview still waits for the exact image."""
        return self._spp_done >= self.target_spp and not self._previewed

    def _render_batch(self):
        if self._previewed and not self._refine_preview:  # the exact batches behind a preview
            done = self._exact[1] if self._exact is not None else 0
        else:
            done = self._spp_done
        batch = max(1, min(BATCHES[min(self._batch, len(BATCHES) - 1)], self.target_spp - done))
        self.options.spp = batch
        self.options.seed = self.seed + self._batch * SEED_STRIDE
        started = time.perf_counter()
        images = self.session.render(preview=self._refine_preview)
        first_of_change = self._sum is None
        phases = images.stats.get("phases", {})
        self._shade_seconds = sum(phases.get(name, 0.0) for name in SHADING_PHASES) / batch
        if first_of_change and batch == 1:
            # The slowest so far: one kind (``lights``) covers cheap edits (intensity) and
            # dear ones (a moved light walks its shadows again).
            seconds = time.perf_counter() - started
            self._full_seconds[self._kinds] = max(seconds, self._full_seconds.get(self._kinds, 0.0))
        preview = bool(images.stats.get("ms_preview"))
        self._batch += 1
        if self._sum is None:
            self._sum, self._spp_done, self._previewed = _new_sum(images, batch), batch, preview
            # The last look's reads cost a re-shade: refine them before the map is built.
            self._refine_preview = images.stats.get("ms_preview_source") == "previous look"
        elif self._previewed and preview:
            _add_to(self._sum, images, batch)
            self._spp_done += batch
        elif self._previewed:
            # The photon map's batches replace the preview once they have as many samples.
            if self._exact is None:
                self._exact = (_new_sum(images, batch), batch)
            else:
                _add_to(self._exact[0], images, batch)
                self._exact = (self._exact[0], self._exact[1] + batch)
            if self._exact[1] < min(self._spp_done, self.target_spp):
                return  # not shown yet
            (self._sum, self._spp_done), self._exact, self._previewed = self._exact, None, False
        else:
            _add_to(self._sum, images, batch)
            self._spp_done += batch
        if preview and (self._spp_done >= self.target_spp or not self._refine_preview):
            # The preview is done: the exact batches take its seeds (re-shaded, not traced).
            self._refine_preview, self._batch = False, 0
        if first_of_change:  # what the first full batch cost (sync, bvh, ...; for benchmarks)
            self.full_phases = dict(images.stats.get("phases", {}))
            self.full_work = {k: images.stats.get(k) for k in ("camera_rays", "shadow_rays", "reshade")}
            if self._coarse_images is None:  # no coarse image: this was the change's first
                self.first_phases, self.first_work = self.full_phases, self.full_work
        self._coarse_images = None
        self._warnings = list(images.stats.get("warnings", []))
        self._publish()

    def image(self, aov: str | None = None) -> np.ndarray:
        """The current accumulated (H, W, C) float32 image of ``aov`` (the coarse first
        image until the first full batch)."""
        if self._coarse_images is not None:
            return self._enlarged(self._coarse_images[aov or self.aov].astype(np.float32))
        return (self._sum[aov or self.aov] / max(self._spp_done, 1)).astype(np.float32)

    def _enlarged(self, image: np.ndarray) -> np.ndarray:
        """A coarse image at the view's size: each block of pixels shows its sample."""
        c = self._coarse_factor
        width, height = self.resolution
        return np.repeat(np.repeat(image, c, axis=0), c, axis=1)[:height, :width]

    def _display_png(self) -> bytes:
        """The PNG of the shown image; a coarse one goes through the display transform at
        its own size, then is enlarged (the transform costs per pixel)."""
        if self._coarse_images is not None:
            small = self._coarse_images[self.aov][..., :3]
            return frames.encode_png(self._enlarged(frames.to_display(small)))
        return frames.encode_png(frames.to_display(self.image()[..., :3]))

    def _publish(self):
        png = self._display_png()
        self._version += 1
        self.frame = Frame(
            version=self._version,
            generation=self._generation,
            png=png,
            spp=self._spp_done,
            target_spp=self.target_spp,
            seconds=time.perf_counter() - self._started,
            aov=self.aov,
            warnings=getattr(self, "_warnings", []),
            preview=self._coarse_preview if self._coarse_images is not None else self._previewed,
            coarse=self._coarse_factor if self._coarse_images is not None else 1,
        )
        self._notify()

    def _notify(self):
        for callback in list(self._listeners):
            callback()

    def wait_for(
        self, spp: int | None = None, generation: int | None = None, timeout: float = 120.0
    ) -> Frame:
        """Block until the current generation (or ``generation``) has ``spp`` samples
        (default: the target, and not a preview's); for tests, benchmarks and the turntable."""
        deadline = time.monotonic() + timeout
        want = self.target_spp if spp is None else spp
        while time.monotonic() < deadline:
            frame = self.frame
            gen = self._generation if generation is None else generation
            if self.error and self._spp_done >= self.target_spp:
                raise UsdHairError(self.error)
            if frame is not None and frame.generation >= gen and frame.spp >= min(want, self.target_spp):
                if spp is not None or not frame.preview:
                    return frame
            time.sleep(0.005)
        raise TimeoutError(f"no {want}-spp frame within {timeout:g} s")

    @property
    def generation(self) -> int:
        return self._generation

    def close(self):
        with self._cond:
            self._stopped = True
            self._cond.notify_all()
        self._thread.join(timeout=30)
        self.session.close()


def _shading_only(pending, kept, photons: bool) -> bool:
    """Whether a synced edit re-shades the kept passes without walking or summing a shadow
    row again: parameters that keep the crossing tables (any, under ``--ms photons``: its
    passes read no Tf), or light intensities and colours."""
    if pending == {changes.PARAMS}:
        return photons or "crossing tables" in kept
    return pending == {changes.LIGHTS} and "light directions" in kept


def _new_sum(images, batch: int) -> dict:
    """A new accumulation: each AOV but depth in float64, times its batch's samples."""
    return {
        name: np.multiply(image, float(batch), dtype=np.float64)
        for name, image in images.items()
        if name != "depth"
    }


def _add_to(total: dict, images, batch: int) -> None:
    """``total[aov] += images[aov] · batch`` in place (no temporaries: each is 512² × 4 × 8
    bytes, and a fresh one costs its page faults every batch)."""
    for name, acc in total.items():
        _accumulate(acc.reshape(-1), np.ascontiguousarray(images[name]).reshape(-1), float(batch))


@njit(cache=True, fastmath=False, parallel=True)
def _accumulate(total, image, weight):
    # float64(image) · weight added in float64: what ``total += image.astype(f8) * w`` adds.
    for i in prange(total.shape[0]):
        total[i] += np.float64(image[i]) * weight


def coarse_factors(width: int) -> tuple:
    """The coarse images' factors for a view ``width`` pixels across: powers of two, from
    the largest that keeps ``COARSE_PIXELS`` across down to 2 (512: (4, 2); under 256:
    none). Each costs about 1/f² of a full-size sample."""
    factors = []
    f = 2
    while width // f >= COARSE_PIXELS:
        factors.append(f)
        f *= 2
    return tuple(reversed(factors))


def view_resolution(stage, width: int) -> tuple[int, int]:
    """``width`` pixels across at the render settings' aspect (640×480 without)."""
    from usdhair.usd.scene import DEFAULT_RESOLUTION

    from pxr import UsdRender

    w, h = DEFAULT_RESOLUTION
    for prim in stage.Traverse():
        if prim.IsA(UsdRender.Settings):
            value = UsdRender.Settings(prim).GetResolutionAttr().Get()
            if value is not None and value[0] > 0 and value[1] > 0:
                w, h = int(value[0]), int(value[1])
            break
    return int(width), max(1, round(width * h / w))
