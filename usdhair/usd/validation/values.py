"""The HairShadingAPI values a check reads on a prim, as usdhair.usd.params reads them.

Parameters come from the one schema table (``usdhair.usd.hair_schema``); these helpers find
the authored attributes and primvar overrides that set them, and resolve their values.
"""

from __future__ import annotations

from collections.abc import Iterable

import numpy as np

from usdhair import SCHEMA_NAME
from usdhair.usd.hair_schema import Param, hair_params

from pxr import Sdf, Usd, UsdGeom

CURVES_TYPE_NAME = "UsdGeomBasisCurves"


PARAM_PREFIX = "hair:"


PRIMVARS_PREFIX = "primvars:"


def schema_type(param: Param) -> Sdf.ValueTypeName:
    return Sdf.ValueTypeNames.Find(param.type_name)


def shaped_limit(param: Param, values: np.ndarray) -> np.ndarray:
    """A (width,) limit as the shape of one value: () for scalars, (3,) for colors."""
    return values if param.width == 3 else values.reshape(())


_NUMBER_TYPES = {
    Sdf.ValueTypeNames.Float.type,
    Sdf.ValueTypeNames.Double.type,
    Sdf.ValueTypeNames.Half.type,
    Sdf.ValueTypeNames.Int.type,
}


_VEC3_TYPES = {Sdf.ValueTypeNames.Float3.type, Sdf.ValueTypeNames.Double3.type, Sdf.ValueTypeNames.Half3.type}


_TOKEN_TYPES = {Sdf.ValueTypeNames.Token.type, Sdf.ValueTypeNames.String.type}


def category(type_name: Sdf.ValueTypeName) -> str:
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


def param_of(attr_name: str) -> Param | None:
    """The parameter an attribute or its primvar override (primvars:hair:...) sets."""
    if attr_name.startswith(PRIMVARS_PREFIX):
        attr_name = attr_name[len(PRIMVARS_PREFIX) :]
    return hair_params().get(attr_name)


def hair_primvars(prim: Usd.Prim) -> list[UsdGeom.Primvar]:
    """The authored primvars:hair:* that reach ``prim``: its own and the constant ones it
    inherits from ancestors (USD primvar inheritance), as usdhair.usd.params reads them."""
    return [
        primvar
        for primvar in UsdGeom.PrimvarsAPI(prim).FindPrimvarsWithInheritance()
        if str(primvar.GetPrimvarName()).startswith(PARAM_PREFIX) and primvar.HasAuthoredValue()
    ]


def hair_attributes(prim: Usd.Prim) -> list[tuple[Usd.Attribute, Param]]:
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
    for primvar in hair_primvars(prim):
        param = hair_params().get(str(primvar.GetPrimvarName()))
        if param is not None:
            found.append((primvar.GetAttr(), param))
    return found


def numbers(value, width: int) -> np.ndarray:
    """A numeric value or array as a float64 array of shape (n,) or (n, 3)."""
    array = np.asarray(value, dtype=np.float64)
    return array.reshape(-1, 3) if width == 3 else array.reshape(-1)


def authored_type(attr: Usd.Attribute) -> Sdf.ValueTypeName:
    """The type the strongest spec authors (a schema attribute reports the schema's type
    from GetTypeName even where a layer defines it as, say, a string)."""
    for spec in attr.GetPropertyStack():
        if spec.typeName:
            return spec.typeName
    return attr.GetTypeName()


def effective(prim: Usd.Prim, name: str, code: Usd.TimeCode) -> np.ndarray:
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
        if attr and authored_type(attr).type == schema_type(param).type:
            value = attr.Get(code)
    if value is None:
        value = param.fallback_value
    kind = category(schema_type(param))
    if kind in ("number", "vec3"):
        return numbers(value, param.width)
    if kind == "bool":
        return np.asarray(value, dtype=bool).reshape(-1)
    items = [value] if isinstance(value, str) else list(value)
    return np.asarray([str(v) for v in items], dtype=object)


def fmt(value) -> str:
    array = np.asarray(value, dtype=np.float64)
    if array.ndim == 0:
        return f"{float(array):g}"
    return "(" + ", ".join(f"{float(v):g}" for v in array.reshape(-1)) + ")"


def is_curves(prim: Usd.Prim) -> bool:
    return prim.IsA(UsdGeom.BasisCurves)


def traverse(stage: Usd.Stage) -> Iterable[Usd.Prim]:
    return stage.Traverse(Usd.TraverseInstanceProxies(Usd.PrimDefaultPredicate))
