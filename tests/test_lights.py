"""Light sampling: irradiance estimates against closed forms (UsdLux units)."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from usdhair.rendering import lights as L


def light(kind, to_world=None, radiance=(1.0, 1.0, 1.0), **kw):
    fields = dict(
        kind=kind,
        to_world=np.eye(4) if to_world is None else to_world,
        radiance=radiance,
        angle=0.0,
        normalize=False,
        radius=0.0,
        width=0.0,
        height=0.0,
        texture_file=None,
        prim_path=f"/{kind}",
    )
    fields.update(kw)
    return SimpleNamespace(**fields)


def translate(z):
    m = np.eye(4)
    m[2, 3] = z
    return m


def irradiance(table, index, n=400_000, seed=3, normal=(0.0, 0.0, 1.0)):
    """E at the origin on a plane with the given normal, estimated from light samples."""
    rng = np.random.default_rng(seed)
    points = np.zeros((n, 3), np.float32)
    wi, dist, weight = L.sample_light(table, index, points, rng.random((n, 2)))
    cos = np.maximum(wi @ np.asarray(normal, np.float32), 0.0)
    return float((weight[:, 0] * cos).mean()), wi, dist


def test_distant_light_units():
    half = math.radians(0.53) / 2
    solid = 2 * math.pi * (1 - math.cos(half))
    table = L.build_light_table(
        [
            light("distant", radiance=(50000.0,) * 3, angle=0.53),
            light("distant", radiance=(2.0,) * 3, angle=0.53, normalize=True),
            light("distant", radiance=(3.0,) * 3, angle=0.0),
        ]
    )
    e, wi, dist = irradiance(table, 0, n=20000)
    assert e == pytest.approx(50000 * solid, rel=1e-3)  # ~3.36: the fallback sun
    assert np.all(wi @ np.array([0, 0, 1.0]) >= math.cos(half) - 1e-6)  # inside the cone
    assert np.all(dist > 1e29)
    assert irradiance(table, 1, n=20000)[0] == pytest.approx(2.0, rel=1e-3)
    e_delta, wi_delta, _ = irradiance(table, 2, n=100)
    assert e_delta == pytest.approx(3.0, rel=1e-6)
    np.testing.assert_allclose(wi_delta, np.tile([0, 0, 1.0], (100, 1)), atol=1e-7)


def test_sphere_light_irradiance_closed_form():
    r, d = 0.5, 2.0
    table = L.build_light_table(
        [light("sphere", translate(d), radius=r), light("sphere", translate(d), radius=r, normalize=True)]
    )
    expected = math.pi * (r / d) ** 2  # E of a uniform sphere of radiance 1, facing it
    e, wi, dist = irradiance(table, 0)
    assert e == pytest.approx(expected, rel=5e-3)
    assert np.all(dist >= d - r - 1e-5) and np.all(dist <= d + 1e-5)
    e_norm, _, _ = irradiance(table, 1)
    assert e_norm == pytest.approx(expected / (4 * math.pi * r * r), rel=5e-3)


def test_rect_light_is_one_sided_and_matches_small_source_limit():
    d, side = 3.0, 0.05
    table = L.build_light_table([light("rect", translate(d), width=side, height=side)])
    e, _, _ = irradiance(table, 0)
    assert e == pytest.approx(side * side / (d * d), rel=1e-3)
    below = L.build_light_table([light("rect", translate(-d), width=side, height=side)])
    assert irradiance(below, 0, n=1000)[0] == 0.0  # the point is behind the emitting side


def test_disk_light_normalize_divides_by_world_area():
    m = translate(2.0)
    m[:3, :3] *= 2.0  # scaled: world radius doubles
    raw = L.build_light_table([light("disk", m, radius=0.05)])
    norm = L.build_light_table([light("disk", m, radius=0.05, normalize=True)])
    area = math.pi * (0.05 * 2) ** 2
    assert irradiance(norm, 0)[0] == pytest.approx(irradiance(raw, 0)[0] / area, rel=1e-6)
    assert irradiance(raw, 0)[0] == pytest.approx(area / 4.0, rel=5e-3)


def test_constant_dome_gives_pi_on_a_plane():
    table = L.build_light_table([light("dome", radiance=(0.5, 1.0, 2.0))])
    e, _, _ = irradiance(table, 0)
    assert e == pytest.approx(0.5 * math.pi, rel=1e-2)


def test_textured_dome_importance_sampling_is_unbiased_and_follows_the_latlong_convention():
    rng = np.random.default_rng(0)
    h, w = 16, 32
    tex = (rng.random((h, w, 3)) ** 4).astype(np.float32)
    tex[4, 24] = 500.0  # a sun: row 4 -> latitude pi/2 - pi*4.5/16, column 24 -> longitude
    table = L.build_light_table([light("dome", texture_file="sky.exr")], textures={"sky.exr": tex})
    # Reference: sum over texels of L * cos * solid angle on a +Y facing plane.
    lat = np.pi * (0.5 - (np.arange(h) + 0.5) / h)
    lon = np.pi * (1 - 2 * (np.arange(w) + 0.5) / w)
    dirs_y = np.sin(lat)[:, None] * np.ones(w)[None, :]
    solid = (2 * np.pi / w) * (np.pi / h) * np.cos(lat)[:, None]
    expected = float((tex[..., 0] * np.maximum(dirs_y, 0) * solid).sum())
    e, wi, _ = irradiance(table, 0, normal=(0.0, 1.0, 0.0))
    assert e == pytest.approx(expected, rel=2e-2)
    # The brightest texel is sampled most, and lies where the OpenEXR convention puts it.
    lat_s, lon_s = lat[4], lon[24]
    sun = np.array([math.cos(lat_s) * math.sin(lon_s), math.sin(lat_s), math.cos(lat_s) * math.cos(lon_s)])
    assert np.mean(wi @ sun > 0.99) > 0.3


# --- the light pdf and emission along a ray (multiple importance sampling) ---------------------
def rotate_x(angle, z=0.0):
    m = np.eye(4)
    c, s = math.cos(angle), math.sin(angle)
    m[1:3, 1:3] = [[c, -s], [s, c]]
    m[2, 3] = z
    return m


def sphere_grid(n_theta, n_phi):
    """Midpoint grid over the sphere in (cos θ, φ): equal solid angle 4π / (n_theta n_phi) per cell."""
    z = 1.0 - 2.0 * (np.arange(n_theta) + 0.5) / n_theta
    phi = 2 * math.pi * (np.arange(n_phi) + 0.5) / n_phi
    zz, pp = np.meshgrid(z, phi, indexing="ij")
    r = np.sqrt(1 - zz**2)
    dirs = np.stack([r * np.cos(pp), r * np.sin(pp), zz], axis=-1).reshape(-1, 3)
    return dirs, 4 * math.pi / (n_theta * n_phi)


def cell_of(dirs, n_theta, n_phi):
    i = np.clip(((1.0 - dirs[:, 2]) / 2.0 * n_theta).astype(int), 0, n_theta - 1)
    j = np.clip(
        (np.mod(np.arctan2(dirs[:, 1], dirs[:, 0]), 2 * math.pi) / (2 * math.pi) * n_phi).astype(int),
        0,
        n_phi - 1,
    )
    return i * n_phi + j


def mis_tables():
    tilt = rotate_x(0.4, z=1.5)
    tilt[0, 3] = 0.3
    scaled = tilt.copy()
    scaled[:3, :3] *= 1.5
    rng = np.random.default_rng(7)
    tex = (rng.random((12, 24, 3)) ** 3).astype(np.float32)
    tex[3, 5] = 80.0
    return {
        "sphere": L.build_light_table([light("sphere", translate(1.5), radius=0.6)]),
        "rect": L.build_light_table([light("rect", tilt, width=1.2, height=0.7)]),
        "disk": L.build_light_table([light("disk", scaled, radius=0.5)]),
        "distant": L.build_light_table([light("distant", rotate_x(0.3), angle=25.0)]),
        "dome": L.build_light_table([light("dome")]),
        "dome_texture": L.build_light_table(
            [light("dome", rotate_x(0.7), texture_file="t.exr")], textures={"t.exr": tex}
        ),
    }


@pytest.mark.parametrize("name", ["sphere", "rect", "disk", "distant", "dome", "dome_texture"])
def test_light_pdf_integrates_to_one_and_matches_the_samplers_histogram(name):
    table = mis_tables()[name]
    origin = np.array([[0.05, -0.1, 0.0]])
    dirs, d_omega = sphere_grid(1200, 2400)
    pdf = L.pdf_light(table, 0, np.repeat(origin, len(dirs), axis=0), dirs)
    assert np.all(pdf >= 0)
    assert pdf.sum() * d_omega == pytest.approx(1.0, abs=4e-3)
    # Histogram of sampled directions on a coarse grid against ∫ pdf over each cell.
    nt, nphi = 24, 48
    expected = np.bincount(cell_of(dirs, nt, nphi), weights=pdf * d_omega, minlength=nt * nphi)
    n = 200_000
    wi, _, weight = L.sample_light(
        table, 0, np.repeat(origin, n, axis=0).astype(np.float32), np.random.default_rng(1).random((n, 2))
    )
    ok = np.any(weight > 0, axis=1)
    observed = np.bincount(cell_of(wi[ok].astype(np.float64), nt, nphi), minlength=nt * nphi) / n
    sigma = np.sqrt(expected * (1 - expected) / n)
    assert np.all(np.abs(observed - expected) < 5 * sigma + 2e-3 * expected + 2e-5), np.max(
        np.abs(observed - expected) - 5 * sigma
    )


@pytest.mark.parametrize("name", ["sphere", "rect", "disk", "distant", "dome", "dome_texture"])
def test_a_ray_toward_a_light_sample_sees_its_radiance_at_its_distance(name):
    table = mis_tables()[name]
    n = 5000
    points = np.repeat([[0.05, -0.1, 0.0]], n, axis=0)
    wi, dist, weight = L.sample_light(
        table, 0, points.astype(np.float32), np.random.default_rng(2).random((n, 2))
    )
    ok = np.any(weight > 0, axis=1)
    le, hit_dist, pdf = L.intersect_light(table, 0, points[ok], wi[ok].astype(np.float64))
    assert np.all(pdf > 0)
    np.testing.assert_allclose(le / pdf[:, None], weight[ok], rtol=2e-3)  # weight = Le / pdf
    np.testing.assert_allclose(hit_dist, np.minimum(dist[ok], 1e30), rtol=1e-3)
    np.testing.assert_allclose(L.light_emission(table, 0, points[ok], wi[ok]), le)


def test_light_pdf_is_zero_off_the_light_behind_it_and_for_delta_lights():
    lights = [
        light("rect", translate(2.0), width=1.0, height=1.0),
        light("distant", angle=0.0),
        light("sphere", translate(2.0), radius=0.5),
        light("distant", angle=1.0),
        light("distant", angle=5.0),
    ]
    table = L.build_light_table(lights)
    up, side = np.array([[0.0, 0.0, 1.0]]), np.array([[1.0, 0.0, 0.0]])
    here = np.zeros((1, 3))
    assert L.pdf_light(table, 0, here, up)[0] == pytest.approx(4.0)  # d² / (A cos) = 4 / 1
    assert L.pdf_light(table, 0, here, side)[0] == 0.0
    assert L.pdf_light(table, 0, np.array([[0.0, 0.0, 3.0]]), -up)[0] == 0.0  # the back side emits nothing
    assert L.pdf_light(table, 1, here, up)[0] == 0.0  # delta distant light
    assert L.pdf_light(table, 2, np.array([[0.0, 0.0, 2.1]]), up)[0] == 0.0  # inside the sphere
    le, dist, _ = L.intersect_light(table, 2, here, up)
    assert dist[0] == pytest.approx(1.5) and le[0, 0] == 1.0
    assert [L.mis_eligible(table, i) for i in range(5)] == [True, False, True, False, True]


def test_truncated_dome_texture_is_an_error_not_black_rows(tmp_path):
    import OpenImageIO as oiio

    from usdhair.errors import SceneError
    from usdhair.rendering.lights import load_texture

    path = tmp_path / "env.exr"
    image = oiio.ImageBuf(oiio.ImageSpec(64, 32, 3, oiio.FLOAT))
    oiio.ImageBufAlgo.fill(image, (0.5, 0.25, 1.0))
    assert image.write(str(path))
    assert load_texture(str(path)).mean() > 0.5
    data = path.read_bytes()
    path.write_bytes(data[: len(data) * 2 // 3])
    with pytest.raises(SceneError, match="env.exr"):
        load_texture(str(path))


def test_a_scaled_dome_keeps_only_its_rotation():
    # Non-uniform scale on a dome used to warp directions without the Jacobian: light
    # sampling and emission along rays (the two halves of MIS) then integrated to different
    # irradiance (review: +37 % in a render). Only the rotation may count.
    rng = np.random.default_rng(2)
    tex = (rng.random((12, 24, 3)) ** 3).astype(np.float32)
    turn = rotate_x(0.6)
    warped = turn.copy()
    warped[:3, :3] = turn[:3, :3] @ np.diag([1.0, 3.0, 1.0])
    point = np.zeros((1, 3))
    dirs, cell = sphere_grid(360, 720)
    values = []
    for m in (turn, warped):
        table = L.build_light_table([light("dome", m, texture_file="sky.exr")], textures={"sky.exr": tex})
        e_nee, _, _ = irradiance(table, 0, normal=(0.0, 1.0, 0.0), n=200_000)
        le = L.light_emission(table, 0, np.repeat(point, len(dirs), 0), dirs)[:, 0]
        e_rays = float((le * np.maximum(dirs[:, 1], 0.0)).sum() * cell)
        assert e_nee == pytest.approx(e_rays, rel=2e-2)
        values.append(e_rays)
    assert values[1] == pytest.approx(values[0], rel=1e-3)


@pytest.mark.parametrize("normalize", [False, True])
def test_tiny_sphere_lights_are_continuous_across_the_point_threshold(normalize):
    # Around radius = 1e-7 · distance the sampler switches to a point branch; the
    # irradiance must not jump there (it did by 1e13, review).
    values = []
    for radius in (1.01e-7, 0.99e-7):
        table = L.build_light_table([light("sphere", translate(1.0), radius=radius, normalize=normalize)])
        values.append(irradiance(table, 0, n=2000)[0])
    assert values[1] == pytest.approx(values[0], rel=1e-2)
