"""Per-curve artist parameters: read from USD, resolve, pack into arrays.

Pure reading and resolving; no geometry. The schema (``schemas/usdHair/schema.usda``, read
through ``usdhair.usd.hair_schema``) is the only source of attribute names, types, fallbacks,
hard limits, units and packed columns (``usdhair.shading.layout``, generated from it), so
the reader cannot drift from the schema.

For every curve of a BasisCurves prim, each ``hair:*`` attribute resolves, strongest
first, to:

1. the primvar of the same name (``primvars:hair:specular:color``) with ``constant`` or
   ``uniform`` (one value per curve) interpolation, read whole (indexed primvars are
   flattened); constant primvars authored on an ancestor are inherited, as USD defines.
   Honored whether or not the prim has the API, since per-strand data often comes from a
   groom exporter that applies nothing;
2. the attribute's value at the time code, when the prim has ``HairShadingAPI`` (an
   unauthored attribute then yields the schema fallback through the prim definition);
3. the schema fallback from the registry (prims without the API).

Then, in this order:

- non-finite numbers are replaced by the fallback and values are clamped to the schema's
  hard limits (``limits = {hard = {...}}``, the dictionary ``Usd.Attribute.GetHardLimits``
  reads); each replacement or clamp is reported in the optional ``warnings`` list. The
  validator reports the same values as errors; ``--skip-invalid`` renders rely on this;
- attributes whose schema unit is degrees (customData ``usdhair:unit``) are converted to
  radians; bools become 1.0 / 0.0; tokens become indices into their ``allowedTokens``;
- the link is resolved: ``ms_single`` rows equal ``single`` where
  ``hair:multipleScattering:linked`` is true, else the ``hair:ms:*`` values;
- the physical absorption ``sigma_a`` is resolved from ``hair:physical:colorMode``
  (melanin / absorption / color) for the curves whose model is ``physical``; other rows
  hold 0 there (they are never shaded by the physical model).

Bad input a TD must fix (a primvar of the wrong size, interpolation or type, an unknown
token) raises ``SceneError`` naming the file, the prim and the attribute.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

import usdhair
from usdhair.errors import SceneError
from usdhair.shading import layout
from usdhair.usd import hair_schema

ARRAY_WIDTHS = layout.ARRAY_SIZES


# --------------------------------------------------------------------------------------
# The packed result
# --------------------------------------------------------------------------------------
@dataclass
class CurveParams:
    """Resolved shading parameters, one row per curve (``n`` curves, whole scene or one prim).

    Attributes (column meanings in ``usdhair.shading.layout``; angles in radians):
        single:     (n, SINGLE_SIZE) float32, the single-scattering set that drives f′s.
        ms_single:  (n, SINGLE_SIZE) float32, the set that feeds multiple scattering, the
                    link resolved (rows equal ``single`` where linked).
        ms:         (n, MS_SIZE) float32, multiple-scattering switch, densities and the
                    Hair Volume Diffuse / Transmission adjustments.
        physical:   (n, PHYS_SIZE) float32, Chiang 2016 parameters with ``sigma_a``
                    resolved (0 in rows whose model is not physical).
        kajiya:     (n, KK_SIZE) float32, Kajiya-Kay parameters.
        model:      (n,) int32, ``layout.MODEL_ARTIST | MODEL_PHYSICAL | MODEL_KAJIYA_KAY``.
        prim_index: (n,) int32, index of the curve's batch (``Scene.curves[i]``; 0 for
                    one prim read alone).
    """

    single: np.ndarray
    ms_single: np.ndarray
    ms: np.ndarray
    physical: np.ndarray
    kajiya: np.ndarray
    model: np.ndarray
    prim_index: np.ndarray

    @property
    def n(self) -> int:
        """Number of curves (rows)."""
        return int(self.model.shape[0])

    @classmethod
    def empty(cls, n: int) -> CurveParams:
        """Zero-filled arrays for ``n`` curves."""
        arrays = {name: np.zeros((n, width), np.float32) for name, width in ARRAY_WIDTHS.items()}
        return cls(model=np.zeros(n, np.int32), prim_index=np.zeros(n, np.int32), **arrays)


# --------------------------------------------------------------------------------------
# The schema table (usdhair.usd.hair_schema) and where each attribute lands (layout.PACKING,
# generated from the schema). The raw hair:ms:* set ("ms_single") goes to a scratch array
# that the link resolution reads.
# --------------------------------------------------------------------------------------
schema_specs = hair_schema.hair_params
DESTINATIONS = layout.PACKING
RESOLUTION_INPUTS = layout.RESOLUTION_INPUTS


# --------------------------------------------------------------------------------------
# Reading
# --------------------------------------------------------------------------------------
def read_curve_params(prim, time, n_curves: int, *, warnings: list | None = None) -> CurveParams:
    """Resolve the parameters of the ``n_curves`` curves of one BasisCurves prim at ``time``.

    ``time`` is a ``Usd.TimeCode`` or a number. ``prim_index`` is 0 for every row. Clamps
    and replaced non-finite values are appended to ``warnings`` (strings) when given.
    """
    return read_params_bulk([(prim, n_curves)], time, warnings=warnings)


def read_params_bulk(prims_and_counts: Sequence, time, *, warnings: list | None = None) -> CurveParams:
    """Resolve the parameters of several prims into one set of arrays, in the given order.

    ``prims_and_counts``: ``(Usd.Prim, n_curves)`` pairs; row ``offset .. offset + n`` of
    the result belongs to pair ``i`` and has ``prim_index == i``.
    """
    time = time_code(time)
    pairs = [(prim, int(n)) for prim, n in prims_and_counts]
    total = sum(n for _, n in pairs)
    specs = schema_specs()
    out = CurveParams.empty(total)
    scratch = {"ms_raw": np.zeros((total, layout.SINGLE_SIZE), np.float32)}
    for name in RESOLUTION_INPUTS.values():
        scratch[name] = np.zeros((total, 3), np.float64)
    targets = {name: getattr(out, name) for name in ARRAY_WIDTHS} | scratch | {"ms_single": scratch["ms_raw"]}

    offset = 0
    for index, (prim, n) in enumerate(pairs):
        rows = slice(offset, offset + n)
        out.prim_index[rows] = index
        reader = _PrimReader(prim, time, n, specs, warnings)
        for name, array, column, width in DESTINATIONS:
            targets[array][rows, column : column + width] = reader.value(name)
        for name, array in RESOLUTION_INPUTS.items():
            value = reader.value(name)
            targets[array][rows, : value.shape[1]] = value
        offset += n

    linked = scratch["linked"][:, 0] != 0.0
    out.ms_single[:] = np.where(linked[:, None], out.single, scratch["ms_raw"])
    out.model[:] = scratch["model"][:, 0].astype(np.int32)
    _resolve_sigma_a(out, scratch)
    return out


def time_code(time):
    """``time`` as a ``Usd.TimeCode`` (None: the default time)."""
    from pxr import Usd

    if isinstance(time, Usd.TimeCode):
        return time
    if time is None:
        return Usd.TimeCode.Default()
    return Usd.TimeCode(float(time))


class _PrimReader:
    """Resolves one prim's attributes to (1 or n, width) arrays in packed units."""

    def __init__(self, prim, time, n_curves, specs, warnings):
        from pxr import UsdGeom

        self.prim = prim
        self.time = time
        self.n = n_curves
        self.specs = specs
        self.warnings = warnings
        self.has_api = prim.HasAPI(usdhair.SCHEMA_NAME)
        # One query for all the prim's primvars, with constant primvars inherited from
        # ancestors (USD primvar inheritance); keep only the hair ones.
        self.primvars = {
            pv.GetPrimvarName(): pv
            for pv in UsdGeom.PrimvarsAPI(prim).FindPrimvarsWithInheritance()
            if pv.GetPrimvarName().startswith("hair:") and pv.HasAuthoredValue()
        }

    def value(self, name: str) -> np.ndarray:
        spec = self.specs[name]
        primvar = self.primvars.get(name)
        if primvar is not None:
            raw, attribute = self._from_primvar(spec, primvar), primvar.GetAttr()
        elif self.has_api:
            attribute = self.prim.GetAttribute(name)
            raw = self._from_attribute(spec, attribute)
        else:
            return _to_packed_units(spec, spec.fallback[None, :])
        return _to_packed_units(spec, self._checked(spec, raw, attribute))

    def _from_attribute(self, spec, attribute) -> np.ndarray:
        value = attribute.Get(self.time)
        if value is None:
            return spec.fallback[None, :]
        self._check_authored_type(spec, attribute)
        if spec.kind == "token":
            return self._token_codes(spec, [value], attribute)
        return self._numeric(spec, value, attribute).reshape(1, spec.width)

    def _from_primvar(self, spec, primvar) -> np.ndarray:
        attribute = primvar.GetAttr()
        interpolation = str(primvar.GetInterpolation())
        if interpolation not in ("constant", "uniform"):
            raise self._error(
                attribute,
                f"primvar interpolation is '{interpolation}'; per-strand "
                "parameters must be 'constant' or 'uniform' (one value per curve)",
            )
        if primvar.GetElementSize() != 1:
            raise self._error(attribute, f"primvar elementSize is {primvar.GetElementSize()}, must be 1")
        value = primvar.ComputeFlattened(self.time)
        if value is None:
            return spec.fallback[None, :]
        if spec.kind == "token":
            tokens = [value] if isinstance(value, str) else list(value)
            codes = self._token_codes(spec, tokens, attribute)
        else:
            codes = self._numeric(spec, value, attribute)
        expected = 1 if interpolation == "constant" else self.n
        if codes.shape[0] != expected:
            raise self._error(
                attribute,
                f"primvar has {codes.shape[0]} values; {interpolation} "
                f"interpolation needs {expected}"
                + (" (one per curve)" if interpolation == "uniform" else ""),
            )
        return codes

    def _check_authored_type(self, spec, attribute) -> None:
        """The strongest authored spec must have the schema's value type: USD reports the
        schema type for a builtin attribute whatever a layer declares, and reads the
        layer's value anyway (an ``int`` where a ``bool`` belongs, a ``float[]`` for a
        ``color3f``). Roles may differ (``float3`` for ``color3f``)."""
        from pxr import Sdf

        expected = Sdf.ValueTypeNames.Find(spec.type_name)
        for prop in attribute.GetPropertyStack(self.time):
            authored = getattr(prop, "typeName", None)
            if authored:
                if authored.type != expected.type:
                    raise self._error(
                        attribute, f"is authored as {authored}, but the schema type is {expected}"
                    )
                return

    def _numeric(self, spec, value, attribute) -> np.ndarray:
        try:
            array = np.array(value, dtype=np.float64)
        except (TypeError, ValueError):
            message = f"value of type {type(value).__name__} is not a {spec.kind}"
            raise self._error(attribute, message) from None
        if array.ndim == 0 and spec.width == 1:
            return array.reshape(1, 1)
        if spec.width == 3 and array.shape == (3,) and not _is_array_valued(attribute):
            return array.reshape(1, 3)  # one color, not an array of colors
        wrong_colors = spec.width == 3 and (array.ndim != 2 or array.shape[1] != 3)
        if (spec.width == 1 and array.ndim != 1) or wrong_colors:
            raise self._error(
                attribute,
                f"values of shape {array.shape} do not match the schema type "
                f"{'color3f' if spec.kind == 'color' else spec.kind}",
            )
        return array.reshape(-1, spec.width)

    def _token_codes(self, spec, tokens, attribute) -> np.ndarray:
        lookup = {token: i for i, token in enumerate(spec.tokens)}
        try:
            return np.array([lookup[str(t)] for t in tokens], np.float64).reshape(-1, 1)
        except KeyError as missing:
            message = f"unknown token {missing}; allowed: {', '.join(spec.tokens)}"
            raise self._error(attribute, message) from None

    def _checked(self, spec, raw: np.ndarray, attribute) -> np.ndarray:
        """Non-finite -> fallback, then clamp to the hard limits; report both."""
        if spec.kind == "token":
            return raw
        bad = ~np.isfinite(raw)
        if bad.any():
            raw = np.where(bad, spec.fallback[None, :], raw)
            self._warn(
                attribute,
                f"{int(bad.any(axis=1).sum())} non-finite value(s) replaced by the "
                f"fallback {_fmt(spec.fallback)}",
            )
        low, high = raw < spec.hard_min, raw > spec.hard_max
        if low.any() or high.any():
            count = int((low | high).any(axis=1).sum())
            self._warn(
                attribute,
                f"{count} value(s) outside the hard limits [{_fmt(spec.hard_min)}, "
                f"{_fmt(spec.hard_max)}] clamped",
            )
            raw = np.clip(raw, spec.hard_min, spec.hard_max)
        return raw

    def _where(self, attribute):
        """File of the strongest opinion of ``attribute`` (else the stage's root layer)."""
        stack = attribute.GetPropertyStack(self.time) if attribute else []
        layer = stack[0].layer if stack else self.prim.GetStage().GetRootLayer()
        return {
            "file": layer.realPath or layer.identifier,
            "prim": str(self.prim.GetPath()),
            "attribute": attribute.GetName() if attribute else None,
        }

    def _error(self, attribute, message) -> SceneError:
        return SceneError(message, **self._where(attribute))

    def _warn(self, attribute, message):
        if self.warnings is not None:
            self.warnings.append(SceneError(message, **self._where(attribute)).format())


