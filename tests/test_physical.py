"""Physically based baseline, Chiang et al. 2016 / pbrt-v3 HairBSDF (usdhair.shading.physical).

What decides correctness here, independently of the code under test:

- energy: a lossless fiber (σa = 0) scatters all it receives, ∫ f cos θi dωi = 1, and the
  R term alone reflects the Fresnel reflectance of the cylinder at that point;
- the sampler draws from the density ``pdf`` reports (χ² on a histogram, and a quadrature
  of the pdf over the sphere), so importance-sampled estimates are unbiased;
- geometry: the R peak lies in the mirror direction about the normal the documented h
  convention names;
- Chiang's color inversion: a semi-infinite volume of randomly oriented fibers, path
  traced with this BSDF, reflects roughly the color that was asked for.
"""

import math

import numpy as np
import pytest
from numba import njit

from usdhair.shading import layout as L
from usdhair.shading import physical as P

D = math.radians
X_AXIS = np.array([1.0, 0.0, 0.0])


def derived(ior=1.55, beta_m=0.3, beta_n=0.3, alpha=D(2.0), sigma_a=(0.0, 0.0, 0.0)):
    return P.derive(P.physical_rows(ior, beta_m, beta_n, alpha, sigma_a))


def unit(a):
    a = np.asarray(a, np.float64)
    return a / np.linalg.norm(a, axis=-1, keepdims=True)


def local_dir(theta, dphi):
    """World direction for the frame tangent = x, wo in the xz half-plane (y = z × x = +y).

    θ longitudinal, Δφ = φ − φo with φ measured from y toward z (module docstring)."""
    theta, dphi = np.broadcast_arrays(np.asarray(theta, float), np.asarray(dphi, float))
    return np.stack([np.sin(theta), -np.cos(theta) * np.sin(dphi), np.cos(theta) * np.cos(dphi)], axis=-1)


def wo_at(theta_o):
    return np.array([math.sin(theta_o), 0.0, math.cos(theta_o)])


def fresnel_reference(cos_i, eta):
    """Unpolarised dielectric Fresnel from the angles themselves (Hecht, Optics, sec. 4.6)."""
    ti = math.acos(min(max(cos_i, -1.0), 1.0))
    if ti == 0.0:
        return ((eta - 1) / (eta + 1)) ** 2
    tt = math.asin(math.sin(ti) / eta)
    rs = math.sin(ti - tt) ** 2 / math.sin(ti + tt) ** 2
    rp = math.tan(ti - tt) ** 2 / math.tan(ti + tt) ** 2 if ti < math.pi / 2 else 1.0
    return 0.5 * (rs + rp)


def sphere_quadrature(d, theta_o, h, n_theta, n_phi):
    """Midpoint grid over (θi, Δφ): returns the lobes f (n, 4, 3), pdf (n,) and dω·cos θi weights."""
    th = (np.arange(n_theta) + 0.5) * (math.pi / n_theta) - math.pi / 2
    ph = (np.arange(n_phi) + 0.5) * (2 * math.pi / n_phi) - math.pi
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    wi = local_dir(tt.ravel(), pp.ravel())
    k = wi.shape[0]
    wo = np.broadcast_to(wo_at(theta_o), (k, 3))
    tan = np.broadcast_to(X_AXIS, (k, 3))
    hh = np.full(k, h)
    cur = np.zeros(k, np.int32)
    f = P.shade(wi, wo, tan, hh, cur, d).astype(np.float64)
    density = P.pdf_batch(wi, wo, tan, hh, cur, d)
    d_omega = np.cos(tt.ravel()) * (math.pi / n_theta) * (2 * math.pi / n_phi)
    return f, density, d_omega, np.cos(tt.ravel())


def grid_size(row):
    """Resolution that resolves the narrowest lobe (spacing ≤ σ/3 in θ, ≤ s in φ)."""
    sigma_min = math.sqrt(row[P.DERIVED_V + 1])
    n_theta = int(min(max(math.ceil(3 * math.pi / sigma_min), 256), 1200))
    n_phi = int(min(max(math.ceil(2 * math.pi / row[P.DERIVED_S]), 256), 1400))
    return n_theta, n_phi


