"""Render one sheet per shading component for docs/components.md.

    .venv/bin/python docs/figures/make_component_sheets.py [--only specular,glints]

Like figures 9-11 of Sadeghi et al. 2010 ("An Artist Friendly Hair Shading System"),
each sheet has one row per artist control of one component (Specular, Transmission,
Subspecular, Glints, Hair Volume Diffuse, Hair Volume Transmission) and four settings
of that control per row, everything else at the look's values (the "brown" look of
``usdhair.groom.LOOKS``). Each cell shows the beauty and, under it, the component's own
AOV, brightened by the factor in the sheet's title (the same for every cell, so cells
stay comparable); a row marked ``show_aov=False`` shows the beauty only.

The subject is a small swatch (``swatch_strands``, a few hundred strands), lit by one
distant key chosen to show the component (a back light for the two transmission
components) and a dim dome. One ``RenderSession`` per sheet re-shades after each edit
without rebuilding the geometry; every cell starts from the unedited look.

For each cell the script prints measurements of the component's AOV and writes them to
``components.json`` beside it (docs/components.md quotes them; tests/test_figures.py
checks every quoted number against that file and re-renders one cell to check the file
against the code):

- ``Peak``: 99.5th percentile of the AOV luminance over the hair's pixels;
- ``Relative peak``: for width and offset controls, the same against a render whose lobe
  is flat (see ``Row``): about 1 means the brightest part of the highlight kept its
  brightness;
- ``Mean``: mean AOV luminance over the whole tile (the component's total light);
- ``Centre`` / ``Height``: luminance-weighted mean and standard deviation of the pixel
  row (0 = top of the tile): where the highlight sits on the hair and how tall it is;
- then the bit-identity claims of a row (``Row.same``), e.g. for linked/unlinked.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import sys
import time
from dataclasses import dataclass, field

import numpy as np

sys.path.insert(0, str(pathlib.Path(__file__).resolve().parent))
from make_gallery import OUT, grid, label, over_background, save_png, to_display  # noqa: E402

from usdhair import groom  # noqa: E402
from usdhair.rendering.options import RenderOptions  # noqa: E402
from usdhair.rendering.session import RenderSession  # noqa: E402

from pxr import Gf, Sdf, Usd, UsdGeom  # noqa: E402

HAIR = "/World/Hair"
KEY = "/World/Lights/Key"
STRANDS = 400
TILE = 120
SPP = 16
LOOK = groom.LOOKS["brown"]  # the look of the look-dev groom
REC709_LUMA = np.array([0.2126, 0.7152, 0.0722], np.float32)


# --------------------------------------------------------------------------- sheet description


@dataclass
class Row:
    """One control: its artist name and, per cell, a label and the attribute edits.

    ``flat``: edits that make the component's lobe flat (its width at the hard limit,
    90 degrees) for this control. When given, the row is also rendered once that way,
    and each cell's ``relative peak`` is its brightest pixel relative to that render:
    about 1 whenever the lobe's peak lands somewhere on the hair, since a unit-height
    lobe is never brighter than a flat one and equals it at its centre.
    ``same``: claims checked (and printed) after rendering, e.g. that unlinking leaves
    the multiple scattering untouched."""

    control: str
    cells: list[tuple[str, dict[str, object]]]
    flat: dict[str, object] | None = None
    show_aov: bool = True  # False: beauty only (it shows the change plainly)
    same: tuple = ()  # (cell, other cell, AOVs) that must be bit-identical


@dataclass
class Sheet:
    name: str  # file name: components_<name>.png
    title: str  # artist name of the component
    aov: str  # the component's AOV layer
    light: tuple[float, float, float]  # direction from the subject toward the key light
    rows: list[Row]
    aov_gain: float = 1.0
    edits: dict[str, object] = field(default_factory=dict)  # applied to every cell


def sweep(
    control: str, attribute: str, values, fmt: str = "{:g}", flat: str | None = None, same: tuple = ()
) -> Row:
    """A row that sets ``attribute`` to each of ``values``; ``flat`` names the width
    attribute whose hard limit makes the reference render (see ``Row``)."""
    return Row(
        control, [(fmt.format(v), {attribute: v}) for v in values], {flat: 90.0} if flat else None, same=same
    )


def relative(control: str, attribute: str, factors, fmt: str = "{:g}x", show_aov: bool = True) -> Row:
    """A row that multiplies the look's value of ``attribute`` by each factor."""
    base = LOOK[attribute][1]
    return Row(control, [(fmt.format(f), {attribute: f * base}) for f in factors], show_aov=show_aov)


