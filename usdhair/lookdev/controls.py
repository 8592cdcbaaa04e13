"""The look-dev controls, generated from the ``HairShadingAPI`` prim definition.

Everything the page shows comes from the schema registry: panels from ``displayGroup``
(``"Multiple Scattering:Glints"`` is a sub-panel), labels from ``displayName``, slider
ranges from the soft limits, typed-entry bounds from the hard limits, tokens from
``allowedTokens``, tooltips from ``doc``. Two conventions of the schema decide when a
control is shown, so a new attribute needs no UI change:

- an attribute in the namespace of a ``hair:model`` token (``hair:physical:*``,
  ``hair:kajiyaKay:*``) belongs to that model; every other one belongs to the model
  tokens that own no namespace (``artist``);
- ``hair:ms:*`` is the second, multiple-scattering set, shown when
  ``hair:multipleScattering:linked`` is off.

:func:`check_edit` is the server-side gate of every edit: it converts the page's JSON
value to the attribute's type and refuses (``EditError``, a one-line message for the
page) anything of the wrong type, non-finite or outside the hard limits.
"""

from __future__ import annotations

import functools
import math
from dataclasses import dataclass

import usdhair

MODEL_ATTRIBUTE = "hair:model"
LINK_ATTRIBUTE = "hair:multipleScattering:linked"
UNLINKED_NAMESPACE = "hair:ms:"

_KINDS = {"float": "float", "color3f": "color", "bool": "bool", "token": "token"}


class EditError(ValueError):
    """An edit the schema does not allow; the message is shown in the page."""


@dataclass(frozen=True)
class Control:
    name: str               # attribute name, e.g. hair:specular:roughness
    kind: str               # float | color | bool | token
    group: str              # displayGroup, "Parent:Child" for a sub-panel
    label: str              # displayName
    doc: str
    fallback: object        # schema fallback (float, [r, g, b], bool or token)
    soft: tuple             # (min, max) slider range, None where unbounded
    hard: tuple             # (min, max) accepted range, None where unbounded
    tokens: tuple           # allowedTokens (token controls)
    models: tuple           # hair:model tokens this control applies to
    unlinked_only: bool     # part of the second (multiple-scattering) set

    def as_json(self) -> dict:
        return {"name": self.name, "kind": self.kind, "group": self.group, "label": self.label,
                "doc": self.doc, "fallback": self.fallback, "soft": list(self.soft),
                "hard": list(self.hard), "tokens": list(self.tokens),
                "models": list(self.models), "unlinkedOnly": self.unlinked_only}


def _definition():
    from pxr import Usd

    definition = Usd.SchemaRegistry().FindAppliedAPIPrimDefinition(usdhair.SCHEMA_NAME)
    if definition is None:
        raise RuntimeError(f"the {usdhair.SCHEMA_NAME} schema is not registered (usdhair/schema/plugInfo.json)")
    return definition


def _limit(limits: dict, which: str, bound: str):
    value = (limits.get(which) or {}).get(bound)
    if value is None:
        return None
    try:
        return [float(v) for v in value]     # color limits are float3
    except TypeError:
        return float(value)


def _json_value(kind: str, value):
    if kind == "color":
        return [float(v) for v in value]
    if kind == "float":
        return float(value)
    if kind == "bool":
        return bool(value)
    return str(value)


@functools.cache
def controls() -> dict[str, Control]:
    """Every ``HairShadingAPI`` attribute as a control, keyed by attribute name."""
    definition = _definition()
    model_tokens = tuple(str(t) for t in (
        definition.GetAttributeDefinition(MODEL_ATTRIBUTE).GetMetadata("allowedTokens") or ()))
    names = [str(n) for n in definition.GetPropertyNames()]
    namespaced = {t for t in model_tokens if any(n.startswith(f"hair:{t}:") for n in names)}
    plain_models = tuple(t for t in model_tokens if t not in namespaced)
    result = {}
    for name in names:
        attr = definition.GetAttributeDefinition(name)
        if not attr:
            continue
        kind = _KINDS.get(str(attr.GetTypeName()))
        if kind is None:
            continue
        limits = attr.GetMetadata("limits") or {}
        owner = next((t for t in namespaced if name.startswith(f"hair:{t}:")), None)
        models = model_tokens if name == MODEL_ATTRIBUTE else ((owner,) if owner else plain_models)
        result[name] = Control(
            name=name, kind=kind,
            group=str(attr.GetMetadata("displayGroup") or "Other"),
            label=str(attr.GetMetadata("displayName") or name.rsplit(":", 1)[-1]),
            doc=str(attr.GetDocumentation() or ""),
            fallback=_json_value(kind, attr.GetFallbackValue()),
            soft=(_limit(limits, "soft", "minimum"), _limit(limits, "soft", "maximum")),
            hard=(_limit(limits, "hard", "minimum"), _limit(limits, "hard", "maximum")),
            tokens=tuple(str(t) for t in (attr.GetMetadata("allowedTokens") or ())),
            models=models,
            unlinked_only=name.startswith(UNLINKED_NAMESPACE))
    return result


