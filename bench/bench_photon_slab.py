"""The photon estimator (``--ms photons``) on a slab of real fibres against the slab Monte Carlo.

Issue 9's slab test: "the new estimator against the independent slab Monte Carlo within
5 % for af(0) from 0.3 to 0.85, depths 0.5-12 free paths". The photon estimator renders
fibres, so the slab is built as fibres in USD:

- **The slab** (``build_slab_stage``): straight linear curves along +x filling
  z ∈ [−depth, 0], ``radius = FREE_PATH / RADIUS_RATIO`` (r = ℓ/40), at the number
  density n = 1 / (2 r ℓ) that makes one free path per unit length across the fibres
  (ℓ = 1 scene unit), as the Monte Carlo's medium (σt(ω) = cos θ). The fibres are short
  (``FIBRE_LENGTH`` = 2 ℓ, two segments) and placed independently in 3D, so a line
  crosses them as a Poisson process at that rate (the Monte Carlo's exponential free
  path) while the slab's realization averages along x as well as y. Their count is fixed
  per block of ``BLOCK`` × ``BLOCK`` ℓ of the top face (positions uniform within the
  block), which removes the realization's density fluctuations at the scale of the
  measured region without changing the local Poisson statistics. The slab is
  ``width(depth)`` wide in x and y; the cameras see its central ``REGION`` fraction.
- **Light and cameras**: one normalized distant light of angle 0 and intensity 1
  (irradiance E = 1 at normal incidence) from ``LIGHT`` (inclination to the fibres,
  azimuth about +x from +y toward +z, as tests/test_dual.py ``direction``); an
  orthographic camera above looking down −z (top) and one below looking up (bottom).
- **The quantity**: the mean over the camera's pixels of volumeDiffuse +
  volumeTransmission, i.e. the radiance of light with two or more fibre events leaving the
  slab toward the camera, per unit E. The Monte Carlo (``slab_radiance_mc``; the walk,
  normalized fibre function and proposal of tests/test_dual.py ``slab_monte_carlo``)
  estimates the same radiance by a point estimate at every event k of a photon:
  L/E = (wi_z / N) Σ w_k f′s_norm(ω_k → ωo) cos θo e^(−τ(z_k, ωo)) / |ωo_z|, filed as
  single (k = 1), volumeDiffuse (an earlier event scattered backward, |φ| < π/2) or
  volumeTransmission (docs/multiple_scattering.md "What is being estimated"). The direct
  components of the renders (single scattering, f′s not normalized) are compared with
  the Monte Carlo's single order times max ρ(θi): a check of the normalization and of how
  closely the real fibres make the statistical medium.
- **Also**: our path tracer (``--integrator path``, 64 bounces) on the same USD slab.

Usage (from the repository root):

    .venv/bin/python bench/bench_photon_slab.py                      # 3 looks x 3 depths, top + bottom
    .venv/bin/python bench/bench_photon_slab.py --looks af0.30 --depths 2 --cells 48,96
    .venv/bin/python bench/bench_photon_slab.py --no-path            # photons only

Prints a markdown table: per look, depth and side, the Monte Carlo's radiance (R G B),
photons / MC and path / MC of vD + vT per channel with their noise (± one standard error
from ``--seeds`` independent renders, each a new slab realization and photon map),
single-scattering render / MC, vD share, the edge effect of the finite slab, and the
seconds per render.

Measured with the estimator of commit 3be4607 (``--no-path --mc-photons 2000000 --seeds 4``,
15 min on the shared 2-core machine): over the 48 channel-cases with MC radiance above 1e-3
(3 looks, depths 0.5 / 2 / 12, top and bottom), photons / MC 0.937-1.135 (42 within 5 %, 44
counting two at 0.950; median |deviation| 2.0 %); the misses are the 12-deep slab's bottom
(R, a signal of 0.006-0.01 read to ±9-20 %), af(0) 0.28 at depth 0.5, bottom, G B (0.95, 0.94
± 0.02) and the blue channel at the 12-deep slab's top (0.942-0.950 ± 0.005). At commit
651307c (2 renders, with path): path / MC 0.686-1.081 (42 % within 5 %). The path
tracer's distance from the MC is the real fibres' own correlations, which the
statistical medium does not have: at depth 0.5, bottom, af(0) 0.28, path / MC rises
0.78 / 0.83 / 0.89 / 0.93 (R) with ℓ/r = 20 / 40 / 80 / 160 (``--radius-ratio``), photons /
MC 0.96 / 0.96 / 0.99 / 0.99; so photons / path, the estimator against the transport in
the same fibres, is 1.16-1.18 (R G B) at ℓ/r = 40 there. A second light (``--light=-40,80``,
depth 2, af(0) 0.28 and 0.83, both sides): photons / MC 0.989-1.022, path / MC 0.880-1.027.
"""

