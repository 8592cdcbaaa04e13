"""Pipeline validation: UsdValidation validators for hair stages, and the ``validate`` report.

Importing this module registers every usdhair validator with USD's
``UsdValidation.ValidationRegistry`` under the keyword ``usdhair`` (names ``usdhair:*``), so
any USD tooling in the same process can run them::

    import usdhair.usd.validate
    from pxr import UsdValidation
    errors = UsdValidation.ValidationContext(keywords=["usdhair"]).Validate(stage)

The renderer calls :func:`check_stage` on what it is about to render; it runs the same
checks plus every stock USD validator and returns plain :class:`Finding` records. The
command ``usdhair validate`` is :func:`main`. docs/validation.md lists every check.

Each check is a plain function ``(prim or stage, TimeSelection) -> list[Finding]``; the
UsdValidation task functions wrap it, so the registry and :func:`check_stage` share one
implementation. All parameter limits are read from the schema registry (the usdHair
schema source), never from a table kept here.
"""

from __future__ import annotations

import argparse
import dataclasses
import difflib
import functools
import json
import math
import os
import sys
import traceback
from typing import Callable, Iterable, Sequence

import numpy as np

import usdhair  # registers the schema before any stage work
from usdhair import SCHEMA_NAME, SCHEMA_TYPE_NAME
from usdhair.errors import StageError
from usdhair.usd.scene import open_stage, quiet_usd_stderr, tf_error_reason

from pxr import Gf, Sdf, Tf, Usd, UsdGeom, UsdLux, UsdRender, UsdValidation

KEYWORD = "usdhair"
SEVERITIES = ("error", "warning", "info")
_CURVES_TYPE_NAME = "UsdGeomBasisCurves"
_PARAM_PREFIX = "hair:"
_PRIMVARS_PREFIX = "primvars:"
_WIDTH_DISPLAY_NAMES = ("Roughness", "Spread")  # a zero width is a delta lobe


# ---------------------------------------------------------------------------------------
# Findings
# ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Finding:
    """One problem found on a stage, located by layer, prim, attribute and time."""

    severity: str             # 'error' | 'warning' | 'info'
    validator: str            # e.g. 'usdhair:ParameterLimits', 'usdGeomValidators:...'
    file: str                 # identifier of the layer holding the offending opinion
    prim_path: str            # '/' for stage-wide findings
    attribute: str | None     # property name, or None for prim- and stage-level findings
    time: float | None        # time sample the finding holds at; None for the default value
    message: str
    code: str = ""            # the error name, e.g. 'OutOfHardLimits'

    def format(self) -> str:
        where = f"{self.file}:{self.prim_path}"
        if self.attribute:
            where += f".{self.attribute}"
        return f"{self.severity}: {where}: {self.message} [{self.validator}]"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


_SEVERITY_OF_TYPE = {
    UsdValidation.ValidationErrorType.Error: "error",
    UsdValidation.ValidationErrorType.Warn: "warning",
    UsdValidation.ValidationErrorType.Info: "info",
}
_TYPE_OF_SEVERITY = {severity: kind for kind, severity in _SEVERITY_OF_TYPE.items()}


def _sort_key(finding: Finding):
    return (SEVERITIES.index(finding.severity), finding.prim_path, finding.attribute or "",
            -math.inf if finding.time is None else finding.time, finding.validator,
            finding.message)


# ---------------------------------------------------------------------------------------
# Time selection
# ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class TimeSelection:
    """Which values a check looks at.

    ``frame`` set: the values as they resolve at that one frame (interpolated or held).
    Otherwise: the default value (when ``include_default``) and every authored time sample
    inside ``interval``.
    """

    frame: float | None = None
    interval: Gf.Interval = dataclasses.field(default_factory=Gf.Interval.GetFullInterval)
    include_default: bool = True

    @classmethod
    def from_range(cls, time_range: UsdValidation.ValidationTimeRange) -> "TimeSelection":
        interval = time_range.GetInterval()
        include_default = time_range.IncludesTimeCodeDefault()
        single = (not interval.isEmpty and interval.min == interval.max
                  and math.isfinite(interval.min))
        if single and not include_default:
            return cls(frame=interval.min)
        return cls(interval=interval, include_default=include_default)

    def to_range(self) -> UsdValidation.ValidationTimeRange:
        if self.frame is not None:
            return UsdValidation.ValidationTimeRange(Usd.TimeCode(self.frame))
        return UsdValidation.ValidationTimeRange(self.interval, self.include_default)

    def codes(self, *attrs: Usd.Attribute) -> list[Usd.TimeCode]:
        """The time codes to evaluate ``attrs`` at: default first, then samples in order.

        The default time is skipped when one of ``attrs`` is animated with no default
        value (a points cache): nothing renders at the default time then, only frames.
        """
        if self.frame is not None:
            return [Usd.TimeCode(self.frame)]
        attrs = [attr for attr in attrs if attr]
        codes = ([Usd.TimeCode.Default()]
                 if self.include_default and not any(map(_samples_only, attrs)) else [])
        if self.interval.isEmpty:
            return codes
        samples: set[float] = set()
        for attr in attrs:
            samples.update(attr.GetTimeSamplesInInterval(self.interval))
        return codes + [Usd.TimeCode(t) for t in sorted(samples)]


def _samples_only(attr: Usd.Attribute) -> bool:
    """Animated, with no default value in any layer."""
    return attr.GetNumTimeSamples() > 0 and not any(
        spec.HasDefaultValue() for spec in attr.GetPropertyStack(Usd.TimeCode.Default()))


def _time_of(code: Usd.TimeCode) -> float | None:
    return None if code.IsDefault() else float(code.GetValue())


def _at(code: Usd.TimeCode) -> str:
    return "" if code.IsDefault() else f" at time {code.GetValue():g}"


# ---------------------------------------------------------------------------------------
# Where an opinion lives (the `file` of a finding)
# ---------------------------------------------------------------------------------------

def _root_layer(stage: Usd.Stage) -> str:
    return stage.GetRootLayer().identifier


def _prim_layer(prim: Usd.Prim, info_key: str | None = None) -> str:
    """The strongest layer with a spec for ``prim`` (holding ``info_key``, if given)."""
    stack = prim.GetPrimStack()
    for spec in stack:
        if info_key is None or spec.HasInfo(info_key):
            return spec.layer.identifier
    return stack[0].layer.identifier if stack else _root_layer(prim.GetStage())


def _attr_layer(attr: Usd.Attribute, code: Usd.TimeCode) -> str:
    """The strongest layer holding the value of ``attr`` at ``code``."""
    stack = attr.GetPropertyStack(code)
    for spec in stack:
        if code.IsDefault():
            if spec.HasDefaultValue():
                return spec.layer.identifier
        elif spec.layer.GetNumTimeSamplesForPath(spec.path) > 0:
            return spec.layer.identifier
    return stack[0].layer.identifier if stack else _prim_layer(attr.GetPrim())


def _prim_finding(check: "Check", prim: Usd.Prim, code: str, message: str,
                  *, info_key: str | None = None, time: Usd.TimeCode | None = None,
                  severity: str | None = None) -> Finding:
    return Finding(severity or check.severity, check.name, _prim_layer(prim, info_key),
                   str(prim.GetPath()), None, None if time is None else _time_of(time),
                   message + ("" if time is None else _at(time)), code)


def _attr_finding(check: "Check", attr: Usd.Property, code: str, message: str,
                  time: Usd.TimeCode = Usd.TimeCode.Default(),
                  severity: str | None = None) -> Finding:
    layer = (_attr_layer(attr, time) if isinstance(attr, Usd.Attribute)
             else _prim_layer(attr.GetPrim()))
    return Finding(severity or check.severity, check.name, layer, str(attr.GetPrim().GetPath()),
                   attr.GetName(), _time_of(time), message + _at(time), code)


