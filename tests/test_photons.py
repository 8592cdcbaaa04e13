"""The photon estimators of multiple scattering (``--ms photons``, ``--ms gather``,
``--ms splat``): agreement with the path tracer on a small groom, and the artist
guarantees (docs/multiple_scattering.md)."""

import numpy as np
import pytest
from conftest import build_sheet_stage, build_small_groom

MS_AOVS = ("volumeDiffuse", "volumeTransmission")
OTHER_AOVS = ("specular", "transmission", "subspecular", "glints", "diffuse")
# The estimators reading the photon map: per strand knot toward the camera (the default)
# and through a one-bounce final gather.
MAP_READERS = ("photons", "gather")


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
    for ms in MAP_READERS + ("splat",):
        images = _render(_sheet(), ms=ms)
        names = MS_AOVS + OTHER_AOVS
        total = sum(images[n][..., :3].astype(np.float64) for n in names if n in images)
        np.testing.assert_allclose(images["beauty"][..., :3], total, rtol=1e-5, atol=1e-6)
        for name in MS_AOVS:
            assert images[name].sum() > 0, (ms, name)
            assert np.all(np.isfinite(images[name])) and images[name].min() >= 0


@pytest.mark.parametrize("ms", MAP_READERS)
def test_photons_replace_dual_scattering_only_in_the_multiple_scattering(ms):
    dual = _render(_sheet(), ms="dual")
    photons = _render(_sheet(), ms=ms)
    for name in ("specular", "transmission", "subspecular", "glints"):
        np.testing.assert_array_equal(dual[name], photons[name])
    assert not np.array_equal(dual["volumeDiffuse"], photons["volumeDiffuse"])


@pytest.mark.parametrize("ms", MAP_READERS)
def test_volume_diffuse_scale_zero_removes_only_it(ms):
    base = _render(_sheet(), ms=ms)
    off = _render(_sheet(**{"hair:volumeDiffuse:scale": 0.0}), ms=ms)
    assert base["volumeDiffuse"].sum() > 0 and off["volumeDiffuse"].max() == 0
    for name in ("volumeTransmission",) + OTHER_AOVS:
        np.testing.assert_array_equal(base[name], off[name])


@pytest.mark.parametrize("ms", MAP_READERS)
def test_a_look_with_no_volume_light_builds_no_photon_map(ms):
    """Hair Volume Diffuse and Transmission both at 0 (scale or colour): nothing to estimate,
    no map, and the same image as with the map (whose volume terms it would zero)."""
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    for look in (
        {"hair:volumeDiffuse:scale": 0.0, "hair:volumeTransmission:scale": 0.0},
        {"hair:volumeDiffuse:color": (0.0, 0.0, 0.0), "hair:volumeTransmission:scale": 0.0},
    ):
        stage = _sheet(**look)
        options = RenderOptions(spp=2, resolution=(32, 32), validate=False, ms=ms, shadows="exact")
        with RenderSession(stage, options) as session:
            dark = session.render()
            assert session.prepared.ms_photon_map is None
        assert dark["volumeDiffuse"].max() == 0 and dark["volumeTransmission"].max() == 0
        lit = _render(_sheet(**{k: v for k, v in look.items() if k.endswith("Transmission:scale")}), ms=ms)
        assert lit["volumeDiffuse"].sum() > 0  # the same sheet with its backscatter on needs the map
        for name in ("specular", "transmission", "subspecular", "glints"):
            np.testing.assert_array_equal(dark[name], lit[name])


