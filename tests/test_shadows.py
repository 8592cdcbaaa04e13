"""Shadow methods against the exact walk and against closed-form crossing counts."""

import math
from types import SimpleNamespace

import numpy as np
import pytest

from usdhair.embree import binding as E
from usdhair.embree import shadows as S
from usdhair.embree import trace as T
from usdhair.rendering import lights as lights_mod
from usdhair.usd.scene import CurveBatch, Light

RADIUS = 0.02


# --- synthetic scenes ---------------------------------------------------------------------
def _batch(curves, basis="linear", radius=RADIUS, curve_offset=0):
    """A CurveBatch of open curves given as (P, 3) control-point arrays (linear: one segment
    per pair of points; bspline: P - 3 segments)."""
    points, first, items, u0, du, offsets = [], [], [], [], [], [0]
    step = 1 if basis == "linear" else 3
    for c, curve in enumerate(curves):
        base = sum(len(p) for p in points)
        n_seg = len(curve) - step
        points.append(np.asarray(curve, np.float32))
        first += [base + s for s in range(n_seg)]
        items += [curve_offset + c] * n_seg
        u0 += [s / n_seg for s in range(n_seg)]
        du += [1.0 / n_seg] * n_seg
        offsets.append(base + len(curve))
    points = np.concatenate(points)
    return CurveBatch(
        prim_path="/Hair",
        basis=basis,
        points=points,
        radii=np.full(len(points), radius, np.float32),
        segment_index=np.array(first, np.uint32),
        segment_item=np.array(items, np.int32),
        segment_u0=np.array(u0, np.float32),
        segment_du=np.array(du, np.float32),
        curve_offset=curve_offset,
        curve_count=len(curves),
        curve_point_offset=np.array(offsets, np.int64),
    )


