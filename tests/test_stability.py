"""Numerical stability suite: hard cases for every shading model and for the renderer.

What every case must give: no NaN, no inf, no negative radiance, and the energy bound the
model promises. The bounds are derived here from the models' own documentation
(docs/model.md and the module docstrings), never read back from the code under test:

- artist single scattering (docs/model.md, artist.py): every M′X and N′X is a unit-height
  Gaussian or cos(φ/2), both ≤ 1, so f′X ≤ CX·IX / max(cos²θd, 1e-4) ≤ 1e4·CX·IX
  (negative colors/scales act as 0, so a zero or negative weight gives exactly 0);
- Kajiya-Kay (kajiya.py): diffuse = CD·ID, specular = CS·IS·cos^p(ψ) ∈ [0, CS·IS];
  integrated over the view sphere (ρ = ∫ f cos θr dωr, dω = cos θ dθ dφ) the diffuse
  term reflects exactly π²·Kd, the whole model at most π²·(Kd + Ks);
- physical (Chiang 2016, physical.py): ∫ f cos θi dωi = Σp Ap, and with σa ≥ 0 the
  attenuations sum to F + (1−F)²T/(1−TF) ≤ 1 (= 1 for σa = 0, the white furnace);
- dual scattering (docs/model.md, dual.py): all of multiple scattering comes from the
  *normalized* set, so af + ab ≤ 1 per channel whatever the artist's colors and scales.
  Then Ab = ab·af²/(1−af²) + ab³·af²/(1−af²)³ ≤ af²/(1+af) + af²/(1+af)³ ≤ 1/2 + 1/8
  (ab ≤ 1 − af), and fs_scatter carries the energy 2π·NG_X·(lobe share) = 2·(front share)
  ≤ 2·af ≤ 2. Hence, per channel and light, with s = max(Tf − directFraction, 0):
  ∫ volumeDiffuse cos θr dωr ≤ CB·IB·db·(5/8)·(directFraction + π·df·s) and
  ∫ volumeTransmission cos θr dωr ≤ CF·IF·df·s·2, for scales ×1e4 or ×1e-4 and colors > 1
  alike (and multiplying every multiple-scattering scale by any k leaves them unchanged).

Model-level cases use hypothesis (derandomized, so CI sees the same examples every run)
over directions that include exactly-along-the-tangent and grazing (θ within 1e-4 of
±90°) ones, zero and huge vectors, zero tangents, and parameter rows drawn from the
schema's hard-limit ranges and beyond. Render-level cases are tiny stages (≤ 32x32,
1-2 spp) with degenerate geometry and lights, rendered with every model.
"""

import math

import numpy as np
import pytest
from conftest import build_sheet_stage
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from usdhair.rendering.film import COMPONENTS
from usdhair.rendering.options import RenderOptions
from usdhair.rendering.session import RenderSession
from usdhair.shading import artist, dual, kajiya, physical
from usdhair.shading import layout as L
from usdhair.shading.frame import fiber_angles
from usdhair.shading.lobes import (
    COS2_THETA_D_FLOOR,
    floored_width,
    g_unit_area,
    g_unit_height,
    inv_cos2_theta_d,
    wrap_angle,
)
from usdhair.usd import params as params_mod
from usdhair.usd import validation as validate

from pxr import Gf, UsdGeom, UsdLux, Vt

FLOOR = L.ROUGHNESS_FLOOR
GRAZING = 1e-4  # "θ within 1e-4 of ±90°"
HUGE = 1e4  # the large scale; also the cap for limits the schema leaves open
SCALE_COLUMNS = [L.R_SCALE, L.TT_SCALE, L.TRT_SCALE, L.G_SCALE]
COLOR_COLUMNS = [L.R_COLOR, L.TT_COLOR, L.TRT_COLOR, L.G_COLOR]
AB_BOUND = 0.5 + 0.125  # max of Ab when af + ab ≤ 1 (module docstring)
FS_SCATTER_ENERGY_BOUND = 2.0
# The normalized lobes are exact up to the interpolation of dual_tables' lobe-norm table
# (docs/dual_scattering.md); measured ≤ 0.7 % even at grazing incidence.
NORMALIZATION_TOLERANCE = 0.03


def sweep(n):
    """hypothesis settings for a sweep of n examples: deterministic, no deadline, no database."""
    return settings(
        max_examples=n,
        deadline=None,
        derandomize=True,
        database=None,
        suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
    )


# --- parameter rows from the schema's hard limits -----------------------------------------


def column_limits(array):
    """Per packed column of ``array`` ('single', 'ms', 'physical', 'kajiya'): (low, high) in
    packed units (radians for angles), from the schema's hard limits; open ends become ±HUGE."""
    specs = params_mod.schema_specs()
    width = params_mod.ARRAY_WIDTHS[array]
    low = np.full(width, -HUGE)
    high = np.full(width, HUGE)
    for name, target, column, n in params_mod.DESTINATIONS:
        if target != array:
            continue
        spec = specs[name]
        lo, hi = spec.hard_min, spec.hard_max
        if spec.degrees:
            lo, hi = np.radians(lo), np.radians(hi)
        low[column : column + n] = np.maximum(lo, -HUGE)
        high[column : column + n] = np.minimum(hi, HUGE)
    return low, high


WIDTH_COLUMNS = {
    "single": [L.R_ROUGHNESS, L.TT_ROUGHNESS, L.TRT_ROUGHNESS, L.TT_SPREAD, L.G_SPREAD],
    "kajiya": [L.KK_SPECULAR_ROUGHNESS],
    "ms": [L.VD_ROUGHNESS],
    "physical": [L.PHYS_BETA_M, L.PHYS_BETA_N],
}


@st.composite
def rows(draw, array, beyond=True, nan=False):
    """One parameter row: each column at a hard limit, inside the limits, or (``beyond``)
    anywhere in ±HUGE. Width columns also get the floor, just below it, 0 and 1e-30; with
    ``nan``, the columns whose NaN behaviour the kernel documents (widths: the floor; every
    physical parameter: its floor) may be NaN too."""
    low, high = column_limits(array)
    row = np.empty(len(low))
    for c in range(len(low)):
        options = [st.sampled_from([low[c], high[c]]), st.floats(low[c], high[c])]
        if c in WIDTH_COLUMNS[array]:
            options.append(st.sampled_from([0.0, FLOOR, FLOOR * (1 - 1e-7), 1e-30]))
        if beyond:
            options.append(st.floats(-HUGE, HUGE))
        if nan and (array == "physical" or c in WIDTH_COLUMNS[array]):
            options.append(st.just(math.nan))
        row[c] = draw(st.one_of(*options))
    return row.astype(np.float32).astype(np.float64)  # the scene's packed arrays are float32


