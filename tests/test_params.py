"""Per-curve parameter resolution (usdhair.usd.params) against hand-computed values.

Expected fallbacks and limits are copied by hand from schemas/usdHair/schema.usda.
"""

import math

import numpy as np
import pytest

import usdhair  # noqa: F401  (registers the schema before pxr is used)
from usdhair.errors import SceneError
from usdhair.shading import layout as L
from usdhair.usd import params as P

from pxr import Sdf, Usd, UsdGeom

rad = math.radians


def stage_from(text: str):
    layer = Sdf.Layer.CreateAnonymous(".usda")
    assert layer.ImportFromString("#usda 1.0\n" + text)
    return Usd.Stage.Open(layer)


def curves(name="c", *, api=True, body="", counts=(2, 2)):
    n = sum(counts)
    meta = '(\n    prepend apiSchemas = ["HairShadingAPI"]\n)' if api else ""
    return f"""
def BasisCurves "{name}" {meta}
{{
    uniform token type = "linear"
    int[] curveVertexCounts = [{", ".join(str(c) for c in counts)}]
    point3f[] points = [{", ".join(f"({i}, 0, 0)" for i in range(n))}]
{body}
}}
"""


def read(text, name="c", n=2, time=None, warnings=None):
    stage = stage_from(text)
    return P.read_curve_params(stage.GetPrimAtPath(f"/{name}"), time, n, warnings=warnings)


# Hand-copied schema fallbacks, packed units (radians).
FALLBACK_SINGLE = np.zeros(L.SINGLE_SIZE)
FALLBACK_SINGLE[L.R_COLOR : L.R_COLOR + 3] = 1, 1, 1
FALLBACK_SINGLE[[L.R_SCALE, L.R_ROUGHNESS, L.R_OFFSET]] = 0.05, rad(7), rad(-5)
FALLBACK_SINGLE[L.TT_COLOR : L.TT_COLOR + 3] = 0.85, 0.55, 0.32
FALLBACK_SINGLE[[L.TT_SCALE, L.TT_ROUGHNESS, L.TT_OFFSET, L.TT_SPREAD]] = 2, rad(3.5), rad(2.5), rad(20)
FALLBACK_SINGLE[L.TRT_COLOR : L.TRT_COLOR + 3] = 0.62, 0.38, 0.2
FALLBACK_SINGLE[[L.TRT_SCALE, L.TRT_ROUGHNESS, L.TRT_OFFSET]] = 0.05, rad(14), rad(7.5)
FALLBACK_SINGLE[L.G_COLOR : L.G_COLOR + 3] = 0.62, 0.38, 0.2
FALLBACK_SINGLE[[L.G_SCALE, L.G_SPREAD, L.G_ANGLE, L.G_VARIATION]] = 0.2, rad(6), rad(35), rad(45)

FALLBACK_MS = np.zeros(L.MS_SIZE)
FALLBACK_MS[[L.MS_ENABLE, L.MS_FORWARD_DENSITY, L.MS_BACKWARD_DENSITY]] = 1, 0.7, 0.7
FALLBACK_MS[L.VD_COLOR : L.VD_COLOR + 3] = 1
FALLBACK_MS[[L.VD_SCALE, L.VD_OFFSET, L.VD_ROUGHNESS]] = 1, 0, 1
FALLBACK_MS[L.VT_COLOR : L.VT_COLOR + 3] = 1
FALLBACK_MS[L.VT_SCALE] = 1

FALLBACK_KK = np.zeros(L.KK_SIZE)
FALLBACK_KK[L.KK_DIFFUSE_COLOR : L.KK_DIFFUSE_COLOR + 3] = 0.3, 0.18, 0.1
FALLBACK_KK[L.KK_DIFFUSE_SCALE] = 1
FALLBACK_KK[L.KK_SPECULAR_COLOR : L.KK_SPECULAR_COLOR + 3] = 1
FALLBACK_KK[[L.KK_SPECULAR_SCALE, L.KK_SPECULAR_ROUGHNESS, L.KK_SPECULAR_OFFSET]] = 0.5, rad(10), rad(-5)