def colors(control: str, attribute: str, named, same: tuple = ()) -> Row:
    return Row(control, [(name, {attribute: rgb}) for name, rgb in named], same=same)


def ms_copy() -> dict[str, object]:
    """Edits that unlink multiple scattering and give its set the look's own values
    (unlinking copies nothing; an artist copies the values by hand)."""
    edits = {"hair:multipleScattering:linked": False}
    for name, (_, value) in LOOK.items():
        for lobe in ("specular", "transmission", "subspecular", "glints"):
            if name.startswith(f"hair:{lobe}:"):
                edits["hair:ms:" + name[len("hair:") :]] = value
    return edits


BLUE = (0.25, 0.45, 0.95)
SINGLE = ("specular", "transmission", "subspecular", "glints")
ALL_LAYERS = ("beauty",) + SINGLE + ("volumeDiffuse", "volumeTransmission")
# Decoupling: editing one single-scattering component leaves the other three untouched.
OTHER_SINGLE = {name: tuple(n for n in SINGLE if n != name) for name in SINGLE}
HAIR_COLORS = [
    ("look", LOOK["hair:subspecular:color"][1]),
    ("blond", (0.85, 0.66, 0.40)),
    ("red", (0.60, 0.14, 0.06)),
    ("grey", (0.35, 0.35, 0.35)),
]
VOLUME_COLORS = [
    ("white", (1.0, 1.0, 1.0)),
    ("warm", (1.0, 0.6, 0.35)),
    ("cool", (0.5, 0.7, 1.0)),
    ("grey", (0.4, 0.4, 0.4)),
]

# Key directions (toward the light; camera on +Z looking at the swatch, +Y up).
# FRONT_KEY: 44 degrees above the camera and 29 degrees to its right. The highlights then
# sit as bands on the crown, clear of the hanging hair, and the azimuth between light and
# camera lets the glints appear.
FRONT_KEY = (0.5, 1.0, 0.9)
# BACK_KEY: behind the swatch, 17 degrees to the right and 6 above the camera's line of
# sight, so the transmitted glow changes across the swatch instead of saturating it.
BACK_KEY = (0.3, 0.1, -1.0)

