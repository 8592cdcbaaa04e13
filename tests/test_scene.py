"""Stage extraction (usdhair.usd.scene) against hand-computed arrays.

Curve points are authored as P_i = (i, 0, 0), i the prim-wide point index, so an expanded
point's x is the authored index it copies (pinned phantoms reflect: 2·x0 − x1).
"""

import numpy as np
import pytest

import usdhair  # noqa: F401  (registers the schema before pxr is used)
from usdhair.errors import SceneError, StageError
from usdhair.usd.scene import extract_params, extract_scene, open_stage

from pxr import Sdf, Usd, UsdGeom, UsdLux


def stage_from(text: str):
    layer = Sdf.Layer.CreateAnonymous(".usda")
    assert layer.ImportFromString("#usda 1.0\n" + text)
    return Usd.Stage.Open(layer)


def curves_usda(name, *, basis, wrap, counts, widths=None, interpolation=None, extra=""):
    n = sum(counts)
    points = ", ".join(f"({i}, 0, 0)" for i in range(n))
    curve_type = "linear" if basis == "linear" else "cubic"
    basis_line = "" if basis == "linear" else f'uniform token basis = "{basis}"'
    width_line = ""
    if widths is not None:
        meta = f' (interpolation = "{interpolation}")' if interpolation else ""
        width_line = f"float[] widths = [{', '.join(str(w) for w in widths)}]{meta}"
    return f"""
def BasisCurves "{name}" {{
    uniform token type = "{curve_type}"
    {basis_line}
    uniform token wrap = "{wrap}"
    int[] curveVertexCounts = [{", ".join(str(c) for c in counts)}]
    point3f[] points = [{points}]
    {width_line}
    {extra}
}}
"""


# --------------------------------------------------------------------------------------
# Topology: every basis x wrap, hand-computed expansion and segments
# --------------------------------------------------------------------------------------
# basis, wrap -> counts, expanded x per curve, segments per curve, segment_index
TOPOLOGY = {
    ("linear", "nonperiodic"): ([2, 3], [[0, 1], [2, 3, 4]], [1, 2], [0, 2, 3]),
    ("linear", "periodic"): ([3, 4], [[0, 1, 2, 0], [3, 4, 5, 6, 3]], [3, 4], [0, 1, 2, 4, 5, 6, 7]),
    ("linear", "pinned"): ([2, 3], [[0, 1], [2, 3, 4]], [1, 2], [0, 2, 3]),
    ("bezier", "nonperiodic"): ([4, 7], [[0, 1, 2, 3], [4, 5, 6, 7, 8, 9, 10]], [1, 2], [0, 4, 7]),
    ("bezier", "periodic"): ([3, 6], [[0, 1, 2, 0], [3, 4, 5, 6, 7, 8, 3]], [1, 2], [0, 4, 7]),
    ("bezier", "pinned"): ([4, 7], [[0, 1, 2, 3], [4, 5, 6, 7, 8, 9, 10]], [1, 2], [0, 4, 7]),
    ("bspline", "nonperiodic"): ([4, 5], [[0, 1, 2, 3], [4, 5, 6, 7, 8]], [1, 2], [0, 4, 5]),
    ("bspline", "periodic"): (
        [3, 4],
        [[0, 1, 2, 0, 1, 2], [3, 4, 5, 6, 3, 4, 5]],
        [3, 4],
        [0, 1, 2, 6, 7, 8, 9],
    ),
    ("bspline", "pinned"): ([2, 3], [[-1, 0, 1, 2], [1, 2, 3, 4, 5]], [1, 2], [0, 4, 5]),
    ("catmullRom", "nonperiodic"): ([4, 5], [[0, 1, 2, 3], [4, 5, 6, 7, 8]], [1, 2], [0, 4, 5]),
    ("catmullRom", "periodic"): (
        [3, 4],
        [[0, 1, 2, 0, 1, 2], [3, 4, 5, 6, 3, 4, 5]],
        [3, 4],
        [0, 1, 2, 6, 7, 8, 9],
    ),
    ("catmullRom", "pinned"): ([2, 3], [[-1, 0, 1, 2], [1, 2, 3, 4, 5]], [1, 2], [0, 4, 5]),
}


