"""The path-traced reference: sampling of the normalized artist function, determinism and
resume, agreement with the default integrator where both are exact, energy."""

import math

import numpy as np
import pytest
from conftest import build_sheet_stage

from usdhair.integrators import checkpoint as C
from usdhair.integrators import path as P
from usdhair.integrators import sampling as S
from usdhair.rendering.film import COMPONENTS
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession
from usdhair.shading import artist as A
from usdhair.shading import dual_tables as DT
from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles

DEG = math.pi / 180.0
TANGENT = np.array([0.0, 1.0, 0.0])


def artist_row(variation=0.0):
    """A brown artist set with the literature's lobe relations (docs/model.md), radians."""
    r = np.zeros(L.SINGLE_SIZE)
    r[L.R_COLOR : L.R_COLOR + 3] = 1.0
    r[L.R_SCALE], r[L.R_ROUGHNESS], r[L.R_OFFSET] = 1.0, 7 * DEG, -5 * DEG
    r[L.TT_COLOR : L.TT_COLOR + 3] = (0.9, 0.6, 0.3)
    r[L.TT_SCALE], r[L.TT_ROUGHNESS], r[L.TT_OFFSET], r[L.TT_SPREAD] = 1.0, 3.5 * DEG, 2.5 * DEG, 20 * DEG
    r[L.TRT_COLOR : L.TRT_COLOR + 3] = (0.8, 0.5, 0.2)
    r[L.TRT_SCALE], r[L.TRT_ROUGHNESS], r[L.TRT_OFFSET] = 1.0, 14 * DEG, 7.5 * DEG
    r[L.G_COLOR : L.G_COLOR + 3] = (1.0, 0.8, 0.5)
    r[L.G_SCALE], r[L.G_SPREAD], r[L.G_ANGLE], r[L.G_VARIATION] = 0.6, 6 * DEG, 35 * DEG, variation
    return r


@pytest.fixture(scope="module")
def brown():
    row = artist_row()
    tables = DT.build_tables(row[None], np.array([0.7]))
    return row, np.ascontiguousarray(tables.rho_max), tables.theta


def direction(theta, phi=0.3):
    """Unit direction at longitudinal angle theta from TANGENT (+Y), azimuth phi about it."""
    return np.array([math.cos(theta) * math.cos(phi), math.sin(theta), math.cos(theta) * math.sin(phi)])


def sample(row, rho, wr, n, seed, shift=0.0):
    u = np.random.default_rng(seed).random((n, 4))
    rep = lambda a: np.ascontiguousarray(np.broadcast_to(a, (n,) + np.shape(a)), np.float64)
    return A.artist_sample_kernel(
        rep(wr), rep(TANGENT), rep(row), np.full(n, shift), rho, np.zeros(n, np.int32), u
    )


def sphere_quadrature(wr, n_theta=700, n_phi=1400):
    """Midpoint grid in (θi, φ) of docs/model.md's angles about TANGENT, with dω = cos θ dθ dφ."""
    th = ((np.arange(n_theta) + 0.5) / n_theta - 0.5) * math.pi
    ph = ((np.arange(n_phi) + 0.5) / n_phi - 0.5) * 2 * math.pi
    tt, pp = np.meshgrid(th, ph, indexing="ij")
    a = wr - wr.dot(TANGENT) * TANGENT
    a /= np.linalg.norm(a)
    b = np.cross(TANGENT, a)
    # φ = φr − φi: ωi across the fiber is cos φ a − sin φ b (checked against fiber_angles below).
    dirs = np.sin(tt)[..., None] * TANGENT + np.cos(tt)[..., None] * (
        np.cos(pp)[..., None] * a - np.sin(pp)[..., None] * b
    )
    d_omega = (math.pi / n_theta) * (2 * math.pi / n_phi) * np.cos(tt)
    return dirs.reshape(-1, 3), d_omega.reshape(-1), np.cos(tt).reshape(-1)


def eval_pdf(row, rho, wi, wr, shift=0.0):
    n = len(wi)
    rep = lambda a: np.ascontiguousarray(np.broadcast_to(a, (n,) + np.shape(a)), np.float64)
    return A.artist_eval_pdf_kernel(
        np.ascontiguousarray(wi, np.float64),
        rep(wr),
        rep(TANGENT),
        rep(row),
        np.full(n, shift),
        rho,
        np.zeros(n, np.int32),
    )