SHEETS = [
    Sheet(
        "specular",
        "Specular",
        "specular",
        FRONT_KEY,
        aov_gain=2.0,
        rows=[
            relative("Scale", "hair:specular:scale", (0.0, 0.5, 1.0, 2.0)),
            sweep(
                "Roughness",
                "hair:specular:roughness",
                (3.0, 7.0, 15.0, 25.0),
                "{:g}°",
                flat="hair:specular:roughness",
                same=((0, 3, OTHER_SINGLE["specular"]),),
            ),
            sweep(
                "Angular Offset",
                "hair:specular:angularOffset",
                (-10.0, -5.0, 0.0, 5.0),
                "{:g}°",
                flat="hair:specular:roughness",
            ),
        ],
    ),
    Sheet(
        "transmission",
        "Transmission",
        "transmission",
        BACK_KEY,
        aov_gain=1.0,
        rows=[
            # Beauty only: back-lit, Transmission is most of the picture (and the sheet
            # stays under 400 KB).
            relative("Scale", "hair:transmission:scale", (0.0, 0.5, 1.0, 2.0), show_aov=False),
            sweep(
                "Roughness",
                "hair:transmission:roughness",
                (1.5, 3.5, 7.0, 14.0),
                "{:g}°",
                flat="hair:transmission:roughness",
            ),
            sweep(
                "Angular Offset",
                "hair:transmission:angularOffset",
                (-5.0, 0.0, 2.5, 7.5),
                "{:g}°",
                flat="hair:transmission:roughness",
            ),
            sweep(
                "Spread",
                "hair:transmission:spread",
                (5.0, 10.0, 20.0, 40.0),
                "{:g}°",
                flat="hair:transmission:spread",
                same=((0, 3, OTHER_SINGLE["transmission"]),),
            ),
        ],
    ),
    Sheet(
        "subspecular",
        "Subspecular",
        "subspecular",
        FRONT_KEY,
        aov_gain=3.0,
        rows=[
            colors(
                "Color", "hair:subspecular:color", HAIR_COLORS, same=((0, 2, OTHER_SINGLE["subspecular"]),)
            ),
            relative("Scale", "hair:subspecular:scale", (0.0, 0.5, 1.0, 2.0)),
            sweep(
                "Roughness",
                "hair:subspecular:roughness",
                (7.0, 14.0, 21.0, 30.0),
                "{:g}°",
                flat="hair:subspecular:roughness",
            ),
            sweep(
                "Angular Offset",
                "hair:subspecular:angularOffset",
                (2.5, 7.5, 12.5, 17.5),
                "{:g}°",
                flat="hair:subspecular:roughness",
            ),
        ],
    ),
    Sheet(
        "glints",
        "Glints",
        "glints",
        FRONT_KEY,
        aov_gain=2.0,
        rows=[
            sweep("Scale", "hair:glints:scale", (0.0, 0.2, 0.4, 0.8), same=((0, 3, OTHER_SINGLE["glints"]),)),
            sweep("Spread", "hair:glints:spread", (2.0, 6.0, 12.0, 24.0), "{:g}°", flat="hair:glints:spread"),
            sweep("Angle", "hair:glints:angle", (15.0, 25.0, 35.0, 50.0), "{:g}°"),
            sweep("Variation", "hair:glints:variation", (0.0, 15.0, 45.0, 90.0), "{:g}°"),
        ],
    ),
    Sheet(
        "volume_diffuse",
        "Hair Volume Diffuse",
        "volumeDiffuse",
        FRONT_KEY,
        aov_gain=4.0,
        rows=[
            sweep(
                "Scale",
                "hair:volumeDiffuse:scale",
                (0.0, 0.5, 1.0, 2.0),
                same=((0, 3, SINGLE + ("volumeTransmission",)),),
            ),
            colors("Color", "hair:volumeDiffuse:color", VOLUME_COLORS),
            sweep("Angular Offset", "hair:volumeDiffuse:angularOffset", (-10.0, 0.0, 10.0, 20.0), "{:g}°"),
            sweep("Roughness", "hair:volumeDiffuse:roughness", (0.25, 0.5, 1.0, 2.0), "{:g}x"),
        ],
    ),
    Sheet(
        "volume_transmission",
        "Hair Volume Transmission",
        "volumeTransmission",
        BACK_KEY,
        aov_gain=2.0,
        rows=[
            sweep(
                "Scale",
                "hair:volumeTransmission:scale",
                (0.0, 0.5, 1.0, 2.0),
                same=((0, 3, SINGLE + ("volumeDiffuse",)),),
            ),
            colors("Color", "hair:volumeTransmission:color", VOLUME_COLORS),
            sweep("Forward Density", "hair:multipleScattering:forwardDensity", (0.2, 0.45, 0.7, 0.95)),
            Row(
                "Linked",
                [
                    ("linked", {}),
                    ("linked, blue TT", {"hair:transmission:color": BLUE}),
                    ("unlinked copy", ms_copy()),
                    ("unlinked, blue TT", {**ms_copy(), "hair:transmission:color": BLUE}),
                ],
                same=((2, 0, ALL_LAYERS), (3, 0, ("volumeDiffuse", "volumeTransmission"))),
            ),
        ],
    ),
]


# --------------------------------------------------------------------------- stage and rendering

