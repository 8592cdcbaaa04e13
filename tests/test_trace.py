"""Ray kernels against scenes whose answers are known in closed form."""

import math

import numpy as np
import pytest

from usdhair.embree import binding as E
from usdhair.embree import trace as T

RADIUS = 0.05


def _parabola(basis):
    """Control points of one segment of y = x^2 (z = 0) with x(u) = u, for each basis."""
    if basis == "bezier":  # the quadratic (0,0),(1/2,0),(1,1) degree-elevated
        xy = [(0, 0), (1 / 3, 0), (2 / 3, 1 / 3), (1, 1)]
    elif basis == "bspline":  # uniform B-spline: sum of w_i x_i^2 = u^2 + 1/3
        xy = [(x, x * x - 1 / 3) for x in (-1, 0, 1, 2)]
    elif basis == "catmullRom":  # Catmull-Rom reproduces quadratics exactly
        xy = [(x, x * x) for x in (-1, 0, 1, 2)]
    else:
        raise ValueError(basis)
    return np.array([(x, y, 0.0) for x, y in xy], np.float32)


def _scene_with_curve(points, basis, shape, radius=RADIUS, item=5):
    scene = E.EmbreeScene()
    scene.add_curves(
        points,
        np.full(len(points), radius, np.float32),
        np.array([0], np.uint32),
        basis,
        shape,
        np.array([item], np.int32),
    )
    scene.commit()
    return scene


def _down(origins):
    origins = np.asarray(origins, np.float32)
    return origins, np.tile(np.array([0, 0, -1], np.float32), (len(origins), 1))


@pytest.mark.parametrize("shape", ["round", "flat"])
@pytest.mark.parametrize("basis", ["bezier", "bspline", "catmullRom"])
def test_cubic_curve_hit_distance_position_and_tangent(basis, shape):
    scene = _scene_with_curve(_parabola(basis), basis, shape)
    xs = np.array([0.2, 0.5, 0.8])
    origins, directions = _down(np.stack([xs, xs * xs, np.full(3, 10.0)], axis=1))
    hits = T.trace_primary(scene, origins, directions)
    assert np.all(hits.kind == T.KIND_HAIR) and np.all(hits.item == 5)
    # A round tube's top is one radius above the axis; a ray-facing ribbon is at the axis.
    expected_t = 10.0 - RADIUS if shape == "round" else 10.0
    np.testing.assert_allclose(hits.t, expected_t, atol=2e-4)
    # A flat curve is a ribbon of 4 ray-facing quads per segment (Embree's default
    # tessellation), so its u is that of the chords.
    flat = shape == "flat"
    np.testing.assert_allclose(hits.u, xs, atol=1e-2 if flat else 2e-3)
    np.testing.assert_allclose(hits.radius, RADIUS, rtol=1e-4)
    np.testing.assert_allclose(hits.position[:, :2], origins[:, :2], atol=1e-6)
    tangent = np.stack([np.ones(3), 2 * xs, np.zeros(3)], axis=1)  # d/dx (x, x^2, 0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    np.testing.assert_allclose(hits.tangent, tangent, atol=1e-2 if flat else 3e-3)
    # h is measured from the true axis for both shapes.
    np.testing.assert_allclose(hits.h, 0.0, atol=2e-2)
    np.testing.assert_allclose(hits.normal, [[0, 0, 1]] * 3, atol=2e-2)
    scene.close()


@pytest.mark.parametrize("shape", ["round", "flat"])
def test_linear_curve_hit_and_tangent_root_to_tip(shape):
    points = np.array([[1, 1, 0], [0, 0, 0]], np.float32)  # root at (1,1), tip at (0,0)
    scene = _scene_with_curve(points, "linear", shape)
    origins, directions = _down([[0.3, 0.3, 4.0], [0.7, 0.7, 4.0]])
    hits = T.trace_primary(scene, origins, directions)
    assert np.all(hits.kind == T.KIND_HAIR)
    np.testing.assert_allclose(hits.t, 4.0 - (RADIUS if shape == "round" else 0.0), atol=1e-4)
    np.testing.assert_allclose(hits.u, [0.7, 0.3], atol=1e-3)
    np.testing.assert_allclose(hits.tangent, [[-1 / math.sqrt(2), -1 / math.sqrt(2), 0]] * 2, atol=1e-5)
    scene.close()


