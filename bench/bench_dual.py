"""Dual scattering: table build cost, evaluation throughput, and accuracy figures.

Usage (from the repository root):

    .venv/bin/python bench/bench_dual.py                 # every section
    .venv/bin/python bench/bench_dual.py --section shade # one of: cold build shade resolution
                                                         #   quadrature norm merge slab variants backscatter fidelity grooms

Sections:
- cold:       first table build and first shade in a fresh process with an empty numba
              cache (true compile), and with the on-disk cache (load only);
- build:      warm build time per set (quadrature as shipped), and the shared lobe-norm table;
- shade:      evaluation throughput of dual.shade (K points, all threads and 1 thread);
- resolution: error of the shaded multiple scattering vs n_theta (linear interpolation);
- quadrature: table integrals vs a dense brute-force midpoint integration of f′s;
- norm:       error of the interpolated lobe normalization Z vs direct integration;
- merge:      what merging per-strand primvar variation into at most max_sets costs;
- slab:       dual scattering vs Monte Carlo on slabs of parallel hair (energy out);
- variants:   the same slab comparison for the formula variants the specification left open
              (fs_scatter broadening, the π on fback_scatter) — evidence for dual.py's choices;
- backscatter: the slab with other local backscatter models (complete layer series, the
              stack of hair actually behind the point) in place of Zinke's A_b;
- fidelity:   the slab error against the forward fraction af of the set (Transmission swept);
- grooms:     Zinke's A_b and the complete series against the path tracer on the bundled
              grooms (bench_error's setups; the path references are cached).
"""

import argparse
import math
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
sys.path.insert(0, ROOT)
sys.path.insert(0, os.path.join(ROOT, "tests"))

import test_dual as td  # noqa: E402  (parameter sets, brute force, slab Monte Carlo)

from usdhair.shading import dual, dual_tables  # noqa: E402
from usdhair.shading import layout as L  # noqa: E402

D = math.radians


def bench_sets():
    base = td.artist_row()
    yield "backward-dominated artist row", base
    yield "forward-dominated", td.forward_row()
    p = base.copy()
    p[[L.R_ROUGHNESS, L.TT_ROUGHNESS, L.TRT_ROUGHNESS, L.TT_SPREAD, L.G_SPREAD]] = 0.0
    yield "every width 0 (0.5 deg floor)", p
    p = base.copy()
    p[[L.R_ROUGHNESS, L.TT_ROUGHNESS, L.TRT_ROUGHNESS]] = D(30)
    p[L.TT_SPREAD] = D(80)
    yield "wide (30 deg, spread 80 deg)", p
    p = base.copy()
    p[[L.R_OFFSET, L.TT_OFFSET, L.TRT_OFFSET]] = (D(-90), D(90), D(45))
    yield "offsets -90/90/45 deg", p
    p = base.copy()
    p[L.G_SPREAD], p[L.G_SCALE], p[L.G_ANGLE], p[L.G_VARIATION] = D(0.5), 20.0, D(80), D(20)
    yield "glints 0.5 deg x20 at 80 +- 20 deg", p


# --- cost -----------------------------------------------------------------------------

_COLD_SNIPPET = """
import time, numpy as np, sys
sys.path.insert(0, {tests!r})
t0 = time.perf_counter()
from usdhair.shading import dual
import test_dual as td
t1 = time.perf_counter()
tables = dual.build_tables(td.artist_row()[None], [0.7])
t2 = time.perf_counter()
scene = td.Scene(td.artist_row())
wi, wr, log_tf, sigma2, dfr = td.random_points(1000)
scene.shade(wi, wr, log_tf, sigma2, dfr)
t3 = time.perf_counter()
print(f"import {{t1 - t0:.2f}} s, first build_tables {{t2 - t1:.2f}} s, first shade {{t3 - t2:.2f}} s")
"""


def section_cold():
    print("== cold start (fresh process)")
    env = dict(os.environ)
    with tempfile.TemporaryDirectory() as cache:
        env["NUMBA_CACHE_DIR"] = cache
        for label in ("empty numba cache (compile)", "on-disk numba cache (load)"):
            out = subprocess.run(
                [sys.executable, "-c", _COLD_SNIPPET.format(tests=os.path.join(ROOT, "tests"))],
                env=env,
                cwd=ROOT,
                capture_output=True,
                text=True,
                check=True,
            )
            print(f"  {label:30s} {out.stdout.strip()}")


