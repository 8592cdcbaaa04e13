"""The photon estimators of multiple scattering (``--ms photons``, ``--ms splat``):
agreement with the path tracer on a small groom, and the artist guarantees
(docs/multiple_scattering.md)."""

import numpy as np
import pytest
from conftest import build_sheet_stage, build_small_groom

MS_AOVS = ("volumeDiffuse", "volumeTransmission")
OTHER_AOVS = ("specular", "transmission", "subspecular", "glints", "diffuse")


def _render(stage, ms="photons", spp=2, resolution=(32, 32), **kw):
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=spp, resolution=resolution, validate=False, ms=ms, shadows="exact", **kw)
    with RenderSession(stage, options) as session:
        return session.render()


def _energy(images, names=MS_AOVS):
    return sum(float(images[n][..., :3].astype(np.float64).sum()) for n in names)


def _sheet(**look):
    return build_sheet_stage(n_curves=40, spacing=0.03, resolution=(32, 32), bend=0.6, look=look or None)


def test_photons_sum_to_beauty_and_bring_both_components():
    for ms in ("photons", "splat"):
        images = _render(_sheet(), ms=ms)
        names = MS_AOVS + OTHER_AOVS
        total = sum(images[n][..., :3].astype(np.float64) for n in names if n in images)
        np.testing.assert_allclose(images["beauty"][..., :3], total, rtol=1e-5, atol=1e-6)
        for name in MS_AOVS:
            assert images[name].sum() > 0, (ms, name)
            assert np.all(np.isfinite(images[name])) and images[name].min() >= 0


def test_photons_replace_dual_scattering_only_in_the_multiple_scattering():
    dual = _render(_sheet(), ms="dual")
    photons = _render(_sheet(), ms="photons")
    for name in ("specular", "transmission", "subspecular", "glints"):
        np.testing.assert_array_equal(dual[name], photons[name])
    assert not np.array_equal(dual["volumeDiffuse"], photons["volumeDiffuse"])


def test_volume_diffuse_scale_zero_removes_only_it():
    base = _render(_sheet())
    off = _render(_sheet(**{"hair:volumeDiffuse:scale": 0.0}))
    assert base["volumeDiffuse"].sum() > 0 and off["volumeDiffuse"].max() == 0
    for name in ("volumeTransmission",) + OTHER_AOVS:
        np.testing.assert_array_equal(base[name], off[name])


def test_colors_and_scales_act_on_their_component_only():
    base = _render(_sheet())
    edited = _render(
        _sheet(
            **{
                "hair:volumeTransmission:scale": 0.5,
                "hair:volumeDiffuse:color": (0.25, 0.5, 1.0),
            }
        )
    )
    np.testing.assert_allclose(
        edited["volumeTransmission"], 0.5 * base["volumeTransmission"], rtol=1e-5, atol=1e-7
    )
    for c, k in enumerate((0.25, 0.5, 1.0)):
        np.testing.assert_allclose(
            edited["volumeDiffuse"][..., c], k * base["volumeDiffuse"][..., c], rtol=1e-5, atol=1e-7
        )
    for name in OTHER_AOVS:
        np.testing.assert_array_equal(base[name], edited[name])


@pytest.mark.parametrize("offset, width", [(0.15, 1.0), (0.0, 2.0)])
def test_volume_diffuse_offset_and_roughness_change_only_it(offset, width):
    base = _render(_sheet(), spp=4)
    edited = _render(
        _sheet(**{"hair:volumeDiffuse:angularOffset": offset, "hair:volumeDiffuse:roughness": width}), spp=4
    )
    for name in ("volumeTransmission",) + OTHER_AOVS:
        np.testing.assert_array_equal(base[name], edited[name])
    assert not np.array_equal(base["volumeDiffuse"], edited["volumeDiffuse"])
    ratio = edited["volumeDiffuse"].sum() / base["volumeDiffuse"].sum()
    assert 0.6 < ratio < 1.4, ratio  # moved or widened, about the same energy


