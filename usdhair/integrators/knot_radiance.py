"""Multiple scattering toward the camera, read from the photon map once per strand knot
(``--ms photons``, the default).

For every knot (segment end, ``embree.shadows.curve_knots``) a camera hit needs, the
light the photon map brings to the fiber there is scattered toward the camera with the
knot's own tangent and its curve's normalized multiple-scattering set:

    L_o(ωo) = Σ_v w_v (1 / A_v) Σ_p Φ_p f′s_norm(ωp → ωo) cos θ(ωp),

over the 2 × 2 × 2 voxels around the knot with trilinear weights w_v (renormalized over
the voxels that hold hair: an empty neighbour is no information, not darkness), every
record of each voxel except the photons' first events (the pass's direct light is
exact). That is the expectation of reading the map at the camera vertex with a voxel
jittered by up to half a cell, so it has that estimate's bias (the voxel blur, measured
in docs/multiple_scattering.md) and none of its noise. Records are filed as the path
tracer files the camera vertex: volumeDiffuse when an earlier event of the photon
scattered backward or off a mesh, else volumeTransmission; volumeDiffuse takes the
sB / wB remap of ``final_gather.backscatter_remap``, and Hair Volume Diffuse /
Transmission colour and scale multiply when a hit looks its knots up (``volume_tints``),
so an edit of them keeps every read. A camera hit reads its segment's two knots, linear in
u, so a pass costs a lookup and the map is read once per visible knot and camera.

The maps hold flux per unit radiance (``photon_map``): each map's reads are kept apart
and ``lookup`` sums them times their light's current radiance, so an intensity or colour
edit re-uses every knot read.
"""

from __future__ import annotations

import math
import time

import numpy as np
from numba import njit, prange

from usdhair.embree.shadows import curve_knots
from usdhair.integrators.final_gather import backscatter_remap
from usdhair.integrators.photon_map import light_radiance
from usdhair.shading import layout as L
from usdhair.shading.artist import GLINT_SEED, glint_shift, norm_eval_terms, set_terms
from usdhair.shading.frame import incident_angles, longitudinal_cos, view_frame

# Knots on each side, along the same curve, whose map reads a knot averages (tent weights):
# neighbouring knots read mostly other voxels, so the map's noise drops, at the price of
# a blur along the strand (docs/multiple_scattering.md measures both).
ALONG_STRAND = 2
# The voxels about a knot pooled: their records over their summed hair area (trilinear
# weights on both), rather than each voxel's density averaged. A voxel holding a few
# strand tips has little area and few records: alone it reads one record over a tiny
# area (a firefly); pooled, it adds little of either (docs/multiple_scattering.md).
POOLED_AREA = True
READ_CHUNK = 1 << 16  # knots whose map reads are computed at a time (``KnotRadiance._read_map``)
KERNEL_CHUNK = 64  # knots of a parallel task of ``_knot_kernel`` (sharing its scratch)


@njit(cache=True, fastmath=False)
def _trilinear(grid, dims, inv_area, px, py, pz, voxels, weights):
    """The up-to-8 voxels about a point that hold hair and their trilinear weights,
    renormalized to sum 1; returns how many (0: no hair about the point)."""
    ci = grid[0, 0] * px + grid[0, 1] * py + grid[0, 2] * pz - grid[3, 0] - 0.5
    cj = grid[1, 0] * px + grid[1, 1] * py + grid[1, 2] * pz - grid[3, 1] - 0.5
    ck = grid[2, 0] * px + grid[2, 1] * py + grid[2, 2] * pz - grid[3, 2] - 0.5
    i0, j0, k0 = math.floor(ci), math.floor(cj), math.floor(ck)
    fi, fj, fk = ci - i0, cj - j0, ck - k0
    n = 0
    total = 0.0
    for corner in range(8):
        i = int(i0) + (corner & 1)
        j = int(j0) + ((corner >> 1) & 1)
        k = int(k0) + ((corner >> 2) & 1)
        if i < 0 or j < 0 or k < 0 or i >= dims[0] or j >= dims[1] or k >= dims[2]:
            continue
        v = (k * dims[1] + j) * dims[0] + i
        if inv_area[v] == 0.0:
            continue
        w = (
            (fi if corner & 1 else 1.0 - fi)
            * (fj if corner & 2 else 1.0 - fj)
            * (fk if corner & 4 else 1.0 - fk)
        )
        if w <= 0.0:
            continue
        voxels[n] = v
        weights[n] = w
        total += w
        n += 1
    for m in range(n):
        weights[m] /= total
    return n


