"""Tabulated multiple-scattering transport (usdhair.shading.ms_tables, ms_transport; --ms transport).

Independent expectations: the slab Monte Carlo of tests/test_dual.py (the same normalized
fiber function, every order, an explicit random walk through a slab), the path tracer on a
small groom, and the artist adjustments' definitions (docs/multiple_scattering.md).
"""

import math
import time

import numpy as np
import pytest
import test_dual as td
from conftest import build_sheet_stage, build_small_groom

from usdhair.shading import layout as L
from usdhair.shading import ms_tables, ms_transport

D = math.radians
FEW_PHOTONS = 150  # structural tests: the adjustments act on whatever the table holds


class Transport:
    """Per-curve rows with their dual sets and transport tables (td.Scene plus tables)."""

    def __init__(self, single, ms_single=None, ms=None, photons=FEW_PHOTONS, seed=0):
        self.scene = td.Scene(single, ms_single, ms)
        self.tables = ms_tables.build_tables(self.scene.tables, n_photons=photons, seed=seed)

    def shade(self, wi, wr, n_front, n_behind, dfr, single=None):
        wi = np.atleast_2d(wi)
        k = len(wi)
        s = self.scene
        return ms_transport.shade(
            wi,
            np.broadcast_to(wr, (k, 3)),
            np.broadcast_to(td.X_AXIS, (k, 3)),
            np.zeros(k, np.int32),
            s.single if single is None else single,
            s.ms,
            s.curve_set,
            self.tables,
            np.broadcast_to(n_front, (k,)),
            np.broadcast_to(n_behind, (k,)),
            np.broadcast_to(dfr, (k,)),
            3,
        )


class TransportScene:
    """A td.Scene with the transport tables of its set."""

    def __init__(self, scene, photons=ms_tables.DEFAULT_PHOTONS, seed=0):
        self.base = scene
        self.tables = scene.tables
        t0 = time.perf_counter()
        self.transport = ms_tables.build_tables(scene.tables, n_photons=photons, seed=seed)
        self.build_seconds = time.perf_counter() - t0

    def shade(self, wi, wr, n_front, n_behind, dfr, curve):
        b = self.base
        return ms_transport.shade(
            wi,
            wr,
            np.broadcast_to(td.X_AXIS, wi.shape),
            curve,
            b.single,
            b.ms,
            b.curve_set,
            self.transport,
            n_front,
            n_behind,
            dfr,
            3,
        )


def transport_slab_energy(ts, wi, depth, n_theta=32, n_az=48, n_depth=16):
    """Energy leaving the slab according to the transport tables, as a renderer would see it
    (td.dual_scattering_energy's construction): for each view direction the first hair a
    camera ray hits at depth z; its light line's expected crossings toward the light,
    z_light cos θi / wi_z, and away from it, (depth − z_light) cos θi / wi_z (what a density
    field gives); directFraction = exp(−crossings toward the light), the mean of the exact
    walk's 0/1. out[side, (direct/max ρ, multiple), rgb]."""
    theta_i = math.asin(wi[0])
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
    lam_f = (z_light * math.cos(theta_i) / wi[2]).reshape(-1)
    lam_b = ((depth - z_light) * math.cos(theta_i) / wi[2]).reshape(-1)
    dirs = np.repeat(np.arange(len(wr)), n_depth)
    curve = (np.arange(len(dirs)) % td.SLAB_STRANDS).astype(np.int32)
    out = ts.shade(np.tile(wi, (len(dirs), 1)), wr[dirs], lam_f, lam_b, np.exp(-lam_f), curve).astype(
        np.float64
    )
    radiance = math.cos(theta_i) * np.einsum("dq,dqxc->dxc", w_y, out.reshape(len(wr), n_depth, 6, 3))
    rho_i = np.interp(theta_i, ts.tables.theta, ts.tables.rho_max[0])
    result = np.zeros((2, 2, 3))
    for side, mask in ((0, wr[:, 2] > 0), (1, wr[:, 2] < 0)):
        flux = np.einsum("d,dxc->xc", (solid * mu_r)[mask], radiance[mask]) / wi[2]
        result[side, 0] = flux[:4].sum(axis=0) / rho_i
        result[side, 1] = flux[4:].sum(axis=0)
    return result


