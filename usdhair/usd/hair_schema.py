"""The HairShadingAPI parameter table: one ``Param`` per schema attribute, read from the schema.

Everything usdhair knows about a parameter (type, fallback, limits, display name, doc, role,
unit, packed column) is declared in ``schemas/usdHair/schema.usda``; this module is the one
reader of it. The reader (``usdhair.usd.params``) and the validators read the table from the
registered ``usdhair/schema/generatedSchema.usda`` (:func:`hair_params`);
``schemas/generate.py`` reads the same table from the source layer (:func:`params_from_layer`)
to write ``usdhair/shading/layout.py`` and ``docs/schema.md``. It imports nothing of usdhair,
so the generator can load it by path without registering the plugin whose files it writes.

The ``usdhair`` customData of each attribute (docs/schema.md, "Packing"): ``role`` (``color``,
``width``: a zero is a delta lobe; ``angle``, ``amount``, ``switch``, ``choice``), ``unit``
(``degrees``, packed in radians; absent: unitless), and either ``array``/``column``/``index``
(where the value is packed) or ``input`` (the resolution step it feeds, e.g. the link).
"""

from __future__ import annotations

import dataclasses
import functools
import math
import pathlib

import numpy as np

SCHEMA_NAME = "HairShadingAPI"
CUSTOM_KEY = "usdhair"
ROLES = ("color", "width", "angle", "amount", "switch", "choice")
UNITS = ("", "degrees")
KINDS = {"float": "float", "color3f": "color", "bool": "bool", "token": "token"}


@dataclasses.dataclass(frozen=True)
class Param:
    """One HairShadingAPI attribute as the schema defines it.

    ``fallback`` is a (width,) float64 array in schema units (the token's index for tokens);
    ``fallback_value`` the USD value itself. Hard and soft limits are (width,) float64 arrays,
    ±inf where the schema gives none. ``array``/``column``/``index`` say where the reader packs
    the value; ``input`` names the resolution step it feeds instead.
    """

    name: str
    type_name: str  # 'float' | 'color3f' | 'bool' | 'token'
    kind: str  # 'float' | 'color' | 'bool' | 'token'
    width: int
    fallback: np.ndarray
    fallback_value: object
    hard_min: np.ndarray
    hard_max: np.ndarray
    soft_min: np.ndarray
    soft_max: np.ndarray
    display_name: str
    display_group: str
    doc: str
    tokens: tuple[str, ...]
    role: str
    unit: str
    array: str | None
    column: str | None
    index: int | None
    input: str | None

    @property
    def degrees(self) -> bool:
        """Authored in degrees, packed in radians."""
        return self.unit == "degrees"

    @property
    def is_width(self) -> bool:
        """A lobe width: zero would be a delta lobe, which cannot be rendered."""
        return self.role == "width"

    @property
    def has_hard_min(self) -> bool:
        return bool(np.isfinite(self.hard_min).all())

    @property
    def has_hard_max(self) -> bool:
        return bool(np.isfinite(self.hard_max).all())

    @property
    def has_soft_min(self) -> bool:
        return bool(np.isfinite(self.soft_min).all())

    @property
    def label(self) -> str:
        """Artist name: 'Specular Roughness', 'Multiple Scattering Glints Spread', ..."""
        group = self.display_group.replace(":", " ")
        if not group or group.split()[-1] in self.display_name:
            return self.display_name  # 'Shading Model', not 'Model Shading Model'
        return f"{group} {self.display_name}"

    def packed(self, values: np.ndarray) -> np.ndarray:
        """Schema-unit values in the units of the packed arrays (radians for degrees)."""
        return np.radians(values) if self.degrees else values


class SchemaTableError(RuntimeError):
    """The schema's usdhair customData is incomplete or inconsistent."""


def _bound(limits: dict, kind: str, bound: str, width: int, missing: float) -> np.ndarray:
    value = (limits or {}).get(kind, {}).get(bound)
    if value is None:
        return np.full(width, missing)
    return np.array(value, np.float64).reshape(width)


