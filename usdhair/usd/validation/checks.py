"""The checks: one plain function ``(check, prim or stage, TimeSelection) -> [Finding]`` each.

``usdhair.usd.validation.registry`` lists them (``CHECKS``) and registers them with
UsdValidation; docs/validation.md describes every finding.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
from collections.abc import Callable

import numpy as np

from usdhair import SCHEMA_NAME
from usdhair.usd.hair_schema import hair_params
from usdhair.usd.topology import valid_vertex_counts
from usdhair.usd.validation.findings import Finding, TimeSelection, attr_finding, prim_finding
from usdhair.usd.validation.values import (
    PARAM_PREFIX,
    PRIMVARS_PREFIX,
    authored_type,
    category,
    effective,
    fmt,
    hair_attributes,
    hair_primvars,
    is_curves,
    numbers,
    schema_type,
    shaped_limit,
)

from pxr import Tf, Usd, UsdGeom, UsdValidation


@dataclasses.dataclass(frozen=True)
class Check:
    """One validator: its name, what it runs on, its function and its fixers."""

    name: str
    doc: str
    severity: str  # severity of its usual finding
    run: Callable[..., list[Finding]]  # (prim | stage, TimeSelection) -> findings
    schema_type: str | None = None  # TfType name; None for stage checks
    time_dependent: bool = False
    fixers: tuple[Callable[[], UsdValidation.ValidationFixer], ...] = ()

    @property
    def is_stage_check(self) -> bool:
        return self.schema_type is None

    def applies_to(self, prim: Usd.Prim) -> bool:
        """Same rule as UsdValidationContext: the prim IsA the type or has it applied."""
        schema = Usd.SchemaRegistry.GetSchemaTypeName(Tf.Type.FindByName(self.schema_type))
        return prim.IsA(schema) or schema in prim.GetAppliedSchemas()


def check_limits(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Hard limits, non-finite values and zero widths, at every selected time."""
    if not is_curves(prim):
        return []  # usdhair:ApiOnCurvesOnly reports it; nothing here is rendered
    findings = []
    for attr, param in hair_attributes(prim):
        if category(schema_type(param)) not in ("number", "vec3"):
            continue
        if (
            category(attr.GetTypeName()) != category(schema_type(param))
            or authored_type(attr).type != attr.GetTypeName().type
        ):
            continue  # usdhair:ParameterOverrides reports the wrong type
        override = attr.GetName().startswith(PRIMVARS_PREFIX)
        what = f"{param.label}{' override' if override else ''}"
        for code in times.codes(attr):
            value = attr.Get(code)
            if value is None:
                continue
            findings += _value_findings(
                check, attr, param, what, numbers(value, param.width), attr.GetTypeName().isArray, code
            )
    return findings


def _value_findings(check, attr, param, what, values, is_array, code) -> list[Finding]:
    """Findings for one value (shape (n,) or (n, 3): one row per element) of ``attr``."""
    findings = []

    def report(code_name: str, mask: np.ndarray, problem: str):
        index = np.flatnonzero(mask if mask.ndim == 1 else mask.any(axis=1))
        if not index.size:
            return
        if is_array:
            detail = (
                f"has {index.size} of {len(values)} values {problem} (first: element "
                f"{index[0]} = {fmt(values[index[0]])})"
            )
        else:
            detail = f"is {fmt(values[0])}, {problem}"
        findings.append(attr_finding(check, attr, code_name, f"{what} {detail}", code))

    finite = np.isfinite(values)
    report("NonFiniteValue", ~finite, "NaN or infinite")
    safe = np.where(finite, values, 0.0)
    soft_min = shaped_limit(param, param.soft_min)
    if param.has_hard_min:
        by_hand = (
            f"; 0 is not renderable either, set at least {fmt(soft_min)} by hand"
            if param.is_width and param.has_soft_min
            else ""
        )
        report(
            "OutOfHardLimits",
            finite & (safe < shaped_limit(param, param.hard_min)),
            f"below its hard minimum {fmt(shaped_limit(param, param.hard_min))}{by_hand}",
        )
    if param.has_hard_max:
        report(
            "OutOfHardLimits",
            finite & (safe > shaped_limit(param, param.hard_max)),
            f"above its hard maximum {fmt(shaped_limit(param, param.hard_max))}",
        )
    if param.is_width:
        hint = f"; use at least its soft minimum {fmt(soft_min)}" if param.has_soft_min else ""
        report(
            "ZeroWidth", finite & (safe == 0.0), f"zero: a zero-width (delta) lobe cannot be rendered{hint}"
        )
    return findings