@pytest.mark.parametrize("basis", ["linear", "bezier", "bspline", "catmullRom"])
@pytest.mark.parametrize("wrap", ["nonperiodic", "periodic", "pinned"])
def test_reader_and_validator_agree_on_every_vertex_count(basis, wrap):
    # One validity table: a count the validator calls invalid is refused by the reader, and
    # every count it accepts is read (a 2-point periodic linear curve used to be read).
    from usdhair.usd.validation import check_stage

    for count in range(0, 11):
        stage = stage_from(curves_usda("c", basis=basis, wrap=wrap, counts=[count]))
        invalid = any(f.code == "InvalidVertexCount" for f in check_stage(stage, stock=False))
        try:
            extract_scene(stage)
            refused = False
        except SceneError as error:
            refused = True
            assert error.attribute == "curveVertexCounts"
        assert refused == invalid, (basis, wrap, count)


# Varying widths: authored values per segment end, and the expected width per expanded point.
VARYING = {
    ("linear", "nonperiodic"): ([1, 2, 3, 4, 5], [[1, 2], [3, 4, 5]]),
    ("linear", "periodic"): ([1, 2, 3, 4, 5, 6, 7], [[1, 2, 3, 1], [4, 5, 6, 7, 4]]),
    ("linear", "pinned"): ([1, 2, 3, 4, 5], [[1, 2], [3, 4, 5]]),
    # bezier: values on the shared end points, inner points on the linear ramp
    ("bezier", "nonperiodic"): ([0, 3, 30, 60, 90], [[0, 1, 2, 3], [30, 40, 50, 60, 70, 80, 90]]),
    ("bezier", "periodic"): ([6, 30, 60], [[6, 6, 6, 6], [30, 40, 50, 60, 50, 40, 30]]),
    ("bezier", "pinned"): ([0, 3, 30, 60, 90], [[0, 1, 2, 3], [30, 40, 50, 60, 70, 80, 90]]),
    # bspline/catmullRom nonperiodic: value j on point j+1, ends hold the end values
    ("bspline", "nonperiodic"): ([1, 2, 3, 4, 5], [[1, 1, 2, 2], [3, 3, 4, 5, 5]]),
    ("catmullRom", "nonperiodic"): ([1, 2, 3, 4, 5], [[1, 1, 2, 2], [3, 3, 4, 5, 5]]),
    # periodic: segment k starts at point k+1
    ("bspline", "periodic"): ([1, 2, 3, 4, 5, 6, 7], [[3, 1, 2, 3, 1, 2], [7, 4, 5, 6, 7, 4, 5]]),
    ("catmullRom", "periodic"): ([1, 2, 3, 4, 5, 6, 7], [[3, 1, 2, 3, 1, 2], [7, 4, 5, 6, 7, 4, 5]]),
    # pinned: one value per point, phantoms reflected (2·10 − 12 = 8, 2·12 − 10 = 14 ...)
    ("bspline", "pinned"): ([10, 12, 20, 21, 25], [[8, 10, 12, 14], [19, 20, 21, 25, 29]]),
    ("catmullRom", "pinned"): ([10, 12, 20, 21, 25], [[8, 10, 12, 14], [19, 20, 21, 25, 29]]),
}


def expected_widths(basis, wrap, interpolation):
    counts, xs, _, _ = TOPOLOGY[(basis, wrap)]
    if interpolation == "constant":
        return [0.5], [[0.5] * len(x) for x in xs]
    if interpolation == "uniform":
        return [2.0, 4.0], [[w] * len(x) for w, x in zip((2.0, 4.0), xs)]
    if interpolation == "vertex":  # width 10 + i follows the point index (reflections too)
        return [10.0 + i for i in range(sum(counts))], [[10.0 + v for v in x] for x in xs]
    authored, per_point = VARYING[(basis, wrap)]
    return authored, per_point


