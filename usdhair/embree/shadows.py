"""Shadow paths for dual scattering: the exact walk and cheaper estimates of Tf and σ̄f².

Dual scattering needs, per shading point and light (docs/model.md, "Per shading point and
light"), ``log Tf = Σk log āf(θk)``, ``σ̄f² = Σk β̄f²(θk)`` over the hair crossings k between
the point and the light, the directFraction (1 when no hair is crossed), and whether an
opaque mesh blocks the light. A *shadow method* computes those for a batch of points;
``render_pass`` asks the one selected by ``RenderOptions.shadows``:

- ``exact``: ``trace.shadow_paths`` on the camera BVH, every crossing found and deduplicated
  (the reference; bit-for-bit the integrator's original shadow paths).
- ``ribbons``: the same walk on the ray-facing ribbon BVH (``EmbreeScene`` shadow ribbons,
  sharing the control points): the same crossings, one report each, faster on round hair.
- ``vertex``: the exact walk once per strand vertex (segment ends) and light, toward one
  fixed point of the light, then interpolated along the curve at each camera hit (segment
  + u); meshes are still tested per sample. Cost follows the groom, not the image.
- ``voxel``: a grid of the hair's expected crossings per unit length toward the light
  (deep-opacity style: fiber length x projected width, per voxel, per light), marched
  along each sample's ray; meshes still tested per sample. No hair ray tracing at all.

Approximations (measured in docs/shadows.md): the cached methods use one direction per
light (a distant light's axis, the centre of a sphere/rect/disk light), so soft lights lose
the variation of shadows over the light; a dome light has no such direction and falls back
to the per-sample walk (on ribbons when the scene has them). The vertex cache interpolates
Tf, σ̄f² and directFraction linearly in u (Tf linearly, as the mixture of the two vertices'
paths; done in log space so nothing underflows), which makes directFraction fractional.
The voxel grid treats crossings as a Poisson process of the local density: directFraction
``= exp(−N)`` and ``Tf = exp(−Σ n (1 − āf))`` (the expected ``Π āf`` over that process), N
the expected crossings.

Every method stops a path once every channel of Tf is below ``exp(log_tf_cutoff)`` (e^-20
for 'exact', e^-10 for the others): the multiple scattering that path could still carry is
Tf · df · (2āf + π·db·A_b) of the irradiance, at most about 3·exp(cutoff) of it (an energy
bound; docs/shadows.md). Tf is carried as log Tf throughout, so paths
of thousands of crossings neither underflow nor produce NaN.
"""

from __future__ import annotations

import math
import time
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.embree import binding as embree_mod
from usdhair.embree import trace
from usdhair.rendering import lights as lights_mod

METHODS = ("exact", "ribbons", "vertex", "voxel")
DEFAULT_METHOD = "ribbons"  # RenderOptions.shadows: chosen by docs/shadows.md
# Shadow paths stop once every channel of Tf is below e^-20 ≈ 2e-9: the exact method, as
# the integrator always did.
LOG_TF_CUTOFF = -20.0
# The other methods stop at e^-10 ≈ 4.5e-5: light forward-scattered through such a path is
# below 4.5e-5 of the unshadowed light, and dense grooms lit from behind walk 1.3-1.6x
# faster (docs/shadows.md); σ̄f² then covers only the crossings walked, which only matters
# multiplied by that Tf.
FAST_LOG_TF_CUTOFF = -10.0
# Voxel grid: about this many voxels over the hair's bounding box (~128^3), 7 float32 each.
DEFAULT_VOXELS = 1 << 21
# Marches start this many voxels along the ray: a shading point sits on the groom's
# surface, in a voxel whose density is that of the hair around and behind it (and of its
# own fiber), the self-shadowing bias of deep shadow maps; measured in docs/shadows.md.
DEFAULT_VOXEL_START = 1.0
# Tf from the expected crossings N: 'poisson', the mean of Π āf over a Poisson number of
# crossings, exp(-Σ n (1 - āf)); or 'mean', Π āf at the mean count, exp(Σ n log āf).
DEFAULT_VOXEL_TRANSMITTANCE = "poisson"
# A walk asked only whether it crosses any hair stops at its first crossing: log Tf <= 0
# is always below this cutoff.
FIRST_CROSSING_CUTOFF = 1.0
_FIELD_CHANNELS = 7  # crossings density n, n(1 - af) x 3, n beta2 x 3 (per length)


class ShadowQuery(NamedTuple):
    """One shadow ray per shading point (R points)."""

    origins: np.ndarray  # (R, 3) float32, already offset off the surface
    directions: np.ndarray  # (R, 3) float32 unit, toward the sampled light point
    tfar: np.ndarray  # (R,) float32 distance to the light point (0: nothing to trace)
    exclude: np.ndarray  # (R,) int32 the curve being shaded, -1 for none
    segment: np.ndarray  # (R,) int32 global curve segment of a hair hit, -1 otherwise
    u: np.ndarray  # (R,) float32 parameter along that segment


