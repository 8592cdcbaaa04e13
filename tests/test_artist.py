"""Artist single scattering f′s (usdhair.shading.artist) and the fiber frame (frame.py).

Expectations come from docs/model.md's formulas, re-derived here in plain numpy with an
explicit orthonormal fiber basis, not from the code under test.
"""

import math

import numpy as np
import pytest
from conftest import typical_artist_row

from usdhair.shading import artist
from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles

D = math.radians
FLOOR = L.ROUGHNESS_FLOOR


def default_row():
    return typical_artist_row(np.float32)


def reference_components(theta_i, theta_r, phi, p, shift):
    """docs/model.md's f′X, vectorized: returns (N, 4, 3)."""
    p = p.astype(np.float64)
    g = lambda beta, x: np.exp(-x * x / (2.0 * max(beta, FLOOR) ** 2))
    th = 0.5 * (theta_i + theta_r)
    inv_c2 = 1.0 / np.maximum(np.cos(0.5 * (theta_r - theta_i)) ** 2, 1e-4)
    a = np.abs(np.angle(np.exp(1j * phi)))  # |φ| wrapped
    m_r = g(p[L.R_ROUGHNESS], th - p[L.R_OFFSET])
    m_tt = g(p[L.TT_ROUGHNESS], th - p[L.TT_OFFSET])
    m_trt = g(p[L.TRT_ROUGHNESS], th - p[L.TRT_OFFSET])
    n_r = np.cos(a / 2)
    n_tt = g(p[L.TT_SPREAD], math.pi - a)
    n_g = g(p[L.G_SPREAD], p[L.G_ANGLE] + shift - a)
    shapes = [m_r * n_r, m_tt * n_tt, m_trt * n_r, m_trt * n_g]
    colors = [
        p[L.R_COLOR : L.R_COLOR + 3] * p[L.R_SCALE],
        p[L.TT_COLOR : L.TT_COLOR + 3] * p[L.TT_SCALE],
        p[L.TRT_COLOR : L.TRT_COLOR + 3] * p[L.TRT_SCALE],
        p[L.G_COLOR : L.G_COLOR + 3] * p[L.G_SCALE],
    ]
    return np.stack([s[:, None] * c[None, :] for s, c in zip(shapes, colors)], axis=1) * inv_c2[:, None, None]


def reference_angles(wi, wr, u):
    """θi, θr, φ from an explicit orthonormal basis (u, v, w) per point."""
    u = u / np.linalg.norm(u, axis=1, keepdims=True)
    helper = np.where(np.abs(u[:, :1]) < 0.9, [[1.0, 0.0, 0.0]], [[0.0, 1.0, 0.0]])
    v = np.cross(u, helper)
    v /= np.linalg.norm(v, axis=1, keepdims=True)
    w = np.cross(u, v)

    def angles(o):
        o = o / np.linalg.norm(o, axis=1, keepdims=True)
        theta = np.arcsin(np.clip(np.sum(o * u, axis=1), -1, 1))
        azimuth = np.arctan2(np.sum(o * w, axis=1), np.sum(o * v, axis=1))
        return theta, azimuth

    ti, ai = angles(wi)
    tr, ar = angles(wr)
    return ti, tr, np.angle(np.exp(1j * (ar - ai)))


def scalar(theta_i, theta_r, phi, p, shift=0.0):
    out = np.empty((4, 3))
    artist.eval_components(theta_i, theta_r, phi, p, shift, out)
    return out


def grid(p, shift=0.0):
    """f′X over a grid that includes θ = ±90°, φ = 0, ±π: (N, 4, 3)."""
    thetas = np.concatenate([np.linspace(-math.pi / 2, math.pi / 2, 13), [D(-5), D(7.5)]])
    phis = np.concatenate([np.linspace(-math.pi, math.pi, 13), [0.0, D(35), -D(80)]])
    return np.array([scalar(a, b, c, p, shift) for a in thetas for b in thetas for c in phis])


# --- fiber frame ------------------------------------------------------------------------