def test_mesh_hit_distance_normal_and_item():
    scene = E.EmbreeScene()
    scene.add_triangles(
        np.array([[-5, -5, 0], [5, -5, 0], [0, 5, 0]], np.float32),
        np.array([[0, 1, 2]], np.uint32),
        np.array([42], np.int32),
    )
    scene.commit()
    origins = np.array([[0, 0, 5], [0.5, 0, -2]], np.float32)
    directions = np.array([[0, 0, -1], [0, 0, 2]], np.float32)  # not unit: t in its units
    hits = T.trace_primary(scene, origins, directions)
    assert list(hits.kind) == [T.KIND_MESH] * 2 and list(hits.item) == [42, 42]
    np.testing.assert_allclose(hits.t, [5.0, 1.0], rtol=1e-6)
    np.testing.assert_allclose(hits.position, [[0, 0, 0], [0.5, 0, 0]], atol=1e-6)
    np.testing.assert_allclose(hits.normal, [[0, 0, 1], [0, 0, -1]], atol=1e-6)  # faces ray
    assert np.all(hits.tangent == 0) and np.all(hits.radius == 0)
    scene.close()


def test_misses_and_invalid_rays():
    scene = _scene_with_curve(_parabola("bspline"), "bspline", "round")
    origins = np.array(
        [
            [0.5, 0.25, 10],
            [0.5, 3.0, 10],
            [0.5, 0.25, 10],
            [0.5, 0.25, 10],
            [np.nan, 0.25, 10],
            [0.5, 0.25, 10],
            [0.5, 0.25, 10],
            [0.5, 0.25, 10],
        ],
        np.float32,
    )
    directions = np.array(
        [[0, 0, -1], [0, 0, -1], [0, 0, 1], [0, 0, 0], [0, 0, -1], [np.inf, 0, -1], [0, 0, -1], [0, 0, -1]],
        np.float32,
    )
    tfar = np.array([np.inf, np.inf, np.inf, np.inf, np.inf, np.inf, 5.0, np.nan], np.float32)
    hits = T.trace_primary(scene, origins, directions, 0.0, tfar)
    assert list(hits.kind) == [T.KIND_HAIR] + [T.KIND_MISS] * 7
    assert np.all(np.isinf(hits.t[1:])) and np.all(hits.item[1:] == -1)
    # tnear past the curve: miss
    assert T.trace_primary(scene, origins[:1], directions[:1], 11.0).kind[0] == T.KIND_MISS
    empty = T.trace_primary(scene, np.zeros((0, 3)), np.zeros((0, 3)))
    assert empty.kind.shape == (0,) and empty.position.shape == (0, 3)
    assert T.trace_throughput(scene, origins, directions, 0.0, tfar)[0] == 1
    scene.close()


def _straight_fiber(shape, basis):
    if basis == "linear":
        points = np.array([[-1, 0, 0], [1, 0, 0]], np.float32)
    else:
        points = np.array([[-3, 0, 0], [-1, 0, 0], [1, 0, 0], [3, 0, 0]], np.float32)
    return _scene_with_curve(points, basis, shape)