def section_build():
    print("== warm table build")
    dual.build_tables(td.artist_row()[None], [0.7])  # compile / load
    rng = np.random.default_rng(0)
    rows = np.tile(td.artist_row(), (32, 1))
    rows[:, L.TT_COLOR : L.TT_COLOR + 3] *= rng.uniform(0.5, 1.5, (32, 3))
    rows[:, L.R_ROUGHNESS] = rng.uniform(D(2), D(15), 32)
    t = time.perf_counter()
    dual.build_tables(rows, np.full(32, 0.7))
    per_set = (time.perf_counter() - t) / 32
    print(
        f"  {dual_tables.N_THETA} theta samples, {numba_threads()} threads: {per_set * 1e3:.1f} ms per set "
        f"(32 distinct sets)"
    )
    for name, row in bench_sets():
        t = time.perf_counter()
        for _ in range(5):
            dual_tables.build_one_set(row, 0.7)
        print(f"  {name:38s} {(time.perf_counter() - t) / 5 * 1e3:6.1f} ms")
    dual_tables._LOBE_NORM.clear()
    t = time.perf_counter()
    dual_tables.lobe_norm_table()
    print(
        f"  shared lobe-norm table {dual_tables.NORM_N_THETA}x{dual_tables.NORM_N_T}x{dual_tables.NORM_N_SIGMA}: "
        f"{time.perf_counter() - t:.2f} s once per process"
    )


def numba_threads():
    import numba

    return numba.get_num_threads()


def section_shade():
    import numba

    from usdhair.shading import artist

    print("== dual.shade throughput (10^6 points; artist.shade alone for scale)")
    rows = np.stack([td.artist_row(), td.forward_row()])
    ms = np.tile(td.ms_row(), (2, 1))
    set_rows, set_db, curve_set = dual.assign_sets(rows, ms)
    tables = dual.build_tables(set_rows, set_db)
    k = 1_000_000
    wi, wr, log_tf, sigma2, dfr = td.random_points(k, seed=1)
    tangent = np.random.default_rng(2).normal(size=(k, 3))
    curve = (np.arange(k) % 2).astype(np.int32)
    off = np.full(2, -1, np.int32)
    cases = (
        ("artist.shade, 4 direct lobes", lambda: artist.shade(wi, wr, tangent, curve, rows, 1)),
        (
            "dual.shade, multiple scattering off",
            lambda: dual.shade(wi, wr, tangent, curve, rows, rows, ms, off, tables, log_tf, sigma2, dfr, 1),
        ),
        (
            "dual.shade, all unshadowed",
            lambda: dual.shade(
                wi,
                wr,
                tangent,
                curve,
                rows,
                rows,
                ms,
                curve_set,
                tables,
                0 * log_tf,
                0 * sigma2,
                np.ones(k),
                1,
            ),
        ),
        (
            "dual.shade, all behind hair",
            lambda: dual.shade(
                wi,
                wr,
                tangent,
                curve,
                rows,
                rows,
                ms,
                curve_set,
                tables,
                log_tf - 0.1,
                sigma2 + 0.01,
                np.zeros(k),
                1,
            ),
        ),
        (
            "dual.shade, 1/3 unshadowed",
            lambda: dual.shade(
                wi, wr, tangent, curve, rows, rows, ms, curve_set, tables, log_tf, sigma2, dfr, 1
            ),
        ),
    )
    for threads in sorted({numba.config.NUMBA_NUM_THREADS, 1}, reverse=True):
        numba.set_num_threads(threads)
        for label, run in cases:
            run()
            t = time.perf_counter()
            for _ in range(3):
                run()
            dt = (time.perf_counter() - t) / 3
            print(f"  {threads} thread(s) {label:38s} {dt * 1e3:6.0f} ms = {k / dt / 1e6:.2f} M points/s")
    numba.set_num_threads(numba.config.NUMBA_NUM_THREADS)


# --- accuracy -------------------------------------------------------------------------


def shade_with(tables, row, wi, wr, log_tf, sigma2, dfr):
    ms = td.ms_row()[None]
    return dual.shade(
        wi,
        wr,
        np.tile(td.X_AXIS, (len(wi), 1)),
        np.zeros(len(wi), np.int32),
        row[None],
        row[None],
        ms,
        np.zeros(1, np.int32),
        tables,
        log_tf,
        sigma2,
        dfr,
        1,
    ).astype(np.float64)


