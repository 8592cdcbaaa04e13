"""Generate (or check) the registered schema files from ``schemas/usdHair/schema.usda``.

    python schemas/generate.py            # regenerate usdhair/schema/{plugInfo.json,generatedSchema.usda},
                                          # usdhair/shading/layout.py and docs/schema.md
    python schemas/generate.py --check    # exit 1 when any of them drifted from the source

It lives outside the package so that it never imports usdhair (whose import registers the very
files this script writes); it loads the one schema reader, usdhair/usd/hair_schema.py (which
imports nothing of usdhair), by path.

usdGenSchema (shipped inside usd-core, needs jinja2) does the work; two fixes follow it:
- plugInfo.json keeps ``@PLUG_INFO_...@`` placeholders meant for a CMake install; a codeless
  resource plugin needs ``Root``/``ResourcePath`` of ``.`` and an empty ``LibraryPath``;
- usd-core 26.11 keeps only the first sentence of each ``doc`` (as ``userDocBrief``), cutting at
  abbreviations such as "et al."; the full doc is copied back so ``GetDocumentation()`` is complete,
  and so is each attribute's ``usdhair`` customData (role, unit, packing), which it drops.

usdhair/shading/layout.py, the packed column constants the kernels use and the table that says
where the reader packs each attribute, is written from the same customData (docs/schema.md,
"Packing").

plugInfo.json also holds plugin entries usdGenSchema knows nothing of: the ``"Type": "python"``
plugin ``usdhair`` whose ``Info.Validators`` declares the validators (docs/validation.md). They
are kept as committed, after the generated schema entry; tests/test_validate.py checks that
block against ``usdhair.usd.validation.CHECKS``.
"""

from __future__ import annotations

import argparse
import importlib.util
import inspect
import json
import pathlib
import subprocess
import sys
import tempfile

REPO_ROOT = pathlib.Path(__file__).resolve().parent.parent
SOURCE = REPO_ROOT / "schemas" / "usdHair" / "schema.usda"
OUTPUT_DIR = REPO_ROOT / "usdhair" / "schema"
GENERATED = ("plugInfo.json", "generatedSchema.usda")
DOCS_PAGE = REPO_ROOT / "docs" / "schema.md"
LAYOUT = REPO_ROOT / "usdhair" / "shading" / "layout.py"
READER = REPO_ROOT / "usdhair" / "usd" / "hair_schema.py"

_PLACEHOLDERS = {
    '"@PLUG_INFO_LIBRARY_PATH@"': '""',
    '"@PLUG_INFO_RESOURCE_PATH@"': '"."',
    '"@PLUG_INFO_ROOT@"': '"."',
}


def _copy_full_docs(source: pathlib.Path, generated: pathlib.Path) -> None:
    from pxr import Sdf

    src = Sdf.Layer.FindOrOpen(str(source))
    gen = Sdf.Layer.FindOrOpen(str(generated))
    for prim_spec in gen.rootPrims:
        src_prim = src.GetPrimAtPath(prim_spec.path)
        if src_prim is None:
            continue
        if src_prim.documentation:
            prim_spec.documentation = src_prim.documentation
        for attr_spec in prim_spec.properties:
            src_attr = src_prim.properties.get(attr_spec.name)
            if src_attr is not None and src_attr.documentation:
                attr_spec.documentation = src_attr.documentation
                attr_spec.customData = {**attr_spec.customData, "userDocBrief": src_attr.documentation}
            if src_attr is not None and "usdhair" in src_attr.customData:
                attr_spec.SetInfo(
                    "customData", {**attr_spec.customData, "usdhair": src_attr.customData["usdhair"]}
                )
    gen.Save()


def _split_plug_info(text: str) -> tuple[str, dict]:
    """(leading '#' comment lines, parsed JSON) of a plugInfo.json text."""
    lines = text.splitlines(keepends=True)
    header = "".join(line for line in lines if line.lstrip().startswith("#"))
    body = "".join(line for line in lines if not line.lstrip().startswith("#"))
    return header, json.loads(body)