def random_states(k, seed=0):
    rng = np.random.default_rng(seed)
    wi, wr = rng.normal(size=(k, 3)), rng.normal(size=(k, 3))
    n_front = np.where(rng.uniform(size=k) < 0.3, 0.0, rng.uniform(0, 40, k))
    n_behind = rng.uniform(0, 40, k)
    return wi, wr, n_front, n_behind, np.exp(-n_front)


@pytest.fixture(scope="module")
def backward():
    return Transport(td.artist_row(), td.artist_row())


# --- the slab: against the independent Monte Carlo ------------------------------------


# Measured (bench_ms.py --section slab: 2e5 MC photons, tables at the default 1500 photons
# per inclination and slab, deterministic): depth 2, light +20°/60°, transport/MC of the
# multiple scattering (R G B, top and bottom) 1.04-1.29 for af(0) = 0.30 and 1.01-1.11 for
# af(0) = 0.74; dual scattering 0.14-0.27 and 0.90-1.23. Not the 5 % issue 9 asks for: the
# canonical slab is lit normally in azimuth, this one at 60° (1.00-1.09 at 90°, bench
# --section slab). Bounds: the measured range ± the MC's own noise at 1e5 photons (~1-2 %).
@pytest.mark.parametrize("tt_scale, lo, hi", [(0.25, 1.0, 1.33), (4.0, 0.97, 1.15)])
def test_slab_transport_against_monte_carlo(tt_scale, lo, hi):
    row = td.forward_row()
    row[L.TT_SCALE] = tt_scale
    scene = td.slab_scene(row)
    ts = TransportScene(scene)
    wi = td.direction(D(20), D(60))
    mc = td.monte_carlo_energy(scene, wi, 2.0, 100_000, seed=1)
    tr = transport_slab_energy(ts, wi, 2.0)
    np.testing.assert_allclose(tr[:, 0], mc[:, 0], rtol=0.04)  # direct: the same physics, MC noise
    ratio = tr[:, 1] / mc[:, 1]
    assert np.all(ratio > lo) and np.all(ratio < hi), ratio
    # dual scattering on the same slab, for the record of what the transport fixes
    ds = td.dual_scattering_energy(scene, wi, 2.0)[:, 1] / mc[:, 1]
    assert np.abs(np.log(ratio)).max() < np.abs(np.log(ds)).max()


# --- the existing guarantees --------------------------------------------------------


@pytest.mark.parametrize("k", [4.0, 0.05])
def test_multiple_scattering_invariant_to_overall_scale(k, backward):
    wi, wr, nf, nb, dfr = random_states(3000, seed=4)
    ref = backward.shade(wi, wr, nf, nb, dfr)
    scaled = Transport(td.artist_row(), td.scale_all_lobes(td.artist_row(), k))
    out = scaled.shade(wi, wr, nf, nb, dfr)
    assert ref[:, 4:].max() > 0.01
    # the normalized function is the same up to rounding, so the photons take the same paths
    np.testing.assert_allclose(out[:, 4:], ref[:, 4:], rtol=1e-4, atol=1e-6 * ref[:, 4:].max())
    np.testing.assert_array_equal(out[:, :4], ref[:, :4])


def test_unlinked_multiple_scattering_ignores_single_set(backward):
    wi, wr, nf, nb, dfr = random_states(500, seed=5)
    ref = backward.shade(wi, wr, nf, nb, dfr)
    for column in range(L.SINGLE_SIZE):
        edited = backward.scene.single.copy()
        edited[0, column] = edited[0, column] * 1.5 + 0.05
        out = backward.shade(wi, wr, nf, nb, dfr, single=edited)
        assert np.array_equal(out[:, 4:], ref[:, 4:]), column
        assert not np.array_equal(out[:, :4], ref[:, :4]), column