# --- building blocks ---------------------------------------------------------------------------
def test_normal_quantile_inverts_the_cdf_into_the_far_tails():
    p = np.concatenate([10.0 ** -np.arange(1, 300, 7.0), np.linspace(0.01, 0.99, 50)])
    for q in p:
        x = S.normal_quantile(q)
        assert S.normal_cdf(x) == pytest.approx(q, rel=1e-9)
        assert S.normal_cdf(-S.normal_quantile(1 - q)) == pytest.approx(q, rel=1e-6, abs=1e-15)


@pytest.mark.parametrize(
    "mean,sigma,lo,hi",
    [(0.0, 1.0, -1.0, 2.0), (95 * DEG, 2 * DEG, -90 * DEG, 90 * DEG), (-2.0, 0.1, 0.0, 1.0)],
)
def test_truncated_normal_samples_follow_its_cdf(mean, sigma, lo, hi):
    # Including intervals 2.5 and 20 standard deviations into one tail.
    u = (np.arange(4000) + 0.5) / 4000
    x = np.array([S.sample_truncated_normal(q, mean, sigma, lo, hi) for q in u])
    assert np.all((x >= lo) & (x <= hi)) and np.all(np.diff(x) >= 0)
    a, b = (lo - mean) / sigma, (hi - mean) / sigma
    for q, xi in zip(u[::400], x[::400]):
        z = (xi - mean) / sigma
        lower = S.truncated_mass(a, z) / S.truncated_mass(a, b)
        assert lower == pytest.approx(q, rel=1e-6, abs=1e-9)


def test_uniforms_are_a_pure_function_of_key_pixel_and_dimension():
    key = S.pass_key(3, 5, 1)
    pixels = np.arange(20000, dtype=np.int64)
    a = S.uniforms(key, pixels, 0, 4)
    b = S.uniforms(key, pixels[::-1].copy(), 0, 4)[::-1]
    np.testing.assert_array_equal(a, b)  # independent of which other paths are alive
    np.testing.assert_array_equal(a[:, 2:], S.uniforms(key, pixels, 2, 2))
    assert not np.array_equal(a, S.uniforms(S.pass_key(3, 5, 2), pixels, 0, 4))
    assert not np.array_equal(a, S.uniforms(S.pass_key(4, 5, 1), pixels, 0, 4))
    assert abs(a.mean() - 0.5) < 0.005 and a.min() >= 0 and a.max() < 1
    assert abs(np.corrcoef(a[:, 0], a[:, 1])[0, 1]) < 0.02


# --- the normalized artist function ------------------------------------------------------------
@pytest.mark.parametrize("theta_r_deg", [-80.0, -30.0, 0.0, 45.0, 85.0])
def test_artist_samples_agree_with_their_pdf_and_the_quadrature(brown, theta_r_deg):
    row, rho, _ = brown
    wr = direction(theta_r_deg * DEG)
    wi, pdf, weight, angles = sample(row, rho, wr, 60000, seed=int(theta_r_deg) + 100, shift=4 * DEG)
    # The sampled angles are the direction's angles, and the pdf it reports is artist_pdf's.
    for k in range(0, 60000, 6000):
        np.testing.assert_allclose(fiber_angles(wi[k], wr, TANGENT), angles[k], atol=1e-7)
    f, pdf_again = eval_pdf(row, rho, wi, wr, shift=4 * DEG)
    np.testing.assert_allclose(pdf_again, pdf, rtol=1e-7)
    np.testing.assert_allclose(weight, f * np.cos(angles[:, :1]) / pdf[:, None], rtol=1e-7)
    # Brute force: ∫ pdf dω = 1 and ∫ f′s_norm cos θi dωi = E[weight].
    dirs, d_omega, cos_i = sphere_quadrature(wr)
    f_grid, pdf_grid = eval_pdf(row, rho, dirs, wr, shift=4 * DEG)
    assert (pdf_grid * d_omega).sum() == pytest.approx(1.0, abs=2e-3)
    albedo = (f_grid * (cos_i * d_omega)[:, None]).sum(axis=0)
    mc = weight.mean(axis=0)
    err = weight.std(axis=0) / math.sqrt(len(weight))
    assert np.all(np.abs(mc - albedo) < 4 * err + 2e-3 * albedo), (mc, albedo, err)
    # Sample weights stay small: lobe selection follows the energy.
    assert weight.max() < 5.0


def test_quadrature_grid_uses_the_models_azimuth():
    wr = direction(10 * DEG)
    dirs, _, _ = sphere_quadrature(wr, n_theta=5, n_phi=8)
    theta_i, _, phi = fiber_angles(dirs[13], wr, TANGENT)
    assert theta_i == pytest.approx(((1 + 0.5) / 5 - 0.5) * math.pi)  # 13 = 1 * 8 + 5
    assert phi == pytest.approx(((5 + 0.5) / 8 - 0.5) * 2 * math.pi)