def test_frame_known_configurations():
    z = np.array([0.0, 0.0, 1.0])
    x = np.array([1.0, 0.0, 0.0])
    y = np.array([0.0, 1.0, 0.0])
    assert fiber_angles(x, y, z) == pytest.approx((0.0, 0.0, math.pi / 2), abs=1e-15)  # CCW about u
    assert fiber_angles(y, x, z) == pytest.approx((0.0, 0.0, -math.pi / 2), abs=1e-15)
    assert fiber_angles(x, x, z) == pytest.approx((0.0, 0.0, 0.0), abs=1e-15)  # back toward the light
    assert fiber_angles(x, -x, z) == pytest.approx((0.0, 0.0, math.pi), abs=1e-15)  # straight through
    ti, tr, phi = fiber_angles(np.array([1.0, 0.0, 1.0]), np.array([0.0, -2.0, -2.0 * math.sqrt(3)]), 3 * z)
    assert (ti, tr, phi) == pytest.approx((math.pi / 4, -math.pi / 3, -math.pi / 2), abs=1e-14)


def test_frame_matches_an_explicit_basis():
    rng = np.random.default_rng(7)
    wi, wr, u = (rng.normal(size=(400, 3)) * rng.uniform(0.1, 3.0, (400, 1)) for _ in range(3))
    ours = np.array([fiber_angles(a, b, c) for a, b, c in zip(wi, wr, u)])
    ti, tr, phi = reference_angles(wi, wr, u)
    np.testing.assert_allclose(ours[:, 0], ti, atol=1e-12)
    np.testing.assert_allclose(ours[:, 1], tr, atol=1e-12)
    np.testing.assert_allclose(np.angle(np.exp(1j * (ours[:, 2] - phi))), 0.0, atol=1e-12)
    assert np.all((ours[:, 2] > -math.pi) & (ours[:, 2] <= math.pi))


def test_frame_degenerate_cases_are_finite():
    u = np.array([0.3, -0.4, 0.866], np.float32)
    u_unit = u / np.linalg.norm(u)
    side = np.array([0.8, 0.6, 0.0], np.float32)
    # ω along ±u (also after float32 rounding): θ = ±90°, φ = 0.
    side_theta = math.asin(float(np.dot(side, u_unit)))
    for wi, wr, expected in (
        (u_unit, side, (math.pi / 2, side_theta)),
        (side, -u_unit, (side_theta, -math.pi / 2)),
        (u, u, (math.pi / 2, math.pi / 2)),
        (-2 * u, u, (-math.pi / 2, math.pi / 2)),
        (u_unit, -u_unit, (math.pi / 2, -math.pi / 2)),
    ):
        ti, tr, phi = fiber_angles(wi, wr, u)
        assert phi == 0.0
        assert (ti, tr) == pytest.approx(expected, abs=1e-6)
    # No tangent, no frame: all zero. No direction: that θ and φ are 0.
    assert fiber_angles(side, side, np.zeros(3, np.float32)) == (0.0, 0.0, 0.0)
    assert fiber_angles(side, side, np.array([np.nan, 0, 0], np.float32)) == (0.0, 0.0, 0.0)
    ti, tr, phi = fiber_angles(np.zeros(3, np.float32), side, u)
    assert ti == 0.0 and phi == 0.0 and math.isfinite(tr)


# --- the formulas ------------------------------------------------------------------------


def test_eval_components_matches_model_formulas():
    rng = np.random.default_rng(3)
    p = default_row()
    n = 500
    ti = rng.uniform(-math.pi / 2, math.pi / 2, n)
    tr = rng.uniform(-math.pi / 2, math.pi / 2, n)
    phi = rng.uniform(-4.0, 4.0, n)  # also outside (−π, π]: must be wrapped
    ours = np.array([scalar(a, b, c, p, D(12)) for a, b, c in zip(ti, tr, phi)])
    np.testing.assert_allclose(ours, reference_components(ti, tr, phi, p, D(12)), rtol=1e-12, atol=1e-300)
    total = np.empty(3)
    artist.eval_total(ti[0], tr[0], phi[0], p, D(12), total)
    np.testing.assert_allclose(total, ours[0].sum(axis=0), rtol=1e-14)