@st.composite
def ms_rows(draw):
    """A multiple-scattering row with multiple scattering on (densities within [0, 1])."""
    q = draw(rows("ms", beyond=False))
    q[L.MS_ENABLE] = 1.0
    return q


# --- directions ---------------------------------------------------------------------------

finite32 = st.floats(-1.0, 1.0, width=32)
# Lengths whose squares stay normal float32 numbers (the float32 frame bug below breaks on
# longer and shorter vectors; test_fiber_angles_of_float32_inputs_have_float64_accuracy).
lengths = st.sampled_from([1.0, 1e-15, 1e15, 3.0])


def _unit(v):
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([0.0, 1.0, 0.0])


def _perpendicular(u, v):
    """A unit vector perpendicular to unit u (v's part across u when there is one)."""
    p = v - np.dot(v, u) * u
    if np.linalg.norm(p) < 1e-6:
        p = np.cross(u, [1.0, 0.0, 0.0] if abs(u[0]) < 0.9 else [0.0, 1.0, 0.0])
    return _unit(p)


@st.composite
def tangents(draw):
    kind = draw(st.sampled_from(["random", "axis", "zero", "tiny", "huge"]))
    if kind == "zero":
        return np.zeros(3)
    if kind == "axis":
        return np.eye(3)[draw(st.integers(0, 2))] * draw(st.sampled_from([1.0, -1.0]))
    v = _unit(np.array([draw(finite32), draw(finite32), draw(finite32)]))
    return v * {"random": 1.0, "tiny": 1e-15, "huge": 1e15}[kind]


@st.composite
def directions(draw, u):
    """A direction relative to the (unit) fiber axis u: anywhere, exactly along ±u, within
    GRAZING of ±u, exactly across u, or zero; of any length."""
    kind = draw(st.sampled_from(["random", "along", "grazing", "across", "zero"]))
    if kind == "zero":
        return np.zeros(3)
    free = _unit(np.array([draw(finite32), draw(finite32), draw(finite32)]))
    sign = draw(st.sampled_from([1.0, -1.0]))
    if kind == "random":
        v = free
    elif kind == "along":
        v = sign * u
    elif kind == "grazing":
        eps = draw(st.floats(0.0, GRAZING))
        v = sign * math.cos(eps) * u + math.sin(eps) * _perpendicular(u, free)
    else:
        v = _perpendicular(u, free)
    return v * draw(lengths)


@st.composite
def shading_points(draw, n_rows, max_points=16):
    """(wi, wr, tangent, row) float32/int32 arrays for up to max_points shading points."""
    k = draw(st.integers(1, max_points))
    wi, wr, tangent, row = [], [], [], []
    for _ in range(k):
        t = draw(tangents())
        u = _unit(t) if np.linalg.norm(t) > 0 else np.array([0.0, 1.0, 0.0])
        wi.append(draw(directions(u)))
        wr.append(draw(directions(u)))
        tangent.append(t)
        row.append(draw(st.integers(0, n_rows - 1)))
    f32 = lambda a: np.asarray(a, np.float64).astype(np.float32)
    return f32(wi), f32(wr), f32(tangent), np.asarray(row, np.int32)


def reference_cos2_theta_d(wi, wr, tangent):
    """cos²θd from θ = asin(ω·u / |ω||u|) in float64 (θ = 0 where ω or u is zero: frame.py's
    documented convention). Independent of frame.py's atan2 form."""
    wi, wr, tangent = (np.asarray(a, np.float64) for a in (wi, wr, tangent))
    nu = np.linalg.norm(tangent, axis=1)

    def theta(w):
        nw = np.linalg.norm(w, axis=1)
        ok = (nu > 0) & (nw > 0)
        s = np.einsum("ij,ij->i", w, tangent) / np.where(ok, nw * nu, 1.0)
        return np.where(ok, np.arcsin(np.clip(s, -1.0, 1.0)), 0.0)

    return np.cos(0.5 * (theta(wr) - theta(wi))) ** 2


def assert_finite_non_negative(a, what=""):
    a = np.asarray(a)
    assert np.all(np.isfinite(a)), f"{what}: non-finite values"
    assert np.all(a >= 0), f"{what}: negative values (min {a.min()})"


def weights(single):
    """wX = max(CX, 0)·max(IX, 0) per row, lobe and channel: (n, 4, 3)."""
    single = np.asarray(single, np.float32).astype(np.float64)
    color = np.stack([single[:, c : c + 3] for c in COLOR_COLUMNS], axis=1)
    scale = single[:, SCALE_COLUMNS][:, :, None]
    return np.maximum(color, 0.0) * np.maximum(scale, 0.0)


def assert_artist_bound(f, w, cos2_d, factor=None):
    """f′X ≤ factor·wX / max(cos²θd, floor), and ≤ factor·wX·1e4 whatever θd (f, w: (K, 4, 3))."""
    factor = (np.ones(len(f)) if factor is None else factor)[:, None, None]
    bound = factor * w / np.maximum(cos2_d, COS2_THETA_D_FLOOR)[:, None, None]
    assert np.all(f <= bound * (1 + 1e-3) + 1e-30), "single scattering above CX·IX/cos²θd"
    assert np.all(f <= factor * w / COS2_THETA_D_FLOOR * (1 + 1e-5) + 1e-30), "above 1e4·CX·IX"


# --- scalar building blocks ---------------------------------------------------------------


@sweep(100)
@given(st.floats(-1e15, 1e15))
def test_wrap_angle_lands_in_the_half_open_circle(x):
    w = wrap_angle(x)
    assert -math.pi < w <= math.pi
    if abs(x) < 1e6:  # congruent modulo 2π (beyond that the float spacing exceeds the check)
        k = round((x - w) / (2 * math.pi))
        assert abs(x - w - 2 * math.pi * k) <= 1e-9 * max(1.0, abs(x))


