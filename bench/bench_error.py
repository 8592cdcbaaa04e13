"""Speed against error: every speed figure of usdhair with the error it was bought at.

    .venv/bin/python bench/bench_error.py --markdown report.md --plot docs/figures/speed_vs_error.png
                                    # docs/speed_vs_error.md: ~14 min on 2 idle cores
    .venv/bin/python bench/bench_error.py --quick          # smoke run, < 2 min
    .venv/bin/python bench/bench_error.py --ref-spp 2048   # extend the cached path references

Scenes: the bundled grooms (examples/KIND.usda, their own lights off) under one distant key
light at a time, ``front`` (from the camera side), ``side`` or ``back`` (error_lib).

Sections, each with its own, named reference (all errors over hair pixels, error_lib):

1. ``dual_vs_path``: the path tracer (``PathIntegrator``, 64 bounces, Russian roulette
   from 3) and dual scattering (``shadows='exact'``, the visibility the path tracer uses)
   at increasing spp, against the **path reference**: two path renders of ``--ref-spp``/2
   passes with seeds 0 and 1 (checkpointed in ``--cache``, resumed and extended on the
   next run while the renderer's sources are unchanged), averaged; their difference gives
   the reference's own noise, which ``rrmse_c`` removes. Dual is also measured against the
   **dual reference** (two dual renders of ``--dual-ref-spp`` passes, seeds 3 and 4):
   its noise alone. The dual reference against the path reference is dual scattering's
   **bias floor**: per AOV the energy difference (± 2 standard errors of the noise), and
   the RMSE of 8×8-pixel block means (noise removed), because per pixel the path
   reference is noise-bound. 16-, 64- and 256-bounce path renders on the same samples measure
   what truncating paths drops, and the same samples with a black head what light bounced
   off the head adds (dual scattering has none).
2. ``tables``: dual with other table resolutions (n_theta), quadratures and lobe-norm grids,
   against n_theta = 1441 with every quadrature 2-4x finer (the **table reference**),
   same samples (seed 2), so the difference is the tables' alone.
3. ``shadows``: shadow-path methods and early-termination cutoffs (usdhair.embree.shadows) against
   'exact' walking every crossing (cutoff -1e9, the **shadow reference**), same samples.
4. ``spp``: the default renderer (RenderOptions defaults) at increasing spp against its own
   high-spp render (**default reference**): noise against time.
5. ``models``: artist (dual scattering), physical and Kajiya-Kay with the default integrator,
   artist and physical path-traced: the spp and time each needs to reach the same noise
   (``--target`` relative RMSE of the beauty) against its own converged image, from the
   variance of two independent renders (no reference needed), plus the energy the default
   integrator misses for the physical model (no multiple scattering) against its path trace.

Timings are wall seconds of the sample passes (scene sync, BVH and tables excluded except in
``tables``, where the build is the cost) measured in this one run; the machine is shared,
so compare ratios within a run (the load average is printed). Writes a markdown report
(``--markdown``), the raw rows (``--json``) and the log-log plot (``--plot``).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import os
import pathlib
import platform
import subprocess
import sys
import time

import numpy as np

HERE = pathlib.Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parent))
sys.path.insert(0, str(HERE))

import error_lib as E  # noqa: E402

from usdhair.embree import shadows as shadows_mod
from usdhair.integrators import path as pathtrace  # noqa: E402
from usdhair.integrators.path import PathOptions  # noqa: E402
from usdhair.rendering.options import RenderOptions  # noqa: E402
from usdhair.rendering.session import RenderSession  # noqa: E402
from usdhair.shading import dual_tables  # noqa: E402

# 64 events: no path of the bundled grooms lives longer (256 adds nothing, measured by
# truncation()), so the reference is not truncated; 16 is the CLI default.
PATH_OPTIONS = PathOptions(max_bounces=64, rr_start=3)
TRUNCATION_BOUNCES = (16, 64, 256)
BLOCK = 8  # pixels per side of the blocks the bias floor is measured on
LADDER_SEED = 2  # every ladder render: independent of both references
PATH_REF_SEEDS = (0, 1)
DUAL_REF_SEEDS = (3, 4)
NO_CUTOFF = -1e9  # log Tf cutoff that never triggers: every crossing walked

# Table choices: (label, n_theta, quadrature overrides, lobe-norm grid (θi, t, σ)).
FINE_QUADRATURE = dict(
    GL_ORDER_THETA=24, N_PANELS_PHI=256, GL_ORDER_PHI=4, N_PANELS_SHIFT=192, GL_ORDER_SHIFT=2
)
HALF_QUADRATURE = dict(GL_ORDER_THETA=6, N_PANELS_PHI=32, GL_ORDER_PHI=4, N_PANELS_SHIFT=24, GL_ORDER_SHIFT=2)
COARSE_QUADRATURE = dict(GL_ORDER_THETA=4, N_PANELS_PHI=8, GL_ORDER_PHI=2, N_PANELS_SHIFT=6, GL_ORDER_SHIFT=1)
DEFAULT_NORM = (dual_tables.NORM_N_THETA, dual_tables.NORM_N_T, dual_tables.NORM_N_SIGMA)
HALF_NORM = tuple((n + 1) // 2 for n in DEFAULT_NORM)
FINE_NORM = tuple(2 * n - 1 for n in DEFAULT_NORM)
TABLE_REFERENCE = ("n_theta 1441, fine quadrature, fine norm", 1441, FINE_QUADRATURE, FINE_NORM)
TABLE_CHOICES = [
    ("n_theta 23 (8°)", 23, None, None),
    ("n_theta 46 (4°)", 46, None, None),
    ("n_theta 91 (2°)", 91, None, None),
    ("n_theta 181 (1°, default)", 181, None, None),
    ("n_theta 361 (0.5°)", 361, None, None),
    ("coarse quadrature", 181, COARSE_QUADRATURE, None),
    ("half quadrature", 181, HALF_QUADRATURE, None),
    ("half lobe-norm grid", 181, None, HALF_NORM),
]
QUICK_TABLE_CHOICES = [TABLE_CHOICES[i] for i in (1, 3, 5, 7)]

SHADOW_CHOICES = [
    ("exact, every crossing", "exact", NO_CUTOFF),
    ("exact, cutoff -20 (exact default)", "exact", -20.0),
    ("exact, cutoff -10", "exact", -10.0),
    ("exact, cutoff -5", "exact", -5.0),
    ("exact, cutoff -2", "exact", -2.0),
    ("ribbons, cutoff -20", "ribbons", -20.0),
    ("ribbons, cutoff -10 (renderer default)", "ribbons", None),
    ("vertex cache", "vertex", None),
    ("voxel grid", "voxel", None),
]
QUICK_SHADOW_CHOICES = [SHADOW_CHOICES[i] for i in (0, 1, 2, 4, 6, 8)]

MODEL_CHOICES = [
    ("artist", "dual"),
    ("physical", "default"),
    ("kajiyaKay", "default"),
    ("artist", "path"),
    ("physical", "path"),
]


# --- small utilities -------------------------------------------------------------------------
def load() -> float:
    return os.getloadavg()[0]


def git_state() -> str:
    try:
        head = subprocess.run(
            ["git", "-C", str(HERE.parent), "rev-parse", "--short", "HEAD"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "-C", str(HERE.parent), "status", "--porcelain", "usdhair"],
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"
    return head + (" + uncommitted changes in usdhair/" if dirty else "")


PHOTONS = "photons (default estimator, exact shadows)"


def render_seconds(result) -> float:
    return float(result.stats["phases"].get("render", 0.0))


class Setup:
    """One groom under one light, its session (dual with exact shadows) and its hair mask."""

    def __init__(self, groom, light, resolution, strands=None, keep_glint_variation=False):
        self.groom, self.light, self.resolution = groom, light, resolution
        self.name = f"{groom}/{light}"
        self.strands, self.keep_glint_variation = strands, keep_glint_variation
        self.stage = E.open_groom(groom, strands)
        E.light_rig(self.stage, light)
        if not keep_glint_variation:
            E.freeze_glints(self.stage)  # seed-independent looks (error_lib.freeze_glints)
        self.session = RenderSession(
            self.stage,
            RenderOptions(
                spp=1,
                seed=LADDER_SEED,
                resolution=(resolution, resolution),
                validate=False,
                shadows="exact",
                ms="dual",  # this session is dual scattering's; photons() has its own
            ),
            reshade_bytes=0,  # every pass traced: these renders are timed
        )
        self._photon_session = None
        self.session.render()  # sync, BVH, tables outside every timing
        self.mask = E.hair_mask(self.session, resolution, resolution)
        self.pixels = E.Pixels(self.mask.reshape(resolution, resolution))
        self.blocks = E.Pixels(self.mask.reshape(resolution, resolution), block=BLOCK)

    def dual(self, spp, seed, **options):
        """A dual render; ``options`` are RenderOptions fields (a change re-prepares)."""
        o = self.session.options
        changed = any(getattr(o, k) != v for k, v in options.items())
        for k, v in options.items():
            setattr(o, k, v)
        if changed:
            self.session.invalidate(geometry=False)
            self.session.sync()
        o.spp, o.seed = spp, seed
        return self.session.render()

    def photons(self, spp, seed):
        """A render with the default estimator (``--ms photons``, exact shadows) from a
        session of its own, so its photon map of ``seed`` is built once and kept."""
        if self._photon_session is None:
            options = dataclasses.replace(self.session.options, ms="photons")
            self._photon_session = RenderSession(self.stage, options, reshade_bytes=0)
        o = self._photon_session.options
        o.spp, o.seed = spp, seed
        return self._photon_session.render()

    def path(self, spp, seed, path_options=PATH_OPTIONS, checkpoint=None):
        self.session.options.seed = seed
        return self.session.render(
            pathtrace.PathIntegrator(path_options),
            spp=spp,
            checkpoint=checkpoint,
            resume=checkpoint is not None,
        )

    def close(self):
        self.session.close()
        if self._photon_session is not None:
            self._photon_session.close()


class Reference:
    """The mean of two independent renders, with the noise variance of that mean."""

    def __init__(self, a, b, pixels, blocks, label, spp_each, seconds):
        self.label, self.spp_each, self.seconds = label, spp_each, seconds
        self.values, self.variance, self.sum_variance, self.block_values = {}, {}, {}, {}
        self.block_variance, self.sigma2_rel = {}, {}
        for aov in E.REPORT_AOVS:
            va, vb = pixels.values(a, aov), pixels.values(b, aov)
            self.values[aov] = 0.5 * (va + vb)
            pair = E.pair_variance(va, vb)
            self.variance[aov] = pair / 2.0
            self.sum_variance[aov] = E.sum_variance(va, vb) / 2.0
            # Variance of one pass, relative to the image's level: σ²/spp of this integrator.
            self.sigma2_rel[aov] = pair * spp_each / max(float(self.values[aov].mean()), 1e-30) ** 2
            ba, bb = blocks.values(a, aov), blocks.values(b, aov)
            self.block_values[aov] = 0.5 * (ba + bb)
            self.block_variance[aov] = E.pair_variance(ba, bb) / 2.0

    def errors(self, images, pixels, extra_variance=0.0):
        return {
            aov: E.compare(pixels.values(images, aov), self.values[aov], self.variance[aov] + extra_variance)
            for aov in E.REPORT_AOVS
        }


def row(section, setup, config, spp, seconds, reference, errors, **extra):
    return {
        "section": section,
        "setup": setup.name,
        "config": config,
        "spp": spp,
        "seconds": seconds,
        "reference": reference,
        "errors": errors,
        **extra,
    }


# --- section 1: dual vs path -----------------------------------------------------------------
def path_reference(setup, args):
    key = E.source_hash(
        f"{setup.groom}|{setup.light}|{setup.resolution}|{PATH_OPTIONS}|"
        f"{setup.strands}|{setup.keep_glint_variation}"
    )
    half = max(args.ref_spp // 2, 1)
    images, seconds = [], 0.0
    for seed in PATH_REF_SEEDS:
        checkpoint = args.cache / f"{setup.groom}-{setup.light}-{setup.resolution}px-{key}-seed{seed}.npz"
        result = setup.path(half, seed, checkpoint=checkpoint)
        images.append(result)
        seconds += render_seconds(result)
    spp_each = min(r.stats["spp"] for r in images)
    return Reference(
        images[0],
        images[1],
        setup.pixels,
        setup.blocks,
        f"path {2 * spp_each} spp (2 seeds)",
        spp_each,
        seconds,
    )


def dual_reference(setup, args, label, **options):
    images, seconds = [], 0.0
    for seed in DUAL_REF_SEEDS:
        result = setup.dual(args.dual_ref_spp, seed, **options)
        images.append(result)
        seconds += render_seconds(result)
    return Reference(
        images[0],
        images[1],
        setup.pixels,
        setup.blocks,
        f"{label} {2 * args.dual_ref_spp} spp (2 seeds)",
        args.dual_ref_spp,
        seconds,
    )


def per_spp_cost(ladder_rows) -> float:
    """Seconds per sample pass: the median over the ladder renders of ≥ 4 spp (their fixed
    per-render overhead is negligible; the median ignores a render slowed by other jobs)."""
    costs = [r["seconds"] / r["spp"] for r in ladder_rows if r["spp"] >= 4] or [
        r["seconds"] / r["spp"] for r in ladder_rows
    ]
    return float(np.median(costs))


def bias_floor(setup, dual_ref, path_ref):
    """Converged dual against the path reference, per AOV: energy, pixel and block errors."""
    out = {}
    for aov in E.REPORT_AOVS:
        d, p = dual_ref.values[aov], path_ref.values[aov]
        pixel = E.compare(d, p, dual_ref.variance[aov] + path_ref.variance[aov])
        block = E.compare(
            dual_ref.block_values[aov],
            path_ref.block_values[aov],
            dual_ref.block_variance[aov] + path_ref.block_variance[aov],
        )
        total_p = max(float(p.sum()), 1e-30)
        ratio = float(d.sum()) / total_p
        # Standard error of Σd/Σp from both sums' noise (first order).
        se = math.sqrt(dual_ref.sum_variance[aov] + ratio**2 * path_ref.sum_variance[aov]) / total_p
        out[aov] = {
            "bias": ratio - 1.0,
            "bias_se": se,
            "pixel_rrmse_c": pixel["rrmse_c"],
            "block_rrmse_c": block["rrmse_c"],
            "mean_dual": float(d.mean()),
            "mean_path": float(p.mean()),
        }
    return out


def truncation(setup, args):
    """What longer paths add, on the same samples (a pass's random numbers do not depend on
    max_bounces, so a longer render only adds, pixel for pixel): per AOV the energy of
    bounces 17..64 relative to 16, and of 65..256 relative to 64."""
    renders = {
        b: setup.path(args.truncation_spp, 7, PathOptions(b, PATH_OPTIONS.rr_start))
        for b in TRUNCATION_BOUNCES
    }
    out = {}
    for short, long in zip(TRUNCATION_BOUNCES, TRUNCATION_BOUNCES[1:]):
        out[f"{short}->{long}"] = {
            aov: float(setup.pixels.values(renders[long], aov).sum())
            / max(float(setup.pixels.values(renders[short], aov).sum()), 1e-30)
            - 1.0
            for aov in E.REPORT_AOVS
        }
    return out


def head_bounce(setup, args):
    """Share of each path-traced AOV carried by paths that touch the head: the same samples
    rendered with the head mesh black (a pass's random numbers do not depend on the
    scene's colors, so only paths that reach the head change). Dual scattering has no
    light bounced off meshes at all; the path tracer files it under volumeDiffuse."""
    spp = args.head_spp
    grey = setup.path(spp, 8)
    with E.black_meshes(setup.stage):
        black = setup.path(spp, 8)
    setup.session.sync()  # the restored colors: a geometry sync
    return {
        aov: 1.0
        - float(setup.pixels.values(black, aov).sum())
        / max(float(setup.pixels.values(grey, aov).sum()), 1e-30)
        for aov in E.REPORT_AOVS
    }


def section_dual_vs_path(setup, args, rows, summary):
    start_load = load()
    path_ref = path_reference(setup, args)
    dual_ref = dual_reference(setup, args, "dual (exact shadows)", shadows="exact")
    # Path and dual ladders interleaved, so both see the same machine load.
    dual_rows, ladder = {}, {"path": [], "dual": [], "photons": []}
    photon_once = 0.0
    for spp in sorted(set(args.path_spp) | set(args.dual_spp) | set(args.photon_spp)):
        if spp in args.path_spp:
            result = setup.path(spp, LADDER_SEED)
            seconds = render_seconds(result)
            ladder["path"].append(
                row(
                    "dual_vs_path",
                    setup,
                    "path",
                    spp,
                    seconds,
                    path_ref.label,
                    path_ref.errors(result, setup.pixels),
                )
            )
        if spp in args.dual_spp:
            result = setup.dual(spp, LADDER_SEED, shadows="exact")
            seconds = render_seconds(result)
            r = row(
                "dual_vs_path",
                setup,
                "dual (exact shadows)",
                spp,
                seconds,
                path_ref.label,
                path_ref.errors(result, setup.pixels),
                own=dual_ref.errors(result, setup.pixels),
                own_reference=dual_ref.label,
            )
            ladder["dual"].append(r)
            dual_rows[spp] = r
        if spp in args.photon_spp:
            result = setup.photons(spp, LADDER_SEED)
            phases = result.stats["phases"]
            once = float(phases.get("ms_photon_map", 0.0) + phases.get("ms_knot_cache", 0.0))
            photon_once = max(photon_once, once)  # the first render of the seed builds the map
            ladder["photons"].append(
                row(
                    "dual_vs_path",
                    setup,
                    PHOTONS,
                    spp,
                    render_seconds(result) - once,
                    path_ref.label,
                    path_ref.errors(result, setup.pixels),
                    one_time_seconds=once,
                )
            )
    rows.extend(ladder["path"] + ladder["dual"] + ladder["photons"])
    floor = bias_floor(setup, dual_ref, path_ref)
    trunc = truncation(setup, args) if args.truncation_spp else {}
    head = head_bounce(setup, args) if args.head_spp else {}
    path_per_spp, dual_per_spp = per_spp_cost(ladder["path"]), per_spp_cost(ladder["dual"])
    # Equal noise: the path spp whose noise (σ²/spp) equals dual's measured noise at N spp,
    # both times from the per-spp costs (a load spike on one render does not move them).
    equal = {}
    for spp, r in dual_rows.items():
        equal[spp] = {}
        for aov in E.REPORT_AOVS:
            noise = r["own"][aov]["rrmse_c"]
            if noise > 0:
                path_spp = E.spp_for_error(path_ref.sigma2_rel[aov], noise)
                equal[spp][aov] = {
                    "dual_noise": noise,
                    "path_spp": path_spp,
                    "speedup": path_spp * path_per_spp / (spp * dual_per_spp),
                }
    summary.setdefault("dual_vs_path", {})[setup.name] = {
        "path_reference": path_ref.label,
        "path_reference_seconds": path_ref.seconds,
        "dual_reference": dual_ref.label,
        "path_s_per_spp": path_per_spp,
        "dual_s_per_spp": dual_per_spp,
        "photons_s_per_spp": per_spp_cost(ladder["photons"]) if ladder["photons"] else None,
        "photons_one_time_seconds": photon_once,
        "path_sigma2_rel": path_ref.sigma2_rel,
        "dual_sigma2_rel": dual_ref.sigma2_rel,
        "bias_floor": floor,
        "truncation": trunc,
        "head_share": head,
        "equal_noise": {str(k): v for k, v in equal.items()},
        "hair_pixels": int(setup.mask.sum()),
        "load": [start_load, load()],
    }


# --- section 2: tables -----------------------------------------------------------------------
LOBE_NORM_SECONDS = {}  # grid -> seconds of its first (only) build in this process


def build_seconds(setup, n_theta, quadrature, lobe_norm):
    """Wall seconds to build the scene's table sets with these choices; the lobe-norm
    grid, built once per process, is timed apart (LOBE_NORM_SECONDS)."""
    from usdhair.shading import dual

    tables = setup.session.prepared.shading.get("dual").tables
    settings = E.table_settings(n_theta, quadrature, lobe_norm)
    dual_tables.lobe_norm_table(*(settings.lobe_norm_grid or ()))  # built (and timed) by render_with_tables
    start = time.perf_counter()
    dual.build_tables(
        tables.rows,
        tables.db,
        n_theta=settings.n_theta,
        quadrature=settings.quadrature,
        lobe_norm_grid=settings.lobe_norm_grid,
    )
    return time.perf_counter() - start, len(tables.rows)


def render_with_tables(setup, spp, n_theta, quadrature, lobe_norm):
    grid = tuple(lobe_norm or DEFAULT_NORM)
    start = time.perf_counter()
    dual_tables.lobe_norm_table(*grid)
    LOBE_NORM_SECONDS.setdefault(grid, time.perf_counter() - start)
    result = setup.dual(
        spp, LADDER_SEED, shadows="exact", dual_tables=E.table_settings(n_theta, quadrature, lobe_norm)
    )
    setup.session.options.dual_tables = None  # back to the default (cached) tables
    setup.session.invalidate(geometry=False)
    setup.session.sync()
    return result


def section_tables(setup, args, rows, summary):
    label, n_theta, quad, norm = TABLE_REFERENCE
    reference = render_with_tables(setup, args.compare_spp, n_theta, quad, norm)
    ref_label = f"dual, {label} ({args.compare_spp} spp, same samples)"
    ref_values = {aov: setup.pixels.values(reference, aov) for aov in E.REPORT_AOVS}
    for label, n_theta, quad, norm in args.table_choices:
        result = render_with_tables(setup, args.compare_spp, n_theta, quad, norm)
        build, n_sets = build_seconds(setup, n_theta, quad, norm)
        errors = {aov: E.compare(setup.pixels.values(result, aov), ref_values[aov]) for aov in E.REPORT_AOVS}
        rows.append(
            row(
                "tables",
                setup,
                label,
                args.compare_spp,
                build + render_seconds(result),
                ref_label,
                errors,
                build_seconds=build,
                n_sets=n_sets,
                build_ms_per_set=1e3 * build / max(n_sets, 1),
            )
        )


# --- section 3: shadows ----------------------------------------------------------------------
def section_shadows(setup, args, rows, summary):
    setup.dual(1, LADDER_SEED, shadows="exact")
    reference, ref_label = None, None
    for label, method, cutoff in args.shadow_choices:
        options = {} if cutoff is None else {"log_tf_cutoff": cutoff}
        shadows = setup.session.set_shadow_method(method, **options)
        setup.session.options.spp, setup.session.options.seed = args.compare_spp, LADDER_SEED
        result = setup.session.render()
        if reference is None:
            reference = {aov: setup.pixels.values(result, aov) for aov in E.REPORT_AOVS}
            ref_label = f"dual, {label} ({args.compare_spp} spp, same samples)"
        errors = {aov: E.compare(setup.pixels.values(result, aov), reference[aov]) for aov in E.REPORT_AOVS}
        build = float(sum(getattr(shadows, "build_seconds", {}).values()))
        rows.append(
            row(
                "shadows",
                setup,
                label,
                args.compare_spp,
                render_seconds(result),
                ref_label,
                errors,
                shadow_seconds=float(result.stats["phases"].get("shadow", 0.0)),
                build_seconds=build,
            )
        )
    setup.session.invalidate(geometry=False)  # drop the replaced shadow method
    setup.session.sync()


# --- section 4: pixel samples of the default renderer ----------------------------------------
def section_spp(setup, args, rows, summary):
    defaults = RenderOptions()
    reference = dual_reference(setup, args, "default renderer", shadows=defaults.shadows)
    for spp in args.dual_spp:
        result = setup.dual(spp, LADDER_SEED, shadows=defaults.shadows)
        rows.append(
            row(
                "spp",
                setup,
                f"default renderer ({defaults.shadows} shadows)",
                spp,
                render_seconds(result),
                reference.label,
                reference.errors(result, setup.pixels),
            )
        )
    summary.setdefault("spp", {})[setup.name] = {"sigma2_rel": reference.sigma2_rel}
    setup.dual(1, LADDER_SEED, shadows="exact")


# --- section 5: models at equal error --------------------------------------------------------
def section_models(setup, args, rows, summary):
    """Noise of each model / integrator at a few spp (two seeds each) and the spp and time
    at which it reaches ``--target``: interpolated between measured points, extrapolated
    as 1/√spp beyond the last one."""
    out, energy = {}, {}
    for model, integrator in MODEL_CHOICES:
        E.set_model(setup.stage, model)
        ladder = args.model_path_spp if integrator == "path" else args.model_spp
        points, seconds, n_spp = [], 0.0, 0
        for spp in ladder:
            pair = []
            for seed in DUAL_REF_SEEDS:
                result = (
                    setup.path(spp, seed) if integrator == "path" else setup.dual(spp, seed, shadows="exact")
                )
                pair.append(setup.pixels.values(result, "beauty"))
                seconds, n_spp = seconds + render_seconds(result), n_spp + spp
            mean = max(float(np.mean(pair)), 1e-30)
            points.append((spp, math.sqrt(E.pair_variance(*pair)) / mean))
        per_spp = seconds / n_spp
        target_spp = E.spp_at_error(points, args.target)
        label = f"{model} / {integrator}"
        energy[label] = (float(sum(v.sum() for v in pair)) / 2.0, E.sum_variance(*pair) / 4.0)
        out[label] = {
            "s_per_spp": per_spp,
            "noise": points,
            "spp_at_target": target_spp,
            "seconds_at_target": target_spp * per_spp,
            "mean_beauty": mean,
        }
        rows.append(
            row(
                "models",
                setup,
                label,
                target_spp,
                target_spp * per_spp,
                "own converged image (noise from two seeds)",
                {},
                s_per_spp=per_spp,
                noise=points,
            )
        )
    E.set_model(setup.stage, "artist")
    (dp, vp), (pp, vpp) = energy["physical / default"], energy["physical / path"]
    ratio = dp / max(pp, 1e-30)
    out["physical default vs path energy"] = {
        "bias": ratio - 1.0,
        "bias_se": math.sqrt(vp + ratio**2 * vpp) / max(pp, 1e-30),
    }
    summary.setdefault("models", {})[setup.name] = out
    setup.dual(1, LADDER_SEED, shadows="exact")


SECTIONS = {
    "dual_vs_path": section_dual_vs_path,
    "tables": section_tables,
    "shadows": section_shadows,
    "spp": section_spp,
    "models": section_models,
}


# --- warm-up ---------------------------------------------------------------------------------
def warm_up():
    """Compile every kernel once on a tiny scene so no timing includes numba's compile."""
    stage = E.open_groom("straight", strands=40)
    E.light_rig(stage, "front")
    with RenderSession(
        stage, RenderOptions(spp=1, resolution=(16, 16), validate=False, shadows="exact")
    ) as session:
        for method in shadows_mod.METHODS:
            session.options.shadows = method
            session.invalidate(geometry=False)
            session.render()
        for model in ("artist", "physical", "kajiyaKay"):
            E.set_model(stage, model)
            session.render()
            session.render(pathtrace.PathIntegrator(PATH_OPTIONS), spp=1)
        E.set_model(stage, "artist")
        session.options.dual_tables = E.table_settings(46, COARSE_QUADRATURE, None)
        session.invalidate(geometry=False)
        session.render()
        session.options.dual_tables = None


# --- report ----------------------------------------------------------------------------------
def fmt(x, digits=3):
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "–"
    if x == 0:
        return "0"
    if abs(x) >= 1000 or abs(x) < 10 ** -(digits - 1):
        return f"{x:.2e}"
    return f"{x:.{digits}g}"


def pct(x, se=None):
    s = f"{100 * x:+.1f} %"
    return s if se is None else f"{s} ± {200 * se:.1f}"


def report(rows, summary, meta):
    lines = [
        f"<!-- {meta['command']} -->",
        f"Run: {meta['date']}, usdhair {meta['git']}, {meta['resolution']}² px, "
        f"{meta['cores']} cores, load average {meta['load_start']:.1f} at start, "
        f"{meta['load_end']:.1f} at end, {meta['minutes']:.1f} min in all. Looks: the bundled "
        f"ones, {meta['glints']}.",
        "",
    ]
    dvp = summary.get("dual_vs_path", {})
    if dvp:
        lines += [
            "### Bias floor: converged dual scattering against the path reference",
            "",
            "Energy difference Σdual/Σpath − 1 over hair pixels (± 2 standard errors of "
            "both renders' noise); block: relative RMSE of 8×8-pixel block means, noise "
            "removed. 'single' (the four direct lobes) uses the same estimator in both "
            "integrators: it checks the comparison itself.",
            "",
            "| setup | hair px | path reference | vD / vT share of path beauty | beauty "
            "| volumeDiffuse | volumeTransmission | single | block rRMSE beauty / vD / vT "
            "| vD: bounces 17–64 add / 65–256 add | head-bounce share of path vD "
            "| vD without head bounce |",
            "|---|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for name, s in dvp.items():
            f = s["bias_floor"]
            t = s["truncation"]
            share = " / ".join(
                f"{100 * f[a]['mean_path'] / max(f['beauty']['mean_path'], 1e-30):.0f} %"
                for a in ("volumeDiffuse", "volumeTransmission")
            )
            lines.append(
                f"| {name} | {s['hair_pixels']} | {s['path_reference']} | {share} | "
                + " | ".join(pct(f[a]["bias"], f[a]["bias_se"]) for a in E.REPORT_AOVS)
                + f" | {fmt(f['beauty']['block_rrmse_c'], 2)} / {fmt(f['volumeDiffuse']['block_rrmse_c'], 2)}"
                f" / {fmt(f['volumeTransmission']['block_rrmse_c'], 2)} | "
                + (" / ".join(pct(v["volumeDiffuse"]) for v in t.values()) if t else "–")
                + " | "
                + (
                    f"{100 * s['head_share']['volumeDiffuse']:.1f} % | "
                    f"{pct((1 + f['volumeDiffuse']['bias']) / max(1 - s['head_share']['volumeDiffuse'], 1e-9) - 1)}"
                    if s.get("head_share")
                    else "– | –"
                )
                + " |"
            )
        lines += [
            "",
            "### Equal noise: dual scattering against path tracing",
            "",
            "σ²/spp: variance of one sample pass relative to the mean², per pixel (beauty). "
            "Speed-up at equal noise: time the path tracer needs to reach the noise dual "
            "has at N spp (its own σ²/spp), over dual's time at N spp.",
            "",
            "| setup | path s/spp | dual s/spp | path σ²/spp | dual σ²/spp | dual 1 spp noise "
            "| path spp for it | speed-up 1 spp | speed-up 4 spp (beauty / vD / vT) |",
            "|---|---|---|---|---|---|---|---|---|",
        ]
        for name, s in dvp.items():
            e1 = s["equal_noise"].get("1", {})
            e4 = s["equal_noise"].get("4", {})
            sp4 = " / ".join(
                fmt(e4.get(a, {}).get("speedup"), 3)
                for a in ("beauty", "volumeDiffuse", "volumeTransmission")
            )
            lines.append(
                f"| {name} | {fmt(s['path_s_per_spp'])} | {fmt(s['dual_s_per_spp'])} | "
                f"{fmt(s['path_sigma2_rel']['beauty'])} | {fmt(s['dual_sigma2_rel']['beauty'])} | "
                f"{fmt(e1.get('beauty', {}).get('dual_noise'))} | "
                f"{fmt(e1.get('beauty', {}).get('path_spp'))} | "
                f"{fmt(e1.get('beauty', {}).get('speedup'))} | {sp4} |"
            )
        photon_rows = {
            (r["setup"], r["spp"]): r
            for r in rows
            if r["section"] == "dual_vs_path" and r["config"] == PHOTONS
        }
        if photon_rows:
            lines += [
                "",
                "### The photon estimator (the default) against the path reference",
                "",
                "One-time: the frame's photon map and knots (built by the first render of a seed). "
                "Path spp for the same error: the passes after which the path tracer's noise "
                "(σ²/spp) equals the photons' error at N spp (16, or the most below) against the "
                "path reference (bias and the map's noise included); speed-up: that path time "
                "over the photons' N passes, without and with the one-time.",
                "",
                "| setup | spp | one-time s | photons s/spp | beauty rRMSE photons / dual "
                "| path spp for it | speed-up at equal error (passes / with one-time) |",
                "|---|---|---|---|---|---|---|",
            ]
            for name, s in dvp.items():
                ladder = sorted(spp for (setup_name, spp) in photon_rows if setup_name == name and spp <= 16)
                if not ladder or not s.get("photons_s_per_spp"):
                    continue
                spp = ladder[-1]
                r = photon_rows[(name, spp)]
                d = next(
                    (
                        x
                        for x in rows
                        if x["section"] == "dual_vs_path"
                        and x["setup"] == name
                        and x["spp"] == spp
                        and x["config"] == "dual (exact shadows)"
                    ),
                    None,
                )
                error = r["errors"]["beauty"]["rrmse_c"]
                path_spp = E.spp_for_error(s["path_sigma2_rel"]["beauty"], error) if error > 0 else math.inf
                path_time = path_spp * s["path_s_per_spp"]
                passes = spp * s["photons_s_per_spp"]
                once = s["photons_one_time_seconds"]
                lines.append(
                    f"| {name} | {spp} | {fmt(once)} | {fmt(s['photons_s_per_spp'])} | {fmt(error)} / "
                    f"{fmt(d['errors']['beauty']['rrmse_c']) if d else '–'} | {fmt(path_spp)} | "
                    f"{fmt(path_time / passes)} / {fmt(path_time / (passes + once))} |"
                )
        lines += [
            "",
            "### Error against time, per setup (dual and photons vs path)",
            "",
            "rRMSE: per-pixel RMSE / mean of the reference, the reference's own noise "
            "removed. 'vs path ref' is bias + noise, 'vs dual ref' noise alone.",
            "",
            "| setup | config | spp | seconds | beauty rRMSE vs path ref | vD | vT "
            "| beauty MRE | beauty rRMSE vs dual ref | vD | vT |",
            "|---|---|---|---|---|---|---|---|---|---|---|",
        ]
        for r in rows:
            if r["section"] != "dual_vs_path":
                continue
            e, o = r["errors"], r.get("own")
            own = (
                " | ".join(fmt(o[a]["rrmse_c"]) for a in ("beauty", "volumeDiffuse", "volumeTransmission"))
                if o
                else "– | – | –"
            )
            lines.append(
                f"| {r['setup']} | {r['config']} | {r['spp']} | {fmt(r['seconds'])} | "
                f"{fmt(e['beauty']['rrmse_c'])} | {fmt(e['volumeDiffuse']['rrmse_c'])} | "
                f"{fmt(e['volumeTransmission']['rrmse_c'])} | {fmt(e['beauty']['mre'])} | {own} |"
            )
    for section, title, extra_cols in (
        (
            "tables",
            "Dual-scattering tables (same samples; reference: n_theta 1441, fine quadrature and lobe-norm grid)",
            ("build ms per set (mean)", "build_ms_per_set", None),
        ),
        (
            "shadows",
            "Shadow paths (same samples; reference: exact, every crossing)",
            ("shadow phase s (sum)", "shadow_seconds", 1.0),
        ),
    ):
        picked = [r for r in rows if r["section"] == section]
        if not picked:
            continue
        configs = list(dict.fromkeys(r["config"] for r in picked))
        lines += [
            "",
            f"### {title}",
            "",
            "Over all setups: time summed, errors the largest over the setups: MRE "
            "Σ|a − b|/Σb, rRMSE, |energy difference|.",
            "",
            f"| config | {extra_cols[0]} | render s (sum) | beauty MRE / rRMSE / \\|bias\\| "
            "| vD MRE / rRMSE / \\|bias\\| | vT MRE / rRMSE / \\|bias\\| |",
            "|---|---|---|---|---|---|",
        ]
        for c in configs:
            rs = [r for r in picked if r["config"] == c]
            worst = lambda a, k, rs=rs: max(abs(r["errors"][a][k]) for r in rs)
            column = [r[extra_cols[1]] for r in rs]
            first = (sum(column) / len(column)) if extra_cols[2] is None else sum(column) * extra_cols[2]
            lines.append(
                f"| {c} | {fmt(first)} | "
                f"{fmt(sum(r['seconds'] for r in rs))} | "
                + " | ".join(
                    f"{fmt(worst(a, 'mre'), 2)} / {fmt(worst(a, 'rrmse'), 2)} / {fmt(worst(a, 'bias'), 2)}"
                    for a in ("beauty", "volumeDiffuse", "volumeTransmission")
                )
                + " |"
            )
        if section == "tables":
            lines += [
                "",
                "Lobe-normalization grid, built once per process: "
                + ", ".join(f"{k} {fmt(v, 2)} s" for k, v in meta.get("lobe_norm_seconds", {}).items())
                + ".",
            ]
        if section == "shadows":
            lines += [
                "",
                "Per light (shadow seconds summed over grooms; vT MRE, largest over grooms):",
                "",
                "| config | " + " | ".join(meta["lights"]) + " |",
                "|---|" + "---|" * len(meta["lights"]),
            ]
            for c in configs:
                cells = []
                for light in meta["lights"]:
                    rs = [r for r in picked if r["config"] == c and r["setup"].endswith("/" + light)]
                    if rs:
                        cells.append(
                            f"{fmt(sum(r['shadow_seconds'] for r in rs), 2)} s, "
                            f"{fmt(max(r['errors']['volumeTransmission']['mre'] for r in rs), 2)}"
                        )
                    else:
                        cells.append("–")
                lines.append(f"| {c} | " + " | ".join(cells) + " |")
    spp_rows = [r for r in rows if r["section"] == "spp"]
    if spp_rows:
        lines += [
            "",
            "### Pixel samples of the default renderer (reference: itself at high spp)",
            "",
            "| setup | spp | seconds | beauty rRMSE | vD rRMSE | vT rRMSE | beauty MRE |",
            "|---|---|---|---|---|---|---|",
        ]
        for r in spp_rows:
            e = r["errors"]
            lines.append(
                f"| {r['setup']} | {r['spp']} | {fmt(r['seconds'])} | {fmt(e['beauty']['rrmse_c'])} | "
                f"{fmt(e['volumeDiffuse']['rrmse_c'])} | {fmt(e['volumeTransmission']['rrmse_c'])} | "
                f"{fmt(e['beauty']['mre'])} |"
            )
    models = summary.get("models", {})
    if models:
        lines += [
            "",
            f"### Models at equal error ({100 * meta['target']:.0f} % per-pixel rRMSE of "
            "the beauty against each one's own converged image)",
            "",
            "| setup | model / integrator | s/spp | noise at measured spp | spp at target "
            "| seconds at target | × artist/dual |",
            "|---|---|---|---|---|---|---|",
        ]
        for name, m in models.items():
            base = m["artist / dual"]["seconds_at_target"]
            for label, v in m.items():
                if "s_per_spp" not in v:
                    continue
                noise = ", ".join(f"{fmt(e, 2)} @ {n}" for n, e in v["noise"])
                lines.append(
                    f"| {name} | {label} | {fmt(v['s_per_spp'])} | {noise} | "
                    f"{fmt(v['spp_at_target'])} | {fmt(v['seconds_at_target'])} | "
                    f"{fmt(v['seconds_at_target'] / max(base, 1e-30))} |"
                )
        lines += [
            "",
            "Physical model, default integrator (single scattering only) against its path "
            "trace, beauty energy: "
            + ", ".join(
                f"{name} {pct(m['physical default vs path energy']['bias'], m['physical default vs path energy']['bias_se'])}"
                for name, m in models.items()
            ),
        ]
    return "\n".join(lines) + "\n"


# --- plot ------------------------------------------------------------------------------------
def plot(rows, summary, meta, path):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    setups = list(dict.fromkeys(r["setup"] for r in rows if r["section"] == "dual_vs_path"))
    grooms = list(dict.fromkeys(s.split("/")[0] for s in setups))
    lights = meta["lights"]
    # The bottom row shows the same-samples sections and the models, when they were run.
    bottom_row = any(r["section"] in ("shadows", "tables") for r in rows) or bool(summary.get("models"))
    n_rows = len(grooms) + int(bottom_row)
    fig, axes = plt.subplots(n_rows, 3, figsize=(13, 3.3 * n_rows), squeeze=False)
    for gi, groom in enumerate(grooms):
        for li in range(3):
            ax = axes[gi][li]
            if li >= len(lights) or f"{groom}/{lights[li]}" not in setups:
                ax.axis("off")
                continue
            name = f"{groom}/{lights[li]}"
            mine = [r for r in rows if r["section"] == "dual_vs_path" and r["setup"] == name]
            info = summary["dual_vs_path"][name]
            cost = {
                "path": info["path_s_per_spp"],
                "dual (exact shadows)": info["dual_s_per_spp"],
                PHOTONS: info.get("photons_s_per_spp") or 0.0,
            }
            # The photons' x includes the frame's one-time map and knots: a frame costs both.
            offset = {PHOTONS: info.get("photons_one_time_seconds", 0.0)}
            for config, key, aov, style, label in (
                ("path", "errors", "beauty", "o-C3", "path vs path ref"),
                ("path", "errors", "volumeDiffuse", "o:C3", "path vs path ref, volumeDiffuse"),
                ("dual (exact shadows)", "errors", "beauty", "s-C0", "dual vs path ref (bias + noise)"),
                (
                    "dual (exact shadows)",
                    "errors",
                    "volumeDiffuse",
                    "s:C0",
                    "dual vs path ref, volumeDiffuse",
                ),
                ("dual (exact shadows)", "own", "beauty", "s--C2", "dual vs dual ref (noise)"),
                (PHOTONS, "errors", "beauty", "^-C1", "photons (default) vs path ref, one-time included"),
                (PHOTONS, "errors", "volumeDiffuse", "^:C1", "photons vs path ref, volumeDiffuse"),
            ):
                # x: spp × the setup's median cost per pass, so one render slowed by other
                # jobs does not bend a curve (the tables keep each render's own seconds).
                pts = [
                    (offset.get(config, 0.0) + r["spp"] * cost[config], r[key][aov]["rrmse_c"])
                    for r in mine
                    if r["config"] == config and r[key][aov]["rrmse_c"] > 0
                ]
                if pts:
                    thin = aov != "beauty"
                    ax.loglog(
                        *zip(*pts), style, ms=3 if thin else 4, alpha=0.55 if thin else 1.0, label=label
                    )
            floor = summary["dual_vs_path"][name]["bias_floor"]["beauty"]
            if floor["pixel_rrmse_c"] > 0:
                ax.axhline(
                    floor["pixel_rrmse_c"],
                    color="C0",
                    lw=0.8,
                    ls="-.",
                    label="dual bias floor per pixel (beauty)",
                )
            ax.text(
                0.98,
                0.97,
                f"dual energy bias: beauty {100 * floor['bias']:+.0f} %, vD "
                f"{100 * summary['dual_vs_path'][name]['bias_floor']['volumeDiffuse']['bias']:+.0f} %",
                transform=ax.transAxes,
                ha="right",
                va="top",
                fontsize=7,
            )
            ax.set_title(name, fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            if li == 0:
                ax.set_ylabel("rRMSE per pixel")
            if gi == 0 and li == 0:
                ax.legend(fontsize=6.5, loc="lower left")
            if gi == len(grooms) - 1:
                ax.set_xlabel("seconds (spp × median s/spp)")
    if bottom_row:
        bottom = axes[-1]
        for ax, section, key, xlabel in (
            (bottom[0], "shadows", "shadow_seconds", "shadow phase s"),
            (bottom[1], "tables", "build_seconds", "table build s"),
        ):
            picked = [r for r in rows if r["section"] == section]
            configs = list(dict.fromkeys(r["config"] for r in picked))
            errors = {
                c: max(r["errors"]["volumeTransmission"]["mre"] for r in picked if r["config"] == c)
                for c in configs
            }
            positive = [e for e in errors.values() if e > 0]
            zero_at = min(positive) / 10.0 if positive else 1e-6
            for i, c in enumerate(configs):
                rs = [r for r in picked if r["config"] == c]
                x = max(sum(r[key] for r in rs) / len(rs), 1e-6)
                y = errors[c]
                ax.loglog(
                    [x],
                    [y if y > 0 else zero_at],
                    "o" if y > 0 else "v",
                    color=f"C{i % 10}",
                    label=c if y > 0 else f"{c} (= reference)",
                )
            ax.set_xlabel(f"{xlabel} (mean over setups)")
            ax.set_ylabel("volumeTransmission MRE (max over setups)")
            ax.set_title(f"{section} (same samples)", fontsize=10)
            ax.grid(True, which="both", alpha=0.3)
            ax.legend(fontsize=6, loc="best")
        ax = bottom[2]
        models = summary.get("models", {})
        for name, m in models.items():
            for i, (label, v) in enumerate((k, v) for k, v in m.items() if "s_per_spp" in v):
                spp, noise = zip(*v["noise"])
                x = [n * v["s_per_spp"] for n in spp] + [v["seconds_at_target"]]
                ax.loglog(
                    x,
                    list(noise) + [meta["target"]],
                    "-",
                    color=f"C{i}",
                    lw=1,
                    alpha=0.7,
                    label=label if name == next(iter(models)) else None,
                )
                ax.loglog([v["seconds_at_target"]], [meta["target"]], "o", color=f"C{i}", ms=4)
        ax.axhline(meta["target"], color="k", lw=0.6, ls=":")
        ax.set_xlabel("seconds")
        ax.set_ylabel("beauty noise (rRMSE)")
        ax.set_title("models: noise vs time (dots: equal-error point)", fontsize=10)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=6.5, loc="lower left")
    for ax in axes.flat:
        ax.tick_params(labelsize=7, which="both")
        # Minor-tick labels only on short axes (else they overlap).
        for axis, (lo, hi), span in ((ax.xaxis, ax.get_xlim(), 15), (ax.yaxis, ax.get_ylim(), 100)):
            if lo > 0 and hi / lo > span:
                axis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    fig.suptitle(
        f"usdhair speed vs error ({meta['resolution']}² px, {meta['git']}, load "
        f"{meta['load_start']:.1f}–{meta['load_end']:.1f}); time: wall seconds of the "
        "sample passes",
        fontsize=10,
    )
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=80)
    plt.close(fig)


# --- main ------------------------------------------------------------------------------------
def parse_args(argv=None):
    cache = pathlib.Path(os.environ.get("XDG_CACHE_HOME", pathlib.Path.home() / ".cache"))
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="small smoke run (~2 min)")
    p.add_argument("--grooms", nargs="+", default=None)
    p.add_argument("--lights", nargs="+", default=None, choices=list(E.LIGHT_DIRECTIONS))
    p.add_argument(
        "--strands",
        type=int,
        default=None,
        help="procedural grooms of N strands instead of the bundled examples",
    )
    p.add_argument("--resolution", type=int, default=None)
    p.add_argument("--ref-spp", type=int, default=None, help="path reference spp (two seeds)")
    p.add_argument("--dual-ref-spp", type=int, default=None, help="dual reference spp per seed")
    p.add_argument("--path-spp", type=int, nargs="+", default=None)
    p.add_argument("--dual-spp", type=int, nargs="+", default=None)
    p.add_argument("--photon-spp", type=int, nargs="+", default=None, help="[] (empty): no photon ladder")
    p.add_argument("--compare-spp", type=int, default=None, help="spp of the same-samples sections")
    p.add_argument("--truncation-spp", type=int, default=None, help="0: skip the bounce check")
    p.add_argument("--head-spp", type=int, default=None, help="0: skip the head-bounce check")
    p.add_argument(
        "--model-spp", type=int, nargs="+", default=None, help="noise ladder of the default-integrator models"
    )
    p.add_argument("--model-path-spp", type=int, nargs="+", default=None)
    p.add_argument("--model-setups", type=int, default=None, help="first N setups get the models section")
    p.add_argument(
        "--keep-glint-variation",
        action="store_true",
        help="render the bundled glint variation (its pattern follows the seed: see error_lib.freeze_glints)",
    )
    p.add_argument("--label", default=None, help="what was measured (default: git state)")
    p.add_argument("--target", type=float, default=0.05, help="equal-error point (beauty rRMSE)")
    p.add_argument("--sections", nargs="+", default=list(SECTIONS), choices=list(SECTIONS))
    p.add_argument("--cache", type=pathlib.Path, default=cache / "usdhair" / "bench_error")
    p.add_argument("--markdown", type=pathlib.Path, default=None)
    p.add_argument("--json", type=pathlib.Path, default=None)
    p.add_argument("--plot", type=pathlib.Path, default=None)
    args = p.parse_args(argv)
    quick = args.quick
    defaults = dict(
        grooms=["straight", "curly"] if quick else ["straight", "curly", "furball"],
        lights=["front", "back"] if quick else ["front", "side", "back"],
        resolution=64 if quick else 128,
        ref_spp=32 if quick else 512,
        dual_ref_spp=32 if quick else 256,
        path_spp=[1, 2, 4, 8] if quick else [1, 2, 4, 8, 16, 32, 64],
        dual_spp=[1, 2, 4, 8] if quick else [1, 2, 4, 8, 16, 32, 64],
        photon_spp=[1, 2, 4, 8] if quick else [1, 2, 4, 8, 16, 32, 64],
        compare_spp=2 if quick else 4,
        truncation_spp=1 if quick else 2,
        head_spp=2 if quick else 16,
        model_spp=[2, 8] if quick else [4, 16, 64],
        model_path_spp=[2] if quick else [4, 16],
        model_setups=1 if quick else 3,
    )
    for k, v in defaults.items():
        if getattr(args, k) is None:
            setattr(args, k, v)
    if quick:
        args.grooms = args.grooms[:1] if args.grooms == ["straight", "curly"] else args.grooms
    args.table_choices = QUICK_TABLE_CHOICES if quick else TABLE_CHOICES
    args.shadow_choices = QUICK_SHADOW_CHOICES if quick else SHADOW_CHOICES
    args.cache.mkdir(parents=True, exist_ok=True)
    return args


