"""The ctypes binding: struct layouts checked against what the bundled Embree really writes."""

import ctypes

import numpy as np
import pytest

from usdhair.embree import binding as E


def _triangle_scene():
    scene = E.EmbreeScene()
    scene.add_triangles(
        np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32),
        np.array([[0, 1, 2]], np.uint32),
        np.array([7], np.int32),
    )
    scene.commit()
    return scene


def _rayhit_block(origin, direction):
    block = E.aligned_empty(E.RAYHIT_BYTES)
    words = block.view(np.uint32)
    floats = block.view(np.float32)
    words[:] = 0xABCDABCD  # sentinel: which words does Embree write?
    floats[E.W_ORG : E.W_ORG + 3] = origin
    floats[E.W_TNEAR] = 0.0
    floats[E.W_DIR : E.W_DIR + 3] = direction
    floats[E.W_TIME] = 0.0
    floats[E.W_TFAR] = np.inf
    words[E.W_MASK] = 0xFFFFFFFF
    words[E.W_ID] = 0
    words[E.W_FLAGS] = 0
    words[E.W_GEOM_ID] = E.RTC_INVALID_GEOMETRY_ID
    return block, words, floats


def test_struct_sizes_match_embree_4_headers():
    assert ctypes.sizeof(E.RTCRay) == 48
    assert ctypes.sizeof(E.RTCHit) == 48
    assert ctypes.sizeof(E.RTCRayHit) == E.RAYHIT_BYTES == 96
    assert ctypes.sizeof(E.RTCRayQueryContext) == 8
    assert ctypes.sizeof(E.RTCIntersectArguments) == 32
    assert ctypes.sizeof(E.RTCOccludedArguments) == 32
    assert ctypes.sizeof(E.RTCFilterFunctionNArguments) == 48
    assert E.RTCFilterFunctionNArguments.N.offset == 40
    assert E.RTCOccludedArguments.context.offset == 8


def test_word_offsets_agree_with_the_ctypes_structs():
    hit = E.RTCRayHit.hit.offset
    assert hit == 48
    pairs = [
        (E.W_ORG, E.RTCRay.org_x.offset),
        (E.W_TNEAR, E.RTCRay.tnear.offset),
        (E.W_DIR, E.RTCRay.dir_x.offset),
        (E.W_TFAR, E.RTCRay.tfar.offset),
        (E.W_MASK, E.RTCRay.mask.offset),
        (E.W_FLAGS, E.RTCRay.flags.offset),
        (E.W_NG, hit + E.RTCHit.Ng_x.offset),
        (E.W_U, hit + E.RTCHit.u.offset),
        (E.W_V, hit + E.RTCHit.v.offset),
        (E.W_PRIM_ID, hit + E.RTCHit.primID.offset),
        (E.W_GEOM_ID, hit + E.RTCHit.geomID.offset),
        (E.W_INST_ID, hit + E.RTCHit.instID.offset),
        (E.W_INST_PRIM_ID, hit + E.RTCHit.instPrimID.offset),
    ]
    for word, offset in pairs:
        assert 4 * word == offset


def test_embree_writes_the_hit_fields_where_the_layout_says():
    scene = _triangle_scene()
    block, words, floats = _rayhit_block([0.25, 0.5, 5.0], [0.0, 0.0, -1.0])
    E.library().rtcIntersect1(scene.handle, block.ctypes.data, None)
    assert floats[E.W_TFAR] == pytest.approx(5.0)
    assert words[E.W_GEOM_ID] == 0 and words[E.W_PRIM_ID] == 0
    assert floats[E.W_U] == pytest.approx(0.25) and floats[E.W_V] == pytest.approx(0.5)
    ng = floats[E.W_NG : E.W_NG + 3]
    assert abs(ng[2]) > 0 and ng[0] == 0 and ng[1] == 0
    # instID[0] and instPrimID[0] are written (invalid: no instance), the 12 bytes of
    # alignment padding after them are not.
    assert words[E.W_INST_ID] == E.RTC_INVALID_GEOMETRY_ID
    assert words[E.W_INST_PRIM_ID] == E.RTC_INVALID_GEOMETRY_ID
    assert list(words[21:24]) == [0xABCDABCD] * 3
    scene.close()


