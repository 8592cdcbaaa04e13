"""Large grooms: the extraction's memory, the chunked transform and the compact BVH
(docs/scale.md). Each check runs at a small scale; bench/bench_scale.py measures big ones."""

from __future__ import annotations

import tracemalloc

import numpy as np
import pytest

import usdhair  # noqa: F401  (registers the schema first)
from usdhair.embree import binding as E
from usdhair.embree import trace
from usdhair.rendering import delegate as delegate_mod
from usdhair.usd import scene as S


def _reference_layout(counts, basis, wrap):
    """``a``, ``b``, ``w`` per expanded point, one curve at a time (the definition)."""
    order, vstep = (2, 1) if basis == "linear" else (4, 3 if basis == "bezier" else 1)
    periodic = wrap == "periodic"
    pinned = wrap == "pinned" and basis in ("bspline", "catmullRom")
    a, b, w = [], [], []
    start = 0
    for count in counts:
        count = int(count)
        if periodic:
            local = [k % count for k in range(count + order - vstep)]
            other, weight = local, [0.0] * len(local)
        elif pinned:
            local = [min(max(k - 1, 0), count - 1) for k in range(count + 2)]
            other = [1] + local[1:-1] + [count - 2]
            weight = [1.0] + [0.0] * count + [1.0]
        else:
            local = other = list(range(count))
            weight = [0.0] * count
        a += [start + i for i in local]
        b += [start + i for i in other]
        w += weight
        start += count
    return np.array(a), np.array(b), np.array(w, np.float32)