def _camera_profile(offset, width, theta_i=0.3):
    """The final gather's camera-vertex volumeDiffuse weight over θr at φ = 0 (backward)."""
    from usdhair.integrators import final_gather
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession
    from usdhair.shading import layout as L

    with RenderSession(_sheet(), RenderOptions(spp=1, resolution=(8, 8), validate=False)) as session:
        session.render()
        data = session.prepared.shading.get("dual")
    ms = np.array(data.ms, np.float64)
    ms[:, L.VD_OFFSET] = offset
    ms[:, L.VD_ROUGHNESS] = width
    theta_r = np.linspace(-1.5, 1.5, 601)
    n = len(theta_r)
    tangent = np.tile([0.0, 1.0, 0.0], (n, 1))
    wi = np.tile([np.cos(theta_i), np.sin(theta_i), 0.0], (n, 1))
    wr = np.stack([np.cos(theta_r), np.sin(theta_r), np.zeros(n)], axis=1)
    out_d, out_t = np.zeros((n, 3)), np.zeros((n, 3))
    curve = np.zeros(n, np.int64)
    final_gather.camera_weights(
        data.set_rows, data.rho, data.curve_set, ms, curve, wi, wr, tangent, np.ones(n), out_d, out_t
    )
    return theta_r, out_d.max(axis=1), out_t.max(axis=1)


def _moments(x, w):
    mean = float((x * w).sum() / w.sum())
    return mean, float(np.sqrt((w * (x - mean) ** 2).sum() / w.sum()))


def test_volume_diffuse_offset_moves_and_roughness_widens_the_backscatter():
    theta, base, base_t = _camera_profile(0.0, 1.0)
    _, moved, moved_t = _camera_profile(0.1, 1.0)
    _, wide, _ = _camera_profile(0.0, 1.5)
    m0, s0 = _moments(theta, base)
    m1, _ = _moments(theta, moved)
    _, s2 = _moments(theta, wide)
    assert m1 - m0 == pytest.approx(0.2, abs=0.03)  # θh by sB: θr by 2 sB
    assert s2 / s0 == pytest.approx(1.5, rel=0.15)
    np.testing.assert_array_equal(base_t, moved_t)  # volumeTransmission untouched


def test_unlinked_set_equal_to_the_single_set_is_bit_identical():
    linked = _render(_sheet())
    look = {"hair:multipleScattering:linked": False}
    from pxr import Usd

    stage = _sheet(**look)
    prim = stage.GetPrimAtPath("/World/Hair")
    for prop in list(prim.GetAttributes()):
        name = prop.GetName()
        if name.startswith("hair:") and not name.startswith("hair:ms:"):
            twin = prim.GetAttribute("hair:ms:" + name[len("hair:") :])
            if twin and twin.IsValid():
                twin.Set(prop.Get(Usd.TimeCode.Default()))
    unlinked = _render(stage)
    for name in MS_AOVS + OTHER_AOVS:
        np.testing.assert_array_equal(linked[name], unlinked[name])


@pytest.mark.parametrize("factor", [4.0, 0.05])
def test_multiple_scattering_invariant_to_the_sets_overall_scale(factor):
    def stage_with(scale):
        stage = _sheet(**{"hair:multipleScattering:linked": False})
        prim = stage.GetPrimAtPath("/World/Hair")
        for lobe in ("specular", "transmission", "subspecular", "glints"):
            attr = prim.GetAttribute(f"hair:ms:{lobe}:scale")
            attr.Set(float(attr.Get()) * scale)
        return stage

    base = _render(stage_with(1.0))
    scaled = _render(stage_with(factor))
    for name in MS_AOVS:
        np.testing.assert_allclose(scaled[name], base[name], rtol=2e-4, atol=1e-6)


