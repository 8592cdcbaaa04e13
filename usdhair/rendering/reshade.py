"""The re-shade cache: what a sample pass traced, kept so that a shading edit runs only
the shading kernels again (issue 12).

One entry per sample pass, keyed by the pass (index, count, seed, pixel grid), for one
view (the camera without its pixel grid) of one Embree scene: the primary hits of the
pass (hit rows only, hair first) and, per light, the light sample (``wi``, distance,
weight) and its shadow-path result. Whether a kept
row still holds is decided by content, not by which edit was made
(``usdhair.integrators.direct.render_pass`` asks):

- the hits: the same camera, pass and Embree scene (the session clears the cache when
  it reads geometry again);
- a light sample: the same light (its fingerprint); after a light edit the samples are
  drawn again and the shadows kept when they aim at the same points (an intensity or
  colour edit);
- a shadow row: asked in the same mode (a visibility-only walk, or the full walk) and,
  for a full walk, the same method and crossing tables (``item_set``, ``af``,
  ``beta2``, compared as arrays); other rows are walked again, only they;
- dual scattering's volume terms of a light (``LightRecord.volume``): every shadow row
  kept and the same multiple-scattering inputs (``DualData.volume_key``: the sets, their
  tables, the Hair Volume adjustments). A single-scattering edit of an unlinked look or a
  light's intensity or colour then shades the direct lobes only.

Memory is bounded by ``limit_bytes`` (``DEFAULT_BYTES``): a pass or light record that
does not fit is not kept, and that pass is traced again each render (``counts``
``over_bound``). Per hit row a pass keeps ``HIT_ROW_BYTES`` and per light
``LIGHT_ROW_BYTES``, plus ``CROSSING_BYTES`` per hair crossing its full walks recorded
(``LightRecord.crossings``), ``RECORD_BYTES`` per light record and ``VOLUME_ROW_BYTES``
per dual-scattering hair row whose volume terms are kept: at full coverage one spp of one
light at one megapixel is 165 MB before the crossings and volume terms; under ``--ms
photons`` a pass also keeps the knot rows of its hair rows (``PassRecord.knot_rows``, 24
bytes a row).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from usdhair import digest

DEFAULT_BYTES = 1 << 30  # 1 GiB: 16 spp of a 512 x 512 view with two lights, full coverage
# The Embree hit fields (61 bytes), the ray direction, the image pixel, the film pixel, depth.
HIT_ROW_BYTES = 61 + 12 + 8 + 8 + 4
# wi, distance, weight; blocked, log Tf, sigma2, directFraction, crossings; the walk's mode.
LIGHT_ROW_BYTES = 12 + 4 + 12 + 1 + 12 + 12 + 4 + 4 + 1 + 10  # + the record's offset, state, blocked
CROSSING_BYTES = 4 + 4  # a recorded crossing: its fiber and theta
RECORD_BYTES = 8  # a crossing record's last offset
VOLUME_ROW_BYTES = 2 * 3 * 4  # volumeDiffuse and volumeTransmission of a dual hair row, float32
COUNTS = (
    "primary_traced",  # passes whose camera rays were traced
    "primary_reused",  # passes whose hits came from the cache
    "lights_sampled",  # (pass, light) light samples drawn
    "lights_reused",  # (pass, light) light samples kept
    "shadow_rows_traced",  # shadow rows walked
    "shadow_rows_replayed",  # shadow rows summed again from their recorded crossings
    "shadow_rows_reused",  # shadow rows kept
    "over_bound",  # records not kept: the bound was reached
    "volume_shaded",  # (pass, light) dual volume terms shaded
    "volume_reused",  # (pass, light) dual volume terms kept (only the direct lobes shaded)
)


@dataclass
class LightRecord:
    """One light's sample and shadow rows of a pass (row r: the pass's hit row r)."""

    fingerprint: bytes
    wi: np.ndarray  # (R, 3) float32
    dist: np.ndarray  # (R,) float32
    weight: np.ndarray  # (R, 3) light weight before the visibility test
    shadow: tuple  # embree.shadows.ShadowResult
    full: np.ndarray  # (R,) bool: walked in full (False: visibility only)
    method: tuple  # shadow_method_key of the method that walked them
    tables: tuple  # (item_set, af, beta2) the full walks read
    lines: tuple | None = None  # --ms transport: the light lines' crossings of the hair rows
    # embree.trace.CrossingRecord of the rows walked in full (None: the method keeps none):
    # an edit that changes only the crossing tables sums them again instead of walking.
    crossings: tuple | None = None
    # (volume_key, (K, 2, 3) float32): the dual model's volumeDiffuse and volumeTransmission
    # of its K hair rows, before the light's weight, and the inputs they were shaded from.
    volume: tuple | None = None

    @property
    def nbytes(self) -> int:
        arrays = [
            self.wi,
            self.dist,
            self.weight,
            self.full,
            *self.shadow,
            *(self.lines or ()),
            *(self.crossings or ()),
            *((self.volume[1],) if self.volume is not None else ()),
        ]
        return int(sum(np.asarray(a).nbytes for a in arrays))


@dataclass
class PassRecord:
    """A pass's primary hits: rows are the hit pixels, hair rows first."""

    pixels: np.ndarray  # (R,) int64 film pixels
    n_hair: int
    hits: tuple  # embree.trace.Hits of the R rows
    directions: np.ndarray  # (R, 3) float32 camera ray directions
    image_pixels: np.ndarray  # (R,) int64 full-image pixel of each row (light samples' keys)
    depth: np.ndarray  # (R,) camera-space depth
    lights: dict = field(default_factory=dict)  # light index -> LightRecord
    # (KnotRadiance, curve models, rows, knot row a, knot row b): the rows the knot reads
    # served and their knots' rows in that KnotRadiance (``direct._knot_radiance``).
    knot_rows: tuple | None = None

    @property
    def nbytes(self) -> int:
        arrays = [self.pixels, self.directions, self.image_pixels, self.depth, *self.hits]
        return int(sum(np.asarray(a).nbytes for a in arrays))

    @property
    def total_nbytes(self) -> int:
        """The pass with its lights and knot rows: what the cache counts for it."""
        return (
            self.nbytes
            + sum(light.nbytes for light in self.lights.values())
            + knot_rows_nbytes(self.knot_rows)
        )