# --- parameters ----------------------------------------------------------------------
def test_component_names_and_derived_layout():
    assert P.COMPONENT_NAMES == ("specular", "transmission", "subspecular", "residual")
    assert derived().shape == (1, P.DERIVED_SIZE)


def test_derived_constants_follow_pbrt():
    row = derived(1.55, 0.3, 0.5, D(3.0))[0]
    b = float(np.float32(0.3))  # the physical rows are float32
    v0 = (0.726 * b + 0.812 * b**2 + 3.7 * b**20) ** 2
    assert row[P.DERIVED_V : P.DERIVED_V + 4] == pytest.approx([v0, v0 / 4, 4 * v0, 4 * v0], rel=1e-12)
    assert row[P.DERIVED_S] == pytest.approx(
        math.sqrt(math.pi / 8) * (0.265 * 0.5 + 1.194 * 0.25 + 5.372 * 0.5**22), rel=1e-12
    )
    a = float(np.float32(D(3.0)))
    assert row[P.DERIVED_SIN_TILT : P.DERIVED_SIN_TILT + 3] == pytest.approx(
        np.sin([-2 * a, a, 4 * a]), rel=1e-12
    )


def test_roughness_floors_keep_every_lobe_half_a_degree_wide():
    row = derived(beta_m=0.0, beta_n=-1.0)[0]
    assert math.sqrt(row[P.DERIVED_V + 1]) == pytest.approx(L.ROUGHNESS_FLOOR, rel=1e-9)
    assert math.pi * row[P.DERIVED_S] / math.sqrt(3) == pytest.approx(L.ROUGHNESS_FLOOR, rel=1e-9)
    nan_row = derived(ior=float("nan"), beta_m=float("nan"), beta_n=float("nan"), alpha=float("nan"))[0]
    assert np.all(np.isfinite(nan_row)) and nan_row[P.DERIVED_ETA] == 1.0


def test_log_i0_against_its_integral_representation():
    # I0(x) = (1/π) ∫0^π exp(x cos t) dt (Abramowitz & Stegun 9.6.16), trapezoid on a periodic integrand.
    t = np.linspace(0.0, math.pi, 200001)
    for x in (0.0, 0.3, 4.0, 11.9, 12.1, 29.9, 30.1, 75.0, 700.0, 2.0e4):
        ref = x + math.log(np.trapezoid(np.exp(x * (np.cos(t) - 1.0)), t) / math.pi)
        assert P.log_i0(x) == pytest.approx(ref, rel=1e-13, abs=1e-13)


def test_melanin_darkens_and_pheomelanin_reddens():
    sa = P.sigma_a_from_melanin(np.array([0.0, 0.3, 1.3, 8.0]), 0.0)
    assert sa[0] == pytest.approx([0, 0, 0])
    assert np.all(np.diff(sa, axis=0) > 0)  # more eumelanin absorbs more in every channel
    assert P.sigma_a_from_melanin(1.3, 0.2) == pytest.approx(
        [1.3 * 0.419 + 0.2 * 0.187, 1.3 * 0.697 + 0.2 * 0.4, 1.3 * 1.37 + 0.2 * 1.05]
    )
    # Fiber albedo (uniform h, all directions) falls with eumelanin; pheomelanin is redder.
    albedo = [fiber_albedo(derived(sigma_a=s)) for s in sa]
    assert np.all(np.diff(np.array(albedo), axis=0) < 0)
    eu = fiber_albedo(derived(sigma_a=P.sigma_a_from_melanin(1.0, 0.0)))
    pheo = fiber_albedo(derived(sigma_a=P.sigma_a_from_melanin(0.0, 2.0)))
    assert pheo[0] / pheo[2] > eu[0] / eu[2]


def fiber_albedo(d, n=20000, seed=7):
    """∫ f cos θi dωi averaged over h and over wo on the sphere (importance sampled)."""
    rng = np.random.default_rng(seed)
    wo = unit(rng.normal(size=(n, 3)))
    tan = np.broadcast_to(X_AXIS, (n, 3))
    wi, density, f = P.sample_batch(
        wo, tan, rng.uniform(-1, 1, n), np.zeros(n, np.int32), d, rng.random((n, 4))
    )
    cos_i = np.sqrt(1 - wi[:, 0] ** 2)
    return (f * (cos_i / density)[:, None]).mean(axis=0)