@njit(cache=True, fastmath=False)
def reads_knot(row):
    """Whether a curve's knots are read at all: its Hair Volume Diffuse or Transmission
    scale is above 0 (their colours and scales multiply the reads when looked up)."""
    return row[L.VD_SCALE] > 0.0 or row[L.VT_SCALE] > 0.0


def read_inputs(ms) -> tuple:
    """What a knot read takes of the curves' ``ms`` rows: the Hair Volume Diffuse offset
    and roughness (the sB / wB remap) and whether it is read (``reads_knot``). Colours,
    scales and densities are not in it: a knot read outlives their edits."""
    ms = np.asarray(ms)
    reads = (ms[:, L.VD_SCALE] > 0.0) | (ms[:, L.VT_SCALE] > 0.0)
    return np.ascontiguousarray(ms[:, [L.VD_OFFSET, L.VD_ROUGHNESS]]), reads


def volume_tints(ms, curve):
    """(K, 3) volumeDiffuse and volumeTransmission colour × scale of the curves
    ``curve`` (negative parts clamped to 0), applied to the knot reads when looked up."""
    ms = np.asarray(ms, np.float64)
    # Per curve first, then per hit: a groom has fewer curves than a pass has hits.
    diffuse = (
        np.maximum(ms[:, L.VD_COLOR : L.VD_COLOR + 3], 0.0) * np.maximum(ms[:, L.VD_SCALE], 0.0)[:, None]
    )
    transmission = (
        np.maximum(ms[:, L.VT_COLOR : L.VT_COLOR + 3], 0.0) * np.maximum(ms[:, L.VT_SCALE], 0.0)[:, None]
    )
    curve = np.asarray(curve)
    return diffuse[curve], transmission[curve]


