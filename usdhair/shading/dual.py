"""Multiple scattering by dual scattering on the normalized artist function (docs/model.md).

Zinke et al. 2008 as adapted by Sadeghi et al. 2010, sec. 5. The tables (per parameter
set) live in ``dual_tables``; this module decides which sets a scene needs
(``assign_sets``) and evaluates the six components per shading point and light
(``shade``), in the order of ``COMPONENT_NAMES``:

- specular, transmission, subspecular, glints: ``directFraction · f′X / cos²θd`` from
  the artist set ``single`` (not normalized; each strand's own glint shift);
- volumeDiffuse: ``directFraction·db·fback_direct + (Tf − directFraction)·df·π·db·fback_scatter``,
  both lobes times CB·IB, width σ̄b·wB (then broadened by σ̄f² for the scattered one),
  centre Δb + sB;
- volumeTransmission: ``(Tf − directFraction)·df·fs_scatter·CF·IF``.

Their sum is the hair's beauty. Nothing here multiplies by the light or by cos θi: the
integrator does (``L · cos θi``), as for every model.

Choices beyond the literal formulas (measured in docs/dual_scattering.md):

- fback is normalized numerically (``dual_tables.normalized_lobe``): ∫ fback cos θr dωr
  = Ab exactly, for the actual width and centre, instead of Zinke's printed 2/(π cos²θd).
- fs_scatter broadens each lobe by σ̄f² *keeping its energy*: lobe X becomes a Gaussian
  of width √(βX² + σ̄f²) normalized (the same ``normalized_lobe``) to the energy the
  unbroadened lobe has in fs_scatter, 2π·wX·NG_X·∫M′X cos θr/cos²θd dθr / max ρ.
  Away from the poles that is ``(βX/β′) g′(β′, θh − αX)``, β′ = √(βX² + σ̄f²): Zinke's
  unit-area convolution written with the artist's unit-height lobes. The literal
  g′(β′) gains energy as β′/βX with every hair crossed (+60 % transmitted energy against
  the slab Monte Carlo, unbounded as σ̄f grows), and for a lobe pushed off the sphere
  (offsets near ±90°, floor width) the literal form overflows to inf.
- The multiple-scattering set of a curve is its *set's* row (``DualTables.rows``), so all
  of multiple scattering comes from one consistent, normalized function per set.
- ``Tf − directFraction`` is clamped at 0 (callers may pass fractional visibility).

Shadow paths: the trace layer accumulates, per shadow ray, ``log_tf = Σ log af(θk)``
and ``sigma2 = Σ β̄f²(θk)`` from ``dual_tables.shadow_tables`` and sets
``direct_fraction = 1`` when no hair was crossed, else 0.
"""

import math
from typing import NamedTuple

import numpy as np
from numba import njit, prange

from usdhair import digest
from usdhair.shading import artist
from usdhair.shading import layout as L
from usdhair.shading.artist import GLINT_SEED, eval_components, glint_shift
from usdhair.shading.artist import N_COMPONENTS as N_SINGLE
from usdhair.shading.dual_tables import (
    DualTables,
    TableCache,
    TableSettings,  # noqa: F401  (re-exported: RenderOptions.dual_tables takes a dual.TableSettings)
    build_tables,
    lerp_rgb,
    lobe_center,  # noqa: F401
    lobe_width,
    normalized_lobe_at,
    pole_coordinate,
    shadow_tables,
    theta_coordinate,
)
from usdhair.shading.frame import fiber_angles
from usdhair.shading.interface import PathKernels, ShadingModel
from usdhair.shading.lobes import PI, inv_cos2_theta_d

COMPONENT_NAMES = ("specular", "transmission", "subspecular", "glints", "volumeDiffuse", "volumeTransmission")
SUBSPECULAR, GLINTS = artist.TRT, artist.G  # lobe indices of the single set
VOLUME_DIFFUSE = 4
VOLUME_TRANSMISSION = 5
N_COMPONENTS = 6


# --- which table sets a scene needs ---------------------------------------------------

# Quantization steps used only when a scene has more distinct sets than max_sets
# (docs/dual_scattering.md measures what they cost): colors and scales on a log grid of
# 2 % steps, angles on 0.25° steps, densities on 0.01 steps.
QUANT_LOG_STEP = math.log(1.02)
QUANT_ANGLE_STEP = math.radians(0.25)
QUANT_DENSITY_STEP = 0.01
KMEANS_ITERATIONS = 25