def section_resolution():
    print("== multiple-scattering error vs table resolution (reference: n_theta = 1441)")
    wi, wr, log_tf, sigma2, dfr = td.random_points(40000, seed=3)
    for name, row in bench_sets():
        ref_tables = dual.build_tables(row[None], [0.7], n_theta=1441)
        ref = shade_with(ref_tables, row, wi, wr, log_tf, sigma2, dfr)[:, 4:].sum(axis=1)
        fine = np.linspace(-math.pi / 2, math.pi / 2, 1441)
        print(f"  {name}")
        for n in (19, 31, 46, 61, 91, 121, 181):
            tables = dual.build_tables(row[None], [0.7], n_theta=n)
            out = shade_with(tables, row, wi, wr, log_tf, sigma2, dfr)[:, 4:].sum(axis=1)
            mask = ref > 1e-3 * ref.max()
            rel = np.abs(out - ref)[mask] / ref[mask]
            af = np.stack([np.interp(fine, tables.theta, tables.af[0, :, c]) for c in range(3)], axis=1)
            d_af = np.abs(af - ref_tables.af[0])
            print(
                f"    n_theta={n:4d} ({180 / (n - 1):5.2f} deg): shaded rel. error median {np.median(rel):.1e} "
                f"p99 {np.percentile(rel, 99):.1e} max {rel.max():.1e}; |d af| median {np.median(d_af):.1e} "
                f"max {d_af.max():.1e}"
            )


def section_quadrature():
    print("== table integrals vs dense midpoint brute force (1200 x 1200 in theta_r, phi; 64 glint shifts)")
    fine = dict(GL_ORDER_THETA=32, GL_ORDER_PHI=8, N_PANELS_PHI=512, GL_ORDER_SHIFT=4, N_PANELS_SHIFT=512)
    for name, row in bench_sets():
        shipped = dual_tables.build_one_set(row, 0.7)
        ref = dual_tables.build_one_set(row, 0.7, quadrature=fine)
        e_self = max(
            np.abs(shipped["lobe_af"] - ref["lobe_af"]).max(),
            np.abs(shipped["lobe_ab"] - ref["lobe_ab"]).max(),
        )
        r_self = np.abs(shipped["rho_max"] / ref["rho_max"] - 1).max()
        worst_rho, worst_frac = 0.0, 0.0
        for j in (0, 30, 45, 63, 90):
            front, back = td.brute_lobe_energies(
                row, dual_tables.theta_grid()[j], 1200, 1200, 64 if row[L.G_VARIATION] else 1
            )
            rho = (front + back).sum(axis=0).max()
            worst_rho = max(worst_rho, abs(shipped["rho_max"][j] / rho - 1))
            worst_frac = max(
                worst_frac,
                np.abs(shipped["lobe_af"][j] - front / rho).max(),
                np.abs(shipped["lobe_ab"][j] - back / rho).max(),
            )
        print(
            f"  {name:38s} vs 4x finer quadrature: rho {r_self:.1e} rel, fractions {e_self:.1e} abs; "
            f"vs brute force: rho {worst_rho:.1e} rel, fractions {worst_frac:.1e} abs"
        )


def section_norm():
    print("== lobe normalization table (log Z, trilinear) vs direct integration")
    rng = np.random.default_rng(0)
    gl_x, gl_w = dual_tables.gauss_legendre(24)
    table = dual_tables.lobe_norm_table()
    for label, pole_share in (("uniform directions", 0.0), ("30 % within ~3 deg of a pole", 0.3)):
        errs = []
        for _ in range(4000):
            theta_i = math.asin(rng.uniform(-1, 1))
            t = math.asin(rng.uniform(-1, 1))
            if rng.uniform() < pole_share:
                t = math.copysign(math.pi / 2 - abs(rng.normal(0, 0.05)), t)
            sigma = math.exp(rng.uniform(math.log(L.ROUGHNESS_FLOOR), math.log(dual_tables.NORM_SIGMA_MAX)))
            z = dual_tables.lobe_integral(theta_i, 0.5 * (t + theta_i), sigma, gl_x, gl_w)
            errs.append(abs(math.exp(dual_tables.lobe_log_norm(table, theta_i, t, sigma)) / z - 1))
        errs = np.array(errs)
        print(
            f"  {label:30s} rel. error median {np.median(errs):.1e} p99 {np.percentile(errs, 99):.1e} "
            f"max {errs.max():.1e}"
        )