@pytest.mark.parametrize("interpolation", ["constant", "uniform", "varying", "vertex"])
@pytest.mark.parametrize("basis, wrap", list(TOPOLOGY))
def test_curve_topology_and_widths(basis, wrap, interpolation):
    counts, xs, segments, segment_index = TOPOLOGY[(basis, wrap)]
    authored, per_point = expected_widths(basis, wrap, interpolation)
    stage = stage_from(
        curves_usda("c", basis=basis, wrap=wrap, counts=counts, widths=authored, interpolation=interpolation)
    )
    scene = extract_scene(stage)
    (batch,) = scene.curves
    assert batch.basis == basis
    assert batch.curve_count == 2 and batch.curve_offset == 0 and scene.n_curves == 2
    expected_x = np.concatenate([np.array(x, np.float32) for x in xs])
    np.testing.assert_array_equal(batch.points[:, 0], expected_x)
    np.testing.assert_array_equal(batch.points[:, 1:], 0.0)
    np.testing.assert_array_equal(batch.curve_point_offset, [0, len(xs[0]), len(xs[0]) + len(xs[1])])
    np.testing.assert_array_equal(batch.segment_index, segment_index)
    assert batch.segment_index.dtype == np.uint32 and batch.segment_item.dtype == np.int32
    np.testing.assert_array_equal(batch.segment_item, [0] * segments[0] + [1] * segments[1])
    u0 = [k / s for s in segments for k in range(s)]
    du = [1 / s for s in segments for _ in range(s)]
    np.testing.assert_allclose(batch.segment_u0, u0, rtol=1e-6)
    np.testing.assert_allclose(batch.segment_du, du, rtol=1e-6)
    radii = np.concatenate([np.array(w, np.float64) for w in per_point]) / 2.0
    np.testing.assert_allclose(batch.radii, radii, rtol=1e-6)
    assert batch.points.dtype == np.float32 and batch.radii.dtype == np.float32


def _bspline(p, t):
    return (
        (1 - t) ** 3 * p[0]
        + (3 * t**3 - 6 * t**2 + 4) * p[1]
        + (-3 * t**3 + 3 * t**2 + 3 * t + 1) * p[2]
        + t**3 * p[3]
    ) / 6.0


def _catmull_rom(p, t):
    return 0.5 * (
        (2 * p[1])
        + (-p[0] + p[2]) * t
        + (2 * p[0] - 5 * p[1] + 4 * p[2] - p[3]) * t**2
        + (-p[0] + 3 * p[1] - 3 * p[2] + p[3]) * t**3
    )


@pytest.mark.parametrize("basis, evaluate", [("bspline", _bspline), ("catmullRom", _catmull_rom)])
def test_pinned_curves_reach_their_end_points_and_periodic_curves_close(basis, evaluate):
    """The meaning of the expansion: pinned curves start at P[0] and end at P[n-1];
    a periodic curve's last segment ends where its first begins."""
    points = "(0, 0, 0), (1, 2, 0), (3, 1, 1), (4, 4, 2)"
    text = f"""
def BasisCurves "pinned" {{
    uniform token type = "cubic"
    uniform token basis = "{basis}"
    uniform token wrap = "pinned"
    int[] curveVertexCounts = [4]
    point3f[] points = [{points}]
}}
def BasisCurves "periodic" {{
    uniform token type = "cubic"
    uniform token basis = "{basis}"
    uniform token wrap = "periodic"
    int[] curveVertexCounts = [4]
    point3f[] points = [{points}]
}}"""
    pinned, periodic = extract_scene(stage_from(text)).curves
    authored = np.array([[0, 0, 0], [1, 2, 0], [3, 1, 1], [4, 4, 2]], np.float64)
    first = pinned.points[pinned.segment_index[0] : pinned.segment_index[0] + 4].astype(np.float64)
    last = pinned.points[pinned.segment_index[-1] : pinned.segment_index[-1] + 4].astype(np.float64)
    np.testing.assert_allclose(evaluate(first, 0.0), authored[0], atol=1e-6)
    np.testing.assert_allclose(evaluate(last, 1.0), authored[-1], atol=1e-6)
    assert len(pinned.segment_index) == 3
    seg = [periodic.points[i : i + 4].astype(np.float64) for i in periodic.segment_index]
    assert len(seg) == 4
    np.testing.assert_allclose(evaluate(seg[-1], 1.0), evaluate(seg[0], 0.0), atol=1e-6)