from __future__ import annotations

import argparse
import glob
import hashlib
import inspect
import math
import os
import sys
import time

import numpy as np
from numba import njit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
for sub in ("", "tests"):
    if os.path.join(ROOT, sub) not in sys.path:
        sys.path.insert(0, os.path.join(ROOT, sub))

import test_dual as td  # noqa: E402  (parameter sets, slab Monte Carlo helpers)

import usdhair  # noqa: E402,F401  (registers the schema before pxr opens a stage)
from usdhair.shading import artist  # noqa: E402
from usdhair.shading import layout as L  # noqa: E402

D = math.radians
FREE_PATH = 1.0  # ℓ, scene units
RADIUS_RATIO = 40.0  # ℓ / r
FIBRE_LENGTH = 2.0  # ℓ: each fibre, two linear segments of 1 ℓ
BLOCK = 6.0  # ℓ: fibre count fixed per BLOCK x BLOCK of the top face (2 ℓ blocks: -5 % pairs at 0.5 ℓ)
REGION = 0.5  # the cameras see this fraction of the slab's width, centred
LIGHT = (20.0, 60.0)  # inclination to the fibres, azimuth (degrees), as bench_ms's slab
# Transmission scale of td.forward_row() -> af(0) of its brightest channel (bench_ms LOOKS)
LOOKS = {"af0.30": 0.25, "af0.49": 1.0, "af0.74": 4.0, "af0.84": 8.0}
DEPTHS = (0.5, 2.0, 12.0)
SIDES = ("top", "bottom")
VIEWS = {"top": np.array([0.0, 0.0, 1.0]), "bottom": np.array([0.0, 0.0, -1.0])}  # toward the camera


def width_for(depth):
    """Slab width and length (ℓ). The Monte Carlo simulates this finite slab (column
    'edge' of the table: its vD + vT over the infinite slab's, R)."""
    return float(max(24.0, 4.0 * depth))


def look_row(tt_scale):
    """tests/test_dual.py forward_row with its Transmission scale set, glint variation 0
    (every strand the same function, so ρ normalizes each exactly)."""
    row = td.forward_row()
    row[L.TT_SCALE] = tt_scale
    row[L.G_VARIATION] = 0.0
    return row


# --- the slab in USD ------------------------------------------------------------------


def fibre_segments(depth, width, seed, radius=FREE_PATH / RADIUS_RATIO, length=FIBRE_LENGTH):
    """Centres (N, 3) of fibres along x: a fixed count per BLOCK² of the top face (the
    expected n · depth · BLOCK² / length, stochastically rounded), uniform within it."""
    rng = np.random.default_rng(seed)
    density = 1.0 / (2.0 * radius * FREE_PATH)  # fibres per unit area of the y-z section
    blocks = max(1, int(round(width / BLOCK)))
    b = width / blocks
    per_block = density * depth * b * b / length
    counts = np.floor(per_block + rng.uniform(size=(blocks, blocks))).astype(np.int64)
    total = int(counts.sum())
    ix = np.repeat(np.repeat(np.arange(blocks), blocks), counts.reshape(-1))
    iy = np.repeat(np.tile(np.arange(blocks), blocks), counts.reshape(-1))
    centres = np.empty((total, 3))
    centres[:, 0] = -0.5 * width + (ix + rng.uniform(size=total)) * b
    centres[:, 1] = -0.5 * width + (iy + rng.uniform(size=total)) * b
    centres[:, 2] = -depth * rng.uniform(size=total)
    return centres