_COLOR_SCALE_COLUMNS = np.array(
    [
        L.R_COLOR,
        L.R_COLOR + 1,
        L.R_COLOR + 2,
        L.R_SCALE,
        L.TT_COLOR,
        L.TT_COLOR + 1,
        L.TT_COLOR + 2,
        L.TT_SCALE,
        L.TRT_COLOR,
        L.TRT_COLOR + 1,
        L.TRT_COLOR + 2,
        L.TRT_SCALE,
        L.G_COLOR,
        L.G_COLOR + 1,
        L.G_COLOR + 2,
        L.G_SCALE,
    ]
)
_ANGLE_COLUMNS = np.array([c for c in range(L.SINGLE_SIZE) if c not in set(_COLOR_SCALE_COLUMNS.tolist())])


def _features(keys):
    """Rows (+ db in the last column) in units of one quantization step."""
    out = np.empty_like(keys)
    out[:, _COLOR_SCALE_COLUMNS] = np.log(np.maximum(keys[:, _COLOR_SCALE_COLUMNS], 1e-6)) / QUANT_LOG_STEP
    out[:, _ANGLE_COLUMNS] = keys[:, _ANGLE_COLUMNS] / QUANT_ANGLE_STEP
    out[:, -1] = keys[:, -1] / QUANT_DENSITY_STEP
    return out


def _weighted_kmeans(points, weights, k):
    """Deterministic weighted k-means (k-means++ seeding with a fixed seed)."""
    rng = np.random.default_rng(0)
    centers = [points[np.argmax(weights)]]
    d2 = np.sum((points - centers[0]) ** 2, axis=1)
    for _ in range(1, k):
        prob = weights * d2
        total = prob.sum()
        pick = int(np.argmax(d2)) if total <= 0 else int(rng.choice(len(points), p=prob / total))
        centers.append(points[pick])
        d2 = np.minimum(d2, np.sum((points - points[pick]) ** 2, axis=1))
    centers = np.array(centers)
    label = np.zeros(len(points), np.int64)
    for _ in range(KMEANS_ITERATIONS):
        dist = ((points[:, None, :] - centers[None, :, :]) ** 2).sum(axis=2)
        label = np.argmin(dist, axis=1)
        for c in range(k):
            members = label == c
            if members.any():
                centers[c] = np.average(points[members], axis=0, weights=weights[members])
    return label


def unique_rows(keys):
    """``np.unique(keys, axis=0, return_inverse=True, return_counts=True)``, at once when
    every row is bitwise the first (a groom of one look: sorting 1 M rows took seconds)."""
    keys = np.ascontiguousarray(keys)
    if len(keys) and keys.ndim == 2:
        words = keys.view(np.uint8).reshape(len(keys), -1)
        if np.array_equal(words, np.broadcast_to(words[0], words.shape)):
            return keys[:1].copy(), np.zeros(len(keys), np.intp), np.array([len(keys)])
    unique, inverse, counts = np.unique(keys, axis=0, return_inverse=True, return_counts=True)
    return unique, inverse.reshape(-1), counts