# The subject: a swatch of hair combed straight down over the back of an invisible,
# head-sized sphere and hanging free below it, seen from behind. Its strands follow the
# sphere's meridians, so their tilt toward the camera changes smoothly from the crown
# (tilted 80-90 degrees) to the hanging part (vertical): a highlight shows as a band
# across the swatch at the tilt its lobe prefers, the way it sits on a combed head. (The
# procedural grooms in usdhair.groom are messier, which spreads every highlight over
# the whole head at this size.) No head mesh: it would hide the back-lit hair.
SWATCH_RADIUS = 9.0  # cm, the head of usdhair.groom
SWATCH_AZIMUTH = 55.0  # degrees either side of the camera
SWATCH_HANG = (10.0, 13.0)  # cm of free hair below the equator
SWATCH_WIDTHS = (0.07, 0.03)  # cm, root and tip (the groom's straight preset)


def swatch_strands(count: int, seed: int = 0, arc_points: int = 18, hang_points: int = 6) -> groom.Strands:
    """B-spline control points and widths of the swatch (numpy, vectorized)."""
    rng = np.random.default_rng(seed)
    azimuth = np.radians(rng.uniform(-SWATCH_AZIMUTH, SWATCH_AZIMUTH, (count, 1)))
    root_polar = np.radians(rng.uniform(3.0, 15.0, (count, 1)))
    radius = SWATCH_RADIUS + rng.uniform(0.0, 0.4, (count, 1))  # a few layers deep
    polar = root_polar + (np.pi / 2 - root_polar) * np.linspace(0.0, 1.0, arc_points)
    arc = np.stack(
        [
            radius * np.sin(polar) * np.sin(azimuth),
            radius * np.cos(polar),
            radius * np.sin(polar) * np.cos(azimuth),
        ],
        axis=-1,
    )
    drop = rng.uniform(*SWATCH_HANG, (count, 1)) * np.linspace(0.0, 1.0, hang_points + 1)[1:]
    hang = arc[:, -1:, :] + drop[..., None] * np.array([0.0, -1.0, 0.0])
    points = np.concatenate([arc, hang], axis=1)
    # A little disorder toward the tips, as combed hair has.
    t = np.linspace(0.0, 1.0, points.shape[1])[None, :, None]
    points += 0.08 * t**2 * rng.standard_normal(points.shape)
    widths = SWATCH_WIDTHS[0] + (SWATCH_WIDTHS[1] - SWATCH_WIDTHS[0]) * t[..., 0]
    widths = np.broadcast_to(widths, points.shape[:2])
    return groom.Strands(points=points.astype(np.float32), widths=widths.astype(np.float32))


def build_stage(light_direction, strands: int = STRANDS):
    """The swatch with the brown look, one distant key and a dim dome."""
    stage = Usd.Stage.CreateInMemory()
    UsdGeom.SetStageUpAxis(stage, UsdGeom.Tokens.y)
    UsdGeom.SetStageMetersPerUnit(stage, groom.METERS_PER_UNIT)
    stage.SetDefaultPrim(UsdGeom.Xform.Define(stage, "/World").GetPrim())
    hair = groom.define_curves(stage, HAIR, swatch_strands(strands), LOOK)
    groom.define_camera(stage, "/World/Camera", hair.GetPrim())
    UsdGeom.Xform.Define(stage, "/World/Lights")
    groom.define_distant_light(stage, KEY, light_direction, intensity=3.0)
    groom.define_dome(stage, color=(0.03, 0.03, 0.035))  # the look-dev scene's dome
    groom.define_render_settings(stage, "/World/Camera", "components.exr", (TILE, TILE))
    return stage


def set_value(prim, name: str, value) -> None:
    attr = prim.GetAttribute(name)
    if not attr.IsValid():
        raise KeyError(f"{prim.GetPath()} has no attribute {name}")
    type_name = attr.GetTypeName()
    attr.Set(Gf.Vec3f(*value) if type_name == Sdf.ValueTypeNames.Color3f else value)


def luminance(image: np.ndarray) -> np.ndarray:
    return image[..., :3] @ REC709_LUMA