@pytest.mark.parametrize("basis", ["linear", "bspline"])
def test_offset_across_the_fiber(basis):
    # Along +x, seen from above (D = -z): D x T = -y, so an offset o along +y is h = -o/r.
    # Also an oblique ray: h = ((O - axis) . normalize(D x T)) / r for a straight fiber.
    offsets = np.linspace(-0.9, 0.9, 7) * RADIUS
    results = {}
    for shape in ("round", "flat"):
        scene = _straight_fiber(shape, basis)
        origins, directions = _down(np.stack([np.full(7, 0.1), offsets, np.full(7, 3.0)], 1))
        oblique = np.array([0.3, 0.2, -1.0], np.float32)
        b = np.cross(oblique, [1, 0, 0])
        b /= np.linalg.norm(b)
        start = np.stack([np.full(7, 0.1), np.zeros(7), np.zeros(7)], 1) - 3.0 * oblique
        start = (start + offsets[:, None] * b).astype(np.float32)
        hits = T.trace_primary(
            scene, np.concatenate([origins, start]), np.concatenate([directions, np.tile(oblique, (7, 1))])
        )
        assert np.all(hits.kind == T.KIND_HAIR)
        expected = np.concatenate([-offsets, offsets]) / RADIUS
        np.testing.assert_allclose(hits.h, expected, atol=0.02)
        np.testing.assert_allclose(np.linalg.norm(hits.normal, axis=1), 1.0, atol=1e-5)
        results[shape] = hits
        scene.close()
    # Same convention for round and flat, and the flat normal is the round fiber's.
    np.testing.assert_allclose(results["flat"].h, results["round"].h, atol=0.02)
    np.testing.assert_allclose(results["flat"].normal, results["round"].normal, atol=0.03)
    # Round: the normal is the radial direction of the tube at the hit.
    hits = results["round"]
    radial = hits.position - hits.position * [1, 0, 0]
    np.testing.assert_allclose(hits.normal, radial / RADIUS, atol=2e-3)


def test_tiny_radius_and_nan_curves():
    scene = E.EmbreeScene()
    points = np.array(
        [[-3, 0, 0], [-1, 0, 0], [1, 0, 0], [3, 0, 0], [-3, 1, 0], [-1, 1, 0], [np.nan, 1, 0], [3, 1, 0]],
        np.float32,
    )
    scene.add_curves(
        points,
        np.full(8, 1e-6, np.float32),
        np.array([0, 4], np.uint32),
        "bspline",
        "round",
        np.array([0, 1], np.int32),
    )
    scene.commit()
    # Off the exact centre line: on AVX2 machines (no AVX-512) Embree misses a ray through the
    # very axis of a curve thinner than ~1e-5 (a measure-zero case for jittered camera rays).
    hits = T.trace_primary(scene, *_down([[3e-7, 0.0, 1.0], [3e-7, 1.0, 1.0]]))
    assert hits.kind[0] == T.KIND_HAIR and hits.t[0] == pytest.approx(1.0, abs=1e-5)
    assert hits.kind[1] == T.KIND_MISS  # Embree drops the curve with a NaN control point
    scene.close()


@pytest.mark.parametrize("ribbons", [False, True])
def test_update_curves_moves_the_hit_after_commit(ribbons):
    scene = E.EmbreeScene(shadow_ribbons=ribbons)
    points = np.array([[-3, 0, 0], [-1, 0, 0], [1, 0, 0], [3, 0, 0]], np.float32)
    scene.add_curves(
        points, np.full(4, RADIUS), np.array([0], np.uint32), "bspline", "round", np.array([5], np.int32)
    )
    scene.commit()
    origins, directions = _down([[0.0, 0.0, 2.0], [0.0, 1.0, 2.0]])
    assert list(T.trace_primary(scene, origins, directions).kind) == [T.KIND_HAIR, T.KIND_MISS]
    assert list(_shadow(scene, origins, directions, af=0.5).n_cross) == [1, 0]
    scene.update_curves(0, points + [0, 1, 0], np.full(4, 2 * RADIUS))
    assert scene.max_radius(0) == pytest.approx(2 * RADIUS)
    with pytest.raises(E.EmbreeError, match="commit"):
        T.trace_primary(scene, origins, directions)
    scene.commit()
    hits = T.trace_primary(scene, origins, directions)
    assert list(hits.kind) == [T.KIND_MISS, T.KIND_HAIR]
    assert hits.t[1] == pytest.approx(2.0 - 2 * RADIUS, abs=1e-4)
    assert list(_shadow(scene, origins, directions, af=0.5).n_cross) == [0, 1]
    scene.close()


# --- shadow paths ---------------------------------------------------------------------------
R_SHADOW = 0.01