def _library_name() -> str:
    """The schema's libraryName: the Name usdGenSchema gives its plugin entry."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(SOURCE))  # held: a spec does not keep its layer alive
    return layer.GetPrimAtPath("/GLOBAL").customData["libraryName"]


def _extra_plugins() -> list[dict]:
    """The committed plugInfo.json's entries that are not usdGenSchema's schema entry."""
    committed = OUTPUT_DIR / "plugInfo.json"
    if not committed.exists():
        return []
    plugins = _split_plug_info(committed.read_text())[1].get("Plugins", [])
    return [plugin for plugin in plugins if plugin.get("Name") != _library_name()]


def generate(out_dir: pathlib.Path) -> None:
    """Run usdGenSchema on the source into ``out_dir`` and apply the fixes above."""
    extras = _extra_plugins()  # read first: usdGenSchema rewrites the file in place
    out_dir.mkdir(parents=True, exist_ok=True)
    cmd = [sys.executable, "-m", "pxr.Usd.usdGenSchema", str(SOURCE), str(out_dir)]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"usdGenSchema failed on {SOURCE}:\n{proc.stdout}\n{proc.stderr}")
    plug = out_dir / "plugInfo.json"
    text = plug.read_text()
    for old, new in _PLACEHOLDERS.items():
        text = text.replace(old, new)
    # usdGenSchema keeps other entries of an existing file but forces them to "resource";
    # put the committed ones back as they were. Same layout as usdGenSchema's own dump.
    header, info = _split_plug_info(text)
    info["Plugins"] = [
        plugin for plugin in info.get("Plugins", []) if plugin.get("Name") == _library_name()
    ] + extras
    plug.write_text(
        header
        + json.dumps(info, indent=4, sort_keys=True, separators=(", ", ": "))
        + text[len(text.rstrip()) :]
    )
    _copy_full_docs(SOURCE, out_dir / "generatedSchema.usda")


def _format_value(value) -> str:
    if isinstance(value, bool):
        return "on" if value else "off"
    if hasattr(value, "__len__") and not isinstance(value, str):
        return "(" + ", ".join(f"{float(v):g}" for v in value) + ")"
    if isinstance(value, float):
        return f"{value:g}"
    return str(value)


def _format_range(limits: dict) -> str:
    if not limits:
        return ""
    lo, hi = limits.get("minimum"), limits.get("maximum")
    lo = "−∞" if lo is None else _format_value(lo)
    hi = "∞" if hi is None else _format_value(hi)
    return f"[{lo}, {hi}]"


def schema_reference() -> str:
    """The markdown reference page, made from the schema source alone."""
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(SOURCE))
    prim = layer.GetPrimAtPath("/HairShadingAPI")
    lines = [
        "# HairShadingAPI reference",
        "",
        "Generated by `python schemas/generate.py` from `schemas/usdHair/schema.usda`; do not",
        "edit by hand (a test fails when this page is stale).",
        "",
        inspect.cleandoc(prim.documentation),
        "",
        "Applies to `BasisCurves` only. Angles are in degrees. Every attribute can be overridden",
        "per strand by a primvar of the same name (`primvars:` prefix) with `constant` or",
        "`uniform` interpolation. Hard limits are enforced by `usdhair validate`; soft limits",
        "are the range a slider should offer. Every number has a finite hard range (colors up to",
        "100, scales up to 1000, ...), so no look validation accepts overflows the float32 shading",
        "kernels (tests/test_finite_looks.py shades random looks over the whole range).",
        "",
    ]
    groups: dict[str, list] = {}
    for attr in prim.properties:
        groups.setdefault(attr.GetInfo("displayGroup") or "General", []).append(attr)
    for group, attrs in groups.items():
        lines += [
            f"## {group.replace(':', ' › ')}",
            "",
            "| Attribute | Display name | Type | Fallback | Hard range | Soft range | Description |",
            "|---|---|---|---|---|---|---|",
        ]
        for attr in attrs:
            limits = attr.GetInfo("limits") if attr.HasInfo("limits") else {}
            tokens = list(attr.GetInfo("allowedTokens")) if attr.HasInfo("allowedTokens") else []
            doc = attr.documentation.replace("|", "\\|").replace("\n", " ")
            if tokens:
                doc += " One of: " + ", ".join(f"`{t}`" for t in tokens) + "."
            lines.append(
                f"| `{attr.name}` | {attr.GetInfo('displayName')} | {attr.typeName} | "
                f"{_format_value(attr.default)} | {_format_range(limits.get('hard', {}))} | "
                f"{_format_range(limits.get('soft', {}))} | {doc} |"
            )
        lines.append("")
    lines += _packing_reference(layer)
    return "\n".join(lines)


def _packing_reference(layer) -> list[str]:
    """The "Packing" section: each attribute's usdhair customData, as the renderer uses it."""
    params = _reader().params_from_layer(layer)
    lines = [
        "## Packing",
        "",
        "Each attribute's `customData` dictionary `usdhair` says how the renderer uses it; the",
        "packed column constants (`usdhair/shading/layout.py`) and the reader's table are",
        "generated from it, and the reader and the validators read it through",
        "`usdhair/usd/hair_schema.py`:",
        "",
        "- `role`: `color` (three columns), `width` (a lobe width: 0 would be a delta lobe, which",
        "  `usdhair validate` refuses), `angle`, `amount`, `switch` (bool) or `choice` (token);",
        "- `unit`: `degrees` (packed in radians); absent for unitless values;",
        "- `array`, `column`, `index`: the packed array, the column constant and its first column;",
        "- `input`: instead of a column, the resolution step the value feeds (the link, the model,",
        "  the physical absorption).",
        "",
        "| Attribute | Role | Unit | Packed as |",
        "|---|---|---|---|",
    ]
    for param in params.values():
        packed = f"`{param.array}[{param.column}]`" if param.array is not None else f"input `{param.input}`"
        lines.append(f"| `{param.name}` | {param.role} | {param.unit or '—'} | {packed} |")
    lines.append("")
    return lines