def test_eval_total_is_the_components_summed_bit_for_bit():
    """eval_total (set_terms + eval_total_terms: a row's share computed once, equal lobe
    terms shared) gives exactly 0 + f′R + f′TT + f′TRT + f′G of eval_components, for
    float32 and float64 rows, floored widths and angles outside (−π, π]."""
    rng = np.random.default_rng(11)
    total = np.empty(3)
    for dtype in (np.float32, np.float64):
        for k in range(300):
            p = default_row().astype(dtype)
            if k % 3:
                p = rng.uniform(-0.2, 1.5, L.SINGLE_SIZE).astype(dtype)
                p[L.R_ROUGHNESS] = 0.0 if k % 5 == 0 else p[L.R_ROUGHNESS]
            ti, tr = rng.uniform(-math.pi / 2, math.pi / 2, 2)
            phi, shift = rng.uniform(-4.0, 4.0), rng.uniform(-0.3, 0.3)
            lobes = scalar(ti, tr, phi, p, shift)
            artist.eval_total(ti, tr, phi, p, shift, total)
            for c in range(3):
                expected = 0.0
                for lobe in range(artist.N_COMPONENTS):
                    expected += lobes[lobe, c]
                assert total[c] == expected, (dtype, k, c)


def test_component_names():
    assert artist.COMPONENT_NAMES == ("specular", "transmission", "subspecular", "glints")
    assert [artist.R, artist.TT, artist.TRT, artist.G] == [0, 1, 2, 3]


@pytest.mark.parametrize(
    "lobe,offset",
    [(artist.R, L.R_OFFSET), (artist.TT, L.TT_OFFSET), (artist.TRT, L.TRT_OFFSET), (artist.G, L.TRT_OFFSET)],
)
def test_longitudinal_peak_sits_at_the_offset(lobe, offset):
    p = default_row()
    th = np.linspace(-0.5, 0.5, 20001)  # step 5e-5 rad
    m = np.array([artist.m_prime(p, lobe, t) for t in th])
    assert th[np.argmax(m)] == pytest.approx(float(p[offset]), abs=5e-5)
    assert m.max() == pytest.approx(1.0, abs=1e-6)  # grid point within 2.5e-5 of α
    assert artist.m_prime(p, lobe, float(p[offset])) == 1.0


def test_transmission_azimuth_peaks_straight_through():
    p = default_row()
    phis = np.linspace(-math.pi, math.pi, 3601)
    n = np.array([artist.n_prime(p, artist.TT, f, 0.0) for f in phis])
    assert np.all(np.abs(np.abs(phis[n == n.max()]) - math.pi) < 1e-12)
    assert artist.n_prime(p, artist.TT, math.pi, 0.0) == 1.0
    assert artist.n_prime(p, artist.TT, -math.pi, 0.0) == 1.0
    # One spread (20°) away from straight through: exp(−1/2).
    assert artist.n_prime(p, artist.TT, math.pi - float(p[L.TT_SPREAD]), 0.0) == pytest.approx(math.exp(-0.5))


@pytest.mark.parametrize("shift", [0.0, D(20), -D(30)])
def test_glints_peak_at_plus_minus_angle_plus_shift(shift):
    p = default_row()
    phis = np.linspace(-math.pi, math.pi, 36001)  # step 1e-2 degree
    n = np.array([artist.n_prime(p, artist.G, f, shift) for f in phis])
    target = float(p[L.G_ANGLE]) + shift
    half = len(phis) // 2
    assert phis[half + np.argmax(n[half:])] == pytest.approx(target, abs=2e-4)
    assert phis[np.argmax(n[:half])] == pytest.approx(-target, abs=2e-4)
    assert artist.n_prime(p, artist.G, target, shift) == pytest.approx(1.0, rel=1e-7)