def test_color_inversion_is_the_algebraic_inverse_of_chiang_fit():
    c = np.array([0.7, 0.45, 0.2])
    for beta_n in (0.0, 0.3, 1.0):
        sa = P.sigma_a_from_color(c, beta_n)
        denom = (
            5.969
            - 0.215 * beta_n
            + 2.532 * beta_n**2
            - 10.73 * beta_n**3
            + 5.574 * beta_n**4
            + 0.245 * beta_n**5
        )
        assert np.exp(-np.sqrt(sa) * denom) == pytest.approx(c, rel=1e-12)
    assert P.sigma_a_from_color([1.0, 1.0, 1.0], 0.3) == pytest.approx([0, 0, 0])
    assert np.all(np.isfinite(P.sigma_a_from_color([0.0, -1.0, 2.0], 0.3)))


@njit(cache=True)
def _hair_volume_albedo(d, n_paths, seed):
    """Bihemispherical reflectance of a half-space of randomly oriented fibers.

    Camera paths enter with cosine-weighted directions, fly exponential free paths
    (the mean free path is irrelevant in a half-space), hit a fiber whose orientation is
    uniform weighted by its cross-section |ω × t| at a uniform offset h, continue along
    the sampled ωi with weight f cos θi / pdf, and score their weight when they leave
    into the uniform unit sky. Russian roulette below weight 0.1."""
    np.random.seed(seed)
    total = np.zeros(3)
    wi = np.empty(3)
    f = np.empty(3)
    wo = np.empty(3)
    t = np.empty(3)
    w = np.empty(3)
    for _ in range(n_paths):
        cz = math.sqrt(np.random.random())
        ph = 2 * math.pi * np.random.random()
        sz = math.sqrt(1 - cz * cz)
        dx, dy, dz = sz * math.cos(ph), sz * math.sin(ph), -cz
        z = 0.0
        w[:] = 1.0
        for _depth in range(100000):
            z += dz * -math.log(1.0 - np.random.random())
            if z > 0.0:
                total += w
                break
            while True:
                tz = 2 * np.random.random() - 1
                tp = 2 * math.pi * np.random.random()
                tr = math.sqrt(1 - tz * tz)
                t[0], t[1], t[2] = tr * math.cos(tp), tr * math.sin(tp), tz
                c = dx * t[0] + dy * t[1] + dz * t[2]
                if np.random.random() < math.sqrt(max(0.0, 1 - c * c)):
                    break
            wo[0], wo[1], wo[2] = -dx, -dy, -dz
            density = P.sample_into(
                wo,
                t,
                2 * np.random.random() - 1,
                d,
                np.random.random(),
                np.random.random(),
                np.random.random(),
                np.random.random(),
                wi,
                f,
            )
            if not density > 0.0:
                break
            cos_i = math.sqrt(max(0.0, 1 - (wi[0] * t[0] + wi[1] * t[1] + wi[2] * t[2]) ** 2))
            for ch in range(3):
                w[ch] *= f[ch] * cos_i / density
            dx, dy, dz = wi[0], wi[1], wi[2]
            m = max(w[0], max(w[1], w[2]))
            if m < 0.1:
                if np.random.random() > m / 0.1:
                    break
                for ch in range(3):
                    w[ch] *= 0.1 / m
    return total / n_paths


