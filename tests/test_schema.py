"""The HairShadingAPI schema: registration, fallbacks, display names, limits, drift."""

import pathlib
import subprocess
import sys

import pytest

import usdhair  # registers the schema before pxr touches the registry

from pxr import Sdf, Usd, UsdGeom

REPO = pathlib.Path(__file__).resolve().parent.parent

LOBE_ATTRS = {
    "specular": ("color", "scale", "roughness", "angularOffset"),
    "subspecular": ("color", "scale", "roughness", "angularOffset"),
    "transmission": ("color", "scale", "roughness", "angularOffset", "spread"),
    "glints": ("color", "scale", "spread", "angle", "variation"),
}
ARTIST_WORDS = {
    "Specular",
    "Subspecular",
    "Transmission",
    "Glints",
    "Hair Volume Diffuse",
    "Hair Volume Transmission",
    "Multiple Scattering",
    "Model",
    "Physical",
    "Kajiya-Kay",
}


def expected_names():
    names = []
    for prefix in ("hair:", "hair:ms:"):
        for lobe, attrs in LOBE_ATTRS.items():
            names += [f"{prefix}{lobe}:{a}" for a in attrs]
    names += [
        f"hair:multipleScattering:{a}" for a in ("enable", "linked", "forwardDensity", "backwardDensity")
    ]
    names += [f"hair:volumeDiffuse:{a}" for a in ("color", "scale", "angularOffset", "roughness")]
    names += ["hair:volumeTransmission:color", "hair:volumeTransmission:scale", "hair:model"]
    return names


def definition():
    return Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(usdhair.SCHEMA_NAME)


def test_registers_in_a_fresh_process():
    code = (
        "import usdhair; from pxr import Usd, UsdGeom; s = Usd.Stage.CreateInMemory(); "
        "p = UsdGeom.BasisCurves.Define(s, '/c').GetPrim(); p.ApplyAPI('HairShadingAPI'); "
        "print(p.HasAPI('HairShadingAPI'), p.GetAttribute('hair:specular:roughness').Get())"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["True", "7.0"]


def test_late_registration_fails_loudly():
    code = "from pxr import Usd; Usd.SchemaRegistry(); import usdhair"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode != 0
    assert "did not register" in out.stderr


def test_every_public_attribute_exists_with_doc_limits_and_artist_names():
    d = definition()
    assert d is not None
    names = set(d.GetPropertyNames())
    for name in expected_names():
        assert name in names, name
    physical = [n for n in names if n.startswith("hair:physical:")]
    kajiya = [n for n in names if n.startswith("hair:kajiyaKay:")]
    assert len(physical) >= 6 and len(kajiya) >= 4
    stage = Usd.Stage.CreateInMemory()
    prim = UsdGeom.BasisCurves.Define(stage, "/c").GetPrim()
    prim.ApplyAPI(usdhair.SCHEMA_NAME)
    for name in names:
        attr = prim.GetAttribute(name)
        assert attr.Get() is not None, name
        assert len(attr.GetDocumentation()) > 20, name
        group = attr.GetDisplayGroup()
        assert all(part in ARTIST_WORDS | {"Diffuse"} for part in group.split(":")), (name, group)
        display = attr.GetDisplayName()
        assert display and not any(w in display.lower() for w in ("azimuth", "longitud")), name
        assert not any(w in attr.GetDocumentation().lower() for w in ("azimuth", "longitud")), name
        if attr.GetTypeName() in (Sdf.ValueTypeNames.Float, Sdf.ValueTypeNames.Color3f):
            assert attr.GetHardLimits().GetMinimum() is not None, name
    assert prim.GetAttribute("hair:multipleScattering:linked").Get() is True
    assert prim.GetAttribute("hair:model").Get() == "artist"
    assert list(prim.GetAttribute("hair:model").GetMetadata("allowedTokens")) == [
        "artist",
        "physical",
        "kajiyaKay",
    ]


def test_roughness_spread_and_density_limits_follow_the_issue():
    stage = Usd.Stage.CreateInMemory()
    prim = UsdGeom.BasisCurves.Define(stage, "/c").GetPrim()
    prim.ApplyAPI(usdhair.SCHEMA_NAME)
    for name in ("hair:specular:roughness", "hair:transmission:spread", "hair:glints:spread"):
        limits = prim.GetAttribute(name).GetHardLimits()
        assert (limits.GetMinimum(), limits.GetMaximum()) == (0.0, 90.0)
    for name in ("hair:multipleScattering:forwardDensity", "hair:multipleScattering:backwardDensity"):
        limits = prim.GetAttribute(name).GetHardLimits()
        assert (limits.GetMinimum(), limits.GetMaximum()) == (0.0, 1.0)
    assert prim.GetAttribute("hair:specular:scale").GetHardLimits().GetMinimum() == 0.0


def test_only_applies_to_basis_curves():
    stage = Usd.Stage.CreateInMemory()
    mesh = UsdGeom.Mesh.Define(stage, "/m").GetPrim()
    ok, why = mesh.CanApplyAPI(usdhair.SCHEMA_NAME)
    assert not ok and "BasisCurves" in why
    assert UsdGeom.BasisCurves.Define(stage, "/c").GetPrim().CanApplyAPI(usdhair.SCHEMA_NAME)


def test_full_docs_reach_the_registry():
    doc = definition().GetPropertyDefinition("hair:glints:variation").GetDocumentation()
    assert "Sadeghi et al. 2010 use 45" in doc  # not cut at "et al."


def test_generated_files_and_reference_page_match_the_source():
    pytest.importorskip("jinja2")
    out = subprocess.run(
        [sys.executable, str(REPO / "schemas" / "generate.py"), "--check"], capture_output=True, text=True
    )
    assert out.returncode == 0, out.stdout + out.stderr


def _generator():
    import importlib.util

    spec = importlib.util.spec_from_file_location("_generate", REPO / "schemas" / "generate.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_layout_columns_are_the_schema_packing():
    # What the kernels index is what the schema declares: every packed attribute's column
    # constant in usdhair.shading.layout has the schema's index, and the arrays are tiled.
    from usdhair.shading import layout
    from usdhair.usd import hair_schema

    params = hair_schema.hair_params()
    placed = 0
    for param in params.values():
        if param.array is None:
            assert param.input in layout.RESOLUTION_INPUTS.values(), param.name
            continue
        assert getattr(layout, param.column) == param.index, param.name
        assert (param.name, param.array, param.index, param.width) in layout.PACKING
        placed += 1
    assert placed == len(layout.PACKING)
    assert layout.MODEL_NAMES == params["hair:model"].tokens


@pytest.mark.parametrize(
    "old, new, message",
    [
        (
            'string column = "R_SCALE"\n                int index = 3',
            'string column = "R_SCALE"\n                int index = 4',
            "missing or doubled|is not single's",
        ),
        ('string role = "width"', 'string role = "wide"', "needs a role"),
    ],
)
def test_generator_refuses_an_inconsistent_packing(tmp_path, monkeypatch, old, new, message):
    from usdhair.usd import hair_schema

    generate = _generator()
    text = (REPO / "schemas" / "usdHair" / "schema.usda").read_text()
    assert old in text
    source = tmp_path / "schema.usda"
    source.write_text(text.replace(old, new, 1))
    monkeypatch.setattr(generate, "SOURCE", source)
    with pytest.raises(Exception, match=message) as caught:
        generate.layout_source()
    assert type(caught.value).__name__ == hair_schema.SchemaTableError.__name__