class ShadowResult(NamedTuple):
    blocked: np.ndarray  # (R,) bool: an opaque mesh is in the way
    log_tf: np.ndarray  # (R, 3) float32: log Tf
    sigma2: np.ndarray  # (R, 3) float32: σ̄f²
    direct: np.ndarray  # (R,) float32: directFraction in [0, 1]
    crossings: np.ndarray  # (R,) float32: hair crossings (expected, for the estimates)


class ShadowTables(NamedTuple):
    """What a crossing of curve ``c`` contributes: rows ``item_set[c]`` of the tables."""

    item_set: np.ndarray  # (n_curves,) int32
    af: np.ndarray  # (n_sets, n_theta, 3) āf(θ) on the uniform grid [-π/2, π/2]
    beta2: np.ndarray  # (n_sets, n_theta, 3) β̄f²(θ)


def empty_result(n):
    """A ``ShadowResult`` of ``n`` rows that met nothing (the value of an untraced row)."""
    return ShadowResult(
        np.zeros(n, np.bool_),
        np.zeros((n, 3), np.float32),
        np.zeros((n, 3), np.float32),
        np.ones(n, np.float32),
        np.zeros(n, np.float32),
    )


def put_rows(result: ShadowResult, rows, into: ShadowResult) -> None:
    """Write ``result`` (a result of ``rows``) into those rows of ``into``."""
    for source, target in zip(result, into):
        target[rows] = source


def light_anchor(lights: lights_mod.LightTable, index: int):
    """The fixed point a cached method aims at: ``('distant', unit direction)``,
    ``('point', centre, radius)`` for sphere/rect/disk lights, or None (dome)."""
    kind = int(lights.kinds[index])
    frame = lights.frames[index].astype(np.float64)
    if kind == lights_mod.DISTANT:
        axis = frame[3] / max(np.linalg.norm(frame[3]), 1e-30)
        return ("distant", axis)
    if kind == lights_mod.DOME:
        return None
    radius = float(lights.sizes[index, 0]) if kind == lights_mod.SPHERE else 0.0
    return ("point", frame[0], radius)


def _aim(anchor, points):
    """Unit directions and distances from ``points`` (P, 3) toward ``anchor``."""
    if anchor[0] == "distant":
        directions = np.broadcast_to(anchor[1], points.shape)
        return directions.astype(np.float32), np.full(len(points), 1e30, np.float32)
    offset = anchor[1][None, :] - points.astype(np.float64)
    distance = np.linalg.norm(offset, axis=1)
    directions = offset / np.maximum(distance, 1e-30)[:, None]
    return directions.astype(np.float32), np.maximum(distance - anchor[2], 0.0).astype(np.float32)


# --- exact ------------------------------------------------------------------------------------
class ExactShadows:
    """Per-sample shadow paths (``trace.shadow_paths``), on the camera BVH or the ribbons."""

    def __init__(
        self,
        embree,
        tables: ShadowTables,
        *,
        ribbons: bool = False,
        log_tf_cutoff: float = LOG_TF_CUTOFF,
        name: str | None = None,
    ):
        self.name = name or ("ribbons" if ribbons else "exact")
        self.embree = embree
        self.tables = tables
        self.ribbons = bool(ribbons)
        self.log_tf_cutoff = float(log_tf_cutoff)
        self.build_seconds = {}

    def trace(self, light_index: int, query: ShadowQuery, visibility_only=None) -> ShadowResult:
        """The shadow paths of ``query``; rows where ``visibility_only`` (R,) is True need
        only ``blocked`` and ``direct``: their walks end at the first hair crossed (their
        ``log_tf``, ``sigma2`` and ``crossings`` are then partial)."""
        return self._trace(query, visibility_only, record=False)[0]

    def trace_recorded(self, light_index: int, query: ShadowQuery, visibility_only=None):
        """``trace`` and the record of the full walks' crossings: ``(ShadowResult,
        trace.CrossingRecord)`` over the rows (the visibility-only ones missing), for
        ``replay`` with other crossing tables."""
        return self._trace(query, visibility_only, record=True)

    def replay(self, record):
        """``(ShadowResult, ok)`` of the recorded walks with this method's tables: what
        walking them again would give, bit for bit, where ``ok``; the other rows must be
        walked."""
        tables = self.tables
        paths, ok = trace.replay_crossings(
            record, tables.item_set, tables.af, tables.beta2, self.log_tf_cutoff
        )
        return _result(paths), ok

    def _trace(self, query: ShadowQuery, visibility_only, record: bool):
        """(ShadowResult, CrossingRecord or None): visibility-only rows walked to their
        first crossing, the others in full (recorded when ``record``)."""
        n = len(query.origins)
        if visibility_only is None or not np.any(visibility_only):
            paths = self._paths(query, self.log_tf_cutoff, record)
            return (_result(paths[0]), paths[1]) if record else (_result(paths), None)
        result = empty_result(n)
        visible = np.nonzero(visibility_only)[0]
        full = np.nonzero(~visibility_only)[0]
        put_rows(_result(self._paths(_subset(query, visible), FIRST_CROSSING_CUTOFF)), visible, result)
        crossings = None
        if len(full):
            paths = self._paths(_subset(query, full), self.log_tf_cutoff, record)
            if record:
                paths, crossings = paths
            put_rows(_result(paths), full, result)
        return result, (trace.merge_records(None, n, full, crossings) if record else None)

    def _walk(self, query: ShadowQuery, cutoff: float) -> ShadowResult:
        return _result(self._paths(query, cutoff))

    def _paths(self, query: ShadowQuery, cutoff: float, record=False):
        return trace.shadow_paths(
            self.embree,
            query.origins,
            query.directions,
            query.tfar,
            query.exclude,
            self.tables.item_set,
            self.tables.af,
            self.tables.beta2,
            cutoff,
            ribbons=self.ribbons,
            record=record,
        )