@pytest.mark.parametrize("variation", [0.0, 30 * DEG])
def test_normalized_set_conserves_energy_in_its_brightest_channel(variation):
    # Forward albedo ρ_norm(θ) = ∫ f′s_norm(θ, ωr) cos θr dωr: f′s is symmetric, so the
    # sampler drawing the other direction estimates ∫ f′s cos; dividing by the tables'
    # max_rgb ρ(θ) must give 1 in the brightest channel. With glint variation the tables
    # hold the average strand, so strands are averaged over their shifts.
    row = artist_row(variation)
    tables = DT.build_tables(row[None], np.array([0.7]))
    ones = np.ones_like(tables.rho_max)  # unnormalized: f′s itself
    n = 40000
    for j in (5, 30, 45, 70, 88):
        theta = tables.theta[j]
        shifts = np.random.default_rng(j).uniform(-variation, variation, n)
        u = np.random.default_rng(j + 1).random((n, 4))
        rep = lambda a: np.ascontiguousarray(np.broadcast_to(a, (n,) + np.shape(a)), np.float64)
        _, _, weight, _ = A.artist_sample_kernel(
            rep(direction(theta)), rep(TANGENT), rep(row), shifts, ones, np.zeros(n, np.int32), u
        )
        albedo = weight.mean(axis=0) / tables.rho_max[0, j]
        err = weight.std(axis=0).max() / math.sqrt(n) / tables.rho_max[0, j]
        assert albedo.max() == pytest.approx(1.0, abs=4 * err + 3e-3), (j, albedo)
        assert np.argmax(albedo) == 0  # the red-heavy set is brightest in red


def test_scaling_every_scale_leaves_the_normalized_function_unchanged():
    row = artist_row()
    bright = row.copy()
    for col in (L.R_SCALE, L.TT_SCALE, L.TRT_SCALE, L.G_SCALE):
        bright[col] *= 3.0
    wr = direction(20 * DEG)
    dirs, _, _ = sphere_quadrature(wr, n_theta=40, n_phi=40)
    f1, p1 = eval_pdf(
        row, np.ascontiguousarray(DT.build_tables(row[None], np.array([0.7])).rho_max), dirs, wr
    )
    f3, p3 = eval_pdf(
        bright, np.ascontiguousarray(DT.build_tables(bright[None], np.array([0.7])).rho_max), dirs, wr
    )
    np.testing.assert_allclose(f3, f1, rtol=1e-9)
    np.testing.assert_allclose(p3, p1, rtol=1e-9)
    assert f1.max() > 0


def test_black_set_scatters_nothing():
    row = artist_row()
    for col in (L.R_SCALE, L.TT_SCALE, L.TRT_SCALE, L.G_SCALE):
        row[col] = 0.0
    rho = np.zeros((1, 91))
    wi, pdf, weight, _ = sample(row, rho, direction(0.2), 100, seed=1)
    assert np.all(pdf == 0) and np.all(weight == 0) and np.all(np.isfinite(wi))


# --- renders -----------------------------------------------------------------------------------
def render(stage, spp=2, seed=0, max_bounces=4, checkpoint=None, resume=False, **kw):
    options = RenderOptions(spp=spp, seed=seed, validate=False, **kw)
    with RenderSession(stage, options) as session:
        return session.render(
            P.PathIntegrator(P.PathOptions(max_bounces=max_bounces)), checkpoint=checkpoint, resume=resume
        )


def dual(stage, spp=2, **kw):
    with RenderSession(stage, RenderOptions(spp=spp, validate=False, **kw)) as session:
        return session.render()


def block_stage(layers=4, per_layer=8, look=None, ms=True, head=False, light_dir=(0.3, 0.4, 1.0)):
    """Vertical fibers on a staggered grid, ``layers`` deep toward the camera (+Z)."""
    stage = build_sheet_stage(
        n_curves=layers * per_layer,
        spacing=0.045,
        width=0.03,
        ms=ms,
        look=look,
        head=head,
        light_dir=light_dir,
        resolution=(32, 32),
        n_pts=4,
    )
    prim = stage.GetPrimAtPath("/World/Hair")
    pts = np.array(prim.GetAttribute("points").Get()).reshape(layers * per_layer, -1, 3)
    for c in range(layers * per_layer):
        layer, i = divmod(c, per_layer)
        pts[c, :, 0] = (i - per_layer / 2 + 0.5 * (layer % 2)) * 0.045
        pts[c, :, 2] = -layer * 0.04
    prim.GetAttribute("points").Set(pts.reshape(-1, 3).tolist())
    camera = stage.GetPrimAtPath("/World/Camera")
    camera.GetAttribute("horizontalAperture").Set(4.0)
    camera.GetAttribute("verticalAperture").Set(4.0)
    return stage