def test_unauthored_widths_fall_back_and_unannotated_single_width_is_constant():
    stage = stage_from(
        curves_usda("a", basis="linear", wrap="nonperiodic", counts=[2])
        + curves_usda("b", basis="linear", wrap="nonperiodic", counts=[3], widths=[0.3])
    )
    a, b = extract_scene(stage).curves
    np.testing.assert_allclose(a.radii, [0.005, 0.005])
    np.testing.assert_allclose(b.radii, [0.15, 0.15, 0.15], rtol=1e-6)
    assert b.curve_offset == 1 and b.segment_item.tolist() == [1, 1]


def test_primvars_widths_win_over_widths():
    stage = stage_from(
        curves_usda(
            "c",
            basis="linear",
            wrap="nonperiodic",
            counts=[2],
            widths=[1.0],
            interpolation="constant",
            extra='float[] primvars:widths = [0.2, 0.4] (interpolation = "vertex")',
        )
    )
    np.testing.assert_allclose(extract_scene(stage).curves[0].radii, [0.1, 0.2], rtol=1e-6)


def test_widths_of_a_wrong_size_name_prim_and_attribute():
    stage = stage_from(
        curves_usda(
            "c", basis="linear", wrap="nonperiodic", counts=[2, 3], widths=[1, 2, 3], interpolation="vertex"
        )
    )
    with pytest.raises(SceneError) as error:
        extract_scene(stage)
    assert "/c" in str(error.value) and error.value.attribute == "widths" and error.value.prim == "/c"


def test_invalid_vertex_count_names_curve_vertex_counts():
    stage = stage_from(curves_usda("c", basis="bezier", wrap="nonperiodic", counts=[4, 5]))
    with pytest.raises(SceneError) as error:
        extract_scene(stage)
    assert error.value.attribute == "curveVertexCounts" and "curve 1" in str(error.value)


def test_world_transform_moves_points_and_scales_radii():
    stage = stage_from(
        """
def Xform "World" {
    double3 xformOp:translate = (1, 2, 3)
    float3 xformOp:scale = (2, 2, 2)
    uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:scale"]
"""
        + curves_usda(
            "c", basis="linear", wrap="nonperiodic", counts=[2], widths=[0.1, 0.3], interpolation="vertex"
        )
        + "}"
    )
    (batch,) = extract_scene(stage).curves
    # world = translate + 2 * local; radius = 2 * width / 2
    np.testing.assert_allclose(batch.points, [[1, 2, 3], [3, 2, 3]], rtol=1e-6)
    np.testing.assert_allclose(batch.radii, [0.1, 0.3], rtol=1e-6)


# --------------------------------------------------------------------------------------
# What is read at all
# --------------------------------------------------------------------------------------
def _visibility_stage():
    c = lambda name, extra="": curves_usda(name, basis="linear", wrap="nonperiodic", counts=[2], extra=extra)
    stage = stage_from(f"""
def Xform "World" {{
    {c("shown")}
    {c("hidden", 'token visibility = "invisible"')}
    {c("guide", 'uniform token purpose = "guide"')}
    {c("proxy", 'uniform token purpose = "proxy"')}
    {c("render", 'uniform token purpose = "render"')}
    {c("inactive", "")}
    def Xform "HiddenGroup" {{
        token visibility = "invisible"
        {c("child")}
    }}
    def Xform "GuideGroup" {{
        uniform token purpose = "guide"
        {c("child")}
    }}
    {c("animated", 'token visibility.timeSamples = {1: "inherited", 2: "invisible"}')}
}}
class BasisCurves "Abstract" {{
    int[] curveVertexCounts = [2]
    point3f[] points = [(0, 0, 0), (1, 0, 0)]
}}
""")
    stage.GetPrimAtPath("/World/inactive").SetActive(False)
    return stage


def test_invisible_guide_proxy_inactive_and_abstract_prims_are_skipped():
    stage = _visibility_stage()
    paths = [b.prim_path for b in extract_scene(stage, 1).curves]
    assert paths == ["/World/shown", "/World/render", "/World/animated"]
    assert [b.prim_path for b in extract_scene(stage, 2).curves] == ["/World/shown", "/World/render"]
    # agrees with USD's own inherited visibility / purpose
    for prim in stage.Traverse():
        if prim.IsA(UsdGeom.BasisCurves) and str(prim.GetPath()) not in paths:
            imageable = UsdGeom.Imageable(prim)
            assert imageable.ComputeVisibility(1) == "invisible" or imageable.ComputePurpose() in (
                "guide",
                "proxy",
            )


