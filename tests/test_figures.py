"""The numbers docs/components.md and docs/gallery.md quote are the numbers the figure
scripts produce now (issue 10: they had drifted 2x from the code, the pictures stale).

``docs/figures/make_all.py`` writes the pictures and, beside them, ``components.json``
and ``gallery.json``. Here every quoted number is checked against those files (a phrase
of the page, rebuilt from the file's value with the page's rounding), and one cell of the
Specular sheet is re-rendered to check the file against the current code.
"""

from __future__ import annotations

import dataclasses
import json
import pathlib
import re
import sys

import pytest

DOCS = pathlib.Path(__file__).resolve().parents[1] / "docs"
FIGURES = DOCS / "figures"

# Phrases of docs/components.md; {sheet/control/cell/number:format} is filled in from
# components.json.
COMPONENT_CLAIMS = [
    "doubles it (mean {specular/Scale/1x/mean:.4f} at 1x, {specular/Scale/2x/mean:.4f} at 2x)",
    "(height {specular/Roughness/3°/width:.0f} to {specular/Roughness/25°/width:.0f} pixels)",
    "(relative peak {specular/Roughness/3°/relative_peak:.2f}, {specular/Roughness/7°/relative_peak:.2f}, "
    "{specular/Roughness/15°/relative_peak:.2f}, {specular/Roughness/25°/relative_peak:.2f};",
    "(mean {specular/Roughness/3°/mean:.3f} at 3 degrees, {specular/Roughness/25°/mean:.3f} at 25)",
    "rises from row {specular/Angular Offset/-10°/centre:.0f} to row "
    "{specular/Angular Offset/5°/centre:.0f}, "
    "at the same brightness (relative peak {specular/Angular Offset/-10°/relative_peak:.2f} to "
    "{specular/Angular Offset/5°/relative_peak:.2f})",
    "(mean {transmission/Roughness/1.5°/mean:.3f} to {transmission/Roughness/14°/mean:.3f}), while the "
    "brightest part stays as bright (relative peak {transmission/Roughness/1.5°/relative_peak:.2f}, "
    "{transmission/Roughness/3.5°/relative_peak:.2f}, {transmission/Roughness/7°/relative_peak:.2f}, "
    "{transmission/Roughness/14°/relative_peak:.2f})",
    "whole swatch (centre row {transmission/Angular Offset/-5°/centre:.0f}), at +7.5 degrees only the crown "
    "is left (centre row {transmission/Angular Offset/7.5°/centre:.0f}; the relative peak drops to "
    "{transmission/Angular Offset/7.5°/relative_peak:.2f}",
    "(relative peak {transmission/Spread/5°/relative_peak:.2f}), at 10 degrees some "
    "({transmission/Spread/10°/relative_peak:.2f}), at 20 and 40 degrees nearly all of it "
    "({transmission/Spread/20°/relative_peak:.2f}, {transmission/Spread/40°/relative_peak:.2f})",
    "(height {subspecular/Roughness/7°/width:.0f} to {subspecular/Roughness/30°/width:.0f} pixels from 7 to "
    "30 degrees) at a constant peak (relative peak {subspecular/Roughness/7°/relative_peak:.2f} to "
    "{subspecular/Roughness/30°/relative_peak:.2f})",
    "(centre row {subspecular/Angular Offset/2.5°/centre:.0f} at 2.5 degrees, "
    "{subspecular/Angular Offset/17.5°/centre:.0f} at 17.5)",
    "keeps it above the Specular (row {subspecular/Angular Offset/7.5°/centre:.0f} against "
    "{specular/Scale/1x/centre:.0f})",
    "merge into a sheen (mean {glints/Spread/2°/mean:.4f} to {glints/Spread/24°/mean:.4f})",
    "fewer strands catch one (mean {glints/Angle/35°/mean:.4f} at 35 degrees, "
    "{glints/Angle/50°/mean:.4f} at 50)",
    "(mean {glints/Variation/0°/mean:.4f} at 0, {glints/Variation/90°/mean:.4f} at 90)",
    "(centre row {volume_diffuse/Angular Offset/-10°/centre:.0f} at -10 degrees, "
    "{volume_diffuse/Angular Offset/20°/centre:.0f} at +20), keeping its total light (mean "
    "{volume_diffuse/Angular Offset/-10°/mean:.4f} to {volume_diffuse/Angular Offset/20°/mean:.4f})",
    "bright band at the crown (peak {volume_diffuse/Roughness/0.25x/peak:.3f}), at 2x it spreads over the "
    "swatch (peak {volume_diffuse/Roughness/2x/peak:.3f}), with about the same total (mean "
    "{volume_diffuse/Roughness/0.25x/mean:.4f} to {volume_diffuse/Roughness/2x/mean:.4f})",
    "(mean {volume_transmission/Forward Density/0.2/mean:.4f} at 0.2, "
    "{volume_transmission/Forward Density/0.7/mean:.4f} at 0.7, "
    "{volume_transmission/Forward Density/0.95/mean:.4f} at 0.95)",
]
_FIELD = re.compile(r"\{([^{}:]+):([^{}]+)\}")