WHITE_PHYSICAL = {
    "hair:model": "physical",
    "hair:physical:colorMode": "absorption",
    "hair:physical:absorption": (0.0, 0.0, 0.0),
}


def dome(stage, radiance=1.0):
    from pxr import UsdLux

    stage.RemovePrim("/World/Key")
    UsdLux.DomeLight.Define(stage, "/World/Dome").CreateIntensityAttr(radiance)
    return stage


def test_same_seed_same_image_other_seed_other_noise():
    stage = block_stage(head=True)
    a = render(stage, seed=1)
    b = render(stage, seed=1)
    c = render(stage, seed=2)
    for name in ("beauty", "volumeDiffuse", "volumeTransmission", "diffuse"):
        np.testing.assert_array_equal(a[name], b[name])
    assert not np.array_equal(a["beauty"], c["beauty"])
    assert a["volumeDiffuse"].max() > 0 and a["volumeTransmission"].max() > 0


def test_resume_from_a_checkpoint_is_bit_identical(tmp_path):
    stage = block_stage(head=True)
    whole = render(stage, spp=4, checkpoint=tmp_path / "whole.npz")
    part = tmp_path / "part.npz"
    first = render(stage, spp=2, checkpoint=part)
    film, meta = C.load_checkpoint(part)
    assert film.samples == 2 and meta["max_bounces"] == 4 and meta["seed"] == 0
    resumed = render(stage, spp=4, checkpoint=part, resume=True)
    assert resumed.stats["spp"] == 4 and C.load_checkpoint(part)[0].samples == 4
    for name in ("beauty", "depth") + COMPONENTS:
        np.testing.assert_array_equal(resumed[name], whole[name])
    assert not np.array_equal(first["beauty"], whole["beauty"])
    with pytest.raises(ValueError, match="max_bounces"):
        render(stage, spp=5, checkpoint=part, resume=True, max_bounces=3)
    with pytest.raises(ValueError, match="seed"):
        render(stage, spp=5, seed=9, checkpoint=part, resume=True)


@pytest.mark.parametrize("light", ["distant", "sphere"])
def test_single_physical_fiber_direct_light_matches_the_default_integrator(light):
    # One fiber: no other hair to shadow or to scatter to. One event is exactly the default
    # integrator's physical single scattering (same camera rays: both use the R2 pattern at
    # spp=2); more events may add nothing (the fiber's own tube is skipped, not re-hit).
    look = {"hair:model": "physical", "hair:physical:roughness": 0.3, "hair:physical:melanin": 0.8}
    stage = build_sheet_stage(
        n_curves=1, width=1.0, light_dir=(0.5, 0.3, 1.0), ms=False, look=look, resolution=(32, 32)
    )
    spp = 2
    if light == "sphere":
        from pxr import Gf, UsdLux

        stage.RemovePrim("/World/Key")
        sphere = UsdLux.SphereLight.Define(stage, "/World/Bulb")
        sphere.AddTranslateOp().Set(Gf.Vec3d(2.0, 1.0, 3.0))
        sphere.CreateRadiusAttr(1.0)
        sphere.CreateIntensityAttr(5.0)
        spp = 48
    ref = dual(stage, spp=spp)
    one = render(stage, spp=spp, max_bounces=1)
    many = render(stage, spp=spp, max_bounces=6)
    for name in ("specular", "transmission", "subspecular", "residual"):
        if light == "distant":
            np.testing.assert_allclose(one[name], ref[name], rtol=2e-4, atol=1e-7)
        else:  # independent light samples: the image sums agree within noise
            assert one[name].sum() == pytest.approx(ref[name].sum(), rel=0.03)
        np.testing.assert_array_equal(many[name], one[name])
    assert one["specular"].max() > 0 and one["residual"].max() > 0
    assert many["volumeDiffuse"].max() == 0 and many["volumeTransmission"].max() == 0