def test_prims_and_skip_restrict_the_geometry():
    stage = _visibility_stage()
    scene = extract_scene(stage, 1, prims=["/World/render", "/World/animated"], skip=["/World/animated"])
    assert [b.prim_path for b in scene.curves] == ["/World/render"]
    assert scene.curves[0].curve_offset == 0 and scene.params.n == 1
    with pytest.raises(SceneError):
        extract_scene(stage, prims=["/World/nothing"])


def test_instanced_curves_are_read_through_instance_proxies():
    text = (
        'class Xform "Proto" {\n'
        + curves_usda("c", basis="linear", wrap="nonperiodic", counts=[2])
        + "}\n"
        + 'def Xform "A" (instanceable = true\n references = </Proto>) {\n'
        "    double3 xformOp:translate = (0, 5, 0)\n"
        '    uniform token[] xformOpOrder = ["xformOp:translate"]\n}\n'
        + 'def Xform "B" (instanceable = true\n references = </Proto>) {\n}\n'
    )
    stage = stage_from(text)
    scene = extract_scene(stage)
    assert [b.prim_path for b in scene.curves] == ["/A/c", "/B/c"]  # not the abstract /Proto/c
    assert stage.GetPrimAtPath("/A/c").IsInstanceProxy()
    np.testing.assert_array_equal(scene.curves[0].points, [[0, 5, 0], [1, 5, 0]])
    np.testing.assert_array_equal(scene.curves[1].points, [[0, 0, 0], [1, 0, 0]])
    assert scene.params.n == 2


def test_time_sampled_points_differ_between_frames():
    stage = stage_from("""
def BasisCurves "c" {
    uniform token type = "linear"
    int[] curveVertexCounts = [2]
    point3f[] points.timeSamples = {
        1: [(0, 0, 0), (1, 0, 0)],
        2: [(0, 0, 0), (1, 3, 0)],
    }
}""")
    np.testing.assert_array_equal(extract_scene(stage, 1).curves[0].points[1], [1, 0, 0])
    np.testing.assert_array_equal(extract_scene(stage, Usd.TimeCode(2)).curves[0].points[1], [1, 3, 0])
    assert extract_scene(stage, 2).time == 2.0
    with pytest.raises(SceneError) as error:  # no default value: the points exist only at frames
        extract_scene(stage)
    assert error.value.attribute == "points"


# --------------------------------------------------------------------------------------
# Meshes
# --------------------------------------------------------------------------------------
MESH = """
def Mesh "m" {{
    int[] faceVertexCounts = [3, 4, 5, 2]
    int[] faceVertexIndices = [0, 1, 2,  0, 2, 3, 4,  4, 5, 6, 7, 8,  0, 1]
    point3f[] points = [(0,0,0), (1,0,0), (1,1,0), (0,1,0), (0,2,0), (1,2,0), (2,2,0), (2,3,0), (1,3,0)]
    {extra}
}}
"""
FANS = [[0, 1, 2], [0, 2, 3], [0, 3, 4], [4, 5, 6], [4, 6, 7], [4, 7, 8]]


def test_mesh_fan_triangulation_and_fallback_color():
    (mesh,) = extract_scene(stage_from(MESH.format(extra=""))).meshes
    np.testing.assert_array_equal(mesh.indices, FANS)  # the 2-vertex face is dropped
    assert mesh.indices.dtype == np.uint32
    np.testing.assert_allclose(mesh.color, 0.18)
    assert mesh.vertices.shape == (9, 3) and mesh.tri_offset == 0


def test_mesh_left_handed_flips_and_holes_are_dropped():
    extra = 'uniform token orientation = "leftHanded"\n int[] holeIndices = [0]'
    (mesh,) = extract_scene(stage_from(MESH.format(extra=extra))).meshes
    np.testing.assert_array_equal(mesh.indices, [[a, c, b] for a, b, c in FANS[1:]])