@sweep(100)
@given(
    st.one_of(st.floats(allow_nan=True, allow_infinity=False), st.sampled_from([0.0, FLOOR, -FLOOR])),
    st.floats(-1e6, 1e6),
)
def test_gaussians_and_floors_stay_bounded(beta, x):
    """Any width (NaN, negative, 0, huge) acts as ≥ the floor: g′ ∈ [0, 1], g ≤ 1/(floor·√2π)."""
    assert floored_width(beta) >= FLOOR
    assert 0.0 <= g_unit_height(beta, x) <= 1.0
    assert 0.0 <= g_unit_area(beta, x) <= 1.0 / (FLOOR * math.sqrt(2 * math.pi)) * (1 + 1e-12)


@sweep(100)
@given(st.floats(-1e6, 1e6))
def test_inverse_cos2_theta_d_is_clamped(theta_d):
    assert 1.0 - 1e-12 <= inv_cos2_theta_d(theta_d) <= 1.0 / COS2_THETA_D_FLOOR


@sweep(100)
@given(shading_points(1, max_points=1))
def test_fiber_angles_stay_in_range(points):
    """θ ∈ [−π/2, π/2], φ ∈ (−π, π] for any float32-representable vectors (given as float64)."""
    wi, wr, tangent = (a[0].astype(np.float64) for a in points[:3])
    theta_i, theta_r, phi = fiber_angles(wi, wr, tangent)
    assert -math.pi / 2 <= theta_i <= math.pi / 2 and -math.pi / 2 <= theta_r <= math.pi / 2
    assert -math.pi < phi <= math.pi


def grazing_pair(eps, azimuth=2.0):
    """(wi, wr, u) float32: both directions eps from the tangent, ``azimuth`` apart about it."""
    u = np.array([0.3, -0.4, 0.866])
    u /= np.linalg.norm(u)
    a = np.cross(u, [1.0, 0.0, 0.0])
    a /= np.linalg.norm(a)
    b = np.cross(u, a)
    wi = math.cos(eps) * u + math.sin(eps) * a
    wr = math.cos(eps) * u + math.sin(eps) * (math.cos(azimuth) * a + math.sin(azimuth) * b)
    return tuple(x.astype(np.float32) for x in (wi, wr, u))


def test_fiber_angles_of_float32_inputs_have_float64_accuracy():
    """The frame's accuracy must not depend on the dtype holding the (identical) input values:
    the float32 specialization (the shade kernels') against the float64 one."""
    u = np.array([0.0, 1.0, 0.0], np.float32)
    theta_i, theta_r, _ = fiber_angles(u, u, u)
    assert theta_i <= math.pi / 2 and theta_r <= math.pi / 2
    for eps in (1e-2, 1e-3, 3e-4, 1e-4):
        pair = grazing_pair(eps)
        ours = fiber_angles(*pair)
        ref = fiber_angles(*(x.astype(np.float64) for x in pair))
        assert ours == pytest.approx(ref, abs=1e-6), eps
    x = np.array([1.0, 0.0, 0.0], np.float32)
    for length in (1e-23, 1e20):
        w = (np.array([0.6, 0.8, 0.0]) * length).astype(np.float32)
        assert fiber_angles(w, x, x)[0] == pytest.approx(math.asin(0.6), abs=1e-6), length
    tiny_tangent = (np.array([1.0, 0.0, 0.0]) * 1e-40).astype(np.float32)
    assert fiber_angles(x, x, tiny_tangent)[0] == pytest.approx(math.pi / 2, abs=1e-6)


def test_artist_shade_at_grazing_pairs_matches_float64_angles():
    """What the float32 frame costs in radiance: f′R of ``artist.shade`` for light and viewer
    1e-3 and 1e-4 from the tangent against docs/model.md's formula on float64 angles of the same
    inputs (at 1e-3 the specular is 4 % off, at 1e-4 97 %)."""
    p = np.zeros(L.SINGLE_SIZE)
    p[L.R_COLOR : L.R_COLOR + 3] = 1.0
    # only the specular lobe, its peak moved to the pole where both directions are
    p[L.R_SCALE], p[L.R_ROUGHNESS], p[L.R_OFFSET] = 1.0, math.radians(10.0), math.pi / 2
    for eps in (1e-3, 1e-4):
        wi, wr, u = grazing_pair(eps)
        got = artist.shade(wi[None], wr[None], u[None], np.zeros(1, np.int32), p[None], 0)[0]
        theta_i, theta_r, phi = fiber_angles(*(x.astype(np.float64) for x in (wi, wr, u)))
        # docs/model.md: f′R = CR·IR·g′(βR, θh − αR)·cos(φ/2)/cos²θd
        x = 0.5 * (theta_i + theta_r) - p[L.R_OFFSET]
        expected = (
            math.exp(-0.5 * (x / p[L.R_ROUGHNESS]) ** 2)
            * math.cos(0.5 * phi)
            / math.cos(0.5 * (theta_r - theta_i)) ** 2
        )
        np.testing.assert_allclose(got[artist.R], expected, rtol=1e-4, err_msg=f"eps={eps}")


# --- artist single scattering -------------------------------------------------------------


@sweep(80)
@given(shading_points(3), st.lists(rows("single", nan=True), min_size=3, max_size=3), st.integers(0, 2**31))
def test_artist_single_scattering_is_finite_and_bounded(points, row_list, seed):
    """f′X finite, ≥ 0 and ≤ CX·IX / max(cos²θd, 1e-4) for any row in or beyond the hard
    limits (roughness and glint spread 0, below the floor or NaN, offsets ±90°, scales 0
    to 1e4, colors 0 to 1e4) and any directions (along the tangent, grazing, zero)."""
    wi, wr, tangent, row = points
    single = np.array(row_list)
    f = artist.shade(wi, wr, tangent, row, single, seed).astype(np.float64)
    assert_finite_non_negative(f, "artist")
    assert_artist_bound(f, weights(single)[row], reference_cos2_theta_d(wi, wr, tangent))


