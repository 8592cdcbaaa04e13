"""What a render is asked for (``RenderOptions``) and what it returns (``RenderResult``,
``Stats``): plain types shared by the session, the integrators and the CLI."""

from __future__ import annotations

import time
from dataclasses import dataclass, field

# Multiple-scattering estimators of the artist model under the default integrator:
# 'dual' Zinke's dual scattering (usdhair.shading.dual), 'transport' tabulated transport
# per parameter set (usdhair.shading.ms_tables, ms_transport), 'splat' light tracing with
# camera connections (usdhair.integrators.light_tracing), 'photons' the photon map read
# once per strand knot toward the camera (usdhair.integrators.knot_radiance, photon_map),
# 'gather' a one-bounce final gather over the same map (usdhair.integrators.final_gather).
MS_METHODS = ("dual", "transport", "splat", "photons", "gather")
PHOTON_MAP_METHODS = ("photons", "gather")
DEFAULT_MS = "photons"


@dataclass
class RenderOptions:
    spp: int = 4
    seed: int = 0
    resolution: tuple | None = None  # (width, height); None: render settings, else 640x480
    camera: str | None = None  # camera prim path; None: render settings camera
    aovs: list | None = None  # component layers to write; None: RenderVars, else all
    time: float | None = None  # USD time code; None: the default time
    curve_shape: str = "round"  # 'round' tubes or 'flat' ray-facing ribbons
    skip_invalid: bool = False  # render a stage with validation errors anyway
    validate: bool = True
    progress: object = None  # callable(done, total) or None
    shadows: str = "ribbons"  # shadow method (usdhair.embree.shadows.METHODS, docs/shadows.md)
    dual_tables: object = None  # shading.dual.TableSettings to measure table convergence; None: defaults
    ms: str = DEFAULT_MS  # artist multiple-scattering estimator (MS_METHODS, docs/multiple_scattering.md)
    ms_photons: int = (
        0  # photons per light (splat: per pass, 0: one per pixel; photons: per frame, 0: default)
    )
    # The photon map's seed (None: the render's): a progressive view that renders each batch
    # with its own seed keeps one map for all of them instead of building one per batch.
    ms_map_seed: int | None = None

    def __post_init__(self):
        if self.spp < 1:
            raise ValueError("spp must be at least 1")
        if self.curve_shape not in ("round", "flat"):
            raise ValueError("curve_shape must be 'round' or 'flat'")
        from usdhair.embree.shadows import METHODS

        if self.shadows not in METHODS:
            raise ValueError(f"shadows must be one of {', '.join(METHODS)}")
        if self.ms not in MS_METHODS:
            raise ValueError(f"ms must be one of {', '.join(MS_METHODS)}")
        if int(self.ms_photons) < 0:
            raise ValueError("ms_photons must be at least 0")


class RenderResult(dict):
    """``{aov: (H, W, C) float32}`` plus ``stats`` (timings per phase, rays traced...)."""

    def __init__(self, images, stats):
        super().__init__(images)
        self.stats = stats


@dataclass
class Stats:
    phases: dict = field(default_factory=dict)
    camera_rays: int = 0
    shadow_rays: int = 0
    bounce_rays: int = 0  # path tracer: continuation rays traced
    max_throughput: float = 0.0  # path tracer: largest path throughput after Russian roulette

    def add(self, phase, seconds):
        self.phases[phase] = self.phases.get(phase, 0.0) + seconds


class Timer:
    """``with Timer(stats, phase):`` adds the block's wall time to ``stats`` under ``phase``."""

    def __init__(self, stats, phase):
        self.stats, self.phase = stats, phase

    def __enter__(self):
        self.start = time.perf_counter()

    def __exit__(self, *exc):
        self.stats.add(self.phase, time.perf_counter() - self.start)