# ---------------------------------------------------------------------------------------
# The HairShadingAPI parameters, as the schema registry defines them
# ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class HairParam:
    """One HairShadingAPI attribute: what the schema says about it."""

    name: str
    type_name: Sdf.ValueTypeName
    display_name: str
    display_group: str
    fallback: object
    minimum: np.ndarray | None      # hard limits, shape () or (3,)
    maximum: np.ndarray | None
    soft_minimum: np.ndarray | None
    allowed_tokens: tuple[str, ...]

    @property
    def label(self) -> str:
        """Artist name: 'Specular Roughness', 'Multiple Scattering Glints Spread', ..."""
        group = self.display_group.replace(":", " ")
        if not group or group.split()[-1] in self.display_name:
            return self.display_name  # 'Shading Model', not 'Model Shading Model'
        return f"{group} {self.display_name}"

    @property
    def is_width(self) -> bool:
        return self.display_name in _WIDTH_DISPLAY_NAMES

    @property
    def width(self) -> int:
        """Components per value: 3 for colors, 1 for scalars."""
        return 3 if _category(self.type_name) == "vec3" else 1


def _limit(limits: dict, kind: str, bound: str) -> np.ndarray | None:
    value = limits.get(kind, {}).get(bound)
    return None if value is None else np.asarray(value, dtype=np.float64)


@functools.lru_cache(maxsize=1)
def hair_params() -> dict[str, HairParam]:
    """Every HairShadingAPI attribute by name, read from the schema registry."""
    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(SCHEMA_NAME)
    params = {}
    for name in definition.GetPropertyNames():
        attr = definition.GetAttributeDefinition(name)
        if not attr:
            continue
        limits = attr.GetMetadata("limits") or {}
        params[name] = HairParam(
            name=name,
            type_name=attr.GetTypeName(),
            display_name=attr.GetMetadata("displayName") or name,
            display_group=attr.GetMetadata("displayGroup") or "",
            fallback=attr.GetFallbackValue(),
            minimum=_limit(limits, "hard", "minimum"),
            maximum=_limit(limits, "hard", "maximum"),
            soft_minimum=_limit(limits, "soft", "minimum"),
            allowed_tokens=tuple(str(t) for t in (attr.GetMetadata("allowedTokens") or ())),
        )
    return params


_NUMBER_TYPES = {Sdf.ValueTypeNames.Float.type, Sdf.ValueTypeNames.Double.type,
                 Sdf.ValueTypeNames.Half.type, Sdf.ValueTypeNames.Int.type}
_VEC3_TYPES = {Sdf.ValueTypeNames.Float3.type, Sdf.ValueTypeNames.Double3.type,
               Sdf.ValueTypeNames.Half3.type}
_TOKEN_TYPES = {Sdf.ValueTypeNames.Token.type, Sdf.ValueTypeNames.String.type}


def _category(type_name: Sdf.ValueTypeName) -> str:
    """What a value type can carry: 'number', 'vec3', 'token', 'bool' or its own name."""
    scalar = type_name.scalarType.type
    if scalar in _NUMBER_TYPES:
        return "number"
    if scalar in _VEC3_TYPES:
        return "vec3"
    if scalar in _TOKEN_TYPES:
        return "token"
    if scalar == Sdf.ValueTypeNames.Bool.type:
        return "bool"
    return str(type_name.scalarType)


def _param_of(attr_name: str) -> HairParam | None:
    """The parameter an attribute or its primvar override (primvars:hair:...) sets."""
    if attr_name.startswith(_PRIMVARS_PREFIX):
        attr_name = attr_name[len(_PRIMVARS_PREFIX):]
    return hair_params().get(attr_name)


def _hair_primvars(prim: Usd.Prim) -> list[UsdGeom.Primvar]:
    """The authored primvars:hair:* that reach ``prim``: its own and the constant ones it
    inherits from ancestors (USD primvar inheritance), as usdhair.usd.params reads them."""
    return [primvar for primvar in UsdGeom.PrimvarsAPI(prim).FindPrimvarsWithInheritance()
            if str(primvar.GetPrimvarName()).startswith(_PARAM_PREFIX)
            and primvar.HasAuthoredValue()]


def _hair_attributes(prim: Usd.Prim) -> list[tuple[Usd.Attribute, HairParam]]:
    """What sets parameters on ``prim``, with the parameter each sets.

    The authored hair:* attributes (read only when the prim has the API) and the primvar
    overrides that reach it. Unauthored attributes resolve to the schema fallback, which
    lies inside its limits.
    """
    found = []
    if prim.HasAPI(SCHEMA_NAME):
        for attr in prim.GetAuthoredAttributes():
            param = hair_params().get(attr.GetName())
            if param is not None:
                found.append((attr, param))
    for primvar in _hair_primvars(prim):
        param = hair_params().get(str(primvar.GetPrimvarName()))
        if param is not None:
            found.append((primvar.GetAttr(), param))
    return found


def _numbers(value, width: int) -> np.ndarray:
    """A numeric value or array as a float64 array of shape (n,) or (n, 3)."""
    array = np.asarray(value, dtype=np.float64)
    return array.reshape(-1, 3) if width == 3 else array.reshape(-1)


def _authored_type(attr: Usd.Attribute) -> Sdf.ValueTypeName:
    """The type the strongest spec authors (a schema attribute reports the schema's type
    from GetTypeName even where a layer defines it as, say, a string)."""
    for spec in attr.GetPropertyStack():
        if spec.typeName:
            return spec.typeName
    return attr.GetTypeName()


def _effective(prim: Usd.Prim, name: str, code: Usd.TimeCode) -> np.ndarray:
    """Every value parameter ``name`` takes on ``prim`` at ``code``, over all its curves.

    A primvar override replaces the attribute's value per curve, so when one is authored
    only its (flattened) values count.
    """
    param = hair_params()[name]
    value = None
    primvar = UsdGeom.PrimvarsAPI(prim).FindPrimvarWithInheritance(name)
    if primvar and primvar.HasAuthoredValue():
        value = primvar.ComputeFlattened(code)
    if value is None:
        attr = prim.GetAttribute(name)
        # An attribute authored with another type is ParameterOverrides' AuthoredType error;
        # the other checks see the fallback instead of failing on it.
        if attr and _authored_type(attr).type == param.type_name.type:
            value = attr.Get(code)
    if value is None:
        value = param.fallback
    category = _category(param.type_name)
    if category in ("number", "vec3"):
        return _numbers(value, param.width)
    if category == "bool":
        return np.asarray(value, dtype=bool).reshape(-1)
    items = [value] if isinstance(value, str) else list(value)
    return np.asarray([str(v) for v in items], dtype=object)


def _fmt(value) -> str:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0:
        return f"{float(array):g}"
    return "(" + ", ".join(f"{float(v):g}" for v in array.reshape(-1)) + ")"


# ---------------------------------------------------------------------------------------
# Checks: the registry entries
# ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class Check:
    """One validator: its name, what it runs on, its function and its fixers."""

    name: str
    doc: str
    severity: str                       # severity of its usual finding
    run: Callable[..., list[Finding]]   # (prim | stage, TimeSelection) -> findings
    schema_type: str | None = None      # TfType name; None for stage checks
    time_dependent: bool = False
    fixers: tuple[Callable[[], UsdValidation.ValidationFixer], ...] = ()

    @property
    def is_stage_check(self) -> bool:
        return self.schema_type is None

    def applies_to(self, prim: Usd.Prim) -> bool:
        """Same rule as UsdValidationContext: the prim IsA the type or has it applied."""
        schema = Usd.SchemaRegistry.GetSchemaTypeName(Tf.Type.FindByName(self.schema_type))
        return prim.IsA(schema) or schema in prim.GetAppliedSchemas()


def _is_curves(prim: Usd.Prim) -> bool:
    return prim.IsA(UsdGeom.BasisCurves)


# --- HairShadingAPI values ---------------------------------------------------------------