@pytest.mark.parametrize("width", [0.0, FLOOR * 0.999, FLOOR, -1.0, float("nan")])
def test_artist_lobes_at_and_below_the_floor_keep_their_unit_peak(width):
    """A width at or below the floor (or NaN) acts as the floor: still a unit-height peak
    (not a delta, not zero), and one floor width away it has fallen to exp(−1/2). The
    same for glint spread → 0."""
    p = np.zeros((1, L.SINGLE_SIZE))
    p[0, L.R_COLOR : L.R_COLOR + 3] = 1.0
    p[0, L.G_COLOR : L.G_COLOR + 3] = 1.0
    p[0, [L.R_SCALE, L.G_SCALE]] = 1.0
    p[0, [L.R_ROUGHNESS, L.TRT_ROUGHNESS, L.G_SPREAD]] = width
    p[0, L.G_ANGLE] = math.radians(30.0)
    # Fiber along x; θi = θr = 0 sits on both longitudinal peaks; φ = 0 (R) and 30° (a glint).
    tangent = np.tile([1.0, 0.0, 0.0], (3, 1))
    glint = math.radians(30.0)
    wi = np.tile([0.0, 0.0, 1.0], (3, 1))
    wr = np.array(
        [
            [0.0, 0.0, 1.0],
            [0.0, math.sin(glint), math.cos(glint)],
            [math.sin(2 * FLOOR), 0.0, math.cos(2 * FLOOR)],
        ]
    )  # θr = 2·floor: θh = floor
    f = artist.shade(wi, wr, tangent, np.zeros(3, np.int32), p, 0).astype(np.float64)
    np.testing.assert_allclose(f[0, artist.R], 1.0, rtol=1e-6)
    np.testing.assert_allclose(f[1, artist.G], 1.0, rtol=1e-5)
    np.testing.assert_allclose(f[2, artist.R], math.exp(-0.5) / math.cos(FLOOR) ** 2, rtol=1e-4)


# --- Kajiya-Kay ---------------------------------------------------------------------------


@sweep(60)
@given(shading_points(2), st.lists(rows("kajiya", nan=True), min_size=2, max_size=2))
def test_kajiya_kay_is_finite_and_bounded(points, row_list):
    """diffuse == CD·ID exactly, specular ∈ [0, CS·IS] (kajiya.py: cos^p ψ ∈ [0, 1])."""
    wi, wr, tangent, row = points
    kk = np.array(row_list)
    f = kajiya.shade(wi, wr, tangent, row, kk, 0).astype(np.float64)
    assert_finite_non_negative(f, "kajiya")
    k32 = kk.astype(np.float32).astype(np.float64)[row]
    kd = np.maximum(k32[:, L.KK_DIFFUSE_COLOR : L.KK_DIFFUSE_COLOR + 3], 0) * np.maximum(
        k32[:, [L.KK_DIFFUSE_SCALE]], 0
    )
    ks = np.maximum(k32[:, L.KK_SPECULAR_COLOR : L.KK_SPECULAR_COLOR + 3], 0) * np.maximum(
        k32[:, [L.KK_SPECULAR_SCALE]], 0
    )
    np.testing.assert_allclose(f[:, kajiya.DIFFUSE], kd, rtol=1e-6, atol=1e-37)  # float32 products underflow
    assert np.all(f[:, kajiya.SPECULAR] <= ks * (1 + 1e-6))


N_THETA_R = 1500
THETA_R = -math.pi / 2 + (np.arange(N_THETA_R) + 0.5) * math.pi / N_THETA_R
VIEW_WEIGHT = np.cos(THETA_R) ** 2 * (math.pi / N_THETA_R)  # ∫ … cos θr · cos θr dθr


def fiber_direction(theta, azimuth):
    """Unit direction at longitudinal angle θ to the +x fiber axis, azimuth about it."""
    c = math.cos(theta)
    return np.array([math.sin(theta), c * math.cos(azimuth), c * math.sin(azimuth)])


def view_sphere(theta_i, n_phi):
    """(wi, wr, phi weights) on a θr × φ midpoint grid for one incidence θi."""
    phis = -math.pi + (np.arange(n_phi) + 0.5) * 2 * math.pi / n_phi
    wr = np.array([fiber_direction(t, p) for p in phis for t in THETA_R])
    wi = np.tile(fiber_direction(theta_i, 0.0), (len(wr), 1))
    return wi, wr, np.tile(VIEW_WEIGHT, n_phi) * (2 * math.pi / n_phi)


incidences = st.one_of(
    st.sampled_from([-math.pi / 2, -math.pi / 2 + GRAZING, 0.0, math.pi / 2 - GRAZING, math.pi / 2]),
    st.floats(-math.pi / 2, math.pi / 2),
)


@sweep(20)
@given(rows("kajiya", beyond=False), incidences)
def test_kajiya_kay_reflects_at_most_pi_squared_times_its_weights(row, theta_i):
    """ρ_diffuse = π²·Kd and ρ ≤ π²·(Kd + Ks) over the view sphere (kajiya.py docstring; the
    model does not depend on φ, so one azimuth integrates it exactly)."""
    wi, wr, w = view_sphere(theta_i, 1)
    k = len(wr)
    tangent = np.tile([1.0, 0, 0], (k, 1))
    f = kajiya.shade(wi, wr, tangent, np.zeros(k, np.int32), row[None], 0).astype(np.float64)
    rho = np.einsum("k,kxc->xc", w, f)
    k32 = row.astype(np.float32).astype(np.float64)
    kd = k32[L.KK_DIFFUSE_COLOR : L.KK_DIFFUSE_COLOR + 3] * k32[L.KK_DIFFUSE_SCALE]
    ks = k32[L.KK_SPECULAR_COLOR : L.KK_SPECULAR_COLOR + 3] * k32[L.KK_SPECULAR_SCALE]
    np.testing.assert_allclose(rho[kajiya.DIFFUSE], math.pi**2 * kd, rtol=1e-5, atol=1e-300)
    assert np.all(rho.sum(axis=0) <= math.pi**2 * (kd + ks) * (1 + 1e-5) + 1e-300)


# --- physical (Chiang 2016) ---------------------------------------------------------------


@st.composite
def physical_rows(draw, absorbing=True, beyond=False):
    """A physical row within the hard limits (``beyond``: anywhere, NaN included, σa < 0
    too) with σa ≥ 0 per channel (0 when not ``absorbing``)."""
    row = draw(rows("physical", beyond=beyond, nan=beyond))
    sigma_a = st.one_of(st.sampled_from([0.0, 1e-4, HUGE]), st.floats(0.0, 50.0))
    if beyond:
        sigma_a = st.one_of(sigma_a, st.floats(-HUGE, 0.0), st.just(math.nan))
    sigma = draw(st.lists(sigma_a, min_size=3, max_size=3)) if absorbing else [0.0, 0.0, 0.0]
    row[L.PHYS_SIGMA_A : L.PHYS_SIGMA_A + 3] = sigma
    return row