def check_tokens(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Token parameters (hair:model, ...) and their overrides must be allowed tokens."""
    if not is_curves(prim):
        return []
    findings = []
    for attr, param in hair_attributes(prim):
        if not param.tokens or category(attr.GetTypeName()) != "token":
            continue
        for code in times.codes(attr):
            value = attr.Get(code)
            if value is None:
                continue
            values = [str(v) for v in value] if attr.GetTypeName().isArray else [str(value)]
            bad = sorted({v for v in values if v not in param.tokens})
            for token in bad:
                guess = difflib.get_close_matches(token, param.tokens, n=1)
                hint = f"; did you mean '{guess[0]}'?" if guess else ""
                findings.append(
                    attr_finding(
                        check,
                        attr,
                        "TokenNotAllowed",
                        f"{param.label} is '{token}', not one of {', '.join(param.tokens)}{hint}",
                        code,
                    )
                )
    return findings


def check_overrides(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Unknown hair:* names, and primvar overrides usdhair.usd.params would refuse: wrong type,
    interpolation or elementSize, or an inherited constant that is not one value."""
    if not is_curves(prim):
        return []
    params = hair_params()
    has_api = prim.HasAPI(SCHEMA_NAME)
    findings = []

    def unknown(attr, name):
        guess = difflib.get_close_matches(name, params, n=1)
        hint = f" (did you mean {guess[0]}?)" if guess else ""
        findings.append(
            attr_finding(
                check,
                attr,
                "UnknownParameter",
                f"{name} is not a {SCHEMA_NAME} parameter{hint}; it has no effect",
                severity="warning",
            )
        )

    for attr in prim.GetAuthoredAttributes():
        name = attr.GetName()
        if not name.startswith(PARAM_PREFIX):
            continue
        if name not in params:
            unknown(attr, name)
        elif (authored := authored_type(attr)).type != schema_type(params[name]).type:
            findings.append(
                attr_finding(
                    check,
                    attr,
                    "AuthoredType",
                    f"{name} is authored as {authored}, but the schema type is "
                    f"{schema_type(params[name])}: the renderer refuses it",
                )
            )
        elif not has_api:
            findings.append(
                attr_finding(
                    check,
                    attr,
                    "IgnoredWithoutApi",
                    f"{name} is authored but the prim does not have {SCHEMA_NAME}, so it is "
                    f"ignored; apply the API or author primvars:{name}",
                    severity="warning",
                )
            )
    for primvar in hair_primvars(prim):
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
    want, got = category(schema_type(param)), category(primvar.GetTypeName())
    if want != got:
        findings.append(
            attr_finding(
                check,
                attr,
                "OverrideType",
                f"overrides {param.label} ({schema_type(param)}) with {primvar.GetTypeName()} "
                f"values; use {schema_type(param)}[]",
            )
        )
    interpolation = primvar.GetInterpolation()
    if interpolation not in (UsdGeom.Tokens.constant, UsdGeom.Tokens.uniform):
        findings.append(
            attr_finding(
                check,
                attr,
                "OverrideInterpolation",
                f"overrides {param.label} with '{interpolation}' interpolation; per-strand "
                "overrides must be 'constant' or 'uniform' (one value per curve)",
            )
        )
    if primvar.GetElementSize() != 1:
        findings.append(
            attr_finding(
                check,
                attr,
                "OverrideElementSize",
                f"overrides {param.label} with elementSize {primvar.GetElementSize()}; it must "
                "be 1 (one value per curve)",
            )
        )
    if attr.GetPrim() != prim and attr.GetTypeName().isArray:
        # Inherited from an ancestor: usdhair:PrimvarSizes only sees the curves' own.
        for code in times.codes(attr):
            value = primvar.ComputeFlattened(code)
            if value is not None and len(value) != 1:
                findings.append(
                    attr_finding(
                        check,
                        attr,
                        "PrimvarSizeMismatch",
                        f"has {len(value)} values but 'constant' interpolation needs 1",
                        code,
                    )
                )
    return findings


def _ms_params() -> list[str]:
    return [name for name in hair_params() if name.startswith("hair:ms:")]


def check_unlinked(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """An unlinked multiple-scattering set left entirely at its fallbacks."""
    if not is_curves(prim):
        return []
    linked_attr = prim.GetAttribute("hair:multipleScattering:linked")
    enable_attr = prim.GetAttribute("hair:multipleScattering:enable")
    ms_attrs = [prim.GetAttribute(name) for name in _ms_params()]
    findings = []
    for code in times.codes(linked_attr, enable_attr, *ms_attrs):
        linked = effective(prim, "hair:multipleScattering:linked", code)
        enabled = effective(prim, "hair:multipleScattering:enable", code)
        if linked.all() or not enabled.any():
            continue
        at_fallback = all(
            np.all(
                effective(prim, name, code)
                == numbers(hair_params()[name].fallback_value, hair_params()[name].width)
            )
            for name in _ms_params()
        )
        if at_fallback:
            findings.append(
                attr_finding(
                    check,
                    linked_attr,
                    "UnlinkedNothingAuthored",
                    "Multiple Scattering is unlinked but nothing is authored under hair:ms:* — "
                    "renders as the fallback look (unlinking copies nothing)",
                    code,
                )
            )
    return findings


_ARTIST_LOBES = ("specular", "transmission", "subspecular", "glints")


def _renders_black(prim: Usd.Prim, code: Usd.TimeCode) -> str | None:
    """Why every curve of ``prim`` renders black at ``code``, or None if some light remains.

    Conservative: a part counts as off only when it is off on every curve (all scales
    zero, or all colors black), so mixed per-curve overrides never warn.
    """

    def off(scale: str, color: str) -> bool:
        return bool(
            np.all(effective(prim, scale, code) == 0.0) or np.all(effective(prim, color, code) == 0.0)
        )

    def artist_set_off(prefix: str) -> bool:
        return all(off(f"{prefix}{lobe}:scale", f"{prefix}{lobe}:color") for lobe in _ARTIST_LOBES)

    def zero(name: str) -> bool:
        return bool(np.all(effective(prim, name, code) == 0.0))

    reasons = []
    for model in sorted(set(effective(prim, "hair:model", code))):
        if model == "artist":
            if not artist_set_off("hair:"):
                return None
            linked = effective(prim, "hair:multipleScattering:linked", code)
            ms_sets = (["hair:"] if linked.any() else []) + (["hair:ms:"] if not linked.all() else [])
            volume_diffuse_off = off("hair:volumeDiffuse:scale", "hair:volumeDiffuse:color") or zero(
                "hair:multipleScattering:backwardDensity"
            )
            volume_transmission_off = off(
                "hair:volumeTransmission:scale", "hair:volumeTransmission:color"
            ) or zero("hair:multipleScattering:forwardDensity")
            ms_off = (
                not effective(prim, "hair:multipleScattering:enable", code).any()
                or all(artist_set_off(prefix) for prefix in ms_sets)
                or (volume_diffuse_off and volume_transmission_off)
            )
            if not ms_off:
                return None
            reasons.append(
                "Specular, Transmission, Subspecular and Glints all have zero "
                "scale or black color, and multiple scattering is off or zero"
            )
        elif model == "kajiyaKay":
            if not (
                off("hair:kajiyaKay:diffuse:scale", "hair:kajiyaKay:diffuse:color")
                and off("hair:kajiyaKay:specular:scale", "hair:kajiyaKay:specular:color")
            ):
                return None
            reasons.append("Kajiya-Kay diffuse and specular both have zero scale or black color")
        else:
            return None  # physical: no artist scale turns it off; unknown: see AllowedTokens
    return "; ".join(reasons) or None


def check_black(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    if not is_curves(prim):
        return []
    attrs = [attr for attr, _ in hair_attributes(prim)]
    findings = []
    for code in times.codes(*attrs):
        why = _renders_black(prim, code)
        if why:
            findings.append(
                prim_finding(check, prim, "RendersBlack", f"{why}: this hair renders black", time=code)
            )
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
    tables = dual_tables.build_one_set(row, db, n_theta=3)  # θ = −90°, 0°, 90°
    af, ab = tables["af"][1], tables["ab"][1]
    if not np.any(af + ab > 0.0):
        return 1.0  # a set that scatters nothing is RendersBlack's concern, not this one
    return float(af[int(np.argmax(af + ab))])


def check_dual_fidelity(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """A multiple-scattering set whose normalized function sends most energy backward, where
    dual scattering under-estimates the multiple scattering several times over."""
    from usdhair.shading import dual
    from usdhair.shading import layout as L
    from usdhair.usd import params as params_mod

    if not is_curves(prim):
        return []
    counts_attr = UsdGeom.BasisCurves(prim).GetCurveVertexCountsAttr()
    attrs = [attr for attr, _ in hair_attributes(prim)]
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
        keys = np.concatenate(
            [
                values.ms_single[on].astype(np.float64),
                values.ms[on, L.MS_BACKWARD_DENSITY : L.MS_BACKWARD_DENSITY + 1],
            ],
            axis=1,
        )
        unique, _, curves = dual.unique_rows(keys)
        worst, affected = 1.0, 0
        for key, n in zip(unique, curves):
            af = _forward_fraction(np.ascontiguousarray(key[:-1]).tobytes(), float(key[-1]))
            if af < FORWARD_FRACTION_WARN:
                worst, affected = min(worst, af), affected + int(n)
        if affected:
            share = "every curve" if affected == int(on.sum()) else f"{affected} of {int(on.sum())} curves"
            findings.append(
                prim_finding(
                    check,
                    prim,
                    "BackwardDominatedMultipleScattering",
                    f"the multiple-scattering set of {share} is backward-dominated (normalized "
                    f"forward fraction af = {worst:.2f} < {FORWARD_FRACTION_WARN} at normal "
                    "incidence): dual scattering under-estimates its multiple scattering several "
                    "times over (docs/dual_scattering.md). Raise Transmission or lower Specular, "
                    "Subspecular and Glints in the multiple-scattering set (unlink it to keep the "
                    "direct look), "
                    "or check against --integrator path",
                    time=code,
                )
            )
    return findings


def check_without_api(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Limits, tokens and override rules for curves without the API (the API's own
    validators cover curves with it)."""
    if prim.HasAPI(SCHEMA_NAME):
        return []
    return (
        check_limits(check, prim, times)
        + check_tokens(check, prim, times)
        + check_overrides(check, prim, times)
    )


def check_api_target(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    if is_curves(prim):
        return []
    kind = f"a {prim.GetTypeName()}" if prim.GetTypeName() else "a typeless prim"
    return [
        prim_finding(
            check,
            prim,
            "ApiOnNonCurves",
            f"{SCHEMA_NAME} is applied to {kind}, but it only applies to BasisCurves; it has no effect here",
            info_key="apiSchemas",
        )
    ]


def check_topology(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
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
                findings.append(
                    attr_finding(
                        check,
                        widths_attr,
                        "NonFiniteWidths",
                        f"{bad.size} of {w.size} widths are NaN or infinite (first: element {bad[0]})",
                        code,
                    )
                )
            negative = np.flatnonzero(np.isfinite(w) & (w < 0))
            if negative.size:
                findings.append(
                    attr_finding(
                        check,
                        widths_attr,
                        "NegativeWidths",
                        f"{negative.size} of {w.size} widths are negative (first: element "
                        f"{negative[0]} = {fmt(w[negative[0]])})",
                        code,
                    )
                )
            if np.all(w == 0.0):
                findings.append(
                    attr_finding(
                        check,
                        widths_attr,
                        "ZeroWidths",
                        "every width is 0: these curves are invisible (no ray can hit them)",
                        code,
                        severity="warning",
                    )
                )
    return findings


def _topology_findings(check, curves, counts, points, code) -> list[Finding]:
    counts_attr, points_attr = curves.GetCurveVertexCountsAttr(), curves.GetPointsAttr()
    findings = []
    negative = np.flatnonzero(counts < 0)
    if negative.size:
        findings.append(
            attr_finding(
                check,
                counts_attr,
                "NegativeVertexCount",
                f"{negative.size} curves have a negative vertex count (first: curve "
                f"{negative[0]} = {counts[negative[0]]})",
                code,
            )
        )
    valid, rule = valid_vertex_counts(
        counts,
        str(curves.GetTypeAttr().Get(code)),
        str(curves.GetBasisAttr().Get(code)),
        str(curves.GetWrapAttr().Get(code)),
    )
    if valid is not None:
        invalid = np.flatnonzero(~valid & (counts >= 0))
        if invalid.size:
            findings.append(
                attr_finding(
                    check,
                    counts_attr,
                    "InvalidVertexCount",
                    f"{invalid.size} of {counts.size} curves have a vertex count their basis "
                    f"cannot have: {rule} (first: curve {invalid[0]} with {counts[invalid[0]]})",
                    code,
                )
            )
    total = int(counts.sum())
    if total != len(points):
        findings.append(
            attr_finding(
                check,
                counts_attr,
                "VertexCountMismatch",
                f"curveVertexCounts sum to {total} but there are {len(points)} points",
                code,
            )
        )
    nonfinite = np.flatnonzero(~np.isfinite(points).all(axis=1))
    if nonfinite.size:
        findings.append(
            attr_finding(
                check,
                points_attr,
                "NonFinitePoints",
                f"{nonfinite.size} of {len(points)} points are NaN or infinite (first: point {nonfinite[0]})",
                code,
            )
        )
    if total == len(points) and counts.size and (counts > 0).all():
        offsets = np.concatenate(([0], np.cumsum(counts)[:-1]))
        low = np.minimum.reduceat(points, offsets, axis=0)
        high = np.maximum.reduceat(points, offsets, axis=0)
        coincident = (low == high).all(axis=1)
        if valid is not None:
            coincident &= valid  # a curve with a bad count is reported above already
        degenerate = np.flatnonzero(coincident)
        if degenerate.size:
            findings.append(
                attr_finding(
                    check,
                    points_attr,
                    "ZeroLengthCurve",
                    f"{degenerate.size} of {counts.size} curves have all their points coincident "
                    f"(zero length; first: curve {degenerate[0]}); they render as dots of their width",
                    code,
                    severity="warning",
                )
            )
    return findings


def check_primvar_sizes(check: Check, prim: Usd.Prim, times: TimeSelection) -> list[Finding]:
    """Widths, normals and every primvar must have the size their interpolation implies."""
    curves = UsdGeom.BasisCurves(prim)
    counts_attr = curves.GetCurveVertexCountsAttr()
    targets = [
        (curves.GetWidthsAttr(), lambda: curves.GetWidthsInterpolation(), 1, None),
        (curves.GetNormalsAttr(), lambda: curves.GetNormalsInterpolation(), 1, None),
    ]
    for primvar in UsdGeom.PrimvarsAPI(prim).GetPrimvarsWithValues():
        targets.append(
            (primvar.GetAttr(), primvar.GetInterpolation, max(primvar.GetElementSize(), 1), primvar)
        )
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
            findings += _size_findings(check, curves, attr, interpolation_of(), element_size, size, code)
            if indices:
                index = np.asarray(indices, dtype=np.int64)
                bad = np.flatnonzero((index < 0) | (index >= len(value)))
                if bad.size:
                    findings.append(
                        attr_finding(
                            check,
                            attr,
                            "PrimvarIndexOutOfRange",
                            f"{bad.size} indices point outside its {len(value)} values (first: "
                            f"index {bad[0]} = {index[bad[0]]})",
                            code,
                        )
                    )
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
        return [
            attr_finding(
                check,
                attr,
                "PrimvarSizeMismatch",
                f"has {size} values, not a multiple of its elementSize {element_size}",
                code,
            )
        ]
    count = size // element_size
    sizes = _data_sizes(curves, code)
    # On curves, faceVarying means varying (one value per segment end).
    want = sizes.get(
        str(interpolation) if interpolation != UsdGeom.Tokens.faceVarying else str(UsdGeom.Tokens.varying)
    )
    if want is None or count == want:
        return []
    fits = [name for name, needed in sizes.items() if needed == count]
    fit = (
        f"the size fits '{fits[0]}' interpolation"
        if fits
        else "the size fits no interpolation (" + ", ".join(f"{k} {v}" for k, v in sizes.items()) + ")"
    )
    return [
        attr_finding(
            check,
            attr,
            "PrimvarSizeMismatch",
            f"has {count} values but '{interpolation}' interpolation needs {want} on this topology; {fit}",
            code,
        )
    ]