def _result(paths) -> ShadowResult:
    return ShadowResult(
        paths.blocked,
        paths.log_tf,
        paths.sigma2,
        (paths.n_cross == 0).astype(np.float32),
        paths.n_cross.astype(np.float32),
    )


# --- curve knots (segment ends) ---------------------------------------------------------------
@njit(cache=True, fastmath=False)
def _eval_points(vertices, first, basis, u, position, tangent, radius):
    """Axis points, unit tangents and radii of segments ``first[k]`` at ``u[k]``."""
    for k in range(first.shape[0]):
        px, py, pz, tx, ty, tz, r = trace.eval_segment(vertices, first[k], basis, u[k])
        position[k, 0] = px
        position[k, 1] = py
        position[k, 2] = pz
        norm = math.sqrt(tx * tx + ty * ty + tz * tz)
        norm = norm if norm > 0.0 else 1.0
        tangent[k, 0] = tx / norm
        tangent[k, 1] = ty / norm
        tangent[k, 2] = tz / norm
        radius[k] = r


class CurveKnots:
    """The ends of every curve segment, numbered so that segment s runs from knot
    ``knot_of(s)`` (u = 0) to knot ``knot_of(s) + 1`` (u = 1).

    Segments are numbered as Embree numbers them; consecutive segments that join (one
    curve, meeting in u) form a run, and a run of m segments has m + 1 knots, so segment s
    of run r has knot s + r. Only the runs' first segments are kept (``run_start``, about
    one a curve: 8 bytes a strand, where a knot per segment took 4 bytes a segment, 0.22 GB
    at 1 M strands); a knot's segment, curve and point are derived from them and the
    groom's own arrays when asked for (``items``, ``points``), since a 1 M-strand groom has
    57 M knots and a render reads the few the camera sees. ``from_arrays`` holds given
    knots instead (tests)."""

    def __init__(self, run_start, n_segments, batches=(), arrays=None):
        self.run_start = np.asarray(run_start, np.int64)  # (R,) first segment of each run, sorted
        self.n_segments = int(n_segments)  # S = EmbreeScene.n_segments
        self.n_knots = self.n_segments + len(self.run_start)
        # First knot of each run (s + r at s = run_start[r]), for a knot's run.
        self._run_knot = self.run_start + np.arange(len(self.run_start), dtype=np.int64)
        self._batches = batches  # per batch: (first global segment, CurvesBatch)
        self._arrays = arrays  # (position, tangent, radius, item) when given

    @classmethod
    def from_arrays(cls, position, tangent, radius, item, segment_knot):
        """Given knots (``segment_knot[s]``: segment s's u = 0 knot, numbered from 0)."""
        arrays = (
            np.asarray(position, np.float32),
            np.asarray(tangent, np.float32),
            np.asarray(radius, np.float32),
            np.asarray(item, np.int32),
        )
        segment_knot = np.asarray(segment_knot, np.int64)
        if len(segment_knot) and segment_knot[0] != 0:
            raise ValueError("segment_knot must number the knots from 0")
        # A run starts where a segment's knot is not the previous segment's u = 1 knot.
        begins = np.ones(len(segment_knot), np.bool_)
        begins[1:] = segment_knot[1:] != segment_knot[:-1] + 1
        knots = cls(np.nonzero(begins)[0], len(segment_knot), arrays=arrays)
        if knots.n_knots != len(arrays[3]):
            raise ValueError(f"{knots.n_knots} knots from segment_knot, {len(arrays[3])} given")
        return knots

    def __len__(self):
        return self.n_knots

    @property
    def nbytes(self) -> int:
        """Bytes held (the groom's own arrays, which the queries read, excluded)."""
        return self.run_start.nbytes + self._run_knot.nbytes + sum(a.nbytes for a in self._arrays or ())

    def knot_of(self, segment) -> np.ndarray:
        """(k,) int64 knot at u = 0 of each of ``segment`` (its u = 1 knot is the next)."""
        segment = np.asarray(segment, np.int64)
        return segment + np.searchsorted(self.run_start, segment, side="right") - 1

    def _by_batch(self, knots):
        """Per batch holding some of ``knots``: (their rows in ``knots``, the batch, their
        segments in it, whether each is its segment's u = 1 end). A knot starts its segment,
        else (the last knot of a run of joined segments) it ends the one before."""
        knots = np.asarray(knots, np.int64)
        run = np.searchsorted(self._run_knot, knots, side="right") - 1
        segment = knots - run
        run_end = np.append(self.run_start[1:], self.n_segments)[run]  # one past its last segment
        at_end = segment == run_end
        segment -= at_end
        offsets = np.array([first for first, _ in self._batches], np.int64)
        which = np.searchsorted(offsets, segment, side="right") - 1
        for b in np.unique(which):
            rows = np.nonzero(which == b)[0]
            first, batch = self._batches[b]
            yield rows, batch, segment[rows] - first, at_end[rows]

    def items(self, knots):
        """(k,) int32 curve of each knot."""
        if self._arrays is not None:
            return np.ascontiguousarray(self._arrays[3][np.asarray(knots, np.int64)])
        out = np.empty(len(knots), np.int32)
        for rows, batch, local, _ in self._by_batch(knots):
            out[rows] = np.asarray(batch.segment_item)[local]
        return out

    def points(self, knots):
        """(position (k, 3), unit root-to-tip tangent (k, 3), radius (k,)) float32 of the
        knots ``knots`` on their curve's axis."""
        if self._arrays is not None:
            return tuple(np.ascontiguousarray(a[np.asarray(knots, np.int64)]) for a in self._arrays[:3])
        position = np.empty((len(knots), 3), np.float32)
        tangent = np.empty((len(knots), 3), np.float32)
        radius = np.empty(len(knots), np.float32)
        for rows, batch, local, at_end in self._by_batch(knots):
            p = np.empty((len(rows), 3), np.float32)
            t = np.empty((len(rows), 3), np.float32)
            r = np.empty(len(rows), np.float32)
            _eval_points(
                _flat_vertices(batch),
                np.asarray(batch.segment_index)[local].astype(np.int64),  # not all S of them as int64
                embree_mod.BASIS_CODES[batch.basis],
                at_end.astype(np.float64),
                p,
                t,
                r,
            )
            position[rows], tangent[rows], radius[rows] = p, t, r
        return position, tangent, radius