def _fiber_stack(n_fibers, spacing, basis, shape, reverse=False, triangle_below=False, **scene_options):
    """n_fibers straight fibers along x (4 segments each, joints at x = -1, 0, 1), stacked
    downward along -z ``spacing`` apart; fiber k is item 100 + k. Shape 'ribbons' is round
    curves in a scene that traces shadow rays against ribbons."""
    xs = np.arange(-2, 3) if basis == "linear" else np.arange(-3, 4)
    if reverse:
        xs = xs[::-1]
    points, first, items = [], [], []
    step = 1 if basis == "linear" else 3
    for k in range(n_fibers):
        base = len(points)
        points += [(x, 0.0, -k * spacing) for x in xs]
        first += [base + s for s in range(len(xs) - step)]
        items += [100 + k] * (len(xs) - step)
    scene = E.EmbreeScene(shadow_ribbons=shape == "ribbons", **scene_options)
    points = np.array(points, np.float32)
    scene.add_curves(
        points,
        np.full(len(points), R_SHADOW, np.float32),
        np.array(first, np.uint32),
        basis,
        "round" if shape == "ribbons" else shape,
        np.array(items, np.int32),
    )
    if triangle_below:
        z = -n_fibers * spacing - 0.5
        scene.add_triangles(
            np.array([[-9, -9, z], [9, -9, z], [0, 9, z]], np.float32),
            np.array([[0, 1, 2]], np.uint32),
            np.array([0], np.int32),
        )
    scene.commit()
    return scene


def _shadow(
    scene, origins, directions, af, beta2=0.0, item_set=None, exclude=-1, cutoff=-1e30, tfar=np.inf, n_theta=9
):
    af = np.broadcast_to(np.asarray(af, float), (n_theta, 3)) if np.ndim(af) < 3 else af
    af = af[None] if af.ndim == 2 else af
    beta2 = np.broadcast_to(np.asarray(beta2, float), af.shape)
    item_set = np.zeros(200, np.int32) if item_set is None else item_set
    exclude = np.full(len(origins), exclude)
    return T.shadow_paths(
        scene,
        np.asarray(origins, np.float32),
        np.asarray(directions, np.float32),
        tfar,
        exclude,
        item_set,
        af,
        beta2,
        cutoff,
    )


def _rays_through_stack(theta_deg):
    """Rays from z = 0.5 down through the stack at inclination theta to +x, at the segment
    joint x = 0 and elsewhere, across the fiber at several lateral offsets."""
    theta = math.radians(theta_deg)
    direction = np.array([math.sin(theta), 0.0, -math.cos(theta)])
    origins = []
    for x in (0.0, 0.37, -0.61):
        for y in (0.0, 0.5 * R_SHADOW, -0.9 * R_SHADOW):
            origins.append(np.array([x, y, 0.0]) - 0.5 / math.cos(theta) * direction)
    return np.array(origins), np.tile(direction, (len(origins), 1))


@pytest.mark.parametrize("shape", ["round", "flat", "ribbons"])
@pytest.mark.parametrize("basis", ["linear", "bspline"])
def test_every_fiber_crossed_once_even_nearly_touching(basis, shape):
    n_fibers = 12
    scene = _fiber_stack(n_fibers, 2 * R_SHADOW * (1 + 1e-3), basis, shape)
    for theta in (0.0, 50.0, -80.0):
        origins, directions = _rays_through_stack(theta)
        paths = _shadow(scene, origins, directions, af=0.5, beta2=0.01)
        assert list(paths.n_cross) == [n_fibers] * len(origins), theta
        assert not paths.blocked.any()
        np.testing.assert_allclose(paths.log_tf, n_fibers * math.log(0.5), rtol=1e-5)
        np.testing.assert_allclose(paths.sigma2, n_fibers * 0.01, rtol=1e-5)
    scene.close()


