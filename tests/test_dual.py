"""Dual scattering on the normalized artist function (usdhair.shading.dual, dual_tables).

Independent expectations: a dense uniform-midpoint integration of artist.eval_components
(no separability assumed) for the tables, docs/model.md's formulas re-typed in numpy for the
backscatter terms and for the beauty, and a Monte Carlo random walk through a slab of
parallel fibers with the same normalized fiber function for the whole chain.
"""

import math

import numpy as np
import pytest
from conftest import typical_artist_row
from numba import njit, prange

from usdhair.shading import artist, dual, dual_tables
from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles

D = math.radians
X_AXIS = np.array([1.0, 0.0, 0.0])


# --- parameter sets -------------------------------------------------------------------


def artist_row():
    return typical_artist_row()


def forward_row():
    """Forward-dominated fibers (af ≈ 0.75 for the brightest channel), as real hair."""
    p = artist_row()
    p[L.R_SCALE], p[L.TRT_SCALE], p[L.TT_SCALE] = 0.15, 0.2, 4.0
    p[L.TT_SPREAD], p[L.TT_ROUGHNESS] = D(40), D(6)
    return p


def ms_row(df=0.7, db=0.7):
    q = np.zeros(L.MS_SIZE)
    q[L.MS_ENABLE], q[L.MS_FORWARD_DENSITY], q[L.MS_BACKWARD_DENSITY] = 1.0, df, db
    q[L.VD_COLOR : L.VD_COLOR + 3] = 1.0
    q[L.VD_SCALE], q[L.VD_OFFSET], q[L.VD_ROUGHNESS] = 1.0, 0.0, 1.0
    q[L.VT_COLOR : L.VT_COLOR + 3] = 1.0
    q[L.VT_SCALE] = 1.0
    return q


def scale_all_lobes(p, k):
    """Multiply every lobe scale by k so that f′s itself scales by exactly k.

    Glint weight = CG · ITRT today (artist.py); if it is ever decoupled, G_SCALE must
    scale too: checked here on f′s rather than assumed."""
    q = p.copy()
    q[[L.R_SCALE, L.TT_SCALE, L.TRT_SCALE]] *= k
    before = np.empty((4, 3))
    after = np.empty((4, 3))
    artist.eval_components(0.2, -0.1, D(30), p, 0.0, before)
    artist.eval_components(0.2, -0.1, D(30), q, 0.0, after)
    if not np.allclose(after[artist.G], k * before[artist.G], rtol=1e-12):
        q[L.G_SCALE] *= k
        artist.eval_components(0.2, -0.1, D(30), q, 0.0, after)
    assert np.allclose(after, k * before, rtol=1e-12)
    return q


def direction(theta, azimuth):
    """Unit vector at inclination θ to the +x fiber axis, azimuth measured from +y toward +z."""
    return np.array(
        [math.sin(theta), math.cos(theta) * math.cos(azimuth), math.cos(theta) * math.sin(azimuth)]
    )


class Scene:
    """Per-curve arrays for a few curves, with their sets and tables."""

    def __init__(self, single, ms_single=None, ms=None):
        self.single = np.atleast_2d(np.asarray(single, np.float64))
        self.ms_single = self.single.copy() if ms_single is None else np.atleast_2d(ms_single)
        n = self.single.shape[0]
        self.ms = np.tile(ms_row(), (n, 1)) if ms is None else np.atleast_2d(ms)
        self.rows, self.db, self.curve_set = dual.assign_sets(self.ms_single, self.ms)
        self.tables = dual.build_tables(self.rows, self.db)

    def shade(self, wi, wr, log_tf, sigma2, dfr, curve=None, tangent=X_AXIS, seed=3):
        wi = np.atleast_2d(wi)
        k = wi.shape[0]
        wr = np.broadcast_to(wr, (k, 3))
        curve = np.zeros(k, np.int32) if curve is None else np.broadcast_to(curve, (k,))
        return dual.shade(
            wi,
            wr,
            np.broadcast_to(tangent, (k, 3)),
            curve,
            self.single,
            self.ms_single,
            self.ms,
            self.curve_set,
            self.tables,
            np.broadcast_to(log_tf, (k, 3)),
            np.broadcast_to(sigma2, (k, 3)),
            np.broadcast_to(dfr, (k,)),
            seed,
        )


def random_points(k, seed=0):
    """Random light/view directions and shadow states (a third of them unshadowed)."""
    rng = np.random.default_rng(seed)
    wi = rng.normal(size=(k, 3))
    wr = rng.normal(size=(k, 3))
    direct = rng.uniform(size=k) < 0.33
    log_tf = np.where(direct[:, None], 0.0, np.log(rng.uniform(0.02, 0.95, (k, 3))))
    sigma2 = np.where(direct[:, None], 0.0, rng.uniform(0.0, 0.2, (k, 3)))
    return wi, wr, log_tf, sigma2, direct.astype(np.float64)


# --- brute force ----------------------------------------------------------------------


@njit(cache=True, fastmath=False, parallel=True)
def brute_lobe_energies(p, theta_i, n_r, n_phi, n_shift):
    """(front, back), each (4, 3): ∫∫ f′X cos θr dωr over |φ| > π/2 and |φ| < π/2, by a
    dense uniform midpoint rule in θr, φ and the glint shift s ~ U[−v, v]."""
    v = abs(p[L.G_VARIATION])
    h_r = math.pi / n_r
    h_phi = 2.0 * math.pi / n_phi
    part = np.zeros((n_r, 2, 4, 3))
    for a in prange(n_r):
        f = np.empty((4, 3))
        theta_r = -0.5 * math.pi + (a + 0.5) * h_r
        weight = math.cos(theta_r) ** 2  # cos θr (the measure) x cos θr (dω)
        for b in range(n_phi):
            phi = -math.pi + (b + 0.5) * h_phi
            side = 0 if abs(phi) > 0.5 * math.pi else 1
            for k in range(n_shift):
                artist.eval_components(theta_i, theta_r, phi, p, -v + (k + 0.5) * 2.0 * v / n_shift, f)
                for x in range(4):
                    for c in range(3):
                        part[a, side, x, c] += f[x, c] * weight
    total = part.sum(axis=0) * h_r * h_phi / n_shift
    return total[0], total[1]