def _check_limits(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Hard limits, non-finite values and zero widths, at every selected time."""
    if not _is_curves(prim):
        return []  # usdhair:ApiOnCurvesOnly reports it; nothing here is rendered
    findings = []
    for attr, param in _hair_attributes(prim):
        if _category(param.type_name) not in ("number", "vec3"):
            continue
        if (_category(attr.GetTypeName()) != _category(param.type_name)
                or _authored_type(attr).type != attr.GetTypeName().type):
            continue  # usdhair:ParameterOverrides reports the wrong type
        override = attr.GetName().startswith(_PRIMVARS_PREFIX)
        what = f"{param.label}{' override' if override else ''}"
        for code in times.codes(attr):
            value = attr.Get(code)
            if value is None:
                continue
            findings += _value_findings(check, attr, param, what, _numbers(value, param.width),
                                        attr.GetTypeName().isArray, code)
    return findings


def _value_findings(check, attr, param, what, values, is_array, code) -> list[Finding]:
    """Findings for one value (shape (n,) or (n, 3): one row per element) of ``attr``."""
    findings = []

    def report(code_name: str, mask: np.ndarray, problem: str):
        index = np.flatnonzero(mask if mask.ndim == 1 else mask.any(axis=1))
        if not index.size:
            return
        if is_array:
            detail = (f"has {index.size} of {len(values)} values {problem} (first: element "
                      f"{index[0]} = {_fmt(values[index[0]])})")
        else:
            detail = f"is {_fmt(values[0])}, {problem}"
        findings.append(_attr_finding(check, attr, code_name, f"{what} {detail}", code))

    finite = np.isfinite(values)
    report("NonFiniteValue", ~finite, "NaN or infinite")
    safe = np.where(finite, values, 0.0)
    if param.minimum is not None:
        by_hand = (f"; 0 is not renderable either, set at least {_fmt(param.soft_minimum)} by "
                   "hand" if param.is_width and param.soft_minimum is not None else "")
        report("OutOfHardLimits", finite & (safe < param.minimum),
               f"below its hard minimum {_fmt(param.minimum)}{by_hand}")
    if param.maximum is not None:
        report("OutOfHardLimits", finite & (safe > param.maximum),
               f"above its hard maximum {_fmt(param.maximum)}")
    if param.is_width:
        hint = (f"; use at least its soft minimum {_fmt(param.soft_minimum)}"
                if param.soft_minimum is not None else "")
        report("ZeroWidth", finite & (safe == 0.0),
               f"zero: a zero-width (delta) lobe cannot be rendered{hint}")
    return findings


def _check_tokens(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Token parameters (hair:model, ...) and their overrides must be allowed tokens."""
    if not _is_curves(prim):
        return []
    findings = []
    for attr, param in _hair_attributes(prim):
        if not param.allowed_tokens or _category(attr.GetTypeName()) != "token":
            continue
        for code in times.codes(attr):
            value = attr.Get(code)
            if value is None:
                continue
            values = [str(v) for v in value] if attr.GetTypeName().isArray else [str(value)]
            bad = sorted({v for v in values if v not in param.allowed_tokens})
            for token in bad:
                guess = difflib.get_close_matches(token, param.allowed_tokens, n=1)
                hint = f"; did you mean '{guess[0]}'?" if guess else ""
                findings.append(_attr_finding(
                    check, attr, "TokenNotAllowed",
                    f"{param.label} is '{token}', not one of "
                    f"{', '.join(param.allowed_tokens)}{hint}", code))
    return findings


def _check_overrides(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Unknown hair:* names, and primvar overrides usdhair.usd.params would refuse: wrong type,
    interpolation or elementSize, or an inherited constant that is not one value."""
    if not _is_curves(prim):
        return []
    params = hair_params()
    has_api = prim.HasAPI(SCHEMA_NAME)
    findings = []

    def unknown(attr, name):
        guess = difflib.get_close_matches(name, params, n=1)
        hint = f" (did you mean {guess[0]}?)" if guess else ""
        findings.append(_attr_finding(
            check, attr, "UnknownParameter",
            f"{name} is not a {SCHEMA_NAME} parameter{hint}; it has no effect",
            severity="warning"))

    for attr in prim.GetAuthoredAttributes():
        name = attr.GetName()
        if not name.startswith(_PARAM_PREFIX):
            continue
        if name not in params:
            unknown(attr, name)
        elif (authored := _authored_type(attr)).type != params[name].type_name.type:
            findings.append(_attr_finding(
                check, attr, "AuthoredType",
                f"{name} is authored as {authored}, but the schema type is "
                f"{params[name].type_name}: the renderer refuses it"))
        elif not has_api:
            findings.append(_attr_finding(
                check, attr, "IgnoredWithoutApi",
                f"{name} is authored but the prim does not have {SCHEMA_NAME}, so it is "
                f"ignored; apply the API or author primvars:{name}", severity="warning"))
    for primvar in _hair_primvars(prim):
        name, attr = str(primvar.GetPrimvarName()), primvar.GetAttr()
        param = params.get(name)
        if param is None:
            unknown(attr, name)
            continue
        findings += _override_findings(check, prim, primvar, param, times)
    return findings


def _override_findings(check, prim, primvar, param, times) -> list[Finding]:
    attr = primvar.GetAttr()
    findings = []
    want, got = _category(param.type_name), _category(primvar.GetTypeName())
    if want != got:
        findings.append(_attr_finding(
            check, attr, "OverrideType",
            f"overrides {param.label} ({param.type_name}) with {primvar.GetTypeName()} "
            f"values; use {param.type_name}[]"))
    interpolation = primvar.GetInterpolation()
    if interpolation not in (UsdGeom.Tokens.constant, UsdGeom.Tokens.uniform):
        findings.append(_attr_finding(
            check, attr, "OverrideInterpolation",
            f"overrides {param.label} with '{interpolation}' interpolation; per-strand "
            "overrides must be 'constant' or 'uniform' (one value per curve)"))
    if primvar.GetElementSize() != 1:
        findings.append(_attr_finding(
            check, attr, "OverrideElementSize",
            f"overrides {param.label} with elementSize {primvar.GetElementSize()}; it must "
            "be 1 (one value per curve)"))
    if attr.GetPrim() != prim and attr.GetTypeName().isArray:
        # Inherited from an ancestor: usdhair:PrimvarSizes only sees the curves' own.
        for code in times.codes(attr):
            value = primvar.ComputeFlattened(code)
            if value is not None and len(value) != 1:
                findings.append(_attr_finding(
                    check, attr, "PrimvarSizeMismatch",
                    f"has {len(value)} values but 'constant' interpolation needs 1", code))
    return findings


def _ms_params() -> list[str]:
    return [name for name in hair_params() if name.startswith("hair:ms:")]


def _check_unlinked(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """An unlinked multiple-scattering set left entirely at its fallbacks."""
    if not _is_curves(prim):
        return []
    linked_attr = prim.GetAttribute("hair:multipleScattering:linked")
    enable_attr = prim.GetAttribute("hair:multipleScattering:enable")
    ms_attrs = [prim.GetAttribute(name) for name in _ms_params()]
    findings = []
    for code in times.codes(linked_attr, enable_attr, *ms_attrs):
        linked = _effective(prim, "hair:multipleScattering:linked", code)
        enabled = _effective(prim, "hair:multipleScattering:enable", code)
        if linked.all() or not enabled.any():
            continue
        at_fallback = all(
            np.all(_effective(prim, name, code)
                   == _numbers(hair_params()[name].fallback, hair_params()[name].width))
            for name in _ms_params())
        if at_fallback:
            findings.append(_attr_finding(
                check, linked_attr, "UnlinkedNothingAuthored",
                "Multiple Scattering is unlinked but nothing is authored under hair:ms:* — "
                "renders as the fallback look (unlinking copies nothing)", code))
    return findings


_ARTIST_LOBES = ("specular", "transmission", "subspecular", "glints")


def _renders_black(prim: Usd.Prim, code: Usd.TimeCode) -> str | None:
    """Why every curve of ``prim`` renders black at ``code``, or None if some light remains.

    Conservative: a part counts as off only when it is off on every curve (all scales
    zero, or all colors black), so mixed per-curve overrides never warn.
    """
    def off(scale: str, color: str) -> bool:
        return bool(np.all(_effective(prim, scale, code) == 0.0)
                    or np.all(_effective(prim, color, code) == 0.0))

    def artist_set_off(prefix: str) -> bool:
        return all(off(f"{prefix}{lobe}:scale", f"{prefix}{lobe}:color")
                   for lobe in _ARTIST_LOBES)

    def zero(name: str) -> bool:
        return bool(np.all(_effective(prim, name, code) == 0.0))

    reasons = []
    for model in sorted(set(_effective(prim, "hair:model", code))):
        if model == "artist":
            if not artist_set_off("hair:"):
                return None
            linked = _effective(prim, "hair:multipleScattering:linked", code)
            ms_sets = (["hair:"] if linked.any() else []) + (["hair:ms:"] if not linked.all()
                                                           else [])
            volume_diffuse_off = (off("hair:volumeDiffuse:scale", "hair:volumeDiffuse:color")
                                  or zero("hair:multipleScattering:backwardDensity"))
            volume_transmission_off = (
                off("hair:volumeTransmission:scale", "hair:volumeTransmission:color")
                or zero("hair:multipleScattering:forwardDensity"))
            ms_off = (not _effective(prim, "hair:multipleScattering:enable", code).any()
                      or all(artist_set_off(prefix) for prefix in ms_sets)
                      or (volume_diffuse_off and volume_transmission_off))
            if not ms_off:
                return None
            reasons.append("Specular, Transmission, Subspecular and Glints all have zero "
                           "scale or black color, and multiple scattering is off or zero")
        elif model == "kajiyaKay":
            if not (off("hair:kajiyaKay:diffuse:scale", "hair:kajiyaKay:diffuse:color")
                    and off("hair:kajiyaKay:specular:scale", "hair:kajiyaKay:specular:color")):
                return None
            reasons.append("Kajiya-Kay diffuse and specular both have zero scale or black "
                           "color")
        else:
            return None  # physical: no artist scale turns it off; unknown: see AllowedTokens
    return "; ".join(reasons) or None


def _check_black(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    if not _is_curves(prim):
        return []
    attrs = [attr for attr, _ in _hair_attributes(prim)]
    findings = []
    for code in times.codes(*attrs):
        why = _renders_black(prim, code)
        if why:
            findings.append(_prim_finding(check, prim, "RendersBlack",
                                          f"{why}: this hair renders black", time=code))
    return findings


# Below this forward fraction of the normalized multiple-scattering function (brightest
# channel, θ = 0) dual scattering misses much of the multiple scattering: on the slab of
# docs/dual_scattering.md ("Where dual scattering holds") DS/MC is 0.47-1.04 at af = 0.62,
# 0.27-0.70 at af = 0.49 and 0.08-0.35 at af = 0.30, against 0.75-1.16 at af = 0.74
# (two or more free paths deep; bench_dual.py --section fidelity).
FORWARD_FRACTION_WARN = 0.6


@functools.lru_cache(maxsize=256)
def _forward_fraction(row_bytes: bytes, db: float) -> float:
    """af(θ = 0) of the brightest channel of one normalized multiple-scattering set."""
    from usdhair.shading import dual_tables

    row = np.frombuffer(row_bytes, np.float64)
    tables = dual_tables.build_one_set(row, db, n_theta=3)   # θ = −90°, 0°, 90°
    af, ab = tables["af"][1], tables["ab"][1]
    if not np.any(af + ab > 0.0):
        return 1.0  # a set that scatters nothing is RendersBlack's concern, not this one
    return float(af[int(np.argmax(af + ab))])


def _check_dual_fidelity(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """A multiple-scattering set whose normalized function sends most energy backward, where
    dual scattering under-estimates the multiple scattering several times over."""
    from usdhair.usd import params as params_mod
    from usdhair.shading import layout as L

    if not _is_curves(prim):
        return []
    counts_attr = UsdGeom.BasisCurves(prim).GetCurveVertexCountsAttr()
    attrs = [attr for attr, _ in _hair_attributes(prim)]
    findings = []
    for code in times.codes(counts_attr, *attrs):
        counts = counts_attr.Get(code)
        if not counts:
            continue
        try:
            values = params_mod.read_curve_params(prim, code, len(counts))
        except Exception:  # noqa: BLE001 - malformed values are ParameterLimits' findings
            continue
        on = (values.model == L.MODEL_ARTIST) & (values.ms[:, L.MS_ENABLE] > 0.5)
        if not on.any():
            continue
        keys = np.concatenate([values.ms_single[on].astype(np.float64),
                               values.ms[on, L.MS_BACKWARD_DENSITY:L.MS_BACKWARD_DENSITY + 1]], axis=1)
        unique, curves = np.unique(keys, axis=0, return_counts=True)
        worst, affected = 1.0, 0
        for key, n in zip(unique, curves):
            af = _forward_fraction(np.ascontiguousarray(key[:-1]).tobytes(), float(key[-1]))
            if af < FORWARD_FRACTION_WARN:
                worst, affected = min(worst, af), affected + int(n)
        if affected:
            share = "every curve" if affected == int(on.sum()) else f"{affected} of {int(on.sum())} curves"
            findings.append(_prim_finding(
                check, prim, "BackwardDominatedMultipleScattering",
                f"the multiple-scattering set of {share} is backward-dominated (normalized "
                f"forward fraction af = {worst:.2f} < {FORWARD_FRACTION_WARN} at normal "
                "incidence): dual scattering under-estimates its multiple scattering several "
                "times over (docs/dual_scattering.md). Raise Transmission or lower Specular, "
                "Subspecular and Glints in the multiple-scattering set (unlink it to keep the direct look), "
                "or check against --integrator path", time=code))
    return findings


def _check_without_api(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Limits, tokens and override rules for curves without the API (the API's own
    validators cover curves with it)."""
    if prim.HasAPI(SCHEMA_NAME):
        return []
    return (_check_limits(check, prim, times) + _check_tokens(check, prim, times)
            + _check_overrides(check, prim, times))


def _check_api_target(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    if _is_curves(prim):
        return []
    kind = f"a {prim.GetTypeName()}" if prim.GetTypeName() else "a typeless prim"
    return [_prim_finding(
        check, prim, "ApiOnNonCurves",
        f"{SCHEMA_NAME} is applied to {kind}, but it only applies to BasisCurves; it has no "
        "effect here", info_key="apiSchemas")]


# --- BasisCurves topology ------------------------------------------------------------------

def _valid_counts(counts: np.ndarray, curve_type: str, basis: str, wrap: str):
    """(mask of valid vertex counts, the rule in words), per UsdGeomBasisCurves' docs.

    Its validity table, with its '>' read as '>=' (its own example counts need that):
    linear nonperiodic n >= 2, linear periodic n >= 3; cubic nonperiodic
    (n - 4) % vstep == 0 with n >= 4; cubic periodic n % vstep == 0; pinned bspline and
    catmullRom n >= 2 (pinned bezier is nonperiodic); vstep is 3 for bezier, 1 otherwise.
    Every curve also needs n >= 2, one segment at least.
    """
    if curve_type == UsdGeom.Tokens.linear:
        if wrap == UsdGeom.Tokens.periodic:
            return counts >= 3, "linear periodic curves need at least 3 vertices"
        return counts >= 2, "linear curves need at least 2 vertices"
    if curve_type != UsdGeom.Tokens.cubic:
        return None, ""
    vstep = 3 if basis == UsdGeom.Tokens.bezier else 1
    if wrap == UsdGeom.Tokens.periodic:
        rule = "a multiple of 3 vertices" if vstep == 3 else "at least 2 vertices"
        return (counts >= 2) & (counts % vstep == 0), f"periodic {basis} curves need {rule}"
    if wrap == UsdGeom.Tokens.pinned and vstep == 1:
        return counts >= 2, f"pinned {basis} curves need at least 2 vertices"
    if vstep == 3:
        return ((counts >= 4) & ((counts - 4) % 3 == 0),
                "nonperiodic bezier curves need 4 + 3k vertices (4, 7, 10, ...)")
    return counts >= 4, f"nonperiodic {basis} curves need at least 4 vertices"


def _check_topology(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    curves = UsdGeom.BasisCurves(prim)
    counts_attr, points_attr = curves.GetCurveVertexCountsAttr(), curves.GetPointsAttr()
    widths_attr = curves.GetWidthsAttr()
    findings = []
    for code in times.codes(counts_attr, points_attr, widths_attr):
        counts = np.asarray(counts_attr.Get(code) or [], dtype=np.int64)
        points = np.asarray(points_attr.Get(code) or [], dtype=np.float64).reshape(-1, 3)
        findings += _topology_findings(check, curves, counts, points, code)
        widths = widths_attr.Get(code)
        if widths is not None and len(widths):
            w = np.asarray(widths, dtype=np.float64).reshape(-1)
            bad = np.flatnonzero(~np.isfinite(w))
            if bad.size:
                findings.append(_attr_finding(
                    check, widths_attr, "NonFiniteWidths",
                    f"{bad.size} of {w.size} widths are NaN or infinite (first: element "
                    f"{bad[0]})", code))
            negative = np.flatnonzero(np.isfinite(w) & (w < 0))
            if negative.size:
                findings.append(_attr_finding(
                    check, widths_attr, "NegativeWidths",
                    f"{negative.size} of {w.size} widths are negative (first: element "
                    f"{negative[0]} = {_fmt(w[negative[0]])})", code))
            if np.all(w == 0.0):
                findings.append(_attr_finding(
                    check, widths_attr, "ZeroWidths",
                    "every width is 0: these curves are invisible (no ray can hit them)", code,
                    severity="warning"))
    return findings


def _topology_findings(check, curves, counts, points, code) -> list[Finding]:
    counts_attr, points_attr = curves.GetCurveVertexCountsAttr(), curves.GetPointsAttr()
    findings = []
    negative = np.flatnonzero(counts < 0)
    if negative.size:
        findings.append(_attr_finding(
            check, counts_attr, "NegativeVertexCount",
            f"{negative.size} curves have a negative vertex count (first: curve "
            f"{negative[0]} = {counts[negative[0]]})", code))
    valid, rule = _valid_counts(counts, curves.GetTypeAttr().Get(code),
                                curves.GetBasisAttr().Get(code), curves.GetWrapAttr().Get(code))
    if valid is not None:
        invalid = np.flatnonzero(~valid & (counts >= 0))
        if invalid.size:
            findings.append(_attr_finding(
                check, counts_attr, "InvalidVertexCount",
                f"{invalid.size} of {counts.size} curves have a vertex count their basis "
                f"cannot have: {rule} (first: curve {invalid[0]} with {counts[invalid[0]]})",
                code))
    total = int(counts.sum())
    if total != len(points):
        findings.append(_attr_finding(
            check, counts_attr, "VertexCountMismatch",
            f"curveVertexCounts sum to {total} but there are {len(points)} points", code))
    nonfinite = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if nonfinite.size:
        findings.append(_attr_finding(
            check, points_attr, "NonFinitePoints",
            f"{nonfinite.size} of {len(points)} points are NaN or infinite (first: point "
            f"{nonfinite[0]})", code))
    if total == len(points) and counts.size and (counts > 0).all():
        offsets = np.concatenate(([0], np.cumsum(counts)[:-1]))
        low = np.minimum.reduceat(points, offsets, axis=0)
        high = np.maximum.reduceat(points, offsets, axis=0)
        coincident = (low == high).all(axis=1)
        if valid is not None:
            coincident &= valid  # a curve with a bad count is reported above already
        degenerate = np.flatnonzero(coincident)
        if degenerate.size:
            findings.append(_attr_finding(
                check, points_attr, "ZeroLengthCurve",
                f"{degenerate.size} of {counts.size} curves have all their points coincident "
                f"(zero length; first: curve {degenerate[0]}); they render as dots of their width", code,
                severity="warning"))
    return findings


# --- primvar sizes -------------------------------------------------------------------------

def _check_primvar_sizes(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Widths, normals and every primvar must have the size their interpolation implies."""
    curves = UsdGeom.BasisCurves(prim)
    counts_attr = curves.GetCurveVertexCountsAttr()
    targets = [(curves.GetWidthsAttr(), lambda: curves.GetWidthsInterpolation(), 1, None),
               (curves.GetNormalsAttr(), lambda: curves.GetNormalsInterpolation(), 1, None)]
    for primvar in UsdGeom.PrimvarsAPI(prim).GetPrimvarsWithValues():
        targets.append((primvar.GetAttr(), primvar.GetInterpolation,
                        max(primvar.GetElementSize(), 1), primvar))
    findings = []
    for attr, interpolation_of, element_size, primvar in targets:
        if not attr or not attr.HasAuthoredValue():
            continue
        indices_attr = primvar.GetIndicesAttr() if primvar is not None else None
        for code in times.codes(attr, counts_attr, *([indices_attr] if indices_attr else [])):
            counts = counts_attr.Get(code)
            if counts is None or any(c < 0 for c in counts):
                continue  # usdhair:CurveTopology reports it
            value = attr.Get(code)
            if value is None or not attr.GetTypeName().isArray:
                continue
            indices = primvar.GetIndices(code) if primvar is not None else None
            size = len(indices) if indices else len(value)
            findings += _size_findings(check, curves, attr, interpolation_of(), element_size,
                                       size, code)
            if indices:
                index = np.asarray(indices, dtype=np.int64)
                bad = np.flatnonzero((index < 0) | (index >= len(value)))
                if bad.size:
                    findings.append(_attr_finding(
                        check, attr, "PrimvarIndexOutOfRange",
                        f"{bad.size} indices point outside its {len(value)} values (first: "
                        f"index {bad[0]} = {index[bad[0]]})", code))
    return findings


def _data_sizes(curves: UsdGeom.BasisCurves, code: Usd.TimeCode) -> dict[str, int]:
    """Values each interpolation needs, in UsdGeomBasisCurves' documented order.

    Varying is derived from ComputeSegmentCounts with the documented table (segments + 1
    per nonperiodic or pinned curve, segments per periodic curve): USD 26.11's
    ComputeVaryingDataSize (and so ComputeInterpolationForSize) disagrees with that
    table for pinned cubic and periodic linear curves.
    """
    segments = list(curves.ComputeSegmentCounts(code))
    periodic = curves.GetWrapAttr().Get(code) == UsdGeom.Tokens.periodic
    return {
        str(UsdGeom.Tokens.constant): 1,
        str(UsdGeom.Tokens.uniform): curves.ComputeUniformDataSize(code),
        str(UsdGeom.Tokens.varying): sum(segments) + (0 if periodic else len(segments)),
        str(UsdGeom.Tokens.vertex): curves.ComputeVertexDataSize(code),
    }


def _size_findings(check, curves, attr, interpolation, element_size, size, code):
    if size % element_size:
        return [_attr_finding(check, attr, "PrimvarSizeMismatch",
                              f"has {size} values, not a multiple of its elementSize "
                              f"{element_size}", code)]
    count = size // element_size
    sizes = _data_sizes(curves, code)
    # On curves, faceVarying means varying (one value per segment end).
    want = sizes.get(str(interpolation) if interpolation != UsdGeom.Tokens.faceVarying
                     else str(UsdGeom.Tokens.varying))
    if want is None or count == want:
        return []
    fits = [name for name, needed in sizes.items() if needed == count]
    fit = (f"the size fits '{fits[0]}' interpolation" if fits else
           "the size fits no interpolation (" + ", ".join(f"{k} {v}" for k, v in sizes.items())
           + ")")
    return [_attr_finding(check, attr, "PrimvarSizeMismatch",
                          f"has {count} values but '{interpolation}' interpolation needs {want} "
                          f"on this topology; {fit}", code)]


# --- stage: camera and lights --------------------------------------------------------------

def _traverse(stage: Usd.Stage) -> Iterable[Usd.Prim]:
    return stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))


def _stage_finding(check: Check, stage: Usd.Stage, code: str, message: str,
                   severity: str | None = None) -> Finding:
    return Finding(severity or check.severity, check.name, _root_layer(stage), "/", None,
                   None, message, code)


def _is_camera(prim: Usd.Prim) -> bool:
    return bool(prim) and prim.IsActive() and prim.IsA(UsdGeom.Camera)


def _check_camera(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    findings = []
    prims = list(_traverse(stage))
    if not any(prim.IsA(UsdGeom.Camera) for prim in prims):
        findings.append(_stage_finding(check, stage, "NoCamera",
                                       "the stage has no Camera: there is nothing to render "
                                       "from"))
    for prim in prims:
        if prim.IsA(UsdRender.Settings) or prim.IsA(UsdRender.Product):
            rel = UsdRender.SettingsBase(prim).GetCameraRel()
            for target in rel.GetForwardedTargets():
                if not _is_camera(stage.GetPrimAtPath(target)):
                    findings.append(_attr_finding(
                        check, rel, "MissingRenderCamera",
                        f"points at <{target}>, which is not an active Camera on this stage"))
    settings_path = stage.GetMetadata("renderSettingsPrimPath")
    if settings_path:
        settings = stage.GetPrimAtPath(settings_path)
        if not (settings and settings.IsA(UsdRender.Settings)):
            findings.append(_stage_finding(
                check, stage, "MissingRenderSettings",
                f"renderSettingsPrimPath is <{settings_path}>, which is not a RenderSettings "
                "prim on this stage"))
    return findings


def _check_lights(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    lights = [prim for prim in _traverse(stage) if prim.HasAPI(UsdLux.LightAPI)]
    if not lights:
        return [_stage_finding(check, stage, "NoLight",
                               "the stage has no UsdLux light: the hair renders black unless the "
                               "renderer adds a light of its own")]
    findings = []
    for prim in lights:   # an area light of zero area emits nothing (a sphere of radius 0 is a point)
        sizes = ([UsdLux.RectLight(prim).GetWidthAttr(), UsdLux.RectLight(prim).GetHeightAttr()]
                 if prim.IsA(UsdLux.RectLight) else
                 [UsdLux.DiskLight(prim).GetRadiusAttr()] if prim.IsA(UsdLux.DiskLight) else [])
        for attr in sizes:
            for code in times.codes(attr):
                if attr.Get(code) == 0:
                    findings.append(_attr_finding(
                        check, attr, "ZeroAreaLight",
                        f"{attr.GetName()} is 0: this {prim.GetTypeName()} has no area and emits "
                        "nothing", code, severity="warning"))
    return findings


def _check_scene_readable(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
    """What the renderer refuses when it reads the stage (camera, render settings, light
    and mesh values, curve tokens...), when no other usdhair check has an error to show
    for it: so `usdhair validate` never passes a stage `usdhair render` rejects, and the
    same problem is not reported twice. Renders skip this check (they read the stage
    right after and report the same error)."""
    targets = list(_traverse(stage))
    if any(f.severity == "error" for f in _usdhair_findings(stage, targets, times)):
        return []
    return _scene_refusal(check, stage, times)


def _scene_refusal(check: Check, stage: Usd.Stage, times: TimeSelection) -> list[Finding]:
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
            build_light_table(scene.lights)   # reads the dome textures, as a render does
    except UsdHairError as error:
        file = error.file or _root_layer(stage)
        prim = stage.GetPrimAtPath(error.prim) if error.prim and Sdf.Path.IsValidPathString(error.prim) else None
        attr = prim.GetAttribute(error.attribute) if prim and error.attribute else None
        if attr and attr.HasAuthoredValue():
            file = _attr_layer(attr, time)   # the layer that authored the refused value
        return [Finding("error", check.name, file, error.prim or "/", error.attribute, times.frame,
                        error.message, "Unrenderable")]
    return []


# ---------------------------------------------------------------------------------------
# Fixers
# ---------------------------------------------------------------------------------------

def _site_attribute(error: UsdValidation.ValidationError) -> Usd.Attribute | None:
    for site in error.GetSites():
        if site.IsProperty():
            prop = site.GetProperty()
            attr = prop.GetPrim().GetAttribute(prop.GetName())
            if attr:
                return attr
    return None


def _site_prim(error: UsdValidation.ValidationError) -> Usd.Prim | None:
    for site in error.GetSites():
        if site.IsPrim() and site.GetPrim():
            return site.GetPrim()
    return None


def _can_edit(prim: Usd.Prim, edit_target: Usd.EditTarget) -> bool:
    stage = prim.GetStage()
    return (not prim.IsInstanceProxy() and edit_target.IsValid()
            and edit_target.GetLayer() in stage.GetLayerStack())


@dataclasses.dataclass
class _ClampPlan:
    """The clamped values of one attribute: default and every time sample."""

    default: object = None                         # clamped default, None when in range
    samples: dict = dataclasses.field(default_factory=dict)  # time -> clamped value
    samples_change: bool = False
    fixable: bool = True

    @property
    def needed(self) -> bool:
        return self.default is not None or self.samples_change


def _clamped(value, param: HairParam):
    """(clamped value in ``value``'s USD type, changed, fixable)."""
    values = _numbers(value, param.width)
    low = -np.inf if param.minimum is None else param.minimum
    high = np.inf if param.maximum is None else param.maximum
    clamped = np.clip(values, low, high)
    # NaN has no unambiguous clamp, and a width clamped to 0 is an unrenderable delta lobe.
    fixable = bool(np.isfinite(values).all()) and not (param.is_width and (clamped == 0).any())
    changed = not np.array_equal(clamped, values)
    if isinstance(value, (int, float)):
        typed = float(clamped.reshape(-1)[0])
    elif isinstance(value, (Gf.Vec3f, Gf.Vec3d, Gf.Vec3h)):
        typed = type(value)(*clamped.reshape(-1).tolist())
    else:  # Vt array: attributes accept numpy arrays of the same dtype
        typed = clamped.astype(np.asarray(value).dtype).reshape(np.asarray(value).shape)
    return typed, changed, fixable


def _clamp_plan(attr: Usd.Attribute) -> _ClampPlan | None:
    param = _param_of(attr.GetName())
    if param is None or _category(attr.GetTypeName()) not in ("number", "vec3") \
            or _category(attr.GetTypeName()) != _category(param.type_name):
        return None
    plan = _ClampPlan()
    if attr.HasAuthoredValue() and attr.Get(Usd.TimeCode.Default()) is not None:
        typed, changed, fixable = _clamped(attr.Get(Usd.TimeCode.Default()), param)
        plan.fixable &= fixable or not changed
        plan.default = typed if changed else None
    for t in attr.GetTimeSamples():
        typed, changed, fixable = _clamped(attr.Get(t), param)
        plan.fixable &= fixable or not changed
        plan.samples[t] = typed
        plan.samples_change |= changed
    return plan


def _clamp_can_apply(error, edit_target, time_code) -> bool:
    attr = _site_attribute(error)
    if attr is None or not _can_edit(attr.GetPrim(), edit_target):
        return False
    plan = _clamp_plan(attr)
    return plan is not None and plan.needed and plan.fixable


def _clamp_apply(error, edit_target, time_code) -> bool:
    """Clamp every opinion of the attribute (default and every time sample) to its limits.

    ``time_code`` is ignored: the whole attribute is clamped. All samples are read before
    any is written, and all are written when one changes, because samples in a stronger
    layer hide every sample of the weaker ones.
    """
    if not _clamp_can_apply(error, edit_target, time_code):
        return False
    attr = _site_attribute(error)
    plan = _clamp_plan(attr)
    with Usd.EditContext(attr.GetPrim().GetStage(), edit_target):
        if plan.default is not None:
            attr.Set(plan.default, Usd.TimeCode.Default())
        if plan.samples_change:
            for t, value in plan.samples.items():
                attr.Set(value, Usd.TimeCode(t))
    after = _clamp_plan(attr)
    return after is not None and not after.needed


def _remove_api_can_apply(error, edit_target, time_code) -> bool:
    prim = _site_prim(error)
    return bool(prim) and prim.HasAPI(SCHEMA_NAME) and not _is_curves(prim) \
        and _can_edit(prim, edit_target)


def _remove_api_apply(error, edit_target, time_code) -> bool:
    prim = _site_prim(error)
    if not _remove_api_can_apply(error, edit_target, time_code):
        return False
    with Usd.EditContext(prim.GetStage(), edit_target):
        prim.RemoveAPI(SCHEMA_NAME)
    return not prim.HasAPI(SCHEMA_NAME)


CLAMP_FIXER = "usdhair:ClampToHardLimits"
REMOVE_API_FIXER = "usdhair:RemoveHairShadingAPI"


def _clamp_fixer() -> UsdValidation.ValidationFixer:
    return UsdValidation.ValidationFixer(
        name=CLAMP_FIXER,
        description="clamp every value (default and time samples) to the schema's hard "
                    "limits",
        fixerImplFn=_clamp_apply, canApplyFn=_clamp_can_apply,
        keywords=[KEYWORD], errorName="OutOfHardLimits")


def _remove_api_fixer() -> UsdValidation.ValidationFixer:
    return UsdValidation.ValidationFixer(
        name=REMOVE_API_FIXER,
        description=f"remove {SCHEMA_NAME} from a prim that is not BasisCurves",
        fixerImplFn=_remove_api_apply, canApplyFn=_remove_api_can_apply,
        keywords=[KEYWORD], errorName="ApiOnNonCurves")


# ---------------------------------------------------------------------------------------
# The validators
# ---------------------------------------------------------------------------------------

CHECKS: tuple[Check, ...] = (
    Check("usdhair:ParameterLimits",
          "HairShadingAPI values and primvars:hair:* overrides lie inside the schema's hard "
          "limits, are finite, and no Roughness or Spread is 0, at every time sample.",
          "error", _check_limits, SCHEMA_TYPE_NAME, True, (_clamp_fixer,)),
    Check("usdhair:AllowedTokens",
          "Token parameters (hair:model, hair:physical:colorMode) hold one of the schema's "
          "allowedTokens.",
          "error", _check_tokens, SCHEMA_TYPE_NAME, True),
    Check("usdhair:ParameterOverrides",
          "hair:* names exist in the schema; primvar overrides have the parameter's type and "
          "constant or uniform interpolation.",
          "error", _check_overrides, SCHEMA_TYPE_NAME),
    Check("usdhair:UnlinkedFallbacks",
          "An unlinked multiple-scattering set has something authored under hair:ms:*.",
          "warning", _check_unlinked, SCHEMA_TYPE_NAME, True),
    Check("usdhair:RendersBlack",
          "Some lobe of the hair can reflect light (not every scale or color is zero).",
          "warning", _check_black, SCHEMA_TYPE_NAME, True),
    Check("usdhair:DualScatteringFidelity",
          "The normalized multiple-scattering set is not backward-dominated (forward "
          "fraction at least 0.6), where dual scattering holds (docs/dual_scattering.md).",
          "warning", _check_dual_fidelity, SCHEMA_TYPE_NAME, True),
    Check("usdhair:StrandOverrides",
          "On BasisCurves without HairShadingAPI, the primvars:hair:* overrides (which "
          "usdhair still reads) pass the same checks as on curves with it.",
          "error", _check_without_api,
          _CURVES_TYPE_NAME, True, (_clamp_fixer,)),
    Check("usdhair:ApiOnCurvesOnly",
          "HairShadingAPI is applied only to BasisCurves.",
          "error", _check_api_target, SCHEMA_TYPE_NAME, False, (_remove_api_fixer,)),
    Check("usdhair:CurveTopology",
          "BasisCurves vertex counts fit their basis and their points; points and widths are "
          "finite, widths non-negative, no curve has zero length.",
          "error", _check_topology, _CURVES_TYPE_NAME, True),
    Check("usdhair:PrimvarSizes",
          "Widths, normals and primvars of BasisCurves have the size their interpolation "
          "needs; indices stay in range.",
          "error", _check_primvar_sizes, _CURVES_TYPE_NAME, True),
    Check("usdhair:RenderCamera",
          "The stage has a camera, and render settings and products point at one.",
          "error", _check_camera),
    Check("usdhair:Lights",
          "The stage has at least one UsdLux light, and no rect or disk light of zero area.",
          "warning", _check_lights),
    Check("usdhair:SceneReadable",
          "The renderer can read the stage: camera, render settings, lights, meshes and "
          "curves hold values it accepts (its first refusal is reported).",
          "error", _check_scene_readable),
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
        return [Finding("error", check.name, _root_layer(stage), str(where.GetPath()), None,
                        None, f"validator failed: {type(exc).__name__}: {exc} "
                              f"({os.path.basename(frame.filename)}:{frame.lineno})",
                        "InternalError")]


def _to_validation_error(stage: Usd.Stage, finding: Finding) -> UsdValidation.ValidationError:
    path = Sdf.Path(finding.prim_path)
    if finding.attribute:
        path = path.AppendProperty(finding.attribute)
    layer = Sdf.Layer.Find(finding.file)
    site = (UsdValidation.ValidationErrorSite(stage, path, layer) if layer
            else UsdValidation.ValidationErrorSite(stage, path))
    return UsdValidation.ValidationError(finding.code, _TYPE_OF_SEVERITY[finding.severity],
                                         [site], finding.message)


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
    return {check.name.split(":", 1)[1]: {
                "doc": check.doc,
                "keywords": [KEYWORD],
                "schemaTypes": [] if check.is_stage_check else [check.schema_type],
                "isTimeDependent": check.time_dependent}
            for check in CHECKS}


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
        metadata = UsdValidation.ValidatorMetadata(
            name=check.name, **plug_info[check.name.split(":", 1)[1]])
        if check.is_stage_check:
            registry.RegisterStageValidator(metadata, task, fixers)
        else:
            registry.RegisterPrimValidator(metadata, task, fixers)


_register()


def usdhair_validators() -> list[UsdValidation.Validator]:
    """Our validators as registered with USD (what other tooling runs)."""
    registry = UsdValidation.ValidationRegistry()
    return [registry.GetOrLoadValidatorByName(check.name) for check in CHECKS]


# ---------------------------------------------------------------------------------------
# check_stage: what the renderer calls
# ---------------------------------------------------------------------------------------

def _stock_metadata() -> list[UsdValidation.ValidatorMetadata]:
    return [m for m in UsdValidation.ValidationRegistry().GetAllValidatorMetadata()
            if not m.isSuite and not str(m.name).startswith(KEYWORD + ":")]


def _site_location(stage: Usd.Stage, site) -> tuple[str, str | None, str]:
    """(prim path, attribute, layer identifier) of a UsdValidation error site."""
    layer = site.GetLayer() if site.IsValid() else None
    if site.IsProperty():
        prop = site.GetProperty()
        prim, attr = prop.GetPrim(), prop.GetPrim().GetAttribute(prop.GetName())
        if layer:
            file = layer.identifier
        elif attr:
            file = _attr_layer(attr, Usd.TimeCode.Default())
        else:  # a relationship
            file = _prim_layer(prim)
        return str(prim.GetPath()), prop.GetName(), file
    if site.IsPrim() and site.GetPrim():
        prim = site.GetPrim()
        file = layer.identifier if layer else (
            _root_layer(stage) if prim.IsPseudoRoot() else _prim_layer(prim))
        return str(prim.GetPath()), None, file
    spec = site.GetPropertySpec() or site.GetPrimSpec()
    if spec:
        path = spec.path
        attribute = path.name if path.IsPropertyPath() else None
        return str(path.GetPrimPath()), attribute, spec.layer.identifier
    return "/", None, layer.identifier if layer else _root_layer(stage)


def findings_from_errors(stage: Usd.Stage, errors) -> list[Finding]:
    """UsdValidation errors as Findings, one per error site."""
    findings = []
    for error in errors:
        severity = _SEVERITY_OF_TYPE.get(error.GetType())
        if severity is None or error.HasNoError():
            continue
        validator = error.GetValidator()
        name = (validator.GetMetadata().name if validator
                else error.GetIdentifier().rsplit(".", 1)[0])
        for site in error.GetSites() or [UsdValidation.ValidationErrorSite()]:
            prim_path, attribute, file = _site_location(stage, site)
            findings.append(Finding(severity, str(name), file, prim_path, attribute, None,
                                    error.GetMessage(), str(error.GetName())))
    return findings


def _resolve_prims(stage: Usd.Stage, prims) -> tuple[list[Usd.Prim], list[Finding]]:
    found, missing = [], []
    for item in prims:
        prim = item if isinstance(item, Usd.Prim) else stage.GetPrimAtPath(Sdf.Path(str(item)))
        if prim and prim.IsValid():
            found.append(prim)
        else:
            missing.append(Finding("error", "usdhair:check_stage", _root_layer(stage),
                                   str(item), None, None, "no such prim on the stage",
                                   "NoSuchPrim"))
    return found, missing


def _usdhair_findings(stage: Usd.Stage, targets, times: TimeSelection) -> list[Finding]:
    """Every usdhair check but the reader check (_READER_CHECK), on the stage and ``targets``."""
    findings = []
    for check in CHECKS:
        if check.is_stage_check and check.name != _READER_CHECK:
            findings += _run_check(check, stage, times)
    prim_checks = [check for check in CHECKS if not check.is_stage_check]
    for prim in targets:
        for check in prim_checks:
            if check.applies_to(prim):
                findings += _run_check(check, prim, times)
    return findings


def check_stage(stage: Usd.Stage, time: float | None = None, prims=None, *,
                stock: bool = True, for_render: bool = False) -> list[Finding]:
    """Validate what is about to be rendered; returns findings sorted errors first.

    time:  check values as they resolve at this frame only (None: the default value and
           every time sample).
    prims: check only these prims (paths or Usd.Prims); stage-wide render checks (camera,
           light) still run, stock stage- and layer-level validators do not.
    stock: also run every other validator registered with UsdValidation (UsdGeom,
           UsdShade, core ... as installed), reported with USD's own severity.
    for_render: leave out the checks a render performs itself (reading the scene).
    """
    times = TimeSelection(frame=None if time is None else float(time))
    if prims is None:
        targets, findings = list(_traverse(stage)), []
    else:
        targets, findings = _resolve_prims(stage, prims)
    findings += _usdhair_findings(stage, targets, times)
    # The reader's refusal only when nothing above explains it (it would repeat them).
    if not for_render and not any(f.severity == "error" for f in findings):
        check = _CHECKS_BY_NAME[_READER_CHECK]
        findings += _run_check(dataclasses.replace(check, run=_scene_refusal), stage, times)
    if stock:
        context = UsdValidation.ValidationContext(_stock_metadata(), False)
        if prims is None:
            errors = context.Validate(stage, times.to_range())
        else:
            errors = context.Validate(targets, times.to_range()) if targets else []
        findings += findings_from_errors(stage, errors)
    # set(): an ancestor's inherited primvar is reported once, not once per curve below it.
    return sorted(set(findings), key=_sort_key)


# Errors usdhair.usd.params repairs on its own when told to (--skip-invalid): it replaces
# non-finite values by the fallback and clamps to the hard limits, and the shading floors
# tiny widths. Every other usdhair error leaves its prim unrenderable.
_REPAIRABLE_CODES = frozenset({"OutOfHardLimits", "NonFiniteValue", "ZeroWidth"})


def prims_to_skip(findings: Iterable[Finding]) -> set[str]:
    """Prims a render that skips invalid input must leave out: those with a usdhair error
    the reader cannot repair. Stage-wide findings ('/') and stock USD findings never
    name a prim to skip."""
    return {f.prim_path for f in findings
            if f.severity == "error" and f.validator.startswith(KEYWORD + ":")
            and f.prim_path != "/" and f.code not in _REPAIRABLE_CODES}


def summarize(findings: Sequence[Finding]) -> dict[str, int]:
    return {"errors": sum(f.severity == "error" for f in findings),
            "warnings": sum(f.severity == "warning" for f in findings),
            "info": sum(f.severity == "info" for f in findings)}


# ---------------------------------------------------------------------------------------
# Fixing through UsdValidation's fixer mechanism
# ---------------------------------------------------------------------------------------

@dataclasses.dataclass(frozen=True)
class AppliedFix:
    fixer: str
    file: str
    prim_path: str
    attribute: str | None
    description: str

    def format(self) -> str:
        where = f"{self.file}:{self.prim_path}" + (f".{self.attribute}" if self.attribute
                                                   else "")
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
                applied.append(AppliedFix(str(fixer.name), edit_target.GetLayer().identifier,
                                          finding.prim_path, finding.attribute,
                                          fixer.description))
    return applied


def _error_paths(error) -> list[Sdf.Path]:
    paths = []
    for site in error.GetSites():
        if site.IsProperty():
            paths.append(site.GetProperty().GetPath())
        elif site.IsPrim() and site.GetPrim():
            paths.append(site.GetPrim().GetPath())
    return paths


# ---------------------------------------------------------------------------------------
# usdhair validate
# ---------------------------------------------------------------------------------------

def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="usdhair validate",
        description="Check a stage for problems that would stop usdhair rendering it or make "
                    "it render wrong: usdhair's validators plus every stock USD validator.")
    parser.add_argument("stage", help="USD file to check")
    parser.add_argument("--json", action="store_true",
                        help="print a JSON object {findings, summary[, fixed]}")
    parser.add_argument("--fix", action="store_true",
                        help="apply the unambiguous fixes (clamp to hard limits, remove "
                             "HairShadingAPI from non-curves) and save the root layer")
    parser.add_argument("--frame", type=float, default=None,
                        help="check values at this frame only (default: every time sample)")
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """``usdhair validate stage.usda [--json] [--fix] [--frame F]``.

    Exit status: 0 no errors (warnings allowed), 1 errors, 2 the stage cannot be opened.
    """
    try:
        args = _parser().parse_args(argv)
    except SystemExit as exit_:
        return int(exit_.code or 0)
    try:
        stage = open_stage(args.stage)
    except StageError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    fixed = []
    try:
        # USD's C++ warnings (e.g. unresolved assets) go to stderr; they are findings here.
        with quiet_usd_stderr():
            if args.fix:
                fixed = apply_fixes(stage, args.frame)
            findings = check_stage(stage, time=args.frame)
    except Tf.ErrorException as exc:  # e.g. the fixed layer could not be saved
        print(f"error: {args.stage}: {tf_error_reason(exc)}", file=sys.stderr)
        return 2
    summary = summarize(findings)
    if args.json:
        report = {"stage": args.stage, "findings": [f.to_dict() for f in findings],
                  "summary": summary}
        if args.fix:
            report["fixed"] = [dataclasses.asdict(fix) for fix in fixed]
        print(json.dumps(report, indent=2))
    else:
        for fix in fixed:
            print(fix.format())
        for finding in findings:
            print(finding.format())
        print(f"{args.stage}: {summary['errors']} error(s), {summary['warnings']} "
              f"warning(s), {summary['info']} info" + (f", {len(fixed)} fixed" if args.fix
                                                        else ""))
    return 1 if summary["errors"] else 0


if __name__ == "__main__":
    sys.exit(main())