def _reader():
    """usdhair/usd/hair_schema.py, loaded by path (importing usdhair would register the plugin)."""
    spec = importlib.util.spec_from_file_location("_usdhair_hair_schema", READER)
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up
    spec.loader.exec_module(module)
    return module


def _upper_snake(word: str) -> str:
    return "".join("_" + c if c.isupper() else c.upper() for c in word).lstrip("_")


_LAYOUT_DOC = '''"""Column layout of the packed per-curve parameter arrays.

Generated by ``python schemas/generate.py`` from ``schemas/usdHair/schema.usda`` (each
attribute's ``usdhair`` customData: docs/schema.md, "Packing"); do not edit by hand (a test
fails when it is stale).

Scene extraction (``usdhair.usd.params``) resolves every artist parameter of every curve
into flat ``float32`` arrays, one row per curve; the shading kernels read them by the
column indices below and know nothing of USD. Angles are stored in **radians** here
(the schema authors degrees), colors as three consecutive columns.

Arrays a ``Scene`` carries (``n`` = number of curves in the whole scene), and
``model`` (n,) int32, one of the MODEL_* codes:
'''


def layout_source() -> str:
    """The text of usdhair/shading/layout.py, made from the schema source alone."""
    from pxr import Sdf

    reader = _reader()
    layer = Sdf.Layer.FindOrOpen(str(SOURCE))
    params = reader.params_from_layer(layer)
    table = reader.array_table(layer)
    arrays, derived = table["arrays"], table["derived"]

    def layout_of(array):
        if array not in arrays:
            raise reader.SchemaTableError(f"array {array!r} is not declared in the class customData")
        return arrays[array].get("layout", array)

    # (layout array) -> {index: (constant, width, comment)}
    arrays = dict(sorted(arrays.items(), key=lambda item: int(item[1]["order"])))
    columns: dict[str, dict[int, tuple]] = {name: {} for name in arrays if layout_of(name) == name}
    shared: dict[str, list] = {}
    for param in params.values():
        if param.array is None:
            continue
        comment = param.name + (", radians" if param.degrees else "")
        entry = (param.column, param.width, comment)
        if layout_of(param.array) != param.array:
            shared.setdefault(layout_of(param.array), []).append((param.index, entry))
            continue
        columns[param.array][param.index] = entry
    for name, spec in derived.items():
        width = 3 if spec.get("role") == "color" else 1
        columns[spec["array"]][int(spec["index"])] = (name, width, spec.get("doc", ""))
    for layout, copies in shared.items():  # the copies must use the columns of their layout
        for index, (column, width, _) in copies:
            own = columns[layout].get(index)
            if own is None or own[:2] != (column, width):
                raise reader.SchemaTableError(f"column {column} at {index} is not {layout}'s")

    lines = [_LAYOUT_DOC]
    for array, spec in arrays.items():
        size = arrays[layout_of(array)].get("prefix", "").upper()
        lines.append(f"- ``{array}`` (n, {size}_SIZE): {spec['doc']}")
    lines[-1] += '\n"""\n'
    model = params["hair:model"]
    lines += [f"MODEL_{_upper_snake(token)} = {i}" for i, token in enumerate(model.tokens)]
    lines.append(f"MODEL_NAMES = {tuple(model.tokens)!r}")
    sizes = {}
    for array in columns:
        prefix = arrays[array]["prefix"]
        lines += ["", f"# --- {array}: {arrays[array]['doc']}"]
        at = 0
        for index in sorted(columns[array]):
            column, width, comment = columns[array][index]
            if index != at:
                raise reader.SchemaTableError(f"{array}: column {at} is missing or doubled ({column})")
            span = f" ({index}..{index + width - 1})" if width > 1 else ""
            lines.append(f"{column} = {index}  # {comment}{span}")
            at += width
        sizes[array] = f"{prefix}_SIZE"
        lines.append(f"{prefix}_SIZE = {at}")
    lines += [
        "",
        "# Where the reader packs each attribute: (attribute, array, first column, width).",
        "PACKING = (",
    ]
    for param in params.values():
        if param.array is not None:
            lines.append(f"    ({param.name!r}, {param.array!r}, {param.column}, {param.width}),")
    lines += [
        ")",
        "",
        "# Attributes that feed a resolution step instead of a column: attribute -> input.",
        "RESOLUTION_INPUTS = {",
    ]
    lines += [f"    {p.name!r}: {p.input!r}," for p in params.values() if p.input is not None]
    lines += ["}", "", "ARRAY_SIZES = {"]
    lines += [f"    {array!r}: {sizes[layout_of(array)]}," for array in arrays]
    lines += [
        "}",
        "",
        "# docs/model.md: widths below 0.5 degrees act as 0.5 degrees (the soft minimum of the",
        "# roughness attributes).",
        "ROUGHNESS_FLOOR = 0.5 * 3.141592653589793 / 180.0",
        "",
    ]
    return "\n".join(lines)