def _flat_vertices(batch):
    return embree_mod.flat_control_points(batch.points, batch.radii)


def _traced_batches(scene):
    # The delegate adds every non-empty curves batch in order: the global segment numbering.
    return [batch for batch in scene.curves if len(batch.segment_index)]


@njit(cache=True, fastmath=False)
def _run_starts(item, u0, du, first_segment, out):
    """How many runs of joined segments there are, and, when ``out`` has room for them,
    each run's first segment (numbered from ``first_segment``) into it.

    A segment continues the previous one when both are of one curve and meet in u
    (np.isclose's rule, in float32 as the arrays are). One pass, nothing allocated: the
    numpy form of it took ~25 bytes a segment of temporaries (1.4 GB at 1 M strands)."""
    tol = np.float32(1e-5)
    fill = out.shape[0] > 0
    runs = 0
    for s in range(item.shape[0]):
        joined = False
        if s > 0 and item[s] == item[s - 1]:
            reached = u0[s - 1] + du[s - 1]
            joined = abs(u0[s] - reached) <= tol + tol * abs(reached)
        if not joined:
            if fill:
                out[runs] = first_segment + s
            runs += 1
    return runs


def curve_knots(scene) -> CurveKnots:
    """Segment-end knots of every curve of ``scene`` in the Embree segment numbering."""
    starts, batches = [], []
    n_segments = 0
    for batch in _traced_batches(scene):
        arrays = (
            np.asarray(batch.segment_item, np.int32),
            np.asarray(batch.segment_u0, np.float32),
            np.asarray(batch.segment_du, np.float32),
        )
        runs = _run_starts(*arrays, np.int64(n_segments), np.zeros(0, np.int64))
        starts.append(np.empty(runs, np.int64))
        if runs:
            _run_starts(*arrays, np.int64(n_segments), starts[-1])
        batches.append((n_segments, batch))
        n_segments += len(arrays[0])
    if not batches:
        return CurveKnots(np.zeros(0, np.int64), 0)
    return CurveKnots(np.concatenate(starts), n_segments, tuple(batches))


def _light_side(points, tangents, radius, directions):
    """Knot origins on the fiber surface facing the light, then off it as the integrator
    leaves a hair surface (a hundredth of a radius plus float noise along the ray): the
    axis would see neighbours a camera hit on the surface does not."""
    along = np.einsum("ij,ij->i", directions, tangents)[:, None]
    across = directions - along * tangents
    norm = np.linalg.norm(across, axis=1, keepdims=True)
    across = np.where(norm > 1e-6, across / np.maximum(norm, 1e-30), 0.0)
    scale = np.maximum(np.abs(points).max(axis=1), 1.0) * 1e-5
    return (points + across * radius[:, None] + directions * (radius * 1e-2 + scale)[:, None]).astype(
        np.float32
    )


class _KnotPaths:
    """One light's shadow paths from the knots, computed on demand."""

    def __init__(self, n_knots):
        self.done = np.zeros(n_knots, np.bool_)
        self.log_tf = np.zeros((n_knots, 3), np.float32)
        self.sigma2 = np.zeros((n_knots, 3), np.float32)
        self.direct = np.ones(n_knots, np.float32)
        self.crossings = np.zeros(n_knots, np.float32)