@pytest.mark.parametrize("api", [True, False])
def test_fallbacks_come_from_the_registry(api):
    p = read(curves(api=api))
    assert p.single.dtype == np.float32 and p.single.shape == (2, L.SINGLE_SIZE)
    for row in range(2):
        np.testing.assert_allclose(p.single[row], FALLBACK_SINGLE, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(p.ms_single[row], FALLBACK_SINGLE, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(p.ms[row], FALLBACK_MS, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(p.kajiya[row], FALLBACK_KK, rtol=1e-6, atol=1e-7)
        np.testing.assert_allclose(p.physical[row, :4], [1.55, 0.3, 0.3, rad(2)], rtol=1e-6)
    np.testing.assert_array_equal(p.model, [L.MODEL_ARTIST] * 2)
    np.testing.assert_array_equal(p.prim_index, [0, 0])


def test_registry_table_matches_usd_hard_limits_and_covers_every_attribute():
    stage = Usd.Stage.CreateInMemory()
    prim = UsdGeom.BasisCurves.Define(stage, "/c").GetPrim()
    prim.ApplyAPI("HairShadingAPI")
    specs = P.schema_specs()
    for name, spec in specs.items():
        limits = prim.GetAttribute(name).GetHardLimits()
        lo, hi = limits.GetMinimum(), limits.GetMaximum()  # None where the schema has none
        np.testing.assert_array_equal(
            spec.hard_min,
            np.full(spec.width, -np.inf) if lo is None else np.array(lo, float).reshape(spec.width),
        )
        np.testing.assert_array_equal(
            spec.hard_max,
            np.full(spec.width, np.inf) if hi is None else np.array(hi, float).reshape(spec.width),
        )
    placed = {name for name, *_ in P.DESTINATIONS} | set(P.RESOLUTION_INPUTS)
    assert placed == set(specs)
    assert len(specs) == 62


def test_angles_are_exactly_the_documented_degree_attributes():
    degrees = {name for name, spec in P.schema_specs().items() if spec.degrees}
    lobes = ["specular", "transmission", "subspecular"]
    expected = {f"hair:{lobe}:{a}" for lobe in lobes for a in ("roughness", "angularOffset")} | {
        "hair:transmission:spread",
        "hair:glints:spread",
        "hair:glints:angle",
        "hair:glints:variation",
        "hair:volumeDiffuse:angularOffset",
        "hair:physical:angularOffset",
        "hair:kajiyaKay:specular:roughness",
        "hair:kajiyaKay:specular:angularOffset",
    }
    expected |= {
        name.replace("hair:", "hair:ms:", 1)
        for name in expected
        if name.split(":")[1] in ("specular", "transmission", "subspecular", "glints")
    }
    assert degrees == expected
    assert "hair:volumeDiffuse:roughness" not in degrees


def test_authored_values_degrees_to_radians_and_bools():
    body = """
    float hair:specular:roughness = 12
    float hair:glints:angle = 150
    float hair:volumeDiffuse:roughness = 2.5
    float hair:volumeDiffuse:angularOffset = -10
    bool hair:multipleScattering:enable = false
    float hair:physical:angularOffset = 3
    float hair:kajiyaKay:specular:roughness = 20
"""
    p = read(curves(body=body))
    np.testing.assert_allclose(p.single[:, L.R_ROUGHNESS], rad(12), rtol=1e-6)
    np.testing.assert_allclose(p.single[:, L.G_ANGLE], rad(150), rtol=1e-6)
    np.testing.assert_allclose(p.ms[:, L.VD_ROUGHNESS], 2.5)  # a width multiplier, not an angle
    np.testing.assert_allclose(p.ms[:, L.VD_OFFSET], rad(-10), rtol=1e-6)
    np.testing.assert_array_equal(p.ms[:, L.MS_ENABLE], 0.0)
    np.testing.assert_allclose(p.physical[:, L.PHYS_ALPHA], rad(3), rtol=1e-6)
    np.testing.assert_allclose(p.kajiya[:, L.KK_SPECULAR_ROUGHNESS], rad(20), rtol=1e-6)


def test_attributes_without_the_api_are_ignored_but_primvars_count():
    body = """
    custom float hair:specular:scale = 3
    float primvars:hair:subspecular:scale = 2 (interpolation = "constant")
"""
    p = read(curves(api=False, body=body))
    np.testing.assert_allclose(p.single[:, L.R_SCALE], 0.05)
    np.testing.assert_allclose(p.single[:, L.TRT_SCALE], 2.0)


def test_primvar_overrides_constant_and_uniform_win_over_attributes():
    body = """
    color3f hair:specular:color = (0.1, 0.2, 0.3)
    float hair:specular:scale = 0.25
    float hair:transmission:spread = 30
    color3f[] primvars:hair:specular:color = [(1, 0, 0), (0, 0.5, 0)] (interpolation = "uniform")
    float primvars:hair:specular:scale = 2 (interpolation = "constant")
    float[] primvars:hair:transmission:spread = [10, 40] (interpolation = "uniform")
    float[] primvars:hair:glints:scale = [3] (interpolation = "constant")
    token[] primvars:hair:model = ["kajiyaKay", "artist"] (interpolation = "uniform")
    bool[] primvars:hair:multipleScattering:enable = [true, false] (interpolation = "uniform")
"""
    p = read(curves(body=body))
    np.testing.assert_allclose(p.single[:, L.R_COLOR : L.R_COLOR + 3], [[1, 0, 0], [0, 0.5, 0]])
    np.testing.assert_allclose(p.single[:, L.R_SCALE], [2, 2])
    np.testing.assert_allclose(p.single[:, L.TT_SPREAD], [rad(10), rad(40)], rtol=1e-6)
    np.testing.assert_allclose(p.single[:, L.G_SCALE], [3, 3])
    np.testing.assert_array_equal(p.model, [L.MODEL_KAJIYA_KAY, L.MODEL_ARTIST])
    np.testing.assert_array_equal(p.ms[:, L.MS_ENABLE], [1, 0])


def test_constant_primvar_is_inherited_from_an_ancestor():
    text = (
        'def Xform "G" {\n    float primvars:hair:specular:scale = 3 (interpolation = "constant")\n'
        + curves(body="    float hair:specular:scale = 0.25\n")
        + "}"
    )
    stage = stage_from(text)
    p = P.read_curve_params(stage.GetPrimAtPath("/G/c"), None, 2)
    np.testing.assert_allclose(p.single[:, L.R_SCALE], 3)


def test_indexed_uniform_primvar_is_flattened():
    body = """
    float[] primvars:hair:specular:scale = [0.5, 4] (interpolation = "uniform")
    int[] primvars:hair:specular:scale:indices = [1, 0, 1]
"""
    p = read(curves(body=body, counts=(2, 2, 2)), n=3)
    np.testing.assert_allclose(p.single[:, L.R_SCALE], [4, 0.5, 4])


def test_link_resolution():
    body = """
    float hair:specular:scale = 0.8
    float hair:ms:specular:scale = 0.1
    float hair:ms:glints:angle = 20
    bool[] primvars:hair:multipleScattering:linked = [true, false] (interpolation = "uniform")
"""
    p = read(curves(body=body))
    np.testing.assert_array_equal(p.ms_single[0], p.single[0])  # linked: the first set
    assert p.single[1, L.R_SCALE] == np.float32(0.8)
    np.testing.assert_allclose(p.ms_single[1, L.R_SCALE], 0.1, rtol=1e-6)  # unlinked: hair:ms:*
    np.testing.assert_allclose(p.ms_single[1, L.G_ANGLE], rad(20), rtol=1e-6)
    np.testing.assert_allclose(p.ms_single[1, L.TT_SPREAD], rad(20), rtol=1e-6)  # ms fallback


def test_clamping_to_hard_limits_is_reported():
    body = """
    float hair:specular:roughness = 120
    float hair:subspecular:scale = -1
    color3f hair:transmission:color = (-0.5, 0.5, 2)
    float hair:multipleScattering:forwardDensity = 1.5
    color3f hair:physical:color = (2, 0.5, 0.5)
"""
    warnings = []
    p = read(curves(body=body), warnings=warnings)
    np.testing.assert_allclose(p.single[:, L.R_ROUGHNESS], rad(90), rtol=1e-6)
    np.testing.assert_array_equal(p.single[:, L.TRT_SCALE], 0.0)
    np.testing.assert_allclose(p.single[:, L.TT_COLOR : L.TT_COLOR + 3], [[0, 0.5, 2]] * 2)  # no max
    np.testing.assert_allclose(p.ms[:, L.MS_FORWARD_DENSITY], 1.0)
    assert len(warnings) == 5
    assert any("/c.hair:specular:roughness" in w and "clamped" in w for w in warnings)
    assert any("hair:physical:color" in w for w in warnings)
    assert all("\n" not in w for w in warnings)


def test_non_finite_values_fall_back_with_a_warning():
    warnings = []
    p = read(curves(body="    float hair:glints:scale = nan\n"), warnings=warnings)
    np.testing.assert_allclose(p.single[:, L.G_SCALE], 0.2, rtol=1e-6)
    assert len(warnings) == 1 and "hair:glints:scale" in warnings[0]


def test_time_sampled_parameter():
    body = "    float hair:specular:scale.timeSamples = {1: 0.2, 2: 0.9}\n"
    text = curves(body=body)
    np.testing.assert_allclose(read(text, time=1).single[:, L.R_SCALE], 0.2, rtol=1e-6)
    np.testing.assert_allclose(read(text, time=Usd.TimeCode(2)).single[:, L.R_SCALE], 0.9, rtol=1e-6)


@pytest.mark.parametrize(
    "body, needle",
    [
        ('    float[] primvars:hair:specular:scale = [1, 2, 3] (interpolation = "uniform")\n', "needs 2"),
        ('    float[] primvars:hair:specular:scale = [1, 2] (interpolation = "constant")\n', "needs 1"),
        ('    float[] primvars:hair:specular:scale = [1, 2, 3, 4] (interpolation = "vertex")\n', "'vertex'"),
        ('    float[] primvars:hair:specular:color = [1, 2] (interpolation = "uniform")\n', "shape"),
        ('    token hair:model = "pbr"\n', "unknown token"),
    ],
)
def test_bad_input_names_prim_and_attribute(body, needle):
    with pytest.raises(SceneError) as error:
        read(curves(body=body))
    message = str(error.value)
    assert error.value.prim == "/c" and needle in message
    attribute = body.split()[1]
    assert error.value.attribute == attribute and message.count("\n") == 0


def test_bulk_rows_and_prim_index():
    stage = stage_from(
        curves("a", body="    float hair:specular:scale = 1\n", counts=(2,))
        + curves("b", body="    float hair:specular:scale = 2\n", counts=(2, 2, 2))
    )
    p = P.read_params_bulk([(stage.GetPrimAtPath("/a"), 1), (stage.GetPrimAtPath("/b"), 3)], None)
    np.testing.assert_array_equal(p.prim_index, [0, 1, 1, 1])
    np.testing.assert_allclose(p.single[:, L.R_SCALE], [1, 2, 2, 2])


def test_physical_absorption_modes():
    body = """
    token[] primvars:hair:model = ["physical", "physical", "physical", "artist"] (interpolation = "uniform")
    token[] primvars:hair:physical:colorMode = ["melanin", "absorption", "color", "absorption"] (interpolation = "uniform")
    float hair:physical:melanin = 2
    float hair:physical:redMelanin = 0.5
    color3f hair:physical:absorption = (0.1, 0.2, 0.4)
    color3f hair:physical:color = (0.5, 0.25, 0.125)
    float hair:physical:spread = 0.5
"""
    p = read(curves(body=body, counts=(2, 2, 2, 2)), n=4)
    sigma = p.physical[:, L.PHYS_SIGMA_A : L.PHYS_SIGMA_A + 3].astype(np.float64)
    # d'Eon et al. 2011 / pbrt-v3 SigmaAFromConcentration coefficients
    melanin = 2 * np.array([0.419, 0.697, 1.37]) + 0.5 * np.array([0.187, 0.4, 1.05])
    np.testing.assert_allclose(sigma[0], melanin, rtol=1e-5)
    np.testing.assert_allclose(sigma[1], [0.1, 0.2, 0.4], rtol=1e-6)
    # Chiang 2016 sec. 4.2 fit at beta_n = 0.5
    b = 0.5
    denom = 5.969 - 0.215 * b + 2.532 * b**2 - 10.73 * b**3 + 5.574 * b**4 + 0.245 * b**5
    np.testing.assert_allclose(sigma[2], (np.log([0.5, 0.25, 0.125]) / denom) ** 2, rtol=1e-5)
    np.testing.assert_array_equal(sigma[3], 0.0)  # not a physical curve
    np.testing.assert_array_equal(p.model, [1, 1, 1, 0])
