"""The validators: ``CHECKS``, their registration with UsdValidation, and the runs over a stage.

Importing this module registers every check under the keyword ``usdhair`` (names
``usdhair:*``), so any USD tooling in the same process can run them. ``check_stage`` is
what the renderer and ``usdhair validate`` call: every check plus the stock USD
validators, as plain findings.
"""

from __future__ import annotations

import dataclasses
import os
import traceback
from collections.abc import Iterable, Sequence

from usdhair import SCHEMA_TYPE_NAME
from usdhair.usd.validation.checks import (
    Check,
    check_api_target,
    check_black,
    check_dual_fidelity,
    check_limits,
    check_overrides,
    check_primvar_sizes,
    check_tokens,
    check_topology,
    check_unlinked,
    check_without_api,
)
from usdhair.usd.validation.findings import (
    KEYWORD,
    SEVERITIES,
    TYPE_OF_SEVERITY,
    Finding,
    TimeSelection,
    findings_from_errors,
    root_layer,
    sort_key,
)
from usdhair.usd.validation.fixers import clamp_fixer, remove_api_fixer
from usdhair.usd.validation.stage_checks import (
    check_asset_paths,
    check_camera,
    check_light_textures,
    check_lights,
    check_products,
    check_time_sampled_only,
    check_transforms,
    scene_refusal,
)
from usdhair.usd.validation.values import CURVES_TYPE_NAME, traverse

from pxr import Sdf, Usd, UsdValidation