def _author_look(prim, row):
    """The artist single-scattering set ``row`` (layout columns, radians) on the prim's
    hair:* attributes (schema units), multiple scattering on, linked, adjustments neutral."""
    from usdhair.usd import hair_schema

    specs = hair_schema.hair_params()
    for name, array, column, width in L.PACKING:
        if array != "single":
            continue
        spec = specs[name]
        unit = spec.packed(np.ones(width))  # schema unit -> packed (radians for degrees)
        value = row[column : column + width] / unit
        attr = prim.GetAttribute(name)
        attr.Set(tuple(float(v) for v in value) if width == 3 else float(value[0]))
    prim.GetAttribute("hair:multipleScattering:enable").Set(True)
    prim.GetAttribute("hair:multipleScattering:linked").Set(True)
    for comp in ("volumeDiffuse", "volumeTransmission"):
        prim.GetAttribute(f"hair:{comp}:color").Set((1.0, 1.0, 1.0))
        prim.GetAttribute(f"hair:{comp}:scale").Set(1.0)
    prim.GetAttribute("hair:volumeDiffuse:angularOffset").Set(0.0)
    prim.GetAttribute("hair:volumeDiffuse:roughness").Set(1.0)


def build_slab_stage(
    row, depth, seed=0, width=None, light=LIGHT, resolution=(32, 32), path=None, radius_ratio=RADIUS_RATIO
):
    """The slab of ``depth`` free paths as a USD stage: /World/Slab (linear BasisCurves,
    HairShadingAPI with ``row``), /World/Key (normalized distant light, E = 1),
    /World/CamTop and /World/CamBottom (orthographic, the central REGION of the slab)."""
    from pxr import Gf, Usd, UsdGeom, UsdLux, UsdRender

    width = width_for(depth) if width is None else float(width)
    radius = FREE_PATH / float(radius_ratio)
    centres = fibre_segments(depth, width, seed, radius)
    n = len(centres)
    pts = np.repeat(centres[:, None, :], 3, axis=1)
    pts[:, :, 0] += np.array([-0.5, 0.0, 0.5]) * FIBRE_LENGTH
    stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.z)
    UsdGeom.SetStageMetersPerUnit(stage, 0.001)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    curves = UsdGeom.BasisCurves.Define(stage, "/World/Slab")
    curves.CreateTypeAttr("linear")
    curves.CreateCurveVertexCountsAttr(np.full(n, 3, np.int32))
    curves.CreatePointsAttr(pts.reshape(-1, 3).astype(np.float32))
    curves.CreateWidthsAttr([2.0 * radius])
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    lo, hi = pts.reshape(-1, 3).min(axis=0) - radius, pts.reshape(-1, 3).max(axis=0) + radius
    curves.CreateExtentAttr([Gf.Vec3f(*lo.tolist()), Gf.Vec3f(*hi.tolist())])
    prim = curves.GetPrim()
    prim.ApplyAPI("HairShadingAPI")
    _author_look(prim, row)
    seen = REGION * width
    for name, z, flip in (("CamTop", 10.0, False), ("CamBottom", -depth - 10.0, True)):
        cam = UsdGeom.Camera.Define(stage, f"/World/{name}")
        cam.CreateProjectionAttr("orthographic")
        cam.CreateHorizontalApertureAttr(float(seen * 10))  # tenths of a scene unit
        cam.CreateVerticalApertureAttr(float(seen * 10))
        cam.CreateClippingRangeAttr(Gf.Vec2f(0.1, 100 + depth))
        cam.AddTranslateOp().Set(Gf.Vec3d(0, 0, z))
        if flip:
            cam.AddRotateXOp().Set(180.0)  # looks up +z
    key = UsdLux.DistantLight.Define(stage, "/World/Key")
    wi = td.direction(D(light[0]), D(light[1]))
    rot = Gf.Rotation(Gf.Vec3d(0, 0, 1), Gf.Vec3d(*wi))
    key.AddOrientOp().Set(Gf.Quatf(rot.GetQuat()))
    key.CreateIntensityAttr(1.0)
    key.CreateNormalizeAttr(True)
    key.CreateAngleAttr(0.0)
    settings = UsdRender.Settings.Define(stage, "/Render/Settings")
    settings.CreateResolutionAttr(Gf.Vec2i(*resolution))
    settings.CreateCameraRel().SetTargets(["/World/CamTop"])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/Settings")
    if path:
        stage.Save()
    return stage


