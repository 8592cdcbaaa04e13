"""Tests of usdhair.usd.validation: every validator fires on a stage built to trigger it and is
silent on a clean one; fixers; the UsdValidation registry; the `validate` command."""

from __future__ import annotations

import json
import math
import pathlib

import numpy as np
import pytest

import usdhair  # noqa: F401  (registers the schema before any stage work)
from usdhair.usd import validation as validate
from usdhair.usd.validation import Finding, check_stage, main

from pxr import Gf, Sdf, Usd, UsdGeom, UsdLux, UsdRender, UsdValidation

SCHEMA_SOURCE = pathlib.Path(__file__).resolve().parents[1] / "schemas" / "usdHair" / "schema.usda"
HAIR = "/World/hair"


# --- stage builders -------------------------------------------------------------------


def _define_curves(
    stage, path=HAIR, counts=(4, 7), curve_type="cubic", basis="bezier", wrap="nonperiodic", api=True
):
    curves = UsdGeom.BasisCurves.Define(stage, path)
    curves.CreateTypeAttr(curve_type)
    curves.CreateBasisAttr(basis)
    curves.CreateWrapAttr(wrap)
    curves.CreateCurveVertexCountsAttr(list(counts))
    # Every curve climbs in y from its own x, so no curve has zero length.
    points = [(float(c), float(i), 0.0) for c, n in enumerate(counts) for i in range(max(n, 0))]
    curves.CreatePointsAttr(points)
    curves.CreateWidthsAttr([0.01])
    curves.SetWidthsInterpolation(UsdGeom.Tokens.constant)
    if api:
        curves.GetPrim().ApplyAPI(usdhair.SCHEMA_NAME)
    return curves


def make_stage(path: pathlib.Path | None = None, *, camera=True, light=True):
    """A clean stage: BasisCurves with the API and valid topology, a camera, a light."""
    stage = Usd.Stage.CreateNew(str(path)) if path else Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    world = UsdGeom.Xform.Define(stage, "/World")
    stage.SetDefaultPrim(world.GetPrim())
    _define_curves(stage)
    if camera:
        UsdGeom.Camera.Define(stage, "/World/cam")
    if light:
        UsdLux.DistantLight.Define(stage, "/World/sun")
    return stage


def hair(stage) -> Usd.Prim:
    return stage.GetPrimAtPath(HAIR)


def by(findings, validator):
    return [f for f in findings if f.validator == validator]


def keys(findings):
    return {(f.validator, f.code, f.prim_path, f.attribute) for f in findings}


def ours(findings):
    return [f for f in findings if f.validator.startswith("usdhair:")]


# --- the clean stage and the registry ---------------------------------------------------


def test_clean_stage_has_no_findings_at_all():
    stage = make_stage()
    assert check_stage(stage) == []  # ours and every stock USD validator
    assert check_stage(stage, time=12.0) == []


def test_schema_fallbacks_lie_inside_their_own_hard_limits():
    # The limit checks skip unauthored attributes; that is only sound if this holds.
    params = validate.hair_params()
    assert len(params) > 50
    for param in params.values():
        value = param.fallback
        assert (value >= param.hard_min).all(), param.name
        assert (value <= param.hard_max).all(), param.name
        if param.is_width:
            assert (value > 0).all(), param.name


def test_limits_come_from_the_schema_source():
    # Read the schema source with plain Sdf (no registry) and compare with what the
    # validators use: they must agree for every attribute that declares hard limits.
    layer = Sdf.Layer.FindOrOpen(str(SCHEMA_SOURCE))
    spec = layer.GetPrimAtPath("/HairShadingAPI")
    params = validate.hair_params()
    checked = 0
    for attr in spec.attributes:
        hard = (attr.GetInfo("limits") or {}).get("hard", {})
        param = params[attr.name]
        for bound, got in (("minimum", param.hard_min), ("maximum", param.hard_max)):
            if bound in hard:
                assert tuple(got.reshape(-1)) == pytest.approx(
                    tuple(Gf.Vec3d(hard[bound])) if hasattr(hard[bound], "__len__") else (hard[bound],)
                ), attr.name
                checked += 1
            else:
                assert np.isinf(got).all(), attr.name
        # Widths are declared by role; today they are exactly the Roughness and Spread controls.
        assert param.is_width == (attr.GetInfo("displayName") in ("Roughness", "Spread"))
    assert checked > 60


def test_registry_holds_our_validators_under_the_usdhair_keyword():
    registry = UsdValidation.ValidationRegistry()
    metadata = {str(m.name): m for m in registry.GetValidatorMetadataForKeyword("usdhair")}
    expected = {check.name for check in validate.CHECKS}
    assert set(metadata) == expected
    assert {
        "usdhair:ParameterLimits",
        "usdhair:CurveTopology",
        "usdhair:PrimvarSizes",
        "usdhair:ApiOnCurvesOnly",
        "usdhair:UnlinkedFallbacks",
        "usdhair:RendersBlack",
        "usdhair:AllowedTokens",
        "usdhair:RenderCamera",
        "usdhair:Lights",
    } <= expected
    for check in validate.CHECKS:
        types = [str(t) for t in metadata[check.name].GetSchemaTypes()]
        assert types == ([] if check.is_stage_check else [check.schema_type])
        assert registry.GetOrLoadValidatorByName(check.name) is not None
    assert [str(t) for t in metadata["usdhair:ParameterLimits"].GetSchemaTypes()] == ["UsdHairHairShadingAPI"]
    assert [str(t) for t in metadata["usdhair:CurveTopology"].GetSchemaTypes()] == ["UsdGeomBasisCurves"]
    fixers = registry.GetOrLoadValidatorByName("usdhair:ParameterLimits").GetFixers()
    assert [f.name for f in fixers] == [validate.CLAMP_FIXER]


def _broken_stage():
    stage = make_stage()
    prim = hair(stage)
    prim.GetAttribute("hair:specular:scale").Set(-1.0)
    prim.GetAttribute("hair:specular:roughness").Set(120.0, 10)
    prim.GetAttribute("hair:model").Set("artistic")
    UsdGeom.BasisCurves(prim).GetWidthsAttr().Set([0.01, -1.0])
    mesh = UsdGeom.Mesh.Define(stage, "/World/mesh")
    mesh.GetPrim().ApplyAPI(usdhair.SCHEMA_NAME)
    return stage


def test_other_tooling_runs_our_validators_through_a_validation_context():
    stage = _broken_stage()
    errors = UsdValidation.ValidationContext(keywords=["usdhair"]).Validate(stage)
    identifiers = {str(e.GetIdentifier()) for e in errors}
    assert {
        "usdhair:ApiOnCurvesOnly.ApiOnNonCurves",
        "usdhair:ParameterLimits.OutOfHardLimits",
        "usdhair:AllowedTokens.TokenNotAllowed",
        "usdhair:PrimvarSizes.PrimvarSizeMismatch",
    } <= identifiers
    limits = [e for e in errors if e.GetIdentifier() == "usdhair:ParameterLimits.OutOfHardLimits"]
    paths = {str(s.GetProperty().GetPath()) for e in limits for s in e.GetSites()}
    assert paths == {HAIR + ".hair:specular:scale", HAIR + ".hair:specular:roughness"}
    assert all(e.GetType() == UsdValidation.ValidationErrorType.Error for e in limits)
    clean = UsdValidation.ValidationContext(keywords=["usdhair"]).Validate(make_stage())
    assert [e.GetIdentifier() for e in clean] == []