@pytest.mark.parametrize(
    "target, beta_n", [((0.7, 0.45, 0.2), 0.3), ((0.7, 0.45, 0.2), 0.8), ((0.3, 0.2, 0.1), 0.5)]
)
def test_color_inversion_round_trip_through_a_hair_volume(target, beta_n):
    # Chiang et al. fit σa(c, β_n) so that a dense volume of hair looks like c. Measured
    # here with this BSDF (±0.01 noise); the fit is reported to be approximate, so "roughly".
    sa = P.sigma_a_from_color(np.array(target), beta_n)
    albedo = _hair_volume_albedo(derived(beta_m=0.3, beta_n=beta_n, sigma_a=sa)[0], 3000, 11)
    assert albedo == pytest.approx(target, abs=0.05)
    # It can fail: twice the absorption is darker in every channel and out of tolerance.
    darker = _hair_volume_albedo(derived(beta_m=0.3, beta_n=beta_n, sigma_a=2 * sa)[0], 3000, 11)
    assert np.all(darker < albedo) and np.any(np.abs(darker - np.array(target)) > 0.05)


# --- energy --------------------------------------------------------------------------
@pytest.mark.parametrize("beta_m", [0.1, 0.325, 0.55, 0.775, 1.0])
def test_white_furnace_importance_sampled(beta_m):
    # σa = 0: ∫ f cos θi dωi = 1 for every wo and h. Directions from sample_batch; f and
    # pdf re-evaluated through shade/pdf_batch (independent of what the sampler returned).
    rng = np.random.default_rng(int(beta_m * 1000))
    n = 2000
    for beta_n in (0.1, 0.325, 0.55, 0.775, 1.0):
        d = derived(beta_m=beta_m, beta_n=beta_n, alpha=D(2.0))
        for theta_o in (D(-80), D(-30), 0.0, D(40), D(89)):
            wo = np.broadcast_to(wo_at(theta_o), (n, 3))
            tan = np.broadcast_to(X_AXIS, (n, 3))
            h = rng.uniform(-1, 1, n)
            cur = np.zeros(n, np.int32)
            wi, density, f_sampled = P.sample_batch(wo, tan, h, cur, d, rng.random((n, 4)))
            f = P.shade(wi, wo, tan, h, cur, d).sum(axis=1)
            cos_i = np.sqrt(1 - wi[:, 0] ** 2)
            albedo = (f * (cos_i / P.pdf_batch(wi, wo, tan, h, cur, d))[:, None]).mean(axis=0)
            assert np.all((albedo >= 0.99) & (albedo <= 1.01)), (beta_m, beta_n, theta_o, albedo)


@pytest.mark.parametrize(
    "beta_m, beta_n, theta_o, h", [(0.3, 0.3, D(20), 0.3), (0.5, 0.5, D(-50), -0.8), (0.8, 0.4, D(75), 0.95)]
)
def test_white_furnace_uniform_sampling(beta_m, beta_n, theta_o, h):
    # Stratified uniform directions on the sphere (jittered cells in (cos-latitude, φ)).
    rng = np.random.default_rng(3)
    m = 400
    j, k = np.meshgrid(np.arange(m), np.arange(m), indexing="ij")
    z = -1 + 2 * (j.ravel() + rng.random(m * m)) / m
    phi = 2 * math.pi * (k.ravel() + rng.random(m * m)) / m
    r = np.sqrt(1 - z * z)
    wi = np.stack([z, r * np.cos(phi), r * np.sin(phi)], axis=1)  # z is the component along the tangent
    n = wi.shape[0]
    d = derived(beta_m=beta_m, beta_n=beta_n, alpha=D(3.0))
    f = P.shade(
        wi,
        np.broadcast_to(wo_at(theta_o), (n, 3)),
        np.broadcast_to(X_AXIS, (n, 3)),
        np.full(n, h),
        np.zeros(n, np.int32),
        d,
    ).sum(axis=1)
    albedo = (f * r[:, None]).mean(axis=0) * 4 * math.pi  # cos θi = r
    assert np.all((albedo >= 0.99) & (albedo <= 1.01)), albedo


QUADRATURE_CASES = [  # (β_m, β_n, α, θo, h, σa)
    (0.1, 0.1, D(2), D(30), 0.3, (0.0, 0.0, 0.0)),
    (0.1, 0.6, D(2), D(-60), -0.7, (0.0, 0.0, 0.0)),
    (0.6, 0.1, D(-4), D(85), 0.9, (0.0, 0.0, 0.0)),
    (0.3, 0.3, D(2), 0.0, 0.0, (0.2, 0.5, 1.3)),
    (1.0, 1.0, D(10), D(-20), 0.5, (1.0, 2.0, 4.0)),
    (0.0, 0.0, D(2), D(10), 0.6, (0.0, 0.0, 0.0)),  # roughness at its floors
]