class VertexCacheShadows:
    """Shadow paths per strand vertex and light, interpolated along the curve.

    Knots are traced the first time a camera hit needs them (so a render pays for the
    visible part of the groom once, whatever its resolution and sample count), from the
    curve's axis toward the light's fixed point, through the hair alone; opaque meshes
    are then tested per sample on the mesh-only BVH. Points not on hair (meshes) and dome
    lights use ``fallback`` per sample."""

    def __init__(
        self,
        embree,
        scene,
        lights,
        tables: ShadowTables,
        *,
        log_tf_cutoff: float = LOG_TF_CUTOFF,
        fallback=None,
    ):
        self.name = "vertex"
        self.embree = embree
        self.lights = lights
        self.tables = tables
        self.log_tf_cutoff = float(log_tf_cutoff)
        self.fallback = fallback or ExactShadows(
            embree, tables, ribbons=embree.has_ribbons, log_tf_cutoff=log_tf_cutoff
        )
        start = time.perf_counter()
        self.knots = curve_knots(scene)
        if self.knots.n_segments != embree.n_segments:
            raise ValueError(
                f"{self.knots.n_segments} curve segments in the scene, "
                f"{embree.n_segments} in the Embree scene"
            )
        self.build_seconds = {"knots": time.perf_counter() - start}
        self._paths = {}

    def knot_paths(self, light_index: int, needed=None) -> _KnotPaths:
        """The light's knot paths, tracing those in ``needed`` (indices; None: all) not
        traced yet."""
        anchor = light_anchor(self.lights, light_index)
        if anchor is None:
            raise ValueError("a dome light has no fixed direction to cache")
        paths = self._paths.get(light_index)
        if paths is None:
            paths = self._paths[light_index] = _KnotPaths(len(self.knots))
        todo = np.nonzero(~paths.done)[0] if needed is None else needed[~paths.done[needed]]
        if len(todo):
            start = time.perf_counter()
            knots = self.knots
            position, tangent, radius = knots.points(todo)
            directions, distance = _aim(anchor, position)
            origins = _light_side(position, tangent, radius, directions)
            walked = trace.shadow_paths(
                self.embree,
                origins,
                directions,
                distance * (1.0 - 1e-4),
                knots.items(todo),
                self.tables.item_set,
                self.tables.af,
                self.tables.beta2,
                self.log_tf_cutoff,
                ribbons=self.embree.has_ribbons,
                meshes_opaque=False,
            )
            paths.log_tf[todo] = walked.log_tf
            paths.sigma2[todo] = walked.sigma2
            paths.direct[todo] = walked.n_cross == 0
            paths.crossings[todo] = walked.n_cross
            paths.done[todo] = True
            key = f"light {light_index}"
            self.build_seconds[key] = self.build_seconds.get(key, 0.0) + (time.perf_counter() - start)
        return paths

    def trace(self, light_index: int, query: ShadowQuery, visibility_only=None) -> ShadowResult:
        n = len(query.origins)
        on_hair = query.segment >= 0
        if light_anchor(self.lights, light_index) is None or not on_hair.any():
            return self.fallback.trace(light_index, query, visibility_only)
        result = empty_result(n)
        rest = np.nonzero(~on_hair)[0]
        if len(rest):
            only = None if visibility_only is None else visibility_only[rest]
            put_rows(self.fallback.trace(light_index, _subset(query, rest), only), rest, result)
        rows = np.nonzero(on_hair)[0]
        first = self.knots.knot_of(query.segment[rows])
        paths = self.knot_paths(light_index, np.unique(np.concatenate([first, first + 1])))
        log_tf, sigma2, direct, crossings = interpolate_knots(paths, first, query.u[rows])
        result.log_tf[rows] = log_tf
        result.sigma2[rows] = sigma2
        result.direct[rows] = direct
        result.crossings[rows] = crossings
        result.blocked[rows] = trace.mesh_occlusion(
            self.embree, query.origins[rows], query.directions[rows], query.tfar[rows]
        )
        return result


def interpolate_knots(paths, first, u):
    """``(log_tf, sigma2, direct, crossings)`` at ``u`` in [0, 1] between knots ``first``
    and ``first + 1`` of ``paths`` (arrays ``log_tf`` (K, 3), ``sigma2`` (K, 3), ``direct``
    (K,), ``crossings`` (K,)).

    Tf = (1 - u) Tf_a + u Tf_b, the mixture of the two knots' paths, evaluated in log space
    (log-sum-exp) so that paths of thousands of crossings neither underflow nor turn into
    NaN; it is exact at the knots. σ̄f², directFraction and crossings are linear in u."""
    n = len(first)
    out = (
        np.empty((n, 3), np.float32),
        np.empty((n, 3), np.float32),
        np.empty(n, np.float32),
        np.empty(n, np.float32),
    )
    _interpolate(
        np.ascontiguousarray(paths.log_tf, np.float32),
        np.ascontiguousarray(paths.sigma2, np.float32),
        np.ascontiguousarray(paths.direct, np.float32),
        np.ascontiguousarray(paths.crossings, np.float32),
        np.ascontiguousarray(first, np.int64),
        np.ascontiguousarray(u, np.float64),
        *out,
    )
    return out