def test_one_instance_level_with_instance_primitive_ids():
    # Through an instance, word 20 holds instPrimID[0] (0 for a plain instance) if the build
    # has instance arrays, or instID[1] (invalid) if it had two instance levels instead.
    lib = E.library()
    inner = _triangle_scene()
    outer = E.EmbreeScene()
    outer.add_triangles(
        np.array([[10, 10, 0], [11, 10, 0], [10, 11, 0]], np.float32),
        np.array([[0, 1, 2]], np.uint32),
        np.array([0], np.int32),
    )
    instance = lib.rtcNewGeometry(E.device(), E.RTC_GEOMETRY_TYPE_INSTANCE)
    lib.rtcSetGeometryInstancedScene(instance, inner.handle)
    identity = np.array([1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0], np.float32)
    lib.rtcSetGeometryTransform(instance, 0, E.RTC_FORMAT_FLOAT3X4_COLUMN_MAJOR, identity.ctypes.data)
    lib.rtcCommitGeometry(instance)
    instance_id = lib.rtcAttachGeometry(outer.handle, instance)
    outer.commit()
    block, words, floats = _rayhit_block([0.25, 0.25, 5.0], [0.0, 0.0, -1.0])
    words[E.W_INST_ID] = E.RTC_INVALID_GEOMETRY_ID
    lib.rtcIntersect1(outer.handle, block.ctypes.data, None)
    E.check_errors("instance test")
    assert instance_id == 1
    assert words[E.W_GEOM_ID] == 0
    assert words[E.W_INST_ID] == 1
    assert words[E.W_INST_PRIM_ID] == 0
    lib.rtcReleaseGeometry(instance)
    outer.close()
    inner.close()


def test_library_found_in_the_wheel_and_override(monkeypatch, tmp_path):
    path = E.find_library()
    assert path.name.startswith("libembree4") and path.is_file()
    monkeypatch.setenv(E.LIBRARY_ENV, str(path))
    assert E.find_library() == path
    monkeypatch.setenv(E.LIBRARY_ENV, str(tmp_path / "missing.so"))
    with pytest.raises(E.EmbreeError, match=E.LIBRARY_ENV):
        E.find_library()
    assert E.version() >= 40400


def test_one_device_per_process():
    assert E.device() == E.device()


def test_embree_errors_are_raised():
    E.library().rtcNewGeometry(E.device(), 999)  # no such geometry type
    with pytest.raises(E.EmbreeError, match="invalid geometry type"):
        E.check_errors("test")
    E.check_errors("after")  # cleared


def test_aligned_empty_is_aligned():
    for size in (1, 48, 96, 200):
        assert E.aligned_empty(size).ctypes.data % 16 == 0


def test_input_validation():
    scene = E.EmbreeScene()
    points = np.zeros((4, 3), np.float32)
    with pytest.raises(ValueError, match="control point"):
        scene.add_curves(
            points, np.ones(4), np.array([1], np.uint32), "bspline", "round", np.array([0], np.int32)
        )
    with pytest.raises(ValueError, match="basis"):
        scene.add_curves(
            points, np.ones(4), np.array([0], np.uint32), "hermite", "round", np.array([0], np.int32)
        )
    with pytest.raises(ValueError, match="shape"):
        scene.add_curves(
            points, np.ones(4), np.array([0], np.uint32), "linear", "tube", np.array([0], np.int32)
        )
    with pytest.raises(ValueError, match="radii"):
        scene.add_curves(
            points, np.ones(3), np.array([0], np.uint32), "linear", "round", np.array([0], np.int32)
        )
    mesh = scene.add_triangles(points[:3], np.array([[0, 1, 2]], np.uint32), np.array([0]))
    with pytest.raises(ValueError, match="not a curve geometry"):
        scene.update_curves(mesh, points, np.ones(4))
    with pytest.raises(ValueError, match="past the vertex"):
        scene.add_triangles(points[:3], np.array([[0, 1, 3]], np.uint32), np.array([0]))
    scene.close()