@pytest.mark.parametrize("name, row", list(td.supernatural_rows()))
def test_supernatural_settings_stay_finite_and_bounded(name, row):
    t = Transport(td.artist_row(), row)
    assert np.all(np.isfinite(t.tables.radiance)) and np.all(t.tables.radiance >= 0)
    assert np.all(np.isfinite(t.tables.center))
    wi, wr, nf, nb, dfr = random_states(3000, seed=6)
    out = t.shade(wi, wr, nf, nb, dfr)
    assert np.all(np.isfinite(out)) and np.all(out >= 0)
    # neither explodes nor vanishes: the multiple scattering a fiber 2 free paths deep in a
    # slab 4 thick sends out, per unit irradiance (brightest channel; the normalized set
    # has albedo 1 there), integrated over the view sphere. Measured 0.99-2.1 for every row
    # but the pole-pinned one (offsets ±90°, roughness 0): at θi = −1.2 its normalized
    # function is f′s / ρ with ρ = 6e-105 and reads 19.9; at θi = 0 and 0.7 ρ is exactly 0,
    # the set scatters nothing (the path tracer's normalized function is 0 there too).
    for theta_i in (-1.2, 0.0, 0.7):
        flux = view_integral(t, theta_i, 2.0, 2.0)[4:].sum(axis=0).max()
        rho = np.interp(theta_i, t.scene.tables.theta, t.scene.tables.rho_max[0])
        if rho == 0.0:
            assert flux == 0.0, (theta_i, flux)
        else:
            assert 0.5 < flux < 25.0, (theta_i, flux)