@pytest.mark.parametrize("beta_m, beta_n, alpha, theta_o, h, sigma_a", QUADRATURE_CASES)
def test_lobes_integrate_to_their_attenuation_and_pdf_to_one(beta_m, beta_n, alpha, theta_o, h, sigma_a):
    d = derived(beta_m=beta_m, beta_n=beta_n, alpha=alpha, sigma_a=sigma_a)
    f, density, d_omega, cos_i = sphere_quadrature(d, theta_o, h, *grid_size(d[0]))
    assert (density * d_omega).sum() == pytest.approx(1.0, abs=2e-3)
    per_lobe = np.einsum("kpc,k->pc", f, cos_i * d_omega)  # ∫ f_p cos θi dωi
    row = d[0]
    gamma_t, chord = P.refraction(math.sin(theta_o), math.cos(theta_o), h, row[P.DERIVED_ETA])
    a_p = np.empty((4, 3))
    P.attenuation(math.cos(theta_o), h, chord, row, a_p)
    assert per_lobe == pytest.approx(a_p, abs=2e-3)
    # Independent expectations: R reflects the Fresnel reflectance at cos θo cos γo; lossless sums to 1.
    fr = fresnel_reference(math.cos(theta_o) * math.sqrt(1 - h * h), 1.55)
    assert per_lobe[0] == pytest.approx([fr] * 3, abs=2e-3)
    if max(sigma_a) == 0.0:
        assert per_lobe.sum(axis=0) == pytest.approx([1.0] * 3, abs=2e-3)
    else:
        t = np.exp(-np.array(sigma_a) * chord)
        assert per_lobe[1] == pytest.approx((1 - fr) ** 2 * t, abs=2e-3)


# --- sampling ------------------------------------------------------------------------
def random_configurations(n, rng):
    tan = unit(rng.normal(size=(n, 3)))
    wo = unit(rng.normal(size=(n, 3)))
    h = rng.uniform(-1, 1, n)
    sets = P.derive(
        np.concatenate(
            [
                P.physical_rows(1.55, 0.3, 0.3, D(2), P.sigma_a_from_melanin(1.3, 0.2)),
                P.physical_rows(1.33, 0.1, 0.8, D(-5), (0.0, 0.0, 0.0)),
                P.physical_rows(1.7, 0.9, 0.15, D(8), (3.0, 1.0, 0.2)),
            ]
        )
    )
    return wo, tan, h, rng.integers(0, 3, n).astype(np.int32), sets


def test_sample_is_consistent_with_eval_and_pdf():
    rng = np.random.default_rng(5)
    n = 20000
    wo, tan, h, cur, sets = random_configurations(n, rng)
    wi, density, f = P.sample_batch(wo, tan, h, cur, sets, rng.random((n, 4)))
    assert np.allclose(np.linalg.norm(wi, axis=1), 1.0, atol=1e-12)
    assert np.all(density > 0) and np.all(np.isfinite(f)) and np.all(f >= 0)
    assert P.pdf_batch(wi, wo, tan, h, cur, sets) == pytest.approx(density, rel=1e-10)
    assert P.shade(wi, wo, tan, h, cur, sets).sum(axis=1) == pytest.approx(f, rel=2e-6, abs=1e-30)
    # Scalar API = batch API.
    for k in range(5):
        wi_k, pdf_k, f_k = P.sample(wo[k], tan[k], h[k], sets[cur[k]], 0.1 * k, 0.3, 0.7, 0.2)
        out = np.empty((4, 3))
        P.eval_lobes(wi_k, wo[k], tan[k], h[k], sets[cur[k]], out)
        assert out.sum(axis=0) == pytest.approx(f_k, rel=1e-12)
        assert P.pdf(wi_k, wo[k], tan[k], h[k], sets[cur[k]]) == pytest.approx(pdf_k, rel=1e-12)
        assert P.eval_lobes_pdf(wi_k, wo[k], tan[k], h[k], sets[cur[k]], out) == pytest.approx(
            pdf_k, rel=1e-12
        )