def _embree(batches, triangles=None, ribbons=False, shape="round"):
    scene = E.EmbreeScene(shadow_ribbons=ribbons)
    for b in batches:
        scene.add_curves(b.points, b.radii, b.segment_index, b.basis, shape, b.segment_item)
    if triangles is not None:
        scene.add_triangles(
            np.asarray(triangles, np.float32),
            np.arange(len(triangles), dtype=np.uint32).reshape(-1, 3),
            np.arange(len(triangles) // 3, dtype=np.int32),
        )
    scene.commit()
    return scene


def _distant(toward):
    """A light table with one delta distant light shining from ``toward``."""
    z = np.asarray(toward, float) / np.linalg.norm(toward)
    x = np.cross([0.0, 1.0, 0.0] if abs(z[1]) < 0.9 else [1.0, 0.0, 0.0], z)
    x /= np.linalg.norm(x)
    m = np.eye(4)
    m[:3, 0], m[:3, 1], m[:3, 2] = x, np.cross(z, x), z
    light = Light(
        prim_path="/L",
        kind="distant",
        to_world=m,
        radiance=np.ones(3, np.float32),
        intensity=1.0,
        exposure=0.0,
        color=np.ones(3, np.float32),
        normalize=False,
    )
    return lights_mod.build_light_table([light])


def _tables(n_curves, af=0.6, beta2=0.01, n_theta=9):
    grid = np.linspace(-math.pi / 2, math.pi / 2, n_theta)
    # Varies with theta and channel, so a wrong inclination or set shows up.
    a = np.stack([af + 0.1 * np.sin(grid) * k for k in (1.0, 0.5, -0.5)], axis=1)
    return S.ShadowTables(np.zeros(n_curves, np.int32), a[None], np.full((1, n_theta, 3), beta2))


def _slab(n_y, n_z, spacing_y, spacing_z, length=4.0, jitter=0.0, seed=1, segments=8, shift_layers=False):
    """Straight fibers along x over [-length/2, length/2], a grid in (y, z) below z = 0
    (``shift_layers``: each layer moved by a random fraction of the spacing in y)."""
    rng = np.random.default_rng(seed)
    xs = np.linspace(-length / 2, length / 2, segments + 1)
    curves = []
    for k in range(n_z):
        shift = rng.uniform(0, spacing_y) if shift_layers else 0.0
        for j in range(n_y):
            y = (j - (n_y - 1) / 2) * spacing_y + shift + jitter * rng.uniform(-1, 1)
            z = -(k + 0.5) * spacing_z + jitter * rng.uniform(-1, 1)
            curves.append([(x, y, z) for x in xs])
    return curves


def _hair_queries(knots, batch, light_dir, rows, u):
    """Shadow queries from points on the fibers' light side at segment ``rows``, ``u``."""
    seg_first = batch.segment_index[rows].astype(np.int64)
    position = np.empty((len(rows), 3), np.float32)
    tangent = np.empty((len(rows), 3), np.float32)
    radius = np.empty(len(rows), np.float32)
    S._eval_points(
        S._flat_vertices(batch),
        seg_first,
        E.BASIS_CODES[batch.basis],
        np.asarray(u, np.float64),
        position,
        tangent,
        radius,
    )
    d = np.tile(np.asarray(light_dir, np.float32), (len(rows), 1))
    origins = S._light_side(position, tangent, radius, d)
    return S.ShadowQuery(
        origins,
        d,
        np.full(len(rows), 1e30, np.float32),
        batch.segment_item[rows].astype(np.int32),
        rows.astype(np.int32),
        np.asarray(u, np.float32),
    )


# --- camera hits carry the segment ----------------------------------------------------------
def test_hits_report_the_global_segment_index():
    a = _batch([[(-1, 0, 0), (0, 0, 0), (1, 0, 0)]])
    b = _batch([[(-1, 0, -1), (0, 0, -1), (1, 0, -1)], [(-1, 3, 0), (0, 3, 0), (1, 3, 0)]], curve_offset=1)
    scene = _embree([a, b])
    assert scene.n_segments == 6
    origins = np.array([[-0.5, 0, 1], [0.5, 0, 1], [0.5, 3, 1], [0.5, 9, 1]], np.float32)
    hits = T.trace_primary(scene, origins, np.tile(np.float32([0, 0, -1]), (4, 1)))
    # b's segments follow a's two; the miss has none.
    assert list(hits.segment) == [0, 1, 5, -1]
    np.testing.assert_allclose(hits.u[:3], 0.5, atol=1e-4)
    scene.close()


def test_ribbons_added_later_match_ribbons_built_with_the_scene():
    batch = _batch(_slab(6, 4, 3 * RADIUS, 3 * RADIUS, jitter=RADIUS))
    built = _embree([batch], ribbons=True)
    later = _embree([batch])
    later.enable_shadow_ribbons()
    tables = _tables(24)
    rng = np.random.default_rng(0)
    origins = np.column_stack(
        [rng.uniform(-1, 1, 200), rng.uniform(-0.1, 0.1, 200), np.full(200, -0.5)]
    ).astype(np.float32)
    d = np.tile(np.float32([0.3, 0.1, 1.0]) / np.linalg.norm([0.3, 0.1, 1.0]), (200, 1))
    args = (origins, d, np.inf, -1, tables.item_set, tables.af, tables.beta2)
    one = T.shadow_paths(built, *args, ribbons=True)
    two = T.shadow_paths(later, *args, ribbons=True)
    assert one.n_cross.sum() > 100
    assert np.array_equal(one.n_cross, two.n_cross) and np.array_equal(one.log_tf, two.log_tf)
    built.close()
    later.close()


# --- agreement with the exact walk ------------------------------------------------------------
def test_methods_agree_with_exact_on_a_small_slab():
    """Fibers in a jittered slab, light straight above: per-sample Tf of each method vs the
    exact walk. Ribbons: the same crossings (every sample equal). Vertex cache: on straight
    fibers with the light across them, Tf does not change along a fiber except where a
    neighbour's silhouette starts, so the mean is within 5%. Voxel grid: an estimate of the
    mean density: mean crossings within 5%; its 'mean' transmittance (Π āf at the expected
    count) within 10% of the exact exp(mean log Tf), its Poisson one (the default)
    exp(-N (1 - āf))."""
    n_y, n_z = 40, 6
    curves = _slab(n_y, n_z, 2.5 * RADIUS, 3 * RADIUS, jitter=0.6 * RADIUS, shift_layers=True)
    batch = _batch(curves)
    scene = _embree([batch], ribbons=True)
    tables = _tables(len(curves))
    lights = _distant([0.0, 0.0, 1.0])
    world = SimpleNamespace(curves=[batch])
    # Samples on the lowest layer, away from the slab's sides.
    lowest = np.arange((n_z - 1) * n_y + 5, n_z * n_y - 5)
    bottom = np.nonzero(np.isin(batch.segment_item, lowest))[0]
    rng = np.random.default_rng(3)
    rows = np.repeat(bottom, 2)
    u = rng.uniform(0, 1, len(rows))
    query = _hair_queries(None, batch, [0, 0, 1], rows, u)
    exact = S.make_shadows("exact", scene, world, lights, tables).trace(0, query)
    assert exact.crossings.mean() > 1.0  # the test needs crossings to mean anything
    ribbons = S.make_shadows("ribbons", scene, world, lights, tables).trace(0, query)
    assert np.array_equal(ribbons.crossings, exact.crossings)
    np.testing.assert_allclose(ribbons.log_tf, exact.log_tf, rtol=1e-5, atol=1e-6)
    tf_exact = np.exp(exact.log_tf).mean()
    vertex = S.make_shadows("vertex", scene, world, lights, tables).trace(0, query)
    assert abs(np.exp(vertex.log_tf).mean() / tf_exact - 1) < 0.05
    assert abs(vertex.direct.mean() - exact.direct.mean()) < 0.05
    # Marching from the point itself (no self-shadowing offset, which skips a voxel: here
    # half a layer of fibers): this compares densities.
    voxel = S.make_shadows(
        "voxel", scene, world, lights, tables, target_voxels=40_000, transmittance="mean", start_offset=0.0
    )
    result = voxel.trace(0, query)
    assert abs(result.crossings.mean() / exact.crossings.mean() - 1) < 0.05
    np.testing.assert_allclose(np.exp(result.log_tf).mean(0), np.exp(exact.log_tf.mean(0)), rtol=0.10)
    poisson = S.make_shadows(
        "voxel", scene, world, lights, tables, target_voxels=40_000, start_offset=0.0
    ).trace(0, query)
    af = tables.af[0, tables.af.shape[1] // 2]  # theta = 0: the light is across the fibers
    np.testing.assert_allclose(poisson.log_tf, -poisson.crossings[:, None] * (1 - af), rtol=1e-4)
    assert not (exact.blocked.any() or vertex.blocked.any() or result.blocked.any())
    scene.close()


def test_every_method_reads_the_crossed_fibers_set_and_signed_inclination():
    """Half the fibers reversed (tip to root along -x) and in a second set, light tilted
    along the fibers: a crossing must use *its* fiber's set at *its* signed θ = asin(D·T).
    The tables are strongly asymmetric in θ and differ per set, so a method that used the
    shading point's set or |θ| would be off by 20-60 % in Tf."""
    n_y, n_z = 40, 6
    curves = _slab(n_y, n_z, 2.5 * RADIUS, 3 * RADIUS, jitter=0.6 * RADIUS, shift_layers=True)
    reverse = (np.arange(len(curves)) % 2).astype(bool)
    curves = [c[::-1] if r else c for c, r in zip(curves, reverse)]
    batch = _batch(curves)
    scene = _embree([batch], ribbons=True)
    light = np.array([0.5, 0.0, 1.0]) / math.sqrt(1.25)
    theta = math.asin(light[0])  # +26.6° at a +x fibre, −26.6° at a reversed one
    grid = np.linspace(-math.pi / 2, math.pi / 2, 181)
    af = np.stack([np.stack([0.7 + 0.25 * np.sin(grid)] * 3, 1), np.stack([0.5 - 0.3 * np.sin(grid)] * 3, 1)])
    af[:, :, 1] *= 0.9
    tables = S.ShadowTables(reverse.astype(np.int32), af, np.full(af.shape, 0.01))
    lights, world = _distant(light), SimpleNamespace(curves=[batch])
    lowest = np.arange((n_z - 1) * n_y + 5, n_z * n_y - 5)
    rows = np.repeat(np.nonzero(np.isin(batch.segment_item, lowest))[0], 2)
    u = np.random.default_rng(4).uniform(0, 1, len(rows))
    query = _hair_queries(None, batch, light, rows, u)

    def walk(table_af, method="exact", **options):
        t = S.ShadowTables(tables.item_set, table_af, tables.beta2)
        return S.make_shadows(method, scene, world, lights, t, log_tf_cutoff=-1e30, **options).trace(0, query)

    # Crossings of each kind, counted with tables that see only that kind.
    one = np.ones_like(af)
    n_forward = -walk(np.stack([np.full_like(af[0], math.e**-1), one[1]])).log_tf[:, 0]
    n_reversed = -walk(np.stack([one[0], np.full_like(af[1], math.e**-1)])).log_tf[:, 0]
    assert n_forward.mean() > 1.0 and n_reversed.mean() > 1.0
    # θ at a +x fibre is +θ, at a reversed fibre −θ: set 0 there gives 0.81, set 1 0.65.
    expected = n_forward[:, None] * np.log(
        [np.interp(theta, grid, af[0, :, c]) for c in range(3)]
    ) + n_reversed[:, None] * np.log([np.interp(-theta, grid, af[1, :, c]) for c in range(3)])
    exact = walk(af)
    np.testing.assert_allclose(exact.log_tf, expected, rtol=1e-4, atol=1e-5)
    ribbons = walk(af, "ribbons")
    np.testing.assert_allclose(ribbons.log_tf, expected, rtol=1e-4, atol=1e-5)
    # The approximate methods (measured 1.10-1.16x for vertex, 1.14-1.23x for the voxel
    # grid's Poisson estimate) are far nearer the right answer than the ones with θ's sign
    # or the sets swapped (both ~3.9x off here).
    wrong = n_forward[:, None] * np.log(
        [np.interp(-theta, grid, af[0, :, c]) for c in range(3)]
    ) + n_reversed[:, None] * np.log([np.interp(theta, grid, af[1, :, c]) for c in range(3)])
    swapped = n_forward[:, None] * np.log(
        [np.interp(theta, grid, af[1, :, c]) for c in range(3)]
    ) + n_reversed[:, None] * np.log([np.interp(-theta, grid, af[0, :, c]) for c in range(3)])
    right = np.exp(exact.log_tf).mean(0)
    for name, options in (("vertex", {}), ("voxel", dict(target_voxels=40_000, start_offset=0.0))):
        got = np.exp(walk(af, name, **options).log_tf).mean(0)
        assert np.all(np.abs(got / right - 1) < 0.3), (name, got / right)
        for other in (wrong, swapped):
            assert np.all(np.abs(np.log(got / np.exp(other).mean(0))) > 2 * np.abs(np.log(got / right))), name
    scene.close()


def test_vertex_cache_is_exact_at_the_vertices():
    # Curved B-spline fibers above a curved one; knots on the curve, not control points.
    rng = np.random.default_rng(5)
    curves = []
    for k in range(30):
        x = np.linspace(-1.5, 1.5, 9)
        y = 0.1 * np.sin(2 * x + k) + rng.uniform(-0.05, 0.05)
        z = 0.2 + 0.05 * k + 0.05 * np.cos(3 * x + k)
        curves.append(np.column_stack([x, y, z]))
    curves.append(
        np.column_stack([np.linspace(-1.5, 1.5, 9), 0.05 * np.linspace(-1, 1, 9) ** 2, np.zeros(9)])
    )
    batch = _batch(curves, basis="bspline")
    scene = _embree([batch])
    tables = _tables(len(curves))
    direction = np.array([0.2, 0.1, 1.0]) / np.linalg.norm([0.2, 0.1, 1.0])
    lights = _distant(direction)
    cache = S.make_shadows("vertex", scene, SimpleNamespace(curves=[batch]), lights, tables)
    rows = np.nonzero(batch.segment_item == len(curves) - 1)[0]
    for u in (0.0, 1.0):
        query = _hair_queries(cache.knots, batch, direction, rows, np.full(len(rows), u))
        cached = cache.trace(0, query)
        exact = T.shadow_paths(
            scene,
            query.origins,
            query.directions,
            query.tfar,
            query.exclude,
            tables.item_set,
            tables.af,
            tables.beta2,
        )
        assert exact.n_cross.sum() > 0
        # The same path, only float32 rounding of the knot position between them.
        np.testing.assert_allclose(cached.log_tf, exact.log_tf, rtol=1e-4, atol=1e-5)
        np.testing.assert_allclose(cached.sigma2, exact.sigma2, rtol=1e-4, atol=1e-6)
        assert np.array_equal(cached.direct, (exact.n_cross == 0).astype(np.float32))
    # Knots sit on the curve: a segment's u = 1 knot is the next one's u = 0 knot.
    k = cache.knots
    first = k.knot_of(rows)
    np.testing.assert_array_equal(first[1:], first[:-1] + 1)
    scene.close()


def test_knot_interpolation_is_a_mixture_in_log_space():
    paths = SimpleNamespace(
        log_tf=np.array([[0.0] * 3, [math.log(0.2)] * 3, [-1e4] * 3, [-2e4] * 3], np.float32),
        sigma2=np.array([[0.0] * 3, [0.2] * 3, [1.0] * 3, [3.0] * 3]),
        direct=np.array([1.0, 0.0, 0.0, 0.0]),
        crossings=np.array([0.0, 2.0, 1e4, 2e4]),
    )
    first = np.array([0, 0, 0, 2, 2])
    u = np.array([0.0, 0.5, 1.0, 0.25, 1.0])
    log_tf, sigma2, direct, crossings = S.interpolate_knots(paths, first, u)
    np.testing.assert_allclose(np.exp(log_tf[:3, 0]), [1.0, 0.6, 0.2], rtol=1e-6)
    # Far below float underflow (e^-1e4), still finite and exact to rounding.
    assert np.all(np.isfinite(log_tf))
    np.testing.assert_allclose(log_tf[3:, 0], [-1e4 + math.log(0.75), -2e4], rtol=1e-6)
    np.testing.assert_allclose(direct, [1.0, 0.5, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(sigma2[:, 0], [0.0, 0.1, 0.2, 1.5, 3.0])
    np.testing.assert_allclose(crossings, [0, 1, 2, 1.25e4, 2e4])


# --- voxel grid -------------------------------------------------------------------------------
@pytest.mark.parametrize("toward", [(0.0, 0.0, 1.0), (0.5, 0.0, 1.0), (0.0, 0.6, 1.0)])
def test_voxel_grid_conserves_optical_depth_on_a_uniform_slab(toward):
    """A slab of parallel fibers (along x, spacing sy x sz, n_z layers, radius r): a ray
    through it meets on average (2 r / sy) n_z fibers when it crosses the layers
    perpendicularly to the fibers, and the same when tilted toward the fibers (a longer
    path, at a shallower angle to each fiber: sin γ / cos β = 1). Tilted across the fibers
    the path is 1 / cos α longer at the same sin γ = 1."""
    sy, sz, n_y, n_z = 0.1, 0.1, 40, 8
    curves = _slab(n_y, n_z, sy, sz, length=6.0)
    batch = _batch(curves)
    scene = _embree([batch])
    toward = np.asarray(toward) / np.linalg.norm(toward)
    voxel = S.make_shadows(
        "voxel",
        scene,
        SimpleNamespace(curves=[batch]),
        _distant(toward),
        _tables(len(curves)),
        target_voxels=60_000,
        start_offset=0.0,
    )
    field = voxel.field(0)
    # Conservation of the deposit itself: Σ n h³ = Σ 2 r length sin γ.
    sin_gamma = math.sqrt(1.0 - toward[0] ** 2)
    deposited = field[..., 0].sum(dtype=np.float64) * voxel.grid.size**3
    assert deposited == pytest.approx(len(curves) * 6.0 * 2 * RADIUS * sin_gamma, rel=1e-4)
    # Rays from below the slab, away from its edges, through all of it.
    rng = np.random.default_rng(2)
    n = 400
    starts = (
        np.column_stack([rng.uniform(-1.0, 1.0, n), rng.uniform(-0.8, 0.8, n), np.full(n, -n_z * sz - 0.3)])
        - 0.0 * toward
    )
    directions = np.tile(toward.astype(np.float32), (n, 1))
    result = voxel.march(0, starts.astype(np.float32), directions, np.full(n, 1e30, np.float32))
    expected = 2 * RADIUS / sy * n_z / (1.0 if toward[1] == 0 else toward[2])
    assert result.crossings.mean() == pytest.approx(expected, rel=0.02)
    # The exact walk agrees on average (it counts, the grid expects).
    exact = T.shadow_paths(
        scene,
        starts.astype(np.float32),
        directions,
        np.inf,
        -1,
        np.zeros(len(curves), np.int32),
        np.full((1, 3, 3), 0.5),
        np.zeros((1, 3, 3)),
    )
    assert exact.n_cross.mean() == pytest.approx(expected, rel=0.1)
    # Poisson: directFraction = exp(-N), Tf = exp(-N (1 - af)) per channel.
    np.testing.assert_allclose(result.direct, np.exp(-result.crossings), rtol=1e-5)
    scene.close()


# --- log-space stability ----------------------------------------------------------------------
def test_ten_thousand_crossings_stay_finite_and_monotone():
    n = 10_000
    spacing = 2.5 * RADIUS
    curves = [[(-1.0, 0.0, -k * spacing), (1.0, 0.0, -k * spacing)] for k in range(n)]
    batch = _batch(curves)
    scene = _embree([batch], shape="flat")
    tables = S.ShadowTables(np.zeros(n, np.int32), np.full((1, 3, 3), 0.5), np.full((1, 3, 3), 1e-2))
    depth = np.array([10, 100, 1000, 5000, n]) * spacing - 0.5 * spacing
    origins = np.tile(np.float32([0.1, 0.0, spacing]), (len(depth), 1))
    down = np.tile(np.float32([0, 0, -1]), (len(depth), 1))
    paths = T.shadow_paths(
        scene,
        origins,
        down,
        (depth + spacing).astype(np.float32),
        -1,
        tables.item_set,
        tables.af,
        tables.beta2,
        -np.inf,
        max_crossings=2 * n,
    )
    assert list(paths.n_cross) == [10, 100, 1000, 5000, n]
    assert np.all(np.isfinite(paths.log_tf)) and np.all(np.isfinite(paths.sigma2))
    np.testing.assert_allclose(paths.log_tf[:, 0], paths.n_cross * math.log(0.5), rtol=1e-4)
    tf = np.exp(paths.log_tf[:, 0].astype(np.float64))
    assert np.all(np.diff(paths.log_tf[:, 0]) < 0) and np.all(np.diff(tf) <= 0) and tf[-1] == 0
    # With the default cutoff the walk stops early, below e^-20, never above it.
    stopped = T.shadow_paths(
        scene,
        origins,
        down,
        (depth + spacing).astype(np.float32),
        -1,
        tables.item_set,
        tables.af,
        tables.beta2,
    )
    assert np.all(stopped.log_tf[2:] < -20) and np.all(stopped.n_cross[2:] < 40)
    # The voxel grid through the same stack: monotone in depth, exp(-N) underflows to 0.
    voxel = S.make_shadows(
        "voxel",
        scene,
        SimpleNamespace(curves=[batch]),
        _distant([0, 0, 1]),
        tables,
        target_voxels=20_000,
        log_tf_cutoff=-np.inf,
    )
    up = -down
    starts = np.column_stack([np.full(len(depth), 0.1), np.zeros(len(depth)), -depth]).astype(np.float32)
    march = voxel.march(0, starts, up, np.full(len(depth), 1e30, np.float32))
    assert np.all(np.isfinite(march.log_tf)) and np.all(np.isfinite(march.direct))
    assert np.all(np.diff(march.log_tf[:, 0]) < 0) and march.direct[-1] == 0.0
    scene.close()


# --- meshes ----------------------------------------------------------------------------------
def test_meshes_block_exactly_for_every_method():
    """A triangle over half of the slab: every method blocks exactly the samples whose ray
    meets it, hair points and mesh points alike, and mesh_occlusion ignores the hair."""
    curves = _slab(8, 3, 3 * RADIUS, 3 * RADIUS, jitter=0.5 * RADIUS)
    batch = _batch(curves)
    triangle = [(-3, -3, 0.2), (0.0, -3, 0.2), (0.0, 3, 0.2)]
    scene = _embree([batch], triangles=triangle, ribbons=True)
    tables = _tables(len(curves))
    lights = _distant([0.1, 0.0, 1.0])
    world = SimpleNamespace(curves=[batch])
    rows = np.arange(len(batch.segment_item))
    u = np.random.default_rng(4).uniform(0, 1, len(rows))
    query = _hair_queries(None, batch, np.array([0.1, 0, 1]) / np.linalg.norm([0.1, 0, 1]), rows, u)
    # Append two mesh-like points (not on hair) on either side, and a ray too short to reach.
    extra = np.float32([[-1.0, 0.0, -0.5], [1.0, 0.0, -0.5], [-1.0, 0.0, 0.0]])
    query = S.ShadowQuery(
        np.concatenate([query.origins, extra]),
        np.concatenate([query.directions, query.directions[:3]]),
        np.concatenate([query.tfar, np.float32([1e30, 1e30, 0.1])]),
        np.concatenate([query.exclude, np.int32([-1, -1, -1])]),
        np.concatenate([query.segment, np.int32([-1, -1, -1])]),
        np.concatenate([query.u, np.float32([0, 0, 0])]),
    )
    exact = S.make_shadows("exact", scene, world, lights, tables).trace(0, query)
    assert 0 < exact.blocked.sum() < len(exact.blocked)
    assert list(exact.blocked[-3:]) == [True, False, False]
    for method in S.METHODS:
        result = S.make_shadows(method, scene, world, lights, tables).trace(0, query)
        assert np.array_equal(result.blocked, exact.blocked), method
    only = T.mesh_occlusion(scene, query.origins, query.directions, query.tfar)
    assert np.array_equal(only, exact.blocked)
    scene.close()


# --- rendering ---------------------------------------------------------------------------------
@pytest.fixture(scope="module")
def small_groom():
    from usdhair import groom

    return groom.build_groom_stage("straight", 150)


def _walk_crossings(embree, origins, directions, tfar, exclude, item_set, af, beta2):
    """Brute-force reference for the exact shadow walk, one closest hit at a time.

    Each ray is traced again from just past every hit: a mesh blocks it, a round tube's
    exit (normal along the ray) and a second report of the same fiber within one chord
    (2 r / max(sin, 0.1)) are not crossings, the ray's own fiber is skipped within its
    chord at the start; every other hair hit adds log af(θ) and β̄f²(θ), θ = asin(D·T),
    by numpy's interpolation on the tables' θ grid."""
    n = len(origins)
    grid = np.linspace(-math.pi / 2, math.pi / 2, af.shape[1])
    blocked = np.zeros(n, bool)
    log_tf = np.zeros((n, 3))
    sigma2 = np.zeros((n, 3))
    n_cross = np.zeros(n, int)
    for r in range(n):
        tnear, last_item, last_t = 0.0, -1, -np.inf
        for _ in range(10000):
            hit = T.trace_primary(
                embree, origins[r : r + 1], directions[r : r + 1], np.float32(tnear), np.float32(tfar[r])
            )
            if hit.kind[0] == T.KIND_MISS:
                break
            if hit.kind[0] == T.KIND_MESH:
                blocked[r] = True
                break
            t, item = float(hit.t[0]), int(hit.item[0])
            tnear = t * (1.0 + 1e-6) + 1e-7
            sine_along = float(np.clip(directions[r] @ hit.tangent[0], -1.0, 1.0))
            chord = 2.0 * float(hit.radius[0]) / max(math.sqrt(1.0 - sine_along**2), 0.1)
            if directions[r] @ hit.normal[0] >= 0.0:
                continue  # leaving a tube
            if item == exclude[r] and t <= chord:
                continue  # the fiber the ray starts on
            if item == last_item and t - last_t <= chord:
                continue  # the same crossing reported again
            last_item, last_t = item, t
            theta = math.asin(sine_along)
            row = item_set[item]
            n_cross[r] += 1
            for c in range(3):
                log_tf[r, c] += math.log(max(np.interp(theta, grid, af[row, :, c]), 1e-30))
                sigma2[r, c] += np.interp(theta, grid, beta2[row, :, c])
    return blocked, log_tf, sigma2, n_cross


def test_exact_method_matches_a_brute_force_walk_of_the_groom(small_groom):
    from usdhair.rendering.options import RenderOptions, Stats
    from usdhair.rendering.session import RenderSession

    options = RenderOptions(spp=1, resolution=(120, 90), validate=False, shadows="exact")
    with RenderSession(small_groom, options) as session:
        camera = session.begin_frame(Stats())
        prepared = session.prepared
        assert prepared.shadows.name == "exact" and not prepared.embree.has_ribbons
        rays = camera.generate(0, 1, 0)
        hits = T.trace_primary(prepared.embree, rays.origins, rays.directions, rays.tnear, rays.tfar)
        hair = np.nonzero(hits.kind == T.KIND_HAIR)[0]
        hair = hair[:: max(1, len(hair) // 150)][:150]
        assert len(hair) > 100
        u = np.random.default_rng(3).random((len(hair), 2))
        wi, dist, _ = lights_mod.sample_light(prepared.lights, 0, hits.position[hair], u)
        origins = (hits.position[hair] + wi * (hits.radius[hair] * 1e-2)[:, None]).astype(np.float32)
        tfar = np.minimum(dist, 1e6).astype(np.float32)
        query = S.ShadowQuery(origins, wi, tfar, hits.item[hair], hits.segment[hair], hits.u[hair])
        tables = S.ShadowTables(prepared.curve_shadow_set, prepared.af_table, prepared.beta2_table)
        exact = S.ExactShadows(prepared.embree, tables, log_tf_cutoff=-1e30).trace(0, query)
        ref = _walk_crossings(
            prepared.embree,
            origins,
            wi,
            tfar,
            hits.item[hair],
            prepared.curve_shadow_set,
            prepared.af_table.astype(np.float64),
            prepared.beta2_table.astype(np.float64),
        )
    blocked, log_tf, sigma2, n_cross = ref
    assert n_cross.max() >= 3 and n_cross.min() == 0  # rays through the groom and clear ones
    np.testing.assert_array_equal(exact.blocked, blocked)
    # A few rays may differ by a crossing where two fibers touch (the walk's dedupe reads
    # the geometry's largest radius, the reference the hit's).
    same = exact.crossings == n_cross
    assert same.mean() >= 0.97 and np.abs(exact.crossings - n_cross).max() <= 1, (
        exact.crossings[~same],
        n_cross[~same],
    )
    np.testing.assert_allclose(exact.log_tf[same], log_tf[same], rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(exact.sigma2[same], sigma2[same], rtol=1e-5, atol=1e-7)
    np.testing.assert_array_equal(exact.direct[same], (n_cross[same] == 0).astype(np.float32))


def test_every_method_renders_and_the_default_is_measured(small_groom):
    from usdhair.rendering.options import RenderOptions
    from usdhair.rendering.session import RenderSession

    assert RenderOptions().shadows == S.DEFAULT_METHOD
    with pytest.raises(ValueError, match="shadows must be one of"):
        S.make_shadows("fast", None, None, None, None)
    images = {}
    for method in S.METHODS:
        options = RenderOptions(spp=1, resolution=(40, 30), validate=False, shadows=method)
        with RenderSession(small_groom, options) as session:
            images[method] = session.render()
            assert session.prepared.shadows.name == method
            assert session.prepared.embree.has_ribbons == S.uses_ribbons(method)
    reference = images["exact"]["beauty"]
    for method, image in images.items():
        assert np.all(np.isfinite(image["beauty"])), method
        # Every estimate is a shadow: the image stays close to the exact one overall.
        ratio = image["beauty"].sum() / reference.sum()
        assert 0.8 < ratio < 1.2, (method, ratio)


# --- replaying recorded crossings -------------------------------------------------------------
def test_replayed_crossings_equal_a_walk_with_the_new_tables(monkeypatch):
    """A walk's record (crossings in walk order) summed with other tables equals walking
    with them, bit for bit, wherever the replay says it can; it cannot exactly where the
    old tables stopped a walk early and the new ones would not, or the record overflowed."""
    rng = np.random.default_rng(4)
    curves = [
        [tuple(rng.uniform(-1, 1, 3)), tuple(rng.uniform(-1, 1, 3)), tuple(rng.uniform(-1, 1, 3))]
        for _ in range(400)
    ]
    batch = _batch(curves)
    wall = [(-3, -3, -1.5), (3, -3, -1.5), (0, 3, -1.5)]  # a blocker behind the hair for some rays
    scene = _embree([batch], triangles=wall)
    n = 3000
    origins = rng.uniform(-1.2, 1.2, (n, 3)).astype(np.float32)
    directions = rng.normal(size=(n, 3)).astype(np.float32)
    item_set = rng.integers(0, 2, len(curves)).astype(np.int32)
    theta = np.linspace(-1, 1, 9)[None, :, None]
    dark = np.clip(0.3 + 0.2 * theta + np.array([0.0, 0.05, 0.1]), 0.01, 1.0) * np.ones((2, 1, 1))
    dark[1] *= 0.7
    light = np.clip(dark * 2.0, 0.0, 1.0)
    beta2 = np.full((2, 9, 3), 0.01) + 0.001 * theta
    cutoff = -6.0  # stops the walks through many fibres
    first, record = T.shadow_paths(
        scene, origins, directions, 6.0, -1, item_set, dark, beta2, cutoff, record=True
    )
    assert (record.state == T.RECORD_STOPPED).any() and (record.state == T.RECORD_COMPLETE).any()
    assert first.blocked.any()
    # The record replayed with its own tables is the walk.
    same, ok = T.replay_crossings(record, item_set, dark, beta2, cutoff)
    assert ok.all()
    for a, b in zip(same, first):
        np.testing.assert_array_equal(a, b)
    for tables, other_sets in ((light, item_set), (dark * 0.5, 1 - item_set)):
        walked = T.shadow_paths(scene, origins, directions, 6.0, -1, other_sets, tables, beta2 * 2, cutoff)
        replayed, ok = T.replay_crossings(record, other_sets, tables, beta2 * 2, cutoff)
        for a, b in zip(replayed, walked):
            np.testing.assert_array_equal(a[ok], b[ok])
        # Exactly the rows the old tables stopped and the new would walk on are refused.
        assert not ok[record.state == T.RECORD_COMPLETE].size or ok[record.state == T.RECORD_COMPLETE].all()
        if tables is light:
            assert (~ok).any()  # lighter tables walk further
        else:
            assert ok.all()  # darker ones stop earlier, within the record
    # A record narrower than the walk: missing, and refused.
    monkeypatch.setattr(T, "RECORD_WIDTH", 2)
    narrow, small = T.shadow_paths(
        scene, origins, directions, 6.0, -1, item_set, dark, beta2, cutoff, record=True
    )
    missing = small.state == T.RECORD_MISSING
    np.testing.assert_array_equal(missing, first.n_cross > 2)
    _, ok = T.replay_crossings(small, item_set, dark, beta2, cutoff)
    assert not ok[missing].any() and ok[~missing].all()
    scene.close()