def knot_rows_nbytes(rows: tuple | None) -> int:
    """The arrays of a ``PassRecord.knot_rows`` entry (its rows and knot rows), or 0."""
    return 0 if rows is None else int(sum(a.nbytes for a in rows[2:]))


def view_key(camera_model) -> tuple:
    """What a ``CameraModel``'s rays depend on apart from the pixel grid, hashable: the
    view the cache serves (one view can be rendered at several sizes, e.g. look-dev's
    coarse first image)."""
    c = camera_model
    return (
        np.asarray(c.to_world, np.float64).tobytes(),
        bool(c.orthographic),
        float(c.half_width),
        float(c.half_height),
        float(c.offset_x),
        float(c.offset_y),
        float(c.near),
        float(c.far),
    )


def pixel_key(camera_model) -> tuple:
    """The pixel grid of a ``CameraModel``: part of every pass's key."""
    c = camera_model
    return (int(c.width), int(c.height), None if c.window is None else tuple(int(v) for v in c.window))


def light_fingerprint(lights, index: int, radiance: bool = True) -> bytes:
    """A digest of everything light ``index`` of a ``LightTable`` is sampled from; without
    ``radiance``, of where its light goes only (the photon maps hold flux per unit radiance)."""
    fields = [lights.kinds, lights.radiance, lights.frames, lights.sizes, lights.tex_index]
    arrays = [column[index] for column in (fields if radiance else fields[:1] + fields[2:])]
    texture = int(lights.tex_index[index])
    if texture >= 0:
        first, width, height = (int(v) for v in lights.tex_offsets[texture])
        arrays += [lights.tex_offsets[texture, 1:], lights.tex_pixels[first : first + width * height]]
    return digest.of_arrays(*arrays)


