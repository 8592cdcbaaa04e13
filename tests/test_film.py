"""The film's accumulation: ``add_components`` against ``add_unique`` of each product, and
the resolved beauty as the sum of the component layers."""

import numpy as np

from usdhair.rendering import film as film_mod


def _random_rows(rng, k, n_pixels, n_components):
    pixels = rng.permutation(n_pixels)[:k]
    values = rng.random((k, n_components, 3), dtype=np.float32) * np.float32(3.0)
    weight = rng.random((k, 3), dtype=np.float32)
    return pixels, values, weight


def test_add_components_equals_add_unique_of_each_product():
    rng = np.random.default_rng(7)
    names = ("specular", "transmission", "subspecular", "glints", "volumeDiffuse", "volumeTransmission")
    one, other = film_mod.Film(8, 6), film_mod.Film(8, 6)
    for weight_dtype in (np.float32, np.float64):  # the product in the inputs' precision
        pixels, values, weight = _random_rows(rng, 30, 48, len(names))
        weight = weight.astype(weight_dtype)
        columns = [film_mod.COMPONENTS.index(name) for name in names]
        columns[4] = -1  # volumeDiffuse skipped, as the integrator drops a traced light's
        one.add_components(pixels, columns, values, weight)
        for j, name in enumerate(names):
            if columns[j] >= 0:
                other.add_unique(name, pixels, values[:, j, :] * weight)
    for name in film_mod.COMPONENTS:
        assert np.array_equal(one.components[name], other.components[name]), name
    assert not one.components["volumeDiffuse"].any()


def test_resolved_beauty_is_the_sum_of_the_layers():
    rng = np.random.default_rng(3)
    film = film_mod.Film(5, 4)
    columns = list(range(len(film_mod.COMPONENTS)))
    for _ in range(3):
        pixels, values, weight = _random_rows(rng, 20, 20, len(columns))
        film.add_components(pixels, columns, values, weight)
        film.add_coverage(pixels, np.ones(len(pixels)))
        film.end_pass()
    images = film.images()
    scale = 1.0 / 3
    total = np.zeros((20, 3))
    for name in film_mod.COMPONENTS:
        layer = film.components[name] * scale
        assert np.array_equal(images[name], layer.astype(np.float32).reshape(4, 5, 3)), name
        total += layer
    assert np.array_equal(images["beauty"][..., :3], total.astype(np.float32).reshape(4, 5, 3))
    assert np.array_equal(images["beauty"][..., 3], (film.coverage * scale).astype(np.float32).reshape(4, 5))
    assert images["specular"].flags.c_contiguous and images["beauty"].dtype == np.float32


def test_scatters_on_many_rows_equal_numpy():
    """Above ``PARALLEL_ROWS`` the scatters run in parallel tasks: each pixel once, so the
    sums are numpy's ``buffer[pixels] += values`` bit for bit on either side of the bound."""
    rng = np.random.default_rng(11)
    width, height = 256, 160
    for k in (film_mod.PARALLEL_ROWS - 1, film_mod.PARALLEL_ROWS + 3 * film_mod.ROW_CHUNK + 5):
        pixels, values, weight = _random_rows(rng, k, width * height, 2)
        film = film_mod.Film(width, height)
        expected = np.zeros((width * height, 3))
        film.add_unique("diffuse", pixels, values[:, 0].astype(np.float64))
        film.add_unique("diffuse", pixels, values[:, 1])  # float32 values
        expected[pixels] += values[:, 0].astype(np.float64)
        expected[pixels] += values[:, 1]
        assert np.array_equal(film.components["diffuse"], expected), k
        film.add_components(pixels, [0, 1], values, weight)
        for j in range(2):
            reference = np.zeros((width * height, 3))
            reference[pixels] += values[:, j] * weight
            assert np.array_equal(film.components[film_mod.COMPONENTS[j]], reference), (k, j)