# --- rendering ------------------------------------------------------------------------

DIRECT_AOVS = ("specular", "transmission", "subspecular", "glints")


def render_means(
    stage, side, integrator="photons", spp=4, seed=0, photons=0, resolution=(32, 32), cells=None
):
    """Mean over the camera's pixels of (single, vD, vT), each (3,), and the seconds taken.
    ``cells`` overrides photon_map.GRID_CELLS for this render (an experiment: the file is
    not edited)."""
    from usdhair.integrators import photon_map
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    camera = "/World/CamTop" if side == "top" else "/World/CamBottom"
    options = RenderOptions(
        spp=spp,
        seed=seed,
        resolution=resolution,
        camera=camera,
        validate=False,
        shadows="exact",
        ms="photons",
        ms_photons=int(photons),
    )
    saved = photon_map.GRID_CELLS
    started = time.perf_counter()
    try:
        if cells:
            photon_map.GRID_CELLS = int(cells)
        with RenderSession(stage, options) as session:
            if integrator == "path":
                from usdhair.integrators.path import PathIntegrator, PathOptions

                images = session.render(PathIntegrator(PathOptions(max_bounces=64)))
            else:
                images = session.render()
    finally:
        photon_map.GRID_CELLS = saved
    seconds = time.perf_counter() - started

    def mean(name):
        return images[name][..., :3].astype(np.float64).mean(axis=(0, 1))

    single = sum(mean(n) for n in DIRECT_AOVS)
    return single, mean("volumeDiffuse"), mean("volumeTransmission"), seconds


# --- the Monte Carlo ------------------------------------------------------------------

LATERAL_BINS = 64  # of 1 ℓ: the lateral distance (max norm) of an event from the photon's entry