def assign_sets(ms_single, ms, max_sets=64):
    """One table set per distinct multiple-scattering set of the scene.

    ms_single (n, SINGLE_SIZE), ms (n, MS_SIZE) per curve. Returns ``(set_rows (m,
    SINGLE_SIZE) float64, set_db (m,) float64, curve_set (n,) int32)``; curves with
    multiple scattering off get −1 and no set. With at most ``max_sets`` distinct
    (row, db) pairs the sets are exact; beyond that rows are quantized (2 % in color and
    scale, 0.25° in angle, 0.01 in density) and, if still too many, merged by weighted
    k-means in that quantized space; each set is then the mean row of its curves."""
    ms_single = np.asarray(ms_single, np.float64)
    ms = np.asarray(ms, np.float64)
    n = ms_single.shape[0]
    if ms_single.ndim != 2 or ms_single.shape[1] != L.SINGLE_SIZE:
        raise ValueError(f"ms_single must have shape (n, {L.SINGLE_SIZE})")
    if ms.shape != (n, L.MS_SIZE):
        raise ValueError(f"ms must have shape ({n}, {L.MS_SIZE})")
    if max_sets < 1:
        raise ValueError("max_sets must be at least 1")
    curve_set = np.full(n, -1, np.int32)
    enabled = np.flatnonzero(ms[:, L.MS_ENABLE] > 0.5)
    if enabled.size == 0:
        return np.zeros((0, L.SINGLE_SIZE)), np.zeros(0), curve_set
    keys = np.concatenate(
        [ms_single[enabled], ms[enabled, L.MS_BACKWARD_DENSITY : L.MS_BACKWARD_DENSITY + 1]], axis=1
    )
    unique, inverse, _ = unique_rows(keys)
    if len(unique) > max_sets:
        cells, cell_of_key, counts = np.unique(
            np.round(_features(unique)), axis=0, return_inverse=True, return_counts=True
        )
        cell_of_key = cell_of_key.reshape(-1)
        group_of_cell = (
            np.arange(len(cells))
            if len(cells) <= max_sets
            else _weighted_kmeans(cells, counts.astype(np.float64), max_sets)
        )
        group_of_key = group_of_cell[cell_of_key]
        used, group_of_key = np.unique(group_of_key, return_inverse=True)
        per_key = np.bincount(inverse, minlength=len(unique)).astype(np.float64)
        unique = np.array(
            [
                np.average(unique[group_of_key == g], axis=0, weights=per_key[group_of_key == g])
                for g in range(len(used))
            ]
        )
        inverse = group_of_key.reshape(-1)[inverse]
    curve_set[enabled] = inverse.astype(np.int32)
    return np.ascontiguousarray(unique[:, : L.SINGLE_SIZE]), np.ascontiguousarray(unique[:, -1]), curve_set


# --- evaluation -----------------------------------------------------------------------


@njit(cache=True, fastmath=False)
def shade_point(
    theta_i, theta_r, phi, p, shift, q, set_index, tables, log_tf, sigma2_f, direct_fraction, scratch, out
):
    """The six components of one shading point (``out`` (6, 3), overwritten).

    p: the curve's ``single`` row; shift: its glint shift; q: its ``ms`` row; set_index:
    its table set (−1: no multiple scattering); tables: ``KernelTables``; log_tf,
    sigma2_f: (3,) from the shadow path; scratch: (4, 3) float64 work space (no
    allocation per point)."""
    t_db, t_a_b, t_delta_b, t_sigma_b, t_fs_energy, t_lobe_alpha, t_lobe_beta, lobe_norm = tables
    eval_components(theta_i, theta_r, phi, p, shift, scratch)
    for x in range(N_SINGLE):
        for c in range(3):
            out[x, c] = direct_fraction * scratch[x, c]
    for c in range(3):
        out[VOLUME_DIFFUSE, c] = 0.0
        out[VOLUME_TRANSMISSION, c] = 0.0
    if set_index < 0:
        return

    theta_h = 0.5 * (theta_i + theta_r)
    inv_c2 = inv_cos2_theta_d(0.5 * (theta_r - theta_i))
    i, frac = theta_coordinate(t_a_b.shape[1], theta_i)
    n_i, n_t = lobe_norm.shape[0], lobe_norm.shape[1]
    ni, nfi = pole_coordinate(theta_i, n_i)  # lobe-norm table coordinate of θi, shared below
    db = t_db[set_index]
    df = max(float(q[L.MS_FORWARD_DENSITY]), 0.0)
    back_scale = max(float(q[L.VD_SCALE]), 0.0)
    back_offset = float(q[L.VD_OFFSET])
    back_width = float(q[L.VD_ROUGHNESS])
    forward_scale = max(float(q[L.VT_SCALE]), 0.0)

    scattered = scratch[0]  # Tf − directFraction per channel
    fs = scratch[1]
    any_scattered = False
    for c in range(3):
        scattered[c] = max(math.exp(float(log_tf[c])) - direct_fraction, 0.0)
        any_scattered = any_scattered or scattered[c] > 0.0
        fs[c] = 0.0

    # Forward scattering: each lobe of the normalized set broadened by σ̄f², keeping its energy.
    # The glints share the subspecular's longitudinal lobe: one evaluation of both energies.
    merge_glints = (
        t_lobe_alpha[set_index, GLINTS] == t_lobe_alpha[set_index, SUBSPECULAR]
        and t_lobe_beta[set_index, GLINTS] == t_lobe_beta[set_index, SUBSPECULAR]
    )
    for x in range((GLINTS if merge_glints else N_SINGLE) if any_scattered else 0):
        c_x = lobe_center(t_lobe_alpha[set_index, x], theta_i)
        nj, nfj = pole_coordinate(2.0 * c_x - theta_i, n_t)
        beta = t_lobe_beta[set_index, x]
        for c in range(3):
            energy = (1.0 - frac) * t_fs_energy[set_index, i, x, c] + frac * t_fs_energy[
                set_index, i + 1, x, c
            ]
            if merge_glints and x == SUBSPECULAR:
                energy += (1.0 - frac) * t_fs_energy[set_index, i, GLINTS, c] + frac * t_fs_energy[
                    set_index, i + 1, GLINTS, c
                ]
            if energy > 0.0 and scattered[c] > 0.0:
                width = lobe_width(math.sqrt(beta * beta + max(float(sigma2_f[c]), 0.0)))
                fs[c] += normalized_lobe_at(lobe_norm, energy, width, c_x, theta_h, inv_c2, ni, nfi, nj, nfj)

    for c in range(3):
        # Backscatter: Zinke's A_b, Δb, σ̄b with the artist's offset and width adjustments.
        a_b = lerp_rgb(t_a_b, set_index, i, frac, c)
        c_b = lobe_center(lerp_rgb(t_delta_b, set_index, i, frac, c) + back_offset, theta_i)
        nj, nfj = pole_coordinate(2.0 * c_b - theta_i, n_t)
        width = lobe_width(lerp_rgb(t_sigma_b, set_index, i, frac, c) * back_width)
        fb_direct = 0.0
        if direct_fraction > 0.0 and a_b > 0.0:
            fb_direct = normalized_lobe_at(lobe_norm, a_b, width, c_b, theta_h, inv_c2, ni, nfi, nj, nfj)
        fb_scatter = 0.0
        if scattered[c] > 0.0 and a_b > 0.0:
            broad = lobe_width(math.sqrt(width * width + max(float(sigma2_f[c]), 0.0)))
            fb_scatter = normalized_lobe_at(lobe_norm, a_b, broad, c_b, theta_h, inv_c2, ni, nfi, nj, nfj)

        back_color = max(float(q[L.VD_COLOR + c]), 0.0) * back_scale
        forward_color = max(float(q[L.VT_COLOR + c]), 0.0) * forward_scale
        out[VOLUME_DIFFUSE, c] = (
            back_color * db * (direct_fraction * fb_direct + scattered[c] * df * PI * fb_scatter)
        )
        out[VOLUME_TRANSMISSION, c] = forward_color * scattered[c] * df * fs[c]