def drift() -> list[str]:
    """Names of generated files whose committed content differs from a fresh generation."""
    with tempfile.TemporaryDirectory() as tmp:
        tmp_dir = pathlib.Path(tmp)
        generate(tmp_dir)
        stale = [
            name for name in GENERATED if (tmp_dir / name).read_text() != (OUTPUT_DIR / name).read_text()
        ]
    if not DOCS_PAGE.exists() or DOCS_PAGE.read_text() != schema_reference():
        stale.append(str(DOCS_PAGE.relative_to(REPO_ROOT)))
    if not LAYOUT.exists() or LAYOUT.read_text() != layout_source():
        stale.append(str(LAYOUT.relative_to(REPO_ROOT)))
    return stale


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(prog="python schemas/generate.py", description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="fail when the committed files drifted")
    args = parser.parse_args(argv)
    if args.check:
        stale = drift()
        if stale:
            print(
                f"usdhair: generated schema files are stale: {', '.join(stale)}; "
                f"run python schemas/generate.py",
                file=sys.stderr,
            )
            return 1
        print("usdhair: generated schema files match schemas/usdHair/schema.usda")
        return 0
    generate(OUTPUT_DIR)
    DOCS_PAGE.parent.mkdir(exist_ok=True)
    DOCS_PAGE.write_text(schema_reference())
    LAYOUT.write_text(layout_source())
    print(f"usdhair: wrote {', '.join(GENERATED)} to {OUTPUT_DIR}, {DOCS_PAGE} and {LAYOUT}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