@njit(cache=True, fastmath=False)
def slab_radiance_mc(
    p, rho_max, n_photons, depth, wi, views, lobe_prob, phi_pdf, phi_cdf, seed, half_width, half_seen
):
    """Radiance leaving the slab z ∈ [−depth, 0] toward each of ``views`` (unit vectors
    toward the camera; +z above the top, −z below the bottom), per unit irradiance of the
    distant light from ``wi``: out[view, kind (0 single, 1 vD, 2 vT), rgb], and
    lateral[view, bin, rgb]: the vD + vT radiance by the max-norm distance in (x, y) of
    its event from the photon's entry point (1 ℓ bins; the last bin takes the rest).

    The walk, kernel f′s / max_rgb ρ(θin) and proposal are tests/test_dual.py's
    ``slab_monte_carlo`` (same medium: σt(ω) = cos θ); at every event k of a photon of
    weight w the point estimate toward ωo is w f′s_norm(ωk → ωo) cos θo e^(−τ) / |ωo_z|
    (the emission toward ωo of the event's unit volume, attenuated to the face).

    ``half_width`` = inf: the infinite slab (photons enter at the origin, radiance per unit
    area). Finite: the slab |x|, |y| ≤ half_width as the renderer's, lit on its top and on
    the side faces the light sees (photons start uniformly over them, in proportion to
    their projected areas), photons leave through any face, and only events within the
    seen column |x|, |y| ≤ half_seen count, averaged over its area."""
    np.random.seed(seed)
    n_views = views.shape[0]
    out = np.zeros((n_views, 3, 3))
    lateral = np.zeros((n_views, LATERAL_BINS, 3))
    f = np.empty(3)
    alphas = np.empty(4)
    betas = np.empty(4)
    for x in range(4):
        alphas[x], betas[x] = artist.lobe_offset_width(p, x)
    theta_o = np.empty(n_views)
    az_o = np.empty(n_views)
    for v in range(n_views):
        theta_o[v] = math.asin(views[v, 0])
        az_o[v] = math.atan2(views[v, 2], views[v, 1])
    d = np.empty(3)
    finite = half_width < np.inf
    w2 = 2.0 * half_width
    a_top = w2 * w2 * abs(wi[2]) if finite else 1.0
    a_y = w2 * depth * abs(wi[1]) if finite else 0.0
    a_x = w2 * depth * abs(wi[0]) if finite else 0.0
    a_lit = a_top + a_y + a_x
    if finite:
        scale = a_lit / (n_photons * 4.0 * half_seen * half_seen)
    else:
        scale = wi[2] / n_photons
    for _ in range(n_photons):
        d[0], d[1], d[2] = -wi[0], -wi[1], -wi[2]
        px, py, z = 0.0, 0.0, 0.0
        if finite:
            face = np.random.random() * a_lit
            u1 = (2.0 * np.random.random() - 1.0) * half_width
            u2 = np.random.random()
            if face < a_top:
                px, py = u1, (2.0 * u2 - 1.0) * half_width
            elif face < a_top + a_y:
                px, py, z = u1, math.copysign(half_width, wi[1]), -depth * u2
            else:
                px, py, z = math.copysign(half_width, wi[0]), u1, -depth * u2
        x0, y0 = px, py
        weight = np.ones(3)
        events = 0
        backward = False
        while events < 100000:
            s = -math.log(1.0 - np.random.random()) / max(math.sqrt(d[1] ** 2 + d[2] ** 2), 1e-12)
            px += d[0] * s
            py += d[1] * s
            z += d[2] * s
            if z > 0.0 or z < -depth:
                break
            if finite and (abs(px) > half_width or abs(py) > half_width):
                break
            events += 1
            theta_in = math.atan2(-d[0], math.sqrt(d[1] ** 2 + d[2] ** 2))
            az_in = math.atan2(-d[2], -d[1])
            norm = 1.0 / td._lerp_uniform(rho_max, theta_in)
            kind = 0 if events == 1 else (1 if backward else 2)
            lat = min(int(max(abs(px - x0), abs(py - y0))), LATERAL_BINS - 1)
            seen = not finite or (abs(px) <= half_seen and abs(py) <= half_seen)
            for v in range(n_views if seen else 0):
                mu = abs(views[v, 2])
                co = math.cos(theta_o[v])
                dist = -z if views[v, 2] > 0.0 else depth + z
                phi_o = az_o[v] - az_in
                phi_o = (phi_o + math.pi) % (2.0 * math.pi) - math.pi
                artist.eval_total(theta_in, theta_o[v], phi_o, p, 0.0, f)
                k = norm * co * math.exp(-dist * co / mu) / mu * scale
                for c in range(3):
                    out[v, kind, c] += weight[c] * f[c] * k
                    if kind > 0:
                        lateral[v, lat, c] += weight[c] * f[c] * k
            # scatter: td.slab_monte_carlo's proposal and weight
            ok, theta_out, phi, pdf = td.propose_direction(
                theta_in, lobe_prob, alphas, betas, phi_pdf, phi_cdf
            )
            if not ok:
                break
            artist.eval_total(theta_in, theta_out, phi, p, 0.0, f)
            co = math.cos(theta_out)
            for c in range(3):
                weight[c] *= f[c] * co * co / pdf * norm
            if abs(phi) < 0.5 * math.pi:
                backward = True
            azimuth = az_in + phi
            d[0], d[1], d[2] = math.sin(theta_out), co * math.cos(azimuth), co * math.sin(azimuth)
            w_max = max(weight[0], max(weight[1], weight[2]))
            if w_max < 0.05:  # Russian roulette
                if np.random.random() < 0.5:
                    break
                for c in range(3):
                    weight[c] *= 2.0
    return out, lateral