def test_high_quality_robust_build_counts_the_same():
    # RTC_BUILD_QUALITY_HIGH may report one hit several times (Embree docs).
    n_fibers = 12
    scene = _fiber_stack(
        n_fibers, 2 * R_SHADOW * (1 + 1e-3), "catmullRom", "round", build_quality="high", robust=True
    )
    origins, directions = _rays_through_stack(30.0)
    assert list(_shadow(scene, origins, directions, af=0.5).n_cross) == [n_fibers] * 9
    assert np.all(T.trace_primary(scene, origins, directions).item == 100)
    scene.close()
    with pytest.raises(ValueError, match="build_quality"):
        E.EmbreeScene(build_quality="best")


@pytest.mark.parametrize("shape", ["round", "ribbons"])
def test_exclude_item_only_at_the_start_and_triangle_blocks(shape):
    n_fibers, spacing = 6, 0.05
    scene = _fiber_stack(n_fibers, spacing, "bspline", shape, triangle_below=True)
    origins, directions = _rays_through_stack(0.0)
    # Camera rays still see the round tube (and the triangle below it).
    hits = T.trace_primary(scene, origins, directions)
    depth = np.sqrt(R_SHADOW**2 - origins[:, 1] ** 2)
    np.testing.assert_allclose(hits.t, 0.5 - depth, atol=1e-5)
    paths = _shadow(scene, origins, directions, af=0.5, exclude=103)
    assert paths.blocked.all()
    # Far from the ray's start the excluded strand is an ordinary crossing (a curl of it).
    paths = _shadow(scene, origins, directions, af=0.5, exclude=103, tfar=0.5 + 0.3 + 0.2)
    assert not paths.blocked.any()
    assert list(paths.n_cross) == [n_fibers] * len(origins)
    # Rays that start on fiber 103's top surface (its shading points) skip its own chord
    # and count the two fibers below it; without the exclusion they count three.
    start = origins.copy()
    start[:, 2] = -3 * spacing + depth + 1e-4
    for exclude, expected in ((103, 2), (-1, 3)):
        paths = _shadow(scene, start, directions, af=0.5, exclude=exclude, tfar=2.5 * spacing + 0.1)
        assert list(paths.n_cross) == [expected] * len(origins), (exclude, paths.n_cross)
        np.testing.assert_allclose(paths.log_tf, expected * math.log(0.5), rtol=1e-5)
    scene.close()


@pytest.mark.parametrize("shape", ["round", "flat", "ribbons"])
def test_a_strand_that_curls_back_shadows_itself(shape):
    # One strand (item 7) as a hairpin: along +x at z = 0, then back along -x at z = -0.3.
    points = np.array([(-1, 0, 0), (1, 0, 0), (1, 0, -0.3), (-1, 0, -0.3)], np.float32)
    scene = E.EmbreeScene(shadow_ribbons=shape == "ribbons")
    scene.add_curves(
        points,
        np.full(4, R_SHADOW, np.float32),
        np.array([0, 1, 2], np.uint32),
        "linear",
        "round" if shape == "ribbons" else shape,
        np.full(3, 7, np.int32),
    )
    scene.commit()
    start = np.array([[x, 0.0, R_SHADOW + 1e-4] for x in (-0.5, 0.1, 0.6)])
    down = np.tile([0.0, 0.0, -1.0], (3, 1))
    paths = _shadow(scene, start, down, af=0.5, exclude=7, tfar=1.0)
    assert list(paths.n_cross) == [1, 1, 1]  # its own chord skipped, the far leg counted
    paths = _shadow(scene, start, down, af=0.5, exclude=7, tfar=0.2)
    assert list(paths.n_cross) == [0, 0, 0]
    scene.close()


def test_dedupe_ring_keeps_long_walks_exact():
    # More fibers than the dedupe ring holds: every fiber still counted exactly once.
    n_fibers = 40
    scene = _fiber_stack(n_fibers, 2 * R_SHADOW * (1 + 1e-3), "bspline", "round")
    origins, directions = _rays_through_stack(30.0)
    for capacity in (4, 256):
        paths = T.shadow_paths(
            scene,
            origins.astype(np.float32),
            directions.astype(np.float32),
            np.inf,
            np.full(len(origins), -1),
            np.zeros(200, np.int32),
            np.full((1, 9, 3), 0.99),
            np.zeros((1, 9, 3)),
            -1e30,
            max_crossings=capacity,
        )
        assert list(paths.n_cross) == [n_fibers] * len(origins), capacity
    scene.close()