def measure(images, aov: str, flat=None) -> dict[str, float]:
    """The numbers described in the module docstring, for one cell."""
    luma = luminance(images[aov])
    covered = images["beauty"][..., 3] > 0.5
    total = float(luma.sum())
    rows = np.arange(luma.shape[0], dtype=np.float64)[:, None]
    if total > 0.0:
        centre = float((luma * rows).sum() / total)
        width = float(np.sqrt((luma * (rows - centre) ** 2).sum() / total))
    else:
        centre = width = float("nan")
    relative_peak = float("nan")
    if flat is not None:
        # Only pixels the flat lobe lights well: elsewhere the ratio is noise over noise.
        reference = luminance(flat[aov])
        lit = reference > 0.25 * reference.max()
        if lit.any():
            relative_peak = float(np.percentile(luma[lit] / reference[lit], 99.5))
    return {
        "peak": float(np.percentile(luma[covered], 99.5)) if covered.any() else 0.0,
        "relative_peak": relative_peak,
        "mean": float(luma.mean()),
        "centre": centre,
        "width": width,
        "nonfinite": int(sum(np.count_nonzero(~np.isfinite(v)) for v in images.values())),
    }


class Editor:
    """Applies a cell's edits to the hair prim and puts the look's values back after."""

    def __init__(self, prim):
        self.prim = prim
        self.originals = {}

    def apply(self, edits) -> None:
        for name in edits:
            attr = self.prim.GetAttribute(name)
            # None: not authored in the look (e.g. the hair:ms:* copy); cleared again after.
            self.originals.setdefault(name, attr.Get() if attr.HasAuthoredValue() else None)
        for name, value in edits.items():
            set_value(self.prim, name, value)

    def restore(self, edits) -> None:
        for name in edits:
            attr = self.prim.GetAttribute(name)
            if self.originals[name] is None:
                attr.Clear()
            else:
                attr.Set(self.originals[name])


def render_sheet(sheet: Sheet):
    """Render every cell of ``sheet``; returns per row [(label, images, measurements)]."""
    stage = build_stage(sheet.light)
    editor = Editor(stage.GetPrimAtPath(HAIR))
    editor.apply(sheet.edits)
    results = []
    # Dual scattering (--ms dual), where every multiple-scattering control, the densities
    # included, acts; docs/components.md says what changes under the photons default.
    with RenderSession(stage, RenderOptions(spp=SPP, resolution=(TILE, TILE), ms="dual")) as session:
        for row in sheet.rows:
            flat = None
            if row.flat:
                editor.apply(row.flat)
                flat = session.render()
                editor.restore(row.flat)
            cells = []
            for text, edits in row.cells:
                editor.apply(edits)
                images = session.render()
                editor.restore(edits)
                cells.append((text, images, measure(images, sheet.aov, flat)))
                if session.warnings:
                    print(f"  {sheet.name} / {row.control} / {text}: {session.warnings}")
            results.append(cells)
    return results


# --------------------------------------------------------------------------- layout

ROW_LABEL_WIDTH = 124
TITLE_HEIGHT = 24
TEXT = (0.92, 0.92, 0.92)
DIM_TEXT = (0.65, 0.65, 0.65)


def cell_image(text: str, images, aov: str | None, gain: float) -> np.ndarray:
    """Beauty over grey on top and, when ``aov`` is given, the component's AOV (times
    ``gain``) over black below it."""
    tile = label(to_display(over_background(images["beauty"])), text, size=13)
    if aov is None:
        return tile
    return np.concatenate([tile, to_display(images[aov] * gain)], axis=0)