SHADE_CHUNK = 256  # shading points per parallel task


@njit(cache=True, fastmath=False, parallel=True)
def shade_kernel(
    wi, wr, tangent, curve, single, ms, curve_set, tables, log_tf, sigma2_f, direct_fraction, seed
):
    """Unchecked batch kernel behind ``shade`` (callable from other numba code)."""
    k_count = wi.shape[0]
    out = np.empty((k_count, N_COMPONENTS, 3), dtype=np.float32)
    # Points in chunks, so each chunk allocates its work space once (not once a point).
    n_chunks = (k_count + SHADE_CHUNK - 1) // SHADE_CHUNK
    for b in prange(n_chunks):
        scratch = np.empty((N_SINGLE, 3))
        point = np.empty((N_COMPONENTS, 3))
        for k in range(b * SHADE_CHUNK, min(k_count, (b + 1) * SHADE_CHUNK)):
            row = curve[k]
            p = single[row]
            theta_i, theta_r, phi = fiber_angles(wi[k], wr[k], tangent[k])
            shift = glint_shift(row, seed, p[L.G_VARIATION])
            shade_point(
                theta_i,
                theta_r,
                phi,
                p,
                shift,
                ms[row],
                curve_set[row],
                tables,
                log_tf[k],
                sigma2_f[k],
                float(direct_fraction[k]),
                scratch,
                point,
            )
            for x in range(N_COMPONENTS):
                for c in range(3):
                    out[k, x, c] = point[x, c]
    return out


class KernelTables(NamedTuple):
    """The DualTables arrays the shading kernels read."""

    db: np.ndarray  # (m,)
    a_b: np.ndarray  # (m, n_theta, 3)
    delta_b: np.ndarray  # (m, n_theta, 3)
    sigma_b: np.ndarray  # (m, n_theta, 3)
    fs_energy: np.ndarray  # (m, n_theta, 4, 3)
    lobe_alpha: np.ndarray  # (m, 4)
    lobe_beta: np.ndarray  # (m, 4)
    lobe_norm: np.ndarray  # (NORM_N_THETA, NORM_N_T, NORM_N_SIGMA)