@njit(cache=True, fastmath=False, parallel=True)
def _interpolate(
    knot_log_tf, knot_sigma2, knot_direct, knot_crossings, first, u, log_tf, sigma2, direct, crossings
):
    for k in prange(first.shape[0]):
        a = first[k]
        b = a + 1
        f = min(1.0, max(0.0, u[k]))
        g = 1.0 - f
        for c in range(3):
            la = float(knot_log_tf[a, c])
            lb = float(knot_log_tf[b, c])
            if f == 0.0:
                log_tf[k, c] = la
            elif f == 1.0:
                log_tf[k, c] = lb
            else:
                # log((1 - f) e^la + f e^lb), shifted by the larger exponent.
                m = max(la, lb)
                log_tf[k, c] = m + math.log(g * math.exp(la - m) + f * math.exp(lb - m))
            sigma2[k, c] = g * knot_sigma2[a, c] + f * knot_sigma2[b, c]
        direct[k] = g * knot_direct[a] + f * knot_direct[b]
        crossings[k] = g * knot_crossings[a] + f * knot_crossings[b]


def _subset(query: ShadowQuery, rows) -> ShadowQuery:
    return ShadowQuery(*(np.ascontiguousarray(field[rows]) for field in query))


# --- voxel grid -------------------------------------------------------------------------------
class VoxelGrid(NamedTuple):
    origin: np.ndarray  # (3,) float64 corner of voxel (0, 0, 0)
    size: float  # voxel edge
    dims: np.ndarray  # (3,) int64


def voxel_grid_for(scene, target_voxels: int = DEFAULT_VOXELS) -> VoxelGrid:
    """Cubic voxels over the hair's control points (padded by a voxel and the widest
    radius), about ``target_voxels`` of them."""
    batches = _traced_batches(scene)
    if not batches:
        return VoxelGrid(np.zeros(3), 1.0, np.ones(3, np.int64))
    low = np.min([b.points.min(axis=0) for b in batches], axis=0).astype(np.float64)
    high = np.max([b.points.max(axis=0) for b in batches], axis=0).astype(np.float64)
    pad = max(float(b.radii.max()) for b in batches)
    extent = np.maximum(high - low + 2 * pad, 1e-6)
    size = float(np.cbrt(np.prod(extent) / max(int(target_voxels), 1)))
    size = max(size, float(extent.max()) / 1024.0)  # keep any axis at most 1024 voxels
    dims = np.ceil(extent / size).astype(np.int64) + 2
    return VoxelGrid(low - pad - size, size, dims)


@njit(cache=True, fastmath=False)
def _deposit(
    vertices,
    first,
    item,
    basis,
    item_set,
    af,
    beta2,
    origin,
    size,
    dims,
    point_light,
    lx,
    ly,
    lz,
    mean_log,
    field,
):
    """Add one batch of segments to ``field`` (nx, ny, nz, 7): per unit ray length toward
    the light, the expected crossings n, n (1 - af) (``mean_log``: n (-log af)) and
    n beta2 (per channel).

    A fiber piece of length dl and radius r whose tangent T makes angle γ with the ray D
    is crossed by the rays through its projected area 2 r dl sin γ; divided by the voxel
    volume that is the crossings per unit length of ray (the mean free path's inverse)."""
    n_sets, n_theta = af.shape[0], af.shape[1]
    nx, ny, nz = dims[0], dims[1], dims[2]
    inv_volume = 1.0 / (size * size * size)
    values = np.empty(_FIELD_CHANNELS)
    for k in range(first.shape[0]):
        # Pieces no longer than half a voxel: length from the chords through u = 1/2.
        ax, ay, az, _, _, _, _ = trace.eval_segment(vertices, first[k], basis, 0.0)
        bx, by, bz, _, _, _, _ = trace.eval_segment(vertices, first[k], basis, 0.5)
        cx, cy, cz, _, _, _, _ = trace.eval_segment(vertices, first[k], basis, 1.0)
        length = math.sqrt((bx - ax) ** 2 + (by - ay) ** 2 + (bz - az) ** 2) + math.sqrt(
            (cx - bx) ** 2 + (cy - by) ** 2 + (cz - bz) ** 2
        )
        pieces = min(max(int(math.ceil(2.0 * length / size)), 1), 256)
        s = item_set[item[k]] if 0 <= item[k] < item_set.shape[0] else 0
        s = min(max(s, 0), n_sets - 1)
        for j in range(pieces):
            u = (j + 0.5) / pieces
            px, py, pz, tx, ty, tz, r = trace.eval_segment(vertices, first[k], basis, u)
            speed = math.sqrt(tx * tx + ty * ty + tz * tz)
            if not speed > 0.0:
                continue
            tx, ty, tz = tx / speed, ty / speed, tz / speed
            if point_light:
                dx, dy, dz = lx - px, ly - py, lz - pz
                d = math.sqrt(dx * dx + dy * dy + dz * dz)
                if not d > 0.0:
                    continue
                dx, dy, dz = dx / d, dy / d, dz / d
            else:
                dx, dy, dz = lx, ly, lz
            along = min(1.0, max(-1.0, dx * tx + dy * ty + dz * tz))
            n = 2.0 * max(r, 0.0) * speed / pieces * math.sqrt(1.0 - along * along) * inv_volume
            if n == 0.0:
                continue
            theta = math.asin(along)
            # Trilinear splat onto voxel centres (origin + (i + 1/2) size).
            gx = (px - origin[0]) / size - 0.5
            gy = (py - origin[1]) / size - 0.5
            gz = (pz - origin[2]) / size - 0.5
            ix, iy, iz = int(math.floor(gx)), int(math.floor(gy)), int(math.floor(gz))
            fx, fy, fz = gx - ix, gy - iy, gz - iz
            values[0] = n
            for c in range(3):
                a = trace.table_lookup(af, s, n_theta, theta, c)
                values[1 + c] = n * (-math.log(max(a, trace.LOG_FLOOR)) if mean_log else 1.0 - a)
                values[4 + c] = n * trace.table_lookup(beta2, s, n_theta, theta, c)
            for corner in range(8):
                cx_ = ix + (corner & 1)
                cy_ = iy + ((corner >> 1) & 1)
                cz_ = iz + ((corner >> 2) & 1)
                if cx_ < 0 or cy_ < 0 or cz_ < 0 or cx_ >= nx or cy_ >= ny or cz_ >= nz:
                    continue
                w = (
                    (fx if corner & 1 else 1.0 - fx)
                    * (fy if (corner >> 1) & 1 else 1.0 - fy)
                    * (fz if (corner >> 2) & 1 else 1.0 - fz)
                )
                for c in range(_FIELD_CHANNELS):
                    field[cx_, cy_, cz_, c] += w * values[c]