def test_lossless_sample_weight_is_one():
    # f cos θi / pdf = 1 for σa = 0 (pbrt-v3's SamplingWeights test): the lobe choice,
    # M_p and N_p are sampled exactly, and A_p = its own probability.
    rng = np.random.default_rng(6)
    n = 20000
    wo, tan, h, _, _ = random_configurations(n, rng)
    sets = derived(1.55, rng.uniform(0, 1), rng.uniform(0, 1), D(2))
    wi, density, f = P.sample_batch(wo, tan, h, np.zeros(n, np.int32), sets, rng.random((n, 4)))
    cos_i = np.sqrt(np.maximum(0, 1 - np.einsum("kj,kj->k", wi, tan) ** 2))
    assert f * (cos_i / density)[:, None] == pytest.approx(np.ones((n, 3)), rel=1e-9)


def wilson_hilferty_z(chi2, dof):
    """Normal deviate of a χ² value (Wilson & Hilferty 1931): no scipy needed."""
    return ((chi2 / dof) ** (1 / 3) - (1 - 2 / (9 * dof))) / math.sqrt(2 / (9 * dof))


@pytest.mark.parametrize("beta_m, beta_n, theta_o, h", [(0.3, 0.3, D(30), 0.4), (0.5, 0.7, D(-70), -0.9)])
def test_samples_follow_the_pdf_chi_square(beta_m, beta_n, theta_o, h):
    d = derived(beta_m=beta_m, beta_n=beta_n, alpha=D(3), sigma_a=(0.3, 0.6, 1.2))
    n = 400000
    rng = np.random.default_rng(8)
    wo = np.broadcast_to(wo_at(theta_o), (n, 3))
    tan = np.broadcast_to(X_AXIS, (n, 3))
    wi, _, _ = P.sample_batch(wo, tan, np.full(n, h), np.zeros(n, np.int32), d, rng.random((n, 4)))
    # Equal-area cells in (sin θi, Δφ), expected counts by a 4×4 midpoint rule per cell.
    nz, nphi, sub = 40, 60, 4
    dphi = np.arctan2(-wi[:, 1], wi[:, 2])
    observed, _, _ = np.histogram2d(wi[:, 0], dphi, bins=[nz, nphi], range=[[-1, 1], [-math.pi, math.pi]])
    zc = -1 + (np.arange(nz * sub) + 0.5) * (2 / (nz * sub))
    pc = -math.pi + (np.arange(nphi * sub) + 0.5) * (2 * math.pi / (nphi * sub))
    zz, pp = np.meshgrid(zc, pc, indexing="ij")
    grid = local_dir(np.arcsin(zz.ravel()), pp.ravel())
    k = grid.shape[0]
    density = P.pdf_batch(
        grid,
        np.broadcast_to(wo_at(theta_o), (k, 3)),
        np.broadcast_to(X_AXIS, (k, 3)),
        np.full(k, h),
        np.zeros(k, np.int32),
        d,
    )
    cell = (2 / (nz * sub)) * (2 * math.pi / (nphi * sub))  # dω = d(sin θ) dφ
    expected = (density * cell).reshape(nz, sub, nphi, sub).sum(axis=(1, 3)) * n
    assert expected.sum() == pytest.approx(n, rel=2e-3)
    keep = expected > 5
    chi2 = ((observed[keep] - expected[keep]) ** 2 / expected[keep]).sum()
    assert observed[~keep].sum() <= 5 * (~keep).sum() + 5 * math.sqrt(max(expected[~keep].sum(), 1))
    assert wilson_hilferty_z(chi2, keep.sum() - 1) < 4.5