def section_merge():
    print("== merging per-strand variation into max_sets table sets")
    rng = np.random.default_rng(4)
    n = 5000
    rows = np.tile(td.artist_row(), (n, 1))
    rows[:, L.TT_COLOR : L.TT_COLOR + 3] *= rng.uniform(0.6, 1.4, (n, 1)) * rng.uniform(0.9, 1.1, (n, 3))
    rows[:, L.TRT_COLOR : L.TRT_COLOR + 3] = rows[:, L.TT_COLOR : L.TT_COLOR + 3] * 0.75
    rows[:, L.R_ROUGHNESS] = rng.uniform(D(4), D(10), n)
    rows[:, L.TT_SPREAD] = rng.uniform(D(12), D(30), n)
    ms = np.tile(td.ms_row(), (n, 1))
    exact_rows, exact_db, exact_set = dual.assign_sets(rows, ms, max_sets=n)
    wi, wr, log_tf, sigma2, dfr = td.random_points(n, seed=5)
    tangent = np.tile(td.X_AXIS, (n, 1))
    curve = np.arange(n, dtype=np.int32)
    exact_tables = dual.build_tables(exact_rows, exact_db)
    ref = dual.shade(wi, wr, tangent, curve, rows, rows, ms, exact_set, exact_tables, log_tf, sigma2, dfr, 1)
    ref = ref[:, 4:].astype(np.float64)
    print(f"  {n} strands with primvar color/roughness/spread variation ({len(exact_rows)} exact sets)")
    for max_sets in (8, 16, 64, 256):
        t = time.perf_counter()
        set_rows, set_db, curve_set = dual.assign_sets(rows, ms, max_sets=max_sets)
        t_assign = time.perf_counter() - t
        tables = dual.build_tables(set_rows, set_db)
        out = dual.shade(wi, wr, tangent, curve, rows, rows, ms, curve_set, tables, log_tf, sigma2, dfr, 1)
        out = out[:, 4:].astype(np.float64)
        scale = ref.sum(axis=1).max(axis=1, keepdims=True)
        mask = scale[:, 0] > 1e-3 * scale.max()
        rel = (np.abs(out - ref).sum(axis=1) / scale)[mask]
        print(
            f"  max_sets={max_sets:4d}: {len(set_rows):3d} sets, assign {t_assign * 1e3:5.0f} ms; multiple "
            f"scattering error rel. to each point's brightest channel: median {np.median(rel):.1e} "
            f"p95 {np.percentile(rel, 95):.1e} max {rel.max():.1e}"
        )


SLAB_CONFIGS = ((1.0, 20, 60), (2.0, -40, 80), (2.0, 10, 70), (4.0, 20, 60))


def section_slab(photons):
    print(f"== slab of parallel hair: dual scattering vs Monte Carlo ({photons} photons), energy out")
    for name, row in (
        ("forward-dominated", td.forward_row()),
        ("backward-dominated artist row", td.artist_row()),
    ):
        scene = td.slab_scene(row)
        t = scene.tables
        print(
            f"  {name}: af(0) = {np.round(t.af[0, t.af.shape[1] // 2], 3)}, "
            f"Ab(0) = {np.round(t.A_b[0, t.af.shape[1] // 2], 3)}"
        )
        for depth, theta, azimuth in SLAB_CONFIGS:
            wi = td.direction(D(theta), D(azimuth))
            mc = td.monte_carlo_energy(scene, wi, depth, photons, seed=2)
            ds = td.dual_scattering_energy(scene, wi, depth, n_theta=48, n_az=72, n_depth=24)
            single = ds[:, 0] / mc[:, 0]
            multi = ds[:, 1] / mc[:, 1]
            print(
                f"    depth {depth:.0f}, light at {theta:+d} deg / az {azimuth} deg: "
                f"MC multiple top {np.round(mc[0, 1], 4)} bottom {np.round(mc[1, 1], 4)}; DS/MC multiple "
                f"top {np.round(multi[0], 2)} bottom {np.round(multi[1], 2)} (single {np.round(single.min(), 3)}"
                f"-{np.round(single.max(), 3)})"
            )


