"""Wedges: one stage rendered with attribute values (and variant selections) varied.

``--set ATTR=v1,v2`` gives an attribute its values (vectors as ``"r g b"``); several
``--set`` make the cartesian product, or with ``--zip`` the k-th values together. ATTR is a
property path (``/groom/hair.hair:specular:roughness``), or a name applied to ``--prim``,
or, without ``--prim``, to every prim that has it. Values and variant selections are
authored in the stage's session layer: the files on disk are never edited.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass

from usdhair.errors import UsdHairError


class WedgeError(UsdHairError):
    """A --set or --variant that cannot be applied; the message names what and where."""


@dataclass
class Setting:
    text: str  # as given, for labels and errors
    name: str  # the attribute name
    prim: str | None  # the prim path it names, or None: every prim with the attribute
    values: list  # the raw value texts


def parse_set(text: str, prim: str | None = None) -> Setting:
    attr, sep, values = text.partition("=")
    attr = attr.strip()
    if not sep or not attr:
        raise WedgeError(f"--set {text!r}: expected ATTR=v1,v2,...")
    items = [v.strip() for v in values.split(",")]
    if not items or any(not v for v in items):
        raise WedgeError(f"--set {text!r}: an empty value")
    if attr.startswith("/"):
        path, dot, name = attr.rpartition(".")
        if not dot or not name:
            raise WedgeError(f"--set {text!r}: a property path is /prim.attribute")
        return Setting(text, name, path, items)
    return Setting(text, attr, prim, items)


def parse_variant(text: str) -> tuple[str, str]:
    name, sep, selection = text.partition("=")
    if not sep or not name.strip() or not selection.strip():
        raise WedgeError(f"--variant {text!r}: expected SET=NAME")
    return name.strip(), selection.strip()


def _file(stage):
    return stage.GetRootLayer().identifier


def apply_variant(stage, variant) -> list[str]:
    """Select ``variant`` (SET, NAME) on every prim with that variant set, in the session
    layer; the prim paths changed. WedgeError when no prim has the set or the name."""
    from pxr import Usd

    set_name, selection = variant
    changed = []
    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for prim in stage.Traverse(Usd.TraverseInstanceProxies()):
            sets = prim.GetVariantSets()
            if not sets.HasVariantSet(set_name):
                continue
            vset = sets.GetVariantSet(set_name)
            names = vset.GetVariantNames()
            if selection not in names:
                raise WedgeError(
                    f"{_file(stage)}:{prim.GetPath()}: variant set {set_name!r} has no "
                    f"variant {selection!r} (it has: {', '.join(names)})"
                )
            vset.SetVariantSelection(selection)
            changed.append(str(prim.GetPath()))
    if not changed:
        raise WedgeError(f"{_file(stage)}: no prim has a variant set {set_name!r}")
    return changed


def _attributes(stage, setting):
    from pxr import Sdf

    if setting.prim is not None:
        if not Sdf.Path.IsValidPathString(setting.prim):
            raise WedgeError(f"--set {setting.text!r}: {setting.prim!r} is not a prim path")
        prim = stage.GetPrimAtPath(setting.prim)
        if not prim:
            raise WedgeError(f"{_file(stage)}:{setting.prim}: no such prim (--set {setting.text!r})")
        attr = prim.GetAttribute(setting.name)
        if not attr:
            raise WedgeError(
                f"{_file(stage)}:{setting.prim}: no attribute {setting.name!r} (--set {setting.text!r})"
            )
        return [attr]
    attrs = [prim.GetAttribute(setting.name) for prim in stage.Traverse() if prim.HasAttribute(setting.name)]
    if not attrs:
        raise WedgeError(
            f"{_file(stage)}: no prim has attribute {setting.name!r} "
            f"(--set {setting.text!r}; name one with --prim or /prim.attr)"
        )
    return attrs


def _convert(attr, text, setting):
    """``text`` as a value of ``attr``'s type (WedgeError naming the attribute if not)."""
    type_name = attr.GetTypeName()
    scalar = type_name.scalarType
    python = type(scalar.defaultValue) if scalar.defaultValue is not None else str
    where = f"{attr.GetPrim().GetPath()}.{attr.GetName()}"
    try:
        if scalar == type_name and python in (bool,):
            if text.lower() not in ("true", "false", "1", "0", "on", "off"):
                raise ValueError
            return text.lower() in ("true", "1", "on")
        if python in (int, float):
            value = python(float(text)) if python is float else int(text)
            return value
        if python is str:
            return text
        parts = [float(p) for p in text.replace("(", " ").replace(")", " ").split()]
        return python(*parts)
    except (ValueError, TypeError):
        raise WedgeError(
            f"{_file(attr.GetStage())}:{where}: {str(type_name)!r} cannot take "
            f"{text!r} (--set {setting.text!r})"
        ) from None


def plan(stage, settings, zip_values=False) -> list[list]:
    """Every wedge as ``[(attribute, value, label), ...]``; values are converted (and so
    checked) for every attribute before any rendering."""
    columns = []
    for setting in settings:
        attrs = _attributes(stage, setting)
        column = []
        for text in setting.values:
            column.append([(attr, _convert(attr, text, setting), f"{setting.name}={text}") for attr in attrs])
        columns.append(column)
    if zip_values:
        lengths = {len(c) for c in columns}
        if len(lengths) > 1:
            raise WedgeError(
                f"--zip needs the same number of values in every --set, got "
                f"{', '.join(str(len(c)) for c in columns)}"
            )
        combos = zip(*columns)
    else:
        combos = itertools.product(*columns)
    return [[edit for group in combo for edit in group] for combo in combos]


def label(wedge) -> str:
    seen = []
    for _attr, _value, text in wedge:
        if text not in seen:
            seen.append(text)
    return ", ".join(seen)


def apply(stage, wedge) -> None:
    """Author one wedge's values in the session layer (over the previous wedge's)."""
    from pxr import Usd

    with Usd.EditContext(stage, stage.GetSessionLayer()):
        for attr, value, _ in wedge:
            attr.Set(value)


def contact_sheet(path, tiles, labels, *, columns=None, label_height=18):
    """Write a PNG of the tiles ((H, W, 3) display values in [0, 1]) in a grid, each with
    its label underneath (drawn with OpenImageIO; a machine without a font gets the grid
    and a warning). Returns a warning or None."""
    import math

    import numpy as np
    import OpenImageIO as oiio

    from usdhair.rendering import output, publish

    n = len(tiles)
    columns = columns or max(1, math.ceil(math.sqrt(n)))
    rows = math.ceil(n / columns)
    h, w = tiles[0].shape[:2]
    cell_h = h + label_height
    sheet = oiio.ImageBuf(oiio.ImageSpec(columns * w, rows * cell_h, 3, oiio.FLOAT))
    warning = None
    for k, (tile, text) in enumerate(zip(tiles, labels)):
        x, y = (k % columns) * w, (k // columns) * cell_h
        sheet.set_pixels(oiio.ROI(x, x + w, y, y + h, 0, 1, 0, 3), np.ascontiguousarray(tile, np.float32))
        size = max(8, label_height - 6)
        if not oiio.ImageBufAlgo.render_text(
            sheet, x + 3, y + h + size, text, size, textcolor=(1.0, 1.0, 1.0)
        ):
            warning = f"{path}: labels not drawn ({sheet.geterror() or 'no font'})"
    file = output.display_file(path, sheet.get_pixels(oiio.FLOAT))
    publish.write_file(file.target, file.write, suffix=file.suffix, verify=file.verify)
    return warning
