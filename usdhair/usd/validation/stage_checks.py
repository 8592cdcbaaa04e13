"""The stage-wide checks: camera, lights and their textures, transforms, render products, asset
paths, and the reader's own refusal. Each is ``(check, stage, TimeSelection) -> [Finding]``.
"""

from __future__ import annotations

import math
import os

import numpy as np

from usdhair.usd import stage_paths
from usdhair.usd.scene import quiet_usd_stderr
from usdhair.usd.validation.checks import Check
from usdhair.usd.validation.findings import Finding, TimeSelection, attr_finding, attr_layer, root_layer
from usdhair.usd.validation.values import fmt, traverse

from pxr import Sdf, Usd, UsdGeom, UsdLux, UsdRender


def _stage_finding(
    check: Check, stage: Usd.Stage, code: str, message: str, severity: str | None = None
) -> Finding:
    return Finding(severity or check.severity, check.name, root_layer(stage), "/", None, None, message, code)


def _is_camera(prim: Usd.Prim) -> bool:
    return bool(prim) and prim.IsActive() and prim.IsA(UsdGeom.Camera)


def check_camera(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    findings = []
    prims = list(traverse(stage))
    if not any(prim.IsA(UsdGeom.Camera) for prim in prims):
        findings.append(
            _stage_finding(
                check, stage, "NoCamera", "the stage has no Camera: there is nothing to render from"
            )
        )
    for prim in prims:
        if prim.IsA(UsdRender.Settings) or prim.IsA(UsdRender.Product):
            rel = UsdRender.SettingsBase(prim).GetCameraRel()
            for target in rel.GetForwardedTargets():
                if not _is_camera(stage.GetPrimAtPath(target)):
                    findings.append(
                        attr_finding(
                            check,
                            rel,
                            "MissingRenderCamera",
                            f"points at <{target}>, which is not an active Camera on this stage",
                        )
                    )
    settings_path = stage.GetMetadata("renderSettingsPrimPath")
    if settings_path:
        settings = stage.GetPrimAtPath(settings_path)
        if not (settings and settings.IsA(UsdRender.Settings)):
            findings.append(
                _stage_finding(
                    check,
                    stage,
                    "MissingRenderSettings",
                    f"renderSettingsPrimPath is <{settings_path}>, which is not a RenderSettings "
                    "prim on this stage",
                )
            )
    return findings


def check_lights(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    lights = [prim for prim in traverse(stage) if prim.HasAPI(UsdLux.LightAPI)]
    if not lights:
        return [
            _stage_finding(
                check,
                stage,
                "NoLight",
                "the stage has no UsdLux light: the hair renders black unless the "
                "renderer adds a light of its own",
            )
        ]
    findings = []
    for prim in lights:
        findings += _light_value_findings(check, prim, times)
    for prim in lights:  # an area light of zero area emits nothing (a sphere of radius 0 is a point)
        sizes = (
            [UsdLux.RectLight(prim).GetWidthAttr(), UsdLux.RectLight(prim).GetHeightAttr()]
            if prim.IsA(UsdLux.RectLight)
            else [UsdLux.DiskLight(prim).GetRadiusAttr()]
            if prim.IsA(UsdLux.DiskLight)
            else []
        )
        for attr in sizes:
            for code in times.codes(attr):
                if attr.Get(code) == 0:
                    findings.append(
                        attr_finding(
                            check,
                            attr,
                            "ZeroAreaLight",
                            f"{attr.GetName()} is 0: this {prim.GetTypeName()} has no area and emits nothing",
                            code,
                            severity="warning",
                        )
                    )
    return findings


def scene_refusal(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """The first refusal of the renderer's reader (usdhair.usd.scene), as an error finding."""
    from usdhair.errors import UsdHairError
    from usdhair.rendering.lights import build_light_table
    from usdhair.usd.scene import extract_scene

    # No frame: the earliest value of every attribute (its first sample, else its default),
    # so a points cache animated without a default is read at its first frame.
    time = Usd.TimeCode.EarliestTime() if times.frame is None else Usd.TimeCode(times.frame)
    try:
        with quiet_usd_stderr():
            scene = extract_scene(stage, time)
            build_light_table(scene.lights)  # reads the dome textures, as a render does
    except UsdHairError as error:
        file = error.file or root_layer(stage)
        prim = (
            stage.GetPrimAtPath(error.prim) if error.prim and Sdf.Path.IsValidPathString(error.prim) else None
        )
        attr = prim.GetAttribute(error.attribute) if prim and error.attribute else None
        if attr and attr.HasAuthoredValue():
            file = attr_layer(attr, time)  # the layer that authored the refused value
        return [
            Finding(
                "error",
                check.name,
                file,
                error.prim or "/",
                error.attribute,
                times.frame,
                error.message,
                "Unrenderable",
            )
        ]
    return []


# --- light values -----------------------------------------------------------------------------


# UsdLux's meaning of each value, as (getter, minimum, maximum): a distant light's angle is a
# cone's angular diameter in [0°, 180°]; sizes and emission are non-negative.
def _light_ranges(prim: Usd.Prim) -> list[tuple[Usd.Attribute, float, float]]:
    api = UsdLux.LightAPI(prim)
    ranges = [
        (api.GetIntensityAttr(), 0.0, math.inf),
        (api.GetExposureAttr(), -math.inf, math.inf),
        (api.GetColorAttr(), 0.0, math.inf),
    ]
    if prim.IsA(UsdLux.DistantLight):
        ranges.append((UsdLux.DistantLight(prim).GetAngleAttr(), 0.0, 180.0))
    elif prim.IsA(UsdLux.SphereLight):
        ranges.append((UsdLux.SphereLight(prim).GetRadiusAttr(), 0.0, math.inf))
    elif prim.IsA(UsdLux.DiskLight):
        ranges.append((UsdLux.DiskLight(prim).GetRadiusAttr(), 0.0, math.inf))
    elif prim.IsA(UsdLux.RectLight):
        ranges += [
            (UsdLux.RectLight(prim).GetWidthAttr(), 0.0, math.inf),
            (UsdLux.RectLight(prim).GetHeightAttr(), 0.0, math.inf),
        ]
    return ranges


def _light_value_findings(check, prim, times) -> list[Finding]:
    findings = []
    for attr, low, high in _light_ranges(prim):
        for code in times.codes(attr):
            value = attr.Get(code)
            if value is None:
                continue
            try:
                values = np.asarray(value, np.float64).reshape(-1)
            except (TypeError, ValueError):
                continue  # the reader reports a value of the wrong type (usdhair:SceneReadable)
            if not np.isfinite(values).all():
                findings.append(
                    attr_finding(
                        check,
                        attr,
                        "NonFiniteLightValue",
                        f"{attr.GetName()} is {fmt(values)}, NaN or infinite",
                        code,
                        severity="error",
                    )
                )
            elif (values < low).any() or (values > high).any():
                bound = f"[{low:g}, {high:g}]" if math.isfinite(high) else f"at least {low:g}"
                findings.append(
                    attr_finding(
                        check,
                        attr,
                        "LightValueOutOfRange",
                        f"{attr.GetName()} is {fmt(values)}; UsdLux needs {bound}",
                        code,
                        severity="error",
                    )
                )
    api = UsdLux.LightAPI(prim)
    for code in times.codes(api.GetIntensityAttr(), api.GetExposureAttr()):
        intensity = _as_float(api.GetIntensityAttr().Get(code))
        exposure = _as_float(api.GetExposureAttr().Get(code))
        if (
            intensity is None
            or exposure is None
            or not (math.isfinite(intensity) and math.isfinite(exposure))
        ):
            continue  # reported above, or the reader names the wrong type
        scale = abs(intensity) * 2.0 ** min(exposure, 200.0)  # 2**128 already overflows float32
        if not scale <= float(np.finfo(np.float32).max):
            findings.append(
                attr_finding(
                    check,
                    api.GetExposureAttr(),
                    "LightValueOutOfRange",
                    f"intensity {intensity:g} with exposure {exposure:g} overflows a float",
                    code,
                    severity="error",
                )
            )
    return findings


def _as_float(value) -> float | None:
    try:
        return float(value)
    except (TypeError, ValueError, OverflowError):
        return None


# --- textures ---------------------------------------------------------------------------------


def check_light_textures(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """Dome textures that hold NaN or infinite texels."""
    from usdhair.errors import UsdHairError
    from usdhair.usd import textures

    findings = []
    for prim in traverse(stage):
        if not (prim.IsA(UsdLux.DomeLight) or prim.IsA(UsdLux.DomeLight_1)):
            continue
        attr = prim.GetAttribute("inputs:texture:file")
        for code in times.codes(attr):
            asset = attr.Get(code) if attr else None
            if asset is None or not asset.path or not asset.resolvedPath:
                continue  # none, or unresolved: the reader names it (usdhair:SceneReadable)
            try:
                texture = textures.read_latlong(asset.resolvedPath)
            except UsdHairError:
                continue  # not an image: the reader's refusal names it (usdhair:SceneReadable)
            if texture.non_finite:
                width, height = texture.size
                findings.append(
                    attr_finding(
                        check,
                        attr,
                        "NonFiniteTexels",
                        f"texture '{asset.path}' ({asset.resolvedPath}) has {texture.non_finite} NaN or "
                        f"infinite texel(s) of {width}x{height}: the dome would light nothing (a render "
                        "with --skip-invalid reads them as 0)",
                        code,
                    )
                )
    return findings


# --- transforms -------------------------------------------------------------------------------


def _rendered(stage: Usd.Stage) -> list[Usd.Prim]:
    """The prims a render reads (curves, meshes, cameras, lights) and their ancestors."""
    seen, order = set(), []
    predicate = Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate)
    iterator = iter(Usd.PrimRange(stage.GetPseudoRoot(), predicate))
    for prim in iterator:
        if prim.IsA(UsdGeom.Imageable):
            imageable = UsdGeom.Imageable(prim)
            if (
                imageable.GetVisibilityAttr().Get() == UsdGeom.Tokens.invisible
                or imageable.ComputePurpose() in (UsdGeom.Tokens.guide, UsdGeom.Tokens.proxy)
            ):
                iterator.PruneChildren()
                continue
        if not (
            prim.IsA(UsdGeom.BasisCurves)
            or prim.IsA(UsdGeom.Mesh)
            or prim.IsA(UsdGeom.Camera)
            or prim.HasAPI(UsdLux.LightAPI)
        ):
            continue
        chain = prim
        while chain and not chain.IsPseudoRoot() and chain.GetPath() not in seen:
            seen.add(chain.GetPath())
            order.append(chain)
            chain = chain.GetParent()
    return order


def check_transforms(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """Non-finite or singular xformOps on rendered prims and their ancestors: a NaN translate
    renders an all-black image, a camera of scale 0 one with numpy warnings."""
    findings = []
    for prim in _rendered(stage):
        if not prim.IsA(UsdGeom.Xformable):
            continue
        for op in UsdGeom.Xformable(prim).GetOrderedXformOps():
            attr = op.GetAttr()
            for code in times.codes(attr):
                try:
                    matrix = np.array(op.GetOpTransform(code), np.float64)
                except Exception:  # noqa: BLE001 - an op without a value: nothing to check here
                    continue
                if not np.isfinite(matrix).all():
                    findings.append(
                        attr_finding(
                            check,
                            attr,
                            "NonFiniteTransform",
                            f"{op.GetOpName()} is not finite (NaN or infinite): "
                            f"{prim.GetPath()} cannot be placed",
                            code,
                        )
                    )
                    continue
                singular = np.linalg.svd(matrix[:3, :3], compute_uv=False)
                if singular[-1] <= 1e-12 * max(singular[0], 1e-300):
                    findings.append(
                        attr_finding(
                            check,
                            attr,
                            "SingularTransform",
                            f"{op.GetOpName()} is singular (a scale of 0?): "
                            f"{prim.GetPath()} collapses to a plane, line or point",
                            code,
                        )
                    )
    return findings


# --- render products --------------------------------------------------------------------------

WRITABLE_PRODUCT_EXTENSIONS = (".exr",)  # the renderer writes OpenEXR (and a PNG preview beside)


def check_products(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """Render products the render settings name: a format the renderer cannot write is an
    error; an absolute productName, or one that leaves the stage's folder tree, a warning.
    Relative names resolve against the stage's folder."""
    folder = stage_paths.stage_folder(stage)
    findings, seen = [], set()
    for settings in traverse(stage):
        if not settings.IsA(UsdRender.Settings):
            continue
        for target in UsdRender.Settings(settings).GetProductsRel().GetForwardedTargets():
            product = UsdRender.Product(stage.GetPrimAtPath(target))
            if not product or target in seen:
                continue
            seen.add(target)
            findings += _product_findings(check, product, folder, times)
    return findings


def _product_findings(check, product, folder, times) -> list[Finding]:
    findings = []
    name_attr, type_attr = product.GetProductNameAttr(), product.GetProductTypeAttr()
    for code in times.codes(type_attr):
        kind = type_attr.Get(code)
        if kind is not None and str(kind) != "raster":
            findings.append(
                attr_finding(
                    check,
                    type_attr,
                    "UnwritableProduct",
                    f"productType is '{kind}'; usdhair writes 'raster' products only",
                    code,
                )
            )
    for code in times.codes(name_attr):
        name = str(name_attr.Get(code) or "")
        if not name:
            continue
        if os.path.splitext(name)[1].lower() not in WRITABLE_PRODUCT_EXTENSIONS:
            findings.append(
                attr_finding(
                    check,
                    name_attr,
                    "UnwritableProduct",
                    f"productName '{name}' is not an OpenEXR file (.exr): usdhair cannot write it",
                    code,
                )
            )
        if os.path.isabs(name):
            findings.append(
                attr_finding(
                    check,
                    name_attr,
                    "AbsoluteProductName",
                    f"productName '{name}' is absolute: the render writes there, wherever the stage is "
                    "(-o replaces it; --outputs-under DIR refuses it outside DIR)",
                    code,
                    severity="warning",
                )
            )
        elif folder is not None and stage_paths.outside(folder, os.path.join(folder, name)):
            findings.append(
                attr_finding(
                    check,
                    name_attr,
                    "ProductOutsideStageFolder",
                    f"productName '{name}' resolves outside the stage's folder {folder}",
                    code,
                    severity="warning",
                )
            )
    return findings


# --- asset paths ------------------------------------------------------------------------------


def check_asset_paths(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """Sublayers, references and payloads that leave the stage's folder tree (absolute or
    ``../`` paths), per layer that authors them: a stage that reaches outside its folder
    is not self-contained, and may read what its author did not mean to ship."""
    folder = stage_paths.stage_folder(stage)
    if folder is None:
        return []
    findings = []
    for layer in stage.GetUsedLayers():
        if layer.anonymous or not layer.realPath:
            continue
        for asset in sorted(set(layer.GetCompositionAssetDependencies())):
            resolved = layer.ComputeAbsolutePath(asset)
            if not resolved or "://" in resolved or stage_paths.outside(folder, os.path.abspath(resolved)):
                where = "absolute" if os.path.isabs(asset) else "relative"
                findings.append(
                    Finding(
                        check.severity,
                        check.name,
                        layer.identifier,
                        "/",
                        None,
                        None,
                        f"{where} asset path '{asset}' leaves the stage's folder "
                        f"{folder} (resolves to {resolved})",
                        "AssetOutsideStageFolder",
                    )
                )
    return findings


def check_time_sampled_only(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """Cameras, points and lights that only time samples move, on a stage with no time
    range: a render without --frame uses the default time, where they have no value."""
    from usdhair.usd.animation import time_sampled_only

    return [
        Finding(
            check.severity,
            check.name,
            root_layer(stage),
            item.owner,
            item.attribute,
            None,
            item.message(),
            "TimeSampledOnly",
        )
        for item in time_sampled_only(stage)
    ]