offsets = st.one_of(st.sampled_from([-1.0, 1.0, 0.0, 1 - 1e-7]), st.floats(-1, 1))  # h


@sweep(60)
@given(
    shading_points(2),
    st.lists(physical_rows(beyond=True), min_size=2, max_size=2),
    st.lists(offsets, min_size=16, max_size=16),
)
def test_physical_is_finite_and_non_negative(points, row_list, hs):
    """Any row in or beyond the hard limits (η < 1, β at, below and above their floors, α ±90°
    and beyond, σa from 0 to 1e4, negative or NaN: physical.derive documents each), h = ±1,
    and the degenerate directions: f finite and ≥ 0, pdf finite and ≥ 0."""
    wi, wr, tangent, row = points
    d = physical.derive(np.array(row_list))
    h = np.array(hs[: len(row)])
    f = physical.shade(wi, wr, tangent, h, row, d)
    assert_finite_non_negative(f, "physical")
    assert_finite_non_negative(physical.pdf_batch(wi, wr, tangent, h, row, d), "physical pdf")


N_ALBEDO = 4000
polar = st.one_of(
    st.sampled_from([-math.pi / 2, -math.pi / 2 + GRAZING, math.pi / 2 - GRAZING, math.pi / 2]),
    st.floats(-math.pi / 2, math.pi / 2),
)


def physical_albedo(row, theta_o, h, seed):
    """Per-sample estimates f·cos θi/pdf of ∫ f cos θi dωi (directions from ``sample_batch``,
    f from ``shade``, the density from ``pdf_batch``)."""
    d = physical.derive(row[None])
    wo = np.tile(fiber_direction(theta_o, 0.3), (N_ALBEDO, 1))
    tangent = np.tile([1.0, 0.0, 0.0], (N_ALBEDO, 1))
    hh = np.full(N_ALBEDO, h)
    curve = np.zeros(N_ALBEDO, np.int32)
    u = np.random.default_rng(seed).random((N_ALBEDO, 4))
    wi, _, _ = physical.sample_batch(wo, tangent, hh, curve, d, u)
    f = physical.shade(wi, wo, tangent, hh, curve, d).astype(np.float64).sum(axis=1)
    density = physical.pdf_batch(wi, wo, tangent, hh, curve, d)
    cos_i = np.hypot(wi[:, 1], wi[:, 2]) / np.linalg.norm(wi, axis=1)  # |ωi × u|, accurate at the poles
    ok = density > 0
    return np.where(ok[:, None], f * cos_i[:, None] / np.where(ok, density, 1.0)[:, None], 0.0)


@sweep(15)
@given(physical_rows(absorbing=False), polar, st.one_of(st.sampled_from([-1.0, 1.0]), st.floats(-1, 1)))
def test_physical_white_furnace_at_the_edges(row, theta_o, h):
    """σa = 0: every importance-sampled estimate of the albedo is ≤ 1 (it is cos θi/max(cos θi,
    1e-6) ≤ 1 exactly, Σ Ap = 1) and their mean is 1, at grazing θo, h = ±1, floor β."""
    w = physical_albedo(row, theta_o, h, seed=1)
    assert np.all(np.isfinite(w))
    assert w.max() <= 1 + 1e-5
    np.testing.assert_allclose(w.mean(axis=0), 1.0, atol=2e-3)


@sweep(20)
@given(physical_rows(), polar, st.one_of(st.sampled_from([-1.0, 1.0]), st.floats(-1, 1)))
def test_physical_albedo_is_at_most_one_with_absorption(row, theta_o, h):
    """σa ≥ 0: ∫ f cos θi dωi = Σ Ap ≤ 1 (module docstring), checked as a Monte Carlo mean
    within 5 standard errors."""
    w = physical_albedo(row, theta_o, h, seed=2)
    assert np.all(np.isfinite(w)) and np.all(w >= 0)
    mean, se = w.mean(axis=0), w.std(axis=0) / math.sqrt(len(w))
    assert np.all(mean <= 1 + 5 * se + 1e-4), (mean, se)


# --- dual scattering ----------------------------------------------------------------------


def dual_scene(single, ms_single, ms):
    """Per-curve arrays, sets and tables for rows (n, ...)."""
    rows_, db, curve_set = dual.assign_sets(ms_single, ms)
    return dict(
        single=single, ms_single=ms_single, ms=ms, curve_set=curve_set, tables=dual.build_tables(rows_, db)
    )


def dual_shade(scene, wi, wr, tangent, curve, log_tf, sigma2, direct, seed=0):
    return dual.shade(
        wi,
        wr,
        tangent,
        curve,
        scene["single"],
        scene["ms_single"],
        scene["ms"],
        scene["curve_set"],
        scene["tables"],
        log_tf,
        sigma2,
        direct,
        seed,
    ).astype(np.float64)


@st.composite
def shadow_states(draw, k):
    """(log_tf, sigma2, direct) per point: unshadowed, behind hair (down to Tf = 0 and
    σ̄f² up to 1e4), or fractionally visible (the vertex/voxel shadow estimates)."""
    log_tf, sigma2, direct = [], [], []
    for _ in range(k):
        kind = draw(st.sampled_from(["direct", "behind", "fractional"]))
        if kind == "direct":
            log_tf.append([0.0] * 3)
            sigma2.append([0.0] * 3)
            direct.append(1.0)
            continue
        channel = st.one_of(st.sampled_from([0.0, -np.inf, -1e-7, -30.0]), st.floats(-50.0, 0.0))
        log_tf.append([draw(channel) for _ in range(3)])
        sigma2.append([draw(st.one_of(st.sampled_from([0.0, 1e4]), st.floats(0.0, 5.0))) for _ in range(3)])
        direct.append(0.0 if kind == "behind" else draw(st.floats(0.0, 1.0)))
    return np.array(log_tf), np.array(sigma2), np.array(direct)