def test_specular_and_subspecular_azimuth_is_cos_half_phi():
    p = default_row()
    for lobe in (artist.R, artist.TRT):
        assert artist.n_prime(p, lobe, 0.0, 0.0) == 1.0
        assert artist.n_prime(p, lobe, 2 * math.pi / 3, 0.0) == pytest.approx(0.5, rel=1e-14)
        assert 0.0 <= artist.n_prime(p, lobe, math.pi, 0.0) < 1e-15


# --- robustness --------------------------------------------------------------------------


def edge_rows():
    """Rows with every width at 0, at NaN, and with huge scales/colors."""
    rows = []
    zero = default_row()
    for col in (L.R_ROUGHNESS, L.TT_ROUGHNESS, L.TRT_ROUGHNESS, L.TT_SPREAD, L.G_SPREAD):
        zero[col] = 0.0
    rows.append(zero)
    tiny = default_row()
    for col in (L.R_ROUGHNESS, L.TT_ROUGHNESS, L.TRT_ROUGHNESS, L.TT_SPREAD, L.G_SPREAD):
        tiny[col] = 1e-12
    rows.append(tiny)
    huge = default_row()
    for col in (L.R_SCALE, L.TT_SCALE, L.TRT_SCALE, L.G_SCALE):
        huge[col] = 1e6
    huge[L.R_COLOR : L.G_COLOR + 3] = 50.0
    rows.append(huge)
    return rows


def test_every_lobe_finite_and_non_negative_at_the_edges():
    for p in edge_rows():
        f = grid(p, D(10))
        assert np.all(np.isfinite(f)) and np.all(f >= 0.0)
    # Rounding must not make the θd floor or a floored width produce a blow-up: the
    # largest possible value is C·I·(1/1e-4) per component.
    f = grid(edge_rows()[2])
    assert f.max() <= 50.0 * 1e6 * 1e4 * (1 + 1e-12)


def test_negative_colors_or_scales_act_as_zero():
    p = default_row()
    p[L.R_SCALE] = -1.0
    p[L.TT_COLOR] = -0.5
    f = scalar(0.1, -0.05, 2.9, p)
    assert np.all(f >= 0.0)
    assert np.all(f[artist.R] == 0.0) and f[artist.TT, 0] == 0.0 and f[artist.TT, 1] > 0.0


@pytest.mark.parametrize(
    "column,zeroed",
    [
        (L.R_SCALE, {artist.R}),
        (L.TT_SCALE, {artist.TT}),
        (L.TRT_SCALE, {artist.TRT}),  # glint scale is independent
        (L.G_SCALE, {artist.G}),
    ],
)
def test_scale_zero_removes_exactly_that_component(column, zeroed):
    base = default_row()
    off = base.copy()
    off[column] = 0.0
    f_base, f_off = grid(base, D(5)), grid(off, D(5))
    for lobe in range(4):
        if lobe in zeroed:
            assert np.all(f_off[:, lobe] == 0.0) and f_base[:, lobe].max() > 0.0
        else:
            assert np.array_equal(f_off[:, lobe], f_base[:, lobe])


def test_subspecular_color_does_not_tint_the_glints():
    base = default_row()
    off = base.copy()
    off[L.TRT_COLOR : L.TRT_COLOR + 3] = 0.0
    f_base, f_off = grid(base), grid(off)
    assert np.all(f_off[:, artist.TRT] == 0.0)
    assert np.array_equal(f_off[:, artist.G], f_base[:, artist.G])


# Each width, where its lobe peaks (θi = θr = α so θd = 0, and the lobe's peak φ), and
# which components it is allowed to change (the glints share the subspecular's M′).
WIDTHS = [
    (L.R_ROUGHNESS, artist.R, L.R_OFFSET, 0.0, {artist.R}),
    (L.TT_ROUGHNESS, artist.TT, L.TT_OFFSET, math.pi, {artist.TT}),
    (L.TT_SPREAD, artist.TT, L.TT_OFFSET, math.pi, {artist.TT}),
    (L.TRT_ROUGHNESS, artist.TRT, L.TRT_OFFSET, 0.0, {artist.TRT, artist.G}),
    (L.G_SPREAD, artist.G, L.TRT_OFFSET, None, {artist.G}),
]


