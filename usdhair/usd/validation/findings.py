"""Findings: what a check reports, where the offending opinion lives, and which times it holds at.

A ``Finding`` is a plain record (severity, validator, layer, prim, attribute, time, message,
code); ``TimeSelection`` says which values a check looks at; the location helpers find the
layer that holds an opinion; ``findings_from_errors`` turns UsdValidation errors into
findings.
"""

from __future__ import annotations

import dataclasses
import math

from pxr import Gf, Usd, UsdValidation

KEYWORD = "usdhair"


SEVERITIES = ("error", "warning", "info")


@dataclasses.dataclass(frozen=True)
class Finding:
    """One problem found on a stage, located by layer, prim, attribute and time."""

    severity: str  # 'error' | 'warning' | 'info'
    validator: str  # e.g. 'usdhair:ParameterLimits', 'usdGeomValidators:...'
    file: str  # identifier of the layer holding the offending opinion
    prim_path: str  # '/' for stage-wide findings
    attribute: str | None  # property name, or None for prim- and stage-level findings
    time: float | None  # time sample the finding holds at; None for the default value
    message: str
    code: str = ""  # the error name, e.g. 'OutOfHardLimits'

    def format(self) -> str:
        where = f"{self.file}:{self.prim_path}"
        if self.attribute:
            where += f".{self.attribute}"
        return f"{self.severity}: {where}: {self.message} [{self.validator}]"

    def to_dict(self) -> dict:
        return dataclasses.asdict(self)


SEVERITY_OF_TYPE = {
    UsdValidation.ValidationErrorType.Error: "error",
    UsdValidation.ValidationErrorType.Warn: "warning",
    UsdValidation.ValidationErrorType.Info: "info",
}


TYPE_OF_SEVERITY = {severity: kind for kind, severity in SEVERITY_OF_TYPE.items()}


def sort_key(finding: Finding):
    return (
        SEVERITIES.index(finding.severity),
        finding.prim_path,
        finding.attribute or "",
        -math.inf if finding.time is None else finding.time,
        finding.validator,
        finding.message,
    )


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
    def from_range(cls, time_range: UsdValidation.ValidationTimeRange) -> TimeSelection:
        interval = time_range.GetInterval()
        include_default = time_range.IncludesTimeCodeDefault()
        single = not interval.isEmpty and interval.min == interval.max and math.isfinite(interval.min)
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
        codes = (
            [Usd.TimeCode.Default()] if self.include_default and not any(map(_samples_only, attrs)) else []
        )
        if self.interval.isEmpty:
            return codes
        samples: set[float] = set()
        for attr in attrs:
            samples.update(attr.GetTimeSamplesInInterval(self.interval))
        return codes + [Usd.TimeCode(t) for t in sorted(samples)]


def _samples_only(attr: Usd.Attribute) -> bool:
    """Animated, with no default value in any layer."""
    return attr.GetNumTimeSamples() > 0 and not any(
        spec.HasDefaultValue() for spec in attr.GetPropertyStack(Usd.TimeCode.Default())
    )


def time_of(code: Usd.TimeCode) -> float | None:
    return None if code.IsDefault() else float(code.GetValue())


def at_time(code: Usd.TimeCode) -> str:
    return "" if code.IsDefault() else f" at time {code.GetValue():g}"


def root_layer(stage: Usd.Stage) -> str:
    return stage.GetRootLayer().identifier


def prim_layer(prim: Usd.Prim, info_key: str | None = None) -> str:
    """The strongest layer with a spec for ``prim`` (holding ``info_key``, if given). A
    session-layer spec that holds no such info is passed over: it carries what a command
    selected (``--variant``, ``validate --all-variants``), not an opinion in a file."""
    stack = prim.GetPrimStack()
    session = prim.GetStage().GetSessionLayer()
    for spec in stack:
        if info_key is None and spec.layer == session:
            continue
        if info_key is None or spec.HasInfo(info_key):
            return spec.layer.identifier
    return stack[0].layer.identifier if stack else root_layer(prim.GetStage())


def attr_layer(attr: Usd.Attribute, code: Usd.TimeCode) -> str:
    """The strongest layer holding the value of ``attr`` at ``code``."""
    stack = attr.GetPropertyStack(code)
    for spec in stack:
        if code.IsDefault():
            if spec.HasDefaultValue():
                return spec.layer.identifier
        elif spec.layer.GetNumTimeSamplesForPath(spec.path) > 0:
            return spec.layer.identifier
    return stack[0].layer.identifier if stack else prim_layer(attr.GetPrim())


def prim_finding(
    check,
    prim: Usd.Prim,
    code: str,
    message: str,
    *,
    info_key: str | None = None,
    time: Usd.TimeCode | None = None,
    severity: str | None = None,
) -> Finding:
    return Finding(
        severity or check.severity,
        check.name,
        prim_layer(prim, info_key),
        str(prim.GetPath()),
        None,
        None if time is None else time_of(time),
        message + ("" if time is None else at_time(time)),
        code,
    )


def attr_finding(
    check,
    attr: Usd.Property,
    code: str,
    message: str,
    time: Usd.TimeCode = Usd.TimeCode.Default(),
    severity: str | None = None,
) -> Finding:
    layer = attr_layer(attr, time) if isinstance(attr, Usd.Attribute) else prim_layer(attr.GetPrim())
    return Finding(
        severity or check.severity,
        check.name,
        layer,
        str(attr.GetPrim().GetPath()),
        attr.GetName(),
        time_of(time),
        message + at_time(time),
        code,
    )


def _site_location(stage: Usd.Stage, site) -> tuple[str, str | None, str]:
    """(prim path, attribute, layer identifier) of a UsdValidation error site."""
    layer = site.GetLayer() if site.IsValid() else None
    if site.IsProperty():
        prop = site.GetProperty()
        prim, attr = prop.GetPrim(), prop.GetPrim().GetAttribute(prop.GetName())
        if layer:
            file = layer.identifier
        elif attr:
            file = attr_layer(attr, Usd.TimeCode.Default())
        else:  # a relationship
            file = prim_layer(prim)
        return str(prim.GetPath()), prop.GetName(), file
    if site.IsPrim() and site.GetPrim():
        prim = site.GetPrim()
        file = layer.identifier if layer else (root_layer(stage) if prim.IsPseudoRoot() else prim_layer(prim))
        return str(prim.GetPath()), None, file
    spec = site.GetPropertySpec() or site.GetPrimSpec()
    if spec:
        path = spec.path
        attribute = path.name if path.IsPropertyPath() else None
        return str(path.GetPrimPath()), attribute, spec.layer.identifier
    return "/", None, layer.identifier if layer else root_layer(stage)


def findings_from_errors(stage: Usd.Stage, errors) -> list[Finding]:
    """UsdValidation errors as Findings, one per error site."""
    findings = []
    for error in errors:
        severity = SEVERITY_OF_TYPE.get(error.GetType())
        if severity is None or error.HasNoError():
            continue
        validator = error.GetValidator()
        name = validator.GetMetadata().name if validator else error.GetIdentifier().rsplit(".", 1)[0]
        for site in error.GetSites() or [UsdValidation.ValidationErrorSite()]:
            prim_path, attribute, file = _site_location(stage, site)
            findings.append(
                Finding(
                    severity,
                    str(name),
                    file,
                    prim_path,
                    attribute,
                    None,
                    error.GetMessage(),
                    str(error.GetName()),
                )
            )
    return findings
