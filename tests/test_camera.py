"""Camera rays: UsdGeom conventions, aperture conforming, stratified deterministic samples."""

from types import SimpleNamespace

import numpy as np
import pytest

from usdhair.rendering.camera import CameraModel


def camera(projection="perspective", to_world=None, **kw):
    fields = dict(
        to_world=np.eye(4) if to_world is None else to_world,
        projection=projection,
        focal_length=50.0,
        horizontal_aperture=36.0,
        vertical_aperture=24.0,
        horizontal_aperture_offset=0.0,
        vertical_aperture_offset=0.0,
        clipping_range=(0.1, 1000.0),
    )
    fields.update(kw)
    return SimpleNamespace(**fields)


def pixel_centers(model):
    """Rays through pixel centres: patch the offsets to 0.5."""
    model.pixel_offsets = lambda s, spp, seed: np.full((model.width * model.height, 2), 0.5)
    return model.generate(0, 1, 0)


def test_perspective_corner_rays_follow_focal_length_and_aperture():
    model = CameraModel.from_scene_camera(camera(), 300, 200)
    rays = pixel_centers(model)
    d = rays.directions.reshape(200, 300, 3)
    # Top-left pixel centre: film x = -18 * (1 - 1/300), film y = +12 * (1 - 1/200).
    x, y = -18 * (1 - 1 / 300), 12 * (1 - 1 / 200)
    expected = np.array([x / 50, y / 50, -1.0])
    np.testing.assert_allclose(d[0, 0], expected / np.linalg.norm(expected), atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(d, axis=2), 1.0, atol=1e-6)
    assert np.allclose(rays.origins, 0.0)
    # Depth of a point straight ahead equals t; clipping planes in depth units.
    centre = 100 * 300 + 150
    assert rays.depth_scale[centre] == pytest.approx(1.0, abs=1e-4)
    assert rays.tnear[0] == pytest.approx(0.1 / rays.depth_scale[0], rel=1e-5)


def test_aperture_expands_to_the_image_aspect():
    model = CameraModel.from_scene_camera(camera(), 200, 200)  # square image, 3:2 aperture
    assert model.half_width == pytest.approx(18 / 50)
    assert model.half_height == pytest.approx(18 / 50)  # vertical grew from 12 to 18


def test_orthographic_rays_are_parallel_and_spread_over_the_aperture():
    m = np.eye(4)
    m[:3, 3] = (1.0, 2.0, 3.0)
    model = CameraModel.from_scene_camera(camera("orthographic", m), 30, 20)
    rays = pixel_centers(model)
    np.testing.assert_allclose(rays.directions, np.tile([0, 0, -1.0], (600, 1)), atol=1e-7)
    xs = rays.origins[:, 0]
    assert xs.min() == pytest.approx(1.0 - 1.8 * (1 - 1 / 30), abs=1e-5)  # aperture in tenths
    assert np.allclose(rays.origins[:, 2], 3.0)


def test_camera_transform_rotates_the_view():
    rot = np.eye(4)
    rot[:3, :3] = [[0, 0, 1], [0, 1, 0], [-1, 0, 0]]  # +90 deg about Y: -Z maps to -X
    rays = pixel_centers(CameraModel.from_scene_camera(camera(to_world=rot), 3, 3))
    np.testing.assert_allclose(rays.directions[4], [-1.0, 0, 0], atol=1e-6)


def test_samples_are_deterministic_and_stratified():
    model = CameraModel.from_scene_camera(camera(), 8, 4)
    a = [model.pixel_offsets(s, 4, seed=7) for s in range(4)]
    b = [model.pixel_offsets(s, 4, seed=7) for s in range(4)]
    c = model.pixel_offsets(0, 4, seed=8)
    assert all(np.array_equal(x, y) for x, y in zip(a, b))
    assert not np.array_equal(a[0], c)
    quadrants = {tuple((o[0] >= 0.5, o[1] >= 0.5)) for o in (s[5] for s in a)}
    assert len(quadrants) == 4  # one sample per stratum for every pixel
    odd = [model.pixel_offsets(s, 3, seed=1) for s in range(3)]
    assert all(np.all((o >= 0) & (o < 1)) for o in odd)