class SlabMC:
    """The Monte Carlo side of one look: its dual tables (ρ, af(0)) and proposal."""

    def __init__(self, row):
        self.row = row
        self.scene = td.slab_scene(row)
        t = self.scene.tables
        energy = (t.lobe_af[0] + t.lobe_ab[0]).max(axis=(0, 2))
        self.lobe_prob = 0.9 * energy / energy.sum()
        self.pdf, self.cdf = td.phi_proposal(row)
        self.af0 = t.af[0, t.af.shape[1] // 2]  # (3,)

    def rho_max_at(self, theta):
        return float(np.interp(theta, self.scene.tables.theta, self.scene.tables.rho_max[0]))

    def radiance(self, depth, light=LIGHT, photons=400_000, seed=1, width=None):
        """{side: (single unnormalized, vD, vT) each (3,)}, {side: lateral (bins, 3)}: per
        unit E; ``width`` (ℓ) the finite slab the renderer sees (its central REGION), None
        the infinite slab."""
        wi = td.direction(D(light[0]), D(light[1]))
        views = np.stack([VIEWS[s] for s in SIDES])
        half = np.inf if width is None else 0.5 * float(width)
        out, lateral = slab_radiance_mc(
            self.row,
            self.scene.tables.rho_max[0],
            int(photons),
            float(depth),
            wi,
            views,
            self.lobe_prob,
            self.pdf,
            self.cdf,
            int(seed),
            half,
            REGION * half,
        )
        rho_i = self.rho_max_at(math.asin(wi[0]))
        result = {s: (out[i, 0] * rho_i, out[i, 1], out[i, 2]) for i, s in enumerate(SIDES)}
        return result, {s: lateral[i] for i, s in enumerate(SIDES)}


MC_CACHE = None  # a directory for mc_with_noise's results (main's --mc-cache); None: none kept


def _mc_key(mc, depth, light, photons, seeds, width):
    """Hash of an MC run's parameters and of the code that computes it (the walk and
    SlabMC here, the test_dual medium, usdhair's shading): a cached result is reused only
    while both hold; the rest of this file may change."""
    digest = hashlib.sha1(repr((mc.row.tobytes(), depth, tuple(light), photons, seeds, width)).encode())
    digest.update(inspect.getsource(slab_radiance_mc.py_func).encode())
    digest.update(inspect.getsource(SlabMC).encode())
    for name in [td.__file__, *sorted(glob.glob(os.path.join(ROOT, "usdhair", "shading", "*.py")))]:
        with open(name, "rb") as handle:
            digest.update(handle.read())
    return digest.hexdigest()[:16]


def mc_with_noise(mc, depth, light, photons, seeds=2, width=None):
    """Mean and standard error over ``seeds`` independent MC runs of ``photons // seeds``:
    {side: (mean (3, 3), err (3, 3))}, rows single, vD, vT (kept in MC_CACHE when set)."""
    cached = None
    if MC_CACHE:
        os.makedirs(MC_CACHE, exist_ok=True)
        cached = os.path.join(MC_CACHE, _mc_key(mc, depth, light, photons, seeds, width) + ".npz")
        if os.path.exists(cached):
            with np.load(cached) as saved:
                return {side: (saved[side + "_mean"], saved[side + "_err"]) for side in SIDES}
    runs = []
    for s in range(seeds):
        res, _ = mc.radiance(depth, light, photons // seeds, seed=100 + s, width=width)
        runs.append({side: np.array(res[side]) for side in SIDES})
    out = {}
    for side in SIDES:
        a = np.array([r[side] for r in runs])
        out[side] = (a.mean(axis=0), a.std(axis=0, ddof=1) / math.sqrt(len(a)))
    if cached:
        arrays = {f"{side}_{kind}": out[side][i] for side in SIDES for i, kind in enumerate(("mean", "err"))}
        np.savez(cached, **arrays)
    return out


# --- the measurement ------------------------------------------------------------------


def ratio_with_noise(a, a_err, b, b_err):
    """a / b and its standard error (independent errors)."""
    r = a / b
    return r, np.abs(r) * np.sqrt((a_err / a) ** 2 + (b_err / b) ** 2)


def measure(
    look,
    depth,
    side,
    *,
    seeds,
    spp,
    photons,
    mc_photons,
    path,
    path_spp,
    cells=None,
    light=LIGHT,
    radius_ratio=RADIUS_RATIO,
):
    """One case: the MC of the finite slab the cameras see (and of the infinite slab, for
    the edge effect), ``seeds`` photon renders and path renders (each seed a new slab
    realization and photon map), ratios of vD + vT to the MC with standard errors."""
    row = look_row(LOOKS[look])
    mc = SlabMC(row)
    width = width_for(depth)
    m_mean, m_err = mc_with_noise(mc, depth, light, mc_photons, width=width)[side]
    inf_mean, _ = mc_with_noise(mc, depth, light, mc_photons // 2)[side]
    ms_mc, ms_mc_err = m_mean[1] + m_mean[2], np.hypot(m_err[1], m_err[2])
    result = {
        "look": look,
        "af0": float(mc.af0.max()),
        "depth": depth,
        "side": side,
        "mc": ms_mc,
        "mc_err": ms_mc_err,
        "mc_single": m_mean[0],
        "mc_vd_frac": float(m_mean[1][0] / (m_mean[1][0] + m_mean[2][0])),
        "edge": float(ms_mc[0] / (inf_mean[1][0] + inf_mean[2][0])),
    }
    for method, n_spp, on in (("photons", spp, True), ("path", path_spp, path)):
        if not on:
            continue
        ms, single, vd_frac, secs = [], [], [], []
        for seed in range(seeds):
            stage = build_slab_stage(row, depth, seed=seed, light=light, radius_ratio=radius_ratio)
            s, vd, vt, t = render_means(
                stage, side, method, spp=n_spp, seed=seed, photons=photons, cells=cells
            )
            ms.append(vd + vt)
            single.append(s)
            vd_frac.append(float(vd[0] / max(vd[0] + vt[0], 1e-30)))
            secs.append(t)
        ms = np.array(ms)
        mean = ms.mean(axis=0)
        err = ms.std(axis=0, ddof=1) / math.sqrt(len(ms)) if len(ms) > 1 else np.full(3, np.nan)
        r, r_err = ratio_with_noise(mean, err, ms_mc, ms_mc_err)
        result[method] = (r, r_err)
        result[method + "_single"] = np.mean(single, axis=0) / np.where(m_mean[0] > 0, m_mean[0], np.nan)
        result[method + "_vd_frac"] = float(np.mean(vd_frac))
        result[method + "_seconds"] = float(np.mean(secs))
    return result


def _rgb(x, digits=3):
    return " ".join(f"{v:.{digits}f}" for v in x)


def _ratio(r, e):
    return " ".join(f"{a:.3f}±{b:.3f}" for a, b in zip(r, e))


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--looks", default="af0.30,af0.49,af0.84", help=f"of {', '.join(LOOKS)}")
    parser.add_argument("--depths", default=",".join(f"{d:g}" for d in DEPTHS))
    parser.add_argument("--sides", default=",".join(SIDES))
    parser.add_argument(
        "--seeds", type=int, default=2, help="renders per case (new slab and photon map each)"
    )
    parser.add_argument("--spp", type=int, default=4)
    parser.add_argument("--photons", type=int, default=400_000, help="photon map photons per render")
    parser.add_argument("--mc-photons", type=int, default=400_000)
    parser.add_argument("--no-path", action="store_true")
    parser.add_argument("--path-spp", type=int, default=16)
    parser.add_argument(
        "--cells", default="", help="comma-separated photon_map.GRID_CELLS to try (default: its own)"
    )
    parser.add_argument(
        "--radius-ratio", type=float, default=RADIUS_RATIO, help="free path over fibre radius"
    )
    parser.add_argument("--light", default=f"{LIGHT[0]:g},{LIGHT[1]:g}", help="inclination,azimuth (degrees)")
    parser.add_argument(
        "--mc-cache",
        default=os.path.join(
            os.environ.get("XDG_CACHE_HOME", os.path.expanduser("~/.cache")), "usdhair", "bench_photon_slab"
        ),
        help="directory keeping the MC results between runs ('' for none)",
    )
    args = parser.parse_args(argv)
    global MC_CACHE
    MC_CACHE = args.mc_cache or None
    light = tuple(float(v) for v in args.light.split(","))
    cells_list = [int(c) for c in args.cells.split(",") if c] or [None]
    print(
        f"slab of real fibres (r = l/{args.radius_ratio:g}, {FIBRE_LENGTH:g} l long, width max(24, 4 depth) l, "
        f"central {REGION:.0%} seen), light {light[0]:+g} deg / az {light[1]:g} deg, E = 1; "
        f"{args.seeds} renders per case ({args.spp} spp photons at {args.photons} photons"
        + ("" if args.no_path else f", path {args.path_spp} spp 64 bounces")
        + f"); MC {args.mc_photons} photons over the same finite slab. Ratios of vD + vT (R G B) "
        "± one standard error; edge: the finite slab's MC vD + vT over the infinite slab's (R)."
    )
    head = ["look af(0)", "depth", "side", "cells", "MC vD+vT (R G B)", "photons / MC", "path / MC"]
    head += [
        "single: photons / path over MC (R)",
        "vD share (R) MC / photons / path",
        "edge",
        "s photons / path",
    ]
    print("| " + " | ".join(head) + " |")
    print("|" + "---|" * len(head))
    started = time.perf_counter()
    for look in args.looks.split(","):
        for depth in (float(d) for d in args.depths.split(",")):
            for side in args.sides.split(","):
                for cells in cells_list:
                    r = measure(
                        look,
                        depth,
                        side,
                        seeds=args.seeds,
                        spp=args.spp,
                        photons=args.photons,
                        mc_photons=args.mc_photons,
                        path=not args.no_path,
                        path_spp=args.path_spp,
                        cells=cells,
                        light=light,
                        radius_ratio=args.radius_ratio,
                    )
                    path_cols = (
                        (_ratio(*r["path"]), f"{r['path_single'][0]:.3f}", f"{r['path_vd_frac']:.2f}")
                        if "path" in r
                        else ("-", "-", "-")
                    )
                    row = [
                        f"{look[2:]} ({r['af0']:.2f})",
                        f"{depth:g}",
                        side,
                        str(cells or "48"),
                        _rgb(r["mc"], 4),
                        _ratio(*r["photons"]),
                        path_cols[0],
                        f"{r['photons_single'][0]:.3f} / {path_cols[1]}",
                        f"{r['mc_vd_frac']:.2f} / {r['photons_vd_frac']:.2f} / {path_cols[2]}",
                        f"{r['edge']:.3f}",
                        f"{r['photons_seconds']:.1f} / "
                        + (f"{r['path_seconds']:.1f}" if "path" in r else "-"),
                    ]
                    print("| " + " | ".join(row) + " |", flush=True)
    print(f"total {time.perf_counter() - started:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
