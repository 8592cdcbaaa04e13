"""What every shading model provides, so that both integrators dispatch through one
registry (``usdhair.shading.models``) and adding a model is one module plus one line
there (docs/adding_a_model.md).

A model is a ``ShadingModel``: which curves it shades, its per-scene precomputation, the
default integrator's batch ``shade`` and the path tracer's batch kernels (``PathKernels``).
Directions are world-space (K, 3) arrays: ``wi`` toward the light, ``wr`` toward the
viewer, ``tangent`` the fiber's; ``h`` is the trace's offset across the fiber (measured
along D × T, D the arriving ray); ``curve`` indexes the per-curve arrays. No function
multiplies by the light or by cos θi: the integrators do.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np


class ShadingPoints(NamedTuple):
    """K hair points the default integrator shades for one light, with their shadow path."""

    wi: np.ndarray  # (K, 3) float32
    wr: np.ndarray  # (K, 3) float32
    tangent: np.ndarray  # (K, 3) float32
    h: np.ndarray  # (K,) float32
    curve: np.ndarray  # (K,) int32
    log_tf: np.ndarray  # (K, 3) Σ log af over the hairs the shadow path crossed
    sigma2: np.ndarray  # (K, 3) Σ β̄f² over the same crossings
    direct_fraction: np.ndarray  # (K,) share of the light that crossed no hair


class PrepareContext(NamedTuple):
    """What ``ShadingModel.prepare`` may read besides the parameters."""

    options: object  # the session's RenderOptions (e.g. ``dual_tables`` settings)
    cache: dict  # lives as long as the session: per-model caches across commits


class PathKernels(NamedTuple):
    """The path tracer's view of a model, float64 batch functions over K vertices.

    ``lobes(data, curve, wi, wr, tangent, h) -> (K, n, 3)``: f per component at the
    camera's vertex, in the order of ``components`` (film component names).
    ``scatter(data, curve, wi, wr, tangent, h) -> (K, 3)``: f that later vertices use;
    ``sample(data, curve, wr, tangent, h, u (K, 4)) -> (wi, weight, pdf, backward)``
    draws ωi with weight f cos θi / pdf, pdf per solid angle (0: no sample) and whether
    it scattered backward (|φ| < π/2); ``pdf(data, curve, wi, wr, tangent, h) -> (K,)``.
    The last three are None for a model whose paths end at the camera's vertex.

    ``light_side_normalized``: ``scatter`` divides by an albedo of the light side's
    inclination (θ of ``wi``; the artist's normalized set). A photon, whose light side is
    the direction it arrived from, then weighs its drawn direction by ``scatter(arriving,
    drawn)``; any other model's photon takes the sampler's own weight, which holds the
    fiber offset h on the arriving ray, as the hit measured it.

    ``walk_inputs(data) -> tuple of arrays``: what ``scatter``, ``sample`` and ``pdf`` read
    (a photon map built from them holds while they are equal); None: every array of
    ``data``."""

    components: tuple
    lobes: Callable
    scatter: Callable | None = None
    sample: Callable | None = None
    pdf: Callable | None = None
    light_side_normalized: bool = False
    walk_inputs: Callable | None = None


@dataclass(frozen=True)
class ShadingModel:
    """One shading model as both integrators see it."""

    name: str
    claims: Callable  # (params) -> (n,) bool: the curves it shades (disjoint from the others')
    prepare: Callable  # (params, curves (n,) bool, PrepareContext) -> data, once per commit
    components: tuple  # film components ``shade`` returns, in order
    shade: Callable  # (data, ShadingPoints) -> (K, len(components), 3) float32
    path: PathKernels
    # True: ``shade`` reads the shadow terms itself; False: the integrator multiplies it by
    # the shadow path's transmittance Tf = exp(log_tf).
    reads_shadow_terms: bool = False
    # (data) -> (af (m, n_theta, 3), beta2 (m, n_theta, 3), curve_row (n,) int32, −1: none):
    # what one crossing of its curves does to a shadow path; None: the default crossing.
    crossings: Callable | None = None