def test_mesh_mirroring_transform_flips_winding():
    text = (
        'def Xform "X" {\n float3 xformOp:scale = (-1, 1, 1)\n uniform token[] xformOpOrder = ["xformOp:scale"]\n'
        + MESH.format(extra="")
        + "}"
    )
    (mesh,) = extract_scene(stage_from(text)).meshes
    np.testing.assert_array_equal(mesh.indices, [[a, c, b] for a, b, c in FANS])


@pytest.mark.parametrize(
    "interpolation, values, expected",
    [
        ("constant", [(0.5, 0.25, 1.0)], [[0.5, 0.25, 1.0]] * 6),
        (
            "uniform",
            [(1, 0, 0), (0, 1, 0), (0, 0, 1), (1, 1, 1)],
            [[1, 0, 0], [0, 1, 0], [0, 1, 0], [0, 0, 1], [0, 0, 1], [0, 0, 1]],
        ),
        # vertex: point k has red = k; a triangle gets the mean of its corners
        (
            "vertex",
            [(k, 0, 0) for k in range(9)],
            [[1, 0, 0], [5 / 3, 0, 0], [7 / 3, 0, 0], [5, 0, 0], [17 / 3, 0, 0], [19 / 3, 0, 0]],
        ),
        # faceVarying: face-vertex k has green = k
        (
            "faceVarying",
            [(0, k, 0) for k in range(14)],
            [[0, 1, 0], [0, 4, 0], [0, 14 / 3, 0], [0, 8, 0], [0, 26 / 3, 0], [0, 28 / 3, 0]],
        ),
    ],
)
def test_mesh_display_color_per_triangle(interpolation, values, expected):
    array = ", ".join(f"({r}, {g}, {b})" for r, g, b in values)
    extra = f'color3f[] primvars:displayColor = [{array}] (interpolation = "{interpolation}")'
    (mesh,) = extract_scene(stage_from(MESH.format(extra=extra))).meshes
    np.testing.assert_allclose(mesh.color, expected, rtol=1e-6, atol=1e-7)


def test_mesh_color_of_a_wrong_size_is_an_error():
    extra = 'color3f[] primvars:displayColor = [(1, 0, 0), (0, 1, 0)] (interpolation = "vertex")'
    with pytest.raises(SceneError) as error:
        extract_scene(stage_from(MESH.format(extra=extra)))
    assert error.value.attribute == "primvars:displayColor" and error.value.prim == "/m"


def test_triangle_offsets_accumulate():
    text = MESH.format(extra="").replace('"m"', '"a"') + MESH.format(extra="").replace('"m"', '"b"')
    a, b = extract_scene(stage_from(text)).meshes
    assert (a.tri_offset, b.tri_offset) == (0, 6)


# --------------------------------------------------------------------------------------
# Camera, lights, render settings
# --------------------------------------------------------------------------------------
CAMERAS = """
def Xform "Cams" {
    def Camera "first" {
        float focalLength = 35
        float horizontalAperture = 36
        float verticalAperture = 24
        float horizontalApertureOffset = 1.5
        float verticalApertureOffset = -2
        float2 clippingRange = (0.1, 500)
        token projection = "orthographic"
        double3 xformOp:translate = (0, 1, 10)
        float xformOp:rotateY = 90
        uniform token[] xformOpOrder = ["xformOp:translate", "xformOp:rotateY"]
    }
    def Camera "second" {
    }
}
"""


def test_first_camera_attributes_and_transform():
    scene = extract_scene(stage_from(CAMERAS))
    camera = scene.camera
    assert camera.prim_path == "/Cams/first" and camera.projection == "orthographic"
    assert (camera.focal_length, camera.horizontal_aperture, camera.vertical_aperture) == (35, 36, 24)
    assert (camera.horizontal_aperture_offset, camera.vertical_aperture_offset) == (1.5, -2)
    np.testing.assert_allclose(camera.clipping_range, (0.1, 500), rtol=1e-6)
    # rotateY(90) then translate: the camera's -Z view axis becomes world -X, origin (0, 1, 10)
    np.testing.assert_allclose(camera.to_world @ [0, 0, -1, 0], [-1, 0, 0, 0], atol=1e-12)
    # The scene is camera-relative: the camera sits at 0, its world position is the origin.
    np.testing.assert_allclose(camera.to_world @ [0, 0, 0, 1], [0, 0, 0, 1], atol=1e-12)
    np.testing.assert_allclose(scene.origin, [0, 1, 10], atol=1e-12)