def compose_sheet(sheet: Sheet, results) -> np.ndarray:
    row_images = []
    for row, cells in zip(sheet.rows, results):
        aov = sheet.aov if row.show_aov else None
        tiles = [cell_image(text, images, aov, sheet.aov_gain) for text, images, _ in cells]
        body = grid(tiles, len(tiles), gap=2)
        side = np.zeros((body.shape[0], ROW_LABEL_WIDTH, 3), np.float32)
        side = label(side, row.control, x=6, y=TILE // 2, size=14, color=TEXT)
        side = label(side, "beauty", x=6, y=TILE // 2 + 18, size=11, color=DIM_TEXT)
        if aov:
            side = label(side, aov, x=6, y=TILE + TILE // 2, size=11, color=DIM_TEXT)
        row_images.append(np.concatenate([side, body], axis=1))
    # Rows differ in height (beauty only, or beauty and AOV); 6 px between them.
    body = np.concatenate([np.pad(r, ((0, 6), (0, 0), (0, 0))) for r in row_images])[:-6]
    title = np.zeros((TITLE_HEIGHT, body.shape[1], 3), np.float32)
    gain = f" (AOV x{sheet.aov_gain:g})" if sheet.aov_gain != 1.0 else ""
    title = label(title, f"{sheet.title}{gain}", x=6, y=18, size=16, color=TEXT)
    return np.concatenate([title, body], axis=0)


def check_same(sheet: Sheet, results) -> list[str]:
    """Evaluate every row's ``same`` claims; one line each."""
    lines = []
    for row, cells in zip(sheet.rows, results):
        for cell, other, layers in row.same:
            worst = max(
                float(np.max(np.abs(cells[cell][1][layer] - cells[other][1][layer]))) for layer in layers
            )
            verdict = "bit-identical" if worst == 0.0 else f"DIFFERENT (max |diff| {worst:.3g})"
            lines.append(
                f"{row.control}: '{cells[cell][0]}' vs '{cells[other][0]}', {', '.join(layers)}: {verdict}"
            )
    return lines


def report(sheet: Sheet, results) -> None:
    print(f"| {sheet.title} | Setting | Peak | Relative peak | Mean | Centre (px) | Height (px) |")
    print("|---|---|---|---|---|---|---|")
    for row, cells in zip(sheet.rows, results):
        for text, _, m in cells:
            bad = f" NON-FINITE x{m['nonfinite']}" if m["nonfinite"] else ""
            relative = "" if np.isnan(m["relative_peak"]) else f"{m['relative_peak']:.2f}"
            print(
                f"| {row.control} | {text} | {m['peak']:.4f} | {relative} | {m['mean']:.5f} | "
                f"{m['centre']:.1f} | {m['width']:.1f} |{bad}"
            )
    for line in check_same(sheet, results):
        print(line)


NUMBERS = OUT / "components.json"


def numbers(sheet: Sheet, results) -> dict:
    """The sheet's measurements as written to components.json: control -> cell -> numbers
    (NaN, where a number does not apply, as null), and the bit-identity lines."""

    def clean(value):
        return None if isinstance(value, float) and not np.isfinite(value) else value

    rows = {
        row.control: {text: {k: clean(v) for k, v in m.items()} for text, _, m in cells}
        for row, cells in zip(sheet.rows, results)
    }
    return {"aov": sheet.aov, "rows": rows, "same": check_same(sheet, results)}


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", help="comma-separated sheet names (default: all)")
    args = parser.parse_args(argv)
    wanted = set(args.only.split(",")) if args.only else None
    started = time.perf_counter()
    load_at_start = os.getloadavg()[0]
    total_size = 0
    # --only updates those sheets' numbers and keeps the others'.
    recorded = json.loads(NUMBERS.read_text()) if wanted and NUMBERS.exists() else {}
    for sheet in SHEETS:
        if wanted and sheet.name not in wanted:
            continue
        t0 = time.perf_counter()
        results = render_sheet(sheet)
        size = save_png(OUT / f"components_{sheet.name}.png", compose_sheet(sheet, results))
        total_size += size
        cells = sum(len(r.cells) for r in sheet.rows)
        print(
            f"\ncomponents_{sheet.name}.png: {cells} renders in {time.perf_counter() - t0:.1f} s, "
            f"{size / 1e3:.0f} KB"
        )
        report(sheet, results)
        recorded[sheet.name] = numbers(sheet, results)
    NUMBERS.write_text(json.dumps(recorded, indent=1, sort_keys=True) + "\n")
    print(
        f"\ntotal {time.perf_counter() - started:.1f} s, {total_size / 1e6:.2f} MB of PNG; "
        f"load average {load_at_start:.1f} at start, {os.getloadavg()[0]:.1f} at end; "
        f"numbers in {NUMBERS.name}"
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