@st.composite
def dual_cases(draw, n_rows=2):
    single = np.array([draw(rows("single")) for _ in range(n_rows)])
    ms_single = np.array([draw(rows("single")) for _ in range(n_rows)])
    ms = np.array([draw(ms_rows()) for _ in range(n_rows)])
    return single, ms_single, ms


@sweep(30)
@given(dual_cases(), shading_points(2), st.data())
def test_dual_scattering_is_finite_non_negative_and_direct_part_bounded(case, points, data):
    """All six components finite and ≥ 0 for any sets (scales ×1e4, colors > 1, widths 0)
    and any shadow state; the single-scattering part is directFraction·f′X ≤
    directFraction·CX·IX/max(cos²θd, 1e-4)."""
    single, ms_single, ms = case
    wi, wr, tangent, row = points
    log_tf, sigma2, direct = data.draw(shadow_states(len(row)))
    out = dual_shade(dual_scene(single, ms_single, ms), wi, wr, tangent, row, log_tf, sigma2, direct)
    assert_finite_non_negative(out, "dual")
    assert_artist_bound(
        out[:, :4],
        weights(single)[row],
        reference_cos2_theta_d(wi, wr, tangent),
        factor=direct.astype(np.float32).astype(np.float64),
    )


def view_energies(scene, theta_i, log_tf, sigma2, direct):
    """∫ volumeDiffuse, volumeTransmission cos θr dωr for incidence θi: both lobes are constant
    in φ (dual.py), so one azimuth and a dense midpoint rule in θr suffice."""
    wi, wr, w = view_sphere(theta_i, 1)
    k = len(wr)
    out = dual_shade(
        scene,
        wi,
        wr,
        np.tile([1.0, 0.0, 0.0], (k, 1)),
        np.zeros(k, np.int32),
        np.tile(log_tf, (k, 1)),
        np.tile(sigma2, (k, 1)),
        np.full(k, direct),
    )
    assert_finite_non_negative(out, "dual over the view sphere")
    return w @ out[:, dual.VOLUME_DIFFUSE], w @ out[:, dual.VOLUME_TRANSMISSION]


@sweep(25)
@given(
    dual_cases(n_rows=1),
    incidences,
    st.sampled_from([1.0, 1e4, 1e-4]),
    st.sampled_from(
        [
            (0.0, 0.0, 1.0),
            (math.log(0.5), 0.02, 0.0),
            (-1e-6, 0.0, 0.0),
            (0.0, 3.0, 0.0),
            (math.log(0.3), 0.1, 0.25),
        ]
    ),
)
def test_multiple_scattering_energy_is_bounded_by_the_normalized_function(case, theta_i, k, shadow):
    """Energies per channel, for any artist set scaled by k ∈ {1, 1e4, 1e-4} (module docstring):
    volumeDiffuse ≤ CB·IB·db·(5/8)·(directFraction + π·df·s) and
    volumeTransmission ≤ CF·IF·df·s·2, s = max(Tf − directFraction, 0)."""
    single, ms_single, ms = case
    ms_single = ms_single.copy()
    ms_single[:, SCALE_COLUMNS] = np.maximum(ms_single[:, SCALE_COLUMNS], 0.0) * k
    ms_single = ms_single.astype(np.float32).astype(np.float64)
    log_tf, sigma2, direct = shadow
    scene = dual_scene(single, ms_single, ms)
    vd, vt = view_energies(scene, theta_i, [log_tf] * 3, [sigma2] * 3, direct)
    q = ms[0].astype(np.float32).astype(np.float64)
    df, db = q[L.MS_FORWARD_DENSITY], scene["tables"].db[0]
    s = max(math.exp(log_tf) - direct, 0.0)
    cb = np.maximum(q[L.VD_COLOR : L.VD_COLOR + 3], 0) * q[L.VD_SCALE]
    cf = np.maximum(q[L.VT_COLOR : L.VT_COLOR + 3], 0) * q[L.VT_SCALE]
    slack = 1 + NORMALIZATION_TOLERANCE
    assert np.all(vd <= cb * db * AB_BOUND * (direct + math.pi * df * s) * slack + 1e-30), vd
    assert np.all(vt <= cf * df * s * FS_SCATTER_ENERGY_BOUND * slack + 1e-30), vt


@sweep(15)
@given(dual_cases(n_rows=1), shading_points(1), st.data(), st.sampled_from([1e4, 1e-4]))
def test_multiple_scattering_ignores_the_overall_scale_of_its_set(case, points, data, k):
    """docs/model.md: multiplying every scale of the multiple-scattering set by any k > 0 leaves the
    multiple scattering unchanged (here k = 1e4 and 1e-4), and the direct part bit for bit."""
    single, ms_single, ms = case
    ms_single = ms_single.copy()
    ms_single[:, SCALE_COLUMNS] = np.abs(ms_single[:, SCALE_COLUMNS]) + 1e-3
    scaled = ms_single.copy()
    scaled[:, SCALE_COLUMNS] *= k
    ms_single, scaled = (a.astype(np.float32).astype(np.float64) for a in (ms_single, scaled))
    wi, wr, tangent, row = points
    log_tf, sigma2, direct = data.draw(shadow_states(len(row)))
    ref = dual_shade(dual_scene(single, ms_single, ms), wi, wr, tangent, row, log_tf, sigma2, direct)
    out = dual_shade(dual_scene(single, scaled, ms), wi, wr, tangent, row, log_tf, sigma2, direct)
    np.testing.assert_array_equal(out[:, :4], ref[:, :4])
    np.testing.assert_allclose(out[:, 4:], ref[:, 4:], rtol=1e-4, atol=1e-30 + 1e-6 * ref[:, 4:].max())