def test_validation_context_and_check_stage_report_the_same():
    stage = _broken_stage()
    errors = UsdValidation.ValidationContext(validate.usdhair_validators()).Validate(stage)
    via_usd = {
        (f.validator, f.code, f.prim_path, f.attribute, f.message)
        for f in validate.findings_from_errors(stage, errors)
    }
    direct = {
        (f.validator, f.code, f.prim_path, f.attribute, f.message) for f in check_stage(stage, stock=False)
    }
    assert via_usd == direct
    assert len(direct) >= 6


def test_a_frame_through_usd_validation_matches_check_stage_at_that_frame():
    stage = _broken_stage()
    context = UsdValidation.ValidationContext(validate.usdhair_validators())
    errors = context.Validate(stage, UsdValidation.ValidationTimeRange(Usd.TimeCode(10)))
    via_usd = keys(validate.findings_from_errors(stage, errors))
    assert via_usd == keys(check_stage(stage, time=10, stock=False))


# --- parameter limits ---------------------------------------------------------------


@pytest.mark.parametrize(
    "name, value, code",
    [
        ("hair:specular:scale", -1.0, "OutOfHardLimits"),
        ("hair:specular:angularOffset", 91.0, "OutOfHardLimits"),
        ("hair:glints:angle", -1.0, "OutOfHardLimits"),
        ("hair:multipleScattering:forwardDensity", 1.5, "OutOfHardLimits"),
        ("hair:multipleScattering:backwardDensity", -0.1, "OutOfHardLimits"),
        ("hair:physical:ior", 0.5, "OutOfHardLimits"),
        ("hair:ms:transmission:roughness", 95.0, "OutOfHardLimits"),
        ("hair:specular:roughness", 0.0, "ZeroWidth"),
        ("hair:transmission:spread", 0.0, "ZeroWidth"),
        ("hair:glints:spread", 0.0, "ZeroWidth"),
        ("hair:volumeDiffuse:roughness", 0.0, "ZeroWidth"),
        ("hair:physical:spread", 0.0, "ZeroWidth"),
        ("hair:specular:scale", math.nan, "NonFiniteValue"),
        ("hair:subspecular:angularOffset", math.inf, "NonFiniteValue"),
    ],
)
def test_out_of_limit_values_are_errors(name, value, code):
    stage = make_stage()
    hair(stage).GetAttribute(name).Set(value)
    found = by(check_stage(stage), "usdhair:ParameterLimits")
    assert [(f.severity, f.code, f.attribute, f.time) for f in found] == [("error", code, name, None)]
    assert found[0].file == stage.GetRootLayer().identifier


@pytest.mark.parametrize(
    "name, value",
    [
        ("hair:specular:scale", 0.0),  # a scale of 0 turns the lobe off: allowed
        ("hair:specular:angularOffset", 90.0),  # limits are inclusive
        ("hair:specular:angularOffset", -90.0),
        ("hair:multipleScattering:forwardDensity", 1.0),
        ("hair:multipleScattering:backwardDensity", 0.0),
        ("hair:specular:roughness", 0.01),  # tiny but not a delta lobe
        ("hair:glints:angle", 180.0),
    ],
)
def test_values_on_the_limits_are_fine(name, value):
    stage = make_stage()
    hair(stage).GetAttribute(name).Set(value)
    assert check_stage(stage) == []


def test_color_below_its_hard_minimum_is_an_error():
    stage = make_stage()
    hair(stage).GetAttribute("hair:transmission:color").Set(Gf.Vec3f(0.5, -0.1, 0.2))
    found = by(check_stage(stage), "usdhair:ParameterLimits")
    assert [(f.code, f.attribute) for f in found] == [("OutOfHardLimits", "hair:transmission:color")]
    assert "(0.5, -0.1, 0.2)" in found[0].message


def test_limits_are_checked_at_every_time_sample_and_time_restricts_them():
    stage = make_stage()
    roughness = hair(stage).GetAttribute("hair:specular:roughness")
    roughness.Set(7.0)  # the default value is fine
    roughness.Set(7.0, 1)
    roughness.Set(120.0, 10)  # only this sample is out of range
    found = by(check_stage(stage), "usdhair:ParameterLimits")
    assert [(f.code, f.time) for f in found] == [("OutOfHardLimits", 10.0)]
    assert "at time 10" in found[0].message
    assert by(check_stage(stage, time=1), "usdhair:ParameterLimits") == []
    assert by(check_stage(stage, time=5.5), "usdhair:ParameterLimits") == []  # 63.5
    assert [f.time for f in by(check_stage(stage, time=20), "usdhair:ParameterLimits")] == [20.0]


def test_primvar_overrides_are_checked_like_the_attributes():
    stage = make_stage()
    primvars = UsdGeom.PrimvarsAPI(hair(stage))
    scale = primvars.CreatePrimvar(
        "hair:specular:scale", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform
    )
    scale.Set([0.5, -2.0])
    spread = primvars.CreatePrimvar(
        "hair:glints:spread", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform
    )
    spread.Set([3.0, 4.0])
    spread.Set([3.0, 0.0], 4)
    found = by(check_stage(stage), "usdhair:ParameterLimits")
    assert {(f.code, f.attribute, f.time) for f in found} == {
        ("OutOfHardLimits", "primvars:hair:specular:scale", None),
        ("ZeroWidth", "primvars:hair:glints:spread", 4.0),
    }
    assert "1 of 2 values" in found[0].message + found[1].message


def test_valid_primvar_overrides_are_silent():
    stage = make_stage()
    primvars = UsdGeom.PrimvarsAPI(hair(stage))
    primvars.CreatePrimvar(
        "hair:specular:color", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform
    ).Set([(1, 0.5, 0.2), (0.1, 0.1, 0.1)])
    # (a glint scale of 2 would make the normalized set backward-dominated, a warning)
    primvars.CreatePrimvar("hair:glints:scale", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.constant).Set(
        [0.5]
    )
    assert check_stage(stage) == []


def test_overrides_on_curves_without_the_api_are_checked_too():
    # usdhair.usd.params reads primvars:hair:* whether or not the prim has the API.
    stage = make_stage()
    curves = _define_curves(stage, "/World/groom", api=False)
    prim = curves.GetPrim()
    UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
        "hair:specular:scale", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform
    ).Set([-1.0, 1.0])
    UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
        "hair:model", Sdf.ValueTypeNames.Token, UsdGeom.Tokens.constant
    ).Set("pbr")
    prim.CreateAttribute("hair:glints:scale", Sdf.ValueTypeNames.Float).Set(-5.0)
    found = ours(check_stage(stage))
    assert {(f.validator, f.severity, f.code, f.attribute) for f in found} == {
        ("usdhair:StrandOverrides", "error", "OutOfHardLimits", "primvars:hair:specular:scale"),
        ("usdhair:StrandOverrides", "error", "TokenNotAllowed", "primvars:hair:model"),
        # read only with the API, so it is ignored rather than out of range
        ("usdhair:StrandOverrides", "warning", "IgnoredWithoutApi", "hair:glints:scale"),
    }