def variant_energy(scene, wi, depth, area, back_pi, n_theta=32, n_az=48, n_depth=16):
    """Slab multiple-scattering energy for a formula variant, evaluated in numpy from the
    tables (an experiment, not the product: the product is dual.shade).

    area: fs_scatter lobes keep their energy as (β/β′)·g′(β′) (what dual.shade's normalized
    lobes reduce to away from the poles) or use The literal g′(β′);
    back_pi: the factor on db·fback_scatter (π as in Zinke and docs/model.md, or 1)."""
    t = scene.tables
    theta_i = math.asin(wi[0])
    at = lambda table: np.array([np.interp(theta_i, t.theta, table[0, :, c]) for c in range(3)])
    af, beta2, a_b, delta, sigma_b = at(t.af), at(t.beta2_f), at(t.A_b), at(t.delta_b), at(t.sigma_b)
    rho = np.interp(theta_i, t.theta, t.rho_max[0])
    weights = np.array([[artist_weight(t.rows[0], x, c) for c in range(3)] for x in range(4)])
    xt, wt = np.polynomial.legendre.leggauss(n_theta)
    theta_r = 0.5 * math.pi * xt
    az = (np.arange(n_az) + 0.5) * 2 * math.pi / n_az
    tr, a = np.meshgrid(theta_r, az, indexing="ij")
    tr, a = tr.reshape(-1), a.reshape(-1)
    solid = np.cos(tr) * np.repeat(0.5 * math.pi * wt, n_az) * (2 * math.pi / n_az)
    mu_r = np.abs(np.cos(tr) * np.sin(a))
    k = np.cos(tr) / mu_r
    theta_h = 0.5 * (theta_i + tr)
    inv_c2 = 1 / np.maximum(np.cos(0.5 * (tr - theta_i)) ** 2, 1e-4)
    xd, wd = np.polynomial.legendre.leggauss(n_depth)
    out = np.zeros((2, 3))
    lobe_norm = t.lobe_norm
    for q in range(n_depth):
        y_max = -np.expm1(-k * depth)
        y = 0.5 * y_max * (xd[q] + 1)
        w_y = 0.5 * y_max * wd[q]
        z_hit = -np.log1p(-y) / k
        z_light = np.where(np.sin(a) > 0, z_hit, depth - z_hit)
        lam = z_light * math.cos(theta_i) / wi[2]
        for n in range(int(lam.max() + 12 * math.sqrt(lam.max()) + 12)):
            prob = np.exp(-lam + n * np.log(np.maximum(lam, 1e-300)) - math.lgamma(n + 1))
            s2 = n * beta2
            value = np.zeros((len(tr), 3))
            for c in range(3):
                if n == 0:
                    fb = [
                        dual_tables.normalized_lobe(lobe_norm, a_b[c], sigma_b[c], delta[c], theta_i, h, i2)
                        for h, i2 in zip(theta_h, inv_c2)
                    ]
                    value[:, c] = scene.tables.db[0] * np.array(fb)
                    continue
                tf = af[c] ** n
                fs = np.zeros(len(tr))
                for x in range(4):
                    alpha, beta = t.lobe_alpha[0, x], t.lobe_beta[0, x]
                    width = math.sqrt(beta**2 + s2[c])
                    shape = np.exp(-0.5 * ((theta_h - alpha) / width) ** 2) * inv_c2
                    fs += weights[x, c] * t.ng[0, 0, x] / rho * shape * (beta / width if area else 1.0)
                width = math.sqrt(max(sigma_b[c], L.ROUGHNESS_FLOOR) ** 2 + s2[c])
                fb = np.array(
                    [
                        dual_tables.normalized_lobe(lobe_norm, a_b[c], width, delta[c], theta_i, h, i2)
                        for h, i2 in zip(theta_h, inv_c2)
                    ]
                )
                value[:, c] = tf * (fs + back_pi * scene.tables.db[0] * fb)
            contrib = (
                math.cos(theta_i) * w_y[:, None] * prob[:, None] * value * (solid * mu_r)[:, None] / wi[2]
            )
            out[0] += contrib[np.sin(a) > 0].sum(axis=0)
            out[1] += contrib[np.sin(a) < 0].sum(axis=0)
    return out


def artist_weight(p, x, c):
    from usdhair.shading import artist

    return artist.lobe_weight(p, x, c)


