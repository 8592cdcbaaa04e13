"""Tabulated multiple-scattering transport per parameter set (docs/multiple_scattering.md).

A Monte Carlo photon simulation of the set's *normalized* fiber function f′s / max_rgb ρ(θin)
(every scattering order kept) in canonical media: slabs of parallel fibers along +x, unit
optical depth per unit length across the fibers (σt(ω) = cos θ, the slab of
docs/dual_scattering.md), T crossings thick along the light, lit by a distant light at
inclination θi whose azimuth about the fibers is normal to the slab. Every scattering event
after the photon's first is tallied by the slab, the event's relative depth s = z / T
(crossings toward the light over the slab's), the direction it arrived from (bins in θ and
in azimuth relative to the light), and its class: ``volumeDiffuse`` when any earlier event
of the photon scattered backward (|φ| < π/2), else ``volumeTransmission`` (the split the
path tracer files, usdhair/integrators/path.py). Convolved with the same normalized
function, the histogram per photon and unit depth is the mean multiple scattering a fiber
at that depth sends toward ωr per unit L·cos θi (the same tally of first events would
give f′s_norm · P(unshadowed)):

    M[class, θi, T, s, θr, |φ|, rgb]

The renderer reads T and s from the *expected* crossings of the point's light line toward
the light and away from it (a density field of the hair, not one line's random count:
measured in docs/multiple_scattering.md); see ``usdhair.shading.ms_transport``.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair.hashing import GOLDEN_GAMMA, mix64, unit_float
from usdhair.shading import layout as L
from usdhair.shading.artist import N_COMPONENTS as N_LOBES
from usdhair.shading.artist import (
    artist_sample,
    lobe_weight,
    m_prime,
    n_prime,
    rho_at,
)
from usdhair.shading.lobes import PI, inv_cos2_theta_d

HALF_PI = 0.5 * math.pi

# Table axes (nodes; linear interpolation between them).
N_THETA_I = 19  # light inclination, 10° over [−90°, 90°]
# Canonical slabs, thickness in crossings along the light (thicker hair reads as the last).
THICKNESS = np.array([0.25, 0.5, 1.0, 1.5, 2.0, 3.0, 4.0, 6.0, 8.0, 12.0, 16.0, 24.0, 32.0, 48.0])
N_THICKNESS = THICKNESS.shape[0]
# Relative depth bins, uniform in x with s = (1 − cos πx)/2: finer near both faces.
N_DEPTH = 12
N_THETA_R = 19  # view inclination, 10°
N_PHI = 19  # |φ| between light and view azimuth, 10° over [0, 180°]
# Histogram of the arriving direction (bins).
N_BIN_THETA = 18  # 10°
N_BIN_PHI = 36  # 10° over [−180°, 180°], azimuth relative to the light's
SUBSAMPLES = 24  # per cell and axis when the fiber function is averaged over a cell (0.4°)
N_GLINT_SHIFTS = 8  # strands whose glint shift the table averages over
THETA_I_LIMIT = math.radians(87.0)  # light along the fibers never enters: the last node is simulated here
DEFAULT_PHOTONS = 1500  # per light inclination and slab
RR_WEIGHT = 0.05
MAX_EVENTS = 100000

VOLUME_DIFFUSE = 0
VOLUME_TRANSMISSION = 1


def theta_i_nodes():
    return np.linspace(-HALF_PI, HALF_PI, N_THETA_I)


def theta_r_nodes():
    return np.linspace(-HALF_PI, HALF_PI, N_THETA_R)


def phi_nodes():
    return np.linspace(0.0, PI, N_PHI)


@njit(cache=True, fastmath=False)
def _next(state):
    state += GOLDEN_GAMMA
    return state, unit_float(mix64(state))


@njit(cache=True, fastmath=False)
def depth_bin_x(s):
    """Bin coordinate x ∈ [0, 1] of a relative depth s (inverse of s = (1 − cos πx)/2)."""
    return math.acos(min(max(1.0 - 2.0 * s, -1.0), 1.0)) / PI


def depth_bin_edges():
    x = np.linspace(0.0, 1.0, N_DEPTH + 1)
    return 0.5 * (1.0 - np.cos(PI * x))


@njit(cache=True, fastmath=False, parallel=True)
def photon_histogram(p, rho_table, theta_i, thickness, n_photons, seed):
    """H[class, i, j, depth bin, θ bin, φ bin, rgb]: at light inclination ``theta_i[i]``
    in the slab ``thickness[j]`` thick, the weight of every photon event ≥ 2 per photon
    (divide by the bin's depth to get per unit depth). ``rho_table``: (1, n_theta) max ρ
    of the set (dual tables)."""
    n_i = theta_i.shape[0]
    n_j = thickness.shape[0]
    hist = np.zeros((2, n_i, n_j, N_DEPTH, N_BIN_THETA, N_BIN_PHI, 3))
    v = abs(float(p[L.G_VARIATION]))
    tangent = np.array([1.0, 0.0, 0.0])
    for task in prange(n_i * n_j):  # each task writes its own (i, j) slice
        i = task // n_j
        j = task % n_j
        ti = min(max(theta_i[i], -THETA_I_LIMIT), THETA_I_LIMIT)
        depth = thickness[j]
        d = np.empty(3)
        src = np.empty(3)
        out_dir = np.empty(3)
        w_step = np.empty(3)
        weight = np.empty(3)
        for k in range(n_photons):
            state = mix64(mix64(np.uint64(seed) + np.uint64(task) * GOLDEN_GAMMA) + np.uint64(k))
            d[0], d[1], d[2] = -math.sin(ti), 0.0, -math.cos(ti)
            z = 0.0  # depth below the lit face along its normal (= crossings along the light)
            weight[:] = 1.0 / n_photons
            backward = False
            for event in range(MAX_EVENTS):
                across = math.sqrt(d[1] * d[1] + d[2] * d[2])
                state, u = _next(state)
                z -= d[2] * (-math.log(1.0 - u)) / max(across, 1e-12)
                if z < 0.0 or z > depth:
                    break
                for c in range(3):
                    src[c] = -d[c]
                if event >= 1:
                    theta_src = math.asin(min(max(src[0], -1.0), 1.0))
                    rel = math.atan2(src[2], src[1]) - HALF_PI
                    rel = (rel + PI) % (2.0 * PI) - PI
                    bt = min(int((theta_src + HALF_PI) / PI * N_BIN_THETA), N_BIN_THETA - 1)
                    bp = min(int((rel + PI) / (2.0 * PI) * N_BIN_PHI), N_BIN_PHI - 1)
                    bs = min(int(depth_bin_x(z / depth) * N_DEPTH), N_DEPTH - 1)
                    cls = VOLUME_DIFFUSE if backward else VOLUME_TRANSMISSION
                    for c in range(3):
                        hist[cls, i, j, bs, bt, bp, c] += weight[c]
                state, u0 = _next(state)
                state, u1 = _next(state)
                state, u2 = _next(state)
                state, u3 = _next(state)
                state, us = _next(state)
                shift = v * (2.0 * us - 1.0)
                # f′s is symmetric in its two directions, so the path tracer's sampler of ωi
                # given ωr draws the outgoing direction given the arriving one; its weight is
                # normalized by ρ of the drawn θ, the photon's by ρ of the arriving θ.
                pdf, theta_out, theta_in, phi = artist_sample(
                    src, tangent, p, shift, rho_table, 0, u0, u1, u2, u3, out_dir, w_step
                )
                if not pdf > 0.0:
                    break
                rho_in = rho_at(rho_table, 0, theta_in)
                if not rho_in > 1e-250:
                    break
                ratio = rho_at(rho_table, 0, theta_out) / rho_in
                w_max = 0.0
                for c in range(3):
                    weight[c] *= w_step[c] * ratio
                    w_max = max(w_max, weight[c])
                if abs(phi) < HALF_PI:
                    backward = True
                for c in range(3):
                    d[c] = out_dir[c]
                if not w_max > 0.0:
                    break
                if w_max < RR_WEIGHT / n_photons:
                    state, u = _next(state)
                    if u < 0.5:
                        break
                    for c in range(3):
                        weight[c] *= 2.0
    return hist


@njit(cache=True, fastmath=False)
def _lobe_factors(p, rho_table, shifts, theta_r, phi_r, m_out, n_out):
    """Cell-averaged separable parts of f′s_norm, so that a lobe narrower than the grid keeps
    its energy instead of aliasing: m_out[X, θ bin, θr node] = ⟨M′X(θh)/cos²θd/ρ(θin)⟩ over
    θin in the bin and θr within half a node spacing of the node; n_out[X, φ bin, |φ| node]
    = ⟨N′X(φr − φin)⟩ over φin in the bin, φr within half a spacing and the glint shifts."""
    h_t = PI / N_BIN_THETA
    h_p = 2.0 * PI / N_BIN_PHI
    h_r = theta_r[1] - theta_r[0]
    h_k = phi_r[1] - phi_r[0]
    for x in range(N_LOBES):
        for b in range(N_BIN_THETA):
            for r in range(theta_r.shape[0]):
                acc = 0.0
                count = 0
                for s in range(SUBSAMPLES):
                    t_in = -HALF_PI + (b + (s + 0.5) / SUBSAMPLES) * h_t
                    rho = rho_at(rho_table, 0, t_in)
                    for e in range(SUBSAMPLES):
                        t_out = theta_r[r] + ((e + 0.5) / SUBSAMPLES - 0.5) * h_r
                        if abs(t_out) > HALF_PI:
                            continue
                        count += 1
                        if rho > 1e-250:
                            th = 0.5 * (t_in + t_out)
                            acc += m_prime(p, x, th) * inv_cos2_theta_d(0.5 * (t_out - t_in)) / rho
                m_out[x, b, r] = acc / max(count, 1)
        for b in range(N_BIN_PHI):
            for k in range(phi_r.shape[0]):
                acc = 0.0
                for s in range(SUBSAMPLES):
                    f_in = -PI + (b + (s + 0.5) / SUBSAMPLES) * h_p
                    for e in range(SUBSAMPLES):
                        f_out = phi_r[k] + ((e + 0.5) / SUBSAMPLES - 0.5) * h_k
                        for g in range(shifts.shape[0]):
                            acc += n_prime(p, x, f_out - f_in, shifts[g])
                n_out[x, b, k] = acc / (SUBSAMPLES * SUBSAMPLES * shifts.shape[0])


class TransportTables(NamedTuple):
    """Tabulated multiple scattering of m sets (leading axis)."""

    radiance: (
        np.ndarray
    )  # (m, 2, N_THETA_I, N_THICKNESS, N_DEPTH, N_THETA_R, N_PHI, 3) float32; class 0 vD, 1 vT
    center: np.ndarray  # (m, N_THETA_I, N_THICKNESS, N_DEPTH, 3) float32: θr centroid of the vD flux
    photons: int  # per light inclination and slab


def build_one_set(row, rho_max, n_photons=DEFAULT_PHOTONS, seed=0):
    """(radiance (2, N_THETA_I, N_THICKNESS, N_DEPTH, N_THETA_R, N_PHI, 3), vD centroid) of one set.

    ``row``: the set's multiple-scattering row; ``rho_max``: its (n_theta,) max ρ (dual tables)."""
    p = np.ascontiguousarray(row, np.float64)
    rho_table = np.ascontiguousarray(rho_max, np.float64).reshape(1, -1)
    hist = photon_histogram(p, rho_table, theta_i_nodes(), THICKNESS, int(n_photons), int(seed))
    bin_depth = THICKNESS[:, None] * np.diff(depth_bin_edges())[None, :]  # (T, s) in free paths
    hist /= bin_depth[None, None, :, :, None, None, None]
    v = abs(float(p[L.G_VARIATION]))
    shifts = np.zeros(1) if v == 0.0 else -v + (np.arange(N_GLINT_SHIFTS) + 0.5) * 2.0 * v / N_GLINT_SHIFTS
    m_f = np.empty((N_LOBES, N_BIN_THETA, N_THETA_R))
    n_f = np.empty((N_LOBES, N_BIN_PHI, N_PHI))
    _lobe_factors(p, rho_table, shifts, theta_r_nodes(), phi_nodes(), m_f, n_f)
    w = np.array([[lobe_weight(p, x, c) for c in range(3)] for x in range(N_LOBES)])
    # The tabulated normalized function must not scatter more than it receives: per arriving
    # θ bin, max_rgb ∫ f cos θr dωr ≤ 1 on the grid (trapezoid in θr and |φ|, both halves
    # of the circle). Only rows that a grid-scale lobe at a pole pushes over 1 change.
    t_r = theta_r_nodes()
    w_r = np.full(N_THETA_R, t_r[1] - t_r[0]) * np.cos(t_r) ** 2
    w_r[[0, -1]] *= 0.5
    w_k = np.full(N_PHI, 2.0 * (PI / (N_PHI - 1)))
    w_k[[0, -1]] *= 0.5
    energy = np.einsum("xc,xbr,r,xk->bc", w, m_f, w_r, n_f.mean(axis=1) * w_k[None, :])
    over = np.maximum(energy.max(axis=1), 1.0)
    m_f /= over[None, :, None]
    # M[cls, i, j, s, r, k, c] = Σ_X w[X, c] Σ_t m_f[X, t, r] Σ_q hist[cls, i, j, s, t, q, c] n_f[X, q, k]
    radiance = np.einsum("xc,xtr,zijstqc,xqk->zijsrkc", w, m_f, hist, n_f, optimize=True)
    radiance = np.maximum(radiance, 0.0)
    cos2_r = np.cos(theta_r_nodes()) ** 2  # the hair measure: flux = radiance · cos²θr dθr dφ
    vd = radiance[VOLUME_DIFFUSE].sum(axis=4)  # (i, j, s, r, c) summed over φ
    mass = np.einsum("ijsrc,r->ijsc", vd, cos2_r)
    moment = np.einsum("ijsrc,r->ijsc", vd, cos2_r * theta_r_nodes())
    center = np.where(mass > 0, moment / np.where(mass > 0, mass, 1.0), 0.0)
    return radiance.astype(np.float32), center.astype(np.float32)


def set_key(row, rho_max, n_photons, seed):
    return (
        np.ascontiguousarray(row, np.float64).tobytes()
        + np.ascontiguousarray(rho_max, np.float64).tobytes()
        + np.int64(n_photons).tobytes()
        + np.int64(seed).tobytes()
    )


class TransportCache:
    """Per-set tables keyed by the set's row bytes, so a parameter edit rebuilds only the
    sets that changed. ``builds`` counts sets actually simulated."""

    def __init__(self, max_entries=256):
        self.max_entries = max_entries
        self._entries = {}
        self.builds = 0

    def get(self, row, rho_max, n_photons=DEFAULT_PHOTONS, seed=0):
        key = set_key(row, rho_max, n_photons, seed)
        entry = self._entries.get(key)
        if entry is None:
            entry = build_one_set(row, rho_max, n_photons, seed)
            self.builds += 1
            if len(self._entries) >= self.max_entries:
                self._entries.pop(next(iter(self._entries)))
            self._entries[key] = entry
        return entry


# One cache per process: sessions (and look-dev edits) share the sets already simulated.
SHARED_CACHE = TransportCache()


def build_tables(dual_tables, cache=None, n_photons=DEFAULT_PHOTONS, seed=0):
    """TransportTables for the sets of ``dual_tables`` (their rows and max ρ)."""
    m = dual_tables.rows.shape[0]
    per_set = [
        (
            cache.get(dual_tables.rows[s], dual_tables.rho_max[s], n_photons, seed)
            if cache is not None
            else build_one_set(dual_tables.rows[s], dual_tables.rho_max[s], n_photons, seed)
        )
        for s in range(m)
    ]
    radiance = np.zeros((m, 2, N_THETA_I, N_THICKNESS, N_DEPTH, N_THETA_R, N_PHI, 3), np.float32)
    center = np.zeros((m, N_THETA_I, N_THICKNESS, N_DEPTH, 3), np.float32)
    for s, (rad, cen) in enumerate(per_set):
        radiance[s] = rad
        center[s] = cen
    return TransportTables(radiance=radiance, center=center, photons=int(n_photons))