def test_camera_choice_argument_then_settings_then_first():
    settings = """
def Scope "Render" {
    def RenderSettings "settings" {
rel camera = </Cams/second>
}
}"""
    assert extract_scene(stage_from(CAMERAS + settings)).camera.prim_path == "/Cams/second"
    scene = extract_scene(stage_from(CAMERAS + settings), camera_path="/Cams/first")
    assert scene.camera.prim_path == "/Cams/first"
    assert extract_scene(stage_from('def Xform "X" {}')).camera is None
    with pytest.raises(SceneError):
        extract_scene(stage_from(CAMERAS), camera_path="/Cams/none")


def test_each_light_kind(tmp_path):
    (tmp_path / "sky.exr").write_bytes(b"not really an exr")
    text = f"""
def DistantLight "sun" {{
    float inputs:intensity = 3
    float inputs:exposure = 2
    color3f inputs:color = (1, 0.5, 0.25)
    float inputs:angle = 1.5
    float xformOp:rotateX = -90
    uniform token[] xformOpOrder = ["xformOp:rotateX"]
}}
def SphereLight "bulb" {{
    float inputs:intensity = 2
    float inputs:radius = 0.25
    bool inputs:enableColorTemperature = true
    float inputs:colorTemperature = 3000
    double3 xformOp:translate = (1, 2, 3)
    uniform token[] xformOpOrder = ["xformOp:translate"]
}}
def RectLight "panel" {{
    float inputs:width = 2
    float inputs:height = 0.5
    float inputs:exposure = -1
    bool inputs:normalize = true
    float inputs:colorTemperature = 3000
}}
def DiskLight "disk" {{
float inputs:radius = 0.75
}}
def DomeLight "dome" {{
    asset inputs:texture:file = @{tmp_path / "sky.exr"}@
    token inputs:texture:format = "latlong"
}}
def SphereLight "off" {{
token visibility = "invisible"
}}
def CylinderLight "tube" {{
}}
"""
    warnings = []
    lights = {light.prim_path: light for light in extract_scene(stage_from(text), warnings=warnings).lights}
    assert sorted(lights) == ["/bulb", "/disk", "/dome", "/panel", "/sun"]
    assert any("/tube" in w and "not supported" in w for w in warnings)

    sun = lights["/sun"]
    assert sun.kind == "distant" and sun.angle == 1.5
    np.testing.assert_allclose(sun.radiance, [12, 6, 3], rtol=1e-6)  # 3 * 2**2 * color
    np.testing.assert_allclose(sun.to_world @ [0, 0, -1, 0], [0, -1, 0, 0], atol=1e-12)  # shines down

    bulb = lights["/bulb"]
    assert bulb.kind == "sphere" and bulb.radius == 0.25
    np.testing.assert_allclose(bulb.to_world[:3, 3], [1, 2, 3])
    rgb = np.array(UsdLux.BlackbodyTemperatureAsRgb(3000))
    assert rgb[0] > rgb[1] > rgb[2]  # 3000 K is warm
    np.testing.assert_allclose(bulb.radiance, 2 * rgb, rtol=1e-6)

    panel = lights["/panel"]
    assert panel.kind == "rect" and (panel.width, panel.height) == (2, 0.5) and panel.normalize
    np.testing.assert_allclose(panel.radiance, [0.5, 0.5, 0.5], rtol=1e-6)  # temperature not enabled

    disk = lights["/disk"]
    assert disk.kind == "disk" and disk.radius == 0.75 and not disk.normalize
    np.testing.assert_allclose(disk.radiance, [1, 1, 1])

    dome = lights["/dome"]
    assert dome.kind == "dome" and dome.texture_format == "latlong"
    assert dome.texture_file == str((tmp_path / "sky.exr").resolve())