def zinke_backscatter(af, ab, alpha_f, alpha_b, beta2_f, beta2_b, db):
    """docs/model.md's A_b, Δb, σ̄b, re-typed (af clamped to 0.99)."""
    af = min(af, 0.99)
    one = 1 - af**2
    a_b = ab * af**2 / one + ab**3 * af**2 / one**3
    delta = alpha_b * (1 - 2 * ab**2 / one**2) + alpha_f * (2 * one**2 + 4 * af**2 * ab**2) / one**3
    bf, bb = math.sqrt(beta2_f), math.sqrt(beta2_b)
    sigma = (
        (1 + db * af**2)
        * (ab * math.sqrt(2 * bf**2 + bb**2) + ab**3 * math.sqrt(2 * bf**2 + 3 * bb**2))
        / (ab + ab**3 * (2 * bf + 3 * bb))
    )
    return a_b, float(np.clip(delta, -math.pi / 2, math.pi / 2)), sigma


def integrate_over_view(scene, theta_i, log_tf, sigma2, dfr, n_r=1200, n_phi=48):
    """∫ components(ωi, ωr) cos θr dωr over the sphere, (6, 3), midpoint in θr and φ."""
    theta_r = -math.pi / 2 + (np.arange(n_r) + 0.5) * math.pi / n_r
    phi = -math.pi + (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    tr, ph = np.meshgrid(theta_r, phi, indexing="ij")
    wr = np.stack([np.sin(tr), np.cos(tr) * np.cos(ph), np.cos(tr) * np.sin(ph)], axis=-1).reshape(-1, 3)
    wi = np.tile(direction(theta_i, 0.0), (len(wr), 1))
    out = scene.shade(wi, wr, log_tf, sigma2, dfr).astype(np.float64)
    weight = (np.cos(tr) ** 2).reshape(-1) * (math.pi / n_r) * (2 * math.pi / n_phi)
    return np.einsum("k,kxc->xc", weight, out)


# --- tables ---------------------------------------------------------------------------


def test_artist_lobes_are_separable_as_the_tables_assume():
    """The tables integrate wX · M′X(θh) · N′X(φ) / cos²θd; this must be artist's f′X."""
    rng = np.random.default_rng(1)
    p = artist_row()
    out = np.empty((4, 3))
    for _ in range(200):
        ti, tr = rng.uniform(-math.pi / 2, math.pi / 2, 2)
        phi, shift = rng.uniform(-math.pi, math.pi), rng.uniform(-0.5, 0.5)
        artist.eval_components(ti, tr, phi, p, shift, out)
        inv_c2 = 1 / max(math.cos(0.5 * (tr - ti)) ** 2, 1e-4)
        for x in range(4):
            shape = artist.m_prime(p, x, 0.5 * (ti + tr)) * artist.n_prime(p, x, phi, shift) * inv_c2
            expected = [artist.lobe_weight(p, x, c) * shape for c in range(3)]
            np.testing.assert_allclose(out[x], expected, rtol=1e-12, atol=1e-300)


@pytest.mark.parametrize("name, row", [("artist", artist_row()), ("forward", forward_row())])
def test_tables_match_brute_force(name, row):
    tables = dual.build_tables(row[None], [0.7])
    for theta_deg in (-90, -60, 0, 36, 80):
        j = int(np.argmin(np.abs(tables.theta - D(theta_deg))))
        assert abs(tables.theta[j] - D(theta_deg)) < 1e-12  # a table node
        front, back = brute_lobe_energies(row, tables.theta[j], 480, 480, 24)
        rho = (front + back).sum(axis=0)
        rho_max = rho.max()
        np.testing.assert_allclose(tables.rho_max[0, j], rho_max, rtol=1e-3)
        np.testing.assert_allclose(tables.lobe_af[0, j], front / rho_max, atol=5e-4)
        np.testing.assert_allclose(tables.lobe_ab[0, j], back / rho_max, atol=5e-4)
        af, ab = front.sum(axis=0) / rho_max, back.sum(axis=0) / rho_max
        brightest = int(np.argmax(rho))
        assert af[brightest] + ab[brightest] == pytest.approx(1.0, abs=1e-12)
        assert tables.af[0, j, brightest] + tables.ab[0, j, brightest] == pytest.approx(1.0, abs=1e-9)
        np.testing.assert_allclose(tables.af[0, j], af, atol=5e-4)
        np.testing.assert_allclose(tables.ab[0, j], ab, atol=5e-4)
        alphas = np.array([artist.lobe_offset_width(row, x)[0] for x in range(4)])
        betas2 = np.array([artist.lobe_offset_width(row, x)[1] ** 2 for x in range(4)])
        for c in range(3):
            alpha_f = np.dot(front[:, c], alphas) / front[:, c].sum()
            alpha_b = np.dot(back[:, c], alphas) / back[:, c].sum()
            beta2_f = np.dot(front[:, c], betas2) / front[:, c].sum()
            beta2_b = np.dot(back[:, c], betas2) / back[:, c].sum()
            assert tables.alpha_f[0, j, c] == pytest.approx(alpha_f, abs=2e-4)
            assert tables.alpha_b[0, j, c] == pytest.approx(alpha_b, abs=2e-4)
            assert tables.beta2_f[0, j, c] == pytest.approx(beta2_f, rel=2e-3)
            assert tables.beta2_b[0, j, c] == pytest.approx(beta2_b, rel=2e-3)
            a_b, delta, sigma = zinke_backscatter(af[c], ab[c], alpha_f, alpha_b, beta2_f, beta2_b, 0.7)
            assert tables.A_b[0, j, c] == pytest.approx(a_b, rel=2e-3)
            assert tables.delta_b[0, j, c] == pytest.approx(delta, abs=2e-3)
            assert tables.sigma_b[0, j, c] == pytest.approx(sigma, rel=2e-3)
        # NG_X: the average of N′X over the front half (midpoint, shift-averaged).
        phis = math.pi / 2 + (np.arange(2000) + 0.5) * (math.pi / 2) / 2000
        v = row[L.G_VARIATION]
        shifts = -v + (np.arange(24) + 0.5) * 2 * v / 24
        for x in range(4):
            ng = np.mean([[artist.n_prime(row, x, f, s) for f in phis[::10]] for s in shifts])
            assert tables.ng[0, j, x] == pytest.approx(ng, rel=2e-2, abs=1e-5)


def test_back_lobe_carries_exactly_a_b():
    """∫ fback cos θr dωr = A_b for any width and centre (dense midpoint in θr; φ is 2π)."""
    table = dual_tables.lobe_norm_table()
    n = 20000
    for theta_i, center, sigma in [
        (0.3, 0.05, D(20)),
        (-1.2, -0.3, D(3)),
        (0.9, 0.6, D(0.5)),
        (-0.2, 0.0, 1.5),
        (1.4, 0.2, D(10)),
    ]:
        theta_r = -math.pi / 2 + (np.arange(n) + 0.5) * math.pi / n
        total = 0.0
        for tr in theta_r:
            inv_c2 = 1 / max(math.cos(0.5 * (tr - theta_i)) ** 2, 1e-4)
            total += (
                dual_tables.normalized_lobe(table, 0.37, sigma, center, theta_i, 0.5 * (theta_i + tr), inv_c2)
                * math.cos(tr) ** 2
            )
        assert total * (math.pi / n) * 2 * math.pi == pytest.approx(0.37, rel=4e-3)


def test_shadow_tables():
    scene = Scene(np.stack([artist_row(), forward_row()]))
    af, beta2 = dual.shadow_tables(scene.tables)
    assert af.shape == beta2.shape == (2, dual_tables.N_THETA, 3)
    assert np.all(af <= dual_tables.AF_MAX) and np.all(af > 0) and np.all(beta2 > 0)
    out = np.empty(3)
    forward, typical = scene.curve_set[1], scene.curve_set[0]
    for theta in (-1.5, -0.33, 0.0, 0.71, 1.57):
        dual_tables.interp_rgb(af, forward, theta, out)
        np.testing.assert_allclose(
            out, [np.interp(theta, scene.tables.theta, af[forward, :, c]) for c in range(3)], rtol=1e-12
        )
    assert np.all(af[forward, :, 0] > af[typical, :, 0])  # the forward set sends more light on


# --- sets and cache -------------------------------------------------------------------


def test_assign_sets_one_per_distinct_set():
    a, b = artist_row(), forward_row()
    ms = np.tile(ms_row(), (6, 1))
    ms[3, L.MS_ENABLE] = 0.0
    ms[4, L.MS_BACKWARD_DENSITY] = 0.5  # same row, other d_b: its own set (σ̄b needs d_b)
    ms[5, L.VD_SCALE] = 3.0  # adjustments are per curve, not per set
    rows, db, curve_set = dual.assign_sets(np.stack([a, b, a, b, a, a]), ms)
    assert len(rows) == 3
    assert curve_set[3] == -1
    assert curve_set[0] == curve_set[2] == curve_set[5] != curve_set[1]
    assert curve_set[4] not in (curve_set[0], curve_set[1])
    np.testing.assert_array_equal(rows[curve_set[1]], b)
    assert db[curve_set[4]] == 0.5


def test_assign_sets_merges_primvar_variation_to_max_sets():
    rng = np.random.default_rng(2)
    n = 600
    rows = np.tile(artist_row(), (n, 1))
    rows[:, L.TT_COLOR : L.TT_COLOR + 3] *= rng.uniform(0.6, 1.4, (n, 1))  # per-strand primvar
    rows[:, L.R_ROUGHNESS] = D(7) + rng.uniform(-D(2), D(2), n)
    ms = np.tile(ms_row(), (n, 1))
    set_rows, set_db, curve_set = dual.assign_sets(rows, ms, max_sets=16)
    assert 1 < len(set_rows) <= 16 and curve_set.min() >= 0
    # each curve's set is close to it: within the spread of a 16-way split of the range
    err_color = np.abs(set_rows[curve_set, L.TT_COLOR] / rows[:, L.TT_COLOR] - 1)
    err_rough = np.abs(set_rows[curve_set, L.R_ROUGHNESS] - rows[:, L.R_ROUGHNESS])
    assert err_color.max() < 0.25 and np.median(err_color) < 0.08
    assert err_rough.max() < D(2.5) and np.median(err_rough) < D(0.8)


def test_assign_sets_nothing_enabled():
    ms = np.tile(ms_row(), (2, 1))
    ms[:, L.MS_ENABLE] = 0
    rows, db, curve_set = dual.assign_sets(np.stack([artist_row()] * 2), ms)
    assert rows.shape == (0, L.SINGLE_SIZE) and list(curve_set) == [-1, -1]
    tables = dual.build_tables(rows, db)
    wi, wr, log_tf, sigma2, dfr = random_points(8)
    out = dual.shade(
        wi,
        wr,
        wr,
        np.zeros(8, np.int32),
        np.stack([artist_row()] * 2),
        np.stack([artist_row()] * 2),
        ms,
        curve_set,
        tables,
        log_tf,
        sigma2,
        dfr,
        1,
    )
    assert np.all(out[:, 4:] == 0) and np.all(out[:, :4] >= 0)


def test_cache_rebuilds_only_changed_sets():
    cache = dual_tables.TableCache()
    rows = np.stack([artist_row(), forward_row()])
    first = dual.build_tables(rows, [0.7, 0.7], cache=cache)
    assert cache.builds == 2
    again = dual.build_tables(rows, [0.7, 0.7], cache=cache)
    assert cache.builds == 2
    np.testing.assert_array_equal(first.A_b, again.A_b)
    edited = rows.copy()
    edited[1, L.TT_SPREAD] = D(25)
    third = dual.build_tables(edited, [0.7, 0.7], cache=cache)
    assert cache.builds == 3
    np.testing.assert_array_equal(third.A_b[0], first.A_b[0])
    assert not np.array_equal(third.A_b[1], first.A_b[1])


# --- shading --------------------------------------------------------------------------


@pytest.mark.parametrize("k", [4.0, 0.05])
def test_multiple_scattering_invariant_to_overall_scale(k):
    base, single = artist_row(), forward_row()
    wi, wr, log_tf, sigma2, dfr = random_points(4000, seed=4)
    ref = Scene(single, base).shade(wi, wr, log_tf, sigma2, dfr)
    out = Scene(single, scale_all_lobes(base, k)).shade(wi, wr, log_tf, sigma2, dfr)
    np.testing.assert_allclose(out[:, 4:], ref[:, 4:], rtol=2e-6, atol=1e-30)
    np.testing.assert_array_equal(out[:, :4], ref[:, :4])
    assert ref[:, 4:].max() > 0.01


def test_unlinked_multiple_scattering_ignores_single_set():
    wi, wr, log_tf, sigma2, dfr = random_points(500, seed=5)
    single, ms_single = artist_row(), forward_row()
    ref = Scene(single, ms_single).shade(wi, wr, log_tf, sigma2, dfr)
    ref_linked = Scene(single).shade(wi, wr, log_tf, sigma2, dfr)
    for column in range(L.SINGLE_SIZE):
        edited = single.copy()
        edited[column] = edited[column] * 1.5 + 0.05
        out = Scene(edited, ms_single).shade(wi, wr, log_tf, sigma2, dfr)
        assert np.array_equal(out[:, 4:], ref[:, 4:]), column
        assert not np.array_equal(out[:, :4], ref[:, :4]), column
        linked = Scene(edited).shade(wi, wr, log_tf, sigma2, dfr)
        assert np.abs(linked[:, 4:] - ref_linked[:, 4:]).max() > 1e-6 * ref_linked[:, 4:].max(), column


def supernatural_rows():
    """Sadeghi et al. 2010, fig. 6 spirit: settings no physical fiber has."""
    base = artist_row()
    p = base.copy()
    p[[L.R_SCALE, L.TT_SCALE, L.TRT_SCALE]] = 60.0
    p[L.TT_COLOR : L.TT_COLOR + 3] = (4.0, 2.5, 9.0)
    yield "huge scales, colors > 1", p
    p = base.copy()
    p[L.R_COLOR : L.R_COLOR + 3] = 1e-5
    p[L.TRT_COLOR : L.TRT_COLOR + 3] = 1e-5
    p[L.G_COLOR : L.G_COLOR + 3] = 1e-5
    yield "all but transmission near black", p
    p = base.copy()
    for c in (L.R_COLOR, L.TT_COLOR, L.TRT_COLOR, L.G_COLOR):
        p[c : c + 3] = (1e-7, 3e-7, 2e-7)
    yield "everything near black", p
    p = base.copy()
    p[[L.R_ROUGHNESS, L.TT_ROUGHNESS, L.TRT_ROUGHNESS, L.TT_SPREAD, L.G_SPREAD]] = 0.0
    yield "roughness 0", p
    p = base.copy()
    p[[L.R_OFFSET, L.TT_OFFSET, L.TRT_OFFSET]] = (D(-90), D(90), D(-90))
    p[[L.R_ROUGHNESS, L.TT_ROUGHNESS, L.TRT_ROUGHNESS]] = 0.0
    yield "offsets +-90 deg, roughness 0", p
    p = base.copy()
    p[L.G_SCALE], p[L.G_SPREAD], p[L.G_ANGLE], p[L.G_VARIATION] = 200.0, 0.0, D(89), D(90)
    yield "glints x200, spread 0", p


@pytest.mark.parametrize("name, row", list(supernatural_rows()))
def test_supernatural_settings_stay_finite_and_bounded(name, row):
    scene = Scene(artist_row(), row)
    t = scene.tables
    for field in (
        "rho_max",
        "af",
        "ab",
        "alpha_f",
        "beta2_f",
        "alpha_b",
        "beta2_b",
        "A_b",
        "delta_b",
        "sigma_b",
        "ng",
        "fs_energy",
    ):
        assert np.all(np.isfinite(getattr(t, field))), field
    for field in ("af", "ab", "beta2_f", "beta2_b", "A_b", "sigma_b", "fs_energy"):
        assert np.all(getattr(t, field) >= 0), field
    np.testing.assert_allclose(t.fs_energy, 2 * t.lobe_af, rtol=1e-12)  # 2π·NG_X = 2·front_X
    assert np.all(t.af <= dual_tables.AF_MAX)
    assert np.all(t.af + t.ab <= 1 + 1e-9) and np.all(t.A_b < 1)
    # the brightest channel keeps all the energy (where af was not clamped)
    lossless = (t.lobe_af[0] + t.lobe_ab[0]).sum(axis=1).max(axis=1)
    np.testing.assert_allclose(lossless, 1.0, rtol=1e-9)

    wi, wr, log_tf, sigma2, dfr = random_points(3000, seed=6)
    out = scene.shade(wi, wr, log_tf, sigma2, dfr)
    assert np.all(np.isfinite(out)) and np.all(out >= 0)
    # neither explodes nor vanishes: energy of the multiple scattering, brightest channel,
    # behind hair (Tf = 0.5); lit directly, the backscatter carries exactly db·Ab (which is
    # legitimately ~0 when the normalized fiber sends everything forward)
    for theta_i in (-1.2, 0.0, 0.7):
        scattered = (
            integrate_over_view(scene, theta_i, np.log([0.5] * 3), [0.02] * 3, 0.0)[4:].sum(axis=0).max()
        )
        assert 0.05 < scattered < 5.0, (theta_i, scattered)
        direct = integrate_over_view(scene, theta_i, 0.0, 0.0, 1.0)[4]
        a_b = [np.interp(theta_i, t.theta, t.A_b[0, :, c]) for c in range(3)]
        np.testing.assert_allclose(direct, t.db[0] * np.array(a_b), rtol=1e-2, atol=1e-9)


def test_volume_diffuse_scale_zero_removes_only_it():
    wi, wr, log_tf, sigma2, dfr = random_points(2000, seed=7)
    ms = ms_row()
    ref = Scene(artist_row(), ms=ms).shade(wi, wr, log_tf, sigma2, dfr)
    ms[L.VD_SCALE] = 0.0
    out = Scene(artist_row(), ms=ms).shade(wi, wr, log_tf, sigma2, dfr)
    assert np.all(out[:, 4] == 0) and ref[:, 4].max() > 0
    np.testing.assert_array_equal(np.delete(out, 4, axis=1), np.delete(ref, 4, axis=1))


def test_volume_diffuse_offset_moves_the_backscatter_peak_only():
    theta_i, shift = D(15), D(12)
    theta_r = np.linspace(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3, 4001)
    wr = np.stack([direction(t, D(20)) for t in theta_r])
    wi = np.tile(direction(theta_i, 0.0), (len(wr), 1))
    cos2_d = np.cos(0.5 * (theta_r - theta_i)) ** 2
    ms = ms_row()
    results = []
    for offset in (0.0, shift):
        ms[L.VD_OFFSET] = offset
        scene = Scene(artist_row(), ms=ms)
        results.append(
            (scene.shade(wi, wr, 0.0, 0.0, 1.0), scene.shade(wi, wr, np.log([0.3] * 3), [0.05] * 3, 0.0))
        )
    theta_h = 0.5 * (theta_i + theta_r)
    for before, after in zip(results[0], results[1]):
        np.testing.assert_array_equal(np.delete(after, 4, axis=1), np.delete(before, 4, axis=1))
        for c in range(3):
            peak_before = theta_h[np.argmax(before[:, 4, c] * cos2_d)]  # undo 1/cos²θd: a Gaussian in θh
            peak_after = theta_h[np.argmax(after[:, 4, c] * cos2_d)]
            assert peak_after - peak_before == pytest.approx(shift, abs=D(0.1))
    # and its energy is unchanged (the lobe is renormalized wherever it points)
    energies = []
    for offset in (0.0, shift):
        ms[L.VD_OFFSET] = offset
        energies.append(integrate_over_view(Scene(artist_row(), ms=ms), theta_i, 0.0, 0.0, 1.0)[4])
    np.testing.assert_allclose(energies[1], energies[0], rtol=5e-3)


def reference_beauty(scene, wi, wr, log_tf, sigma2, dfr, seed):
    """docs/model.md's Fdirect + Fscatter for one point (with fs_scatter's lobes kept at their
    energy, see dual.py), from the tables by np.interp and an independent normalization of
    the Gaussian lobes (midpoint in θr)."""
    t = scene.tables
    p, q = scene.single[0], scene.ms[0]
    s = scene.curve_set[0]
    ti, tr, phi = fiber_angles(wi, wr, X_AXIS)
    th = 0.5 * (ti + tr)
    f = np.empty(3)
    artist.eval_total(ti, tr, phi, p, artist.glint_shift(0, seed, p[L.G_VARIATION]), f)
    at = lambda table, c: np.interp(ti, t.theta, table[s, :, c])
    grid = -math.pi / 2 + (np.arange(20000) + 0.5) * math.pi / 20000

    def fback(a_b, sigma, center):
        """A lobe constant in φ, Gaussian in θh, normalized by a midpoint rule to energy a_b."""
        lo, hi = 0.5 * (ti - math.pi / 2), 0.5 * (ti + math.pi / 2)
        center = min(max(center, lo), hi)
        sigma = min(max(sigma, L.ROUGHNESS_FLOOR), math.pi)
        lobe = lambda h, c2: np.exp(-0.5 * ((h - center) / sigma) ** 2) / np.maximum(c2, 1e-4)
        z = np.sum(lobe(0.5 * (ti + grid), np.cos(0.5 * (grid - ti)) ** 2) * np.cos(grid) ** 2)
        z *= math.pi / 20000 * 2 * math.pi
        return a_b * lobe(th, math.cos(0.5 * (tr - ti)) ** 2) / z

    beauty = np.empty(3)
    db, df = t.db[s], q[L.MS_FORWARD_DENSITY]
    for c in range(3):
        tf = math.exp(log_tf[c])
        fs = 0.0
        for x in range(4):
            width = math.sqrt(t.lobe_beta[s, x] ** 2 + sigma2[c])
            fs += fback(np.interp(ti, t.theta, t.fs_energy[s, :, x, c]), width, t.lobe_alpha[s, x])
        fs *= q[L.VT_COLOR + c] * q[L.VT_SCALE]
        a_b, center = at(t.A_b, c), at(t.delta_b, c) + q[L.VD_OFFSET]
        width = max(at(t.sigma_b, c) * q[L.VD_ROUGHNESS], L.ROUGHNESS_FLOOR)
        back = q[L.VD_COLOR + c] * q[L.VD_SCALE]
        f_direct = f[c] + db * back * fback(a_b, width, center)
        f_scatter = fs + math.pi * db * back * fback(a_b, math.sqrt(width**2 + sigma2[c]), center)
        beauty[c] = dfr * f_direct + max(tf - dfr, 0) * df * f_scatter
    return beauty


def test_components_sum_to_beauty():
    ms = ms_row()
    ms[L.VD_COLOR : L.VD_COLOR + 3] = (0.9, 1.2, 0.5)
    ms[L.VD_OFFSET], ms[L.VD_ROUGHNESS], ms[L.VT_SCALE] = D(4), 1.6, 0.8
    scene = Scene(artist_row(), forward_row(), ms)
    wi, wr, log_tf, sigma2, dfr = random_points(60, seed=8)
    out = scene.shade(wi, wr, log_tf, sigma2, dfr, seed=11).astype(np.float64)
    for k in range(len(wi)):
        expected = reference_beauty(scene, wi[k], wr[k], log_tf[k], sigma2[k], dfr[k], 11)
        np.testing.assert_allclose(out[k].sum(axis=0), expected, rtol=1e-2, atol=1e-7)
    # the direct part is f′s exactly: Σ_X f′X = eval_total
    f = np.empty(3)
    for k in range(len(wi)):
        ti, tr, phi = fiber_angles(wi[k], wr[k], X_AXIS)
        artist.eval_total(
            ti, tr, phi, scene.single[0], artist.glint_shift(0, 11, scene.single[0, L.G_VARIATION]), f
        )
        np.testing.assert_allclose(out[k, :4].sum(axis=0), dfr[k] * f, rtol=2e-6, atol=1e-30)


def test_disabled_curves_get_only_direct_components():
    ms = np.stack([ms_row(), ms_row()])
    ms[1, L.MS_ENABLE] = 0
    scene = Scene(np.stack([artist_row(), artist_row()]), ms=ms)
    wi, wr, log_tf, sigma2, dfr = random_points(300, seed=9)
    on = scene.shade(wi, wr, log_tf, sigma2, dfr, curve=0)
    off = scene.shade(wi, wr, log_tf, sigma2, dfr, curve=1)
    assert np.all(off[:, 4:] == 0) and on[:, 4:].max() > 0
    assert scene.curve_set[1] == -1 and len(scene.rows) == 1


# --- slab of parallel hair: dual scattering against Monte Carlo ----------------------


@njit(cache=True, fastmath=False)
def _lerp_uniform(values, x):
    n = values.shape[0]
    t = (x + 0.5 * math.pi) / math.pi * (n - 1)
    if t <= 0.0:
        return values[0]
    if t >= n - 1:
        return values[n - 1]
    i = int(t)
    return values[i] + (t - i) * (values[i + 1] - values[i])


@njit(cache=True, fastmath=False)
def propose_direction(theta_in, lobe_prob, alphas, betas, phi_pdf, phi_cdf):
    """One draw of the slab walk's proposal: a lobe by ``lobe_prob`` (Gaussian θh about its
    offset, tabulated |φ|), else uniform; returns (ok, θout, φ, pdf); ok False when θout
    falls outside [−π/2, π/2] (the proposal's lost mass)."""
    n_bins = phi_pdf.shape[1]
    pick = np.random.random()
    lobe = 4
    acc = 0.0
    for x in range(4):
        acc += lobe_prob[x]
        if pick < acc:
            lobe = x
            break
    if lobe < 4:
        theta_out = 2.0 * (alphas[lobe] + betas[lobe] * np.random.standard_normal()) - theta_in
        b = min(max(np.searchsorted(phi_cdf[lobe], np.random.random()) - 1, 0), n_bins - 1)
        abs_phi = (b + np.random.random()) * math.pi / n_bins
    else:
        theta_out = (np.random.random() - 0.5) * math.pi
        abs_phi = np.random.random() * math.pi
    if abs(theta_out) >= 0.5 * math.pi:
        return False, theta_out, 0.0, 0.0
    phi = abs_phi if np.random.random() < 0.5 else -abs_phi
    pdf = (1.0 - lobe_prob[:4].sum()) / (2.0 * math.pi * math.pi)
    b = min(int(abs_phi / math.pi * n_bins), n_bins - 1)
    for x in range(4):
        t = (0.5 * (theta_in + theta_out) - alphas[x]) / betas[x]
        theta_pdf = 0.5 * math.exp(-0.5 * t * t) / (betas[x] * math.sqrt(2.0 * math.pi))  # dθr = 2 dθh
        pdf += lobe_prob[x] * theta_pdf * phi_pdf[x, b]
    return True, theta_out, phi, pdf


@njit(cache=True, fastmath=False)
def slab_monte_carlo(p, rho_max, n_photons, depth, wi, lobe_prob, phi_pdf, phi_cdf, seed):
    """Energy leaving a slab z ∈ [−depth, 0] of fibers along +x (unit optical depth per unit
    length across the fibers, σt(ω) = cos θ), lit from direction ``wi`` (wi_z > 0):
    out[side (0 top, 1 bottom), order (0 single, 1 multiple), rgb] per unit incident flux.

    Scattering kernel: f′s / max_rgb ρ(θin) with outgoing density ∝ f′s cos θr dωr, a fresh
    glint shift at every event; directions are sampled from a mixture (per lobe: Gaussian
    θh, tabulated |φ|; plus uniform) and weighted by f cos²θ / pdf."""
    np.random.seed(seed)
    out = np.zeros((2, 2, 3))
    f = np.empty(3)
    v = abs(p[L.G_VARIATION])
    alphas = np.empty(4)
    betas = np.empty(4)
    for x in range(4):
        alphas[x], betas[x] = artist.lobe_offset_width(p, x)
    d = np.empty(3)
    for _ in range(n_photons):
        d[0], d[1], d[2] = -wi[0], -wi[1], -wi[2]
        z = 0.0
        weight = np.ones(3)
        events = 0
        while events < 100000:
            z += d[2] * -math.log(1.0 - np.random.random()) / max(math.sqrt(d[1] ** 2 + d[2] ** 2), 1e-12)
            if z > 0.0 or z < -depth:
                if events > 0:
                    for c in range(3):
                        out[0 if z > 0.0 else 1, min(events - 1, 1), c] += weight[c]
                break
            events += 1
            theta_in = math.atan2(-d[0], math.sqrt(d[1] ** 2 + d[2] ** 2))
            ok, theta_out, phi, pdf = propose_direction(theta_in, lobe_prob, alphas, betas, phi_pdf, phi_cdf)
            if not ok:
                break  # outside the sphere: the proposal's lost mass, no contribution
            artist.eval_total(theta_in, theta_out, phi, p, v * (2.0 * np.random.random() - 1.0), f)
            co = math.cos(theta_out)
            norm = 1.0 / _lerp_uniform(rho_max, theta_in)
            for c in range(3):
                weight[c] *= f[c] * co * co / pdf * norm
            azimuth = (
                math.atan2(-d[2], -d[1]) + phi
            )  # about +x, from +y toward +z, of the direction to the source
            d[0], d[1], d[2] = math.sin(theta_out), co * math.cos(azimuth), co * math.sin(azimuth)
            w_max = max(weight[0], max(weight[1], weight[2]))
            if w_max < 0.05:  # Russian roulette
                if np.random.random() < 0.5:
                    break
                for c in range(3):
                    weight[c] *= 2.0
    return out / n_photons


def phi_proposal(p, n_bins=512, n_shift=24):
    """Per lobe, the shift-averaged N′X on |φ| bins (+1 % floor): pdf over φ ∈ [−π, π], cdf over |φ|."""
    v = abs(p[L.G_VARIATION])
    centers = (np.arange(n_bins) + 0.5) * math.pi / n_bins
    shifts = -v + (np.arange(n_shift) + 0.5) * 2 * v / n_shift
    pdf, cdf = np.zeros((4, n_bins)), np.zeros((4, n_bins + 1))
    for x in range(4):
        vals = np.array(
            [
                np.mean([artist.n_prime(p, x, c, s) for s in (shifts if x == artist.G else [0.0])])
                for c in centers
            ]
        )
        vals += 0.01 * vals.max()
        pdf[x] = vals / (2 * vals.sum() * math.pi / n_bins)
        cdf[x, 1:] = np.cumsum(vals) / vals.sum()
    return pdf, cdf


def monte_carlo_energy(scene, wi, depth, n_photons, seed):
    p = scene.ms_single[0]
    energy = (scene.tables.lobe_af[0] + scene.tables.lobe_ab[0]).max(axis=(0, 2))
    lobe_prob = 0.9 * energy / energy.sum()
    pdf, cdf = phi_proposal(p)
    return slab_monte_carlo(p, scene.tables.rho_max[0], n_photons, depth, wi, lobe_prob, pdf, cdf, seed)


def dual_scattering_energy(scene, wi, depth, n_theta=32, n_az=48, n_depth=16, backscatter=None):
    """Energy leaving the slab according to dual scattering, as a renderer would see it:
    out[side, (direct/max ρ, multiple), rgb].

    For each view direction ωr: the first hair a camera ray hits lies at depth z with
    density (cos θr/|ωr_z|)·exp(−z cos θr/|ωr_z|); its shadow path toward the light
    crosses n ~ Poisson(z_light cos θi / wi_z) hairs, all at inclination θi, giving
    log Tf = n log af(θi), σ̄f² = n β̄f²(θi) (the trace layer's sums); the pixel is
    cos θi · Σ components. Flux out = ∫ radiance |ωr_z| dωr.

    ``backscatter`` (experiments with other A_b models, bench_dual.py --section backscatter):
    a function (af_i, ab_i, a_b_table_i, lam_behind) → A_b (…, 3), where lam_behind (dirs,
    depth) is the mean number of hairs behind the point along the light direction; the
    volumeDiffuse component (∝ A_b) is rescaled from the table's A_b to it."""
    theta_i = math.asin(wi[0])
    af, beta2 = dual.shadow_tables(scene.tables)
    af_i, beta2_i = np.empty(3), np.empty(3)
    dual_tables.interp_rgb(af, 0, theta_i, af_i)
    dual_tables.interp_rgb(beta2, 0, theta_i, beta2_i)
    xt, wt = np.polynomial.legendre.leggauss(n_theta)
    theta_r, w_theta = 0.5 * math.pi * xt, 0.5 * math.pi * wt
    az = (np.arange(n_az) + 0.5) * 2 * math.pi / n_az
    tr, a = np.meshgrid(theta_r, az, indexing="ij")
    wr = np.stack([np.sin(tr), np.cos(tr) * np.cos(a), np.cos(tr) * np.sin(a)], axis=-1).reshape(-1, 3)
    solid = (np.cos(tr) * w_theta[:, None] * (2 * math.pi / n_az)).reshape(-1)
    mu_r = np.abs(wr[:, 2])
    k = np.cos(np.arcsin(wr[:, 0])) / mu_r
    xd, wd = np.polynomial.legendre.leggauss(n_depth)
    y_max = -np.expm1(-k * depth)
    y = 0.5 * y_max[:, None] * (xd + 1)  # y = 1 − exp(−k z): hit depths by inverse CDF
    w_y = 0.5 * y_max[:, None] * wd
    z_hit = -np.log1p(-y) / k[:, None]
    z_light = np.where(wr[:, 2:3] > 0, z_hit, depth - z_hit)
    lam = z_light * math.cos(theta_i) / wi[2]
    n_max = int(lam.max() + 12 * math.sqrt(lam.max()) + 12)
    ab_scale = None
    if backscatter is not None:
        ab_i, a_b_i = np.empty(3), np.empty(3)
        dual_tables.interp_rgb(scene.tables.ab, 0, theta_i, ab_i)
        dual_tables.interp_rgb(scene.tables.A_b, 0, theta_i, a_b_i)
        lam_behind = (depth - z_light) * math.cos(theta_i) / wi[2]
        wanted = backscatter(af_i, ab_i, a_b_i, lam_behind)
        ab_scale = np.where(a_b_i > 0, wanted / np.where(a_b_i > 0, a_b_i, 1.0), 0.0)  # (dirs, depth, 3)
    n = np.arange(n_max)
    log_p = (
        -lam[..., None] + n * np.log(np.maximum(lam[..., None], 1e-300)) - np.cumsum(np.log(np.maximum(n, 1)))
    )
    prob = np.exp(log_p)  # (dirs, depth, n)
    radiance = np.zeros((len(wr), 6, 3))
    shadow = np.tile(n, len(wr))
    for q in range(n_depth):  # one batch per depth node keeps memory small
        strand = (np.arange(len(shadow)) + q) % SLAB_STRANDS
        out = scene.shade(
            np.tile(wi, (len(shadow), 1)),
            np.repeat(wr, n_max, axis=0),
            shadow[:, None] * np.log(af_i),
            shadow[:, None] * beta2_i,
            (shadow == 0).astype(np.float64),
            curve=strand,
        ).astype(np.float64)
        out = out.reshape(len(wr), n_max, 6, 3)
        if ab_scale is not None:
            out[:, :, 4, :] *= ab_scale[:, q][:, None, :]
        radiance += math.cos(theta_i) * np.einsum("d,dn,dnxc->dxc", w_y[:, q], prob[:, q], out)
    rho_i = np.interp(theta_i, scene.tables.theta, scene.tables.rho_max[0])
    result = np.zeros((2, 2, 3))
    for side, mask in ((0, wr[:, 2] > 0), (1, wr[:, 2] < 0)):
        flux = np.einsum("d,dxc->xc", (solid * mu_r)[mask], radiance[mask]) / wi[2]
        result[side, 0] = flux[:4].sum(axis=0) / rho_i
        result[side, 1] = flux[4:].sum(axis=0)
    return result


SLAB_STRANDS = 61


def slab_scene(row):
    """single = ms_single (so the direct part is the normalized function times max ρ(θi)),
    density factors 1 (a uniform slab is the half-space Zinke's terms assume), and
    SLAB_STRANDS identical strands so the direct glints average over their shifts as the
    Monte Carlo's do (one set: the tables are shared)."""
    rows = np.tile(row, (SLAB_STRANDS, 1))
    return Scene(rows, rows, np.tile(ms_row(df=1.0, db=1.0), (SLAB_STRANDS, 1)))


def test_slab_dual_scattering_against_monte_carlo():
    scene = slab_scene(forward_row())
    wi = direction(D(-40), D(80))
    mc = monte_carlo_energy(scene, wi, 2.0, 200_000, seed=1)
    ds = dual_scattering_energy(scene, wi, 2.0)
    # single scattering: the same physics on both sides, so it must agree to MC noise (~1.5 %)
    np.testing.assert_allclose(ds[:, 0], mc[:, 0], rtol=0.04)
    # multiple scattering: dual scattering is an approximation; measured DS/MC here is
    # 0.81-1.14 over channels and sides (docs/dual_scattering.md), tested with a margin
    ratio = ds[:, 1] / mc[:, 1]
    assert np.all(ratio > 0.72) and np.all(ratio < 1.25), ratio
    # the mean over channels and sides is 0.95; the literal unit-height broadening
    # gives 1.24 and dropping the π on fback_scatter 0.78 (bench_dual.py --section variants)
    assert 0.85 < ratio.mean() < 1.08, ratio


@pytest.mark.slow
@pytest.mark.parametrize(
    "depth, theta_deg, azimuth_deg", [(1.0, 20, 60), (2.0, -40, 80), (2.0, 10, 70), (4.0, 20, 60)]
)
def test_slab_dual_scattering_against_monte_carlo_converged(depth, theta_deg, azimuth_deg):
    scene = slab_scene(forward_row())
    wi = direction(D(theta_deg), D(azimuth_deg))
    mc = monte_carlo_energy(scene, wi, depth, 1_000_000, seed=2)
    ds = dual_scattering_energy(scene, wi, depth, n_theta=48, n_az=72, n_depth=24)
    np.testing.assert_allclose(ds[:, 0], mc[:, 0], rtol=0.01)
    ratio = ds[:, 1] / mc[:, 1]
    print("DS/MC multiple scattering, top and bottom:", ratio)
    assert np.all(ratio > 0.7) and np.all(ratio < 1.6), ratio
    assert 0.85 < ratio.mean() < 1.2, ratio  # measured 0.93-1.12