@njit(cache=True, fastmath=False, parallel=True)
def _march(
    origins, directions, tfar, field, origin, size, dims, cutoff, start, log_tf, sigma2, direct, crossings
):
    """Integrate the field along each ray (3D DDA over voxels) from ``start`` (a distance
    along the ray) to tfar."""
    for r in prange(origins.shape[0]):
        acc = np.zeros(_FIELD_CHANNELS)
        o = (float(origins[r, 0]), float(origins[r, 1]), float(origins[r, 2]))
        d = (float(directions[r, 0]), float(directions[r, 1]), float(directions[r, 2]))
        t0, t1 = start, float(tfar[r])
        ok = t1 > 0.0
        for a in range(3):
            if not (math.isfinite(o[a]) and math.isfinite(d[a])):
                ok = False
                break
            low = origin[a]
            high = origin[a] + dims[a] * size
            if d[a] != 0.0:
                ta, tb = (low - o[a]) / d[a], (high - o[a]) / d[a]
                t0 = max(t0, min(ta, tb))
                t1 = min(t1, max(ta, tb))
            elif o[a] < low or o[a] > high:
                ok = False
        if ok and t0 < t1:
            index = np.empty(3, np.int64)
            step = np.empty(3, np.int64)
            t_next = np.empty(3)
            t_delta = np.empty(3)
            for a in range(3):
                g = (o[a] + d[a] * t0 - origin[a]) / size
                index[a] = min(max(int(math.floor(g)), 0), dims[a] - 1)
                if d[a] > 0.0:
                    step[a] = 1
                    t_next[a] = (origin[a] + (index[a] + 1) * size - o[a]) / d[a]
                    t_delta[a] = size / d[a]
                elif d[a] < 0.0:
                    step[a] = -1
                    t_next[a] = (origin[a] + index[a] * size - o[a]) / d[a]
                    t_delta[a] = -size / d[a]
                else:
                    step[a] = 0
                    t_next[a] = math.inf
                    t_delta[a] = math.inf
            t = t0
            while t < t1:
                a = 0
                if t_next[1] < t_next[a]:
                    a = 1
                if t_next[2] < t_next[a]:
                    a = 2
                t_end = min(t_next[a], t1)
                length = t_end - t
                if length > 0.0:
                    cell = field[index[0], index[1], index[2]]
                    for c in range(_FIELD_CHANNELS):
                        acc[c] += cell[c] * length
                t = t_end
                if -acc[1] < cutoff and -acc[2] < cutoff and -acc[3] < cutoff:
                    break
                index[a] += step[a]
                if index[a] < 0 or index[a] >= dims[a]:
                    break
                t_next[a] += t_delta[a]
        crossings[r] = acc[0]
        direct[r] = math.exp(-acc[0])
        for c in range(3):
            log_tf[r, c] = -acc[1 + c]
            sigma2[r, c] = acc[4 + c]


