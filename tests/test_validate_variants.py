"""``usdhair validate --all-variants`` (issue 11): every combination of the stage's variant
selections is validated through the session layer, findings prefixed by the combination."""

import json

from conftest import build_sheet_stage

from usdhair.usd.validation import main, variants

from pxr import Usd


def variant_stage(path, *, nested=False):
    """The sheet with a ``look`` variant set on the hair: ``bad`` authors a specular scale
    of -1 (out of the hard limits), ``fine`` a valid 0.5; the authored selection is
    ``fine``, so plain validate sees nothing wrong. A ``shape`` set on /World has two
    harmless variants (``nested``: ``shape`` lives inside ``look=fine`` only)."""
    stage = build_sheet_stage(path, resolution=(16, 16), n_curves=4, n_pts=4)
    hair = stage.GetPrimAtPath("/World/Hair")
    look = hair.GetVariantSets().AddVariantSet("look")
    for name, scale in (("bad", -1.0), ("fine", 0.5)):
        look.AddVariant(name)
        look.SetVariantSelection(name)
        with look.GetVariantEditContext():
            hair.GetAttribute("hair:specular:scale").Set(scale)
            if nested and name == "fine":
                shape = hair.GetVariantSets().AddVariantSet("shape")
                for option in ("long", "short"):
                    shape.AddVariant(option)
    look.SetVariantSelection("fine")
    if not nested:
        world = stage.GetPrimAtPath("/World")
        shape = world.GetVariantSets().AddVariantSet("shape")
        for option in ("long", "short"):
            shape.AddVariant(option)
        shape.SetVariantSelection("long")
    stage.Save()
    return path


def test_every_combination_is_validated_and_only_the_bad_one_fails(tmp_path, capsys):
    path = variant_stage(tmp_path / "v.usda")
    before = path.read_text()
    assert main([str(path)]) == 0  # the authored selection is fine
    capsys.readouterr()
    assert main([str(path), "--all-variants"]) == 1
    out = capsys.readouterr().out
    errors = [line for line in out.splitlines() if " error: " in line]
    assert errors and all(line.startswith("[shape=") and "look=bad]" in line for line in errors), out
    assert any("hair:specular:scale" in line and "usdhair:ParameterLimits" in line for line in errors)
    for label in (
        "[shape=long look=bad]",
        "[shape=short look=bad]",
        "[shape=long look=fine]",
        "[shape=short look=fine]",
    ):
        assert label in out
    assert "[shape=long look=fine] 0 error(s)" in out
    assert "4 variant combination(s), 2 with errors" in out.splitlines()[-1]
    assert path.read_text() == before  # the file on disk is untouched


def test_the_json_report_lists_each_combination(tmp_path, capsys):
    path = variant_stage(tmp_path / "v.usda")
    assert main([str(path), "--all-variants", "--json"]) == 1
    report = json.loads(capsys.readouterr().out)
    by_label = {c["label"]: c for c in report["combinations"]}
    assert by_label["[shape=long look=bad]"]["summary"]["errors"] >= 1
    assert by_label["[shape=short look=fine]"]["summary"]["errors"] == 0
    assert by_label["[shape=long look=bad]"]["variants"] == [
        {"prim": "/World", "set": "shape", "variant": "long"},
        {"prim": "/World/Hair", "set": "look", "variant": "bad"},
    ]
    assert report["summary"]["combinations"] == 4 and report["summary"]["failing"] == 2
    assert report["capped"] is False


def test_nested_variant_sets_are_walked_under_the_variant_that_has_them(tmp_path):
    stage = Usd.Stage.Open(str(variant_stage(tmp_path / "v.usda", nested=True)))
    labels = [variants.label(s) for s in variants.Combinations(stage)]
    assert labels == ["[look=bad]", "[look=fine shape=long]", "[look=fine shape=short]"]
    assert (
        stage.GetSessionLayer().ExportToString()
        == Usd.Stage.CreateInMemory().GetSessionLayer().ExportToString()
    )


def test_the_number_of_combinations_is_capped_and_the_report_says_so(tmp_path, capsys):
    path = variant_stage(tmp_path / "v.usda")
    code = main([str(path), "--all-variants", "--max-combinations", "2"])
    out = capsys.readouterr().out
    assert code == 1  # the two it validated are shape=long with look=bad and fine
    assert "validated the first 2 variant combinations only" in out and "at least 4" in out
    assert "[shape=short" not in out and "1 with errors" in out
    assert variants.MAX_COMBINATIONS == 64


def test_a_stage_without_variants_is_validated_once(tmp_path, capsys):
    path = tmp_path / "plain.usda"
    build_sheet_stage(path, resolution=(16, 16), n_curves=4, n_pts=4)
    assert main([str(path), "--all-variants"]) == 0
    out = capsys.readouterr().out
    assert "has no variant sets" in out and "1 variant combination(s), 0 with errors" in out


def test_all_variants_and_fix_are_refused(tmp_path, capsys):
    path = variant_stage(tmp_path / "v.usda")
    before = path.read_text()
    assert main([str(path), "--all-variants", "--fix"]) == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1
    assert path.read_text() == before