@pytest.mark.parametrize("column,lobe,offset,peak_phi,touched", WIDTHS)
@pytest.mark.parametrize("new_width", [0.0, D(2), D(40)])
def test_roughness_changes_width_not_brightness(column, lobe, offset, peak_phi, touched, new_width):
    base = default_row()
    wide = base.copy()
    wide[column] = new_width
    alpha = float(base[offset])
    phi = float(base[L.G_ANGLE]) if peak_phi is None else peak_phi
    np.testing.assert_array_equal(
        scalar(alpha, alpha, phi, wide)[lobe], scalar(alpha, alpha, phi, base)[lobe]
    )
    # The peak is exactly C·I; away from it the width does matter.
    weight = np.array([artist.lobe_weight(base, lobe, c) for c in range(3)])
    peak_scale = 1.0
    np.testing.assert_allclose(scalar(alpha, alpha, phi, wide)[lobe], weight * peak_scale, rtol=1e-6)
    f_base, f_wide = grid(base), grid(wide)
    assert not np.array_equal(f_base[:, lobe], f_wide[:, lobe])
    for other in set(range(4)) - touched:
        assert np.array_equal(f_wide[:, other], f_base[:, other])


# --- glint shift -------------------------------------------------------------------------


def test_glint_shift_deterministic_in_range_and_uniform():
    v = D(45)
    shifts = np.array([artist.glint_shift(c, 2024, v) for c in range(20000)])
    again = np.array(
        [artist.glint_shift(np.int32(c), np.int64(2024), np.float32(v)) for c in range(0, 20000, 97)]
    )
    np.testing.assert_allclose(again, shifts[::97], rtol=1e-6)  # v rounded to float32 only
    assert np.all(shifts >= -v) and np.all(shifts <= v)
    # Uniform: chi-square over 20 bins (df 19; 99.99% quantile ≈ 50.8).
    counts, _ = np.histogram(shifts, bins=20, range=(-v, v))
    expected = len(shifts) / 20
    assert np.sum((counts - expected) ** 2 / expected) < 50.8
    # Neighbouring curves are uncorrelated.
    assert abs(np.corrcoef(shifts[:-1], shifts[1:])[0, 1]) < 0.05
    # Another seed gives another pattern; no variation gives no shift.
    other = np.array([artist.glint_shift(c, 2025, v) for c in range(1000)])
    assert np.mean(other == shifts[:1000]) < 0.01
    assert artist.glint_shift(17, 3, 0.0) == 0.0
    assert artist.glint_shift(17, 3, -v) == artist.glint_shift(17, 3, v)


# --- batch kernel ------------------------------------------------------------------------


def random_batch(k, rng):
    def unit(n):
        a = rng.normal(size=(n, 3))
        return (a / np.linalg.norm(a, axis=1, keepdims=True)).astype(np.float32)

    wi, wr, tangent = unit(k), unit(k), unit(k)
    tangent[:5] = 0.0  # degenerate tangents
    wi[5:10] = tangent[5:10]  # light along the fiber
    wr[10:15] = -tangent[10:15]
    return wi, wr, tangent