def test_missing_dome_texture_is_an_error(tmp_path):
    text = f'def DomeLight "dome" {{\n asset inputs:texture:file = @{tmp_path / "none.exr"}@\n}}'
    with pytest.raises(SceneError) as error:
        extract_scene(stage_from(text))
    assert error.value.attribute == "inputs:texture:file"


def test_render_settings_products_and_vars():
    text = (
        CAMERAS
        + """
(
)
def Scope "Render" {
    def RenderSettings "final" {
        uniform int2 resolution = (320, 200)
        uniform float pixelAspectRatio = 2
        rel camera = </Cams/second>
        rel products = [</Render/beauty>, </Render/lobes>]
    }
    def RenderProduct "beauty" {
        token productName = "beauty.exr"
        rel orderedVars = [</Render/vars/color>, </Render/vars/spec>]
    }
    def RenderProduct "lobes" {
        token productName = "lobes.exr"
        rel orderedVars = [</Render/vars/spec>, </Render/vars/glints>]
    }
    def Scope "vars" {
        def RenderVar "color" {
uniform string sourceName = "color"
}
        def RenderVar "spec" {
uniform string sourceName = "specular"
}
        def RenderVar "glints" {
uniform string sourceName = "glints"
}
    }
}
"""
    )
    stage = stage_from(text.replace("(\n)\n", ""))
    stage.SetMetadata("renderSettingsPrimPath", "/Render/final")
    settings = extract_scene(stage).settings
    assert settings.settings_path == "/Render/final"
    assert settings.resolution == (320, 200) and settings.pixel_aspect_ratio == 2
    assert settings.camera_path == "/Cams/second"
    assert settings.aovs == ["color", "specular", "glints"]
    assert settings.products == [
        ("/Render/beauty", "beauty.exr", ["color", "specular"]),
        ("/Render/lobes", "lobes.exr", ["specular", "glints"]),
    ]


def test_no_render_settings_gives_defaults():
    settings = extract_scene(stage_from(CAMERAS)).settings
    assert settings.settings_path is None and settings.resolution == (640, 480)
    assert settings.aovs == [] and settings.camera_path is None


def test_stage_metadata():
    stage = stage_from('(\n upAxis = "Z"\n metersPerUnit = 0.01\n)\n' + CAMERAS)
    scene = extract_scene(stage)
    assert scene.up_axis == "Z" and scene.meters_per_unit == 0.01


# --------------------------------------------------------------------------------------
# Parameters through the scene
# --------------------------------------------------------------------------------------
def test_scene_params_rows_follow_batches_and_reread_alone():
    extra = 'float[] primvars:hair:specular:scale = [1, 2] (interpolation = "uniform")'
    text = curves_usda("a", basis="linear", wrap="nonperiodic", counts=[2]) + curves_usda(
        "b", basis="linear", wrap="nonperiodic", counts=[2, 2], extra=extra
    )
    stage = stage_from(text)
    scene = extract_scene(stage)
    from usdhair.shading import layout as L

    assert scene.params.n == 3
    np.testing.assert_array_equal(scene.params.prim_index, [0, 1, 1])
    np.testing.assert_allclose(scene.params.single[:, L.R_SCALE], [0.05, 1, 2])
    # a look-dev edit: re-read only the parameters
    UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/b")).GetPrimvar("hair:specular:scale").Set([3.0, 4.0])
    params = extract_params(stage, scene)
    np.testing.assert_allclose(params.single[:, L.R_SCALE], [0.05, 3, 4])


# --------------------------------------------------------------------------------------
# Opening
# --------------------------------------------------------------------------------------
def test_open_stage_errors(tmp_path):
    with pytest.raises(StageError) as error:
        open_stage(tmp_path / "missing.usda")
    assert "missing.usda" in str(error.value) and "no such file" in str(error.value)
    text = tmp_path / "notes.usda"
    text.write_text("these are my notes, not USD\n")
    with pytest.raises(StageError) as error:
        open_stage(text)
    assert "\n" not in str(error.value) and "notes.usda" in str(error.value)
    other = tmp_path / "notes.txt"
    other.write_text("hello\n")
    with pytest.raises(StageError):
        open_stage(other)
    good = tmp_path / "good.usda"
    good.write_text('#usda 1.0\ndef Xform "X" {}\n')
    assert open_stage(good).GetPrimAtPath("/X")