def test_constant_primvars_inherited_from_an_ancestor_are_checked_once():
    stage = make_stage()
    _define_curves(stage, "/World/other")
    primvars = UsdGeom.PrimvarsAPI(stage.GetPrimAtPath("/World"))
    primvars.CreatePrimvar("hair:glints:scale", Sdf.ValueTypeNames.Float, UsdGeom.Tokens.constant).Set(-1.0)
    primvars.CreatePrimvar("hair:glints:angle", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.constant).Set(
        [30.0, 40.0, 50.0]
    )
    found = ours(check_stage(stage))
    assert sorted((f.code, f.prim_path, f.attribute) for f in found) == [  # not once per curve
        ("OutOfHardLimits", "/World", "primvars:hair:glints:scale"),
        ("PrimvarSizeMismatch", "/World", "primvars:hair:glints:angle"),
    ]


def test_override_element_size_must_be_one():
    stage = make_stage()
    primvar = UsdGeom.PrimvarsAPI(hair(stage)).CreatePrimvar(
        "hair:specular:scale", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform
    )
    primvar.Set([1.0, 1.0, 1.0, 1.0])
    primvar.SetElementSize(2)
    found = by(check_stage(stage), "usdhair:ParameterOverrides")
    assert [(f.code, f.attribute) for f in found] == [("OverrideElementSize", "primvars:hair:specular:scale")]


# --- tokens and overrides -----------------------------------------------------------


def test_model_token_outside_allowed_tokens_is_an_error():
    stage = make_stage()
    hair(stage).GetAttribute("hair:model").Set("artistic")
    hair(stage).GetAttribute("hair:physical:colorMode").Set("melanin")
    found = by(check_stage(stage), "usdhair:AllowedTokens")
    assert [(f.severity, f.code, f.attribute) for f in found] == [("error", "TokenNotAllowed", "hair:model")]
    assert "did you mean 'artist'" in found[0].message
    hair(stage).GetAttribute("hair:model").Set("kajiyaKay")
    assert by(check_stage(stage), "usdhair:AllowedTokens") == []


def test_token_override_outside_allowed_tokens_is_an_error():
    stage = make_stage()
    UsdGeom.PrimvarsAPI(hair(stage)).CreatePrimvar(
        "hair:model", Sdf.ValueTypeNames.TokenArray, UsdGeom.Tokens.uniform
    ).Set(["physical", "pbr"])
    found = by(check_stage(stage), "usdhair:AllowedTokens")
    assert [(f.code, f.attribute) for f in found] == [("TokenNotAllowed", "primvars:hair:model")]
    assert "'pbr'" in found[0].message


def test_unknown_names_wrong_types_and_interpolations_of_overrides():
    stage = make_stage()
    prim = hair(stage)
    prim.CreateAttribute("hair:specular:roughnes", Sdf.ValueTypeNames.Float).Set(3.0)
    primvars = UsdGeom.PrimvarsAPI(prim)
    primvars.CreatePrimvar("hair:glints:color", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform).Set(
        [1.0, 1.0]
    )
    primvars.CreatePrimvar("hair:specular:scale", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.vertex).Set(
        [1.0] * 11
    )
    found = by(check_stage(stage), "usdhair:ParameterOverrides")
    assert {(f.severity, f.code, f.attribute) for f in found} == {
        ("warning", "UnknownParameter", "hair:specular:roughnes"),
        ("error", "OverrideType", "primvars:hair:glints:color"),
        ("error", "OverrideInterpolation", "primvars:hair:specular:scale"),
    }
    unknown = [f for f in found if f.code == "UnknownParameter"][0]
    assert "did you mean hair:specular:roughness" in unknown.message


# --- the API on non-curves ----------------------------------------------------------


@pytest.mark.parametrize("type_name", ["Mesh", "Xform", ""])
def test_api_on_a_non_curves_prim_is_an_error(type_name):
    stage = make_stage()
    prim = stage.DefinePrim("/World/other", type_name)
    prim.ApplyAPI(usdhair.SCHEMA_NAME)
    found = by(check_stage(stage), "usdhair:ApiOnCurvesOnly")
    assert [(f.severity, f.code, f.prim_path, f.attribute) for f in found] == [
        ("error", "ApiOnNonCurves", "/World/other", None)
    ]
    # Nothing else reports on that prim: the value checks only look at curves.
    assert [f for f in ours(check_stage(stage)) if f.prim_path == "/World/other"] == found


def test_remove_api_fixer_through_usd_validation(tmp_path):
    path = tmp_path / "scene.usda"
    stage = make_stage(path)
    UsdGeom.Mesh.Define(stage, "/World/mesh").GetPrim().ApplyAPI(usdhair.SCHEMA_NAME)
    stage.Save()
    validator = UsdValidation.ValidationRegistry().GetOrLoadValidatorByName("usdhair:ApiOnCurvesOnly")
    errors = UsdValidation.ValidationContext([validator]).Validate(stage)
    assert len(errors) == 1
    fixer = errors[0].GetFixerByName(validate.REMOVE_API_FIXER)
    target = stage.GetEditTarget()
    assert fixer.CanApplyFix(errors[0], target)
    assert fixer.ApplyFix(errors[0], target)  # also saves the layer
    reopened = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(str(path)))
    assert not reopened.GetPrimAtPath("/World/mesh").HasAPI(usdhair.SCHEMA_NAME)
    assert check_stage(reopened) == []


# --- clamp fixer ---------------------------------------------------------------------


def _stage_with_sublayer_values(tmp_path):
    """root.usda sublayers weak.usda, which holds out-of-range default and samples."""
    weak_path, root_path = tmp_path / "weak.usda", tmp_path / "root.usda"
    weak = make_stage(weak_path)
    prim = hair(weak)
    scale = prim.GetAttribute("hair:specular:scale")
    for t, v in ((1, 0.5), (5, -2.0), (9, 1.0)):
        scale.Set(v, t)
    prim.GetAttribute("hair:specular:angularOffset").Set(120.0)
    UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
        "hair:subspecular:color", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform
    ).Set([(0.5, -0.5, 0.2), (2.0, 1.0, 0.0)])
    weak.Save()
    root = Sdf.Layer.CreateNew(str(root_path))
    root.subLayerPaths.append("weak.usda")
    root.defaultPrim = "World"
    root.Save()
    return root_path


def test_clamp_fixer_clamps_every_sample_and_revalidation_is_clean(tmp_path):
    root_path = _stage_with_sublayer_values(tmp_path)
    stage = Usd.Stage.Open(str(root_path))
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)  # stock metadata checks read the root
    UsdGeom.SetStageMetersPerUnit(stage, 0.01)
    weak_id = Sdf.Layer.Find(str(tmp_path / "weak.usda")).identifier
    # Findings name the layer that holds the bad opinion, not the root that was opened.
    assert {(f.attribute, f.file) for f in by(check_stage(stage), "usdhair:ParameterLimits")} == {
        ("hair:specular:scale", weak_id),
        ("hair:specular:angularOffset", weak_id),
        ("primvars:hair:subspecular:color", weak_id),
    }
    validator = UsdValidation.ValidationRegistry().GetOrLoadValidatorByName("usdhair:ParameterLimits")
    errors = UsdValidation.ValidationContext([validator]).Validate(stage)
    assert {str(e.GetSites()[0].GetProperty().GetName()) for e in errors} == {
        "hair:specular:scale",
        "hair:specular:angularOffset",
        "primvars:hair:subspecular:color",
    }
    target = stage.GetEditTarget()
    for error in errors:
        fixer = error.GetFixerByName(validate.CLAMP_FIXER)
        if fixer.CanApplyFix(error, target):
            assert fixer.ApplyFix(error, target)
    # The fixes live in the root layer, on disk; the weak layer is untouched.
    reopened = Usd.Stage.Open(str(root_path))
    prim = hair(reopened)
    scale = prim.GetAttribute("hair:specular:scale")
    assert [scale.Get(t) for t in (1, 5, 9)] == [0.5, 0.0, 1.0]
    assert prim.GetAttribute("hair:specular:angularOffset").Get() == 90.0
    color = UsdGeom.PrimvarsAPI(prim).GetPrimvar("hair:subspecular:color").Get()
    assert [tuple(c) for c in color] == [(0.5, 0.0, pytest.approx(0.2)), (2.0, 1.0, 0.0)]
    weak = Sdf.Layer.FindOrOpen(str(tmp_path / "weak.usda"))
    assert weak.GetAttributeAtPath(HAIR + ".hair:specular:angularOffset").default == 120.0
    assert check_stage(reopened) == []