def test_importance_and_uniform_sampling_agree_under_uneven_light():
    # pbrt-v3's SamplingConsistency: ∫ f cos θi L(ωi) dωi with L = (ωi·a)² by both estimators.
    rng = np.random.default_rng(9)
    d = derived(beta_m=0.4, beta_n=0.5, alpha=D(2), sigma_a=(0.25, 0.25, 0.25))
    a = unit([0.3, 0.5, 0.8])
    n = 200000
    wo = np.broadcast_to(wo_at(D(25)), (n, 3))
    tan = np.broadcast_to(X_AXIS, (n, 3))
    h = rng.uniform(-1, 1, n)
    cur = np.zeros(n, np.int32)
    wi, density, f = P.sample_batch(wo, tan, h, cur, d, rng.random((n, 4)))
    imp = (f[:, 1] * np.sqrt(1 - wi[:, 0] ** 2) / density * (wi @ a) ** 2).mean()
    wu = unit(rng.normal(size=(n, 3)))
    fu = P.shade(wu, wo, tan, h, cur, d)[:, :, 1].sum(axis=1)
    uni = (fu * np.sqrt(1 - wu[:, 0] ** 2) * (wu @ a) ** 2).mean() * 4 * math.pi
    assert imp == pytest.approx(uni, rel=0.03)


# --- conventions ---------------------------------------------------------------------
@pytest.mark.parametrize("h", [-0.8, -0.3, 0.0, 0.5, 0.9])
def test_specular_peak_is_the_mirror_direction_about_the_documented_normal(h):
    # θo = 0, no tilt, smooth fiber: R peaks where the law of reflection about the surface
    # normal n = h·y + √(1−h²)·z sends the light into wo (module docstring).
    d = derived(beta_m=0.05, beta_n=0.05, alpha=0.0)
    wo = np.array([0.0, 0.0, 1.0])
    y = np.cross(wo, X_AXIS)
    normal = h * y + math.sqrt(1 - h * h) * wo
    mirror = 2 * np.dot(wo, normal) * normal - wo
    dphi = np.linspace(-math.pi, math.pi, 20001)
    wi = local_dir(0.0, dphi)
    k = wi.shape[0]
    f = P.shade(
        wi,
        np.broadcast_to(wo, (k, 3)),
        np.broadcast_to(X_AXIS, (k, 3)),
        np.full(k, h),
        np.zeros(k, np.int32),
        d,
    )
    peak = wi[np.argmax(f[:, 0, 0])]
    assert np.dot(peak, mirror) > math.cos(D(0.1))
    assert np.dot(mirror, y) * h >= 0  # h > 0 is the +y side


def test_longitudinal_peaks_follow_the_cuticle_tilt():
    # pbrt convention: R at θi = −θo + 2α, TT at −θo − α (rough azimuths, smooth longitudes).
    alpha = D(5)
    d = derived(beta_m=0.05, beta_n=0.9, alpha=alpha)
    theta_o = D(20)
    theta = np.linspace(-math.pi / 2, math.pi / 2, 18001)
    for lobe, dphi, expected in ((0, 0.0, -theta_o + 2 * alpha), (1, math.pi, -theta_o - alpha)):
        wi = local_dir(theta, dphi)
        k = wi.shape[0]
        f = P.shade(
            wi,
            np.broadcast_to(wo_at(theta_o), (k, 3)),
            np.broadcast_to(X_AXIS, (k, 3)),
            np.zeros(k),
            np.zeros(k, np.int32),
            d,
        )
        s = f[:, lobe, 1] * np.cos(theta)  # S_p, the per-solid-angle lobe
        assert theta[np.argmax(s)] == pytest.approx(expected, abs=D(0.3))


def test_frame_does_not_depend_on_world_orientation():
    rng = np.random.default_rng(10)
    d = derived(sigma_a=(0.4, 0.7, 1.5))[0]
    wo, wi, tan = unit(rng.normal(size=(3, 3)))
    q, _ = np.linalg.qr(rng.normal(size=(3, 3)))
    a = np.empty((4, 3))
    b = np.empty((4, 3))
    P.eval_lobes(wi, wo, tan, 0.37, d, a)
    P.eval_lobes(q @ wi, q @ wo, q @ tan, 0.37, d, b)
    if np.linalg.det(q) < 0:  # a mirror swaps the sides of the fiber: h changes sign
        P.eval_lobes(q @ wi, q @ wo, q @ tan, -0.37, d, b)
    assert b == pytest.approx(a, rel=1e-10)
    # Lengths do not matter.
    P.eval_lobes(3 * wi, 0.2 * wo, 7 * tan, 0.37, d, b)
    assert b == pytest.approx(a, rel=1e-10)


