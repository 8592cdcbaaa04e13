"""Fixers: the unambiguous repairs UsdValidation can apply (clamp to hard limits, remove the API)."""

from __future__ import annotations

import dataclasses

import numpy as np

from usdhair import SCHEMA_NAME
from usdhair.usd.hair_schema import Param
from usdhair.usd.validation.findings import KEYWORD
from usdhair.usd.validation.values import category, is_curves, numbers, param_of, schema_type, shaped_limit

from pxr import Gf, Usd, UsdValidation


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
    return (
        not prim.IsInstanceProxy()
        and edit_target.IsValid()
        and edit_target.GetLayer() in stage.GetLayerStack()
    )


@dataclasses.dataclass
class _ClampPlan:
    """The clamped values of one attribute: default and every time sample."""

    default: object = None  # clamped default, None when in range
    samples: dict = dataclasses.field(default_factory=dict)  # time -> clamped value
    samples_change: bool = False
    fixable: bool = True

    @property
    def needed(self) -> bool:
        return self.default is not None or self.samples_change


def _clamped(value, param: Param):
    """(clamped value in ``value``'s USD type, changed, fixable)."""
    values = numbers(value, param.width)
    clamped = np.clip(values, shaped_limit(param, param.hard_min), shaped_limit(param, param.hard_max))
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
    param = param_of(attr.GetName())
    if (
        param is None
        or category(attr.GetTypeName()) not in ("number", "vec3")
        or category(attr.GetTypeName()) != category(schema_type(param))
    ):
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
    return bool(prim) and prim.HasAPI(SCHEMA_NAME) and not is_curves(prim) and _can_edit(prim, edit_target)


def _remove_api_apply(error, edit_target, time_code) -> bool:
    prim = _site_prim(error)
    if not _remove_api_can_apply(error, edit_target, time_code):
        return False
    with Usd.EditContext(prim.GetStage(), edit_target):
        prim.RemoveAPI(SCHEMA_NAME)
    return not prim.HasAPI(SCHEMA_NAME)


CLAMP_FIXER = "usdhair:ClampToHardLimits"


REMOVE_API_FIXER = "usdhair:RemoveHairShadingAPI"


def clamp_fixer() -> UsdValidation.ValidationFixer:
    return UsdValidation.ValidationFixer(
        name=CLAMP_FIXER,
        description="clamp every value (default and time samples) to the schema's hard limits",
        fixerImplFn=_clamp_apply,
        canApplyFn=_clamp_can_apply,
        keywords=[KEYWORD],
        errorName="OutOfHardLimits",
    )


def remove_api_fixer() -> UsdValidation.ValidationFixer:
    return UsdValidation.ValidationFixer(
        name=REMOVE_API_FIXER,
        description=f"remove {SCHEMA_NAME} from a prim that is not BasisCurves",
        fixerImplFn=_remove_api_apply,
        canApplyFn=_remove_api_can_apply,
        keywords=[KEYWORD],
        errorName="ApiOnNonCurves",
    )
