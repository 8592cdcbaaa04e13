"""The registry of shading models: which model shades each curve, and its prepared data.

Both integrators and the session read this table only; each entry is a
``usdhair.shading.interface.ShadingModel`` exported by its module as ``MODEL``. Adding a
model: write its module, add one line to ``MODELS`` (docs/adding_a_model.md)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from usdhair import digest
from usdhair.shading import artist, dual, kajiya, physical
from usdhair.shading.interface import PrepareContext

# Transmittance of one fiber crossing for hairs whose model has no crossing tables (multiple
# scattering off, physical, Kajiya–Kay). 0.5 sits in the middle of the āf values of typical
# artist settings (docs/rendering.md); it only shapes hair shadows.
DEFAULT_CROSSING_TRANSMITTANCE = 0.5

MODELS = (
    dual.MODEL,  # artist, multiple scattering on
    artist.MODEL,  # artist, multiple scattering off
    physical.MODEL,
    kajiya.MODEL,
)
NO_MODEL = -1


@dataclass
class ShadingTable:
    """Per curve its model (index into ``MODELS``, NO_MODEL: unshaded); per model its data."""

    curve_model: np.ndarray  # (n,) int8
    data: tuple  # len(MODELS): prepared data, None where no curve uses the model

    def get(self, name):
        """The prepared data of the model called ``name`` (None: no curve uses it)."""
        for model, data in zip(MODELS, self.data):
            if model.name == name:
                return data
        raise KeyError(f"no shading model called {name!r}")

    def walk_key(self) -> bytes:
        """A digest of what a photon or path walks through this table (each curve's model
        and the arrays its light-side kernels read, ``PathKernels.walk_inputs``): equal
        keys, equal walks."""
        arrays = [self.curve_model]
        for model, data in zip(MODELS, self.data):
            if data is None or model.path.sample is None:
                arrays.append(None)  # a path that reaches these curves ends there
            elif model.path.walk_inputs is not None:
                arrays.extend(model.path.walk_inputs(data))
            else:
                arrays.extend(a for a in data if isinstance(a, np.ndarray))
        return digest.of_arrays(*arrays)

    def crossing_tables(self):
        """(curve_row (n,) int32, af (m, n_theta, 3), beta2 (m, n_theta, 3)) float32: the
        row of the shadow paths' tables one crossing of each curve reads; the last row is
        the default crossing (DEFAULT_CROSSING_TRANSMITTANCE, no spread)."""
        af_rows, beta_rows = [], []
        curve_row = np.full(len(self.curve_model), -1, np.int32)
        for model, data in zip(MODELS, self.data):
            if data is None or model.crossings is None:
                continue
            af, beta2, rows = model.crossings(data)
            offset = sum(len(a) for a in af_rows)
            curve_row = np.where(rows >= 0, rows + offset, curve_row)
            af_rows.append(af.astype(np.float32))
            beta_rows.append(beta2.astype(np.float32))
        n_theta = af_rows[0].shape[1] if af_rows else 2
        default_row = sum(len(a) for a in af_rows)
        af_rows.append(np.full((1, n_theta, 3), DEFAULT_CROSSING_TRANSMITTANCE, np.float32))
        beta_rows.append(np.zeros((1, n_theta, 3), np.float32))
        af_table = np.ascontiguousarray(np.concatenate(af_rows), np.float32)
        beta2_table = np.ascontiguousarray(np.concatenate(beta_rows), np.float32)
        curve_row = np.where(curve_row >= 0, curve_row, default_row).astype(np.int32)
        return curve_row, af_table, beta2_table


def prepare(params, options, cache) -> ShadingTable:
    """Assign curves to models and run each used model's precomputation."""
    n = len(params.model)
    curve_model = np.full(n, NO_MODEL, np.int8)
    data = []
    context = PrepareContext(options, cache)
    for index, model in enumerate(MODELS):
        curves = model.claims(params) if n else np.zeros(0, bool)
        curve_model[curves] = index
        data.append(model.prepare(params, curves, context) if np.any(curves) else None)
    return ShadingTable(curve_model, tuple(data))