def test_artist_single_scattering_matches_the_default_integrator_and_ends_the_path():
    # A flat sheet lit from the front casts no hair shadow: one event is exactly the
    # default integrator's single scattering; with multiple scattering off, nothing more.
    stage = build_sheet_stage(ms=False, resolution=(32, 32))
    ref = dual(stage)
    one = render(stage, max_bounces=1)
    many = render(stage, max_bounces=5)
    for name in ("specular", "transmission", "subspecular", "glints"):
        np.testing.assert_allclose(one[name], ref[name], rtol=2e-4, atol=1e-7)
        np.testing.assert_array_equal(many[name], one[name])
    assert one["glints"].max() > 0
    np.testing.assert_array_equal(many["beauty"], one["beauty"])


def test_more_bounces_only_add_light_pixel_by_pixel():
    stage = block_stage(head=True)
    images = [render(stage, max_bounces=b) for b in (0, 1, 2, 5)]
    np.testing.assert_array_equal(images[0]["beauty"][..., :3], 0.0)
    np.testing.assert_array_equal(images[0]["beauty"][..., 3], images[1]["beauty"][..., 3])  # same coverage
    for lo, hi in zip(images[1:], images[2:]):
        for name in ("beauty",) + COMPONENTS:
            assert np.all(hi[name] >= lo[name]), name
        assert hi["beauty"][..., :3].sum() > lo["beauty"][..., :3].sum()
    # One event: only the first vertex's own lobes; volume light needs two.
    assert images[1]["volumeDiffuse"].max() == 0 and images[1]["volumeTransmission"].max() == 0
    for image in images:
        for value in image.values():
            assert np.all(np.isfinite(value))


def test_white_physical_hair_in_a_white_furnace_is_white():
    # σa = 0: every event conserves energy (∫ f cos θi dωi = 1), so under a uniform dome of
    # radiance 1 every fiber has radiance 1 once paths are long enough; direct light alone
    # is darker (neighbours hide part of the dome).
    look = dict(WHITE_PHYSICAL, **{"hair:physical:roughness": 0.7, "hair:physical:spread": 0.7})
    stage = dome(block_stage(look=look, ms=False))
    full = render(stage, spp=32, max_bounces=40)
    direct = render(stage, spp=4, max_bounces=1)
    alpha = full["beauty"][..., 3]
    assert alpha.mean() > 0.3
    ratio = full["beauty"][..., :3].sum(axis=(0, 1)) / alpha.sum()
    np.testing.assert_allclose(ratio, 1.0, atol=0.035)  # about 3 standard errors
    assert direct["beauty"][..., :3].sum() / (3 * alpha.sum()) < 0.9
    assert full.stats["max_throughput"] < 1.5


def test_artist_paths_stay_bounded_and_split_by_where_the_light_came_from():
    look = {"hair:volumeDiffuse:scale": 1.0}
    front = render(block_stage(look=look, light_dir=(0.2, 0.3, 1.0)), spp=4, max_bounces=12)
    back = render(block_stage(look=look, light_dir=(0.2, 0.3, -1.0)), spp=4, max_bounces=12)
    for image in (front, back):
        assert image.stats["max_throughput"] < 20
        assert all(np.all(np.isfinite(v)) for v in image.values())
    # Lit from behind, the light reaching the camera scattered forward through the block;
    # lit from the front, it came back out of it.
    assert back["volumeTransmission"].sum() > back["volumeDiffuse"].sum()
    assert front["volumeDiffuse"].sum() > front["volumeTransmission"].sum()


def test_path_options_are_checked():
    with pytest.raises(ValueError):
        P.PathOptions(max_bounces=-1)
    with pytest.raises(ValueError):
        P.PathOptions(rr_start=0)
    assert P.PathIntegrator().settings()["max_bounces"] == P.DEFAULT_MAX_BOUNCES


def test_load_checkpoint_names_a_file_that_is_not_one(tmp_path):
    for name, data in (("garbage.npz", b"not a zip"), ("empty.npz", b""), ("foreign.npz", None)):
        path = tmp_path / name
        if data is None:
            np.savez(path, something=np.zeros(3))
        else:
            path.write_bytes(data)
        with pytest.raises(C.CheckpointError, match="not a usdhair checkpoint"):
            C.load_checkpoint(path)


def test_failed_checkpoint_save_leaves_no_temporary_file(tmp_path, monkeypatch):
    from usdhair.rendering import film as film_mod

    def broken(file, *args, **kwargs):
        with open(file, "wb") as handle:  # half a file, then the disk fills up
            handle.write(b"PK partial")
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", broken)
    path = tmp_path / "part.npz"
    with pytest.raises(OSError):
        C.save_checkpoint(path, film_mod.Film(4, 4), seed=0)
    assert list(tmp_path.iterdir()) == []