# --- robustness ----------------------------------------------------------------------
def test_finite_and_non_negative_at_the_edges():
    near = math.pi / 2 - 1e-4
    thetas = [-math.pi / 2, -near, -D(45), 0.0, D(60), near, math.pi / 2]
    dphis = [-math.pi, -2.0, 0.0, 1.0, math.pi]
    hs = [-1.0, -0.999999, 0.0, 0.5, 1.0, 1.5]
    rows = P.derive(
        np.concatenate(
            [
                P.physical_rows(1.55, 0.0, 0.0, D(2), (0.0, 0.0, 0.0)),  # both roughness floors
                P.physical_rows(1.0, 1.0, 1.0, D(-10), (5.0, 0.0, 0.2)),  # no refraction at all
                P.physical_rows(2.0, 0.0, 1.0, D(30), (100.0, 100.0, 100.0)),  # opaque core, big tilt
            ]
        )
    )
    cases = [
        (to, ti, dp, h, r) for to in thetas for ti in thetas for dp in dphis for h in hs for r in range(3)
    ]
    wo = np.array([wo_at(c[0]) for c in cases])
    wi = np.array([local_dir(c[1], c[2]) for c in cases])
    h = np.array([c[3] for c in cases])
    cur = np.array([c[4] for c in cases], np.int32)
    tan = np.broadcast_to(X_AXIS, wo.shape)
    f = P.shade(wi, wo, tan, h, cur, rows)
    density = P.pdf_batch(wi, wo, tan, h, cur, rows)
    assert np.all(np.isfinite(f)) and np.all(f >= 0)
    assert np.all(np.isfinite(density)) and np.all(density >= 0)
    # The 1/cos θi of the convention stays finite at the pole (S itself is finite there).
    assert f.max() < 1e12
    rng = np.random.default_rng(12)
    for u in (
        np.zeros((len(cases), 4)),
        np.full((len(cases), 4), np.nextafter(1.0, 0.0)),
        rng.random((len(cases), 4)),
    ):
        s_wi, s_pdf, s_f = P.sample_batch(wo, tan, h, cur, rows, u)
        assert np.all(np.isfinite(s_wi)) and np.allclose(np.linalg.norm(s_wi, axis=1), 1.0)
        assert np.all(np.isfinite(s_pdf)) and np.all(s_pdf >= 0)
        assert np.all(np.isfinite(s_f)) and np.all(s_f >= 0)


def test_degenerate_tangent_and_direction_along_the_fiber():
    d = derived()[0]
    out = np.empty((4, 3))
    zero = np.zeros(3)
    w = np.array([0.0, 0.0, 1.0])
    assert P.eval_lobes_pdf(w, w, zero, 0.0, d, out) == 0.0 and np.all(out == 0)
    wi, density, f = P.sample(w, np.array([np.nan, 0, 0]), 0.0, d, 0.5, 0.5, 0.5, 0.5)
    assert density == 0.0 and np.all(f == 0)
    # wo along the tangent: any azimuth frame, still finite.
    wi, density, f = P.sample(X_AXIS, X_AXIS, 0.2, d, 0.5, 0.5, 0.5, 0.5)
    assert density > 0 and np.all(np.isfinite(f)) and np.all(np.isfinite(wi))


def test_batch_arguments_are_checked():
    d = derived()
    k = 4
    v = np.tile([0.0, 0.0, 1.0], (k, 1))
    with pytest.raises(ValueError):
        P.shade(v, v, v, np.zeros(k + 1), np.zeros(k, np.int32), d)
    with pytest.raises(IndexError):
        P.shade(v, v, v, np.zeros(k), np.full(k, 1, np.int32), d)
    with pytest.raises(ValueError):
        P.shade(v, v, v, np.zeros(k), np.zeros(k, np.int32), P.physical_rows())
    with pytest.raises(ValueError):
        P.sample_batch(v, v, np.zeros(k), np.zeros(k, np.int32), d, np.zeros((k, 3)))