def _is_array_valued(attribute) -> bool:
    return bool(attribute) and attribute.GetTypeName().isArray


def _fmt(values: np.ndarray) -> str:
    parts = [f"{v:g}" for v in values]
    return parts[0] if len(parts) == 1 else "(" + ", ".join(parts) + ")"


def _to_packed_units(spec: hair_schema.Param, values: np.ndarray) -> np.ndarray:
    return spec.packed(values)


# --------------------------------------------------------------------------------------
# Physical absorption
# --------------------------------------------------------------------------------------
def _resolve_sigma_a(out: CurveParams, scratch: dict) -> None:
    """Fill ``physical[:, PHYS_SIGMA_A:+3]`` for the physical-model curves, per color mode."""
    physical_rows = out.model == layout.MODEL_PHYSICAL
    if not physical_rows.any():
        return
    from usdhair.shading import physical  # lazily: only physical renders need it

    mode = scratch["color_mode"][:, 0].astype(np.int64)
    modes = schema_specs()["hair:physical:colorMode"].tokens
    sigma = np.zeros((out.n, 3), np.float64)
    rows = physical_rows & (mode == modes.index("melanin"))
    if rows.any():
        sigma[rows] = physical.sigma_a_from_melanin(
            scratch["melanin"][rows, 0], scratch["red_melanin"][rows, 0]
        )
    rows = physical_rows & (mode == modes.index("absorption"))
    sigma[rows] = scratch["absorption"][rows]
    rows = physical_rows & (mode == modes.index("color"))
    if rows.any():
        sigma[rows] = physical.sigma_a_from_color(
            scratch["color"][rows], out.physical[rows, layout.PHYS_BETA_N].astype(np.float64)
        )
    out.physical[:, layout.PHYS_SIGMA_A : layout.PHYS_SIGMA_A + 3] = sigma