def _check_scene_readable(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """What the renderer refuses when it reads the stage (camera, render settings, light
    and mesh values, curve tokens...), when no other usdhair check has an error to show
    for it: so `usdhair validate` never passes a stage `usdhair render` rejects, and the
    same problem is not reported twice. Renders skip this check (they read the stage
    right after and report the same error)."""
    targets = list(traverse(stage))
    if any(f.severity == "error" for f in _usdhair_findings(stage, targets, times)):
        return []
    return scene_refusal(check, stage, times)


CHECKS: tuple[Check, ...] = (
    Check(
        "usdhair:ParameterLimits",
        "HairShadingAPI values and primvars:hair:* overrides lie inside the schema's hard "
        "limits, are finite, and no Roughness or Spread is 0, at every time sample.",
        "error",
        check_limits,
        SCHEMA_TYPE_NAME,
        True,
        (clamp_fixer,),
    ),
    Check(
        "usdhair:AllowedTokens",
        "Token parameters (hair:model, hair:physical:colorMode) hold one of the schema's allowedTokens.",
        "error",
        check_tokens,
        SCHEMA_TYPE_NAME,
        True,
    ),
    Check(
        "usdhair:ParameterOverrides",
        "hair:* names exist in the schema; primvar overrides have the parameter's type and "
        "constant or uniform interpolation.",
        "error",
        check_overrides,
        SCHEMA_TYPE_NAME,
    ),
    Check(
        "usdhair:UnlinkedFallbacks",
        "An unlinked multiple-scattering set has something authored under hair:ms:*.",
        "warning",
        check_unlinked,
        SCHEMA_TYPE_NAME,
        True,
    ),
    Check(
        "usdhair:RendersBlack",
        "Some lobe of the hair can reflect light (not every scale or color is zero).",
        "warning",
        check_black,
        SCHEMA_TYPE_NAME,
        True,
    ),
    Check(
        "usdhair:DualScatteringFidelity",
        "The normalized multiple-scattering set is not backward-dominated (forward "
        "fraction at least 0.6), where dual scattering holds (docs/dual_scattering.md).",
        "warning",
        check_dual_fidelity,
        SCHEMA_TYPE_NAME,
        True,
    ),
    Check(
        "usdhair:StrandOverrides",
        "On BasisCurves without HairShadingAPI, the primvars:hair:* overrides (which "
        "usdhair still reads) pass the same checks as on curves with it.",
        "error",
        check_without_api,
        CURVES_TYPE_NAME,
        True,
        (clamp_fixer,),
    ),
    Check(
        "usdhair:ApiOnCurvesOnly",
        "HairShadingAPI is applied only to BasisCurves.",
        "error",
        check_api_target,
        SCHEMA_TYPE_NAME,
        False,
        (remove_api_fixer,),
    ),
    Check(
        "usdhair:CurveTopology",
        "BasisCurves vertex counts fit their basis and their points; points and widths are "
        "finite, widths non-negative, no curve has zero length.",
        "error",
        check_topology,
        CURVES_TYPE_NAME,
        True,
    ),
    Check(
        "usdhair:PrimvarSizes",
        "Widths, normals and primvars of BasisCurves have the size their interpolation "
        "needs; indices stay in range.",
        "error",
        check_primvar_sizes,
        CURVES_TYPE_NAME,
        True,
    ),
    Check(
        "usdhair:RenderCamera",
        "The stage has a camera, and render settings and products point at one.",
        "error",
        check_camera,
    ),
    Check(
        "usdhair:Lights",
        "The stage has at least one UsdLux light; light values are finite and in UsdLux's "
        "ranges (a distant light's angle in [0, 180] degrees; intensity, color and sizes not "
        "negative); no rect or disk light has zero area.",
        "warning",
        check_lights,
    ),
    Check(
        "usdhair:LightTextures", "Dome textures hold no NaN or infinite texel.", "error", check_light_textures
    ),
    Check(
        "usdhair:TimeSampledOnly",
        "On a stage with no authored time range, no camera, curves, mesh or light (or an "
        "ancestor's transform) has time samples but no default value.",
        "warning",
        check_time_sampled_only,
    ),
    Check(
        "usdhair:Transforms",
        "The xformOps of rendered prims and their ancestors are finite and not singular.",
        "error",
        check_transforms,
    ),
    Check(
        "usdhair:RenderProducts",
        "Render products are OpenEXR rasters (what usdhair writes); a productName that is "
        "absolute or leaves the stage's folder tree is reported.",
        "error",
        check_products,
    ),
    Check(
        "usdhair:AssetPaths",
        "Sublayers, references and payloads stay inside the stage's folder tree.",
        "warning",
        check_asset_paths,
    ),
    Check(
        "usdhair:SceneReadable",
        "The renderer can read the stage: camera, render settings, lights, meshes and "
        "curves hold values it accepts (its first refusal is reported).",
        "error",
        _check_scene_readable,
    ),
)


# Runs after every other check, only when they found no error; a render skips it (it
# reads the stage itself right afterwards and reports the same refusal).
_READER_CHECK = "usdhair:SceneReadable"


_CHECKS_BY_NAME = {check.name: check for check in CHECKS}


def _run_check(check: Check, target, times: TimeSelection) -> list[Finding]:
    """Run one check; a bug in it becomes an error finding instead of hiding the others."""
    try:
        return check.run(check, target, times)
    except Exception as exc:  # noqa: BLE001 - reported, not swallowed
        frame = traceback.extract_tb(exc.__traceback__)[-1]
        where = target.GetPseudoRoot() if isinstance(target, Usd.Stage) else target
        stage = target if isinstance(target, Usd.Stage) else target.GetStage()
        return [
            Finding(
                "error",
                check.name,
                root_layer(stage),
                str(where.GetPath()),
                None,
                None,
                f"validator failed: {type(exc).__name__}: {exc} "
                f"({os.path.basename(frame.filename)}:{frame.lineno})",
                "InternalError",
            )
        ]


def _to_validation_error(stage: Usd.Stage, finding: Finding) -> UsdValidation.ValidationError:
    path = Sdf.Path(finding.prim_path)
    if finding.attribute:
        path = path.AppendProperty(finding.attribute)
    layer = Sdf.Layer.Find(finding.file)
    site = (
        UsdValidation.ValidationErrorSite(stage, path, layer)
        if layer
        else UsdValidation.ValidationErrorSite(stage, path)
    )
    return UsdValidation.ValidationError(
        finding.code, TYPE_OF_SEVERITY[finding.severity], [site], finding.message
    )


def _prim_task(check: Check):
    def task(prim, time_range):
        if prim.IsPseudoRoot():
            return []
        findings = _run_check(check, prim, TimeSelection.from_range(time_range))
        return [_to_validation_error(prim.GetStage(), f) for f in findings]

    return task


def _stage_task(check: Check):
    def task(stage, time_range):
        findings = _run_check(check, stage, TimeSelection.from_range(time_range))
        return [_to_validation_error(stage, f) for f in findings]

    return task


PLUGIN_NAME = KEYWORD


"""The ``"Type": "python"`` plugin in usdhair/schema/plugInfo.json that declares the
validators (its ``Info.Validators``). USD names a plugin's validators
``<plugin>:<entry>`` and loads the plugin by importing the module of that name, so it is
``usdhair``: the package, whose import imports this module."""


def plug_info_validators() -> dict:
    """The ``Info.Validators`` block of the ``usdhair`` plugin, as CHECKS defines it.

    The block in plugInfo.json must equal this (a test compares them); it is what USD
    reports for our validators before anything of usdhair is imported.
    """
    return {
        check.name.split(":", 1)[1]: {
            "doc": check.doc,
            "keywords": [KEYWORD],
            "schemaTypes": [] if check.is_stage_check else [check.schema_type],
            "isTimeDependent": check.time_dependent,
        }
        for check in CHECKS
    }


def _register() -> None:
    """Register every check's task function and fixers with UsdValidation.

    When the registry was created with the ``usdhair`` plugin known (the plugin on
    PXR_PLUGINPATH_NAME, or registered by ``import usdhair`` before anything created the
    registry), USD already holds the metadata from plugInfo.json and only the
    implementations are added. Otherwise (the registry predates our plugin) each
    validator is registered with its metadata built from CHECKS, as plugInfo states it.
    """
    registry = UsdValidation.ValidationRegistry()
    declared = {str(m.name) for m in registry.GetValidatorMetadataForPlugin(PLUGIN_NAME)}
    plug_info = plug_info_validators()
    for check in CHECKS:
        if registry.HasValidator(check.name):
            continue  # module reloaded: USD keeps the first registration
        task = _stage_task(check) if check.is_stage_check else _prim_task(check)
        fixers = [make() for make in check.fixers]
        if check.name in declared:
            if check.is_stage_check:
                registry.RegisterPluginStageValidator(check.name, task, fixers)
            else:
                registry.RegisterPluginPrimValidator(check.name, task, fixers)
            continue
        metadata = UsdValidation.ValidatorMetadata(name=check.name, **plug_info[check.name.split(":", 1)[1]])
        if check.is_stage_check:
            registry.RegisterStageValidator(metadata, task, fixers)
        else:
            registry.RegisterPrimValidator(metadata, task, fixers)


_register()


def usdhair_validators() -> list[UsdValidation.Validator]:
    """Our validators as registered with USD (what other tooling runs)."""
    registry = UsdValidation.ValidationRegistry()
    return [registry.GetOrLoadValidatorByName(check.name) for check in CHECKS]


def _stock_metadata() -> list[UsdValidation.ValidatorMetadata]:
    return [
        m
        for m in UsdValidation.ValidationRegistry().GetAllValidatorMetadata()
        if not m.isSuite and not str(m.name).startswith(KEYWORD + ":")
    ]


def _resolve_prims(stage: Usd.Stage, prims) -> tuple[list[Usd.Prim], list[Finding]]:
    found, missing = [], []
    for item in prims:
        prim = item if isinstance(item, Usd.Prim) else stage.GetPrimAtPath(Sdf.Path(str(item)))
        if prim and prim.IsValid():
            found.append(prim)
        else:
            missing.append(
                Finding(
                    "error",
                    "usdhair:check_stage",
                    root_layer(stage),
                    str(item),
                    None,
                    None,
                    "no such prim on the stage",
                    "NoSuchPrim",
                )
            )
    return found, missing


def _usdhair_findings(
    stage: Usd.Stage, targets, times: TimeSelection, checks: Sequence[Check] = CHECKS
) -> list[Finding]:
    """Every usdhair check but the reader check (_READER_CHECK), on the stage and ``targets``."""
    findings = []
    for check in checks:
        if check.is_stage_check and check.name != _READER_CHECK:
            findings += _run_check(check, stage, times)
    prim_checks = [check for check in checks if not check.is_stage_check]
    for prim in targets:
        for check in prim_checks:
            if check.applies_to(prim):
                findings += _run_check(check, prim, times)
    return findings


ASSET_PATHS_CHECK = "usdhair:AssetPaths"
DUAL_FIDELITY_CHECK = "usdhair:DualScatteringFidelity"

# What a render leaves out of check_stage, and why (docs/validation.md, "What a render checks").
RENDER_SKIPS = {
    "usdhair:SceneReadable": "the render reads the stage itself right after and stops with the same message",
    "stock USD validators": "stage metadata and conventions (defaultPrim, metersPerUnit, ...) "
    "do not change the image",
}


def check_stage(
    stage: Usd.Stage,
    time: float | None = None,
    prims=None,
    *,
    stock: bool = True,
    for_render: bool = False,
    asset_severity: str = "warning",
    ms_estimator: str | None = None,
) -> list[Finding]:
    """Validate what is about to be rendered; returns findings sorted errors first.

    time:  check values as they resolve at this frame only (None: the default value and
           every time sample).
    prims: check only these prims (paths or Usd.Prims); stage-wide render checks (camera,
           light) still run, stock stage- and layer-level validators do not.
    stock: also run every other validator registered with UsdValidation (UsdGeom,
           UsdShade, core ... as installed), reported with USD's own severity.
    for_render: leave out the checks a render performs itself (reading the scene).
    asset_severity: the severity of asset paths that leave the stage's folder tree
           ('info', 'warning' or 'error').
    ms_estimator: the multiple-scattering estimator the render uses (RenderOptions.ms;
           None: the default, ``photons``); the forward-fraction warning describes dual
           scattering's measured error only, so it runs for ``dual`` alone
           (docs/multiple_scattering.md).
    """
    if ms_estimator is None:
        from usdhair.rendering.options import DEFAULT_MS

        ms_estimator = DEFAULT_MS
    if asset_severity not in SEVERITIES:
        raise ValueError(f"asset_severity must be one of {SEVERITIES}, not {asset_severity!r}")
    checks = [
        dataclasses.replace(check, severity=asset_severity) if check.name == ASSET_PATHS_CHECK else check
        for check in CHECKS
        if ms_estimator == "dual" or check.name != DUAL_FIDELITY_CHECK
    ]
    times = TimeSelection(frame=None if time is None else float(time))
    if prims is None:
        targets, findings = list(traverse(stage)), []
    else:
        targets, findings = _resolve_prims(stage, prims)
    findings += _usdhair_findings(stage, targets, times, checks)
    # The reader's refusal only when nothing above explains it (it would repeat them).
    if not for_render and not any(f.severity == "error" for f in findings):
        check = _CHECKS_BY_NAME[_READER_CHECK]
        findings += _run_check(dataclasses.replace(check, run=scene_refusal), stage, times)
    if stock:
        context = UsdValidation.ValidationContext(_stock_metadata(), False)
        if prims is None:
            errors = context.Validate(stage, times.to_range())
        else:
            errors = context.Validate(targets, times.to_range()) if targets else []
        findings += findings_from_errors(stage, errors)
    # set(): an ancestor's inherited primvar is reported once, not once per curve below it.
    return sorted(set(findings), key=sort_key)


# Errors the reader repairs on its own when told to (--skip-invalid): usdhair.usd.params
# replaces non-finite values by the fallback and clamps to the hard limits, the shading floors
# tiny widths, usdhair.usd.textures reads non-finite texels as 0. Every other usdhair error
# leaves its prim unrenderable.
_REPAIRABLE_CODES = frozenset({"OutOfHardLimits", "NonFiniteValue", "ZeroWidth", "NonFiniteTexels"})


def prims_to_skip(findings: Iterable[Finding]) -> set[str]:
    """Prims a render that skips invalid input must leave out: those with a usdhair error
    the reader cannot repair. Stage-wide findings ('/') and stock USD findings never
    name a prim to skip."""
    return {
        f.prim_path
        for f in findings
        if f.severity == "error"
        and f.validator.startswith(KEYWORD + ":")
        and f.prim_path != "/"
        and f.code not in _REPAIRABLE_CODES
    }


def summarize(findings: Sequence[Finding]) -> dict[str, int]:
    return {
        "errors": sum(f.severity == "error" for f in findings),
        "warnings": sum(f.severity == "warning" for f in findings),
        "info": sum(f.severity == "info" for f in findings),
    }


@dataclasses.dataclass(frozen=True)
class AppliedFix:
    fixer: str
    file: str
    prim_path: str
    attribute: str | None
    description: str

    def format(self) -> str:
        where = f"{self.file}:{self.prim_path}" + (f".{self.attribute}" if self.attribute else "")
        return f"fixed: {where}: {self.description} [{self.fixer}]"


def apply_fixes(stage: Usd.Stage, time: float | None = None) -> list[AppliedFix]:
    """Run our validators through UsdValidation and apply every fixer that can apply.

    Fixes are authored in the stage's edit target (normally the root layer), which
    UsdValidationFixer.ApplyFix saves after each fix.
    """
    times = TimeSelection(frame=None if time is None else float(time))
    context = UsdValidation.ValidationContext(usdhair_validators())
    errors = context.Validate(stage, times.to_range())
    edit_target = stage.GetEditTarget()
    applied, done = [], set()
    for error in errors:
        sites = tuple(str(p) for p in _error_paths(error))
        for fixer in error.GetFixers():
            key = (fixer.name, sites)
            if key in done or not fixer.CanApplyFix(error, edit_target):
                continue
            done.add(key)
            if fixer.ApplyFix(error, edit_target):
                finding = findings_from_errors(stage, [error])[0]
                applied.append(
                    AppliedFix(
                        str(fixer.name),
                        edit_target.GetLayer().identifier,
                        finding.prim_path,
                        finding.attribute,
                        fixer.description,
                    )
                )
    return applied


def _error_paths(error) -> list[Sdf.Path]:
    paths = []
    for site in error.GetSites():
        if site.IsProperty():
            paths.append(site.GetProperty().GetPath())
        elif site.IsPrim() and site.GetPrim():
            paths.append(site.GetPrim().GetPath())
    return paths