def _flat(text: str) -> str:
    return " ".join(text.split())


def _fill(claim: str, lookup) -> str:
    return _FIELD.sub(lambda m: format(lookup(m.group(1)), m.group(2)), claim)


@pytest.fixture(scope="module")
def components():
    return json.loads((FIGURES / "components.json").read_text())


def _component_value(numbers, key):
    sheet, control, cell, name = key.split("/")
    return numbers[sheet]["rows"][control][cell][name]


@pytest.mark.parametrize("claim", COMPONENT_CLAIMS, ids=range(len(COMPONENT_CLAIMS)))
def test_components_page_quotes_the_scripts_numbers(components, claim):
    page = _flat((DOCS / "components.md").read_text())
    expected = _flat(_fill(claim, lambda key: _component_value(components, key)))
    assert expected in page, f"docs/components.md should say: {expected}"


def test_every_bit_identity_the_page_claims_holds(components):
    lines = [line for sheet in components.values() for line in sheet["same"]]
    assert len(lines) == 8
    assert all(line.endswith(": bit-identical") for line in lines), lines


@pytest.fixture(scope="module")
def gallery():
    return json.loads((FIGURES / "gallery.json").read_text())


def test_gallery_page_quotes_the_scripts_times(gallery):
    page = (DOCS / "gallery.md").read_text()
    rows = [
        f"| {r['name']} | {r['resolution'][0]}x{r['resolution'][1]} | {r['curves']} | {r['spp']} | "
        f"{r['seconds']:.2f} | {r['sample_passes']:.2f} |"
        for r in gallery["renders"]
    ]
    assert len(rows) == 13
    for row in rows:
        assert row in page, f"docs/gallery.md should have the row: {row}"
    start, end = gallery["load_average"]
    for phrase in (
        f"Whole script: {gallery['total_seconds']:.1f} s wall time ({gallery['cpu_seconds']} s of "
        f"CPU), including a {gallery['warm_up_seconds']:.1f} s warm-up",
        f"load average {start:.1f} at the start, {end:.1f} at the end",
    ):
        assert _flat(phrase) in _flat(page), f"docs/gallery.md should say: {phrase}"


def test_the_recorded_numbers_are_what_the_code_renders_now(components):
    """The unedited look's Specular cell, rendered again: the file (and so the pictures
    written with it) must come from the current code."""
    sys.path.insert(0, str(FIGURES))
    try:
        import make_component_sheets as sheets
    finally:
        sys.path.remove(str(FIGURES))
    specular = next(sheet for sheet in sheets.SHEETS if sheet.name == "specular")
    scale = next(row for row in specular.rows if row.control == "Scale")
    cell = next(c for c in scale.cells if c[0] == "1x")
    one = dataclasses.replace(specular, rows=[dataclasses.replace(scale, cells=[cell])])
    ((_, _, measured),) = sheets.render_sheet(one)[0]
    recorded = components["specular"]["rows"]["Scale"]["1x"]
    for name in ("mean", "peak", "centre", "width"):
        assert measured[name] == pytest.approx(recorded[name], rel=1e-5), (
            f"components.json {name} is {recorded[name]}, the code renders {measured[name]}: "
            "run docs/figures/make_all.py"
        )