def view_integral(t, theta_i, n_front, n_behind, n_r=181, n_phi=72):
    """∫ components cos θr dωr over the sphere (dω = cos θr dθr dφ), light in the x-y plane."""
    theta_r = -math.pi / 2 + (np.arange(n_r) + 0.5) * math.pi / n_r
    phi = (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    tr, ph = np.meshgrid(theta_r, phi, indexing="ij")
    wr = np.stack([np.sin(tr), np.cos(tr) * np.cos(ph), np.cos(tr) * np.sin(ph)], axis=-1).reshape(-1, 3)
    wi = td.direction(theta_i, 0.0)
    out = t.shade(np.tile(wi, (len(wr), 1)), wr, n_front, n_behind, 0.0).astype(np.float64)
    w = (np.cos(tr) ** 2).reshape(-1) * (math.pi / n_r) * (2 * math.pi / n_phi)
    return np.einsum("k,kxc->xc", w, out)


def test_volume_diffuse_scale_zero_removes_only_it():
    wi, wr, nf, nb, dfr = random_states(2000, seed=7)
    ms = td.ms_row()
    ref = Transport(td.artist_row(), ms=ms).shade(wi, wr, nf, nb, dfr)
    ms[L.VD_SCALE] = 0.0
    out = Transport(td.artist_row(), ms=ms).shade(wi, wr, nf, nb, dfr)
    assert np.all(out[:, 4] == 0) and ref[:, 4].max() > 0
    np.testing.assert_array_equal(np.delete(out, 4, axis=1), np.delete(ref, 4, axis=1))


def test_colors_and_scales_act_on_their_component_only():
    wi, wr, nf, nb, dfr = random_states(2000, seed=8)
    ms = td.ms_row()
    ref = Transport(td.artist_row(), ms=ms).shade(wi, wr, nf, nb, dfr).astype(np.float64)
    ms[L.VD_COLOR : L.VD_COLOR + 3] = (0.5, 1.0, 2.0)
    ms[L.VT_COLOR : L.VT_COLOR + 3] = (2.0, 0.25, 1.0)
    ms[L.VT_SCALE] = 3.0
    out = Transport(td.artist_row(), ms=ms).shade(wi, wr, nf, nb, dfr).astype(np.float64)
    np.testing.assert_allclose(out[:, 4], ref[:, 4] * (0.5, 1.0, 2.0), rtol=1e-6, atol=1e-12)
    np.testing.assert_allclose(out[:, 5], ref[:, 5] * np.array((2.0, 0.25, 1.0)) * 3.0, rtol=1e-6, atol=1e-12)
    np.testing.assert_array_equal(out[:, :4], ref[:, :4])


def _theta_r_profile(t, theta_i, n_front, n_behind):
    theta_r = np.linspace(-math.pi / 2 + 1e-3, math.pi / 2 - 1e-3, 2001)
    wr = np.stack([td.direction(x, D(20)) for x in theta_r])
    out = t.shade(np.tile(td.direction(theta_i, 0.0), (len(wr), 1)), wr, n_front, n_behind, 0.0)
    return theta_r, out.astype(np.float64)


# mean_tol: widening pushes flux past the poles unevenly, which moves the mean a little
# (measured −2.0° at ×1.6).
@pytest.mark.parametrize(
    "offset, width, mean_tol", [(D(8), 1.0, D(1.5)), (0.0, 1.6, D(3)), (D(-6), 0.7, D(1.5))]
)
def test_volume_diffuse_offset_and_roughness_move_and_widen_only_it(offset, width, mean_tol):
    ms = td.ms_row()
    theta_i = D(15)
    before_t = Transport(td.artist_row(), ms=ms.copy())
    ms[L.VD_OFFSET], ms[L.VD_ROUGHNESS] = offset, width
    after_t = Transport(td.artist_row(), ms=ms.copy())
    theta_r, before = _theta_r_profile(before_t, theta_i, 3.0, 6.0)
    _, after = _theta_r_profile(after_t, theta_i, 3.0, 6.0)
    np.testing.assert_array_equal(np.delete(after, 4, axis=1), np.delete(before, 4, axis=1))
    cos2 = np.cos(theta_r) ** 2  # flux = radiance · cos²θr dθr dφ (the hair measure)
    for c in range(3):
        b, a = before[:, 4, c] * cos2, after[:, 4, c] * cos2
        mean_b = np.sum(theta_r * b) / b.sum()
        mean_a = np.sum(theta_r * a) / a.sum()
        # the offset moves θh by sB, i.e. θr by 2 sB (as the dual-scattering lobe's centre)
        assert mean_a - mean_b == pytest.approx(2 * offset, abs=mean_tol), c
        sd_b = math.sqrt(np.sum((theta_r - mean_b) ** 2 * b) / b.sum())
        sd_a = math.sqrt(np.sum((theta_r - mean_a) ** 2 * a) / a.sum())
        # the flux profile of multiple backscatter is broad (it spans most of θr): narrowing
        # is exact, widening is limited by the poles (measured ×1.33 for wB = 1.6)
        if width <= 1.0:
            assert sd_a / sd_b == pytest.approx(width, rel=0.12), c
        else:
            assert 1.0 + 0.4 * (width - 1.0) < sd_a / sd_b < 1.05 * width, c
        # at the same energy up to what is pushed past a pole: the profile is remapped,
        # not rescaled
        if width <= 1.0:
            assert a.sum() / b.sum() == pytest.approx(1.0, rel=0.12), c
        else:
            assert 0.6 < a.sum() / b.sum() < 1.05, c


def test_disabled_curves_get_only_direct_components(backward):
    wi, wr, nf, nb, dfr = random_states(200, seed=9)
    k = len(wi)
    s = backward.scene
    off = np.full(1, -1, np.int32)
    out = ms_transport.shade(
        wi,
        wr,
        np.broadcast_to(td.X_AXIS, (k, 3)),
        np.zeros(k, np.int32),
        s.single,
        s.ms,
        off,
        backward.tables,
        nf,
        nb,
        dfr,
        3,
    )
    assert np.all(out[:, 4:] == 0) and out[:, :4].max() > 0


# --- the renderer ---------------------------------------------------------------------


def _render(stage, ms, spp=4, **kw):
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    with RenderSession(
        stage, RenderOptions(spp=spp, resolution=(32, 32), validate=False, ms=ms, shadows="exact", **kw)
    ) as session:
        return session.render(), session.prepared


def test_render_with_transport_sums_to_beauty_and_dual_builds_no_transport():
    stage = build_sheet_stage(n_curves=12, resolution=(32, 32), bend=0.6)
    images, prepared = _render(stage, "transport")
    names = (
        "specular",
        "transmission",
        "subspecular",
        "glints",
        "volumeDiffuse",
        "volumeTransmission",
        "diffuse",
    )
    total = sum(images[n][..., :3].astype(np.float64) for n in names if n in images)
    np.testing.assert_allclose(images["beauty"][..., :3], total, rtol=1e-5, atol=1e-6)
    assert prepared.ms_tables is not None and images["volumeDiffuse"][..., :3].sum() > 0
    _, prepared = _render(stage, "dual")
    assert prepared.ms_tables is None and prepared.ms_lines is None


def test_bad_ms_option_is_refused():
    from usdhair.rendering.options import RenderOptions

    with pytest.raises(ValueError, match="ms must be one of"):
        RenderOptions(ms="zinke")


def _small_groom(tt_factor):
    return build_small_groom(tt_factor, black_head=True)  # neither estimator has mesh bounce light


# Measured on this groom (300 strands, 24², front light, black head; path 2 × 48 spp, 64
# bounces; transport and dual 8 spp), volumeDiffuse + volumeTransmission over the image:
# backward look (Transmission × 0.12) transport/path 1.66, dual/path 0.47; the groom's own
# look transport 1.10, dual 1.52; the path reference's own noise 3-5 % (two seeds). The
# transport over-predicts a backward look on hair (the slab's brightest-channel excess,
# larger on a groom; docs/multiple_scattering.md): the bounds are the measured value ± 3×
# that noise, and the transport must stay closer to the path tracer than dual scattering.
@pytest.mark.parametrize("tt_factor, lo, hi", [(0.12, 1.4, 1.95), (1.0, 0.98, 1.22)])
def test_small_groom_multiple_scattering_against_path_tracer(tt_factor, lo, hi):
    from usdhair.integrators import path as pathtrace
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    stage = _small_groom(tt_factor)
    energy = {}
    with RenderSession(
        stage, RenderOptions(spp=8, resolution=(24, 24), validate=False, shadows="exact", ms="transport")
    ) as session:
        for seed in (0, 1):
            session.options.seed = seed
            images = session.render(pathtrace.PathIntegrator(pathtrace.PathOptions(max_bounces=64)), spp=48)
            energy.setdefault("path", []).append(
                sum(
                    images[n][..., :3].astype(np.float64).sum()
                    for n in ("volumeDiffuse", "volumeTransmission")
                )
            )
        images = session.render()
        energy["transport"] = sum(
            images[n][..., :3].astype(np.float64).sum() for n in ("volumeDiffuse", "volumeTransmission")
        )
        session.options.ms = "dual"
        session.invalidate(geometry=False)
        images = session.render()
        energy["dual"] = sum(
            images[n][..., :3].astype(np.float64).sum() for n in ("volumeDiffuse", "volumeTransmission")
        )
    path = np.mean(energy["path"])
    noise = abs(energy["path"][0] - energy["path"][1]) / (2 * path)
    ratio, dual_ratio = energy["transport"] / path, energy["dual"] / path
    print(f"tt x{tt_factor}: transport/path {ratio:.3f}, dual/path {dual_ratio:.3f}, path noise {noise:.3f}")
    assert lo < ratio < hi, (ratio, dual_ratio, noise)
    assert abs(math.log(ratio)) < abs(math.log(dual_ratio)), (ratio, dual_ratio)