def test_table_lookup_in_theta_and_per_item_sets():
    n_fibers = 8
    n_theta = 33
    grid = np.linspace(-math.pi / 2, math.pi / 2, n_theta)
    # Linear in theta, so linear interpolation is exact; a different set for odd fibers.
    af = np.stack([np.stack([0.6 + 0.2 * grid / (math.pi / 2)] * 3, 1), np.stack([0.9 - 0.05 * grid] * 3, 1)])
    af[:, :, 1] *= 0.9
    beta2 = np.stack([np.stack([0.01 + 0.002 * grid] * 3, 1)] * 2)
    item_set = np.zeros(200, np.int32)
    item_set[100 + np.arange(1, n_fibers, 2)] = 1
    for reverse, shape in ((False, "flat"), (True, "flat"), (True, "round")):
        scene = _fiber_stack(n_fibers, 0.05, "bspline", shape, reverse=reverse)
        origins, directions = _rays_through_stack(40.0)
        theta = math.radians(-40.0 if reverse else 40.0)  # the tangent points root -> tip
        paths = T.shadow_paths(
            scene, origins, directions, np.inf, np.full(len(origins), -1), item_set, af, beta2
        )
        even = 0.6 + 0.2 * theta / (math.pi / 2)
        odd = 0.9 - 0.05 * theta
        expected = 4 * math.log(even) + 4 * math.log(odd)
        np.testing.assert_allclose(paths.log_tf[:, 0], expected, rtol=1e-4)
        np.testing.assert_allclose(paths.log_tf[:, 1], expected + 8 * math.log(0.9), rtol=1e-4)
        np.testing.assert_allclose(paths.sigma2, 8 * (0.01 + 0.002 * theta), rtol=1e-4)
        scene.close()


def test_early_stop_at_the_cutoff():
    n_fibers = 20
    scene = _fiber_stack(n_fibers, 0.05, "bspline", "round")
    origins, directions = _rays_through_stack(0.0)
    cutoff = 10.5 * math.log(0.5)
    paths = _shadow(scene, origins, directions, af=0.5, cutoff=cutoff)
    assert list(paths.n_cross) == [11] * len(origins)
    np.testing.assert_allclose(paths.log_tf, 11 * math.log(0.5), rtol=1e-5)
    assert (paths.log_tf < cutoff).all() and not paths.blocked.any()
    # One channel that stays bright keeps the walk going to the end.
    af = np.tile([0.5, 0.5, 0.99], (9, 1))
    paths = _shadow(scene, origins, directions, af=af, cutoff=cutoff)
    assert list(paths.n_cross) == [n_fibers] * len(origins)
    scene.close()


def test_shadow_invalid_and_empty_rays():
    scene = _fiber_stack(3, 0.05, "bspline", "round")
    origins = np.array([[0, 0, 1], [0, 0, 1], [np.nan, 0, 1], [0, 0, 1]], np.float32)
    directions = np.array([[0, 0, -1], [0, 0, 0], [0, 0, -1], [0, 0, -1]], np.float32)
    paths = _shadow(scene, origins, directions, af=0.5, tfar=np.array([9, 9, 9, 0.5]))
    assert list(paths.n_cross) == [3, 0, 0, 0] and not paths.blocked.any()
    assert np.all(paths.log_tf[1:] == 0)
    empty = _shadow(scene, np.zeros((0, 3)), np.zeros((0, 3)), af=0.5)
    assert empty.n_cross.shape == (0,) and empty.log_tf.shape == (0, 3)
    with pytest.raises(ValueError, match="af_table"):
        T.shadow_paths(scene, origins, directions, 9.0, -1, np.zeros(1), np.ones((9, 3)), np.ones((9, 3)))
    scene.close()