def test_shade_equals_scalar_and_model():
    rng = np.random.default_rng(11)
    k = 301
    wi, wr, tangent = random_batch(k, rng)
    single = np.stack([default_row() for _ in range(3)])
    single[1, L.R_ROUGHNESS] = 0.0
    single[1, L.G_VARIATION] = D(10)
    single[2, L.TT_COLOR : L.TT_COLOR + 3] = (2.0, 0.0, 0.5)
    curve = rng.integers(0, 3, k).astype(np.int32)
    seed = 99
    out = artist.shade(wi, wr, tangent, curve, single, seed)
    assert out.shape == (k, 4, 3) and out.dtype == np.float32
    assert np.all(np.isfinite(out)) and np.all(out >= 0.0)
    expected = np.empty((k, 4, 3))
    for i in range(k):
        p = single[curve[i]]
        ti, tr, phi = fiber_angles(wi[i], wr[i], tangent[i])
        expected[i] = scalar(ti, tr, phi, p, artist.glint_shift(int(curve[i]), seed, float(p[L.G_VARIATION])))
    np.testing.assert_allclose(out, expected, rtol=1e-6, atol=1e-30)
    # Zero tangent: the frame falls back to θi = θr = φ = 0.
    np.testing.assert_allclose(out[:5], expected[:5], rtol=1e-6)
    for i in range(5):
        np.testing.assert_allclose(
            out[i],
            scalar(
                0.0,
                0.0,
                0.0,
                single[curve[i]],
                artist.glint_shift(int(curve[i]), seed, float(single[curve[i], L.G_VARIATION])),
            ),
            rtol=1e-6,
        )
    # Against the numpy model on the regular rows.
    regular = slice(15, k)
    ti, tr, phi = reference_angles(
        wi[regular].astype(np.float64), wr[regular].astype(np.float64), tangent[regular].astype(np.float64)
    )
    for c in range(3):
        rows = np.nonzero(curve[regular] == c)[0]
        shifts = np.array([artist.glint_shift(c, seed, float(single[c, L.G_VARIATION]))])
        ref = reference_components(ti[rows], tr[rows], phi[rows], single[c], shifts[0])
        np.testing.assert_allclose(out[regular][rows], ref, rtol=1e-4, atol=1e-7)


def test_shade_checks_its_inputs():
    single = default_row()[None, :]
    v = np.zeros((2, 3), np.float32)
    with pytest.raises(IndexError):
        artist.shade(v, v, v, np.array([0, 1], np.int32), single, 0)
    with pytest.raises(ValueError):
        artist.shade(v, v, v[:1], np.array([0, 0], np.int32), single, 0)
    assert artist.shade(v[:0], v[:0], v[:0], np.zeros(0, np.int32), single, 0).shape == (0, 4, 3)


# --- the normalized sampler ----------------------------------------------------------------


def lobe_table_per_lobe(p, shift, theta_r, rho, s):
    """artist_lobe_table's (prob, mass) with every lobe computed on its own (nothing shared
    between the glints and the subspecular), from the same building blocks."""
    from usdhair.integrators.sampling import truncated_mass

    half = math.pi / 2
    prob, mass = np.zeros(4), np.zeros(4)
    for x in range(4):
        alpha, beta = artist.lobe_offset_width(p, x)
        center, width = 2.0 * alpha - theta_r, 2.0 * beta
        z = truncated_mass((-half - center) / width, (half - center) / width)
        mass[x] = width * artist.SQRT_TWO_PI * z * artist._azimuthal_mass(p, x, shift)
        w = max(artist.lobe_weight(p, x, c) for c in range(3))
        if mass[x] > 0.0 and w > 0.0:
            prob[x] = w * mass[x] * artist._selection_factor(center, width, z, theta_r, rho, s)
    total = 0.0 + prob[0] + prob[1] + prob[2] + prob[3]
    return prob / total if 0.0 < total < math.inf else np.zeros(4), mass