def main(argv=None):
    args = parse_args(argv)
    t0 = time.perf_counter()
    meta = {
        "command": "bench/bench_error.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "date": time.strftime("%Y-%m-%d %H:%M"),
        "git": args.label or git_state(),
        "resolution": args.resolution,
        "cores": os.cpu_count(),
        "load_start": load(),
        "lights": args.lights,
        "target": args.target,
        "python": platform.python_version(),
        "glints": "bundled glint variation"
        if args.keep_glint_variation
        else "glint variation 0 (error_lib.freeze_glints)",
    }
    print(f"# {meta['command']}: usdhair {meta['git']}, load {meta['load_start']:.2f}", flush=True)
    start = time.perf_counter()
    dual_tables.lobe_norm_table()  # the first call in the process: its build time
    LOBE_NORM_SECONDS[DEFAULT_NORM] = time.perf_counter() - start
    warm_up()
    print(f"# warm-up {time.perf_counter() - t0:.0f} s", flush=True)
    rows, summary = [], {}
    index = 0
    for groom in args.grooms:
        for light in args.lights:
            start = time.perf_counter()
            setup = Setup(groom, light, args.resolution, args.strands, args.keep_glint_variation)
            try:
                for section in args.sections:
                    if section == "models" and index >= args.model_setups:
                        continue
                    SECTIONS[section](setup, args, rows, summary)
            finally:
                setup.close()
            index += 1
            print(f"# {setup.name}: {time.perf_counter() - start:.0f} s, load {load():.2f}", flush=True)
    meta["load_end"] = load()
    meta["lobe_norm_seconds"] = {"x".join(map(str, k)): v for k, v in LOBE_NORM_SECONDS.items()}
    meta["minutes"] = (time.perf_counter() - t0) / 60.0
    text = report(rows, summary, meta)
    print(text)
    if args.markdown:
        args.markdown.write_text(text)
    if args.json:
        args.json.write_text(json.dumps({"meta": meta, "rows": rows, "summary": summary}, indent=1))
    if args.plot:
        plot(rows, summary, meta, args.plot)
    return 0


if __name__ == "__main__":
    sys.exit(main())