def test_clamp_fixer_refuses_to_clamp_a_width_to_zero_or_a_nan(tmp_path):
    stage = make_stage(tmp_path / "scene.usda")
    hair(stage).GetAttribute("hair:specular:roughness").Set(-3.0)
    hair(stage).GetAttribute("hair:specular:scale").Set(math.nan)
    hair(stage).GetAttribute("hair:glints:scale").Set(-1.0)
    validator = UsdValidation.ValidationRegistry().GetOrLoadValidatorByName("usdhair:ParameterLimits")
    target = stage.GetEditTarget()
    fixable = {}
    for error in UsdValidation.ValidationContext([validator]).Validate(stage):
        fixer = error.GetFixerByName(validate.CLAMP_FIXER)
        name = error.GetSites()[0].GetProperty().GetName()
        fixable[(name, str(error.GetName()))] = fixer.CanApplyFix(error, target)
    assert fixable == {
        ("hair:specular:roughness", "OutOfHardLimits"): False,
        ("hair:specular:scale", "NonFiniteValue"): False,
        ("hair:glints:scale", "OutOfHardLimits"): True,
    }


# --- unlinked set, black renders ------------------------------------------------------


def test_unlinked_set_left_at_fallbacks_warns():
    stage = make_stage()
    prim = hair(stage)
    prim.GetAttribute("hair:multipleScattering:linked").Set(False)
    found = by(check_stage(stage), "usdhair:UnlinkedFallbacks")
    assert [(f.severity, f.code, f.attribute) for f in found] == [
        ("warning", "UnlinkedNothingAuthored", "hair:multipleScattering:linked")
    ]
    assert "unlinked but nothing" in found[0].message
    assert "renders as the fallback look" in found[0].message
    prim.GetAttribute("hair:ms:specular:scale").Set(2.0)
    assert by(check_stage(stage), "usdhair:UnlinkedFallbacks") == []


def test_unlinked_set_with_multiple_scattering_off_is_silent():
    stage = make_stage()
    hair(stage).GetAttribute("hair:multipleScattering:linked").Set(False)
    hair(stage).GetAttribute("hair:multipleScattering:enable").Set(False)
    assert check_stage(stage) == []


def _zero(prim, names, suffix="scale"):
    for lobe in names:
        value = 0.0 if suffix == "scale" else Gf.Vec3f(0, 0, 0)
        prim.GetAttribute(f"hair:{lobe}:{suffix}").Set(value)


LOBES = ("specular", "transmission", "subspecular", "glints")


def _unlink(prim):
    prim.GetAttribute("hair:multipleScattering:linked").Set(False)


@pytest.mark.parametrize(
    "setup, black",
    [
        # linked: the multiple-scattering set is the (zero) single set, so nothing is left
        (lambda p: _zero(p, LOBES), True),
        (lambda p: _zero(p, LOBES, "color"), True),
        (lambda p: (_zero(p, LOBES[:3]), p.GetAttribute("hair:glints:scale").Set(0.5)), False),
        (
            lambda p: (_zero(p, LOBES), p.GetAttribute("hair:multipleScattering:linked").Set(False)),
            False,
        ),  # unlinked: the hair:ms:* fallbacks still scatter
        (
            lambda p: (
                _zero(p, LOBES),
                p.GetAttribute("hair:multipleScattering:linked").Set(False),
                p.GetAttribute("hair:multipleScattering:enable").Set(False),
            ),
            True,
        ),
        (
            lambda p: (
                _zero(p, LOBES),
                p.GetAttribute("hair:multipleScattering:linked").Set(False),
                p.GetAttribute("hair:volumeDiffuse:scale").Set(0.0),
                p.GetAttribute("hair:volumeTransmission:scale").Set(0.0),
            ),
            True,
        ),
        (
            lambda p: (
                _zero(p, LOBES),
                p.GetAttribute("hair:multipleScattering:linked").Set(False),
                p.GetAttribute("hair:volumeDiffuse:scale").Set(0.0),
            ),
            False,
        ),
        (
            lambda p: (_zero(p, LOBES), _unlink(p), p.GetAttribute("hair:volumeTransmission:scale").Set(0.0)),
            False,
        ),
        (
            lambda p: (
                _zero(p, LOBES),
                _unlink(p),
                p.GetAttribute("hair:volumeTransmission:scale").Set(0.0),
                p.GetAttribute("hair:multipleScattering:backwardDensity").Set(0.0),
            ),
            True,
        ),
        (
            lambda p: (
                _zero(p, LOBES),
                _unlink(p),
                p.GetAttribute("hair:volumeDiffuse:color").Set(Gf.Vec3f(0, 0, 0)),
                p.GetAttribute("hair:multipleScattering:forwardDensity").Set(0.0),
            ),
            True,
        ),
        (lambda p: (_zero(p, LOBES), _unlink(p), _zero(p, [f"ms:{lobe}" for lobe in LOBES])), True),
        (
            lambda p: (
                p.GetAttribute("hair:model").Set("kajiyaKay"),
                _zero(p, ("kajiyaKay:diffuse", "kajiyaKay:specular")),
            ),
            True,
        ),
        (lambda p: (p.GetAttribute("hair:model").Set("kajiyaKay"), _zero(p, LOBES)), False),
        (lambda p: (p.GetAttribute("hair:model").Set("physical"), _zero(p, LOBES)), False),
    ],
)
def test_renders_black(setup, black):
    stage = make_stage()
    setup(hair(stage))
    found = by(check_stage(stage), "usdhair:RendersBlack")
    if black:
        assert [(f.severity, f.code, f.prim_path) for f in found] == [("warning", "RendersBlack", HAIR)]
        assert "renders black" in found[0].message
    else:
        assert found == []


def _backward_dominated(prim, prefix="hair:"):
    """A look whose normalized function sends most energy backward (broad R and TRT)."""
    prim.GetAttribute(f"{prefix}specular:scale").Set(1.0)
    prim.GetAttribute(f"{prefix}subspecular:scale").Set(1.0)
    prim.GetAttribute(f"{prefix}transmission:scale").Set(0.25)


def test_backward_dominated_multiple_scattering_set_warns():
    stage = make_stage()
    _backward_dominated(hair(stage))
    found = by(check_stage(stage, ms_estimator="dual"), "usdhair:DualScatteringFidelity")
    assert [(f.severity, f.code, f.prim_path) for f in found] == [
        ("warning", "BackwardDominatedMultipleScattering", HAIR)
    ]
    assert "every curve" in found[0].message and "backward-dominated" in found[0].message
    af = float(found[0].message.split("af = ")[1].split()[0])
    assert 0.2 < af < validate.FORWARD_FRACTION_WARN


