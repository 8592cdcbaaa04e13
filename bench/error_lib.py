"""Helpers of bench/bench_error.py: scenes, light rigs, hair masks, error metrics, noise fits.

Error metrics (``compare``) are computed over *hair pixels* (``hair_mask``: at least half
of the camera samples of a pixel hit hair and none hit a mesh, so the beauty holds no
Lambert head) on the RGB values of one AOV, all channels pooled:

- ``rrmse``: RMSE / mean(reference), the per-pixel error relative to the AOV's own level;
- ``rrmse_c``: the same with the reference's own noise variance removed,
  √max(MSE − var_ref, 0) / mean(reference) (``var_ref`` from two independent halves of
  the reference, ``pair_variance``); this is what a perfect reference would show;
- ``mre``: mean relative error Σ|a − b| / Σ|b| (a per-pixel ratio |a − b|/b would be
  dominated by the nearly black pixels);
- ``bias``: Σa / Σb − 1, the signed energy difference (noise averages out over the mask).

Noise without a converged reference: two renders with independent seeds (A, B) of the
same expectation give the per-pixel variance of one of them as mean((A − B)²)/2
(``pair_variance``); a Monte Carlo render's variance falls as 1/spp, so ``variance_per_spp``
= spp · variance predicts the spp (and time) any target error needs.
"""

from __future__ import annotations

import contextlib
import hashlib
import math
import pathlib

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent

# Key-light directions from the subject toward the light, in the camera frame of the bundled
# grooms (camera on +Z, +X screen right, +Y up), as usdhair.groom.LOOKDEV_LIGHTS.
LIGHT_DIRECTIONS = {"front": (0.0, 0.25, 1.0), "side": (1.0, 0.25, 0.0), "back": (0.0, 0.25, -1.0)}
# One distant light of the bundled key's size and illuminance (usdhair.groom: 1 degree, 3).
LIGHT_ANGLE = 1.0
LIGHT_INTENSITY = 3.0
BENCH_LIGHT_PATH = "/BenchLight"

# AOVs the report measures: the beauty, the two multiple-scattering components, and the
# single-scattering sum (identical estimators in both integrators: a consistency check).
SINGLE_AOVS = ("specular", "transmission", "subspecular", "glints")
REPORT_AOVS = ("beauty", "volumeDiffuse", "volumeTransmission", "single")


def open_groom(name: str, strands: int | None = None):
    """A bundled example (examples/NAME.usda), or with ``strands`` a procedural groom of
    that kind and count (``usdhair.groom.build_groom_stage``, seed 0)."""
    from pxr import Usd

    if strands:
        from usdhair import groom

        return groom.build_groom_stage(name, strands, seed=0)
    path = ROOT / "examples" / f"{name}.usda"
    stage = Usd.Stage.Open(str(path))
    if stage is None:
        raise SystemExit(f"cannot open {path}")
    return stage


def light_rig(stage, light: str) -> None:
    """Deactivate the stage's own lights and add one distant key light from ``light``."""
    from usdhair import groom

    from pxr import UsdLux

    for prim in list(stage.Traverse()):
        if prim.HasAPI(UsdLux.LightAPI) and str(prim.GetPath()) != BENCH_LIGHT_PATH:
            prim.SetActive(False)
    groom.define_distant_light(
        stage, BENCH_LIGHT_PATH, LIGHT_DIRECTIONS[light], LIGHT_INTENSITY, angle=LIGHT_ANGLE
    )


def set_model(stage, model: str) -> None:
    """Author ``hair:model`` (artist | physical | kajiyaKay) on every BasisCurves prim."""
    from pxr import Sdf, UsdGeom

    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves):
            prim.CreateAttribute("hair:model", Sdf.ValueTypeNames.Token).Set(model)


def freeze_glints(stage) -> None:
    """Author ``hair:glints:variation`` = 0 on every BasisCurves prim.

    The renderer draws each strand's glint shift from a hash of the curve index and the
    *render seed* (``artist.glint_shift(curve, options.seed, v)``), so two seeds render two
    glint patterns: a difference between seeds that no spp removes (on straight/front, 96
    px, the glints' per-pixel seed-to-seed variance grows as spp: 12, 36, 124 × mean² at
    8, 64, 256 spp). Without variation the pattern no longer depends on the seed and the
    difference of two seeds is noise alone, which every noise estimate here relies on."""
    from pxr import Sdf, UsdGeom

    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves):
            prim.CreateAttribute("hair:glints:variation", Sdf.ValueTypeNames.Float).Set(0.0)


@contextlib.contextmanager
def black_meshes(stage):
    """Every Mesh's displayColor set to black while the block runs, then restored."""
    from pxr import Gf, UsdGeom, Vt

    saved = []
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.Mesh):
            attr = UsdGeom.Mesh(prim).GetDisplayColorAttr()
            value = attr.Get()
            saved.append((attr, value))
            attr.Set(Vt.Vec3fArray([Gf.Vec3f(0.0, 0.0, 0.0)] * max(len(value or []), 1)))
    try:
        yield
    finally:
        for attr, value in saved:
            if value is None:
                attr.Clear()
            else:
                attr.Set(value)


def hit_counts(session, width: int, height: int, passes: int = 16):
    """(hair, mesh): (H*W,) how many of ``passes`` camera samples per pixel hit each."""
    from usdhair.embree import trace
    from usdhair.rendering.camera import CameraModel

    camera = CameraModel.from_scene_camera(
        session.scene.camera, width, height, session.scene.settings.pixel_aspect_ratio
    )
    hair = np.zeros(width * height)
    mesh = np.zeros(width * height)
    for s in range(passes):
        rays = camera.generate(s, passes, 12345)
        hits = trace.trace_primary(
            session.prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar
        )
        hair += hits.kind == trace.KIND_HAIR
        mesh += hits.kind == trace.KIND_MESH
    return hair, mesh