def panels() -> list[dict]:
    """The page's panels: ``[{"group", "controls": [names]}]``, the model choice first
    (it decides which of the others apply), then by group name."""
    groups: dict[str, list[str]] = {}
    for control in controls().values():
        groups.setdefault(control.group, []).append(control.name)
    model_group = controls()[MODEL_ATTRIBUTE].group
    order = sorted(groups, key=lambda g: (g != model_group, g))
    return [{"group": g, "controls": groups[g]} for g in order]


def description() -> dict:
    """What the page needs to build its controls (JSON-serialisable)."""
    return {"controls": {n: c.as_json() for n, c in controls().items()}, "panels": panels(),
            "modelAttribute": MODEL_ATTRIBUTE, "linkAttribute": LINK_ATTRIBUTE}


def _fmt(value) -> str:
    if isinstance(value, list):
        return "(" + ", ".join(f"{v:g}" for v in value) + ")"
    return f"{value:g}"


def _number(control: Control, value) -> float:
    # JSON true/false are ints in Python; a bool is never a number here.
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise EditError(f"{control.label} ({control.name}) needs a number, got {value!r}")
    value = float(value)
    if not math.isfinite(value):
        raise EditError(f"{control.label} ({control.name}) needs a finite number")
    return value


def _check_range(control: Control, values: list[float]) -> None:
    low, high = control.hard
    for i, v in enumerate(values):
        lo = low[i] if isinstance(low, list) else low
        hi = high[i] if isinstance(high, list) else high
        if lo is not None and v < lo:
            raise EditError(f"{control.label} ({control.name}): {_fmt(values if len(values) > 1 else v)} "
                            f"is below the hard minimum {_fmt(low)}")
        if hi is not None and v > hi:
            raise EditError(f"{control.label} ({control.name}): {_fmt(values if len(values) > 1 else v)} "
                            f"is above the hard maximum {_fmt(high)}")


def check_edit(name, value):
    """Return ``value`` converted to the attribute's Python type, or raise ``EditError``."""
    control = controls().get(name) if isinstance(name, str) else None
    if control is None:
        raise EditError(f"{name!r} is not a {usdhair.SCHEMA_NAME} attribute")
    if control.kind == "float":
        number = _number(control, value)
        _check_range(control, [number])
        return number
    if control.kind == "color":
        if not isinstance(value, list) or len(value) != 3:
            raise EditError(f"{control.label} ({control.name}) needs three numbers (r, g, b)")
        numbers = [_number(control, v) for v in value]
        _check_range(control, numbers)
        return numbers
    if control.kind == "bool":
        if not isinstance(value, bool):
            raise EditError(f"{control.label} ({control.name}) needs true or false, got {value!r}")
        return value
    if not isinstance(value, str) or value not in control.tokens:
        raise EditError(f"{control.label} ({control.name}): {value!r} is not one of "
                        f"{', '.join(control.tokens)}")
    return value


def to_usd(name: str, value):
    """A checked value as the ``Vt`` value ``Usd.Attribute.Set`` expects."""
    from pxr import Gf

    if controls()[name].kind == "color":
        return Gf.Vec3f(*value)
    return value


def from_usd(name: str, value):
    """A value read from USD as JSON for the page (``None``: the schema fallback)."""
    control = controls()[name]
    return control.fallback if value is None else _json_value(control.kind, value)