def test_dual_fidelity_describes_dual_scattering_only():
    # The warning is dual scattering's measured error; another estimator's render skips it.
    stage = make_stage()
    _backward_dominated(hair(stage))
    assert len(by(check_stage(stage, ms_estimator="dual"), "usdhair:DualScatteringFidelity")) == 1
    assert by(check_stage(stage, ms_estimator="transport"), "usdhair:DualScatteringFidelity") == []
    assert by(check_stage(stage, ms_estimator="photons"), "usdhair:DualScatteringFidelity") == []
    assert by(check_stage(stage), "usdhair:DualScatteringFidelity") == []  # the default: photons


def test_dual_fidelity_reads_the_multiple_scattering_set_only():
    stage = make_stage()
    prim = hair(stage)
    _backward_dominated(prim)
    _unlink(prim)
    prim.GetAttribute("hair:ms:transmission:scale").Set(2.0)  # the fallbacks are forward-dominated
    assert by(check_stage(stage, ms_estimator="dual"), "usdhair:DualScatteringFidelity") == []
    _backward_dominated(prim, "hair:ms:")
    assert len(by(check_stage(stage, ms_estimator="dual"), "usdhair:DualScatteringFidelity")) == 1
    prim.GetAttribute("hair:multipleScattering:enable").Set(False)
    assert by(check_stage(stage, ms_estimator="dual"), "usdhair:DualScatteringFidelity") == []


def test_dual_fidelity_counts_the_curves_a_primvar_makes_backward_dominated():
    stage = make_stage()
    prim = hair(stage)
    primvar = UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
        "hair:transmission:scale", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform
    )
    primvar.Set([0.02, 2.0])  # the second curve keeps the (forward-dominated) fallback look
    found = by(check_stage(stage, ms_estimator="dual"), "usdhair:DualScatteringFidelity")
    assert len(found) == 1 and "1 of 2 curves" in found[0].message


def test_per_curve_override_keeps_the_hair_lit():
    stage = make_stage()
    prim = hair(stage)
    _zero(prim, LOBES)
    UsdGeom.PrimvarsAPI(prim).CreatePrimvar(
        "hair:specular:scale", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.uniform
    ).Set([0.0, 1.0])
    assert by(check_stage(stage), "usdhair:RendersBlack") == []


# --- curve topology -------------------------------------------------------------------


@pytest.mark.parametrize(
    "curve_type, basis, wrap, counts, valid",
    [
        ("linear", "bezier", "nonperiodic", [2, 5], True),
        ("linear", "bezier", "nonperiodic", [1], False),
        ("linear", "bezier", "periodic", [3], True),
        ("linear", "bezier", "periodic", [2], False),
        ("cubic", "bezier", "nonperiodic", [4, 7, 10], True),
        ("cubic", "bezier", "nonperiodic", [5], False),
        ("cubic", "bezier", "nonperiodic", [3], False),
        ("cubic", "bezier", "periodic", [6, 9], True),
        ("cubic", "bezier", "periodic", [5], False),
        ("cubic", "bspline", "nonperiodic", [4, 5], True),
        ("cubic", "bspline", "nonperiodic", [3], False),
        ("cubic", "bspline", "periodic", [2, 3], True),
        ("cubic", "bspline", "periodic", [1], False),
        ("cubic", "bezier", "pinned", [5], False),  # pinned bezier is nonperiodic
        ("cubic", "catmullRom", "pinned", [2], True),
        ("cubic", "catmullRom", "pinned", [1], False),
    ],
)
def test_vertex_counts_follow_the_basis_rules(curve_type, basis, wrap, counts, valid):
    stage = make_stage()
    stage.RemovePrim(HAIR)
    _define_curves(stage, "/World/strands", counts, curve_type, basis, wrap, api=False)
    found = by(check_stage(stage), "usdhair:CurveTopology")
    if valid:
        assert found == []
    else:
        assert [(f.code, f.prim_path, f.attribute) for f in found] == [
            ("InvalidVertexCount", "/World/strands", "curveVertexCounts")
        ]


def _plain_curves(stage, counts=(4, 7)):
    stage.RemovePrim(HAIR)
    return _define_curves(stage, "/World/strands", counts, api=False)


def test_vertex_count_sum_must_match_the_points():
    stage = make_stage()
    curves = _plain_curves(stage)
    curves.GetPointsAttr().Set([(0, i, 0) for i in range(10)])
    found = by(check_stage(stage), "usdhair:CurveTopology")
    assert [(f.severity, f.code, f.attribute) for f in found] == [
        ("error", "VertexCountMismatch", "curveVertexCounts")
    ]
    assert "sum to 11 but there are 10 points" in found[0].message


def test_negative_counts_nonfinite_points_and_bad_widths():
    stage = make_stage()
    curves = _plain_curves(stage, (4, 4))
    curves.GetCurveVertexCountsAttr().Set([4, 4, -1])
    points = [(0.0, float(i), 0.0) for i in range(4)] + [(1.0, float(i), 0.0) for i in range(3)]
    curves.GetPointsAttr().Set(points + [(math.nan, 0.0, 0.0)])
    curves.GetWidthsAttr().Set([0.1] * 6 + [math.inf, -0.5])
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    found = by(check_stage(stage), "usdhair:CurveTopology")
    assert {(f.code, f.attribute) for f in found} == {
        ("NegativeVertexCount", "curveVertexCounts"),
        ("VertexCountMismatch", "curveVertexCounts"),
        ("NonFinitePoints", "points"),
        ("NonFiniteWidths", "widths"),
        ("NegativeWidths", "widths"),
    }
    assert all(f.severity == "error" for f in found)


def test_zero_length_curve_warns():
    stage = make_stage()
    curves = _plain_curves(stage)
    points = list(curves.GetPointsAttr().Get())
    points[4:11] = [(5.0, 5.0, 5.0)] * 7  # the second curve collapses to one point
    curves.GetPointsAttr().Set(points)
    found = by(check_stage(stage), "usdhair:CurveTopology")
    assert [(f.severity, f.code, f.attribute) for f in found] == [("warning", "ZeroLengthCurve", "points")]
    assert "first: curve 1" in found[0].message


def test_topology_is_checked_at_each_time_sample():
    stage = make_stage()
    points = UsdGeom.BasisCurves(hair(stage)).GetPointsAttr()
    good = list(points.Get())
    points.Set(good, 1)
    points.Set(good[:-1] + [(math.inf, 0.0, 0.0)], 2)
    found = by(check_stage(stage), "usdhair:CurveTopology")
    assert [(f.code, f.time) for f in found] == [("NonFinitePoints", 2.0)]
    assert by(check_stage(stage, time=1), "usdhair:CurveTopology") == []


def test_points_animated_without_a_default_are_checked_at_their_samples_only():
    stage = make_stage()
    points = UsdGeom.BasisCurves(hair(stage)).GetPointsAttr()
    good = list(points.Get())
    points.Clear()  # a points cache: time samples, no default
    points.Set(good, 1)
    points.Set(good, 2)
    stage.SetStartTimeCode(1)  # with a time range a render reads frame 1, not the default
    stage.SetEndTimeCode(3)
    assert check_stage(stage) == []
    points.Set(good[:-1], 3)
    found = by(check_stage(stage), "usdhair:CurveTopology")
    assert [(f.code, f.time) for f in found] == [("VertexCountMismatch", 3.0)]


# --- primvar sizes ----------------------------------------------------------------------