def hair_mask(session, width: int, height: int, passes: int = 16) -> np.ndarray:
    """(H*W,) bool: pixels where ≥ half of ``passes`` camera samples hit hair and none a mesh."""
    hair, mesh = hit_counts(session, width, height, passes)
    return (hair >= 0.5 * passes) & (mesh == 0)


def aov_rgb(images, aov: str) -> np.ndarray:
    """(H, W, 3) float64 RGB of ``aov`` ('single': the four direct lobes summed)."""
    if aov == "single":
        return sum(images[name][..., :3].astype(np.float64) for name in SINGLE_AOVS)
    return images[aov][..., :3].astype(np.float64)


class Pixels:
    """Where errors are measured: the hair pixels of a mask, or with ``block`` > 1 the
    means over the hair pixels of block × block tiles (tiles at least half hair), which
    average the noise away and keep the image's large-scale structure."""

    def __init__(self, mask: np.ndarray, block: int = 1):
        self.mask = np.asarray(mask, bool)
        self.block = int(block)
        h, w = self.mask.shape
        if self.block > 1:
            hb, wb = h // self.block, w // self.block
            tiles = self.mask[: hb * self.block, : wb * self.block].reshape(hb, self.block, wb, self.block)
            self.counts = tiles.sum(axis=(1, 3))
            self.keep = self.counts >= 0.5 * self.block * self.block

    def values(self, images, aov: str) -> np.ndarray:
        """(K, 3) float64: one row per hair pixel (or kept block)."""
        rgb = aov_rgb(images, aov)
        if self.block == 1:
            return rgb[self.mask]
        b = self.block
        hb, wb = self.counts.shape
        masked = (rgb * self.mask[..., None])[: hb * b, : wb * b].reshape(hb, b, wb, b, 3)
        sums = masked.sum(axis=(1, 3))
        return sums[self.keep] / self.counts[self.keep][:, None]


def pair_variance(a: np.ndarray, b: np.ndarray) -> float:
    """Per-value variance of ONE of two independent estimates a, b of the same thing."""
    return float(np.mean((a - b) ** 2)) / 2.0


def sum_variance(a: np.ndarray, b: np.ndarray) -> float:
    """Variance of the total Σ of ONE of two independent estimates a, b (K, 3): rows are
    independent (pixels), the channels of a row are not, so rows are summed first."""
    d = (a - b).sum(axis=1)
    return float(np.sum(d * d)) / 2.0


def compare(a: np.ndarray, b: np.ndarray, ref_variance: float = 0.0) -> dict:
    """Errors of values ``a`` against reference values ``b`` (see the module docstring)."""
    mean = max(float(b.mean()), 1e-30)
    mse = float(np.mean((a - b) ** 2))
    total = max(float(np.abs(b).sum()), 1e-30)
    return {
        "rrmse": math.sqrt(mse) / mean,
        "rrmse_c": math.sqrt(max(mse - ref_variance, 0.0)) / mean,
        "mre": float(np.abs(a - b).sum()) / total,
        "bias": float(a.sum()) / total - 1.0,
    }


def variance_per_spp(spp, variance) -> float:
    """σ² of variance ≈ σ²/spp: the mean of spp · variance over the measured points."""
    spp = np.asarray(spp, float)
    variance = np.asarray(variance, float)
    return float(np.mean(variance * spp))


def spp_for_error(sigma2_rel: float, target: float) -> float:
    """spp at which a relative RMSE of √(σ²_rel / spp) reaches ``target``."""
    return sigma2_rel / (target * target)


def spp_at_error(points, target: float) -> float:
    """spp at which measured (spp, error) points reach ``target``: log-log interpolation
    between the two points around it; beyond the last point 1/√spp from it (Monte Carlo's
    rate; renders that converge faster, e.g. by their camera pattern, get an upper bound),
    before the first the same from the first."""
    points = sorted(points)
    for (n0, e0), (n1, e1) in zip(points, points[1:]):
        if e0 >= target >= e1 and e0 > e1 > 0:
            slope = math.log(e1 / e0) / math.log(n1 / n0)
            return n0 * (target / e0) ** (1.0 / slope)
    n, e = points[-1] if target < points[-1][1] else points[0]
    return n * (e / target) ** 2


def source_hash(extra: str = "") -> str:
    """Short hash of the renderer's sources and ``extra``: a cached reference is reused
    only while the code that made it is unchanged."""
    digest = hashlib.sha1(extra.encode())
    for path in sorted((ROOT / "usdhair").rglob("*.py")):
        digest.update(path.relative_to(ROOT).as_posix().encode())
        digest.update(path.read_bytes())
    return digest.hexdigest()[:12]


def table_settings(
    n_theta: int | None = None, quadrature: dict | None = None, lobe_norm: tuple | None = None
):
    """``RenderOptions.dual_tables`` for another θ resolution, quadrature or
    lobe-normalization grid (None: the default of each). Such tables are built apart from
    the session's cache of default ones; call ``session.invalidate(geometry=False)`` after
    setting them."""
    from usdhair.shading import dual, dual_tables

    return dual.TableSettings(
        n_theta=n_theta or dual_tables.N_THETA,
        quadrature=quadrature or None,
        lobe_norm_grid=tuple(lobe_norm) if lobe_norm else None,
    )