@pytest.mark.parametrize("ms", ["photons"])  # the default only (CI time): the gather reads the same map
def test_colors_and_scales_act_on_their_component_only(ms):
    base = _render(_sheet(), ms=ms)
    edited = _render(
        _sheet(
            **{
                "hair:volumeTransmission:scale": 0.5,
                "hair:volumeDiffuse:color": (0.25, 0.5, 1.0),
            }
        ),
        ms=ms,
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


@pytest.mark.parametrize("ms", MAP_READERS)
@pytest.mark.parametrize("offset, width", [(0.15, 1.0), (0.0, 2.0)])
def test_volume_diffuse_offset_and_roughness_change_only_it(offset, width, ms):
    base = _render(_sheet(), spp=4, ms=ms)
    edited = _render(
        _sheet(**{"hair:volumeDiffuse:angularOffset": offset, "hair:volumeDiffuse:roughness": width}),
        spp=4,
        ms=ms,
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


@pytest.mark.parametrize("ms", MAP_READERS)
def test_unlinked_set_equal_to_the_single_set_is_bit_identical(ms):
    linked = _render(_sheet(), ms=ms)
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
    unlinked = _render(stage, ms=ms)
    for name in MS_AOVS + OTHER_AOVS:
        np.testing.assert_array_equal(linked[name], unlinked[name])


@pytest.mark.parametrize("ms", MAP_READERS)
@pytest.mark.parametrize("factor", [4.0, 0.05])
def test_multiple_scattering_invariant_to_the_sets_overall_scale(factor, ms):
    def stage_with(scale):
        stage = _sheet(**{"hair:multipleScattering:linked": False})
        prim = stage.GetPrimAtPath("/World/Hair")
        for lobe in ("specular", "transmission", "subspecular", "glints"):
            attr = prim.GetAttribute(f"hair:ms:{lobe}:scale")
            attr.Set(float(attr.Get()) * scale)
        return stage

    base = _render(stage_with(1.0), ms=ms)
    scaled = _render(stage_with(factor), ms=ms)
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
@pytest.mark.parametrize("ms", ["photons"])  # the default only (CI time): the gather reads the same map
def test_supernatural_looks_stay_finite_and_bounded(look, ms):
    base = _render(_sheet(), ms=ms)
    images = _render(_sheet(**look), ms=ms)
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
@pytest.mark.parametrize("ms", MAP_READERS)
@pytest.mark.parametrize("tt_factor, tolerance", [(0.12, 0.15), (1.0, 0.15)])
def test_small_groom_photons_against_path_tracer(tt_factor, tolerance, ms):
    from usdhair.integrators import path as pathtrace
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    stage = _small_groom(tt_factor)
    energy = {}
    with RenderSession(
        stage,
        RenderOptions(spp=8, resolution=(24, 24), validate=False, shadows="exact", ms=ms, ms_photons=100_000),
    ) as session:
        for seed in (0, 1, 2, 3):
            session.options.seed = seed
            if seed < 2:
                images = session.render(
                    pathtrace.PathIntegrator(pathtrace.PathOptions(max_bounces=64)), spp=32
                )
                energy.setdefault("path", []).append(_energy(images))
            # Four seeds: one gather render's energy varies by ~11 % from seed to seed here
            # (the map's and the gather's noise; 12 seeds measured), two left 8 % in the mean.
            energy.setdefault("photons", []).append(_energy(session.render()))
        session.options.ms = "dual"
        session.invalidate(geometry=False)
        energy["dual"] = _energy(session.render())
    path = np.mean(energy["path"])
    ratio = np.mean(energy["photons"]) / path
    noise = abs(energy["path"][0] - energy["path"][1]) / (2 * path)
    print(
        f"tt x{tt_factor}: {ms}/path {ratio:.3f}, dual/path {energy['dual'] / path:.3f}, path noise {noise:.3f}"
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


def _knot_profile(offset, width, theta_i=0.3):
    """volumeDiffuse of one knot (tangent +y) lit by one backward photon record from θi,
    over the camera's θr at φ = 0 (orthographic views), through ``knot_radiance``."""
    from types import SimpleNamespace

    from usdhair.embree.shadows import CurveKnots
    from usdhair.integrators.knot_radiance import KnotRadiance
    from usdhair.integrators.photon_map import PhotonMap
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession
    from usdhair.shading import layout as L

    with RenderSession(
        _sheet(), RenderOptions(spp=1, resolution=(8, 8), validate=False, ms="dual")
    ) as session:
        session.render()
        data = session.prepared.shading.get("dual")
    ms = np.array(data.ms, np.float64)
    ms[:, L.VD_OFFSET] = offset
    ms[:, L.VD_ROUGHNESS] = width
    data = SimpleNamespace(set_rows=data.set_rows, rho=data.rho, curve_set=data.curve_set, ms=ms)
    # One voxel of unit area around the origin holding one record per class.
    grid = np.array([[1.0, 0, 0], [0, 1.0, 0], [0, 0, 1.0], [-0.5, -0.5, -0.5]])
    wi = [np.cos(theta_i), np.sin(theta_i), 0.0]
    photon_map = PhotonMap(
        grid,
        np.array([1, 1, 1]),
        np.array([0, 2]),
        np.array([wi, wi]),
        np.ones((2, 3)),
        np.array([True, False]),
        np.array([False, False]),
        np.ones(1),
        1,
        2,
        0,
    )
    knots = CurveKnots.from_arrays(
        np.zeros((2, 3), np.float32),
        np.tile(np.float32([0, 1, 0]), (2, 1)),
        np.full(2, 0.01, np.float32),
        np.zeros(2, np.int32),
        np.zeros(1, np.int32),
    )
    theta_r = np.linspace(-1.5, 1.5, 301)
    diffuse, transmission = [], []
    for t in theta_r:
        to_world = np.eye(4)
        to_world[:3, 2] = [np.cos(t), np.sin(t), 0.0]  # the camera's +z: toward it
        camera = SimpleNamespace(to_world=to_world, orthographic=True)
        radiance = KnotRadiance(None, [photon_map], data, camera, knots)
        radiance.require(np.zeros(1, np.int64))
        vd, vt = radiance.lookup(np.zeros(1, np.int64), np.array([0.5]))
        diffuse.append(vd.max())
        transmission.append(vt.max())
    return theta_r, np.array(diffuse), np.array(transmission)


def test_knot_radiance_offset_moves_and_roughness_widens_the_backscatter():
    theta, base, base_t = _knot_profile(0.0, 1.0)
    _, moved, moved_t = _knot_profile(0.1, 1.0)
    _, wide, _ = _knot_profile(0.0, 1.5)
    m0, s0 = _moments(theta, base)
    m1, _ = _moments(theta, moved)
    _, s2 = _moments(theta, wide)
    assert base.max() > 0 and base_t.max() > 0
    assert m1 - m0 == pytest.approx(0.2, abs=0.03)  # θh by sB: θr by 2 sB
    assert s2 / s0 == pytest.approx(1.5, rel=0.15)
    np.testing.assert_array_equal(base_t, moved_t)  # volumeTransmission untouched


def test_knot_radiance_is_computed_once_per_camera_and_reused():
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=2, resolution=(32, 32), validate=False, shadows="exact")
    with RenderSession(_sheet(), options) as session:
        first = session.render()
        (_, radiance) = session.prepared.ms_knot_radiance
        computed = radiance.knots_computed
        assert 0 < computed <= len(radiance.knots)
        again = session.render()
        assert session.prepared.ms_knot_radiance[1] is radiance and radiance.knots_computed == computed
        for name in MS_AOVS:
            np.testing.assert_array_equal(first[name], again[name])


def test_knot_radiance_read_in_chunks_is_bit_identical(monkeypatch):
    """The map is read READ_CHUNK knots at a time (its transient memory bounded by it):
    chunks of 7 knots give the knots exactly the values of one chunk of all of them."""
    from usdhair.integrators import knot_radiance
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=1, resolution=(32, 32), validate=False, shadows="exact")
    with RenderSession(_sheet(), options) as session:
        session.render()
        (_, radiance) = session.prepared.ms_knot_radiance
    segments = np.arange(radiance.knots.n_segments)
    values = {}
    for chunk in (7, 1 << 20):
        monkeypatch.setattr(knot_radiance, "READ_CHUNK", chunk)
        fresh = knot_radiance.KnotRadiance(
            None, radiance.maps, radiance.data, _camera_of(radiance), radiance.knots
        )
        fresh.require(segments)
        values[chunk] = fresh.lookup(segments, np.full(len(segments), 0.3))
        assert fresh.knots_computed > 7
    for a, b in zip(values[7], values[1 << 20]):
        assert np.any(a > 0)
        np.testing.assert_array_equal(a, b)


def test_knot_radiance_is_the_per_record_formula_bit_for_bit():
    """A knot's read (its view frame and its set's lobe terms computed once for all its
    records) equals the module doc's sum evaluated record by record with ``fiber_angles``
    and ``artist_norm_eval``, to the last bit."""
    import math

    from usdhair.integrators import knot_radiance
    from usdhair.integrators.final_gather import backscatter_remap
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession
    from usdhair.shading import layout as L
    from usdhair.shading.artist import GLINT_SEED, artist_norm_eval, glint_shift
    from usdhair.shading.frame import fiber_angles, longitudinal_cos

    options = RenderOptions(spp=1, resolution=(32, 32), validate=False, shadows="exact")
    with RenderSession(_sheet(), options) as session:
        session.render()
        (_, radiance) = session.prepared.ms_knot_radiance
    data, photon_map = radiance.data, radiance.maps[0]
    ms = np.ascontiguousarray(data.ms, np.float64)
    knots = np.arange(0, len(radiance.knots), max(1, len(radiance.knots) // 40))
    item = radiance.knots.items(knots)
    position, tangent, _ = (np.ascontiguousarray(a, np.float64) for a in radiance.knots.points(knots))
    m = photon_map
    got_d, got_t = np.zeros((len(knots), 3)), np.zeros((len(knots), 3))
    knot_radiance._knot_kernel(
        *(m.grid, m.dims, m.start, m.inv_area, m.direction, m.flux, m.backward, m.direct),
        *(data.set_rows, data.rho, data.curve_set, ms, item, position, tangent),
        *(radiance.eye, radiance.view, radiance.orthographic, knot_radiance.POOLED_AREA, got_d, got_t),
    )
    voxels, weights, f = np.empty(8, np.int64), np.empty(8), np.empty(3)
    records = 0
    for q, curve in enumerate(item):
        s = data.curve_set[curve]
        if s < 0:  # not a dual-model curve: nothing read
            assert not got_d[q].any() and not got_t[q].any()
            continue
        row, p = ms[curve], data.set_rows[s]
        if radiance.orthographic:
            wo = radiance.view.copy()
        else:
            wo = radiance.eye - position[q]
            wo /= math.sqrt(wo[0] * wo[0] + wo[1] * wo[1] + wo[2] * wo[2])
        n = knot_radiance._trilinear(m.grid, m.dims, m.inv_area, *position[q], voxels, weights)
        shift = glint_shift(curve, GLINT_SEED, p[L.G_VARIATION])
        acc = {True: [0.0] * 3, False: [0.0] * 3}  # backward (volumeDiffuse), forward
        area = 0.0
        for v, w in zip(voxels[:n], weights[:n]):
            area += w / m.inv_area[v]
            scale = w if knot_radiance.POOLED_AREA else w * m.inv_area[v]
            for r in range(m.start[v], m.start[v + 1]):
                if m.direct[r]:
                    continue
                theta_i, theta_r, phi = fiber_angles(m.direction[r], wo, tangent[q])
                cos = longitudinal_cos(m.direction[r], tangent[q]) * scale
                jacobian = 1.0
                if m.backward[r]:
                    _, theta_r, jacobian = backscatter_remap(theta_i, theta_r, row)
                if jacobian == 0.0 or not artist_norm_eval(theta_i, theta_r, phi, p, shift, data.rho, s, f):
                    continue
                records += 1
                for c in range(3):
                    if m.backward[r]:
                        acc[True][c] += f[c] * cos * jacobian * m.flux[r, c]
                    else:
                        acc[False][c] += f[c] * cos * m.flux[r, c]
        norm = 1.0 / area if knot_radiance.POOLED_AREA else 1.0
        for c in range(3):  # before the Hair Volume colours and scales (applied when looked up)
            assert got_d[q, c] == 0.0 + acc[True][c] * norm and got_t[q, c] == 0.0 + acc[False][c] * norm, (
                q,
                c,
            )
    assert records > 100 and got_d.max() > 0 and got_t.max() > 0


def _camera_of(radiance):
    """A camera model with ``radiance``'s eye and view (what KnotRadiance reads of it)."""
    from types import SimpleNamespace

    to_world = np.eye(4)
    to_world[:3, 3] = radiance.eye
    to_world[:3, 2] = radiance.view
    return SimpleNamespace(to_world=to_world, orthographic=radiance.orthographic)