def test_primvar_sizes_must_match_their_interpolation():
    # counts [4, 7], cubic bezier: uniform 2, varying 5 (segments 1 + 2, plus one per
    # curve), vertex 11 -- from the UsdGeomBasisCurves docs' table.
    stage = make_stage()
    prim = hair(stage)
    curves = UsdGeom.BasisCurves(prim)
    curves.GetWidthsAttr().Set([0.01] * 5)
    curves.SetWidthsInterpolation(UsdGeom.Tokens.vertex)
    primvars = UsdGeom.PrimvarsAPI(prim)
    primvars.CreatePrimvar("tint", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform).Set(
        [(1, 1, 1)] * 3
    )
    primvars.CreatePrimvar("ok", Sdf.ValueTypeNames.FloatArray, UsdGeom.Tokens.varying).Set([1.0] * 5)
    curves.CreateNormalsAttr([(0, 0, 1)] * 5)
    curves.SetNormalsInterpolation(UsdGeom.Tokens.varying)
    found = by(check_stage(stage), "usdhair:PrimvarSizes")
    assert {(f.code, f.attribute) for f in found} == {
        ("PrimvarSizeMismatch", "widths"),
        ("PrimvarSizeMismatch", "primvars:tint"),
    }
    messages = {f.attribute: f.message for f in found}
    assert "has 5 values but 'vertex' interpolation needs 11" in messages["widths"]
    assert "fits 'varying'" in messages["widths"]
    assert "fits no interpolation" in messages["primvars:tint"]


@pytest.mark.parametrize(
    "curve_type, basis, wrap, counts, varying",
    [
        # The documented table: segments + 1 per nonperiodic/pinned curve, segments per
        # periodic one. USD 26.11's ComputeVaryingDataSize says 4 and 12 for the first two.
        ("cubic", "bspline", "pinned", [5, 3], 8),  # segments [4, 2]
        ("linear", "bezier", "periodic", [3, 7], 10),  # segments [3, 7]
        ("cubic", "bezier", "periodic", [6, 9, 6], 7),  # segments [2, 3, 2]
        ("cubic", "bspline", "nonperiodic", [5, 4, 6, 7], 14),
    ],
)
def test_varying_sizes_follow_the_documented_table(curve_type, basis, wrap, counts, varying):
    stage = make_stage()
    stage.RemovePrim(HAIR)
    curves = _define_curves(stage, "/World/strands", counts, curve_type, basis, wrap, api=False)
    curves.GetWidthsAttr().Set([0.01] * varying)
    curves.SetWidthsInterpolation(UsdGeom.Tokens.varying)
    assert check_stage(stage) == []
    curves.GetWidthsAttr().Set([0.01] * (varying + 1))
    found = by(check_stage(stage), "usdhair:PrimvarSizes")
    assert [(f.code, f.attribute) for f in found] == [("PrimvarSizeMismatch", "widths")]
    assert f"'varying' interpolation needs {varying}" in found[0].message


def test_indexed_primvar_indices_must_stay_in_range():
    stage = make_stage()
    primvar = UsdGeom.PrimvarsAPI(hair(stage)).CreatePrimvar(
        "tint", Sdf.ValueTypeNames.Color3fArray, UsdGeom.Tokens.uniform
    )
    primvar.Set([(1, 0, 0), (0, 1, 0)])
    primvar.SetIndices([0, 1])
    assert check_stage(stage) == []
    primvar.SetIndices([1, 5])
    found = by(check_stage(stage), "usdhair:PrimvarSizes")
    assert [(f.code, f.attribute) for f in found] == [("PrimvarIndexOutOfRange", "primvars:tint")]


# --- stage-level checks ---------------------------------------------------------------


def test_no_camera_is_an_error_and_no_light_a_warning():
    found = ours(check_stage(make_stage(camera=False, light=False)))
    assert {(f.severity, f.validator, f.code, f.prim_path) for f in found} == {
        ("error", "usdhair:RenderCamera", "NoCamera", "/"),
        ("warning", "usdhair:Lights", "NoLight", "/"),
    }


def test_render_settings_must_point_at_a_camera():
    stage = make_stage()
    settings = UsdRender.Settings.Define(stage, "/Render/settings")
    settings.CreateCameraRel().SetTargets(["/World/cam"])
    stage.SetMetadata("renderSettingsPrimPath", "/Render/settings")
    assert ours(check_stage(stage)) == []
    settings.GetCameraRel().SetTargets(["/World/missingCam"])
    product = UsdRender.Product.Define(stage, "/Render/product")
    product.CreateCameraRel().SetTargets(["/World/sun"])  # exists but is not a camera
    found = by(check_stage(stage), "usdhair:RenderCamera")
    assert {(f.code, f.prim_path, f.attribute) for f in found} == {
        ("MissingRenderCamera", "/Render/settings", "camera"),
        ("MissingRenderCamera", "/Render/product", "camera"),
    }
    stage.SetMetadata("renderSettingsPrimPath", "/Render/nothingHere")
    codes = {f.code for f in by(check_stage(stage), "usdhair:RenderCamera")}
    assert "MissingRenderSettings" in codes


# --- check_stage options and stock validators ------------------------------------------


def test_stock_usd_validators_are_mapped_to_findings():
    stage = make_stage()
    UsdGeom.Mesh.Define(stage, HAIR + "/nested")  # a gprim under a gprim
    stage.GetRootLayer().ClearDefaultPrim()
    found = check_stage(stage)
    nested = by(found, "usdGeomValidators:EncapsulationChecker")
    assert [(f.severity, f.prim_path, f.attribute) for f in nested] == [("error", HAIR + "/nested", None)]
    assert nested[0].file == stage.GetRootLayer().identifier
    default_prim = by(found, "usdValidation:StageMetadataChecker")
    assert [(f.code, f.prim_path) for f in default_prim] == [("MissingDefaultPrim", "/")]
    assert ours(found) == []
    assert check_stage(stage, stock=False) == []


def test_prims_restricts_prim_checks_but_not_the_stage_checks():
    stage = make_stage(camera=False)
    hair(stage).GetAttribute("hair:specular:scale").Set(-1.0)
    other = _define_curves(stage, "/World/other")
    other.GetPrim().GetAttribute("hair:glints:scale").Set(-1.0)
    found = check_stage(stage, prims=[HAIR])
    assert {(f.code, f.prim_path) for f in found} == {("OutOfHardLimits", HAIR), ("NoCamera", "/")}
    missing = check_stage(stage, prims=["/World/nope"])
    assert ("NoSuchPrim", "/World/nope") in {(f.code, f.prim_path) for f in missing}


def test_prims_to_skip_names_only_prims_the_reader_cannot_repair():
    stage = make_stage(camera=False)
    hair(stage).GetAttribute("hair:specular:scale").Set(-1.0)  # clamped by the reader
    broken = _define_curves(stage, "/World/broken", api=False)
    broken.GetCurveVertexCountsAttr().Set([4, 6])  # sum 10, 11 points
    UsdGeom.Mesh.Define(stage, HAIR + "/nested")  # a stock error
    findings = check_stage(stage)
    assert {"NoCamera", "OutOfHardLimits", "VertexCountMismatch"} <= {f.code for f in findings}
    assert validate.prims_to_skip(findings) == {"/World/broken"}