@pytest.mark.parametrize(
    "basis,wrap",
    [
        ("linear", "nonperiodic"),
        ("linear", "periodic"),
        ("bezier", "nonperiodic"),
        ("bspline", "nonperiodic"),
        ("bspline", "pinned"),
        ("bspline", "periodic"),
        ("catmullRom", "pinned"),
        ("bezier", "pinned"),  # pinned means nothing for bezier: no phantoms
    ],
)
def test_curve_layout_matches_its_definition(basis, wrap):
    counts = np.random.default_rng(3).integers(4, 12, size=57).astype(np.int64)
    if basis == "bezier":
        counts = 3 * (counts // 3) + (0 if wrap == "periodic" else 1)
    layout = S._curve_layout(counts, basis, wrap)
    a, b, w = _reference_layout(counts, basis, wrap)
    np.testing.assert_array_equal(layout.a, a)
    np.testing.assert_array_equal(layout.b[w != 0], b[w != 0])  # b is only read there
    np.testing.assert_array_equal(layout.w, w)
    assert layout.point_offset[-1] == len(a)


def test_chunked_transform_equals_the_whole_array(monkeypatch):
    rng = np.random.default_rng(5)
    points = rng.normal(size=(10_007, 3)).astype(np.float32) * 40.0
    matrix = np.eye(4)
    matrix[:3, :3] = rng.normal(size=(3, 3))
    matrix[:3, 3] = [1e6, -2.5e5, 3.0]
    whole = (points.astype(np.float64) @ matrix[:3, :3].T + matrix[:3, 3]).astype(np.float32)
    for chunk in (1, 1000, 4096, 1 << 20):
        monkeypatch.setattr(S, "WORLD_CHUNK", chunk)
        np.testing.assert_array_equal(S._to_world(points, matrix), whole)


def test_extraction_peak_memory_per_control_point(tmp_path):
    """Extracting a pinned B-spline groom peaks at a bounded multiple of what it keeps
    (~31 bytes per control point; 124 bytes before the layout and transform were reworked)."""
    from usdhair import groom

    from pxr import Usd

    stage = groom.build_groom_stage("curly", strands=3000, seed=0)
    S.extract_scene(stage, Usd.TimeCode.Default())  # warm any caches outside the measure
    tracemalloc.start()
    try:
        scene = S.extract_scene(stage, Usd.TimeCode.Default())
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()
    points = sum(batch.points.shape[0] for batch in scene.curves)
    assert peak / points < 90, f"{peak / points:.0f} bytes per control point"


def test_compact_bvh_is_chosen_by_size_and_environment(monkeypatch):
    monkeypatch.delenv(delegate_mod.COMPACT_ENV, raising=False)
    assert not delegate_mod.compact_bvh(1000)
    assert delegate_mod.compact_bvh(delegate_mod.COMPACT_SEGMENTS + 1)
    monkeypatch.setenv(delegate_mod.COMPACT_ENV, "1")
    assert delegate_mod.compact_bvh(10)
    monkeypatch.setenv(delegate_mod.COMPACT_ENV, "0")
    assert not delegate_mod.compact_bvh(10**9)


def _scene_of(batch, compact):
    scene = E.EmbreeScene(compact=compact)
    scene.add_curves(batch.points, batch.radii, batch.segment_index, batch.basis, "round", batch.segment_item)
    scene.commit()
    return scene


def test_compact_bvh_finds_the_same_closest_hits():
    from usdhair import groom

    from pxr import Usd

    stage = groom.build_groom_stage("curly", strands=400, seed=1)
    batch = S.extract_scene(stage, Usd.TimeCode.Default()).curves[0]
    rng = np.random.default_rng(2)
    centre = batch.points.mean(axis=0)
    span = float(np.ptp(batch.points, axis=0).max())
    targets = centre + rng.uniform(-0.5, 0.5, size=(20_000, 3)) * span
    origins = (centre + np.array([0.0, 0.0, 3.0 * span])).astype(np.float32)
    origins = np.repeat(origins[None], len(targets), axis=0)
    directions = targets - origins
    directions = (directions / np.linalg.norm(directions, axis=1, keepdims=True)).astype(np.float32)
    hits = {}
    for compact in (False, True):
        scene = _scene_of(batch, compact)
        hits[compact] = trace.trace_primary(scene, origins, directions)
        scene.close()
    plain, compact = hits[False], hits[True]
    assert (plain.kind == trace.KIND_HAIR).sum() > 1000
    same = plain.segment == compact.segment
    assert same.mean() > 0.999  # a tie between overlapping fibers may go either way
    np.testing.assert_array_equal(plain.kind, compact.kind)
    np.testing.assert_allclose(plain.t[same], compact.t[same], rtol=1e-5)


def test_extracted_vertices_are_read_by_embree_in_place():
    """An extracted batch's points and radii are views of one (N, 4) array that Embree
    shares (no copy of the control points); the index and item arrays are shared too."""
    from usdhair import groom

    from pxr import Usd

    stage = groom.build_groom_stage("curly", strands=50, seed=0)
    batch = S.extract_scene(stage, Usd.TimeCode.Default()).curves[0]
    vertices = E.interleaved_vertices(batch.points, batch.radii)
    assert vertices is not None and vertices.shape == (batch.points.shape[0], 4)
    scene = _scene_of(batch, compact=False)
    row = scene.geometry_table[0]
    assert row[E.GT_VERTEX_PTR] == vertices.ctypes.data
    assert row[E.GT_INDEX_PTR] == batch.segment_index.ctypes.data
    assert row[E.GT_ITEM_PTR] == batch.segment_item.ctypes.data
    scene.close()
    # Separate arrays (or strided copies) are still copied into Embree's own buffer.
    assert E.interleaved_vertices(batch.points.copy(), batch.radii.copy()) is None


def test_shared_and_copied_vertices_give_the_same_hits_and_updates():
    from usdhair import groom

    from pxr import Usd

    stage = groom.build_groom_stage("curly", strands=300, seed=4)
    batch = S.extract_scene(stage, Usd.TimeCode.Default()).curves[0]
    rng = np.random.default_rng(7)
    lo, hi = batch.points.min(axis=0), batch.points.max(axis=0)
    origins = rng.uniform(lo, hi, size=(5000, 3)).astype(np.float32)
    directions = rng.normal(size=(5000, 3))
    directions = (directions / np.linalg.norm(directions, axis=1, keepdims=True)).astype(np.float32)
    shared = E.EmbreeScene(shadow_ribbons=True)
    shared.add_curves(
        batch.points, batch.radii, batch.segment_index, batch.basis, "round", batch.segment_item
    )
    copied = E.EmbreeScene(shadow_ribbons=True)
    copied.add_curves(
        batch.points.copy(), batch.radii.copy(), batch.segment_index, batch.basis, "round", batch.segment_item
    )
    for scene in (shared, copied):
        scene.commit()
    first = [trace.trace_primary(scene, origins, directions) for scene in (shared, copied)]
    for a, b in zip(*first):
        np.testing.assert_array_equal(a, b)
    # Moved points: an interleaved array is read in place, a plain one copied; the
    # arrays the shared scene read before are left as they were.
    before = batch.points.copy()
    moved = np.empty((batch.points.shape[0], 4), np.float32)
    moved[:, :3] = batch.points + np.float32(0.01)
    moved[:, 3] = batch.radii
    shared.update_curves(0, moved[:, :3], moved[:, 3])
    assert shared.geometry_table[0, E.GT_VERTEX_PTR] == moved.ctypes.data
    assert shared.shadow_geometry_table[0, E.GT_VERTEX_PTR] == moved.ctypes.data
    copied.update_curves(0, moved[:, :3].copy(), moved[:, 3].copy())
    for scene in (shared, copied):
        scene.commit()
    np.testing.assert_array_equal(batch.points, before)
    second = [trace.trace_primary(scene, origins, directions) for scene in (shared, copied)]
    for a, b in zip(*second):
        np.testing.assert_array_equal(a, b)
    assert not np.array_equal(first[0].t, second[0].t)
    shared.update_curves(0, moved[:, :3].copy(), moved[:, 3].copy())  # shared, given a plain array
    assert shared.geometry_table[0, E.GT_VERTEX_PTR] != moved.ctypes.data
    shared.commit()
    third = trace.trace_primary(shared, origins, directions)
    for a, b in zip(third, second[1]):
        np.testing.assert_array_equal(a, b)
    shared.close()
    copied.close()


def test_unique_rows_agrees_with_numpy():
    from usdhair.shading import dual

    rng = np.random.default_rng(9)
    uniform = np.repeat(rng.normal(size=(1, 7)), 500, axis=0)
    mixed = rng.integers(0, 3, size=(500, 7)).astype(np.float64)
    signed = np.zeros((4, 2))
    signed[2, 1] = -0.0
    for keys in (uniform, mixed, signed, uniform[:1]):
        got = dual.unique_rows(keys)
        want = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
        np.testing.assert_array_equal(got[0], want[0])
        np.testing.assert_array_equal(got[1], want[1].reshape(-1))
        np.testing.assert_array_equal(got[2], want[2])


def test_curve_knots_are_small_and_evaluated_where_they_are_read():
    """Knots keep 16 bytes per run of joined segments (about one a curve; not their points
    or curves: 57 M knots at 1 M strands), and ``points`` / ``items`` give each knot the
    curve's axis at its segment's end and its curve, across batches of different bases."""
    from types import SimpleNamespace

    from usdhair import groom
    from usdhair.embree.shadows import curve_knots

    from pxr import Usd

    batches = []
    for style, seed in (("curly", 3), ("straight", 4)):
        stage = groom.build_groom_stage(style, strands=60, seed=seed)
        batches += S.extract_scene(stage, Usd.TimeCode.Default()).curves
    scene = SimpleNamespace(curves=batches)
    knots = curve_knots(scene)
    assert knots.n_segments == sum(len(b.segment_index) for b in batches)
    n_curves = sum(b.curve_count for b in batches)
    assert knots.nbytes <= 16 * n_curves
    # Segment s of batch b runs from knot knot_of(s) (u = 0) to the next (u = 1).
    offset = 0
    for batch in batches:
        vertices = E.flat_control_points(batch.points, batch.radii)
        basis = E.BASIS_CODES[batch.basis]
        for s in np.random.default_rng(5).choice(len(batch.segment_index), 40, replace=False):
            first = int(knots.knot_of([offset + s])[0])
            position, tangent, radius = knots.points([first, first + 1])
            for end, u in enumerate((0.0, 1.0)):
                px, py, pz, tx, ty, tz, r = trace.eval_segment(
                    vertices, int(batch.segment_index[s]), basis, u
                )
                np.testing.assert_allclose(position[end], [px, py, pz], rtol=1e-6, atol=1e-6)
                np.testing.assert_allclose(
                    tangent[end], np.array([tx, ty, tz]) / np.linalg.norm([tx, ty, tz]), atol=1e-5
                )
                assert radius[end] == np.float32(r)
            assert list(knots.items([first, first + 1])) == [batch.segment_item[s]] * 2
        offset += len(batch.segment_index)


def _reference_segment_knots(item, u0, du, first_knot):
    """The numpy definition ``curve_knots`` replaced (~25 bytes a segment of temporaries):
    a segment continues the previous one when of one curve and meeting it in u."""
    n = len(item)
    joined = np.zeros(n, np.bool_)
    joined[1:] = item[1:] == item[:-1]
    reached = u0[:-1] + du[:-1]
    joined[1:] &= np.abs(u0[1:] - reached) <= 1e-5 + 1e-5 * np.abs(reached)
    start = np.cumsum(~joined, dtype=np.int64)
    runs = int(start[-1]) if n else 0
    return (start + np.arange(-1, n - 1, dtype=np.int64) + first_knot).astype(np.int32), runs


def test_curve_knots_number_knots_as_the_numpy_definition():
    """The runs of ``curve_knots`` number the knots exactly as the array form did, and a
    knot maps back to its segment and end: joined runs, a curve split into pieces (a gap
    in u), a new curve, values at the float32 tolerance, two batches."""
    from types import SimpleNamespace

    from usdhair.embree.shadows import curve_knots

    rng = np.random.default_rng(11)
    batches = []
    for n_curves in (500, 37):
        per_curve = rng.integers(1, 9, n_curves)
        item = np.repeat(np.arange(n_curves, dtype=np.int32), per_curve)
        local = np.concatenate([np.arange(k) for k in per_curve])
        du = (1.0 / np.repeat(per_curve, per_curve)).astype(np.float32)
        u0 = (local * du).astype(np.float32)
        u0[rng.random(len(u0)) < 0.1] += np.float32(0.01)  # pieces of a curve that do not meet
        near = rng.random(len(u0)) < 0.1  # meeting within, or just outside, the tolerance
        u0[near] += rng.choice([np.float32(5e-6), np.float32(3e-5)], near.sum())
        batches.append(
            SimpleNamespace(
                segment_index=np.zeros(len(item), np.uint32), segment_item=item, segment_u0=u0, segment_du=du
            )
        )
    knots = curve_knots(SimpleNamespace(curves=batches))
    want, n_knots = [], 0
    for batch in batches:
        numbered, runs = _reference_segment_knots(
            batch.segment_item, batch.segment_u0, batch.segment_du, n_knots
        )
        want.append(numbered)
        n_knots += len(numbered) + runs
    want = np.concatenate(want)
    segments = np.arange(len(want))
    np.testing.assert_array_equal(knots.knot_of(segments), want)
    assert len(knots) == n_knots
    # Every knot back to (segment, end): u = 0 knots of their segment, the rest u = 1 ones.
    for b, (rows, _, local, at_end) in enumerate(knots._by_batch(np.arange(n_knots))):
        first = sum(len(x.segment_item) for x in batches[:b])
        knot = np.arange(n_knots)[rows]
        np.testing.assert_array_equal(want[first + local] + at_end, knot)