def test_sampler_weight_and_pdf_are_the_separate_evaluations_bit_for_bit():
    """artist_sample's one-pass density and f (norm_eval_pdf_terms) give exactly the
    weight f′s_norm cos θi / pdf and the pdf of artist_norm_eval and artist_pdf's
    artist_pdf_angles at the drawn angles, over random looks (float32 and float64 rows,
    zero scales and roughnesses, black ρ), directions, glint shifts and degenerate tangents;
    and the lobe table, which shares work between lobes, is the per-lobe computation's."""
    rng = np.random.default_rng(23)
    n_theta = 90
    rho = rng.uniform(0.05, 1.0, (2, n_theta))
    rho[1, : n_theta // 3] = 0.0  # black grazing θi: f = 0, the density stays
    prob, mass, f = np.empty(4), np.empty(4), np.empty(3)
    wi, weight = np.empty(3), np.empty(3)
    checked = black = 0
    for dtype in (np.float32, np.float64):
        for look in range(60):
            p = default_row().astype(dtype)
            if look % 4:
                p = rng.uniform(-0.2, 1.5, L.SINGLE_SIZE).astype(dtype)
                for col in (L.R_ROUGHNESS, L.TT_SCALE, L.G_SCALE, L.TRT_ROUGHNESS):
                    if rng.random() < 0.2:
                        p[col] = 0.0
            s = look % 2
            for k in range(60):
                wr = rng.normal(size=3)
                tangent = rng.normal(size=3) if k % 20 else np.zeros(3)
                shift = rng.uniform(-0.4, 0.4)
                u = rng.random(4)
                pdf, ti, tr, phi = artist.artist_sample(wr, tangent, p, shift, rho, s, *u, wi, weight)
                expected_pdf, expected_weight = 0.0, np.zeros(3)
                ok_table = artist.artist_lobe_table(p, shift, tr, rho, s, prob, mass)
                expected_prob, expected_mass = lobe_table_per_lobe(p, shift, tr, rho, s)
                assert np.array_equal(prob, expected_prob) and np.array_equal(mass, expected_mass)
                if ok_table and np.linalg.norm(tangent) > 0:
                    density = artist.artist_pdf_angles(ti, tr, phi, p, shift, prob, mass)
                    if density > 0.0:
                        ok = artist.artist_norm_eval(ti, tr, phi, p, shift, rho, s, f)
                        black += not ok
                        ct = math.cos(ti)
                        expected_weight = f * ct * ct / density
                        expected_pdf = density / max(ct, 1e-300)
                        checked += 1
                assert pdf == expected_pdf, (dtype, look, k)
                assert np.array_equal(weight, expected_weight), (dtype, look, k)
    assert checked > 5000 and black > 50


@pytest.mark.parametrize("k", [301, 3 * artist.SHADE_ADD_CHUNK + 17])
def test_shade_add_is_shade_times_the_weight_rows_in_shadow_skipped(k):
    """``shade_add`` adds what ``shade``'s float32 values times the weight add (the film's
    ``add_components``), bit for bit, on one thread and in parallel tasks; rows of zero
    weight add nothing even where the lobes are not finite."""
    from usdhair.rendering.film import COMPONENTS, Film

    rng = np.random.default_rng(5)
    wi, wr, tangent = random_batch(k, rng)
    single = np.stack([default_row() for _ in range(3)])
    single[2, L.TT_COLOR : L.TT_COLOR + 3] = (2.0, 0.0, 0.5)
    curve = rng.integers(0, 3, k).astype(np.int32)
    weight = rng.random((k, 3), dtype=np.float32)
    weight[::3] = 0.0  # in shadow
    pixels = rng.permutation(k + 40)[:k]
    columns = [COMPONENTS.index(name) for name in artist.COMPONENT_NAMES]
    side = k + 40
    fused, reference = Film(side, 1), Film(side, 1)
    reference.add_components(pixels, columns, artist.shade(wi, wr, tangent, curve, single, 3), weight)
    artist.shade_add(fused.buffer, pixels, columns, wi, wr, tangent, curve, single, 3, weight)
    assert np.array_equal(fused.buffer, reference.buffer)
    nan_row = single.copy()
    nan_row[:, L.R_SCALE] = np.nan  # would poison any row it is shaded for
    shadowed = Film(side, 1)
    artist.shade_add(
        shadowed.buffer,
        pixels[::3],
        columns,
        wi[::3],
        wr[::3],
        tangent[::3],
        curve[::3],
        nan_row,
        3,
        weight[::3],
    )
    assert not shadowed.buffer.any()