def section_variants(photons):
    print(
        f"== formula variants on the slab (forward-dominated fibers, {photons} photons); DS/MC multiple, "
        "rows: top, bottom"
    )
    scene = td.slab_scene(td.forward_row())
    for depth, theta, azimuth in SLAB_CONFIGS:
        wi = td.direction(D(theta), D(azimuth))
        mc = td.monte_carlo_energy(scene, wi, depth, photons, seed=2)[:, 1]
        line = []
        for label, area, back_pi in (
            ("energy-kept (beta/beta') g', pi", True, math.pi),
            ("MODEL literal g'(beta')", False, math.pi),
            ("energy-kept, 1 for pi", True, 1.0),
        ):
            ratio = variant_energy(scene, wi, depth, area, back_pi) / mc
            line.append(f"{label}: {np.round(ratio[0], 2)} / {np.round(ratio[1], 2)}")
        print(f"  depth {depth:.0f}, light {theta:+d}/{azimuth}: " + "; ".join(line))


# --- backscatter models: what the local term A_b could be (the product uses Zinke's) -------


def layer_reflectance(af, ab, n_behind, r_end=0.0):
    """1D layer model (Zinke 2008, sec. 4: every crossing sends af forward and ab back):
    the reflectance R_n of a stack of n hairs over an end of reflectance ``r_end``, by
    adding one hair at a time, R_{k+1} = ab + af² R_k / (1 − ab R_k). Returns
    (n_behind + 1, 3): R_0 … R_n."""
    r = np.full(3, r_end, float)
    out = [r.copy()]
    for _ in range(n_behind):
        r = ab + af * af * r / np.maximum(1.0 - ab * r, 1e-12)
        out.append(r.copy())
    return np.array(out)


def complete_series(af, ab):
    """Every order of the half-space series Zinke truncates after three backscatters:
    R∞ − ab, R∞ the fixed point of the adding step, in closed form
    [(1 + ab² − af²) − √((1 + ab² − af²)² − 4ab²)] / (2ab) (= 1 when af + ab = 1)."""
    s = 1.0 + ab * ab - af * af
    r_inf = np.where(
        ab > 1e-12, (s - np.sqrt(np.maximum(s * s - 4 * ab * ab, 0.0))) / (2 * np.maximum(ab, 1e-300)), 0.0
    )
    return np.maximum(r_inf - ab, 0.0)


def complete_series_backscatter(af, ab, a_b_table, lam_behind):
    """The slab harness's A_b model for the complete series (the same at every depth)."""
    return np.broadcast_to(complete_series(af, ab), lam_behind.shape + (3,))


def stack_behind_backscatter(af, ab, a_b_table, lam_behind):
    """The layer series over the hair actually behind the point (Poisson number of hairs
    with mean lam_behind along the light direction) instead of a half-space:
    A_b(n) = R_{n+1} − ab = af² R_n / (1 − ab R_n), averaged over n."""
    n_max = int(lam_behind.max() + 12 * math.sqrt(lam_behind.max()) + 12)
    r = layer_reflectance(af, ab, n_max)[:n_max]  # (n, 3)
    a_b_n = af * af * r / np.maximum(1.0 - ab * r, 1e-12)
    n = np.arange(n_max)
    log_p = (
        -lam_behind[..., None]
        + n * np.log(np.maximum(lam_behind[..., None], 1e-300))
        - np.cumsum(np.log(np.maximum(n, 1)))
    )
    return np.einsum("dqn,nc->dqc", np.exp(log_p), a_b_n)


BACKSCATTER_MODELS = {
    "Zinke (product)": None,
    "complete series": complete_series_backscatter,
    "stack behind": stack_behind_backscatter,
}
BACKSCATTER_CONFIGS = SLAB_CONFIGS + ((0.5, 20, 60), (12.0, 20, 60), (4.0, 60, 40))


def section_backscatter(photons):
    print(f"== local backscatter models on the slab ({photons} photons): DS/MC multiple, top / bottom")
    for name, row in (
        ("forward-dominated", td.forward_row()),
        ("backward-dominated artist row", td.artist_row()),
    ):
        scene = td.slab_scene(row)
        print(f"  {name}")
        for depth, theta, azimuth in BACKSCATTER_CONFIGS:
            wi = td.direction(D(theta), D(azimuth))
            mc = td.monte_carlo_energy(scene, wi, depth, photons, seed=2)[:, 1]
            line = []
            for label, model in BACKSCATTER_MODELS.items():
                ratio = td.dual_scattering_energy(scene, wi, depth, backscatter=model)[:, 1] / mc
                line.append(f"{label}: {np.round(ratio[0], 2)} / {np.round(ratio[1], 2)}")
            print(f"    depth {depth:4.1f}, light {theta:+d}/{azimuth}: " + "; ".join(line), flush=True)