def make_param(name: str, type_name: str, fallback_value, metadata: dict) -> Param:
    """A ``Param`` from an attribute's type, fallback and metadata (``limits``, ``displayName``,
    ``displayGroup``, ``documentation``, ``allowedTokens``, ``customData``)."""
    kind = KINDS.get(type_name)
    if kind is None:
        raise SchemaTableError(f"{name}: unsupported type {type_name}")
    width = 3 if kind == "color" else 1
    tokens = tuple(str(t) for t in (metadata.get("allowedTokens") or ()))
    if kind == "token":
        fallback = np.array([tokens.index(str(fallback_value))], np.float64)
    else:
        fallback = np.array(fallback_value, np.float64).reshape(width)
    custom = dict((metadata.get("customData") or {}).get(CUSTOM_KEY) or {})
    role, unit = custom.get("role"), custom.get("unit", "")
    if role not in ROLES or unit not in UNITS:
        raise SchemaTableError(
            f"{name}: customData {CUSTOM_KEY} needs a role in {ROLES} and a unit in {UNITS}, has {custom}"
        )
    placed = "array" in custom and "column" in custom and "index" in custom
    if placed == ("input" in custom):
        raise SchemaTableError(
            f"{name}: customData {CUSTOM_KEY} needs array, column and index, "
            f"or input (one of the two), has {custom}"
        )
    limits = metadata.get("limits") or {}
    return Param(
        name=name,
        type_name=type_name,
        kind=kind,
        width=width,
        fallback=fallback,
        fallback_value=fallback_value,
        hard_min=_bound(limits, "hard", "minimum", width, -math.inf),
        hard_max=_bound(limits, "hard", "maximum", width, math.inf),
        soft_min=_bound(limits, "soft", "minimum", width, -math.inf),
        soft_max=_bound(limits, "soft", "maximum", width, math.inf),
        display_name=metadata.get("displayName") or name,
        display_group=metadata.get("displayGroup") or "",
        doc=metadata.get("documentation") or "",
        tokens=tokens,
        role=role,
        unit=unit,
        array=custom.get("array"),
        column=custom.get("column"),
        index=None if custom.get("index") is None else int(custom["index"]),
        input=custom.get("input"),
    )


_METADATA_KEYS = (
    "limits",
    "displayName",
    "displayGroup",
    "documentation",
    "allowedTokens",
    "customData",
)  # the Sdf info keys a Param is made of


GENERATED_SCHEMA = pathlib.Path(__file__).resolve().parent.parent / "schema" / "generatedSchema.usda"


@functools.cache
def hair_params() -> dict[str, Param]:
    """Every HairShadingAPI attribute by name, from the registered generatedSchema.usda.

    Read as a layer, not through the schema registry, because the registry keeps no
    customData of builtin properties; the fallbacks and limits are the registry's own
    (tests/test_params.py compares them).
    """
    from pxr import Sdf

    layer = Sdf.Layer.FindOrOpen(str(GENERATED_SCHEMA))
    if layer is None:
        raise SchemaTableError(f"cannot open {GENERATED_SCHEMA}")
    return params_from_layer(layer)


def params_from_layer(layer, class_name: str = SCHEMA_NAME) -> dict[str, Param]:
    """Every attribute of the schema class ``class_name`` of an ``Sdf.Layer`` (the source)."""
    prim = layer.GetPrimAtPath("/" + class_name)
    params = {}
    for spec in prim.properties:
        metadata = {key: spec.GetInfo(key) for key in _METADATA_KEYS if spec.HasInfo(key)}
        params[spec.name] = make_param(spec.name, str(spec.typeName), spec.default, metadata)
    return params


def array_table(layer, class_name: str = SCHEMA_NAME) -> dict:
    """The class-level ``usdhair`` customData: ``{'arrays': {...}, 'derived': {...}}``."""
    prim = layer.GetPrimAtPath("/" + class_name)
    custom = dict(prim.customData.get(CUSTOM_KEY) or {})
    return {"arrays": dict(custom.get("arrays") or {}), "derived": dict(custom.get("derived") or {})}