def test_finding_format_is_one_line():
    finding = Finding(
        "error",
        "usdhair:ParameterLimits",
        "/show/a.usda",
        "/World/hair",
        "hair:specular:scale",
        3.0,
        "Specular Scale is -1 at time 3",
        "OutOfHardLimits",
    )
    assert finding.format() == (
        "error: /show/a.usda:/World/hair.hair:specular:scale: "
        "Specular Scale is -1 at time 3 [usdhair:ParameterLimits]"
    )
    stage_wide = Finding("warning", "usdhair:Lights", "a.usda", "/", None, None, "no light")
    assert stage_wide.format() == "warning: a.usda:/: no light [usdhair:Lights]"


# --- usdhair validate -----------------------------------------------------------------


def _saved(tmp_path, edit=None, **kwargs) -> str:
    path = tmp_path / "scene.usda"
    stage = make_stage(path, **kwargs)
    if edit:
        edit(stage)
    stage.Save()
    return str(path)


def test_main_exit_codes_and_text_report(tmp_path, capfd):
    clean = _saved(tmp_path)
    assert main([clean]) == 0
    out = capfd.readouterr().out.splitlines()
    assert out == [f"{clean}: 0 error(s), 0 warning(s), 0 info"]

    no_light = _saved(tmp_path, light=False)
    assert main([no_light]) == 0  # warnings alone do not fail
    out = capfd.readouterr().out.splitlines()
    assert out[0].startswith(f"warning: {no_light}:/: ") and out[0].endswith("[usdhair:Lights]")

    broken = _saved(tmp_path, lambda s: hair(s).GetAttribute("hair:specular:scale").Set(-1.0))
    assert main([broken]) == 1
    out = capfd.readouterr().out.splitlines()
    assert out[0] == (
        f"error: {broken}:{HAIR}.hair:specular:scale: Specular Scale is -1, "
        "below its hard minimum 0 [usdhair:ParameterLimits]"
    )
    assert out[-1] == f"{broken}: 1 error(s), 0 warning(s), 0 info"


def test_main_json_shape(tmp_path, capfd):
    def edit(stage):
        hair(stage).GetAttribute("hair:specular:roughness").Set(120.0, 10)
        hair(stage).GetAttribute("hair:multipleScattering:linked").Set(False)

    path = _saved(tmp_path, edit)
    assert main([path, "--json"]) == 1
    report = json.loads(capfd.readouterr().out)
    assert set(report) == {"stage", "findings", "summary"}
    assert report["summary"] == {"errors": 1, "warnings": 1, "info": 0}
    fields = {"severity", "validator", "file", "prim_path", "attribute", "time", "message", "code"}
    assert all(set(f) == fields for f in report["findings"])
    error = [f for f in report["findings"] if f["severity"] == "error"][0]
    assert (error["attribute"], error["time"], error["code"]) == (
        "hair:specular:roughness",
        10.0,
        "OutOfHardLimits",
    )


def test_main_frame_restricts_to_that_frame(tmp_path, capfd):
    def edit(stage):
        roughness = hair(stage).GetAttribute("hair:specular:roughness")
        roughness.Set(7.0, 1)
        roughness.Set(120.0, 10)

    path = _saved(tmp_path, edit)
    assert main([path, "--frame", "1"]) == 0
    assert main([path, "--frame", "10"]) == 1
    assert main([path]) == 1
    capfd.readouterr()


def test_main_fix_clamps_and_saves(tmp_path, capfd):
    def edit(stage):
        hair(stage).GetAttribute("hair:specular:scale").Set(-1.0)
        hair(stage).GetAttribute("hair:glints:angle").Set(200.0, 3)
        UsdGeom.Xform.Define(stage, "/World/grp").GetPrim().ApplyAPI(usdhair.SCHEMA_NAME)

    path = _saved(tmp_path, edit)
    assert main([path, "--fix", "--json"]) == 0
    report = json.loads(capfd.readouterr().out)
    assert report["findings"] == [] and report["summary"]["errors"] == 0
    assert {(f["fixer"], f["prim_path"], f["attribute"]) for f in report["fixed"]} == {
        (validate.CLAMP_FIXER, HAIR, "hair:specular:scale"),
        (validate.CLAMP_FIXER, HAIR, "hair:glints:angle"),
        (validate.REMOVE_API_FIXER, "/World/grp", None),
    }
    reopened = Usd.Stage.Open(Sdf.Layer.OpenAsAnonymous(path))
    assert hair(reopened).GetAttribute("hair:specular:scale").Get() == 0.0
    assert hair(reopened).GetAttribute("hair:glints:angle").Get(3) == 180.0
    assert main([path]) == 0
    capfd.readouterr()


@pytest.mark.parametrize(
    "name, content",
    [
        ("missing.usda", None),
        ("notes.txt", b"hello, this is not USD\n"),
        ("broken.usda", b'#usda 1.0\ndef Xform "a" {\n  float x = \n'),
        ("garbage.usda", b"garbage"),
        ("garbage.usdc", b"\x00\x01binary nonsense" * 10),
    ],
)
def test_unopenable_files_exit_2_with_one_line(tmp_path, capfd, name, content):
    path = tmp_path / name
    if content is not None:
        path.write_bytes(content)
    assert main([str(path)]) == 2
    captured = capfd.readouterr()
    assert captured.out == ""
    lines = captured.err.splitlines()
    assert len(lines) == 1, captured.err
    assert lines[0].startswith(f"error: {path}: ")
    assert "Traceback" not in captured.err


# --- the validators as a USD plugin (plugInfo.json "Validators") ----------------------

REPO = pathlib.Path(__file__).resolve().parents[1]
PLUG_INFO = REPO / "usdhair" / "schema" / "plugInfo.json"


def _plug_info_plugins() -> dict:
    text = "".join(
        line for line in PLUG_INFO.read_text().splitlines(keepends=True) if not line.lstrip().startswith("#")
    )
    return {plugin["Name"]: plugin for plugin in json.loads(text)["Plugins"]}


def test_plug_info_declares_the_validators_exactly_as_checks_does():
    plugins = _plug_info_plugins()
    plugin = plugins[validate.PLUGIN_NAME]
    assert plugin["Type"] == "python"  # USD loads it with `import usdhair`
    # Plug keys plugins by their root: the same root as the schema entry would drop one.
    assert plugin["Root"] != plugins["usdHair"]["Root"]
    declared = plugin["Info"]["Validators"]
    # USD names them "<plugin>:<entry>"; compare with CHECKS itself, field by field.
    expected = {}
    for check in validate.CHECKS:
        plugin_name, entry = check.name.split(":", 1)
        assert plugin_name == validate.PLUGIN_NAME
        expected[entry] = {
            "doc": check.doc,
            "keywords": [validate.KEYWORD],
            "schemaTypes": [] if check.is_stage_check else [check.schema_type],
            "isTimeDependent": check.time_dependent,
        }
    assert declared == expected, (
        "plugInfo.json's usdhair Validators block drifted from validate.CHECKS; the block "
        "should read:\n" + json.dumps(validate.plug_info_validators(), indent=4)
    )
    assert validate.plug_info_validators() == expected


def test_registered_metadata_equals_checks():
    registry = UsdValidation.ValidationRegistry()
    for check in validate.CHECKS:
        metadata = registry.GetOrLoadValidatorByName(check.name).GetMetadata()
        assert (
            str(metadata.name),
            metadata.doc,
            [str(k) for k in metadata.GetKeywords()],
            [str(t) for t in metadata.GetSchemaTypes()],
            metadata.isTimeDependent,
        ) == (
            check.name,
            check.doc,
            [validate.KEYWORD],
            [] if check.is_stage_check else [check.schema_type],
            check.time_dependent,
        )