def test_merged_extreme_sets_stay_finite():
    """More distinct sets than max_sets, each column at a hard limit or anywhere between (scales
    0 and 1e4, widths 0, offsets ±90°, variation 180°): the quantized / k-means merged sets,
    their tables and the shading stay finite and ≥ 0."""
    rng = np.random.default_rng(3)
    low, high = column_limits("single")
    n = 80
    pick = rng.random((n, L.SINGLE_SIZE))
    inside = rng.uniform(low, high, (n, L.SINGLE_SIZE))
    single = (
        np.where(pick < 0.15, low, np.where(pick < 0.3, high, inside)).astype(np.float32).astype(np.float64)
    )
    q = np.zeros(L.MS_SIZE)
    q[[L.MS_ENABLE, L.VD_SCALE, L.VD_ROUGHNESS, L.VT_SCALE]] = 1.0
    q[[L.MS_FORWARD_DENSITY, L.MS_BACKWARD_DENSITY]] = 0.7
    q[L.VD_COLOR : L.VD_COLOR + 3] = q[L.VT_COLOR : L.VT_COLOR + 3] = 1.0
    ms = np.tile(q, (n, 1))
    set_rows, db, curve_set = dual.assign_sets(single, ms, max_sets=8)
    assert len(set_rows) == 8 and np.all(np.isfinite(set_rows)) and np.all(curve_set >= 0)
    tables = dual.build_tables(set_rows, db)
    for name in ("af", "ab", "A_b", "sigma_b", "beta2_f", "fs_energy"):
        assert_finite_non_negative(getattr(tables, name), name)
    scene = dict(single=single, ms_single=single, ms=ms, curve_set=curve_set, tables=tables)
    wi, wr = rng.normal(size=(n, 3)), rng.normal(size=(n, 3))
    out = dual_shade(
        scene,
        wi,
        wr,
        np.tile([1.0, 0.0, 0.0], (n, 1)),
        np.arange(n, dtype=np.int32),
        np.full((n, 3), math.log(0.5)),
        np.full((n, 3), 0.1),
        np.zeros(n),
    )
    assert_finite_non_negative(out, "merged sets")
    assert out[:, dual.VOLUME_TRANSMISSION].max() > 0


# --- render level -------------------------------------------------------------------------

RENDER_MODELS = {
    "artist": ("artist", True),
    "artist-single": ("artist", False),
    "physical": ("physical", False),
    "kajiyaKay": ("kajiyaKay", False),
}


def straight_hair(x, n_pts=6, z=0.0):
    p = np.zeros((n_pts, 3))
    p[:, 0], p[:, 1], p[:, 2] = x, np.linspace(-1.0, 1.0, n_pts), z
    return p


def hard_stage(
    curves,
    *,
    model="artist",
    ms=True,
    basis="bspline",
    wrap="nonperiodic",
    width=0.05,
    light=None,
    aperture=1.0,
    far=100.0,
    look=None,
):
    """``build_sheet_stage`` (camera on +Z, distant light) with the hair replaced by
    ``curves`` (a list of (n, 3) point arrays). ``light``: a (3, 3) exact rotation for the
    light whose third row is the direction toward the light (no quaternion rounding).
    ``aperture``: the square orthographic view's side in scene units (x, y ∈ ±aperture/2)."""
    look = dict(look or {})
    look["hair:model"] = model
    stage = build_sheet_stage(ms=ms, look=look, resolution=(32, 32), n_curves=1, width=width)
    hair = UsdGeom.BasisCurves(stage.GetPrimAtPath("/World/Hair"))
    hair.GetTypeAttr().Set("linear" if basis == "linear" else "cubic")
    if basis != "linear":
        hair.GetBasisAttr().Set(basis)
    hair.GetWrapAttr().Set(wrap)
    hair.GetCurveVertexCountsAttr().Set([len(c) for c in curves])
    hair.GetPointsAttr().Set(Vt.Vec3fArray.FromNumpy(np.concatenate(curves).astype(np.float32)))
    camera = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    camera.GetHorizontalApertureAttr().Set(10.0 * aperture)  # USD: tenths of a scene unit
    camera.GetVerticalApertureAttr().Set(10.0 * aperture)
    camera.GetClippingRangeAttr().Set(Gf.Vec2f(0.1, far))
    if light is not None:
        key = UsdLux.DistantLight(stage.GetPrimAtPath("/World/Key"))
        key.ClearXformOpOrder()
        m = np.eye(4)
        m[:3, :3] = light
        key.AddTransformOp().Set(Gf.Matrix4d(*m.ravel().tolist()))
    return stage


def render(stage, spp=2, **options):
    with RenderSession(stage, RenderOptions(spp=spp, **options)) as session:
        images = session.render()
        return images, session.findings


def assert_images_sane(images):
    """Every AOV finite and ≥ 0, alpha ≤ 1, beauty = Σ components (film.py's definition)."""
    for name, image in images.items():
        assert_finite_non_negative(image, name)
    assert images["beauty"][..., 3].max() <= 1.0 + 1e-6
    total = sum(images[c][..., :3].astype(np.float64) for c in COMPONENTS if c in images)
    np.testing.assert_allclose(images["beauty"][..., :3], total, rtol=1e-5, atol=1e-7)


def hair_radiance(images):
    return float(images["beauty"][..., :3].max())


ALONG_Y = np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]])  # local +Z → world +Y (the tangent)
AGAINST_Y = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]])  # local +Z → world −Y


def near_tangent(angle):
    """Light rotation whose direction toward the light is ``angle`` from the +Y hair tangent."""
    c, s = math.cos(angle), math.sin(angle)
    return np.array([[1.0, 0, 0], [0, s, -c], [0, c, s]])


NEAR_Y = near_tangent(GRAZING)

STAGES = {
    # name: (hard_stage keyword arguments, the hair must be lit: some radiance > 0)
    "single linear segment": (dict(curves=[straight_hair(0.0, 2)], basis="linear"), True),
    "single bspline segment": (dict(curves=[straight_hair(0.0, 4)]), True),
    "single bezier segment": (dict(curves=[straight_hair(0.0, 4)], basis="bezier"), True),
    "single pinned bspline segment": (dict(curves=[straight_hair(0.0, 2)], wrap="pinned"), True),
    "periodic bspline of 3 points": (dict(curves=[straight_hair(0.0, 3)], wrap="periodic"), True),
    "coincident control points": (dict(curves=[np.repeat(straight_hair(0.0, 4), 2, axis=0)]), True),
    "triple control points catmullRom": (
        dict(curves=[np.repeat(straight_hair(0.0, 3), 3, axis=0)], basis="catmullRom"),
        True,
    ),
    "coincident curves": (dict(curves=[straight_hair(0.0), straight_hair(0.0), straight_hair(0.3)]), True),
    "width 1e-6": (dict(curves=[straight_hair(0.0), straight_hair(3e-6)], width=1e-6, aperture=4e-4), True),
    "width larger than the scene": (dict(curves=[straight_hair(0.0), straight_hair(0.3)], width=5.0), True),
    "camera inside a huge hair": (dict(curves=[straight_hair(0.0)], width=1e3, far=1e4), True),
    "light within 1e-4 of the tangent": (
        dict(curves=[straight_hair(0.0), straight_hair(0.3)], light=NEAR_Y),
        True,
    ),
}