@pytest.mark.parametrize(
    "look",
    [
        {"hair:specular:scale": 1e3, "hair:transmission:scale": 1e3, "hair:specular:roughness": 1e-3},
        {"hair:transmission:scale": 0.0, "hair:subspecular:scale": 0.0, "hair:glints:scale": 0.0},
        {
            "hair:specular:angularOffset": 1.5,
            "hair:transmission:spread": 1e-3,
            "hair:volumeDiffuse:roughness": 1e-3,
        },
    ],
)
def test_supernatural_looks_stay_finite_and_bounded(look):
    base = _render(_sheet())
    images = _render(_sheet(**look))
    for name in MS_AOVS:
        assert np.all(np.isfinite(images[name])) and images[name].min() >= 0, name
    # The set is normalized: its multiple scattering can neither explode nor vanish.
    ratio = _energy(images) / _energy(base)
    assert 0.02 < ratio < 10.0, ratio


def _small_groom(tt_factor):
    return build_small_groom(tt_factor)


# Measured on this groom (300 strands, lit head, 24², front light, path 2 × 48 spp with
# 3-4 % noise): photons/path 0.87 (Transmission × 0.12) and 0.94 (its own look), dual
# 0.27 and 0.57. A sparse groom is where the map's blur shows most
# (docs/multiple_scattering.md, "Known bias"): the bound is ±15 %, and closer than dual.
@pytest.mark.parametrize("tt_factor, tolerance", [(0.12, 0.15), (1.0, 0.15)])
def test_small_groom_photons_against_path_tracer(tt_factor, tolerance):
    from usdhair.integrators import path as pathtrace
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    stage = _small_groom(tt_factor)
    energy = {}
    with RenderSession(
        stage,
        RenderOptions(
            spp=8, resolution=(24, 24), validate=False, shadows="exact", ms="photons", ms_photons=100_000
        ),
    ) as session:
        for seed in (0, 1):
            session.options.seed = seed
            images = session.render(pathtrace.PathIntegrator(pathtrace.PathOptions(max_bounces=64)), spp=32)
            energy.setdefault("path", []).append(_energy(images))
            energy.setdefault("photons", []).append(_energy(session.render()))
        session.options.ms = "dual"
        session.invalidate(geometry=False)
        energy["dual"] = _energy(session.render())
    path = np.mean(energy["path"])
    ratio = np.mean(energy["photons"]) / path
    noise = abs(energy["path"][0] - energy["path"][1]) / (2 * path)
    print(
        f"tt x{tt_factor}: photons/path {ratio:.3f}, dual/path {energy['dual'] / path:.3f}, path noise {noise:.3f}"
    )
    assert abs(ratio - 1.0) < tolerance, (ratio, noise)
    assert abs(np.log(ratio)) < abs(np.log(energy["dual"] / path))


def test_physical_model_gets_its_multiple_scattering_from_the_photons():
    """Under the default integrator the physical model had no multiple scattering; the
    photons bring it, from its own fibre function (measured on this groom, 24², path 2 ×
    48 spp: vD+vT photons/path 0.94, the path's own noise 2 %)."""
    from usdhair.integrators import path as pathtrace
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    from pxr import UsdGeom

    stage = _small_groom(1.0)
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves):
            prim.GetAttribute("hair:model").Set("physical")
    with RenderSession(
        stage,
        RenderOptions(
            spp=8, resolution=(24, 24), validate=False, shadows="exact", ms="photons", ms_photons=100_000
        ),
    ) as session:
        path = []
        for seed in (0, 1):
            session.options.seed = seed
            path.append(
                _energy(
                    session.render(pathtrace.PathIntegrator(pathtrace.PathOptions(max_bounces=64)), spp=32)
                )
            )
        photons = _energy(session.render())
        session.options.ms = "dual"
        session.invalidate(geometry=False)
        assert _energy(session.render()) == 0.0  # dual scattering has none for this model
    ratio = photons / np.mean(path)
    print(f"physical: photons/path {ratio:.3f}, path noise {abs(path[0] - path[1]) / sum(path):.3f}")
    assert 0.85 < ratio < 1.15, ratio