def kernel_tables(tables) -> KernelTables:
    return KernelTables(
        tables.db,
        tables.A_b,
        tables.delta_b,
        tables.sigma_b,
        tables.fs_energy,
        tables.lobe_alpha,
        tables.lobe_beta,
        tables.lobe_norm,
    )


def shade(
    wi, wr, tangent, curve, single, ms_single, ms, curve_set, tables, log_tf, sigma2_f, direct_fraction, seed
):
    """The six components for K shading points and one light each: float32 (K, 6, 3).

    wi, wr, tangent: (K, 3) toward the light, toward the viewer, fiber tangent. curve:
    (K,) row into the per-curve arrays ``single`` (n, SINGLE_SIZE), ``ms_single`` (n,
    SINGLE_SIZE), ``ms`` (n, MS_SIZE), ``curve_set`` (n,) (from ``assign_sets``; the
    multiple scattering reads the set's tables, so ``ms_single`` is only checked for
    shape). tables: ``build_tables(set_rows, set_db)``. log_tf, sigma2_f: (K, 3) shadow
    path sums; direct_fraction: (K,). seed: the render's seed (glint shifts)."""
    wi, wr, tangent, curve, single = artist.contiguous_points(wi, wr, tangent, curve, single)
    ms = np.ascontiguousarray(ms, dtype=np.float32)
    curve_set = np.ascontiguousarray(curve_set, dtype=np.int32)
    log_tf = np.ascontiguousarray(log_tf, dtype=np.float32)
    sigma2_f = np.ascontiguousarray(sigma2_f, dtype=np.float32)
    direct_fraction = np.ascontiguousarray(direct_fraction, dtype=np.float32)
    k_count = wi.shape[0]
    n = single.shape[0]
    if wi.shape != (k_count, 3) or wr.shape != (k_count, 3) or tangent.shape != (k_count, 3):
        raise ValueError("wi, wr and tangent must all have shape (K, 3)")
    if curve.shape != (k_count,) or direct_fraction.shape != (k_count,):
        raise ValueError("curve and direct_fraction must have shape (K,)")
    if log_tf.shape != (k_count, 3) or sigma2_f.shape != (k_count, 3):
        raise ValueError("log_tf and sigma2_f must have shape (K, 3)")
    if single.ndim != 2 or single.shape[1] != L.SINGLE_SIZE or np.shape(ms_single) != single.shape:
        raise ValueError(f"single and ms_single must have shape (n, {L.SINGLE_SIZE})")
    if ms.shape != (n, L.MS_SIZE) or curve_set.shape != (n,):
        raise ValueError(f"ms must have shape (n, {L.MS_SIZE}) and curve_set (n,)")
    if k_count and (curve.min() < 0 or curve.max() >= n):
        raise IndexError("curve index out of range of the per-curve arrays")
    m = tables.A_b.shape[0]
    if n and (curve_set.min() < -1 or curve_set.max() >= m):
        raise IndexError("curve_set refers to a table set that does not exist")
    return shade_kernel(
        wi,
        wr,
        tangent,
        curve,
        single,
        ms,
        curve_set,
        kernel_tables(tables),
        log_tf,
        sigma2_f,
        direct_fraction,
        np.int64(seed),
    )


# --- the model (usdhair.shading.interface): artist with multiple scattering on -----------------
class DualData(NamedTuple):
    single: np.ndarray  # (n, SINGLE_SIZE) float32 per curve: the lobes at the shading point
    ms_single: np.ndarray  # (n, SINGLE_SIZE) per curve (its set's row is what scatters)
    ms: np.ndarray  # (n, MS_SIZE) per curve
    curve_set: np.ndarray  # (n,) int32 table set per curve, −1: not this model's curve
    tables: DualTables
    set_rows: np.ndarray  # (m, SINGLE_SIZE) float64: the sets' rows (the path tracer's f′s_norm)
    rho: np.ndarray  # (m, n_theta) float64: their max_rgb ρ(θ)
    # Whether any curve shows multiple scattering (``shows_volume_light``), once per
    # prepare: the integrator asks every pass whether it needs the photons.
    volume_light: bool
    # A digest of everything the volume terms read besides the geometry and the shadow
    # path (``volume_key``): equal keys, equal volume terms (the re-shade cache keeps them).
    volume_key: bytes = b""