class VoxelShadows:
    """Per light, a voxel field of expected crossings toward the light, marched per sample.

    The field is built the first time a light is asked for (one pass over the groom's
    segments); opaque meshes are tested per sample on the mesh-only BVH; dome lights use
    ``fallback``."""

    def __init__(
        self,
        embree,
        scene,
        lights,
        tables: ShadowTables,
        *,
        log_tf_cutoff: float = LOG_TF_CUTOFF,
        target_voxels: int = DEFAULT_VOXELS,
        start_offset: float = DEFAULT_VOXEL_START,
        transmittance: str = DEFAULT_VOXEL_TRANSMITTANCE,
        fallback=None,
    ):
        self.name = "voxel"
        self.embree = embree
        self.scene = scene
        self.lights = lights
        self.item_set = np.ascontiguousarray(tables.item_set, np.int32)
        if self.item_set.size == 0:
            self.item_set = np.zeros(1, np.int32)
        self.af = np.ascontiguousarray(tables.af, np.float64)
        self.beta2 = np.ascontiguousarray(tables.beta2, np.float64)
        self.log_tf_cutoff = float(log_tf_cutoff)
        self.grid = voxel_grid_for(scene, target_voxels)
        self.start_offset = float(start_offset)
        if transmittance not in ("poisson", "mean"):
            raise ValueError("transmittance must be 'poisson' or 'mean'")
        self.transmittance = transmittance
        self.fallback = fallback or ExactShadows(
            embree, tables, ribbons=embree.has_ribbons, log_tf_cutoff=log_tf_cutoff
        )
        self.build_seconds = {}
        self._fields = {}

    def field(self, light_index: int) -> np.ndarray:
        """The light's (nx, ny, nz, 7) float32 field (built on first use)."""
        field = self._fields.get(light_index)
        if field is not None:
            return field
        anchor = light_anchor(self.lights, light_index)
        if anchor is None:
            raise ValueError("a dome light has no fixed direction to voxelize toward")
        start = time.perf_counter()
        grid = self.grid
        field = np.zeros(tuple(int(x) for x in grid.dims) + (_FIELD_CHANNELS,), np.float32)
        point_light = anchor[0] == "point"
        target = anchor[1]
        for batch in _traced_batches(self.scene):
            _deposit(
                _flat_vertices(batch),
                np.asarray(batch.segment_index, np.int64),
                np.asarray(batch.segment_item, np.int32),
                embree_mod.BASIS_CODES[batch.basis],
                self.item_set,
                self.af,
                self.beta2,
                grid.origin,
                grid.size,
                grid.dims,
                point_light,
                float(target[0]),
                float(target[1]),
                float(target[2]),
                self.transmittance == "mean",
                field,
            )
        self._fields[light_index] = field
        self.build_seconds[f"light {light_index}"] = time.perf_counter() - start
        return field

    def march(self, light_index: int, origins, directions, tfar) -> ShadowResult:
        """The field integrated along rays (no mesh test)."""
        field = self.field(light_index)
        n = len(origins)
        result = empty_result(n)
        if n:
            grid = self.grid
            _march(
                np.ascontiguousarray(origins, np.float32),
                np.ascontiguousarray(directions, np.float32),
                np.ascontiguousarray(tfar, np.float32),
                field,
                grid.origin,
                grid.size,
                grid.dims,
                self.log_tf_cutoff,
                self.start_offset * grid.size,
                result.log_tf,
                result.sigma2,
                result.direct,
                result.crossings,
            )
        return result

    def trace(self, light_index: int, query: ShadowQuery, visibility_only=None) -> ShadowResult:
        if light_anchor(self.lights, light_index) is None:
            return self.fallback.trace(light_index, query, visibility_only)
        result = self.march(light_index, query.origins, query.directions, query.tfar)
        result.blocked[:] = trace.mesh_occlusion(self.embree, query.origins, query.directions, query.tfar)
        return result


# --- selection --------------------------------------------------------------------------------
def uses_ribbons(method: str) -> bool:
    """Whether ``method`` wants the scene's ribbon BVH (its own walks, or its fallback's)."""
    _check(method)
    return method != "exact"


def _check(method):
    if method not in METHODS:
        raise ValueError(f"shadows must be one of {', '.join(METHODS)}, got {method!r}")


def make_shadows(method: str, embree, scene, lights, tables: ShadowTables, **options):
    """The shadow method called ``method`` (see the module docstring) for one prepared
    scene. ``options``: ``log_tf_cutoff`` (default: LOG_TF_CUTOFF for 'exact', so that it
    reproduces the original shadow paths bit-for-bit, FAST_LOG_TF_CUTOFF for the others);
    ``target_voxels``, ``start_offset``, ``transmittance`` for 'voxel'."""
    _check(method)
    if method != "exact":
        options.setdefault("log_tf_cutoff", FAST_LOG_TF_CUTOFF)
    if method in ("exact", "ribbons"):
        # Without a ribbon BVH (flat curves need none: theirs are ribbons already) the
        # 'ribbons' walk is the exact one.
        return ExactShadows(
            embree, tables, ribbons=method == "ribbons" and embree.has_ribbons, name=method, **options
        )
    if method == "vertex":
        return VertexCacheShadows(embree, scene, lights, tables, **options)
    return VoxelShadows(embree, scene, lights, tables, **options)