@njit(cache=True, fastmath=False, parallel=True)
def _knot_kernel(
    grid,
    dims,
    start,
    inv_area,
    direction,
    flux,
    backward,
    direct,
    set_rows,
    rho,
    curve_set,
    ms,
    knot_item,
    knot_position,
    knot_tangent,
    eye,
    view,
    orthographic,
    pooled,
    out_d,
    out_t,
):
    """Add one map's volumeDiffuse / volumeTransmission toward the camera at the knots
    (rows: their curve, axis point and tangent; module doc), before their colours and
    scales (``volume_tints``, applied when looked up)."""
    n_knots = knot_item.shape[0]
    for chunk in prange((n_knots + KERNEL_CHUNK - 1) // KERNEL_CHUNK):
        # Scratch shared by the chunk's knots rather than allocated once a knot.
        voxels = np.empty(8, np.int64)
        weights = np.empty(8)
        for q in range(chunk * KERNEL_CHUNK, min((chunk + 1) * KERNEL_CHUNK, n_knots)):
            _read_knot(
                q,
                grid,
                dims,
                start,
                inv_area,
                direction,
                flux,
                backward,
                direct,
                set_rows,
                rho,
                curve_set,
                ms,
                knot_item,
                knot_position,
                knot_tangent,
                eye,
                view,
                orthographic,
                pooled,
                out_d,
                out_t,
                voxels,
                weights,
            )


@njit(cache=True, fastmath=False)
def _read_knot(
    q,
    grid,
    dims,
    start,
    inv_area,
    direction,
    flux,
    backward,
    direct,
    set_rows,
    rho,
    curve_set,
    ms,
    knot_item,
    knot_position,
    knot_tangent,
    eye,
    view,
    orthographic,
    pooled,
    out_d,
    out_t,
    voxels,
    weights,
):
    """``_knot_kernel`` at knot ``q`` (``voxels``, ``weights``: scratch). What depends
    only on the knot (its view frame, its set's terms) is computed once for all its records."""
    curve = knot_item[q]
    s = curve_set[curve]
    if s < 0:
        return
    px, py, pz = knot_position[q, 0], knot_position[q, 1], knot_position[q, 2]
    if orthographic:
        wo = (view[0], view[1], view[2])
    else:
        wx, wy, wz = eye[0] - px, eye[1] - py, eye[2] - pz
        norm = math.sqrt(wx * wx + wy * wy + wz * wz)
        if not norm > 0.0:
            return
        wo = (wx / norm, wy / norm, wz / norm)
    n = _trilinear(grid, dims, inv_area, px, py, pz, voxels, weights)
    if n == 0:
        return
    row = ms[curve]
    if not reads_knot(row):
        return  # Hair Volume Diffuse and Transmission both off: nothing to read
    p = set_rows[s]
    terms = set_terms(p, glint_shift(curve, GLINT_SEED, p[L.G_VARIATION]))
    tangent = knot_tangent[q]
    frame = view_frame(wo, tangent)
    d0 = d1 = d2 = t0 = t1 = t2 = 0.0  # the sums of volumeDiffuse and volumeTransmission
    area = 0.0
    for m in range(n):
        v = voxels[m]
        if pooled:
            scale = weights[m]
            area += weights[m] / inv_area[v]
        else:
            scale = weights[m] * inv_area[v]
        for r in range(start[v], start[v + 1]):
            if direct[r]:
                continue
            theta_i, theta_r, phi = incident_angles(direction[r], frame)
            cos = longitudinal_cos(direction[r], tangent) * scale
            if backward[r]:
                moved, theta_r, jacobian = backscatter_remap(theta_i, theta_r, row)
                if jacobian == 0.0:
                    continue
                ok, f0, f1, f2 = norm_eval_terms(theta_i, theta_r, phi, terms, rho, s)
                if not ok:
                    continue
                d0 += f0 * cos * jacobian * flux[r, 0]
                d1 += f1 * cos * jacobian * flux[r, 1]
                d2 += f2 * cos * jacobian * flux[r, 2]
            else:
                ok, f0, f1, f2 = norm_eval_terms(theta_i, theta_r, phi, terms, rho, s)
                if not ok:
                    continue
                t0 += f0 * cos * flux[r, 0]
                t1 += f1 * cos * flux[r, 1]
                t2 += f2 * cos * flux[r, 2]
    norm = 1.0 / area if pooled else 1.0
    out_d[q, 0] += d0 * norm
    out_d[q, 1] += d1 * norm
    out_d[q, 2] += d2 * norm
    out_t[q, 0] += t0 * norm
    out_t[q, 1] += t1 * norm
    out_t[q, 2] += t2 * norm


@njit(cache=True, fastmath=False, parallel=True)
def _smooth_kernel(values, ids, rows, items, todo, radius):
    """Tent-weighted mean of each knot in ``todo`` and its ``radius`` neighbours on each
    side that belong to the same curve. ``ids`` (sorted), ``rows``, ``items``: the knots read
    so far, their row of ``values`` and their curve (every neighbour of ``todo`` is among
    them); ``values[row, m]`` (map m) holds the raw read (0: vD, 1: vT) and receives the
    mean (2: vD, 3: vT): linear in the reads, so scaling a map's records scales its mean."""
    n = ids.shape[0]
    for j in prange(todo.shape[0]):
        q = todo[j]
        at = np.searchsorted(ids, q)
        own = items[at]
        # The run of knots about q on its curve: a neighbour past another curve's knot is
        # not on this strand.
        lo = 0
        while (
            lo < radius and at - lo - 1 >= 0 and ids[at - lo - 1] == q - lo - 1 and items[at - lo - 1] == own
        ):
            lo += 1
        hi = 0
        while (
            hi < radius and at + hi + 1 < n and ids[at + hi + 1] == q + hi + 1 and items[at + hi + 1] == own
        ):
            hi += 1
        acc_d = np.zeros(3)
        acc_t = np.zeros(3)
        for m in range(values.shape[1]):
            total = 0.0
            acc_d[:] = 0.0
            acc_t[:] = 0.0
            for d in range(-lo, hi + 1):
                w = radius + 1.0 - abs(d)
                total += w
                row = rows[at + d]
                for c in range(3):
                    acc_d[c] += w * values[row, m, 0, c]
                    acc_t[c] += w * values[row, m, 1, c]
            row = rows[at]
            for c in range(3):
                values[row, m, 2, c] = acc_d[c] / total
                values[row, m, 3, c] = acc_t[c] / total


@njit(cache=True, fastmath=False, parallel=True)
def _interpolate(values, row_a, row_b, u, scale, out_d, out_t):
    """The smoothed knot values (entries 2, 3 of ``values[row, m]``) linear in u between
    rows ``row_a`` (the segment's u = 0 knot) and ``row_b`` (u = 1), summed over the maps
    m times ``scale[m]`` (their light's radiance)."""
    for k in prange(row_a.shape[0]):
        a = row_a[k]
        b = row_b[k]
        f = min(1.0, max(0.0, u[k]))
        for c in range(3):
            d = 0.0
            t = 0.0
            for m in range(values.shape[1]):
                d += scale[m, c] * ((1.0 - f) * values[a, m, 2, c] + f * values[b, m, 2, c])
                t += scale[m, c] * ((1.0 - f) * values[a, m, 3, c] + f * values[b, m, 3, c])
            out_d[k, c] = d
            out_t[k, c] = t


@njit(cache=True, fastmath=False)
def _row_of(ids, rows, knot):
    """The row of ``knot`` among the sorted ``ids`` (−1: not read)."""
    at = np.searchsorted(ids, knot)
    return rows[at] if at < ids.shape[0] and ids[at] == knot else -1


@njit(cache=True, fastmath=False, parallel=True)
def _segment_rows(segment, run_start, ids, rows, smoothed, row_a, row_b):
    """The rows of each segment's two knots (its u = 0 knot: ``CurveKnots.knot_of``) into
    ``row_a``, ``row_b``; returns how many segments lack a smoothed knot (0: all ready)."""
    missing = 0
    for k in prange(segment.shape[0]):
        first = segment[k] + np.searchsorted(run_start, segment[k], side="right") - 1
        a = _row_of(ids, rows, first)
        b = _row_of(ids, rows, first + 1)
        row_a[k] = a
        row_b[k] = b
        if a < 0 or b < 0 or not (smoothed[a] and smoothed[b]):
            missing += 1
    return missing


def _appended(held, new):
    """``held`` followed by ``new`` (``new`` itself when nothing is held: no copy)."""
    return new if len(held) == 0 else np.concatenate([held, new])


class KnotRadiance:
    """The photon maps' multiple scattering toward one camera, per strand knot, computed
    the first time a camera hit needs a knot (a render pays for the visible groom once)."""

    def __init__(self, scene, maps, data, camera_model, knots=None):
        self.knots = knots if knots is not None else curve_knots(scene)
        self.maps = [m for m in maps or () if m.records]
        self.data = data
        to_world = np.asarray(camera_model.to_world, np.float64)
        self.eye = np.ascontiguousarray(to_world[:3, 3])
        view = to_world[:3, 2]  # the camera looks down its −z: +z points back toward it
        self.view = np.ascontiguousarray(view / max(float(np.linalg.norm(view)), 1e-300))
        self.orthographic = bool(camera_model.orthographic)
        # The knots read so far (sorted ids), their row of ``values`` and their curve: only
        # knots a camera hit needed and their neighbours, so a large groom seen in part
        # stays small (nothing is kept per knot of the groom).
        self.ids = np.zeros(0, np.int64)
        self.rows = np.zeros(0, np.int64)
        self.items = np.zeros(0, np.int32)
        # Per knot and map: raw vD, raw vT, smoothed vD, smoothed vT (per unit radiance).
        self.values = np.zeros((0, len(self.maps), 4, 3), np.float32)
        self.smoothed = np.zeros(0, np.bool_)
        self.knots_computed = 0
        self._found = None  # (segment array, its rows) of the last require that read nothing

    def _rows_of(self, knots):
        """Rows of ``values`` of ``knots`` (−1 where not read)."""
        out = np.full(len(knots), -1, np.int64)
        if len(self.ids):
            at = np.minimum(np.searchsorted(self.ids, knots), len(self.ids) - 1)
            found = self.ids[at] == knots
            out[found] = self.rows[at[found]]
        return out

    def _segment_rows(self, segment):
        """(row_a, row_b, missing) of ``_segment_rows``: one parallel pass, no sort."""
        segment = np.ascontiguousarray(segment, np.int64)
        row_a = np.empty(len(segment), np.int64)
        row_b = np.empty(len(segment), np.int64)
        run_start = np.ascontiguousarray(self.knots.run_start, np.int64)
        missing = _segment_rows(segment, run_start, self.ids, self.rows, self.smoothed, row_a, row_b)
        return row_a, row_b, missing

    def require(self, segment) -> float:
        """Compute the knots of ``segment`` (camera hits' segments) not computed yet;
        returns the seconds spent computing (0 when every knot was there)."""
        if len(segment) == 0:
            return 0.0
        found = self._segment_rows(segment)
        if found[2] == 0:  # a re-shaded pass: every knot read already
            self._found = (segment, found)  # for its lookup of the same array
            return 0.0
        first = self.knots.knot_of(segment)
        needed = np.unique(np.concatenate([first, first + 1]))
        rows = self._rows_of(needed)
        ready = np.zeros(len(needed), np.bool_)
        ready[rows >= 0] = self.smoothed[rows[rows >= 0]]
        needed = needed[~ready]
        if len(needed) == 0:
            return 0.0
        start = time.perf_counter()
        n = len(self.knots)
        reach = np.unique(
            np.clip(needed[:, None] + np.arange(-ALONG_STRAND, ALONG_STRAND + 1)[None, :], 0, n - 1)
        )
        self._read_map(reach[self._rows_of(reach) < 0])
        _smooth_kernel(self.values, self.ids, self.rows, self.items, needed, ALONG_STRAND)
        self.smoothed[self._rows_of(needed)] = True
        return time.perf_counter() - start

    def _read_map(self, todo):
        """Each map's light toward the camera at the knots ``todo`` (raw, unsmoothed),
        into new rows of ``values``, READ_CHUNK knots at a time: their points, tangents and
        float64 sums are ~200 bytes a knot while read, and a 1 M-strand groom's first pass
        reads ~2 M knots."""
        if len(todo) == 0:
            return
        data = self.data
        ms = np.ascontiguousarray(data.ms, np.float64)
        todo = np.asarray(todo, np.int64)
        item = np.empty(len(todo), np.int32)
        new_rows = np.zeros((len(todo), len(self.maps), 4, 3), np.float32)
        for first in range(0, len(todo), READ_CHUNK):
            chunk = todo[first : first + READ_CHUNK]
            part = slice(first, first + len(chunk))
            item[part] = self.knots.items(chunk)
            position, tangent, _ = self.knots.points(chunk)
            position = np.ascontiguousarray(position, np.float64)
            tangent = np.ascontiguousarray(tangent, np.float64)
            for m, photon_map in enumerate(self.maps):
                raw_d = np.zeros((len(chunk), 3))
                raw_t = np.zeros((len(chunk), 3))
                _knot_kernel(
                    photon_map.grid,
                    photon_map.dims,
                    photon_map.start,
                    photon_map.inv_area,
                    photon_map.direction,
                    photon_map.flux,
                    photon_map.backward,
                    photon_map.direct,
                    data.set_rows,
                    data.rho,
                    data.curve_set,
                    ms,
                    item[part],
                    position,
                    tangent,
                    self.eye,
                    self.view,
                    self.orthographic,
                    POOLED_AREA,
                    raw_d,
                    raw_t,
                )
                new_rows[part, m, 0] = raw_d
                new_rows[part, m, 1] = raw_t
                del raw_d, raw_t
            del position, tangent
        ids = _appended(self.ids, todo)
        order = np.argsort(ids, kind="stable")
        self.ids = ids[order]
        del ids
        self.rows = _appended(self.rows, len(self.values) + np.arange(len(todo)))[order]
        self.items = _appended(self.items, item)[order]
        self.values = _appended(self.values, new_rows)
        self.smoothed = _appended(self.smoothed, np.zeros(len(todo), np.bool_))
        self.knots_computed += len(todo)

    def found_rows(self, segment):
        """(row_a, row_b): the rows of ``values`` of each segment's two knots, once
        ``require`` has read them. A knot's row never moves, so a re-shaded pass may keep
        them (``reshade.PassRecord.knot_rows``) for ``lookup``."""
        found = self._found
        self._found = None
        row_a, row_b, missing = (
            found[1] if found is not None and found[0] is segment else self._segment_rows(segment)
        )
        if missing:
            raise RuntimeError("KnotRadiance.lookup before require")
        return row_a, row_b

    def lookup(self, segment, u, radiance=None, tints=None, rows=None):
        """(volumeDiffuse, volumeTransmission) (K, 3) of camera hits on ``segment`` at
        ``u`` (their knots computed by ``require``), each map times its light's row of
        ``radiance`` (the light table's (L, 3); None: unit radiance), times ``tints``
        (``volume_tints`` of the hits' curves; None: untinted). ``rows``: ``found_rows``
        of ``segment``, found already."""
        n = len(u)
        out_d = np.zeros((n, 3))
        out_t = np.zeros((n, 3))
        if n == 0:
            return out_d, out_t
        row_a, row_b = self.found_rows(segment) if rows is None else rows
        scale = np.zeros((len(self.maps), 3))
        for m, photon_map in enumerate(self.maps):
            scale[m] = light_radiance(radiance, photon_map.light)
        _interpolate(self.values, row_a, row_b, np.asarray(u, np.float64), scale, out_d, out_t)
        if tints is not None:
            out_d *= tints[0]
            out_t *= tints[1]
        return out_d, out_t