def _claims(params):
    return (params.model == L.MODEL_ARTIST) & (params.ms[:, L.MS_ENABLE] > 0.5)


def _prepare(params, curves, context):
    ms = params.ms.copy()
    ms[~curves, L.MS_ENABLE] = 0.0  # other models carry no multiple scattering
    set_rows, set_db, curve_set = assign_sets(params.ms_single, ms)
    settings = getattr(context.options, "dual_tables", None)
    if settings is None:
        cache = context.cache.setdefault("dual", TableCache())
        tables = build_tables(set_rows, set_db, cache=cache)
    else:  # measurement settings: built apart from the cache of default tables
        tables = build_tables(
            set_rows,
            set_db,
            n_theta=settings.n_theta,
            quadrature=settings.quadrature,
            lobe_norm_grid=settings.lobe_norm_grid,
        )
    return DualData(
        np.ascontiguousarray(params.single, np.float32),
        params.ms_single,
        params.ms,
        np.ascontiguousarray(curve_set, np.int32),
        tables,
        np.ascontiguousarray(tables.rows, np.float64),
        np.ascontiguousarray(tables.rho_max, np.float64),
        shows_volume_light(params.ms, curve_set),
        volume_key(params.ms, curve_set, tables),
    )


def volume_key(ms, curve_set, tables) -> bytes:
    """A digest of what ``shade_point``'s volume terms read per curve and set: the ``ms``
    rows (the Hair Volume adjustments, the densities), each curve's set and the sets'
    kernel tables. Not the single-scattering rows: a single-scattering edit of an
    unlinked look keeps it."""
    return digest.of_arrays(ms, curve_set, *kernel_tables(tables))


def dual_direct_only(data):
    """``data`` with every curve's table set off: ``shade`` then returns the four direct
    components and zero volume terms (when another estimator brings the multiple scattering)."""
    return data._replace(curve_set=np.full_like(data.curve_set, -1))


def shows_volume_light(ms, curve_set) -> bool:
    """Whether any curve shows multiple scattering: a table set (``curve_set`` ≥ 0) and a
    Hair Volume Diffuse or Transmission whose colour × scale is not black in its ``ms`` row
    (a look with both at 0 needs no estimator of it)."""
    on = np.asarray(curve_set) >= 0
    if not on.any():
        return False
    ms = ms[on]
    diffuse = (ms[:, L.VD_SCALE] > 0) & (ms[:, L.VD_COLOR : L.VD_COLOR + 3].max(axis=1) > 0)
    transmission = (ms[:, L.VT_SCALE] > 0) & (ms[:, L.VT_COLOR : L.VT_COLOR + 3].max(axis=1) > 0)
    return bool(np.any(diffuse | transmission))


def _shade(data, points):
    return shade(
        points.wi,
        points.wr,
        points.tangent,
        points.curve,
        data.single,
        data.ms_single,
        data.ms,
        data.curve_set,
        data.tables,
        points.log_tf,
        points.sigma2,
        points.direct_fraction,
        GLINT_SEED,
    )


def _crossings(data):
    af, beta2 = shadow_tables(data.tables)
    return af, beta2, data.curve_set


def _scatter(data, curve, wi, wr, tangent, h):
    return artist.norm_eval_kernel(
        data.set_rows, data.rho, data.curve_set, curve, wi, wr, tangent, np.int64(GLINT_SEED)
    )


def _sample(data, curve, wr, tangent, h, u):
    return artist.norm_sample_kernel(
        data.set_rows, data.rho, data.curve_set, curve, wr, tangent, u, np.int64(GLINT_SEED)
    )


def _pdf(data, curve, wi, wr, tangent, h):
    return artist.norm_pdf_kernel(
        data.set_rows, data.rho, data.curve_set, curve, wi, wr, tangent, np.int64(GLINT_SEED)
    )


# The path tracer continues these paths with the normalized set f′s_norm, the function dual
# scattering approximates; at the camera's vertex it uses the artist lobes as dual does.
MODEL = ShadingModel(
    name="dual",
    claims=_claims,
    prepare=_prepare,
    components=COMPONENT_NAMES,
    shade=_shade,
    reads_shadow_terms=True,
    crossings=_crossings,
    path=PathKernels(
        artist.COMPONENT_NAMES,
        artist.path_lobes,
        _scatter,
        _sample,
        _pdf,
        light_side_normalized=True,
        walk_inputs=lambda data: (data.set_rows, data.rho, data.curve_set),
    ),
)