@pytest.mark.parametrize("model", list(RENDER_MODELS))
@pytest.mark.parametrize("name", list(STAGES))
def test_hard_stage_renders_finite_images(name, model):
    """Degenerate geometry, every model (artist with and without multiple scattering, physical,
    Kajiya-Kay): every AOV finite and ≥ 0, beauty = Σ components, the hair seen and lit."""
    kwargs, lit = STAGES[name]
    model_name, ms = RENDER_MODELS[model]
    images, _ = render(hard_stage(model=model_name, ms=ms, **kwargs))
    assert_images_sane(images)
    assert images["beauty"][..., 3].max() > 0
    if lit:
        assert hair_radiance(images) > 0


@pytest.mark.parametrize("model", list(RENDER_MODELS))
@pytest.mark.parametrize("rotation", [ALONG_Y, AGAINST_Y], ids=["along", "against"])
def test_light_exactly_along_the_tangent_delivers_nothing(model, rotation):
    """ωi = ±u (up to the rounding of the light's rotation, ~1e-9 rad): cos θi ≈ 0, so every
    hair AOV is zero to within that rounding (and finite) although the hair is seen."""
    model_name, ms = RENDER_MODELS[model]
    images, _ = render(
        hard_stage(
            [straight_hair(-0.3), straight_hair(0.0), straight_hair(0.3)],
            model=model_name,
            ms=ms,
            light=rotation,
        )
    )
    assert_images_sane(images)
    assert images["beauty"][..., 3].max() > 0
    # E·|cos θi| ≤ 2e-9 at that rounding; the camera-relative scene puts the hair 10 units from
    # the origin, where hit points are rounded 10× coarser than at 0 (measured up to 1.2e-11).
    assert hair_radiance(images) < 1e-10


@pytest.mark.parametrize("angle", [1e-2, 1e-3, GRAZING])
def test_grazing_light_delivers_kd_e_cos_theta(angle):
    """Kajiya-Kay's diffuse term is the constant Kd (kajiya.py), so a fully covered pixel of its
    AOV is exactly Kd·E·cos θi with E = 2 (conftest's normalized delta distant light) and
    cos θi = sin(angle) for a light ``angle`` from the tangent: grazing light must fade
    smoothly, not drop to 0."""
    look = {
        "hair:kajiyaKay:diffuse:color": Gf.Vec3f(0.5, 0.5, 0.5),
        "hair:kajiyaKay:diffuse:scale": 1.0,
        "hair:kajiyaKay:specular:scale": 0.0,
    }
    stage = hard_stage(
        [straight_hair(0.0)], model="kajiyaKay", ms=False, width=0.2, light=near_tangent(angle), look=look
    )
    images, _ = render(stage, spp=1)
    full = images["beauty"][..., 3] > 0.999
    assert full.sum() > 10
    np.testing.assert_allclose(images["diffuse"][full], 0.5 * 2.0 * math.sin(angle), rtol=1e-3)


@pytest.mark.parametrize("model", list(RENDER_MODELS))
@pytest.mark.parametrize("basis, n_pts", [("bspline", 6), ("linear", 2)])
def test_zero_length_curve_is_flagged_and_harmless(model, basis, n_pts):
    """All points coincident: validate warns (ZeroLengthCurve) and the render stays finite;
    the neighbouring normal hair still renders."""
    model_name, ms = RENDER_MODELS[model]
    stage = hard_stage(
        [np.full((n_pts, 3), 0.1), straight_hair(-0.3, n_pts)], model=model_name, ms=ms, basis=basis
    )
    assert "ZeroLengthCurve" in {f.code for f in validate.check_stage(stage, stock=False)}
    images, findings = render(stage)
    assert "ZeroLengthCurve" in {f.code for f in findings}
    assert_images_sane(images)
    assert hair_radiance(images) > 0


@pytest.mark.parametrize("shadows", ["exact", "ribbons", "vertex", "voxel"])
@pytest.mark.parametrize("shape", ["round", "flat"])
def test_every_shadow_method_survives_degenerate_hair(shadows, shape):
    """Zero-length, coincident and doubled curves side by side, light 1e-2 from the tangent (shadow
    rays run along the fibers), multiple scattering on: the shadow estimates (Tf, σ̄f²,
    directFraction) stay usable."""
    curves = [
        np.full((6, 3), 0.2),
        np.repeat(straight_hair(-0.1, 3), 2, axis=0),
        straight_hair(0.0),
        straight_hair(0.0),
        straight_hair(0.0, z=-0.02),
    ]
    stage = hard_stage(curves, light=near_tangent(1e-2))
    images, _ = render(stage, spp=1, shadows=shadows, curve_shape=shape)
    assert_images_sane(images)
    assert hair_radiance(images) > 0


# A few look sets drawn over the whole schema, within and beyond the hard limits (the reader
# clamps them and --skip-invalid lets the render through): every model end to end.
@st.composite
def looks(draw):
    floats = {n: spec for n, spec in params_mod.schema_specs().items() if spec.kind in ("float", "color")}
    look = {}
    for name in draw(st.lists(st.sampled_from(sorted(floats)), min_size=3, max_size=12, unique=True)):
        spec = floats[name]
        values = []
        for c in range(spec.width):
            lo, hi = max(spec.hard_min[c], -HUGE), min(spec.hard_max[c], HUGE)
            value = st.one_of(st.sampled_from([lo, hi]), st.floats(lo, hi), st.floats(-2 * HUGE, 2 * HUGE))
            values.append(draw(value))
        look[name] = Gf.Vec3f(*values) if spec.kind == "color" else float(values[0])
    return look


@sweep(8)
@given(looks(), st.sampled_from(list(RENDER_MODELS)))
def test_random_looks_render_finite_images(look, model):
    model_name, ms = RENDER_MODELS[model]
    stage = hard_stage(
        [straight_hair(-0.2), straight_hair(0.0), straight_hair(0.2)], model=model_name, ms=ms, look=look
    )
    images, _ = render(stage, spp=1, skip_invalid=True)
    assert_images_sane(images)
