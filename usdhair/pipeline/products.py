"""The RenderSettings prim a render uses, its RenderProducts and their RenderVars.

Each RenderProduct is its own file holding exactly the layers its ``orderedVars`` name
(beauty and depth in every file, as ``usdhair render`` always writes them). A RenderVar
whose ``sourceName`` the renderer does not produce is an error naming the RenderVar, not
a layer silently missing from the file. A relative ``productName`` writes under the stage's
folder (``usdhair.usd.stage_paths``), the base ``validate`` describes.
"""

from __future__ import annotations

import os
from dataclasses import dataclass


@dataclass
class Product:
    path: str  # the RenderProduct prim ("" for the implicit product of -o)
    name: str  # productName (frame tokens not yet expanded)
    layers: list | None = None  # component layers its RenderVars name; None: no RenderVars
    folder: str = ""  # what a relative name is joined to ("": the working directory)

    def target(self, name: str) -> str:
        """The file ``name`` (this product's name, tokens expanded) writes."""
        return os.path.join(self.folder, name)  # an absolute name stays as it is


def _file(stage):
    return stage.GetRootLayer().identifier


def known_sources():
    from usdhair.rendering import film

    return film.COMPONENTS + (film.BEAUTY, film.DEPTH, film.ALPHA) + film.BEAUTY_ALIASES


def choose_settings(stage, prim_path: str) -> None:
    """Make ``prim_path`` the stage's RenderSettings through the session layer (the file on
    disk is not touched); SceneError naming it if it is not a RenderSettings prim."""
    from usdhair.errors import SceneError

    from pxr import Sdf, UsdRender

    if not Sdf.Path.IsValidPathString(prim_path) or not Sdf.Path(prim_path).IsAbsolutePath():
        raise SceneError("--settings: not an absolute prim path", file=_file(stage), prim=prim_path)
    prim = stage.GetPrimAtPath(prim_path)
    if not prim or not prim.IsA(UsdRender.Settings):
        found = [str(p.GetPath()) for p in stage.Traverse() if p.IsA(UsdRender.Settings)]
        raise SceneError(
            f"--settings: no RenderSettings prim here (RenderSettings on the stage: "
            f"{', '.join(found) or 'none'})",
            file=_file(stage),
            prim=prim_path,
        )
    stage.GetSessionLayer().pseudoRoot.SetInfo("renderSettingsPrimPath", prim_path)


def settings_prim(stage):
    """The RenderSettings prim rendered (as ``usdhair.usd.scene`` chooses it) or None."""
    from pxr import Usd, UsdRender

    settings = UsdRender.Settings.GetStageRenderSettings(stage)
    if not settings:
        scope = stage.GetPrimAtPath("/Render")
        if scope:
            first = next((p for p in Usd.PrimRange(scope) if p.IsA(UsdRender.Settings)), None)
            settings = UsdRender.Settings(first) if first else None
    return settings or None


def read_products(stage, time=None) -> list[Product]:
    """The RenderProducts of the rendered settings, in order; SceneError for a RenderVar
    whose ``sourceName`` is not a layer the renderer makes."""
    from usdhair.errors import SceneError
    from usdhair.rendering import film
    from usdhair.usd import stage_paths

    from pxr import Usd, UsdRender

    settings = settings_prim(stage)
    if settings is None:
        return []
    when = Usd.TimeCode.Default() if time is None else Usd.TimeCode(time)
    known = known_sources()
    folder = stage_paths.stage_folder(stage) or ""
    products = []
    for product_path in settings.GetProductsRel().GetForwardedTargets():
        product = UsdRender.Product(stage.GetPrimAtPath(product_path))
        if not product:
            raise SceneError(
                "products target is not a RenderProduct",
                file=_file(stage),
                prim=str(settings.GetPath()),
                attribute="products",
            )
        var_paths = product.GetOrderedVarsRel().GetForwardedTargets()
        layers = [] if var_paths else None
        for var_path in var_paths:
            var = UsdRender.Var(stage.GetPrimAtPath(var_path))
            if not var:
                raise SceneError(
                    "orderedVars target is not a RenderVar",
                    file=_file(stage),
                    prim=str(product_path),
                    attribute="orderedVars",
                )
            source = str(var.GetSourceNameAttr().Get(when) or "")
            if source not in known:
                raise SceneError(
                    f"unknown sourceName {source!r} (known: {', '.join(known)})",
                    file=_file(stage),
                    prim=str(var_path),
                    attribute="sourceName",
                )
            if source in film.COMPONENTS and source not in layers:
                layers.append(source)
        name = product.GetProductNameAttr().Get(when)
        products.append(Product(str(product_path), str(name) if name else "", layers, folder))
    return products


def check_names(stage, products) -> None:
    """Every product needs a productName that is an .exr file (usdhair writes EXR)."""
    from usdhair.errors import SceneError

    for product in products:
        if not product.name:
            raise SceneError(
                "no productName (the file to write; or pass -o)",
                file=_file(stage),
                prim=product.path,
                attribute="productName",
            )
        if not product.name.lower().endswith(".exr"):
            raise SceneError(
                f"productName {product.name!r} is not an .exr file (usdhair writes EXR; "
                "-o names another file)",
                file=_file(stage),
                prim=product.path,
                attribute="productName",
            )


def images_for(images: dict, product: Product, all_layers: bool) -> dict:
    """The layers of ``images`` that go into ``product``'s file: beauty, depth, and its
    RenderVars' component layers (or every layer rendered when ``all_layers``: -o with
    --aov, or a product without RenderVars)."""
    from usdhair.rendering import film

    if all_layers or product.layers is None:
        return dict(images)
    keep = (film.BEAUTY, film.DEPTH, *product.layers)
    return {name: value for name, value in images.items() if name in keep}


def list_cameras(stage) -> list[str]:
    """Every camera prim path on the stage, in traversal order."""
    from pxr import UsdGeom

    return [str(prim.GetPath()) for prim in stage.Traverse() if prim.IsA(UsdGeom.Camera)]