FIDELITY_TT_SCALES = (0.25, 0.5, 1.0, 2.0, 4.0, 8.0)


def section_fidelity(photons):
    """How dual scattering's slab error follows the forward fraction af of the normalized
    set: the forward-dominated fibers with Transmission scaled (validate.py's
    FORWARD_FRACTION_WARN is read off this table)."""
    print(f"== DS/MC multiple against af(0) of the brightest channel ({photons} photons); top / bottom")
    for tt in FIDELITY_TT_SCALES:
        row = td.forward_row()
        row[L.TT_SCALE] = tt
        scene = td.slab_scene(row)
        t = scene.tables
        mid = t.af.shape[1] // 2
        brightest = int(np.argmax(t.af[0, mid] + t.ab[0, mid]))
        line = []
        for depth, theta, azimuth in ((1.0, 20, 60), (2.0, -40, 80), (4.0, 20, 60)):
            wi = td.direction(D(theta), D(azimuth))
            mc = td.monte_carlo_energy(scene, wi, depth, photons, seed=2)[:, 1]
            ratio = td.dual_scattering_energy(scene, wi, depth)[:, 1] / mc
            line.append(f"depth {depth:.0f}: {np.round(ratio[0], 2)} / {np.round(ratio[1], 2)}")
        print(
            f"  Transmission scale {tt:4.2f}: af(0) = {t.af[0, mid, brightest]:.2f}; " + "; ".join(line),
            flush=True,
        )


def section_grooms(path_spp, resolution=64, dual_spp=64):
    """Zinke's A_b against the complete series on the bundled grooms: converged dual
    (exact shadows) against a path-traced reference of the same look (bench_error's
    setups and cached references), beauty energy over hair pixels, per channel."""
    import types

    import bench_error as B

    args = types.SimpleNamespace(ref_spp=path_spp, cache=B.parse_args([]).cache)
    print(
        f"== backscatter models on the bundled grooms, {resolution}^2: dual {dual_spp} spp / path "
        f"{path_spp} spp (2 seeds), beauty energy over hair pixels (R G B)"
    )
    logs = {label: [] for label in ("Zinke (product)", "complete series")}
    for groom in ("straight", "curly", "furball"):
        for light in ("front", "side", "back"):
            setup = B.Setup(groom, light, resolution)
            ref = B.path_reference(setup, args)
            tables = setup.session.prepared.shading.get("dual").tables
            zinke = tables.A_b.copy()
            line = []
            for label in logs:
                if label == "complete series":
                    tables.A_b[...] = complete_series(tables.af, tables.ab)
                images = setup.dual(dual_spp, 3)
                tables.A_b[...] = zinke
                ratio = setup.pixels.values(images, "beauty").sum(axis=0) / ref.values["beauty"].sum(axis=0)
                logs[label].extend(np.abs(np.log(ratio)))
                line.append(f"{label} {np.round(ratio, 2)}")
            print(f"  {groom:8s} {light:5s}: " + "; ".join(line), flush=True)
            setup.close()
    for label, values in logs.items():
        print(f"  {label}: mean |log(dual/path)| {np.mean(values):.3f}, max {np.max(values):.3f}")


def main():
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--section", default="all")
    parser.add_argument("--photons", type=int, default=1_000_000)
    parser.add_argument("--path-spp", type=int, default=256, help="grooms: path reference spp")
    args = parser.parse_args()
    sections = {
        "cold": section_cold,
        "build": section_build,
        "shade": section_shade,
        "resolution": section_resolution,
        "quadrature": section_quadrature,
        "norm": section_norm,
        "merge": section_merge,
        "slab": lambda: section_slab(args.photons),
        "variants": lambda: section_variants(args.photons // 4),
        "backscatter": lambda: section_backscatter(args.photons // 5),
        "grooms": lambda: section_grooms(args.path_spp),
        "fidelity": lambda: section_fidelity(args.photons // 10),
    }
    chosen = list(sections) if args.section == "all" else args.section.split(",")
    for name in chosen:
        sections[name]()


if __name__ == "__main__":
    main()