def shadow_method_key(shadows) -> tuple:
    """What a shadow method's walks depend on besides the light, the query and the tables."""
    grid = getattr(shadows, "grid", None)
    return (
        type(shadows).__name__,
        getattr(shadows, "name", None),
        float(getattr(shadows, "log_tf_cutoff", 0.0)),
        bool(getattr(shadows, "ribbons", False)),
        None if grid is None else np.asarray(grid.dims).tobytes(),
        getattr(shadows, "start_offset", None),
        getattr(shadows, "transmittance", None),
    )


def same_tables(a: tuple, b: tuple) -> bool:
    """Whether two (item_set, af, beta2) crossing tables are equal (identity first)."""
    return all(x is y or (x.shape == y.shape and np.array_equal(x, y)) for x, y in zip(a, b))


class ReshadeCache:
    """The kept passes of one session, at most ``limit_bytes`` of arrays."""

    def __init__(self, limit_bytes: int = DEFAULT_BYTES):
        self.limit_bytes = int(limit_bytes)
        self.counts = dict.fromkeys(COUNTS, 0)
        self._passes = {}
        self._nbytes = 0
        self._view = None  # (Embree scene, camera_key) the kept passes belong to

    @property
    def nbytes(self) -> int:
        """Bytes held now."""
        return self._nbytes

    def __len__(self) -> int:
        return len(self._passes)

    def passes(self):
        """The kept ``PassRecord``s (tests, reports)."""
        return iter(list(self._passes.values()))

    def clear(self) -> None:
        """Forget every pass (the geometry was read again)."""
        self._passes = {}
        self._nbytes = 0

    def bind(self, embree, camera: tuple) -> None:
        """Serve passes of the Embree scene ``embree`` seen by ``camera`` (a ``view_key``)
        only: another scene or view clears the cache, so passes of a view left behind never
        hold memory the current view needs."""
        view = self._view
        if view is None or view[0] is not embree or view[1] != camera:
            self.clear()
            self._view = (embree, camera)

    def lookup(self, key) -> PassRecord | None:
        return self._passes.get(key)

    def _fits(self, nbytes: int) -> bool:
        if self._nbytes + nbytes <= self.limit_bytes:
            return True
        self.counts["over_bound"] += 1
        return False

    def store(self, key, record: PassRecord) -> bool:
        """Keep ``record`` (its lights included) if it fits; False: not kept."""
        nbytes = record.total_nbytes
        old = self._passes.pop(key, None)
        if old is not None:
            self._nbytes -= old.total_nbytes
        if not self._fits(nbytes):
            return False
        self._passes[key] = record
        self._nbytes += nbytes
        return True

    def store_light(self, key, index: int, light: LightRecord) -> bool:
        """Keep (or replace) light ``index`` of the kept pass ``key`` if it fits."""
        record = self._passes.get(key)
        if record is None:
            return False
        old = record.lights.pop(index, None)
        if old is not None:
            self._nbytes -= old.nbytes
        if not self._fits(light.nbytes):
            return False
        record.lights[index] = light
        self._nbytes += light.nbytes
        return True

    def store_knot_rows(self, key, rows: tuple) -> bool:
        """Keep (or replace) the knot rows (``PassRecord.knot_rows``) of the kept pass ``key``
        if they fit."""
        record = self._passes.get(key)
        if record is None:
            return False
        self._nbytes -= knot_rows_nbytes(record.knot_rows)
        record.knot_rows = None
        nbytes = knot_rows_nbytes(rows)
        if not self._fits(nbytes):
            return False
        record.knot_rows = rows
        self._nbytes += nbytes
        return True

    def count(self, name: str, n: int = 1) -> None:
        self.counts[name] += int(n)