def test_geometry_table_and_lifetime():
    scene = E.EmbreeScene()
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], np.float32)
    curves = scene.add_curves(
        points,
        np.full(4, 0.1),
        np.array([0, 1, 2], np.uint32),
        "linear",
        "flat",
        np.array([5, 5, 5], np.int32),
    )
    mesh = scene.add_triangles(
        points[:3] + [0, 1, 0], np.array([[0, 1, 2]], np.uint32), np.array([3], np.int32)
    )
    table = scene.geometry_table
    assert (curves, mesh) == (0, 1) and table.shape == (2, E.GT_COLUMNS)
    assert table[curves, E.GT_KIND] == E.GEOM_KIND_CURVES
    assert table[curves, E.GT_BASIS] == E.BASIS_LINEAR
    assert table[curves, E.GT_SHAPE] == E.SHAPE_FLAT
    assert table[curves, E.GT_PRIM_COUNT] == 3 and table[curves, E.GT_VERTEX_COUNT] == 4
    assert table[mesh, E.GT_KIND] == E.GEOM_KIND_TRIANGLES
    assert scene.max_radius(curves) == pytest.approx(0.1)
    assert scene.shadow_geometry_table is table  # no ribbon BVH asked for
    # The kernels read the control points through this address: (x, y, z, r) floats.
    buffer = np.ctypeslib.as_array((ctypes.c_float * 16).from_address(int(table[curves, E.GT_VERTEX_PTR])))
    assert np.array_equal(buffer.reshape(4, 4)[:, :3], points)
    assert np.allclose(buffer.reshape(4, 4)[:, 3], 0.1)
    assert not scene.committed
    scene.commit()
    assert scene.committed
    scene.update_curves(curves, points + 1.0, np.full(4, 0.2))
    assert not scene.committed
    assert np.allclose(buffer.reshape(4, 4)[:, :3], points + 1.0)
    with scene:
        pass
    scene.close()  # idempotent
    with pytest.raises(E.EmbreeError, match="closed"):
        _ = scene.handle


def test_shadow_ribbons_share_the_control_points():
    scene = E.EmbreeScene(shadow_ribbons=True)
    points = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0], [3, 0, 0]], np.float32)
    curves = scene.add_curves(
        points, np.full(4, 0.1), np.array([0], np.uint32), "bezier", "round", np.array([5], np.int32)
    )
    mesh = scene.add_triangles(points[:3], np.array([[0, 1, 2]], np.uint32), np.array([1]))
    main, ribbons = scene.geometry_table, scene.shadow_geometry_table
    assert scene.shadow_handle != scene.handle
    assert main[curves, E.GT_SHAPE] == E.SHAPE_ROUND
    assert ribbons[curves, E.GT_SHAPE] == E.SHAPE_FLAT
    for column in (E.GT_VERTEX_PTR, E.GT_INDEX_PTR, E.GT_ITEM_PTR, E.GT_MAX_RADIUS):
        assert ribbons[curves, column] == main[curves, column]
        assert ribbons[mesh, column] == main[mesh, column]
    scene.commit()
    scene.close()


def test_linear_neighbour_flags():
    flags = E._linear_neighbor_flags(
        np.array([0, 1, 2, 4, 5], np.uint32), np.array([0, 0, 0, 1, 1], np.int32)
    )
    left, right = E.RTC_CURVE_FLAG_NEIGHBOR_LEFT, E.RTC_CURVE_FLAG_NEIGHBOR_RIGHT
    assert list(flags) == [right, left | right, left, right, left]