_OUT_OF_LIMIT_USDA = """#usda 1.0
(
    defaultPrim = "World"
    metersPerUnit = 0.01
    upAxis = "Y"
)
def Xform "World"
{
    def BasisCurves "hair" (
        prepend apiSchemas = ["HairShadingAPI"]
    )
    {
        uniform token type = "linear"
        int[] curveVertexCounts = [2]
        point3f[] points = [(0, 0, 0), (0, 1, 0)]
        float[] widths = [0.01] (interpolation = "constant")
        float hair:specular:scale = -1
    }
    def Camera "cam" {}
    def DistantLight "sun" {}
}
"""

# Runs in a fresh interpreter: a USD tool that knows nothing of usdhair but the plugin path.
_TOOL_SCRIPT = """
import json, sys
from pxr import Usd, UsdValidation
registry = UsdValidation.ValidationRegistry()
before = [(str(m.name), m.doc, [str(k) for k in m.GetKeywords()],
           [str(t) for t in m.GetSchemaTypes()], m.isTimeDependent)
          for m in registry.GetValidatorMetadataForKeyword("usdhair")]
imported_before = "usdhair" in sys.modules
stage = Usd.Stage.Open(sys.argv[1])
errors = UsdValidation.ValidationContext(keywords=["usdhair"]).Validate(stage)
found = sorted((str(e.GetIdentifier()), str(s.GetProperty().GetPath()))
               for e in errors if str(e.GetName()) == "OutOfHardLimits" for s in e.GetSites())
fixers = [f.name for f in registry.GetOrLoadValidatorByName(
    "usdhair:ParameterLimits").GetFixers()]
print(json.dumps({"metadata": sorted(before), "imported_before": imported_before,
                  "imported_after": "usdhair" in sys.modules, "found": found,
                  "fixers": fixers}))
"""


def _run_tool(tmp_path, script, env_update):
    import os
    import subprocess
    import sys

    path = tmp_path / "out_of_limit.usda"
    path.write_text(_OUT_OF_LIMIT_USDA)
    env = {**os.environ, "PYTHONPATH": str(REPO), **env_update}
    proc = subprocess.run(
        [sys.executable, "-c", script, str(path)],
        env=env,
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr
    return json.loads(proc.stdout.strip().splitlines()[-1]), proc.stderr


def test_a_tool_with_only_the_plugin_path_finds_and_runs_the_validators(tmp_path):
    assert "import usdhair" not in _TOOL_SCRIPT
    result, stderr = _run_tool(tmp_path, _TOOL_SCRIPT, {"PXR_PLUGINPATH_NAME": str(PLUG_INFO.parent)})
    # (1) the metadata, before anything of usdhair is imported ...
    assert not result["imported_before"]
    assert result["metadata"] == sorted(
        [
            check.name,
            check.doc,
            [validate.KEYWORD],
            [] if check.is_stage_check else [check.schema_type],
            check.time_dependent,
        ]
        for check in validate.CHECKS
    )
    # (2) ... and the validation context loads the plugin and runs the implementations.
    assert result["imported_after"]
    assert result["found"] == [["usdhair:ParameterLimits.OutOfHardLimits", "/World/hair.hair:specular:scale"]]
    assert result["fixers"] == [validate.CLAMP_FIXER]
    assert "Error" not in stderr, stderr


def test_a_registry_created_before_usdhair_is_imported_still_gets_the_validators(tmp_path):
    # No plugin path: the registry exists before `import usdhair` registers the plugin, so
    # it never reads the plugInfo block; the import registers the metadata itself.
    script = (
        "from pxr import UsdValidation\nUsdValidation.ValidationRegistry()\nimport usdhair\n" + _TOOL_SCRIPT
    )
    env = {"PXR_PLUGINPATH_NAME": ""}
    result, _ = _run_tool(tmp_path, script, env)
    assert result["found"] == [["usdhair:ParameterLimits.OutOfHardLimits", "/World/hair.hair:specular:scale"]]
    assert len(result["metadata"]) == len(validate.CHECKS)
    assert result["fixers"] == [validate.CLAMP_FIXER]


# --- what the renderer refuses when it reads the stage ----------------------------------


def test_validate_reports_what_the_renderer_refuses_to_read():
    stage = make_stage()
    UsdGeom.Camera(stage.GetPrimAtPath("/World/cam")).GetFocalLengthAttr().Set(0.0)
    found = by(check_stage(stage), "usdhair:SceneReadable")
    assert [(f.severity, f.code, f.prim_path, f.attribute) for f in found] == [
        ("error", "Unrenderable", "/World/cam", "focalLength")
    ]
    # Other tooling gets it through UsdValidation too.
    context = UsdValidation.ValidationContext(keywords=["usdhair"])
    names = {str(e.GetValidator().GetMetadata().name) for e in context.Validate(stage)}
    assert "usdhair:SceneReadable" in names


def test_reader_check_stays_quiet_when_another_check_already_reports_the_error():
    stage = make_stage()
    hair(stage).GetAttribute("hair:specular:scale").Set(-3.0)  # ParameterLimits' error
    found = check_stage(stage)
    assert by(found, "usdhair:ParameterLimits") and not by(found, "usdhair:SceneReadable")
    context = UsdValidation.ValidationContext(keywords=["usdhair"])
    names = {str(e.GetValidator().GetMetadata().name) for e in context.Validate(stage)}
    assert "usdhair:ParameterLimits" in names and "usdhair:SceneReadable" not in names


def test_hair_attribute_authored_with_another_type_is_one_clear_error(tmp_path):
    path = tmp_path / "typed.usda"
    make_stage(path).Save()
    text = path.read_text().replace(
        'prepend apiSchemas = ["HairShadingAPI"]\n    )\n    {',
        'prepend apiSchemas = ["HairShadingAPI"]\n    )\n    {\n        string hair:specular:scale = "big"',
        1,
    )
    assert "string hair:specular:scale" in text
    path.write_text(text)
    found = ours(check_stage(Usd.Stage.Open(str(path))))
    assert [(f.validator, f.code, f.attribute) for f in found] == [
        ("usdhair:ParameterOverrides", "AuthoredType", "hair:specular:scale")
    ]
    assert "authored as string" in found[0].message and "validator failed" not in found[0].message


def test_curves_whose_widths_are_all_zero_warn():
    stage = make_stage()
    UsdGeom.BasisCurves(hair(stage)).GetWidthsAttr().Set([0.0])
    found = by(check_stage(stage), "usdhair:CurveTopology")
    assert [(f.severity, f.code, f.attribute) for f in found] == [("warning", "ZeroWidths", "widths")]
    UsdGeom.BasisCurves(hair(stage)).GetWidthsAttr().Set([0.01])
    assert by(check_stage(stage), "usdhair:CurveTopology") == []


def test_area_lights_of_zero_area_warn():
    stage = make_stage()
    rect = UsdLux.RectLight.Define(stage, "/World/rect")
    rect.CreateWidthAttr(0.0)
    UsdLux.SphereLight.Define(stage, "/World/point").CreateRadiusAttr(0.0)  # a point light: fine
    found = by(check_stage(stage), "usdhair:Lights")
    assert [(f.severity, f.code, f.prim_path, f.attribute) for f in found] == [
        ("warning", "ZeroAreaLight", "/World/rect", "inputs:width")
    ]
    rect.GetWidthAttr().Set(1.0)
    assert by(check_stage(stage), "usdhair:Lights") == []
